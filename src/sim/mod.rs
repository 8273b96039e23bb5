//! Closed-loop step simulation with an exact delay line.
//!
//! The plant's rational part and the controller form one linear system driven by the delayed
//! plant input `w(t) = u(t - theta) + d(t - theta)`, the set point and the measurement noise. With
//! `theta` a whole number of steps, `w` over a step is already known from the delay line: the
//! cubic Hermite interpolant of `u` and `du/dt` at the samples (jumps and kinks kept as left and
//! right limits, wherever they recur a delay later), and the linear part is propagated exactly
//! over it (Van Loan). The error comes only from the interpolation of `u` (fourth order in `dt`);
//! the stiff modes (derivative filter, fast lags) are exact. Delay-free loops are closed
//! algebraically and propagated exactly (ZOH of the step inputs).
//!
//! The base step is 1/20 of the fastest time scale: the delay, the plant's poles, and `20 Tf` of
//! the derivative filter or of a fast controller pole (`2 Tf` for a set-point kick, `6 Tf` for
//! any step into a plant of relative degree 0 or 1, whose y or dy/dt jumps), but not below
//! `slow / 8e5` (`slow / 2e4` where the step cannot grow). A delayed loop with the default step
//! and horizon takes steps of `2^level` base steps (see `StepRun::step_ticks`), up to the delay
//! and 1/20 of the slowest time scale: the level rises where the latest `u` is one cubic over a
//! doubled step to 1e-8 of its largest value, falls where the stretch of the delay line a step
//! reads is not, and restarts at 0 where a jump or kink of `u` reaches the plant. The delay
//! line is then a piecewise cubic with samples wherever a step ended. A delay-free loop without
//! direct feedthrough grows its step the same way up to `slow / 20`, tested on the error's
//! cubic (its inputs are constant after t = 0, so every step is exact; see
//! `StepRun::free_step_ticks`).
//!
//! Inputs: a unit set-point step (`e = r - y`) or a unit load step at the plant input
//! (`y = G (u + d)`, `r = 0`, `e = -y`). Metrics: ISE, IAE, ITAE (Simpson's rule on the Hermite
//! mid-step error, exact across sign changes), overshoot `(max y - r)/r` for a set-point step
//! (fraction; the maximum of the Hermite cubic inside each step), peak |e|, 2 % settling time,
//! total variation of `u`. By default the horizon runs until |e| and its slope stay below
//! `QUIET` (1e-6) of the peak for a stretch of twice the slowest time scale, and the exponential
//! tail beyond is added, so the error integrals are complete.
//!
//! One load run can carry the set-point response as well ([`simulate_load_and_setpoint`]):
//! for any linear loop `y_d = G S d` and `y_r = G S C_r r`, so `y_r = C_r y_d`, the load
//! response filtered by the set-point controller. The filter is read from the controller's own
//! modes where it can be (a PID, a one-degree-of-freedom controller) or appended to the state,
//! and propagates exactly with the loop; its step grows only where the set-point error is one
//! cubic as well.

pub mod discretize;
pub mod engine;
pub mod experiment;
pub mod inner;
pub mod relay;

use crate::controller::Controller;
use crate::model::{Plant, StateSpace, Tf};
use nalgebra::{DMatrix, DVector};
use serde::Serialize;

/// Which step the error integral is taken for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StepInput {
    /// Unit step load at the plant input, `r = 0`, `e = -y`.
    Load,
    /// Unit set-point step, `d = 0`, `e = r - y`.
    Setpoint,
}

impl StepInput {
    pub fn as_str(&self) -> &'static str {
        match self {
            StepInput::Load => "load",
            StepInput::Setpoint => "setpoint",
        }
    }
}

/// Errors of simulation set-up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    #[error("{field} = {value} is invalid: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("a pure derivative (n = inf) cannot be simulated: give a finite filter n")]
    PureDerivative,
    #[error("the controller is improper and cannot be simulated")]
    ImproperController,
    #[error("the relay chatters: more than 200 switches within one sample at t = {t} ({switches} so far); a loop without delay, or with one far below dt, slides on the switching surface: add hysteresis or use a sampled relay")]
    Chattering { t: f64, switches: usize },
    #[error("the delay-free loop is algebraically ill-posed (1 + D_c D_p = 0)")]
    IllPosed,
    #[error("output limits are simulated for plants with a delay only")]
    LimitsNeedDelay,
    #[error("{what}: {limit}")]
    TooLarge {
        what: String,
        limit: crate::limits::LimitError,
    },
    #[error("dt = {dt} is too small: the loop settles over about {needed} s, which takes {steps:.3e} steps, more than the {max} allowed (give a larger --dt or a --horizon)")]
    HorizonUnreachable {
        dt: f64,
        needed: f64,
        steps: f64,
        max: usize,
    },
}

/// Delays below this fraction of the loop's fastest other time scale are neglected in simulation
/// (the plant input `u(t - theta) = u(t) - theta u'(t) + ...` differs by a relative `theta/T`,
/// below 1e-6, the accuracy of the default step): an exact delay line would need `theta` itself as
/// the step and `T/theta` times more steps. The result says so (`delay_neglected`).
pub const TINY_DELAY: f64 = 1e-6;

/// Default steps per fastest time scale: the cubic-Hermite delay line and Simpson integrals are
/// fourth order, so twenty steps give about 1e-6 relative accuracy on the error integrals.
const STEPS_PER_FAST: f64 = 20.0;
/// A doubled step stays below `slow / MIN_STEPS_PER_SLOW` (the metrics' quadrature and the
/// settling test resolve the slowest time scale; the interpolation error itself is controlled by
/// `DOUBLING_TOLERANCE`).
const MIN_STEPS_PER_SLOW: f64 = 20.0;
/// The derivative filter's time constant times this is the fast scale where a step into a
/// plant of relative degree 0 or 1 makes y or dy/dt jump (the exponential in u is smaller than a
/// set-point kick's, whose factor is 2).
const PLANT_KICK_FACTOR: f64 = 6.0;
/// A run ends after a stretch of `2 slow` in which the error and its slope times `slow` stay
/// below `QUIET` of the error's peak; the exponential tail beyond is added analytically.
const QUIET: f64 = 1e-6;
/// The largest interpolation error of the controller output a doubled step may add, relative
/// to the largest |u| so far (the default step's own error is of this order).
const DOUBLING_TOLERANCE: f64 = 1e-8;
/// Steps per fast scale of a screening run ([`SimSettings::screening`]).
const SCREENING_STEPS_PER_FAST: f64 = 4.0;
/// The doubling tolerance and the quiet threshold of a screening run.
const SCREENING_TOLERANCE: f64 = 1e-5;

/// Simulation settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimSettings {
    /// Step (s); default `min(theta, fastest plant lag, filter for set-point kicks)/20`.
    pub dt: Option<f64>,
    /// Fixed horizon (s); default: until settled.
    pub horizon: Option<f64>,
    /// Standard deviation of white measurement noise (added to y before the controller).
    pub noise_std: f64,
    pub seed: u64,
    /// Keep the full trace.
    pub record: bool,
    /// Also integrate `int t^k e^2 dt` for this `k` (0: not computed).
    pub tise_power: u32,
    /// A screening run, for ranking candidates inside a design (never for a reported number):
    /// `SCREENING_STEPS_PER_FAST` steps per fast scale instead of `STEPS_PER_FAST`, and the
    /// doubling tolerance and quiet threshold of [`SCREENING_TOLERANCE`]; the integrals are
    /// then within about 3e-4 relative (2.6e-4 at worst on the
    /// 1,312 loops of the bundled reports, with 4.1x fewer steps) instead of about 1e-6.
    pub screening: bool,
}

impl Default for SimSettings {
    fn default() -> Self {
        SimSettings {
            dt: None,
            horizon: None,
            noise_std: 0.0,
            seed: 1,
            record: false,
            tise_power: 0,
            screening: false,
        }
    }
}

/// Time series of a simulation.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Trace {
    pub t: Vec<f64>,
    pub r: Vec<f64>,
    pub d: Vec<f64>,
    pub u: Vec<f64>,
    pub y: Vec<f64>,
}

/// Metrics of a step response; the error integrals are null for an unstable loop.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SimResult {
    pub input: StepInput,
    pub stable: bool,
    pub settled: bool,
    pub ise: Option<f64>,
    pub iae: Option<f64>,
    pub itae: Option<f64>,
    pub overshoot: Option<f64>,
    pub peak_abs_error: Option<f64>,
    pub settling_time: Option<f64>,
    pub total_variation: Option<f64>,
    /// `int t^k e^2 dt` when asked for (`SimSettings::tise_power`).
    pub tise: Option<f64>,
    /// First time the output reaches 90 % of the set point (set-point steps).
    pub rise_time_90: Option<f64>,
    pub horizon: f64,
    /// The first step (s); the step doubles once the response is smooth (see `steps`).
    pub dt: f64,
    /// The steps taken (fewer than `horizon / dt` where the step doubled).
    pub steps: usize,
    /// The delay was so small against the loop's other time scales that it was neglected (see
    /// [`TINY_DELAY`]).
    pub delay_neglected: bool,
    #[serde(skip)]
    pub trace: Option<Trace>,
}

/// The controller as a two-input linear system `u = C_r r - C_y y`:
/// `xc' = ac xc + br r + by y`, `u = cc xc + dr r + dy y`.
struct CtrlSs {
    ac: DMatrix<f64>,
    br: DVector<f64>,
    by: DVector<f64>,
    cc: DVector<f64>,
    dr: f64,
    dy: f64,
    /// index of the integrator state (PID), for back-calculation
    integrator: Option<usize>,
    limits: Option<(f64, f64)>,
    tt: f64,
}

fn controller_ss(c: &Controller) -> Result<CtrlSs, SimError> {
    match c {
        Controller::Pid(p) => {
            if p.kd != 0.0 && p.tf == 0.0 {
                return Err(SimError::PureDerivative);
            }
            let has_d = p.kd != 0.0;
            let n = if has_d { 2 } else { 1 };
            let mut ac = DMatrix::zeros(n, n);
            let mut br = DVector::zeros(n);
            let mut by = DVector::zeros(n);
            let mut cc = DVector::zeros(n);
            br[0] = p.ki;
            by[0] = -p.ki;
            cc[0] = 1.0;
            let mut dr = p.kp * p.b;
            let mut dy = -p.kp;
            if has_d {
                ac[(1, 1)] = -1.0 / p.tf;
                br[1] = p.c / p.tf;
                by[1] = -1.0 / p.tf;
                cc[1] = -p.kd / p.tf;
                dr += p.kd * p.c / p.tf;
                dy -= p.kd / p.tf;
            }
            let ti = if p.ki != 0.0 {
                (p.kp / p.ki).abs()
            } else {
                1.0
            };
            let td = if p.kp != 0.0 {
                (p.kd / p.kp).abs()
            } else {
                0.0
            };
            let tt = p.tt.unwrap_or(if td > 0.0 { (ti * td).sqrt() } else { ti });
            Ok(CtrlSs {
                ac,
                br,
                by,
                cc,
                dr,
                dy,
                integrator: Some(0),
                limits: p.limits,
                tt,
            })
        }
        Controller::Rational { .. } => {
            // u = C_r r - C_y y over a common denominator, observable canonical form
            let (cr, cy) = (c.setpoint_tf(), c.feedback_tf());
            let (den, nr, ny) = if cr.den == cy.den {
                (cy.den.clone(), cr.num.clone(), cy.num.clone())
            } else {
                (
                    cr.den.mul(&cy.den),
                    cr.num.mul(&cy.den),
                    cy.num.mul(&cr.den),
                )
            };
            let n = den.degree().unwrap_or(0);
            if nr.degree().unwrap_or(0) > n || ny.degree().unwrap_or(0) > n {
                return Err(SimError::ImproperController);
            }
            let lead = den.leading();
            let a: Vec<f64> = (0..=n).map(|i| den.coeff(i) / lead).collect();
            let split = |num: &crate::model::Poly| -> (f64, DVector<f64>) {
                let d = num.coeff(n) / lead;
                // strictly proper remainder coefficients b_{n-1} .. b_0
                let b = DVector::from_fn(n, |i, _| {
                    let k = n - 1 - i;
                    num.coeff(k) / lead - d * a[k]
                });
                (d, b)
            };
            let (dr, br) = split(&nr);
            let (dy, by) = split(&ny);
            let ac = DMatrix::from_fn(n, n, |i, j| {
                if j == 0 {
                    -a[n - 1 - i]
                } else if j == i + 1 {
                    1.0
                } else {
                    0.0
                }
            });
            let cc = DVector::from_fn(n, |i, _| if i == 0 { 1.0 } else { 0.0 });
            Ok(CtrlSs {
                ac,
                br,
                by: -by,
                cc,
                dr,
                dy: -dy,
                integrator: None,
                limits: None,
                tt: 1.0,
            })
        }
    }
}

