//! One simulation engine for any process under any sampled controller:
//! `simulate_loop(process, control, scenario, settings) -> Trace`.
//!
//! At each sample `t_k = k Ts` the controller reads the measurement
//! `y_m(t_k) = h(x(t_k - theta_y)) + n_k` and the set point `r(t_k)`, and its output is held
//! until the next sample. The process sees `u(t - theta_u) + d(t - theta_u)`: the load `d`
//! enters at the plant input and passes through the input delay, like the control.
//! Between samples:
//! * a linear process ([`Process::as_linear`]) is propagated exactly (matrix exponential of the
//!   augmented system) over pieces on which its input is constant;
//! * a nonlinear one by classical RK4 with step `dt`, the steps split at the instants where the
//!   delayed input changes.
//! An element that switches on a level of `y` between samples (a continuous relay) has the
//! crossing located inside the integration step (on the cubic Hermite interpolant of `y` and
//! `y'`), and the switch takes effect at that instant. `sim` imports no `analysis`.

use super::Noise;
use crate::controller::sampled::{Control, ControlStatus};
use crate::process::Process;
use nalgebra::{DMatrix, DVector};

/// A schedule of values: steps at given instants, optionally ramps.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Schedule {
    /// `(t, value)`: the value from `t` on (before the first entry: `initial`).
    pub steps: Vec<(f64, f64)>,
    /// `(t, slope)`: a ramp added from `t` on.
    pub ramps: Vec<(f64, f64)>,
    pub initial: f64,
}

impl Schedule {
    pub fn constant(v: f64) -> Schedule {
        Schedule {
            initial: v,
            ..Default::default()
        }
    }
    pub fn step(at: f64, to: f64, initial: f64) -> Schedule {
        Schedule {
            steps: vec![(at, to)],
            ramps: vec![],
            initial,
        }
    }
    pub fn at(&self, t: f64) -> f64 {
        let mut v = self.initial;
        for &(ts, val) in &self.steps {
            if t >= ts {
                v = val;
            }
        }
        for &(ts, slope) in &self.ramps {
            if t >= ts {
                v += slope * (t - ts);
            }
        }
        v
    }
}

/// Set point, load and noise over a run.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Scenario {
    pub setpoint: Schedule,
    /// Load at the plant input, in the units of `u`.
    pub load: Schedule,
    pub noise_std: f64,
    pub seed: u64,
    pub duration: f64,
}

/// Settings of the engine.
#[derive(Clone, Debug, PartialEq)]
pub struct LoopSettings {
    /// Controller sample period.
    pub ts: f64,
    /// Integration step of a nonlinear process (at most `ts`).
    pub dt: f64,
    /// Initial state (default: the process at rest, `x = 0`).
    pub x0: Option<Vec<f64>>,
    /// Initial controller output (bumpless start).
    pub u0: f64,
    /// Force RK4 even for a linear process (for cross-checks).
    pub force_rk4: bool,
    /// The run stops as diverged when the measured output leaves `[-limit, limit]`.
    pub divergence_limit: f64,
}

impl Default for LoopSettings {
    fn default() -> Self {
        LoopSettings {
            ts: 0.01,
            dt: 0.001,
            x0: None,
            u0: 0.0,
            force_rk4: false,
            divergence_limit: 1e12,
        }
    }
}

/// A simulated run: one row per sample; `events` holds the located switching instants.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Trace {
    pub t: Vec<f64>,
    pub r: Vec<f64>,
    pub d: Vec<f64>,
    pub u: Vec<f64>,
    pub y: Vec<f64>,
    /// `(t, new u)` of every switch located between samples.
    pub events: Vec<(f64, f64)>,
    /// Samples where the controller's output saturated or fell back.
    pub saturated: usize,
    pub fallbacks: usize,
    /// Set when the process state left the finite numbers (the run stops there).
    pub diverged: bool,
}

/// Errors of the engine.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum EngineError {
    #[error("{field} = {value} is invalid: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("{0}")]
    TooLarge(crate::limits::LimitError),
}

/// The delayed plant input: the controller output's changes at the instants they reach the
/// process (`t + theta_u`), so that lookups and the next change compare the same numbers.
struct InputLine {
    /// `(t + delay, u)`, ascending.
    changes: Vec<(f64, f64)>,
    u0: f64,
    delay: f64,
}

