//! Evaluation of one case: every task's controllers, each measured the same way (the analysis
//! of the loop, the unit load and set-point steps), into flat rows that every report sink reads.

use super::task::{Case, Task};
use crate::analysis::{analyze_loop, analyze_plant};
use crate::controller::{Controller, PidForm};
use crate::design::optimal::{design, DesignStatus};
use crate::design::rules::{tune, TuneOutcome};
use crate::model::Plant;
use crate::sim::{simulate_load_and_setpoint, simulate_with_verdict, SimSettings, StepInput};
use serde::{Deserialize, Serialize};

/// One row: a controller on a case (or the plant alone), with every metric.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub task: String,
    pub label: String,
    /// ok | not-applicable | infeasible | unstable | error
    pub status: String,
    pub reason: Option<String>,
    pub controller_spec: Option<String>,
    pub kc: Option<f64>,
    pub ti: Option<f64>,
    pub td: Option<f64>,
    pub n: Option<f64>,
    pub b: Option<f64>,
    pub c: Option<f64>,
    pub stable: Option<bool>,
    pub gm_upper: Option<f64>,
    pub gm_lower: Option<f64>,
    pub pm_deg: Option<f64>,
    pub dm: Option<f64>,
    pub ms: Option<f64>,
    pub mt: Option<f64>,
    pub rho: Option<f64>,
    pub iae_load: Option<f64>,
    pub ise_load: Option<f64>,
    pub itae_load: Option<f64>,
    pub iae_setpoint: Option<f64>,
    pub ise_setpoint: Option<f64>,
    pub overshoot: Option<f64>,
    pub settling_time_setpoint: Option<f64>,
    /// Design rows: the objective and whether every constraint holds.
    pub objective: Option<f64>,
    pub constraints_ok: Option<bool>,
    /// Plant rows: the ultimate point and the stabilising proportional-gain interval.
    pub ultimate_gain: Option<f64>,
    pub ultimate_frequency: Option<f64>,
    pub kp_min: Option<f64>,
    pub kp_max: Option<f64>,
    /// Identify rows: the identified model and its accuracy.
    pub model: Option<String>,
    pub fit_loss: Option<f64>,
    pub relay_period: Option<f64>,
    pub relay_amplitude: Option<f64>,
    pub relay_ultimate_gain: Option<f64>,
    pub relay_static_gain: Option<f64>,
    /// Largest relative error of the model's frequency response on [0, w180] of the true plant.
    pub freq_error: Option<f64>,
    /// The same for the describing-function FOPDT (ATV).
    pub atv_model: Option<String>,
    pub atv_freq_error: Option<f64>,
    /// Identify rows: relative parameter errors `(estimate - true)/true` of the model and of the
    /// ATV FOPDT: the static gain K (the velocity gain for integrating plants), the sum of lags
    /// T = a_(k+1)/a_k (A = s^k (a_k + a_(k+1) s + ..)) and the delay theta.
    pub k_error: Option<f64>,
    pub t_error: Option<f64>,
    pub theta_error: Option<f64>,
    pub atv_k_error: Option<f64>,
    pub atv_t_error: Option<f64>,
    pub atv_theta_error: Option<f64>,
    /// Identify rows, the validation (METHODS 12.1): the predicted limit cycle against the
    /// measured one (relative errors, within 2 %), the residual NRMS (data used, held out), the
    /// supported frequency range and the largest 95 % band semi-axis relative to |G(jw)|.
    pub cycle_amplitude_error: Option<f64>,
    pub cycle_period_error: Option<f64>,
    pub cycle_ok: Option<bool>,
    pub residual_nrms: Option<f64>,
    pub residual_held_out: Option<f64>,
    pub support_low: Option<f64>,
    pub support_high: Option<f64>,
    pub band_relative: Option<f64>,
    pub validation_note: Option<String>,
    /// The response `(t, y)` to the unit load step, about 32 points at 4 significant digits,
    /// for the small-multiples chart (kept where the report draws it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub load_response: Option<Vec<(f64, f64)>>,
}