/// Time scales of the loop for the default step and the settling stretch.
fn time_scales(c: &Controller, g: &Plant, input: StepInput) -> (f64, f64) {
    time_scales_with(c, g, input, true)
}

fn time_scales_with(c: &Controller, g: &Plant, input: StepInput, with_delay: bool) -> (f64, f64) {
    let mut fast = f64::INFINITY;
    let mut slow: f64 = 0.0;
    if with_delay && g.delay > 0.0 {
        fast = fast.min(g.delay);
        slow = slow.max(g.delay);
    }
    for p in g.poles() {
        let m = p.norm();
        if m > 0.0 {
            fast = fast.min(1.0 / m);
            slow = slow.max(1.0 / m);
        }
    }
    // a step into a plant of relative degree 0 or 1 makes y or dy/dt jump, which a derivative
    // action (or a fast controller pole) turns into a fast exponential in u, as a derivative kick
    let plant_kicks = g.tf.relative_degree().is_some_and(|d| d <= 1);
    if let Controller::Pid(p) = c {
        if p.ki != 0.0 {
            slow = slow.max((p.kp / p.ki).abs());
        }
        if p.kd != 0.0 && p.tf > 0.0 {
            // a derivative kick on the set point is a fast exponential in u
            let set_point_kick = input == StepInput::Setpoint && p.c != 0.0;
            let factor = if set_point_kick {
                2.0
            } else if plant_kicks {
                PLANT_KICK_FACTOR
            } else {
                20.0
            };
            fast = fast.min(p.tf * factor);
        }
    } else {
        // fast controller poles (filters) act on the smooth measurement for a load step, and on
        // the set-point jump for a set-point step (as the PID's derivative filter)
        let factor = if input == StepInput::Setpoint {
            2.0
        } else if plant_kicks {
            PLANT_KICK_FACTOR
        } else {
            20.0
        };
        for p in c.feedback_tf().poles() {
            let m = p.norm();
            if m > 0.0 {
                fast = fast.min(factor / m);
                slow = slow.max(1.0 / m);
            }
        }
    }
    if !fast.is_finite() {
        fast = 1.0;
    }
    if slow == 0.0 {
        slow = 1.0;
    }
    (fast, slow)
}

/// Gaussian noise from a seeded xorshift generator (Box-Muller); deterministic across platforms.
pub struct Noise {
    state: u64,
    spare: Option<f64>,
}

impl Noise {
    pub fn new(seed: u64) -> Noise {
        Noise {
            state: seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03,
            spare: None,
        }
    }
    fn uniform(&mut self) -> f64 {
        // splitmix64
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn gaussian(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let a = 2.0 * std::f64::consts::PI * u2;
        self.spare = Some(r * a.sin());
        r * a.cos()
    }
}

/// A unit-step simulation, checked and set up, waiting for the loop's stability verdict.
///
/// `sim` does not decide closed-loop stability: that is the Nyquist count of
/// [`StepPlan::open_loop`], in `crate::analysis` (whose `simulate` is the one-call form). An
/// unstable loop is reported, not integrated to overflow: [`StepPlan::run`] with `false` still
/// simulates (the trace shows the divergence) but returns no error integrals.
pub struct StepPlan<'a> {
    c: &'a Controller,
    /// The plant simulated: the given one, or its rational part when the delay is neglected.
    plant: Plant,
    input: StepInput,
    s: &'a SimSettings,
    delay_neglected: bool,
    ctrl: CtrlSs,
    realised: StateSpace,
}

impl<'a> StepPlan<'a> {
    /// Check the settings and realise the loop of `c` and `g` for a unit step of `input`.
    pub fn new(
        c: &'a Controller,
        g: &Plant,
        input: StepInput,
        s: &'a SimSettings,
    ) -> Result<StepPlan<'a>, SimError> {
        check_settings(g, s)?;
        let mut plant = g.clone();
        let mut delay_neglected = false;
        if g.delay > 0.0 && s.dt.is_none() {
            // a delay far below the loop's other time scales would force its own length as the step
            let (fast_other, _) = time_scales_with(c, g, input, false);
            if g.delay < TINY_DELAY * fast_other {
                if let Ok(g2) = Plant::rational(g.tf.clone()) {
                    plant = g2;
                    delay_neglected = true;
                }
            }
        }
        let ctrl = controller_ss(c)?;
        let realised = StateSpace::from_tf(&plant.tf).ok_or(SimError::ImproperController)?;
        if ctrl.limits.is_some() && plant.delay == 0.0 {
            return Err(SimError::LimitsNeedDelay);
        }
        Ok(StepPlan {
            c,
            plant,
            input,
            s,
            delay_neglected,
            ctrl,
            realised,
        })
    }

    /// The open loop `C_y(s) G(s)` and its delay, whose Nyquist count decides stability.
    pub fn open_loop(&self) -> (Tf, f64) {
        (self.c.feedback_tf().mul(&self.plant.tf), self.plant.delay)
    }

    /// Integrate the loop; `closed_loop_stable` is the verdict on [`StepPlan::open_loop`].
    pub fn run(self, closed_loop_stable: bool) -> Result<SimResult, SimError> {
        Ok(self.run_with(closed_loop_stable, false)?.0)
    }

    /// Whether a load run of this plan can carry the set-point response as well (see
    /// [`simulate_load_and_setpoint`]): a delayed loop with the default step and horizon, no
    /// noise, no output limits and no weighted integral.
    fn carries_setpoint(&self) -> bool {
        self.input == StepInput::Load
            && self.plant.delay > 0.0
            && doubling_allowed(self.s, self.ctrl.limits.is_some())
            && self.s.tise_power == 0
    }

    /// [`StepPlan::run`]; `with_setpoint` (where [`StepPlan::carries_setpoint`]): the set-point
    /// response too, from the same run.
    fn run_with(
        self,
        closed_loop_stable: bool,
        with_setpoint: bool,
    ) -> Result<(SimResult, Option<SimResult>), SimError> {
        let with_setpoint = with_setpoint && self.carries_setpoint();
        let (mut fast, slow) = time_scales(self.c, &self.plant, self.input);
        if with_setpoint {
            fast = fast.min(time_scales(self.c, &self.plant, StepInput::Setpoint).0);
        }
        let s = self.s;
        // the step resolves the fast scale, down to a floor: a run that cannot double its step
        // takes at most 40,000 steps per settling stretch (2 slow), one that can 1,600,000
        // before it doubles (the settling test's two stretches then fit `step_budget`'s
        // 4,000,000 even after the steps per delay are rounded up by 12.5 %)
        let doubling = self.plant.delay > 0.0 && doubling_allowed(s, self.ctrl.limits.is_some());
        let floor = if doubling { slow / 8e5 } else { slow / 2e4 };
        let per_fast = if s.screening {
            SCREENING_STEPS_PER_FAST
        } else {
            STEPS_PER_FAST
        };
        let mut dt = s.dt.unwrap_or_else(|| (fast / per_fast).max(floor));
        let mut nd = 0usize;
        if self.plant.delay > 0.0 {
            nd = (self.plant.delay / dt).ceil().max(1.0) as usize;
            if doubling {
                nd = doubling_friendly(nd);
            }
            dt = self.plant.delay / nd as f64;
        }
        let (r_val, d_val) = match self.input {
            StepInput::Setpoint => (1.0, 0.0),
            StepInput::Load => (0.0, 1.0),
        };
        let sys = LoopSystem::assemble(
            &self.realised,
            &self.ctrl,
            self.plant.delay > 0.0,
            r_val,
            d_val,
            s.noise_std,
            dt,
            with_setpoint,
        )?;
        let stretch = 2.0 * slow.max(self.plant.delay);
        let max_steps = step_budget(s, slow, stretch, dt)?;
        let mut run = StepRun {
            sys: &sys,
            ctrl: &self.ctrl,
            plant: &self.realised,
            input: self.input,
            s,
            r_val,
            d_val,
            dt,
            nd,
            slow,
            stretch,
            max_steps,
            line: DelayLine::new(nd, dt),
            last_dt: dt,
            m: Metrics::default(),
            sp: with_setpoint.then(SetpointTrack::default),
        };
        let mut out = run.integrate();
        let stable = closed_loop_stable && !run.m.diverged;
        out.delay_neglected = self.delay_neglected;
        let setpoint = run.sp.take().filter(|sp| !sp.m.diverged).map(|mut sp| {
            let mut r = sp.m.result(StepInput::Setpoint, stable, 1.0, s, dt, out);
            // the load run's u is not the set-point response's
            r.total_variation = None;
            r.trace = None;
            r
        });
        Ok((
            run.m.result(self.input, stable, r_val, s, dt, out),
            setpoint,
        ))
    }
}

/// The unit load and set-point responses of the loop of `c` and `g` (in that order), with the
/// closed-loop stability verdict given. A delayed loop with the default settings takes both
/// from one run, the set-point response as `y_r = C_r y_d` (exact for any linear loop; see
/// `SetpointOutput`), so its metrics carry the same accuracy as the load run's; its
/// `total_variation` (of the set-point run's `u`, which that run does not have) is `None`.
/// Any other loop or settings, and a set-point response that diverges where the load response
/// does not (an unstable prefilter): two runs, as [`simulate_with_verdict`].
pub fn simulate_load_and_setpoint(
    c: &Controller,
    g: &Plant,
    load: &SimSettings,
    closed_loop_stable: bool,
) -> Result<(SimResult, SimResult), SimError> {
    let plan = StepPlan::new(c, g, StepInput::Load, load)?;
    let carries = plan.carries_setpoint();
    let (mut l, carried) = plan.run_with(closed_loop_stable, true)?;
    if let Some(r) = carried {
        return Ok((l, r));
    }
    if carries {
        // the carried response diverged (the shared run stopped there): the load run alone
        l = simulate_with_verdict(c, g, StepInput::Load, load, closed_loop_stable)?;
    }
    let sp = SimSettings {
        record: false,
        ..load.clone()
    };
    let r = simulate_with_verdict(c, g, StepInput::Setpoint, &sp, closed_loop_stable)?;
    Ok((l, r))
}

/// Whether these settings let the step grow once the loop is smooth (see
/// `StepRun::step_ticks`).
fn doubling_allowed(s: &SimSettings, limited: bool) -> bool {
    s.dt.is_none() && s.horizon.is_none() && s.noise_std == 0.0 && !limited
}

/// Steps per delay that halve as often as possible: the least multiple of the largest power of
/// two `2^m` that has one in `[nd, 9 nd / 8]` (at most 12.5 % more steps than `nd`). Its odd part
/// `q` (steps per delay after `m` halvings) is below 18, and often 1, 3 or 5, so the step can
/// grow to the delay itself or near it.
fn doubling_friendly(nd: usize) -> usize {
    let limit = nd + nd / 8;
    (0..=limit.ilog2())
        .rev()
        .map(|m| nd.div_ceil(1 << m) << m)
        .find(|&c| c <= limit)
        .unwrap_or(nd)
}

