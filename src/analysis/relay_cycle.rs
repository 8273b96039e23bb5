//! The exact symmetric relay limit cycle of a delayed plant (Tsypkin-type periodic solution,
//! METHODS 3.5 and 10.4), for the relay-stabilisability check and as the prediction a relay
//! experiment is compared with.
//!
//! Loop: `u = +h` while `e = -y > eps`, `-h` while `e < -eps` (set point 0, negative feedback),
//! plant `G = c (sI - F)^-1 g + d` with input delay `theta`. A symmetric orbit of half period
//! `T > theta` starts where the relay switches to `+h` (`y(0) = -eps`, falling); the plant input
//! is `-h` on `[0, theta)` and `+h` on `[theta, T)`, and symmetry gives `x(T) = -x(0)`:
//! `(e^{FT} + I) x0 = h [e^{F(T-theta)} Gamma(theta) - Gamma(T - theta)]`,
//! `Gamma(t) = int_0^t e^{F s} ds g`. The half period solves `y(0; T) = -eps`. A root is accepted
//! only if (i) `y < eps` on `(0, T)` (no earlier switch), (ii) `y` reaches `eps` rising at `T`,
//! (iii) the half-period map `x0 -> -x(T(x0))` is locally stable: its Jacobian
//! `-(I - xdot c / (c xdot)) e^{FT}` (exact, the delay line holds one level when `T > theta`) has
//! spectral radius below 1. Amplitudes scale with `h`; the period does not (eps = 0).

use crate::model::{Plant, StateSpace};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// A relay limit cycle (for relay amplitude `h`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RelayCycle {
    pub period: f64,
    pub frequency: f64,
    /// Half the peak-to-peak output over the cycle.
    pub amplitude: f64,
    /// The describing-function gain `4 h / (pi a)`.
    pub describing_gain: f64,
    /// Spectral radius of the half-period map's Jacobian (< 1: stable).
    pub spectral_radius: f64,
    pub relay_amplitude: f64,
    pub hysteresis: f64,
}

/// Why no admissible, stable cycle was found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NoCycle {
    pub reason: String,
    /// Candidate half periods rejected and why (`T`, reason).
    pub rejected: Vec<(f64, String)>,
}

/// Piecewise-constant-input propagation of `x' = F x + g w`.
struct Zoh {
    f: DMatrix<f64>,
    g: DVector<f64>,
}

impl Zoh {
    /// `(e^{Ft}, Gamma(t))`.
    fn at(&self, t: f64) -> (DMatrix<f64>, DVector<f64>) {
        let n = self.f.nrows();
        let mut big = DMatrix::<f64>::zeros(n + 1, n + 1);
        big.view_mut((0, 0), (n, n)).copy_from(&(&self.f * t));
        big.view_mut((0, n), (n, 1)).copy_from(&(&self.g * t));
        let e = big.exp();
        (
            e.view((0, 0), (n, n)).into_owned(),
            e.view((0, n), (n, 1)).column(0).into_owned(),
        )
    }
}

struct Orbit {
    x0: DVector<f64>,
}

/// The symmetric relay cycle of `g` under a relay of amplitude `h` and hysteresis `eps`.
/// `Ok(Err(NoCycle))` when none is admissible and stable (the relay does not stabilise the plant
/// or its oscillation is not a symmetric orbit with `T > theta`); `Err` for models without a
/// strictly causal realisation or with integrators in a form the check does not cover.
pub fn symmetric_relay_cycle(g: &Plant, h: f64, eps: f64) -> Result<RelayCycle, NoCycle> {
    let no = |reason: &str| NoCycle {
        reason: reason.into(),
        rejected: vec![],
    };
    if !(h > 0.0 && h.is_finite() && eps >= 0.0 && eps.is_finite()) {
        return Err(no("relay amplitude must be > 0 and hysteresis >= 0"));
    }
    let Some(ss) = StateSpace::from_tf(&g.tf) else {
        return Err(no("the model is improper"));
    };
    let n = ss.a.nrows();
    if n == 0 {
        // a pure delay K e^{-theta s}: the output is the delayed relay output, a square wave
        // that reaches the level by a jump theta after each switch (K > 0), or latches (K < 0)
        let k = ss.d;
        return if g.delay > 0.0 && k > 0.0 && k * h > eps {
            let period = 2.0 * g.delay;
            Ok(RelayCycle {
                period,
                frequency: 2.0 * std::f64::consts::PI / period,
                amplitude: k * h,
                describing_gain: 4.0 / (std::f64::consts::PI * k),
                spectral_radius: 0.0,
                relay_amplitude: h,
                hysteresis: eps,
            })
        } else {
            Err(no(
                "a static gain (or a pure delay of negative gain) has no relay cycle",
            ))
        };
    }
    if ss.d != 0.0 && g.delay == 0.0 {
        return Err(no(
            "a biproper loop without delay slides on the switching surface",
        ));
    }
    let theta = g.delay;
    let zoh = Zoh {
        f: ss.a.clone(),
        g: ss.b.clone(),
    };
    let c = &ss.c;
    let d = ss.d;
    let eye = DMatrix::<f64>::identity(n, n);
    // x0(T); None where e^{FT} + I is singular (a pole at j pi/T)
    let orbit = |t: f64| -> Option<Orbit> {
        let (phi_t, _) = zoh.at(t);
        let (phi_r, gam_r) = zoh.at(t - theta);
        let (_, gam_d) = zoh.at(theta);
        let rhs = (&phi_r * &gam_d - &gam_r) * h;
        let lu = (&phi_t + &eye).lu();
        let x0 = lu.solve(&rhs)?;
        Some(Orbit { x0 })
    };
    // the switching function y(0; T) + eps, with y(0) = c x0 + d (-h)
    let s_of = |t: f64| -> Option<f64> { orbit(t).map(|o| c.dot(&o.x0) - d * h + eps) };
    // time scale: the slowest pole, the delay and the fastest pole set the scan
    let poles = g.poles();
    let slow = poles
        .iter()
        .map(|p| p.norm())
        .filter(|v| *v > 1e-9)
        .fold(f64::INFINITY, f64::min);
    let fast = poles.iter().map(|p| p.norm()).fold(0.0, f64::max);
    let t_hi = 10.0 * (theta + if slow.is_finite() { 4.0 / slow } else { 4.0 });
    let t_lo = theta + 1e-9 * t_hi.max(1e-12);
    let n_scan = 3000usize;
    // geometric spacing from the smaller of the delay and the fastest time scale
    // (the half period can be a small multiple of a tiny delay: start within 1e-3 of it)
    let offset = (1e-3 / fast.max(1e-9))
        .min(1e-3 * t_hi)
        .min(if theta > 0.0 {
            1e-3 * theta
        } else {
            f64::INFINITY
        });
    let first = (theta.max(0.0) + offset).max(t_lo);
    let grid: Vec<f64> = (0..=n_scan)
        .map(|i| first * (t_hi / first).powf(i as f64 / n_scan as f64))
        .collect();
    let vals: Vec<Option<f64>> = grid.iter().map(|&t| s_of(t)).collect();
    let mut rejected = Vec::new();
    for i in 1..grid.len() {
        let (Some(a), Some(b)) = (vals[i - 1], vals[i]) else {
            continue;
        };
        if a * b > 0.0 {
            continue;
        }
        // a sign change; skip jumps through a singular e^{FT} + I (|s| large both sides)
        let (mut lo, mut hi) = (grid[i - 1], grid[i]);
        let flo = a;
        for _ in 0..100 {
            let m = 0.5 * (lo + hi);
            match s_of(m) {
                Some(v) if v * flo > 0.0 => lo = m,
                Some(_) => hi = m,
                None => break,
            }
        }
        let t = 0.5 * (lo + hi);
        let Some(o) = orbit(t) else { continue };
        if s_of(t).map_or(true, |v| v.abs() > 1e-6 * (1.0 + a.abs().min(b.abs()) + h)) {
            rejected.push((t, "a pole of the orbit equation, not a root".to_string()));
            continue;
        }
        match accept(&zoh, c, d, theta, h, eps, t, &o.x0) {
            Ok(cycle) => return Ok(cycle),
            Err(why) => rejected.push((t, why)),
        }
    }
    Err(NoCycle {
        reason: if rejected.is_empty() {
            format!("no symmetric periodic solution with half period in ({theta}, {t_hi:.4}]")
        } else {
            "every periodic solution found is inadmissible or unstable".into()
        },
        rejected,
    })
}

