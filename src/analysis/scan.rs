//! Adaptive frequency scan of a delayed rational loop `L(jw) = N(jw)/D(jw) exp(-j w theta)`.
//!
//! The grid starts log-spaced (20 points a decade) and is refined where the Nyquist curve moves
//! fast relative to its distance from -1 (winding count), where the phase turns by more than
//! 0.5 rad, or where |L| passes 1 quickly. Beyond the "tail" frequency (ten times the fastest
//! pole or zero) the rational part is nearly constant and |L| < 1: no winding happens there, and
//! the delay's phase crossings are found one by one with Newton steps on the phase.

use super::AnalysisError;
use crate::model::plant::{is_on_axis_nonzero, is_rhp};
use crate::model::Tf;
use num_complex::Complex64;

/// An open loop `k * N/D * exp(-theta s)`.
#[derive(Clone, Debug)]
pub struct OpenLoop {
    pub tf: Tf,
    pub delay: f64,
}

impl OpenLoop {
    #[inline]
    pub fn eval(&self, w: f64) -> Complex64 {
        let r = self.tf.num.eval_jw(w) / self.tf.den.eval_jw(w);
        if self.delay == 0.0 {
            r
        } else {
            r * Complex64::from_polar(1.0, -w * self.delay)
        }
    }

    pub fn scaled(&self, k: f64) -> OpenLoop {
        OpenLoop {
            tf: self.tf.scale(k),
            delay: self.delay,
        }
    }
}

/// Result of the scan: the grid, the loop values on it, and structural facts.
#[derive(Clone, Debug)]
pub struct Scan {
    pub w: Vec<f64>,
    pub l: Vec<Complex64>,
    /// Open-loop poles in the open RHP.
    pub open_rhp: usize,
    /// Poles at the origin of L.
    pub integrators: usize,
    /// Start of the tail region (last grid point).
    pub w_tail: f64,
    /// Characteristic frequencies (|poles|, |zeros|, 1/theta), ascending.
    pub chars: Vec<f64>,
    /// `L(j inf)` for biproper loops, 0 for strictly proper ones.
    pub l_inf: f64,
}

const BASE_PER_DECADE: f64 = 16.0;
/// Bound on the frequency points that resolve a delay's phase turns in one scan (bounded work).
pub const MAX_DELAY_POINTS: f64 = 2.0e6;
const MAX_DEPTH: u32 = 40;

/// Poles and zeros of L, plus structural checks.
pub struct Structure {
    pub chars: Vec<f64>,
    pub open_rhp: usize,
    pub integrators: usize,
    pub l_inf: f64,
    /// (|p|, damping) of lightly damped poles and zeros, for extra grid points.
    pub resonances: Vec<(f64, f64)>,
}

pub fn structure(lp: &OpenLoop) -> Result<Structure, AnalysisError> {
    let rd = lp.tf.relative_degree().unwrap_or(1);
    if rd < 0 {
        return Err(AnalysisError::ImproperLoop);
    }
    let poles = lp.tf.poles();
    let zeros = lp.tf.zeros();
    if let Some(p) = poles.iter().find(|p| is_on_axis_nonzero(**p)) {
        return Err(AnalysisError::ImaginaryAxisPole {
            frequency: p.im.abs(),
        });
    }
    let mut chars: Vec<f64> = poles
        .iter()
        .chain(zeros.iter())
        .map(|z| z.norm())
        .filter(|&m| m > 0.0 && m.is_finite())
        .collect();
    if lp.delay > 0.0 {
        chars.push(1.0 / lp.delay);
    }
    chars.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    let resonances = poles
        .iter()
        .chain(zeros.iter())
        .filter(|z| z.norm() > 0.0 && z.im != 0.0 && z.re.abs() < 0.3 * z.norm())
        .map(|z| (z.norm(), (z.re.abs() / z.norm()).max(1e-6)))
        .collect();
    let l_inf = if rd == 0 {
        lp.tf.num.leading() / lp.tf.den.leading()
    } else {
        0.0
    };
    Ok(Structure {
        chars,
        open_rhp: poles.iter().filter(|p| is_rhp(**p)).count(),
        integrators: lp.tf.integrators(),
        l_inf,
        resonances,
    })
}

