//! The equilibrium manifold `{(x, u): f(x, u) = 0}` (METHODS 17.1), every steady state for a given
//! input, and the operating-point facts that `loopstudio process` reports.
//!
//! The manifold is traced by pseudo-arclength continuation on `z = (x, u)`: `f(z) = 0` is `n`
//! equations in `n + 1` unknowns, a curve. At each point the unit tangent `t` is the null vector of
//! the `n x (n + 1)` Jacobian `[A B]` (exact Jacobians), oriented by the previous tangent (`t .
//! t_prev > 0`); the predictor `z + ds t` is corrected by Newton on `[f(z); t . (z - z_pred)] = 0`,
//! which is regular at turning points in `u` and in the output alike. The step `ds` is halved when
//! Newton fails, jumps (a correction over `ds/2`), turns the tangent by more than ~8 degrees or
//! moves the output by more than 1.5 grid steps `(to - from)/n`, and grows by 1.5 after a fast
//! convergence, bounded so that the points are about a grid step apart in the output or closer (at
//! most 1.5 steps). The trace starts at the equilibrium with the output of the initial guess
//! (clamped to `[from, to]`; else `from`, the middle or `to`, else the steady state for `u = 0`
//! from the initial guess), runs in both directions and stops where the output leaves `[from, to]`
//! (the crossing solved for exactly), when the curve closes on itself (an isola: the last point
//! repeats the first) or after `50 n + 1000` steps.
//!
//! Turning points are where the `u` component of the tangent changes sign between two points,
//! refined by the Illinois method along the chord to `|t_u| <= 1e-14` (the extremum of `u` along
//! the arc), and inserted into the points. `points` are in arc order from the end with the lower
//! output to the one with the higher, so ascending in the output whenever the output is monotone
//! along the arc (a manifold that folds back in the output is traced through the fold and keeps the
//! arc order). Between consecutive points `u` is then monotone, so the steady states for a given
//! `u` are the sign changes of `u_e - u` between consecutive points, each located on the arc
//! (Illinois along the chord) and refined by Newton on `f(x, u) = 0`.

use super::{jacobians, linearize, steady_state, Process, ProcessError, SteadyState};
use crate::model::UnstableType;
use nalgebra::{DMatrix, DVector};

/// A point of the equilibrium manifold.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ManifoldPoint {
    pub y: f64,
    pub u: f64,
    pub x: Vec<f64>,
    pub stable: bool,
}

/// The manifold where the output is in `[from, to]`, with its turning points in `u`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Manifold {
    /// In arc order: ascending in `y` when `y` is monotone along the arc; the turning points
    /// included; a closed curve ends on its first point.
    pub points: Vec<ManifoldPoint>,
    /// `(y, u)` where `u` is extremal along the arc (`du/ds = 0`), in arc order.
    pub turning_points: Vec<(f64, f64)>,
}

