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
    d.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    let mad = d[d.len() / 2];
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
