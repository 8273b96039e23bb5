//! Experiment records (METHODS 3.4): the `Experiment` (uniform samples t, u, y and the relay
//! switching list), its checks, the recovery of switching instants between samples, the CSV
//! reader and the white-noise level of a record.

use serde::Serialize;

/// Errors of identification input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IdentError {
    #[error("the data: {0}")]
    Data(String),
    #[error("{0}")]
    Invalid(String),
}

/// A recorded experiment: uniform samples `t`, `u`, `y` and the relay switching list.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Experiment {
    pub t: Vec<f64>,
    pub u: Vec<f64>,
    pub y: Vec<f64>,
    /// `(time, new level)`; `u = 0` before the first entry.
    pub switches: Vec<(f64, f64)>,
    pub dt: f64,
    /// The relay hysteresis, when the record states it (a `# ... hysteresis = X` comment).
    pub hysteresis: Option<f64>,
    /// The signed-square element of a square-element record (its `# square kq = ..` comment);
    /// such a record's input (more than two levels) is taken as held between the samples.
    pub square: Option<SquareParams>,
}

/// The settings of the signed-square element (METHODS 11.2) as a record states them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SquareParams {
    pub kq: f64,
    pub bias: f64,
    pub umax: f64,
    pub kick: f64,
    pub kick_time: f64,
}

impl SquareParams {
    /// The element these parameters describe, for a replay of the experiment.
    pub fn element(&self) -> crate::sim::experiment::Element {
        crate::sim::experiment::Element::Square {
            kq: self.kq,
            bias: self.bias,
            umax: self.umax,
            kick: self.kick,
            kick_time: self.kick_time,
        }
    }
}

impl Experiment {
    /// True when the input is a sampled, held signal (more than two levels: the square
    /// element), not a relay's two levels.
    pub fn held_input(&self) -> bool {
        let mut levels: Vec<u64> = self.switches.iter().map(|s| s.1.to_bits()).collect();
        levels.sort_unstable();
        levels.dedup();
        levels.len() > 2
    }
}

impl Experiment {
    /// From columns; checks them, recovers the switching instants from `u` and resamples a
    /// non-uniform record onto a uniform grid (linear interpolation of y; u held).
    pub fn from_columns(t: Vec<f64>, u: Vec<f64>, y: Vec<f64>) -> Result<Experiment, IdentError> {
        Experiment::from_record(t, u, y, None, false)
    }

    /// From columns of a logged relay test. The logged `u` changes at the first sample after
    /// each switch; the switching instant itself lies inside the preceding step, where `y`
    /// reached the relay threshold (`+hysteresis` on the way to the low level, `-hysteresis` on
    /// the way to the high one, `e = -y`). It is recovered as the root of the cubic through the
    /// four samples around the step; where `y` does not cross there (noise), the middle of the
    /// step is taken. With `sampled` (a relay that decides at the samples) the logged instants
    /// are exact and kept.
    pub fn from_record(
        t: Vec<f64>,
        u: Vec<f64>,
        y: Vec<f64>,
        hysteresis: Option<f64>,
        sampled: bool,
    ) -> Result<Experiment, IdentError> {
        let n = t.len();
        if n < 20 || u.len() != n || y.len() != n {
            return Err(IdentError::Data(format!(
                "need at least 20 rows of t, u, y (got {n})"
            )));
        }
        for (name, v) in [("t", &t), ("u", &u), ("y", &y)] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(IdentError::Data(format!(
                    "column {name} has a non-finite value at row {}",
                    i + 1
                )));
            }
        }
        if let Some(i) = (1..n).find(|&i| t[i] <= t[i - 1]) {
            return Err(IdentError::Data(format!(
                "time is not increasing at row {} (t = {} after {})",
                i + 1,
                t[i],
                t[i - 1]
            )));
        }
        let mut switches = vec![(t[0], u[0])];
        for i in 1..n {
            if u[i] != u[i - 1] {
                switches.push((t[i], u[i]));
            }
        }
        if switches.len() < 3 {
            return Err(IdentError::Data(
                "no switching in u: the record is not a relay test".into(),
            ));
        }
        // more than two levels: a sampled element's output (the square element), held between
        // the samples, so the logged instants are the exact ones
        let levels: std::collections::BTreeSet<u64> = u.iter().map(|x| x.to_bits()).collect();
        if !sampled && levels.len() <= 2 {
            let high = u.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            recover_switch_instants(&t, &y, &mut switches, high, hysteresis.unwrap_or(0.0));
        }
        let mut dts: Vec<f64> = (1..n).map(|i| t[i] - t[i - 1]).collect();
        dts.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
        let dt = dts[dts.len() / 2];
        let uniform = dts[0] > 0.999 * dt && dts[dts.len() - 1] < 1.001 * dt;
        let (t2, u2, y2) = if uniform {
            (t, u, y)
        } else {
            let m = ((t[n - 1] - t[0]) / dt).floor() as usize + 1;
            let mut tt = Vec::with_capacity(m);
            let mut uu = Vec::with_capacity(m);
            let mut yy = Vec::with_capacity(m);
            let mut j = 0;
            for k in 0..m {
                let tk = t[0] + k as f64 * dt;
                while j + 1 < n && t[j + 1] <= tk {
                    j += 1;
                }
                let yk = if j + 1 < n {
                    y[j] + (y[j + 1] - y[j]) * (tk - t[j]) / (t[j + 1] - t[j])
                } else {
                    y[n - 1]
                };
                tt.push(tk);
                uu.push(u[j]);
                yy.push(yk);
            }
            (tt, uu, yy)
        };
        Ok(Experiment {
            t: t2,
            u: u2,
            y: y2,
            switches,
            dt,
            hysteresis,
            square: None,
        })
    }
}

