//! The identification entry points: `identify` (one relay record: limit cycle, transform, delay
//! and order search, the integrating refit, the ATV baseline) and `identify_joint` (a plain and a
//! relay + integrator record, METHODS 9.3).

use super::lsq::solve_ls;
use super::search::{fit_structure, refit_integrating, select_order};
use super::transform::{build_rows, windows};
use super::{
    atv_fopdt, model_of, noise_std, relay_figures, Experiment, Fit, IdentError, RelayFigures,
    Transform,
};
use crate::model::Plant;
use serde::Serialize;

/// Identification settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IdentSettings {
    /// `None`: automatic order selection over (1,0), (2,0), (2,1), (3,0), (3,1).
    pub order: Option<usize>,
    /// A fixed delay instead of the scan.
    pub delay: Option<f64>,
    /// Frequency-weight order q (0: none; 1: steps; 2: ramps; 3: unknown, with trimming).
    pub q: usize,
    /// Trim windows whose residual exceeds 5 medians (windows that straddle a disturbance onset).
    pub trim: bool,
    pub integrator: bool,
    /// Bias-compensated LS when the record is noisy (METHODS 5.3).
    pub bias_compensation: bool,
    /// The numerator degree `m` with a fixed `order` (`None`: 0, the all-pole model).
    pub numerator: Option<usize>,
}

/// A candidate of the order scan.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Candidate {
    pub n: usize,
    pub m: usize,
    pub theta: f64,
    pub loss: f64,
    pub aic: f64,
}

/// The result of `identify`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Identified {
    #[serde(skip)]
    pub plant: Plant,
    pub fit: Fit,
    pub relay: RelayFigures,
    pub candidates: Vec<Candidate>,
    /// The describing-function FOPDT (Luyben's ATV) baseline, when a static gain is known.
    #[serde(skip)]
    pub atv: Option<Plant>,
    pub noise_std: f64,
    /// The interval length used and why (METHODS 5.4).
    pub windows: WindowReport,
}

/// Identify a model from a relay record (one relay period as the interval length).
pub fn identify(x: &Experiment, s: &IdentSettings) -> Result<Identified, IdentError> {
    identify_with(x, s, &IdentOptions::default())
}

/// How the interval length `L` is chosen (METHODS 5.4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub enum WindowChoice {
    /// One relay period (the normative default).
    #[default]
    Period,
    /// The smallest `J x condition` among `L in {0.5, 1, 1.5, 2} P`.
    Auto,
    /// A given length (s).
    Value(f64),
}

/// The candidates of the automatic interval-length choice.
pub const WINDOW_FACTORS: [f64; 4] = [0.5, 1.0, 1.5, 2.0];

/// Options beyond [`IdentSettings`]: the interval length and the inner loop of the test.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct IdentOptions {
    pub window: WindowChoice,
    /// The record is a relay test around a P-stabilised inner loop `u = K (v - y)` of this gain
    /// (METHODS 10.4); the relay output `v` is the record's `u`. The plant is identified from
    /// `A y = B K (v - y)(t - theta)`, the time-domain form of `G = T / (K (1 - T))`; plain LS
    /// (the noise enters the input columns too, so the compensation of METHODS 5.3 does not apply).
    pub inner_gain: Option<f64>,
}

/// One interval length tried.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WindowCandidate {
    /// `L / P`.
    pub periods: f64,
    /// `L` (s), an even number of samples.
    pub length: f64,
    pub n: usize,
    pub m: usize,
    pub loss: f64,
    pub condition: f64,
    /// `|J| x condition`, the criterion of the automatic choice.
    pub score: f64,
}

/// Which interval length was used and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WindowReport {
    /// `P`, `auto` or `value`.
    pub choice: String,
    /// The length used (s), an even number of samples.
    pub length: f64,
    /// `L / P`.
    pub periods: f64,
    /// The window step (s), `L/8`.
    pub step: f64,
    pub reason: String,
    /// The lengths tried by the automatic choice (empty otherwise).
    pub candidates: Vec<WindowCandidate>,
}

