//! The result of a design: its status, the controller, the objective, every constraint as
//! reported by the independent analysis, the method's own figures ([`MethodDetails`]) and the
//! solver's counts; and the errors of malformed design problems.

use super::problem::{Constraint, ProblemError};
use crate::analysis::LoopAnalysis;
use crate::controller::{Controller, FormParams, Pid, PidForm};
use crate::sim::SimResult;
use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};
use std::time::Instant;

/// Outcome status.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DesignStatus {
    Converged,
    Infeasible,
    /// The iteration limit or the work budget ran out; the best point so far is returned.
    MaxIterations,
}

impl DesignStatus {
    pub fn name(&self) -> &'static str {
        match self {
            DesignStatus::Converged => "converged",
            DesignStatus::Infeasible => "infeasible",
            DesignStatus::MaxIterations => "max_iterations",
        }
    }
}

/// A constraint as reported: its value from the independent analysis path.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ConstraintReport {
    pub name: String,
    pub bound: f64,
    pub value: Option<f64>,
    pub satisfied: bool,
    /// Within 1 % of its bound at the solution.
    pub active: bool,
}

impl ConstraintReport {
    /// The report of a constraint that could not be evaluated (no controller).
    pub fn unevaluated(c: &Constraint) -> ConstraintReport {
        ConstraintReport {
            name: c.to_string(),
            bound: c.bound,
            value: None,
            satisfied: false,
            active: false,
        }
    }
}

/// PID parameters as reported.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PidReport {
    pub kc: f64,
    pub ti: f64,
    pub td: f64,
    pub n: f64,
    pub b: f64,
    pub c: f64,
    pub form: PidForm,
}

impl PidReport {
    /// The parameters of `p` in `form` (the ideal form where `form` cannot express it).
    pub fn of(p: &Pid, form: PidForm) -> PidReport {
        let f: FormParams = p
            .in_form(form)
            .or_else(|_| p.in_form(PidForm::Ideal))
            .unwrap_or(FormParams {
                form,
                kc: p.kp,
                ti: f64::INFINITY,
                td: 0.0,
                n: f64::INFINITY,
            });
        PidReport {
            kc: f.kc,
            ti: f.ti,
            td: f.td,
            n: f.n,
            b: p.b,
            c: p.c,
            form: f.form,
        }
    }
}

/// The parameters of `p` in `form`, as reported (see [`PidReport::of`]).
pub fn pid_report(p: &Pid, form: PidForm) -> PidReport {
    PidReport::of(p, form)
}

/// The figures only one method has.
///
/// Serialised flattened into the outcome as the keys `lambda`, `alpha` and `prefilter_beta`
/// (null where the method has none), the layout of `design --json`.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum MethodDetails {
    /// No method-specific figures: the optimal and weighted-ISE designs, and designs that ended
    /// without a candidate.
    #[default]
    Plain,
    /// The desired-response (robust) design.
    Robust {
        /// The closed-loop time constant chosen by the search.
        lambda: f64,
        /// The desired-response parameter from the internal-stability conditions.
        alpha: f64,
        /// The set-point prefilter weight, when an overshoot bound asked for one.
        prefilter_beta: Option<f64>,
    },
}

impl MethodDetails {
    pub fn lambda(&self) -> Option<f64> {
        match self {
            MethodDetails::Robust { lambda, .. } => Some(*lambda),
            MethodDetails::Plain => None,
        }
    }
    pub fn alpha(&self) -> Option<f64> {
        match self {
            MethodDetails::Robust { alpha, .. } => Some(*alpha),
            MethodDetails::Plain => None,
        }
    }
    pub fn prefilter_beta(&self) -> Option<f64> {
        match self {
            MethodDetails::Robust { prefilter_beta, .. } => *prefilter_beta,
            MethodDetails::Plain => None,
        }
    }
}

impl Serialize for MethodDetails {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(3))?;
        m.serialize_entry("lambda", &self.lambda())?;
        m.serialize_entry("alpha", &self.alpha())?;
        m.serialize_entry("prefilter_beta", &self.prefilter_beta())?;
        m.end()
    }
}

/// The result of a design, re-evaluated by the independent paths.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DesignOutcome {
    pub status: DesignStatus,
    pub reason: Option<String>,
    #[serde(skip)]
    pub controller: Option<Controller>,
    pub pid: Option<PidReport>,
    /// The objective recomputed by simulation.
    pub objective: Option<f64>,
    /// The optimiser's own value of the objective: the Parseval ISE of the optimal designs, the
    /// screening simulation of the robust design's lambda search.
    pub objective_optimiser: Option<f64>,
    pub constraints: Vec<ConstraintReport>,
    #[serde(skip)]
    pub analysis: Option<LoopAnalysis>,
    #[serde(skip)]
    pub load: Option<SimResult>,
    #[serde(skip)]
    pub setpoint: Option<SimResult>,
    pub iterations: usize,
    pub evaluations: usize,
    pub solve_time_s: f64,
    /// The method's own figures (robust: `lambda`, `alpha`, `prefilter_beta`).
    #[serde(flatten)]
    pub details: MethodDetails,
}

impl DesignOutcome {
    /// An infeasible outcome without a controller.
    pub fn failed(
        constraints: &[Constraint],
        why: &str,
        evaluations: usize,
        t0: Instant,
    ) -> DesignOutcome {
        DesignOutcome {
            status: DesignStatus::Infeasible,
            reason: Some(why.into()),
            controller: None,
            pid: None,
            objective: None,
            objective_optimiser: None,
            constraints: constraints
                .iter()
                .map(ConstraintReport::unevaluated)
                .collect(),
            analysis: None,
            load: None,
            setpoint: None,
            iterations: 0,
            evaluations,
            solve_time_s: t0.elapsed().as_secs_f64(),
            details: MethodDetails::Plain,
        }
    }
}

/// Errors of malformed design problems (infeasibility is an outcome, see [`DesignStatus`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DesignError {
    /// The spec asks for something the method cannot do (a structure, a filter, an objective).
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// The plant's design grid would be too large.
    #[error(transparent)]
    Grid(#[from] super::fast::GridTooLarge),
}
