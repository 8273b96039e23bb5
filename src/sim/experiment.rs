//! Identification experiments on any [`Process`] (linear or nonlinear) around an operating
//! point, with the relay or the signed-square element of METHODS 11.2, on the one engine of
//! [`super::engine`].
//!
//! Conventions: the operating point `(x_e, u_e, y_e)` is a steady state of the process; the
//! element acts on `e = y_e - y_m` (set point at the operating point) and its output is added to
//! `u_e`; the record holds deviation variables `u - u_e` and `y_m - y_e`, `y_m` the measured
//! (delayed, noisy) output. The relay switches at the located instant (exact event location,
//! see the engine) unless it is sampled; the square element is sampled at the record's period
//! and held. A state that leaves the finite numbers, or an output deviation beyond
//! [`DIVERGENCE_LIMIT`], ends the run as the outcome [`ExperimentOutcome::Diverged`].

use super::engine::{simulate_loop, LoopSettings, Scenario, Schedule};
use super::relay::{Load, Relay};
use crate::controller::sampled::{Control, RelayControl, SquareElement};
use crate::process::Process;
use serde::Serialize;

/// Output deviation (in units of `y`) beyond which an experiment counts as diverged.
pub const DIVERGENCE_LIMIT: f64 = 1e8;

/// The nonlinear element of the experiment, in deviation variables.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Element {
    /// A relay `u = u_e + high` while `e > hysteresis`, `u_e + low` while `e < -hysteresis`.
    Relay { relay: Relay, sampled: bool },
    /// `u = u_e + bias + kq e|e|`, `|u - u_e - bias| <= umax`; `bias + kick` for `t < kick_time`.
    Square {
        kq: f64,
        bias: f64,
        umax: f64,
        kick: f64,
        kick_time: f64,
    },
}

/// An experiment's settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ProcessExperiment {
    pub element: Element,
    pub duration: f64,
    /// Record (and square-element) sampling period.
    pub dt: f64,
    /// Integration step of a nonlinear process (at most `dt`; METHODS 13.3 uses 1e-3).
    pub step: f64,
    pub noise_std: f64,
    pub seed: u64,
    /// A step or ramp load at the process input (deviation units of `u`).
    pub load: Option<Load>,
}

/// The operating point the experiment starts from.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OperatingPoint {
    pub x: Vec<f64>,
    pub u: f64,
    pub y: f64,
}

/// A record in deviation variables.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ExperimentRecord {
    pub t: Vec<f64>,
    pub u: Vec<f64>,
    pub y: Vec<f64>,
    /// `(t, new u deviation)` of every relay switch located between samples.
    pub switches: Vec<(f64, f64)>,
    /// Samples where the square element saturated.
    pub saturated: usize,
}

/// The outcome of an experiment.
#[derive(Clone, Debug, PartialEq)]
pub enum ExperimentOutcome {
    Record(ExperimentRecord),
    /// The loop ran away; the record up to `t`.
    Diverged {
        t: f64,
        record: ExperimentRecord,
    },
}

/// Errors of the set-up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ExperimentError {
    #[error("{field} = {value} is invalid: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("a lag load is available on plant experiments only (give step or ramp)")]
    LagLoad,
    #[error("the operating point has {given} states, the process {expected}")]
    StateLength { given: usize, expected: usize },
    #[error(transparent)]
    Engine(#[from] super::engine::EngineError),
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    reason: &'static str,
) -> Result<(), ExperimentError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ExperimentError::Invalid {
            field,
            value,
            reason,
        })
    }
}

/// Run the experiment of `x` on `p` from the operating point `op`.
pub fn process_experiment(
    p: &dyn Process,
    op: &OperatingPoint,
    x: &ProcessExperiment,
) -> Result<ExperimentOutcome, ExperimentError> {
    if op.x.len() != p.states() {
        return Err(ExperimentError::StateLength {
            given: op.x.len(),
            expected: p.states(),
        });
    }
    check("duration", x.duration, x.duration > 0.0, "must be > 0")?;
    check("dt", x.dt, x.dt > 0.0, "must be > 0")?;
    check("step", x.step, x.step > 0.0, "must be > 0")?;
    check("noise", x.noise_std, x.noise_std >= 0.0, "must be >= 0")?;
    for (f, v) in [("u_e", op.u), ("y_e", op.y)] {
        check(f, v, true, "must be finite")?;
    }
    let mut control: Box<dyn Control> = match &x.element {
        Element::Relay { relay, sampled } => {
            check(
                "relay high",
                relay.high,
                relay.high > relay.low,
                "must exceed low",
            )?;
            check("relay low", relay.low, true, "must be finite")?;
            check(
                "hysteresis",
                relay.hysteresis,
                relay.hysteresis >= 0.0,
                "must be >= 0",
            )?;
            Box::new(RelayControl::new(
                op.u + relay.high,
                op.u + relay.low,
                relay.hysteresis,
                *sampled,
            ))
        }
        Element::Square {
            kq,
            bias,
            umax,
            kick,
            kick_time,
        } => {
            check("kq", *kq, *kq > 0.0, "must be > 0")?;
            check("umax", *umax, *umax > 0.0, "must be > 0")?;
            check("bias", *bias, true, "must be finite")?;
            check("kick", *kick, true, "must be finite")?;
            check("kick_time", *kick_time, *kick_time >= 0.0, "must be >= 0")?;
            Box::new(SquareElement {
                kq: *kq,
                delta: op.u + bias,
                umax: *umax,
                kick: *kick,
                kick_time: *kick_time,
            })
        }
    };
    let load = match x.load {
        None => Schedule::constant(0.0),
        Some(Load::Step { t, size }) => Schedule::step(t, size, 0.0),
        Some(Load::Ramp { t, slope }) => Schedule {
            ramps: vec![(t, slope)],
            ..Default::default()
        },
        Some(Load::Lag { .. }) => return Err(ExperimentError::LagLoad),
    };
    let scenario = Scenario {
        setpoint: Schedule::constant(op.y),
        load,
        noise_std: x.noise_std,
        seed: x.seed,
        duration: x.duration,
    };
    // integration steps that divide the record period
    let sub = (x.dt / x.step.min(x.dt)).ceil().max(1.0);
    let settings = LoopSettings {
        ts: x.dt,
        dt: x.dt / sub,
        x0: Some(op.x.clone()),
        u0: match &x.element {
            Element::Relay { relay, .. } => op.u + relay.high,
            Element::Square { bias, kick, .. } => op.u + bias + kick,
        },
        force_rk4: false,
        divergence_limit: DIVERGENCE_LIMIT + op.y.abs(),
    };
    let tr = simulate_loop(p, control.as_mut(), &scenario, &settings)?;
    let record = ExperimentRecord {
        u: tr.u.iter().map(|u| u - op.u).collect(),
        y: tr.y.iter().map(|y| y - op.y).collect(),
        t: tr.t,
        switches: tr.events.iter().map(|&(t, u)| (t, u - op.u)).collect(),
        saturated: tr.saturated,
    };
    Ok(if tr.diverged {
        ExperimentOutcome::Diverged {
            t: record.t.last().copied().unwrap_or(0.0),
            record,
        }
    } else {
        ExperimentOutcome::Record(record)
    })
}