impl Row {
    /// A row counts as failed for the exit code and is marked in every output.
    pub fn failed(&self) -> bool {
        matches!(self.status.as_str(), "infeasible" | "unstable" | "error")
            || self.constraints_ok == Some(false)
    }
}

/// The result of a case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaseResult {
    pub index: usize,
    pub id: String,
    pub expression: String,
    pub params: Vec<(String, f64)>,
    /// Task-setting sweep values (axis name, value).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub settings: Vec<(String, super::task::SettingValue)>,
    /// The plant's part of the case id.
    #[serde(default)]
    pub plant_id: String,
    pub rows: Vec<Row>,
    /// The low-order model that normalised tuning tables divide by (cases with controllers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub norm: Option<NormModel>,
}

impl CaseResult {
    /// The result of case `index` with its rows.
    pub fn new(index: usize, case: &Case, rows: Vec<Row>, norm: Option<NormModel>) -> CaseResult {
        CaseResult {
            index,
            id: case.id.clone(),
            expression: case.expression.clone(),
            params: case.params.clone(),
            settings: case.settings.clone(),
            plant_id: case.plant_id.clone(),
            rows,
            norm,
        }
    }
}

/// Kinds of [`NormModel`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NormKind {
    /// `K exp(-theta s)/(tau s + 1)`
    Fopdt,
    /// `K exp(-theta s)/s` (K the velocity gain; no tau)
    Integrating,
    /// `K exp(-theta s)/(tau s - 1)`
    UnstableFopdt,
}

/// The gain, time constant and delay of a case's plant as the tuning rules see it: exact when
/// the plant has that form, else Skogestad's half rule (or the rules' FOPDT fit to the static
/// gain and the ultimate point).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormModel {
    pub kind: NormKind,
    pub k: f64,
    pub tau: Option<f64>,
    pub theta: f64,
    /// `exact`, `half-rule`, or the fit's name.
    pub method: String,
}

/// The [`NormModel`] of a plant, where it has one.
pub fn norm_model(g: &Plant) -> Option<NormModel> {
    use crate::model::reduce::ReducedKind;
    let r = match crate::design::rules::fopdt_model(g) {
        Ok(r) => r,
        Err(_) => crate::model::reduce::as_unstable_fopdt(g)?,
    };
    let (kind, tau) = match r.kind {
        ReducedKind::Fopdt => (NormKind::Fopdt, Some(r.tau1)),
        ReducedKind::Ipdt => (NormKind::Integrating, None),
        ReducedKind::UnstableFopdt => (NormKind::UnstableFopdt, Some(r.tau1)),
        _ => return None,
    };
    let ok = r.gain.is_finite() && r.theta.is_finite() && tau.is_none_or(|t| t > 0.0);
    ok.then(|| NormModel {
        kind,
        k: r.gain,
        tau,
        theta: r.theta,
        method: r.method.clone(),
    })
}

/// About `n` points of `(t, y)`, evenly spaced in time (the samples nearest after each of
/// `n` even instants: the step of a trace may double), at 4 significant digits, the last included.
fn thin(t: &[f64], y: &[f64], n: usize) -> Vec<(f64, f64)> {
    let r4 = |x: f64| format!("{x:.3e}").parse().unwrap_or(x);
    let (Some(&t0), Some(&t1)) = (t.first(), t.last()) else {
        return Vec::new();
    };
    let mut v = Vec::with_capacity(n + 1);
    let mut k = 0;
    for j in 0..n {
        let target = t0 + (t1 - t0) * j as f64 / n as f64;
        while k + 1 < t.len() && t[k] < target {
            k += 1;
        }
        if v.last().is_none_or(|&(_, _, i)| i != k) {
            v.push((r4(t[k]), r4(y[k]), k));
        }
    }
    let last = t.len() - 1;
    if v.last().is_none_or(|&(_, _, i)| i != last) {
        v.push((r4(t[last]), r4(y[last]), last));
    }
    v.into_iter().map(|(a, b, _)| (a, b)).collect()
}

fn finite(x: f64) -> Option<f64> {
    if x.is_finite() {
        Some(x)
    } else {
        None
    }
}