/// The window length the transform uses for a requested `l`: an even number of samples, at
/// least 8.
fn actual_length(l: f64, dt: f64) -> f64 {
    2.0 * ((l / dt) / 2.0).round().max(4.0) * dt
}

/// Identify with the options: the interval length (METHODS 5.4) and the inner loop (METHODS 10.4).
pub fn identify_with(
    x: &Experiment,
    s: &IdentSettings,
    o: &IdentOptions,
) -> Result<Identified, IdentError> {
    let rf = relay_figures(x)?;
    if let Some(k) = o.inner_gain {
        if !(k.is_finite() && k != 0.0) {
            return Err(IdentError::Invalid(format!(
                "inner gain {k}: expected a finite non-zero value"
            )));
        }
        if s.integrator {
            return Err(IdentError::Invalid(
                "an inner-loop record is not a relay + integrator test".into(),
            ));
        }
    }
    let p = rf.period;
    let report = |choice: &str, l: f64, reason: String, candidates| WindowReport {
        choice: choice.into(),
        length: actual_length(l, x.dt),
        periods: actual_length(l, x.dt) / p,
        step: (l / 8.0 / x.dt).round().max(1.0) * x.dt,
        reason,
        candidates,
    };
    match o.window {
        WindowChoice::Period => {
            let mut r = identify_at(x, s, o, &rf, p)?;
            r.windows = report(
                "P",
                p,
                "the default: one relay period (METHODS 5.4)".into(),
                vec![],
            );
            Ok(r)
        }
        WindowChoice::Value(l) => {
            let span = x.t[x.t.len() - 1] - x.t[0];
            if !(l.is_finite() && l > 0.0 && l < span) {
                return Err(IdentError::Invalid(format!(
                    "window {l}: expected a length in (0, {span}) s, the record's span"
                )));
            }
            let mut r = identify_at(x, s, o, &rf, l)?;
            r.windows = report("value", l, format!("given: L = {l} s"), vec![]);
            Ok(r)
        }
        WindowChoice::Auto => {
            let mut best: Option<(f64, Identified)> = None;
            let mut cands = Vec::new();
            for f in WINDOW_FACTORS {
                let Ok(r) = identify_at(x, s, o, &rf, f * p) else {
                    continue;
                };
                let score = r.fit.loss.abs() * r.fit.condition;
                cands.push(WindowCandidate {
                    periods: actual_length(f * p, x.dt) / p,
                    length: actual_length(f * p, x.dt),
                    n: r.fit.n,
                    m: r.fit.m,
                    loss: r.fit.loss,
                    condition: r.fit.condition,
                    score,
                });
                if best.as_ref().is_none_or(|b| score < b.0) {
                    best = Some((score, r));
                }
            }
            let (score, mut r) = best.ok_or_else(|| {
                IdentError::Data("no interval length in 0.5 .. 2 P gave a fit".into())
            })?;
            let l = r.windows.length;
            let why = format!(
                "automatic (METHODS 5.4): the smallest |J| x condition = {score:.3e} among L = 0.5, 1, 1.5, 2 P"
            );
            r.windows = report("auto", l, why, cands);
            Ok(r)
        }
    }
}