/// Simulate a unit step of `input` for the loop of `c` and `g`, with the closed-loop stability
/// verdict given (`crate::analysis::simulate` takes it from the Nyquist count).
pub fn simulate_with_verdict(
    c: &Controller,
    g: &Plant,
    input: StepInput,
    s: &SimSettings,
    closed_loop_stable: bool,
) -> Result<SimResult, SimError> {
    StepPlan::new(c, g, input, s)?.run(closed_loop_stable)
}

fn check_settings(g: &Plant, s: &SimSettings) -> Result<(), SimError> {
    if let Some(dt) = s.dt {
        if !(dt > 0.0 && dt.is_finite()) {
            return Err(SimError::Invalid {
                field: "dt",
                value: dt,
                reason: "must be > 0",
            });
        }
    }
    if let Some(h) = s.horizon {
        if !(h > 0.0 && h.is_finite()) {
            return Err(SimError::Invalid {
                field: "horizon",
                value: h,
                reason: "must be > 0",
            });
        }
    }
    if !(s.noise_std >= 0.0 && s.noise_std.is_finite()) {
        return Err(SimError::Invalid {
            field: "noise",
            value: s.noise_std,
            reason: "must be >= 0",
        });
    }
    if let Some(dt) = s.dt {
        if g.delay > 0.0 {
            crate::limits::check_samples((g.delay / dt).ceil()).map_err(|e| {
                SimError::TooLarge {
                    what: format!("the delay line of {} s at dt = {dt}", g.delay),
                    limit: e,
                }
            })?;
        }
    }
    Ok(())
}

/// The number of steps: the fixed horizon's, or a cap for running until settled (a step too
/// small to ever see the quiet stretch is an error).
fn step_budget(s: &SimSettings, slow: f64, stretch: f64, dt: f64) -> Result<usize, SimError> {
    match s.horizon {
        Some(h) => crate::limits::check_samples((h / dt).round().max(1.0)).map_err(|e| {
            SimError::TooLarge {
                what: format!("horizon {h} s at dt = {dt}"),
                limit: e,
            }
        }),
        None => {
            let cap = crate::limits::max_samples().min(4_000_000);
            // settling is declared after a quiet stretch: a step too small to reach it is an error
            let needed = 2.0 * stretch;
            if needed / dt > cap as f64 {
                return Err(SimError::HorizonUnreachable {
                    dt,
                    needed,
                    steps: needed / dt,
                    max: cap,
                });
            }
            Ok(((2000.0 * slow / dt).min(cap as f64) as usize).max(1000))
        }
    }
}

/// The loop as one linear system `z' = A z + B v`, `z = [xp; xc]`, inputs
/// `v = [w, r, noise, antiwindup]` (`w` the delayed plant input; delay-free loops are closed
/// algebraically, `w = u + d`, inputs `[d, r, noise, -]`), with its exact propagation over a step.
struct LoopSystem {
    np: usize,
    nc: usize,
    n: usize,
    delayed: bool,
    /// `1 - D_c,y D_p`, the algebraic loop of a delay-free biproper loop
    den_alg: f64,
    /// the input columns this run uses (the matrix exponential grows with them)
    used: Vec<usize>,
    full: Flat,
    /// the half-step propagation, for a delay-free biproper loop's mid-step error
    half: Option<Flat>,
    /// `y' = cpa_run . z + sum cpb_run[jj] v[used[jj]] + dp w'`
    cpa_run: Vec<f64>,
    cpb_run: Vec<f64>,
    /// row vectors of the plant output's and controller output's time derivatives
    cpa: DVector<f64>,
    cpb: f64,
    cca: DVector<f64>,
    ccbr: f64,
    ccby: f64,
    /// a load run's set-point output `y_r = C_r y` (see [`SetpointOutput`])
    sp: Option<SetpointOutput>,
}

/// The set-point response of a delayed load run: for any linear loop `y_d = G S d` and
/// `y_r = G S C_r r`, so the unit set-point response is the unit load response filtered by the
/// set-point controller, `y_r = C_r y_d`. The filter `q' = ac q + br y`, `y_r = cc q + dr y`
/// (the controller's own set-point path, driven by the load run's output) is appended to the
/// load run's state; `y_r` and `y_r'` are then linear in the state `z = [xp; xc; q]` and the
/// delayed plant input `w` (and `w'`), and propagate exactly with it. Where the set-point path
/// drives each controller mode as the feedback path does, times a factor (a PID: `ac` is
/// diagonal; a one-degree-of-freedom controller: `br = -by`), `q = F xc` is read from the
/// controller's own state (`xc' = ac xc + by y` in a load run, from zero) and not appended.
struct SetpointOutput {
    y_z: Vec<f64>,
    y_w: f64,
    dy_z: Vec<f64>,
    dy_w: f64,
    dy_dw: f64,
}

impl SetpointOutput {
    /// The functionals on `z = [xp; xc]` (`shadow`: `q = F xc`) or `z = [xp; xc; q]`, of size
    /// `n`, with the loop's `cpa = A_p' c_p`, `cca = A_c' c_c` and `ccbr = c_c . b_r`.
    fn new(
        plant: &StateSpace,
        ctrl: &CtrlSs,
        shadow: Option<&[f64]>,
        (cpa, cca, ccbr): (&DVector<f64>, &DVector<f64>, f64),
        n: usize,
    ) -> SetpointOutput {
        let (np, nc) = (plant.order(), ctrl.ac.nrows());
        let (cp, dp) = (&plant.c, plant.d);
        // y_r = cc q + dr (cp xp + dp w);
        // y_r' = cc (ac q + br y) + dr (cpa xp + cpb w + dp w')
        // with q = F xc: cc q = (F cc) xc and cc ac q = (F ac' cc) xc
        let mut y_z = vec![0.0; n];
        let mut dy_z = vec![0.0; n];
        for j in 0..np {
            y_z[j] = ctrl.dr * cp[j];
            dy_z[j] = ccbr * cp[j] + ctrl.dr * cpa[j];
        }
        for i in 0..nc {
            let (at, f) = match shadow {
                Some(f) => (np + i, f[i]),
                None => (np + nc + i, 1.0),
            };
            y_z[at] = ctrl.cc[i] * f;
            dy_z[at] = cca[i] * f;
        }
        SetpointOutput {
            y_z,
            y_w: ctrl.dr * dp,
            dy_z,
            dy_w: ccbr * dp + ctrl.dr * cp.dot(&plant.b),
            dy_dw: ctrl.dr * dp,
        }
    }

    /// The set-point error `1 - y_r` and `y_r`.
    fn error_and_output(&self, z: &DVector<f64>, w: f64) -> (f64, f64) {
        let y = self.y(z, w);
        (1.0 - y, y)
    }

    fn y(&self, z: &DVector<f64>, w: f64) -> f64 {
        dot(&self.y_z, z) + self.y_w * w
    }

    fn dy(&self, z: &DVector<f64>, w: f64, dw: f64) -> f64 {
        dot(&self.dy_z, z) + self.dy_w * w + self.dy_dw * dw
    }
}

/// `a . z`.
fn dot(a: &[f64], z: &DVector<f64>) -> f64 {
    a.iter().zip(z.iter()).map(|(a, b)| a * b).sum()
}

/// The factors `F` of `q = F xc` where a load run's set-point filter state `q`
/// (`q' = ac q + br y`) is the controller's own state times a diagonal matrix: each mode
/// decoupled (`ac` diagonal) with `br_i = f_i by_i`, or `br = f by` for one `f` (a
/// one-degree-of-freedom controller, `f = -1`). `None`: the filter needs states of its own.
fn setpoint_shadow(ctrl: &CtrlSs) -> Option<Vec<f64>> {
    let nc = ctrl.ac.nrows();
    let factor = |i: usize| -> Option<f64> {
        if ctrl.by[i] != 0.0 {
            Some(ctrl.br[i] / ctrl.by[i])
        } else if ctrl.br[i] == 0.0 {
            Some(0.0)
        } else {
            None
        }
    };
    let diagonal = (0..nc).all(|i| (0..nc).all(|j| i == j || ctrl.ac[(i, j)] == 0.0));
    if diagonal {
        return (0..nc).map(factor).collect();
    }
    // one factor for all modes: br = f by exactly
    let k = (0..nc).find(|&i| ctrl.by[i] != 0.0)?;
    let f = ctrl.br[k] / ctrl.by[k];
    (0..nc)
        .all(|i| ctrl.br[i] == f * ctrl.by[i])
        .then(|| vec![f; nc])
}

impl LoopSystem {
    /// The loop's system; `setpoint_filter`: a delayed load run that also carries the
    /// set-point response (see [`SetpointOutput`]).
    #[allow(clippy::too_many_arguments)]
    fn assemble(
        plant: &StateSpace,
        ctrl: &CtrlSs,
        delayed: bool,
        r_val: f64,
        d_val: f64,
        noise_std: f64,
        dt: f64,
        setpoint_filter: bool,
    ) -> Result<LoopSystem, SimError> {
        let np = plant.order();
        let nc = ctrl.ac.nrows();
        let wanted = setpoint_filter && delayed;
        let shadow = if wanted { setpoint_shadow(ctrl) } else { None };
        let nq = if wanted && shadow.is_none() { nc } else { 0 };
        let n = np + nc + nq;
        let mut a = DMatrix::<f64>::zeros(n, n);
        a.view_mut((0, 0), (np, np)).copy_from(&plant.a);
        a.view_mut((np, np), (nc, nc)).copy_from(&ctrl.ac);
        // controller sees y = cp xp + dp w (+ noise)
        let cp = &plant.c;
        let dp = plant.d;
        for i in 0..nc {
            for j in 0..np {
                a[(np + i, j)] += ctrl.by[i] * cp[j];
            }
        }
        // the set-point filter, driven by y = cp xp + dp w
        let q0 = np + nc;
        if nq > 0 {
            a.view_mut((q0, q0), (nq, nq)).copy_from(&ctrl.ac);
            for i in 0..nq {
                for j in 0..np {
                    a[(q0 + i, j)] += ctrl.br[i] * cp[j];
                }
            }
        }
        let m = 4;
        let mut b = DMatrix::<f64>::zeros(n, m);
        for i in 0..np {
            b[(i, 0)] = plant.b[i];
        }
        for i in 0..nc {
            b[(np + i, 0)] = ctrl.by[i] * dp;
            b[(np + i, 1)] = ctrl.br[i];
            b[(np + i, 2)] = ctrl.by[i];
        }
        if let Some(k) = ctrl.integrator {
            b[(np + k, 3)] = 1.0;
        }
        for i in 0..nq {
            b[(q0 + i, 0)] = ctrl.br[i] * dp;
        }
        let den_alg = 1.0 - ctrl.dy * dp;
        let (a_run, b_run) = if delayed {
            (a, b)
        } else {
            if den_alg.abs() < 1e-12 {
                return Err(SimError::IllPosed);
            }
            let mut kz = DVector::<f64>::zeros(n);
            for j in 0..np {
                kz[j] = ctrl.dy * cp[j] / den_alg;
            }
            for j in 0..nc {
                kz[np + j] = ctrl.cc[j] / den_alg;
            }
            let (kr, kn, kd) = (ctrl.dr / den_alg, ctrl.dy / den_alg, 1.0 / den_alg);
            let mut acl = a.clone();
            let mut bcl = DMatrix::<f64>::zeros(n, m);
            for i in 0..n {
                for j in 0..n {
                    acl[(i, j)] += b[(i, 0)] * kz[j];
                }
                bcl[(i, 0)] = b[(i, 0)] * kd;
                bcl[(i, 1)] = b[(i, 1)] + b[(i, 0)] * kr;
                bcl[(i, 2)] = b[(i, 2)] + b[(i, 0)] * kn;
            }
            (acl, bcl)
        };
        let used: Vec<usize> = (0..m)
            .filter(|&j| match j {
                0 => delayed || d_val != 0.0,
                1 => r_val != 0.0,
                2 => noise_std > 0.0,
                _ => delayed && ctrl.limits.is_some(),
            })
            .collect();
        let b_used = DMatrix::from_fn(n, used.len().max(1), |i, j| {
            used.get(j).map_or(0.0, |&c| b_run[(i, c)])
        });
        let full = Flat::new(&discretize::cubic_hold(&a_run, &b_used, dt));
        // the error at mid-step comes from the cubic Hermite interpolant of e (values and slopes
        // at the step ends); only a delay-free biproper loop needs the half-step propagation
        let half = if !delayed && dp != 0.0 {
            Some(Flat::new(&discretize::cubic_hold(
                &a_run,
                &b_used,
                0.5 * dt,
            )))
        } else {
            None
        };
        let cpa_run: Vec<f64> = (0..n)
            .map(|j| (0..np).map(|i| cp[i] * a_run[(i, j)]).sum())
            .collect();
        let cpb_run: Vec<f64> = (0..b_used.ncols())
            .map(|jj| (0..np).map(|i| cp[i] * b_used[(i, jj)]).sum())
            .collect();
        let cpa = plant.a.transpose() * cp;
        let cpb = cp.dot(&plant.b);
        let cca = ctrl.ac.transpose() * &ctrl.cc;
        let ccbr = ctrl.cc.dot(&ctrl.br);
        let sp = wanted
            .then(|| SetpointOutput::new(plant, ctrl, shadow.as_deref(), (&cpa, &cca, ccbr), n));
        Ok(LoopSystem {
            np,
            nc,
            n,
            delayed,
            den_alg,
            used,
            full,
            half,
            cpa_run,
            cpb_run,
            cpa,
            cpb,
            cca,
            ccbr,
            ccby: ctrl.cc.dot(&ctrl.by),
            sp,
        })
    }

