//! Small dense SQP for smooth constrained problems `min f(x) s.t. g_i(x) <= 0` with a few
//! variables: analytic gradients where the problem has them ([`Oracle::Analytic`]), central
//! differences otherwise; a Newton Hessian of the Lagrangian for the first iterations (second
//! differences of the values, or first differences of analytic gradients), damped BFGS after
//! them; QP steps solved by Clarabel inside a trust box, and an L1 merit line search. Points
//! where the functions are undefined (an unstable loop) return `None` and are rejected by the
//! line search.

use crate::numeric::qp::{Qp, QpOptions, Sparse};

/// `f` and the constraint values at a point, or `None` where undefined.
pub type Fg<'a> = dyn FnMut(&[f64]) -> Option<(f64, Vec<f64>)> + 'a;

/// `f`, the constraint values and their gradients at a point.
#[derive(Clone, Debug, PartialEq)]
pub struct WithGradients {
    pub f: f64,
    pub g: Vec<f64>,
    /// `df/dx`
    pub gf: Vec<f64>,
    /// `dg_i/dx`, one row per constraint
    pub gg: Vec<Vec<f64>>,
}

/// [`WithGradients`] at a point, or `None` where undefined.
pub type FgGrad<'a> = dyn FnMut(&[f64]) -> Option<WithGradients> + 'a;

/// How the SQP gets its derivatives.
pub enum Oracle<'a, 'b> {
    /// Values only: central differences with this step.
    Central(&'a mut Fg<'b>, f64),
    /// Values and exact gradients in one call.
    Analytic(&'a mut FgGrad<'b>),
}

/// Step of the first differences of analytic gradients that give the Newton Hessian.
const GRADIENT_DIFFERENCE_STEP: f64 = 1e-5;

/// The oracle with an evaluation count and, for analytic gradients, the last point's gradients
/// (the line search's accepted point is evaluated once).
struct Evaluator<'a, 'b> {
    oracle: Oracle<'a, 'b>,
    evals: usize,
    last: Option<(Vec<f64>, WithGradients)>,
}

impl Evaluator<'_, '_> {
    fn value(&mut self, x: &[f64]) -> Option<(f64, Vec<f64>)> {
        self.evals += 1;
        match &mut self.oracle {
            Oracle::Central(fg, _) => fg(x),
            Oracle::Analytic(fgd) => {
                let r = fgd(x)?;
                let v = (r.f, r.g.clone());
                self.last = Some((x.to_vec(), r));
                Some(v)
            }
        }
    }

    fn with_gradients(&mut self, x: &[f64]) -> Option<WithGradients> {
        if let Some((y, r)) = &self.last {
            if y == x {
                return Some(r.clone());
            }
        }
        self.value(x)?;
        self.last.as_ref().map(|(_, r)| r.clone())
    }

    /// The gradients at `x` (where `f` and `g` are the values) and the diagonal curvature of
    /// `f` (from the central differences; `None` with analytic gradients).
    fn gradients(
        &mut self,
        x: &[f64],
        f: f64,
        g: &[f64],
    ) -> (Vec<f64>, Vec<Vec<f64>>, Option<Vec<f64>>) {
        match self.oracle {
            Oracle::Central(_, h) => {
                let mut evals = 0;
                let mut call = |y: &[f64], e: &mut usize| {
                    *e += 1;
                    self.value(y)
                };
                let (gf, gg, curv) = fd_gradients(x, f, g, g.len(), h, &mut evals, &mut call);
                (gf, gg, Some(curv))
            }
            Oracle::Analytic(_) => match self.with_gradients(x) {
                Some(r) => (r.gf, r.gg, None),
                None => (vec![0.0; x.len()], vec![vec![0.0; x.len()]; g.len()], None),
            },
        }
    }

