//! Every gain and phase crossing of a delayed rational loop, found without a frequency grid cut.
//!
//! The loop is written in factored form `L(jw) = k prod(jw - z_i) / prod(jw - p_i) exp(-j w theta)`.
//! Its log-magnitude and its *continuous* phase are sums of one term per zero and pole:
//! `ln|jw - z| = 0.5 ln(a^2 + (w - b)^2)` and `arg(jw - z)` on the branch that is continuous in
//! `w` (for `z = a + jb`), with derivatives `(w - b)/(a^2 + (w - b)^2)` and `-a/(a^2 + (w - b)^2)`
//! (Lorentzians of width `|a|` centred at `b`), minus `w theta` for the delay. Between the
//! stationary points of each function it is monotone, so on each monotone piece:
//! - a gain crossover is the unique solution of `ln|L| = 0` when the ends straddle 0;
//! - the phase crossings are the solutions of `arg L = -(2m + 1) pi` for every integer `m` whose
//!   level lies strictly between the ends, each unique.
//! The stationary points are located from sign changes of the derivative on a grid that
//! resolves every Lorentzian (points at `b + r |a|` for `r` in +-{0, 1/8, ..., 8}) plus 16 points a
//! decade, refined by regula falsi. The limits `w -> 0+` and `w -> inf` are analytic:
//! `arg L(j inf) = arg k + (n_z - n_p) pi/2` for a rational loop, `ln|L(j inf)| = ln|L(inf)|`
//! for a biproper one, so a level that is only approached at an end is not a crossing.
//!
//! A rational loop has finitely many crossings and all are listed. A delayed loop has infinitely
//! many phase crossings: they are listed up to and past every margin, and in the final piece
//! (where `|L|` falls monotonically, so the critical multipliers `1/|L|` only grow) until at least
//! [`MIN_TAIL_CROSSINGS`] have been listed beyond all earlier multipliers and beyond 1; a
//! biproper delayed loop (a neutral one) is cut at [`MAX_CROSSINGS`]. `truncated` says so.

use super::scan::OpenLoop;
use num_complex::Complex64;
use std::f64::consts::PI;

/// Hard bound on the phase crossings computed for one loop (bounded work for huge delays).
pub const MAX_CROSSINGS: usize = 5000;
/// Crossings listed in the final, monotone piece of a delayed loop past all earlier multipliers.
pub const MIN_TAIL_CROSSINGS: usize = 3;

/// All crossings of a loop, ascending in frequency.
#[derive(Clone, Debug, Default)]
pub struct Crossings {
    /// Gain crossovers `(w, L(jw))`, `|L| = 1`.
    pub gain: Vec<(f64, Complex64)>,
    /// Phase crossings `(w, L(jw))`, `L` real and negative (`w = 0` included when `L(0) < 0`).
    pub phase: Vec<(f64, Complex64)>,
    /// True when the phase crossings are infinitely many (a delay) or more than the bound, and
    /// only the first ones are listed.
    pub truncated: bool,
    /// The crossings of the ray left of -1/k, for the closed-loop count at any multiplier `k`
    /// (`None` when the count is not available: the curve runs along the negative real axis).
    pub ray: Option<Vec<RayCrossing>>,
    /// `|L(j inf)|` of a biproper delayed loop (neutral for `k |L(j inf)| >= 1`), else 0.
    pub neutral_level: f64,
    /// Open-loop poles in the open right half plane.
    pub open_rhp: usize,
}

/// `L` in factored form.
#[derive(Clone, Debug)]
pub struct Factored {
    /// `ln |k|` and `arg k` (0 or pi) of the leading-coefficient ratio.
    ln_k: f64,
    arg_k: f64,
    /// `(a, b)` of each zero and pole `a + jb`.
    zeros: Vec<(f64, f64)>,
    poles: Vec<(f64, f64)>,
    delay: f64,
}

fn parts(r: &[Complex64]) -> Vec<(f64, f64)> {
    // roots on the imaginary axis (within the model's tolerance) are put exactly on it
    r.iter()
        .map(|z| {
            if crate::model::plant::is_on_axis_nonzero(*z) {
                (0.0, z.im)
            } else {
                (z.re, z.im)
            }
        })
        .collect()
}

/// `ln|jw - z| - ln w`, accurate both for `w >> |z|` (where the `ln w` terms of a biproper loop
/// cancel) and for `w << |z|`.
fn ln_abs_minus_ln_w(w: f64, (a, b): (f64, f64)) -> f64 {
    if a == 0.0 && b == 0.0 {
        return 0.0;
    }
    let x = ((a * a + b * b) - 2.0 * w * b) / (w * w);
    if x.abs() < 0.5 {
        0.5 * x.ln_1p()
    } else {
        0.5 * (a * a + (w - b) * (w - b)).ln() - w.ln()
    }
}

/// The branch of `arg(jw - z)` that is continuous in `w` (for `z` off the imaginary axis).
fn arg_continuous(w: f64, (a, b): (f64, f64)) -> f64 {
    let (x, y) = (-a, w - b);
    if x > 0.0 {
        y.atan2(x)
    } else if x < 0.0 {
        PI - y.atan2(-x)
    } else if y > 0.0 || (y == 0.0 && b == 0.0) {
        0.5 * PI
    } else if y < 0.0 {
        -0.5 * PI
    } else {
        0.0
    }
}

impl Factored {
    /// `None` for the zero loop.
    pub fn new(lp: &OpenLoop) -> Option<Factored> {
        let kn = lp.tf.num.leading();
        let kd = lp.tf.den.leading();
        if lp.tf.num.is_zero() || kn == 0.0 || kd == 0.0 {
            return None;
        }
        let k = kn / kd;
        Some(Factored {
            ln_k: kn.abs().ln() - kd.abs().ln(),
            arg_k: if k < 0.0 { PI } else { 0.0 },
            zeros: parts(&lp.tf.zeros()),
            poles: parts(&lp.tf.poles()),
            delay: lp.delay,
        })
    }

    fn excess(&self) -> i64 {
        self.zeros.len() as i64 - self.poles.len() as i64
    }

    pub fn ln_mag(&self, w: f64) -> f64 {
        let mut s = self.ln_k + self.excess() as f64 * w.ln();
        for &z in &self.zeros {
            s += ln_abs_minus_ln_w(w, z);
        }
        for &p in &self.poles {
            s -= ln_abs_minus_ln_w(w, p);
        }
        s
    }

    pub fn d_ln_mag(&self, w: f64) -> f64 {
        let term = |(a, b): (f64, f64)| {
            let y = w - b;
            y / (a * a + y * y)
        };
        self.zeros.iter().map(|&z| term(z)).sum::<f64>()
            - self.poles.iter().map(|&p| term(p)).sum::<f64>()
    }

    /// Continuous phase (rad).
    pub fn phase(&self, w: f64) -> f64 {
        let mut s = self.arg_k - w * self.delay;
        for &z in &self.zeros {
            s += arg_continuous(w, z);
        }
        for &p in &self.poles {
            s -= arg_continuous(w, p);
        }
        s
    }

    pub fn d_phase(&self, w: f64) -> f64 {
        let term = |(a, b): (f64, f64)| {
            let y = w - b;
            let d = a * a + y * y;
            if d > 0.0 {
                -a / d
            } else {
                0.0
            }
        };
        self.zeros.iter().map(|&z| term(z)).sum::<f64>()
            - self.poles.iter().map(|&p| term(p)).sum::<f64>()
            - self.delay
    }

    pub fn value(&self, w: f64) -> Complex64 {
        Complex64::from_polar(self.ln_mag(w).exp(), self.phase(w))
    }

    /// Zeros on the imaginary axis (w > 0): `|L| = 0` there and the phase jumps by pi.
    fn axis_zeros(&self) -> Vec<f64> {
        axis(&self.zeros)
    }

    /// Poles on the imaginary axis (w > 0) with their multiplicity: `|L| = inf` there.
    fn axis_poles(&self) -> Vec<(f64, usize)> {
        let mut v: Vec<(f64, usize)> = Vec::new();
        for b in axis(&self.poles) {
            match v.last_mut() {
                Some(last) if (last.0 - b).abs() <= 1e-9 * b => last.1 += 1,
                _ => v.push((b, 1)),
            }
        }
        v
    }

    /// `lim ln|L(jw)|` as `w -> 0+`: `+inf` with more poles than zeros at the origin, `-inf`
    /// with more zeros, else `ln|k| + sum ln|z| - sum ln|p|` over the roots off the origin.
    fn ln_mag_at_zero(&self) -> f64 {
        let origin = |r: &[(f64, f64)]| r.iter().filter(|(a, b)| *a == 0.0 && *b == 0.0).count();
        let net = origin(&self.poles) as i64 - origin(&self.zeros) as i64;
        if net != 0 {
            return if net > 0 {
                f64::INFINITY
            } else {
                f64::NEG_INFINITY
            };
        }
        let ln = |r: &[(f64, f64)]| -> f64 {
            r.iter()
                .filter(|(a, b)| *a != 0.0 || *b != 0.0)
                .map(|(a, b)| a.hypot(*b).ln())
                .sum()
        };
        self.ln_k + ln(&self.zeros) - ln(&self.poles)
    }

