//! Least squares on the window rows (METHODS 1.5, 5.1, 5.3): column-scaled QR with the
//! condition number, the bias-compensated estimate for white measurement noise, and the fit at a
//! fixed structure and delay.

use super::transform::{build_rows, Windows};
use super::{Experiment, Transform};
use crate::model::{Plant, Poly};
use serde::Serialize;

/// Bias-compensated LS for white measurement noise of variance `s2` (METHODS 5.3):
/// `x = (Phi'Phi - s2 G)^-1 (Phi'r - s2 g)` with `G = sum_q C_q'C_q`, `g = sum_q C_q' c_r`, and the
/// compensated loss `(|r - Phi x|^2 - s2 sum_q |w_q|^2)/|r|^2`. The noise vectors are the same for
/// every window, so G and g are the window count times one window's dot products. `None` when
/// the compensated normal matrix is not positive definite (over-compensation).
pub(super) fn solve_bc(
    w: &Windows,
    lo_a: usize,
    phi: &[Vec<f64>],
    r: &[f64],
    keep: &[bool],
    s2: f64,
) -> Option<(Vec<f64>, f64)> {
    let rows: Vec<usize> = (0..phi.len()).filter(|&i| keep[i]).collect();
    let p = phi.first()?.len();
    let nn = w.nn;
    let na = nn - lo_a;
    let q = rows.len() as f64;
    let sgn = |k: usize| if k % 2 == 0 { 1.0 } else { -1.0 };
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    // noise columns: a_i -> -(-1)^i c_i, regressand -> (-1)^nn c_nn
    let col = |k: usize| -> Vec<f64> {
        let i = lo_a + k;
        w.c[i].iter().map(|v| -sgn(i) * v).collect()
    };
    let cr: Vec<f64> = w.c[nn].iter().map(|v| sgn(nn) * v).collect();
    let cols: Vec<Vec<f64>> = (0..na).map(col).collect();
    let mut a = nalgebra::DMatrix::<f64>::zeros(p, p);
    let mut b = nalgebra::DVector::<f64>::zeros(p);
    for &i in &rows {
        for k in 0..p {
            b[k] += phi[i][k] * r[i];
            for l in 0..p {
                a[(k, l)] += phi[i][k] * phi[i][l];
            }
        }
    }
    for k in 0..na {
        b[k] -= s2 * q * dot(&cols[k], &cr);
        for l in 0..na {
            a[(k, l)] -= s2 * q * dot(&cols[k], &cols[l]);
        }
    }
    // scale for conditioning, then Cholesky (positive definiteness is the safeguard)
    let d: Vec<f64> = (0..p).map(|k| a[(k, k)].abs().sqrt().max(1e-300)).collect();
    let asc = nalgebra::DMatrix::from_fn(p, p, |k, l| a[(k, l)] / (d[k] * d[l]));
    let bsc = nalgebra::DVector::from_fn(p, |k, _| b[k] / d[k]);
    let ch = asc.cholesky()?;
    let z = ch.solve(&bsc);
    let x: Vec<f64> = (0..p).map(|k| z[k] / d[k]).collect();
    let rr: f64 = rows.iter().map(|&i| r[i] * r[i]).sum();
    let ee: f64 = rows
        .iter()
        .map(|&i| {
            let e = r[i] - dot(&phi[i], &x);
            e * e
        })
        .sum();
    let mut wv = cr.clone();
    for k in 0..na {
        for (j, v) in cols[k].iter().enumerate() {
            wv[j] -= v * x[k];
        }
    }
    let loss = (ee - s2 * q * dot(&wv, &wv)) / rr.max(1e-300);
    Some((x, loss))
}

/// A least-squares fit at fixed structure and delay.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Fit {
    pub n: usize,
    pub m: usize,
    pub theta: f64,
    /// `a_0 .. a_{n-1}` (A monic), in ascending powers.
    pub a: Vec<f64>,
    /// `b_0 .. b_m`.
    pub b: Vec<f64>,
    /// Normalised loss `|r - Phi x|^2 / |r|^2`.
    pub loss: f64,
    pub rows_used: usize,
    pub rows_total: usize,
    /// Condition number of the column-scaled regressor.
    pub condition: f64,
}