/// Measure a controller on the case's plant (`responses`: also keep the load response).
pub fn measure(case: &Case, c: &Controller, row: &mut Row, responses: bool) {
    row.controller_spec = Some(c.to_spec());
    if let Controller::Pid(p) = c {
        if let Ok(f) = p.in_form(PidForm::Ideal) {
            row.kc = Some(f.kc);
            row.ti = finite(f.ti);
            row.td = Some(f.td);
            row.n = finite(f.n);
            row.b = Some(p.b);
            row.c = Some(p.c);
        }
    }
    match analyze_loop(c, &case.plant) {
        Ok(a) => {
            row.stable = Some(a.closed_loop_stable);
            row.gm_upper = a.gain_margin_upper;
            row.gm_lower = a.gain_margin_lower;
            row.pm_deg = a.phase_margin_deg;
            row.dm = a.delay_margin;
            row.ms = a.ms;
            row.mt = a.mt;
            row.rho = Some(a.robustness_index);
            if !a.closed_loop_stable {
                if row.status == "ok" {
                    row.status = "unstable".into();
                    row.reason = Some("the closed loop is unstable".into());
                }
                return;
            }
        }
        Err(e) => {
            row.status = "error".into();
            row.reason = Some(e.to_string());
            return;
        }
    }
    // the loop is stable (the analysis' Nyquist verdict, returned on above otherwise)
    let rec = SimSettings {
        record: responses,
        ..Default::default()
    };
    // one run gives both where it can: y_r = C_r y_d (see `simulate_load_and_setpoint`); where
    // that fails, each step on its own, so the one that can be simulated is still reported
    let (load, setpoint) = match simulate_load_and_setpoint(c, &case.plant, &rec, true) {
        Ok((l, r)) => (Some(l), Some(r)),
        Err(_) => (
            simulate_with_verdict(c, &case.plant, StepInput::Load, &rec, true).ok(),
            simulate_with_verdict(
                c,
                &case.plant,
                StepInput::Setpoint,
                &Default::default(),
                true,
            )
            .ok(),
        ),
    };
    if let Some(l) = load {
        row.iae_load = l.iae;
        row.ise_load = l.ise;
        row.itae_load = l.itae;
        row.load_response = l.trace.map(|tr| thin(&tr.t, &tr.y, 32));
    }
    if let Some(r) = setpoint {
        row.iae_setpoint = r.iae;
        row.ise_setpoint = r.ise;
        row.overshoot = r.overshoot;
        row.settling_time_setpoint = r.settling_time;
    }
}

/// Every controller of the case with its label, for the charts.
pub fn case_controllers(case: &Case, rows: &[Row]) -> Vec<(String, Controller)> {
    rows.iter()
        .filter_map(|r| {
            let spec = r.controller_spec.as_ref()?;
            if r.status != "ok" && r.status != "infeasible" {
                return None;
            }
            let _ = case;
            Controller::parse(spec).ok().map(|c| (r.label.clone(), c))
        })
        .collect()
}

/// Evaluate all tasks on one case.
pub fn evaluate_case(index: usize, case: &Case, tasks: &[Task]) -> CaseResult {
    evaluate_case_with(index, case, tasks, true)
}

