//! Validation of an identified model (METHODS 12.1 step 5, 6.3c, 5.3): the limit cycle the model
//! predicts under the same relay against the measured one; the model's simulated response to the
//! recorded input against the recorded output (normalised RMS error) on the data used and on a
//! held-out part; the frequency range the experiment supports; and a 95 % uncertainty band of
//! the frequency response from the covariance of the least-squares estimate.
//!
//! The covariance follows the noise model of METHODS 5.3: white measurement noise `v` of variance
//! `s2` makes the error of window row `q` equal to `w . v[q]`, with the same vector `w` for every
//! window (`w = (-1)^n c_n - sum_i (-(-1)^i c_i) a_i`), so the row errors are correlated over
//! overlapping windows: `Omega_qq' = s2 sum_k w_k w_(k + (q' - q) step)`. With the Jacobian
//! `J = [Phi, dPhi/dtheta x]` of the rows in the parameters and the delay, the sandwich
//! `cov = (J'J)^-1 J' Omega J (J'J)^-1`, mapped to `G(jw)` by its gradient, gives at each frequency
//! a 2 x 2 covariance of (Re G, Im G) and the 95 % ellipse (chi-square, 2 degrees: 5.991). It
//! covers the measurement noise, not a structural error (the residual checks do).

use super::identify::{delay_bound, transform_for};
use super::search::fit_structure;
use super::transform::{build_rows, windows, Windows};
use super::{model_of, relay_figures, Experiment, IdentOptions, IdentSettings, Identified};
use crate::model::{Plant, StateSpace};
use crate::sim::relay::{relay_experiment, Relay, RelayExperiment};
use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;
use serde::Serialize;

/// 95 % quantile of the chi-square distribution with 2 degrees of freedom.
pub const CHI2_2_95: f64 = 5.991464547107979;

/// Predicted against measured limit cycle.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CycleCheck {
    pub measured_amplitude: f64,
    pub measured_period: f64,
    pub predicted_amplitude: f64,
    pub predicted_period: f64,
    /// Relative errors `(predicted - measured)/measured`.
    pub amplitude_error: f64,
    pub period_error: f64,
    /// Both within 2 % (METHODS 12.1).
    pub ok: bool,
}

/// Normalised RMS error `|y - y_model| / |y - mean(y)|` of the simulated response.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Residual {
    /// How the model was simulated.
    pub method: String,
    /// Over the whole record, the reported model.
    pub data_used: f64,
    /// The same structure refitted on the record before `held_out_from`, simulated after it.
    pub held_out: Option<f64>,
    pub held_out_from: Option<f64>,
    pub note: Option<String>,
}

/// Where the experiment pins the frequency response.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Support {
    /// The static gain from the relay bias (DC).
    pub dc: bool,
    /// The relay frequency `2 pi / P` (for a relay + integrator record: w90 of the plant).
    pub relay_frequency: f64,
    pub w90: Option<f64>,
    /// The range `[low, high]` (rad/s) where the model is supported.
    pub low: f64,
    pub high: f64,
    pub note: String,
}

/// One point of the uncertainty band.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BandPoint {
    pub w: f64,
    pub re: f64,
    pub im: f64,
    /// Covariance of (Re G, Im G): `[var re, cov, var im]`.
    pub cov: [f64; 3],
    /// Semi-axes of the 95 % ellipse.
    pub semi_axes: [f64; 2],
}

/// The 95 % band of `G(jw)` over the supported range.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Band {
    pub level: f64,
    pub noise_std: f64,
    /// Standard deviations of `a_0.., b_0.., theta`.
    pub parameter_std: Vec<f64>,
    pub points: Vec<BandPoint>,
}

impl Band {
    /// Whether `g` lies inside the 95 % ellipse of point `i`.
    pub fn contains(&self, i: usize, g: Complex64) -> bool {
        let p = &self.points[i];
        let (dr, di) = (g.re - p.re, g.im - p.im);
        let [a, b, c] = p.cov;
        let det = a * c - b * b;
        if !(det > 1e-12 * (a * c).abs()) {
            // a degenerate ellipse (at DC, G is real): the segment along the real axis
            return di.abs() <= 1e-9 * (1.0 + p.re.abs()) && dr * dr <= CHI2_2_95 * a;
        }
        (c * dr * dr - 2.0 * b * dr * di + a * di * di) / det <= CHI2_2_95
    }
}

/// The validation of one identified model.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Validation {
    pub limit_cycle: Option<CycleCheck>,
    /// Why there is no limit-cycle check, or a caveat.
    pub limit_cycle_note: Option<String>,
    pub residual: Residual,
    pub support: Support,
    pub band: Option<Band>,
    pub band_note: Option<String>,
}

/// Validate `r`, identified from `x` with `s` and `o`.
pub fn validate(x: &Experiment, r: &Identified, s: &IdentSettings, o: &IdentOptions) -> Validation {
    let (limit_cycle, limit_cycle_note) = match predicted_cycle(x, &r.plant, s, o) {
        Ok(c) => (Some(check_cycle(r, &c)), None),
        Err(e) => (None, Some(e)),
    };
    let band = covariance_band(x, r, s, o);
    Validation {
        limit_cycle,
        limit_cycle_note,
        residual: residual(x, r, s, o),
        support: support(r, s, o),
        band_note: band.as_ref().err().cloned(),
        band: band.ok(),
    }
}

fn check_cycle(r: &Identified, c: &super::RelayFigures) -> CycleCheck {
    let (ma, mp) = (r.relay.amplitude, r.relay.period);
    let (ea, ep) = ((c.amplitude - ma) / ma, (c.period - mp) / mp);
    CycleCheck {
        measured_amplitude: ma,
        measured_period: mp,
        predicted_amplitude: c.amplitude,
        predicted_period: c.period,
        amplitude_error: ea,
        period_error: ep,
        ok: ea.abs() <= 0.02 && ep.abs() <= 0.02,
    }
}

/// The model under the record's square element (METHODS 12.1 step 5: by simulation), sampled
/// and held at the record's period, as long as the record.
fn predicted_square_cycle(x: &Experiment, model: &Plant) -> Result<super::RelayFigures, String> {
    use crate::sim::experiment::{
        process_experiment, ExperimentOutcome, OperatingPoint, ProcessExperiment,
    };
    let q = x
        .square
        .ok_or("the record does not state its square element (a '# square kq = ..' comment): no prediction")?;
    let p = crate::process::LinearProcess::new(model).map_err(|e| e.to_string())?;
    let op = OperatingPoint {
        x: vec![0.0; crate::process::Process::states(&p)],
        u: 0.0,
        y: 0.0,
    };
    let e = ProcessExperiment {
        element: q.element(),
        duration: x.t[x.t.len() - 1] - x.t[0],
        dt: x.dt,
        step: x.dt,
        noise_std: 0.0,
        seed: 1,
        load: None,
    };
    let rec = match process_experiment(&p, &op, &e).map_err(|e| e.to_string())? {
        ExperimentOutcome::Record(r) => r,
        ExperimentOutcome::Diverged { t, .. } => {
            return Err(format!(
                "the model diverges under the square element (at t = {t}): no limit cycle"
            ))
        }
    };
    let mut ex = Experiment::from_record(rec.t, rec.u, rec.y, None, true)
        .map_err(|e| format!("the model's square-element loop: {e}"))?;
    ex.square = x.square;
    super::limit_cycle::oscillation_figures(&ex)
        .map_err(|e| format!("the model's square-element loop has no limit cycle: {e}"))
}

/// The record's relay: its two levels and hysteresis.
fn record_relay(x: &Experiment) -> Relay {
    let lo = x.switches.iter().map(|s| s.1).fold(f64::INFINITY, f64::min);
    let hi = x
        .switches
        .iter()
        .map(|s| s.1)
        .fold(f64::NEG_INFINITY, f64::max);
    Relay {
        high: hi,
        low: lo,
        hysteresis: x.hysteresis.unwrap_or(0.0),
    }
}

/// The model under the record's relay (and inner loop, or integrator), as long as the record:
/// the relay switches at the exact instants ([`relay_experiment`]).
pub fn predicted_cycle(
    x: &Experiment,
    model: &Plant,
    s: &IdentSettings,
    o: &IdentOptions,
) -> Result<super::RelayFigures, String> {
    if x.held_input() {
        return predicted_square_cycle(x, model);
    }
    let e = RelayExperiment {
        relay: record_relay(x),
        integrator: s.integrator,
        duration: x.t[x.t.len() - 1] - x.t[0],
        dt: x.dt,
        sampled: false,
        noise_std: 0.0,
        seed: 1,
        load: None,
    };
    let rec = match o.inner_gain {
        Some(k) => crate::sim::inner::inner_relay_experiment(model, &e, k),
        None => relay_experiment(model, &e),
    }
    .map_err(|e| format!("the model's relay test failed: {e}"))?;
    let ex = Experiment {
        t: rec.t,
        u: rec.u,
        y: rec.y,
        switches: rec.switches,
        dt: x.dt,
        hysteresis: x.hysteresis,
        square: x.square,
    };
    if ex.y.iter().any(|v| !v.is_finite() || v.abs() > 1e7) {
        return Err("the model diverges under the relay: no limit cycle".into());
    }
    relay_figures(&ex).map_err(|e| format!("the model's relay loop has no limit cycle: {e}"))
}

/// `y` of `model` at the samples `t` (uniform) from the state `x0` at `t[0]`, under the
/// piecewise-constant input of `switches` (`u = 0` before the first), delayed exactly.
pub fn simulate_input(model: &Plant, switches: &[(f64, f64)], t: &[f64], x0: &[f64]) -> Vec<f64> {
    let Some(ss) = StateSpace::from_tf(&model.tf) else {
        return vec![f64::NAN; t.len()];
    };
    let n = ss.order();
    let prop = |h: f64| {
        let mut big = DMatrix::<f64>::zeros(n + 1, n + 1);
        big.view_mut((0, 0), (n, n)).copy_from(&(&ss.a * h));
        for i in 0..n {
            big[(i, n)] = ss.b[i] * h;
        }
        let e = big.exp();
        (
            e.view((0, 0), (n, n)).into_owned(),
            e.view((0, n), (n, 1)).column(0).into_owned(),
        )
    };
    let th = model.delay;
    let level = |s: f64| {
        let j = switches.partition_point(|p| p.0 <= s - th);
        if j == 0 {
            0.0
        } else {
            switches[j - 1].1
        }
    };
    let dt = if t.len() > 1 { t[1] - t[0] } else { 1.0 };
    let (pd, gd) = prop(dt);
    let mut x = DVector::from_column_slice(x0);
    let mut y = Vec::with_capacity(t.len());
    let mut j = switches.partition_point(|p| p.0 + th <= t[0]);
    for k in 0..t.len() {
        y.push(ss.c.dot(&x) + ss.d * level(t[k]));
        if k + 1 == t.len() {
            break;
        }
        let (mut a, b) = (t[k], t[k + 1]);
        let mut split = false;
        while j < switches.len() && switches[j].0 + th < b {
            let c = switches[j].0 + th;
            if c > a {
                let (p, g) = prop(c - a);
                x = &p * &x + &g * level(0.5 * (a + c));
                a = c;
                split = true;
            }
            j += 1;
        }
        if split {
            let (p, g) = prop(b - a);
            x = &p * &x + &g * level(0.5 * (a + b));
        } else {
            x = &pd * &x + &gd * level(0.5 * (a + b));
        }
        if !x.iter().all(|v| v.is_finite()) {
            y.resize(t.len(), f64::NAN);
            break;
        }
    }
    y
}

/// The model's response to the recorded input over the record, from rest.
fn response(x: &Experiment, model: &Plant, o: &IdentOptions) -> Vec<f64> {
    match o.inner_gain {
        Some(k) => {
            // the loop is simulated from t = 0: the schedule relative to the record's start
            let t0 = x.t[0];
            let sw: Vec<(f64, f64)> = x.switches.iter().map(|&(t, v)| (t - t0, v)).collect();
            let sp = crate::sim::inner::SetPoint::Schedule(&sw);
            let dur = x.t[x.t.len() - 1] - t0;
            match crate::sim::inner::inner_loop(model, k, &sp, dur, x.dt, 0.0, 1) {
                Ok((rec, _)) => {
                    let mut y = rec.y;
                    y.resize(x.t.len(), f64::NAN);
                    y
                }
                Err(_) => vec![f64::NAN; x.t.len()],
            }
        }
        None => {
            let n = StateSpace::from_tf(&model.tf).map_or(0, |s| s.order());
            simulate_input(model, &x.switches, &x.t, &vec![0.0; n])
        }
    }
}

