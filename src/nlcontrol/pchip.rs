//! Monotone piecewise-cubic Hermite interpolation (Fritsch & Carlson 1980, the PCHIP of
//! MATLAB/SciPy): on each interval the cubic Hermite with slopes chosen so that the
//! interpolant is monotone wherever the data are. Interior slopes are the weighted harmonic
//! mean of the neighbouring secants (zero where they change sign); end slopes by the
//! shape-preserving three-point formula. Outside the knots the value is held at the end knot
//! (a schedule is clamped to its validated range, METHODS 17.1).

use super::NlControlError;

/// A monotone cubic through `(x_i, y_i)`, `x` strictly increasing.
#[derive(Clone, Debug, PartialEq)]
pub struct Pchip {
    x: Vec<f64>,
    y: Vec<f64>,
    d: Vec<f64>,
}

fn end_slope(h0: f64, h1: f64, s0: f64, s1: f64) -> f64 {
    let d = ((2.0 * h0 + h1) * s0 - h0 * s1) / (h0 + h1);
    if d.signum() != s0.signum() {
        0.0
    } else if s0.signum() != s1.signum() && d.abs() > 3.0 * s0.abs() {
        3.0 * s0
    } else {
        d
    }
}

impl Pchip {
    pub fn new(x: &[f64], y: &[f64]) -> Result<Pchip, NlControlError> {
        if x.len() != y.len() || x.len() < 2 {
            return Err(NlControlError::Invalid {
                what: "interpolation knots",
                value: x.len() as f64,
                reason: "needs at least two (x, y) pairs of equal length",
            });
        }
        if let Some(v) = x.iter().chain(y).find(|v| !v.is_finite()) {
            return Err(NlControlError::Invalid {
                what: "interpolation knot",
                value: *v,
                reason: "must be finite",
            });
        }
        if let Some(w) = x.windows(2).find(|w| w[1] <= w[0]) {
            return Err(NlControlError::Invalid {
                what: "interpolation abscissa",
                value: w[1],
                reason: "abscissae must increase strictly",
            });
        }
        let n = x.len();
        let h: Vec<f64> = x.windows(2).map(|w| w[1] - w[0]).collect();
        let s: Vec<f64> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
        let mut d = vec![0.0; n];
        if n == 2 {
            d = vec![s[0]; 2];
        } else {
            for i in 1..n - 1 {
                if s[i - 1] * s[i] > 0.0 {
                    let w1 = 2.0 * h[i] + h[i - 1];
                    let w2 = h[i] + 2.0 * h[i - 1];
                    d[i] = (w1 + w2) / (w1 / s[i - 1] + w2 / s[i]);
                }
            }
            d[0] = end_slope(h[0], h[1], s[0], s[1]);
            d[n - 1] = end_slope(h[n - 2], h[n - 3], s[n - 2], s[n - 3]);
        }
        Ok(Pchip {
            x: x.to_vec(),
            y: y.to_vec(),
            d,
        })
    }

    /// The knots' abscissae.
    pub fn knots(&self) -> &[f64] {
        &self.x
    }

    /// The value at `t` (held at the end knots outside the range).
    pub fn eval(&self, t: f64) -> f64 {
        let n = self.x.len();
        if t <= self.x[0] {
            return self.y[0];
        }
        if t >= self.x[n - 1] {
            return self.y[n - 1];
        }
        let i = self.x.partition_point(|&xi| xi <= t).saturating_sub(1);
        let h = self.x[i + 1] - self.x[i];
        let s = (t - self.x[i]) / h;
        let (h00, h10) = ((1.0 + 2.0 * s) * (1.0 - s).powi(2), s * (1.0 - s).powi(2));
        let (h01, h11) = (s * s * (3.0 - 2.0 * s), s * s * (s - 1.0));
        h00 * self.y[i] + h10 * h * self.d[i] + h01 * self.y[i + 1] + h11 * h * self.d[i + 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproduces_linear_data_and_knots() {
        let x = [0.0, 0.5, 2.0, 3.0];
        let y: Vec<f64> = x.iter().map(|v| 2.0 * v - 1.0).collect();
        let p = Pchip::new(&x, &y).unwrap();
        for t in [0.0, 0.1, 0.5, 1.3, 2.9, 3.0] {
            assert!((p.eval(t) - (2.0 * t - 1.0)).abs() < 1e-14, "{t}");
        }
        assert_eq!(p.eval(-1.0), -1.0);
        assert_eq!(p.eval(9.0), 5.0);
    }

    #[test]
    fn monotone_data_give_a_monotone_interpolant_without_overshoot() {
        // a step-like data set on which a natural cubic spline overshoots
        let x = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [0.0, 0.0, 0.1, 5.0, 5.0, 5.0];
        let p = Pchip::new(&x, &y).unwrap();
        let mut prev = p.eval(0.0);
        for k in 1..=500 {
            let v = p.eval(5.0 * k as f64 / 500.0);
            assert!(
                v >= prev - 1e-12 && (-1e-12..=5.0 + 1e-12).contains(&v),
                "{k}: {v}"
            );
            prev = v;
        }
    }

    #[test]
    fn interior_slopes_are_the_fritsch_carlson_harmonic_mean() {
        // sqrt on a coarse grid: the slope at a knot is the weighted harmonic mean of the
        // neighbouring secants (Fritsch & Carlson 1980, eq. of Brodlie's weights), checked by a
        // central difference of the interpolant; the interpolation error stays small
        let x = [0.25, 1.0, 2.25, 4.0];
        let y: Vec<f64> = x.iter().map(|v: &f64| v.sqrt()).collect();
        let p = Pchip::new(&x, &y).unwrap();
        // interior slope at x = 1: weighted harmonic mean of secants 2/3 and 0.4
        let (h0, h1, s0, s1) = (0.75, 1.25, 2.0 / 3.0, 0.4);
        let (w1, w2) = (2.0 * h1 + h0, h1 + 2.0 * h0);
        let d1 = (w1 + w2) / (w1 / s0 + w2 / s1);
        let eps = 1e-7;
        let num = (p.eval(1.0 + eps) - p.eval(1.0 - eps)) / (2.0 * eps);
        assert!((num - d1).abs() < 1e-6, "{num} {d1}");
        for (t, tol) in [(0.5, 0.05), (1.5, 0.02), (3.0, 0.01)] {
            assert!((p.eval(t) - t.sqrt()).abs() < tol, "{t}");
        }
    }

    #[test]
    fn rejects_bad_knots() {
        assert!(Pchip::new(&[0.0], &[1.0]).is_err());
        assert!(Pchip::new(&[0.0, 0.0], &[1.0, 2.0]).is_err());
        assert!(Pchip::new(&[0.0, f64::NAN], &[1.0, 2.0]).is_err());
    }
}
