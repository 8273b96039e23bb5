//! The discrete algebraic Riccati equation
//! `X = A'XA - A'XB (R + B'XB)^{-1} B'XA + Q` by the structure-preserving doubling algorithm
//! (Chu, Fan, Lin and Wang 2004): `A_0 = A`, `G_0 = B R^{-1} B'`, `H_0 = Q`,
//! `W = I + G_k H_k`, `A_{k+1} = A_k W^{-1} A_k`, `G_{k+1} = G_k + A_k W^{-1} G_k A_k'`,
//! `H_{k+1} = H_k + A_k' H_k W^{-1} A_k`; `H_k -> X` quadratically when `(A, B)` is
//! stabilisable and `(Q^{1/2}, A)` detectable. The filter form (the steady-state Kalman
//! covariance) is the same equation for `(A', C')`.

use nalgebra::DMatrix;

/// Errors of the Riccati solver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DareError {
    #[error("DARE: dimensions do not agree ({0})")]
    Dimension(&'static str),
    #[error("DARE: a singular matrix at doubling step {0} (not stabilisable/detectable?)")]
    Singular(usize),
    #[error("DARE: no convergence in {0} doubling steps (relative change {1:.3e})")]
    NoConvergence(usize, f64),
}

/// The stabilising solution `X` of the control-form DARE for `(A, B, Q, R)`.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<DMatrix<f64>, DareError> {
    let n = a.nrows();
    if a.ncols() != n
        || b.nrows() != n
        || q.shape() != (n, n)
        || r.shape() != (b.ncols(), b.ncols())
    {
        return Err(DareError::Dimension("A n x n, B n x m, Q n x n, R m x m"));
    }
    let rinv = r.clone().try_inverse().ok_or(DareError::Singular(0))?;
    let mut ak = a.clone();
    let mut gk = b * rinv * b.transpose();
    let mut hk = (q + q.transpose()) * 0.5;
    let eye = DMatrix::<f64>::identity(n, n);
    let mut change = f64::INFINITY;
    for k in 0..60 {
        let w = &eye + &gk * &hk;
        let lu = w.lu();
        let wa = lu.solve(&ak).ok_or(DareError::Singular(k + 1))?;
        let wg = lu.solve(&gk).ok_or(DareError::Singular(k + 1))?;
        let a_next = &ak * &wa;
        let g_next = &gk + &ak * wg * ak.transpose();
        let h_next = &hk + ak.transpose() * &hk * &wa;
        change = (&h_next - &hk).amax() / h_next.amax().max(1e-300);
        ak = a_next;
        gk = (&g_next + g_next.transpose()) * 0.5;
        hk = (&h_next + h_next.transpose()) * 0.5;
        if !hk.iter().all(|v| v.is_finite()) {
            return Err(DareError::Singular(k + 1));
        }
        if change < 1e-14 {
            return Ok(hk);
        }
    }
    Err(DareError::NoConvergence(60, change))
}

/// The steady-state a-priori covariance `P` of the Kalman filter for
/// `x+ = A x + w`, `y = C x + v` (`cov w = Q`, `cov v = R`) and its gain
/// `K = P C' (C P C' + R)^{-1}` (the correction `x_{k|k} = x_{k|k-1} + K (y - C x_{k|k-1})`).
pub fn kalman_gain(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DareError> {
    let p = dare(&a.transpose(), &c.transpose(), q, r)?;
    let s = c * &p * c.transpose() + r;
    let sinv = s.try_inverse().ok_or(DareError::Singular(0))?;
    let k = &p * c.transpose() * sinv;
    Ok((p, k))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_dare_matches_the_quadratic_root() {
        // x = a^2 x - a^2 x^2 b^2/(r + b^2 x) + q: b^2 x^2 + (r - a^2 r - q b^2) x - q r = 0
        for (a, b, q, r) in [
            (1.2, 0.5, 1.0, 0.1),
            (0.9, 1.0, 0.3, 2.0),
            (1.0, 0.2, 1e-2, 1e-4),
        ] {
            let m = |v: f64| DMatrix::from_element(1, 1, v);
            let x = dare(&m(a), &m(b), &m(q), &m(r)).unwrap()[(0, 0)];
            let (qa, qb, qc) = (b * b, r - a * a * r - q * b * b, -q * r);
            let root = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
            assert!((x - root).abs() < 1e-10 * root.max(1.0), "{x} vs {root}");
        }
    }

    #[test]
    fn matrix_dare_residual_and_closed_loop_stability() {
        let a = DMatrix::from_row_slice(3, 3, &[1.1, 0.2, 0.0, 0.0, 0.95, 0.3, 0.1, 0.0, 0.7]);
        let b = DMatrix::from_row_slice(3, 1, &[0.0, 0.1, 1.0]);
        let q = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0, 2.0, 0.5]));
        let r = DMatrix::from_element(1, 1, 0.1);
        let x = dare(&a, &b, &q, &r).unwrap();
        let s = &r + b.transpose() * &x * &b;
        let k = s.clone().try_inverse().unwrap() * b.transpose() * &x * &a;
        let res = a.transpose() * &x * &a - a.transpose() * &x * &b * &k + &q - &x;
        assert!(res.amax() < 1e-10 * x.amax(), "{}", res.amax());
        let acl = &a - &b * &k;
        let rho = acl
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max);
        assert!(rho < 1.0, "{rho}");
        // the filter form: the Kalman gain stabilises A - A K C
        let c = DMatrix::from_row_slice(1, 3, &[1.0, 0.0, 0.0]);
        let (_, kf) = kalman_gain(&a, &c, &q, &r).unwrap();
        let ae = &a - &a * &kf * &c;
        let rho = ae
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max);
        assert!(rho < 1.0, "{rho}");
    }
}
