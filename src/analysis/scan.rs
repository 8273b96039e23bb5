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
    let mut w_lo = 1e-4 * lo_char;
    // the winding count takes the indentation at s = 0 as -pi per integrator, which needs
    // |L| >> 1 where the grid starts: lower the start a decade at a time (|L| grows like w^-n
    // below the slowest root) until |L| >= 100 (1e-6/s has |L| = 1e-2 at 1e-4 rad/s)
    let mut tries = 0;
    while st.integrators > 0 && lp.eval(w_lo).norm() < 100.0 && tries < 30 {
        w_lo *= 0.1;
        tries += 1;
    }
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
        // D-contour: both frequency halves, the indentation at s = 0, the arc at infinity,
        // where 1 + L stays near 1 + L(j inf): its argument goes from end_principal to
        // -end_principal the short way round 0 or, when L(j inf) < -1 (a biproper loop without
        // delay), round pi
        let pi = std::f64::consts::PI;
        let arc0 = if self.integrators == 0 {
            2.0 * (start - pi * (start / pi).round())
        } else {
            -(self.integrators as f64) * pi
        };
        let arc_inf = -2.0 * (end_principal - pi * (end_principal / pi).round());
        let total = 2.0 * (u - start) + arc0 + arc_inf;
        let n_cw = -total / (2.0 * std::f64::consts::PI);
        let z = n_cw + self.open_rhp as f64;
        let zr = z.round();
        if (z - zr).abs() > 0.05 || zr < -0.5 {
            return Err(AnalysisError::Inconclusive { value: z });
        }
        Ok(Some(zr as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::open_loop_of as open;
    use crate::model::Poly;
    use std::f64::consts::PI;

    /// A deterministic uniform sample of [0, 1) (a 64-bit LCG, top 53 bits).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// `L(jw)` of `k e^(-theta s)/(tau s + 1)` in Euler form.
    fn fopdt_value(k: f64, tau: f64, theta: f64, w: f64) -> Complex64 {
        let phi = -(w * tau).atan() - w * theta;
        Complex64::from_polar(k / (1.0 + w * w * tau * tau).sqrt(), phi)
    }

    /// Closed-loop RHP roots of `den + num` (the characteristic polynomial, by its roots).
    fn rhp_roots(lp: &OpenLoop) -> usize {
        lp.tf
            .den
            .add(&lp.tf.num)
            .roots()
            .iter()
            .filter(|r| r.re > 1e-9)
            .count()
    }

    /// Is some point of the grid `g` within `rel` of `w`?
    fn has_point(g: &[f64], w: f64, rel: f64) -> bool {
        g.iter().any(|x| (x - w).abs() <= rel * w)
    }

    #[test]
    fn eval_matches_the_euler_form_and_scaled_multiplies() {
        let lp = open("2exp(-0.5s)/(3s+1)");
        for w in [0.1, 1.3, 7.0] {
            let want = fopdt_value(2.0, 3.0, 0.5, w);
            assert!((lp.eval(w) - want).norm() <= 1e-14 * want.norm(), "{w}");
            let s3 = lp.scaled(3.0);
            assert_eq!(s3.delay, 0.5);
            assert!(
                (s3.eval(w) - 3.0 * want).norm() <= 1e-14 * want.norm(),
                "{w}"
            );
        }
        // no delay: (s+2)/(s^2+s+1) by complex arithmetic
        let lp = open("(s+2)/(s^2+s+1)");
        for w in [0.2, 1.0, 5.0] {
            let s = Complex64::new(0.0, w);
            let want = (s + 2.0) / (s * s + s + 1.0);
            assert!((lp.eval(w) - want).norm() <= 1e-14 * want.norm(), "{w}");
        }
    }
    /// Roots written into the loop: poles 0, 2, -0.2 +- j sqrt(3.96) (|p| = 2, damping 0.1),
    /// -0.31 +- j sqrt(0.9039) (|p| = 1, damping 0.31: not a resonance, the bound is 0.3),
    /// -0.25 +- j sqrt(0.9375) (|p| = 1, damping 0.25); zeros -3 and +-2j (damping 0, listed as
    /// 1e-6); the delay 0.25 s adds 1/0.25 = 4.
    #[test]
    fn structure_lists_the_roots_the_loop_was_built_from() {
        let lp =
            open("(s+3)*(s^2+4)*exp(-0.25s)/(s*(s-2)*(s^2+0.4s+4)*(s^2+0.62s+1)*(s^2+0.5s+1))");
        let st = structure(&lp).unwrap();
        let want = [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 3.0, 4.0];
        assert_eq!(st.chars.len(), want.len(), "{:?}", st.chars);
        for (g, w) in st.chars.iter().zip(want) {
            assert!((g - w).abs() <= 1e-9 * w, "{:?}", st.chars);
        }
        assert_eq!((st.open_rhp, st.integrators, st.l_inf), (1, 1, 0.0));
        let mut res = st.resonances.clone();
        res.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
        let want = [
            (1.0, 0.25),
            (1.0, 0.25),
            (2.0, 1e-6),
            (2.0, 1e-6),
            (2.0, 0.1),
            (2.0, 0.1),
        ];
        assert_eq!(res.len(), want.len(), "{res:?}");
        for (g, w) in res.iter().zip(want) {
            assert!(
                (g.0 - w.0).abs() <= 1e-9 && (g.1 - w.1).abs() <= 1e-9 * w.1,
                "{res:?}"
            );
        }
        // no delay: no 1/theta; a biproper loop's L(j inf) = 2/4
        let st = structure(&open("(2s+1)/(4s+1)")).unwrap();
        assert_eq!(st.l_inf, 0.5);
        assert_eq!(st.chars, vec![0.25, 0.5]);
        assert_eq!((st.open_rhp, st.integrators), (0, 0));
        assert!(st.resonances.is_empty());
        assert_eq!(
            structure(&OpenLoop {
                tf: Tf::new(Poly::new(vec![0.0, 0.0, 1.0]), Poly::new(vec![1.0, 1.0])).unwrap(),
                delay: 0.0,
            })
            .err(),
            Some(AnalysisError::ImproperLoop)
        );
        match structure(&open("1/(s*(s^2+4))")) {
            Err(AnalysisError::ImaginaryAxisPole { frequency }) => {
                assert!((frequency - 2.0).abs() < 1e-9, "{frequency}")
            }
            other => panic!("{:?}", other.err()),
        }
    }

    /// [`needs_split`]'s three tests as its doc states them, with `hypot`, `atan2` and `ln`:
    /// `|b - a| > 0.3 min(|1 + a|, |1 + b|)`, `|arg(b/a)| > 0.5`, and
    /// `(|ln|a|| < 1 or |ln|b|| < 1) and |ln|a| - ln|b|| > 0.3`, none when `max(|a|, |b|) < floor`.
    /// The second value is the smallest relative distance of the pair from a threshold.
    fn split_by_the_doc(a: Complex64, b: Complex64, floor: f64) -> (bool, f64) {
        let (ma, mb) = (a.norm(), b.norm());
        let d = (1.0 + a).norm().min((1.0 + b).norm());
        let (la, lb) = (ma.ln(), mb.ln());
        let turn = (b / a).arg().abs();
        let margin = [
            (ma.max(mb) / floor).ln().abs(),
            ((b - a).norm() / (0.3 * d)).ln().abs(),
            (turn / 0.5).ln().abs(),
            (la.abs() - 1.0).abs(),
            (lb.abs() - 1.0).abs(),
            ((la - lb).abs() - 0.3).abs(),
        ]
        .into_iter()
        .fold(f64::INFINITY, f64::min);
        let split = ma.max(mb) >= floor
            && ((b - a).norm() > 0.3 * d
                || turn > 0.5
                || ((la.abs() < 1.0 || lb.abs() < 1.0) && (la - lb).abs() > 0.3));
        (split, margin)
    }

    /// 200,000 random pairs (log-uniform magnitudes in [1e-3, 1e3], uniform phases, the second
    /// point a small or large step from the first, floors 1e-2 to 1) agree with the doc's form,
    /// except within 1e-9 of a threshold; each of the tests decides some of them.
    #[test]
    fn needs_split_is_the_doc_test_in_squared_magnitudes() {
        let mut r = Lcg(7);
        let mut decided = [0usize; 5];
        for _ in 0..200_000 {
            let a = Complex64::from_polar(
                10f64.powf(6.0 * r.next() - 3.0),
                PI * (2.0 * r.next() - 1.0),
            );
            let scale = 10f64.powf(-3.0 * r.next());
            let step = Complex64::from_polar(2.0 * scale, PI * (2.0 * r.next() - 1.0));
            let b = if r.next() < 0.5 {
                a * (1.0 + step)
            } else {
                a + step
            };
            let floor = 10f64.powf(-2.0 * r.next());
            let (want, margin) = split_by_the_doc(a, b, floor);
            if margin < 1e-9 {
                continue;
            }
            assert_eq!(needs_split(a, b, floor), want, "{a} {b} {floor}");
            // which test decides: the floor, the winding, the turn, the gain, or none
            let (ma, mb) = (a.norm(), b.norm());
            let d = (1.0 + a).norm().min((1.0 + b).norm());
            let k = if ma.max(mb) < floor {
                0
            } else if (b - a).norm() > 0.3 * d {
                1
            } else if (b / a).arg().abs() > 0.5 {
                2
            } else if want {
                3
            } else {
                4
            };
            decided[k] += 1;
        }
        assert!(decided.iter().all(|n| *n > 100), "{decided:?}");
        // hand-picked: a turn by 0.6 rad at |L| = 10 and a gain step by e^0.4 near |L| = 1
        let a = Complex64::from_polar(0.05, -2.0);
        assert!(needs_split(a, a * Complex64::from_polar(1.0, -0.6), 0.01));
        assert!(!needs_split(a, a * Complex64::from_polar(1.0, -0.4), 0.01));
        let a = Complex64::from_polar(1.2, -0.1);
        assert!(needs_split(a, a * 0.4f64.exp(), 0.01));
        assert!(!needs_split(a, a * 0.2f64.exp(), 0.01));
        assert!(needs_split(a * 0.4f64.exp(), a, 0.01));
        // the angle beyond pi/2 (Re(b conj a) < 0) far from -1 and from |L| = 1
        let (a, b) = (Complex64::new(1e-3, 0.0), Complex64::new(-1e-3, 1e-5));
        assert!(needs_split(a, b, 1e-4));
        assert!(!needs_split(a, b, 1e-2));
    }

    /// Each cell of `w` after `prev` is L's values, increasing; returns the narrowest cell in ln w.
    fn check_cells(lp: &OpenLoop, mut prev: f64, w: &[f64], l: &[Complex64]) -> f64 {
        let mut narrowest = f64::INFINITY;
        for (wi, li) in w.iter().zip(l) {
            assert!(*wi > prev, "{prev} {wi}");
            assert_eq!(*li, lp.eval(*wi), "{wi}");
            narrowest = narrowest.min((wi / prev).ln());
            prev = *wi;
        }
        narrowest
    }

    /// `refine` halves a cell in ln w while [`needs_split`] asks for it, until the cell's ratio
    /// is at most 1 + 1e-10 or 40 halvings. 8/(s+1)^3 passes through -1 at w = sqrt 3 (|L| = 1,
    /// phase -180 deg), where a split is always needed: from (1, 3) the cells beside sqrt 3 stop
    /// at ln 3 / 2^34 (the first halving of ln 3 below ln(1 + 1e-10) = 1e-10), from
    /// (1e-100, 1e100) at the depth bound, ln 1e200 / 2^40 = 4.2e-10. Every other cell is one
    /// that the doc's test does not split.
    #[test]
    fn refine_halves_until_the_ratio_or_the_depth_bound() {
        let lp = open("8/(s+1)^3");
        let run = |a: f64, b: f64| {
            let (mut w, mut l) = (Vec::new(), Vec::new());
            refine(&lp, a, lp.eval(a), b, lp.eval(b), 0, 0.01, &mut w, &mut l);
            (w, l)
        };
        let (w, l) = run(1.0, 3.0);
        assert_eq!(*w.last().unwrap(), 3.0);
        let narrowest = check_cells(&lp, 1.0, &w, &l);
        assert!(
            (narrowest * 2f64.powi(34) / 3f64.ln() - 1.0).abs() < 1e-4,
            "{narrowest}"
        );
        assert!(has_point(&w, 3f64.sqrt(), 1e-9));
        let mut prev = 1.0;
        for wi in &w {
            if (wi / prev).ln() > 1e-10 {
                let (split, margin) = split_by_the_doc(lp.eval(prev), lp.eval(*wi), 0.01);
                assert!(!split || margin < 1e-9, "{prev} {wi}");
            }
            prev = *wi;
        }
        let (w, l) = run(1e-100, 1e100);
        let narrowest = check_cells(&lp, 1e-100, &w, &l);
        assert!(
            (narrowest * 2f64.powi(40) / 1e200f64.ln() - 1.0).abs() < 1e-4,
            "{narrowest}"
        );
    }

    /// The first `w0 2^k` at which `done(w)` holds.
    fn first_doubling(w0: f64, done: impl Fn(f64) -> bool) -> f64 {
        (0..60)
            .map(|k| w0 * 2f64.powi(k))
            .find(|w| done(*w))
            .unwrap()
    }

    /// The grid runs from 1e-4 of the slowest root (1 rad/s without roots; with integrators, a
    /// decade lower at a time until |L| >= 100: 2e-6/s from 1e-8) to the tail: ten times
    /// the fastest root (or 1/theta), doubled until |L| < 0.5 (100/(s+1): 100/sqrt(1 + w^2) <
    /// 0.5) or, for a biproper loop with |L(j inf)| < 1, until |L| is within 1e-3 (1 - |L(j inf)|)
    /// of it ((0.5s+2)/(s+1): |L|^2 = (4 + w^2/4)/(1 + w^2)); with |L(j inf)| = 2 and no delay it
    /// is doubled the 60 times of the bound (also with |L(j inf)| = 1: (s+2)/(s+1) comes within
    /// 1e-12 of 1 only at 1.2e6 rad/s, which is not a stop), with a delay (a neutral loop) not
    /// at all; the start of 1e-40/s is at the bound of 30 decades lower, 1e-34. It holds
    /// the log points, 16 a decade, and no cell that the doc's test would split.
    #[test]
    fn scan_grid_spans_the_slowest_root_to_the_tail() {
        let mag = |w: f64| (4.0 + 0.25 * w * w).sqrt() / (1.0 + w * w).sqrt();
        let cases = [
            ("1/(s+1)", 1e-4, 10.0),
            ("1/s", 1e-4, 10.0),
            ("exp(-s)/(s+1)", 1e-4, 10.0),
            ("5/((s+1)*(0.1s+1))", 1e-4, 100.0),
            (
                "100/(s+1)",
                1e-4,
                first_doubling(10.0, |w| 100.0 / (1.0 + w * w).sqrt() < 0.5),
            ),
            (
                "(0.5s+2)/(s+1)",
                1e-4,
                first_doubling(40.0, |w| (mag(w) - 0.5).abs() < 5e-4),
            ),
            ("(2s+1)/(s+1)", 5e-5, 10.0 * 2f64.powi(60)),
            ("(2s+1)exp(-s)/(s+1)", 5e-5, 10.0),
            ("2e-6/s", 1e-8, 10.0),
            ("1e-40/s", 1e-34, 10.0),
            ("(s+2)/(s+1)", 1e-4, 20.0 * 2f64.powi(60)),
        ];
        assert_eq!((cases[4].2, cases[5].2), (320.0, 160.0));
        for (expr, w_lo, w_tail) in cases {
            let lp = open(expr);
            let sc = scan(&lp, 0.01).unwrap();
            assert!(
                (sc.w[0] - w_lo).abs() <= 1e-14 * w_lo,
                "{expr}: {}",
                sc.w[0]
            );
            assert_eq!(
                (*sc.w.last().unwrap(), sc.w_tail),
                (w_tail, w_tail),
                "{expr}"
            );
            assert_eq!(sc.l[0], lp.eval(sc.w[0]));
            check_cells(&lp, sc.w[0], &sc.w[1..], &sc.l[1..]);
            let n = (16.0 * (w_tail / w_lo).log10()).ceil();
            for i in 0..=n as i32 {
                let wb = w_lo * (w_tail / w_lo).powf(f64::from(i) / n);
                assert!(has_point(&sc.w, wb, 1e-12), "{expr}: {wb}");
            }
            for c in sc.w.windows(2) {
                let (split, margin) = split_by_the_doc(lp.eval(c[0]), lp.eval(c[1]), 0.01);
                assert!(
                    !split || margin < 1e-9 || c[1] / c[0] < 1.0 + 1e-10,
                    "{expr}: {c:?}"
                );
            }
        }
    }

    /// The winding count against the roots of the characteristic polynomial `D + N` (a second
    /// method) for rational loops: a type 1 loop on both sides of its critical gain 6
    /// (s^3 + 3s^2 + 2s + k), types 2 and 3, L(0) < -1, an unstable pole stabilised or not
    /// (2/(s-1), 0.5/(s-1)), and biproper loops with L(j inf) = 2 and -2.
    #[test]
    fn closed_loop_rhp_matches_the_characteristic_roots() {
        let cases = [
            "1/(s*(s+1)*(s+2))",
            "5.9/(s*(s+1)*(s+2))",
            "6.1/(s*(s+1)*(s+2))",
            "20/(s*(s+1)*(s+2))",
            "2*(s+0.5)/(s^2*(s+5))",
            "(s+1)^2/s^3",
            "0.5/(s^2*(s+1))",
            "-2/(s+1)",
            "-0.5/(s+1)",
            "0.5/(s+1)",
            "2/(s-1)",
            "0.5/(s-1)",
            "3/((s-1)*(s+2))",
            "(2s+1)/(s+1)",
            "(-2s+1)/(s+1)",
            "(s-2)/(s+1)",
            "10*(s+1)/(s^2*(0.1s+1))",
            "1e-6/s",
            "1e-3/(s*(0.001s+1))",
        ];
        for expr in cases {
            let lp = open(expr);
            let want = rhp_roots(&lp);
            let got = scan(&lp, 0.01).unwrap().closed_loop_rhp(0.0).unwrap();
            assert_eq!(got, Some(want), "{expr}");
        }
    }

    /// The first `n` phase crossings of `k e^(-theta s)/(tau s + 1)`: `w theta + atan(w tau) =
    /// (2m + 1) pi`, by bisection on `[(2m + 1) pi - pi/2, (2m + 1) pi] / theta`.
    fn fopdt_crossings(tau: f64, theta: f64, n: usize) -> Vec<f64> {
        let f = |w: f64, m: usize| w * theta + (w * tau).atan() - (2 * m + 1) as f64 * PI;
        (0..n)
            .map(|m| {
                let lev = (2 * m + 1) as f64 * PI;
                let (mut a, mut b) = ((lev - 0.5 * PI) / theta, lev / theta);
                for _ in 0..200 {
                    let c = 0.5 * (a + b);
                    if f(c, m) > 0.0 {
                        b = c;
                    } else {
                        a = c;
                    }
                }
                0.5 * (a + b)
            })
            .collect()
    }

    /// 1e-40/s has |L| = 1e-6 where its grid starts (1e-34 rad/s, the bound): `1 + L` turns by
    /// about 1e-6 rad on the scan, against the -pi of the indentation (for |L| >> 1), so the
    /// count is half an encirclement, refused.
    #[test]
    fn closed_loop_rhp_refuses_a_half_encirclement() {
        match scan(&open("1e-40/s"), 0.01).unwrap().closed_loop_rhp(0.0) {
            Err(AnalysisError::Inconclusive { value }) => {
                assert!((value - 0.5).abs() < 1e-3, "{value}")
            }
            other => panic!("{other:?}"),
        }
    }

    /// Delayed loops: `k e^(-theta s)/(tau s + 1)` has `2 #{m : |L(j w_m)| > 1}` closed-loop RHP
    /// poles, `w_m` its phase crossings (the curve spirals in, each turn left of -1 adds two
    /// clockwise encirclements): k = 2.2 and 2.3 around the critical gain sqrt(1 + w_0^2) = 2.26
    /// of theta = tau = 1, and 5 e^(-10 s)/(s+1), whose first eight crossings lie below
    /// sqrt 24 (the grid must resolve the delay's turns: 16 log points a decade alone would skip
    /// some). (0.5s+1) e^(-s)/(s+1) has |L| < 1 at every w > 0 (no encirclement: 0), and the
    /// neutral (2s+1) e^(-s)/(s+1) has no count.
    #[test]
    fn closed_loop_rhp_of_delayed_loops_matches_the_crossings() {
        let w0 = fopdt_crossings(1.0, 1.0, 1)[0];
        let ku = (1.0 + w0 * w0).sqrt();
        assert!((ku - 2.262).abs() < 1e-3, "{ku}");
        for (k, tau, theta) in [(2.2, 1.0, 1.0), (2.3, 1.0, 1.0), (5.0, 1.0, 10.0)] {
            let ws = fopdt_crossings(tau, theta, 40);
            let want = 2 * ws
                .iter()
                .filter(|w| fopdt_value(k, tau, theta, **w).norm() > 1.0)
                .count();
            let lp = OpenLoop {
                tf: Tf::new(Poly::constant(k), Poly::new(vec![1.0, tau])).unwrap(),
                delay: theta,
            };
            let sc = scan(&lp, 0.01).unwrap();
            assert_eq!(
                sc.closed_loop_rhp(theta).unwrap(),
                Some(want),
                "{k} {theta}"
            );
            assert_eq!(sc.closed_loop_rhp(0.0).unwrap(), Some(want), "{k} {theta}");
        }
        assert_eq!(
            fopdt_crossings(1.0, 10.0, 9)
                .iter()
                .filter(|w| **w < 24f64.sqrt())
                .count(),
            8
        );
        let lp = open("(0.5s+1)exp(-s)/(s+1)");
        assert_eq!(
            scan(&lp, 0.01).unwrap().closed_loop_rhp(1.0).unwrap(),
            Some(0)
        );
        let lp = open("(2s+1)exp(-s)/(s+1)");
        let sc = scan(&lp, 0.01).unwrap();
        assert_eq!(sc.closed_loop_rhp(1.0).unwrap(), None);
        // the same values without the delay's flag: the finite band's count, L(j inf) = 2 is
        // an arc at infinity around 1 + 2 > 0
        assert!(sc.closed_loop_rhp(0.0).unwrap().is_some());
    }

    /// Bounded work and bad numbers: 1e7 e^(-s)/(s+1) has |L| >= 0.4 up to w = 2.5e7, i.e.
    /// 5.6e7 turns of 0.45 rad, over the bound 2e6; 100 e^(-0.001 s)/(s+1) has |L| >= 0.008 up
    /// to 1.25e4 rad/s, 42 turns. A coefficient above 1e300 or an infinite delay is refused.
    #[test]
    fn scan_refuses_unbounded_work_and_non_finite_loops() {
        assert!(matches!(
            scan(&open("1e7exp(-s)/(s+1)"), 0.5),
            Err(AnalysisError::TooLarge(_))
        ));
        assert!(scan(&open("100exp(-0.001s)/(s+1)"), 0.01).is_ok());
        let tf = |num: Vec<f64>, den: Vec<f64>| Tf::new(Poly::new(num), Poly::new(den)).unwrap();
        for (tf, delay) in [
            (tf(vec![2e300], vec![1.0, 1.0]), 0.0),
            (tf(vec![1.0], vec![2e300, 1.0]), 0.0),
            (tf(vec![1.0], vec![1.0, 1.0]), f64::INFINITY),
        ] {
            let r = scan(&OpenLoop { tf, delay }, 0.01);
            assert!(
                matches!(r, Err(AnalysisError::NonFinite(_))),
                "{:?}",
                r.err()
            );
        }
        assert!(scan(&open("1e299/(s+1)"), 0.01).is_ok());
    }

    /// The delay's points `w_1 + i 0.45/theta`, `w_1 = (0.45/theta)/(10^(1/16) - 1)` (where the
    /// log spacing reaches the step), up to 1.5 times the last log point with |N/D| >= 0.8
    /// min(floor, 0.5), at most the tail: for 2 e^(-2s)/(s+1), floor 0.01, every log point
    /// (up to the tail 10) has |N/D| >= 0.2, so up to 10; with floor 0.5, |N/D| = 2/sqrt(1 +
    /// w^2) >= 0.4 up to sqrt 24, the last log point 1e-4 10^(i/16) below it is 10^(11/16), and
    /// the points stop at 1.5 10^(11/16) = 7.30. The resonance points `w_n (1 + 0.5 z k)`, |k|
    /// <= 10, inside the grid's span: for s^2 + 0.1s + 1 (z = 0.05) and s^2 + 1.5s + 9 (w_n = 3,
    /// z = 0.25: k <= -8 are at w <= 0, left out).
    #[test]
    fn scan_adds_the_delay_and_resonance_points() {
        let lp = open("2exp(-2s)/(s+1)");
        let step = 0.45 / 2.0;
        let w1 = step / (10f64.powf(1.0 / 16.0) - 1.0);
        for (floor, w_need) in [(0.01, 10.0), (0.5, 1.5 * 10f64.powf(11.0 / 16.0))] {
            let sc = scan(&lp, floor).unwrap();
            assert_eq!(sc.w_tail, 10.0);
            let mut w = w1;
            let mut n = 0;
            while w < 10.0 {
                assert_eq!(has_point(&sc.w, w, 1e-12), w < w_need, "{floor}: {w}");
                n += usize::from(w < w_need);
                w += step;
            }
            assert!(n > 20, "{n}");
        }
        let lp = open("1/((s^2+0.1s+1)*(s^2+1.5s+9))");
        let sc = scan(&lp, 0.01).unwrap();
        assert!((sc.w[0] - 1e-4).abs() < 1e-15, "{}", sc.w[0]);
        for k in -10..=10 {
            let k = f64::from(k);
            assert!(has_point(&sc.w, 1.0 + 0.025 * k, 1e-9), "{k}");
            if k > -8.0 {
                assert!(has_point(&sc.w, 3.0 * (1.0 + 0.125 * k), 1e-9), "{k}");
            }
        }
    }
}
