//! Small dense SQP for smooth constrained problems `min f(x) s.t. g_i(x) <= 0` with a few
//! variables: central-difference gradients, a damped BFGS Hessian, QP steps solved by Clarabel
//! inside a trust box, and an L1 merit line search. Points where the functions are undefined (an
//! unstable loop) return `None` and are rejected by the line search.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};

/// `f` and the constraint values at a point, or `None` where undefined.
pub type Fg<'a> = dyn FnMut(&[f64]) -> Option<(f64, Vec<f64>)> + 'a;

/// Iterations that use the finite-difference Hessian of the Lagrangian; BFGS after them.
const NEWTON_ITERS: usize = 2;

/// Result of the SQP iterations.
#[derive(Clone, Debug)]
pub struct SqpResult {
    pub x: Vec<f64>,
    pub f: f64,
    pub g: Vec<f64>,
    pub iterations: usize,
    pub evaluations: usize,
    /// The iterations stopped by a convergence or stall test, not by `max_iter`.
    pub converged: bool,
}

fn max_viol(g: &[f64]) -> f64 {
    g.iter().copied().fold(0.0, |a, b| a.max(b))
}

/// Finite-difference Hessian of the Lagrangian `f + z'g` at `x` (forward second differences,
/// `n + n(n+1)/2` evaluations), made positive definite by clipping its eigenvalues.
fn fd_lagrangian_hessian(
    x: &[f64],
    f: f64,
    g: &[f64],
    z: &[f64],
    call: &mut dyn FnMut(&[f64], &mut usize) -> Option<(f64, Vec<f64>)>,
    evals: &mut usize,
) -> Option<Vec<Vec<f64>>> {
    let n = x.len();
    let hh = 1e-4;
    let lag = |f: f64, g: &[f64]| f + z.iter().zip(g).map(|(a, b)| a * b).sum::<f64>();
    let l0 = lag(f, g);
    let shift = |idx: &[usize]| {
        let mut y = x.to_vec();
        for &i in idx {
            y[i] += hh;
        }
        y
    };
    let mut li = vec![0.0; n];
    for i in 0..n {
        let (fi, gi) = call(&shift(&[i]), evals)?;
        li[i] = lag(fi, &gi);
    }
    let mut h = nalgebra::DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        for j in i..n {
            let (fij, gij) = call(&shift(&[i, j]), evals)?;
            let v = (lag(fij, &gij) - li[i] - li[j] + l0) / (hh * hh);
            h[(i, j)] = v;
            h[(j, i)] = v;
        }
    }
    let eig = h.symmetric_eigen();
    let top = eig
        .eigenvalues
        .iter()
        .map(|v| v.abs())
        .fold(0.0, f64::max)
        .max(1e-12);
    let clipped = eig.eigenvalues.map(|v| v.max(1e-6 * top));
    let hp = &eig.eigenvectors
        * nalgebra::DMatrix::from_diagonal(&clipped)
        * eig.eigenvectors.transpose();
    Some(
        (0..n)
            .map(|i| (0..n).map(|j| hp[(i, j)]).collect())
            .collect(),
    )
}

/// The gradients the SQP steps use: central differences with step `h` of `f` and of the first
/// `m` constraints at `x` (where `f` and `g` are their values), one-sided where a side is
/// undefined, and the diagonal curvature `d2f/dx_j^2` (zero where a side is undefined).
pub fn fd_gradients(
    x: &[f64],
    f: f64,
    g: &[f64],
    m: usize,
    h: f64,
    evals: &mut usize,
    call: &mut dyn FnMut(&[f64], &mut usize) -> Option<(f64, Vec<f64>)>,
) -> (Vec<f64>, Vec<Vec<f64>>, Vec<f64>) {
    let n = x.len();
    let mut gf = vec![0.0; n];
    let mut gg = vec![vec![0.0; n]; m];
    let mut curv = vec![0.0; n];
    for j in 0..n {
        let mut xp = x.to_vec();
        xp[j] += h;
        let mut xm = x.to_vec();
        xm[j] -= h;
        let p = call(&xp, evals);
        let q = call(&xm, evals);
        match (p, q) {
            (Some((fp, gp)), Some((fm, gm))) => {
                gf[j] = (fp - fm) / (2.0 * h);
                curv[j] = (fp - 2.0 * f + fm) / (h * h);
                for i in 0..m {
                    gg[i][j] = (gp[i] - gm[i]) / (2.0 * h);
                }
            }
            (Some((fp, gp)), None) => {
                gf[j] = (fp - f) / h;
                for i in 0..m {
                    gg[i][j] = (gp[i] - g[i]) / h;
                }
            }
            (None, Some((fm, gm))) => {
                gf[j] = (f - fm) / h;
                for i in 0..m {
                    gg[i][j] = (g[i] - gm[i]) / h;
                }
            }
            (None, None) => {}
        }
    }
    (gf, gg, curv)
}