impl InputLine {
    fn push(&mut self, t: f64, u: f64) {
        self.changes.push((t + self.delay, u));
    }
    fn u_at(&self, t: f64) -> f64 {
        match self.changes.partition_point(|c| c.0 <= t) {
            0 => self.u0,
            i => self.changes[i - 1].1,
        }
    }
    /// The next instant after `t` (strictly) where the process input changes.
    fn next_change(&self, t: f64) -> f64 {
        let i = self.changes.partition_point(|c| c.0 <= t);
        self.changes.get(i).map_or(f64::INFINITY, |c| c.0)
    }
}

/// Measured output history for the measurement delay: fine samples and, with a delay, the
/// output's slopes at both ends of each piece (the input of the piece, so that a jump of `y'`
/// at an input change is kept), interpolated by cubic Hermite (fourth order in the step).
struct OutputLine {
    t: Vec<f64>,
    y: Vec<f64>,
    /// `(y'(t_i+), y'(t_{i+1}-))` of piece `i`; empty without a delay.
    slopes: Vec<(f64, f64)>,
    /// The input and end slope of the last piece: the next piece starts from the same state, so
    /// under the same input its start slope is this one.
    last: Option<(f64, f64)>,
    delay: f64,
}

/// `dy/dt = h'(x) f(x, w)`.
fn output_slope(p: &dyn Process, x: &DVector<f64>, w: f64) -> f64 {
    let mut f = vec![0.0; x.len()];
    p.rhs(x.as_slice(), w, &mut f);
    p.output_gradient(x.as_slice())
        .iter()
        .zip(&f)
        .map(|(g, v)| g * v)
        .sum()
}

impl OutputLine {
    /// Append the state reached at `t` from `x_old` under the input `w`.
    fn push(&mut self, p: &dyn Process, t: f64, x_old: &DVector<f64>, x: &DVector<f64>, w: f64) {
        self.t.push(t);
        self.y.push(p.output(x.as_slice()));
        if self.delay > 0.0 {
            let d0 = match self.last {
                Some((w0, d)) if w0 == w => d,
                _ => output_slope(p, x_old, w),
            };
            let d1 = output_slope(p, x, w);
            self.last = Some((w, d1));
            self.slopes.push((d0, d1));
        }
    }

    /// The first instant in `(a, b]` where the delayed output crosses `level` in the direction
    /// given (linear interpolation of the stored samples).
    fn crossing(&self, a: f64, b: f64, level: f64, rising: bool) -> Option<f64> {
        let (ya, yb) = (self.at(a), self.at(b));
        // an output resting on the level leaves it at the crossing (e = 0 keeps the relay)
        let hit = if rising {
            ya <= level && yb > level
        } else {
            ya >= level && yb < level
        };
        if !hit {
            return None;
        }
        let (mut lo, mut hi) = (a, b);
        for _ in 0..60 {
            let m = 0.5 * (lo + hi);
            let ym = self.at(m);
            let before = if rising { ym <= level } else { ym >= level };
            if before {
                lo = m;
            } else {
                hi = m;
            }
        }
        Some(hi)
    }

    fn at(&self, t: f64) -> f64 {
        let tq = t - self.delay;
        if self.t.is_empty() || tq <= self.t[0] {
            return self.y.first().copied().unwrap_or(0.0);
        }
        let i = self.t.partition_point(|x| *x <= tq);
        if i >= self.t.len() {
            return *self.y.last().unwrap_or(&0.0);
        }
        let (t0, t1) = (self.t[i - 1], self.t[i]);
        let h = t1 - t0;
        let s = (tq - t0) / h;
        let (y0, y1) = (self.y[i - 1], self.y[i]);
        match self.slopes.get(i - 1) {
            Some(&(d0, d1)) => {
                let h00 = (1.0 + 2.0 * s) * (1.0 - s) * (1.0 - s);
                let h10 = s * (1.0 - s) * (1.0 - s);
                let h01 = s * s * (3.0 - 2.0 * s);
                let h11 = s * s * (s - 1.0);
                h00 * y0 + h10 * h * d0 + h01 * y1 + h11 * h * d1
            }
            None => y0 + s * (y1 - y0),
        }
    }
}