    fn origin_poles(&self) -> usize {
        self.poles
            .iter()
            .filter(|(a, b)| *a == 0.0 && *b == 0.0)
            .count()
    }

    /// Frequencies that resolve every feature of `ln|L|` and `arg L`.
    fn grid(&self) -> Vec<f64> {
        let mut chars: Vec<f64> = self
            .zeros
            .iter()
            .chain(&self.poles)
            .map(|(a, b)| a.hypot(*b))
            .filter(|m| *m > 0.0 && m.is_finite())
            .collect();
        if self.delay > 0.0 {
            chars.push(1.0 / self.delay);
        }
        let lo = chars.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = chars.iter().copied().fold(0.0, f64::max);
        let (lo, hi) = if lo.is_finite() && hi > 0.0 {
            (lo * 1e-3, hi * 1e3)
        } else {
            (1e-3, 1e3)
        };
        let n = ((hi / lo).log10() * 16.0).ceil().clamp(8.0, 20_000.0) as usize;
        let mut g: Vec<f64> = (0..=n)
            .map(|i| lo * (hi / lo).powf(i as f64 / n as f64))
            .collect();
        const R: [f64; 9] = [0.0, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0];
        for &(a, b) in self.zeros.iter().chain(&self.poles) {
            if b < 0.0 {
                continue;
            }
            let r = a.abs();
            if b == 0.0 {
                for f in [0.25, 0.5, 1.0, 2.0, 4.0] {
                    g.push(r * f);
                }
            } else {
                for f in R {
                    g.push(b + f * r);
                    g.push(b - f * r);
                }
            }
        }
        g.retain(|w| *w > 0.0 && w.is_finite());
        g.sort_by(f64::total_cmp);
        g.dedup();
        g
    }

    /// Boundaries of the monotone pieces of `f` (with derivative `df`) inside the grid, plus
    /// the forced `breaks`, ascending.
    fn pieces(&self, grid: &[f64], df: &dyn Fn(f64) -> f64, breaks: &[f64]) -> Vec<f64> {
        let mut out: Vec<f64> = breaks.to_vec();
        let mut prev = (grid[0], df(grid[0]));
        for &w in &grid[1..] {
            let d = df(w);
            if prev.1 * d < 0.0 {
                let x = crate::numeric::find_root(df, prev.0, w, prev.1, d, 1e-14);
                out.push(x);
            }
            prev = if d == 0.0 { prev } else { (w, d) }; // a 0 on a grid point: keep the last sign
        }
        out.retain(|w| *w > 0.0 && w.is_finite());
        out.sort_by(f64::total_cmp);
        out.dedup();
        out
    }
}

fn axis(r: &[(f64, f64)]) -> Vec<f64> {
    let mut v: Vec<f64> = r
        .iter()
        .filter(|(a, b)| *a == 0.0 && *b > 0.0)
        .map(|(_, b)| *b)
        .collect();
    v.sort_by(f64::total_cmp);
    v
}

/// A crossing of the ray `(-inf, -1/k)` by the Nyquist contour's image, for the closed-loop
/// count of `k L` (METHODS 1.3 by real-axis crossings): it counts for every `k > multiplier`,
/// with `+1` for a clockwise crossing (Im L from - to +), times 2 for an upper-half crossing
/// whose mirror image crosses the same way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayCrossing {
    pub multiplier: f64,
    pub count: i64,
}

/// Solve `f(w) = level` on `[a, b]` where `f - level` changes sign.
fn solve(f: &dyn Fn(f64) -> f64, level: f64, a: f64, b: f64) -> f64 {
    let g = |w: f64| f(w) - level;
    let (fa, fb) = (g(a), g(b));
    crate::numeric::find_root(g, a, b, fa, fb, 1e-15)
}

/// The crossings of `lp`.
pub fn crossings(lp: &OpenLoop) -> Crossings {
    let Some(fl) = Factored::new(lp) else {
        return Crossings::default();
    };
    let grid = fl.grid();
    let axis_p = fl.axis_poles();
    let mut axis = fl.axis_zeros();
    axis.extend(axis_p.iter().map(|p| p.0));
    // just left and right of an imaginary-axis zero or pole (the phase jumps there)
    let mut breaks: Vec<f64> = Vec::new();
    for &b in &axis {
        breaks.push(b * (1.0 - 1e-13));
        breaks.push(b * (1.0 + 1e-13));
    }
    let w_first = grid[0];
    let mut out = Crossings::default();

    out.gain = gain_crossovers(&fl, &grid, &breaks, &axis);
    phase_crossings(lp, &fl, &grid, &breaks, &axis, &mut out);
    out.phase.sort_by(|x, y| x.0.total_cmp(&y.0));
    out.phase
        .dedup_by(|x, y| (x.0 - y.0).abs() <= 1e-10 * y.0.max(1e-300));
    out.open_rhp = fl.poles.iter().filter(|(a, _)| *a > 0.0).count();
    out.neutral_level = if lp.delay > 0.0 && fl.excess() == 0 {
        fl.ln_k.exp()
    } else {
        0.0
    };
    out.ray = ray_crossings(&fl, &out, &axis_p, w_first);
    out
}

/// The gain crossovers `ln|L| = 0`, one root per monotone piece of `ln|L|` on the grid, below the
/// grid (monotone to 0+) and above it (monotone to the limit), ascending.
fn gain_crossovers(
    fl: &Factored,
    grid: &[f64],
    breaks: &[f64],
    axis: &[f64],
) -> Vec<(f64, Complex64)> {
    let w_first = grid[0];
    let w_last = *grid.last().unwrap_or(&1.0);
    let mut gain = Vec::new();
    let fm = |w: f64| fl.ln_mag(w);
    let dm = |w: f64| fl.d_ln_mag(w);
    let mut bm = vec![w_first];
    bm.extend(fl.pieces(grid, &dm, breaks));
    bm.push(w_last);
    bm.sort_by(f64::total_cmp);
    bm.dedup();
    let ln_inf = if fl.excess() == 0 {
        Some(fl.ln_k)
    } else {
        None // -inf
    };
    // below the grid: monotone down to 0+, so a crossover there only where the limit at 0+ is
    // on the other side of 0 than the first grid point, or at 0 itself (|L(0)| = 1: the
    // decade search then finds where rounding puts it, next to w = 0)
    let ln_0 = fl.ln_mag_at_zero();
    let low_end = if ln_0 * fm(w_first) <= 0.0 || ln_0.abs() <= 1e-9 {
        lower_end(&fm, w_first, 0.0)
    } else {
        None
    };
    if let Some(w) = low_end {
        gain.push((w, fl.value(w)));
    }
    for win in bm.windows(2) {
        let (a, b) = (win[0], win[1]);
        if axis.iter().any(|&z| z > a && z < b) {
            continue;
        }
        let (fa, fb) = (fm(a), fm(b));
        if fa * fb < 0.0 {
            let w = solve(&fm, 0.0, a, b);
            gain.push((w, fl.value(w)));
        }
    }
    // above the grid: monotone to the limit
    let f_end = fm(w_last);
    let crosses_at_inf = match ln_inf {
        None => f_end > 0.0,
        Some(li) => f_end * li < 0.0 && li.abs() > 1e-12,
    };
    if crosses_at_inf {
        if let Some(w) = upper_end(&fm, 0.0, w_last) {
            gain.push((w, fl.value(w)));
        }
    }
    gain.sort_by(|x, y| x.0.total_cmp(&y.0));
    gain.dedup_by(|x, y| (x.0 - y.0).abs() <= 1e-10 * y.0);

    gain
}

