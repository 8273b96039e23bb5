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