fn nrms(y: &[f64], yh: &[f64]) -> f64 {
    let mean = y.iter().sum::<f64>() / y.len().max(1) as f64;
    let e: f64 = y.iter().zip(yh).map(|(a, b)| (a - b) * (a - b)).sum();
    let v: f64 = y.iter().map(|a| (a - mean) * (a - mean)).sum();
    (e / v.max(1e-300)).sqrt()
}

/// An unstable model's open-loop response drifts away from any record: one-period segments,
/// each from the initial state that fits it best (least squares over the segment).
fn segment_response(x: &Experiment, model: &Plant, period: f64, from: usize) -> Vec<f64> {
    let n = StateSpace::from_tf(&model.tf).map_or(0, |s| s.order());
    let len = ((period / x.dt).round() as usize).max(2 * n + 2);
    let mut out = vec![f64::NAN; x.t.len()];
    let mut a = from;
    while a + 1 < x.t.len() {
        // a last piece of one sample joins this segment (alone it would stay NaN)
        let b = if a + len + 1 >= x.t.len() {
            x.t.len()
        } else {
            a + len
        };
        let ts = &x.t[a..b];
        let forced = simulate_input(model, &x.switches, ts, &vec![0.0; n]);
        let free: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let mut e = vec![0.0; n];
                e[i] = 1.0;
                simulate_input(model, &[], ts, &e)
            })
            .collect();
        let m = b - a;
        let phi = DMatrix::from_fn(m, n, |k, i| free[i][k]);
        let rhs = DVector::from_fn(m, |k, _| x.y[a + k] - forced[k]);
        // a fast unstable model overflows within a period: nalgebra's SVD never returns on
        // non-finite entries, so such a segment is left undefined (NaN)
        if phi.iter().chain(rhs.iter()).any(|v| !v.is_finite()) {
            a = b;
            continue;
        }
        let d = phi
            .clone()
            .svd(true, true)
            .solve(&rhs, 1e-12)
            .unwrap_or(DVector::zeros(n));
        let fit = &phi * &d;
        for k in 0..m {
            out[a + k] = forced[k] + fit[k];
        }
        a = b;
    }
    out
}

fn residual(x: &Experiment, r: &Identified, s: &IdentSettings, o: &IdentOptions) -> Residual {
    let p = r.relay.period;
    let unstable = r.plant.rhp_poles() > 0 && o.inner_gain.is_none();
    let sim = |m: &Plant, from: usize| {
        if unstable {
            segment_response(x, m, p, from)
        } else {
            response(x, m, o)
        }
    };
    let method = if unstable {
        "one-period segments of the recorded input, each from its best-fitting initial state (an unstable model drifts open loop)"
    } else if o.inner_gain.is_some() {
        "the inner loop with the model under the recorded relay output, from rest"
    } else {
        "the recorded input, from rest"
    };
    let yh = sim(&r.plant, 0);
    let data_used = nrms(&x.y, &yh);
    // held out: the last quarter of a record of eight periods or more (two periods at least)
    let span = x.t[x.t.len() - 1] - x.t[0];
    let (mut held_out, mut from, mut note) = (None, None, None);
    if span >= 8.0 * p {
        let cut_t = x.t[0] + 0.75 * span;
        let cut = x.t.partition_point(|&t| t < cut_t);
        match refit_on(x, r, s, o, cut) {
            Some(m) => {
                let yh = if unstable {
                    segment_response(x, &m, p, cut)
                } else {
                    sim(&m, cut)
                };
                held_out = Some(nrms(&x.y[cut..], &yh[cut..]));
                from = Some(x.t[cut]);
            }
            None => note = Some("the refit on the first part of the record failed".into()),
        }
    } else {
        note = Some("the record is shorter than eight periods: no held-out part".into());
    }
    Residual {
        method: method.into(),
        data_used,
        held_out,
        held_out_from: from,
        note,
    }
}

/// The chosen structure refitted on the samples before `cut`.
fn refit_on(
    x: &Experiment,
    r: &Identified,
    s: &IdentSettings,
    o: &IdentOptions,
    cut: usize,
) -> Option<Plant> {
    let part = Experiment {
        t: x.t[..cut].to_vec(),
        u: x.u[..cut].to_vec(),
        y: x.y[..cut].to_vec(),
        switches: x
            .switches
            .iter()
            .copied()
            .filter(|p| p.0 <= x.t[cut - 1])
            .collect(),
        dt: x.dt,
        hysteresis: x.hysteresis,
        square: x.square,
    };
    let rf = relay_figures(&part).ok()?;
    let mut tr = transform_for(&part, s, o, r.windows.length);
    tr.step = r.windows.step;
    tr.drop_a0 = !s.integrator && r.fit.a[0] == 0.0;
    let f = fit_structure(&part, s, &tr, delay_bound(&part, &rf), r.fit.n, r.fit.m)?;
    model_of(&f).ok()
}

fn support(r: &Identified, s: &IdentSettings, o: &IdentOptions) -> Support {
    let w = 2.0 * std::f64::consts::PI / r.relay.period;
    let dc = r.relay.static_gain.is_some() && o.inner_gain.is_none() && !s.integrator;
    let note = if s.integrator {
        "a relay + integrator test pins the plant near w90 (phase -90 deg)"
    } else if o.inner_gain.is_some() {
        "the relay frequency of the inner loop T = K G/(1 + K G); the plant is pinned there through T"
    } else if dc {
        "DC from the relay bias and the relay frequency (phase -180 deg)"
    } else {
        "the relay frequency (phase -180 deg); a symmetric relay gives no DC information"
    };
    Support {
        dc,
        relay_frequency: w,
        w90: s.integrator.then_some(w),
        low: if dc { 0.0 } else { w },
        high: w,
        note: note.into(),
    }
}

/// The frequencies of the band: 11 points over the supported range.
fn band_frequencies(sup: &Support) -> Vec<f64> {
    let lo = if sup.dc { 0.0 } else { 0.5 * sup.high };
    (0..=10)
        .map(|k| lo + (sup.high - lo) * k as f64 / 10.0)
        .collect()
}

/// The 95 % band from the covariance of the estimate (see the module doc).
fn covariance_band(
    x: &Experiment,
    r: &Identified,
    s: &IdentSettings,
    o: &IdentOptions,
) -> Result<Band, String> {
    if o.inner_gain.is_some() {
        return Err("no band for an inner-loop record (the noise enters the input columns)".into());
    }
    if r.fit.rows_used != r.fit.rows_total {
        return Err("no band for a fit with trimmed windows".into());
    }
    let f = &r.fit;
    let mut tr = transform_for(x, s, o, r.windows.length);
    tr.step = r.windows.step;
    tr.drop_a0 = !s.integrator && f.a[0] == 0.0;
    let drop = tr.drop_a0;
    let w = windows(x, f.n, &tr);
    let rows = |th: f64| build_rows(x, &w, f.m, th, tr.integrator, drop, 0.0);
    let r0 = rows(f.theta);
    let q = r0.r.len();
    let off = usize::from(drop);
    let na = f.a.len() - off;
    let par: Vec<f64> = f.a[off..].iter().chain(&f.b).copied().collect();
    let p = par.len();
    if q <= p + 1 {
        return Err("too few windows for a covariance".into());
    }
    let dth = 1e-4 * f.theta.max(0.01 * r.relay.period);
    let (rp, rm) = (rows(f.theta + dth), rows((f.theta - dth).max(0.0)));
    let span = f.theta + dth - (f.theta - dth).max(0.0);
    let jac = DMatrix::from_fn(q, p + 1, |i, k| {
        if k < p {
            r0.phi[i][k]
        } else {
            let dot = |row: &[f64]| row.iter().zip(&par).map(|(a, b)| a * b).sum::<f64>();
            (dot(&rp.phi[i]) - dot(&rm.phi[i])) / span
        }
    });
    let acf = row_noise_acf(x, &w, tr.integrator || drop, &par[..na], r.noise_std);
    let cov = sandwich_covariance(jac, &acf)?;
    let sup = support(r, s, o);
    let points = band_frequencies(&sup)
        .into_iter()
        .map(|wk| band_point(&r.plant, f, off, na, &cov, wk))
        .collect();
    Ok(Band {
        level: 0.95,
        noise_std: r.noise_std,
        parameter_std: (0..=p).map(|k| cov[(k, k)].max(0.0).sqrt()).collect(),
        points,
    })
}

/// The autocorrelation of the rows' noise at multiples of the window step, `acf[l]` for rows
/// `l` apart: white measurement noise of standard deviation `noise_std` enters row `q` as
/// `sum_k wv[k] n[start_q + k]` with `wv = sgn(nn) c_nn + sum_k sgn(i) a_k c_i` (`i = lo + k`,
/// `c_i` the window's kernel weights of the `i`-th output transform, `a` the denominator
/// estimates from `lo` on), so `acf[l] = noise_std^2 sum_k wv[k] wv[k + l step]`.
fn row_noise_acf(
    x: &Experiment,
    w: &Windows,
    lo_first: bool,
    a: &[f64],
    noise_std: f64,
) -> Vec<f64> {
    let sgn = |k: usize| if k % 2 == 0 { 1.0 } else { -1.0 };
    let lo_a = usize::from(lo_first);
    let mut wv: Vec<f64> = w.c[w.nn].iter().map(|v| sgn(w.nn) * v).collect();
    for (k, ak) in a.iter().enumerate() {
        let i = lo_a + k;
        for (j, v) in w.c[i].iter().enumerate() {
            wv[j] += sgn(i) * v * ak;
        }
    }
    let step = if w.t0.len() > 1 {
        ((w.t0[1] - w.t0[0]) / x.dt).round() as usize
    } else {
        wv.len()
    };
    let s2 = noise_std * noise_std;
    (0..)
        .map(|l| l * step.max(1))
        .take_while(|&sh| sh < wv.len())
        .map(|sh| s2 * (0..wv.len() - sh).map(|k| wv[k] * wv[k + sh]).sum::<f64>())
        .collect()
}

/// The covariance `(J'J)^-1 J' A J (J'J)^-1` of a least-squares estimate whose rows have
/// correlated noise of covariance `A` (banded: `A[i][i + l] = acf[l]`, the rows' noise
/// covariance at a lag of `l` rows). With the QR factors of `J` with unit columns,
/// `J D^-1 = Q R`, it is `D^-1 R^-1 (Q' A Q) R^-T D^-1`: the middle term is formed from the
/// orthonormal `Q`, never from `J`. The normal matrix would square the condition, and
/// `(J'J)^-1 M (J'J)^-1` with `M = J' A J` cancels to the square of it again (a fit's delay
/// column and its other columns differ by orders of magnitude); that form lost the band's
/// leading digits on ill-conditioned fits.
fn sandwich_covariance(jac: DMatrix<f64>, acf: &[f64]) -> Result<DMatrix<f64>, String> {
    let (q, p) = jac.shape();
    if q <= p {
        return Err(format!("{q} rows for {p} parameters"));
    }
    let norms: Vec<f64> = (0..p).map(|k| jac.column(k).norm().max(1e-300)).collect();
    let mut js = jac;
    for (k, nk) in norms.iter().enumerate() {
        js.column_mut(k).scale_mut(1.0 / nk);
    }
    let qr = js.qr();
    let (qm, rmat) = (qr.q(), qr.r());
    let rinv = rmat
        .solve_upper_triangular(&DMatrix::identity(p, p))
        .filter(|m| m.iter().all(|v| v.is_finite()))
        .ok_or("the regression matrix is rank deficient")?;
    let mut mid = DMatrix::<f64>::zeros(p, p);
    for i in 0..q {
        mid += qm.row(i).transpose() * qm.row(i) * acf[0];
        for (l, c) in acf.iter().enumerate().skip(1) {
            if i + l < q {
                let t = qm.row(i).transpose() * qm.row(i + l) * *c;
                mid += &t + t.transpose();
            }
        }
    }
    let scaled = &rinv * mid * rinv.transpose();
    Ok(DMatrix::from_fn(p, p, |k, l| {
        scaled[(k, l)] / (norms[k] * norms[l])
    }))
}