/// One identification at the interval length `l`.
fn identify_at(
    x: &Experiment,
    s: &IdentSettings,
    o: &IdentOptions,
    rf: &RelayFigures,
    l: f64,
) -> Result<Identified, IdentError> {
    let rf = *rf;
    let tr = transform_for(x, s, o, l);
    let t_end = x.t[x.t.len() - 1];
    if t_end - x.t[0] < 2.0 * rf.period {
        return Err(IdentError::Data(
            "the record is shorter than two relay periods".into(),
        ));
    }
    let theta_max = delay_bound(x, &rf);
    let ymax = x.y.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let sigma = noise_std(&x.y);
    let noisy = sigma > 1e-6 * ymax;
    let structures = structures(s)?;
    let mut fits: Vec<Fit> = Vec::new();
    let mut candidates = Vec::new();
    let q_eff = ((t_end - x.t[0]) / l).max(1.0);
    for &(n, m) in &structures {
        if let Some(f) = fit_structure(x, s, &tr, theta_max, n, m) {
            let aic = q_eff * f.loss.max(1e-300).ln() + 2.0 * (n + m + 2) as f64;
            candidates.push(Candidate {
                n,
                m,
                theta: f.theta,
                loss: f.loss,
                aic,
            });
            fits.push(f);
        }
    }
    if fits.is_empty() {
        return Err(IdentError::Data(
            "the record is too short for the requested order (no window has enough data)".into(),
        ));
    }
    let chosen = if s.order.is_some() || fits.len() == 1 {
        fits[0].clone()
    } else {
        select_order(&fits, &candidates, noisy, rf.period)
    };
    let chosen = refit_integrating(x, s, &tr, &rf, theta_max, chosen);
    let plant = model_of(&chosen)
        .map_err(|e| IdentError::Data(format!("the fitted model is not valid: {e}")))?;
    // the describing-function FOPDT baseline applies to stable plants
    let atv = if plant.class() == crate::model::PlantClass::Stable && o.inner_gain.is_none() {
        rf.static_gain
            .or(plant.static_gain())
            .and_then(|k| atv_fopdt(k, &rf))
    } else {
        None
    };
    Ok(Identified {
        plant,
        fit: chosen,
        relay: rf,
        candidates,
        atv,
        noise_std: sigma,
        windows: WindowReport {
            choice: String::new(),
            length: actual_length(l, x.dt),
            periods: 0.0,
            step: 0.0,
            reason: String::new(),
            candidates: vec![],
        },
    })
}

/// The transform of a record: windows of one relay period stepped by P/8 from the record's
/// start (METHODS 5.1, 5.4), the bias compensation when the record is noisy (METHODS 5.3).
pub(super) fn transform_for(
    x: &Experiment,
    s: &IdentSettings,
    o: &IdentOptions,
    l: f64,
) -> Transform {
    let sigma0 = noise_std(&x.y);
    let ymax0 = x.y.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let noise_var = if s.bias_compensation && o.inner_gain.is_none() && sigma0 > 1e-4 * ymax0 {
        sigma0 * sigma0
    } else {
        0.0
    };
    Transform {
        q: s.q,
        window: l,
        step: l / 8.0,
        start: x.t[0],
        integrator: s.integrator,
        drop_a0: false,
        noise_var,
        inner_gain: o.inner_gain.unwrap_or(0.0),
    }
}

/// The upper end of the delay scan (METHODS 7.1): the time to the first visible output change
/// (above 2 % of the peak and 4 noise standard deviations) plus P/4, and at most 0.6 P.
pub(super) fn delay_bound(x: &Experiment, rf: &RelayFigures) -> f64 {
    let ymax = x.y.iter().map(|v| v.abs()).fold(0.0, f64::max);
    // above the measurement noise too (4 sigma): a noise sample is not the output's first move
    let threshold = (0.02 * ymax).max(4.0 * noise_std(&x.y));
    let first =
        x.t.iter()
            .zip(&x.y)
            .find(|(_, y)| y.abs() > threshold)
            .map_or(rf.period, |(t, _)| *t);
    (first + 0.25 * rf.period).min(0.6 * rf.period)
}

/// The structures `(n, m)` to fit: the fixed order, or the candidates of METHODS 7.2.
fn structures(s: &IdentSettings) -> Result<Vec<(usize, usize)>, IdentError> {
    let structures: Vec<(usize, usize)> = match s.order {
        Some(n) => vec![(n, s.numerator.unwrap_or(0))],
        None => vec![(1, 0), (2, 0), (2, 1), (3, 0), (3, 1)],
    };
    for &(n, m) in &structures {
        if !(1..=4).contains(&n) {
            return Err(IdentError::Invalid(format!(
                "order {n}: expected 1, 2, 3 or 4"
            )));
        }
        if m >= n {
            return Err(IdentError::Invalid(format!(
                "numerator degree {m} with order {n}: a strictly proper model needs m < n"
            )));
        }
    }
    if s.order.is_none() && s.numerator.is_some() {
        return Err(IdentError::Invalid(
            "a numerator degree needs a fixed order (e.g. order 2 with numerator 1)".into(),
        ));
    }
    Ok(structures)
}