/// The acceptance conditions (i)-(iii) of the module doc at half period `t`.
#[allow(clippy::too_many_arguments)]
fn accept(
    zoh: &Zoh,
    c: &DVector<f64>,
    d: f64,
    theta: f64,
    h: f64,
    eps: f64,
    t: f64,
    x0: &DVector<f64>,
) -> Result<RelayCycle, String> {
    let n = x0.len();
    // the state on the orbit at time s in [0, t]
    let (phi_d, gam_d) = zoh.at(theta);
    let x_theta = &phi_d * x0 - &gam_d * h;
    let state = |s: f64| -> (DVector<f64>, f64) {
        if s < theta {
            let (p, gm) = zoh.at(s);
            (&p * x0 - gm * h, -h)
        } else {
            let (p, gm) = zoh.at(s - theta);
            (&p * &x_theta + gm * h, h)
        }
    };
    let m = 400usize;
    let y_at = |s: f64| {
        let (x, w) = state(s);
        c.dot(&x) + d * w
    };
    let (mut ymax, mut ymin) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut kmax, mut kmin) = (0usize, 0usize);
    let tol = 1e-9 * (1.0 + h);
    for k in 1..m {
        let s = t * k as f64 / m as f64;
        let y = y_at(s);
        if y > ymax {
            ymax = y;
            kmax = k;
        }
        if y < ymin {
            ymin = y;
            kmin = k;
        }
        if y >= eps + tol {
            return Err(format!(
                "y reaches the switching level before the half period (at t = {s:.4})"
            ));
        }
    }
    // the extremes between the grid points
    let bracket = |k: usize| {
        (
            t * (k as f64 - 1.0) / m as f64,
            t * (k as f64 + 1.0) / m as f64,
        )
    };
    let (a, b) = bracket(kmax);
    ymax = ymax.max(-crate::numeric::golden_min(|s| -y_at(s), a, b, 60).1);
    let (a, b) = bracket(kmin);
    ymin = ymin.min(crate::numeric::golden_min(y_at, a, b, 60).1);
    let (xt, _) = state(t);
    let xdot = &zoh.f * &xt + &zoh.g * h;
    let cx = c.dot(&xdot);
    if !(cx > 0.0) {
        return Err("the output does not cross the switching level rising".into());
    }
    // the mirrored half: the cycle's extremes are +-(ymin, ymax)
    let (p_t, _) = zoh.at(t);
    let proj = DMatrix::<f64>::identity(n, n) - &xdot * c.transpose() / cx;
    let jac = -(proj * p_t);
    let rho = jac
        .complex_eigenvalues()
        .iter()
        .map(|z| z.norm())
        .fold(0.0, f64::max);
    if !(rho < 1.0) {
        return Err(format!(
            "the periodic solution is unstable (spectral radius {rho:.4} of the half-period map)"
        ));
    }
    let amplitude = 0.5 * (ymax.max(-ymin) - ymin.min(-ymax));
    let period = 2.0 * t;
    Ok(RelayCycle {
        period,
        frequency: 2.0 * std::f64::consts::PI / period,
        amplitude,
        describing_gain: 4.0 * h / (std::f64::consts::PI * amplitude),
        spectral_radius: rho,
        relay_amplitude: h,
        hysteresis: eps,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cycle(expr: &str) -> Result<RelayCycle, NoCycle> {
        symmetric_relay_cycle(&Plant::parse(expr).unwrap(), 1.0, 0.0)
    }

    /// METHODS 3.5 closed forms: FOPDT `P = 2 tau ln(2 e^{theta/tau} - 1)`, `a = K h (1 -
    /// e^{-theta/tau})`; unstable FOPDT `P = 2 theta - 2 tau ln(2 - e^{theta/tau})`, `a = K h
    /// (e^{theta/tau} - 1)`.
    #[test]
    fn closed_forms() {
        let c = cycle("exp(-0.5*s)/(s+1)").unwrap();
        let p = 2.0 * (2.0 * 0.5f64.exp() - 1.0).ln();
        assert!((c.period - p).abs() < 1e-9 * p, "{c:?}");
        assert!((c.amplitude - (1.0 - (-0.5f64).exp())).abs() < 1e-9);
        let c = cycle("exp(-0.4*s)/(s-1)").unwrap();
        let p = 0.8 - 2.0 * (2.0 - 0.4f64.exp()).ln();
        assert!((c.period - p).abs() < 1e-9 * p, "{c:?}");
        assert!((c.amplitude - (0.4f64.exp() - 1.0)).abs() < 1e-9);
        // a half period just above a long delay (T = 5.69 < 2 theta) and a tiny delay's
        // (T = 2.0e-4, within 1e-3 of theta = 1e-4): the scan starts within 1e-3 theta of it
        for th in [5.0f64, 1e-4] {
            let c = cycle(&format!("exp(-{th}*s)/(s+1)")).unwrap();
            let p = 2.0 * (2.0 * th.exp_m1()).ln_1p();
            assert!((c.period - p).abs() < 1e-9 * p, "{th}: {c:?} against {p}");
            assert!((c.amplitude + (-th).exp_m1()).abs() < 1e-9, "{th}: {c:?}");
        }
        // a lag 1000 times faster than the delay: T = theta + tau ln(2 - e^(-theta/tau)) lies
        // 6.9e-4 theta above it, so the scan must start within 1e-3 tau of theta
        let c = cycle("exp(-1*s)/(0.001*s+1)").unwrap();
        let p = 2.0 + 0.002 * (2.0 - (-1000.0f64).exp()).ln();
        assert!((c.period - p).abs() < 1e-9 * p, "{c:?} against {p}");
        assert!((c.amplitude - 1.0).abs() < 1e-9, "{c:?}");
    }

    /// The symmetric orbit of `(d + sum_i r_i/(s + p_i)) e^{-theta s}` (real distinct poles)
    /// mode by mode, each `x' = -p x + r w` solved in closed form (input `-h` on `[0, theta)`,
    /// `+h` on `[theta, T)`, `x(T) = -x(0)`): a second method against the matrix exponentials
    /// of the code's companion realisation.
    struct Modal {
        modes: Vec<(f64, f64)>,
        d: f64,
        theta: f64,
        h: f64,
    }

    impl Modal {
        fn x0(&self, t: f64) -> Vec<f64> {
            let th = self.theta;
            self.modes
                .iter()
                .map(|&(r, p)| {
                    let (a, b) = ((-p * (t - th)).exp(), (-p * t).exp());
                    r * self.h / p * (2.0 * a - b - 1.0) / (1.0 + b)
                })
                .collect()
        }

        fn state(&self, x0: &[f64], s: f64) -> Vec<f64> {
            let th = self.theta;
            self.modes
                .iter()
                .zip(x0)
                .map(|(&(r, p), &x)| {
                    let k = r * self.h / p;
                    let e = |t: f64| (-p * t).exp();
                    if s < th {
                        e(s) * x - (1.0 - e(s)) * k
                    } else {
                        let xt = e(th) * x - (1.0 - e(th)) * k;
                        e(s - th) * xt + (1.0 - e(s - th)) * k
                    }
                })
                .collect()
        }

        fn y(&self, x0: &[f64], s: f64) -> f64 {
            let w = if s < self.theta { -self.h } else { self.h };
            self.state(x0, s).iter().sum::<f64>() + self.d * w
        }

        /// The first half period above theta + 1e-3 with `y(0) = -eps`: 20,000 log-spaced points to
        /// `t_hi`, then bisection.
        fn half_period(&self, eps: f64, t_hi: f64) -> f64 {
            let f = |t: f64| self.x0(t).iter().sum::<f64>() - self.d * self.h + eps;
            let first = self.theta + 1e-3;
            let n = 20000;
            let mut prev = first;
            for i in 1..=n {
                let t = first * (t_hi / first).powf(i as f64 / n as f64);
                if f(prev) * f(t) <= 0.0 {
                    let (mut a, mut b) = (prev, t);
                    for _ in 0..200 {
                        let m = 0.5 * (a + b);
                        if f(m) * f(a) > 0.0 {
                            a = m;
                        } else {
                            b = m;
                        }
                    }
                    return 0.5 * (a + b);
                }
                prev = t;
            }
            panic!("no half period below {t_hi}");
        }

        /// max |y| over the half period: 100,000 samples, the best refined by ternary search.
        fn amplitude(&self, t: f64) -> f64 {
            let x0 = self.x0(t);
            let n = 100_000;
            let g = |s: f64| self.y(&x0, s).abs();
            let k = (1..n)
                .max_by(|&a, &b| g(t * a as f64 / n as f64).total_cmp(&g(t * b as f64 / n as f64)))
                .unwrap();
            let (mut a, mut b) = (t * (k - 1) as f64 / n as f64, t * (k + 1) as f64 / n as f64);
            for _ in 0..200 {
                let (m1, m2) = (a + (b - a) / 3.0, b - (b - a) / 3.0);
                if g(m1) < g(m2) {
                    a = m1;
                } else {
                    b = m2;
                }
            }
            g(0.5 * (a + b)).max(g(t * k as f64 / n as f64))
        }

        /// The spectral radius of the half-period map `x0 -> -x(T(x0))` (`T(x0)`: where `y`
        /// next reaches `eps`, near `t`) from central differences of the map, for one or two
        /// modes (the eigenvalues of the 2 x 2 difference Jacobian from its trace and
        /// determinant).
        fn spectral_radius(&self, eps: f64, t: f64) -> f64 {
            let map = |x: &[f64]| -> Vec<f64> {
                let g = |s: f64| self.y(x, s) - eps;
                let (mut a, mut b) = (0.97 * t, 1.03 * t);
                assert!(g(a) < 0.0 && g(b) > 0.0);
                for _ in 0..200 {
                    let m = 0.5 * (a + b);
                    if g(m) < 0.0 {
                        a = m;
                    } else {
                        b = m;
                    }
                }
                self.state(x, 0.5 * (a + b)).iter().map(|v| -v).collect()
            };
            let x0 = self.x0(t);
            let n = x0.len();
            let dx = 1e-6;
            let mut jac = vec![vec![0.0; n]; n];
            for j in 0..n {
                let (mut xp, mut xm) = (x0.clone(), x0.clone());
                xp[j] += dx;
                xm[j] -= dx;
                let (fp, fm) = (map(&xp), map(&xm));
                for i in 0..n {
                    jac[i][j] = (fp[i] - fm[i]) / (2.0 * dx);
                }
            }
            match n {
                1 => jac[0][0].abs(),
                2 => {
                    let tr = jac[0][0] + jac[1][1];
                    let det = jac[0][0] * jac[1][1] - jac[0][1] * jac[1][0];
                    let disc = tr * tr - 4.0 * det;
                    if disc >= 0.0 {
                        (0.5 * tr.abs() + 0.5 * disc.sqrt()).abs()
                    } else {
                        det.sqrt()
                    }
                }
                _ => panic!("one or two modes"),
            }
        }
    }

    fn modal(modes: &[(f64, f64)], d: f64, theta: f64, h: f64) -> Modal {
        Modal {
            modes: modes.to_vec(),
            d,
            theta,
            h,
        }
    }

    /// Orbits of two- and three-mode plants (a RHP pole, a zero, no delay, a direct term of
    /// either sign, relay amplitudes 0.5 to 2.5, hysteresis 0 to 0.1) against the modal
    /// solution: half period, amplitude and, for one or two modes, the spectral radius of the
    /// half-period map from its difference Jacobian.
    #[test]
    fn orbits_match_the_modal_solution() {
        let third = 1.0 / 3.0;
        let cases: [(&str, Vec<(f64, f64)>, f64, f64, f64, f64); 10] = [
            (
                "exp(-0.3*s)/((s+1)*(s+2))",
                vec![(1.0, 1.0), (-1.0, 2.0)],
                0.0,
                0.3,
                1.0,
                0.0,
            ),
            (
                "exp(-0.3*s)/((s+1)*(s+2))",
                vec![(1.0, 1.0), (-1.0, 2.0)],
                0.0,
                0.3,
                2.5,
                0.05,
            ),
            (
                "exp(-0.1*s)/((s-1)*(s+2))",
                vec![(third, -1.0), (-third, 2.0)],
                0.0,
                0.1,
                1.0,
                0.0,
            ),
            (
                "(s+3)/((s-1)*(s+0.5))*exp(-0.05*s)",
                vec![(4.0 / 1.5, -1.0), (-2.5 / 1.5, 0.5)],
                0.0,
                0.05,
                1.0,
                0.0,
            ),
            (
                "1/((s+1)*(s+2)*(s+3))",
                vec![(0.5, 1.0), (-1.0, 2.0), (0.5, 3.0)],
                0.0,
                0.0,
                1.0,
                0.0,
            ),
            (
                "(0.2*s+1.2)/(s+1)*exp(-0.5*s)",
                vec![(1.0, 1.0)],
                0.2,
                0.5,
                1.0,
                0.0,
            ),
            (
                "(0.8-0.2*s)/(s+1)*exp(-0.5*s)",
                vec![(1.0, 1.0)],
                -0.2,
                0.5,
                1.0,
                0.0,
            ),
            (
                "(0.2*s+1.2)/(s+1)*exp(-0.5*s)",
                vec![(1.0, 1.0)],
                0.2,
                0.5,
                2.0,
                0.1,
            ),
            // 1/((s+1)(s+2)(s+3)) 100 times faster: the scan starts at 1e-3 of the fastest
            // time scale (1/300 s), below its half period 9.6e-3 s
            (
                "1/((s+100)*(s+200)*(s+300))",
                vec![(5e-5, 100.0), (-1e-4, 200.0), (5e-5, 300.0)],
                0.0,
                0.0,
                1.0,
                0.0,
            ),
            (
                "2*exp(-0.3*s)/(1.5*s+1)",
                vec![(2.0 / 1.5, 1.0 / 1.5)],
                0.0,
                0.3,
                0.5,
                0.1,
            ),
        ];
        for (expr, modes, d, theta, h, eps) in cases {
            let m = modal(&modes, d, theta, h);
            let t = m.half_period(eps, 40.0);
            let c = symmetric_relay_cycle(&Plant::parse(expr).unwrap(), h, eps)
                .unwrap_or_else(|e| panic!("{expr}: {e:?}"));
            assert!(
                (c.period - 2.0 * t).abs() < 1e-9 * t,
                "{expr}: {c:?} against {t}"
            );
            assert!(
                (c.frequency - std::f64::consts::PI / t).abs() < 1e-9 / t,
                "{expr}"
            );
            let a = m.amplitude(t);
            assert!(
                (c.amplitude - a).abs() < 1e-8 * (1.0 + a),
                "{expr}: {c:?} against {a}"
            );
            let dg = 4.0 * h / (std::f64::consts::PI * a);
            assert!((c.describing_gain - dg).abs() < 1e-7 * dg, "{expr}");
            assert_eq!((c.relay_amplitude, c.hysteresis), (h, eps));
            if modes.len() <= 2 {
                let rho = m.spectral_radius(eps, t);
                assert!(
                    (c.spectral_radius - rho).abs() < 1e-5,
                    "{expr}: {c:?} against {rho}"
                );
            } else {
                assert!(c.spectral_radius < 1.0);
            }
        }
        // the FOPDT with hysteresis in closed form: e^{-(T - theta)/tau} = (K h - eps)/(2 K h
        // - (K h - eps) e^{-theta/tau}), a = K h - (K h - eps) e^{-theta/tau} (K = 2, h = 1/2)
        let c = symmetric_relay_cycle(&Plant::parse("2*exp(-0.3*s)/(1.5*s+1)").unwrap(), 0.5, 0.1)
            .unwrap();
        let e = (-0.2f64).exp();
        let t = 0.3 + 1.5 * ((2.0 - 0.9 * e) / 0.9).ln();
        assert!((c.period - 2.0 * t).abs() < 1e-9 * t, "{c:?}");
        assert!((c.amplitude - (1.0 - 0.9 * e)).abs() < 1e-9, "{c:?}");
        assert!(c.spectral_radius < 1e-12);
    }

    /// Orbits the acceptance rejects, against the modal solution: (s - 0.5)/((s - 1)(s + 0.5))
    /// e^{-0.5 s} has one, unstable (spectral radius 2.047 from the difference Jacobian);
    /// 1/((s - 1)(s + 0.5)) e^{-0.5 s} one where y reaches the level before the half period.
    /// The unstable FOPDT with theta/tau > ln 2 and a first-order lag without delay have none.
    #[test]
    fn rejected_and_missing_orbits() {
        // (s - 0.5)/((s - 1)(s + 0.5)): residues 0.5/1.5 at 1, -1/-1.5 at -0.5
        let m = modal(&[(0.5 / 1.5, -1.0), (1.0 / 1.5, 0.5)], 0.0, 0.5, 1.0);
        let t = m.half_period(0.0, 40.0);
        let rho = m.spectral_radius(0.0, t);
        let e = cycle("(s-0.5)/((s-1)*(s+0.5))*exp(-0.5*s)").unwrap_err();
        assert_eq!(
            e.reason,
            "every periodic solution found is inadmissible or unstable"
        );
        assert_eq!(e.rejected.len(), 1, "{e:?}");
        let (t_code, why) = &e.rejected[0];
        assert!((t_code - t).abs() < 1e-9 * t, "{e:?} against {t}");
        assert!(
            why.contains(&format!("spectral radius {rho:.4}")),
            "{why} against {rho}"
        );
        assert!(rho > 2.0);
        // 1/((s - 1)(s + 0.5)): residues 1/1.5 at 1, -1/1.5 at -0.5; y > 0 before T
        let m = modal(&[(1.0 / 1.5, -1.0), (-1.0 / 1.5, 0.5)], 0.0, 0.5, 1.0);
        let t = m.half_period(0.0, 40.0);
        let x0 = m.x0(t);
        assert!((1..100).any(|k| m.y(&x0, t * k as f64 / 100.0) > 1e-3));
        let e = cycle("1/((s-1)*(s+0.5))*exp(-0.5*s)").unwrap_err();
        assert_eq!(e.rejected.len(), 1, "{e:?}");
        assert!((e.rejected[0].0 - t).abs() < 1e-9 * t, "{e:?} against {t}");
        assert!(e.rejected[0].1.contains("before the half period"), "{e:?}");
        // none: 2 e^{T - theta} - e^T - 1 < 0 for theta > ln 2; (e^{-T} - 1)/(1 + e^{-T}) < 0
        for (g, th) in [("exp(-0.7*s)/(s-1)", 0.7), ("1/(s+1)", 0.0)] {
            let e = cycle(g).unwrap_err();
            assert!(e.rejected.is_empty(), "{g}: {e:?}");
            let want = format!("no symmetric periodic solution with half period in ({th}, ");
            assert!(e.reason.starts_with(&want), "{g}: {e:?}");
        }
        // t_hi = 10 (theta + 4/slowest pole): 10 (0.7 + 4) = 47 for the first; 10 (1.5 + 4/0.5)
        // = 95 for exp(-1.5 s)/(2s - 1) (theta/tau = 0.75 > ln 2: none either)
        let e = cycle("exp(-1.5*s)/(2*s-1)").unwrap_err();
        assert!(
            e.reason.ends_with("(1.5, 95.0000]") && e.rejected.is_empty(),
            "{e:?}"
        );
        assert!(cycle("exp(-0.7*s)/(s-1)")
            .unwrap_err()
            .reason
            .ends_with("47.0000]"));
        assert!(cycle("1/(s+1)").unwrap_err().reason.ends_with("40.0000]"));
    }

    /// An undamped plant e^{-0.1 s}/(s^2 + 1): e^{FT} + I is singular where e^{jT} = -1, so
    /// the orbit equation's sign changes at T = (2k+1) pi (k = 0..6 below t_hi = 41) are poles,
    /// rejected as such; the roots between them are inadmissible (y reaches the level early).
    #[test]
    fn poles_of_the_orbit_equation_are_not_roots() {
        let e = cycle("exp(-0.1*s)/(s^2+1)").unwrap_err();
        let pi = std::f64::consts::PI;
        let poles: Vec<f64> = e
            .rejected
            .iter()
            .filter(|r| r.1 == "a pole of the orbit equation, not a root")
            .map(|r| r.0)
            .collect();
        assert_eq!(poles.len(), 7, "{e:?}");
        for (k, t) in poles.iter().enumerate() {
            assert!((t - (2 * k + 1) as f64 * pi).abs() < 1e-9, "{k}: {t}");
        }
        assert!(e
            .rejected
            .iter()
            .all(|r| poles.contains(&r.0) || r.1.contains("before the half period")));
        assert_eq!(e.rejected.len(), 13, "{e:?}");
    }

    /// A pure delay K e^{-theta s}: a square wave of amplitude K h and period 2 theta (the
    /// output jumps theta after each switch); none for K < 0, K h <= eps or no delay. Settings
    /// and models outside the method are refused with their reason.
    #[test]
    fn pure_delays_and_refused_inputs() {
        let g = Plant::parse("2*exp(-0.7*s)").unwrap();
        let c = symmetric_relay_cycle(&g, 0.5, 0.3).unwrap();
        let pi = std::f64::consts::PI;
        assert_eq!(c.period, 1.4);
        assert!((c.frequency - 2.0 * pi / 1.4).abs() < 1e-15);
        assert_eq!(c.amplitude, 1.0);
        assert!((c.describing_gain - 4.0 * 0.5 / (pi * 1.0)).abs() < 1e-15);
        assert_eq!(
            (c.spectral_radius, c.relay_amplitude, c.hysteresis),
            (0.0, 0.5, 0.3)
        );
        assert!(symmetric_relay_cycle(&g, 0.5, 0.99).is_ok());
        for (expr, h, eps) in [
            ("2*exp(-0.7*s)", 0.5, 1.0),
            ("-2*exp(-0.7*s)", 0.5, 0.0),
            ("2", 0.5, 0.0),
        ] {
            let e = symmetric_relay_cycle(&Plant::parse(expr).unwrap(), h, eps).unwrap_err();
            assert!(
                e.reason.starts_with("a static gain"),
                "{expr} {h} {eps}: {e:?}"
            );
        }
        let lag = Plant::parse("exp(-0.5*s)/(s+1)").unwrap();
        for (h, eps) in [
            (0.0, 0.0),
            (-1.0, 0.0),
            (f64::NAN, 0.0),
            (f64::INFINITY, 0.0),
            (1.0, -0.1),
            (1.0, f64::NAN),
            (1.0, f64::INFINITY),
        ] {
            let e = symmetric_relay_cycle(&lag, h, eps).unwrap_err();
            assert!(
                e.reason.starts_with("relay amplitude must be"),
                "{h} {eps}: {e:?}"
            );
        }
        let e = cycle("(s+2)/(s+1)").unwrap_err();
        assert!(e.reason.contains("slides"), "{e:?}");
        // (s^2 + 1)/(s + 1), which Plant::new refuses: built by hand
        let improper = Plant {
            tf: crate::model::Tf::new(
                crate::model::Poly::new(vec![1.0, 0.0, 1.0]),
                crate::model::Poly::new(vec![1.0, 1.0]),
            )
            .unwrap(),
            delay: 0.0,
        };
        let e = symmetric_relay_cycle(&improper, 1.0, 0.0).unwrap_err();
        assert!(e.reason.contains("improper"), "{e:?}");
    }
}

/// A point on the negative real axis that bounds the P-stabilising interval (METHODS 10.3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BoundaryPoint {
    pub frequency: f64,
    pub gain: f64,
}

