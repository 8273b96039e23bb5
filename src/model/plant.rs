//! `Tf` (a rational transfer function) and `Plant` (a rational part times an exact delay).
//!
//! `G(s) = B(s)/A(s) * exp(-theta s)`, time in seconds, frequency in rad/s. The delay is kept
//! exact everywhere; a Padé approximation exists only through [`Plant::pade`].

use super::poly::{fmt_num, Poly};
use super::ModelError;
use num_complex::Complex64;
use serde::Serialize;

/// A rational transfer function `num(s)/den(s)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Tf {
    pub num: Poly,
    pub den: Poly,
}

impl Tf {
    /// A rational function; the denominator must be non-zero and all coefficients finite.
    pub fn new(num: Poly, den: Poly) -> Result<Tf, ModelError> {
        if den.is_zero() {
            return Err(ModelError::ZeroDenominator);
        }
        if !num.is_finite() || !den.is_finite() {
            return Err(ModelError::NonFiniteCoefficient);
        }
        Ok(Tf { num, den }.cancel_origin())
    }

    /// The constant `k`.
    pub fn gain(k: f64) -> Tf {
        Tf {
            num: Poly::constant(k),
            den: Poly::constant(1.0),
        }
    }

    /// Remove common factors `s^k` exactly (they are structural, not numerical).
    fn cancel_origin(self) -> Tf {
        let k = self.num.zeros_at_origin().min(self.den.zeros_at_origin());
        if k == 0 || self.num.is_zero() {
            return self;
        }
        Tf {
            num: self.num.shift_down(k),
            den: self.den.shift_down(k),
        }
    }

    pub fn eval_jw(&self, w: f64) -> Complex64 {
        self.num.eval_jw(w) / self.den.eval_jw(w)
    }

    pub fn eval(&self, s: Complex64) -> Complex64 {
        self.num.eval_complex(s) / self.den.eval_complex(s)
    }

    pub fn mul(&self, o: &Tf) -> Tf {
        Tf {
            num: self.num.mul(&o.num),
            den: self.den.mul(&o.den),
        }
        .cancel_origin()
    }

    pub fn add(&self, o: &Tf) -> Tf {
        Tf {
            num: self.num.mul(&o.den).add(&o.num.mul(&self.den)),
            den: self.den.mul(&o.den),
        }
        .cancel_origin()
    }

    pub fn scale(&self, k: f64) -> Tf {
        Tf {
            num: self.num.scale(k),
            den: self.den.clone(),
        }
    }

    /// `deg den - deg num` (negative for improper functions); `None` for the zero function.
    pub fn relative_degree(&self) -> Option<i64> {
        Some(self.den.degree()? as i64 - self.num.degree()? as i64)
    }

    /// Number of poles at exactly `s = 0`.
    pub fn integrators(&self) -> usize {
        self.den.zeros_at_origin()
    }

    /// Value at `s = 0`, `None` where a pole sits at the origin.
    pub fn dc_value(&self) -> Option<f64> {
        let d = self.den.coeff(0);
        if d == 0.0 {
            None
        } else {
            Some(self.num.coeff(0) / d)
        }
    }

    /// The limit as `s -> inf` (0 for strictly proper), `None` for improper.
    pub fn high_frequency_value(&self) -> Option<f64> {
        match self.relative_degree() {
            None => Some(0.0),
            Some(r) if r > 0 => Some(0.0),
            Some(0) => Some(self.num.leading() / self.den.leading()),
            _ => None,
        }
    }

    pub fn poles(&self) -> Vec<Complex64> {
        self.den.roots()
    }

    pub fn zeros(&self) -> Vec<Complex64> {
        self.num.roots()
    }
}

/// A linear process model: a proper rational part and an exact input delay `delay >= 0` (s).
#[derive(Clone, Debug, PartialEq)]
pub struct Plant {
    pub tf: Tf,
    pub delay: f64,
}