    /// One step of `h` from `z` with the input polynomial `coef` (delayed loops) and the held
    /// inputs `v0`.
    fn step(
        &self,
        h: &Flat,
        z: &DVector<f64>,
        coef: &[f64; 4],
        v0: &[f64; 4],
        out: &mut DVector<f64>,
    ) {
        let n = self.n;
        let zs = z.as_slice();
        let o = out.as_mut_slice();
        for (i, oi) in o.iter_mut().enumerate() {
            let row = &h.phi[i * n..(i + 1) * n];
            let mut acc = 0.0;
            for (a, b) in row.iter().zip(zs) {
                acc += a * b;
            }
            for j in 0..4 {
                acc += coef[j] * h.gw[j][i];
            }
            for (jj, &j) in self.used.iter().enumerate() {
                acc += v0[j] * h.g0[jj][i];
            }
            *oi = acc;
        }
    }
}

/// The delay line: the controller output `u` and `du/dt` at the samples (left and right
/// limits), each at a whole tick of the base step (`t = tick dt`). Between two samples `u` is
/// their cubic Hermite interpolant, so the line is a piecewise cubic that a step a delay later
/// reads over any part of one piece exactly. Samples older than two delays are dropped.
struct DelayLine {
    /// `(tick, [u_minus, u_plus, du_minus, du_plus])`, by increasing tick
    buf: std::collections::VecDeque<(i64, [f64; 4])>,
    /// the index of the last sample at or before the delayed position (it only moves forward)
    cursor: usize,
    dt: f64,
    nd: i64,
}

/// The columns of a [`DelayLine`] sample.
const U_MINUS: usize = 0;
const U_PLUS: usize = 1;
const DU_MINUS: usize = 2;
const DU_PLUS: usize = 3;

impl DelayLine {
    fn new(nd: usize, dt: f64) -> DelayLine {
        DelayLine {
            buf: std::collections::VecDeque::with_capacity(2 * nd + 8),
            cursor: 0,
            dt,
            nd: nd as i64,
        }
    }

    fn push(&mut self, tick: i64, sample: [f64; 4]) {
        debug_assert!(self.buf.back().is_none_or(|&(t, _)| t < tick));
        self.buf.push_back((tick, sample));
        // keep two delays (the smoothness test of the latest steps reaches that far back)
        let keep_from = tick - 2 * self.nd - 2;
        while self.buf.len() > 2 && self.buf[1].0 <= keep_from && self.cursor > 0 {
            self.buf.pop_front();
            self.cursor -= 1;
        }
    }

    /// The index of the last sample at or before `a` (`a` at or after the first sample), searched
    /// from the latest sample back (the smoothness test of the latest steps looks a few back).
    fn index_at(&self, a: i64) -> usize {
        let mut i = self.buf.len() - 1;
        while self.buf[i].0 > a {
            i -= 1;
        }
        i
    }

    /// Move the cursor to the last sample at or before the delayed position `a >= 0`, and return
    /// it with the tick of the next sample (the end of the piece `a` lies in).
    fn seek(&mut self, a: i64) -> (usize, i64) {
        while self.cursor + 1 < self.buf.len() && self.buf[self.cursor + 1].0 <= a {
            self.cursor += 1;
        }
        let next = self.buf.get(self.cursor + 1).map_or(i64::MAX, |&(t, _)| t);
        (self.cursor, next)
    }

    /// `u` and `du/dt` at tick `a` (its left limit if `left`), from the last sample `i` at or
    /// before it: the sample itself, or the cubic of the piece from `i` to `i + 1`; zero before
    /// the start.
    fn value(&self, i: usize, a: i64, left: bool) -> (f64, f64) {
        if a < 0 || (a == 0 && left) {
            return (0.0, 0.0);
        }
        let (ti, si) = self.buf[i];
        if ti == a {
            return if left {
                (si[U_MINUS], si[DU_MINUS])
            } else {
                (si[U_PLUS], si[DU_PLUS])
            };
        }
        let (tj, sj) = self.buf[i + 1];
        let c = discretize::hermite(
            si[U_PLUS],
            si[DU_PLUS],
            sj[U_MINUS],
            sj[DU_MINUS],
            (tj - ti) as f64 * self.dt,
        );
        let s = (a - ti) as f64 * self.dt;
        (
            c[0] + s * (c[1] + s * (c[2] + s * c[3])),
            c[1] + s * (2.0 * c[2] + 3.0 * s * c[3]),
        )
    }

    /// `u` and `du/dt` at a tick at or after the delayed position (found from the cursor on).
    fn value_ahead(&self, a: i64, left: bool) -> (f64, f64) {
        if a < 0 || (a == 0 && left) {
            return (0.0, 0.0);
        }
        let mut i = self.cursor;
        while i + 1 < self.buf.len() && self.buf[i + 1].0 <= a {
            i += 1;
        }
        self.value(i, a, left)
    }

    /// Whether a sample at tick `a` is a jump or a kink of `u`.
    fn breaks_at(&self, i: usize, a: i64) -> bool {
        let (ti, si) = self.buf[i];
        ti == a && (si[U_MINUS] != si[U_PLUS] || si[DU_MINUS] != si[DU_PLUS])
    }

    /// Whether one cubic Hermite interpolant over the ticks `[a, b]` (`0 <= a < b`, both at or
    /// before the latest sample), from the line's values and slopes at its ends, meets every
    /// sample inside within `tol` and no sample inside is a jump: a step over `[a, b]` fed that
    /// cubic then adds at most `tol` of interpolation error.
    fn one_cubic(&self, a: i64, b: i64, tol: f64) -> bool {
        self.one_cubic_from(self.index_at(a), a, b, tol)
    }

    /// [`DelayLine::one_cubic`] with the last sample `i` at or before `a` known.
    fn one_cubic_from(&self, i: usize, a: i64, b: i64, tol: f64) -> bool {
        let (p0, m0) = self.value(i, a, false);
        let mut j = i;
        while j + 1 < self.buf.len() && self.buf[j + 1].0 <= b {
            j += 1;
        }
        let (p1, m1) = self.value(j, b, true);
        let c = discretize::hermite(p0, m0, p1, m1, (b - a) as f64 * self.dt);
        (i + 1..=j).all(|q| {
            let (tq, sq) = self.buf[q];
            if tq >= b {
                return true;
            }
            let s = (tq - a) as f64 * self.dt;
            let v = c[0] + s * (c[1] + s * (c[2] + s * c[3]));
            sq[U_MINUS] == sq[U_PLUS] && (v - sq[U_PLUS]).abs() <= tol
        })
    }
}

/// The running metrics of a step response.
#[derive(Default)]
struct Metrics {
    ise: f64,
    iae: f64,
    itae: f64,
    tv: f64,
    tise: f64,
    rise90: Option<f64>,
    peak_e: f64,
    y_max: Option<f64>,
    prev_e: Option<f64>,
    prev_u: Option<f64>,
    /// the largest |u| so far (the scale of the step doubling's tolerance)
    u_scale: f64,
    last_violation: f64,
    /// the last instant the error leaves the 2 % band (located inside the step)
    last_outside_band: f64,
    /// whether the latest sample is inside the band
    end_inside: bool,
    settled: bool,
    diverged: bool,
    trace: Trace,
}

impl Metrics {
    /// The 2 % band over a step from `t` of `dt` (errors at its start, middle and end, the
    /// slopes at the ends where known): where the error last enters `|e| <= band` inside it.
    #[inline]
    fn band_step(
        &mut self,
        t: f64,
        dt: f64,
        e: (f64, f64, f64),
        slopes: Option<(f64, f64)>,
        band: f64,
    ) {
        if e.2.abs() > band {
            return;
        }
        // the Hermite basis of the slopes is at most 4/27 in size: no bump above this bound
        if let Some((d0, d1)) = slopes {
            if e.0.abs().max(e.2.abs()) + 4.0 / 27.0 * dt * (d0.abs() + d1.abs()) <= band {
                return;
            }
        }
        if let Some(x) = band_entry(&step_poly(e, slopes, dt), band) {
            self.last_outside_band = t + x * dt;
        }
    }

    /// Update the peaks, the 90 % rise, the quiet test (`(threshold, slow, dt)`: |e| and
    /// |de/dt| slow below `threshold` of the peak |e|) and the band with the error `e` and
    /// output `y` at time `t` of a step of `input` to `r_val`.
    #[inline]
    fn track(
        &mut self,
        t: f64,
        e: f64,
        y: f64,
        input: StepInput,
        r_val: f64,
        (threshold, slow, dt): (f64, f64, f64),
    ) {
        self.peak_e = self.peak_e.max(e.abs());
        self.y_max = Some(self.y_max.map_or(y, |v: f64| v.max(y)));
        if input == StepInput::Setpoint && self.rise90.is_none() && y >= 0.9 * r_val {
            self.rise90 = Some(t);
        }
        // the slope test |de/dt| slow > threshold peak, without a division
        let change = self.prev_e.map(|pe| (e - pe).abs()).unwrap_or(0.0);
        if e.abs() > threshold * self.peak_e || change * slow > threshold * self.peak_e * dt {
            self.last_violation = t;
        }
        let outside = match input {
            StepInput::Setpoint => (y - r_val).abs() > 0.02,
            StepInput::Load => e.abs() > 0.02 * self.peak_e,
        };
        self.end_inside = !outside;
        self.prev_e = Some(e);
    }

    /// A maximum of `y` inside a step (`y0`, `ym`, `y1` at its start, middle and end): the
    /// vertex of the parabola through them, so the overshoot does not depend on where the
    /// samples fall (nor on the step doubling).
    fn peak_inside(&mut self, y0: f64, ym: f64, y1: f64) {
        if ym > y0 && ym > y1 {
            let a = 2.0 * (y1 - 2.0 * ym + y0);
            let b = 4.0 * ym - 3.0 * y0 - y1;
            let top = y0 - b * b / (4.0 * a);
            if top.is_finite() {
                self.y_max = Some(self.y_max.map_or(top, |v: f64| v.max(top)));
            }
        }
    }