/// Whether the grid needs a point between neighbours `a = L(w_a)` and `b = L(w_b)`. In squared
/// magnitudes (no `hypot`, no `atan2`): the tests are those on `|.|`, `arg` and `ln |.|`.
fn needs_split(a: Complex64, b: Complex64, floor: f64) -> bool {
    let (ma2, mb2) = (a.norm_sqr(), b.norm_sqr());
    if ma2.max(mb2) < floor * floor {
        return false;
    }
    // winding accuracy: move little relative to the distance from -1
    let d2 = (1.0 + a).norm_sqr().min((1.0 + b).norm_sqr());
    if (b - a).norm_sqr() > 0.09 * d2 {
        return true;
    }
    // phase crossings: turn at most 0.5 rad between points, |arg(b conj a)| > 0.5
    let c = b * a.conj();
    let cos_half = 0.5f64.cos();
    if c.re < 0.0 || c.re * c.re < cos_half * cos_half * c.norm_sqr() {
        return true;
    }
    // gain crossings near |L| = 1: |ln |a|| < 1 or |ln |b|| < 1, and |ln |a| - ln |b|| > 0.3
    let near = |m2: f64| m2 > E_M2 && m2 < E_2;
    (near(ma2) || near(mb2)) && (ma2 > E_06 * mb2 || mb2 > E_06 * ma2)
}

/// `e^-2`, `e^2`, `e^0.6`: the bounds of [`needs_split`]'s gain test on squared magnitudes.
const E_M2: f64 = 0.135_335_283_236_612_7;
const E_2: f64 = 7.389_056_098_930_65;
const E_06: f64 = 1.822_118_800_390_509;

fn refine(
    lp: &OpenLoop,
    a: f64,
    la: Complex64,
    b: f64,
    lb: Complex64,
    depth: u32,
    floor: f64,
    out_w: &mut Vec<f64>,
    out_l: &mut Vec<Complex64>,
) {
    if depth < MAX_DEPTH && b / a > 1.0 + 1e-10 && needs_split(la, lb, floor) {
        let m = (a * b).sqrt();
        let lm = lp.eval(m);
        refine(lp, a, la, m, lm, depth + 1, floor, out_w, out_l);
        refine(lp, m, lm, b, lb, depth + 1, floor, out_w, out_l);
    } else {
        out_w.push(b);
        out_l.push(lb);
    }
}

