//! Argument definitions and command dispatch.

mod commands;
mod experiment_cmd;
mod mpc_cmd;
pub mod out;
mod process_cmd;

use clap::{Parser, Subcommand, ValueEnum};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "loopstudio",
    version,
    about = "Identification and constrained controller design for stable, integrating and unstable delayed processes"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Most time samples of one simulation, relay test or record (default 10000000; also LOOPSTUDIO_MAX_SAMPLES).
    #[arg(long = "max-samples", global = true)]
    pub max_samples: Option<usize>,
    /// Most cases of one problem file (default 100000; also LOOPSTUDIO_MAX_CASES).
    #[arg(long = "max-cases", global = true)]
    pub max_cases: Option<usize>,
}

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum InputArg {
    /// Unit step load at the plant input (r = 0, e = -y).
    Load,
    /// Unit set-point step.
    Setpoint,
}

/// The form of reported PID parameters (`--form`).
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum FormArg {
    /// Kc (1 + 1/(Ti s) + Td s/(1 + Td s/N)).
    Ideal,
    /// Kp + Ki/s + Kd s/(1 + Tf s).
    Parallel,
    /// Kc (1 + 1/(Ti s)) (1 + Td s)/(1 + Td s/N).
    Series,
}

impl FormArg {
    pub fn form(self) -> loopstudio::controller::PidForm {
        use loopstudio::controller::PidForm;
        match self {
            FormArg::Ideal => PidForm::Ideal,
            FormArg::Parallel => PidForm::Parallel,
            FormArg::Series => PidForm::Series,
        }
    }
}

/// The controller structure of a tuning rule (`tune --structure`).
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum StructureArg {
    P,
    Pi,
    Pid,
}

impl StructureArg {
    pub fn structure(self) -> loopstudio::design::rules::Structure {
        use loopstudio::design::rules::Structure;
        match self {
            StructureArg::P => Structure::P,
            StructureArg::Pi => Structure::Pi,
            StructureArg::Pid => Structure::Pid,
        }
    }
}

/// The design method (`design --method`).
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum MethodArg {
    /// Constrained optimisation of the objective.
    Optimal,
    /// Weighted ISE with the maximum-gain-margin Kc (METHODS 13).
    WisePid,
    /// Desired closed-loop response, lambda search.
    Robust,
}

impl MethodArg {
    pub fn method(self) -> loopstudio::design::optimal::Method {
        use loopstudio::design::optimal::Method;
        match self {
            MethodArg::Optimal => Method::Optimal,
            MethodArg::WisePid => Method::WisePid,
            MethodArg::Robust => Method::Robust,
        }
    }
}

/// The unknown load disturbance that `identify` removes (`--disturbance`).
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum LoadModelArg {
    /// No disturbance (frequency weight q = 0).
    None,
    /// A step (q = 1, with trimming).
    Step,
    /// A ramp (q = 2, with trimming).
    Ramp,
    /// Up to a ramp with a margin (q = 3, with trimming).
    Auto,
}