/// The equilibrium at output `sigma`, Newton from `(x, u)`.
pub fn equilibrium_at(
    p: &dyn Process,
    sigma: f64,
    x0: &[f64],
    u0: f64,
) -> Result<(Vec<f64>, f64), ProcessError> {
    let n = p.states();
    let mut z = DVector::<f64>::zeros(n + 1);
    z.rows_mut(0, n).copy_from_slice(x0);
    z[n] = u0;
    let resid = |z: &DVector<f64>| -> DVector<f64> {
        let mut f = vec![0.0; n];
        p.rhs(&z.as_slice()[..n], z[n], &mut f);
        let mut r = DVector::<f64>::zeros(n + 1);
        r.rows_mut(0, n).copy_from_slice(&f);
        r[n] = p.output(&z.as_slice()[..n]) - sigma;
        r
    };
    let mut r = resid(&z);
    for _ in 0..60 {
        let scale = 1.0 + z.norm();
        if r.norm() <= 1e-13 * scale {
            return Ok((z.as_slice()[..n].to_vec(), z[n]));
        }
        let (a, b) = jacobians(p, &z.as_slice()[..n], z[n]);
        let c = p.output_gradient(&z.as_slice()[..n]);
        let mut j = DMatrix::<f64>::zeros(n + 1, n + 1);
        j.view_mut((0, 0), (n, n)).copy_from(&a);
        for i in 0..n {
            j[(i, n)] = b[i];
            j[(n, i)] = c[i];
        }
        let Some(dz) = j.lu().solve(&(-&r)) else {
            return Err(ProcessError::SingularJacobian {
                x: z.as_slice()[..n].to_vec(),
            });
        };
        let mut step = 1.0;
        let mut ok = false;
        for _ in 0..30 {
            let zt = &z + &dz * step;
            let rt = resid(&zt);
            if rt.norm().is_finite() && rt.norm() < r.norm() {
                z = zt;
                r = rt;
                ok = true;
                break;
            }
            step *= 0.5;
        }
        if !ok {
            break;
        }
    }
    if r.norm() <= 1e-9 * (1.0 + z.norm()) {
        return Ok((z.as_slice()[..n].to_vec(), z[n]));
    }
    Err(ProcessError::NoSteadyState {
        u: z[n],
        x0: x0.to_vec(),
        reason: format!("no equilibrium with output {sigma} near the previous point"),
    })
}

fn is_stable(p: &dyn Process, x: &[f64], u: f64) -> bool {
    let (a, _) = jacobians(p, x, u);
    a.complex_eigenvalues().iter().all(|z| z.re < 0.0)
}

type Z = DVector<f64>;

fn pack(x: &[f64], u: f64) -> Z {
    let mut z = Z::zeros(x.len() + 1);
    z.rows_mut(0, x.len()).copy_from_slice(x);
    z[x.len()] = u;
    z
}

/// `f(x, u)` at `z = (x, u)`.
fn residual(p: &dyn Process, z: &Z) -> Z {
    let n = p.states();
    let mut f = vec![0.0; n];
    p.rhs(&z.as_slice()[..n], z[n], &mut f);
    Z::from_vec(f)
}

/// `[[A B]; e^T]`, the Jacobian of `f` bordered by the row `e`.
fn bordered(p: &dyn Process, z: &Z, e: &Z) -> DMatrix<f64> {
    let n = p.states();
    let (a, b) = jacobians(p, &z.as_slice()[..n], z[n]);
    let mut j = DMatrix::<f64>::zeros(n + 1, n + 1);
    j.view_mut((0, 0), (n, n)).copy_from(&a);
    for i in 0..n {
        j[(i, n)] = b[i];
    }
    for k in 0..=n {
        j[(n, k)] = e[k];
    }
    j
}

/// The unit null vector of `[A B]` at `z` with `t . e > 0`, and `1/|t . e|` (large when `e`
/// is nearly orthogonal to the tangent).
fn tangent_raw(p: &dyn Process, z: &Z, e: &Z) -> Option<(Z, f64)> {
    let n = p.states();
    let mut rhs = Z::zeros(n + 1);
    rhs[n] = 1.0;
    let v = bordered(p, z, e).lu().solve(&rhs)?;
    let norm = v.norm();
    (norm.is_finite() && norm > 0.0).then(|| (v / norm, norm))
}

fn tangent(p: &dyn Process, z: &Z, e: &Z) -> Option<Z> {
    tangent_raw(p, z, e).map(|(t, _)| t)
}