/// See [`Experiment::from_record`]: moves each logged switch (after the first entry) to the
/// instant inside the preceding step where `y` reached the threshold.
fn recover_switch_instants(
    t: &[f64],
    y: &[f64],
    switches: &mut [(f64, f64)],
    high: f64,
    hysteresis: f64,
) {
    let n = t.len();
    let mut i = 1;
    for sw in switches.iter_mut().skip(1) {
        while i < n && t[i] < sw.0 {
            i += 1;
        }
        if i == 0 || i >= n || t[i] != sw.0 {
            continue;
        }
        let thr = if sw.1 == high {
            -hysteresis
        } else {
            hysteresis
        };
        let lo = i.saturating_sub(2);
        let hi = (i + 1).min(n - 1);
        let (ts, ys) = (&t[lo..=hi], &y[lo..=hi]);
        let p = |x: f64| -> f64 {
            // Lagrange interpolation through the (up to four) samples
            let mut acc = 0.0;
            for j in 0..ts.len() {
                let mut l = 1.0;
                for m in 0..ts.len() {
                    if m != j {
                        l *= (x - ts[m]) / (ts[j] - ts[m]);
                    }
                }
                acc += l * ys[j];
            }
            acc - thr
        };
        let (mut a, mut b) = (t[i - 1], t[i]);
        let (fa, fb) = (p(a), p(b));
        sw.0 = if fa * fb < 0.0 {
            for _ in 0..60 {
                let m = 0.5 * (a + b);
                if p(m) * fa > 0.0 {
                    a = m;
                } else {
                    b = m;
                }
            }
            0.5 * (a + b)
        } else if fa == 0.0 {
            a
        } else if fb == 0.0 {
            b
        } else {
            0.5 * (t[i - 1] + t[i])
        };
    }
}

/// Robust white-noise level from second differences: `(MAD(d2 y)/0.6745)^2/6`.
pub fn noise_std(y: &[f64]) -> f64 {
    if y.len() < 5 {
        return 0.0;
    }
    // fourth differences: a smooth response contributes its fourth derivative times dt^4 (not
    // the curvature, as second differences would); white noise of variance s^2 gives 70 s^2
    let mut d: Vec<f64> = (4..y.len())
        .map(|i| (y[i] - 4.0 * y[i - 1] + 6.0 * y[i - 2] - 4.0 * y[i - 3] + y[i - 4]).abs())
        .collect();
    // the median by selection (the element a full sort would put at len/2), O(len)
    let mid = d.len() / 2;
    let (_, &mut mad, _) = d.select_nth_unstable_by(mid, |a, b| {
        a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal)
    });
    ((mad / 0.6745).powi(2) / 70.0).sqrt()
}