/// Stability class of a plant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlantClass {
    /// Every pole in the open left half plane.
    Stable,
    /// Poles at the origin, none in the right half plane.
    Integrating,
    /// At least one pole in the open right half plane.
    Unstable,
    /// Poles on the imaginary axis away from the origin (oscillators), none in the RHP.
    Marginal,
}

impl PlantClass {
    pub fn as_str(&self) -> &'static str {
        match self {
            PlantClass::Stable => "stable",
            PlantClass::Integrating => "integrating",
            PlantClass::Unstable => "unstable",
            PlantClass::Marginal => "marginal",
        }
    }
}

/// The three dynamic types of unstable plants (METHODS 10.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum UnstableType {
    /// One real RHP pole.
    I,
    /// Two real RHP poles.
    II,
    /// A complex RHP pair.
    III,
    /// More than two RHP poles, or other combinations.
    Other,
}

/// Relative tolerance for deciding that a pole lies on the imaginary axis.
pub const AXIS_TOL: f64 = 1e-9;

impl Plant {
    /// A plant `num/den * exp(-delay s)`; rejects NaN, negative delays, zero and improper models.
    pub fn new(num: Poly, den: Poly, delay: f64) -> Result<Plant, ModelError> {
        if delay.is_nan() || delay.is_infinite() {
            return Err(ModelError::NonFiniteDelay { value: delay });
        }
        if delay < 0.0 {
            return Err(ModelError::NegativeDelay { value: delay });
        }
        let tf = Tf::new(num, den)?;
        if tf.num.is_zero() {
            return Err(ModelError::ZeroPlant);
        }
        let nd = tf.num.degree().unwrap_or(0);
        let dd = tf.den.degree().unwrap_or(0);
        if nd > dd {
            return Err(ModelError::Improper {
                num_degree: nd,
                den_degree: dd,
            });
        }
        Ok(Plant { tf, delay })
    }

    /// A delay-free plant from a rational function.
    pub fn rational(tf: Tf) -> Result<Plant, ModelError> {
        Plant::new(tf.num, tf.den, 0.0)
    }

    /// Parse an engineer's expression such as `"exp(-0.5s)/((2s-1)(0.5s+1))"`.
    pub fn parse(expr: &str) -> Result<Plant, ModelError> {
        super::parse::parse_plant(expr)
    }

    /// FOPDT `K exp(-theta s)/(tau s + 1)`.
    pub fn fopdt(k: f64, tau: f64, theta: f64) -> Result<Plant, ModelError> {
        Plant::new(Poly::constant(k), Poly::new(vec![1.0, tau]), theta)
    }

    /// `G(j w)` with the exact delay factor.
    #[inline]
    pub fn freq_response(&self, w: f64) -> Complex64 {
        let r = self.tf.eval_jw(w);
        if self.delay == 0.0 {
            r
        } else {
            r * Complex64::from_polar(1.0, -w * self.delay)
        }
    }

    /// `G(s)` at a complex point, with the exact delay.
    pub fn eval(&self, s: Complex64) -> Complex64 {
        self.tf.eval(s) * (-s * self.delay).exp()
    }

    pub fn poles(&self) -> Vec<Complex64> {
        self.tf.poles()
    }

    pub fn zeros(&self) -> Vec<Complex64> {
        self.tf.zeros()
    }

    pub fn integrators(&self) -> usize {
        self.tf.integrators()
    }

    /// Poles in the open right half plane (counted with multiplicity).
    pub fn rhp_poles(&self) -> usize {
        count_rhp(&self.poles())
    }

    /// `G(0)`, or `None` for integrating plants.
    pub fn static_gain(&self) -> Option<f64> {
        self.tf.dc_value()
    }

    /// For a plant with `m` integrators, `lim s->0 s^m G(s)` (the velocity gain for m = 1).
    pub fn integrating_gain(&self) -> f64 {
        let m = self.integrators();
        self.tf.num.coeff(0) / self.tf.den.coeff(m)
    }

