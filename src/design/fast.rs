//! A fast evaluator of PID loops on one plant for the optimiser: the plant's frequency response
//! on a fixed grid is computed once; for each candidate controller the loop, the sensitivities,
//! the margins (crossings refined by secant steps on the exact response) and the ISE by
//! Parseval's theorem (`ISE = (1/pi) int_0^inf |E(jw)|^2 dw`, Simpson's rule in log w on
//! per-decade uniform segments fine enough for the delay's phase) are evaluated in a few
//! microseconds. The optimiser's answer is always re-checked by the independent analysis and
//! simulation paths.

use crate::analysis::OpenLoop;
use crate::controller::Pid;
use crate::model::Plant;
use num_complex::Complex64;

/// Figures of one candidate loop.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopFigures {
    pub stable: bool,
    pub ise_load: f64,
    pub ise_setpoint: f64,
    pub ms: f64,
    pub mt: f64,
    pub rho: f64,
    pub gm_upper: Option<f64>,
    pub gm_lower: Option<f64>,
    pub pm: Option<f64>,
    pub dm: Option<f64>,
    /// |S| at its local peaks (up to PEAKS, by frequency; 0 where absent).
    pub s_peaks: [f64; PEAKS],
    /// |T| at its local peaks.
    pub t_peaks: [f64; PEAKS],
}

/// What an evaluation must compute.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Needs {
    pub setpoint_ise: bool,
    /// The local peaks of |S|, refined on the exact response; without them `ms` and `rho` are
    /// the grid's extremes.
    pub s_peaks: bool,
    /// The same for |T| and `mt`.
    pub t_peaks: bool,
    pub margins: bool,
}

impl Needs {
    pub fn all() -> Needs {
        Needs {
            setpoint_ise: true,
            s_peaks: true,
            t_peaks: true,
            margins: true,
        }
    }
}

/// Number of local sensitivity peaks tracked as separate constraints.
pub const PEAKS: usize = 8;

/// The PID's parallel parameters the gradients are taken over: `kp`, `ki`, `kd`, `tf`.
pub const RAW: usize = 4;

/// Derivatives of a candidate's [`LoopFigures`] with respect to the parallel parameters
/// (`kp`, `ki`, `kd`, `tf`), exact for the same grid sums and refined peaks the figures are.
///
/// With `u_j = Re(dL/dθ_j / (1 + L))` at a frequency: `d ln|S| = -u_j`, `d ln|T| =
/// Re(dC/dθ_j / C) - u_j`, and `d|E|^2 = -2 |E|^2 u_j` for `E = G/(jw(1 + L))` (load) and `E =
/// 1/(jw(1 + L))` (set point, unit weights). A peak's derivative is that of `|S|` or `|T|` at the
/// peak's frequency (the envelope theorem: the frequency's own shift is of second order).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LoopGradients {
    pub ise_load: [f64; RAW],
    /// Zero unless the set-point ISE was asked for (unit set-point weights only).
    pub ise_setpoint: [f64; RAW],
    /// Of `s_peaks` and `t_peaks`, slot by slot (zero where the slot is empty).
    pub s_peaks: [[f64; RAW]; PEAKS],
    pub t_peaks: [[f64; RAW]; PEAKS],
}

/// The crossing of the negative real axis by the chord from `a` to `b`: `+1` counter-clockwise
/// (from `arg = pi` to `arg = -pi`, upper to lower half-plane), `-1` clockwise, `0` none. The
/// chord and the short arc between neighbours cross together, so the sum over the grid is the
/// unwrapping of `arg` that `sum arg(b/a)` gives, without an `atan2` per point. The half-planes
/// follow `atan2`'s signed zero: `im = +0` is the upper one (`arg = pi` on the axis).
#[inline]
fn negative_axis_crossing(a: Complex64, b: Complex64) -> i64 {
    let (ua, ub) = (a.im.is_sign_positive(), b.im.is_sign_positive());
    if ua == ub {
        return 0;
    }
    // the real axis intercept of the chord (an end on the axis is the intercept itself)
    let x = if a.im == 0.0 {
        a.re
    } else if b.im == 0.0 {
        b.re
    } else {
        (a.re * b.im - b.re * a.im) / (b.im - a.im)
    };
    if x < 0.0 {
        if ua {
            1
        } else {
            -1
        }
    } else {
        0
    }
}

/// Whether the chord from `L(w_i-1)` to `L(w_i)` may miss a turn of `1 + L` around the origin:
/// when it is longer than half the distance of either end from `-1` (`d2_prev`, `d2` are
/// `|1 + L|^2` at the ends), outside the small-gain region where both `|L| <= 1/2` (there
/// `1 + L` stays in the right half-plane). Then the count goes to the full analysis.
#[inline]
fn chord_may_miss(l_prev: Complex64, l: Complex64, d2_prev: f64, d2: f64) -> bool {
    (l - l_prev).norm_sqr() > 0.25 * d2.min(d2_prev) && l.norm_sqr().max(l_prev.norm_sqr()) > 0.25
}

/// `|z|` without `hypot`'s overflow care: the loop's values stay far inside the range where
/// `re^2 + im^2` is finite, and the square root is several times faster.
#[inline]
fn abs(z: Complex64) -> f64 {
    z.norm_sqr().sqrt()
}

/// `dC(jw)/dθ` for the parallel parameters `θ = (kp, ki, kd, tf)` (unit set-point weights).
#[inline]
fn pid_partials(p: &Pid, w: f64) -> [Complex64; RAW] {
    let s = Complex64::new(0.0, w);
    let dd = s / (1.0 + s * p.tf);
    [
        Complex64::new(1.0, 0.0),
        Complex64::new(0.0, -1.0 / w),
        dd,
        -p.kd * dd * dd,
    ]
}

/// `u_j = Re(dL/dθ_j / (1 + L))` given `G/(1 + L)` at `w`.
#[inline]
fn sensitivity_slopes(p: &Pid, w: f64, g_over: Complex64) -> [f64; RAW] {
    let dc = pid_partials(p, w);
    [
        g_over.re,
        g_over.im / w,
        (g_over * dc[2]).re,
        (g_over * dc[3]).re,
    ]
}

/// The precomputed grid of a plant.
pub struct FastEval {
    plant: Plant,
    w: Vec<f64>,
    /// Simpson weights for `int f(w) dw` over the grid.
    q: Vec<f64>,
    g: Vec<Complex64>,
    /// `int_{w_hi}^inf |G|^2/w^2 dw` (the load integrand where |L| << 1).
    tail_load: f64,
    w_hi: f64,
    m0: usize,
    open_rhp: usize,
}

/// What one pass over the grid found (see [`FastEval::grid_pass`]).
struct GridPass {
    /// `1 + L` at the top of the grid
    last: Complex64,
    /// arg(1 + L) at the first point, and unwrapped at the last (the principal value plus 2 pi
    /// per net counter-clockwise crossing of the negative real axis between grid points)
    start: f64,
    unwrap: f64,
    /// L jumped between neighbours near -1: the grid's winding count is not trusted
    suspicious: bool,
    /// |S| and |T| at every point, their grid extremes
    sv: Vec<f64>,
    tv: Vec<f64>,
    min_s: f64,
    max_t: f64,
    /// the grid parts of the load and set-point ISE integrals
    ise_d: f64,
    ise_r: f64,
    /// their derivatives (zero unless asked for)
    d_ise_d: [f64; RAW],
    d_ise_r: [f64; RAW],
}

fn pid_at(p: &Pid, w: f64, b: f64, c: f64) -> Complex64 {
    let s = Complex64::new(0.0, w);
    let d = if p.kd != 0.0 {
        s * (p.kd * c) / (1.0 + s * p.tf)
    } else {
        Complex64::new(0.0, 0.0)
    };
    Complex64::new(p.kp * b, 0.0)
        + if p.ki != 0.0 {
            Complex64::new(0.0, -p.ki / w)
        } else {
            Complex64::new(0.0, 0.0)
        }
        + d
}

/// Most frequency points of the design grid: a delay far longer than the plant's time scales
/// needs a grid this fine to resolve its phase, and is refused beyond it.
pub const MAX_GRID: usize = 200_000;

/// A plant whose design grid would exceed [`MAX_GRID`] frequency points.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("the delay {delay} against the plant's time scales needs {points:.3e} frequency points to resolve its phase, more than the design grid's limit of {MAX_GRID}")]
pub struct GridTooLarge {
    pub delay: f64,
    /// The points the grid would need.
    pub points: f64,
}