    /// A maximum of `y` inside a step of length `h` from its values and slopes at both ends:
    /// the largest interior maximum of the cubic Hermite interpolant (the same cubic as the
    /// mid-step error), accurate to `O(h^4)` where the parabola through three points is `O(h^3)`.
    fn peak_of_cubic(&mut self, y0: f64, dy0: f64, y1: f64, dy1: f64, h: f64) {
        // the Hermite basis of the slopes is at most 4/27 in size: no maximum above this bound
        let bound = y0.max(y1) + 4.0 / 27.0 * h * (dy0.abs() + dy1.abs());
        if self.y_max.is_some_and(|m| bound <= m) {
            return;
        }
        // p(s) = y0 + b s + c s^2 + d s^3 on s in [0, 1]
        let b = h * dy0;
        let c = 3.0 * (y1 - y0) - 2.0 * h * dy0 - h * dy1;
        let d = 2.0 * (y0 - y1) + h * dy0 + h * dy1;
        let p = |s: f64| y0 + s * (b + s * (c + s * d));
        // p'(s) = b + 2 c s + 3 d s^2: a maximum where p' falls through zero
        let mut best = f64::NEG_INFINITY;
        let mut consider = |s: f64| {
            if s > 0.0 && s < 1.0 && 2.0 * c + 6.0 * d * s <= 0.0 {
                best = best.max(p(s));
            }
        };
        if d.abs() <= 1e-12 * (c.abs() + b.abs()) {
            if c < 0.0 {
                consider(-b / (2.0 * c));
            }
        } else {
            let disc = c * c - 3.0 * d * b;
            if disc >= 0.0 {
                // the roots of 3 d s^2 + 2 c s + b without cancellation
                let q = -(c + c.signum() * disc.sqrt());
                if q != 0.0 {
                    consider(q / (3.0 * d));
                    consider(b / q);
                } else {
                    consider(0.0);
                }
            }
        }
        if best.is_finite() {
            self.y_max = Some(self.y_max.map_or(best, |v: f64| v.max(best)));
        }
    }

    /// Simpson's rule over one step for the error integrals; across a sign change of e, IAE and
    /// ITAE integrate `|e|` exactly for the step's model of e: the cubic Hermite interpolant of
    /// the values and slopes `slopes` at its ends, or the parabola through `e`, `e_mid`, `e_end`.
    #[inline]
    fn add_step(
        &mut self,
        t: f64,
        dt: f64,
        (e, e_mid, e_end): (f64, f64, f64),
        slopes: Option<(f64, f64)>,
        tise_power: u32,
    ) {
        self.ise += dt / 6.0 * (e * e + 4.0 * e_mid * e_mid + e_end * e_end);
        if tise_power > 0 {
            let kp = tise_power as i32;
            self.tise += dt / 6.0
                * (t.powi(kp) * e * e
                    + 4.0 * (t + 0.5 * dt).powi(kp) * e_mid * e_mid
                    + (t + dt).powi(kp) * e_end * e_end);
        }
        if e * e_mid >= 0.0 && e_mid * e_end >= 0.0 {
            self.iae += dt / 6.0 * (e.abs() + 4.0 * e_mid.abs() + e_end.abs());
            self.itae += dt / 6.0
                * (t * e.abs() + 4.0 * (t + 0.5 * dt) * e_mid.abs() + (t + dt) * e_end.abs());
        } else {
            let (a0, a1) = abs_moments(&step_poly((e, e_mid, e_end), slopes, dt));
            self.iae += dt * a0;
            self.itae += dt * (t * a0 + dt * a1);
        }
    }

    /// The remaining exponential tail `e(t) = e exp(-(t' - t)/tau)` of a settled response, `tau`
    /// from the last slope.
    fn add_tail(&mut self, t: f64, e: f64, e_before: f64, dt: f64, slow: f64, tise_power: u32) {
        let de = (e - e_before) / dt;
        if e * de < 0.0 {
            let tau = (e / de).abs().min(10.0 * slow);
            self.ise += 0.5 * e * e * tau;
            self.tise += 0.5 * e * e * tau * t.powi(tise_power as i32);
            self.iae += e.abs() * tau;
            self.itae += e.abs() * tau * (t + tau);
        }
    }

    fn result(
        &mut self,
        input: StepInput,
        stable: bool,
        r_val: f64,
        s: &SimSettings,
        dt: f64,
        horizon: EndOfRun,
    ) -> SimResult {
        let ok = |x: f64| if stable { Some(x) } else { None };
        let y_max = self.y_max.unwrap_or(f64::NEG_INFINITY);
        SimResult {
            input,
            stable,
            settled: self.settled && stable,
            ise: ok(self.ise),
            iae: ok(self.iae),
            itae: ok(self.itae),
            overshoot: if input == StepInput::Setpoint {
                ok(((y_max - r_val) / r_val).max(0.0))
            } else {
                None
            },
            peak_abs_error: ok(self.peak_e),
            settling_time: if stable && (self.settled || self.end_inside) {
                Some(self.last_outside_band)
            } else {
                None
            },
            total_variation: ok(self.tv),
            tise: if s.tise_power > 0 {
                ok(self.tise)
            } else {
                None
            },
            rise_time_90: if stable { self.rise90 } else { None },
            horizon: horizon.t_end,
            dt,
            steps: horizon.steps,
            delay_neglected: horizon.delay_neglected,
            trace: if s.record {
                Some(std::mem::take(&mut self.trace))
            } else {
                None
            },
        }
    }
}

/// Where a run ended.
#[derive(Clone, Copy)]
struct EndOfRun {
    t_end: f64,
    steps: usize,
    delay_neglected: bool,
}

/// The stepping of one step simulation.
struct StepRun<'p> {
    sys: &'p LoopSystem,
    ctrl: &'p CtrlSs,
    plant: &'p StateSpace,
    input: StepInput,
    s: &'p SimSettings,
    r_val: f64,
    d_val: f64,
    dt: f64,
    nd: usize,
    slow: f64,
    stretch: f64,
    max_steps: usize,
    line: DelayLine,
    /// the length of the latest step (s)
    last_dt: f64,
    m: Metrics,
    /// a load run's set-point response (see `SetpointOutput`)
    sp: Option<SetpointTrack>,
}

/// The set-point response's metrics in a load run, and its error and slope at the latest step
/// ends of the current level (for the step's growth).
#[derive(Default)]
struct SetpointTrack {
    m: Metrics,
    ends: Vec<(f64, f64)>,
    ends_level: u32,
    /// the error at the previous sample (the tail's slope)
    prev_e: f64,
}

impl SetpointTrack {
    /// The step from `t` of `dt` (at `level`) from state `z.0` to `z.1` with the delayed plant
    /// input `coef` (its cubic over the step): the integrals, band, overshoot and step ends.
    #[inline(never)]
    fn add_step(
        &mut self,
        o: &SetpointOutput,
        (z, z_next): (&DVector<f64>, &DVector<f64>),
        coef: &[f64; 4],
        (t, dt): (f64, f64),
        level: u32,
    ) {
        let wd1 = coef[1] + dt * (2.0 * coef[2] + 3.0 * dt * coef[3]);
        let w1 = coef[0] + dt * (coef[1] + dt * (coef[2] + dt * coef[3]));
        let e0 = 1.0 - o.y(z, coef[0]);
        let e1 = 1.0 - o.y(z_next, w1);
        let d0 = -o.dy(z, coef[0], coef[1]);
        let d1 = -o.dy(z_next, w1, wd1);
        let e_mid = 0.5 * (e0 + e1) + dt * (d0 - d1) / 8.0;
        self.m
            .band_step(t, dt, (e0, e_mid, e1), Some((d0, d1)), 0.02);
        self.m.add_step(t, dt, (e0, e_mid, e1), Some((d0, d1)), 0);
        self.m.peak_of_cubic(1.0 - e0, -d0, 1.0 - e1, -d1, dt);
        self.push_end(level, (e0, d0), (e1, d1));
    }

    /// Keep the error and slope at the end of a step of `level` (after its start, where the
    /// level changed), at most five.
    fn push_end(&mut self, level: u32, start: (f64, f64), end: (f64, f64)) {
        if self.ends.is_empty() || self.ends_level != level {
            self.ends.clear();
            self.ends.push(start);
            self.ends_level = level;
        }
        if self.ends.len() == 5 {
            self.ends.remove(0);
        }
        self.ends.push(end);
    }
}

/// Whether the error, from its values and slopes at five step ends `h` apart, is one cubic
/// over each of the two doubled steps: each doubled step's Hermite cubic meets the end
/// between within `tol`.
fn ends_are_cubic(e: &[(f64, f64)], h: f64, tol: f64) -> bool {
    let one_cubic = |p: (f64, f64), mid: (f64, f64), q: (f64, f64)| {
        let c = discretize::hermite(p.0, p.1, q.0, q.1, 2.0 * h);
        (c[0] + h * (c[1] + h * (c[2] + h * c[3])) - mid.0).abs() <= tol
    };
    e.len() == 5 && one_cubic(e[0], e[1], e[2]) && one_cubic(e[2], e[3], e[4])
}

/// The step level of a run: steps of `2^level` base steps.
struct Stepper {
    level: u32,
    /// steps taken at this level
    at_level: usize,
    max_level: u32,
    /// a delay-free loop's error and its slope at the latest step ends at this level (the
    /// first one the start of the level's first step), at most five
    ends: Vec<(f64, f64)>,
}

/// The loop's signals at a sample: the delayed plant input `w` (right limit) and its slope, the
/// output, the plant input `u` and the anti-windup signal.
struct Sample {
    w_plus: f64,
    dw_plus: f64,
    y: f64,
    u: f64,
    aw: f64,
}

