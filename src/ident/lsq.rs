//! Least squares on the window rows (METHODS 1.5, 5.1, 5.3): column-scaled QR with the
//! condition number, the bias-compensated estimate for white measurement noise, and the fit at a
//! fixed structure and delay.

use super::transform::{build_rows, RowMatrix, Windows};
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
    phi: &RowMatrix,
    r: &[f64],
    keep: &[bool],
    s2: f64,
) -> Option<(Vec<f64>, f64)> {
    let rows: Vec<usize> = (0..phi.len()).filter(|&i| keep[i]).collect();
    if phi.is_empty() {
        return None;
    }
    let p = phi.cols();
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
    phi: &RowMatrix,
    r: &[f64],
    keep: &[bool],
) -> Option<(Vec<f64>, f64, f64, Vec<f64>)> {
    let rows: Vec<usize> = (0..phi.len()).filter(|&i| keep[i]).collect();
    if phi.is_empty() {
        return None;
    }
    let p = phi.cols();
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
    // Q' b by the Householder reflections themselves (Q is never formed)
    let mut qtb = b;
    qr.q_tr_mul(&mut qtb);
    let z = rmat.solve_upper_triangular(&qtb.rows(0, p).into_owned())?;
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

#[cfg(test)]
mod tests {
    use super::super::transform::tests::{
        first_order, integrator, plain_transform, record, relay_switches,
    };
    use super::super::transform::{kernels, windows};
    use super::*;

    /// Gaussian elimination with partial pivoting (the reference for the normal equations).
    fn gauss(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
        let n = b.len();
        for c in 0..n {
            let p = (c..n)
                .max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))
                .unwrap();
            a.swap(c, p);
            b.swap(c, p);
            for i in c + 1..n {
                let f = a[i][c] / a[c][c];
                for k in c..n {
                    a[i][k] -= f * a[c][k];
                }
                b[i] -= f * b[c];
            }
        }
        let mut x = vec![0.0; n];
        for c in (0..n).rev() {
            let s: f64 = (c + 1..n).map(|k| a[c][k] * x[k]).sum();
            x[c] = (b[c] - s) / a[c][c];
        }
        x
    }

    /// Rows with columns of very different sizes (x 100, x 1, x 0.1).
    fn regressors(rows: usize) -> RowMatrix {
        (0..rows)
            .map(|i| {
                let t = i as f64;
                vec![
                    100.0 * (0.7 * t).sin(),
                    (1.3 * t + 0.4).cos(),
                    0.1 * (1.0 + 0.05 * t),
                ]
            })
            .collect::<Vec<_>>()
            .into()
    }

    fn dot(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    /// The normal equations of the kept rows, `(sum phi phi') x = sum phi r`.
    fn normal_solution(phi: &RowMatrix, r: &[f64], keep: &[bool]) -> Vec<f64> {
        let p = phi[0].len();
        let idx: Vec<usize> = (0..phi.len()).filter(|&i| keep[i]).collect();
        let a = (0..p)
            .map(|k| {
                (0..p)
                    .map(|l| idx.iter().map(|&i| phi[i][k] * phi[i][l]).sum())
                    .collect()
            })
            .collect();
        let b = (0..p)
            .map(|k| idx.iter().map(|&i| phi[i][k] * r[i]).sum())
            .collect();
        gauss(a, b)
    }

    #[test]
    fn least_squares_recovers_exact_parameters_and_skips_dropped_rows() {
        let phi = regressors(12);
        let truth = [0.7, -1.3, 2.1];
        let mut r: Vec<f64> = phi.iter().map(|row| dot(row, &truth)).collect();
        // dropped rows carry garbage: their residual is exactly that garbage
        let mut keep = vec![true; 12];
        for i in [2, 7] {
            keep[i] = false;
            r[i] += 100.0;
        }
        let (x, loss, cond, res) = solve_ls(&phi, &r, &keep).unwrap();
        assert_eq!(x.len(), 3);
        for (a, b) in x.iter().zip(&truth) {
            assert!((a - b).abs() < 1e-10 * b.abs(), "{x:?}");
        }
        assert!(loss < 1e-24, "{loss}");
        assert_eq!(res.len(), 12);
        for (i, e) in res.iter().enumerate() {
            let want = if keep[i] { 0.0 } else { 100.0 };
            assert!((e - want).abs() < 1e-9, "{i}: {e}");
        }
        assert!(cond >= 1.0 && cond.is_finite());
        // too few kept rows (3 for 3 parameters), no rows at all
        let few: Vec<bool> = (0..12).map(|i| i < 3).collect();
        assert!(solve_ls(&phi, &r, &few).is_none());
        let four: Vec<bool> = (0..12).map(|i| i < 4).collect();
        assert!(solve_ls(&phi, &r, &four).is_some());
        assert!(solve_ls(&RowMatrix::default(), &[], &[]).is_none());
    }

    #[test]
    fn least_squares_agrees_with_the_normal_equations() {
        let phi = regressors(15);
        let r: Vec<f64> = phi
            .iter()
            .enumerate()
            .map(|(i, row)| dot(row, &[0.3, 2.0, -5.0]) + 0.2 * (2.9 * i as f64).sin())
            .collect();
        let mut keep = vec![true; 15];
        keep[4] = false;
        let (x, loss, _, res) = solve_ls(&phi, &r, &keep).unwrap();
        let want = normal_solution(&phi, &r, &keep);
        for (a, b) in x.iter().zip(&want) {
            assert!(
                (a - b).abs() < 1e-9 * b.abs().max(1e-3),
                "{x:?} vs {want:?}"
            );
        }
        let kept: Vec<usize> = (0..15).filter(|&i| keep[i]).collect();
        let ee: f64 = kept
            .iter()
            .map(|&i| (r[i] - dot(&phi[i], &want)).powi(2))
            .sum();
        let rr: f64 = kept.iter().map(|&i| r[i] * r[i]).sum();
        assert!(
            (loss - ee / rr).abs() < 1e-9 * ee / rr,
            "{loss} vs {}",
            ee / rr
        );
        assert!(loss > 1e-6, "{loss}");
        for i in 0..15 {
            assert!((res[i] - (r[i] - dot(&phi[i], &want))).abs() < 1e-9);
        }
    }

    #[test]
    fn condition_is_the_ratio_of_the_scaled_triangle_diagonal() {
        // columns 5 (cos a, sin a, 0, 0), 3 (1, 0, 0, 0), 2 (0, 0, 1, 0) scaled to unit norm:
        // R = [[1, cos a, 0], [0, sin a, 0], [0, 0, 1]] for the order (3e1, 5(cos, sin), 2e3),
        // so the ratio is 1/sin a (the smallest diagonal entry in the middle)
        let a = 0.3f64;
        let phi = RowMatrix::from(vec![
            vec![3.0, 5.0 * a.cos(), 0.0],
            vec![0.0, 5.0 * a.sin(), 0.0],
            vec![0.0, 0.0, 2.0],
            vec![0.0, 0.0, 0.0],
        ]);
        let r = vec![1.0, 2.0, 3.0, 4.0];
        let (x, loss, cond, _) = solve_ls(&phi, &r, &[true; 4]).unwrap();
        assert!((cond - 1.0 / a.sin()).abs() < 1e-12 * cond, "{cond}");
        // the exact solution of the first three rows; the fourth is the whole loss 16/30
        let x1 = 2.0 / (5.0 * a.sin());
        let x0 = (1.0 - 5.0 * a.cos() * x1) / 3.0;
        for (g, w) in x.iter().zip([x0, x1, 1.5]) {
            assert!((g - w).abs() < 1e-12 * w.abs(), "{x:?}");
        }
        assert!((loss - 16.0 / 30.0).abs() < 1e-14);
    }

    /// A window set with given noise vectors (`c`), for the bias compensation.
    fn noise_windows(nn: usize) -> Windows {
        let c = (0..=nn)
            .map(|i| {
                (0..5)
                    .map(|k| (0.3 * (i + 1) as f64 + 0.17 * k as f64).sin() * (1.0 + i as f64))
                    .collect()
            })
            .collect();
        Windows {
            nn,
            ks: kernels(nn, 0),
            l: 1.0,
            t0: vec![],
            y: vec![],
            c,
        }
    }

    /// The compensated estimate from its definition (METHODS 5.3), by Gaussian elimination.
    fn bc_reference(
        w: &Windows,
        lo_a: usize,
        phi: &RowMatrix,
        r: &[f64],
        keep: &[bool],
        s2: f64,
    ) -> (Vec<f64>, f64) {
        let p = phi[0].len();
        let nn = w.nn;
        let na = nn - lo_a;
        let idx: Vec<usize> = (0..phi.len()).filter(|&i| keep[i]).collect();
        let q = idx.len() as f64;
        let sg = |k: usize| if k % 2 == 0 { 1.0 } else { -1.0 };
        // the noise matrix C (rows: samples, columns: parameters; zero for the b's)
        let cols: Vec<Vec<f64>> = (0..p)
            .map(|k| {
                if k < na {
                    w.c[lo_a + k].iter().map(|v| -sg(lo_a + k) * v).collect()
                } else {
                    vec![0.0; 5]
                }
            })
            .collect();
        let cr: Vec<f64> = w.c[nn].iter().map(|v| sg(nn) * v).collect();
        let a = (0..p)
            .map(|k| {
                (0..p)
                    .map(|l| {
                        idx.iter().map(|&i| phi[i][k] * phi[i][l]).sum::<f64>()
                            - s2 * q * dot(&cols[k], &cols[l])
                    })
                    .collect()
            })
            .collect();
        let b = (0..p)
            .map(|k| {
                idx.iter().map(|&i| phi[i][k] * r[i]).sum::<f64>() - s2 * q * dot(&cols[k], &cr)
            })
            .collect();
        let x = gauss(a, b);
        let ee: f64 = idx.iter().map(|&i| (r[i] - dot(&phi[i], &x)).powi(2)).sum();
        let rr: f64 = idx.iter().map(|&i| r[i] * r[i]).sum();
        let wv: Vec<f64> = (0..5)
            .map(|j| cr[j] - (0..p).map(|k| cols[k][j] * x[k]).sum::<f64>())
            .collect();
        (x.clone(), (ee - s2 * q * dot(&wv, &wv)) / rr)
    }

    #[test]
    fn bias_compensation_follows_its_definition() {
        let phi = regressors(14);
        let r: Vec<f64> = phi
            .iter()
            .enumerate()
            .map(|(i, row)| dot(row, &[0.5, -2.0, 3.0]) + 0.3 * (1.7 * i as f64).cos())
            .collect();
        let mut keep = vec![true; 14];
        keep[5] = false;
        keep[11] = false;
        // nn = 2 with both a's compensated (lo_a 0), nn = 3 with a_0 dropped (lo_a 1)
        for (nn, lo_a, s2) in [(2, 0, 0.005), (3, 1, 0.002), (2, 1, 0.5)] {
            let w = noise_windows(nn);
            let (x, loss) = solve_bc(&w, lo_a, &phi, &r, &keep, s2).unwrap();
            let (xr, lr) = bc_reference(&w, lo_a, &phi, &r, &keep, s2);
            for (a, b) in x.iter().zip(&xr) {
                assert!(
                    (a - b).abs() < 1e-9 * b.abs().max(1e-3),
                    "nn {nn}: {x:?} vs {xr:?}"
                );
            }
            assert!(
                (loss - lr).abs() < 1e-9 * lr.abs(),
                "nn {nn}: {loss} vs {lr}"
            );
            // and it differs from plain least squares
            let plain = solve_ls(&phi, &r, &keep).unwrap().0;
            let change = x
                .iter()
                .zip(&plain)
                .map(|(a, b)| (a - b).abs() / b.abs())
                .fold(0.0, f64::max);
            assert!(change > 1e-6, "{x:?} {plain:?}");
        }
        // s2 = 0: the normal equations give the QR solution
        let w = noise_windows(2);
        let (x, loss) = solve_bc(&w, 0, &phi, &r, &keep, 0.0).unwrap();
        let (xq, lq, _, _) = solve_ls(&phi, &r, &keep).unwrap();
        for (a, b) in x.iter().zip(&xq) {
            assert!((a - b).abs() < 1e-8 * b.abs(), "{x:?} vs {xq:?}");
        }
        assert!((loss - lq).abs() < 1e-8 * lq);
        // over-compensation: the compensated normal matrix is not positive definite
        assert!(solve_bc(&w, 0, &phi, &r, &keep, 1e6).is_none());
        assert!(solve_bc(&w, 0, &RowMatrix::default(), &[], &[], 0.1).is_none());
    }

    fn tr(integrator: bool, drop_a0: bool, noise_var: f64) -> Transform {
        Transform {
            integrator,
            drop_a0,
            noise_var,
            ..plain_transform(0, 5.0, 1.3, 0.4)
        }
    }

    #[test]
    fn fit_of_a_first_order_record_recovers_the_model() {
        // y' + 0.4 y = 0.8 u(t - 1.1)
        let (a0, b0, theta) = (0.4, 0.8, 1.1);
        let sw = relay_switches(2.513, 16, 1.0, -1.0);
        let x = record(0.005, 8001, &sw, |t| first_order(a0, b0, theta, &sw, t));
        let t = tr(false, false, 0.0);
        let w = windows(&x, 1, &t);
        let (f, res) = fit_at(&x, &w, 1, 0, theta, &t, None).unwrap();
        assert!(
            (f.a[0] - a0).abs() < 1e-5 && (f.b[0] - b0).abs() < 1e-5,
            "{f:?}"
        );
        assert_eq!((f.n, f.m, f.theta), (1, 0, theta));
        assert_eq!(f.a.len(), 1);
        assert_eq!(f.b.len(), 1);
        assert_eq!(f.rows_total, w.t0.len());
        assert_eq!(f.rows_used, w.t0.len());
        assert_eq!(res.len(), w.t0.len());
        assert!(f.loss < 1e-9, "{}", f.loss);
        assert!(f.condition > 1.0);
        let plant = model_of(&f).unwrap();
        assert!((plant.static_gain().unwrap() - b0 / a0).abs() < 1e-4);
        assert_eq!(plant.delay, theta);
        assert_eq!(plant.tf.den.coeffs().len(), 2);
        assert_eq!(plant.tf.den.coeffs()[1], 1.0);
        // a negative delay becomes 0 in the model
        assert_eq!(
            model_of(&Fit {
                theta: -0.3,
                ..f.clone()
            })
            .unwrap()
            .delay,
            0.0
        );
        // kept rows: a mask of the wrong length is ignored, a right one is counted
        let n_rows = w.t0.len();
        let (g, _) = fit_at(&x, &w, 1, 0, theta, &t, Some(&[true; 3][..])).unwrap();
        assert_eq!(g.rows_used, n_rows);
        let mask: Vec<bool> = (0..n_rows).map(|i| i % 3 != 0).collect();
        let (h, _) = fit_at(&x, &w, 1, 0, theta, &t, Some(&mask[..])).unwrap();
        assert_eq!(h.rows_used, mask.iter().filter(|k| **k).count());
        assert_eq!(h.rows_total, n_rows);
        // at a wrong delay the fit is worse
        let (bad, _) = fit_at(&x, &w, 1, 0, theta + 0.3, &t, None).unwrap();
        assert!(
            bad.loss > 1e3 * f.loss.max(1e-14),
            "{} vs {}",
            bad.loss,
            f.loss
        );
    }

    /// `int_0^t` of the first-order response (the output of `p (p + a) y = b u(t - theta)`).
    fn integrated_first_order(a: f64, b: f64, theta: f64, sw: &[(f64, f64)], t: f64) -> f64 {
        let (mut y, mut v, mut tp, mut lev) = (0.0, 0.0, 0.0, 0.0);
        let piece = |y: f64, v: f64, lev: f64, d: f64| {
            let g = b * lev / a;
            (
                y + g * d + (v - g) * (1.0 - (-a * d).exp()) / a,
                g + (v - g) * (-a * d).exp(),
            )
        };
        for &(ts, next) in sw {
            let ts = ts + theta;
            if ts > t {
                break;
            }
            if ts > tp {
                (y, v) = piece(y, v, lev, ts - tp);
                tp = ts;
            }
            lev = next;
        }
        piece(y, v, lev, t - tp).0
    }

    #[test]
    fn fit_of_integrating_records() {
        let sw = relay_switches(2.513, 16, 1.0, -1.0);
        // y' = 0.6 u(t - 0.7) with a_0 = 0 imposed: the model is 0.6/s
        let xi = record(0.005, 8001, &sw, |t| integrator(0.6, 0.7, &sw, t));
        let t = tr(false, true, 0.0);
        let w = windows(&xi, 1, &t);
        let (f, _) = fit_at(&xi, &w, 1, 0, 0.7, &t, None).unwrap();
        assert_eq!(f.a, vec![0.0]);
        assert!((f.b[0] - 0.6).abs() < 1e-5, "{f:?}");
        // the relay + integrator record of y' + 0.5 y = 0.9 u(t - 0.6): p (p + 0.5) y = 0.9 u
        let xr = record(0.005, 8001, &sw, |t| {
            integrated_first_order(0.5, 0.9, 0.6, &sw, t)
        });
        for drop in [false, true] {
            let t = tr(true, drop, 0.0);
            let w = windows(&xr, 1, &t);
            assert_eq!(w.nn, 2);
            let (f, _) = fit_at(&xr, &w, 1, 0, 0.6, &t, None).unwrap();
            assert_eq!(f.a.len(), 1);
            assert!(
                (f.a[0] - 0.5).abs() < 1e-5 && (f.b[0] - 0.9).abs() < 1e-5,
                "{f:?}"
            );
        }
    }

    #[test]
    fn fit_with_a_noise_variance_is_the_compensated_solution() {
        let (a0, b0, theta) = (0.4, 0.8, 1.1);
        let sw = relay_switches(2.513, 16, 1.0, -1.0);
        // a deterministic "noise" so that compensation has something to do
        let x = record(0.005, 8001, &sw, |t| {
            first_order(a0, b0, theta, &sw, t) + 0.01 * (37.0 * t).sin()
        });
        let s2 = 5e-5;
        let t = tr(false, false, s2);
        let w = windows(&x, 1, &t);
        let (f, res) = fit_at(&x, &w, 1, 0, theta, &t, None).unwrap();
        let rows = build_rows(&x, &w, 0, theta, false, false, 0.0);
        let keep = vec![true; rows.r.len()];
        let (xb, lb) = solve_bc(&w, 0, &rows.phi, &rows.r, &keep, s2).unwrap();
        let (xp, _, cp, rp) = solve_ls(&rows.phi, &rows.r, &keep).unwrap();
        assert_eq!(f.a, vec![xb[0]]);
        assert_eq!(f.b, vec![xb[1]]);
        assert_eq!(f.loss, lb);
        // the condition and the residuals are the plain fit's
        assert_eq!(f.condition, cp);
        assert_eq!(res, rp);
        assert!((xb[0] - xp[0]).abs() > 1e-9);
        // over-compensation falls back to the plain fit
        let t2 = tr(false, false, 1e9);
        let (g, _) = fit_at(&x, &w, 1, 0, theta, &t2, None).unwrap();
        assert_eq!(g.a, vec![xp[0]]);
        // with a_0 dropped (and with the integrator) the compensated columns start at a_1
        // (lo_a = 1): here n = 2, the columns a_1, b_0
        for (integrator, drop) in [(false, true), (true, false)] {
            let t3 = tr(integrator, drop, s2);
            let w3 = windows(&x, 2, &t3);
            let (f3, _) = fit_at(&x, &w3, 2, 0, theta, &t3, None).unwrap();
            let rows = build_rows(&x, &w3, 0, theta, integrator, drop, 0.0);
            let keep = vec![true; rows.r.len()];
            let (xb, _) = solve_bc(&w3, 1, &rows.phi, &rows.r, &keep, s2).unwrap();
            let (x0, _) = solve_bc(&w3, 0, &rows.phi, &rows.r, &keep, s2).unwrap();
            let na = if integrator { 2 } else { 1 };
            assert_eq!(f3.a[f3.a.len() - na..], xb[..na]);
            assert_eq!(f3.b, xb[na..]);
            assert!((xb[0] - x0[0]).abs() > 1e-12, "{xb:?} {x0:?}");
        }
    }
}
