//! # loopstudio
//!
//! Identification and constrained controller design for stable, integrating and unstable
//! continuous processes with exact time delays, nonlinear processes by their local models, and
//! sweeps of whole plant families into tuning tables and reports.
//!
//! The flow, in dependency order (a module uses only those before it):
//! [`numeric`] (root finder, minimisers) -> [`model`] (polynomials, [`Plant`]: rational part and
//! exact delay) -> [`process`] (`x' = f(x, u)`, steady states, linearisation) -> [`controller`]
//! (PID forms and rational controllers; their sampled face [`Control`]) -> [`sim`] (the exact
//! continuous-time loop, relay experiments, the engine [`simulate_loop`]) -> [`analysis`]
//! (Nyquist, every crossing, margins, Ms) -> [`ident`] (relay records to models) -> [`design`]
//! (rules, constrained optimal, robust and weighted-ISE designs) -> [`studio`] (problem files,
//! sweeps) -> [`report`] (CSV, JSON, Markdown, HTML, charts).
//!
//! Conventions everywhere: negative feedback, `e = r - y`, `L(s) = C(s) G(s)`; a load disturbance
//! `d` enters at the plant input, `y = G (u + d)` (it passes through the delay); time in seconds,
//! frequency in rad/s, angles in degrees only where a name says `_deg`. PID: ideal form
//! `Kc (1 + 1/(Ti s) + Td s/(1 + Td s/N))` unless a form says otherwise.
//!
//! ## A plant and its loop
//! ```
//! use loopstudio::{analyze_loop, analyze_plant, Controller, Plant};
//! let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
//! assert_eq!(g.rhp_poles(), 1);
//! // the proportional gains that stabilise it: k in (1, sqrt(1 + w^2)) with atan(w) = 0.4 w
//! let pa = analyze_plant(&g).unwrap();
//! let [lo, hi] = pa.stabilising_gain_intervals[0];
//! assert!((lo - 1.0).abs() < 1e-9 && (hi - 3.315415).abs() < 1e-6);
//! let c = Controller::parse("pid:kc=2.253,ti=1.473,td=0.1945,n=10").unwrap();
//! let a = analyze_loop(&c, &g).unwrap();
//! assert!(a.closed_loop_stable && a.gain_margin_lower.is_some());
//! ```
//!
//! ## Simulation: the continuous loop and the sampled engine
//! ```
//! use loopstudio::{simulate, simulate_loop, Controller, DiscretePid, LinearProcess, Plant, StepInput};
//! use loopstudio::sim::{engine::{LoopSettings, Scenario, Schedule}, SimSettings};
//! let g = Plant::parse("exp(-s)/(s+1)").unwrap();
//! let c = Controller::parse("pid:kc=1,ti=1.2,td=0.2,n=10").unwrap();
//! let r = simulate(&c, &g, StepInput::Load, &SimSettings::default()).unwrap();
//! assert!(r.stable && r.iae.unwrap() > 1.0);
//! // the same PID sampled at 0.01 s on the same plant as a process
//! let Controller::Pid(pid) = &c else { unreachable!() };
//! let sc = Scenario { setpoint: Schedule::step(0.0, 1.0, 0.0), duration: 20.0, ..Default::default() };
//! let tr = simulate_loop(&LinearProcess::new(&g).unwrap(), &mut DiscretePid::new(pid, 0.01),
//!                        &sc, &LoopSettings::default()).unwrap();
//! assert!((tr.y.last().unwrap() - 1.0).abs() < 1e-3);
//! ```
//!
//! ## Tuning rules and a constrained design
//! ```
//! use loopstudio::{design, tune, DesignSpec, Plant};
//! use loopstudio::design::problem::{Constraint, Criterion, Disturbance, Objective};
//! use loopstudio::design::{rules::{Rule, TuneOptions, TuneOutcome}, DesignStatus, DesignStructure};
//! let g = Plant::parse("exp(-s)/(s+1)").unwrap();
//! let simc = tune(&g, Rule::Simc, &TuneOptions::default()).unwrap();
//! assert!(matches!(simc, TuneOutcome::Tuned(_)));
//! let spec = DesignSpec::new(
//!     DesignStructure::Pid,
//!     Objective { criterion: Criterion::parse("ise").unwrap(),
//!                 disturbance: Disturbance::parse("load", 1.0).unwrap() },
//!     vec![Constraint::parse("ms<=1.6").unwrap()],
//! );
//! let out = design(&g, &spec).unwrap();
//! assert_eq!(out.status, DesignStatus::Converged);
//! ```
//!
//! ## A relay experiment and the identified model
//! ```
//! use loopstudio::{identify, relay_experiment, Experiment, IdentSettings, Plant, Relay, RelayExperiment};
//! let g = Plant::parse("exp(-0.5s)/((2s+1)(s+1))").unwrap();
//! let x = RelayExperiment { relay: Relay::from_amplitude(1.0, None, 0.0), integrator: false,
//!     duration: 40.0, dt: 0.01, noise_std: 0.0, seed: 1, load: None, sampled: false };
//! let rec = relay_experiment(&g, &x).unwrap();
//! let data = Experiment::from_columns(rec.t, rec.u, rec.y).unwrap();
//! let s = IdentSettings { order: Some(2), delay: None, q: 0, trim: false, integrator: false,
//!     bias_compensation: true, numerator: None };
//! let m = identify(&data, &s).unwrap();
//! assert!((m.plant.delay - 0.5).abs() < 1e-3);
//! ```
//!
//! ## A nonlinear process: steady states and local models
//! ```
//! use loopstudio::process::{operating_point, steady_states, Cstr};
//! let cstr = Cstr::set_a(); // METHODS 13.3
//! let ss = steady_states(&cstr, 0.0, 0.0, 8.0).unwrap();
//! assert_eq!(ss.len(), 3);
//! let mid = operating_point(&cstr, &ss[1]).unwrap();
//! assert!(!mid.stable && (mid.linearisation.static_gain.unwrap() + 1.3146).abs() < 1e-3);
//! ```
//!
//! ## A problem file run in memory
//! ```
//! let p = loopstudio::studio::problem::parse_problem("inline.toml", r#"
//! [meta]
//! name = "doc"
//! [plants]
//! expression = "exp(-s)/(s+1)"
//! [[tasks]]
//! kind = "tune"
//! rules = ["simc"]
//! "#).unwrap();
//! assert_eq!(p.cases.len(), 1);
//! ```

pub mod analysis;
pub mod controller;
pub mod design;
pub mod eval;
pub mod files;
pub mod ident;
pub mod limits;
pub mod model;
pub mod mpc;
pub mod nlcontrol;
pub mod numeric;
pub mod process;
pub mod report;
pub mod sim;
pub mod studio;

pub use analysis::{analyze_loop, analyze_plant, simulate, LoopAnalysis, PlantAnalysis};
pub use controller::sampled::{Control, DiscretePid};
pub use controller::{Controller, Pid, PidForm};
pub use design::rules::tune;
pub use design::{design, DesignOutcome, DesignSpec};
pub use ident::{identify, Experiment, IdentSettings, Identified};
pub use model::{Plant, Tf};
pub use process::{LinearProcess, Process};
pub use sim::engine::simulate_loop;
pub use sim::relay::{relay_experiment, Relay, RelayExperiment};
pub use sim::{SimSettings, StepInput};
