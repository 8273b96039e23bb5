//! The relay limit cycle (METHODS 3.3, 3.5, 6): amplitude, period, describing-function point,
//! the static gain from the bias, the integrating test, and Luyben's ATV FOPDT from them.

use super::{Experiment, IdentError};
use crate::model::Plant;
use serde::Serialize;

/// Limit-cycle figures of a relay record (METHODS 3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RelayFigures {
    /// Half the peak-to-peak output over the last full period.
    pub amplitude: f64,
    /// Mean of the last three intervals between upward switchings.
    pub period: f64,
    pub ultimate_frequency: f64,
    /// Describing-function gain `4h/(pi a)`, h half the relay swing.
    pub ultimate_gain: f64,
    /// `int y / int u` over the last whole periods (biased relay), null when the relay is
    /// symmetric or the plant integrating.
    pub static_gain: Option<f64>,
    /// `mean(u)` over the last periods is zero while `mean(y)` is not: an integrating plant.
    pub integrating: bool,
    pub relay_amplitude: f64,
    pub relay_bias: f64,
    pub cycles: usize,
    /// With hysteresis eps the oscillation sits where `G(jw) = -(pi/4h)(sqrt(a^2 - eps^2) + j eps)`:
    /// its phase (deg) and the gain `4h/(pi sqrt(a^2 - eps^2))` of its real part.
    pub point_phase_deg: f64,
    pub ultimate_gain_corrected: f64,
}

/// Limit-cycle analysis; needs at least two full relay cycles.
pub fn relay_figures(x: &Experiment) -> Result<RelayFigures, IdentError> {
    if x.held_input() {
        return oscillation_figures(x);
    }
    let mut levels: Vec<f64> = x.switches.iter().map(|s| s.1).collect();
    levels.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    levels.dedup();
    if levels.len() != 2 {
        return Err(IdentError::Data(
            "the relay output must take two levels".into(),
        ));
    }
    let (lo, hi) = (levels[0], levels[1]);
    let ups: Vec<f64> = x
        .switches
        .iter()
        .skip(1)
        .filter(|s| s.1 == hi)
        .map(|s| s.0)
        .collect();
    if ups.len() < 3 {
        return Err(IdentError::Data(format!(
            "fewer than two relay cycles in the record ({} upward switchings)",
            ups.len()
        )));
    }
    let m = ups.len();
    let k = 3.min(m - 1);
    let period = (ups[m - 1] - ups[m - 1 - k]) / k as f64;
    let (t0, t1) = (ups[m - 2], ups[m - 1]);
    let (mut ymax, mut ymin) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut imax, mut imin) = (0usize, 0usize);
    let (mut sy, mut su, mut s2): (f64, f64, f64) = (0.0, 0.0, 0.0);
    let ta = ups[m - 1 - k];
    let mut cnt: f64 = 0.0;
    for i in 0..x.t.len() {
        let t = x.t[i];
        if t >= t0 && t < t1 {
            if x.y[i] > ymax {
                ymax = x.y[i];
                imax = i;
            }
            if x.y[i] < ymin {
                ymin = x.y[i];
                imin = i;
            }
        }
        if t >= ta && t < t1 {
            sy += x.y[i];
            su += x.u[i];
            s2 += x.y[i] * x.y[i];
            cnt += 1.0;
        }
    }
    // the extrema between samples: the vertex of the parabola through the three samples
    let vertex = |i: usize, v: f64| -> f64 {
        if i == 0 || i + 1 >= x.y.len() {
            return v;
        }
        let (a, b, c) = (x.y[i - 1], x.y[i], x.y[i + 1]);
        let den = a - 2.0 * b + c;
        if den == 0.0 {
            return v;
        }
        let p = 0.5 * (a - c) / den;
        if p.abs() > 1.0 {
            return v;
        }
        b - 0.25 * (a - c) * p
    };
    let (ymax, ymin) = (vertex(imax, ymax), vertex(imin, ymin));
    // the mean of u over whole periods, exact from the switching instants
    let mut ui = 0.0;
    for (j, sw) in x.switches.iter().enumerate() {
        let end = x.switches.get(j + 1).map_or(t1, |n| n.0).min(t1);
        let start = sw.0.max(ta);
        if end > start {
            ui += sw.1 * (end - start);
        }
    }
    if t1 > ta && cnt > 0.0 {
        su = ui / (t1 - ta) * cnt;
    }
    let amplitude = 0.5 * (ymax - ymin);
    let h = 0.5 * (hi - lo);
    let bias = 0.5 * (hi + lo);
    let ubar = su / cnt.max(1.0);
    let ybar = sy / cnt.max(1.0);
    let ystd = (s2 / cnt.max(1.0) - ybar * ybar).max(0.0).sqrt();
    let integrating = ubar.abs() / h < 1e-3 && ybar.abs() > 0.05 * ystd.max(1e-300);
    let static_gain = if bias.abs() > 1e-9 * h && !integrating && ubar.abs() > 1e-3 * h {
        Some(ybar / ubar)
    } else {
        None
    };
    Ok(RelayFigures {
        amplitude,
        period,
        ultimate_frequency: 2.0 * std::f64::consts::PI / period,
        ultimate_gain: 4.0 * h / (std::f64::consts::PI * amplitude),
        static_gain,
        integrating,
        relay_amplitude: h,
        relay_bias: bias,
        cycles: m - 1,
        point_phase_deg: -180.0
            + (x.hysteresis.unwrap_or(0.0) / amplitude)
                .clamp(-1.0, 1.0)
                .asin()
                .to_degrees(),
        ultimate_gain_corrected: {
            let e = x.hysteresis.unwrap_or(0.0);
            4.0 * h / (std::f64::consts::PI * (amplitude * amplitude - e * e).max(1e-300).sqrt())
        },
    })
}

