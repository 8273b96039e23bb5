//! `loopstudio mpc`: a receding-horizon controller (DMC, state-space MPC, successive
//! linearisation / QDMC) in closed loop on a plant expression or a process, through the
//! simulation engine.

use super::out::outln;
use super::MpcArgs;
use anyhow::{anyhow, Context, Result};
use loopstudio::controller::sampled::Control;
use loopstudio::mpc::control::Linearisation;
use loopstudio::mpc::{DisturbanceModel, Mpc, MpcSettings, ObserverKind, PredictionModel, Qdmc};
use loopstudio::process::manifold::equilibrium_at;
use loopstudio::process::{steady_state, LinearProcess, Process};
use loopstudio::sim::engine::{LoopSettings, Scenario, Schedule};
use loopstudio::sim::relay::Load;
use serde_json::json;
use std::process::ExitCode;
use std::sync::Arc;

/// `dmc` | `kalman[:qx=..,qd=..,rv=..,disturbance=auto|input|output]`.
fn parse_observer(spec: &str, noise: f64) -> Result<ObserverKind> {
    let (kind, rest) = spec.split_once(':').unwrap_or((spec, ""));
    match kind.trim() {
        "dmc" if rest.trim().is_empty() => Ok(ObserverKind::Dmc),
        "kalman" => {
            let rv0 = if noise > 0.0 { noise * noise } else { 1e-4 };
            let (mut qx, mut qd, mut rv, mut dist) = (1e-6, 1e-2, rv0, DisturbanceModel::Auto);
            for item in rest.split(',').map(str::trim).filter(|s| !s.is_empty()) {
                let (k, v) = item
                    .split_once('=')
                    .ok_or_else(|| anyhow!("--observer '{spec}': '{item}' is not KEY=VALUE"))?;
                if k.trim() == "disturbance" {
                    dist = match v.trim() {
                        "auto" => DisturbanceModel::Auto,
                        "input" => DisturbanceModel::Input,
                        "output" => DisturbanceModel::Output,
                        o => {
                            return Err(anyhow!(
                                "--observer '{spec}': disturbance '{o}' (auto | input | output)"
                            ))
                        }
                    };
                    continue;
                }
                let x: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| anyhow!("--observer '{spec}': {k} = '{v}' is not a number"))?;
                match k.trim() {
                    "qx" => qx = x,
                    "qd" => qd = x,
                    "rv" => rv = x,
                    o => {
                        return Err(anyhow!(
                            "--observer '{spec}': unknown key '{o}' (qx, qd, rv, disturbance)"
                        ))
                    }
                }
            }
            let o = ObserverKind::Kalman {
                qx,
                qd,
                rv,
                disturbance: dist,
            };
            o.validate()
                .map_err(|e| anyhow!("--observer '{spec}': {e}"))?;
            Ok(o)
        }
        _ => Err(anyhow!(
            "--observer '{spec}': expected dmc | kalman[:qx=..,qd=..,rv=..]"
        )),
    }
}

/// `T:R,T:R,...` (the set point R from time T on).
fn parse_setpoints(spec: &str) -> Result<Schedule> {
    let mut steps = Vec::new();
    for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (t, r) = item
            .split_once(':')
            .ok_or_else(|| anyhow!("--setpoints '{spec}': '{item}' is not T:R"))?;
        let num = |v: &str| -> Result<f64> {
            let x: f64 = v
                .trim()
                .parse()
                .map_err(|_| anyhow!("--setpoints '{spec}': '{v}' is not a number"))?;
            if !x.is_finite() {
                return Err(anyhow!("--setpoints '{spec}': '{v}' must be finite"));
            }
            Ok(x)
        };
        let (t, r) = (num(t)?, num(r)?);
        if steps.last().is_some_and(|&(tp, _): &(f64, f64)| t <= tp) {
            return Err(anyhow!("--setpoints '{spec}': times must increase"));
        }
        steps.push((t, r));
    }
    if steps.is_empty() {
        return Err(anyhow!("--setpoints '{spec}': no T:R pair"));
    }
    Ok(Schedule {
        steps,
        ramps: vec![],
        initial: 0.0,
    })
}

fn finite(flag: &str, v: f64) -> Result<f64> {
    if v.is_nan() {
        return Err(anyhow!("{flag} {v}: must be a number"));
    }
    Ok(v)
}