impl StepRun<'_> {
    /// The load step at the plant input after the delay line: zero before `t = 0+`.
    fn d_at(&self, i: i64, left: bool) -> f64 {
        if i < 0 || (i == 0 && left) {
            0.0
        } else {
            self.d_val
        }
    }

    /// Plant output, controller output and its time derivative at state `z` with plant input
    /// `w` (slope `dw`), set point `r` and noise sample `nz`.
    fn ctrl_out(&self, z: &DVector<f64>, w: f64, dw: f64, r: f64, nz: f64) -> (f64, f64, f64) {
        let (sys, ctrl) = (self.sys, self.ctrl);
        let xp = z.rows(0, sys.np);
        let xc = z.rows(sys.np, sys.nc);
        let y = self.plant.c.dot(&xp) + self.plant.d * w;
        let v = ctrl.cc.dot(&xc) + ctrl.dr * r + ctrl.dy * (y + nz);
        let dy_dt = sys.cpa.dot(&xp) + sys.cpb * w + self.plant.d * dw;
        let dv = sys.cca.dot(&xc) + sys.ccbr * r + sys.ccby * (y + nz) + ctrl.dy * dy_dt;
        (y, v, dv)
    }

    /// The delay-free loop's plant input `w = u + d`, solved from the algebraic loop.
    fn w_algebraic(&self, z: &DVector<f64>, nk: f64) -> f64 {
        let (sys, ctrl) = (self.sys, self.ctrl);
        let xp = z.rows(0, sys.np);
        let xc = z.rows(sys.np, sys.nc);
        (ctrl.cc.dot(&xc)
            + ctrl.dr * self.r_val
            + ctrl.dy * (self.plant.c.dot(&xp) + nk)
            + self.d_val)
            / sys.den_alg
    }

    /// The signals at tick `k` (state `z`, noise `nk`, the previous noise sample `n_prev`); a
    /// delayed loop also pushes the controller output onto the delay line.
    fn sample(&mut self, k: i64, z: &DVector<f64>, nk: f64, n_prev: f64) -> Sample {
        if !self.sys.delayed {
            let w = self.w_algebraic(z, nk);
            let y = self.plant.c.dot(&z.rows(0, self.sys.np)) + self.plant.d * w;
            return Sample {
                w_plus: w,
                dw_plus: 0.0,
                y,
                u: w - self.d_val,
                aw: 0.0,
            };
        }
        let idx = k - self.nd as i64;
        let i = if idx >= 0 { self.line.seek(idx).0 } else { 0 };
        let (u_del, du_del) = self.line.value(i, idx, false);
        let w_plus = u_del + self.d_at(idx, false);
        let dw_plus = du_del;
        let (y, v, dv) = self.ctrl_out(z, w_plus, dw_plus, self.r_val, nk);
        let (u, du, aw) = match self.ctrl.limits {
            Some((lo, hi)) if v < lo || v > hi => {
                let u = v.clamp(lo, hi);
                (u, 0.0, (u - v) / self.ctrl.tt)
            }
            _ => (v, dv, 0.0),
        };
        // left limits differ from the right ones only where an input jumps: the set point at
        // t = 0, the delayed load step (idx = 0), a delayed jump or kink of u (a biproper
        // plant or a derivative action passes the jumps of w on to u, a delay later), every
        // noise sample
        let delayed_jump = idx > 0 && self.line.breaks_at(i, idx);
        let (u_m, du_m) = if k == 0 || idx == 0 || delayed_jump || self.s.noise_std > 0.0 {
            let r_prev = if k == 0 { 0.0 } else { self.r_val };
            let (um_del, dum_del) = self.line.value(i, idx, true);
            let w_minus = um_del + self.d_at(idx, true);
            let (_, v_m, dv_m) = self.ctrl_out(z, w_minus, dum_del, r_prev, n_prev);
            match self.ctrl.limits {
                Some((lo, hi)) if v_m < lo || v_m > hi => (v_m.clamp(lo, hi), 0.0),
                _ => (v_m, dv_m),
            }
        } else {
            (u, du)
        };
        let mut pushed = [0.0; 4];
        pushed[U_MINUS] = u_m;
        pushed[U_PLUS] = u;
        pushed[DU_MINUS] = du_m;
        pushed[DU_PLUS] = du;
        self.line.push(k, pushed);
        Sample {
            w_plus,
            dw_plus,
            y,
            u,
            aw,
        }
    }

    /// Record the sample and update the running metrics (`sp`: a load run's set-point error and
    /// output at the sample); true when the run ends here.
    #[allow(clippy::too_many_arguments)]
    fn observe(
        &mut self,
        t: f64,
        k: usize,
        e: f64,
        y: f64,
        u_p: f64,
        e_before: f64,
        sp: Option<(f64, f64)>,
    ) -> bool {
        let (s, r_val, dt) = (self.s, self.r_val, self.last_dt);
        if s.record {
            let tr = &mut self.m.trace;
            tr.t.push(t);
            tr.r.push(r_val);
            tr.d.push(self.d_val);
            tr.u.push(u_p);
            tr.y.push(y);
        }
        let m = &mut self.m;
        match m.prev_u {
            Some(pu) => m.tv += (u_p - pu).abs(),
            None => m.tv += u_p.abs(),
        }
        m.u_scale = m.u_scale.max(u_p.abs());
        m.prev_u = Some(u_p);
        let threshold = if s.screening {
            SCREENING_TOLERANCE
        } else {
            QUIET
        };
        let quiet_test = (threshold, self.slow, dt);
        m.track(t, e, y, self.input, r_val, quiet_test);
        let mut last_violation = m.last_violation;
        if let (Some(track), Some((e_sp, y_sp))) = (&mut self.sp, sp) {
            track
                .m
                .track(t, e_sp, y_sp, StepInput::Setpoint, 1.0, quiet_test);
            last_violation = last_violation.max(track.m.last_violation);
        }
        let quiet = t - last_violation >= self.stretch;
        if (s.horizon.is_none() && quiet && t > self.stretch) || k >= self.max_steps {
            let settled = s.horizon.is_none() && quiet;
            self.m.settled = settled;
            if settled {
                self.m.add_tail(t, e, e_before, dt, self.slow, s.tise_power);
            }
            if let (Some(track), Some((e_sp, _))) = (&mut self.sp, sp) {
                track.m.settled = settled;
                if settled {
                    track.m.add_tail(t, e_sp, track.prev_e, dt, self.slow, 0);
                }
            }
            return true;
        }
        if let (Some(track), Some((e_sp, _))) = (&mut self.sp, sp) {
            track.prev_e = e_sp;
        }
        false
    }

    /// The largest step level of this run: steps of `2^level` ticks grow only with the default
    /// step and horizon (no noise, no output limits), in a delayed loop up to the delay itself,
    /// in a delay-free one without direct feedthrough, and to `slow / MIN_STEPS_PER_SLOW`.
    fn max_level(&self) -> u32 {
        // a delay-free loop needs the error's slopes at the step ends (no direct feedthrough)
        let free_ok = !self.sys.delayed && self.sys.half.is_none();
        if !(self.sys.delayed || free_ok) || !doubling_allowed(self.s, self.ctrl.limits.is_some()) {
            return 0;
        }
        let mut level = 0;
        while (!self.sys.delayed || (2usize << level) <= self.nd)
            && (2u64 << level) as f64 * self.dt * MIN_STEPS_PER_SLOW <= self.slow
        {
            level += 1;
        }
        level
    }

    /// The length in ticks of the step from tick `k` (after its sample), `2^level`. The level
    /// falls back to 0 where a jump or kink of `u` (or the load step) reaches the plant, rises
    /// by one after four steps at a level when the latest two double steps of `u` are each one
    /// cubic to within the tolerance (`DOUBLING_TOLERANCE` of the largest |u| so far: the error a
    /// doubled step adds to the line), and falls until the delayed input over the step is one
    /// piece of the delay line or one cubic to within the tolerance. That cubic is exactly what
    /// the step feeds the plant, so the test measures the error it adds.
    fn step_ticks(&self, k: i64, st: &mut Stepper) -> i64 {
        if st.max_level == 0 {
            return 1;
        }
        let rel = if self.s.screening {
            SCREENING_TOLERANCE
        } else {
            DOUBLING_TOLERANCE
        };
        if !self.sys.delayed {
            return self.free_step_ticks(st, rel * self.m.peak_e.max(f64::MIN_POSITIVE));
        }
        let a = k - self.nd as i64;
        let tol = rel * self.m.u_scale.max(f64::MIN_POSITIVE);
        if a == 0 || (a > 0 && self.line.breaks_at(self.line.cursor, a)) {
            st.level = 0;
            st.at_level = 0;
        }
        if st.at_level >= 4 && st.level < st.max_level {
            let h = 2i64 << st.level;
            let recent = k >= 2 * h
                && self.line.one_cubic(k - 2 * h, k - h, tol)
                && self.line.one_cubic(k - h, k, tol);
            if recent && self.delayed_fits(a, h, tol) && self.setpoint_smooth(st.level, rel) {
                st.level += 1;
            }
            // after a refusal, four more steps at this level before the next try
            st.at_level = 0;
        }
        while st.level > 0 && !self.delayed_fits(a, 1 << st.level, tol) {
            st.level -= 1;
            st.at_level = 0;
        }
        st.at_level += 1;
        1 << st.level
    }

    /// The step of a delay-free loop: after `t = 0` its inputs are constant, so a step of any
    /// length is exact, and only the error's cubic between the step ends (from their values
    /// and slopes, which the integrals and the settling test use) limits it. The level rises
    /// by one after four steps at a level when the latest two double steps of the error are
    /// each one cubic to within `tol` (of the largest |e| so far); it never falls: the
    /// response is a fixed sum of modes, whose higher derivatives only shrink against the
    /// error's peak as the fast ones decay (a growing mode grows with the peak).
    fn free_step_ticks(&self, st: &mut Stepper, tol: f64) -> i64 {
        if st.at_level >= 4 && st.level < st.max_level {
            let h = (1i64 << st.level) as f64 * self.dt;
            let n = st.ends.len();
            if n >= 5 && ends_are_cubic(&st.ends[n - 5..], h, tol) {
                st.level += 1;
                st.ends.drain(..n - 1);
            }
            st.at_level = 0;
        }
        st.at_level += 1;
        1 << st.level
    }

    /// A load run's carried set-point error and output at the sample (state `z`, plant input
    /// `w`); `Err` where it diverged (marked so): it can grow where the load response does not
    /// (an unstable prefilter), and the shared run then ends for the caller to run the two apart.
    fn setpoint_at_sample(&mut self, z: &DVector<f64>, w: f64) -> Result<Option<(f64, f64)>, ()> {
        let (Some(o), Some(track)) = (&self.sys.sp, &mut self.sp) else {
            return Ok(None);
        };
        let (e, y) = o.error_and_output(z, w);
        if !e.is_finite() || y.abs() > 1e8 {
            track.m.diverged = true;
            return Err(());
        }
        Ok(Some((e, y)))
    }

    /// Whether a load run's set-point error allows a step twice the level's: the latest four
    /// steps at `level` are one cubic over each doubled step to within `rel` of its peak (the
    /// set-point filter's fast modes show in `y_r`, not in the load run's `u`).
    fn setpoint_smooth(&self, level: u32, rel: f64) -> bool {
        self.sp.as_ref().is_none_or(|sp| {
            let h = (1i64 << level) as f64 * self.dt;
            sp.ends_level == level
                && ends_are_cubic(&sp.ends, h, rel * sp.m.peak_e.max(f64::MIN_POSITIVE))
        })
    }

    /// Whether a step of `h` ticks may read the delay line from tick `a` on: before the start it
    /// must end at the start at the latest, after it the stretch must lie in one piece of the line
    /// or be one cubic to within `tol`.
    fn delayed_fits(&self, a: i64, h: i64, tol: f64) -> bool {
        if a < 0 {
            return a + h <= 0;
        }
        let next = self
            .line
            .buf
            .get(self.line.cursor + 1)
            .map_or(i64::MAX, |&(t, _)| t);
        a + h <= next || self.line.one_cubic_from(self.line.cursor, a, a + h, tol)
    }

    /// Step until settled, the horizon or divergence.
    fn integrate(&mut self) -> EndOfRun {
        let (sys, r_val) = (self.sys, self.r_val);
        let mut st = Stepper {
            level: 0,
            at_level: 0,
            max_level: self.max_level(),
            ends: Vec::new(),
        };
        // the propagation over `2^level` base steps, made when first needed
        let mut longer: Vec<Option<Flat>> = (0..st.max_level).map(|_| None).collect();
        let mut t = 0.0;
        let plant: &StateSpace = self.plant;
        let (cp, dp) = (&plant.c, plant.d);
        let mut noise = Noise::new(self.s.seed);
        let mut z = DVector::<f64>::zeros(sys.n);
        let mut z_mid = DVector::<f64>::zeros(sys.n);
        let mut z_next = DVector::<f64>::zeros(sys.n);
        let mut n_prev = 0.0;
        let mut prev_slope_e = 0.0;
        let mut k = 0i64;
        let t_end;
        let mut steps = 0usize;
        loop {
            let nk = if self.s.noise_std > 0.0 {
                self.s.noise_std * noise.gaussian()
            } else {
                0.0
            };
            let smp = self.sample(k, &z, nk, n_prev);
            let e = r_val - smp.y;
            if !e.is_finite() || smp.y.abs() > 1e8 {
                self.m.diverged = true;
                t_end = t;
                break;
            }
            let Ok(sp_now) = self.setpoint_at_sample(&z, smp.w_plus) else {
                t_end = t;
                break;
            };
            if self.observe(t, steps, e, smp.y, smp.u, prev_slope_e, sp_now) {
                t_end = t;
                break;
            }
            prev_slope_e = e;
            let ticks = self.step_ticks(k, &mut st);
            let dt = ticks as f64 * self.dt;
            for l in 1..=st.level as usize {
                if longer[l - 1].is_none() {
                    let shorter = if l == 1 {
                        &sys.full
                    } else {
                        longer[l - 2].as_ref().unwrap()
                    };
                    longer[l - 1] =
                        Some(shorter.doubled(0.5 * dt / (1 << (st.level as usize - l)) as f64));
                }
            }
            let full = match st.level {
                0 => &sys.full,
                l => longer[l as usize - 1].as_ref().unwrap(),
            };
            // propagate one step (and to its midpoint, for Simpson's rule)
            let (coef, v0) = if sys.delayed {
                let idx1 = k + ticks - self.nd as i64;
                let (u1, m1) = self.line.value_ahead(idx1, true);
                let p1 = u1 + self.d_at(idx1, true);
                (
                    discretize::hermite(smp.w_plus, smp.dw_plus, p1, m1, dt),
                    [0.0, r_val, nk, smp.aw],
                )
            } else {
                ([0.0; 4], [self.d_val, r_val, nk, 0.0])
            };
            sys.step(full, &z, &coef, &v0, &mut z_next);
            let w_at = |zz: &DVector<f64>, sgm: f64| -> f64 {
                if sys.delayed {
                    coef[0] + sgm * (coef[1] + sgm * (coef[2] + sgm * coef[3]))
                } else {
                    self.w_algebraic(zz, nk)
                }
            };
            let e_end = r_val - (cp.dot(&z_next.rows(0, sys.np)) + dp * w_at(&z_next, dt));
            // the error at mid-step, and its slopes at the step's ends where they are known
            let (e_mid, slopes) = if let Some(h) = &sys.half {
                sys.step(h, &z, &coef, &v0, &mut z_mid);
                let e_mid = r_val - (cp.dot(&z_mid.rows(0, sys.np)) + dp * w_at(&z_mid, 0.5 * dt));
                (e_mid, None)
            } else {
                let ydot = |zz: &DVector<f64>, w: f64, wdot: f64| -> f64 {
                    let mut v = v0;
                    if sys.delayed {
                        v[0] = w;
                    }
                    let mut acc = dot(&sys.cpa_run, zz);
                    for (jj, &j) in sys.used.iter().enumerate() {
                        acc += sys.cpb_run[jj] * v[j];
                    }
                    acc + dp * wdot
                };
                let (w1, wd1) = (
                    w_at(&z_next, dt),
                    coef[1] + dt * (2.0 * coef[2] + 3.0 * dt * coef[3]),
                );
                let d0 = -ydot(&z, coef[0], coef[1]);
                let d1 = -ydot(&z_next, w1, wd1);
                (0.5 * (e + e_end) + dt * (d0 - d1) / 8.0, Some((d0, d1)))
            };
            let band = match self.input {
                StepInput::Setpoint => 0.02,
                StepInput::Load => 0.02 * self.m.peak_e,
            };
            self.m.band_step(t, dt, (e, e_mid, e_end), slopes, band);
            self.m
                .add_step(t, dt, (e, e_mid, e_end), slopes, self.s.tise_power);
            if let (false, Some((d0, d1))) = (sys.delayed, slopes) {
                if st.ends.is_empty() {
                    st.ends.push((e, d0));
                }
                if st.ends.len() == 5 {
                    st.ends.remove(0);
                }
                st.ends.push((e_end, d1));
            }
            // the largest y inside the step (only a set-point step reports it, as the overshoot)
            if self.input == StepInput::Setpoint {
                match slopes {
                    Some((d0, d1)) => self.m.peak_of_cubic(r_val - e, -d0, r_val - e_end, -d1, dt),
                    None => self.m.peak_inside(r_val - e, r_val - e_mid, r_val - e_end),
                }
            }
            if let (Some(o), Some(track)) = (&sys.sp, &mut self.sp) {
                track.add_step(o, (&z, &z_next), &coef, (t, dt), st.level);
            }
            std::mem::swap(&mut z, &mut z_next);
            n_prev = nk;
            k += ticks;
            steps += 1;
            t += dt;
            self.last_dt = dt;
        }
        if self.s.horizon.is_some() {
            self.m.settled = t_end - self.m.last_violation >= self.stretch;
        }
        EndOfRun {
            t_end,
            steps,
            delay_neglected: false,
        }
    }
}