/// Parse a CSV with columns t, u, y (any order, named in a header; `#` lines are comments).
pub fn read_csv(text: &str) -> Result<Experiment, IdentError> {
    // the experiment's settings comment may state the hysteresis
    let hysteresis = text
        .lines()
        .filter(|l| l.trim_start().starts_with('#'))
        .find_map(|l| {
            l.split("hysteresis = ").nth(1).and_then(|v| {
                v.split(|c: char| c == ',' || c.is_whitespace())
                    .next()?
                    .parse::<f64>()
                    .ok()
            })
        });
    let mut lines = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty());
    let header = lines
        .next()
        .ok_or_else(|| IdentError::Data("the file is empty".into()))?;
    let names: Vec<String> = header.split(',').map(|s| s.trim().to_lowercase()).collect();
    let col = |n: &str| {
        names.iter().position(|x| x == n).ok_or_else(|| {
            IdentError::Data(format!(
                "missing column '{n}' (the header must name t, u and y; found: {header})"
            ))
        })
    };
    let (it, iu, iy) = (col("t")?, col("u")?, col("y")?);
    let (mut t, mut u, mut y) = (Vec::new(), Vec::new(), Vec::new());
    for (k, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').map(|s| s.trim()).collect();
        let get = |i: usize, name: &str| -> Result<f64, IdentError> {
            let s = f
                .get(i)
                .ok_or_else(|| IdentError::Data(format!("row {}: missing {name}", k + 2)))?;
            s.parse::<f64>().map_err(|_| {
                IdentError::Data(format!("row {}: {name} = '{s}' is not a number", k + 2))
            })
        };
        t.push(get(it, "t")?);
        u.push(get(iu, "u")?);
        y.push(get(iy, "y")?);
    }
    // a relay that decided at the samples says so (`decision = sampled`)
    let sampled = text
        .lines()
        .filter(|l| l.trim_start().starts_with('#'))
        .any(|l| l.contains("decision = sampled"));
    let mut x = Experiment::from_record(t, u, y, hysteresis, sampled)?;
    x.square = text
        .lines()
        .filter(|l| l.trim_start().starts_with('#'))
        .find_map(|l| l.split("# square ").nth(1).and_then(parse_square_comment));
    Ok(x)
}