    /// The Hessian of the Lagrangian `f + z'g` at `x`, made positive definite: second
    /// differences of the values, or first differences of the analytic gradients (`n`
    /// evaluations), symmetrised.
    fn lagrangian_hessian(
        &mut self,
        x: &[f64],
        f: f64,
        g: &[f64],
        z: &[f64],
    ) -> Option<Vec<Vec<f64>>> {
        if matches!(self.oracle, Oracle::Central(..)) {
            let mut evals = 0;
            let mut call = |y: &[f64], e: &mut usize| {
                *e += 1;
                self.value(y)
            };
            return fd_lagrangian_hessian(x, f, g, z, &mut call, &mut evals);
        }
        let n = x.len();
        let lag = |r: &WithGradients| -> Vec<f64> {
            (0..n)
                .map(|j| r.gf[j] + z.iter().zip(&r.gg).map(|(zi, gi)| zi * gi[j]).sum::<f64>())
                .collect()
        };
        let l0 = lag(&self.with_gradients(x)?);
        let mut h = nalgebra::DMatrix::<f64>::zeros(n, n);
        for j in 0..n {
            let mut y = x.to_vec();
            y[j] += GRADIENT_DIFFERENCE_STEP;
            let lj = lag(&self.with_gradients(&y)?);
            for i in 0..n {
                h[(i, j)] = (lj[i] - l0[i]) / GRADIENT_DIFFERENCE_STEP;
            }
        }
        Some(positive_definite(&(0.5 * (&h + h.transpose()))))
    }

    /// The initial Hessian: the diagonal curvature of `f`, kept above `1e-2 |f|`.
    fn initial_hessian(&mut self, x: &[f64], f: f64, curv: Option<Vec<f64>>) -> Vec<Vec<f64>> {
        let n = x.len();
        let curv = curv.unwrap_or_else(|| {
            let zero = vec![0.0; self.last.as_ref().map_or(0, |(_, r)| r.g.len())];
            match self.lagrangian_hessian(x, f, &[], &zero) {
                Some(h) => (0..n).map(|i| h[i][i]).collect(),
                None => vec![0.0; n],
            }
        });
        let scale = f.abs().max(1e-6);
        (0..n)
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
            .collect()
    }
}

/// `h` with its eigenvalues clipped to at least `1e-6` of the largest magnitude.
fn positive_definite(h: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    let n = h.nrows();
    let eig = h.clone().symmetric_eigen();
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
    (0..n)
        .map(|i| (0..n).map(|j| hp[(i, j)]).collect())
        .collect()
}

/// Iterations that use the finite-difference Hessian of the Lagrangian; BFGS after them. (One
/// with analytic gradients would save three evaluations a run, but leads the AMIGO plant
/// `exp(-s)/(1 + 0.02 s)` into a worse local optimum, ISE 1.4365 against 1.3118.)
const NEWTON_ITERS: usize = 2;

/// A feasible point whose QP step is shorter than this (in every variable) is a KKT point to
/// the precision of the functions: the model's step is the Newton correction to the optimum.
const STOP_STEP: f64 = 1e-6;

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
    Some(positive_definite(&h))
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

/// Run SQP from `x0` (which must be defined) with central-difference gradients of step `h`.
pub fn sqp(fg: &mut Fg<'_>, x0: &[f64], h: f64, max_iter: usize) -> Option<SqpResult> {
    sqp_with(Oracle::Central(fg, h), x0, max_iter, None)
}

/// An iterate within this distance (max norm) of the `join` point of [`sqp_with`] has joined
/// its basin.
const JOIN_DISTANCE: f64 = 1e-2;