pub(super) fn solve_ls(
    phi: &[Vec<f64>],
    r: &[f64],
    keep: &[bool],
) -> Option<(Vec<f64>, f64, f64, Vec<f64>)> {
    let rows: Vec<usize> = (0..phi.len()).filter(|&i| keep[i]).collect();
    let p = phi.first()?.len();
    if rows.len() <= p {
        return None;
    }
    let mut s = nalgebra::DMatrix::from_fn(rows.len(), p, |i, j| phi[rows[i]][j]);
    let b = nalgebra::DVector::from_fn(rows.len(), |i, _| r[rows[i]]);
    let norms: Vec<f64> = (0..p).map(|j| s.column(j).norm().max(1e-300)).collect();
    for (j, nj) in norms.iter().enumerate() {
        s.column_mut(j).scale_mut(1.0 / nj);
    }
    let qr = s.qr();
    let rmat = qr.r();
    let diag: Vec<f64> = (0..p).map(|j| rmat[(j, j)].abs()).collect();
    let cond = diag.iter().copied().fold(0.0, f64::max)
        / diag
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min)
            .max(1e-300);
    let qtb = qr.q().transpose() * &b;
    let z = rmat.solve_upper_triangular(&qtb)?;
    let x: Vec<f64> = (0..p).map(|j| z[j] / norms[j]).collect();
    let res: Vec<f64> = (0..phi.len())
        .map(|i| r[i] - phi[i].iter().zip(&x).map(|(a, b)| a * b).sum::<f64>())
        .collect();
    let rr: f64 = rows.iter().map(|&i| r[i] * r[i]).sum();
    let ee: f64 = rows.iter().map(|&i| res[i] * res[i]).sum();
    Some((x, ee / rr.max(1e-300), cond, res))
}

/// Fit `(n, m)` at delay `theta` with the given kept rows.
pub(super) fn fit_at(
    x: &Experiment,
    w: &Windows,
    n: usize,
    m: usize,
    theta: f64,
    tr: &Transform,
    keep: Option<&[bool]>,
) -> Option<(Fit, Vec<f64>)> {
    let rows = build_rows(
        x,
        w,
        m,
        theta,
        tr.integrator,
        tr.drop_a0 && !tr.integrator,
        tr.inner_gain,
    );
    let all = vec![true; rows.r.len()];
    let keep = keep.filter(|k| k.len() == rows.r.len()).unwrap_or(&all);
    let lo_a = usize::from(tr.integrator || tr.drop_a0);
    let plain = solve_ls(&rows.phi, &rows.r, keep)?;
    let (sol, loss, cond, res) = if tr.noise_var > 0.0 {
        solve_bc(w, lo_a, &rows.phi, &rows.r, keep, tr.noise_var)
            .map(|(s, l)| (s, l, plain.2, plain.3.clone()))
            .unwrap_or(plain)
    } else {
        plain
    };
    // columns: a_i for the kept i, then b_0 .. b_m
    let na = if tr.integrator || tr.drop_a0 {
        n - 1 + usize::from(tr.integrator)
    } else {
        n
    };
    let mut a: Vec<f64> = sol[..na].to_vec();
    if tr.drop_a0 && !tr.integrator {
        a.insert(0, 0.0);
    }
    let b = sol[na..].to_vec();
    let used = keep.iter().filter(|k| **k).count();
    Some((
        Fit {
            n,
            m,
            theta,
            a,
            b,
            loss,
            rows_used: used,
            rows_total: keep.len(),
            condition: cond,
        },
        res,
    ))
}

/// The fitted model as a plant.
pub fn model_of(f: &Fit) -> Result<Plant, crate::model::ModelError> {
    let mut den = f.a.clone();
    den.push(1.0);
    Plant::new(Poly::new(f.b.clone()), Poly::new(den), f.theta.max(0.0))
}