impl LoadModelArg {
    /// The name as written on the command line (and in the JSON output).
    pub fn name(self) -> &'static str {
        match self {
            LoadModelArg::None => "none",
            LoadModelArg::Step => "step",
            LoadModelArg::Ramp => "ramp",
            LoadModelArg::Auto => "auto",
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Margins, stability and sensitivity peaks of a loop, or the properties of a plant alone.
    Analyze {
        /// Plant expression, e.g. "exp(-0.4s)/(s-1)".
        #[arg(allow_hyphen_values = true, long)]
        plant: String,
        /// Controller SPEC: pid:kc=..,ti=..,td=..[,n=..][,b=..][,c=..][,form=..], pi:kc=..,ti=.., p:kc=.., tf:EXPR.
        #[arg(allow_hyphen_values = true, long)]
        controller: Option<String>,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Closed-loop step response and its error integrals.
    Simulate {
        #[arg(allow_hyphen_values = true, long)]
        plant: String,
        #[arg(allow_hyphen_values = true, long)]
        controller: String,
        /// Which unit step to apply.
        #[arg(allow_hyphen_values = true, long, value_enum, default_value = "load")]
        input: InputArg,
        /// Fixed horizon in seconds (default: until the response has settled).
        #[arg(allow_hyphen_values = true, long)]
        horizon: Option<f64>,
        /// Time step in seconds (default: from the loop's time scales; a delay is a whole number of steps).
        #[arg(allow_hyphen_values = true, long)]
        dt: Option<f64>,
        /// Write the trace t,r,d,u,y,e to this CSV file.
        #[arg(allow_hyphen_values = true, long)]
        csv: Option<std::path::PathBuf>,
        /// Standard deviation of white measurement noise.
        #[arg(allow_hyphen_values = true, long, default_value_t = 0.0)]
        noise: f64,
        /// Seed of the noise.
        #[arg(allow_hyphen_values = true, long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        json: bool,
    },
    /// An optimised controller: constrained optimal PID, weighted-ISE PID with the maximum
    /// gain margin, or the robust desired-response design.
    Design(DesignArgs),
    /// Run a problem file and write its report folder (default reports/<name>/).
    Run {
        /// The problem file (TOML).
        problem: std::path::PathBuf,
        /// Report folder (default: reports/<meta.name>).
        #[arg(allow_hyphen_values = true, long)]
        out: Option<std::path::PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(allow_hyphen_values = true, long)]
        threads: Option<usize>,
        /// Reuse the finished cases of an interrupted run in the same folder.
        #[arg(long)]
        resume: bool,
        /// Run the K-th of N deterministic slices of the cases: K/N (merge them with `merge`).
        #[arg(allow_hyphen_values = true, long)]
        shard: Option<String>,
    },
    /// Join shard folders into one report identical to an unsharded run.
    Merge {
        /// Shard folders.
        #[arg(required = true)]
        dirs: Vec<std::path::PathBuf>,
        /// Report folder.
        #[arg(allow_hyphen_values = true, long)]
        out: std::path::PathBuf,
    },
    /// A simulated relay test written as CSV (t,u,y; settings in # comment lines).
    Experiment {
        /// A linear plant expression (or give --process).
        #[arg(allow_hyphen_values = true, long)]
        plant: Option<String>,
        /// A process: cstr-a | cstr-b | tank | a process file (.toml); the experiment runs around
        /// one of its steady states and records deviation variables.
        #[arg(allow_hyphen_values = true, long)]
        process: Option<String>,
        /// Override a process parameter, KEY=VALUE (repeatable).
        #[arg(allow_hyphen_values = true, long = "param")]
        params: Vec<String>,
        /// The process input whose steady states --at N counts (default: the process's own).
        #[arg(allow_hyphen_values = true, long)]
        input: Option<f64>,
        /// The operating point: N (the N-th steady state for --input, 0 = lowest output) or
        /// y=VALUE (the equilibrium with that output; its input follows).
        #[arg(allow_hyphen_values = true, long)]
        at: Option<String>,
        /// high=..,low=..[,hysteresis=..][,integrator][,sampled] or amplitude=..[,bias=..][,hysteresis=..]
        #[arg(allow_hyphen_values = true, long)]
        relay: Option<String>,
        /// The signed-square element u = bias + kq e|e|, |u - bias| <= umax (METHODS 11.2):
        /// kq=..,umax=..[,bias=0][,kick=0.05][,kick_time=0.5]
        #[arg(allow_hyphen_values = true, long)]
        square: Option<String>,
        /// Integration step of a nonlinear process (default: min(dt, 0.001)).
        #[arg(allow_hyphen_values = true, long)]
        step: Option<f64>,
        /// Length of the test (s).
        #[arg(allow_hyphen_values = true, long)]
        duration: f64,
        /// Sampling period of the record (s); any real delay (the relay switches at the exact instant unless `--relay ...,sampled`).
        #[arg(allow_hyphen_values = true, long)]
        dt: f64,
        /// Standard deviation of white measurement noise.
        #[arg(allow_hyphen_values = true, long, default_value_t = 0.0)]
        noise: f64,
        #[arg(allow_hyphen_values = true, long, default_value_t = 1)]
        seed: u64,
        /// A load disturbance at the plant input: step:t=..,size=.. | ramp:t=..,slope=.. | lag:t=..,size=..,tau=..
        #[arg(allow_hyphen_values = true, long)]
        load: Option<String>,
        /// Run the relay around a P-stabilised inner loop u = K (v - y) of this gain (METHODS 10.4); the relay output v is the record's u.
        #[arg(allow_hyphen_values = true, long)]
        inner_gain: Option<f64>,
        /// Output CSV file.
        #[arg(allow_hyphen_values = true, long)]
        out: std::path::PathBuf,
    },
    /// Identify a delayed model from a relay record (CSV with columns t, u, y).
    Identify {
        #[arg(allow_hyphen_values = true, long)]
        data: std::path::PathBuf,
        /// auto | N (1, 2, 3) | N,M (numerator degree M < N, e.g. 2,1)
        #[arg(allow_hyphen_values = true, long, default_value = "auto")]
        order: String,
        /// auto | VALUE (s)
        #[arg(allow_hyphen_values = true, long, default_value = "auto")]
        delay: String,
        /// The unknown load disturbance to remove (frequency weight q = 0, 1, 2, 3 with trimming)
        #[arg(long, value_enum, default_value = "none")]
        disturbance: LoadModelArg,
        /// The record is a relay + integrator test.
        #[arg(long)]
        integrator: bool,
        /// The interval length L: auto (the smallest J x condition among 0.5, 1, 1.5, 2 P) | P (one relay period, the default) | VALUE (s)
        #[arg(allow_hyphen_values = true, long, default_value = "P")]
        window: String,
        /// The record is a relay test around a P-stabilised inner loop u = K (v - y) of this gain (its u column is the relay output v).
        #[arg(allow_hyphen_values = true, long)]
        inner_gain: Option<f64>,
        /// A relay + integrator record of the same plant: the joint fit of both tests (METHODS 9.3)
        /// at the given --order (default 2).
        #[arg(allow_hyphen_values = true, long)]
        joint: Option<std::path::PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Steady states, local models and the equilibrium manifold of a nonlinear process.
    Process {
        /// A bundled process: cstr-a | cstr-b (Uppal-Ray-Poore, METHODS 13.3) | tank (METHODS 17.2).
        #[arg(allow_hyphen_values = true, long)]
        model: String,
        /// Override a parameter, KEY=VALUE (cstr: da, gamma, b, beta, measurement_delay; tank: area, c, delay).
        #[arg(allow_hyphen_values = true, long = "param")]
        params: Vec<String>,
        /// The input whose steady states are listed (default: 0 for the CSTR, 1 for the tank).
        #[arg(allow_hyphen_values = true, long)]
        input: Option<f64>,
        /// The output range searched for steady states, FROM..TO (default: cstr 0..8, tank 0.01..16).
        #[arg(allow_hyphen_values = true, long)]
        range: Option<String>,
        /// Trace the equilibrium manifold over the output range FROM..TO.
        #[arg(allow_hyphen_values = true, long)]
        manifold: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Receding-horizon control in closed loop: DMC (step model), state-space MPC,
    /// successive linearisation / QDMC on a process, constrained QPs solved by Clarabel.
    Mpc(MpcArgs),
    /// Classical tuning rules.
    Tune {
        #[arg(allow_hyphen_values = true, long)]
        plant: String,
        /// zn-ultimate | zn-step | tyreus-luyben | ah-relay | ah-phase-margin | imc | simc | amigo | lee | all
        #[arg(allow_hyphen_values = true, long)]
        rule: String,
        #[arg(long, value_enum, default_value = "pid")]
        structure: StructureArg,
        /// Form of the reported parameters.
        #[arg(long, value_enum, default_value = "ideal")]
        form: FormArg,
        /// IMC / Lee closed-loop time constant (default: 0.8 theta (PID) or 1.7 theta (PI) for imc, theta for lee).
        #[arg(allow_hyphen_values = true, long)]
        lambda: Option<f64>,
        /// SIMC closed-loop time constant (default: theta).
        #[arg(allow_hyphen_values = true, long = "tau-c")]
        tau_c: Option<f64>,
        /// Phase margin in degrees for ah-phase-margin.
        #[arg(
            allow_hyphen_values = true,
            long = "phase-margin",
            default_value_t = 45.0
        )]
        phase_margin: f64,
        /// Derivative filter factor N attached to the result (inf for none).
        #[arg(allow_hyphen_values = true, long, default_value_t = 10.0)]
        filter: f64,
        #[arg(long)]
        json: bool,
    },
}

/// Arguments of `mpc`.
#[derive(clap::Args, Debug)]
pub struct MpcArgs {
    /// Plant expression (deviation variables from rest), e.g. "exp(-s)/(s+1)".
    #[arg(allow_hyphen_values = true, long)]
    pub plant: Option<String>,
    /// A process: cstr-a | cstr-b | tank | FILE.toml (as `process --model`).
    #[arg(allow_hyphen_values = true, long)]
    pub process: Option<String>,
    /// The output value of the equilibrium the process starts at (and a fixed model is linearised at).
    #[arg(allow_hyphen_values = true, long)]
    pub at: Option<f64>,
    /// Sample period.
    #[arg(allow_hyphen_values = true, long)]
    pub ts: f64,
    /// Prediction horizon P (samples).
    #[arg(allow_hyphen_values = true, long = "prediction-horizon")]
    pub prediction_horizon: usize,
    /// Control horizon M (moves), 1 <= M <= P.
    #[arg(allow_hyphen_values = true, long = "control-horizon")]
    pub control_horizon: usize,
    /// step:NM (Cutler-Ramaker step-response model, NM coefficients) | state-space (default).
    #[arg(allow_hyphen_values = true, long)]
    pub model: Option<String>,
    /// Output weight q.
    #[arg(
        allow_hyphen_values = true,
        long = "output-weight",
        default_value_t = 1.0
    )]
    pub output_weight: f64,
    /// Move weight lambda (> 0).
    #[arg(
        allow_hyphen_values = true,
        long = "move-weight",
        default_value_t = 0.1
    )]
    pub move_weight: f64,
    #[arg(allow_hyphen_values = true, long = "u-min")]
    pub u_min: Option<f64>,
    #[arg(allow_hyphen_values = true, long = "u-max")]
    pub u_max: Option<f64>,
    /// |du| <= D per sample.
    #[arg(allow_hyphen_values = true, long = "du-max")]
    pub du_max: Option<f64>,
    /// Soft output limits (slack-penalised).
    #[arg(allow_hyphen_values = true, long = "y-min")]
    pub y_min: Option<f64>,
    #[arg(allow_hyphen_values = true, long = "y-max")]
    pub y_max: Option<f64>,
    /// dmc | kalman[:qx=..,qd=..,rv=..,disturbance=auto|input|output]
    #[arg(allow_hyphen_values = true, long, default_value = "dmc")]
    pub observer: String,
    /// With --process: fixed (linearised once at --at) | successive (QDMC: relinearised each sample, nonlinear free response; default).
    #[arg(allow_hyphen_values = true, long)]
    pub linearisation: Option<String>,
    /// A constant set point (default: 1 for a plant, the operating point's output for a process).
    #[arg(allow_hyphen_values = true, long)]
    pub setpoint: Option<f64>,
    /// Set-point steps "T:R,T:R,..." (R from time T on; before the first: the initial output).
    #[arg(allow_hyphen_values = true, long)]
    pub setpoints: Option<String>,
    /// A load at the plant input: step:t=..,size=.. | ramp:t=..,slope=..
    #[arg(allow_hyphen_values = true, long)]
    pub load: Option<String>,
    /// Standard deviation of white measurement noise.
    #[arg(allow_hyphen_values = true, long, default_value_t = 0.0)]
    pub noise: f64,
    #[arg(allow_hyphen_values = true, long, default_value_t = 1)]
    pub seed: u64,
    /// Number of samples K (sample 0 first).
    #[arg(allow_hyphen_values = true, long)]
    pub steps: usize,
    /// Write t,r,y,u,du to this CSV file.
    #[arg(allow_hyphen_values = true, long)]
    pub csv: Option<std::path::PathBuf>,
    #[arg(long)]
    pub json: bool,
}