/// The step's model of the error, `e(t + s dt) = p(s)` on `s in [0, 1]` (monomial
/// coefficients): the cubic Hermite interpolant of the values and slopes at its ends, or the
/// parabola through the start, middle and end.
fn step_poly((e, e_mid, e_end): (f64, f64, f64), slopes: Option<(f64, f64)>, dt: f64) -> [f64; 4] {
    match slopes {
        Some((d0, d1)) => {
            let c = discretize::hermite(e, d0, e_end, d1, dt);
            [c[0], c[1] * dt, c[2] * dt * dt, c[3] * dt * dt * dt]
        }
        None => [
            e,
            4.0 * e_mid - 3.0 * e - e_end,
            2.0 * (e_end - 2.0 * e_mid + e),
            0.0,
        ],
    }
}

/// Where the step's error model `p` (see [`step_poly`]), inside the band `|p| <= band` at the
/// step's end, last enters it: the fraction `s` of the step, or `None` when `|p|` stays inside
/// all through the step. The last point outside is the start or an interior extremum (a bump
/// over the band between two ends inside it counts, so the settling time does not depend on
/// where the steps end); the entry after it is found by bisection.
fn band_entry(p: &[f64; 4], band: f64) -> Option<f64> {
    let at = |s: f64| p[0] + s * (p[1] + s * (p[2] + s * p[3]));
    if at(1.0).abs() > band {
        return None;
    }
    let mut last = (p[0].abs() > band).then_some(0.0);
    slope_sign_changes(p, |s| {
        if at(s).abs() > band && last.is_none_or(|l| s > l) {
            last = Some(s);
        }
    });
    let (mut a, mut b) = (last?, 1.0);
    for _ in 0..60 {
        let m = 0.5 * (a + b);
        if at(m).abs() > band {
            a = m;
        } else {
            b = m;
        }
    }
    Some(0.5 * (a + b))
}

/// Row-major copies of the propagation matrices for the inner loop.
struct Flat {
    phi: Vec<f64>,
    gw: [Vec<f64>; 4],
    g0: Vec<Vec<f64>>,
}

impl Flat {
    fn new(h: &discretize::CubicHold) -> Flat {
        let n = h.phi.nrows();
        let phi = (0..n * n).map(|k| h.phi[(k / n, k % n)]).collect();
        let gw = [0, 1, 2, 3].map(|j| h.gw[j].iter().copied().collect::<Vec<f64>>());
        let g0 = (0..h.g0.ncols())
            .map(|j| h.g0.column(j).iter().copied().collect())
            .collect();
        Flat { phi, gw, g0 }
    }
}

impl Flat {
    /// The propagation over `2 h` from this one over `h`: `phi(2h) = phi(h)^2`,
    /// `g0(2h) = (phi(h) + I) g0(h)` and, splitting `int_0^2h e^{A(2h-s)} b s^j ds` at `h`,
    /// `gw_j(2h) = phi(h) gw_j(h) + sum_{i<=j} C(j,i) h^(j-i) gw_i(h)` (exact; no second
    /// matrix exponential).
    fn doubled(&self, h: f64) -> Flat {
        let n = self.gw[0].len();
        let apply = |v: &[f64]| -> Vec<f64> {
            (0..n)
                .map(|i| (0..n).map(|k| self.phi[i * n + k] * v[k]).sum())
                .collect()
        };
        let phi = (0..n * n)
            .map(|ik| {
                let (i, k) = (ik / n, ik % n);
                (0..n)
                    .map(|q| self.phi[i * n + q] * self.phi[q * n + k])
                    .sum()
            })
            .collect();
        let binom = [
            [1.0, 0.0, 0.0, 0.0],
            [1.0, 1.0, 0.0, 0.0],
            [1.0, 2.0, 1.0, 0.0],
            [1.0, 3.0, 3.0, 1.0],
        ];
        let gw = [0, 1, 2, 3].map(|j| {
            let mut v = apply(&self.gw[j]);
            for (i, c) in binom[j].iter().enumerate().take(j + 1) {
                let f = c * h.powi((j - i) as i32);
                for (vq, g) in v.iter_mut().zip(&self.gw[i]) {
                    *vq += f * g;
                }
            }
            v
        });
        let g0 = self
            .g0
            .iter()
            .map(|g| apply(g).iter().zip(g).map(|(a, b)| a + b).collect())
            .collect();
        Flat { phi, gw, g0 }
    }
}

/// The interior extrema of the cubic `p(s) = sum p_j s^j` on `(0, 1)`: the simple roots of
/// `p' = 3 p3 s^2 + 2 p2 s + p1` there (a double root is no extremum), without cancellation,
/// each passed to `at`.
fn slope_sign_changes(p: &[f64; 4], mut at: impl FnMut(f64)) {
    let (qa, qb, qc) = (3.0 * p[3], 2.0 * p[2], p[1]);
    let mut inside = |s: f64| {
        if s > 0.0 && s < 1.0 {
            at(s);
        }
    };
    if qa == 0.0 {
        if qb != 0.0 {
            inside(-qc / qb);
        }
    } else {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc > 0.0 {
            let q = -0.5 * (qb + qb.signum() * disc.sqrt());
            inside(q / qa);
            if q != 0.0 {
                inside(qc / q);
            }
        }
    }
}

/// `int_0^1 |p(s)| ds` and `int_0^1 s |p(s)| ds` for the cubic `p(s) = sum p_j s^j`: the
/// polynomial's own integrals between its roots in (0, 1), each root found by Newton's method
/// safeguarded by bisection on a monotone piece (between the roots of `p'`).
fn abs_moments(p: &[f64; 4]) -> (f64, f64) {
    let at = |s: f64| p[0] + s * (p[1] + s * (p[2] + s * p[3]));
    let slope = |s: f64| p[1] + s * (2.0 * p[2] + 3.0 * s * p[3]);
    let int0 = |s: f64| s * (p[0] + s * (p[1] / 2.0 + s * (p[2] / 3.0 + s * p[3] / 4.0)));
    let int1 = |s: f64| s * s * (p[0] / 2.0 + s * (p[1] / 3.0 + s * (p[2] / 4.0 + s * p[3] / 5.0)));
    // the monotone pieces of p on [0, 1]
    let mut knots = [0.0, 1.0, 1.0, 1.0];
    let mut nk = 1;
    slope_sign_changes(p, |s| {
        knots[nk] = s;
        nk += 1;
    });
    knots[..nk].sort_by(f64::total_cmp);
    knots[nk] = 1.0;
    let mut roots = [0.0; 5];
    let mut nr = 1;
    for w in knots[..=nk].windows(2) {
        let (mut a, mut b) = (w[0], w[1]);
        let fa = at(a);
        if fa == 0.0 || fa * at(b) >= 0.0 {
            continue;
        }
        let mut x = 0.5 * (a + b);
        for _ in 0..60 {
            let fx = at(x);
            if fx == 0.0 {
                break;
            }
            if fx * fa > 0.0 {
                a = x;
            } else {
                b = x;
            }
            let d = slope(x);
            let newton = x - fx / d;
            let next = if newton > a && newton < b {
                newton
            } else {
                0.5 * (a + b)
            };
            if (next - x).abs() <= 1e-15 {
                x = next;
                break;
            }
            x = next;
        }
        roots[nr] = x;
        nr += 1;
    }
    roots[nr] = 1.0;
    roots[..=nr].windows(2).fold((0.0, 0.0), |(s0, s1), w| {
        (
            s0 + (int0(w[1]) - int0(w[0])).abs(),
            s1 + (int1(w[1]) - int1(w[0])).abs(),
        )
    })
}

#[cfg(test)]
mod doubling_tests {
    use super::*;