/// `kq = 1, bias = 0, umax = 50, kick = 0.05, kick_time = 0.5 ...` as written by `experiment`.
fn parse_square_comment(rest: &str) -> Option<SquareParams> {
    let get = |k: &str| -> Option<f64> {
        rest.split(',').find_map(|item| {
            let (a, b) = item.split_once('=')?;
            if a.trim() == k {
                b.split_whitespace().next()?.parse().ok()
            } else {
                None
            }
        })
    };
    Some(SquareParams {
        kq: get("kq")?,
        bias: get("bias").unwrap_or(0.0),
        umax: get("umax")?,
        kick: get("kick").unwrap_or(0.0),
        kick_time: get("kick_time").unwrap_or(0.0),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, dt: f64) -> Vec<f64> {
        (0..n).map(|i| i as f64 * dt).collect()
    }

    /// A relay on `y = sin t` with hysteresis eps (`e = -y`): low when y rises through eps
    /// (`t = asin eps + 2 pi k`), high when it falls through -eps (`t = pi + asin eps + 2 pi k`);
    /// u logged from the first sample at or after each instant. Returns (t, u, y, instants).
    fn sine_relay(dt: f64, n: usize, eps: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
        let t = grid(n, dt);
        let y: Vec<f64> = t.iter().map(|v| v.sin()).collect();
        let mut inst = Vec::new();
        for k in 0..10 {
            let base = 2.0 * std::f64::consts::PI * k as f64 + eps.asin();
            inst.push(base);
            inst.push(base + std::f64::consts::PI);
        }
        let inst: Vec<f64> = inst
            .into_iter()
            .filter(|s| *s > 0.0 && *s < t[n - 1])
            .collect();
        let u = t
            .iter()
            .map(|&ti| {
                let k = inst.iter().filter(|&&s| s <= ti).count();
                if k % 2 == 0 {
                    1.0
                } else {
                    -1.0
                }
            })
            .collect();
        (t, u, y, inst)
    }

    #[test]
    fn switch_instants_are_recovered_between_the_samples() {
        for eps in [0.0, 0.1] {
            let (t, u, y, inst) = sine_relay(0.05, 400, eps);
            let x =
                Experiment::from_record(t.clone(), u.clone(), y.clone(), Some(eps), false).unwrap();
            assert_eq!(x.switches.len(), inst.len() + 1);
            assert_eq!(x.switches[0], (0.0, 1.0));
            for (k, (s, want)) in x.switches[1..].iter().zip(&inst).enumerate() {
                // the cubic through four samples of sin: error ~ dt^4/24 ~ 3e-7
                assert!(
                    (s.0 - want).abs() < 2e-6,
                    "eps {eps} switch {k}: {} vs {want}",
                    s.0
                );
                assert_eq!(s.1, if k % 2 == 0 { -1.0 } else { 1.0 });
            }
            assert!((x.dt - 0.05).abs() < 1e-15);
            assert_eq!(x.t, t);
            assert_eq!(x.hysteresis, Some(eps));
            // a relay deciding at the samples keeps the logged instants
            let s = Experiment::from_record(t.clone(), u.clone(), y, Some(eps), true).unwrap();
            for (sw, want) in s.switches[1..].iter().zip(&inst) {
                assert_eq!(sw.0, t[(want / 0.05).ceil() as usize]);
            }
        }
    }

    #[test]
    fn switch_instant_at_a_sample_and_without_a_crossing() {
        // y linear, 0.25 per sample (dyadic: exact): rising, y[10] = 0.5 exactly, then falling
        // from sample 21 on; u logged low on samples 11..=30. The cubic through four samples of
        // a line is the line, and at a sample it is that sample exactly.
        let dt = 0.5;
        let t = grid(40, dt);
        let ramp = |top: f64| -> Vec<f64> {
            (0..40)
                .map(|i| {
                    if i <= 20 {
                        0.25 * (i as f64 - 8.0)
                    } else {
                        0.25 * (top - i as f64)
                    }
                })
                .collect()
        };
        let u: Vec<f64> = (0..40)
            .map(|i| if (11..=30).contains(&i) { -1.0 } else { 1.0 })
            .collect();
        // hysteresis 0.5: to low where y reaches +0.5 (exactly at the step's start, sample 10);
        // to high where y reaches -0.5: with y = 0.25 (32 - i) that is sample 34, outside the
        // step [30, 31] (y 0.5, 0.25): no crossing, the middle of the step
        let x =
            Experiment::from_record(t.clone(), u.clone(), ramp(32.0), Some(0.5), false).unwrap();
        assert_eq!(x.switches[1], (t[10], -1.0));
        assert_eq!(x.switches[2], (0.5 * (t[30] + t[31]), 1.0));
        // with y = 0.25 (29 - i) it reaches -0.5 exactly at the step's end, sample 31
        let x2 =
            Experiment::from_record(t.clone(), u.clone(), ramp(29.0), Some(0.5), false).unwrap();
        assert_eq!(x2.switches[2], (t[31], 1.0));
        // without hysteresis the threshold is 0, which y crossed at sample 8, before the step
        // [10, 11]: its middle; and 0 is crossed inside [30, 31] by 0.25 (30.6 - i), at 30.6
        let x3 = Experiment::from_record(t.clone(), u, ramp(30.6), None, false).unwrap();
        assert_eq!(x3.switches[1].0, 0.5 * (t[10] + t[11]));
        assert!(
            (x3.switches[2].0 - 30.6 * dt).abs() < 1e-12,
            "{:?}",
            x3.switches[2]
        );
    }

    #[test]
    fn records_are_checked() {
        let t = grid(30, 0.1);
        let u: Vec<f64> = (0..30)
            .map(|i| if (i / 5) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let y: Vec<f64> = t.iter().map(|v| v.sin()).collect();
        assert!(Experiment::from_columns(t.clone(), u.clone(), y.clone()).is_ok());
        let short =
            |k: usize| Experiment::from_columns(t[..k].to_vec(), u[..k].to_vec(), y[..k].to_vec());
        assert!(matches!(short(19), Err(IdentError::Data(_))));
        assert!(short(20).is_ok());
        assert!(Experiment::from_columns(t.clone(), u[..29].to_vec(), y.clone()).is_err());
        assert!(Experiment::from_columns(t.clone(), u.clone(), y[..29].to_vec()).is_err());
        for col in 0..3 {
            let mut c = [t.clone(), u.clone(), y.clone()];
            c[col][7] = f64::NAN;
            let [a, b, d] = c;
            let e = Experiment::from_columns(a, b, d).unwrap_err();
            assert!(e.to_string().contains("row 8"), "{e}");
        }
        let mut tb = t.clone();
        tb[12] = tb[11];
        let e = Experiment::from_columns(tb, u.clone(), y.clone()).unwrap_err();
        assert!(e.to_string().contains("row 13"), "{e}");
        // one switching only (two entries) is not a relay test; two are
        let one: Vec<f64> = (0..30).map(|i| if i < 15 { 1.0 } else { -1.0 }).collect();
        assert!(Experiment::from_columns(t.clone(), one, y.clone()).is_err());
        let two: Vec<f64> = (0..30)
            .map(|i| if (10..20).contains(&i) { -1.0 } else { 1.0 })
            .collect();
        let x2 = Experiment::from_columns(t.clone(), two, y.clone()).unwrap();
        assert_eq!(x2.switches.len(), 3);
        // a switch logged at the last sample: the cubic through the three samples there
        let mut last = u.clone();
        last[29] = -last[28];
        let x = Experiment::from_columns(t.clone(), last, y).unwrap();
        let s = x.switches[x.switches.len() - 1].0;
        assert!(s >= t[28] && s <= t[29], "{s}");
    }

    #[test]
    fn a_non_uniform_record_is_resampled() {
        // dt 0.125 (exact) with two samples moved (median 0.125); y = 2 t + 1 interpolates exactly
        let mut t = grid(30, 0.125);
        t[5] = 0.66;
        t[17] = 2.08;
        let u: Vec<f64> = (0..30)
            .map(|i| if (i / 4) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let y: Vec<f64> = t.iter().map(|v| 2.0 * v + 1.0).collect();
        let x = Experiment::from_record(t.clone(), u.clone(), y, None, true).unwrap();
        assert_eq!(x.dt, 0.125);
        assert_eq!(x.t.len(), 30); // floor(29 dt/dt) + 1
        for k in 0..30 {
            let tk = k as f64 * x.dt;
            assert!((x.t[k] - tk).abs() < 1e-12);
            assert!((x.y[k] - (2.0 * tk + 1.0)).abs() < 1e-12, "{k}");
            // u held: the last original sample at or before tk
            let j = t.iter().rposition(|&v| v <= tk + 1e-12).unwrap();
            assert_eq!(x.u[k], u[j], "{k}");
        }
        // within 0.1 % of the median the record is kept as it is
        let mut t2 = grid(30, 0.125);
        t2[5] += 0.00005;
        let x2 = Experiment::from_record(t2.clone(), u.clone(), t2.clone(), None, true).unwrap();
        assert_eq!(x2.t, t2);
        let mut t3 = grid(30, 0.125);
        t3[5] += 0.0002;
        let x3 = Experiment::from_record(t3.clone(), u, t3.clone(), None, true).unwrap();
        assert_ne!(x3.t, t3);
        // only the longest step too long (a missing sample, in a record from t = 2) or only
        // the shortest too short (an extra sample): both are resampled onto the dt grid
        let lin = |t: &[f64]| -> Vec<f64> { t.iter().map(|v| 2.0 * v + 1.0).collect() };
        let sq = |n: usize| -> Vec<f64> {
            (0..n)
                .map(|i| if (i / 4) % 2 == 0 { 1.0 } else { -1.0 })
                .collect()
        };
        let gap: Vec<f64> = (0..31)
            .filter(|&i| i != 10)
            .map(|i| 2.0 + i as f64 * 0.125)
            .collect();
        let xg = Experiment::from_record(gap.clone(), sq(30), lin(&gap), None, true).unwrap();
        assert_eq!(xg.t.len(), 31); // floor(3.75/0.125) + 1
        assert_eq!(xg.t[10], 3.25);
        assert_eq!(xg.y[10], 7.5);
        let mut extra = grid(30, 0.125);
        extra.insert(9, 1.0625);
        let xe = Experiment::from_record(extra.clone(), sq(31), lin(&extra), None, true).unwrap();
        assert_eq!(xe.t, grid(30, 0.125));
    }

    #[test]
    fn held_input_counts_levels() {
        let x = |levels: &[f64]| Experiment {
            t: vec![],
            u: vec![],
            y: vec![],
            switches: levels.iter().map(|v| (0.0, *v)).collect(),
            dt: 1.0,
            hysteresis: None,
            square: None,
        };
        assert!(!x(&[1.0, -1.0, 1.0, -1.0]).held_input());
        assert!(x(&[1.0, -1.0, 0.5]).held_input());
        assert!(!x(&[1.0]).held_input());
    }

    #[test]
    fn noise_level_from_fourth_differences() {
        // alternating +-s: every fourth difference is 16 s; a cubic adds nothing
        let s = 0.03;
        let y: Vec<f64> = (0..50)
            .map(|i| {
                let t = i as f64 * 0.1;
                s * if i % 2 == 0 { 1.0 } else { -1.0 } + 0.3 * t * t * t - t
            })
            .collect();
        let want = 16.0 * s / 0.6745 / 70f64.sqrt();
        assert!(
            (noise_std(&y) - want).abs() < 1e-9 * want,
            "{}",
            noise_std(&y)
        );
        // an impulse: |d| = 1, 4, 6, 4, 1, 0 -> sorted 0 1 1 4 4 6, the median (index 3) is 4
        let mut imp = vec![0.0; 10];
        imp[4] = 1.0;
        let want = 4.0 / 0.6745 / 70f64.sqrt();
        assert!((noise_std(&imp) - want).abs() < 1e-12);
        assert_eq!(noise_std(&[1.0, 2.0, 5.0, 1.0]), 0.0);
        assert!(noise_std(&[1.0, 2.0, 5.0, 1.0, 3.0]) > 0.0);
    }

    #[test]
    fn csv_with_comments_and_columns_in_any_order() {
        let mut text = String::from("# relay test, hysteresis = 0.1, decision = sampled\n# square kq = 2, umax = 50, kick = 0.05\n\ny, t ,U\n");
        let (t, u, y, _) = sine_relay(0.05, 400, 0.1);
        for i in 0..400 {
            text.push_str(&format!("{}, {}, {}\n", y[i], t[i], u[i]));
        }
        let x = read_csv(&text).unwrap();
        assert_eq!(x.hysteresis, Some(0.1));
        assert_eq!(x.y, y);
        assert_eq!(x.u, u);
        // sampled: the logged instants
        let first = u.iter().position(|v| *v < 0.0).unwrap();
        assert_eq!(x.switches[1], (t[first], -1.0));
        assert_eq!(
            x.square,
            Some(SquareParams {
                kq: 2.0,
                bias: 0.0,
                umax: 50.0,
                kick: 0.05,
                kick_time: 0.0
            })
        );
        // without the comments: no hysteresis, recovered instants, no square element
        let plain: String = text.lines().skip(3).map(|l| format!("{l}\n")).collect();
        let x = read_csv(&plain).unwrap();
        assert_eq!(x.hysteresis, None);
        assert_eq!(x.square, None);
        assert!(x.switches[1].0 < t[first]);
        // a square comment without umax is not one
        let nok = text.replace("umax = 50, ", "");
        assert_eq!(read_csv(&nok).unwrap().square, None);
        let full = text.replace(
            "# square kq = 2,",
            "# square kq = 2, bias = 0.5, kick_time = 3,",
        );
        assert_eq!(
            read_csv(&full).unwrap().square,
            Some(SquareParams {
                kq: 2.0,
                bias: 0.5,
                umax: 50.0,
                kick: 0.05,
                kick_time: 3.0
            })
        );
        // errors
        assert!(read_csv("# only\n\n")
            .unwrap_err()
            .to_string()
            .contains("empty"));
        assert!(read_csv("t, u\n1, 2\n")
            .unwrap_err()
            .to_string()
            .contains("'y'"));
        assert!(read_csv("t, u, y\n1, 2\n")
            .unwrap_err()
            .to_string()
            .contains("row 2: missing y"));
        assert!(read_csv("t, u, y\n0, 1, 0\n1, x, 2\n")
            .unwrap_err()
            .to_string()
            .contains("row 3: u = 'x'"));
    }
}