/// Run SQP from `x0` (which must be defined). `h` is the finite-difference step.
pub fn sqp(fg: &mut Fg<'_>, x0: &[f64], h: f64, max_iter: usize) -> Option<SqpResult> {
    let n = x0.len();
    let mut evals = 0usize;
    let mut call = |x: &[f64], evals: &mut usize| {
        *evals += 1;
        fg(x)
    };
    let (mut f, mut g) = call(x0, &mut evals)?;
    let m = g.len();
    let mut x = x0.to_vec();
    // gradients by central differences (one-sided where a side is undefined)
    let grads = |x: &[f64],
                 f: f64,
                 g: &[f64],
                 evals: &mut usize,
                 call: &mut dyn FnMut(&[f64], &mut usize) -> Option<(f64, Vec<f64>)>|
     -> (Vec<f64>, Vec<Vec<f64>>, Vec<f64>) {
        fd_gradients(x, f, g, m, h, evals, call)
    };
    let (mut gf, mut gg, curv) = grads(&x, f, &g, &mut evals, &mut call);
    // initial Hessian: the diagonal curvature, kept positive
    let scale = f.abs().max(1e-6);
    let mut bm: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    if i == j {
                        curv[i].max(1e-2 * scale)
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect();
    let mut nu: f64 = 10.0 * scale;
    let mut delta = 0.5;
    let mut iters = 0;
    let mut stopped = false;
    for _ in 0..max_iter {
        iters += 1;
        let Some(step) = qp_step(&bm, &gf, &gg, &g, delta) else {
            return None;
        };
        let Some((d, z)) = step else {
            // linearised constraints inconsistent inside the box: shrink and retry
            delta *= 0.25;
            if delta < 1e-10 {
                stopped = true;
                break;
            }
            continue;
        };
        let dn = d.iter().map(|v| v.abs()).fold(0.0, f64::max);
        if dn < 1e-10 {
            stopped = true;
            break;
        }
        nu = nu.max(1.5 * z.iter().copied().fold(0.0, f64::max));
        let merit_at = |f: f64, g: &[f64]| merit(nu, f, g);
        let phi0 = merit_at(f, &g);
        let dphi = gf.iter().zip(&d).map(|(a, b)| a * b).sum::<f64>()
            - nu * g.iter().map(|v| v.max(0.0)).sum::<f64>();
        let (accepted, alpha) = accept_step(&mut call, &mut evals, &x, &d, &z, &gg, nu, phi0, dphi);
        let Some((xn, fnew, gnew)) = accepted else {
            delta *= 0.3;
            if delta < 1e-9 {
                stopped = true;
                break;
            }
            continue;
        };
        if alpha == 1.0 && dn >= 0.99 * delta {
            delta = (delta * 2.0).min(4.0);
        }
        let (gfn, ggn, _) = grads(&xn, fnew, &gnew, &mut evals, &mut call);
        // Newton curvature of the Lagrangian where it can be had; damped BFGS otherwise
        let exact = if iters <= NEWTON_ITERS {
            fd_lagrangian_hessian(&xn, fnew, &gnew, &z, &mut call, &mut evals)
        } else {
            None
        };
        // damped BFGS on the Lagrangian gradient
        let s: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
        let lag = |gf: &[f64], gg: &[Vec<f64>]| -> Vec<f64> {
            (0..n)
                .map(|j| gf[j] + (0..m).map(|i| z[i] * gg[i][j]).sum::<f64>())
                .collect()
        };
        let l1 = lag(&gfn, &ggn);
        let l0 = lag(&gf, &gg);
        let y: Vec<f64> = l1.iter().zip(&l0).map(|(a, b)| a - b).collect();
        if let Some(hx) = exact {
            bm = hx;
        } else {
            damped_bfgs(&mut bm, &s, y);
        }
        let small_change = (phi0 - merit_at(fnew, &gnew)).abs() <= 1e-13 * phi0.abs().max(1e-300);
        x = xn;
        f = fnew;
        g = gnew;
        gf = gfn;
        gg = ggn;
        if small_change && max_viol(&g) <= 1e-10 {
            stopped = true;
            break;
        }
    }
    Some(SqpResult {
        x,
        f,
        g,
        iterations: iters,
        evaluations: evals,
        converged: stopped,
    })
}

/// The L1 merit function `f + nu sum max(g_i, 0)`.
fn merit(nu: f64, f: f64, g: &[f64]) -> f64 {
    f + nu * g.iter().map(|v| v.max(0.0)).sum::<f64>()
}

/// The QP subproblem `min 1/2 d'Bd + gf'd  s.t. gg d <= -g, |d_j| <= delta` (Clarabel): the
/// step and the constraints' multipliers; `Some(None)` when it has no solution (the linearised
/// constraints are inconsistent inside the box), `None` when the solver cannot be set up.
#[allow(clippy::type_complexity)]
fn qp_step(
    bm: &[Vec<f64>],
    gf: &[f64],
    gg: &[Vec<f64>],
    g: &[f64],
    delta: f64,
) -> Option<Option<(Vec<f64>, Vec<f64>)>> {
    let (n, m) = (gf.len(), g.len());
    let p_upper: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n)
                .map(|j| if j >= i { bm[i][j] } else { 0.0 })
                .collect()
        })
        .collect();
    let pm = CscMatrix::from(&p_upper);
    let mut rows: Vec<Vec<f64>> = gg.to_vec();
    let mut b: Vec<f64> = g.iter().map(|v| -v).collect();
    for j in 0..n {
        let mut r = vec![0.0; n];
        r[j] = 1.0;
        rows.push(r.clone());
        b.push(delta);
        r[j] = -1.0;
        rows.push(r);
        b.push(delta);
    }
    let am = CscMatrix::from(&rows);
    let cones = [NonnegativeConeT(m + 2 * n)];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .ok()?;
    let mut solver = DefaultSolver::new(&pm, gf, &am, &b, &cones, settings).ok()?;
    solver.solve();
    Some(match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            Some((solver.solution.x.clone(), solver.solution.z[..m].to_vec()))
        }
        _ => None,
    })
}