/// Arguments of `design`.
#[derive(clap::Args, Debug)]
pub struct DesignArgs {
    #[arg(allow_hyphen_values = true, long)]
    pub plant: String,
    /// p | pi | pid | pid2dof | high-order[:N]
    #[arg(allow_hyphen_values = true, long, default_value = "pid")]
    pub structure: String,
    /// The design method.
    #[arg(long, value_enum, default_value = "optimal")]
    pub method: MethodArg,
    /// ise | iae | itae | tise:K (default: ise; iae for --method robust)
    #[arg(allow_hyphen_values = true, long)]
    pub objective: Option<String>,
    /// load | setpoint | both (default: load; both for wise-pid)
    #[arg(allow_hyphen_values = true, long)]
    pub disturbance: Option<String>,
    /// Weight W of the load term with --disturbance both: J = J_setpoint + W J_load.
    #[arg(
        allow_hyphen_values = true,
        long = "load-weight",
        default_value_t = 1.0
    )]
    pub load_weight: f64,
    /// Derivative filter factor N (ideal form Td/N).
    #[arg(allow_hyphen_values = true, long, default_value_t = 10.0)]
    pub filter: f64,
    /// A constraint such as "gm>=2", "gml<=1.8", "pm>=45", "ms<=1.6", "mt<=1.3", "rho>=0.5", "dm>=0.2", "overshoot<=0.05" (repeatable).
    #[arg(allow_hyphen_values = true, long = "constraint")]
    pub constraints: Vec<String>,
    /// Form of the reported PID parameters.
    #[arg(long, value_enum, default_value = "ideal")]
    pub form: FormArg,
    /// Iteration limit of the local solver.
    #[arg(
        allow_hyphen_values = true,
        long = "max-iterations",
        default_value_t = 60
    )]
    pub max_iterations: usize,
    #[arg(long)]
    pub json: bool,
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(n) = cli.max_samples {
        loopstudio::limits::set_max_samples(n);
    }
    if let Some(n) = cli.max_cases {
        loopstudio::limits::set_max_cases(n);
    }
    let r = commands::run(cli.command).and_then(|code| {
        out::flush()?;
        Ok(code)
    });
    match r {
        Ok(code) => code,
        Err(e) => match e.downcast_ref::<out::OutError>() {
            // the reader went away: end quietly, as a process killed by SIGPIPE would report
            Some(out::OutError::BrokenPipe) => ExitCode::from(141),
            _ => {
                out::errln!("error: {e:#}");
                ExitCode::from(2)
            }
        },
    }
}
