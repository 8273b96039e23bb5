//! Exact discretisation of `x' = A x + B v` for piecewise-constant (ZOH) and piecewise-linear
//! (FOH) inputs, from one matrix exponential of an augmented matrix (Van Loan).

use nalgebra::DMatrix;

/// `x_{k+1} = phi x_k + g0 v_k + g1 (v_{k+1} - v_k)/dt` for `v` linear within the step.
#[derive(Clone, Debug)]
pub struct Foh {
    pub phi: DMatrix<f64>,
    pub g0: DMatrix<f64>,
    pub g1: DMatrix<f64>,
}

/// FOH (and, through `g0`, ZOH) matrices for step `dt`.
pub fn foh(a: &DMatrix<f64>, b: &DMatrix<f64>, dt: f64) -> Foh {
    let n = a.nrows();
    let m = b.ncols();
    let size = n + 2 * m;
    let mut big = DMatrix::<f64>::zeros(size, size);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * dt));
    big.view_mut((0, n), (n, m)).copy_from(&(b * dt));
    for i in 0..m {
        big[(n + i, n + m + i)] = dt;
    }
    let e = big.exp();
    let phi = e.view((0, 0), (n, n)).into_owned();
    let g0 = e.view((0, n), (n, m)).into_owned();
    // block (0,2) of exp(M) is int_0^dt e^{A(dt-s)} B s ds
    let g1 = e.view((0, n + m), (n, m)).into_owned();
    Foh { phi, g0, g1 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scalar_foh_is_exact_for_ramps() {
        // x' = -x + v, v(t) = t: x(t) = t - 1 + e^{-t} from x(0) = 0
        let a = DMatrix::from_element(1, 1, -1.0);
        let b = DMatrix::from_element(1, 1, 1.0);
        let dt = 0.3;
        let f = foh(&a, &b, dt);
        let mut x = 0.0;
        for k in 0..10 {
            let v0 = k as f64 * dt;
            let v1 = v0 + dt;
            x = f.phi[(0, 0)] * x + f.g0[(0, 0)] * v0 + f.g1[(0, 0)] * (v1 - v0) / dt;
        }
        let t: f64 = 10.0 * dt;
        assert!((x - (t - 1.0 + (-t).exp())).abs() < 1e-13, "{x}");
        // ZOH step response of 1/(s+1): 1 - e^{-t} (METHODS T1, to 1e-12)
        let mut y = 0.0;
        for _ in 0..10 {
            y = f.phi[(0, 0)] * y + f.g0[(0, 0)];
        }
        assert!((y - (1.0 - (-t).exp())).abs() < 1e-12);
    }
}

/// Propagation over one step of `x' = A x + B v` where input 0 is a cubic polynomial in the
/// time since the step start, `v0(s) = c0 + c1 s + c2 s^2 + c3 s^3`, and the other inputs are
/// constant: `x(h) = phi x + sum_j gw[j] c_j + g0 v`.
#[derive(Clone, Debug)]
pub struct CubicHold {
    pub phi: DMatrix<f64>,
    /// `int_0^h e^{A(h-s)} b0 s^j ds`, j = 0..3.
    pub gw: [nalgebra::DVector<f64>; 4],
    /// `int_0^h e^{A s} ds B` (all inputs, ZOH).
    pub g0: DMatrix<f64>,
}

pub fn cubic_hold(a: &DMatrix<f64>, b: &DMatrix<f64>, h: f64) -> CubicHold {
    let n = a.nrows();
    let m = b.ncols();
    let size = n + m + 3;
    let mut big = DMatrix::<f64>::zeros(size, size);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * h));
    big.view_mut((0, n), (n, m)).copy_from(&(b * h));
    // chain for input 0: v0' = v1, v1' = v2, v2' = v3
    big[(n, n + m)] = h;
    big[(n + m, n + m + 1)] = h;
    big[(n + m + 1, n + m + 2)] = h;
    let e = big.exp();
    let phi = e.view((0, 0), (n, n)).into_owned();
    let g0 = e.view((0, n), (n, m)).into_owned();
    let fact = [1.0, 1.0, 2.0, 6.0];
    let col = |c: usize| e.view((0, c), (n, 1)).column(0).into_owned();
    let gw = [
        col(n) * fact[0],
        col(n + m) * fact[1],
        col(n + m + 1) * fact[2],
        col(n + m + 2) * fact[3],
    ];
    CubicHold { phi, gw, g0 }
}

/// Monomial coefficients of the cubic Hermite interpolant on `[0, h]`.
pub fn hermite(p0: f64, m0: f64, p1: f64, m1: f64, h: f64) -> [f64; 4] {
    // one division (a simulation step evaluates this once or more)
    let inv = 1.0 / h;
    let d = (p1 - p0) * inv;
    [
        p0,
        m0,
        (3.0 * d - 2.0 * m0 - m1) * inv,
        (m0 + m1 - 2.0 * d) * (inv * inv),
    ]
}

#[cfg(test)]
mod cubic_tests {
    use super::*;

    #[test]
    fn cubic_hold_is_exact_for_cubics() {
        // x' = -2x + v, v = 1 + s - s^2 + 0.5 s^3 from x(0) = 0.3, compared with fine RK4
        let a = DMatrix::from_element(1, 1, -2.0);
        let b = DMatrix::from_element(1, 1, 1.0);
        let h = 0.7;
        let c = cubic_hold(&a, &b, h);
        let coef = [1.0, 1.0, -1.0, 0.5];
        let mut x = c.phi[(0, 0)] * 0.3;
        for j in 0..4 {
            x += c.gw[j][0] * coef[j];
        }
        let v = |s: f64| 1.0 + s - s * s + 0.5 * s * s * s;
        let f = |s: f64, x: f64| -2.0 * x + v(s);
        let (mut y, mut s, n) = (0.3, 0.0, 20000);
        let dt = h / n as f64;
        for _ in 0..n {
            let k1 = f(s, y);
            let k2 = f(s + dt / 2.0, y + dt / 2.0 * k1);
            let k3 = f(s + dt / 2.0, y + dt / 2.0 * k2);
            let k4 = f(s + dt, y + dt * k3);
            y += dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            s += dt;
        }
        assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        let hc = hermite(1.0, 2.0, 3.0, -1.0, 0.5);
        let p = |s: f64| hc[0] + hc[1] * s + hc[2] * s * s + hc[3] * s * s * s;
        let dp = |s: f64| hc[1] + 2.0 * hc[2] * s + 3.0 * hc[3] * s * s;
        assert!(
            (p(0.5) - 3.0).abs() < 1e-12
                && (dp(0.5) + 1.0).abs() < 1e-12
                && (dp(0.0) - 2.0).abs() < 1e-12
        );
    }
}