/// A point along the step `d` from `x` that decreases the merit function (Armijo, `1e-4`): the
/// full step, then a second-order correction onto the curved active constraints (the remedy for
/// the Maratos effect), then up to ten halvings; the point with its `f` and `g`, and the step
/// length.
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn accept_step(
    call: &mut dyn FnMut(&[f64], &mut usize) -> Option<(f64, Vec<f64>)>,
    evals: &mut usize,
    x: &[f64],
    d: &[f64],
    z: &[f64],
    gg: &[Vec<f64>],
    nu: f64,
    phi0: f64,
    dphi: f64,
) -> (Option<(Vec<f64>, f64, Vec<f64>)>, f64) {
    let (n, m) = (x.len(), z.len());
    let mut alpha = 1.0;
    let mut accepted = None;
    let xfull: Vec<f64> = x.iter().zip(d).map(|(a, b)| a + b).collect();
    if let Some((ft, gt)) = call(&xfull, evals) {
        if merit(nu, ft, &gt) <= phi0 + 1e-4 * dphi.min(0.0) {
            accepted = Some((xfull, ft, gt));
        } else {
            let act: Vec<usize> = (0..m).filter(|&i| z[i] > 1e-9 || gt[i] > 0.0).collect();
            if !act.is_empty() {
                let k = act.len();
                let am = nalgebra::DMatrix::from_fn(k, n, |r, c| gg[act[r]][c]);
                let rv = nalgebra::DVector::from_fn(k, |r, _| gt[act[r]]);
                let aat = &am * am.transpose();
                if let Some(sol) = aat.lu().solve(&rv) {
                    let corr = am.transpose() * sol;
                    let xs: Vec<f64> = xfull.iter().enumerate().map(|(j, v)| v - corr[j]).collect();
                    if let Some((fs, gs)) = call(&xs, evals) {
                        if merit(nu, fs, &gs) <= phi0 + 1e-4 * dphi.min(0.0) {
                            accepted = Some((xs, fs, gs));
                        }
                    }
                }
            }
        }
    }
    for _ in 0..10 {
        if accepted.is_some() {
            break;
        }
        alpha *= 0.5;
        let xt: Vec<f64> = x.iter().zip(d).map(|(a, b)| a + alpha * b).collect();
        if let Some((ft, gt)) = call(&xt, evals) {
            if merit(nu, ft, &gt) <= phi0 + 1e-4 * alpha * dphi.min(0.0) {
                accepted = Some((xt, ft, gt));
            }
        }
    }
    (accepted, alpha)
}