fn settings(a: &MpcArgs) -> Result<MpcSettings> {
    let mut s = MpcSettings::new(a.ts, a.prediction_horizon, a.control_horizon, a.move_weight);
    s.output_weight = a.output_weight;
    s.u_min = finite("--u-min", a.u_min.unwrap_or(f64::NEG_INFINITY))?;
    s.u_max = finite("--u-max", a.u_max.unwrap_or(f64::INFINITY))?;
    s.du_max = finite("--du-max", a.du_max.unwrap_or(f64::INFINITY))?;
    s.y_min = finite("--y-min", a.y_min.unwrap_or(f64::NEG_INFINITY))?;
    s.y_max = finite("--y-max", a.y_max.unwrap_or(f64::INFINITY))?;
    s.validate().map_err(|e| anyhow!("{e}"))?;
    Ok(s)
}

/// `Some(Nm)` for `step:NM`, `None` for `state-space`.
fn parse_model(spec: &str) -> Result<Option<usize>> {
    match spec.split_once(':') {
        _ if spec == "state-space" => Ok(None),
        Some(("step", n)) => {
            let nm: usize = n
                .trim()
                .parse()
                .map_err(|_| anyhow!("--model '{spec}': NM '{n}' is not a whole number"))?;
            if nm == 0 {
                return Err(anyhow!("--model '{spec}': NM must be >= 1"));
            }
            Ok(Some(nm))
        }
        _ => Err(anyhow!("--model '{spec}': expected step:NM | state-space")),
    }
}

/// The process, the controller and the operating point `(x0, u0, y0)`.
#[allow(clippy::type_complexity)]
fn build(
    a: &MpcArgs,
    s: &MpcSettings,
) -> Result<(Arc<dyn Process>, Ctl, Vec<f64>, f64, f64, String)> {
    let observer = parse_observer(&a.observer, a.noise)?;
    let model = parse_model(a.model.as_deref().unwrap_or("state-space"))?;
    if model.is_some() && !matches!(observer, ObserverKind::Dmc) {
        return Err(anyhow!(
            "--observer {}: a step-response model has no state to estimate (use --model state-space)",
            a.observer
        ));
    }
    if let Some(expr) = &a.plant {
        if a.at.is_some() || a.linearisation.is_some() {
            return Err(anyhow!("--at and --linearisation apply to --process only"));
        }
        let g = super::commands::parse_plant(expr)?;
        let p: Arc<dyn Process> =
            Arc::new(LinearProcess::new(&g).map_err(|e| anyhow!("--plant '{expr}': {e}"))?);
        let c = match model {
            Some(nm) => Mpc::dmc(&g, nm, s.clone()).map_err(|e| anyhow!("{e}"))?,
            None => Mpc::state_space(&g, observer, s.clone()).map_err(|e| anyhow!("{e}"))?,
        };
        let kind = if model.is_some() { "dmc" } else { "mpc" };
        return Ok((
            p,
            Ctl::Mpc(c),
            vec![0.0; g.tf.den.degree().unwrap_or(0)],
            0.0,
            0.0,
            kind.into(),
        ));
    }
    let file = a
        .process
        .as_deref()
        .ok_or_else(|| anyhow!("give --plant EXPR or --process FILE"))?;
    let (p, u_default, _, _) = super::process_cmd::bundled(file, &[])?;
    let p: Arc<dyn Process> = Arc::from(p);
    let (x0, u0) = match a.at {
        Some(y) => {
            let y = finite("--at", y)?;
            let guess = steady_state(p.as_ref(), u_default, &p.initial_guess())
                .map(|ss| ss.x)
                .unwrap_or_else(|_| p.initial_guess());
            equilibrium_at(p.as_ref(), y, &guess, u_default)
                .map_err(|e| anyhow!("--at {y}: {e}"))?
        }
        None => {
            let ss = steady_state(p.as_ref(), u_default, &p.initial_guess())
                .map_err(|e| anyhow!("{e}"))?;
            (ss.x, ss.u)
        }
    };
    let y0 = p.output(&x0);
    let lin = match a.linearisation.as_deref().unwrap_or("successive") {
        "fixed" => Linearisation::Fixed,
        "successive" => Linearisation::Successive,
        o => {
            return Err(anyhow!(
                "--linearisation '{o}': expected fixed | successive"
            ))
        }
    };
    let err = |e: loopstudio::mpc::MpcError| anyhow!("{e}");
    let (c, kind): (Ctl, &str) = match (model, lin) {
        (Some(nm), _) => {
            // the step response of the local model at the operating point
            let z =
                loopstudio::mpc::model::NonlinearModel::new(p.clone(), s.ts, 20).map_err(err)?;
            let mut zz = nalgebra::DVector::from_element(z.dim(), u0);
            zz.rows_mut(0, x0.len()).copy_from_slice(&x0);
            let m = z.linearise(&zz, u0).map_err(err)?;
            let sr = PredictionModel::StepResponse(m.step_response(nm));
            (
                Ctl::Mpc(Mpc::new(sr, ObserverKind::Dmc, s.clone(), vec![]).map_err(err)?),
                "dmc",
            )
        }
        (None, Linearisation::Fixed) => (
            Ctl::Mpc(
                Mpc::for_process(p.clone(), &x0, u0, lin, observer, s.clone(), 20).map_err(err)?,
            ),
            "mpc-fixed",
        ),
        (None, Linearisation::Successive) => (
            Ctl::Qdmc(Qdmc::new(p.clone(), &x0, u0, observer, s.clone(), 20).map_err(err)?),
            "qdmc",
        ),
    };
    Ok((p, c, x0, u0, y0, kind.into()))
}