/// Newton on `[f(z); e . (z - zp)] = 0` from `guess`: the point of the manifold on the
/// hyperplane through `zp` normal to the unit vector `e`, with the iterations it took.
fn correct(p: &dyn Process, zp: &Z, e: &Z, guess: &Z) -> Option<(Z, usize)> {
    let n = p.states();
    let mut z = guess.clone();
    for it in 0..15 {
        let f = residual(p, &z);
        let g = e.dot(&(&z - zp));
        let scale = 1.0 + z.norm();
        if !f.norm().is_finite() {
            return None;
        }
        if f.norm() <= 1e-13 * scale && g.abs() <= 1e-13 * scale {
            return Some((z, it));
        }
        let mut r = Z::zeros(n + 1);
        r.rows_mut(0, n).copy_from(&f);
        r[n] = g;
        let dz = bordered(p, &z, e).lu().solve(&(-r))?;
        z += &dz;
        if !z.iter().all(|v| v.is_finite()) {
            return None;
        }
        if dz.norm() <= 1e-15 * scale {
            // stagnated at round-off
            let ok = residual(p, &z).norm() <= 1e-9 * (1.0 + z.norm());
            return ok.then_some((z, it + 1));
        }
    }
    let ok = residual(p, &z).norm() <= 1e-9 * (1.0 + z.norm());
    ok.then_some((z, 15))
}

/// A root of `g` on the arc between the consecutive points `za` and `zb` (`g(za) = ga`,
/// `g(zb) = gb` of opposite signs): the Illinois method on the position `s` of the hyperplane
/// `e . (z - za) = s |zb - za|` along the chord `e`; `g` gets the point and `e`.
fn refine_on_segment(
    p: &dyn Process,
    za: &Z,
    zb: &Z,
    ga: f64,
    gb: f64,
    gtol: f64,
    g: &dyn Fn(&Z, &Z) -> Option<f64>,
) -> Option<Z> {
    let d = zb - za;
    let l = d.norm();
    if !(l > 0.0) {
        return None;
    }
    let e = &d / l;
    let at = |s: f64| -> Option<Z> {
        let zp = za + &d * s;
        correct(p, &zp, &e, &zp).map(|r| r.0)
    };
    let (mut a, mut fa, mut b, mut fb) = (0.0f64, ga, 1.0f64, gb);
    let mut last = None;
    for _ in 0..200 {
        let mut s = (a * fb - b * fa) / (fb - fa);
        if !(s > a.min(b) && s < a.max(b)) {
            s = 0.5 * (a + b);
        }
        let z = at(s)?;
        let fs = g(&z, &e)?;
        if fs.abs() <= gtol || (b - a).abs() <= 1e-15 {
            return Some(z);
        }
        if fs * fb < 0.0 {
            a = b;
            fa = fb;
        } else {
            fa *= 0.5;
        }
        b = s;
        fb = fs;
        last = Some(z);
    }
    last
}

/// The output's rate along the tangent, `C t_x`.
fn output_rate(p: &dyn Process, z: &Z, t: &Z) -> f64 {
    let n = p.states();
    let c = p.output_gradient(&z.as_slice()[..n]);
    (0..n).map(|i| c[i] * t[i]).sum()
}

/// The tangent at the start, from the best-conditioned of the bordering rows `u`, the output
/// gradient and the coordinate axes, oriented so that the output increases (else `u`).
fn initial_tangent(p: &dyn Process, z0: &Z) -> Result<Z, ProcessError> {
    let n = p.states();
    let mut rows = Vec::new();
    let mut eu = Z::zeros(n + 1);
    eu[n] = 1.0;
    rows.push(eu);
    let c = p.output_gradient(&z0.as_slice()[..n]);
    let mut ey = Z::zeros(n + 1);
    ey.rows_mut(0, n).copy_from_slice(&c);
    if ey.norm() > 0.0 && ey.norm().is_finite() {
        rows.push(ey.normalize());
    }
    for i in 0..n {
        let mut e = Z::zeros(n + 1);
        e[i] = 1.0;
        rows.push(e);
    }
    let best = rows
        .iter()
        .filter_map(|e| tangent_raw(p, z0, e))
        .min_by(|a, b| a.1.total_cmp(&b.1));
    let singular = || ProcessError::SingularJacobian {
        x: z0.as_slice()[..n].to_vec(),
    };
    let (t, _) = best.ok_or_else(singular)?;
    // once more against itself, well conditioned
    let mut t = tangent(p, z0, &t).ok_or_else(singular)?;
    let ty = output_rate(p, z0, &t);
    if ty < 0.0 || (ty == 0.0 && t[n] < 0.0) {
        t = -t;
    }
    Ok(t)
}

