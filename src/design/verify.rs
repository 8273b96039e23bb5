//! The independent check of a designed controller: the adaptive loop analysis for the
//! constraints and the time-domain simulation for the objective (the optimisers use the fast
//! fixed-grid evaluator; this path shares nothing with it).

use super::outcome::ConstraintReport;
use super::problem::{Criterion, Disturbance, Objective, Quantity};
use super::spec::DesignSpec;
use crate::analysis::simulate;
use crate::analysis::{analyze_loop, LoopAnalysis, StepInput};
use crate::controller::Controller;
use crate::model::Plant;
use crate::sim::{simulate_with_verdict, SimResult, SimSettings};

/// Where the error integral of a criterion comes from.
fn sim_criterion(r: &SimResult, c: Criterion) -> Option<f64> {
    match c {
        Criterion::Ise => r.ise,
        Criterion::Iae => r.iae,
        Criterion::Itae => r.itae,
        Criterion::Tise(_) => r.tise,
    }
}

fn sim_settings(c: Criterion) -> SimSettings {
    SimSettings {
        tise_power: if let Criterion::Tise(k) = c { k } else { 0 },
        ..Default::default()
    }
}

/// The objective by simulation (the independent path), with the simulations made.
pub fn objective_by_simulation(
    c: &Controller,
    g: &Plant,
    o: &Objective,
) -> (Option<f64>, Option<SimResult>, Option<SimResult>) {
    let s = sim_settings(o.criterion);
    let load = simulate(c, g, StepInput::Load, &s).ok();
    let sp = simulate(c, g, StepInput::Setpoint, &s).ok();
    (objective_of(o, load.as_ref(), sp.as_ref()), load, sp)
}

/// Combine the simulated error integrals as the objective asks.
fn objective_of(o: &Objective, load: Option<&SimResult>, sp: Option<&SimResult>) -> Option<f64> {
    let jl = load.and_then(|r| sim_criterion(r, o.criterion));
    let js = sp.and_then(|r| sim_criterion(r, o.criterion));
    match o.disturbance {
        Disturbance::Load => jl,
        Disturbance::Setpoint => js,
        Disturbance::Both { load_weight } => match (jl, js) {
            (Some(a), Some(b)) => Some(b + load_weight * a),
            _ => None,
        },
    }
}

/// The objective by simulation of only the steps it needs (plus the set-point step when
/// `setpoint_too`), for the inner loops of a search. `stable`: the loop's closed-loop verdict
/// when the caller has it already (the Nyquist count is not repeated), else `None`.
/// `screening`: coarser simulations ([`SimSettings::screening`], about 3e-4 relative), for
/// ranking candidates only.
pub fn objective_lean(
    c: &Controller,
    g: &Plant,
    o: &Objective,
    setpoint_too: bool,
    stable: Option<bool>,
    screening: bool,
) -> (Option<f64>, Option<SimResult>) {
    let s = SimSettings {
        screening,
        ..sim_settings(o.criterion)
    };
    let need_load = o.disturbance != Disturbance::Setpoint;
    let need_sp = setpoint_too || o.disturbance != Disturbance::Load;
    let run = |input: StepInput| match stable {
        Some(v) => simulate_with_verdict(c, g, input, &s, v).ok(),
        None => simulate(c, g, input, &s).ok(),
    };
    let load = if need_load {
        run(StepInput::Load)
    } else {
        None
    };
    let sp = if need_sp {
        run(StepInput::Setpoint)
    } else {
        None
    };
    (objective_of(o, load.as_ref(), sp.as_ref()), sp)
}

/// Value of a constrained quantity from the analysis (and the set-point simulation).
pub fn quantity_value(q: Quantity, a: &LoopAnalysis, setpoint: Option<&SimResult>) -> Option<f64> {
    match q {
        Quantity::Gm => a.gain_margin_upper,
        Quantity::Gml => a.gain_margin_lower,
        Quantity::Pm => a.phase_margin_min_deg,
        Quantity::Ms => a.ms,
        Quantity::Mt => a.mt,
        Quantity::Rho => Some(a.robustness_index),
        Quantity::Dm => a.delay_margin,
        Quantity::Overshoot => setpoint.and_then(|s| s.overshoot),
    }
}

/// What the independent check of a controller found.
#[derive(Clone, Debug, PartialEq)]
pub struct Verification {
    /// The loop is stable and every constraint holds (within 0.1 % of its bound).
    pub feasible: bool,
    /// Every constraint with its value (empty when the loop is unstable or the analysis failed).
    pub constraints: Vec<ConstraintReport>,
    pub analysis: Option<LoopAnalysis>,
    /// The objective by simulation.
    pub objective: Option<f64>,
    pub load: Option<SimResult>,
    pub setpoint: Option<SimResult>,
    /// Why the controller is not feasible: the failed analysis, the unstable loop or the most
    /// violated constraint.
    pub reason: Option<String>,
}

impl Verification {
    fn failed(analysis: Option<LoopAnalysis>, reason: String) -> Verification {
        Verification {
            feasible: false,
            constraints: vec![],
            analysis,
            objective: None,
            load: None,
            setpoint: None,
            reason: Some(reason),
        }
    }
}

/// Verify a controller independently: the analysis, the objective and every constraint.
pub fn verify(c: &Controller, g: &Plant, spec: &DesignSpec) -> Verification {
    let a = match analyze_loop(c, g) {
        Ok(a) => a,
        Err(e) => return Verification::failed(None, format!("the analysis failed: {e}")),
    };
    if !a.closed_loop_stable {
        return Verification::failed(Some(a), "the closed loop is unstable".into());
    }
    let (j, load, sp) = objective_by_simulation(c, g, &spec.objective);
    let mut ok = true;
    let mut reports = Vec::new();
    let mut worst: Option<(f64, String)> = None;
    for con in &spec.constraints {
        let v = quantity_value(con.quantity, &a, sp.as_ref());
        let viol = match (con.quantity, v) {
            // an unstable loop has no lower margin to speak of; a stable plant has none: fine
            (_, None) => -1.0,
            _ => con.violation(v),
        };
        let satisfied = viol <= 1e-3;
        ok &= satisfied;
        if !satisfied && worst.as_ref().is_none_or(|w| viol > w.0) {
            worst = Some((
                viol,
                format!(
                    "{con} not met: {} = {}",
                    con.quantity.name(),
                    v.map_or("none".into(), |x| format!("{x:.6}"))
                ),
            ));
        }
        reports.push(ConstraintReport {
            name: con.to_string(),
            bound: con.bound,
            value: v,
            satisfied,
            active: viol.abs() <= 1e-2,
        });
    }
    Verification {
        feasible: ok,
        constraints: reports,
        analysis: Some(a),
        objective: j,
        load,
        setpoint: sp,
        reason: worst.map(|w| w.1),
    }
}