/// Simulate `control` on `process` through `scenario` (see the module doc).
pub fn simulate_loop(
    process: &dyn Process,
    control: &mut dyn Control,
    scenario: &Scenario,
    s: &LoopSettings,
) -> Result<Trace, EngineError> {
    for (field, v) in [("ts", s.ts), ("dt", s.dt), ("duration", scenario.duration)] {
        if !(v > 0.0 && v.is_finite()) {
            return Err(EngineError::Invalid {
                field,
                value: v,
                reason: "must be > 0 and finite",
            });
        }
    }
    if !(scenario.noise_std >= 0.0 && scenario.noise_std.is_finite()) {
        return Err(EngineError::Invalid {
            field: "noise",
            value: scenario.noise_std,
            reason: "must be >= 0",
        });
    }
    let steps = scenario.duration / s.ts;
    let fine = scenario.duration / s.dt.min(s.ts);
    crate::limits::check_samples(fine.max(steps)).map_err(EngineError::TooLarge)?;
    let steps = steps.round() as usize;
    let n = process.states();
    let mut x = DVector::from_vec(s.x0.clone().unwrap_or_else(|| vec![0.0; n]));
    let mut input = InputLine {
        changes: Vec::with_capacity(steps + 1),
        u0: s.u0,
        delay: process.input_delay(),
    };
    let mut out = OutputLine {
        t: vec![0.0],
        y: vec![process.output(x.as_slice())],
        slopes: Vec::new(),
        last: None,
        delay: process.measurement_delay(),
    };
    let mut exact = if s.force_rk4 {
        None
    } else {
        process
            .as_linear()
            .map(|lp| ExactStep::new(&lp.ss.a, &lp.ss.b))
    };
    control.reset(s.u0);
    let mut noise = Noise::new(scenario.seed);
    let mut tr = Trace::default();
    for k in 0..=steps {
        let t = k as f64 * s.ts;
        let nk = if scenario.noise_std > 0.0 {
            scenario.noise_std * noise.gaussian()
        } else {
            0.0
        };
        let ym = out.at(t) + nk;
        let r = scenario.setpoint.at(t);
        let o = control.step(t, r, ym);
        match o.status {
            ControlStatus::Saturated => tr.saturated += 1,
            ControlStatus::Fallback => tr.fallbacks += 1,
            ControlStatus::Ok => {}
        }
        input.push(t, o.u);
        tr.t.push(t);
        tr.r.push(r);
        tr.d.push(scenario.load.at(t));
        tr.u.push(o.u);
        tr.y.push(ym);
        if !x.iter().all(|v| v.is_finite()) || !(ym.abs() <= s.divergence_limit) {
            tr.diverged = true;
            break;
        }
        if k == steps {
            break;
        }
        let t_next = t + s.ts;
        let mut tc = t;
        let mut guard = 0usize;
        while tc < t_next - 1e-12 * s.ts && guard < 1_000_000 {
            guard += 1;
            let mut te = input.next_change(tc).min(t_next).min(tc + s.dt);
            if t_next - te <= 1e-12 * s.ts || te <= tc {
                te = te.max(t_next.min(tc + s.dt));
            }
            let w = input.u_at(tc) + scenario.load.at(tc - input.delay);
            let x_new = match &mut exact {
                Some(e) => e.advance(&x, w, te - tc),
                None => rk4(process, &x, w, te - tc),
            };
            // a switch between samples: locate the crossing of the measured level
            if let Some(sw) = control.switching_level(r) {
                let y0 = process.output(x.as_slice());
                let y1 = process.output(x_new.as_slice());
                let crossed = if sw.rising {
                    y0 <= sw.level && y1 > sw.level
                } else {
                    y0 >= sw.level && y1 < sw.level
                };
                // with a measurement delay the measured crossing is a past crossing of y,
                // located on the stored output (delays of at least one integration step)
                if out.delay >= te - tc && out.delay > 0.0 {
                    if let Some(tcross) = out.crossing(tc, te, sw.level, sw.rising) {
                        let x_new = match &mut exact {
                            Some(e) => e.advance(&x, w, tcross - tc),
                            None => rk4(process, &x, w, tcross - tc),
                        };
                        out.push(process, tcross, &x, &x_new, w);
                        x = x_new;
                        let u_new = control.switch(tcross);
                        input.push(tcross, u_new);
                        tr.events.push((tcross, u_new));
                        tc = tcross;
                        continue;
                    }
                }
                if crossed && out.delay == 0.0 {
                    let frac = locate(process, &x, w, te - tc, sw.level, &mut exact);
                    let ts_ = tc + frac;
                    let x_new = match &mut exact {
                        Some(e) => e.advance(&x, w, frac),
                        None => rk4(process, &x, w, frac),
                    };
                    out.push(process, ts_, &x, &x_new, w);
                    x = x_new;
                    let u_new = control.switch(ts_);
                    input.push(ts_, u_new);
                    tr.events.push((ts_, u_new));
                    tc = ts_;
                    continue;
                }
            }
            out.push(process, te, &x, &x_new, w);
            x = x_new;
            tc = te;
        }
    }
    Ok(tr)
}