/// The equilibrium the trace starts from.
fn start_point(p: &dyn Process, from: f64, to: f64) -> Result<Z, ProcessError> {
    let x_guess = p.initial_guess();
    let y_guess = p.output(&x_guess);
    let y0 = if y_guess.is_finite() {
        y_guess.clamp(from, to)
    } else {
        from
    };
    let mut err = None;
    for y in [y0, from, 0.5 * (from + to), to] {
        match equilibrium_at(p, y, &x_guess, 0.0) {
            Ok((x, u)) => return Ok(pack(&x, u)),
            Err(e) => err = Some(e),
        }
    }
    // the steady state for u = 0 from the initial guess
    match steady_state(p, 0.0, &x_guess) {
        Ok(ss) if ss.y >= from && ss.y <= to => Ok(pack(&ss.x, 0.0)),
        _ => Err(err.expect("tried at least one start")),
    }
}

struct Trace<'a> {
    p: &'a dyn Process,
    from: f64,
    to: f64,
    /// the grid step in the output
    hy: f64,
    ds_max: f64,
    max_steps: usize,
}

impl Trace<'_> {
    /// Continue from `(z0, t0)` along `t0`, pushing the points after `z0`; `true` when the
    /// curve closed on `z0` (then `z0` is pushed again as the last point).
    fn run(
        &self,
        z0: &Z,
        t0: &Z,
        detect_loop: bool,
        zs: &mut Vec<Z>,
        ts: &mut Vec<Z>,
    ) -> Result<bool, ProcessError> {
        let p = self.p;
        let n = p.states();
        let y_of = |z: &Z| p.output(&z.as_slice()[..n]);
        let (mut z, mut t) = (z0.clone(), t0.clone());
        let mut ds = self.ds_max.min(self.hy);
        let ds_min = 1e-10 * self.ds_max;
        for step in 0..self.max_steps {
            let y = y_of(&z);
            let ty = output_rate(p, &z, &t).abs();
            let h0 = if ty > 0.0 { ds.min(self.hy / ty) } else { ds };
            let mut h = h0;
            let (zn, tn, fast) = loop {
                if h < ds_min {
                    return Err(ProcessError::NoSteadyState {
                        u: z[n],
                        x0: z.as_slice()[..n].to_vec(),
                        reason: format!(
                            "pseudo-arclength continuation stalled at output {y} (step below {ds_min:.1e})"
                        ),
                    });
                }
                let zp = &z + &t * h;
                if let Some((zc, iters)) = correct(p, &zp, &t, &zp) {
                    if (&zc - &zp).norm() <= 0.5 * h {
                        if let Some(tc) = tangent(p, &zc, &t) {
                            let cos = tc.dot(&t);
                            let dy = (y_of(&zc) - y).abs();
                            if cos >= 0.99 && dy <= 1.5 * self.hy {
                                break (zc, tc, iters <= 3 && cos >= 0.999);
                            }
                        }
                    }
                }
                h *= 0.5;
            };
            if h < h0 {
                ds = h;
            } else if fast {
                ds = (1.5 * ds).min(self.ds_max);
            }
            let yn = y_of(&zn);
            if yn < self.from || yn > self.to {
                // the crossing of the range's end, solved for
                let bound = if yn < self.from { self.from } else { self.to };
                let frac = ((bound - y) / (yn - y)).clamp(0.0, 1.0);
                let guess = &z + (&zn - &z) * frac;
                if let Ok((xb, ub)) = equilibrium_at(p, bound, &guess.as_slice()[..n], guess[n]) {
                    let zb = pack(&xb, ub);
                    if (&zb - &guess).norm() <= h && (&zb - &z).norm() > 1e-12 * (1.0 + z.norm()) {
                        ts.push(tangent(p, &zb, &t).unwrap_or_else(|| t.clone()));
                        zs.push(zb);
                    }
                }
                return Ok(false);
            }
            if detect_loop && step >= 2 {
                // has this step passed the start?
                let d = &zn - &z;
                let w = z0 - &z;
                let frac = w.dot(&d) / d.norm_squared();
                if frac > 0.0 && frac <= 1.0 && (&w - &d * frac).norm() <= 0.1 * d.norm() {
                    zs.push(z0.clone());
                    ts.push(t0.clone());
                    return Ok(true);
                }
            }
            zs.push(zn.clone());
            ts.push(tn.clone());
            z = zn;
            t = tn;
        }
        Ok(false)
    }
}