/// Gain and relay stabilisability and the experiments that suit the plant (METHODS 10.2-10.4,
/// 11.3).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stabilisability {
    /// `(w1, k_min)`: the lower end of the P-stabilising interval (null when it is 0).
    pub minimum_point: Option<BoundaryPoint>,
    /// `(w2, k_max)`: the upper end (for a stable plant the ultimate point).
    pub maximum_point: Option<BoundaryPoint>,
    /// An ideal symmetric relay keeps the loop bounded.
    pub relay_stabilisable: bool,
    /// The exact limit cycle for relay amplitude 1 (amplitudes scale with the relay's).
    pub relay_limit_cycle: Option<RelayCycle>,
    /// Why there is no limit cycle, or why the relay does not stabilise.
    pub relay_reason: Option<String>,
    pub suited_experiments: Vec<String>,
}

/// The facts of [`Stabilisability`] for `g`, from its plant analysis.
pub fn stabilisability(g: &Plant, a: &super::PlantAnalysis) -> Stabilisability {
    let point = |k: f64| {
        a.phase_crossings
            .iter()
            .find(|p| (p.critical_gain - k).abs() <= 1e-9 * k.abs().max(1e-300))
            .map(|p| BoundaryPoint {
                frequency: p.frequency,
                gain: p.critical_gain,
            })
    };
    let (minimum_point, maximum_point) = match a.stabilising_gain_interval {
        Some([lo, hi]) => (
            if lo > 0.0 { point(lo) } else { None },
            if hi.is_finite() { point(hi) } else { None },
        ),
        None => (None, None),
    };
    let open_loop_stable = a.rhp_poles == 0 && a.integrators == 0;
    let (cycle, reason) = if !a.stabilisable_by_proportional && !open_loop_stable {
        (
            None,
            Some(
                "not stabilisable by a proportional gain, so not by a relay (METHODS 10.4)".into(),
            ),
        )
    } else {
        match symmetric_relay_cycle(g, 1.0, 0.0) {
            Ok(c) => (Some(c), None),
            Err(no) => {
                let why = no
                    .rejected
                    .first()
                    .map(|(t, w)| format!("{}; at half period {t:.6}: {w}", no.reason))
                    .unwrap_or(no.reason);
                (None, Some(why))
            }
        }
    };
    // without a delay a relay loop of relative degree one slides on the switching surface: the
    // relay acts as an infinite gain, which stabilises when the P-interval is unbounded
    let sliding = cycle.is_none()
        && g.delay == 0.0
        && g.tf.den.degree().unwrap_or(0) == g.tf.num.degree().unwrap_or(0) + 1
        && a.stabilising_gain_interval
            .is_some_and(|[_, hi]| hi.is_infinite());
    let relay_stabilisable = cycle.is_some() || open_loop_stable || sliding;
    let reason = match (&cycle, open_loop_stable, reason) {
        (None, _, Some(r)) if sliding => Some(format!(
            "{r}; without a delay the relay loop slides on the switching surface (chattering at the sample rate), bounded because every large gain stabilises"
        )),
        (None, true, Some(r)) => Some(format!(
            "{r}; the plant is stable, so the relay loop stays bounded"
        )),
        (_, _, r) => r,
    };
    // the square element's static point is stable when its incremental gain 2 k_min < k_max
    let square_static = match (minimum_point, a.stabilising_gain_interval) {
        (Some(mn), Some([_, hi])) => mn.frequency == 0.0 && 2.0 * mn.gain < hi,
        _ => false,
    };
    let mut suited = Vec::new();
    match a.unstable_type {
        None if a.rhp_poles > 0 => {}
        None => suited.push("biased relay".to_string()),
        Some(crate::model::UnstableType::I) => {
            if relay_stabilisable {
                suited.push("biased relay".into());
            } else if let Some([lo, hi]) = a.stabilising_gain_interval {
                suited.push(format!(
                    "biased relay around a P-stabilised inner loop (--inner-gain K, K in ({lo:.4}, {hi:.4}))"
                ));
            }
            if square_static {
                suited.push("square element (settles to a static point: gives G(0))".into());
            } else if minimum_point.is_some() {
                suited.push(
                    "square element (oscillates around its static point: 2 k_min >= k_max)".into(),
                );
            }
        }
        Some(_) => {
            if relay_stabilisable {
                suited.push("relay (maximum point)".into());
            } else if let Some([lo, hi]) = a.stabilising_gain_interval {
                suited.push(format!(
                    "relay around a P-stabilised inner loop (--inner-gain K, K in ({lo:.4}, {hi:.4}))"
                ));
            }
            if a.stabilisable_by_proportional {
                suited.push("square element (minimum point)".into());
            }
        }
    }
    Stabilisability {
        minimum_point,
        maximum_point,
        relay_stabilisable,
        relay_limit_cycle: cycle,
        relay_reason: reason,
        suited_experiments: suited,
    }
}