    pub fn class(&self) -> PlantClass {
        let poles = self.poles();
        if count_rhp(&poles) > 0 {
            PlantClass::Unstable
        } else if poles.iter().any(|p| on_axis(*p) && p.norm() != 0.0) {
            PlantClass::Marginal
        } else if self.integrators() > 0 {
            PlantClass::Integrating
        } else {
            PlantClass::Stable
        }
    }

    /// The dynamic type of an unstable plant (METHODS 10.1), `None` for the others.
    pub fn unstable_type(&self) -> Option<UnstableType> {
        let rhp: Vec<Complex64> = self.poles().into_iter().filter(|p| is_rhp(*p)).collect();
        match rhp.len() {
            0 => None,
            1 => Some(UnstableType::I),
            2 if rhp.iter().all(|p| p.im == 0.0) => Some(UnstableType::II),
            2 => Some(UnstableType::III),
            _ => Some(UnstableType::Other),
        }
    }

    /// The series connection `self * other` (delays add).
    pub fn series(&self, other: &Plant) -> Plant {
        Plant {
            tf: self.tf.mul(&other.tf),
            delay: self.delay + other.delay,
        }
    }

    /// An expression that [`Plant::parse`] reads back to the same model.
    pub fn to_expression(&self) -> String {
        let num = self.tf.num.to_string();
        let den = self.tf.den.to_string();
        let mut parts: Vec<String> = Vec::new();
        let single_term = !num.trim_start_matches('-').contains([' ', '+']);
        if num != "1" || self.delay == 0.0 {
            parts.push(if single_term {
                num.clone()
            } else {
                format!("({num})")
            });
        }
        if self.delay > 0.0 {
            let d = if self.delay == 1.0 {
                "exp(-s)".to_string()
            } else {
                format!("exp(-{}*s)", fmt_num(self.delay))
            };
            parts.push(d);
        }
        let mut out = parts.join("*");
        if den != "1" {
            out.push_str(&format!("/({den})"));
        }
        out
    }

    /// The rational `(num, den)` of a Padé approximation of the delay of order `n` (diagonal),
    /// multiplied into the rational part. Only for callers that ask for it.
    pub fn pade(&self, n: usize) -> Tf {
        if self.delay == 0.0 || n == 0 {
            return self.tf.clone();
        }
        // exp(-x) ~ P(-x)/P(x) with P(x) = sum_k (2n-k)! n! / ((2n)! k! (n-k)!) x^k
        let mut pc = Vec::with_capacity(n + 1);
        let mut c = 1.0;
        for k in 0..=n {
            if k > 0 {
                c *= (n - k + 1) as f64 / (k as f64 * (2 * n - k + 1) as f64);
            }
            pc.push(c * self.delay.powi(k as i32));
        }
        let den = Poly::new(pc.clone());
        let num = Poly::new(
            pc.iter()
                .enumerate()
                .map(|(k, &a)| if k % 2 == 1 { -a } else { a })
                .collect(),
        );
        self.tf.mul(&Tf { num, den })
    }
}

impl std::fmt::Display for Plant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.to_expression())
    }
}

/// Scale used for the on-axis test of a root.
fn on_axis(p: Complex64) -> bool {
    p.re.abs() <= AXIS_TOL * p.norm().max(1.0)
}

/// True for a root in the open right half plane (not on the axis within tolerance).
pub fn is_rhp(p: Complex64) -> bool {
    p.re > 0.0 && !on_axis(p)
}

pub fn count_rhp(roots: &[Complex64]) -> usize {
    roots.iter().filter(|p| is_rhp(**p)).count()
}