/// The phase crossings `arg L = -(2m+1) pi` into `out`: `w = 0` when `L(0) < 0`, one root per
/// level on each monotone piece of the phase (from 0+, on the grid, and the tail: to the limit
/// for a rational loop, the delay's first ones up to the bound); the caller sorts them.
fn phase_crossings(
    lp: &OpenLoop,
    fl: &Factored,
    grid: &[f64],
    breaks: &[f64],
    axis: &[f64],
    out: &mut Crossings,
) {
    let w_first = grid[0];
    let dm = |w: f64| fl.d_ln_mag(w);
    if let Some(l0) = lp.tf.dc_value() {
        if l0 < 0.0 && lp.tf.integrators() == 0 {
            out.phase.push((0.0, Complex64::new(l0, 0.0)));
        }
    }
    let fp = |w: f64| fl.phase(w);
    let dp = |w: f64| fl.d_phase(w);
    let stat_p = fl.pieces(grid, &dp, breaks);
    let stat_m = fl.pieces(grid, &dm, breaks);
    // beyond w_mono both |L| and arg L are monotone: the tail
    let w_mono = stat_p
        .iter()
        .chain(&stat_m)
        .copied()
        .fold(w_first, f64::max);
    let mut bp = vec![w_first, w_mono];
    bp.extend(stat_p.iter().copied().filter(|w| *w < w_mono));
    bp.sort_by(f64::total_cmp);
    bp.dedup();
    // the piece from 0+ to the first grid point: the phase is monotone there; levels between
    // the limit at 0+ (exclusive) and the first grid point
    let push_phase = |out: &mut Crossings, w: f64| {
        let l = fl.value(w);
        out.phase.push((w, l));
    };
    let phi0 = fl.phase(0.0);
    for lev in phase_levels(phi0, fp(w_first), true, true) {
        let mut a = w_first;
        let mut tries = 0;
        while (fp(a) - lev) * (fp(w_first) - lev) > 0.0 && tries < 200 {
            a *= 0.1;
            tries += 1;
        }
        if (fp(a) - lev) * (fp(w_first) - lev) <= 0.0 {
            let w = solve(&fp, lev, a, w_first);
            push_phase(out, w);
        }
    }
    'pieces: for win in bp.windows(2) {
        let (a, b) = (win[0], win[1]);
        if axis.iter().any(|&z| z > a && z < b) {
            continue;
        }
        for lev in phase_levels(fp(a), fp(b), false, true) {
            if out.phase.len() >= MAX_CROSSINGS {
                out.truncated = true;
                break 'pieces;
            }
            let w = solve(&fp, lev, a, b);
            push_phase(out, w);
        }
    }
    // the final piece, from the last grid point to infinity
    if out.phase.len() < MAX_CROSSINGS {
        if lp.delay == 0.0 {
            let phi_inf = fl.arg_k + fl.excess() as f64 * 0.5 * PI;
            for lev in phase_levels(fp(w_mono), phi_inf, false, true) {
                if let Some(w) = upper_end(&fp, lev, w_mono) {
                    push_phase(out, w);
                }
            }
        } else {
            tail_crossings(fl, w_mono, out);
        }
    } else {
        out.truncated = true;
    }
    if lp.delay > 0.0 {
        out.truncated = true;
    }
}

/// The levels `-(2m+1) pi` strictly inside (or at a closed end of) the phase range from `from`
/// to `to` along a monotone piece, in the order the piece meets them.
fn phase_levels(from: f64, to: f64, open_from: bool, open_to: bool) -> Vec<f64> {
    // levels -(2m+1) pi strictly inside (or at a closed end of) the range
    let (lo, hi) = (from.min(to), from.max(to));
    let m_lo = ((-hi / PI - 1.0) / 2.0).floor() as i64 - 1;
    let m_hi = ((-lo / PI - 1.0) / 2.0).ceil() as i64 + 1;
    let mut v: Vec<f64> = Vec::new();
    for m in m_lo..=m_hi {
        let lev = -(2 * m + 1) as f64 * PI;
        let tol = 1e-12 * (1.0 + lev.abs());
        let inside_lo = if (lo == from && open_from) || (lo == to && open_to) {
            lev > lo + tol
        } else {
            lev >= lo
        };
        let inside_hi = if (hi == from && open_from) || (hi == to && open_to) {
            lev < hi - tol
        } else {
            lev <= hi
        };
        if inside_lo && inside_hi {
            v.push(lev);
        }
    }
    // ascending in w along the piece: decreasing phase means descending levels
    if to < from {
        v.sort_by(|x, y| y.total_cmp(x));
    } else {
        v.sort_by(f64::total_cmp);
    }
    v
}

/// The side of the real axis the curve lies on near `w` (sign of Im L), looking outwards
/// in frequency by `dir` until it is decided.
fn side(fl: &Factored, w: f64, dir: f64) -> f64 {
    let mut x = w;
    for _ in 0..40 {
        let v = fl.phase(x).sin();
        if v.abs() > 1e-12 {
            return v.signum();
        }
        x *= 1.0 + dir * 1e-3;
    }
    0.0
}

/// Odd multiples of pi strictly inside `(lo, hi)`.
fn odd_pi_inside(lo: f64, hi: f64) -> i64 {
    let tol = 1e-12 * (1.0 + lo.abs().max(hi.abs()));
    let m_lo = ((lo / PI - 1.0) / 2.0).floor() as i64 - 1;
    let m_hi = ((hi / PI - 1.0) / 2.0).ceil() as i64 + 1;
    (m_lo..=m_hi)
        .filter(|m| {
            let lev = (2 * m + 1) as f64 * PI;
            lev > lo + tol && lev < hi - tol
        })
        .count() as i64
}

/// A limit angle that equals an odd multiple of pi, moved to the side the curve lies on.
fn tie_break(phi: f64, side: f64) -> f64 {
    let r = (phi / PI - 1.0) / 2.0;
    if (r - r.round()).abs() < 1e-12 {
        phi - side * 1e-9
    } else {
        phi
    }
}

fn ray_crossings(
    fl: &Factored,
    cr: &Crossings,
    axis_p: &[(f64, usize)],
    w_first: f64,
) -> Option<Vec<RayCrossing>> {
    let mut v: Vec<RayCrossing> = Vec::new();
    // the curve runs along the negative real axis (constant phase at a level): no count
    if cr
        .phase
        .iter()
        .any(|(w, _)| *w > 0.0 && fl.d_phase(*w).abs() < 1e-13)
    {
        return None;
    }
    for (w, l) in &cr.phase {
        let k = 1.0 / l.norm();
        if *w == 0.0 {
            // through the axis at w = 0, from the mirror half to the upper half
            let s = side(fl, w_first * 1e-6, 1.0);
            if s == 0.0 {
                return None;
            }
            v.push(RayCrossing {
                multiplier: k,
                count: s as i64,
            });
        } else {
            // L = -|L| there: d Im L/dw = -|L| phi'; Im from - to + (clockwise) when phi' < 0
            let d = fl.d_phase(*w);
            v.push(RayCrossing {
                multiplier: k,
                count: if d < 0.0 { 2 } else { -2 },
            });
        }
    }
    // the indentation around the origin (full, both halves): L ~ K0 / s^n sweeps clockwise
    // by n pi at infinite radius, from phi(0+) + n pi down to phi(0+)
    let n0 = fl.origin_poles();
    if n0 > 0 {
        // the end at 0+ lies on the side of Im L there, the start at 0- on its mirror side
        let sd = side(fl, w_first * 1e-6, 1.0);
        let phi0 = fl.phase(0.0);
        let c = odd_pi_inside(tie_break(phi0, sd), tie_break(phi0 + n0 as f64 * PI, -sd));
        if c > 0 {
            v.push(RayCrossing {
                multiplier: 0.0,
                count: c,
            });
        }
    }
    // indentations around poles on the imaginary axis (and their mirrors): clockwise sweeps
    // of m pi at infinite radius from phi(b-) down to phi(b+)
    for &(b, m) in axis_p {
        let (wl, wr) = (b * (1.0 - 1e-13), b * (1.0 + 1e-13));
        let hi = tie_break(fl.phase(wl), side(fl, wl, -1.0));
        let lo = tie_break(fl.phase(wr), side(fl, wr, 1.0));
        let _ = m;
        let c = odd_pi_inside(lo, hi);
        if c > 0 {
            v.push(RayCrossing {
                multiplier: 0.0,
                count: 2 * c,
            });
        }
    }
    // the point at infinity of a biproper rational loop: L -> l_inf < 0 passes from the upper
    // half (w -> +inf) to the mirror (w -> -inf)
    if fl.excess() == 0 && fl.delay == 0.0 && fl.arg_k != 0.0 {
        let w_big = 1e6 * fl.grid().last().copied().unwrap_or(1.0);
        let s = side(fl, w_big, 1.0);
        if s != 0.0 {
            v.push(RayCrossing {
                multiplier: (-fl.ln_k).exp(),
                count: -(s as i64),
            });
        }
    }
    Some(v)
}

impl Crossings {
    /// Closed-loop RHP poles of `1 + k L` from the ray crossings; `None` when not available or
    /// for a neutral loop. Valid for `k` below the largest listed multiplier.
    pub fn rhp_at(&self, k: f64) -> Option<usize> {
        if self.neutral_level > 0.0 && k * self.neutral_level >= 1.0 {
            return None;
        }
        let ray = self.ray.as_ref()?;
        let n: i64 = ray
            .iter()
            .filter(|r| r.multiplier < k)
            .map(|r| r.count)
            .sum();
        let z = self.open_rhp as i64 + n;
        if z < 0 {
            None
        } else {
            Some(z as usize)
        }
    }
}

/// The delayed loop's crossings beyond the last grid point: the phase falls with slope close
/// to `-theta`, `|L|` monotonically (for a strictly proper loop).
fn tail_crossings(fl: &Factored, w_last: f64, out: &mut Crossings) {
    let fp = |w: f64| fl.phase(w);
    let k_before = out
        .phase
        .iter()
        .map(|(_, l)| 1.0 / l.norm())
        .filter(|k| k.is_finite())
        .fold(1.0, f64::max);
    let phi = fp(w_last);
    // the first level below phi (strictly)
    let mut m = ((-phi / PI - 1.0) / 2.0).floor() as i64;
    while -(2 * m + 1) as f64 * PI >= phi {
        m += 1;
    }
    let step = 2.0 * PI / fl.delay;
    let mut a = w_last;
    let mut beyond = 0usize;
    let mut tail = 0usize;
    while out.phase.len() < MAX_CROSSINGS {
        let lev = -(2 * m + 1) as f64 * PI;
        // bracket: the phase falls by about theta per unit of w
        let mut b = a + step.max(1e-12 * a);
        let mut guard = 0;
        while fp(b) > lev && guard < 200 {
            b += step.max(1e-12 * b) * (1.0 + guard as f64);
            guard += 1;
        }
        if fp(b) > lev {
            break;
        }
        let w = solve(&fp, lev, a, b);
        let l = fl.value(w);
        out.phase.push((w, l));
        let k = 1.0 / l.norm();
        if k > k_before {
            beyond += 1;
        }
        tail += 1;
        // a biproper delayed loop keeps |L| -> |L(j inf)|: its multipliers do not grow
        if beyond >= MIN_TAIL_CROSSINGS || !k.is_finite() || (fl.excess() == 0 && tail >= 10) {
            break;
        }
        a = w;
        m += 1;
    }
    out.truncated = true;
}

