//! Fixed-step closed-loop simulation with an exact delay line.
//!
//! The plant's rational part and the controller form one linear system driven by the delayed
//! plant input `w(t) = u(t - theta) + d(t - theta)`, the set point and the measurement noise. With
//! `theta` a whole number of steps, `w` over a step is already known from the delay line; it is
//! taken piecewise linear between samples (jumps kept as left and right limits) and the linear
//! part is propagated exactly (FOH, Van Loan). The error is second order in `dt` and only comes
//! from the curvature of `u`; the stiff modes (derivative filter, fast lags) are exact.
//! Delay-free loops are closed algebraically and propagated exactly (ZOH of step inputs).
//!
//! Inputs: a unit set-point step (`e = r - y`) or a unit load step at the plant input
//! (`y = G (u + d)`, `r = 0`, `e = -y`). Metrics: ISE, IAE, ITAE (trapezoidal rule), overshoot
//! `(max y - r)/r` for a set-point step (fraction), peak |e|, 2 % settling time, total variation
//! of `u`. By default the horizon runs until |e| and its slope stay below 1e-4 of the peak for a
//! sustained stretch, so the error integrals are complete.

pub mod discretize;
pub mod engine;
pub mod experiment;
pub mod inner;
pub mod relay;

use crate::analysis::{closed_loop_rhp, AnalysisError, OpenLoop, StepInput};
use crate::controller::Controller;
use crate::model::{Plant, StateSpace};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Errors of simulation set-up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    #[error("{field} = {value} is invalid: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("a pure derivative (n = inf) cannot be simulated: give a finite filter n")]
    PureDerivative,
    #[error("the controller is improper and cannot be simulated")]
    ImproperController,
    #[error("the relay chatters: more than 200 switches within one sample at t = {t} ({switches} so far); a loop without delay, or with one far below dt, slides on the switching surface: add hysteresis or use a sampled relay")]
    Chattering { t: f64, switches: usize },
    #[error("the delay-free loop is algebraically ill-posed (1 + D_c D_p = 0)")]
    IllPosed,
    #[error("output limits are simulated for plants with a delay only")]
    LimitsNeedDelay,
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
    #[error("{what}: {limit}")]
    TooLarge {
        what: String,
        limit: crate::limits::LimitError,
    },
    #[error("dt = {dt} is too small: the loop settles over about {needed} s, which takes {steps:.3e} steps, more than the {max} allowed (give a larger --dt or a --horizon)")]
    HorizonUnreachable {
        dt: f64,
        needed: f64,
        steps: f64,
        max: usize,
    },
}

/// Delays below this fraction of the loop's fastest other time scale are neglected in simulation
/// (the plant input `u(t - theta) = u(t) - theta u'(t) + ...` differs by a relative `theta/T`,
/// below 1e-6, the accuracy of the default step): an exact delay line would need `theta` itself as
/// the step and `T/theta` times more steps. The result says so (`delay_neglected`).
pub const TINY_DELAY: f64 = 1e-6;

/// Default steps per fastest time scale: the cubic-Hermite delay line and Simpson integrals are
/// fourth order, so twenty steps give about 1e-6 relative accuracy on the error integrals.
const STEPS_PER_FAST: f64 = 20.0;

/// Simulation settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimSettings {
    /// Step (s); default `min(theta, fastest plant lag, filter for set-point kicks)/20`.
    pub dt: Option<f64>,
    /// Fixed horizon (s); default: until settled.
    pub horizon: Option<f64>,
    /// Standard deviation of white measurement noise (added to y before the controller).
    pub noise_std: f64,
    pub seed: u64,
    /// Keep the full trace.
    pub record: bool,
    /// Also integrate `int t^k e^2 dt` for this `k` (0: not computed).
    pub tise_power: u32,
}

impl Default for SimSettings {
    fn default() -> Self {
        SimSettings {
            dt: None,
            horizon: None,
            noise_std: 0.0,
            seed: 1,
            record: false,
            tise_power: 0,
        }
    }
}

/// Time series of a simulation.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Trace {
    pub t: Vec<f64>,
    pub r: Vec<f64>,
    pub d: Vec<f64>,
    pub u: Vec<f64>,
    pub y: Vec<f64>,
}