/// The set-point and load schedules and the noise over `K` samples (`K - 1` periods).
fn scenario(a: &MpcArgs, s: &MpcSettings, y0: f64) -> Result<Scenario> {
    let setpoint = match (&a.setpoint, &a.setpoints) {
        (Some(_), Some(_)) => return Err(anyhow!("give --setpoint or --setpoints, not both")),
        (Some(r), None) => Schedule::constant(finite("--setpoint", *r)?),
        (None, Some(sp)) => {
            let mut sc = parse_setpoints(sp)?;
            sc.initial = y0;
            sc
        }
        (None, None) => Schedule::constant(if a.plant.is_some() { 1.0 } else { y0 }),
    };
    let load = match a.load.as_deref() {
        None => Schedule::constant(0.0),
        Some(l) => match Load::parse(l).map_err(|e| anyhow!("--load '{l}': {e}"))? {
            Load::Step { t, size } => Schedule::step(t, size, 0.0),
            Load::Ramp { t, slope } => Schedule {
                steps: vec![],
                ramps: vec![(t, slope)],
                initial: 0.0,
            },
            _ => {
                return Err(anyhow!(
                    "--load '{l}': mpc takes step:t=..,size=.. or ramp:t=..,slope=.."
                ))
            }
        },
    };
    Ok(Scenario {
        setpoint,
        load,
        noise_std: a.noise,
        seed: a.seed,
        duration: (a.steps.max(2) - 1) as f64 * s.ts,
    })
}