impl FastEval {
    /// The evaluator of `plant`; an error when its frequency grid would exceed [`MAX_GRID`].
    pub fn new(plant: &Plant) -> Result<FastEval, GridTooLarge> {
        let mut chars: Vec<f64> = plant
            .poles()
            .iter()
            .chain(plant.zeros().iter())
            .map(|z| z.norm())
            .filter(|&m| m > 0.0)
            .collect();
        if plant.delay > 0.0 {
            chars.push(1.0 / plant.delay);
        }
        let lo = chars.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = chars.iter().copied().fold(0.0, f64::max);
        let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (1.0, 1.0) };
        let w_lo = 1e-4 * lo;
        let w_hi = 30.0 * hi;
        // resolve the delay's phase up to 20/theta, and beyond it while the plant itself still
        // passes gain (fast lags): |L| need not be small there
        let pole_max = plant.poles().iter().map(|p| p.norm()).fold(0.0, f64::max);
        let w_delay_end = if plant.delay > 0.0 {
            (20.0 / plant.delay).max(2.0 * pole_max).min(w_hi)
        } else {
            0.0
        };
        let d0 = w_lo.log10().floor() as i32;
        let d1 = w_hi.log10().ceil() as i32;
        // the grid's size before it is allocated
        let mut total = 0.0;
        for d in d0..d1 {
            let a = 10f64.powi(d).max(w_lo);
            let b = 10f64.powi(d + 1).min(w_hi);
            if b > a {
                let top = b.min(w_delay_end.max(a));
                total += ((b / a).ln() * top * plant.delay / 0.35).ceil().max(32.0) + 1.0;
            }
        }
        if !(total <= MAX_GRID as f64) {
            return Err(GridTooLarge {
                delay: plant.delay,
                points: total,
            });
        }
        let mut w = Vec::new();
        let mut q = Vec::new();
        for d in d0..d1 {
            let a = 10f64.powi(d).max(w_lo);
            let b = 10f64.powi(d + 1).min(w_hi);
            if b <= a {
                continue;
            }
            let top = b.min(w_delay_end.max(a));
            let mut n = (((b / a).ln() * top * plant.delay / 0.35).ceil() as usize).max(32);
            if n % 2 == 1 {
                n += 1;
            }
            let h = (b / a).ln() / n as f64;
            for i in 0..=n {
                let wi = a * (h * i as f64).exp();
                // Simpson in u = ln w: int f dw = int f w du
                let c = if i == 0 || i == n {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                if i == 0 && !w.is_empty() {
                    // shared end point of two segments
                    let last = q.len() - 1;
                    q[last] += c * h / 3.0 * wi;
                    continue;
                }
                w.push(wi);
                q.push(c * h / 3.0 * wi);
            }
        }
        let g: Vec<Complex64> = w.iter().map(|&x| plant.freq_response(x)).collect();
        // tail of |G|^2/w^2 beyond w_hi: geometric panels until negligible
        let mut tail_load = 0.0;
        let mut a = w_hi;
        for _ in 0..400 {
            let b = a * 1.5;
            let f = |x: f64| plant.tf.eval_jw(x).norm_sqr() / (x * x);
            let m = 0.5 * (a + b);
            let p = (b - a) / 6.0 * (f(a) + 4.0 * f(m) + f(b));
            tail_load += p;
            if p < 1e-16 * tail_load.max(1e-300) {
                break;
            }
            a = b;
        }
        Ok(FastEval {
            plant: plant.clone(),
            w,
            q,
            g,
            tail_load,
            w_hi,
            m0: plant.integrators(),
            open_rhp: plant.rhp_poles(),
        })
    }

    /// The grid's lowest frequency: slower controller time constants are not resolved.
    pub fn w_lo(&self) -> f64 {
        self.w.first().copied().unwrap_or(0.0)
    }

    pub fn grid_len(&self) -> usize {
        self.w.len()
    }

    /// Evaluate a PID candidate with everything.
    pub fn eval(&self, p: &Pid, need_margins: bool) -> LoopFigures {
        self.eval_with(
            p,
            &Needs {
                margins: need_margins,
                ..Needs::all()
            },
        )
    }

    /// Evaluate a PID candidate, computing only what `needs` asks for.
    pub fn eval_with(&self, p: &Pid, needs: &Needs) -> LoopFigures {
        self.evaluate(p, needs, None, true)
    }

    /// [`Self::eval_with`] with the sensitivity peaks at the grid's local extremes, unrefined
    /// (low by the grid's resolution, up to about 1 % on the design grid): for ranking
    /// starting points.
    pub fn eval_coarse(&self, p: &Pid, needs: &Needs) -> LoopFigures {
        self.evaluate(p, needs, None, false)
    }

    /// Evaluate a PID candidate and the derivatives of its ISE integrals and sensitivity peaks
    /// with respect to the parallel parameters, in the same pass over the grid. The gradients
    /// are `None` for an unstable loop and for a set-point ISE with set-point weights (not
    /// covered); margins (`needs.margins`) are evaluated but have no gradients.
    pub fn eval_with_gradients(
        &self,
        p: &Pid,
        needs: &Needs,
    ) -> (LoopFigures, Option<LoopGradients>) {
        if needs.setpoint_ise && (p.b != 1.0 || p.c != 1.0) {
            return (self.eval_with(p, needs), None);
        }
        let mut d = LoopGradients::default();
        let f = self.evaluate(p, needs, Some(&mut d), true);
        let stable = f.stable;
        (f, stable.then_some(d))
    }

    /// [`Self::eval_with`], with the gradients into `grad` when it is given, the peaks refined
    /// when `refine`.
    fn evaluate(
        &self,
        p: &Pid,
        needs: &Needs,
        mut grad: Option<&mut LoopGradients>,
        refine: bool,
    ) -> LoopFigures {
        let mut out = LoopFigures::default();
        let pass = self.grid_pass(p, needs, grad.is_some());
        // the arc at infinity needs |L| < 1 at the top of the grid
        if abs(pass.last) < 0.5 || abs(pass.last - 1.0) >= 1.0 {
            out.stable = false;
            return out;
        }
        out.stable = self.stable(p, &pass);
        if !out.stable {
            return out;
        }
        let pi = std::f64::consts::PI;
        // low-frequency piece [0, w0] and the tail
        let w0 = self.w[0];
        let l0 = pid_at(p, w0, 1.0, 1.0) * self.g[0];
        let e0 = (self.g[0] / ((1.0 + l0) * w0)).norm_sqr();
        out.ise_load = (pass.ise_d + e0 * w0 + self.tail_load) / pi;
        let er0 = if p.b != 1.0 || p.c != 1.0 {
            ((1.0 + l0 - self.g[0] * pid_at(p, w0, p.b, p.c)) / ((1.0 + l0) * w0)).norm_sqr()
        } else {
            (1.0 / ((1.0 + l0) * w0)).norm_sqr()
        };
        let (tail_r, d_tail_r) = self.setpoint_tail(p, needs);
        out.ise_setpoint = (pass.ise_r + er0 * w0 + tail_r) / pi;
        if let Some(d) = grad.as_deref_mut() {
            let u0 = sensitivity_slopes(p, w0, self.g[0] / (1.0 + l0));
            for j in 0..RAW {
                d.ise_load[j] = (pass.d_ise_d[j] - 2.0 * e0 * w0 * u0[j]) / pi;
                if needs.setpoint_ise {
                    d.ise_setpoint[j] =
                        (pass.d_ise_r[j] - 2.0 * er0 * w0 * u0[j] + d_tail_r[j]) / pi;
                }
            }
        }
        let lw = |w: f64| pid_at(p, w, 1.0, 1.0) * self.plant.freq_response(w);
        self.peaks(p, &pass, needs, refine.then_some(&lw), &mut out, grad);
        if needs.margins {
            self.margins(p, &lw, &mut out);
        }
        out
    }

    /// One pass over the grid: the winding of `1 + L`, `|S|` and `|T|` at every point, and the
    /// grid parts of the load and set-point ISE integrands (Simpson weights), with their
    /// derivatives when `grad`.
    fn grid_pass(&self, p: &Pid, needs: &Needs, grad: bool) -> GridPass {
        let n = self.w.len();
        let mut prev = Complex64::new(0.0, 0.0);
        let mut crossings = 0i64;
        let mut start = 0.0;
        let mut min_s = f64::INFINITY;
        let mut max_t = 0.0;
        let (mut ise_d, mut ise_r) = (0.0, 0.0);
        let (mut d_ise_d, mut d_ise_r) = ([0.0; RAW], [0.0; RAW]);
        let mut suspicious = false;
        let mut sv: Vec<f64> = Vec::with_capacity(n);
        let mut tv: Vec<f64> = Vec::with_capacity(n);
        let mut l_prev = Complex64::new(0.0, 0.0);
        let weighted = p.b != 1.0 || p.c != 1.0;
        for i in 0..n {
            let w = self.w[i];
            let cy = pid_at(p, w, 1.0, 1.0);
            let l = cy * self.g[i];
            let one_l = 1.0 + l;
            let (l2, s2) = (l.norm_sqr(), one_l.norm_sqr());
            if i == 0 {
                start = one_l.arg();
            } else {
                crossings += negative_axis_crossing(prev, one_l);
                suspicious |= chord_may_miss(l_prev, l, prev.norm_sqr(), s2);
            }
            prev = one_l;
            l_prev = l;
            let ms_i = s2.sqrt();
            sv.push(ms_i);
            if ms_i < min_s {
                min_s = ms_i;
            }
            let t = (l2 / s2).sqrt();
            tv.push(t);
            if t > max_t {
                max_t = t;
            }
            let sw = 1.0 / (one_l * w);
            let e_d = self.g[i] * sw;
            let ed2 = self.q[i] * e_d.norm_sqr();
            ise_d += ed2;
            let er2 = if !needs.setpoint_ise {
                0.0
            } else if weighted {
                let cr = pid_at(p, w, p.b, p.c);
                let e_r = (one_l - self.g[i] * cr) * sw;
                self.q[i] * e_r.norm_sqr()
            } else {
                self.q[i] * sw.norm_sqr()
            };
            ise_r += er2;
            if grad {
                let u = sensitivity_slopes(p, w, e_d * w);
                for j in 0..RAW {
                    d_ise_d[j] -= 2.0 * ed2 * u[j];
                    d_ise_r[j] -= 2.0 * er2 * u[j];
                }
            }
        }
        GridPass {
            last: prev,
            start,
            unwrap: prev.arg() + 2.0 * std::f64::consts::PI * crossings as f64,
            suspicious,
            sv,
            tv,
            min_s,
            max_t,
            ise_d,
            ise_r,
            d_ise_d,
            d_ise_r,
        }
    }