/// Luyben's autotune variation: FOPDT from the static gain and the relay point.
pub fn atv_fopdt(k: f64, rf: &RelayFigures) -> Option<Plant> {
    let kk = k.abs() * rf.ultimate_gain;
    if kk <= 1.0 {
        return None;
    }
    let wu = rf.ultimate_frequency;
    let tau = (kk * kk - 1.0).sqrt() / wu;
    let theta = (std::f64::consts::PI - (tau * wu).atan()) / wu;
    Plant::fopdt(k, tau, theta).ok()
}

/// `y/u` at the end of a record that settled to a static point (its last tenth flat within 1 %
/// of the final output), e.g. the square element on a type I plant: its `G(0)`.
pub fn static_point(u: &[f64], y: &[f64]) -> Option<f64> {
    let n = y.len();
    if n < 10 || u.len() != n {
        return None;
    }
    let last = &y[n - n / 10..];
    let spread = last.iter().fold(f64::NEG_INFINITY, |a, &v| a.max(v))
        - last.iter().fold(f64::INFINITY, |a, &v| a.min(v));
    let (uf, yf) = (u[n - 1], y[n - 1]);
    (yf != 0.0 && uf != 0.0 && spread <= 1e-2 * yf.abs()).then(|| yf / uf)
}

/// The figures of a record whose input is not a relay (the square element, METHODS 11.2): the
/// period from the upward crossings of the output's mean over the last periods, the amplitude,
/// the static gain `mean y / mean u` over whole periods, and as `ultimate_gain` the square
/// element's describing-function gain `8 kq a / (3 pi)` at the cycle (the minimum-point
/// estimate; NaN when the record does not state kq). A record that settles to a static point (a
/// type I plant) has no period: the error gives `y/u = G(0)`.
pub fn oscillation_figures(x: &Experiment) -> Result<RelayFigures, IdentError> {
    let n = x.y.len();
    let half = n / 2;
    let tail = &x.y[half..];
    let m = tail.iter().sum::<f64>() / tail.len() as f64;
    let (ymax, ymin) = tail
        .iter()
        .fold((f64::NEG_INFINITY, f64::INFINITY), |(a, b), &y| {
            (a.max(y), b.min(y))
        });
    let scale = x.y.iter().fold(0.0f64, |a, &y| a.max(y.abs()));
    let ups: Vec<f64> = (half + 1..n)
        .filter(|&i| x.y[i - 1] < m && x.y[i] >= m)
        .map(|i| x.t[i - 1] + (x.t[i] - x.t[i - 1]) * (m - x.y[i - 1]) / (x.y[i] - x.y[i - 1]))
        .collect();
    if ymax - ymin <= 1e-6 * scale.max(1e-300) || ups.len() < 3 {
        return Err(IdentError::Data(format!(
            "the output does not oscillate in the second half of the record{}: identification needs a limit cycle",
            match static_point(&x.u, &x.y) {
                Some(g) => format!(
                    " (it settled to a static point, y/u = {g:.6}: a type I plant's G(0), METHODS 11.2)"
                ),
                None => String::new(),
            }
        )));
    }
    let k = ups.len() - 1;
    let k3 = 3.min(k);
    let period = (ups[k] - ups[k - k3]) / k3 as f64;
    let (ta, tb) = (ups[k - k3], ups[k]);
    // whole periods: the held input integrates exactly from its switching list
    let mut ui = 0.0;
    for (j, sw) in x.switches.iter().enumerate() {
        let end = x.switches.get(j + 1).map_or(tb, |q| q.0).min(tb);
        let start = sw.0.max(ta);
        if end > start {
            ui += sw.1 * (end - start);
        }
    }
    let (mut sy, mut cnt) = (0.0f64, 0.0f64);
    for i in 0..n {
        if x.t[i] >= ta && x.t[i] < tb {
            sy += x.y[i];
            cnt += 1.0;
        }
    }
    let ubar = ui / (tb - ta);
    let ybar = sy / cnt.max(1.0);
    let amplitude = 0.5 * (ymax - ymin);
    let umax = x.u[half..].iter().fold(0.0f64, |a, &u| a.max(u.abs()));
    let static_gain = if ubar.abs() > 1e-3 * umax.max(1e-300) {
        Some(ybar / ubar)
    } else {
        None
    };
    let (kq, bias) = x.square.map_or((f64::NAN, f64::NAN), |q| (q.kq, q.bias));
    Ok(RelayFigures {
        amplitude,
        period,
        ultimate_frequency: 2.0 * std::f64::consts::PI / period,
        ultimate_gain: 8.0 * kq * amplitude / (3.0 * std::f64::consts::PI),
        static_gain,
        integrating: false,
        relay_amplitude: f64::NAN,
        relay_bias: bias,
        cycles: k,
        point_phase_deg: -180.0,
        ultimate_gain_corrected: 8.0 * kq * amplitude / (3.0 * std::f64::consts::PI),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// A relay record by construction: `n_per` samples a period `p` (`dt = p/n_per`, `periods`
    /// periods), the relay between `lo` and `hi` switching up at `t_up + k p` and down `duty p`
    /// later, u held between the samples, `y = mean + amp cos(2 pi (t - t_up)/p - phase)`.
    /// With `on_grid` the instants are samples (`t_up = 7 dt`, a relay deciding at the samples),
    /// otherwise `t_up = 7.37 dt`; with `decay` the amplitude is `amp (1 + decay e^(-t/15))`,
    /// `drift t` is added to y.
    /// The figures' references: the period `p`, the amplitude `amp` (without decay),
    /// the mean input over whole periods `hi duty + lo (1 - duty)` and the mean output `mean`
    /// (a cosine sums to 0 over `n_per` evenly spaced samples of a period).
    struct Relay {
        lo: f64,
        hi: f64,
        duty: f64,
        p: f64,
        amp: f64,
        mean: f64,
        phase: f64,
        n_per: usize,
        periods: usize,
        on_grid: bool,
        decay: f64,
        drift: f64,
    }

    impl Relay {
        fn y(&self, t_up: f64, t: f64) -> f64 {
            let amp = self.amp * (1.0 + self.decay * (-t / 15.0).exp());
            self.mean + self.drift * t + amp * (2.0 * PI * (t - t_up) / self.p - self.phase).cos()
        }
    }

    const RELAY: Relay = Relay {
        lo: -1.0,
        hi: 1.0,
        duty: 0.5,
        p: 10.0,
        amp: 0.4,
        mean: 0.0,
        phase: 1.0,
        n_per: 200,
        periods: 6,
        on_grid: false,
        decay: 0.0,
        drift: 0.0,
    };

    /// The biased relay: 0.2 to 1.6, 40 % of the period high (mean input 0.76), output mean 1.52.
    const BIASED: Relay = Relay {
        lo: 0.2,
        hi: 1.6,
        duty: 0.4,
        mean: 1.52,
        ..RELAY
    };

    fn relay_record(r: &Relay, hysteresis: Option<f64>) -> Experiment {
        let dt = r.p / r.n_per as f64;
        let n = r.n_per * r.periods + 1;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * dt).collect();
        let (up0, dn0) = (7.0, 7.0 + r.duty * r.n_per as f64);
        let mut switches = vec![(0.0, r.lo)];
        for k in 0..r.periods {
            for (off, level) in [(up0, r.hi), (dn0, r.lo)] {
                let i = off + (k * r.n_per) as f64;
                let ts = if r.on_grid {
                    t.get(i as usize).copied()
                } else {
                    Some((i + 0.37) * dt).filter(|x| *x < t[n - 1])
                };
                if let Some(ts) = ts {
                    switches.push((ts, level));
                }
            }
        }
        let t_up = switches[1].0;
        let level = |x: f64| {
            switches
                .iter()
                .rev()
                .find(|s| s.0 <= x)
                .map_or(0.0, |s| s.1)
        };
        let u = t.iter().map(|x| level(*x)).collect();
        let y = t.iter().map(|x| r.y(t_up, *x)).collect();
        Experiment {
            t,
            u,
            y,
            switches,
            dt,
            hysteresis,
            square: None,
        }
    }

    /// The instants at which the record's relay switches to `hi`.
    fn upward(x: &Experiment, hi: f64) -> Vec<f64> {
        x.switches
            .iter()
            .filter(|s| s.1 == hi)
            .map(|s| s.0)
            .collect()
    }

    fn close(got: f64, want: f64, rel: f64) -> bool {
        (got - want).abs() <= rel * want.abs()
    }

    /// The symmetric relay: the period 10 (from the instants), the amplitude 0.4 (the vertex of
    /// the parabola through the samples around the peak, within 1e-7; the largest sample is
    /// 2.5e-4 below), the describing-function gain 4h/(pi a), no static gain, not integrating.
    #[test]
    fn relay_figures_of_a_symmetric_relay() {
        for on_grid in [false, true] {
            let r = Relay { on_grid, ..RELAY };
            let f = relay_figures(&relay_record(&r, None)).unwrap();
            assert!(close(f.period, 10.0, 1e-12), "{f:?}");
            assert!(close(f.ultimate_frequency, 0.2 * PI, 1e-12), "{f:?}");
            assert!(close(f.amplitude, 0.4, 1e-7), "{f:?}");
            assert!(close(f.ultimate_gain, 4.0 / (PI * 0.4), 1e-7), "{f:?}");
            assert_eq!(f.ultimate_gain_corrected, f.ultimate_gain);
            assert_eq!((f.relay_amplitude, f.relay_bias), (1.0, 0.0));
            assert_eq!((f.static_gain, f.integrating), (None, false));
            assert_eq!(f.point_phase_deg, -180.0);
            assert_eq!(f.cycles, 5);
        }
        // the peak between two samples: the largest sample alone is off by 1 - cos(pi/200)
        let r = Relay {
            phase: 1.0 + PI / 200.0,
            ..RELAY
        };
        let f = relay_figures(&relay_record(&r, None)).unwrap();
        assert!(close(f.amplitude, 0.4, 1e-7), "{f:?}");
        // a decaying amplitude: half the peak-to-peak over the last period (between the last
        // two upward switchings), against 1e5 points of y there; also with the peak 1.5 samples
        // before the switching (on the grid: the period's largest value is its first sample,
        // and the parabola's vertex, 1.5 samples outside, is not taken)
        let edge = -3.0 * PI / 200.0;
        for (on_grid, phase) in [(false, 1.0), (true, 1.0), (true, edge)] {
            let r = Relay {
                decay: 0.5,
                on_grid,
                phase,
                ..RELAY
            };
            let x = relay_record(&r, None);
            let ups = upward(&x, 1.0);
            let (t0, t1) = (ups[ups.len() - 2], ups[ups.len() - 1]);
            let ys: Vec<f64> = (0..100_000)
                .map(|i| r.y(ups[0], t0 + (t1 - t0) * f64::from(i) / 1e5))
                .collect();
            let hi = ys.iter().fold(f64::NEG_INFINITY, |a, &y| a.max(y));
            let lo = ys.iter().fold(f64::INFINITY, |a, &y| a.min(y));
            let f = relay_figures(&x).unwrap();
            assert!(close(f.amplitude, 0.5 * (hi - lo), 1e-7), "{f:?} {hi} {lo}");
            assert!(0.5 * (hi - lo) > 0.401, "{hi} {lo}");
            if phase == edge {
                assert_eq!(hi, r.y(ups[0], t0));
            }
        }
    }

    /// The biased relay (0.2 to 1.6, 40 % of the period high: mean input 0.76, bias 0.9, h 0.7;
    /// off the sample grid 40.15 %) and an output mean twice the mean input: the static gain
    /// 2, from the exact mean of the held input over
    /// the last three periods (the samples' mean differs by up to dt/p (hi - lo)) and the mean of
    /// the output samples. With hysteresis 0.1 the point's phase is -180 + asin(0.1/0.4) deg and
    /// the corrected gain 4h/(pi sqrt(0.4^2 - 0.1^2)). Two relay cycles are enough (three upward
    /// switchings), one is not; one level is not a relay.
    #[test]
    fn relay_figures_of_a_biased_relay_with_hysteresis() {
        // off the grid the high level lasts 80.3 samples (its samples' mean is that of 80)
        for (on_grid, duty) in [(false, 0.4015), (true, 0.4)] {
            let mean = 2.0 * (1.6 * duty + 0.2 * (1.0 - duty));
            let r = Relay {
                on_grid,
                duty,
                mean,
                ..BIASED
            };
            let f = relay_figures(&relay_record(&r, Some(0.1))).unwrap();
            assert!(close(f.static_gain.unwrap(), 2.0, 1e-12), "{f:?}");
            assert!(!f.integrating);
            assert!(close(f.relay_amplitude, 0.7, 1e-15) && close(f.relay_bias, 0.9, 1e-15));
            assert!(close(f.amplitude, 0.4, 1e-7), "{f:?}");
            assert!(close(f.ultimate_gain, 2.8 / (PI * 0.4), 1e-7), "{f:?}");
            let phase = -180.0 + 0.25f64.asin() * 180.0 / PI;
            assert!((f.point_phase_deg - phase).abs() < 1e-5, "{f:?}");
            let kc = 2.8 / (PI * 0.15f64.sqrt());
            assert!(close(f.ultimate_gain_corrected, kc, 1e-7), "{f:?}");
        }
        for (periods, ok) in [(3, true), (2, false)] {
            let r = Relay { periods, ..RELAY };
            let f = relay_figures(&relay_record(&r, None));
            assert_eq!(f.is_ok(), ok, "{periods}");
            if let Ok(f) = f {
                assert_eq!(f.cycles, 2);
                assert!(close(f.period, 10.0, 1e-12), "{f:?}");
            }
        }
        let mut x = relay_record(&RELAY, None);
        for s in &mut x.switches {
            s.1 = 1.0;
        }
        assert!(matches!(relay_figures(&x), Err(IdentError::Data(_))));
    }

    /// The integrating test `|mean u| < 1e-3 h` and `|mean y| > 0.05 std y`: a symmetric relay
    /// (mean input 0) and the output's mean 0.1 % above or below 0.05 of its standard deviation,
    /// `amp/sqrt 2` for a cosine over whole periods (whatever its mean); a relay biased by 2e-3 h is not integrating
    /// (and has a static gain), one biased by 5e-4 h is (and has none).
    #[test]
    fn relay_figures_tell_an_integrating_plant() {
        let edge = 0.05 * 0.4 / 2f64.sqrt();
        for (mean, integrating) in [(1.001 * edge, true), (0.999 * edge, false), (0.3, true)] {
            let r = Relay { mean, ..RELAY };
            let f = relay_figures(&relay_record(&r, None)).unwrap();
            assert_eq!(f.integrating, integrating, "{mean}");
            assert_eq!(f.static_gain, None);
        }
        // h = 2, the levels -2 + 2b and 2 + 2b half the period each: mean input 2b = b h
        for (b, integrating) in [(2e-3, false), (5e-4, true)] {
            let r = Relay {
                lo: -2.0 + 2.0 * b,
                hi: 2.0 + 2.0 * b,
                mean: 0.3,
                ..RELAY
            };
            let f = relay_figures(&relay_record(&r, None)).unwrap();
            assert_eq!(f.integrating, integrating, "{b}");
            match f.static_gain {
                Some(k) => assert!(!integrating && close(k, 0.3 / (2.0 * b), 1e-9), "{k}"),
                None => assert!(integrating),
            }
        }
    }

    /// The phase crossing of `e^(-theta s)/(tau s + 1)`: `atan(w tau) + w theta = pi`, bisected.
    fn fopdt_crossing(tau: f64, theta: f64) -> f64 {
        let (mut a, mut b) = (0.0, PI / theta);
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if (m * tau).atan() + m * theta > PI {
                b = m;
            } else {
                a = m;
            }
        }
        0.5 * (a + b)
    }

    /// Luyben's ATV inverts the ultimate point of an FOPDT: from the crossing `w_u` of
    /// 2 e^(-0.5 s)/(3 s + 1) and its critical gain `sqrt(1 + (3 w_u)^2)/2`, with the gain 2 (or
    /// -2), it gives back tau = 3 and theta = 0.5; |k| ku <= 1 gives none.
    #[test]
    fn atv_fopdt_inverts_the_ultimate_point() {
        let wu = fopdt_crossing(3.0, 0.5);
        let ku = (1.0 + 9.0 * wu * wu).sqrt() / 2.0;
        let f = |ku: f64| RelayFigures {
            amplitude: 1.0,
            period: 2.0 * PI / wu,
            ultimate_frequency: wu,
            ultimate_gain: ku,
            static_gain: None,
            integrating: false,
            relay_amplitude: 1.0,
            relay_bias: 0.0,
            cycles: 3,
            point_phase_deg: -180.0,
            ultimate_gain_corrected: ku,
        };
        for k in [2.0, -2.0] {
            let g = atv_fopdt(k, &f(ku)).unwrap();
            let want = Plant::fopdt(k, 3.0, 0.5).unwrap();
            assert!(close(g.delay, 0.5, 1e-9), "{g:?}");
            assert_eq!(g.tf.num.coeffs(), want.tf.num.coeffs());
            assert!(
                close(g.tf.den.coeff(1), 3.0, 1e-9) && g.tf.den.coeff(0) == 1.0,
                "{g:?}"
            );
        }
        assert!(atv_fopdt(2.0, &f(0.49)).is_none());
        assert!(atv_fopdt(0.5, &f(2.0)).is_none());
        assert!(atv_fopdt(0.5, &f(2.2)).is_some());
    }

    /// `y/u` at the end of a settled record: 2 (1 - e^(-t)) for a unit input over 20 s ends at
    /// 2 (1 - e^-20), its last tenth within 2 (e^-18 - e^-20) of it; a record still moving by
    /// more than 1 % of y in its last tenth, a zero end or input, fewer than 10 samples or
    /// columns of different lengths give none (10 samples: the last one is the last tenth).
    #[test]
    fn static_point_is_the_ratio_at_a_settled_end() {
        let t: Vec<f64> = (0..=200).map(|i| 0.1 * f64::from(i)).collect();
        let u = vec![1.0; t.len()];
        let y: Vec<f64> = t.iter().map(|t| 2.0 * (1.0 - (-t).exp())).collect();
        let g = static_point(&u, &y).unwrap();
        assert!(close(g, 2.0 * (1.0 - (-20f64).exp()), 1e-15), "{g}");
        let u2: Vec<f64> = u.iter().map(|x| 0.5 * x).collect();
        assert!(close(
            static_point(&u2, &y).unwrap(),
            4.0 * (1.0 - (-20f64).exp()),
            1e-15
        ));
        // 1 - e^(-t/8) moves by e^-2.25 - e^-2.5 = 0.023 over 18..20 s, 2.5 % of its end
        let slow: Vec<f64> = t.iter().map(|t| 1.0 - (-t / 8.0).exp()).collect();
        assert_eq!(static_point(&u, &slow), None);
        // exactly 0 from 10 s on: flat, but no ratio
        let zero: Vec<f64> = t.iter().map(|t| (10.0 - t).max(0.0)).collect();
        assert_eq!(static_point(&u, &zero), None);
        // 0.5 (1 - e^(-t/6)) moves by 0.5 (e^-3 - e^(-10/3)) = 7.0e-3 over 18..20 s: above 1 %
        // of its end 0.48 (below 1 % of its inverse)
        let half: Vec<f64> = t.iter().map(|t| 0.5 * (1.0 - (-t / 6.0).exp())).collect();
        assert_eq!(static_point(&u, &half), None);
        let mut u0 = u.clone();
        u0[200] = 0.0;
        assert_eq!(static_point(&u0, &y), None);
        assert_eq!(static_point(&u[..9], &y[..9]), None);
        assert_eq!(
            static_point(&u[..10], &y[..10]),
            Some(2.0 * (1.0 - (-0.9f64).exp()))
        );
        assert_eq!(static_point(&u[..100], &y), None);
    }

    /// A square-element record by construction: the input held at `levels[j]` for the j-th third
    /// of each period `p` (the first two times `1 + growth q` in the q-th period) (`n_per` samples a period), `y = mean + amp cos(2 pi
    /// t/p)`, `periods` periods. With `n_per = 240`, `p = 12` the extremes are samples and the
    /// output's upward crossings of its mean (at 0.75 p, where the input is at its third level)
    /// repeat every 240 samples. References: the period `p`, the amplitude `amp`, the mean input
    /// over whole periods and the mean output `mean`. With `shift` the output is `y(t - shift)`.
    #[derive(Clone, Copy)]
    struct Square {
        levels: [f64; 3],
        growth: f64,
        amp: f64,
        mean: f64,
        kq: Option<f64>,
        p: f64,
        n_per: f64,
        periods: usize,
        shift: f64,
    }

    const SQUARE: Square = Square {
        levels: [0.5, 1.0, 1.5],
        growth: 0.0,
        amp: 0.8,
        mean: 1.5,
        kq: Some(0.7),
        p: 12.0,
        n_per: 240.0,
        periods: 8,
        shift: 0.0,
    };

    fn square_record(q: &Square) -> Experiment {
        let dt = q.p / q.n_per;
        let n = (q.periods as f64 * q.n_per) as usize + 1;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * dt).collect();
        let u: Vec<f64> = t
            .iter()
            .map(|x| {
                // the level changes at the sample on a third of the period (1e-9 for rounding)
                let per = (x / q.p + 1e-9).floor();
                let third = ((x / q.p + 1e-9 - per) * 3.0) as usize;
                let g = if third < 2 { 1.0 + q.growth * per } else { 1.0 };
                q.levels[third.min(2)] * g
            })
            .collect();
        let y = t
            .iter()
            .map(|x| q.mean + q.amp * (2.0 * PI * (x - q.shift) / q.p).cos())
            .collect();
        let mut switches = vec![(t[0], u[0])];
        switches.extend((1..n).filter(|&i| u[i] != u[i - 1]).map(|i| (t[i], u[i])));
        let square = q.kq.map(|kq| super::super::experiment::SquareParams {
            kq,
            bias: 0.2,
            umax: 50.0,
            kick: 0.0,
            kick_time: 0.0,
        });
        Experiment {
            t,
            u,
            y,
            switches,
            dt,
            hysteresis: None,
            square,
        }
    }

    /// The square element's figures: period 12, amplitude 0.8, static gain 1.5/1.0 (levels 0.5,
    /// 1, 1.5) or none (levels -1, 0, 1: mean input 0), and the describing-function gain
    /// `8 kq a/(3 pi)` (NaN without kq); a record whose output does not oscillate is refused, and
    /// one that settled names its static point.
    #[test]
    fn oscillation_figures_of_a_square_element_record() {
        let x = square_record(&SQUARE);
        assert!(x.held_input());
        let f = relay_figures(&x).unwrap();
        assert!(close(f.period, 12.0, 1e-12), "{f:?}");
        assert!(close(f.ultimate_frequency, PI / 6.0, 1e-12), "{f:?}");
        assert!(close(f.amplitude, 0.8, 1e-12), "{f:?}");
        assert!(close(f.static_gain.unwrap(), 1.5, 1e-12), "{f:?}");
        let kd = 8.0 * 0.7 * 0.8 / (3.0 * PI);
        assert!(close(f.ultimate_gain, kd, 1e-12) && f.ultimate_gain_corrected == f.ultimate_gain);
        assert_eq!(
            (f.relay_bias, f.point_phase_deg, f.integrating),
            (0.2, -180.0, false)
        );
        assert!(f.relay_amplitude.is_nan());
        // the crossings in the second half (t > 48): at 3, 15, .. 87 s, the last four periods
        assert_eq!(f.cycles, 3);
        let q = Square {
            levels: [-1.0, 0.0, 1.0],
            kq: None,
            ..SQUARE
        };
        let f = oscillation_figures(&square_record(&q)).unwrap();
        assert_eq!(f.static_gain, None);
        assert!(f.ultimate_gain.is_nan() && f.relay_bias.is_nan());
        let mut x = square_record(&SQUARE);
        // flat at 0 from the middle on (no static point: y/u = 0)
        let half = x.y.len() / 2;
        for y in &mut x.y[half..] {
            *y = 0.0;
        }
        let e = oscillation_figures(&x).unwrap_err().to_string();
        assert!(
            e.contains("does not oscillate") && !e.contains("static point"),
            "{e}"
        );
        x.u = vec![0.5; x.t.len()];
        x.y = x.t.iter().map(|t| 2.0 * (1.0 - (-t).exp())).collect();
        let e = oscillation_figures(&x).unwrap_err().to_string();
        assert!(e.contains("y/u = 4.000000"), "{e}");
    }

    /// The static gain's window is the last three periods: with y drifting by 1e-3 t the mean
    /// output there is `mean + 1e-3 avg(t_i)` over the samples between the third-last and the
    /// last upward switching. A relay symmetric to 5e-10 h (h = 2) with an uneven duty (mean input 0.4)
    /// has no static gain; one biased by 2e-3 h with h = 0.5 (mean input 1e-3, output mean
    /// 4e-3) has 4.
    #[test]
    fn relay_static_gain_over_the_last_three_periods() {
        for on_grid in [false, true] {
            let r = Relay {
                drift: 1e-3,
                on_grid,
                ..BIASED
            };
            let x = relay_record(&r, None);
            let ups = upward(&x, 1.6);
            let (ta, t1) = (ups[ups.len() - 4], ups[ups.len() - 1]);
            let win: Vec<f64> =
                x.t.iter()
                    .copied()
                    .filter(|t| *t >= ta && *t < t1)
                    .collect();
            assert_eq!(win.len(), 600);
            let ybar = 1.52 + 1e-3 * win.iter().sum::<f64>() / 600.0;
            let f = relay_figures(&x).unwrap();
            assert!(
                close(f.static_gain.unwrap(), ybar / 0.76, 1e-12),
                "{f:?} {ybar}"
            );
        }
        let r = Relay {
            lo: -2.0 + 1e-9,
            hi: 2.0 + 1e-9,
            duty: 0.6,
            mean: 0.3,
            ..RELAY
        };
        let f = relay_figures(&relay_record(&r, None)).unwrap();
        assert_eq!((f.static_gain, f.integrating), (None, false));
        let r = Relay {
            lo: -0.499,
            hi: 0.501,
            mean: 4e-3,
            ..RELAY
        };
        let f = relay_figures(&relay_record(&r, None)).unwrap();
        assert!(close(f.static_gain.unwrap(), 4.0, 1e-9), "{f:?}");
    }

    /// The square element's static gain over the last three periods with an input whose first
    /// two levels grow by 10 % a period: from the crossing at 0.75 p of period 4 to that of
    /// period 7 (57 to 93 s) the input's integral is `l3 p/4 + ((l1 + l2) (1.5 + 1.6 + 1.7) +
    /// 2 l3) p/3 + l3 p/12` (the crossings lie inside the third level, the same in each
    /// period); shifted so that the crossings sit half a sample before or after the input's
    /// jumps (below). 240.7 samples a period: the period 12 from crossings interpolated between
    /// samples (within 1e-6). Six periods: three
    /// crossings in the second half, two cycles. An output moving by 8e-4 at 1000 does not
    /// oscillate (the bound is 1e-6 of the largest |y|), by 1.2e-3 it does; levels -0.05,
    /// 2e-4, 0.0503 (mean 5e-4/3, above 1e-3 of the largest |u|) give the static gain 9000.
    #[test]
    fn oscillation_figures_over_the_last_periods() {
        let q = Square {
            growth: 0.1,
            ..SQUARE
        };
        let [l1, l2, l3] = q.levels;
        let int = l3 * 3.0 + ((l1 + l2) * 4.8 + 2.0 * l3) * 4.0 + l3;
        let f = relay_figures(&square_record(&q)).unwrap();
        assert!(
            close(f.static_gain.unwrap(), 1.5 / (int / 36.0), 1e-12),
            "{f:?}"
        );
        assert!(close(f.period, 12.0, 1e-12), "{f:?}");
        // the output shifted by 2.975 s: its crossings at 11.975 + 12 j, half a sample before
        // each period's end (the input's jump to the next period's grown first level). The one
        // at 47.975 s lies between the samples 959 and 960, not both in the second half (from
        // sample 960): not counted, so 59.975 to 95.975 s and three cycles; the integral there
        // is that of the periods 5, 6, 7 (the pieces of the third level at both ends cancel).
        let q = Square {
            growth: 0.1,
            shift: 2.975,
            ..SQUARE
        };
        let int: f64 = [5.0, 6.0, 7.0]
            .iter()
            .map(|k| ((l1 + l2) * (1.0 + 0.1 * k) + l3) * 4.0)
            .sum();
        let f = relay_figures(&square_record(&q)).unwrap();
        assert_eq!(f.cycles, 3);
        assert!(
            close(f.static_gain.unwrap(), 1.5 / (int / 36.0), 1e-12),
            "{f:?}"
        );
        // shifted by 3.025 s: the crossings half a sample after each period's start (48.025 to
        // 84.025 s, inside the grown first level). With m = mean + amp cos(2 pi (96 -
        // 3.025)/12)/961 (the second half's mean: four periods and the last sample) the crossing
        // is at 48 + d, `d = 3.025 + 9 + 12 asin((m - mean)/amp)/(2 pi) - 12`; the integral is
        // that of the periods 4, 5, 6 less d of the first level at 48 s, plus d of it at 84 s.
        let q = Square {
            growth: 0.1,
            shift: 3.025,
            ..SQUARE
        };
        let dm = 0.8 * (2.0 * PI * (96.0 - 3.025) / 12.0).cos() / 961.0;
        let d = 3.025 + 9.0 + 12.0 * (dm / 0.8).asin() / (2.0 * PI) - 12.0;
        let int: f64 = [4.0, 5.0, 6.0]
            .iter()
            .map(|k| ((l1 + l2) * (1.0 + 0.1 * k) + l3) * 4.0)
            .sum::<f64>()
            + d * l1 * (1.7 - 1.4);
        let f = relay_figures(&square_record(&q)).unwrap();
        assert_eq!(f.cycles, 3);
        assert!(
            close(f.static_gain.unwrap(), 1.5 / (int / 36.0), 1e-9),
            "{f:?} {d}"
        );
        let q = Square {
            n_per: 240.7,
            ..SQUARE
        };
        let f = relay_figures(&square_record(&q)).unwrap();
        assert!(close(f.period, 12.0, 1e-6), "{f:?}");
        let q = Square {
            periods: 6,
            ..SQUARE
        };
        let f = relay_figures(&square_record(&q)).unwrap();
        assert!(close(f.period, 12.0, 1e-12) && f.cycles == 2, "{f:?}");
        for (amp, ok) in [(4e-4, false), (6e-4, true)] {
            let q = Square {
                amp,
                mean: 1000.0,
                ..SQUARE
            };
            assert_eq!(oscillation_figures(&square_record(&q)).is_ok(), ok, "{amp}");
        }
        let q = Square {
            levels: [-0.05, 2e-4, 0.0503],
            ..SQUARE
        };
        let f = relay_figures(&square_record(&q)).unwrap();
        assert!(close(f.static_gain.unwrap(), 9000.0, 1e-9), "{f:?}");
    }
}