pub fn mpc_cmd(a: &MpcArgs) -> Result<ExitCode> {
    if a.plant.is_some() == a.process.is_some() {
        return Err(anyhow!(
            "give exactly one of --plant EXPR and --process FILE"
        ));
    }
    if a.steps == 0 {
        return Err(anyhow!("--steps 0: must be >= 1"));
    }
    let s = settings(a)?;
    if !(a.noise >= 0.0 && a.noise.is_finite()) {
        return Err(anyhow!("--noise {}: must be >= 0 and finite", a.noise));
    }
    let (p, mut c, x0, u0, y0, kind) = build(a, &s)?;
    let sc = scenario(a, &s, y0)?;
    let ls = LoopSettings {
        ts: s.ts,
        dt: s.ts / 20.0,
        x0: Some(x0),
        u0,
        ..Default::default()
    };
    let tr = loopstudio::simulate_loop(p.as_ref(), c.control(), &sc, &ls).context("simulation")?;
    let k = tr.t.len().min(a.steps);
    let (t, r, y, u) = (&tr.t[..k], &tr.r[..k], &tr.y[..k], &tr.u[..k]);
    let du: Vec<f64> = (0..k)
        .map(|i| u[i] - if i == 0 { u0 } else { u[i - 1] })
        .collect();
    let cost: f64 = (0..k)
        .map(|i| (r[i] - y[i]).powi(2) + s.move_weight * du[i].powi(2))
        .sum();
    let tol = |lim: f64| 1e-7 * (1.0 + lim.abs());
    let violations = (0..k)
        .filter(|&i| {
            u[i] > s.u_max + tol(s.u_max)
                || u[i] < s.u_min - tol(s.u_min)
                || du[i].abs() > s.du_max + tol(s.du_max)
                || y[i] > s.y_max + tol(s.y_max)
                || y[i] < s.y_min - tol(s.y_min)
        })
        .count();
    let m = c.mpc();
    let recs = &m.records()[..k.min(m.records().len())];
    let mut stats = loopstudio::numeric::qp::QpStats::default();
    for rec in recs {
        match rec.path {
            Some(path) => stats.record(path, rec.fallback, rec.solve_us, 0, &rec.status),
            // a held move (no QP solved): counted as a solve with its status, no path
            None => {
                stats.solves += 1;
                stats.fallbacks += usize::from(rec.fallback);
                *stats.statuses.entry(rec.status.clone()).or_insert(0) += 1;
            }
        }
    }
    let binding = recs.iter().any(|rec| rec.binding);
    let gain = m.unconstrained_gain_first_row().map(|g| g.to_vec());
    if let Some(path) = &a.csv {
        let mut out = String::from("t,r,y,u,du\n");
        for i in 0..k {
            out.push_str(&format!("{},{},{},{},{}\n", t[i], r[i], y[i], u[i], du[i]));
        }
        loopstudio::report::write_atomic(path, out.as_bytes())
            .with_context(|| format!("--csv '{}'", path.display()))?;
    }
    let code = if tr.diverged {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    };
    let v = json!({
        "controller": kind,
        "plant": a.plant,
        "process": a.process,
        "operating_point": {"u": u0, "y": y0},
        "first_move": du.first(),
        "unconstrained_gain_first_row": if binding { None } else { gain },
        "t": t, "r": r, "y": y, "u": u, "du": du,
        "cost": cost,
        "constraint_violations": violations,
        "diverged": tr.diverged,
        "qp": {
            "solves": stats.solves,
            "fallbacks": stats.fallbacks,
            "mean_solve_us": stats.mean_us(),
            "max_solve_us": stats.max_us,
            "statuses": stats.statuses,
            "clarabel_calls": stats.clarabel_calls,
            "shortcut_hits": stats.shortcut_hits(),
            "shortcut_unconstrained": stats.shortcut_unconstrained,
            "shortcut_active_set": stats.shortcut_active_set,
        },
    });
    if a.json {
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
        return Ok(code);
    }
    outln!(
        "controller  {} ({}), P = {}, M = {}, Ts = {}",
        kind,
        m.name(),
        s.prediction_horizon,
        s.control_horizon,
        s.ts
    )?;
    outln!("first move  {:.6}", du.first().copied().unwrap_or(f64::NAN))?;
    outln!(
        "cost        {:.6}  (sum of (r - y)^2 + lambda du^2 over {k} samples)",
        cost
    )?;
    outln!(
        "final       y = {:.6}, u = {:.6}, r = {:.6}",
        y[k - 1],
        u[k - 1],
        r[k - 1]
    )?;
    outln!("violations  {violations} samples")?;
    outln!(
        "QP          {} solves, {} fallbacks, mean {:.1} us, max {:.1} us",
        stats.solves,
        stats.fallbacks,
        stats.mean_us(),
        stats.max_us
    )?;
    if tr.diverged {
        outln!(
            "diverged    the process state left the finite numbers at t = {}",
            t[k - 1]
        )?;
    }
    Ok(code)
}

/// The controller, concrete so that its log can be read after the run.
enum Ctl {
    Mpc(Mpc),
    Qdmc(Qdmc),
}

impl Ctl {
    fn mpc(&self) -> &Mpc {
        match self {
            Ctl::Mpc(m) => m,
            Ctl::Qdmc(q) => q.inner(),
        }
    }
    fn control(&mut self) -> &mut dyn Control {
        match self {
            Ctl::Mpc(m) => m,
            Ctl::Qdmc(q) => q,
        }
    }
}