#[cfg(test)]
mod stabilisability_tests {
    use super::*;
    use crate::analysis::analyze_plant;
    use crate::analysis::tests::bisect;

    fn facts(expr: &str) -> (Plant, crate::analysis::PlantAnalysis, Stabilisability) {
        let g = Plant::parse(expr).unwrap();
        let a = analyze_plant(&g).unwrap();
        let st = stabilisability(&g, &a);
        (g, a, st)
    }

    fn close(p: Option<BoundaryPoint>, w: f64, k: f64) -> bool {
        p.is_some_and(|p| {
            (p.frequency - w).abs() < 1e-7 * (1.0 + w) && (p.gain - k).abs() < 1e-7 * k
        })
    }

    /// Stable, unstable and integrating FOPDT-type plants against their closed forms: the
    /// ultimate point of e^{-0.5 s}/(s + 1) (0.5 w + atan w = pi, K = sqrt(1 + w^2)), the
    /// interval (1, sqrt(1 + w^2)) of e^{-theta s}/(s - 1) (atan w = theta w), pi/(2 theta) and
    /// K = w for e^{-theta s}/s, and the relay cycles of METHODS 3.5 (4 theta and h theta for
    /// the integrator); the experiments METHODS 10.2-10.4 and 11.3 suggest for each.
    #[test]
    fn facts_of_first_order_plants() {
        let pi = std::f64::consts::PI;
        let (_, _, st) = facts("exp(-0.5*s)/(s+1)");
        let w = bisect(|w| 0.5 * w + w.atan() - pi, 0.1, 10.0);
        assert!(close(st.maximum_point, w, (1.0 + w * w).sqrt()), "{st:?}");
        assert_eq!(st.minimum_point, None);
        assert!(st.relay_stabilisable);
        let p = 2.0 * (2.0 * 0.5f64.exp() - 1.0).ln();
        assert!((st.relay_limit_cycle.unwrap().period - p).abs() < 1e-9);
        assert_eq!(st.relay_reason, None);
        assert_eq!(st.suited_experiments, vec!["biased relay".to_string()]);
        // unstable: k_min = 1 at w = 0; theta 0.4 gives k_max 3.3 > 2 (the square element's
        // static point is stable), theta 0.65 gives 1.8 < 2 (it oscillates); both below ln 2
        for (th, settles) in [(0.4, true), (0.65, false)] {
            let (_, _, st) = facts(&format!("exp(-{th}*s)/(s-1)"));
            let w = bisect(|w| th * w - w.atan(), 0.5, 10.0);
            let k_max = (1.0 + w * w).sqrt();
            assert!(close(st.maximum_point, w, k_max), "{th}: {st:?}");
            assert!(close(st.minimum_point, 0.0, 1.0), "{th}: {st:?}");
            assert_eq!(2.0 < k_max, settles);
            let p = 2.0 * th - 2.0 * (2.0 - th.exp()).ln();
            assert!(
                (st.relay_limit_cycle.unwrap().period - p).abs() < 1e-9,
                "{th}"
            );
            assert!(st.relay_stabilisable);
            let square = if settles {
                "square element (settles to a static point: gives G(0))"
            } else {
                "square element (oscillates around its static point: 2 k_min >= k_max)"
            };
            assert_eq!(
                st.suited_experiments,
                vec!["biased relay".to_string(), square.into()]
            );
        }
        // K = 2, theta 0.5: k_min = 1/2, k_max = sqrt(1 + w^2)/2 = 1.27 > 2 k_min = 1 (settles)
        let (_, _, st) = facts("2*exp(-0.5*s)/(s-1)");
        let w = bisect(|w| 0.5 * w - w.atan(), 0.5, 10.0);
        let k_max = (1.0 + w * w).sqrt() / 2.0;
        assert!(close(st.maximum_point, w, k_max), "{st:?}");
        assert!(close(st.minimum_point, 0.0, 0.5), "{st:?}");
        assert!(k_max < 1.5);
        assert_eq!(
            st.suited_experiments[1],
            "square element (settles to a static point: gives G(0))"
        );
        // theta 0.8 in (ln 2, 1): P-stabilisable (k_max 1.39), no relay cycle: the inner loop
        let (_, a, st) = facts("exp(-0.8*s)/(s-1)");
        let w = bisect(|w| 0.8 * w - w.atan(), 0.5, 10.0);
        let k_max = (1.0 + w * w).sqrt();
        assert!(close(st.maximum_point, w, k_max), "{st:?}");
        assert_eq!(a.stabilising_gain_interval.map(|v| v[0]), Some(1.0));
        assert!(!st.relay_stabilisable && st.relay_limit_cycle.is_none());
        let why = st.relay_reason.clone().unwrap();
        assert!(why.starts_with("no symmetric periodic solution"), "{why}");
        assert_eq!(
            st.suited_experiments,
            vec![
                format!("biased relay around a P-stabilised inner loop (--inner-gain K, K in (1.0000, {k_max:.4}))"),
                "square element (oscillates around its static point: 2 k_min >= k_max)".into()
            ]
        );
        // theta 1.5 > tau: no proportional gain stabilises it, so no relay either
        let (_, _, st) = facts("exp(-1.5*s)/(s-1)");
        assert_eq!((st.minimum_point, st.maximum_point), (None, None));
        assert!(!st.relay_stabilisable && st.relay_limit_cycle.is_none());
        assert!(st
            .relay_reason
            .unwrap()
            .starts_with("not stabilisable by a proportional gain"));
        assert!(st.suited_experiments.is_empty());
        // the integrator: a triangle wave, T = 2 theta, amplitude h theta; k_max = w180 = pi/(2 theta)
        let (_, _, st) = facts("exp(-0.5*s)/s");
        assert!(close(st.maximum_point, pi, pi), "{st:?}");
        let c = st.relay_limit_cycle.unwrap();
        assert!(
            (c.period - 2.0).abs() < 1e-9 && (c.amplitude - 0.5).abs() < 1e-9,
            "{c:?}"
        );
        assert!(st.relay_stabilisable);
        assert_eq!(st.suited_experiments, vec!["biased relay".to_string()]);
    }