/// Run SQP from `x0` (which must be defined) with the derivatives of `oracle`. With `join` (an
/// optimum already found from another start), the run stops, unconverged, as soon as an
/// iterate comes within [`JOIN_DISTANCE`] of it: a second start that runs into the same basin
/// has nothing more to find.
pub fn sqp_with(
    oracle: Oracle<'_, '_>,
    x0: &[f64],
    max_iter: usize,
    join: Option<&[f64]>,
) -> Option<SqpResult> {
    let n = x0.len();
    let mut ev = Evaluator {
        oracle,
        evals: 0,
        last: None,
    };
    let (mut f, mut g) = ev.value(x0)?;
    let m = g.len();
    let mut x = x0.to_vec();
    let (mut gf, mut gg, curv) = ev.gradients(&x, f, &g);
    let mut bm = ev.initial_hessian(&x, f, curv);
    let scale = f.abs().max(1e-6);
    let mut nu: f64 = 10.0 * scale;
    let mut delta = 0.5;
    let mut iters = 0;
    let mut stopped = false;
    let mut qp = None;
    for _ in 0..max_iter {
        iters += 1;
        let Some(step) = qp_step(&mut qp, &bm, &gf, &gg, &g, delta) else {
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
        if dn < STOP_STEP && (dn < 1e-10 || max_viol(&g) <= 1e-10) {
            stopped = true;
            break;
        }
        nu = nu.max(1.5 * z.iter().copied().fold(0.0, f64::max));
        let merit_at = |f: f64, g: &[f64]| merit(nu, f, g);
        let phi0 = merit_at(f, &g);
        let dphi = gf.iter().zip(&d).map(|(a, b)| a * b).sum::<f64>()
            - nu * g.iter().map(|v| v.max(0.0)).sum::<f64>();
        let (accepted, alpha) = accept_step(&mut ev, &x, &d, &z, &gg, nu, phi0, dphi);
        let Some((xn, fnew, gnew)) = accepted else {
            delta *= 0.3;
            if delta < 1e-9 {
                stopped = true;
                break;
            }
            continue;
        };
        let joined = join.is_some_and(|y| {
            y.iter()
                .zip(&xn)
                .all(|(a, b)| (a - b).abs() <= JOIN_DISTANCE)
        });
        if joined {
            (x, f, g) = (xn, fnew, gnew);
            break;
        }
        if alpha == 1.0 && dn >= 0.99 * delta {
            delta = (delta * 2.0).min(4.0);
        }
        let (gfn, ggn, _) = ev.gradients(&xn, fnew, &gnew);
        // Newton curvature of the Lagrangian where it can be had; damped BFGS otherwise
        let exact = if iters <= NEWTON_ITERS {
            ev.lagrangian_hessian(&xn, fnew, &gnew, &z)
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
        evaluations: ev.evals,
        converged: stopped,
    })
}

/// The L1 merit function `f + nu sum max(g_i, 0)`.
fn merit(nu: f64, f: f64, g: &[f64]) -> f64 {
    f + nu * g.iter().map(|v| v.max(0.0)).sum::<f64>()
}

/// The QP subproblem `min 1/2 d'Bd + gf'd  s.t. gg d <= -g, |d_j| <= delta`, on one
/// [`Qp`] per SQP run whose data are overwritten at every step (its KKT-verified active-set
/// shortcut, warm from the last step's active set, answers most steps; Clarabel the rest): the
/// step and the constraints' multipliers; `Some(None)` when it has no solution (the linearised
/// constraints are inconsistent inside the box), `None` when the solver cannot be set up.
#[allow(clippy::type_complexity)]
fn qp_step(
    qp: &mut Option<Qp>,
    bm: &[Vec<f64>],
    gf: &[f64],
    gg: &[Vec<f64>],
    g: &[f64],
    delta: f64,
) -> Option<Option<(Vec<f64>, Vec<f64>)>> {
    let (n, m) = (gf.len(), g.len());
    let pm = nalgebra::DMatrix::from_fn(n, n, |i, j| bm[i][j]);
    let am = nalgebra::DMatrix::from_fn(m + 2 * n, n, |r, j| {
        if r < m {
            gg[r][j]
        } else if (r - m) / 2 == j {
            if (r - m) % 2 == 0 {
                1.0
            } else {
                -1.0
            }
        } else {
            0.0
        }
    });
    let b: Vec<f64> = g
        .iter()
        .map(|v| -v)
        .chain((0..2 * n).map(|_| delta))
        .collect();
    match qp.as_mut() {
        None => {
            let opts = QpOptions {
                tol: 1e-8,
                ..QpOptions::default()
            };
            *qp = Some(
                Qp::new(
                    Sparse::dense_upper(&pm),
                    gf.to_vec(),
                    Sparse::dense(&am),
                    b,
                    0,
                    &opts,
                )
                .ok()?,
            );
        }
        Some(q) => {
            let pv = q.p_pattern().values_from(&pm);
            let av = q.a_pattern().values_from(&am);
            q.update_p(&pv).ok()?;
            q.update_a(&av).ok()?;
            q.update_q(gf).ok()?;
            q.update_b(&b).ok()?;
        }
    }
    let sol = qp.as_mut()?.solve();
    Some((!sol.fallback).then(|| (sol.x, sol.z[..m].to_vec())))
}

/// A point along the step `d` from `x` that decreases the merit function (Armijo, `1e-4`): the
/// full step, then a second-order correction onto the curved active constraints (the remedy for
/// the Maratos effect), then up to ten halvings; the point with its `f` and `g`, and the step
/// length.
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
fn accept_step(
    ev: &mut Evaluator<'_, '_>,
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
    if let Some((ft, gt)) = ev.value(&xfull) {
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
                    if let Some((fs, gs)) = ev.value(&xs) {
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
        if let Some((ft, gt)) = ev.value(&xt) {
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
    fn hs35_values(x: &[f64]) -> (f64, Vec<f64>) {
        let f = 9.0 - 8.0 * x[0] - 6.0 * x[1] - 4.0 * x[2]
            + 2.0 * x[0] * x[0]
            + 2.0 * x[1] * x[1]
            + x[2] * x[2]
            + 2.0 * x[0] * x[1]
            + 2.0 * x[0] * x[2];
        (f, vec![x[0] + x[1] + 2.0 * x[2] - 3.0, -x[0], -x[1], -x[2]])
    }

    /// Hock-Schittkowski 35 with exact gradients (the analytic oracle): the same optimum 1/9 at
    /// (4/3, 7/9, 4/9); and a run given that optimum as `join` stops, unconverged, within
    /// `JOIN_DISTANCE` of it, an iteration earlier.
    #[test]
    fn hs35_analytic_and_join() {
        let mut fgd = |x: &[f64]| {
            let (f, g) = hs35_values(x);
            Some(WithGradients {
                f,
                g,
                gf: vec![
                    -8.0 + 4.0 * x[0] + 2.0 * x[1] + 2.0 * x[2],
                    -6.0 + 4.0 * x[1] + 2.0 * x[0],
                    -4.0 + 2.0 * x[2] + 2.0 * x[0],
                ],
                gg: vec![
                    vec![1.0, 1.0, 2.0],
                    vec![-1.0, 0.0, 0.0],
                    vec![0.0, -1.0, 0.0],
                    vec![0.0, 0.0, -1.0],
                ],
            })
        };
        let r = sqp_with(Oracle::Analytic(&mut fgd), &[0.5, 0.5, 0.5], 50, None).unwrap();
        assert!(r.converged && (r.f - 1.0 / 9.0).abs() < 1e-10, "{r:?}");
        let opt = [4.0 / 3.0, 7.0 / 9.0, 4.0 / 9.0];
        assert!(
            r.x.iter().zip(&opt).all(|(a, b)| (a - b).abs() < 1e-7),
            "{r:?}"
        );
        let j = sqp_with(Oracle::Analytic(&mut fgd), &[0.5, 0.5, 0.5], 50, Some(&opt)).unwrap();
        assert!(
            !j.converged && j.iterations < r.iterations,
            "{j:?} vs {r:?}"
        );
        assert!(j
            .x
            .iter()
            .zip(&opt)
            .all(|(a, b)| (a - b).abs() <= JOIN_DISTANCE));
    }

    #[test]
    /// Hock-Schittkowski 35 with central differences: the optimum 1/9 at (4/3, 7/9, 4/9).
    fn hs35() {
        let mut fg = |x: &[f64]| Some(hs35_values(x));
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