/// The fraction of a step of length `h` at which `y` reaches `level` (bisection on the exact
/// or RK4 propagation from the step's start; the input is constant over the step).
fn locate(
    p: &dyn Process,
    x: &DVector<f64>,
    w: f64,
    h: f64,
    level: f64,
    exact: &mut Option<ExactStep>,
) -> f64 {
    let mut prop = |s: f64| -> f64 {
        let xs = match exact {
            Some(e) => e.advance(x, w, s),
            None => rk4(p, x, w, s),
        };
        p.output(xs.as_slice()) - level
    };
    let (mut a, mut b) = (0.0, h);
    // the first instant past the level: an output resting on it counts as before
    let fb = prop(b);
    for _ in 0..50 {
        let m = 0.5 * (a + b);
        if prop(m) * fb > 0.0 {
            b = m;
        } else {
            a = m;
        }
    }
    0.5 * (a + b)
}

fn rk4(p: &dyn Process, x: &DVector<f64>, u: f64, h: f64) -> DVector<f64> {
    let n = x.len();
    let f = |xs: &DVector<f64>| {
        let mut d = vec![0.0; n];
        p.rhs(xs.as_slice(), u, &mut d);
        DVector::from_vec(d)
    };
    let k1 = f(x);
    let k2 = f(&(x + &k1 * (0.5 * h)));
    let k3 = f(&(x + &k2 * (0.5 * h)));
    let k4 = f(&(x + &k3 * h));
    x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
}

/// Exact propagation of `x' = A x + B w` with `w` constant, with the last step's matrices kept.
struct ExactStep {
    a: DMatrix<f64>,
    b: DVector<f64>,
    cache: Option<(f64, DMatrix<f64>, DVector<f64>)>,
    full: Option<(f64, DMatrix<f64>, DVector<f64>)>,
}

impl ExactStep {
    fn new(a: &DMatrix<f64>, b: &DVector<f64>) -> ExactStep {
        ExactStep {
            a: a.clone(),
            b: b.clone(),
            cache: None,
            full: None,
        }
    }
    fn advance(&mut self, x: &DVector<f64>, w: f64, h: f64) -> DVector<f64> {
        let hit = matches!(&self.cache, Some((hh, _, _)) if *hh == h);
        if !hit && self.full.as_ref().is_some_and(|f| f.0 == h) {
            std::mem::swap(&mut self.cache, &mut self.full);
        } else if !hit {
            // keep the last full step's matrices aside: partial steps come and go
            if self.cache.is_some() && self.full.is_none() {
                self.full = self.cache.take();
            }
            let n = self.a.nrows();
            let mut big = DMatrix::<f64>::zeros(n + 1, n + 1);
            big.view_mut((0, 0), (n, n)).copy_from(&(&self.a * h));
            for i in 0..n {
                big[(i, n)] = self.b[i] * h;
            }
            let e = big.exp();
            self.cache = Some((
                h,
                e.view((0, 0), (n, n)).into_owned(),
                e.view((0, n), (n, 1)).column(0).into_owned(),
            ));
        }
        let (_, phi, gam) = self.cache.as_ref().expect("cache filled above");
        phi * x + gam * w
    }
}