/// `G(jw)` and its covariance from the gradient in `(a_off.., b.., theta)`.
fn band_point(
    g: &Plant,
    f: &super::Fit,
    off: usize,
    na: usize,
    cov: &DMatrix<f64>,
    w: f64,
) -> BandPoint {
    let s = Complex64::new(0.0, w);
    let mut a = Complex64::new(0.0, 0.0);
    for (i, c) in f.a.iter().enumerate() {
        a += c * s.powu(i as u32);
    }
    a += s.powu(f.a.len() as u32);
    let e = (-s * f.theta).exp();
    let gv = g.freq_response(w);
    let mut grad: Vec<Complex64> = (0..na)
        .map(|k| -gv * s.powu((k + off) as u32) / a)
        .collect();
    grad.extend((0..f.b.len()).map(|j| s.powu(j as u32) * e / a));
    grad.push(-s * gv);
    let p = grad.len();
    let (mut crr, mut cri, mut cii) = (0.0, 0.0, 0.0);
    for k in 0..p {
        for l in 0..p {
            let c = cov[(k, l)];
            crr += grad[k].re * c * grad[l].re;
            cri += grad[k].re * c * grad[l].im;
            cii += grad[k].im * c * grad[l].im;
        }
    }
    let tr = crr + cii;
    let det = crr * cii - cri * cri;
    let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
    let (l1, l2) = ((0.5 * tr + disc).max(0.0), (0.5 * tr - disc).max(0.0));
    BandPoint {
        w,
        re: gv.re,
        im: gv.im,
        cov: [crr, cri, cii],
        semi_axes: [(CHI2_2_95 * l1).sqrt(), (CHI2_2_95 * l2).sqrt()],
    }
}

/// Poles far beyond the band a relay record resolves (100 x the relay frequency, and the
/// sampling limit `pi/dt`) are not identified, they are fitted noise: the reason, if any.
pub fn band_check(p: &Plant, x: &Experiment, period: f64) -> Option<String> {
    if x.t.len() < 2 {
        return None;
    }
    let dt = (x.t[x.t.len() - 1] - x.t[0]) / (x.t.len() - 1) as f64;
    let w180 = 2.0 * std::f64::consts::PI / period;
    let limit = (std::f64::consts::PI / dt).min(100.0 * w180);
    p.poles().iter().find(|z| z.norm() > limit).map(|z| {
        format!(
            "the fitted model has a pole at {:.4}{:+.4}j rad/s, far outside the band the record resolves (up to {limit:.4} rad/s: 100 x the relay frequency {w180:.4}, and the sampling limit pi/dt)",
            z.re, z.im
        )
    })
}

/// Why a requested order was lowered.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OrderReduction {
    pub requested: usize,
    pub used: usize,
    pub reasons: Vec<String>,
}

/// The fit at a fixed order, lowered when the data do not support it. Every lower order is
/// fitted too; the lowest one is taken whose model stays in band and fits as well (loss at the
/// noise-free floor 1e-7, or within 10 % of the requested order's), provided the requested
/// model has something the lower one does not need: a pole beyond the band the record resolves
/// ([`band_check`]), more right-half-plane poles, or extra poles although the lower order
/// already fits to the floor. A requested model out of band with no lower order as good is
/// replaced by the in-band lower fit of smallest loss. Otherwise the requested fit stays.
pub fn supported_order(
    x: &Experiment,
    s: &IdentSettings,
    o: &IdentOptions,
    first: Identified,
) -> (Identified, Option<OrderReduction>) {
    let n = first.fit.n;
    if s.order.is_none() || n <= 1 {
        return (first, None);
    }
    let period = first.relay.period;
    let out_of_band = band_check(&first.plant, x, period);
    let lower: Vec<Identified> = (1..n)
        .filter_map(|k| {
            let sk = IdentSettings {
                order: Some(k),
                numerator: s.numerator.map(|m| m.min(k - 1)),
                ..s.clone()
            };
            super::identify_with(x, &sk, o).ok()
        })
        .filter(|l| band_check(&l.plant, x, period).is_none())
        .collect();
    let floor = 1e-7;
    let preferred = |l: &Identified| -> Option<String> {
        let as_good = l.fit.loss <= floor || l.fit.loss <= 1.1 * first.fit.loss;
        if !as_good {
            return None;
        }
        if let Some(b) = &out_of_band {
            Some(b.clone())
        } else if first.plant.rhp_poles() > l.plant.rhp_poles() {
            Some(format!(
                "the order-{n} model has {} right-half-plane pole(s) that the order-{} model, fitting as well, does not",
                first.plant.rhp_poles(),
                l.fit.n
            ))
        } else if l.fit.loss <= floor {
            Some(format!(
                "order {} already fits the record to the noise-free floor",
                l.fit.n
            ))
        } else {
            None
        }
    };
    let pick = lower
        .iter()
        .find_map(|l| preferred(l).map(|why| (l, why)))
        .or_else(|| {
            let b = out_of_band.clone()?;
            lower
                .iter()
                .min_by(|a, c| a.fit.loss.total_cmp(&c.fit.loss))
                .map(|l| (l, b))
        });
    match pick {
        Some((l, why)) => {
            let red = OrderReduction {
                requested: n,
                used: l.fit.n,
                reasons: vec![format!(
                    "{why} (J = {:.2e} at order {n}, {:.2e} at order {})",
                    first.fit.loss, l.fit.loss, l.fit.n
                )],
            };
            (l.clone(), Some(red))
        }
        None => (first, None),
    }
}

/// The type check of METHODS 12.1 step 4: the model's unstable type must agree with what the
/// experiment shows. A square-element record that oscillates puts the minimum point at w1 > 0
/// (types II and III; a stable plant lets the element settle and a type I plant gives a static
/// point, METHODS 11.2); a relay record whose DC ratio (`mean y / mean u`) is negative has
/// G(0) < 0, which among the three types only type I has.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TypeCheck {
    pub ok: bool,
    /// The model's type: "stable", "integrating", "I", "II", "III" or "unstable".
    pub model_type: String,
    /// What the experiment allows and why.
    pub evidence: String,
}

/// [`TypeCheck`] of `r` against the record `x`; `None` when the record says nothing about the
/// type (a positive DC ratio or none).
pub fn type_check(x: &Experiment, r: &Identified) -> Option<TypeCheck> {
    use crate::model::{PlantClass, UnstableType};
    let p = &r.plant;
    let model_type = match (p.class(), p.unstable_type()) {
        (_, Some(UnstableType::I)) => "I",
        (_, Some(UnstableType::II)) => "II",
        (_, Some(UnstableType::III)) => "III",
        (PlantClass::Stable, None) => "stable",
        (PlantClass::Integrating, None) => "integrating",
        _ => "unstable",
    }
    .to_string();
    if x.held_input() {
        let ok = model_type == "II" || model_type == "III";
        return Some(TypeCheck {
            ok,
            evidence: format!(
                "the square element oscillates (w = {:.4} rad/s): the minimum point is at w1 > 0, types II or III",
                r.relay.ultimate_frequency
            ),
            model_type,
        });
    }
    let k = r.relay.static_gain?;
    if k < 0.0 {
        let ok = model_type == "I";
        return Some(TypeCheck {
            ok,
            evidence: format!("the DC ratio {k:.4} < 0: G(0) < 0, type I"),
            model_type,
        });
    }
    None
}