/// Metrics of a step response; the error integrals are null for an unstable loop.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimResult {
    pub input: StepInput,
    pub stable: bool,
    pub settled: bool,
    pub ise: Option<f64>,
    pub iae: Option<f64>,
    pub itae: Option<f64>,
    pub overshoot: Option<f64>,
    pub peak_abs_error: Option<f64>,
    pub settling_time: Option<f64>,
    pub total_variation: Option<f64>,
    /// `int t^k e^2 dt` when asked for (`SimSettings::tise_power`).
    pub tise: Option<f64>,
    /// First time the output reaches 90 % of the set point (set-point steps).
    pub rise_time_90: Option<f64>,
    pub horizon: f64,
    pub dt: f64,
    /// The delay was so small against the loop's other time scales that it was neglected (see
    /// [`TINY_DELAY`]).
    pub delay_neglected: bool,
    #[serde(skip)]
    pub trace: Option<Trace>,
}

/// The controller as a two-input linear system `u = C_r r - C_y y`:
/// `xc' = ac xc + br r + by y`, `u = cc xc + dr r + dy y`.
struct CtrlSs {
    ac: DMatrix<f64>,
    br: DVector<f64>,
    by: DVector<f64>,
    cc: DVector<f64>,
    dr: f64,
    dy: f64,
    /// index of the integrator state (PID), for back-calculation
    integrator: Option<usize>,
    limits: Option<(f64, f64)>,
    tt: f64,
}

fn controller_ss(c: &Controller) -> Result<CtrlSs, SimError> {
    match c {
        Controller::Pid(p) => {
            if p.kd != 0.0 && p.tf == 0.0 {
                return Err(SimError::PureDerivative);
            }
            let has_d = p.kd != 0.0;
            let n = if has_d { 2 } else { 1 };
            let mut ac = DMatrix::zeros(n, n);
            let mut br = DVector::zeros(n);
            let mut by = DVector::zeros(n);
            let mut cc = DVector::zeros(n);
            br[0] = p.ki;
            by[0] = -p.ki;
            cc[0] = 1.0;
            let mut dr = p.kp * p.b;
            let mut dy = -p.kp;
            if has_d {
                ac[(1, 1)] = -1.0 / p.tf;
                br[1] = p.c / p.tf;
                by[1] = -1.0 / p.tf;
                cc[1] = -p.kd / p.tf;
                dr += p.kd * p.c / p.tf;
                dy -= p.kd / p.tf;
            }
            let ti = if p.ki != 0.0 {
                (p.kp / p.ki).abs()
            } else {
                1.0
            };
            let td = if p.kp != 0.0 {
                (p.kd / p.kp).abs()
            } else {
                0.0
            };
            let tt = p.tt.unwrap_or(if td > 0.0 { (ti * td).sqrt() } else { ti });
            Ok(CtrlSs {
                ac,
                br,
                by,
                cc,
                dr,
                dy,
                integrator: Some(0),
                limits: p.limits,
                tt,
            })
        }
        Controller::Rational { .. } => {
            // u = C_r r - C_y y over a common denominator, observable canonical form
            let (cr, cy) = (c.setpoint_tf(), c.feedback_tf());
            let (den, nr, ny) = if cr.den == cy.den {
                (cy.den.clone(), cr.num.clone(), cy.num.clone())
            } else {
                (
                    cr.den.mul(&cy.den),
                    cr.num.mul(&cy.den),
                    cy.num.mul(&cr.den),
                )
            };
            let n = den.degree().unwrap_or(0);
            if nr.degree().unwrap_or(0) > n || ny.degree().unwrap_or(0) > n {
                return Err(SimError::ImproperController);
            }
            let lead = den.leading();
            let a: Vec<f64> = (0..=n).map(|i| den.coeff(i) / lead).collect();
            let split = |num: &crate::model::Poly| -> (f64, DVector<f64>) {
                let d = num.coeff(n) / lead;
                // strictly proper remainder coefficients b_{n-1} .. b_0
                let b = DVector::from_fn(n, |i, _| {
                    let k = n - 1 - i;
                    num.coeff(k) / lead - d * a[k]
                });
                (d, b)
            };
            let (dr, br) = split(&nr);
            let (dy, by) = split(&ny);
            let ac = DMatrix::from_fn(n, n, |i, j| {
                if j == 0 {
                    -a[n - 1 - i]
                } else if j == i + 1 {
                    1.0
                } else {
                    0.0
                }
            });
            let cc = DVector::from_fn(n, |i, _| if i == 0 { 1.0 } else { 0.0 });
            Ok(CtrlSs {
                ac,
                br,
                by: -by,
                cc,
                dr,
                dy: -dy,
                integrator: None,
                limits: None,
                tt: 1.0,
            })
        }
    }
}