    /// Closed-loop stability from the winding on the grid ([`Self::grid_rhp_count`]), or from
    /// the full analysis where the grid's count is not clean.
    fn stable(&self, p: &Pid, pass: &GridPass) -> bool {
        match self.grid_rhp_count(p, pass) {
            Some(z) => z == 0,
            None => {
                let lp = OpenLoop {
                    tf: p.feedback_tf().mul(&self.plant.tf),
                    delay: self.plant.delay,
                };
                matches!(crate::analysis::closed_loop_rhp(&lp), Ok(Some(0)))
            }
        }
    }

    /// The closed loop's right-half-plane poles by the Nyquist count on the grid: `Z = P - N`,
    /// `N` the counter-clockwise turns of `1 + L` along the grid, closed by the arc at `w = 0`
    /// for the loop's integrators (a quarter turn clockwise each on the way in and out, `-m0
    /// pi` in all) or, without integrators, the jump from `arg(1 + L(-j w0))` to the first
    /// point, and by the mirror image below the real axis. `None` where the count is not clean:
    /// a chord that may miss a turn ([`chord_may_miss`]) or a count more than 0.1 from a whole
    /// number.
    fn grid_rhp_count(&self, p: &Pid, pass: &GridPass) -> Option<i64> {
        let pi = std::f64::consts::PI;
        let start = pass.start;
        let m0 = self.m0 + usize::from(p.ki != 0.0);
        let arc0 = if m0 == 0 {
            2.0 * (start - pi * (start / pi).round())
        } else {
            -(m0 as f64) * pi
        };
        let total = 2.0 * (pass.unwrap - start) + arc0 - 2.0 * pass.last.arg();
        let z = -total / (2.0 * pi) + self.open_rhp as f64;
        let zr = z.round();
        (!pass.suspicious && (z - zr).abs() < 0.1).then_some(zr as i64)
    }

    /// The set-point ISE beyond the grid: `|E_r|^2 = |1 - G C_r S|^2/w^2`; beyond `w_hi` the
    /// cross term oscillates with the delay and averages out, the rest is
    /// `(1 + |G C_r|^2)/w^2` (exact when delay-free). Simpson on a log grid over three decades.
    /// With its derivatives (unit set-point weights; zero otherwise).
    fn setpoint_tail(&self, p: &Pid, needs: &Needs) -> (f64, [f64; RAW]) {
        let mut tail_r = 1.0 / self.w_hi;
        let mut d_tail = [0.0; RAW];
        if !needs.setpoint_ise {
            return (tail_r, d_tail);
        }
        let weighted = p.b != 1.0 || p.c != 1.0;
        let (nt, span) = (24usize, 1000f64);
        let ht = span.ln() / nt as f64;
        for i in 0..=nt {
            let w = self.w_hi * (ht * i as f64).exp();
            let c = if i == 0 || i == nt {
                1.0
            } else if i % 2 == 1 {
                4.0
            } else {
                2.0
            };
            let gw = self.plant.freq_response(w);
            let gc = gw * pid_at(p, w, p.b, p.c);
            let weight = c * ht / 3.0 * w / (w * w);
            if self.plant.delay == 0.0 {
                // |1 - G C_r S|^2 - 1, i.e. |S|^2 - 1 with unit weights
                let one_l = 1.0 + pid_at(p, w, 1.0, 1.0) * gw;
                let extra = (1.0 - gc / one_l).norm_sqr() - 1.0;
                tail_r += weight * extra;
                if !weighted {
                    let u = sensitivity_slopes(p, w, gw / one_l);
                    let s2 = 1.0 / one_l.norm_sqr();
                    for j in 0..RAW {
                        d_tail[j] -= weight * 2.0 * s2 * u[j];
                    }
                }
            } else {
                // |L|^2, d|L|^2 = 2 Re(conj(L) G dC)
                tail_r += weight * gc.norm_sqr();
                if !weighted {
                    let dc = pid_partials(p, w);
                    for j in 0..RAW {
                        d_tail[j] += weight * 2.0 * (gc.conj() * gw * dc[j]).re;
                    }
                }
            }
        }
        (tail_r, d_tail)
    }