/// METHODS 12.1 step 4 for the automatic order: when the chosen structure's type disagrees
/// with the experiment, the candidate structures are refitted in order of AIC and the first
/// whose model passes the [`type_check`] is taken, with a note saying so. A fixed order, or a
/// choice that passes (or a record that says nothing about the type), is returned unchanged.
pub fn steer_by_type(
    x: &Experiment,
    s: &IdentSettings,
    o: &IdentOptions,
    first: Identified,
) -> (Identified, Option<String>) {
    if s.order.is_some() || type_check(x, &first).is_none_or(|t| t.ok) {
        return (first, None);
    }
    let mut cands = first.candidates.clone();
    cands.sort_by(|a, b| a.aic.total_cmp(&b.aic));
    for c in cands {
        if (c.n, c.m) == (first.fit.n, first.fit.m) {
            continue;
        }
        let sk = IdentSettings {
            order: Some(c.n),
            numerator: Some(c.m),
            ..s.clone()
        };
        let Ok(r) = super::identify_with(x, &sk, o) else {
            continue;
        };
        if type_check(x, &r).is_some_and(|t| t.ok) {
            let was = type_check(x, &first)
                .map(|t| t.model_type)
                .unwrap_or_default();
            let note = format!(
                "the automatic choice ({}, {}) is type {was}, which the experiment excludes; ({}, {}) is the best structure by AIC whose type agrees (METHODS 12.1)",
                first.fit.n, first.fit.m, c.n, c.m
            );
            return (r, Some(note));
        }
    }
    (first, None)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A regression matrix with columns of very different scales, two of them nearly collinear
    /// (scaled condition about 1e6): the rows' `J` and the sandwich's middle term.
    fn ill_conditioned(q: usize) -> DMatrix<f64> {
        DMatrix::from_fn(q, 4, |i, k| {
            let t = i as f64;
            match k {
                0 => 1e4 * (0.1 * t).sin(),
                1 => (0.1 * t).sin() + 1e-6 * (0.37 * t).cos(),
                2 => 1e-3 * t / q as f64,
                _ => (0.05 * t).cos(),
            }
        })
    }

    /// The sandwich by a second method: with the SVD of the unit-column matrix,
    /// `J D^-1 = U S V'`, it is `D^-1 V S^-1 (U' A U) S^-1 V' D^-1`, with the dense `A`.
    fn by_svd(jac: &DMatrix<f64>, acf: &[f64]) -> DMatrix<f64> {
        let (q, p) = jac.shape();
        let d: Vec<f64> = (0..p).map(|k| jac.column(k).norm()).collect();
        let js = DMatrix::from_fn(q, p, |i, k| jac[(i, k)] / d[k]);
        let svd = js.svd(true, true);
        let (u, v) = (svd.u.unwrap(), svd.v_t.unwrap().transpose());
        let sv = svd.singular_values;
        let a = DMatrix::from_fn(q, q, |i, j| acf.get(i.abs_diff(j)).copied().unwrap_or(0.0));
        let uau = u.transpose() * a * &u;
        let vs = DMatrix::from_fn(p, p, |k, j| v[(k, j)] / sv[j]);
        let s = &vs * uau * vs.transpose();
        DMatrix::from_fn(p, p, |k, l| s[(k, l)] / (d[k] * d[l]))
    }

    #[test]
    fn the_sandwich_covariance_survives_an_ill_conditioned_fit() {
        let acf = [1.0, 0.3, 0.05];
        let jac = ill_conditioned(200);
        let cov = sandwich_covariance(jac.clone(), &acf).unwrap();
        let want = by_svd(&jac, &acf);
        for k in 0..4 {
            for l in 0..4 {
                let scale = (want[(k, k)] * want[(l, l)]).sqrt();
                assert!(
                    (cov[(k, l)] - want[(k, l)]).abs() <= 1e-8 * scale,
                    "({k}, {l}): {} against {}",
                    cov[(k, l)],
                    want[(k, l)]
                );
            }
        }
        // white row noise of variance s2 on a well-conditioned J: the textbook s2 (J'J)^-1
        let well = DMatrix::from_fn(50, 2, |i, k| if k == 0 { 1.0 } else { i as f64 });
        let cov = sandwich_covariance(well.clone(), &[0.25]).unwrap();
        let want = (well.transpose() * &well).try_inverse().unwrap() * 0.25;
        assert!(
            (&cov - &want).norm() <= 1e-12 * want.norm(),
            "{cov} against {want}"
        );
        // a repeated column has no covariance
        let twice = DMatrix::from_fn(20, 2, |i, _| i as f64 + 1.0);
        assert!(sandwich_covariance(twice, &[1.0]).is_err());
    }

    fn fit(a: Vec<f64>, b: Vec<f64>, theta: f64) -> super::super::Fit {
        super::super::Fit {
            n: a.len(),
            m: b.len() - 1,
            theta,
            a,
            b,
            loss: 0.0,
            rows_used: 10,
            rows_total: 10,
            condition: 1.0,
        }
    }

    /// `G(jw) = B(jw) e^(-theta jw) / A(jw)` of a parameter vector `(a_off.., b.., theta)`.
    fn g_of(f: &super::super::Fit, off: usize, par: &[f64], w: f64) -> Complex64 {
        let s = Complex64::new(0.0, w);
        let na = f.a.len() - off;
        let mut a = s.powu(f.a.len() as u32);
        for (i, c) in f.a.iter().enumerate() {
            let c = if i < off { *c } else { par[i - off] };
            a += c * s.powu(i as u32);
        }
        let mut b = Complex64::new(0.0, 0.0);
        for j in 0..f.b.len() {
            b += par[na + j] * s.powu(j as u32);
        }
        b * (-s * par[par.len() - 1]).exp() / a
    }

    /// The covariance of `(Re G, Im G)` at a point from the gradient in the parameters, held
    /// against a central difference of `G` in each parameter (a second method), and the
    /// ellipse's semi-axes against the eigenvalues of that 2 x 2 covariance.
    #[test]
    fn a_band_point_is_the_linearised_covariance_of_g() {
        // (0.3 s + 0.8) e^(-0.7 s)/(s^2 + 1.1 s + 0.4), a_0 dropped (off = 1) and kept
        let f = fit(vec![0.4, 1.1], vec![0.8, 0.3], 0.7);
        let g = super::super::model_of(&f).unwrap();
        for off in [0, 1] {
            let par: Vec<f64> = f.a[off..]
                .iter()
                .chain(&f.b)
                .copied()
                .chain([f.theta])
                .collect();
            let p = par.len();
            // an SPD covariance with correlations
            let l = DMatrix::from_fn(p, p, |i, j| {
                if j <= i {
                    0.1 * (1.0 + i as f64) / (1.0 + (i - j) as f64)
                } else {
                    0.0
                }
            });
            let cov = &l * l.transpose();
            for w in [0.0, 0.3, 1.7, 6.0] {
                let pt = band_point(&g, &f, off, f.a.len() - off, &cov, w);
                let gv = g_of(&f, off, &par, w);
                assert!((pt.re - gv.re).abs() < 1e-12 && (pt.im - gv.im).abs() < 1e-12);
                let grad: Vec<Complex64> = (0..p)
                    .map(|k| {
                        let h = 1e-6 * par[k].abs().max(1.0);
                        let (mut up, mut dn) = (par.clone(), par.clone());
                        up[k] += h;
                        dn[k] -= h;
                        (g_of(&f, off, &up, w) - g_of(&f, off, &dn, w)) / (2.0 * h)
                    })
                    .collect();
                let mut want = [0.0; 3];
                for k in 0..p {
                    for j in 0..p {
                        want[0] += grad[k].re * cov[(k, j)] * grad[j].re;
                        want[1] += grad[k].re * cov[(k, j)] * grad[j].im;
                        want[2] += grad[k].im * cov[(k, j)] * grad[j].im;
                    }
                }
                let scale = want[0] + want[2];
                for (got, want) in pt.cov.iter().zip(want) {
                    assert!(
                        (got - want).abs() <= 1e-7 * scale,
                        "off {off} w {w}: {:?} against {want:?}",
                        pt.cov
                    );
                }
                let c2 = nalgebra::Matrix2::new(pt.cov[0], pt.cov[1], pt.cov[1], pt.cov[2]);
                let mut eig: Vec<f64> = c2.symmetric_eigen().eigenvalues.iter().copied().collect();
                eig.sort_by(|x, y| y.partial_cmp(x).unwrap());
                for (axis, e) in pt.semi_axes.iter().zip(&eig) {
                    let want = (CHI2_2_95 * e.max(0.0)).sqrt();
                    assert!(
                        (axis - want).abs() <= 1e-9 * scale.sqrt(),
                        "{axis} against {want}"
                    );
                }
                assert!(pt.semi_axes[0] >= pt.semi_axes[1]);
                if w == 0.0 {
                    // G(0) is real: the ellipse degenerates to a segment
                    assert!(pt.cov[2].abs() < 1e-20 && pt.semi_axes[1] < 1e-9);
                }
            }
        }
    }

    #[test]
    fn band_frequencies_span_the_support() {
        let sup = |dc: bool| Support {
            dc,
            relay_frequency: 1.0,
            w90: None,
            low: 0.2,
            high: 3.0,
            note: String::new(),
        };
        let with_dc = band_frequencies(&sup(true));
        assert_eq!(with_dc.len(), 11);
        for (k, w) in with_dc.iter().enumerate() {
            assert!((w - 0.3 * k as f64).abs() < 1e-12, "{with_dc:?}");
        }
        // without the DC gain only the upper half of the range [high / 2, high]
        let without = band_frequencies(&sup(false));
        for (k, w) in without.iter().enumerate() {
            assert!((w - (1.5 + 0.15 * k as f64)).abs() < 1e-12, "{without:?}");
        }
    }

    /// Points on and off the 95 % ellipse of a correlated covariance, from its eigenvectors;
    /// and the degenerate (real) point at DC.
    #[test]
    fn a_band_contains_the_points_of_its_ellipse() {
        let cov = [0.04, 0.015, 0.01];
        let point = |re: f64, im: f64, cov: [f64; 3]| BandPoint {
            w: 1.0,
            re,
            im,
            cov,
            semi_axes: [0.0; 2],
        };
        let band = Band {
            level: 0.95,
            noise_std: 0.1,
            parameter_std: vec![],
            points: vec![point(0.5, -0.2, cov), point(1.2, 0.0, [0.09, 0.0, 0.0])],
        };
        let c2 = nalgebra::Matrix2::new(cov[0], cov[1], cov[1], cov[2]);
        let e = c2.symmetric_eigen();
        for k in 0..2 {
            let v = e.eigenvectors.column(k);
            let r = (CHI2_2_95 * e.eigenvalues[k]).sqrt();
            for sign in [1.0, -1.0] {
                for (f, inside) in [(0.999, true), (1.001, false)] {
                    let z = Complex64::new(0.5 + sign * f * r * v[0], -0.2 + sign * f * r * v[1]);
                    assert_eq!(band.contains(0, z), inside, "axis {k} sign {sign} x {f}");
                }
            }
        }
        // the segment: |dr| <= sqrt(chi2 * 0.09) = 0.734 on the real axis, nothing off it
        let half = (CHI2_2_95 * 0.09).sqrt();
        assert!(band.contains(1, Complex64::new(1.2 + 0.999 * half, 0.0)));
        assert!(band.contains(1, Complex64::new(1.2 - 0.999 * half, 0.0)));
        assert!(!band.contains(1, Complex64::new(1.2 + 1.001 * half, 0.0)));
        assert!(!band.contains(1, Complex64::new(1.2, 1e-6)));
        assert!(band.contains(1, Complex64::new(1.2, 1e-10)));
        // the segment's width off the axis is 1e-9 (1 + |G|) = 2.2e-9 here
        assert!(band.contains(1, Complex64::new(1.2, 1.5e-9)));
        assert!(!band.contains(1, Complex64::new(1.2, 2.5e-9)));
        // tiny but proper ellipses are no segments: a round one of std 1e-4 (det 1e-16), and a
        // thin one along (1, 1) (det 1e-22, relative 1e-6; minor axis variance 5e-15)
        let tiny = |cov: [f64; 3]| Band {
            points: vec![point(0.5, -0.2, cov)],
            ..band.clone()
        };
        let round = tiny([1e-8, 0.0, 1e-8]);
        let r = (CHI2_2_95 * 1e-8f64).sqrt();
        assert!(round.contains(0, Complex64::new(0.5, -0.2 + 0.5 * r)));
        assert!(!round.contains(0, Complex64::new(0.5, -0.2 + 1.01 * r)));
        let b = (1e-16f64 - 1e-22).sqrt();
        let thin = tiny([1e-8, b, 1e-8]);
        let minor = (CHI2_2_95 * 1e-22 / (1e-8 + b)).sqrt();
        let along = |f: f64| {
            let d = f * minor / 2f64.sqrt();
            Complex64::new(0.5 + d, -0.2 - d)
        };
        assert!(thin.contains(0, along(0.5)) && !thin.contains(0, along(1.5)));
    }

    /// A fixed order above the data's: a noise-free record of a first-order plant fitted at
    /// order 2 (with and without a zero) is lowered to order 1, which fits to the floor; the
    /// refits are at each lower order with the numerator cut to it.
    #[test]
    fn an_unsupported_order_is_lowered_to_the_plants() {
        use super::super::identify::tests::{rec, settings};
        let x = rec("exp(-0.5s)/(2s+1)", false, 40.0);
        let o = IdentOptions::default();
        for numerator in [None, Some(1)] {
            let s = settings(Some(2), numerator);
            let first = super::super::identify_with(&x, &s, &o).unwrap();
            assert_eq!(first.fit.n, 2);
            let (used, red) = supported_order(&x, &s, &o, first);
            let red = red.unwrap_or_else(|| panic!("{numerator:?}: not lowered"));
            assert_eq!((red.requested, red.used), (2, 1), "{numerator:?}");
            assert_eq!((used.fit.n, used.fit.m), (1, 0), "{numerator:?}");
            // the first-order model itself: 0.5 e^(-0.5 s)/(s + 0.5)
            assert!((used.fit.a[0] - 0.5).abs() < 1e-4 && (used.fit.b[0] - 0.5).abs() < 1e-4);
            assert!((used.fit.theta - 0.5).abs() < 1e-4, "{:?}", used.fit);
        }
    }

    /// Why an order is lowered, on noise-free relay records of a lag with a second, fast lag:
    /// at 0.05 s behind a delay of 1 s the order-1 fit reaches the noise-free floor (J = 9.2e-8,
    /// below 1e-7, though far above the order-2 fit's 1.7e-11): lowered for the floor; at 0.03 s
    /// behind 0.5 s the order-2 fit has a right-half-plane pole the order-1 fit does not need:
    /// lowered for it; at 0.2 s the order-1 fit (J = 4e-5) is not as good: kept.
    #[test]
    fn the_reasons_an_order_is_lowered() {
        use super::super::identify::tests::{rec, settings};
        let o = IdentOptions::default();
        let s = settings(Some(2), None);
        for (g, lowered, why) in [
            (
                "exp(-1s)/((2s+1)*(0.05s+1))",
                true,
                "already fits the record to the noise-free floor",
            ),
            (
                "exp(-0.5s)/((2s+1)*(0.03s+1))",
                true,
                "1 right-half-plane pole(s) that the order-1 model",
            ),
            ("exp(-0.5s)/((2s+1)*(0.2s+1))", false, ""),
        ] {
            let x = rec(g, false, 40.0);
            let first = super::super::identify_with(&x, &s, &o).unwrap();
            let one = super::super::identify_with(&x, &settings(Some(1), None), &o).unwrap();
            let (used, red) = supported_order(&x, &s, &o, first.clone());
            match red {
                Some(red) => {
                    assert!(lowered, "{g}: {red:?}");
                    assert_eq!((red.requested, red.used, used.fit.n), (2, 1, 1), "{g}");
                    assert!(red.reasons[0].contains(why), "{g}: {:?}", red.reasons);
                    assert_eq!(used.fit.loss, one.fit.loss, "{g}: the order-1 fit itself");
                }
                None => {
                    assert!(!lowered, "{g}: kept");
                    assert_eq!(used.fit.loss, first.fit.loss);
                    assert!(
                        one.fit.loss > 1.1 * first.fit.loss && one.fit.loss > 1e-7,
                        "{g}"
                    );
                }
            }
        }
    }

    /// A relay record of `g` under the biased relay (1.2, -0.8) with `hysteresis` (none at 0),
    /// `duration` s at dt = 0.01, measurement noise `noise_std` from `seed`; the switching
    /// list as the relay test logged it.
    fn relay_record(
        g: &str,
        hysteresis: f64,
        duration: f64,
        noise_std: f64,
        seed: u64,
    ) -> Experiment {
        let e = RelayExperiment {
            relay: Relay {
                high: 1.2,
                low: -0.8,
                hysteresis,
            },
            integrator: false,
            duration,
            dt: 0.01,
            sampled: false,
            noise_std,
            seed,
            load: None,
        };
        let rec = relay_experiment(&Plant::parse(g).unwrap(), &e).unwrap();
        Experiment {
            t: rec.t,
            u: rec.u,
            y: rec.y,
            switches: rec.switches,
            dt: 0.01,
            hysteresis: (hysteresis > 0.0).then_some(hysteresis),
            square: None,
        }
    }

    /// The lowest order as good is taken, not the lowest: a noise-free record of
    /// `e^(-0.5 s)/((2s+1)(s+1)(0.01s+1))` fitted at order 3 has a right-half-plane pole
    /// (J = 8.5e-10) that the order-2 fit (J = 2.7e-10) does not; the order-1 fit (J = 7.9e-4,
    /// about 1e6 times the order-3 loss) is not as good, so the order is lowered to 2, not 1.
    #[test]
    fn an_order_is_lowered_to_the_lowest_that_fits_as_well() {
        use super::super::identify::tests::{rec, settings};
        let o = IdentOptions::default();
        let x = rec("exp(-0.5s)/((2s+1)*(s+1)*(0.01s+1))", false, 40.0);
        let s = settings(Some(3), None);
        let first = super::super::identify_with(&x, &s, &o).unwrap();
        let one = super::super::identify_with(&x, &settings(Some(1), None), &o).unwrap();
        let two = super::super::identify_with(&x, &settings(Some(2), None), &o).unwrap();
        assert_eq!(first.plant.rhp_poles(), 1, "{}", first.plant);
        assert!(one.fit.loss > 1e3 * first.fit.loss && one.fit.loss > 1e-7);
        assert!(two.fit.loss <= 1.1 * first.fit.loss && two.plant.rhp_poles() == 0);
        let (used, red) = supported_order(&x, &s, &o, first);
        let red = red.expect("lowered");
        assert_eq!((red.requested, red.used, used.fit.n), (3, 2, 2));
        assert!(red.reasons[0].contains("1 right-half-plane pole(s) that the order-2 model"));
        assert_eq!(used.fit.loss, two.fit.loss);
    }

    /// The automatic order is one the support check keeps: the smallest structure at the
    /// noise floor, else the AIC's, with spurious poles passed over. On records of the lags
    /// above, noise-free and with sigma = 1e-4, the choice refitted at its own fixed order is
    /// not lowered, and `supported_order` hands the automatic choice back as it is.
    #[test]
    fn the_automatic_order_is_one_the_support_check_keeps() {
        use super::super::identify::tests::settings;
        let o = IdentOptions::default();
        for g in [
            "exp(-0.5s)/((2s+1)*(0.03s+1))",
            "exp(-1s)/((2s+1)*(0.05s+1))",
            "exp(-0.5s)/((2s+1)*(s+1)*(0.01s+1))",
        ] {
            for sigma in [0.0, 1e-4] {
                let x = relay_record(g, 1e-3, 40.0, sigma, 3);
                let auto = settings(None, None);
                let chosen = super::super::identify_with(&x, &auto, &o).unwrap();
                let (n, m) = (chosen.fit.n, chosen.fit.m);
                let (same, red) = supported_order(&x, &auto, &o, chosen.clone());
                assert!(
                    red.is_none() && same.fit.loss == chosen.fit.loss,
                    "{g} {sigma}"
                );
                let fixed = settings(Some(n), Some(m));
                let refit = super::super::identify_with(&x, &fixed, &o).unwrap();
                let (kept, red) = supported_order(&x, &fixed, &o, refit);
                assert!(red.is_none(), "{g} {sigma}: ({n}, {m}) lowered: {red:?}");
                assert_eq!((kept.fit.n, kept.fit.m), (n, m), "{g} {sigma}");
            }
        }
    }

    /// `y` of `k e^(-theta s)/(tau s + 1) + d` from rest under the piecewise-constant input of
    /// `switches` (`u = 0` before the first), in closed form: each jump `du` at `s_j` adds
    /// `du (d + k (1 - e^(-(t - s_j - theta)/tau)))` from `t = s_j + theta` on (at it included).
    fn lag_response(k: f64, tau: f64, d: f64, theta: f64, switches: &[(f64, f64)], t: f64) -> f64 {
        let mut prev = 0.0;
        let mut y = 0.0;
        for &(s, u) in switches {
            let (du, age) = (u - prev, t - s - theta);
            if age >= 0.0 {
                y += du * (d + k * (1.0 - (-age / tau).exp()));
            }
            prev = u;
        }
        y
    }

    /// simulate_input against the closed form: switches between the samples, one whose delayed
    /// instant is a sample exactly (dt, theta and the switch binary fractions), two in one
    /// sample interval, one before the record starts, a biproper model (its direct term sees
    /// the new level at the delayed switch instant itself), and a nonzero initial state.
    #[test]
    fn simulate_input_is_the_exact_response_to_the_switches() {
        let sw = [
            (-0.3, 0.7),
            (0.23, 1.0),
            (1.5, -0.5),
            (2.01, 0.4),
            (2.07, 1.3),
            (4.6, 0.2),
        ];
        let t: Vec<f64> = (0..64).map(|k| 0.5 + 0.125 * k as f64).collect();
        for (model, k, tau, d) in [
            ("2 exp(-0.5s)/(3s+1)", 2.0, 3.0, 0.0),
            // (s + 2)/(s + 1) = 1 + 1/(s + 1)
            ("(s+2) exp(-0.5s)/(s+1)", 1.0, 1.0, 1.0),
        ] {
            let g = Plant::parse(model).unwrap();
            let n = StateSpace::from_tf(&g.tf).unwrap().order();
            // from rest at t = 0.5 with the first switch's level already held for 0.3 s: start
            // from the state that level leaves there (the first-order lag, x = y - d u)
            let y0 = lag_response(k, tau, d, 0.5, &sw[..1], 0.5) - d * 0.7;
            let ss = StateSpace::from_tf(&g.tf).unwrap();
            let x0: Vec<f64> = (0..n).map(|_| y0 / ss.c[0]).collect();
            let y = simulate_input(&g, &sw, &t, &x0);
            assert_eq!(y.len(), t.len());
            for (i, (&ti, &yi)) in t.iter().zip(&y).enumerate() {
                let want = lag_response(k, tau, d, 0.5, &sw, ti);
                assert!(
                    (yi - want).abs() < 1e-12,
                    "{model} t[{i}] = {ti}: {yi} vs {want}"
                );
            }
        }
        // a single sample: the output there, nothing propagated
        let g = Plant::parse("2 exp(-0.5s)/(3s+1)").unwrap();
        let c = StateSpace::from_tf(&g.tf).unwrap().c[0];
        assert_eq!(simulate_input(&g, &sw, &[0.5], &[0.25]), vec![0.25 * c]);
        // a free response: no switches, x0 = 1 of a lag with its pole at -1/3
        let g = Plant::parse("2/(3s+1)").unwrap();
        let c = StateSpace::from_tf(&g.tf).unwrap().c[0];
        let y = simulate_input(&g, &[], &t, &[1.0]);
        for (&ti, &yi) in t.iter().zip(&y) {
            assert!((yi - c * (-(ti - 0.5) / 3.0).exp()).abs() < 1e-13);
        }
    }

    /// A model whose response overflows is NaN from there on, the length kept; a fast unstable
    /// pole over a long record.
    #[test]
    fn simulate_input_stops_at_an_overflow() {
        let g = Plant::parse("1/(s-50)").unwrap();
        let t: Vec<f64> = (0..400).map(|k| 0.1 * k as f64).collect();
        let y = simulate_input(&g, &[(0.0, 1.0)], &t, &[0.0]);
        assert_eq!(y.len(), 400);
        // (e^(50 t) - 1)/50 passes f64::MAX near t = 14.1
        assert!(y[..140].iter().all(|v| v.is_finite()));
        assert!(y[150..].iter().all(|v| v.is_nan()));
        let want = ((50.0f64 * 2.0).exp() - 1.0) / 50.0;
        assert!((y[20] - want).abs() < 1e-9 * want, "{} vs {want}", y[20]);
    }

    #[test]
    fn nrms_by_hand() {
        // mean 2.5, squared error 1, variance sum 5
        let r = nrms(&[1.0, 2.0, 3.0, 4.0], &[1.0, 2.0, 3.0, 5.0]);
        assert!((r - 0.2f64.sqrt()).abs() < 1e-15);
        assert_eq!(nrms(&[2.0, 2.0], &[2.0, 2.0]), 0.0);
        // a constant record against a model off by 1: the floor of the denominator
        assert!(nrms(&[2.0, 2.0], &[3.0, 3.0]) > 1e100);
    }

    /// The first-order unstable model 1/(s - 0.5): in each segment `[a, b)` the output is the
    /// forced response from zero state at `t_a` plus `e^(0.5 (t - t_a))` times the least-squares
    /// multiple `sum f e / sum f^2` of the free response (closed forms); the segments are
    /// `round(P/dt)` samples long, at least `2 n + 2`.
    #[test]
    fn segments_refit_the_initial_state_in_closed_form() {
        let g = Plant::parse("exp(-0.3s)/(s-0.5)").unwrap();
        let sw = vec![(0.0, 1.0), (0.71, -1.0), (1.93, 1.0), (2.8, -1.0)];
        let t: Vec<f64> = (0..90).map(|k| 0.05 * k as f64).collect();
        let y: Vec<f64> = t.iter().map(|t| (1.3 * t).sin() + 0.2 * t).collect();
        let x = Experiment {
            t: t.clone(),
            u: vec![0.0; 90],
            y: y.clone(),
            switches: sw.clone(),
            dt: 0.05,
            hysteresis: None,
            square: None,
        };
        // the forced response of 1/(s - a) from zero at t0 under the delayed switches
        let forced = |t0: f64, ti: f64| -> f64 {
            let lvl = |s: f64| {
                sw.iter()
                    .filter(|p| p.0 + 0.3 <= s)
                    .last()
                    .map_or(0.0, |p| p.1)
            };
            // breakpoints of the delayed input inside (t0, ti)
            let mut pts = vec![t0];
            pts.extend(sw.iter().map(|p| p.0 + 0.3).filter(|&c| c > t0 && c < ti));
            pts.push(ti);
            pts.windows(2)
                .map(|w| lvl(w[0]) * ((0.5 * (ti - w[0])).exp() - (0.5 * (ti - w[1])).exp()) / 0.5)
                .sum()
        };
        for (period, len) in [(1.23, 25), (0.02, 4)] {
            let out = segment_response(&x, &g, period, 0);
            let mut a = 0;
            while a + 1 < t.len() {
                let b = (a + len).min(t.len());
                let f: Vec<f64> = (a..b).map(|k| (0.5 * (t[k] - t[a])).exp()).collect();
                let e: Vec<f64> = (a..b).map(|k| y[k] - forced(t[a], t[k])).collect();
                let dd = f.iter().zip(&e).map(|(f, e)| f * e).sum::<f64>()
                    / f.iter().map(|f| f * f).sum::<f64>();
                for k in a..b {
                    let want = forced(t[a], t[k]) + dd * f[k - a];
                    assert!(
                        (out[k] - want).abs() < 1e-9,
                        "P {period}, t[{k}]: {} vs {want}",
                        out[k]
                    );
                }
                a = b;
            }
        }
        // an overflowing segment is left undefined: e^(50 t) over a 20 s period
        let fast = Plant::parse("1/(s-50)").unwrap();
        let long = Experiment {
            t: (0..400).map(|k| 0.1 * k as f64).collect(),
            u: vec![0.0; 400],
            y: vec![0.0; 400],
            switches: vec![(0.0, 1.0)],
            dt: 0.1,
            hysteresis: None,
            square: None,
        };
        assert!(segment_response(&long, &fast, 20.0, 0)
            .iter()
            .all(|v| v.is_nan()));
        // from a later sample: the samples before it stay undefined
        let later = segment_response(&x, &g, 1.23, 30);
        assert!(
            later[..30].iter().all(|v| v.is_nan()) && later[30..].iter().all(|v| v.is_finite())
        );
    }

    /// A relay record's skeleton: the levels `+-1` switching every second over `duration` from
    /// t = 100 s (what predicted_cycle reads: the levels, hysteresis, dt and span).
    fn skeleton(duration: f64, dt: f64, hysteresis: Option<f64>) -> Experiment {
        let n = (duration / dt).round() as usize + 1;
        Experiment {
            t: (0..n).map(|k| 100.0 + k as f64 * dt).collect(),
            u: vec![0.0; n],
            y: vec![0.0; n],
            switches: vec![(100.0, 1.0), (101.0, -1.0), (102.0, 1.0)],
            dt,
            hysteresis,
            square: None,
        }
    }

    /// The model's cycle under the record's relay against closed forms (METHODS 3.5): a
    /// symmetric relay +-h on `K e^(-theta s)/(tau s + 1)` gives `a = K h (1 - e^(-theta/tau))`,
    /// `P = 2 tau ln(2 e^(theta/tau) - 1)`; with an integrator in front of `K e^(-theta s)` a
    /// triangle of `a = K h theta`, `P = 4 theta`; around a P inner loop of gain k, the delay-free
    /// `K/(tau s + 1)` is `T = K'/(tau' s + 1)` (`K' = kK/(1 + kK)`, `tau' = tau/(1 + kK)`) and
    /// hysteresis eps holds y between `+-eps`: `a = eps`, `P = 2 tau' ln((K'h + eps)/(K'h - eps))`.
    #[test]
    fn predicted_cycles_in_closed_form() {
        use super::super::identify::tests::settings;
        let (s, o) = (settings(Some(1), None), IdentOptions::default());
        let x = skeleton(40.0, 0.001, None);
        let g = Plant::parse("2 exp(-0.5s)/(3s+1)").unwrap();
        let c = predicted_cycle(&x, &g, &s, &o).unwrap();
        let (a, p) = (
            2.0 * (1.0 - (-0.5f64 / 3.0).exp()),
            6.0 * (2.0 * (0.5f64 / 3.0).exp() - 1.0).ln(),
        );
        assert!((c.amplitude - a).abs() < 1e-3 * a, "{} vs {a}", c.amplitude);
        assert!((c.period - p).abs() < 1e-6 * p, "{} vs {p}", c.period);
        let si = IdentSettings {
            integrator: true,
            ..s.clone()
        };
        let c = predicted_cycle(&x, &Plant::parse("2 exp(-0.5s)").unwrap(), &si, &o).unwrap();
        assert!((c.amplitude - 1.0).abs() < 2e-3, "{}", c.amplitude);
        assert!((c.period - 2.0).abs() < 1e-6, "{}", c.period);
        let xh = skeleton(20.0, 0.0005, Some(0.1));
        let oi = IdentOptions {
            inner_gain: Some(3.0),
            ..o.clone()
        };
        let g = Plant::parse("2 exp(-0.05s)/(3s+1)").unwrap();
        let c = predicted_cycle(&xh, &g, &s, &oi).unwrap();
        let (a, p) = euler_inner_cycle(2.0, 3.0, 0.05, 3.0, 0.1);
        assert!((c.amplitude - a).abs() < 5e-3 * a, "{} vs {a}", c.amplitude);
        assert!((c.period - p).abs() < 1e-3 * p, "{} vs {p}", c.period);
        // the record's relay with its hysteresis, without the inner loop: the lag itself
        let c = predicted_cycle(&xh, &Plant::parse("2/(3s+1)").unwrap(), &s, &o).unwrap();
        let p = 6.0 * ((2.0 + 0.1) / (2.0 - 0.1f64)).ln();
        assert!((c.period - p).abs() < 1e-6 * p, "{} vs {p}", c.period);
        // a model the relay cannot hold: no cycle, and why
        let e = predicted_cycle(&x, &Plant::parse("exp(-0.5s)/(s-5)").unwrap(), &s, &o);
        assert!(e
            .unwrap_err()
            .contains("the model diverges under the relay"));
        // a held input without its square element's figures
        let mut held = skeleton(40.0, 0.01, None);
        held.switches.push((103.0, 0.5));
        let e = predicted_cycle(&held, &g, &s, &o).unwrap_err();
        assert!(e.contains("square element"), "{e}");
        // with them: METHODS 11.4's type III plant under the signed square (kq = 1, umax = 50)
        // oscillates at w = 1.1551 rad/s (the integration suite's engine test, to 1 %)
        held.square = Some(super::super::SquareParams {
            kq: 1.0,
            bias: 0.0,
            umax: 50.0,
            kick: 0.05,
            kick_time: 0.5,
        });
        let g3 = Plant::parse("(2s+1)*exp(-0.2s)/(s^2-0.4s+1)").unwrap();
        let c = predicted_cycle(&held, &g3, &s, &o).unwrap();
        let p = std::f64::consts::TAU / 1.1551;
        assert!((c.period - p).abs() < 0.01 * p, "{} vs {p}", c.period);
        // a plant the element cannot hold diverges
        let e = predicted_cycle(
            &held,
            &Plant::parse("exp(-s)/((s-5)(s-6))").unwrap(),
            &s,
            &o,
        );
        assert!(e.unwrap_err().contains("diverges"));
    }

    /// A second method for the inner-loop relay test: explicit Euler at h = 1e-5 of
    /// `tau y' = -y + K u(t - theta)`, `u = k (v - y)`, the relay `v = +-1` with hysteresis eps on
    /// `e = -y`, over 8 s; the amplitude and period of the last full cycle (error O(h)).
    fn euler_inner_cycle(kg: f64, tau: f64, theta: f64, k: f64, eps: f64) -> (f64, f64) {
        let h = 1e-5;
        let lag = (theta / h).round() as usize;
        let mut hist = std::collections::VecDeque::from(vec![0.0; lag]);
        let (mut y, mut v) = (0.0, 1.0);
        let mut ups = Vec::new();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut last = 0.0;
        for i in 0..800_000 {
            let t = i as f64 * h;
            if v > 0.0 && y > eps {
                v = -1.0;
            } else if v < 0.0 && y < -eps {
                v = 1.0;
                ups.push(t);
                last = 0.5 * (hi - lo);
                (lo, hi) = (f64::INFINITY, f64::NEG_INFINITY);
            }
            hist.push_back(k * (v - y));
            let u = hist.pop_front().unwrap();
            y += h * (-y + kg * u) / tau;
            (lo, hi) = (lo.min(y), hi.max(y));
        }
        let n = ups.len();
        (last, ups[n - 1] - ups[n - 2])
    }

    /// An identified model of a noise-free biased-relay record of 2 e^(-0.5 s)/(3 s + 1).
    fn identified(duration: f64) -> (Experiment, Identified) {
        use super::super::identify::tests::{rec, settings};
        let x = rec("2 exp(-0.5s)/(3s+1)", false, duration);
        let r = super::super::identify_with(&x, &settings(Some(1), None), &IdentOptions::default())
            .unwrap();
        (x, r)
    }

    /// The cycle check: relative errors and the 2 % bound on each, either sign.
    #[test]
    fn the_cycle_check_by_hand() {
        let (_, r) = identified(40.0);
        let (ma, mp) = (r.relay.amplitude, r.relay.period);
        let at = |fa: f64, fp: f64| {
            let mut c = r.relay.clone();
            c.amplitude = fa * ma;
            c.period = fp * mp;
            check_cycle(&r, &c)
        };
        let k = at(1.019, 0.981);
        assert_eq!((k.measured_amplitude, k.measured_period), (ma, mp));
        assert_eq!(
            (k.predicted_amplitude, k.predicted_period),
            (1.019 * ma, 0.981 * mp)
        );
        assert!(
            (k.amplitude_error - 0.019).abs() < 1e-12 && (k.period_error + 0.019).abs() < 1e-12
        );
        assert!(k.ok);
        for (fa, fp) in [(1.021, 1.0), (0.979, 1.0), (1.0, 1.021), (1.0, 0.979)] {
            assert!(!at(fa, fp).ok, "{fa} {fp}");
        }
    }

    /// What the experiment supports, for the four kinds of record.
    #[test]
    fn support_by_kind_of_record() {
        use super::super::identify::tests::settings;
        let (_, mut r) = identified(40.0);
        let s = settings(Some(1), None);
        let w = 2.0 * std::f64::consts::PI / r.relay.period;
        let o = IdentOptions::default();
        let biased = support(&r, &s, &o);
        assert!(biased.dc && biased.low == 0.0 && biased.high == w && biased.w90.is_none());
        assert_eq!(biased.relay_frequency, w);
        assert!(biased.note.starts_with("DC"), "{}", biased.note);
        let oi = IdentOptions {
            inner_gain: Some(1.0),
            ..o.clone()
        };
        let inner = support(&r, &s, &oi);
        assert!(!inner.dc && inner.low == w && inner.high == w);
        assert!(inner.note.contains("inner loop"), "{}", inner.note);
        let si = IdentSettings {
            integrator: true,
            ..s.clone()
        };
        let int = support(&r, &si, &o);
        assert!(!int.dc && int.low == w && int.w90 == Some(w));
        assert!(int.note.contains("w90"), "{}", int.note);
        r.relay.static_gain = None;
        let sym = support(&r, &s, &o);
        assert!(!sym.dc && sym.low == w && sym.w90.is_none());
        assert!(sym.note.contains("symmetric"), "{}", sym.note);
    }

    /// The band a record resolves: up to 100 x the relay frequency or pi/dt, whichever is lower.
    #[test]
    fn band_check_at_both_limits() {
        let x = skeleton(10.0, 0.01, None);
        let tau = std::f64::consts::TAU;
        let pole = |p: f64| Plant::parse(&format!("1/(s+{p})")).unwrap();
        // relay frequency 1 rad/s: the limit is 100 rad/s
        assert!(band_check(&pole(90.0), &x, tau).is_none());
        let why = band_check(&pole(150.0), &x, tau).unwrap();
        assert!(
            why.contains("-150.0000") && why.contains("100.0000"),
            "{why}"
        );
        // relay frequency 4 pi: 100 x it is above pi/dt = 314.16
        assert!(band_check(&pole(300.0), &x, 0.5).is_none());
        let why = band_check(&pole(320.0), &x, 0.5).unwrap();
        assert!(why.contains("314.1593"), "{why}");
        // dt from the span: 10 s over 1000 steps, whatever the field says
        let odd = Experiment {
            dt: 1.0,
            ..x.clone()
        };
        assert!(band_check(&pole(300.0), &odd, 0.5).is_none());
        let one = Experiment {
            t: vec![0.0],
            ..x.clone()
        };
        assert!(band_check(&pole(1e6), &one, 0.5).is_none());
        // two samples are enough for a step: dt = 0.01, limit pi/dt = 314.16
        let two = Experiment {
            t: vec![0.0, 0.01],
            ..x
        };
        assert!(band_check(&pole(320.0), &two, 0.5)
            .unwrap()
            .contains("314.1593"));
    }

    /// The type check: a relay record's negative DC ratio allows type I only; a held input
    /// (the square element oscillating) types II and III; a positive ratio says nothing.
    #[test]
    fn type_check_by_model_type() {
        let (x, mut r) = identified(40.0);
        let ty = |r: &Identified, x: &Experiment| type_check(x, r).map(|t| (t.ok, t.model_type));
        assert_eq!(ty(&r, &x), None, "a positive DC ratio");
        r.relay.static_gain = Some(-0.7);
        let cases = [
            ("exp(-0.5s)/(s-1)", "I"),
            ("exp(-0.5s)/((s-1)(s-2))", "II"),
            ("exp(-0.5s)/(s^2-s+1)", "III"),
            ("exp(-0.5s)/(s+1)", "stable"),
            ("exp(-0.5s)/s", "integrating"),
            ("1/((s-1)(s-2)(s-3))", "unstable"),
        ];
        for (g, t) in cases {
            r.plant = Plant::parse(g).unwrap();
            assert_eq!(ty(&r, &x), Some((t == "I", t.to_string())), "{g}");
            let t2 = type_check(&x, &r).unwrap();
            assert!(t2.evidence.contains("-0.7000"), "{}", t2.evidence);
        }
        let mut held = x.clone();
        held.switches.push((30.0, 0.5));
        for (g, t) in cases {
            r.plant = Plant::parse(g).unwrap();
            assert_eq!(
                ty(&r, &held),
                Some((t == "II" || t == "III", t.to_string())),
                "{g}"
            );
        }
        r.relay.static_gain = None;
        r.plant = Plant::parse("exp(-0.5s)/(s+1)").unwrap();
        assert_eq!(ty(&r, &x), None);
    }

    /// The residual of the true model is at the floor on the data used and on the held-out last
    /// quarter (the refit recovers it); a model of gain 1.1 K from rest is off by exactly 0.1 y,
    /// `0.1 |y| / |y - mean y|`; a record shorter than eight periods has no held-out part.
    #[test]
    fn residuals_of_true_and_scaled_models() {
        use super::super::identify::tests::settings;
        let (s, o) = (settings(Some(1), None), IdentOptions::default());
        let (x, mut r) = identified(60.0);
        let p = r.relay.period;
        let span = x.t[x.t.len() - 1] - x.t[0];
        assert!(span >= 8.0 * p, "{span} {p}");
        let res = residual(&x, &r, &s, &o);
        assert!(res.data_used < 1e-5, "{res:?}");
        assert!(res.held_out.unwrap() < 1e-5, "{res:?}");
        let cut_t = 0.75 * span;
        let from = res.held_out_from.unwrap();
        assert!(
            from >= cut_t && from < cut_t + x.dt + 1e-12,
            "{from} {cut_t}"
        );
        assert!(res.method.contains("from rest") && res.note.is_none());
        r.plant.tf.num = r.plant.tf.num.scale(1.1);
        let scaled = residual(&x, &r, &s, &o);
        let mean = x.y.iter().sum::<f64>() / x.y.len() as f64;
        let want = 0.1 * x.y.iter().map(|y| y * y).sum::<f64>().sqrt()
            / x.y.iter().map(|y| (y - mean).powi(2)).sum::<f64>().sqrt();
        assert!(
            (scaled.data_used - want).abs() < 1e-5 * want,
            "{} vs {want}",
            scaled.data_used
        );
        // the held-out part is refitted, so the scaled gain does not reach it
        assert!(scaled.held_out.unwrap() < 1e-5);
        let (xs, rs) = identified(12.0);
        assert!(12.0 < 8.0 * rs.relay.period);
        let short = residual(&xs, &rs, &s, &o);
        assert!(short.held_out.is_none() && short.held_out_from.is_none());
        assert!(short.note.unwrap().contains("eight periods"));
    }

    /// The refit on a record's first part recovers the plant of a noise-free record: a lag
    /// (a0 fitted), an integrating plant (a0 = 0, dropped) and a relay + integrator record.
    #[test]
    fn refits_on_the_first_part_recover_the_plant() {
        use super::super::identify::tests::{rec, settings};
        let o = IdentOptions::default();
        // the integrating record's fit is good to 1e-3 only (the full record's too)
        for (g, integrator, a0, b0, tol) in [
            ("2 exp(-0.5s)/(3s+1)", false, 1.0 / 3.0, 2.0 / 3.0, 1e-5),
            ("0.5 exp(-0.7s)/s", false, 0.0, 0.5, 1e-3),
            ("2 exp(-0.5s)/(3s+1)", true, 1.0 / 3.0, 2.0 / 3.0, 1e-5),
        ] {
            let x = rec(g, integrator, 60.0);
            let s = IdentSettings {
                integrator,
                ..settings(Some(1), None)
            };
            let r = super::super::identify_with(&x, &s, &o).unwrap();
            for cut in [x.t.len() / 2, 3 * x.t.len() / 4] {
                let m = refit_on(&x, &r, &s, &o, cut).unwrap();
                let want = Plant::parse(g).unwrap();
                for w in [0.1, 1.0] {
                    let (a, b) = (m.freq_response(w), want.freq_response(w));
                    assert!(
                        (a - b).norm() < 10.0 * tol * b.norm(),
                        "{g} {integrator} cut {cut}: {m:?}"
                    );
                }
                let (den, num) = (m.tf.den.coeffs(), m.tf.num.coeffs());
                let lead = den[den.len() - 1];
                assert!((den[0] / lead - a0).abs() < tol && (num[0] / lead - b0).abs() < tol);
            }
        }
    }

    /// A refit sees the record before the cut only: with a switch inside the sample interval
    /// just before the cut sample (after the part's last sample), the refit equals the fit of
    /// that part cut out by hand, its switching list ending at the part's last sample.
    #[test]
    fn a_refit_ignores_a_switch_after_the_parts_last_sample() {
        use super::super::identify::tests::{rec, settings};
        let o = IdentOptions::default();
        let s = settings(Some(1), None);
        let x = rec("2 exp(-0.5s)/(3s+1)", false, 60.0);
        let r = super::super::identify_with(&x, &s, &o).unwrap();
        // an upward switch in the second half, strictly between two samples
        let &(ts, _) = x
            .switches
            .iter()
            .find(|&&(t, v)| t > 30.0 && v > 0.0 && ((t / x.dt) - (t / x.dt).round()).abs() > 0.1)
            .unwrap();
        let cut = x.t.partition_point(|&t| t < ts);
        assert!(x.t[cut - 1] < ts && ts <= x.t[cut]);
        let by_hand = Experiment {
            t: x.t[..cut].to_vec(),
            u: x.u[..cut].to_vec(),
            y: x.y[..cut].to_vec(),
            switches: x.switches.iter().copied().filter(|p| p.0 < ts).collect(),
            ..x.clone()
        };
        let m = refit_on(&x, &r, &s, &o, cut).unwrap();
        let want = refit_on(&by_hand, &r, &s, &o, cut).unwrap();
        assert_eq!(m.tf.num.coeffs(), want.tf.num.coeffs());
        assert_eq!(m.tf.den.coeffs(), want.tf.den.coeffs());
        assert_eq!(m.delay, want.delay);
    }

    /// The rows' noise `e_q = r_q - phi_q . par` of a record whose output is white noise alone,
    /// less that of the noise-free record (the rows are linear in y).
    fn row_noise(
        x: &Experiment,
        n: usize,
        m: usize,
        tr: &super::super::transform::Transform,
        par: &[f64],
    ) -> Vec<f64> {
        let w = windows(x, n, tr);
        let rows = build_rows(x, &w, m, 0.0, tr.integrator, tr.drop_a0, 0.0);
        (0..rows.r.len())
            .map(|q| rows.r[q] - rows.phi[q].iter().zip(par).map(|(a, b)| a * b).sum::<f64>())
            .collect()
    }

    #[test]
    fn the_row_noise_autocorrelation_is_that_of_noisy_records() {
        // second method: the autocorrelation of the rows' noise over 200 records of white noise
        // of unit variance (averaged over the rows too), against the closed form from the
        // kernel weights; for a first-order and a second-order fit, and an integrating one
        use super::super::identify::tests::{rec, settings};
        for (plant, integrator, order) in [
            ("2 exp(-0.5s)/(3s+1)", false, 1),
            ("exp(-0.3s)/((2s+1)*(s+1))", false, 2),
            ("0.5 exp(-0.4s)/(s*(s+1))", true, 1),
        ] {
            // the record starts at t = 100 s (the windows' times are absolute)
            let x0 = rec(plant, integrator, 60.0);
            let x = Experiment {
                t: x0.t.iter().map(|t| t + 100.0).collect(),
                switches: x0.switches.iter().map(|&(t, v)| (t + 100.0, v)).collect(),
                ..x0
            };
            let mut s = settings(Some(order), None);
            s.integrator = integrator;
            let o = IdentOptions::default();
            let r = super::super::identify_with(&x, &s, &o).expect(plant);
            let f = &r.fit;
            let mut tr = transform_for(&x, &s, &o, r.windows.length);
            tr.step = r.windows.step;
            tr.drop_a0 = !s.integrator && f.a[0] == 0.0;
            let off = usize::from(tr.drop_a0);
            let na = f.a.len() - off;
            let par: Vec<f64> = f.a[off..].iter().chain(&f.b).copied().collect();
            let w = windows(&x, f.n, &tr);
            let acf = row_noise_acf(&x, &w, tr.integrator || tr.drop_a0, &par[..na], 1.0);
            assert!(acf.len() >= 3, "{plant}: {} lags", acf.len());
            let quiet = Experiment {
                y: vec![0.0; x.y.len()],
                ..x.clone()
            };
            let base = row_noise(&quiet, f.n, f.m, &tr, &par);
            let mut sums = vec![0.0; acf.len()];
            let mut counts = vec![0usize; acf.len()];
            for seed in 1..=200 {
                let mut noise = crate::sim::Noise::new(seed);
                let noisy = Experiment {
                    y: (0..x.y.len()).map(|_| noise.gaussian()).collect(),
                    ..x.clone()
                };
                let e: Vec<f64> = row_noise(&noisy, f.n, f.m, &tr, &par)
                    .iter()
                    .zip(&base)
                    .map(|(a, b)| a - b)
                    .collect();
                for l in 0..acf.len() {
                    for q in 0..e.len().saturating_sub(l) {
                        sums[l] += e[q] * e[q + l];
                        counts[l] += 1;
                    }
                }
            }
            for l in 0..acf.len() {
                let mc = sums[l] / counts[l] as f64;
                assert!(
                    (mc - acf[l]).abs() < 0.06 * acf[0],
                    "{plant}: lag {l}: {mc} against {} (acf[0] = {})",
                    acf[l],
                    acf[0]
                );
            }
            // the rows overlap: neighbours are correlated, and the first lag is not negligible
            assert!(acf[1].abs() > 0.1 * acf[0], "{plant}: {acf:?}");
        }
    }

    /// The band against the scatter it predicts (a second method: Monte Carlo). 40 seeded noisy
    /// relay records of e^(-0.4 s)/(s - 1) (sigma_v = 0.03, hysteresis 0.1, the switching lists
    /// recorded with the tests, as in the calibration test of the integration suite): the sample
    /// standard deviations of (a0, b0, theta) and of G(0) against the band's mean predictions
    /// (the relay frequency, and so the band's other points, moves by 5 % with the noise; the
    /// mapping to G(jw) is checked by `a_band_point_is_the_linearised_covariance_of_g`). With 40 runs a sample deviation is within about 11 % of the true
    /// one (1/sqrt(2 N)); asserted within a factor 1.45.
    #[test]
    fn the_band_predicts_the_scatter_of_the_estimates() {
        use super::super::identify::tests::settings;
        let (s, o) = (settings(Some(1), None), IdentOptions::default());
        let (mut est, mut pred) = (Vec::new(), vec![0.0; 4]);
        let runs = 40;
        for seed in 1..=runs {
            let x = relay_record("exp(-0.4s)/(s-1)", 0.1, 25.0, 0.03, seed);
            let r = super::super::identify_with(&x, &s, &o).unwrap();
            let band = covariance_band(&x, &r, &s, &o).unwrap();
            let (p0, p1) = (&band.points[0], &band.points[10]);
            let (g0, g1) = (r.plant.freq_response(p0.w), r.plant.freq_response(p1.w));
            assert!((g0.re - p0.re).abs() < 1e-12 && (g1.im - p1.im).abs() < 1e-12);
            assert_eq!((band.level, band.noise_std), (0.95, r.noise_std));
            est.push([r.fit.a[0], r.fit.b[0], r.fit.theta, g0.re]);
            for k in 0..3 {
                pred[k] += band.parameter_std[k] / runs as f64;
            }
            pred[3] += p0.cov[0].sqrt() / runs as f64;
            // the point at DC is real: no imaginary variance
            assert!(p0.w == 0.0 && p0.cov[2].abs() < 1e-20 && p0.cov[1].abs() < 1e-20);
            if seed == 1 {
                let oi = IdentOptions {
                    inner_gain: Some(1.0),
                    ..o.clone()
                };
                assert!(covariance_band(&x, &r, &s, &oi)
                    .unwrap_err()
                    .contains("inner-loop"));
                let mut trimmed = r.clone();
                trimmed.fit.rows_used -= 1;
                assert!(covariance_band(&x, &trimmed, &s, &o)
                    .unwrap_err()
                    .contains("trimmed"));
            }
        }
        for k in 0..4 {
            let m = est.iter().map(|e| e[k]).sum::<f64>() / runs as f64;
            let sd =
                (est.iter().map(|e| (e[k] - m).powi(2)).sum::<f64>() / (runs - 1) as f64).sqrt();
            let ratio = pred[k] / sd;
            assert!(
                (1.0 / 1.45..1.45).contains(&ratio),
                "{k}: {} vs {sd}",
                pred[k]
            );
        }
    }

    /// The band's Jacobian by a second route: `(J'J)^-1 J' A J (J'J)^-1` from the rows'
    /// regressors and a delay column by Richardson's extrapolation of central differences of
    /// the rows' prediction (steps 2e-4 and 1e-4, error O(h^4), against the band's single
    /// step of `1e-4 max(theta, 0.01 P)`), on noisy relay records (sigma 0.01): a first-order
    /// fit with a delay of five samples, and the integrating refit of a plain record, whose
    /// `a_0 = 0` is dropped from the parameters and whose rows start at the first output
    /// transform. The parameters' deviations to 1e-5: the band's own step (5e-6 for the first)
    /// leaves 1e-8 of the delay column, which the nearly collinear columns amplify about
    /// seventyfold; a step of 2e-3 is off by 1e-4. A fit with one window more than its
    /// parameters (delay included) gets no band, and says why.
    #[test]
    fn the_band_is_the_sandwich_of_the_fits_jacobian() {
        use super::super::identify::tests::settings;
        let o = IdentOptions::default();
        for (g, order, dropped) in [
            ("2 exp(-0.05s)/(s+1)", 1, false),
            ("0.5 exp(-0.4s)/(s*(s+1))", 2, true),
        ] {
            let x = relay_record(g, 0.0, 40.0, 1e-3, 7);
            let s = settings(Some(order), None);
            let r = super::super::identify_with(&x, &s, &o).unwrap();
            let f = &r.fit;
            assert_eq!(f.a[0] == 0.0, dropped, "{g}: {:?}", f.a);
            let band = covariance_band(&x, &r, &s, &o).unwrap();
            let mut tr = transform_for(&x, &s, &o, r.windows.length);
            tr.step = r.windows.step;
            let w = windows(&x, f.n, &tr);
            let off = usize::from(dropped);
            let par: Vec<f64> = f.a[off..].iter().chain(&f.b).copied().collect();
            let rows = |th: f64| build_rows(&x, &w, f.m, th, false, dropped, 0.0);
            let predict = |th: f64| -> Vec<f64> {
                rows(th)
                    .phi
                    .iter()
                    .map(|row| row.iter().zip(&par).map(|(a, b)| a * b).sum())
                    .collect()
            };
            let central = |h: f64| -> Vec<f64> {
                let (p, m) = (predict(f.theta + h), predict(f.theta - h));
                p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * h)).collect()
            };
            let (d1, d2) = (central(2e-4), central(1e-4));

            let r0 = rows(f.theta);
            let (q, p) = (r0.r.len(), par.len());
            let jac = DMatrix::from_fn(q, p + 1, |i, k| {
                if k < p {
                    r0.phi[i][k]
                } else {
                    (4.0 * d2[i] - d1[i]) / 3.0
                }
            });
            let acf = row_noise_acf(&x, &w, dropped, &par[..f.a.len() - off], r.noise_std);
            let cov = sandwich_covariance(jac, &acf).unwrap();
            assert_eq!(band.parameter_std.len(), p + 1, "{g}");
            for (k, sd) in band.parameter_std.iter().enumerate() {
                let want = cov[(k, k)].sqrt();
                assert!(
                    (sd - want).abs() < 1e-5 * want,
                    "{g}: parameter {k}: {sd} against {want}"
                );
            }
            // the least window step that leaves p + 1 windows, then p + 2
            let count = |step: f64| {
                let mut t = tr;
                t.step = step;
                windows(&x, f.n, &t).t0.len()
            };
            let step_for = |n: usize| {
                (1..)
                    .map(|k| k as f64 * x.dt)
                    .find(|&st| count(st) <= n)
                    .unwrap()
            };
            for (n, ok) in [(p + 1, false), (p + 2, true)] {
                let mut few = r.clone();
                few.windows.step = step_for(n);
                let mut t = tr;
                t.step = few.windows.step;
                assert_eq!(windows(&x, f.n, &t).t0.len(), n, "{g}");
                match covariance_band(&x, &few, &s, &o) {
                    Ok(_) => assert!(ok, "{g}: a band from {n} windows"),
                    Err(e) => assert!(!ok && e.contains("too few windows"), "{g}: {n}: {e}"),
                }
            }
        }
    }

    /// METHODS 11.4's type III plant.
    const TYPE_III: &str = "(2s+1)*exp(-0.2s)/(s^2-0.4s+1)";

    /// A noise-free record of [`TYPE_III`] under the square element (kq = 1, a kick of 0.05 at
    /// 0.5 s), 40 s at dt = 0.01, its times shifted by `shift`.
    fn type_iii_square_record(shift: f64) -> Experiment {
        use crate::sim::experiment::{
            process_experiment, ExperimentOutcome, OperatingPoint, ProcessExperiment,
        };
        let q = super::super::SquareParams {
            kq: 1.0,
            bias: 0.0,
            umax: 50.0,
            kick: 0.05,
            kick_time: 0.5,
        };
        let lp = crate::process::LinearProcess::new(&Plant::parse(TYPE_III).unwrap()).unwrap();
        let op = OperatingPoint {
            x: vec![0.0; 2],
            u: 0.0,
            y: 0.0,
        };
        let pe = ProcessExperiment {
            element: q.element(),
            duration: 40.0,
            dt: 0.01,
            step: 0.01,
            noise_std: 0.0,
            seed: 1,
            load: None,
        };
        let ExperimentOutcome::Record(r) = process_experiment(&lp, &op, &pe).unwrap() else {
            panic!("the square element diverged")
        };
        let t = r.t.iter().map(|t| t + shift).collect();
        let mut x = Experiment::from_record(t, r.u, r.y, None, true).unwrap();
        x.square = Some(q);
        x
    }

    /// The type check steers the automatic order (METHODS 12.1 step 4): on the square-element
    /// record of the type III plant, the automatic choice passes and comes back as it is; a
    /// first-order model put in its place (type I, which an oscillating square-element record
    /// excludes) is replaced by the best structure by AIC whose type agrees, refitted at that
    /// structure's order and numerator: (2, 1), the plant's own, within 1e-2 of its
    /// coefficients (b0 comes back 0.993). A fixed order is never steered.
    #[test]
    fn the_type_check_steers_the_automatic_order() {
        use super::super::identify::tests::settings;
        let x = type_iii_square_record(0.0);
        let o = IdentOptions::default();
        let auto = settings(None, None);
        let r = super::super::identify_with(&x, &auto, &o).unwrap();
        let (same, note) = steer_by_type(&x, &auto, &o, r.clone());
        assert!(note.is_none(), "{note:?}");
        assert_eq!((same.fit.n, same.fit.m), (r.fit.n, r.fit.m));
        let first = super::super::identify_with(&x, &settings(Some(1), Some(0)), &o).unwrap();
        assert_eq!(type_check(&x, &first).map(|t| t.ok), Some(false));
        let mut wrong = r.clone();
        wrong.plant = first.plant.clone();
        wrong.fit = first.fit.clone();
        let (steered, note) = steer_by_type(&x, &auto, &o, wrong.clone());
        let note = note.expect("steered");
        assert!(
            note.contains("is type I,") && note.contains("(2, 1)"),
            "{note}"
        );
        assert_eq!((steered.fit.n, steered.fit.m), (2, 1));
        assert!(type_check(&x, &steered).unwrap().ok);
        // (2 s + 1) e^(-0.2 s)/(s^2 - 0.4 s + 1)
        let (a, b) = (&steered.fit.a, &steered.fit.b);
        for (v, want) in [(a[0], 1.0), (a[1], -0.4), (b[0], 1.0), (b[1], 2.0)] {
            assert!((v - want).abs() < 1e-2, "{a:?} {b:?}");
        }
        assert!((steered.fit.theta - 0.2).abs() < 1e-2);
        let (kept, note) = steer_by_type(&x, &settings(Some(1), Some(0)), &o, wrong);
        assert!(note.is_none() && kept.fit.n == 1);
    }

    /// The prediction replays the record's own experiment: for the true model, a record that
    /// starts at t = 100 s gives the measured figures again, to rounding (the same duration
    /// and sampling; a cycle still settling, so a longer replay would differ). A biased relay
    /// on a lightly damped plant, and METHODS 11.4's type III plant under the square element.
    #[test]
    fn the_prediction_replays_the_records_experiment() {
        use super::super::identify::tests::settings;
        let (s, o) = (settings(Some(1), None), IdentOptions::default());
        let shift = |v: Vec<f64>| v.into_iter().map(|t| t + 100.0).collect::<Vec<f64>>();
        let g = Plant::parse("exp(-0.3s)/(s^2+0.4s+1)").unwrap();
        let e = RelayExperiment {
            relay: Relay {
                high: 1.2,
                low: -0.8,
                hysteresis: 0.05,
            },
            integrator: false,
            duration: 30.0,
            dt: 0.01,
            sampled: false,
            noise_std: 0.0,
            seed: 1,
            load: None,
        };
        let rec = relay_experiment(&g, &e).unwrap();
        let x = Experiment {
            t: shift(rec.t),
            u: rec.u,
            y: rec.y,
            switches: rec.switches.iter().map(|&(t, u)| (t + 100.0, u)).collect(),
            dt: 0.01,
            hysteresis: Some(0.05),
            square: None,
        };
        let (m, p) = (
            relay_figures(&x).unwrap(),
            predicted_cycle(&x, &g, &s, &o).unwrap(),
        );
        assert!(
            (m.period - p.period).abs() < 1e-9 * m.period,
            "{m:?}\n{p:?}"
        );
        assert!(
            (m.amplitude - p.amplitude).abs() < 1e-9 * m.amplitude,
            "{m:?}\n{p:?}"
        );
        let g3 = Plant::parse(TYPE_III).unwrap();
        let x = type_iii_square_record(100.0);
        let (m, p) = (
            relay_figures(&x).unwrap(),
            predicted_cycle(&x, &g3, &s, &o).unwrap(),
        );
        assert!(
            (m.period - p.period).abs() < 1e-9 * m.period,
            "{m:?}\n{p:?}"
        );
        assert!(
            (m.amplitude - p.amplitude).abs() < 1e-9 * m.amplitude,
            "{m:?}\n{p:?}"
        );
    }

    /// exp(-0.4s)/(s-1) under a biased relay (1.2, -0.8), 30 s at dt = 0.01.
    fn unstable_fopdt_relay() -> (Plant, RelayExperiment) {
        let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
        let e = RelayExperiment {
            relay: Relay {
                high: 1.2,
                low: -0.8,
                hysteresis: 0.0,
            },
            integrator: false,
            duration: 30.0,
            dt: 0.01,
            sampled: false,
            noise_std: 0.0,
            seed: 1,
            load: None,
        };
        (g, e)
    }

    /// The residual of the record's own plant `g`, put in place of the fitted model.
    fn true_model_residual(
        g: &Plant,
        x: &Experiment,
        s: &IdentSettings,
        o: &IdentOptions,
    ) -> Residual {
        let mut r = super::super::identify_with(x, s, o).unwrap();
        r.plant = g.clone();
        residual(x, &r, s, o)
    }

    /// The plain relay record of [`unstable_fopdt_relay`] (3001 samples from t = 0).
    fn unstable_fopdt_record() -> (Plant, Experiment) {
        let (g, e) = unstable_fopdt_relay();
        let rec = crate::sim::relay::relay_experiment(&g, &e).unwrap();
        let x = Experiment {
            t: rec.t,
            u: rec.u,
            y: rec.y,
            switches: rec.switches,
            dt: 0.01,
            hysteresis: None,
            square: None,
        };
        (g, x)
    }

    /// The residual of an inner-loop record (the model's inner loop under the recorded relay
    /// output): at the floor for the true model, for a record from t = 0 and the same record
    /// from t = 100 s.
    #[test]
    fn the_residual_of_an_inner_loop_record() {
        use super::super::identify::tests::settings;
        let (g, e) = unstable_fopdt_relay();
        let rec = crate::sim::inner::inner_relay_experiment(&g, &e, 2.0).unwrap();
        let o = IdentOptions {
            inner_gain: Some(2.0),
            ..IdentOptions::default()
        };
        let s = settings(Some(1), None);
        for t0 in [0.0, 100.0] {
            let x = Experiment {
                t: rec.t.iter().map(|t| t + t0).collect(),
                u: rec.u.clone(),
                y: rec.y.clone(),
                switches: rec.switches.iter().map(|&(t, u)| (t + t0, u)).collect(),
                dt: 0.01,
                hysteresis: None,
                square: None,
            };
            let res = true_model_residual(&g, &x, &s, &o);
            assert!(res.method.contains("inner loop"), "{}", res.method);
            assert!(res.data_used < 1e-6, "t0 {t0}: {res:?}");
        }
    }

    /// The residual of an unstable model on a plain relay record (no inner loop) comes from
    /// one-period segments, each from its best-fitting initial state: at the floor for the true
    /// model of exp(-0.4s)/(s-1) (theta/tau < ln 2: the relay holds it), where the open-loop
    /// response from rest would drift off as e^t.
    #[test]
    fn the_residual_of_an_unstable_model_by_segments() {
        use super::super::identify::tests::settings;
        let (g, x) = unstable_fopdt_record();
        let (s, o) = (settings(Some(1), None), IdentOptions::default());
        let res = true_model_residual(&g, &x, &s, &o);
        assert!(res.method.contains("one-period segments"), "{}", res.method);
        assert!(res.data_used < 1e-6, "{res:?}");
    }

    /// One-period segments tile the whole record: a record of 3 segments and 1 sample (3001
    /// samples, segments of 1000) leaves no sample undefined, and the true model's segments
    /// reproduce the record.
    #[test]
    fn segments_cover_a_record_to_its_last_sample() {
        let (g, x) = unstable_fopdt_record();
        assert_eq!(x.t.len(), 3001);
        let yh = segment_response(&x, &g, 10.0, 0);
        assert!(yh.iter().all(|v| v.is_finite()));
        assert!(nrms(&x.y, &yh) < 1e-6, "{}", nrms(&x.y, &yh));
    }
}