/// [`evaluate_case`]; `responses`: keep each controller row's load response (32 points, for the
/// small-multiples chart). Without it the load step is simulated without a recorded trace,
/// which lets the simulation lengthen its step once the response is smooth.
pub fn evaluate_case_with(
    index: usize,
    case: &Case,
    tasks: &[Task],
    responses: bool,
) -> CaseResult {
    let mut rows = Vec::new();
    for task in tasks {
        if let Task::Only { cases, .. } = task {
            if !cases.iter().any(|p| super::task::id_matches(p, &case.id)) {
                continue;
            }
        }
        let task = task.inner();
        match task {
            Task::Analyze { controllers } => {
                let mut row = Row {
                    task: "analyze".into(),
                    label: "plant".into(),
                    status: "ok".into(),
                    ..Default::default()
                };
                match analyze_plant(&case.plant) {
                    Ok(a) => {
                        row.ultimate_gain = a.ultimate_gain;
                        row.ultimate_frequency = a.ultimate_frequency;
                        if let Some([lo, hi]) = a.stabilising_gain_interval {
                            row.kp_min = Some(lo);
                            row.kp_max = finite(hi);
                        } else {
                            row.reason = Some("not stabilisable by proportional control".into());
                        }
                    }
                    Err(e) => {
                        row.status = "error".into();
                        row.reason = Some(e.to_string());
                    }
                }
                rows.push(row);
                for (label, c) in controllers {
                    let mut row = Row {
                        task: "analyze".into(),
                        label: label.clone(),
                        status: "ok".into(),
                        ..Default::default()
                    };
                    measure(case, c, &mut row, responses);
                    rows.push(row);
                }
            }
            Task::Identify(it) => rows.push(identify_row(case, it)),
            Task::Only { .. } => unreachable!("inner() sees through case filters"),
            Task::Simulate { controllers } => {
                for (label, c) in controllers {
                    let mut row = Row {
                        task: "simulate".into(),
                        label: label.clone(),
                        status: "ok".into(),
                        ..Default::default()
                    };
                    measure(case, c, &mut row, responses);
                    rows.push(row);
                }
            }
            Task::Tune { rules, options } => {
                for rule in rules {
                    let mut row = Row {
                        task: "tune".into(),
                        label: rule.as_str().into(),
                        status: "ok".into(),
                        ..Default::default()
                    };
                    match tune(&case.plant, *rule, options) {
                        Ok(TuneOutcome::Tuned(t)) => {
                            measure(case, &Controller::Pid(t.pid.clone()), &mut row, responses)
                        }
                        Ok(TuneOutcome::NotApplicable { reason, .. }) => {
                            row.status = "not-applicable".into();
                            row.reason = Some(reason);
                        }
                        Err(e) => {
                            row.status = "error".into();
                            row.reason = Some(e.to_string());
                        }
                    }
                    rows.push(row);
                }
            }
            Task::Design { label, spec } => {
                let mut row = Row {
                    task: "design".into(),
                    label: label.clone(),
                    status: "ok".into(),
                    ..Default::default()
                };
                match design(&case.plant, spec) {
                    Ok(out) => {
                        if out.status != DesignStatus::Converged {
                            row.status = out.status.name().into();
                            row.reason = out.reason.clone();
                        }
                        row.objective = out.objective;
                        row.constraints_ok = Some(out.constraints.iter().all(|c| c.satisfied));
                        if let Some(c) = &out.controller {
                            measure(case, c, &mut row, responses);
                        }
                        if let Some(p) = &out.pid {
                            row.kc = Some(p.kc);
                            row.ti = finite(p.ti);
                            row.td = Some(p.td);
                        }
                    }
                    Err(e) => {
                        row.status = "error".into();
                        row.reason = Some(e.to_string());
                    }
                }
                rows.push(row);
            }
        }
    }
    let norm = if rows.iter().any(|r| r.kc.is_some()) {
        norm_model(&case.plant)
    } else {
        None
    };
    CaseResult::new(index, case, rows, norm)
}

/// A relay test whose samples exceed the limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the relay test of {duration} s at dt = {dt}")]
pub struct RelayTestTooLong {
    pub duration: f64,
    pub dt: f64,
    #[source]
    pub source: crate::limits::LimitError,
}

/// The relay experiment of an identify task on a case: its settings with the defaults resolved.
pub fn experiment_for(
    case: &Case,
    it: &super::task::IdentifyTask,
) -> Result<crate::sim::relay::RelayExperiment, RelayTestTooLong> {
    let p = &case.plant;
    let pu = crate::analysis::ultimate_point(p)
        .ok()
        .flatten()
        .map(|(w, _)| 2.0 * std::f64::consts::PI / w)
        .unwrap_or(10.0 * p.delay.max(1.0));
    let mut dt = it.dt.unwrap_or((pu / 400.0).min(0.01 * pu.max(1.0)));
    if p.delay > 0.0 {
        dt = p.delay / (p.delay / dt).ceil();
    }
    let duration = it
        .duration
        .unwrap_or(20.0 * pu * if it.integrator { 3.0 } else { 1.0 });
    crate::limits::check_samples(duration / dt).map_err(|source| RelayTestTooLong {
        duration,
        dt,
        source,
    })?;
    Ok(crate::sim::relay::RelayExperiment {
        relay: it.relay,
        integrator: it.integrator,
        duration,
        dt,
        noise_std: it.noise,
        seed: it.seed,
        load: it.load,
        sampled: false,
    })
}