/// Time scales of the loop for the default step and the settling stretch.
fn time_scales(c: &Controller, g: &Plant, input: StepInput) -> (f64, f64) {
    time_scales_with(c, g, input, true)
}

fn time_scales_with(c: &Controller, g: &Plant, input: StepInput, with_delay: bool) -> (f64, f64) {
    let mut fast = f64::INFINITY;
    let mut slow: f64 = 0.0;
    if with_delay && g.delay > 0.0 {
        fast = fast.min(g.delay);
        slow = slow.max(g.delay);
    }
    for p in g.poles() {
        let m = p.norm();
        if m > 0.0 {
            fast = fast.min(1.0 / m);
            slow = slow.max(1.0 / m);
        }
    }
    if let Controller::Pid(p) = c {
        if p.ki != 0.0 {
            slow = slow.max((p.kp / p.ki).abs());
        }
        if p.kd != 0.0 && p.tf > 0.0 {
            // a derivative kick on the set point is a fast exponential in u
            let kick = input == StepInput::Setpoint && p.c != 0.0;
            fast = fast.min(p.tf * if kick { 2.0 } else { 20.0 });
        }
    } else {
        // fast controller poles (filters) act on the smooth measurement for a load step, and on
        // the set-point jump for a set-point step (as the PID's derivative filter)
        let factor = if input == StepInput::Setpoint {
            2.0
        } else {
            20.0
        };
        for p in c.feedback_tf().poles() {
            let m = p.norm();
            if m > 0.0 {
                fast = fast.min(factor / m);
                slow = slow.max(1.0 / m);
            }
        }
    }
    if !fast.is_finite() {
        fast = 1.0;
    }
    if slow == 0.0 {
        slow = 1.0;
    }
    (fast, slow)
}

/// Gaussian noise from a seeded xorshift generator (Box-Muller); deterministic across platforms.
pub struct Noise {
    state: u64,
    spare: Option<f64>,
}