/// Trace the manifold where the output is in `[from, to]`, with points at most
/// `(to - from)/n` apart in the output (see the module notes).
pub fn trace_manifold(
    p: &dyn Process,
    from: f64,
    to: f64,
    n: usize,
) -> Result<Manifold, ProcessError> {
    if !(from.is_finite() && to.is_finite() && to > from) {
        return Err(ProcessError::Invalid {
            what: "manifold range",
            value: to - from,
            reason: "needs FROM < TO, both finite",
        });
    }
    let n = n.max(10);
    let ns = p.states();
    let z0 = start_point(p, from, to)?;
    let t0 = initial_tangent(p, &z0)?;
    let hy = (to - from) / n as f64;
    // the step where the output is stationary: the grid step, scaled by the states' size
    let scale = (z0.amax() / from.abs().max(to.abs()).max(1.0)).max(1.0);
    let tr = Trace {
        p,
        from,
        to,
        hy,
        ds_max: 4.0 * hy * scale,
        max_steps: 50 * n + 1000,
    };
    let (mut fz, mut ft) = (Vec::new(), Vec::new());
    let closed = tr.run(&z0, &t0, true, &mut fz, &mut ft)?;
    let (mut bz, mut bt) = (Vec::new(), Vec::new());
    if !closed {
        tr.run(&z0, &-&t0, false, &mut bz, &mut bt)?;
    }
    // arc order, the tangents along it
    let mut zs: Vec<Z> = bz.into_iter().rev().collect();
    let mut ts: Vec<Z> = bt.into_iter().rev().map(|t| -t).collect();
    zs.push(z0);
    ts.push(t0);
    zs.extend(fz);
    ts.extend(ft);
    let point = |z: &Z| {
        let x = z.as_slice()[..ns].to_vec();
        ManifoldPoint {
            // the range's ends exactly where the crossing was solved for
            y: p.output(&x).clamp(from, to),
            u: z[ns],
            stable: is_stable(p, &x, z[ns]),
            x,
        }
    };
    let mut points = Vec::with_capacity(zs.len() + 4);
    let mut turning_points = Vec::new();
    for k in 0..zs.len() {
        points.push(point(&zs[k]));
        if k + 1 == zs.len() {
            break;
        }
        let (ga, gb) = (ts[k][ns], ts[k + 1][ns]);
        if ga * gb < 0.0 {
            // the extremum of u along the arc: t_u = 0
            let tu = |z: &Z, e: &Z| tangent(p, z, e).map(|t| t[ns]);
            if let Some(zt) = refine_on_segment(p, &zs[k], &zs[k + 1], ga, gb, 1e-14, &tu) {
                let q = point(&zt);
                turning_points.push((q.y, q.u));
                points.push(q);
            }
        }
    }
    // from the lower end of the output to the upper: ascending when the output is monotone
    if !closed && points.len() > 1 && points[0].y > points[points.len() - 1].y {
        points.reverse();
        turning_points.reverse();
    }
    Ok(Manifold {
        points,
        turning_points,
    })
}