fn identify_row(case: &Case, it: &super::task::IdentifyTask) -> Row {
    let mut row = Row {
        task: "identify".into(),
        label: "identified".into(),
        status: "ok".into(),
        ..Default::default()
    };
    let run = || -> Result<Row, String> {
        let (data, settings, r, reduction) = identify_case(case, it)?;
        let mut row = row.clone();
        row.model = Some(r.plant.to_expression());
        row.fit_loss = Some(r.fit.loss);
        row.relay_period = Some(r.relay.period);
        row.relay_amplitude = Some(r.relay.amplitude);
        row.relay_ultimate_gain = Some(r.relay.ultimate_gain);
        row.relay_static_gain = r.relay.static_gain;
        let g = &case.plant;
        if let Ok(Some((w180, _))) = crate::analysis::ultimate_point(g) {
            let err = |m: &Plant| {
                (0..=60)
                    .map(|i| w180 * i as f64 / 60.0)
                    .map(|w| {
                        (m.freq_response(w) - g.freq_response(w)).norm() / g.freq_response(w).norm()
                    })
                    .fold(0.0, f64::max)
            };
            row.freq_error = Some(err(&r.plant));
            if let Some(a) = &r.atv {
                row.atv_freq_error = Some(err(a));
            }
        }
        row.atv_model = r.atv.as_ref().map(|a| a.to_expression());
        let truth = parameters(g);
        let rel = |est: Option<f64>, tru: Option<f64>| match (est, tru) {
            (Some(e), Some(t)) if t.abs() > 1e-12 => finite((e - t) / t),
            (Some(e), Some(t)) => finite(e - t),
            _ => None,
        };
        let k = g.tf.den.zeros_at_origin();
        let est = parameters_with(&r.plant, k);
        row.k_error = rel(est[0], truth[0]);
        row.t_error = rel(est[1], truth[1]);
        row.theta_error = rel(est[2], truth[2]);
        if let Some(a) = &r.atv {
            let est = parameters_with(a, k);
            row.atv_k_error = rel(est[0], truth[0]);
            row.atv_t_error = rel(est[1], truth[1]);
            row.atv_theta_error = rel(est[2], truth[2]);
        }
        let opts = crate::ident::IdentOptions::default();
        let v = crate::ident::validate(&data, &r, &settings, &opts);
        if let Some(c) = &v.limit_cycle {
            row.cycle_amplitude_error = finite(c.amplitude_error);
            row.cycle_period_error = finite(c.period_error);
            row.cycle_ok = Some(c.ok);
        }
        row.residual_nrms = finite(v.residual.data_used);
        row.residual_held_out = v.residual.held_out.and_then(finite);
        row.support_low = finite(v.support.low);
        row.support_high = finite(v.support.high);
        row.band_relative = v.band.as_ref().map(|b| {
            b.points
                .iter()
                .map(|p| {
                    let g = (p.re * p.re + p.im * p.im).sqrt().max(1e-300);
                    p.semi_axes[0].max(p.semi_axes[1]) / g
                })
                .fold(0.0, f64::max)
        });
        let lowered = reduction.map(|red| {
            format!(
                "order {} lowered to {}: {}",
                red.requested,
                red.used,
                red.reasons.join("; ")
            )
        });
        let notes: Vec<String> = [
            lowered,
            v.limit_cycle_note.clone(),
            v.residual.note.clone(),
            v.band_note.clone(),
        ]
        .into_iter()
        .flatten()
        .collect();
        if !notes.is_empty() {
            row.validation_note = Some(notes.join("; "));
        }
        Ok(row)
    };
    match run() {
        Ok(r) => r,
        Err(e) => {
            // an experiment without a limit cycle is an outcome of the test, not an error
            row.status = if e.starts_with(NO_CYCLE) || e.contains("fewer than two relay cycles") {
                NO_CYCLE.into()
            } else {
                "error".into()
            };
            row.reason = Some(e);
            row
        }
    }
}