impl Noise {
    pub fn new(seed: u64) -> Noise {
        Noise {
            state: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03,
            spare: None,
        }
    }
    fn uniform(&mut self) -> f64 {
        // splitmix64
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let a = 2.0 * std::f64::consts::PI * u2;
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

/// Simulate a unit step of `input` for the loop of `c` and `g`.
pub fn simulate(
    c: &Controller,
    g: &Plant,
    input: StepInput,
    s: &SimSettings,
) -> Result<SimResult, SimError> {
    if let Some(dt) = s.dt {
        if !(dt > 0.0 && dt.is_finite()) {
            return Err(SimError::Invalid {
                field: "dt",
                value: dt,
                reason: "must be > 0",
            });
        }
    }
    if let Some(h) = s.horizon {
        if !(h > 0.0 && h.is_finite()) {
            return Err(SimError::Invalid {
                field: "horizon",
                value: h,
                reason: "must be > 0",
            });
        }
    }
    if !(s.noise_std >= 0.0 && s.noise_std.is_finite()) {
        return Err(SimError::Invalid {
            field: "noise",
            value: s.noise_std,
            reason: "must be >= 0",
        });
    }
    if let Some(dt) = s.dt {
        if g.delay > 0.0 {
            crate::limits::check_samples((g.delay / dt).ceil()).map_err(|e| {
                SimError::TooLarge {
                    what: format!("the delay line of {} s at dt = {dt}", g.delay),
                    limit: e,
                }
            })?;
        }
    }
    if g.delay > 0.0 && s.dt.is_none() {
        // a delay far below the loop's other time scales would force its own length as the step
        let (fast_other, _) = time_scales_with(c, g, input, false);
        if g.delay < TINY_DELAY * fast_other {
            if let Ok(g2) = Plant::rational(g.tf.clone()) {
                let mut r = simulate(c, &g2, input, s)?;
                r.delay_neglected = true;
                return Ok(r);
            }
        }
    }
    let ctrl = controller_ss(c)?;
    let plant = StateSpace::from_tf(&g.tf).ok_or(SimError::ImproperController)?;
    if ctrl.limits.is_some() && g.delay == 0.0 {
        return Err(SimError::LimitsNeedDelay);
    }
    // Nyquist stability first: an unstable loop is reported, not integrated to overflow.
    let lp = OpenLoop {
        tf: c.feedback_tf().mul(&g.tf),
        delay: g.delay,
    };
    let nyquist_stable = match closed_loop_rhp(&lp) {
        Ok(z) => z == Some(0),
        Err(AnalysisError::Inconclusive { .. }) => false,
        Err(e) => return Err(e.into()),
    };
    let (fast, slow) = time_scales(c, g, input);
    let mut dt =
        s.dt.unwrap_or_else(|| (fast / STEPS_PER_FAST).max(slow / 20000.0));
    let mut nd = 0usize;
    if g.delay > 0.0 {
        nd = (g.delay / dt).ceil().max(1.0) as usize;
        dt = g.delay / nd as f64;
    }
    let np = plant.order();
    let nc = ctrl.ac.nrows();
    let n = np + nc;
    let (r_val, d_val) = match input {
        StepInput::Setpoint => (1.0, 0.0),
        StepInput::Load => (0.0, 1.0),
    };
    // augmented system z = [xp; xc]
    let mut a = DMatrix::<f64>::zeros(n, n);
    a.view_mut((0, 0), (np, np)).copy_from(&plant.a);
    a.view_mut((np, np), (nc, nc)).copy_from(&ctrl.ac);
    // controller sees y = cp xp + dp w (+ noise)
    let cp = plant.c.clone();
    let dp = plant.d;
    for i in 0..nc {
        for j in 0..np {
            a[(np + i, j)] += ctrl.by[i] * cp[j];
        }
    }
    // inputs v = [w, r, noise, antiwindup]
    let m = 4;
    let mut b = DMatrix::<f64>::zeros(n, m);
    for i in 0..np {
        b[(i, 0)] = plant.b[i];
    }
    for i in 0..nc {
        b[(np + i, 0)] = ctrl.by[i] * dp;
        b[(np + i, 1)] = ctrl.br[i];
        b[(np + i, 2)] = ctrl.by[i];
    }
    if let Some(k) = ctrl.integrator {
        b[(np + k, 3)] = 1.0;
    }
    let delayed = g.delay > 0.0;
    // delay-free: close the loop algebraically, w = u + d, inputs [d, r, noise, -]
    let den_alg = 1.0 - ctrl.dy * dp;
    let (a_run, b_run) = if delayed {
        (a.clone(), b.clone())
    } else {
        if den_alg.abs() < 1e-12 {
            return Err(SimError::IllPosed);
        }
        let mut kz = DVector::<f64>::zeros(n);
        for j in 0..np {
            kz[j] = ctrl.dy * cp[j] / den_alg;
        }
        for j in 0..nc {
            kz[np + j] = ctrl.cc[j] / den_alg;
        }
        let (kr, kn, kd) = (ctrl.dr / den_alg, ctrl.dy / den_alg, 1.0 / den_alg);
        let mut acl = a.clone();
        let mut bcl = DMatrix::<f64>::zeros(n, m);
        for i in 0..n {
            for j in 0..n {
                acl[(i, j)] += b[(i, 0)] * kz[j];
            }
            bcl[(i, 0)] = b[(i, 0)] * kd;
            bcl[(i, 1)] = b[(i, 1)] + b[(i, 0)] * kr;
            bcl[(i, 2)] = b[(i, 2)] + b[(i, 0)] * kn;
        }
        (acl, bcl)
    };
    // only the input columns this run uses (the matrix exponential grows with them)
    let used: Vec<usize> = (0..m)
        .filter(|&j| match j {
            0 => delayed || d_val != 0.0,
            1 => r_val != 0.0,
            2 => s.noise_std > 0.0,
            _ => delayed && ctrl.limits.is_some(),
        })
        .collect();
    let b_used = DMatrix::from_fn(n, used.len().max(1), |i, j| {
        used.get(j).map_or(0.0, |&c| b_run[(i, c)])
    });
    let full = Flat::new(&discretize::cubic_hold(&a_run, &b_used, dt));
    // the error at mid-step comes from the cubic Hermite interpolant of e (values and slopes at the
    // step ends); only a delay-free biproper loop needs the half-step propagation instead
    let use_half = !delayed && dp != 0.0;
    let half = if use_half {
        Some(Flat::new(&discretize::cubic_hold(
            &a_run,
            &b_used,
            0.5 * dt,
        )))
    } else {
        None
    };
    // y' = cpa_run . z + sum cpb_run[jj] v[used[jj]] + dp w'
    let cpa_run: Vec<f64> = (0..n)
        .map(|j| (0..np).map(|i| cp[i] * a_run[(i, j)]).sum())
        .collect();
    let cpb_run: Vec<f64> = (0..b_used.ncols())
        .map(|jj| (0..np).map(|i| cp[i] * b_used[(i, jj)]).sum())
        .collect();
    let stretch = 2.0 * slow.max(g.delay);
    let max_steps: usize = match s.horizon {
        Some(h) => crate::limits::check_samples((h / dt).round().max(1.0)).map_err(|e| {
            SimError::TooLarge {
                what: format!("horizon {h} s at dt = {dt}"),
                limit: e,
            }
        })?,
        None => {
            let cap = crate::limits::max_samples().min(4_000_000);
            // settling is declared after a quiet stretch: a step too small to reach it is an error
            let needed = 2.0 * stretch;
            if needed / dt > cap as f64 {
                return Err(SimError::HorizonUnreachable {
                    dt,
                    needed,
                    steps: needed / dt,
                    max: cap,
                });
            }
            ((2000.0 * slow / dt).min(cap as f64) as usize).max(1000)
        }
    };
    let mut noise = Noise::new(s.seed);
    let mut z = DVector::<f64>::zeros(n);
    // delay line: u and du/dt at the samples, left and right limits
    let cap = max_steps.min(1 << 16) + 2;
    let (mut u_minus, mut u_plus, mut du_minus, mut du_plus): (
        Vec<f64>,
        Vec<f64>,
        Vec<f64>,
        Vec<f64>,
    ) = (
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
        Vec::with_capacity(cap),
    );
    let mut trace = Trace::default();
    let (mut ise, mut iae, mut itae, mut tv, mut tise) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let mut rise90: Option<f64> = None;
    let mut peak_e: f64 = 0.0;
    let mut y_max = f64::NEG_INFINITY;
    let mut prev_e: Option<f64> = None;
    let mut prev_u: Option<f64> = None;
    let mut last_violation = 0.0;
    // the last instant the error leaves the 2 % band (located inside the step), and whether the
    // latest sample is inside it
    let mut last_outside_band = 0.0;
    let mut end_inside = false;
    let mut settled = false;
    let mut diverged = false;
    let mut n_prev = 0.0;
    let mut prev_slope_e = 0.0;
    let mut k = 0usize;
    let mut t_end;
    let d_at = |i: isize, left: bool| -> f64 {
        if i < 0 || (i == 0 && left) {
            0.0
        } else {
            d_val
        }
    };
    let line = |v: &Vec<f64>, i: isize| if i >= 0 { v[i as usize] } else { 0.0 };
    // controller output and its time derivative, from precomputed row vectors (no allocation)
    let cpa = plant.a.transpose() * &cp;
    let cpb = cp.dot(&plant.b);
    let cca = ctrl.ac.transpose() * &ctrl.cc;
    let (ccbr, ccby) = (ctrl.cc.dot(&ctrl.br), ctrl.cc.dot(&ctrl.by));
    let ctrl_out = |z: &DVector<f64>, w: f64, dw: f64, r: f64, nz: f64| -> (f64, f64, f64) {
        let xp = z.rows(0, np);
        let xc = z.rows(np, nc);
        let y = cp.dot(&xp) + dp * w;
        let v = ctrl.cc.dot(&xc) + ctrl.dr * r + ctrl.dy * (y + nz);
        let dy_dt = cpa.dot(&xp) + cpb * w + dp * dw;
        let dv = cca.dot(&xc) + ccbr * r + ccby * (y + nz) + ctrl.dy * dy_dt;
        (y, v, dv)
    };
    let mut z_mid = DVector::<f64>::zeros(n);
    let mut z_next = DVector::<f64>::zeros(n);
    loop {
        let t = k as f64 * dt;
        let nk = if s.noise_std > 0.0 {
            s.noise_std * noise.gaussian()
        } else {
            0.0
        };
        let (w_plus, dw_plus, y, u_p, aw) = if delayed {
            let idx = k as isize - nd as isize;
            let w_plus = line(&u_plus, idx) + d_at(idx, false);
            let dw_plus = line(&du_plus, idx);
            let (y, v, dv) = ctrl_out(&z, w_plus, dw_plus, r_val, nk);
            let (u, du, aw) = match ctrl.limits {
                Some((lo, hi)) if v < lo || v > hi => {
                    let u = v.clamp(lo, hi);
                    (u, 0.0, (u - v) / ctrl.tt)
                }
                _ => (v, dv, 0.0),
            };
            // left limits: previous set point and noise sample, left-limit plant input
            // left limits differ from the right ones only where an input jumps: the set point at
            // t = 0, the delayed jumps of u and d (idx = 0), every noise sample
            let (u_m, du_m) = if k == 0 || idx == 0 || s.noise_std > 0.0 {
                let r_prev = if k == 0 { 0.0 } else { r_val };
                let w_minus = line(&u_minus, idx) + d_at(idx, true);
                let dw_minus = line(&du_minus, idx);
                let (_, v_m, dv_m) = ctrl_out(&z, w_minus, dw_minus, r_prev, n_prev);
                match ctrl.limits {
                    Some((lo, hi)) if v_m < lo || v_m > hi => (v_m.clamp(lo, hi), 0.0),
                    _ => (v_m, dv_m),
                }
            } else {
                (u, du)
            };
            u_plus.push(u);
            du_plus.push(du);
            u_minus.push(u_m);
            du_minus.push(du_m);
            (w_plus, dw_plus, y, u, aw)
        } else {
            let xp = z.rows(0, np);
            let xc = z.rows(np, nc);
            let w = (ctrl.cc.dot(&xc) + ctrl.dr * r_val + ctrl.dy * (cp.dot(&xp) + nk) + d_val)
                / den_alg;
            (w, 0.0, cp.dot(&xp) + dp * w, w - d_val, 0.0)
        };
        let e = r_val - y;
        if !e.is_finite() || y.abs() > 1e8 {
            diverged = true;
            t_end = t;
            break;
        }
        if s.record {
            trace.t.push(t);
            trace.r.push(r_val);
            trace.d.push(d_val);
            trace.u.push(u_p);
            trace.y.push(y);
        }
        match prev_u {
            Some(pu) => tv += (u_p - pu).abs(),
            None => tv += u_p.abs(),
        }
        peak_e = peak_e.max(e.abs());
        y_max = y_max.max(y);
        if input == StepInput::Setpoint && rise90.is_none() && y >= 0.9 * r_val {
            rise90 = Some(t);
        }
        let slope = prev_e.map(|pe| (e - pe).abs() / dt).unwrap_or(0.0);
        if e.abs() > 1e-4 * peak_e || slope * slow > 1e-4 * peak_e {
            last_violation = t;
        }
        let outside = match input {
            StepInput::Setpoint => (y - r_val).abs() > 0.02,
            StepInput::Load => e.abs() > 0.02 * peak_e,
        };
        let band = match input {
            StepInput::Setpoint => 0.02,
            StepInput::Load => 0.02 * peak_e,
        };
        end_inside = !outside;
        prev_e = Some(e);
        prev_u = Some(u_p);
        t_end = t;
        if (s.horizon.is_none() && t - last_violation >= stretch && t > stretch) || k >= max_steps {
            settled = s.horizon.is_none() && t - last_violation >= stretch;
            if settled {
                // the remaining exponential tail e(t) = e exp(-(t' - t)/tau), tau from the slope
                let de = (e - prev_slope_e) / dt;
                if e * de < 0.0 {
                    let tau = (e / de).abs().min(10.0 * slow);
                    ise += 0.5 * e * e * tau;
                    tise += 0.5 * e * e * tau * t.powi(s.tise_power as i32);
                    iae += e.abs() * tau;
                    itae += e.abs() * tau * (t + tau);
                }
            }
            break;
        }
        prev_slope_e = e;
        // propagate one step (and to its midpoint, for Simpson's rule)
        let (coef, v0) = if delayed {
            let idx1 = k as isize + 1 - nd as isize;
            let p1 = line(&u_minus, idx1) + d_at(idx1, true);
            let m1 = line(&du_minus, idx1);
            (
                discretize::hermite(w_plus, dw_plus, p1, m1, dt),
                [0.0, r_val, nk, aw],
            )
        } else {
            ([0.0; 4], [d_val, r_val, nk, 0.0])
        };
        let step = |h: &Flat, out: &mut DVector<f64>| {
            let zs = z.as_slice();
            let o = out.as_mut_slice();
            for (i, oi) in o.iter_mut().enumerate() {
                let row = &h.phi[i * n..(i + 1) * n];
                let mut acc = 0.0;
                for (a, b) in row.iter().zip(zs) {
                    acc += a * b;
                }
                for j in 0..4 {
                    acc += coef[j] * h.gw[j][i];
                }
                for (jj, &j) in used.iter().enumerate() {
                    acc += v0[j] * h.g0[jj][i];
                }
                *oi = acc;
            }
        };
        step(&full, &mut z_next);
        let w_at = |zz: &DVector<f64>, sgm: f64| -> f64 {
            if delayed {
                coef[0] + sgm * (coef[1] + sgm * (coef[2] + sgm * coef[3]))
            } else {
                let xp = zz.rows(0, np);
                let xc = zz.rows(np, nc);
                (ctrl.cc.dot(&xc) + ctrl.dr * r_val + ctrl.dy * (cp.dot(&xp) + nk) + d_val)
                    / den_alg
            }
        };
        let e_end = r_val - (cp.dot(&z_next.rows(0, np)) + dp * w_at(&z_next, dt));
        let e_mid = if let Some(h) = &half {
            step(h, &mut z_mid);
            r_val - (cp.dot(&z_mid.rows(0, np)) + dp * w_at(&z_mid, 0.5 * dt))
        } else {
            let ydot = |zz: &DVector<f64>, w: f64, wdot: f64| -> f64 {
                let mut v = v0;
                if delayed {
                    v[0] = w;
                }
                let mut acc: f64 = cpa_run.iter().zip(zz.iter()).map(|(a, b)| a * b).sum();
                for (jj, &j) in used.iter().enumerate() {
                    acc += cpb_run[jj] * v[j];
                }
                acc + dp * wdot
            };
            let (w1, wd1) = (
                w_at(&z_next, dt),
                coef[1] + dt * (2.0 * coef[2] + 3.0 * dt * coef[3]),
            );
            let d0 = -ydot(&z, coef[0], coef[1]);
            let d1 = -ydot(&z_next, w1, wd1);
            0.5 * (e + e_end) + dt * (d0 - d1) / 8.0
        };
        if !end_inside && e_end.abs() <= band {
            last_outside_band = t + band_exit(e, e_mid, e_end, band, dt);
        }
        ise += dt / 6.0 * (e * e + 4.0 * e_mid * e_mid + e_end * e_end);
        if s.tise_power > 0 {
            let kp = s.tise_power as i32;
            tise += dt / 6.0
                * (t.powi(kp) * e * e
                    + 4.0 * (t + 0.5 * dt).powi(kp) * e_mid * e_mid
                    + (t + dt).powi(kp) * e_end * e_end);
        }
        if e * e_mid >= 0.0 && e_mid * e_end >= 0.0 {
            iae += dt / 6.0 * (e.abs() + 4.0 * e_mid.abs() + e_end.abs());
            itae += dt / 6.0
                * (t * e.abs() + 4.0 * (t + 0.5 * dt) * e_mid.abs() + (t + dt) * e_end.abs());
        } else {
            let hh = 0.5 * dt;
            iae += abs_integral(e, e_mid, hh) + abs_integral(e_mid, e_end, hh);
            itae += t_abs_integral(t, e, e_mid, hh) + t_abs_integral(t + hh, e_mid, e_end, hh);
        }
        std::mem::swap(&mut z, &mut z_next);
        n_prev = nk;
        k += 1;
    }
    if s.horizon.is_some() {
        settled = t_end - last_violation >= stretch;
    }
    let stable = nyquist_stable && !diverged;
    let ok = |x: f64| if stable { Some(x) } else { None };
    Ok(SimResult {
        input,
        stable,
        settled: settled && stable,
        ise: ok(ise),
        iae: ok(iae),
        itae: ok(itae),
        overshoot: if input == StepInput::Setpoint {
            ok(((y_max - r_val) / r_val).max(0.0))
        } else {
            None
        },
        peak_abs_error: ok(peak_e),
        settling_time: if stable && (settled || end_inside) {
            Some(last_outside_band)
        } else {
            None
        },
        total_variation: ok(tv),
        tise: if s.tise_power > 0 { ok(tise) } else { None },
        rise_time_90: if stable { rise90 } else { None },
        horizon: t_end,
        dt,
        delay_neglected: false,
        trace: if s.record { Some(trace) } else { None },
    })
}

/// Where inside a step of length `dt` the error, quadratic through `(0, e0)`, `(dt/2, em)` and
/// `(dt, e1)`, enters the band `|e| <= band` (with `|e0| > band >= |e1|`).
fn band_exit(e0: f64, em: f64, e1: f64, band: f64, dt: f64) -> f64 {
    let q = |x: f64| {
        // Lagrange form on the nodes 0, 1/2, 1
        e0 * 2.0 * (x - 0.5) * (x - 1.0) - em * 4.0 * x * (x - 1.0) + e1 * 2.0 * x * (x - 0.5)
    };
    let target = band * e0.signum();
    let (mut a, mut b) = (0.0, 1.0);
    let fa = q(a) - target;
    for _ in 0..60 {
        let m = 0.5 * (a + b);
        if (q(m) - target) * fa > 0.0 {
            a = m;
        } else {
            b = m;
        }
    }
    0.5 * (a + b) * dt
}

/// `int t |e|` over a step starting at `t0` with `e` linear.
fn t_abs_integral(t0: f64, a: f64, b: f64, dt: f64) -> f64 {
    if a * b >= 0.0 {
        // exact for linear e of one sign: int (t0 + s)(a + (b-a)s/dt) ds
        let (a, b) = (a.abs(), b.abs());
        t0 * 0.5 * dt * (a + b) + dt * dt * (a / 6.0 + b / 3.0)
    } else {
        let sz = dt * a.abs() / (a.abs() + b.abs());
        let (a_, b_) = (a.abs(), b.abs());
        // two triangles: [0, sz] from a to 0 and [sz, dt] from 0 to b
        t0 * 0.5 * sz * a_
            + sz * sz * a_ / 6.0
            + (t0 + sz) * 0.5 * (dt - sz) * b_
            + (dt - sz) * (dt - sz) * b_ / 3.0
    }
}

/// Row-major copies of the propagation matrices for the inner loop.
struct Flat {
    phi: Vec<f64>,
    gw: [Vec<f64>; 4],
    g0: Vec<Vec<f64>>,
}

impl Flat {
    fn new(h: &discretize::CubicHold) -> Flat {
        let n = h.phi.nrows();
        let phi = (0..n * n).map(|k| h.phi[(k / n, k % n)]).collect();
        let gw = [0, 1, 2, 3].map(|j| h.gw[j].iter().copied().collect::<Vec<f64>>());
        let g0 = (0..h.g0.ncols())
            .map(|j| h.g0.column(j).iter().copied().collect())
            .collect();
        Flat { phi, gw, g0 }
    }
}

/// `int |e|` over a step with `e` linear, exact across a sign change.
fn abs_integral(a: f64, b: f64, dt: f64) -> f64 {
    if a * b >= 0.0 {
        0.5 * dt * (a.abs() + b.abs())
    } else {
        0.5 * dt * (a * a + b * b) / (a.abs() + b.abs())
    }
}