/// The joint fit of a plain relay test and a relay + integrator test (METHODS 9.3): both blocks
/// of window rows share the unknowns of `A y = B u` (the integrator block models `p A y = B u`),
/// each block normalised by its own `|r|` so that the tests weigh equally, with one delay scan.
/// The plain test pins the model near w180 and DC, the integrator test near w90: a reduced model
/// valid over the band that matters for control. The second record may also be a
/// square-element record (METHODS 12.1: its held input, the same model `A y = B u`), which adds
/// the low-frequency information of the minimum point to the relay's maximum point.
pub fn identify_joint(
    plain: &Experiment,
    integ: &Experiment,
    n: usize,
) -> Result<(Plant, Fit), IdentError> {
    identify_joint_with(plain, integ, n, 0)
}

/// [`identify_joint`] with numerator degree `m < n`.
pub fn identify_joint_with(
    plain: &Experiment,
    integ: &Experiment,
    n: usize,
    m: usize,
) -> Result<(Plant, Fit), IdentError> {
    if !(1..=3).contains(&n) {
        return Err(IdentError::Invalid(format!(
            "order {n}: expected 1, 2 or 3"
        )));
    }
    if m >= n {
        return Err(IdentError::Invalid(format!(
            "numerator degree {m} with order {n}: a strictly proper model needs m < n"
        )));
    }
    let rp = relay_figures(plain)?;
    let ri = relay_figures(integ)?;
    // a square-element record is a plain block; a relay record the relay + integrator test
    let second_integrator = !integ.held_input();
    let base = |rf: &RelayFigures, x: &Experiment, integrator: bool| Transform {
        q: 0,
        window: rf.period,
        step: rf.period / 8.0,
        start: x.t[0],
        integrator,
        drop_a0: false,
        noise_var: 0.0,
        inner_gain: 0.0,
    };
    let (tp, ti) = (base(&rp, plain, false), base(&ri, integ, second_integrator));
    let (wp, wi) = (windows(plain, n, &tp), windows(integ, n, &ti));
    let stacked = |theta: f64| -> Option<(Vec<f64>, f64, f64)> {
        let a = build_rows(plain, &wp, m, theta, false, false, 0.0);
        let b = build_rows(integ, &wi, m, theta, second_integrator, false, 0.0);
        let na = a.r.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
        let nb = b.r.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
        let mut phi: Vec<Vec<f64>> = a
            .phi
            .iter()
            .map(|row| row.iter().map(|v| v / na).collect())
            .collect();
        phi.extend(
            b.phi
                .iter()
                .map(|row| row.iter().map(|v| v / nb).collect::<Vec<f64>>()),
        );
        let mut r: Vec<f64> = a.r.iter().map(|v| v / na).collect();
        r.extend(b.r.iter().map(|v| v / nb));
        let keep = vec![true; r.len()];
        let (x, loss, cond, _) = solve_ls(&phi, &r, &keep)?;
        Some((x, loss, cond))
    };
    let theta_max = 0.6 * rp.period;
    let grid = 81;
    let loss_at = |th: f64| stacked(th).map_or(f64::INFINITY, |s| s.1);
    let (mut th0, mut l0) = (0.0, f64::INFINITY);
    for i in 0..grid {
        let th = theta_max * i as f64 / (grid - 1) as f64;
        let l = loss_at(th);
        if l < l0 {
            th0 = th;
            l0 = l;
        }
    }
    let h = theta_max / (grid - 1) as f64;
    let (th, _) = crate::analysis::golden_min(loss_at, (th0 - h).max(0.0), th0 + h, 40);
    let (x, loss, cond) =
        stacked(th).ok_or_else(|| IdentError::Data("the joint fit failed".into()))?;
    let fit = Fit {
        n,
        m,
        theta: th,
        a: x[..n].to_vec(),
        b: x[n..].to_vec(),
        loss,
        rows_used: wp.t0.len() + wi.t0.len(),
        rows_total: wp.t0.len() + wi.t0.len(),
        condition: cond,
    };
    let plant = model_of(&fit)
        .map_err(|e| IdentError::Data(format!("the fitted model is not valid: {e}")))?;
    Ok((plant, fit))
}
