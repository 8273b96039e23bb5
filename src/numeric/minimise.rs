//! The 1-D minimisers on a bracket: Brent's method (golden section with parabolic steps, to a
//! tolerance; the choice for smooth minima) and plain golden section with a fixed number of
//! steps (for losses that need not be smooth, and where the evaluation count must be fixed).
//! Brent's method falls back to exactly the golden-section step wherever a parabola is not
//! trusted.

/// Brent's minimiser (golden section with parabolic steps) on `[a, b]`; superlinear on smooth
/// minima, so a peak is refined to `tol` (relative, in the variable) in about ten evaluations.
pub fn brent_min<F: FnMut(f64) -> f64>(mut f: F, a: f64, b: f64, tol: f64) -> (f64, f64) {
    let x = a + CG * (b - a);
    let fx = f(x);
    brent_min_from(f, a, b, x, fx, tol)
}

/// The golden-section fraction `(3 - sqrt 5)/2`.
const CG: f64 = 0.381_966_011_250_105;

/// [`brent_min`] started from a known point `x0` inside `[a, b]` with its value `f0` (e.g. the
/// best point of a grid, which the bracket surrounds): one evaluation fewer, and the first
/// parabolic steps start where the minimum is.
pub fn brent_min_from<F: FnMut(f64) -> f64>(
    mut f: F,
    mut a: f64,
    mut b: f64,
    x0: f64,
    f0: f64,
    tol: f64,
) -> (f64, f64) {
    let mut x = x0;
    let (mut w, mut v) = (x, x);
    let mut fx = f0;
    let (mut fw, mut fv) = (fx, fx);
    let (mut d, mut e): (f64, f64) = (0.0, 0.0);
    for _ in 0..60 {
        let xm = 0.5 * (a + b);
        let tol1 = tol * x.abs().max(1e-3) + 1e-12;
        let tol2 = 2.0 * tol1;
        if (x - xm).abs() <= tol2 - 0.5 * (b - a) {
            break;
        }
        let mut golden = true;
        if e.abs() > tol1 {
            let r = (x - w) * (fx - fv);
            let mut q = (x - v) * (fx - fw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            }
            q = q.abs();
            if p.abs() < (0.5 * q * e).abs() && p > q * (a - x) && p < q * (b - x) {
                e = d;
                d = p / q;
                let u = x + d;
                if u - a < tol2 || b - u < tol2 {
                    d = if xm >= x { tol1 } else { -tol1 };
                }
                golden = false;
            }
        }
        if golden {
            e = if x >= xm { a - x } else { b - x };
            d = CG * e;
        }
        let u = if d.abs() >= tol1 {
            x + d
        } else {
            x + if d >= 0.0 { tol1 } else { -tol1 }
        };
        let fu = f(u);
        if fu <= fx {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            v = w;
            fv = fw;
            w = x;
            fw = fx;
            x = u;
            fx = fu;
        } else {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if fu <= fw || w == x {
                v = w;
                fv = fw;
                w = u;
                fw = fu;
            } else if fu <= fv || v == x || v == w {
                v = u;
                fv = fu;
            }
        }
    }
    (x, fx)
}

/// Golden-section minimum of `f` on `[a, b]`.
pub fn golden_min<F: FnMut(f64) -> f64>(
    mut f: F,
    mut a: f64,
    mut b: f64,
    iters: usize,
) -> (f64, f64) {
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let mut fc = f(c);
    let mut fd = f(d);
    for _ in 0..iters {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    if fc < fd {
        (c, fc)
    } else {
        (d, fd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Started at a known point, Brent's method finds the same minimum as from the golden
    /// point (the vertex of a parabola plus a quartic, x = 1.3) in fewer evaluations.
    #[test]
    fn brent_from_a_known_point() {
        let f = |x: f64| (x - 1.3).powi(2) + 0.1 * (x - 1.3).powi(4) + 2.0;
        let mut n0 = 0;
        let (x0, v0) = brent_min(
            |x| {
                n0 += 1;
                f(x)
            },
            0.0,
            2.0,
            1e-10,
        );
        let mut n1 = 0;
        let (x1, v1) = brent_min_from(
            |x| {
                n1 += 1;
                f(x)
            },
            0.0,
            2.0,
            1.25,
            f(1.25),
            1e-10,
        );
        assert!(
            (x0 - 1.3).abs() < 1e-7 && (x1 - 1.3).abs() < 1e-7,
            "{x0} {x1}"
        );
        assert!((v0 - 2.0).abs() < 1e-15 && (v1 - 2.0).abs() < 1e-15);
        assert!(
            n1 < n0,
            "{n1} evaluations from the known point, {n0} from the golden one"
        );
    }

    #[test]
    fn both_find_a_smooth_minimum() {
        let f = |x: f64| (x - 0.7).powi(2) + 1.0;
        let (x, v) = brent_min(f, 0.0, 2.0, 1e-10);
        assert!((x - 0.7).abs() < 1e-7 && (v - 1.0).abs() < 1e-12);
        let (x, v) = golden_min(f, 0.0, 2.0, 60);
        assert!((x - 0.7).abs() < 1e-7 && (v - 1.0).abs() < 1e-12);
    }
}