    /// Without a delay: a relative degree one loop slides (bounded when every large gain
    /// stabilises: 1/(s + 1), 1/(s - 1)); a stable plant of relative degree two has no cycle
    /// but stays bounded; a type-I plant whose P interval is unbounded has the square element's
    /// static point stable (2 k_min < inf).
    #[test]
    fn facts_without_delay() {
        let (_, _, st) = facts("1/(s+1)");
        assert!(st.relay_stabilisable && st.relay_limit_cycle.is_none());
        assert_eq!((st.minimum_point, st.maximum_point), (None, None));
        let why = st.relay_reason.unwrap();
        assert!(why.starts_with("no symmetric periodic solution"), "{why}");
        assert!(
            why.ends_with("bounded because every large gain stabilises"),
            "{why}"
        );
        assert_eq!(st.suited_experiments, vec!["biased relay".to_string()]);
        let (_, _, st) = facts("1/(s-1)");
        assert!(st.relay_stabilisable && st.relay_limit_cycle.is_none());
        assert!(close(st.minimum_point, 0.0, 1.0), "{st:?}");
        assert_eq!(st.maximum_point, None);
        assert!(st
            .relay_reason
            .unwrap()
            .contains("slides on the switching surface"));
        assert_eq!(
            st.suited_experiments,
            vec![
                "biased relay".to_string(),
                "square element (settles to a static point: gives G(0))".into()
            ]
        );
        let (_, _, st) = facts("1/((s+1)*(s+2))");
        assert!(st.relay_limit_cycle.is_none(), "{st:?}");
        assert!(st.relay_stabilisable);
        let why = st.relay_reason.unwrap();
        assert!(
            why.ends_with("; the plant is stable, so the relay loop stays bounded"),
            "{why}"
        );
    }