    #[test]
    fn doubling_friendly_steps_halve_and_stay_within_an_eighth() {
        for nd in 1..5000usize {
            let m = doubling_friendly(nd);
            assert!(m >= nd && 8 * m <= 9 * nd, "{nd} -> {m}");
            // no count in [nd, 9 nd / 8] halves more often (brute force)
            let best = (nd..=nd + nd / 8)
                .map(|c| c.trailing_zeros())
                .max()
                .unwrap();
            assert_eq!(m.trailing_zeros(), best, "{nd} -> {m}");
            assert!(m >> m.trailing_zeros() < 18, "{nd} -> {m}");
            // and it is the least of those
            assert!((nd..m).all(|c| c.trailing_zeros() < best), "{nd} -> {m}");
        }
        assert_eq!(doubling_friendly(7), 7);
        assert_eq!(doubling_friendly(9), 10);
        assert_eq!(doubling_friendly(17), 18);
        assert_eq!(doubling_friendly(30), 32);
        assert_eq!(doubling_friendly(100), 112);
        assert_eq!(doubling_friendly(1000), 1024);
    }

    #[test]
    fn the_peak_of_a_step_is_the_hermite_cubic_maximum() {
        // a cubic is its own Hermite interpolant: y = 1 + 2 s - 5 s^2 + s^3 on [0, h], h = 0.5
        // (s = t/h); its maximum on (0, 1) is at the root of 2 - 10 s + 3 s^2, s = (5 - sqrt 19)/3
        let h = 0.5;
        let y = |s: f64| 1.0 + 2.0 * s - 5.0 * s * s + s * s * s;
        let dy = |s: f64| (2.0 - 10.0 * s + 3.0 * s * s) / h;
        let s_max = (5.0 - 19f64.sqrt()) / 3.0;
        let mut m = Metrics::default();
        m.peak_of_cubic(y(0.0), dy(0.0), y(1.0), dy(1.0), h);
        assert!((m.y_max.unwrap() - y(s_max)).abs() < 1e-14, "{:?}", m.y_max);
        // a quadratic (d = 0): y = 2 - 3 (s - 0.4)^2, top 2 at s = 0.4
        let y = |s: f64| 2.0 - 3.0 * (s - 0.4) * (s - 0.4);
        let dy = |s: f64| -6.0 * (s - 0.4) / h;
        let mut m = Metrics::default();
        m.peak_of_cubic(y(0.0), dy(0.0), y(1.0), dy(1.0), h);
        assert!((m.y_max.unwrap() - 2.0).abs() < 1e-14);
        // sin over a step of 0.3 around its top at pi/2: the Hermite cubic's maximum is within
        // h^4/384 of 1 (the interpolation error bound)
        let (t0, h): (f64, f64) = (1.4, 0.3);
        let mut m = Metrics::default();
        m.peak_of_cubic(t0.sin(), t0.cos(), (t0 + h).sin(), (t0 + h).cos(), h);
        let top = m.y_max.unwrap();
        assert!(
            (1.0 - top).abs() < h.powi(4) / 384.0 && 1.0 - top != 0.0,
            "{top}"
        );
        // the slope's Hermite basis s (1 - s)^2 peaks at 4/27 (s = 1/3): the skip bound is tight
        let mut m = Metrics {
            y_max: Some(4.0 / 27.0 - 1e-9),
            ..Default::default()
        };
        m.peak_of_cubic(0.0, 1.0, 0.0, 0.0, 1.0);
        assert!(
            (m.y_max.unwrap() - 4.0 / 27.0).abs() < 1e-15,
            "{:?}",
            m.y_max
        );
        // monotone inside the step, or a minimum only: nothing recorded
        let mut m = Metrics::default();
        m.peak_of_cubic(0.0, 1.0, 1.0, 1.0, 1.0);
        m.peak_of_cubic(1.0, -1.0, 1.0, 1.0, 1.0);
        assert_eq!(m.y_max, None);
    }

    /// The band entry on closed forms: `0.01 + 0.05 s (1 - s)` (both ends inside the 2 % band,
    /// a bump to 0.0225 over it) enters at `s (1 - s) = 0.2`, `s = (1 + sqrt 0.2)/2`, and so does
    /// its mirror image; `0.05 - 0.04 s` enters at 0.75; a cubic inside all through, or outside
    /// at the end, has no entry.
    #[test]
    fn the_band_entry_counts_a_bump_between_ends_inside() {
        let s_bump = 0.5 * (1.0 + 0.2f64.sqrt());
        for p in [[0.01, 0.05, -0.05, 0.0], [-0.01, -0.05, 0.05, 0.0]] {
            let s = band_entry(&p, 0.02).unwrap();
            assert!((s - s_bump).abs() < 1e-14, "{p:?}: {s}");
        }
        assert!((band_entry(&[0.05, -0.04, 0.0, 0.0], 0.02).unwrap() - 0.75).abs() < 1e-14);
        // 0.01 + 0.03 s^2 - 0.025 s^3: largest at s = 0.8, 0.01512 < 0.02
        assert_eq!(band_entry(&[0.01, 0.0, 0.03, -0.025], 0.02), None);
        assert_eq!(band_entry(&[0.01, 0.02, 0.0, 0.0], 0.02), None);
        // a Hermite step: values 0.019 at both ends, slopes +-0.1 over dt = 1: the cubic
        // 0.019 + 0.1 s - 0.1 s^2 peaks at 0.044
        let mut m = Metrics::default();
        m.band_step(3.0, 1.0, (0.019, 0.044, 0.019), Some((0.1, -0.1)), 0.02);
        let want = 3.0 + 0.5 * (1.0 + 0.96f64.sqrt());
        assert!(
            (m.last_outside_band - want).abs() < 1e-12,
            "{}",
            m.last_outside_band
        );
    }

    #[test]
    fn the_peak_inside_a_step_is_the_parabola_vertex() {
        // y = 1 - 3 (x - 0.3)^2 on x in [0, 1]: samples at 0, 1/2, 1; vertex 1 at x = 0.3
        let y = |x: f64| 1.0 - 3.0 * (x - 0.3) * (x - 0.3);
        let mut m = Metrics::default();
        m.peak_inside(y(0.0), y(0.5), y(1.0));
        assert!((m.y_max.unwrap() - 1.0).abs() < 1e-14);
        // no interior maximum: nothing recorded
        let mut m = Metrics::default();
        m.peak_inside(0.0, 0.5, 1.0);
        assert_eq!(m.y_max, None);
    }
}

#[cfg(test)]
mod adaptive_tests {
    use super::*;

    #[test]
    fn a_doubled_propagation_is_the_exponential_over_twice_the_step() {
        // a stiff lightly damped 4-state system with two inputs, against Van Loan at 2h directly
        let a = DMatrix::from_row_slice(
            4,
            4,
            &[
                -0.3, 1.0, 0.0, 0.2, -4.0, -0.1, 0.5, 0.0, 0.0, 0.3, -50.0, 1.0, 0.1, 0.0, 2.0,
                -1.0,
            ],
        );
        let b = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 0.5, -1.0, 0.0, 2.0, -0.3, 0.7]);
        for h in [1e-3, 0.02, 0.3] {
            let once = Flat::new(&discretize::cubic_hold(&a, &b, h)).doubled(h);
            let direct = Flat::new(&discretize::cubic_hold(&a, &b, 2.0 * h));
            let close = |x: &[f64], y: &[f64]| {
                let scale = y.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                x.iter()
                    .zip(y)
                    .all(|(p, q)| (p - q).abs() <= 1e-12 * scale.max(1e-300))
            };
            assert!(close(&once.phi, &direct.phi), "phi at h = {h}");
            for j in 0..4 {
                assert!(close(&once.gw[j], &direct.gw[j]), "gw[{j}] at h = {h}");
            }
            for j in 0..2 {
                assert!(close(&once.g0[j], &direct.g0[j]), "g0[{j}] at h = {h}");
            }
        }
    }

    /// `int_0^1 |p|` and `int_0^1 s |p|` by the midpoint rule on 2e6 cells.
    fn abs_moments_by_quadrature(p: &[f64; 4]) -> (f64, f64) {
        let n = 2_000_000;
        (0..n).fold((0.0, 0.0), |(a0, a1), i| {
            let s = (i as f64 + 0.5) / n as f64;
            let v = (p[0] + s * (p[1] + s * (p[2] + s * p[3]))).abs() / n as f64;
            (a0 + v, a1 + s * v)
        })
    }

    #[test]
    fn the_absolute_error_integrals_of_a_cubic_between_its_roots() {
        // (s - 0.2)(s - 0.5)(s - 0.9): three roots inside; (s - 0.3)(s^2 + 1): one;
        // 2 (s - 0.7)^2 - 0.1: two roots of a parabola; a linear crossing; no root at all
        let cases: [[f64; 4]; 5] = [
            [-0.09, 0.73, -1.6, 1.0],
            [-0.3, 1.0, -0.3, 1.0],
            [0.88, -2.8, 2.0, 0.0],
            [1.0, -3.0, 0.0, 0.0],
            [1.0, 0.5, -0.2, 0.1],
        ];
        for p in cases {
            let (a0, a1) = abs_moments(&p);
            let (q0, q1) = abs_moments_by_quadrature(&p);
            assert!(
                (a0 - q0).abs() < 1e-10 && (a1 - q1).abs() < 1e-10,
                "{p:?}: {a0} {a1} against {q0} {q1}"
            );
        }
        // closed form: int_0^1 |1 - 3 s| = 1/6 + 2/3, int_0^1 s |1 - 3 s| = 1/54 + (1/2 - 1 + 1/3 + 1/27)...
        let (a0, _) = abs_moments(&[1.0, -3.0, 0.0, 0.0]);
        assert!((a0 - 5.0 / 6.0).abs() < 1e-15, "{a0}");
    }

    #[test]
    fn the_delay_line_is_a_piecewise_cubic_read_anywhere() {
        // u(t) = 1 + 2 t - t^2 + 0.5 t^3 sampled at irregular ticks: every piece is the cubic itself
        let dt = 0.01;
        let u = |t: f64| 1.0 + 2.0 * t - t * t + 0.5 * t * t * t;
        let du = |t: f64| 2.0 - 2.0 * t + 1.5 * t * t;
        let mut line = DelayLine::new(64, dt);
        for k in [0i64, 1, 3, 7, 8, 16, 24, 40] {
            let t = k as f64 * dt;
            line.push(k, [u(t), u(t), du(t), du(t)]);
        }
        for a in 0..=40i64 {
            let t = a as f64 * dt;
            let (v, d) = line.value(line.index_at(a), a, false);
            assert!(
                (v - u(t)).abs() < 1e-13 && (d - du(t)).abs() < 1e-12,
                "tick {a}"
            );
        }
        // before the start the line is zero, and the left limit at the start too
        assert_eq!(line.value(0, -3, false), (0.0, 0.0));
        assert_eq!(line.value(0, 0, true), (0.0, 0.0));
        // a cubic is one cubic over any stretch; a sample moved by twice the tolerance is not
        assert!(line.one_cubic(1, 40, 1e-12));
        assert!(line.one_cubic(2, 23, 1e-12));
        let mut bent = DelayLine::new(64, dt);
        for k in [0i64, 8, 16, 24] {
            let t = k as f64 * dt;
            let bump = if k == 16 { 2e-9 } else { 0.0 };
            bent.push(k, [u(t) + bump, u(t) + bump, du(t), du(t)]);
        }
        assert!(!bent.one_cubic(8, 24, 1e-9));
        assert!(bent.one_cubic(8, 24, 3e-9));
        // with the piece ends at 8 and 24 only, the stretch from 16 to 24 is one piece
        assert!(bent.one_cubic(16, 24, 0.0));
        // a jump inside is never one cubic; at an end it is the end's limit
        let mut jump = DelayLine::new(64, dt);
        jump.push(0, [0.0, 0.0, 0.0, 0.0]);
        jump.push(4, [0.0, 1.0, 0.0, 0.0]);
        jump.push(8, [1.0, 1.0, 0.0, 0.0]);
        assert!(!jump.one_cubic(0, 8, 1.0));
        assert!(jump.one_cubic(4, 8, 0.0));
        assert!(jump.breaks_at(1, 4) && !jump.breaks_at(2, 8));
    }
}
