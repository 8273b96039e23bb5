//! The identification entry points: `identify` (one relay record: limit cycle, transform, delay
//! and order search, the integrating refit, the ATV baseline) and `identify_joint` (a plain and a
//! relay + integrator record, METHODS 9.3).

use super::lsq::solve_ls;
use super::search::{fit_structure, refit_integrating, select_order};
use super::transform::{build_rows, windows, RowMatrix};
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
        let mut phi = RowMatrix::with_capacity(a.phi.len() + b.phi.len(), a.phi.cols());
        for row in a.phi.iter() {
            phi.push_iter(row.iter().map(|v| v / na));
        }
        for row in b.phi.iter() {
            phi.push_iter(row.iter().map(|v| v / nb));
        }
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

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::sim::relay::{relay_experiment, Relay, RelayExperiment};

    const BIASED: Relay = Relay {
        high: 1.2,
        low: -0.8,
        hysteresis: 0.0,
    };

    /// A noise-free relay record of `g` (relay + integrator with `integrator`), dt 0.01.
    pub(in crate::ident) fn rec(g: &str, integrator: bool, duration: f64) -> Experiment {
        let p = Plant::parse(g).unwrap();
        let e = RelayExperiment {
            relay: BIASED,
            integrator,
            duration,
            dt: 0.01,
            noise_std: 0.0,
            seed: 1,
            load: None,
            sampled: false,
        };
        let r = relay_experiment(&p, &e).unwrap();
        Experiment::from_columns(r.t, r.u, r.y).unwrap()
    }

    pub(in crate::ident) fn settings(
        order: Option<usize>,
        numerator: Option<usize>,
    ) -> IdentSettings {
        IdentSettings {
            order,
            delay: None,
            q: 0,
            trim: false,
            integrator: false,
            bias_compensation: true,
            numerator,
        }
    }

    #[test]
    fn actual_length_is_an_even_number_of_samples() {
        assert!((actual_length(1.0, 0.01) - 1.0).abs() < 1e-12);
        // 101.3 samples: half 50.65 rounds to 51, 102 samples
        assert!((actual_length(1.013, 0.01) - 1.02).abs() < 1e-12);
        // at least 8 samples
        assert!((actual_length(0.01, 0.01) - 0.08).abs() < 1e-12);
        assert!((actual_length(0.25, 0.125) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn structures_are_checked() {
        assert_eq!(
            structures(&settings(None, None)).unwrap(),
            vec![(1, 0), (2, 0), (2, 1), (3, 0), (3, 1)]
        );
        assert_eq!(
            structures(&settings(Some(2), Some(1))).unwrap(),
            vec![(2, 1)]
        );
        assert_eq!(structures(&settings(Some(4), None)).unwrap(), vec![(4, 0)]);
        assert_eq!(structures(&settings(Some(1), None)).unwrap(), vec![(1, 0)]);
        for s in [
            settings(Some(0), None),
            settings(Some(5), None),
            settings(Some(2), Some(2)),
            settings(None, Some(0)),
        ] {
            assert!(
                matches!(structures(&s), Err(IdentError::Invalid(_))),
                "{s:?}"
            );
        }
    }

    fn figures(period: f64) -> RelayFigures {
        RelayFigures {
            amplitude: 1.0,
            period,
            ultimate_frequency: 2.0 * std::f64::consts::PI / period,
            ultimate_gain: 1.27,
            static_gain: None,
            integrating: false,
            relay_amplitude: 1.0,
            relay_bias: 0.0,
            cycles: 7,
            point_phase_deg: -180.0,
            ultimate_gain_corrected: 1.27,
        }
    }

    /// 101 samples 0.1 s apart from `t0`: `y = 0` for the first 2 s, then 10 per second, plus
    /// an alternating `+- s`.
    fn ramp(s: f64, t0: f64) -> Experiment {
        let t: Vec<f64> = (0..101).map(|i| t0 + i as f64 * 0.1).collect();
        let y = (0..101)
            .map(|i| {
                let tt = i as f64 * 0.1;
                (if tt > 2.0 { 10.0 * (tt - 2.0) } else { 0.0 })
                    + s * if i % 2 == 0 { 1.0 } else { -1.0 }
            })
            .collect();
        Experiment {
            t,
            u: vec![0.0; 101],
            y,
            switches: vec![(t0, 1.0)],
            dt: 0.1,
            hysteresis: None,
            square: None,
        }
    }

    #[test]
    fn delay_bound_by_hand() {
        // ymax 80: the threshold 1.6 is passed first at t = 2.2 (y = 2); + P/4, at most 0.6 P
        let x = ramp(0.0, 0.0);
        assert!((delay_bound(&x, &figures(10.0)) - 4.7).abs() < 1e-12);
        assert!((delay_bound(&x, &figures(5.0)) - 3.0).abs() < 1e-12);
        // the time is the record's: starting at 3 s it is 5.2 + 20/4
        assert!((delay_bound(&ramp(0.0, 3.0), &figures(20.0)) - 10.2).abs() < 1e-12);
        // +-0.5 noise: sigma = 16 0.5/(0.6745 sqrt 70), 4 sigma = 5.69 > 1.6: the first sample
        // above is t = 2.6 (6.5; t = 2.5 is 4.5)
        let sigma = 8.0 / 0.6745 / 70f64.sqrt();
        assert!((noise_std(&ramp(0.5, 0.0).y) - sigma).abs() < 1e-12);
        assert!((delay_bound(&ramp(0.5, 0.0), &figures(10.0)) - 5.1).abs() < 1e-12);
        // nothing above the threshold: one period, capped at 0.6 P
        let mut flat = ramp(0.0, 0.0);
        flat.y.iter_mut().for_each(|v| *v = 0.0);
        assert!((delay_bound(&flat, &figures(10.0)) - 6.0).abs() < 1e-12);
    }

    #[test]
    fn transform_settings_of_a_record() {
        let o = IdentOptions::default();
        let mut s = settings(Some(2), None);
        s.q = 2;
        let x = ramp(0.5, 3.0);
        let tr = transform_for(&x, &s, &o, 4.0);
        let sigma = noise_std(&x.y);
        assert_eq!(
            tr,
            Transform {
                q: 2,
                window: 4.0,
                step: 0.5,
                start: 3.0,
                integrator: false,
                drop_a0: false,
                noise_var: sigma * sigma,
                inner_gain: 0.0,
            }
        );
        s.integrator = true;
        assert!(transform_for(&x, &s, &o, 4.0).integrator);
        s.integrator = false;
        // no compensation: when not asked for, with an inner loop, or below 1e-4 of the peak
        // (s = 1e-4: sigma 2.8e-4 < 8e-3)
        s.bias_compensation = false;
        assert_eq!(transform_for(&x, &s, &o, 4.0).noise_var, 0.0);
        s.bias_compensation = true;
        let inner = IdentOptions {
            inner_gain: Some(2.0),
            ..o.clone()
        };
        let ti = transform_for(&x, &s, &inner, 4.0);
        assert_eq!((ti.noise_var, ti.inner_gain), (0.0, 2.0));
        assert_eq!(transform_for(&ramp(1e-4, 3.0), &s, &o, 4.0).noise_var, 0.0);
        // sigma 2.8e-3 against 80 * 1e-4 = 8e-3 (no), 2.8e-2 (yes)
        assert_eq!(transform_for(&ramp(1e-3, 3.0), &s, &o, 4.0).noise_var, 0.0);
        assert!(transform_for(&ramp(1e-2, 3.0), &s, &o, 4.0).noise_var > 0.0);
    }

    #[test]
    fn identify_a_first_order_plant_exactly() {
        let x = rec("exp(-0.5s)/(s+1)", false, 40.0);
        let r = identify(&x, &settings(None, None)).unwrap();
        // the noise floor picks the smallest structure, exact: A = s + 1, B = 1, theta 0.5
        assert_eq!((r.fit.n, r.fit.m), (1, 0));
        assert!(
            (r.fit.a[0] - 1.0).abs() < 1e-3 && (r.fit.b[0] - 1.0).abs() < 1e-3,
            "{:?}",
            r.fit
        );
        assert!((r.fit.theta - 0.5).abs() < 1e-3);
        assert!((r.plant.static_gain().unwrap() - 1.0).abs() < 1e-3);
        // every structure is a candidate, with AIC = (span/P) ln J + 2 (n + m + 2)
        assert_eq!(r.candidates.len(), 5);
        let q_eff = (x.t[x.t.len() - 1] - x.t[0]) / r.relay.period;
        for c in &r.candidates {
            let want = q_eff * c.loss.max(1e-300).ln() + 2.0 * (c.n + c.m + 2) as f64;
            assert!((c.aic - want).abs() < 1e-9 * want.abs(), "{c:?}");
        }
        assert_eq!(r.candidates[0].theta, r.fit.theta);
        assert!(r.atv.is_some());
        assert_eq!(r.noise_std, noise_std(&x.y));
        // the report: one period
        let p = r.relay.period;
        assert_eq!(r.windows.choice, "P");
        assert_eq!(r.windows.length, actual_length(p, x.dt));
        assert_eq!(r.windows.periods, actual_length(p, x.dt) / p);
        assert!((r.windows.step - (p / 8.0 / x.dt).round() * x.dt).abs() < 1e-12);
        assert!(r.windows.candidates.is_empty());
        // the AIC's q_eff is the span over L, also for a record that does not start at 0
        let mut late = x.clone();
        late.t.iter_mut().for_each(|t| *t += 100.0);
        late.switches.iter_mut().for_each(|sw| sw.0 += 100.0);
        let rl = identify(&late, &settings(None, None)).unwrap();
        for c in &rl.candidates {
            let want = q_eff * c.loss.max(1e-300).ln() + 2.0 * (c.n + c.m + 2) as f64;
            assert!((c.aic - want).abs() < 1e-9 * want.abs(), "{c:?}");
        }
        // a fixed order takes that structure
        let r2 = identify(&x, &settings(Some(2), Some(1))).unwrap();
        assert_eq!((r2.fit.n, r2.fit.m), (2, 1));
        assert_eq!(r2.candidates.len(), 1);
    }

    #[test]
    fn window_choices_and_inner_gain_checks() {
        let x = rec("exp(-0.5s)/(s+1)", false, 40.0);
        let s = settings(Some(1), None);
        let with = |window, inner_gain| IdentOptions { window, inner_gain };
        let r = identify_with(&x, &s, &with(WindowChoice::Value(3.2), None)).unwrap();
        assert_eq!(r.windows.choice, "value");
        assert!((r.windows.length - 3.2).abs() < 1e-12);
        assert!((r.windows.periods - 3.2 / r.relay.period).abs() < 1e-12);
        assert!((r.windows.step - 0.4).abs() < 1e-12);
        assert!(r.windows.reason.contains("L = 3.2 s"));
        assert!((r.fit.theta - 0.5).abs() < 1e-3);
        let span = x.t[x.t.len() - 1] - x.t[0];
        for l in [0.0, -1.0, f64::NAN, f64::INFINITY, span] {
            let e = identify_with(&x, &s, &with(WindowChoice::Value(l), None));
            assert!(matches!(e, Err(IdentError::Invalid(_))), "{l}");
        }
        assert!(identify_with(&x, &s, &with(WindowChoice::Value(0.9 * span), None)).is_err());
        // the span is the record's own (end minus start), not its end time: the same record
        // from t = 100 s rejects L = 45 s (span 40 s)
        let mut late = x.clone();
        late.t.iter_mut().for_each(|t| *t += 100.0);
        late.switches.iter_mut().for_each(|sw| sw.0 += 100.0);
        let e = identify_with(&late, &s, &with(WindowChoice::Value(45.0), None));
        assert!(matches!(e, Err(IdentError::Invalid(_))), "{e:?}");
        let r_late = identify_with(&late, &s, &with(WindowChoice::Value(3.2), None)).unwrap();
        assert!((r_late.fit.theta - 0.5).abs() < 1e-3);
        // auto: four lengths, the smallest |J| x condition
        let a = identify_with(&x, &s, &with(WindowChoice::Auto, None)).unwrap();
        assert_eq!(a.windows.choice, "auto");
        let c = &a.windows.candidates;
        assert_eq!(c.len(), 4);
        let p = a.relay.period;
        for (k, f) in WINDOW_FACTORS.iter().enumerate() {
            assert_eq!(c[k].length, actual_length(f * p, x.dt));
            assert_eq!(c[k].periods, actual_length(f * p, x.dt) / p);
            assert_eq!(c[k].score, c[k].loss.abs() * c[k].condition);
        }
        let best = c.iter().min_by(|u, v| u.score.total_cmp(&v.score)).unwrap();
        assert_eq!(a.windows.length, best.length);
        assert_eq!(a.fit.loss, best.loss);
        assert!(c.iter().any(|v| v.score != best.score));
        // the inner gain must be finite, non-zero, and not with a relay + integrator test
        for k in [0.0, f64::NAN, f64::INFINITY] {
            let e = identify_with(&x, &s, &with(WindowChoice::Period, Some(k)));
            assert!(matches!(e, Err(IdentError::Invalid(_))), "{k}");
        }
        let mut si = s.clone();
        si.integrator = true;
        let e = identify_with(&x, &si, &with(WindowChoice::Period, Some(1.0)));
        assert!(matches!(e, Err(IdentError::Invalid(_))));
        // with an inner loop the record is not the plant's own relay test: no ATV baseline
        let ri = identify_with(&x, &s, &with(WindowChoice::Period, Some(1.0))).unwrap();
        assert!(ri.atv.is_none());
    }

    /// The automatic order: the smallest structure at the noise floor, which for a noise-free
    /// record of a second- or third-order plant is that plant exactly (2/(s^2 + 3s + 2) and
    /// 50/(s^3 + 16 s^2 + 65 s + 50), theta 0.5), not the first candidate (1, 0).
    #[test]
    fn identify_higher_orders_exactly() {
        for (g, a, b) in [
            ("exp(-0.5s)/((s+1)(0.5s+1))", vec![2.0, 3.0], 2.0),
            (
                "exp(-0.5s)/((s+1)(0.2s+1)(0.1s+1))",
                vec![50.0, 65.0, 16.0],
                50.0,
            ),
        ] {
            let x = rec(g, false, 40.0);
            let r = identify(&x, &settings(None, None)).unwrap();
            assert_eq!((r.fit.n, r.fit.m), (a.len(), 0), "{g}");
            for (u, v) in r.fit.a.iter().zip(&a) {
                assert!((u - v).abs() < 1e-3 * v, "{g}: {:?}", r.fit);
            }
            assert!((r.fit.b[0] - b).abs() < 1e-3 * b, "{g}: {:?}", r.fit);
            assert!((r.fit.theta - 0.5).abs() < 1e-3, "{g}: {:?}", r.fit);
        }
    }

    /// A relay test around the inner loop `u = K (v - y)`, K = 0.5, of exp(-0.5 s)/(s + 1):
    /// the plant itself comes back (A = s + 1, B = 1, theta 0.5), stable, and without the ATV
    /// baseline (the record is not the plant's own relay test).
    #[test]
    fn identify_through_an_inner_loop() {
        let g = Plant::parse("exp(-0.5s)/(s+1)").unwrap();
        let e = RelayExperiment {
            relay: BIASED,
            integrator: false,
            duration: 40.0,
            dt: 0.01,
            noise_std: 0.0,
            seed: 1,
            load: None,
            sampled: false,
        };
        let r = crate::sim::inner::inner_relay_experiment(&g, &e, 0.5).unwrap();
        let x = Experiment::from_columns(r.t, r.u, r.y).unwrap();
        let o = IdentOptions {
            window: WindowChoice::Period,
            inner_gain: Some(0.5),
        };
        let id = identify_with(&x, &settings(Some(1), None), &o).unwrap();
        assert!(
            (id.fit.a[0] - 1.0).abs() < 1e-3 && (id.fit.b[0] - 1.0).abs() < 1e-3,
            "{:?}",
            id.fit
        );
        assert!((id.fit.theta - 0.5).abs() < 1e-3);
        assert_eq!(id.plant.class(), crate::model::PlantClass::Stable);
        assert!(id.atv.is_none());
    }

    /// A record shorter than two relay periods is refused (the figures of a 40 s record with a
    /// period of 20.5 s: 40 < 41), one of exactly two periods or more is fitted.
    #[test]
    fn a_record_of_less_than_two_periods_is_refused() {
        // from t = 100 s: the span is the end minus the start
        let mut x = rec("exp(-0.5s)/(s+1)", false, 40.0);
        x.t.iter_mut().for_each(|t| *t += 100.0);
        x.switches.iter_mut().for_each(|sw| sw.0 += 100.0);
        let s = settings(Some(1), None);
        let o = IdentOptions::default();
        let rf = relay_figures(&x).unwrap();
        let span = x.t[x.t.len() - 1] - x.t[0];
        let long = RelayFigures {
            period: 0.5 * span + 0.5,
            ..rf
        };
        let e = identify_at(&x, &s, &o, &long, rf.period);
        assert!(
            matches!(&e, Err(IdentError::Data(m)) if m.contains("two relay periods")),
            "{e:?}"
        );
        let exact = RelayFigures {
            period: 0.5 * span,
            ..rf
        };
        assert!(identify_at(&x, &s, &o, &exact, rf.period).is_ok());
    }

    #[test]
    fn joint_fit_of_a_plain_and_an_integrator_record() {
        let g = "exp(-0.5s)/(s+1)";
        let (plain, integ) = (rec(g, false, 40.0), rec(g, true, 60.0));
        let (m, fit) = identify_joint(&plain, &integ, 1).unwrap();
        assert!(
            (fit.a[0] - 1.0).abs() < 1e-3 && (fit.b[0] - 1.0).abs() < 1e-3,
            "{fit:?}"
        );
        assert!((fit.theta - 0.5).abs() < 1e-3);
        assert!(fit.loss < 1e-8);
        assert!((m.static_gain().unwrap() - 1.0).abs() < 1e-3);
        assert_eq!(fit.rows_used, fit.rows_total);
        assert!(fit.rows_used > 100);
        let (_, f2) = identify_joint_with(&plain, &integ, 2, 1).unwrap();
        assert_eq!((f2.n, f2.m, f2.a.len(), f2.b.len()), (2, 1, 2, 2));
        // each block is normalised by its own |r|: scaling one record's u and y by 10 leaves
        // the fit unchanged, also where the model cannot fit both exactly (a first-order fit of
        // a second-order plant, whose blocks pull the parameters apart)
        let g2 = "exp(-0.3s)/((s+1)(0.5s+1))";
        let (p2, i2) = (rec(g2, false, 40.0), rec(g2, true, 60.0));
        let mut i2x = i2.clone();
        i2x.u.iter_mut().for_each(|v| *v *= 10.0);
        i2x.y.iter_mut().for_each(|v| *v *= 10.0);
        i2x.switches.iter_mut().for_each(|sw| sw.1 *= 10.0);
        let mut p2x = p2.clone();
        p2x.u.iter_mut().for_each(|v| *v *= 10.0);
        p2x.y.iter_mut().for_each(|v| *v *= 10.0);
        p2x.switches.iter_mut().for_each(|sw| sw.1 *= 10.0);
        let (_, fa) = identify_joint(&p2, &i2, 1).unwrap();
        assert!(fa.loss > 1e-6, "{fa:?}");
        for (pp, ii) in [(&p2, &i2x), (&p2x, &i2)] {
            let (_, fb) = identify_joint(pp, ii, 1).unwrap();
            for (u, v) in fa.a.iter().chain(&fa.b).zip(fb.a.iter().chain(&fb.b)) {
                assert!((u - v).abs() < 1e-9 * u.abs(), "{fa:?} against {fb:?}");
            }
            assert!((fa.theta - fb.theta).abs() < 1e-9, "{fa:?} against {fb:?}");
            assert!((fa.loss - fb.loss).abs() < 1e-9 * fa.loss);
        }
        for (n, k) in [(0, 0), (4, 0), (2, 2)] {
            assert!(matches!(
                identify_joint_with(&plain, &integ, n, k),
                Err(IdentError::Invalid(_))
            ));
        }
    }

    /// The noise flag of the order selection (`sigma > 1e-6 ymax`): on a record with noise
    /// above it the AIC decides, not the noise-free floor. `(0.03 s + 1) e^(-0.5 s)/((s + 1)(2 s
    /// + 1))` (y up to 0.223) with sigma_v = 1e-6 (4.5 ymax x 1e-6): the (2, 0) fit is at the
    /// floor (loss 1.8e-8 <= 1e-7; the noise-free rule would take it), the (2, 1) fit's loss is
    /// 80 times lower, which the AIC (q_eff ln J + 2 k) prefers. The chosen model matches G(jw)
    /// over the band the relay resolves (the far zero trades with the delay: not unique).
    #[test]
    fn above_the_noise_flag_the_aic_decides() {
        use crate::sim::relay::{relay_experiment, RelayExperiment};
        let g = Plant::parse("(0.03s+1) exp(-0.5s)/((s+1)(2s+1))").unwrap();
        let e = RelayExperiment {
            relay: BIASED,
            integrator: false,
            duration: 40.0,
            dt: 0.01,
            noise_std: 1e-6,
            seed: 1,
            load: None,
            sampled: false,
        };
        let r = relay_experiment(&g, &e).unwrap();
        let x = Experiment {
            t: r.t,
            u: r.u,
            y: r.y,
            switches: r.switches,
            dt: 0.01,
            hysteresis: None,
            square: None,
        };
        let ymax = x.y.iter().map(|v| v.abs()).fold(0.0, f64::max);
        let id = identify_with(&x, &settings(None, None), &IdentOptions::default()).unwrap();
        assert!(
            id.noise_std > 1e-6 * ymax && id.noise_std < 1e-6 / ymax,
            "{}",
            id.noise_std
        );
        let loss = |n, m| id.candidates.iter().find(|c| (c.n, c.m) == (n, m)).unwrap();
        assert!(loss(2, 0).loss <= 1e-7 && loss(2, 1).loss < 0.1 * loss(2, 0).loss);
        let best = id
            .candidates
            .iter()
            .min_by(|a, b| a.aic.total_cmp(&b.aic))
            .unwrap();
        assert_eq!((best.n, best.m), (2, 1));
        assert_eq!((id.fit.n, id.fit.m), (2, 1));
        let wc = 2.0 * std::f64::consts::PI / id.relay.period;
        for w in [0.0, 0.25 * wc, 0.5 * wc, wc] {
            let (a, b) = (id.plant.freq_response(w), g.freq_response(w));
            assert!((a - b).norm() < 1e-3 * b.norm(), "w {w}: {a} vs {b}");
        }
    }
}
