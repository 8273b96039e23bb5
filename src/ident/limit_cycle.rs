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