/// Damped BFGS update of `bm` with the step `s` and the change `y` of the Lagrangian's gradient
/// (Powell's damping keeps `s'y >= 0.2 s'Bs`, so `bm` stays positive definite).
fn damped_bfgs(bm: &mut [Vec<f64>], s: &[f64], mut y: Vec<f64>) {
    let n = s.len();
    let bs: Vec<f64> = (0..n)
        .map(|i| (0..n).map(|j| bm[i][j] * s[j]).sum())
        .collect();
    let sbs: f64 = s.iter().zip(&bs).map(|(a, b)| a * b).sum();
    let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
    if sbs > 1e-300 {
        if sy < 0.2 * sbs {
            let th = 0.8 * sbs / (sbs - sy);
            for i in 0..n {
                y[i] = th * y[i] + (1.0 - th) * bs[i];
            }
        }
        let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
        if sy > 1e-300 {
            for i in 0..n {
                for j in 0..n {
                    bm[i][j] += y[i] * y[j] / sy - bs[i] * bs[j] / sbs;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Hock-Schittkowski problem 35 (a QP): min 9 - 8x1 - 6x2 - 4x3 + 2x1^2 + 2x2^2 + x3^2 + 2x1x2
    /// + 2x1x3 s.t. x1 + x2 + 2x3 <= 3, x >= 0: optimum 1/9 at (4/3, 7/9, 4/9).
    #[test]
    fn hs35() {
        let mut fg = |x: &[f64]| {
            let f = 9.0 - 8.0 * x[0] - 6.0 * x[1] - 4.0 * x[2]
                + 2.0 * x[0] * x[0]
                + 2.0 * x[1] * x[1]
                + x[2] * x[2]
                + 2.0 * x[0] * x[1]
                + 2.0 * x[0] * x[2];
            Some((f, vec![x[0] + x[1] + 2.0 * x[2] - 3.0, -x[0], -x[1], -x[2]]))
        };
        let r = sqp(&mut fg, &[0.5, 0.5, 0.5], 1e-6, 50).unwrap();
        assert!((r.f - 1.0 / 9.0).abs() < 1e-8, "{r:?}");
        assert!(
            (r.x[0] - 4.0 / 3.0).abs() < 1e-6
                && (r.x[1] - 7.0 / 9.0).abs() < 1e-6
                && (r.x[2] - 4.0 / 9.0).abs() < 1e-6
        );
    }

    /// A nonlinear constraint: min x + y on the unit disc: (-1/sqrt2, -1/sqrt2).
    #[test]
    fn disc() {
        let mut fg = |x: &[f64]| Some((x[0] + x[1], vec![x[0] * x[0] + x[1] * x[1] - 1.0]));
        let r = sqp(&mut fg, &[0.1, 0.2], 1e-7, 60).unwrap();
        assert!((r.f + 2f64.sqrt()).abs() < 1e-7, "{r:?}");
    }
}