/// True for a root on the imaginary axis away from the origin.
pub fn is_on_axis_nonzero(p: Complex64) -> bool {
    on_axis(p) && p.norm() > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delay_response_is_exact() {
        let g = Plant::new(Poly::constant(1.0), Poly::constant(1.0), 0.7).unwrap();
        for &w in &[0.0, 0.1, 1.0, 10.0, 123.4] {
            let e = Complex64::from_polar(1.0, -0.7 * w);
            assert!((g.freq_response(w) - e).norm() < 1e-15);
        }
    }

    #[test]
    fn classification() {
        let p = |e: &str| Plant::parse(e).unwrap();
        assert_eq!(p("exp(-s)/(s+1)").class(), PlantClass::Stable);
        assert_eq!(p("1/(s(s+1))").class(), PlantClass::Integrating);
        assert_eq!(p("exp(-0.4s)/(s-1)").class(), PlantClass::Unstable);
        assert_eq!(p("exp(-0.4s)/(s-1)").unstable_type(), Some(UnstableType::I));
        assert_eq!(
            p("(3s+1)/((2s-1)(s-1))").unstable_type(),
            Some(UnstableType::II)
        );
        assert_eq!(
            p("(2s+1)/(s^2-0.4s+1)").unstable_type(),
            Some(UnstableType::III)
        );
        assert_eq!(p("1/(s^2+1)").class(), PlantClass::Marginal);
        assert_eq!(p("1/(s^2+1)").static_gain(), Some(1.0));
        assert_eq!(p("2/(s(3s+1))").integrating_gain(), 2.0);
    }

    #[test]
    fn invalid_plants_are_rejected() {
        assert!(matches!(
            Plant::new(Poly::constant(1.0), Poly::new(vec![1.0, 1.0]), -0.1),
            Err(ModelError::NegativeDelay { .. })
        ));
        assert!(matches!(
            Plant::new(Poly::constant(1.0), Poly::new(vec![1.0, 1.0]), f64::NAN),
            Err(ModelError::NonFiniteDelay { .. })
        ));
        assert!(matches!(
            Plant::new(
                Poly::new(vec![0.0, 0.0, 1.0]),
                Poly::new(vec![1.0, 1.0]),
                0.0
            ),
            Err(ModelError::Improper { .. })
        ));
    }

    #[test]
    fn pade_matches_delay_at_low_frequency() {
        let g = Plant::parse("exp(-0.5s)/(s+1)").unwrap();
        let p = g.pade(3);
        for &w in &[0.01, 0.1, 1.0] {
            assert!((p.eval_jw(w) - g.freq_response(w)).norm() < 1e-6);
        }
    }

    #[test]
    fn expression_round_trip() {
        for e in [
            "exp(-0.4*s)/(s-1)",
            "2*exp(-s)/((10s+1)(s+1))",
            "(3s+1)/(s^2-0.4s+1)",
            "1/s^2",
        ] {
            let g = Plant::parse(e).unwrap();
            let h = Plant::parse(&g.to_expression()).unwrap();
            assert_eq!(g, h, "{e} -> {}", g.to_expression());
        }
    }

    /// `Tf` from descending coefficients (tests only).
    fn tf(num: &[f64], den: &[f64]) -> Tf {
        Tf::new(Poly::from_descending(num), Poly::from_descending(den)).unwrap()
    }

    fn close(a: Complex64, b: Complex64) -> bool {
        (a - b).norm() <= 1e-14 * (1.0 + b.norm())
    }

    /// Sorted by real, then imaginary part.
    fn sorted(mut v: Vec<Complex64>) -> Vec<Complex64> {
        v.sort_by(|a, b| (a.re, a.im).partial_cmp(&(b.re, b.im)).unwrap());
        v
    }

    #[test]
    fn common_powers_of_s_cancel_exactly() {
        // 2s / (3s^3 + s^2) = 2 / (3s^2 + s): one factor s removed from both
        let t = tf(&[2.0, 0.0], &[3.0, 1.0, 0.0, 0.0]);
        assert_eq!(t.num.coeffs(), &[2.0]);
        assert_eq!(t.den.coeffs(), &[0.0, 1.0, 3.0]);
        assert_eq!(t.integrators(), 1);
        // the product s * 1/(s(s+1)) cancels to 1/(s+1)
        let p = tf(&[1.0, 0.0], &[1.0]).mul(&tf(&[1.0], &[1.0, 1.0, 0.0]));
        assert_eq!(p.num.coeffs(), &[1.0]);
        assert_eq!(p.den.coeffs(), &[1.0, 1.0]);
        assert_eq!(Tf::gain(-2.5).num.coeffs(), &[-2.5]);
        assert_eq!(Tf::gain(-2.5).den.coeffs(), &[1.0]);
    }

    #[test]
    fn rational_values_by_hand() {
        // 1/(s+1) at s = j: 1/(1+j) = (1-j)/2
        let g = tf(&[1.0], &[1.0, 1.0]);
        assert!(close(g.eval_jw(1.0), Complex64::new(0.5, -0.5)));
        // (s+3)/(s+1) at s = 1+j: (4+j)/(2+j) = (4+j)(2-j)/5 = (9-2j)/5
        let h = tf(&[1.0, 3.0], &[1.0, 1.0]);
        assert!(close(
            h.eval(Complex64::new(1.0, 1.0)),
            Complex64::new(1.8, -0.4)
        ));
        // (s+3)/(s+1) + 2/(s+2) = (s^2 + 7s + 8)/((s+1)(s+2))
        let sum = h.add(&tf(&[2.0], &[1.0, 2.0]));
        assert_eq!(sum.num.coeffs(), &[8.0, 7.0, 1.0]);
        assert_eq!(sum.den.coeffs(), &[2.0, 3.0, 1.0]);
        // products multiply numerators and denominators
        let prod = h.mul(&tf(&[2.0], &[1.0, 2.0]));
        assert_eq!(prod.num.coeffs(), &[6.0, 2.0]);
        assert_eq!(prod.den.coeffs(), &[2.0, 3.0, 1.0]);
        let sc = h.scale(-3.0);
        assert_eq!(sc.num.coeffs(), &[-9.0, -3.0]);
        assert_eq!(sc.den.coeffs(), &[1.0, 1.0]);
    }

    #[test]
    fn degrees_gains_and_limits() {
        // (s+1)/(s^3 + 2s^2 + 3s + 4): relative degree 3 - 1 = 2
        let g = tf(&[1.0, 1.0], &[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(g.relative_degree(), Some(2));
        assert_eq!(g.high_frequency_value(), Some(0.0));
        // strictly proper by one: limit 0
        assert_eq!(tf(&[1.0], &[1.0, 1.0]).high_frequency_value(), Some(0.0));
        // biproper (2s + 1)/(4s + 3): relative degree 0, limit 2/4
        let b = tf(&[2.0, 1.0], &[4.0, 3.0]);
        assert_eq!(b.relative_degree(), Some(0));
        assert_eq!(b.high_frequency_value(), Some(0.5));
        // improper s^2/(s+1): no limit
        let imp = tf(&[1.0, 0.0, 0.0], &[1.0, 1.0]);
        assert_eq!(imp.relative_degree(), Some(-1));
        assert_eq!(imp.high_frequency_value(), None);
        // the zero function: no relative degree, limit 0
        let z = Tf::new(Poly::new(vec![]), Poly::constant(1.0)).unwrap();
        assert_eq!(z.relative_degree(), None);
        assert_eq!(z.high_frequency_value(), Some(0.0));
        // 6/(s+4): G(0) = 1.5; an integrator has none
        assert_eq!(tf(&[6.0], &[1.0, 4.0]).dc_value(), Some(1.5));
        assert_eq!(tf(&[6.0], &[1.0, 4.0, 0.0]).dc_value(), None);
        // 1/(s^2 (s+1)): two integrators
        assert_eq!(tf(&[1.0], &[1.0, 1.0, 0.0, 0.0]).integrators(), 2);
    }

    #[test]
    fn poles_zeros_and_counts() {
        // (s + 2)/((s + 1)(s - 3)(s - 5)): poles -1, 3, 5; zero -2
        let g = Plant::rational(tf(&[1.0, 2.0], &[1.0, -7.0, 7.0, 15.0])).unwrap();
        let p = sorted(g.poles());
        let want = [-1.0, 3.0, 5.0];
        assert_eq!(p.len(), 3);
        for (a, b) in p.iter().zip(want) {
            assert!(close(*a, Complex64::new(b, 0.0)), "{a} vs {b}");
        }
        let z = g.zeros();
        assert_eq!(z.len(), 1);
        assert!(close(z[0], Complex64::new(-2.0, 0.0)));
        assert_eq!(g.tf.poles().len(), 3);
        assert_eq!(g.tf.zeros().len(), 1);
        assert_eq!(g.rhp_poles(), 2);
        assert_eq!(g.unstable_type(), Some(UnstableType::II));
        // three RHP poles: the "other" type
        let o = Plant::parse("1/((s-1)(s-2)(s-3))").unwrap();
        assert_eq!(o.unstable_type(), Some(UnstableType::Other));
        assert_eq!(Plant::parse("1/(s+1)").unwrap().unstable_type(), None);
        assert_eq!(Plant::parse("1/(s^2(s+1))").unwrap().integrators(), 2);
        // 4/(s(3s + 2)): lim s G(s) = 4/2
        assert_eq!(Plant::parse("4/(s(3s+2))").unwrap().integrating_gain(), 2.0);
        assert_eq!(Plant::parse("4/(s(3s+2))").unwrap().static_gain(), None);
        assert_eq!(Plant::parse("6/(s+4)").unwrap().static_gain(), Some(1.5));
        assert_eq!(
            Plant::parse("1/(s(s^2+1))").unwrap().class(),
            PlantClass::Marginal
        );
    }

    #[test]
    fn class_names() {
        assert_eq!(PlantClass::Stable.as_str(), "stable");
        assert_eq!(PlantClass::Integrating.as_str(), "integrating");
        assert_eq!(PlantClass::Unstable.as_str(), "unstable");
        assert_eq!(PlantClass::Marginal.as_str(), "marginal");
    }

    #[test]
    fn constructors_and_exact_delay() {
        let g = Plant::fopdt(2.0, 3.0, 0.5).unwrap();
        assert_eq!(g.tf.num.coeffs(), &[2.0]);
        assert_eq!(g.tf.den.coeffs(), &[1.0, 3.0]);
        assert_eq!(g.delay, 0.5);
        let r = Plant::rational(tf(&[2.0], &[3.0, 1.0])).unwrap();
        assert_eq!(r, Plant::fopdt(2.0, 3.0, 0.0).unwrap());
        let p = Plant::parse("2*exp(-0.5s)/(3s+1)").unwrap();
        assert_eq!(p, g);
        // 2/(1 + 3j w) * exp(-0.5 j w) at w = 2: 2/(1+6j) * exp(-j)
        let want = Complex64::new(2.0, 0.0) / Complex64::new(1.0, 6.0)
            * Complex64::new(1f64.cos(), -(1f64.sin()));
        assert!(close(g.freq_response(2.0), want));
        // G(s) at s = 1 + j: 2/(4 + 3j) * exp(-0.5 (1 + j))
        let s = Complex64::new(1.0, 1.0);
        let want = Complex64::new(2.0, 0.0) / Complex64::new(4.0, 3.0)
            * Complex64::from_polar((-0.5f64).exp(), -0.5);
        assert!(close(g.eval(s), want), "{} vs {want}", g.eval(s));
        // delays add in series: 0.5 + 0.25
        let h = Plant::parse("exp(-0.25s)/(s+1)").unwrap();
        let gh = g.series(&h);
        assert_eq!(gh.delay, 0.75);
        assert_eq!(gh.tf.den.coeffs(), &[1.0, 4.0, 3.0]);
    }

    #[test]
    fn expressions_are_exact_strings() {
        let e = |s: &str| Plant::parse(s).unwrap().to_expression();
        assert_eq!(e("exp(-0.4s)/(s-1)"), "exp(-0.4*s)/(s - 1)");
        assert_eq!(e("2exp(-s)/(s+1)"), "2*exp(-s)/(s + 1)");
        assert_eq!(e("(3s+1)/(s^2+1)"), "(3*s + 1)/(s^2 + 1)");
        assert_eq!(e("(3s+1)exp(-2s)/(s^2+1)"), "(3*s + 1)*exp(-2*s)/(s^2 + 1)");
        assert_eq!(e("-2/(s+1)"), "-2/(s + 1)");
        assert_eq!(e("-2s/(s+1)"), "-2*s/(s + 1)");
        assert_eq!(e("1/(s+1)"), "1/(s + 1)");
        assert_eq!(e("2"), "2");
        assert_eq!(e("exp(-3s)"), "exp(-3*s)");
        let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
        assert_eq!(format!("{g}"), "exp(-0.4*s)/(s - 1)");
    }

    #[test]
    fn pade_coefficients() {
        // diagonal Padé of exp(-x): P(x) = 1 + x/2 + x^2/12 (n = 2),
        // 1 + x/2 + x^2/10 + x^3/120 (n = 3); x = theta s with theta = 0.5
        let g = Plant::new(Poly::constant(1.0), Poly::constant(1.0), 0.5).unwrap();
        let c = |t: &Tf| (t.num.coeffs().to_vec(), t.den.coeffs().to_vec());
        let eq = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-15)
        };
        let (n2, d2) = c(&g.pade(2));
        assert!(eq(&d2, &[1.0, 0.25, 0.25 / 12.0]), "{d2:?}");
        assert!(eq(&n2, &[1.0, -0.25, 0.25 / 12.0]), "{n2:?}");
        let (n3, d3) = c(&g.pade(3));
        assert!(eq(&d3, &[1.0, 0.25, 0.025, 0.125 / 120.0]), "{d3:?}");
        assert!(eq(&n3, &[1.0, -0.25, 0.025, -0.125 / 120.0]), "{n3:?}");
        let (n1, d1) = c(&g.pade(1));
        assert!(eq(&d1, &[1.0, 0.25]) && eq(&n1, &[1.0, -0.25]));
        // order 0 or no delay: the rational part itself
        assert_eq!(g.pade(0), g.tf);
        let r = Plant::parse("1/(s+1)").unwrap();
        assert_eq!(r.pade(3), r.tf);
        // ... exactly as stored, even an uncancelled s/(s(s+1)) built field by field (a product
        // with the Padé factor would cancel the s)
        let raw = Tf {
            num: Poly::new(vec![0.0, 1.0]),
            den: Poly::new(vec![0.0, 1.0, 1.0]),
        };
        for (delay, n) in [(1.0, 0), (0.0, 2)] {
            let g = Plant {
                tf: raw.clone(),
                delay,
            };
            assert_eq!(g.pade(n), raw, "delay {delay}, n {n}");
        }
    }

    #[test]
    fn axis_and_rhp_tests() {
        let c = Complex64::new;
        // |re| <= 1e-9 max(|p|, 1): 2e-9 at |p| ~ 5 is on the axis (tolerance 5e-9)
        assert!(is_on_axis_nonzero(c(2e-9, 5.0)));
        assert!(is_on_axis_nonzero(c(0.0, 2.0)));
        assert!(!is_on_axis_nonzero(c(0.0, 0.0)));
        assert!(!is_on_axis_nonzero(c(-0.5, 1.0)));
        assert!(!is_on_axis_nonzero(c(2e-9, 1.0)));
        assert!(is_rhp(c(1.0, 0.0)));
        assert!(is_rhp(c(1e-6, 1.0)));
        assert!(!is_rhp(c(2e-9, 5.0)));
        assert!(!is_rhp(c(-1.0, 0.0)));
        assert!(!is_rhp(c(0.0, 0.0)));
        assert_eq!(count_rhp(&[c(1.0, 0.0), c(-1.0, 0.0), c(2.0, 3.0)]), 2);
        assert_eq!(count_rhp(&[]), 0);
    }
}