/// Scan `L` from well below its slowest dynamics to the tail frequency. `floor` is the smallest
/// |L| of interest for crossings (below it the grid is not refined for phase).
pub fn scan(lp: &OpenLoop, floor: f64) -> Result<Scan, AnalysisError> {
    let st = structure(lp)?;
    let lo_char = st.chars.first().copied().unwrap_or(1.0);
    let hi_char = st.chars.last().copied().unwrap_or(1.0);
    let huge =
        |p: &crate::model::Poly| p.coeffs().iter().any(|c| !c.is_finite() || c.abs() > 1e300);
    if huge(&lp.tf.num) || huge(&lp.tf.den) || !lp.delay.is_finite() {
        return Err(AnalysisError::NonFinite(
            "the controller or plant parameters",
        ));
    }
    let w_lo = 1e-4 * lo_char;
    let mut w_tail = 10.0 * hi_char;
    // a delayed biproper loop with |L(j inf)| >= 1 is neutral: its Nyquist curve circles
    // forever and the count is not needed (`closed_loop_rhp` says so); scan its finite band only
    let neutral = lp.delay > 0.0 && st.l_inf.abs() >= 1.0;
    // extend until |L| < 0.5 (winding impossible beyond) and the rational part has settled
    let mut guard = if neutral { 60 } else { 0 };
    while guard < 60 {
        let m = lp.eval(w_tail).norm();
        let settled = st.l_inf == 0.0
            || (lp.tf.eval_jw(w_tail).norm() - st.l_inf.abs()).abs()
                < 1e-3 * (1.0 - st.l_inf.abs()).max(1e-9);
        if (m < 0.5 || (st.l_inf.abs() < 1.0 && st.l_inf != 0.0 && settled)) && settled {
            break;
        }
        w_tail *= 2.0;
        guard += 1;
    }
    let decades = (w_tail / w_lo).log10();
    let nbase = (decades * BASE_PER_DECADE).ceil().max(8.0) as usize;
    let mut base: Vec<f64> = (0..=nbase)
        .map(|i| w_lo * (w_tail / w_lo).powf(i as f64 / nbase as f64))
        .collect();
    // the delay turns the phase by w*theta: keep base points within 0.5 rad of it, so that no
    // turn of 2 pi hides between two points
    if lp.delay > 0.0 {
        // only where |L| can matter: up to the last log point with |N/D| above 0.8 floor
        let w_need = base
            .iter()
            .rev()
            .find(|&&w| lp.tf.eval_jw(w).norm() >= 0.8 * floor.min(0.5))
            .map_or(0.0, |w| w * 1.5)
            .min(w_tail);
        let step = 0.45 / lp.delay;
        let points = w_need / step;
        if points > MAX_DELAY_POINTS {
            return Err(AnalysisError::TooLarge(format!(
                "the delay {} s turns the phase of a loop with |L| of interest up to {:.4e} rad/s \
                 {:.3e} times by 0.45 rad: more frequency points than the bound {:.0e}",
                lp.delay, w_need, points, MAX_DELAY_POINTS
            )));
        }
        let mut w = step / (10f64.powf(1.0 / BASE_PER_DECADE) - 1.0);
        while w < w_need {
            base.push(w);
            w += step;
        }
    }
    for &(wn, z) in &st.resonances {
        for k in -10..=10 {
            let w = wn * (1.0 + 0.5 * z * k as f64);
            if w > w_lo && w < w_tail {
                base.push(w);
            }
        }
    }
    base.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    base.dedup();
    let mut w = Vec::with_capacity(base.len() * 3);
    let mut l = Vec::with_capacity(base.len() * 3);
    let mut prev_w = base[0];
    let mut prev_l = lp.eval(prev_w);
    w.push(prev_w);
    l.push(prev_l);
    for &wb in &base[1..] {
        let lb = lp.eval(wb);
        refine(lp, prev_w, prev_l, wb, lb, 0, floor, &mut w, &mut l);
        prev_w = wb;
        prev_l = lb;
    }
    Ok(Scan {
        w,
        l,
        open_rhp: st.open_rhp,
        integrators: st.integrators,
        w_tail,
        chars: st.chars,
        l_inf: st.l_inf,
    })
}

impl Scan {
    /// Closed-loop RHP poles of `1 + L` by the argument principle (METHODS 1.3), `None` when the
    /// loop is biproper with |L(j inf)| >= 1 and a delay (a neutral loop with infinitely many).
    pub fn closed_loop_rhp(&self, delay: f64) -> Result<Option<usize>, AnalysisError> {
        if delay > 0.0 && self.l_inf.abs() >= 1.0 {
            return Ok(None);
        }
        let mut u = (1.0 + self.l[0]).arg();
        for i in 1..self.l.len() {
            let inc = ((1.0 + self.l[i]) / (1.0 + self.l[i - 1])).arg();
            u += inc;
        }
        let end_principal = (1.0 + *self.l.last().unwrap_or(&Complex64::new(0.0, 0.0))).arg();
        let start = (1.0 + self.l[0]).arg();
        // D-contour: both frequency halves, the indentation at s = 0, the arc at infinity
        // (where |L| < 1, so 1 + L stays in the right half plane)
        let pi = std::f64::consts::PI;
        let arc0 = if self.integrators == 0 {
            2.0 * (start - pi * (start / pi).round())
        } else {
            -(self.integrators as f64) * pi
        };
        let total = 2.0 * (u - start) + arc0 - 2.0 * end_principal;
        let n_cw = -total / (2.0 * std::f64::consts::PI);
        let z = n_cw + self.open_rhp as f64;
        let zr = z.round();
        if (z - zr).abs() > 0.05 || zr < -0.5 {
            return Err(AnalysisError::Inconclusive { value: z });
        }
        Ok(Some(zr as usize))
    }
}