/// Every steady state for input `u` with output in `[from, to]`, ascending in the output: the
/// crossings of `u` along the traced arc (also where the manifold folds back in the output).
pub fn steady_states(
    p: &dyn Process,
    u: f64,
    from: f64,
    to: f64,
) -> Result<Vec<SteadyState>, ProcessError> {
    let m = trace_manifold(p, from, to, 400)?;
    let n = p.states();
    let mut out: Vec<SteadyState> = Vec::new();
    let add = |x: &[f64], out: &mut Vec<SteadyState>| {
        let ss = match steady_state(p, u, x) {
            Ok(ss) => ss,
            Err(_) => {
                // at a turning point A is singular: the point on the arc itself
                let mut f = vec![0.0; n];
                p.rhs(x, u, &mut f);
                let r = f.iter().map(|v| v * v).sum::<f64>().sqrt();
                let xn = x.iter().map(|v| v * v).sum::<f64>().sqrt();
                if r > 1e-9 * (1.0 + xn) {
                    return;
                }
                SteadyState {
                    x: x.to_vec(),
                    u,
                    y: p.output(x),
                }
            }
        };
        let xs = ss.x.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let same = |o: &SteadyState| {
            o.x.iter()
                .zip(&ss.x)
                .all(|(a, b)| (a - b).abs() <= 1e-8 * (1.0 + xs))
        };
        if !out.iter().any(same) {
            out.push(ss);
        }
    };
    for w in m.points.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let (fa, fb) = (a.u - u, b.u - u);
        if fa == 0.0 {
            add(&a.x, &mut out);
        } else if fa * fb < 0.0 {
            let (za, zb) = (pack(&a.x, a.u), pack(&b.x, b.u));
            let g = |z: &Z, _: &Z| Some(z[n] - u);
            let gtol = 1e-14 * (1.0 + u.abs());
            if let Some(z) = refine_on_segment(p, &za, &zb, fa, fb, gtol, &g) {
                add(&z.as_slice()[..n], &mut out);
            }
        }
    }
    if let Some(last) = m.points.last() {
        if (last.u - u).abs() <= 1e-12 {
            add(&last.x, &mut out);
        }
    }
    out.sort_by(|a, b| a.y.total_cmp(&b.y));
    Ok(out)
}

/// What `loopstudio process` reports for a steady state.
#[derive(Clone, Debug, serde::Serialize)]
pub struct OperatingPoint {
    pub x: Vec<f64>,
    pub u: f64,
    pub y: f64,
    /// `[re, im]` of the eigenvalues of `A`.
    pub eigenvalues: Vec<[f64; 2]>,
    pub stable: bool,
    pub unstable_type: Option<UnstableType>,
    pub linearisation: LinearisationReport,
}

/// The local model in deviation variables.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LinearisationReport {
    pub a: Vec<Vec<f64>>,
    pub b: Vec<f64>,
    pub c: Vec<f64>,
    /// Descending powers, `den` monic.
    pub num: Vec<f64>,
    pub den: Vec<f64>,
    /// Accepted by `analyze --plant` (the delays included).
    pub expression: String,
    pub static_gain: Option<f64>,
}

/// The operating-point facts at a steady state.
pub fn operating_point(p: &dyn Process, ss: &SteadyState) -> Result<OperatingPoint, ProcessError> {
    let lin = linearize(p, &ss.x, ss.u);
    let g = lin.plant()?;
    let mut eig: Vec<[f64; 2]> = lin
        .a
        .complex_eigenvalues()
        .iter()
        .map(|z| [z.re, z.im])
        .collect();
    eig.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    let lead = g.tf.den.leading();
    let n = lin.a.nrows();
    Ok(OperatingPoint {
        x: ss.x.clone(),
        u: ss.u,
        y: ss.y,
        stable: eig.iter().all(|z| z[0] < 0.0),
        unstable_type: g.unstable_type(),
        eigenvalues: eig,
        linearisation: LinearisationReport {
            a: (0..n)
                .map(|i| (0..n).map(|j| lin.a[(i, j)]).collect())
                .collect(),
            b: lin.b.iter().copied().collect(),
            c: lin.c.iter().copied().collect(),
            num: g.tf.num.descending().iter().map(|v| v / lead).collect(),
            den: g.tf.den.descending().iter().map(|v| v / lead).collect(),
            expression: g.to_expression(),
            static_gain: g.static_gain(),
        },
    })
}