    /// The branches by hand, on edited analyses of exp(-0.4 s)/(s - 1) (cycle) and
    /// exp(-0.8 s)/(s - 1) (none): types II and III (relay at the maximum point, the square
    /// element at the minimum point), a RHP pole without a type (nothing), a minimum point at
    /// w > 0 (the square element oscillates), and the boundary points matched to the interval's
    /// ends within 1e-9.
    #[test]
    fn facts_by_type_and_boundary_points() {
        use crate::model::UnstableType;
        let (g, mut a, _) = facts("exp(-0.4*s)/(s-1)");
        a.unstable_type = Some(UnstableType::II);
        let st = stabilisability(&g, &a);
        assert_eq!(
            st.suited_experiments,
            vec![
                "relay (maximum point)".to_string(),
                "square element (minimum point)".into()
            ]
        );
        a.unstable_type = None;
        assert!(stabilisability(&g, &a).suited_experiments.is_empty());
        let (g8, mut a8, _) = facts("exp(-0.8*s)/(s-1)");
        let [lo, hi] = a8.stabilising_gain_interval.unwrap();
        a8.unstable_type = Some(UnstableType::III);
        let st = stabilisability(&g8, &a8);
        assert_eq!(
            st.suited_experiments,
            vec![
                format!("relay around a P-stabilised inner loop (--inner-gain K, K in ({lo:.4}, {hi:.4}))"),
                "square element (minimum point)".into()
            ]
        );
        // the type-II plant that no gain stabilises: nothing suits it
        a8.stabilisable_by_proportional = false;
        a8.stabilising_gain_interval = None;
        let st = stabilisability(&g8, &a8);
        assert!(st.suited_experiments.is_empty() && !st.relay_stabilisable);
        // crossings (0.5, 2) and (3, 5), interval [2, 5]: the minimum point at w = 0.5
        let (g, mut a, _) = facts("exp(-0.4*s)/(s-1)");
        a.phase_crossings = vec![
            crate::analysis::PhaseCrossing {
                frequency: 0.5,
                critical_gain: 2.0,
            },
            crate::analysis::PhaseCrossing {
                frequency: 3.0,
                critical_gain: 5.0,
            },
        ];
        a.stabilising_gain_interval = Some([2.0 * (1.0 + 5e-10), 5.0 * (1.0 - 5e-10)]);
        let st = stabilisability(&g, &a);
        assert_eq!(
            (st.minimum_point, st.maximum_point),
            (
                Some(BoundaryPoint {
                    frequency: 0.5,
                    gain: 2.0
                }),
                Some(BoundaryPoint {
                    frequency: 3.0,
                    gain: 5.0
                })
            )
        );
        assert_eq!(
            st.suited_experiments[1],
            "square element (oscillates around its static point: 2 k_min >= k_max)"
        );
        a.stabilising_gain_interval = Some([2.0 * (1.0 + 2e-9), 5.0 * (1.0 - 2e-9)]);
        let st = stabilisability(&g, &a);
        assert_eq!((st.minimum_point, st.maximum_point), (None, None));
        assert_eq!(st.suited_experiments, vec!["biased relay".to_string()]);
        // no lower end (k_min = 0): no minimum point even with a crossing of gain 0 listed
        a.phase_crossings[0].critical_gain = 0.0;
        a.stabilising_gain_interval = Some([0.0, 5.0]);
        assert_eq!(stabilisability(&g, &a).minimum_point, None);
    }
}