/// A crossing of `f = level` below `w_first` down to 0+, if the ends straddle it.
fn lower_end(f: &dyn Fn(f64) -> f64, w_first: f64, level: f64) -> Option<f64> {
    let fb = f(w_first) - level;
    let mut a = w_first;
    for _ in 0..200 {
        a *= 0.1;
        if a < 1e-300 {
            return None;
        }
        if (f(a) - level) * fb < 0.0 {
            return Some(solve(f, level, a, w_first));
        }
    }
    None
}

/// A crossing of `f = level` above `w_last`, searched by decades.
fn upper_end(f: &dyn Fn(f64) -> f64, level: f64, w_last: f64) -> Option<f64> {
    let fa = f(w_last) - level;
    let mut b = w_last;
    for _ in 0..300 {
        let a = b;
        b *= 10.0;
        if !b.is_finite() {
            return None;
        }
        if (f(b) - level) * fa <= 0.0 {
            return Some(solve(f, level, a, b));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::open_loop_of as open;
    use crate::analysis::tests::bisect;
    use crate::model::plant::is_rhp;

    /// A factored loop built from its roots (complex roots need not come in conjugate pairs).
    fn factored(k: f64, zeros: &[(f64, f64)], poles: &[(f64, f64)], delay: f64) -> Factored {
        Factored {
            ln_k: k.abs().ln(),
            arg_k: if k < 0.0 { PI } else { 0.0 },
            zeros: zeros.to_vec(),
            poles: poles.to_vec(),
            delay,
        }
    }

    /// The same loop by complex arithmetic: `k prod(jw - z) / prod(jw - p) exp(-j w theta)`.
    fn direct(f: &Factored, w: f64) -> Complex64 {
        let s = Complex64::new(0.0, w);
        let mut v = Complex64::from_polar(f.ln_k.exp(), f.arg_k - w * f.delay);
        for &(a, b) in &f.zeros {
            v *= s - Complex64::new(a, b);
        }
        for &(a, b) in &f.poles {
            v /= s - Complex64::new(a, b);
        }
        v
    }

    /// Brute force: the gain crossovers (sign changes of ln|L|) and the phase crossings (sign
    /// changes of Im L where Re L < 0) between `n` log-spaced points of `[lo, hi]`, bisected.
    fn brute(lp: &OpenLoop, lo: f64, hi: f64, n: usize) -> (Vec<f64>, Vec<f64>) {
        let gm = |w: f64| lp.eval(w).norm().ln();
        let im = |w: f64| lp.eval(w).im;
        let (mut gain, mut phase) = (Vec::new(), Vec::new());
        let (mut a, mut ga, mut ia) = (lo, gm(lo), im(lo));
        for i in 1..=n {
            let b = lo * (hi / lo).powf(i as f64 / n as f64);
            let (gb, ib) = (gm(b), im(b));
            if (ga > 0.0) != (gb > 0.0) {
                gain.push(bisect(&gm, a, b));
            }
            if (ia > 0.0) != (ib > 0.0) {
                let w = bisect(&im, a, b);
                if lp.eval(w).re < 0.0 {
                    phase.push(w);
                }
            }
            (a, ga, ia) = (b, gb, ib);
        }
        (gain, phase)
    }

    fn assert_close(got: &[f64], want: &[f64], rel: f64, what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: {got:?} vs {want:?}");
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g - w).abs() <= rel * w.abs(),
                "{what}: {got:?} vs {want:?}"
            );
        }
    }

    /// The phase-crossing frequencies at w > 0 of `cr`, after checking that each listed value is
    /// `L(jw)` of the loop (complex arithmetic on the polynomials).
    fn phase_freqs(lp: &OpenLoop, cr: &Crossings) -> Vec<f64> {
        for (w, l) in cr.phase.iter().chain(&cr.gain) {
            let want = if *w == 0.0 {
                Complex64::new(lp.tf.dc_value().unwrap(), 0.0)
            } else {
                lp.eval(*w)
            };
            assert!(
                (l - want).norm() <= 1e-9 * want.norm(),
                "L({w}) = {l} vs {want}"
            );
        }
        cr.phase.iter().map(|x| x.0).filter(|w| *w > 0.0).collect()
    }

    /// Brute-force scan (sign changes of ln|L| and Im L on 2e5 log points over 1e-4..1e4 rad/s,
    /// bisected) and closed forms: 4/(s+1)^3 crosses -180 deg at w = sqrt 3 with |L| = 1/2 and
    /// |L| = 1 at w = sqrt(4^(2/3) - 1); 0.5 (s+1)^2/(s^3 (0.1s+1)^2) crosses -180 deg where
    /// atan w - atan(w/10) = 45 deg, w = (9 -+ sqrt 41)/2; 1.5 (s-1)/(s+2) has L(0) = -0.75 and
    /// |L| = 1 at w = sqrt 1.4; 1.1 (s+1)^2/((s+2)(s+0.5)) has |L| = 1.1 at both ends and its
    /// minimum 0.88 at w = 1 (d ln|L|/dw = 2w/(1+w^2) - w/(4+w^2) - w/(1/4+w^2) = 0), a grid
    /// point (the zeros' |root|), so two crossovers; s/(s+1)^4 (L(0) = 0, not a crossing) has
    /// phase pi/2 - 4 atan w = -pi at w = tan(3 pi/8) = 1 + sqrt 2; the notch loop has three gain crossovers and two phase crossings
    /// within 5% of its lightly damped roots.
    #[test]
    fn rational_crossings_match_a_brute_force_scan() {
        // |L|^2 = 1: 1.21 (1 + u)^2 = (4 + u)(1/4 + u) in u = w^2, 0.21 u^2 - 1.83 u + 0.21 = 0
        let disc = (1.83f64 * 1.83 - 4.0 * 0.21 * 0.21).sqrt();
        let dip = [((1.83 - disc) / 0.42).sqrt(), ((1.83 + disc) / 0.42).sqrt()];
        let cases: [(&str, Option<(Vec<f64>, Vec<f64>)>); 6] = [
            (
                "4/(s+1)^3",
                Some((vec![(4f64.powf(2.0 / 3.0) - 1.0).sqrt()], vec![3f64.sqrt()])),
            ),
            (
                "0.5*(s+1)^2/(s^3*(0.1*s+1)^2)",
                Some((
                    vec![],
                    vec![(9.0 - 41f64.sqrt()) / 2.0, (9.0 + 41f64.sqrt()) / 2.0],
                )),
            ),
            ("1.5*(s-1)/(s+2)", Some((vec![1.4f64.sqrt()], vec![]))),
            ("1.1*(s+1)^2/((s+2)*(s+0.5))", Some((dip.to_vec(), vec![]))),
            ("s/(s+1)^4", Some((vec![], vec![1.0 + 2f64.sqrt()]))),
            ("5*(s^2+0.02*s+4.41)/((s^2+0.02*s+4)*(s+1))", None),
        ];
        for (expr, closed) in cases {
            let lp = open(expr);
            let cr = crossings(&lp);
            let (gain, phase) = brute(&lp, 1e-4, 1e4, 200_000);
            let got_gain: Vec<f64> = cr.gain.iter().map(|x| x.0).collect();
            let got_phase = phase_freqs(&lp, &cr);
            assert_close(&got_gain, &gain, 1e-9, expr);
            assert_close(&got_phase, &phase, 1e-9, expr);
            if let Some((g, p)) = closed {
                if !g.is_empty() {
                    assert_close(&got_gain, &g, 1e-12, expr);
                }
                assert_close(&got_phase, &p, 1e-12, expr);
            }
            assert!(!cr.truncated, "{expr}");
            assert_eq!(cr.neutral_level, 0.0, "{expr}");
            assert_eq!(cr.open_rhp, 0, "{expr}");
        }
        // the closed forms' magnitudes: |L(j sqrt 3)| = 1/2 and L(0) = -0.75 (listed at w = 0)
        let cr = crossings(&open("4/(s+1)^3"));
        assert!((cr.phase[0].1.norm() - 0.5).abs() < 1e-12, "{cr:?}");
        let cr = crossings(&open("1.5*(s-1)/(s+2)"));
        assert_eq!(cr.phase.len(), 1, "{cr:?}");
        assert_eq!(cr.phase[0], (0.0, Complex64::new(-0.75, 0.0)));
        assert_eq!(crossings(&open("s/(s+1)^4")).phase.len(), 1);
        assert_eq!(crossings(&open("1/(s*(s-1)*(s-2))")).open_rhp, 2);
    }

    /// The critical multipliers `1/|L|` of the phase crossings.
    fn multipliers(cr: &Crossings) -> impl Iterator<Item = f64> + '_ {
        cr.phase.iter().map(|(_, l)| 1.0 / l.norm())
    }

    /// Multipliers between the critical ones `ks`: half the smallest, the geometric means of
    /// neighbours and (with `above`) twice the largest.
    fn probes(mut ks: Vec<f64>, above: bool) -> Vec<f64> {
        ks.retain(|k| *k > 0.0 && k.is_finite());
        ks.sort_by(f64::total_cmp);
        ks.dedup_by(|a, b| (*a - *b).abs() <= 1e-9 * *b);
        let mut p = vec![0.5 * ks.first().copied().unwrap_or(1.0)];
        p.extend(ks.windows(2).map(|w| (w[0] * w[1]).sqrt()));
        if above {
            p.push(2.0 * ks.last().copied().unwrap_or(1.0));
        }
        p
    }

    /// Closed forms of crossovers outside the grid and next to imaginary-axis poles:
    /// 1e8/(s+1) has |L| = 1 at w = sqrt(1e16 - 1) (above the grid, 1e3 rad/s), 1e-5/(s(s+1))
    /// at w^2 (1 + w^2) = 1e-10 (below it, 1e-3 rad/s; to 1e-9 there, the root finder's
    /// tolerance 1e-15 being absolute below w = 1), c (s+1)/(s+2) with c = 1 + 1e-7 (|L|
    /// rises to c > 1 beyond the grid) at w^2 = (4 - c^2)/(c^2 - 1), d (s+2)/(s+1) with
    /// d = 1 - 1e-7 (|L| falls to d < 1) at w^2 = (4 d^2 - 1)/(1 - d^2), and 1/(s (s^2+1)) at the
    /// real root of w^3 - w - 1 (|L| = 1/(w |1 - w^2|)), while its L(jw) = -j/(w (1 - w^2)) is
    /// never real: no phase crossing. e^{-s}/(s^2+16) = e^{-jw}/(16 - w^2) is real and negative
    /// at w = pi below the pole and at w = 2 pi m above it, with multipliers |16 - w^2|: pi and
    /// the first three beyond 16 - pi^2 are listed.
    /// The limit of `ln|L|` at 0+ against the factored loop far below its grid (net origin
    /// roots 0: the DC gain, here 3 * 2 / (5 * 4) and -2 * 7 / 0.5), and the infinities of an
    /// integrator or a differentiator; the gain crossover below the grid is searched only where
    /// that limit is on the other side of 0.
    #[test]
    fn the_magnitude_at_zero_frequency() {
        for (expr, want) in [
            ("3*(s+2)/((s+5)*(s^2+2*s+4))", (0.3f64).ln()),
            ("-2*(s-7)*exp(-s)/(s+0.5)", (28.0f64).ln()),
            ("s*(s+1)/(s*(s+3))", (1.0f64 / 3.0).ln()),
        ] {
            let fl = Factored::new(&open(expr)).unwrap();
            let got = fl.ln_mag_at_zero();
            assert!((got - want).abs() < 1e-12, "{expr}: {got} against {want}");
            assert!((fl.ln_mag(1e-9) - want).abs() < 1e-8, "{expr}");
        }
        let fl = Factored::new(&open("2/(s^2*(s+1))")).unwrap();
        assert_eq!(fl.ln_mag_at_zero(), f64::INFINITY);
        let fl = Factored::new(&open("s/(s+1)")).unwrap();
        assert_eq!(fl.ln_mag_at_zero(), f64::NEG_INFINITY);
        // a differentiator with |L| > 1 at the grid's start falls through 1 below it
        let cr = crossings(&open("1e6*s/(s+1)"));
        assert!((cr.gain[0].0 - 1e-6).abs() < 1e-15, "{cr:?}");
    }

    #[test]
    fn crossovers_beyond_the_grid_and_at_axis_poles() {
        let c = 1.0f64 + 1e-7;
        let w_c = ((4.0 - c * c) / (c * c - 1.0)).sqrt();
        let d = 1.0f64 - 1e-7;
        let w_d = ((4.0 * d * d - 1.0) / (1.0 - d * d)).sqrt();
        for (expr, w, rel) in [
            ("1e8/(s+1)", (1e16f64 - 1.0).sqrt(), 1e-12),
            (
                "1e-5/(s*(s+1))",
                (2e-10 / (1.0 + (1.0 + 4e-10f64).sqrt())).sqrt(),
                1e-9,
            ),
            ("1.0000001*(s+1)/(s+2)", w_c, 1e-6),
            ("0.9999999*(s+2)/(s+1)", w_d, 1e-6),
            (
                "1/(s*(s^2+1))",
                bisect(&|w: f64| w * w * w - w - 1.0, 1.0, 2.0),
                1e-12,
            ),
        ] {
            let cr = crossings(&open(expr));
            let got: Vec<f64> = cr.gain.iter().map(|x| x.0).collect();
            assert_close(&got, &[w], rel, expr);
            assert!((cr.gain[0].1.norm() - 1.0).abs() < 1e-9, "{expr}: {cr:?}");
        }
        assert!(crossings(&open("1/(s*(s^2+1))")).phase.is_empty());
        // 0.5/((s+0.1)(s^2+4)): |L| = 0.5/(sqrt(0.01 + w^2) |4 - w^2|) = 1 twice below the pole
        // at 2 and once above
        let g = |w: f64| 0.5f64.ln() - ((0.01 + w * w).sqrt() * (4.0 - w * w).abs()).ln();
        let want = [
            bisect(&g, 0.01, 0.5),
            bisect(&g, 1.0, 1.999),
            bisect(&g, 2.001, 3.0),
        ];
        let cr = crossings(&open("0.5/((s+0.1)*(s^2+4))"));
        let got: Vec<f64> = cr.gain.iter().map(|x| x.0).collect();
        assert_close(&got, &want, 1e-12, "0.5/((s+0.1)(s^2+4))");
        let lp = open("exp(-s)/(s^2+16)");
        let cr = crossings(&lp);
        let want = [PI, 2.0 * PI, 4.0 * PI, 6.0 * PI];
        assert_close(&phase_freqs(&lp, &cr), &want, 1e-12, "exp(-s)/(s^2+16)");
        for ((_, l), w) in cr.phase.iter().zip(want) {
            assert!((1.0 / l.norm() - (16.0 - w * w).abs()).abs() < 1e-9 * w * w);
        }
    }

    /// The delayed loops' listed phase crossings against closed forms (FOPDT P loops
    /// `K e^{-s}/(s+1)`: w + atan w = (2m+1) pi, |L| = K/sqrt(1+w^2); |L| = 1 at
    /// w = sqrt(K^2 - 1)) and a brute-force scan, with the tail rule: crossings are listed
    /// until three have multipliers `1/|L|` above all before the final monotone piece and 1.
    /// For `e^{-0.4s}/(s-1)` the phase `-pi + atan w - 0.4 w` is stationary at w = sqrt 1.5, and
    /// L(0) = -1 is listed; for the resonant loop the final piece starts past the peak at 10 rad/s;
    /// the neutral loop `0.5 (s-1) e^{-s}/(s+2)` (|L(j inf)| = 1/2) lists L(0) = -1/4 and ten
    /// tail crossings, whose multipliers fall towards 2; for (s+10)^2 e^{-s}/(s+1)^3 both
    /// d ln|L|/dw = 2w/(100+w^2) - 3w/(1+w^2) and d arg L/dw = 20/(100+w^2) - 3/(1+w^2) - 1 are
    /// negative (all in the tail), and the phase falls by less than 2 pi per 2 pi/theta rad/s;
    /// -0.5 (s-1)^3 e^{-0.01s}/(s+1)^3 (|L| = 1/2, phase 4 pi - 6 atan w - 0.01 w, all in the
    /// tail) crosses 3 pi, pi and -pi first. The FOPDT closed form with theta = pi:
    /// pi w + atan w = (2m+1) pi.
    #[test]
    fn delayed_crossings_follow_the_tail_rule() {
        for (expr, k, m_count, theta) in [
            ("2*exp(-s)/(s+1)", 2.0, 3, 1.0),
            ("20*exp(-s)/(s+1)", 20.0, 6, 1.0),
            ("2*exp(-3.141592653589793*s)/(s+1)", 2.0, 4, PI),
        ] {
            let lp = open(expr);
            let cr = crossings(&lp);
            let want: Vec<f64> = (0..m_count)
                .map(|m| {
                    let lev = (2 * m + 1) as f64 * PI;
                    bisect(&|w: f64| theta * w + w.atan() - lev, 0.0, lev)
                })
                .collect();
            assert_close(&phase_freqs(&lp, &cr), &want, 1e-12, expr);
            let ks: Vec<f64> = want.iter().map(|w| (1.0 + w * w).sqrt() / k).collect();
            let beyond = ks.iter().filter(|x| **x > 1.0).count();
            assert_eq!(beyond, MIN_TAIL_CROSSINGS, "{expr}: {ks:?}");
            let got_gain: Vec<f64> = cr.gain.iter().map(|x| x.0).collect();
            assert_close(&got_gain, &[(k * k - 1.0f64).sqrt()], 1e-12, expr);
            assert!(cr.truncated, "{expr}");
            assert_eq!(cr.neutral_level, 0.0, "{expr}");
        }
        // (expression, the start of the final piece, expected count before it, L(0) listed)
        for (expr, w_mono, hi) in [
            ("exp(-0.4*s)/(s-1)", 1.5f64.sqrt(), 60.0),
            ("exp(-s)/((s+1)*(0.01*s^2+0.002*s+1))", 10.0, 40.0),
            ("(0.5*s-0.5)*exp(-s)/(s+2)", 0.0, 80.0),
            ("(s+10)^2*exp(-s)/(s+1)^3", 0.0, 40.0),
            ("(s+10)^2*exp(-8*s)/(s+1)^3", 0.0, 20.0),
            ("-0.5*(s-1)^3*exp(-0.01*s)/(s+1)^3", 0.0, 2000.0),
        ] {
            let lp = open(expr);
            let cr = crossings(&lp);
            let (_, all) = brute(&lp, 1e-3, hi, 400_000);
            let mult = |w: f64| 1.0 / lp.eval(w).norm();
            let l0 = lp.tf.dc_value().unwrap();
            let mut k_before = if l0 < 0.0 { 1.0 / l0.abs() } else { 0.0 };
            for &w in all.iter().filter(|w| **w < w_mono) {
                k_before = f64::max(k_before, mult(w));
            }
            k_before = k_before.max(1.0);
            let (mut n, mut beyond, mut tail) = (0, 0, 0);
            for &w in &all {
                n += 1;
                if w < w_mono {
                    continue;
                }
                tail += 1;
                beyond += usize::from(mult(w) > k_before);
                if beyond >= MIN_TAIL_CROSSINGS
                    || (lp.tf.relative_degree() == Some(0) && tail >= 10)
                {
                    break;
                }
            }
            assert_close(&phase_freqs(&lp, &cr), &all[..n], 1e-9, expr);
            assert_eq!(cr.phase[0].0 == 0.0, l0 < 0.0, "{expr}");
            assert!(cr.truncated, "{expr}");
        }
        // a pure delay: |L| constant (no stationary point of ln|L| on the grid, where its
        // derivative is 0), phase -w: crossings at (2m+1) pi, all with multiplier 2 > 1
        let lp = open("0.5*exp(-s)");
        let cr = crossings(&lp);
        let want: Vec<f64> = (0..3).map(|m| (2 * m + 1) as f64 * PI).collect();
        assert_close(&phase_freqs(&lp, &cr), &want, 1e-12, "0.5 exp(-s)");
        let cr = crossings(&open("(0.5*s-0.5)*exp(-s)/(s+2)"));
        assert_eq!(cr.phase.len(), 11, "{cr:?}");
        assert!((cr.neutral_level - 0.5).abs() < 1e-15);
        assert!(cr.rhp_at(1.9).is_some());
        assert_eq!(cr.rhp_at(2.0), None);
        assert_eq!(cr.open_rhp, 0);
        assert_eq!(crossings(&open("exp(-0.4*s)/(s-1)")).open_rhp, 1);
    }

    /// Polynomial roots: `rhp_at(k)` is the number of roots of `den + k num` in the open right
    /// half plane, for k below, between and above the critical multipliers (origin poles,
    /// imaginary-axis poles and zeros, RHP poles, L(0) < 0, biproper loops with L(j inf) < 0,
    /// one of them with Im L > 0 below w = 1 and < 0 above, two resonances just above an axis
    /// pole); every listed ray crossing counts (count != 0).
    #[test]
    fn ray_count_matches_closed_loop_roots() {
        for expr in [
            "4/(s+1)^3",
            "1/((s-1)*(s+2))",
            "(s+2)/((s-1)*(s+3)*(0.5*s+1))",
            "0.5*(s+1)^2/(s^3*(0.1*s+1)^2)",
            "1/(s*(s+1))",
            "1/(s^2*(s+1))",
            "(s+0.5)/(s^2*(s+5)*(s+10))",
            "1/(s*(s^2+1))",
            "(s+0.5)/((s^2+1)*(s+2))",
            "(s+3)/((s^2+4)*(s+1))",
            "(s^2+4)/(s+1)^3",
            "(-1.5*s+1.5)/(s+2)",
            "1.5*(s-1)/(s+2)",
            "5*(s^2+0.02*s+4.41)/((s^2+0.02*s+4)*(s+1))",
            "(s-1)/((s+1)*(s+2))",
            "1/((s+0.1)*(s^2+1)*(s^2+0.03*s+1.69)*(s^2+0.03*s+2.25))",
            "-(s^2+s+1)/(s^2+3*s+1)",
            // roots at |s| = 100, far above 1: the side of the point at infinity is taken at
            // w_last/1e6, not in the band (the count for k > 2 is 2)
            "-0.5*(s^2-50*s+10000)/(s^2+50*s+10000)",
        ] {
            let lp = open(expr);
            let cr = crossings(&lp);
            let ray = cr
                .ray
                .clone()
                .unwrap_or_else(|| panic!("{expr}: no ray count"));
            assert!(ray.iter().all(|r| r.count != 0), "{expr}: {ray:?}");
            let ks = ray.iter().map(|r| r.multiplier).chain(multipliers(&cr));
            // k = 0: the closed-loop poles are the open loop's
            for k in std::iter::once(0.0).chain(probes(ks.collect(), true)) {
                let want = lp
                    .tf
                    .den
                    .add(&lp.tf.num.scale(k))
                    .roots()
                    .iter()
                    .filter(|r| is_rhp(**r))
                    .count();
                assert_eq!(cr.rhp_at(k), Some(want), "{expr} at k = {k}: {ray:?}");
            }
        }
    }

    /// The tail of (s+1) e^(-0.6 s)/(s^2 (s+10)): its phase -pi + atan w - atan(w/10) - 0.6 w
    /// rises from -pi at 0+ to a maximum of about -3.02 rad and falls back through -pi where
    /// atan w - atan(w/10) = 0.6 w (bisected): the first phase crossing, multiplier 1/|L| there
    /// (10.59). A delayed loop whose |L| stays above 1 for some 16,000 crossings (1e5 e^(-s)/(s+1),
    /// crossings near (2m+1) pi up to |L| = 1 at w = 1e5) lists exactly MAX_CROSSINGS of them.
    #[test]
    fn delayed_tail_from_a_phase_maximum_and_the_crossing_cap() {
        let lp = open("(s+1)*exp(-0.6s)/(s^2*(s+10))");
        let w = bisect(|w: f64| w.atan() - (w / 10.0).atan() - 0.6 * w, 0.5, 3.0);
        let cr = crossings(&lp);
        let (w0, l0) = cr.phase[0];
        assert!((w0 - w).abs() < 1e-9 * w, "{w0} vs {w}");
        let s = Complex64::new(0.0, w);
        let mag = ((s + 1.0) / (s * s * (s + 10.0))).norm();
        assert!(
            (1.0 / l0.norm() - 1.0 / mag).abs() < 1e-9 / mag,
            "{l0} vs {mag}"
        );
        assert!((1.0 / mag - 10.59).abs() < 0.01, "{}", 1.0 / mag);
        let big = crossings(&open("1e5*exp(-s)/(s+1)"));
        assert!(big.truncated);
        assert_eq!(big.phase.len(), MAX_CROSSINGS);
    }

    /// A second method: `rhp_at(k)` of delayed loops equals the Nyquist winding count of the
    /// adaptive scan (`closed_loop_rhp` of `k L`) between the listed critical multipliers.
    #[test]
    fn delayed_ray_count_matches_the_winding_count() {
        for expr in [
            "2*exp(-s)/(s+1)",
            "exp(-0.4*s)/(s-1)",
            "exp(-s)/((s+1)*(0.01*s^2+0.002*s+1))",
            "exp(-0.5*s)/(s*(s+1))",
            "(0.5*s-0.5)*exp(-s)/(s+2)",
        ] {
            let lp = open(expr);
            let cr = crossings(&lp);
            for k in probes(multipliers(&cr).collect(), false) {
                let want = crate::analysis::closed_loop_rhp(&lp.scaled(k)).unwrap();
                assert_eq!(cr.rhp_at(k), want, "{expr} at k = {k}");
            }
        }
    }

    /// Complex arithmetic: `ln|jw - z| - ln w` for single roots on both branches of the formula,
    /// and the series `1/(2 w^2) - 1/(4 w^4)` for z = -1 at w = 1e8 (where the direct form loses
    /// every digit); `ln|jw| - ln w = 0`.
    #[test]
    fn log_magnitude_term_matches_complex_arithmetic() {
        for z in [
            (-0.5, 2.0),
            (0.7, -1.3),
            (-2.0, 0.0),
            (3.0, 0.0),
            (0.0, 1.5),
        ] {
            for w in [0.01, 0.3, 1.0, 1.7, 2.0, 5.0, 50.0, 3e3] {
                let want = Complex64::new(-z.0, w - z.1).norm().ln() - f64::ln(w);
                let got = ln_abs_minus_ln_w(w, z);
                assert!(
                    (got - want).abs() < 1e-13 * (1.0 + want.abs()),
                    "{z:?} {w}: {got}"
                );
            }
        }
        let w = 1e8;
        let want = 0.5 / (w * w) - 0.25 / (w * w * w * w);
        assert!((ln_abs_minus_ln_w(w, (-1.0, 0.0)) - want).abs() < 1e-12 * want);
        assert_eq!(ln_abs_minus_ln_w(3.0, (0.0, 0.0)), 0.0);
    }

    /// Complex arithmetic: `arg_continuous` equals arg(jw - z) modulo 2 pi, its steps between
    /// close frequencies are those of arg((j w2 - z)/(j w1 - z)), and at w = b it is 0 for a root
    /// in the left half plane and pi for one in the right (so the branch is continuous in w).
    /// On the axis: -pi/2 below the root, pi/2 above, the mean 0 at it, and pi/2 for z = 0 at
    /// w = 0 (the limit w -> 0+).
    #[test]
    fn phase_term_is_the_continuous_branch() {
        for z in [(-0.5, 2.0), (0.7, -1.3), (-2.0, 0.0), (3.0, 0.0)] {
            let at_b = if z.0 < 0.0 { 0.0 } else { PI };
            assert!((arg_continuous(z.1, z) - at_b).abs() < 1e-15, "{z:?}");
            let mut w = -20.0;
            while w < 20.0 {
                let (p, q) = (
                    Complex64::new(-z.0, w - z.1),
                    Complex64::new(-z.0, w + 0.01 - z.1),
                );
                let step = arg_continuous(w + 0.01, z) - arg_continuous(w, z);
                assert!((step - (q / p).arg()).abs() < 1e-12, "{z:?} {w}");
                let d = (arg_continuous(w, z) - p.arg()).rem_euclid(2.0 * PI);
                assert!(d.min(2.0 * PI - d) < 1e-12, "{z:?} {w}");
                w += 0.01;
            }
        }
        assert_eq!(arg_continuous(1.0, (0.0, 2.0)), -0.5 * PI);
        assert_eq!(arg_continuous(3.0, (0.0, 2.0)), 0.5 * PI);
        assert_eq!(arg_continuous(2.0, (0.0, 2.0)), 0.0);
        assert_eq!(arg_continuous(0.0, (0.0, 0.0)), 0.5 * PI);
        assert_eq!(arg_continuous(1.0, (0.0, 0.0)), 0.5 * PI);
        assert_eq!(arg_continuous(-1.0, (0.0, -2.0)), 0.5 * PI);
    }

    /// Complex arithmetic and central differences (of ln|L| and of arg(L(w+h)/L(w-h))) for a
    /// factored loop of single complex roots, a RHP pole, an origin pole and a delay.
    #[test]
    fn factored_loop_matches_complex_arithmetic() {
        let f = factored(
            -2.5,
            &[(0.7, -1.3), (-3.0, 0.0)],
            &[(-0.5, 2.0), (1.0, 0.0), (0.0, 0.0), (-0.2, -4.0)],
            0.3,
        );
        assert_eq!(f.excess(), -2);
        assert_eq!(f.origin_poles(), 1);
        for w in [0.05, 0.4, 1.0, 1.9, 2.0, 3.3, 4.0, 10.0, 80.0] {
            let l = direct(&f, w);
            assert!((f.ln_mag(w) - l.norm().ln()).abs() < 1e-12, "{w}");
            assert!((f.value(w) - l).norm() < 1e-12 * l.norm(), "{w}");
            let h = 1e-5 * w;
            let (lp, lm) = (direct(&f, w + h), direct(&f, w - h));
            let dm = (lp.norm().ln() - lm.norm().ln()) / (2.0 * h);
            let dp = (lp / lm).arg() / (2.0 * h);
            assert!((f.d_ln_mag(w) - dm).abs() < 1e-6 * (1.0 + dm.abs()), "{w}");
            assert!((f.d_phase(w) - dp).abs() < 1e-6 * (1.0 + dp.abs()), "{w}");
            let step = f.phase(w * 1.001) - f.phase(w);
            assert!(
                (step - (direct(&f, w * 1.001) / l).arg()).abs() < 1e-9,
                "{w}"
            );
        }
        let f = factored(1.0, &[(-1.0, 0.0)], &[(-1.0, 0.0)], 0.0);
        assert_eq!(f.excess(), 0);
        let f = factored(1.0, &[], &[(-1.0, 0.0), (0.0, 0.0), (0.0, 0.0)], 0.0);
        assert_eq!((f.excess(), f.origin_poles()), (-3, 2));
    }

    /// The grid of the module's doc: from 1e-3 of the slowest characteristic frequency (|root|
    /// > 0, 1/delay) to 1e3 of the fastest (1e-3 to 1e3 without any), at least 16 log points a
    /// decade, and the points b -+ r|a| (r in {0, 1/8, ..., 16}) of each root a + jb with b > 0,
    /// r|a| (r in {1/4, ..., 4}) of each real one (with a delay, 1/delay = 4 is neither extreme).
    #[test]
    fn grid_resolves_every_root() {
        let zeros = [(-0.02, 3.0), (-0.02, -3.0)];
        let poles = [
            (-2.0, 0.0),
            (0.5, 0.0),
            (-0.1, 40.0),
            (-0.1, -40.0),
            (0.0, 0.0),
        ];
        let f = factored(1.0, &zeros, &poles, 0.25);
        let g = f.grid();
        let (lo, hi) = (0.5e-3, 0.1f64.hypot(40.0) * 1e3);
        assert!(
            (g[0] - lo).abs() < 1e-15 && (g[g.len() - 1] - hi).abs() < 1e-9,
            "{g:?}"
        );
        let step = 10f64.powf(1.0 / 16.0) * (1.0 + 1e-12);
        assert!(g.windows(2).all(|p| p[0] < p[1] && p[1] / p[0] <= step));
        let has = |w: f64| g.iter().any(|x| (x - w).abs() <= 1e-14 * w);
        for (a, b) in zeros.iter().chain(&poles) {
            let r = a.abs();
            if *b > 0.0 {
                for f in [0.0, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0] {
                    for w in [b + f * r, b - f * r] {
                        assert!(w <= 0.0 || has(w), "{w} for {a} + j{b}");
                    }
                }
            } else if *b == 0.0 && r > 0.0 {
                for f in [0.25, 0.5, 1.0, 2.0, 4.0] {
                    assert!(has(f * r), "{} for {a}", f * r);
                }
            }
        }
        // (poles, delay, first and last point): no characteristic frequency; a pole alone; the
        // delay's 1/theta = 100 the fastest
        for (poles, delay, lo, hi) in [
            (vec![(0.0, 0.0), (0.0, 0.0)], 0.0, 1e-3, 1e3),
            (vec![(-2.0, 0.0)], 0.0, 2e-3, 2e3),
            (vec![(-2.0, 0.0)], 0.01, 2e-3, 1e5),
        ] {
            let g = factored(1.0, &[], &poles, delay).grid();
            assert!((g[0] - lo).abs() < 1e-15 * lo, "{g:?}");
            assert!((g[g.len() - 1] - hi).abs() < 1e-12 * hi, "{g:?}");
            assert!(g.windows(2).all(|p| p[0] < p[1] && p[1] / p[0] <= step));
        }
    }

    /// Roots by construction: a double pair on the axis at +-j is one pole of multiplicity 2, so
    /// is one at 10j computed 5e-9 apart (within 1e-9 |b|) but not 2e-8 apart; the zeros of
    /// s^2 + 4 are put on the axis at 2 (the snap of `parts`).
    #[test]
    fn axis_roots_and_multiplicities() {
        let f = factored(
            1.0,
            &[(0.0, 3.0)],
            &[
                (0.0, 1.0),
                (0.0, -1.0),
                (0.0, 1.0),
                (0.0, -1.0),
                (0.0, 2.0),
                (-1.0, 5.0),
            ],
            0.0,
        );
        assert_eq!(f.axis_poles(), vec![(1.0, 2), (2.0, 1)]);
        assert_eq!(f.axis_zeros(), vec![3.0]);
        // a double pair at +-10j computed 5e-9 apart (within 1e-9 of |b|)
        let f = factored(
            1.0,
            &[],
            &[(0.0, 10.0 + 5e-9), (0.0, 10.0), (0.0, 10.0 + 2e-8)],
            0.0,
        );
        assert_eq!(f.axis_poles(), vec![(10.0, 2), (10.0 + 2e-8, 1)]);
        let f = Factored::new(&open("(s^2+4)/((s+1)*(s^2+9))")).unwrap();
        let (z, p) = (f.axis_zeros(), f.axis_poles());
        assert!(z.len() == 1 && (z[0] - 2.0).abs() < 1e-12, "{z:?}");
        assert!(
            p.len() == 1 && (p[0].0 - 3.0).abs() < 1e-12 && p[0].1 == 1,
            "{p:?}"
        );
    }

    /// Counting by hand: the odd multiples of pi strictly inside an interval, the levels
    /// -(2m+1) pi met along a monotone piece (in the order met, open ends excluded to 1e-12,
    /// closed ends included), and the tie-break of a limit angle at an odd multiple.
    #[test]
    fn levels_and_odd_multiples() {
        assert_eq!(odd_pi_inside(0.0, 2.0 * PI), 1);
        assert_eq!(odd_pi_inside(-PI, PI), 0);
        assert_eq!(odd_pi_inside(-PI - 0.1, PI + 0.1), 2);
        assert_eq!(odd_pi_inside(0.5, 10.0), 2);
        assert_eq!(odd_pi_inside(-10.0, -0.5), 2);
        assert_eq!(odd_pi_inside(-100.5 * PI, -90.0 * PI), 5);
        assert_eq!(odd_pi_inside(PI - 1e-9, PI + 1e-9), 1);
        assert_eq!(odd_pi_inside(2.0, 1.0), 0);
        assert_eq!(tie_break(PI, 1.0), PI - 1e-9);
        assert_eq!(tie_break(-3.0 * PI, -1.0), -3.0 * PI + 1e-9);
        assert_eq!(tie_break(1.0, 1.0), 1.0);
        assert_eq!(tie_break(2.0 * PI, 1.0), 2.0 * PI);
        let lv = |a, b, oa, ob| phase_levels(a, b, oa, ob);
        assert_eq!(lv(0.0, -4.0 * PI, false, true), vec![-PI, -3.0 * PI]);
        assert_eq!(lv(-4.0 * PI, 0.0, false, true), vec![-3.0 * PI, -PI]);
        assert_eq!(lv(4.0 * PI, 0.5, true, true), vec![3.0 * PI, PI]);
        assert_eq!(lv(-100.5 * PI, -90.0 * PI, true, true).len(), 5);
        assert_eq!(lv(-PI, 0.0, false, true), vec![-PI]);
        assert_eq!(lv(-PI, 0.0, true, true), Vec::<f64>::new());
        assert_eq!(lv(0.0, -PI, false, false), vec![-PI]);
        assert_eq!(lv(0.0, -PI, false, true), Vec::<f64>::new());
        assert_eq!(lv(-PI + 1e-13, -2.0 * PI, false, true), vec![-PI]);
        assert_eq!(lv(-PI + 1e-13, -2.0 * PI, true, true), Vec::<f64>::new());
        assert_eq!(lv(-3.0 * PI, -PI, true, true), Vec::<f64>::new());
        assert_eq!(lv(-2.0 * PI, -PI + 1e-13, true, false), vec![-PI]);
        assert_eq!(lv(-2.0 * PI, -PI + 1e-13, true, true), Vec::<f64>::new());
        // a closed upper end on a level (a decreasing piece that starts there) includes it,
        // as a closed lower end does: the piece before ends there open
        assert_eq!(lv(-PI, -2.0 * PI, false, true), vec![-PI]);
        assert_eq!(lv(-3.0 * PI, -5.0 * PI, false, true), vec![-3.0 * PI]);
        assert_eq!(lv(-5.0 * PI, -3.0 * PI, false, true), vec![-5.0 * PI]);
    }

    /// The same counts at positive phases several pi up (the ranges of m are computed from
    /// both ends) and the open ends' tolerance 1e-12 (1 + |level|) for phase_levels and
    /// 1e-12 (1 + max(|lo|, |hi|)) for odd_pi_inside: 4.14e-12 at pi, 7.28e-12 at (pi, 2 pi).
    #[test]
    fn levels_at_positive_phases_and_open_end_tolerances() {
        let (p9, p7, p5, p3) = (9.0 * PI, 7.0 * PI, 5.0 * PI, 3.0 * PI);
        assert_eq!(
            phase_levels(10.0 * PI + 0.5, 2.0 * PI + 0.5, true, true),
            vec![p9, p7, p5, p3]
        );
        assert_eq!(
            phase_levels(2.0 * PI + 0.5, 10.0 * PI + 0.5, false, true),
            vec![p3, p5, p7, p9]
        );
        assert_eq!(odd_pi_inside(2.0 * PI + 0.5, 10.0 * PI), 4);
        assert_eq!(odd_pi_inside(2.0 * PI + 0.5, 10.0 * PI + 0.5), 4);
        assert_eq!(odd_pi_inside(10.0 * PI + 0.5, 20.0 * PI), 5);
        let none = Vec::<f64>::new();
        for (d, want) in [(1e-12, &none), (3.6e-12, &none), (5e-12, &vec![-PI])] {
            assert_eq!(&phase_levels(-PI + d, -2.0 * PI, true, true), want, "{d}");
            assert_eq!(&phase_levels(-2.0 * PI, -PI + d, true, true), want, "{d}");
        }
        for (d, want) in [(1e-12, 0), (7e-12, 0), (1e-11, 1)] {
            assert_eq!(odd_pi_inside(PI - d, 2.0 * PI), want, "{d}");
        }
        for (d, want) in [(1e-12, 0), (3.6e-12, 0), (5e-12, 1)] {
            assert_eq!(odd_pi_inside(0.0, PI + d), want, "{d}");
        }
    }

    /// side() where e^{-10 s}/(s + 1) meets the real axis (10 w + atan w = k pi, bisected),
    /// where Im L is 0 to rounding: it steps by the factor 1 + dir 1e-3 until |sin phi| >
    /// 1e-12, so it gives the sign of Im L at w (1 + dir 1e-3), from e^{-10 j w}/(1 + j w).
    #[test]
    fn side_steps_off_a_crossing() {
        let fl = Factored::new(&open("exp(-10*s)/(s+1)")).unwrap();
        // the phase crossings -(2k+1) pi and, on the positive real axis, -2k pi
        for k in 1..12 {
            let lev = k as f64 * PI;
            let (mut a, mut b) = (0.0f64, 10.0f64);
            for _ in 0..200 {
                let m = 0.5 * (a + b);
                if 10.0 * m + m.atan() < lev {
                    a = m;
                } else {
                    b = m;
                }
            }
            let w = 0.5 * (a + b);
            assert!(fl.phase(w).sin().abs() <= 1e-12, "{k}");
            for dir in [1.0, -1.0] {
                let x = w * (1.0 + dir * 1e-3);
                let l = Complex64::new(0.0, -10.0 * x).exp() / Complex64::new(1.0, x);
                assert_eq!(side(&fl, w, dir), l.im.signum(), "{k} {dir}");
            }
        }
    }

    /// Closed forms of the end searches: ln w + c = 0 at w = e^{-c} below w = 1, 2w = 1/2 at
    /// w = 1/4, ln w - c = 0 at e^c above; none where the function does not reach the level.
    #[test]
    fn end_searches_find_the_closed_form() {
        let w = lower_end(&|w: f64| w.ln() + 5.0, 1.0, 0.0).unwrap();
        assert!((w.ln() + 5.0).abs() < 1e-12, "{w}");
        assert_eq!(lower_end(&|w: f64| w.ln(), 0.5, 1.0), None);
        let w = lower_end(&|w: f64| 2.0 * w, 1.0, 0.5).unwrap();
        assert!((w - 0.25).abs() < 1e-14);
        for c in [5.0, 600.0] {
            let w = upper_end(&|w: f64| w.ln() - c, 0.0, 1.0).unwrap();
            assert!((w.ln() - c).abs() < 1e-12, "{c}: {w}");
        }
        assert_eq!(upper_end(&|w: f64| w.ln() - 800.0, 0.0, 1.0), None);
        assert_eq!(upper_end(&|w: f64| -w, 0.0, 1.0), None);
        let w = upper_end(&|w: f64| w, 100.0, 10.0).unwrap();
        assert_eq!(w, 100.0);
        // the level is not reached: f(w_last) = 1 > -5 and rising; 2w < 3 below w_first = 1
        assert_eq!(upper_end(&|w: f64| w, -5.0, 1.0), None);
        // a level met at w_last itself is found there (a tail piece from a closed end)
        assert_eq!(upper_end(&|w: f64| w, 10.0, 10.0), Some(10.0));
        assert_eq!(lower_end(&|w: f64| 2.0 * w, 1.0, 3.0), None);
        // a level met at w_first itself is the grid's, not the piece below it
        assert_eq!(lower_end(&|w: f64| 2.0 * w, 1.0, 2.0), None);
        // the search stops at 1e-300: ln w + 700 = 0 at 9.9e-305 is not found from 1e-150
        assert_eq!(lower_end(&|w: f64| w.ln() + 700.0, 1e-150, 0.0), None);
        // (e^-600 = 2.6e-261 is bracketed, though solve() places it only to its tolerance
        // 1e-15 (1 + |w|), absolute at such w: anywhere in the bracket up to 1e-150)
        let w = lower_end(&|w: f64| w.ln() + 600.0, 1e-150, 0.0).unwrap();
        assert!(w > 0.0 && w <= 1e-150, "{w}");
        assert!((solve(&|w: f64| w * w, 2.0, 0.0, 3.0) - 2f64.sqrt()).abs() < 1e-14);
    }
}