    /// Every local peak of |S| and |T| separately, refined on the exact response (the
    /// constraint `Ms <= bound` is the smooth family `|S(j w_k)| <= bound` over the local peaks
    /// w_k, sorted by frequency); Ms, Mt and rho into `out`, the peaks' derivatives into `grad`.
    fn peaks(
        &self,
        p: &Pid,
        pass: &GridPass,
        needs: &Needs,
        lw: Option<&dyn Fn(f64) -> Complex64>,
        out: &mut LoopFigures,
        grad: Option<&mut LoopGradients>,
    ) {
        let n = self.w.len();
        let (sv, tv) = (&pass.sv, &pass.tv);
        let bracket = |i: usize| {
            (
                self.w[i.saturating_sub(1)].ln(),
                self.w[(i + 1).min(n - 1)].ln(),
            )
        };
        let local = |v: &[f64], minimum: bool| -> Vec<usize> {
            let better = |a: f64, b: f64| if minimum { a <= b } else { a >= b };
            let mut idx: Vec<usize> = (1..n - 1)
                .filter(|&i| better(v[i], v[i - 1]) && better(v[i], v[i + 1]))
                .collect();
            idx.sort_by(|&a, &b| {
                let o = v[a].partial_cmp(&v[b]).unwrap_or(std::cmp::Ordering::Equal);
                if minimum {
                    o
                } else {
                    o.reverse()
                }
            });
            idx.truncate(PEAKS);
            idx
        };
        // (ln w, value, the frequency and plant response the value is taken at)
        let at = |i: usize, x: f64, refined: bool| {
            if refined {
                (x.exp(), self.plant.freq_response(x.exp()))
            } else {
                (self.w[i], self.g[i])
            }
        };
        // only the peaks asked for are refined; the others' figures are the grid's extremes
        let mut s_peaks: Vec<(f64, f64, (f64, Complex64))> = local(sv, true)
            .into_iter()
            .take(if needs.s_peaks { PEAKS } else { 0 })
            .map(|i| {
                let Some(lw) = lw else {
                    return (self.w[i].ln(), 1.0 / sv[i], at(i, 0.0, false));
                };
                let (a, b) = bracket(i);
                let (x, v) = crate::numeric::brent_min_from(
                    |x| abs(1.0 + lw(x.exp())),
                    a,
                    b,
                    self.w[i].ln(),
                    sv[i],
                    1e-9,
                );
                (x, 1.0 / v.min(sv[i]), at(i, x, v < sv[i]))
            })
            .collect();
        let mut t_peaks: Vec<(f64, f64, (f64, Complex64))> = local(tv, false)
            .into_iter()
            .take(if needs.t_peaks { PEAKS } else { 0 })
            .map(|i| {
                let Some(lw) = lw else {
                    return (self.w[i].ln(), tv[i], at(i, 0.0, false));
                };
                let (a, b) = bracket(i);
                let (x, v) = crate::numeric::brent_min_from(
                    |x| {
                        let l = lw(x.exp());
                        -(abs(l) / abs(1.0 + l))
                    },
                    a,
                    b,
                    self.w[i].ln(),
                    -tv[i],
                    1e-9,
                );
                (x, (-v).max(tv[i]), at(i, x, -v > tv[i]))
            })
            .collect();
        s_peaks.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal));
        t_peaks.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal));
        let ms = s_peaks.iter().map(|p| p.1).fold(1.0 / pass.min_s, f64::max);
        out.ms = ms;
        out.rho = 1.0 / ms;
        out.mt = t_peaks.iter().map(|p| p.1).fold(pass.max_t, f64::max);
        for k in 0..PEAKS {
            out.s_peaks[k] = s_peaks.get(k).map_or(0.0, |p| p.1);
            out.t_peaks[k] = t_peaks.get(k).map_or(0.0, |p| p.1);
        }
        let Some(d) = grad else {
            return;
        };
        // d|S| = -|S| u, d|T| = |T| (Re(dC/C) - u)
        let slopes = |(w, g): (f64, Complex64)| {
            let cy = pid_at(p, w, 1.0, 1.0);
            (sensitivity_slopes(p, w, g / (1.0 + cy * g)), cy)
        };
        for (k, &(_, v, wg)) in s_peaks.iter().enumerate() {
            let (u, _) = slopes(wg);
            d.s_peaks[k] = u.map(|uj| -v * uj);
        }
        for (k, &(_, v, wg)) in t_peaks.iter().enumerate() {
            let (u, cy) = slopes(wg);
            let dc = pid_partials(p, wg.0);
            for j in 0..RAW {
                d.t_peaks[k][j] = v * ((dc[j] / cy).re - u[j]);
            }
        }
    }

    /// The critical multipliers `1/|L|` at every phase crossing of the loop (w = 0 included
    /// when `L(0) < 0`), ascending.
    pub fn critical_multipliers(&self, p: &Pid) -> Vec<f64> {
        let lw = |w: f64| pid_at(p, w, 1.0, 1.0) * self.plant.freq_response(w);
        let mut f = LoopFigures::default();
        let mut ks = self.crossings(p, &lw, &mut f);
        ks.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
        ks
    }

    fn margins(&self, p: &Pid, lw: &dyn Fn(f64) -> Complex64, out: &mut LoopFigures) {
        let ks = self.crossings(p, lw, out);
        out.gm_upper = ks
            .iter()
            .copied()
            .filter(|&k| k > 1.0)
            .fold(None, |a: Option<f64>, k| Some(a.map_or(k, |x| x.min(k))));
        out.gm_lower = ks
            .iter()
            .copied()
            .filter(|&k| k < 1.0)
            .fold(None, |a: Option<f64>, k| Some(a.map_or(k, |x| x.max(k))))
            .map(|k| 1.0 / k);
    }

    /// Phase-crossing multipliers; fills the phase and delay margins of `out`.
    fn crossings(&self, p: &Pid, lw: &dyn Fn(f64) -> Complex64, out: &mut LoopFigures) -> Vec<f64> {
        let _ = p;
        let n = self.w.len();
        let mut ks: Vec<f64> = Vec::new();
        let mut pms: Vec<(f64, f64)> = Vec::new();
        let l_at = |i: usize| pid_at(p, self.w[i], 1.0, 1.0) * self.g[i];
        let mut prev = l_at(0);
        if self.m0 == 0 && p.ki == 0.0 {
            let l0 = pid_at(p, 0.0, 1.0, 1.0) * self.plant.freq_response(0.0); // exact, real
            if l0.re < 0.0 {
                ks.push(1.0 / l0.norm());
            }
        }
        for i in 1..n {
            let cur = l_at(i);
            let (p2, c2) = (prev.norm_sqr(), cur.norm_sqr());
            // a gain crossing: ln|L| changes sign (the logarithms only where it does)
            if (p2 - 1.0) * (c2 - 1.0) < 0.0 {
                let (g0, g1) = (0.5 * p2.ln(), 0.5 * c2.ln());
                let x = crate::numeric::find_root(
                    |x| lw(x.exp()).norm().ln(),
                    self.w[i - 1].ln(),
                    self.w[i].ln(),
                    g0,
                    g1,
                    1e-12,
                );
                let l = lw(x.exp());
                let mut a = l.arg().to_degrees();
                while a > 0.0 {
                    a -= 360.0;
                }
                while a <= -360.0 {
                    a += 360.0;
                }
                pms.push((180.0 + a, x.exp()));
            }
            if prev.im * cur.im < 0.0 && (prev.re < 0.0 || cur.re < 0.0) && c2.max(p2) > 1e-4 {
                let f = |x: f64| {
                    let l = lw(x.exp());
                    l.im / l.norm()
                };
                let x = crate::numeric::find_root(
                    f,
                    self.w[i - 1].ln(),
                    self.w[i].ln(),
                    prev.im / prev.norm(),
                    cur.im / cur.norm(),
                    1e-12,
                );
                let l = lw(x.exp());
                if l.re < 0.0 {
                    ks.push(1.0 / l.norm());
                }
            }
            prev = cur;
        }
        out.pm = pms
            .iter()
            .map(|x| x.0)
            .fold(None, |a: Option<f64>, v| Some(a.map_or(v, |x| x.min(v))));
        out.dm = pms
            .iter()
            .map(|&(pm, w)| (pm.to_radians()).rem_euclid(2.0 * std::f64::consts::PI) / w)
            .fold(None, |a: Option<f64>, v| Some(a.map_or(v, |x| x.min(v))));
        ks
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::{analyze_loop, ise_parseval, StepInput};
    use crate::controller::Controller;

    /// The fast path agrees with the reference analysis and Parseval integral.
    #[test]
    fn agrees_with_the_reference_paths() {
        for (g, spec) in [
            ("exp(-s)/(s+1)", "pid:kc=0.7925,ti=0.8196,td=0.4359,n=10"),
            ("exp(-0.4s)/(s-1)", "pid:kc=2.253,ti=1.473,td=0.1945,n=10"),
            ("exp(-s)/s", "pi:kc=0.35,ti=13.4"),
            (
                "exp(-0.5s)/((2s+1)(s+1))",
                "pid:kc=2,ti=2.5,td=0.4,n=10,b=0.6,c=0",
            ),
        ] {
            let plant = Plant::parse(g).unwrap();
            let c = Controller::parse(spec).unwrap();
            let p = c.as_pid().unwrap();
            let fe = FastEval::new(&plant).unwrap();
            let f = fe.eval(p, true);
            assert!(f.stable, "{g}");
            let a = analyze_loop(&c, &plant).unwrap();
            let rel = |x: f64, y: f64| (x - y).abs() / y.abs();
            assert!(
                rel(f.ms, a.ms.unwrap()) < 1e-7,
                "{g}: ms {} vs {:?}",
                f.ms,
                a.ms
            );
            assert!(rel(f.mt, a.mt.unwrap()) < 1e-7, "{g}: mt");
            assert_eq!(f.gm_upper.is_some(), a.gain_margin_upper.is_some());
            if let (Some(x), Some(y)) = (f.gm_upper, a.gain_margin_upper) {
                assert!(rel(x, y) < 1e-8, "{g}: gm {x} vs {y}");
            }
            if let (Some(x), Some(y)) = (f.pm, a.phase_margin_deg) {
                assert!(rel(x, y) < 1e-8, "{g}: pm");
            }
            for (input, val) in [
                (StepInput::Load, f.ise_load),
                (StepInput::Setpoint, f.ise_setpoint),
            ] {
                let r = ise_parseval(&c, &plant, input).unwrap();
                // the set-point tail beyond the grid is modelled (its delay-oscillating cross term
                // is dropped): 1e-4; the load tail is exact to rounding
                let tol = if input == StepInput::Load { 2e-5 } else { 2e-4 };
                assert!(rel(val, r) < tol, "{g} {input:?}: fast {val} vs {r}");
            }
        }
        let plant = Plant::parse("exp(-s)/(s+1)").unwrap();
        let fe = FastEval::new(&plant).unwrap();
        let c = Controller::parse("pi:kc=3,ti=1").unwrap();
        assert!(!fe.eval(c.as_pid().unwrap(), false).stable);
    }

    /// Gain crossovers in the upper half plane of a stable loop: PI (kc = 0.5, ti = 1) on
    /// `e^{-0.1 s}/((s+1)(0.01 s^2 + 0.004 s + 1))`, whose resonance at 10 rad/s (damping 0.02)
    /// lifts |L| above 1 twice while the phase lies between -180 and -360 deg (no encirclement:
    /// stable). The crossovers are bisected on |L(jw)| = 1 from the closed form of L, their
    /// margins are `180 + arg L` with arg L taken in (-360, 0], and the delay margin is the
    /// least `(PM mod 2 pi)/w`.
    #[test]
    fn negative_phase_margins_of_a_stable_loop_in_closed_form() {
        use num_complex::Complex64 as C;
        let plant = Plant::parse("exp(-0.1s)/((s+1)*(0.01s^2+0.004s+1))").unwrap();
        let fe = FastEval::new(&plant).unwrap();
        let c = Controller::parse("pi:kc=0.5,ti=1").unwrap();
        let f = fe.eval(c.as_pid().unwrap(), true);
        assert!(f.stable);
        let l = |w: f64| {
            let s = C::new(0.0, w);
            0.5 * (1.0 + 1.0 / s) * (-0.1 * s).exp()
                / ((s + 1.0) * (0.01 * s * s + 0.004 * s + 1.0))
        };
        let cross = |lo: f64, hi: f64| {
            let g = |w: f64| l(w).norm() - 1.0;
            assert!(g(lo) * g(hi) < 0.0, "[{lo}, {hi}]");
            let side = g(lo) > 0.0;
            crate::numeric::bisect_boundary(|w| (g(w) > 0.0) == side, lo, hi, 200)
        };
        let (mut pm_min, mut dm_min) = (f64::INFINITY, f64::INFINITY);
        for (lo, hi) in [(0.3, 0.8), (9.5, 10.0), (10.0, 10.5)] {
            let w = cross(lo, hi);
            let mut a = l(w).arg().to_degrees();
            if a > 0.0 {
                a -= 360.0;
            }
            let pm = 180.0 + a;
            pm_min = pm_min.min(pm);
            dm_min = dm_min.min(pm.to_radians().rem_euclid(2.0 * std::f64::consts::PI) / w);
        }
        // the last crossover's margin is about -92.8 deg: its arg L is in the upper half plane
        assert!((-95.0..-90.0).contains(&pm_min), "{pm_min}");
        assert!(
            (f.pm.unwrap() - pm_min).abs() < 1e-7,
            "{:?} against {pm_min}",
            f.pm
        );
        assert!(
            (f.dm.unwrap() - dm_min).abs() < 1e-8,
            "{:?} against {dm_min}",
            f.dm
        );
        let a = analyze_loop(&c, &plant).unwrap();
        assert!((a.phase_margin_min_deg.unwrap() - pm_min).abs() < 1e-7);
    }

    /// The analytic gradients of the ISE integrals and of every sensitivity peak agree with
    /// central differences of the figures themselves (relative step 1e-6 on each of kp, ki, kd,
    /// tf), on stable, unstable, integrating, delay-free (the set-point tail's other branch) and
    /// lightly damped plants, PI and PID.
    #[test]
    fn gradients_agree_with_central_differences() {
        for (g, spec) in [
            ("exp(-s)/(s+1)", "pid:kc=0.7925,ti=0.8196,td=0.4359,n=10"),
            ("exp(-s)/(s+1)", "pi:kc=0.4,ti=1.1"),
            ("exp(-0.4s)/(s-1)", "pid:kc=2.253,ti=1.473,td=0.1945,n=10"),
            ("exp(-s)/s", "pid:kc=0.5,ti=8,td=0.3,n=10"),
            ("1/((s+1)^3)", "pid:kc=2,ti=2,td=0.5,n=8"),
            ("exp(-0.2s)/(s^2+0.4s+1)", "pid:kc=0.3,ti=0.8,td=0.6,n=10"),
            (
                "-3exp(-0.5s)/((2s+1)(s+1))",
                "pid:kc=-0.5,ti=2.5,td=0.4,n=10",
            ),
        ] {
            let plant = Plant::parse(g).unwrap();
            let fe = FastEval::new(&plant).unwrap();
            let p0 = Controller::parse(spec).unwrap().as_pid().unwrap().clone();
            let needs = Needs {
                margins: false,
                ..Needs::all()
            };
            let (f0, d) = fe.eval_with_gradients(&p0, &needs);
            let d = d.expect("stable loop");
            assert_eq!(f0, fe.eval_with(&p0, &needs), "{g}: same figures");
            let at = |j: usize, h: f64| {
                let mut p = p0.clone();
                let v = [&mut p.kp, &mut p.ki, &mut p.kd, &mut p.tf];
                *v[j] += h;
                fe.eval_with(&p, &needs)
            };
            let scale = [p0.kp, p0.ki, p0.kd, p0.tf];
            for j in 0..RAW {
                if scale[j] == 0.0 && j == 3 {
                    continue;
                }
                let h = 1e-6 * scale[j].abs().max(1e-2);
                let (fp, fm) = (at(j, h), at(j, -h));
                let cd = |a: f64, b: f64| (a - b) / (2.0 * h);
                let mut pairs = vec![
                    (
                        "ise_load",
                        d.ise_load[j],
                        cd(fp.ise_load, fm.ise_load),
                        f0.ise_load,
                    ),
                    (
                        "ise_setpoint",
                        d.ise_setpoint[j],
                        cd(fp.ise_setpoint, fm.ise_setpoint),
                        f0.ise_setpoint,
                    ),
                ];
                for k in 0..PEAKS {
                    for (what, v, dv, vp, vm) in [
                        (
                            "s_peak",
                            f0.s_peaks[k],
                            d.s_peaks[k][j],
                            fp.s_peaks[k],
                            fm.s_peaks[k],
                        ),
                        (
                            "t_peak",
                            f0.t_peaks[k],
                            d.t_peaks[k][j],
                            fp.t_peaks[k],
                            fm.t_peaks[k],
                        ),
                    ] {
                        if v > 0.0 {
                            pairs.push((what, dv, cd(vp, vm), 1.0));
                        }
                    }
                }
                for (what, exact, fd, size) in pairs {
                    // relative to the figure's own size per unit of the parameter's scale
                    let tol = 2e-5 * (size / scale[j].abs().max(1e-2)).max(exact.abs());
                    assert!(
                        (exact - fd).abs() <= tol,
                        "{g} {spec} d{what}/dθ{j}: analytic {exact} vs central {fd}"
                    );
                }
            }
        }
    }

    fn pid(kp: f64, ki: f64, kd: f64, tf: f64, b: f64, c: f64) -> Pid {
        Pid {
            kp,
            ki,
            kd,
            tf,
            b,
            c,
            ..Pid::pi(1.0, 1.0).unwrap()
        }
    }

    /// `(1/2pi) int |B(jw)/A(jw)|^2 dw` for `A = a0 s^3 + a1 s^2 + a2 s + a3`, `B = b0 s^2 + b1 s
    /// + b2` (the third-order entry of the ISE table, Åström, Introduction to Stochastic Control
    /// Theory, ch. 5, table 5.1).
    fn ise3(a: [f64; 4], b: [f64; 3]) -> f64 {
        let ([a0, a1, a2, a3], [b0, b1, b2]) = (a, b);
        (b0 * b0 * a2 * a3 + (b1 * b1 - 2.0 * b0 * b2) * a0 * a3 + b2 * b2 * a0 * a1)
            / (2.0 * a0 * a3 * (a1 * a2 - a0 * a3))
    }

    /// The Parseval ISE of a delay-free loop against the closed form of the ISE table: PI and
    /// PID with set-point weights on `1/(s+1)`.
    #[test]
    fn ise_matches_the_closed_form_without_delay() {
        let plant = Plant::parse("1/(s+1)").unwrap();
        let fe = FastEval::new(&plant).unwrap();
        let rel = |x: f64, y: f64| (x - y).abs() / y;
        // PI (kd = 0): A = s^2 + (1 + kp) s + ki; load Y = 1/A, set point E = (s + 1 + (1-b) kp)/A
        for (kp, ki, b) in [(2.0, 1.5, 1.0), (2.0, 1.5, 0.5), (0.5, 0.2, 0.0)] {
            let f = fe.eval(&pid(kp, ki, 0.0, 0.0, b, 1.0), false);
            assert!(f.stable);
            // the second-order entry: (b0^2 a2 + b1^2 a0)/(2 a0 a1 a2) for B = b0 s + b1
            let b1 = 1.0 + (1.0 - b) * kp;
            let load = 1.0 / (2.0 * ki * (1.0 + kp));
            let sp = (ki + b1 * b1) / (2.0 * (1.0 + kp) * ki);
            assert!(
                rel(f.ise_load, load) < 1e-6,
                "{kp} {ki}: load {} vs {load}",
                f.ise_load
            );
            assert!(
                rel(f.ise_setpoint, sp) < 1e-6,
                "{kp} {ki} {b}: sp {} vs {sp}",
                f.ise_setpoint
            );
        }
        // PID with a filter: A = tf s^3 + (1 + tf + kp tf + kd) s^2 + (1 + kp + ki tf) s + ki,
        // load B = tf s + 1, set point B = tf s^2 + (1 + tf + (1-b) kp tf + (1-c) kd) s + 1 + (1-b) kp
        let (kp, ki, kd, tf, b, c) = (2.0, 1.5, 0.2, 0.5, 0.6, 0.2);
        let a = [tf, 1.0 + tf + kp * tf + kd, 1.0 + kp + ki * tf, ki];
        let load = ise3(a, [0.0, tf, 1.0]);
        let sp = ise3(
            a,
            [
                tf,
                1.0 + tf + (1.0 - b) * kp * tf + (1.0 - c) * kd,
                1.0 + (1.0 - b) * kp,
            ],
        );
        let f = fe.eval(&pid(kp, ki, kd, tf, b, c), false);
        assert!(
            rel(f.ise_load, load) < 1e-6,
            "pid load {} vs {load}",
            f.ise_load
        );
        assert!(
            rel(f.ise_setpoint, sp) < 1e-6,
            "pid sp {} vs {sp}",
            f.ise_setpoint
        );
        // unit weights, and a derivative weight alone (b = 1, c = 0.2)
        for c in [1.0, 0.2] {
            let f1 = fe.eval(&pid(kp, ki, kd, tf, 1.0, c), false);
            let sp1 = ise3(a, [tf, 1.0 + tf + (1.0 - c) * kd, 1.0]);
            assert!(
                rel(f1.ise_setpoint, sp1) < 1e-6,
                "c {c}: sp {} vs {sp1}",
                f1.ise_setpoint
            );
            assert!(
                rel(f1.ise_load, load) < 1e-6,
                "c {c}: load {} vs {load}",
                f1.ise_load
            );
        }
        // |S| rises monotonically to 1 for P control of 1/(s+1) (no interior peak), |T| falls:
        // the grid's extremes at its ends w = 30 and w = 1e-4
        let f = fe.eval(&pid(2.0, 0.0, 0.0, 0.0, 1.0, 1.0), false);
        let l = |w: f64| Complex64::new(2.0, 0.0) / Complex64::new(1.0, w);
        assert!(
            (f.ms - 1.0 / (1.0 + l(30.0)).norm()).abs() < 1e-12,
            "{}",
            f.ms
        );
        assert!(
            (f.mt - l(1e-4).norm() / (1.0 + l(1e-4)).norm()).abs() < 1e-12,
            "{}",
            f.mt
        );
        // P control of the integrator 1/s: E = 1/(s + K), ISE = 1/(2K)
        let fi = FastEval::new(&Plant::parse("1/s").unwrap()).unwrap();
        let f = fi.eval(&pid(2.0, 0.0, 0.0, 0.0, 1.0, 1.0), false);
        assert!(f.stable);
        assert!(rel(f.ise_setpoint, 0.25) < 1e-6, "{}", f.ise_setpoint);
    }

    /// P control of `exp(-s)/(s+1)` with K = 2: the margins in closed form. The phase crossings
    /// solve `w + atan w = (2k+1) pi` (bisection), `1/|L| = sqrt(1 + w^2)/K`; the gain crossover
    /// is `w = sqrt(K^2 - 1)`, PM = 180 - (atan w + w) deg, DM = PM/w.
    #[test]
    fn margins_of_a_p_loop_in_closed_form() {
        let plant = Plant::parse("exp(-s)/(s+1)").unwrap();
        let fe = FastEval::new(&plant).unwrap();
        let k = 2.0;
        let p = pid(k, 0.0, 0.0, 0.0, 1.0, 1.0);
        let f = fe.eval(&p, true);
        assert!(f.stable);
        let root = phase_crossing_of_fopdt;
        let pi = std::f64::consts::PI;
        // the grid ends at w_hi = 30: crossings with (2k+1) pi - pi/2 < 30
        let want: Vec<f64> = (0..5)
            .map(|j| root((2 * j + 1) as f64 * pi))
            .filter(|&w| w < 30.0)
            .map(|w| (1.0 + w * w).sqrt() / k)
            .collect();
        let ks = fe.critical_multipliers(&p);
        assert_eq!(ks.len(), want.len(), "{ks:?} vs {want:?}");
        for (a, b) in ks.iter().zip(&want) {
            assert!((a - b).abs() < 1e-9 * b, "{a} vs {b}");
        }
        assert!((f.gm_upper.unwrap() - want[0]).abs() < 1e-9 * want[0]);
        assert_eq!(f.gm_lower, None);
        let wc = (k * k - 1.0f64).sqrt();
        let pm = 180.0 - (wc.atan() + wc).to_degrees();
        assert!((f.pm.unwrap() - pm).abs() < 1e-8, "{:?} vs {pm}", f.pm);
        let dm = pm.to_radians() / wc;
        assert!((f.dm.unwrap() - dm).abs() < 1e-9, "{:?} vs {dm}", f.dm);
        // |S| peaks: 1/rho
        assert_eq!(f.rho, 1.0 / f.ms);
        // without margins: none computed
        let g = fe.eval(&p, false);
        assert_eq!((g.pm, g.dm, g.gm_upper), (None, None, None));
        assert_eq!(g.ms, f.ms);
    }

    /// A static loop `L = -0.5` (the plant -1, P gain 0.5): the crossing at w = 0 gives the
    /// multiplier 2, |S| = 2 and |T| = 1 everywhere.
    #[test]
    fn static_negative_loop() {
        let fe = FastEval::new(&Plant::parse("-1").unwrap()).unwrap();
        let p = pid(0.5, 0.0, 0.0, 0.0, 1.0, 1.0);
        assert_eq!(fe.critical_multipliers(&p), vec![2.0]);
        let f = fe.eval(&p, true);
        assert!(f.stable);
        assert_eq!(f.gm_upper, Some(2.0));
        assert_eq!(f.gm_lower, None);
        assert!(
            (f.ms - 2.0).abs() < 1e-12 && (f.mt - 1.0).abs() < 1e-12,
            "{f:?}"
        );
    }

    /// The lower gain margin, the delay margin and the phase-crossing multipliers of the loops
    /// of `agrees_with_the_reference_paths` against the reference analysis.
    #[test]
    fn lower_margin_delay_margin_and_multipliers_agree_with_the_analysis() {
        for (g, spec) in [
            ("exp(-s)/(s+1)", "pid:kc=0.7925,ti=0.8196,td=0.4359,n=10"),
            ("exp(-0.4s)/(s-1)", "pid:kc=2.253,ti=1.473,td=0.1945,n=10"),
            ("exp(-s)/s", "pi:kc=0.35,ti=13.4"),
        ] {
            let plant = Plant::parse(g).unwrap();
            let c = Controller::parse(spec).unwrap();
            let p = c.as_pid().unwrap();
            let fe = FastEval::new(&plant).unwrap();
            let f = fe.eval(p, true);
            let a = analyze_loop(&c, &plant).unwrap();
            let rel = |x: f64, y: f64| (x - y).abs() / y.abs();
            assert_eq!(f.gm_lower.is_some(), a.gain_margin_lower.is_some(), "{g}");
            if let (Some(x), Some(y)) = (f.gm_lower, a.gain_margin_lower) {
                assert!(rel(x, y) < 1e-8, "{g}: gm lower {x} vs {y}");
            }
            let (x, y) = (f.dm.unwrap(), a.delay_margin.unwrap());
            assert!(rel(x, y) < 1e-7, "{g}: dm {x} vs {y}");
            assert!((f.rho - a.robustness_index).abs() < 1e-7, "{g}: rho");
            // the fast grid ends at w_hi: compare the crossings below it
            let ks = fe.critical_multipliers(p);
            let mut want = a.phase_crossover_multipliers.clone();
            want.sort_by(|a, b| a.partial_cmp(b).unwrap());
            assert!(!ks.is_empty(), "{g}");
            for k in &ks[..2.min(ks.len())] {
                assert!(
                    want.iter().any(|w| rel(*k, *w) < 1e-8),
                    "{g}: {k} not in {want:?}"
                );
            }
        }
    }

    /// The local |S| and |T| peaks against a fine independent scan of the exact response.
    #[test]
    fn sensitivity_peaks_match_a_fine_scan() {
        let plant = Plant::parse("exp(-s)/(s+1)").unwrap();
        let fe = FastEval::new(&plant).unwrap();
        let p = pid(1.2, 0.9, 0.3, 0.03, 1.0, 1.0);
        let f = fe.eval(&p, false);
        assert!(f.stable);
        // |S| and |T| on 400k log-spaced points between the grid's ends
        let (lo, hi) = (fe.w_lo().ln(), 30f64.ln());
        let m = 400_000;
        let mut s = Vec::with_capacity(m);
        let mut t = Vec::with_capacity(m);
        for i in 0..m {
            let w = (lo + (hi - lo) * i as f64 / (m - 1) as f64).exp();
            let l = pid_at(&p, w, 1.0, 1.0) * plant.freq_response(w);
            s.push(1.0 / (1.0 + l).norm());
            t.push(l.norm() / (1.0 + l).norm());
        }
        let peaks = |v: &[f64]| -> Vec<f64> {
            let mut idx: Vec<usize> = (1..v.len() - 1)
                .filter(|&i| v[i] > v[i - 1] && v[i] >= v[i + 1])
                .collect();
            idx.sort_by(|&a, &b| v[b].partial_cmp(&v[a]).unwrap());
            idx.truncate(PEAKS);
            idx.sort();
            idx.iter().map(|&i| v[i]).collect()
        };
        let (ps, pt) = (peaks(&s), peaks(&t));
        assert!(ps.len() >= 2 && pt.len() >= 2, "{ps:?} {pt:?}");
        for (k, want) in ps.iter().enumerate() {
            assert!(
                (f.s_peaks[k] - want).abs() < 1e-6,
                "S peak {k}: {:?} vs {ps:?}",
                f.s_peaks
            );
        }
        for (k, want) in pt.iter().enumerate() {
            assert!(
                (f.t_peaks[k] - want).abs() < 1e-6,
                "T peak {k}: {:?} vs {pt:?}",
                f.t_peaks
            );
        }
        let smax = ps.iter().copied().fold(0.0, f64::max);
        let tmax = pt.iter().copied().fold(0.0, f64::max);
        assert!((f.ms - smax).abs() < 1e-6 && (f.mt - tmax).abs() < 1e-6);
        // without the peaks, Ms and Mt are the grid's extremes: below the refined peaks, by
        // the grid's resolution only, and no slot is filled
        let g = fe.eval_with(
            &p,
            &Needs {
                s_peaks: false,
                t_peaks: false,
                ..Needs::all()
            },
        );
        assert!(
            g.ms <= f.ms && g.ms > f.ms * (1.0 - 1e-3),
            "{} vs {}",
            g.ms,
            f.ms
        );
        assert!(
            g.mt <= f.mt && g.mt > f.mt * (1.0 - 1e-3),
            "{} vs {}",
            g.mt,
            f.mt
        );
        assert!(g.s_peaks.iter().chain(&g.t_peaks).all(|v| *v == 0.0));
        assert_eq!(g.ise_load, f.ise_load);
        // the coarse evaluation fills the same slots with the grid's extremes: below the
        // refined peaks, by the grid's resolution only; the integrals are the same
        let c = fe.eval_coarse(&p, &Needs::all());
        for (coarse, fine) in c
            .s_peaks
            .iter()
            .zip(&f.s_peaks)
            .chain(c.t_peaks.iter().zip(&f.t_peaks))
        {
            assert!(
                *coarse <= *fine && (*coarse > fine * (1.0 - 2e-2) || *fine == 0.0),
                "{coarse} vs {fine}"
            );
        }
        assert_eq!((c.ise_load, c.ise_setpoint), (f.ise_load, f.ise_setpoint));
    }

    /// The grid of `exp(-s)/(s+1)` by hand: w from 1e-4 (1e-4 times the slowest time scale) to
    /// 30; per decade max(32, ceil(ln 10 * top * theta / 0.35)) panels (even), top the decade's
    /// end capped at 20/theta: 32 each up to 1, 66 on [1, 10], 64 on [10, 30]: 1 + 32*4 + 66 + 64.
    #[test]
    fn grid_by_hand() {
        let fe = FastEval::new(&Plant::parse("exp(-s)/(s+1)").unwrap()).unwrap();
        assert!((fe.w_lo() - 1e-4).abs() < 1e-19);
        assert_eq!(fe.grid_len(), 1 + 32 * 4 + 66 + 64);
    }

    /// The frequency where `w + atan(w) = target`: the phase crossings `arg L = -target` of a
    /// P loop on `e^{-s}/(s+1)` (target an odd multiple of pi), by bisection on [0, 100].
    fn phase_crossing_of_fopdt(target: f64) -> f64 {
        let (mut a, mut b) = (0.0f64, 100.0f64);
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if m + m.atan() < target {
                a = m;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    }

    /// `L = -0.5 exp(-s)/(s+1)` (P gain 0.25 on `-2 exp(-s)/(s+1)`, `L(0) = -0.5 < 0`): the
    /// crossing at w = 0 gives the multiplier 2 (as in the reference analysis,
    /// `phase_crossings`), the others solve `w + atan w = 2 k pi` with `1/|L| = 2 sqrt(1 + w^2)`.
    #[test]
    fn negative_dc_loop_has_its_crossing_at_zero() {
        let plant = Plant::parse("-2exp(-s)/(s+1)").unwrap();
        let fe = FastEval::new(&plant).unwrap();
        let p = pid(0.25, 0.0, 0.0, 0.0, 1.0, 1.0);
        let root = phase_crossing_of_fopdt;
        let pi = std::f64::consts::PI;
        let mut want = vec![2.0];
        want.extend(
            (1..6)
                .map(|k| root(2.0 * k as f64 * pi))
                .filter(|&w| w < 30.0)
                .map(|w| 2.0 * (1.0 + w * w).sqrt()),
        );
        let ks = fe.critical_multipliers(&p);
        assert_eq!(ks.len(), want.len(), "{ks:?} vs {want:?}");
        for (a, b) in ks.iter().zip(&want) {
            assert!((a - b).abs() < 1e-9 * b, "{a} vs {b}");
        }
        let c = Controller::parse("p:kc=0.25").unwrap();
        let a = analyze_loop(&c, &plant).unwrap();
        assert_eq!(a.phase_crossover_multipliers.first(), Some(&2.0));
        let f = fe.eval(&p, true);
        assert!(f.stable);
        assert_eq!(f.gm_upper, Some(2.0));
        assert_eq!(a.gain_margin_upper, Some(2.0));
    }

    /// A filtered D term alone on `1/(s+1)`: `L = s/((0.1 s + 1)(s + 1))`, phase in (-90, 90)
    /// degrees, `L(0) = 0`: no phase crossing at all, none at w = 0.
    #[test]
    fn derivative_only_loop_has_no_crossing() {
        let fe = FastEval::new(&Plant::parse("1/(s+1)").unwrap()).unwrap();
        let p = pid(0.0, 0.0, 1.0, 0.1, 1.0, 1.0);
        assert_eq!(fe.critical_multipliers(&p), Vec::<f64>::new());
    }

    /// The crossings of the negative real axis by a chord, by hand: long chords whose
    /// intercept lies on the other side of the origin than an end, ends on the axis (`+0` is
    /// the upper half-plane, `-0` the lower, as `atan2` has it), both directions, and a chord
    /// through the origin (no crossing: `1 + L = 0` on the chord is a closed-loop pole on the
    /// imaginary axis, which the count leaves to the stability verdict's fallback).
    #[test]
    fn chords_across_the_negative_real_axis_by_hand() {
        let c = Complex64::new;
        for (a, b, want) in [
            // (1, 1) to (-3, -1): the chord meets the axis at -1, upper to lower
            (c(1.0, 1.0), c(-3.0, -1.0), 1),
            (c(-3.0, -1.0), c(1.0, 1.0), -1),
            // (-1, 1) to (3, -1): at +1, no crossing of the negative axis
            (c(-1.0, 1.0), c(3.0, -1.0), 0),
            (c(3.0, -1.0), c(-1.0, 1.0), 0),
            // (-3, 1) to (1, -3): at -2; (-1, 3) to (2, -1): at 5/4
            (c(-3.0, 1.0), c(1.0, -3.0), 1),
            (c(-1.0, 3.0), c(2.0, -1.0), 0),
            // (2, 1) to (-1, -3): at 5/4
            (c(2.0, 1.0), c(-1.0, -3.0), 0),
            // an end on the axis: its real part is the intercept
            (c(-2.0, 0.0), c(5.0, -1.0), 1),
            (c(5.0, 1.0), c(-2.0, -0.0), 1),
            (c(-2.0, -0.0), c(5.0, 1.0), -1),
            (c(2.0, 0.0), c(-5.0, -1.0), 0),
            // the same half-plane: none
            (c(-2.0, 1.0), c(-3.0, 0.5), 0),
            (c(-2.0, -0.0), c(-3.0, -1.0), 0),
            // through the origin
            (c(1.0, 1.0), c(-1.0, -1.0), 0),
        ] {
            assert_eq!(negative_axis_crossing(a, b), want, "{a} to {b}");
        }
    }

    /// A phase crossing is found whatever side of the imaginary axis the grid cell's ends lie
    /// on: on grids of a single cell whose ends straddle the axis, P on `1/(s+1)^3` (from the
    /// lower right to the upper left, the crossing at `w = sqrt 3`, `k = 8/kc`) and on
    /// `(s+1)^3/(s^3 (0.01s+1))` (from the upper left to the lower right: the phase rises
    /// through -180 deg), against the loop's own grid.
    #[test]
    fn a_phase_crossing_in_a_cell_across_the_imaginary_axis() {
        for (g, kc, cell, closed) in [
            ("1/(s+1)^3", 2.0, [0.3, 3.0], Some(4.0)),
            ("(s+1)^3/(s^3*(0.01s+1))", 0.5, [0.3, 10.0], None),
        ] {
            let plant = Plant::parse(g).unwrap();
            let p = pid(kc, 0.0, 0.0, 0.0, 1.0, 1.0);
            let fine = FastEval::new(&plant).unwrap();
            let l = |w: f64| pid_at(&p, w, 1.0, 1.0) * plant.freq_response(w);
            let (l0, l1) = (l(cell[0]), l(cell[1]));
            assert!(l0.re * l1.re < 0.0 && l0.im * l1.im < 0.0, "{g}: {l0} {l1}");
            let coarse = FastEval {
                w: cell.to_vec(),
                g: cell.iter().map(|&w| plant.freq_response(w)).collect(),
                ..FastEval::new(&plant).unwrap()
            };
            let ks = coarse.critical_multipliers(&p);
            assert_eq!(ks.len(), 1, "{g}: {ks:?}");
            let all = fine.critical_multipliers(&p);
            assert!(
                all.iter().any(|k| (k - ks[0]).abs() < 1e-9 * k),
                "{g}: {ks:?} not in {all:?}"
            );
            if let Some(k) = closed {
                assert!((ks[0] - k).abs() < 1e-9 * k, "{g}: {ks:?}");
            }
        }
    }

    /// No gradients where they are not covered: a set-point ISE with either set-point weight
    /// away from 1, and an unstable loop; the figures are those of `eval_with`.
    #[test]
    fn gradients_are_withheld_where_they_are_not_covered() {
        let fe = FastEval::new(&Plant::parse("exp(-s)/(s+1)").unwrap()).unwrap();
        let needs = Needs::all();
        for (b, c) in [(0.5, 1.0), (1.0, 0.0), (0.7, 0.3)] {
            let p = pid(0.8, 0.8, 0.3, 0.03, b, c);
            let (f, d) = fe.eval_with_gradients(&p, &needs);
            assert!(d.is_none(), "b = {b}, c = {c}");
            assert_eq!(f.ise_setpoint, fe.eval_with(&p, &needs).ise_setpoint);
        }
        let (f, d) = fe.eval_with_gradients(&pid(0.8, 0.8, 0.3, 0.03, 1.0, 1.0), &needs);
        assert!(f.stable && d.is_some());
        let (f, d) = fe.eval_with_gradients(&pid(3.0, 0.8, 0.0, 0.0, 1.0, 1.0), &needs);
        assert!(!f.stable && d.is_none());
    }

    /// The chord rule by hand, at both sides of its bounds: a chord of 0.5 from `L = -0.8`
    /// (distance 0.2 from -1: the bound is 0.1) may miss, one of 0.09 may not; a chord of 0.6
    /// next to `L = 3` (distance 4, bound 2) may not, one of 2.1 may; in the small-gain region
    /// (`|L| <= 1/2` at both ends) no chord is suspicious, however close to its bound.
    #[test]
    fn the_chord_rule_by_hand() {
        let c = Complex64::new;
        let d2 = |l: Complex64| (1.0 + l).norm_sqr();
        for (a, b, want) in [
            (c(-0.8, 0.0), c(-0.8, 0.5), true),
            (c(-0.8, 0.0), c(-0.8, 0.09), false),
            (c(-0.8, 0.0), c(-0.8, 0.11), true),
            (c(3.0, 0.0), c(3.0, 0.6), false),
            (c(3.0, 0.0), c(3.0, 2.1), true),
            (c(3.0, 0.0), c(3.0, 1.9), false),
            (c(0.4, 0.0), c(-0.2, 0.0), false),
            (c(0.0, 0.45), c(0.0, -0.45), false),
            (c(0.0, 0.55), c(0.0, -0.45), true),
        ] {
            assert_eq!(chord_may_miss(a, b, d2(a), d2(b)), want, "{a} to {b}");
            assert_eq!(chord_may_miss(b, a, d2(b), d2(a)), want, "{b} to {a}");
        }
    }

    /// The closed loop's right-half-plane poles by the grid's Nyquist count against a second
    /// method: the roots of the characteristic polynomial `den + num` of delay-free loops, and
    /// the full analysis for delayed ones; stable loops and loops with one or two closed-loop
    /// poles in the right half-plane, open loops stable, integrating (once and twice) and
    /// unstable, a negative static gain. Every count here is clean but one: a loop that passes
    /// -1 closer than twice the grid's chords there is left to the full analysis.
    #[test]
    fn the_grids_nyquist_count_against_the_closed_loop_poles() {
        for (g, kp, ki, kd) in [
            ("1/(s+1)^3", 2.0, 0.0, 0.0),
            ("1/(s+1)^3", 10.0, 0.0, 0.0),
            ("1/((s+1)*(0.2s+1))", 3.0, 2.0, 0.2),
            ("1/(s-1)", 0.5, 0.0, 0.0),
            ("1/(s-1)", 3.0, 1.0, 0.0),
            ("(s+2)/((s-1)*(s+3))", 6.0, 2.0, 0.0),
            ("1/s^2", 1.0, 0.1, 1.5),
            ("1/s^2", 1.0, 0.5, 0.0),
            ("-1/(s+1)", 2.0, 0.0, 0.0),
            ("exp(-s)/(s+1)", 0.7925, 0.967, 0.345),
            ("exp(-s)/(s+1)", 3.0, 0.5, 0.0),
            ("exp(-0.4s)/(s-1)", 2.253, 1.53, 0.438),
            ("exp(-0.4s)/(s-1)", 0.5, 0.1, 0.0),
            ("exp(-s)/s", 0.35, 0.026, 0.0),
            ("exp(-s)/s", 2.0, 0.2, 0.0),
            ("-exp(-s)/(s+1)", 0.5, 0.5, 0.0),
        ] {
            let plant = Plant::parse(g).unwrap();
            let p = pid(kp, ki, kd, 0.1 * kd, 1.0, 1.0);
            let fe = FastEval::new(&plant).unwrap();
            let pass = fe.grid_pass(&p, &Needs::all(), false);
            let z = fe.grid_rhp_count(&p, &pass);
            let lp = OpenLoop {
                tf: p.feedback_tf().mul(&plant.tf),
                delay: plant.delay,
            };
            let want = if plant.delay == 0.0 {
                let cl = lp.tf.den.add(&lp.tf.num).roots();
                cl.iter().filter(|r| r.re > 0.0).count()
            } else {
                crate::analysis::closed_loop_rhp(&lp).unwrap().unwrap()
            };
            if g == "1/(s+1)^3" && kp == 10.0 {
                // L passes -1 at a distance of 0.25 where the grid's chords are 0.2 long
                assert!(pass.suspicious && z.is_none());
            } else {
                assert_eq!(z, Some(want as i64), "{g} kp = {kp} ki = {ki} kd = {kd}");
            }
            assert_eq!(fe.eval(&p, false).stable, want == 0, "{g} kp = {kp}");
        }
    }

    /// The count closes the contour from the grid's top the short way back to `1 + L = 1`: on
    /// the grid of `1/(s+1)^3` cut at `w = 1`, where `1 + L = 0.5 - 0.5j` for P = 2 (the rest
    /// of the curve, crossing the negative real axis at `L = -1/4`, winds around nothing), the
    /// loop still counts no closed-loop pole in the right half-plane.
    #[test]
    fn the_count_closes_the_contour_from_the_grids_top() {
        let plant = Plant::parse("1/(s+1)^3").unwrap();
        let fe = FastEval::new(&plant).unwrap();
        let keep: Vec<usize> = (0..fe.w.len())
            .filter(|&i| fe.w[i] <= 1.0 + 1e-12)
            .collect();
        let cut = FastEval {
            w: keep.iter().map(|&i| fe.w[i]).collect(),
            g: keep.iter().map(|&i| fe.g[i]).collect(),
            ..FastEval::new(&plant).unwrap()
        };
        assert!(
            (cut.w[cut.w.len() - 1] - 1.0).abs() < 1e-9,
            "{:?}",
            cut.w.last()
        );
        let p = pid(2.0, 0.0, 0.0, 0.0, 1.0, 1.0);
        let pass = cut.grid_pass(&p, &Needs::all(), false);
        let top = Complex64::new(0.5, -0.5);
        assert!((pass.last - top).norm() < 1e-12, "{}", pass.last);
        assert_eq!(cut.grid_rhp_count(&p, &pass), Some(0));
    }

    /// Where the grid misses a turn, the verdict is the full analysis': P = 10 on `1/(s+1)^3`
    /// (two closed-loop poles in the right half-plane) on a grid of one cell, from `w = 0.3`
    /// (`L` in the lower right, |L| = 8.8) to `w = 3` (the upper right): the chord passes right
    /// of -1 while the response crosses the negative real axis at `L = -1.25`. The chord is
    /// suspicious, the grid's count withheld, and the loop unstable.
    #[test]
    fn a_missed_turn_goes_to_the_full_analysis() {
        let plant = Plant::parse("1/(s+1)^3").unwrap();
        let cell = [0.3, 3.0];
        let coarse = FastEval {
            w: cell.to_vec(),
            g: cell.iter().map(|&w| plant.freq_response(w)).collect(),
            ..FastEval::new(&plant).unwrap()
        };
        for (kp, stable) in [(10.0, false), (2.0, true)] {
            let p = pid(kp, 0.0, 0.0, 0.0, 1.0, 1.0);
            let pass = coarse.grid_pass(&p, &Needs::all(), false);
            assert!(pass.suspicious, "kp = {kp}");
            assert_eq!(coarse.grid_rhp_count(&p, &pass), None);
            assert_eq!(coarse.stable(&p, &pass), stable, "kp = {kp}");
        }
    }
}