/// The status of an identify row whose relay test has fewer than two cycles.
pub const NO_CYCLE: &str = "no-limit-cycle";

/// The relay experiment of an identify task on a case, and the identification from its record:
/// the record, the settings used (the order of the true plant with `order = "plant"`) and the
/// result.
pub fn identify_case(
    case: &Case,
    it: &super::task::IdentifyTask,
) -> Result<
    (
        crate::ident::Experiment,
        crate::ident::IdentSettings,
        crate::ident::Identified,
        Option<crate::ident::OrderReduction>,
    ),
    String,
> {
    let x = experiment_for(case, it).map_err(|e| format!("{e}: {}", e.source))?;
    let rec = crate::sim::relay::relay_experiment(&case.plant, &x).map_err(|e| e.to_string())?;
    let ups = rec.switches.iter().filter(|s| s.1 == x.relay.high).count();
    if ups < 4 {
        return Err(format!(
            "{NO_CYCLE}: {ups} upward switching(s) in {} s (the relay, its hysteresis {} and the noise do not sustain an oscillation on this plant)",
            crate::controller::round_sig(x.duration),
            crate::controller::round_sig(x.relay.hysteresis)
        ));
    }
    let data = crate::ident::Experiment::from_record(
        rec.t,
        rec.u,
        rec.y,
        Some(x.relay.hysteresis),
        x.sampled,
    )
    .map_err(|e| e.to_string())?;
    let mut settings = it.settings.clone();
    if it.order_from_plant {
        settings.order = case.plant.tf.den.degree().filter(|n| (1..=3).contains(n));
        if settings.order.is_none() {
            return Err(format!(
                "order = \"plant\": the plant's order must be 1, 2 or 3 ({})",
                case.expression
            ));
        }
    }
    let mut r = crate::ident::identify(&data, &settings).map_err(|e| e.to_string())?;
    let mut reduction = None;
    if !it.order_from_plant {
        // an order written in the file that the record does not support is lowered (as the
        // identify command does, and the row says so); studies at the plant's order keep it
        let o = crate::ident::IdentOptions::default();
        let (lowered, red) = crate::ident::supported_order(&data, &settings, &o, r);
        r = lowered;
        if let Some(red) = &red {
            settings.order = Some(red.used);
        }
        reduction = red;
    }
    // the describing-function baseline depends on the relay figures only: the same for any fit
    if case.plant.class() == crate::model::PlantClass::Stable {
        if let Some(k) = r.relay.static_gain {
            r.atv = crate::ident::atv_fopdt(k, &r.relay).or(r.atv);
        }
    }
    Ok((data, settings, r, reduction))
}

/// The model parameters compared in identification studies: `[K, T, theta]` with the plant's
/// integrators factored out (`A = s^k (a_k + a_(k+1) s + ..)`): `K = b_0 / a_k` (the static gain,
/// the velocity gain of an integrating plant), `T = a_(k+1) / a_k` (the sum of the lag time
/// constants of a stable plant) and the delay.
pub fn parameters(g: &Plant) -> [Option<f64>; 3] {
    parameters_with(g, g.tf.den.zeros_at_origin())
}

/// [`parameters`] with `k` integrators factored out (those of the true plant).
pub fn parameters_with(g: &Plant, k: usize) -> [Option<f64>; 3] {
    let den = &g.tf.den;
    let ak = den.coeff(k);
    let ok = |x: f64| {
        if x.is_finite() && ak != 0.0 {
            Some(x)
        } else {
            None
        }
    };
    let kk = ok(g.tf.num.coeff(0) / ak);
    let t = if den.degree().is_some_and(|d| d > k) {
        ok(den.coeff(k + 1) / ak)
    } else {
        None
    };
    [kk, t, Some(g.delay)]
}
