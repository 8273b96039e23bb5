//! Constrained optimal PID design (`method = optimal`): minimise an error integral subject to
//! closed-loop stability and margin constraints, over the controller's parameters.
//!
//! Transcription: parameters in logarithms (`ln Kc`, `ln Ti`, `ln Td`; set-point weights `b`, `c`
//! plain), constraints as normalised violations `g_i <= 0`. Starts come from the classical rules
//! and a small grid around them, ranked by an exact-penalty value; from the best few starts a
//! small SQP (Clarabel QP steps) converges onto the active constraints; where SQP cannot make
//! progress, argmin's Nelder-Mead on the exact penalty is the fallback. ISE objectives and the
//! frequency-domain constraints use the fast fixed-grid evaluator; IAE, ITAE, time-weighted ISE
//! and overshoot use the time-domain simulation. The answer is then re-evaluated independently:
//! constraints by the adaptive analysis, the objective by simulation.

use super::fast::{FastEval, LoopFigures, Needs, RAW};
use super::outcome::MethodDetails;
use super::problem::{Criterion, Disturbance, Quantity};
use super::rules::{tune, Rule, Structure, TuneOptions, TuneOutcome};
use super::sqp::{sqp_with, Oracle, WithGradients};
use super::verify::Verification;
use crate::analysis::simulate;
use crate::analysis::{analyze_plant, StepInput};
use crate::controller::{Controller, Pid};
use crate::model::{Plant, PlantClass};
use crate::sim::SimSettings;
use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use std::time::Instant;

// The design types used to live here (now `spec`, `outcome`, `verify`); the old paths keep
// working.
pub use super::design;
pub use super::outcome::{
    pid_report, ConstraintReport, DesignError, DesignOutcome, DesignStatus, PidReport,
};
pub use super::spec::{Budget, DesignSpec, DesignStructure, Method};
pub use super::verify::{objective_by_simulation, objective_lean, quantity_value, verify};

/// Relative margin by which the optimiser tightens every bound, so that the exact analysis of
/// the answer confirms it despite the fixed-grid evaluation.
const SAFETY: f64 = 2e-6;
/// The central-difference step of the SQP's gradients (relative to the parameters' scale).
const SQP_STEP: f64 = 1e-5;

/// The sign of the controller gain that can stabilise the plant.
fn gain_sign(g: &Plant) -> f64 {
    match g.class() {
        PlantClass::Unstable => {
            if let Ok(a) = analyze_plant(g) {
                if a.stabilisable_by_proportional {
                    return 1.0;
                }
            }
            let neg = Plant {
                tf: g.tf.scale(-1.0),
                delay: g.delay,
            };
            match analyze_plant(&neg) {
                Ok(a) if a.stabilisable_by_proportional => -1.0,
                _ => 1.0,
            }
        }
        _ => {
            let k = g.static_gain().unwrap_or_else(|| g.integrating_gain());
            if k < 0.0 {
                -1.0
            } else {
                1.0
            }
        }
    }
}

/// A parameter vector and its PID.
struct Param {
    structure: DesignStructure,
    sign: f64,
    n: f64,
}

impl Param {
    fn dim(&self) -> usize {
        match self.structure {
            DesignStructure::P => 1,
            DesignStructure::Pi => 2,
            DesignStructure::Pid => 3,
            DesignStructure::Pid2dof => 5,
            DesignStructure::HighOrder(_) => 0,
        }
    }
    fn pid(&self, x: &[f64]) -> Option<Pid> {
        self.pid_with(x, |v| v)
    }
    /// The reported controller: the parameters rounded to the 12 significant digits its SPEC
    /// prints, so that the SPEC reads back to exactly the controller that was verified.
    fn pid_reported(&self, x: &[f64]) -> Option<Pid> {
        self.pid_with(x, crate::controller::round_sig)
    }
    fn pid_with(&self, x: &[f64], r: impl Fn(f64) -> f64) -> Option<Pid> {
        let kc = r(self.sign * x[0].exp());
        let ti = if x.len() > 1 {
            r(x[1].exp())
        } else {
            f64::INFINITY
        };
        let td = if x.len() > 2 { r(x[2].exp()) } else { 0.0 };
        let p = Pid::ideal(kc, ti, td, if td > 0.0 { self.n } else { f64::INFINITY }).ok()?;
        Some(if x.len() == 5 {
            p.with_weights(r(x[3]), r(x[4]))
        } else {
            p
        })
    }
    fn x_of(&self, kc: f64, ti: f64, td: f64) -> Vec<f64> {
        let mut x = vec![kc.abs().ln()];
        if self.dim() > 1 {
            x.push(ti.ln());
        }
        if self.dim() > 2 {
            x.push(td.max(1e-6).ln());
        }
        if self.dim() == 5 {
            // set-point weights b, c in [0, 1]
            x.push(0.8);
            x.push(0.5);
        }
        x
    }
}

struct Problem<'a> {
    g: &'a Plant,
    fast: FastEval,
    spec: &'a DesignSpec,
    param: Param,
    needs: Needs,
    evaluations: std::cell::Cell<usize>,
    t0: Instant,
    /// The work budget ran out: every further evaluation is refused.
    exhausted: std::cell::Cell<bool>,
}

impl Problem<'_> {
    /// The candidate at `x`: `None` once the budget is spent, outside the parameters' box, or
    /// with an integral time the grid cannot resolve.
    fn candidate(&self, x: &[f64]) -> Option<Pid> {
        self.evaluations.set(self.evaluations.get() + 1);
        if self.exhausted.get()
            || self.evaluations.get() > self.spec.budget.max_evaluations
            || (self.evaluations.get() % 64 == 0
                && self.t0.elapsed().as_secs_f64() > self.spec.budget.max_seconds)
        {
            self.exhausted.set(true);
            return None;
        }
        if x.iter().any(|v| !v.is_finite() || v.abs() > 30.0) {
            return None;
        }
        if self.param.dim() == 5 && (x[3] < 0.0 || x[4] < 0.0 || x[3] > 1.0 || x[4] > 1.0) {
            return None;
        }
        // an integral time beyond the grid's lowest frequency would hide the slow tail of the
        // load response from Parseval's integral (the optimiser would exploit it)
        if x.len() > 1 && x[1].exp() * self.fast.w_lo() > 0.1 {
            return None;
        }
        self.param.pid(x)
    }

    /// Objective and normalised constraint violations; `None` for an unstable loop.
    fn fg(&self, x: &[f64]) -> Option<(f64, Vec<f64>)> {
        self.fg_at(x, true)
    }

    /// [`Self::fg`] with the sensitivity peaks at the grid's values, unrefined: for ranking the
    /// starts.
    fn fg_coarse(&self, x: &[f64]) -> Option<(f64, Vec<f64>)> {
        self.fg_at(x, false)
    }

    fn fg_at(&self, x: &[f64], refine: bool) -> Option<(f64, Vec<f64>)> {
        let p = self.candidate(x)?;
        let f: LoopFigures = if refine {
            self.fast.eval_with(&p, &self.needs)
        } else {
            self.fast.eval_coarse(&p, &self.needs)
        };
        if !f.stable {
            return None;
        }
        let o = &self.spec.objective;
        let needs_sp_sim = self
            .spec
            .constraints
            .iter()
            .any(|c| c.quantity == Quantity::Overshoot);
        let c = Controller::Pid(p.clone());
        let (j, sp) = if o.criterion == Criterion::Ise {
            let j = ise_objective(&f, o.disturbance);
            let sp = if needs_sp_sim {
                simulate(&c, self.g, StepInput::Setpoint, &SimSettings::default()).ok()
            } else {
                None
            };
            (j, sp)
        } else {
            let (j, _, sp) = objective_by_simulation(&c, self.g, o);
            (j?, sp)
        };
        if !j.is_finite() {
            return None;
        }
        let overshoot = sp.as_ref().and_then(|s| s.overshoot);
        Some((j, self.violations(&f, overshoot, |_, _| {})))
    }

    /// Whether the problem has exact gradients ([`Self::fg_grad`]): an ISE objective,
    /// sensitivity-peak constraints only (Ms, rho, Mt), and a 1-dof structure (the
    /// [`FastEval::eval_with_gradients`] pass). Otherwise [`Self::fg`] with central differences
    /// serves.
    fn analytic(&self) -> bool {
        self.spec.objective.criterion == Criterion::Ise
            && self.param.dim() <= 3
            && self
                .spec
                .constraints
                .iter()
                .all(|c| matches!(c.quantity, Quantity::Ms | Quantity::Rho | Quantity::Mt))
    }

    /// [`Self::fg`] with the gradients (see [`Self::analytic`]); `None` for an unstable loop.
    fn fg_grad(&self, x: &[f64]) -> Option<WithGradients> {
        let p = self.candidate(x)?;
        let (f, d) = self.fast.eval_with_gradients(&p, &self.needs);
        let d = d?;
        let o = &self.spec.objective;
        let j = ise_objective(&f, o.disturbance);
        if !j.is_finite() {
            return None;
        }
        // d(kp, ki, kd, tf)/dx for x = (ln Kc, ln Ti, ln Td)
        let mut dtheta = vec![[p.kp, p.ki, p.kd, 0.0]];
        if x.len() > 1 {
            dtheta.push([0.0, -p.ki, 0.0, 0.0]);
        }
        if x.len() > 2 {
            dtheta.push([0.0, 0.0, p.kd, p.tf]);
        }
        let chain = |raw: &[f64; RAW]| -> Vec<f64> {
            dtheta
                .iter()
                .map(|t| t.iter().zip(raw).map(|(a, b)| a * b).sum())
                .collect()
        };
        let raw_j: [f64; RAW] = std::array::from_fn(|k| match o.disturbance {
            Disturbance::Load => d.ise_load[k],
            Disturbance::Setpoint => d.ise_setpoint[k],
            Disturbance::Both { load_weight } => d.ise_setpoint[k] + load_weight * d.ise_load[k],
        });
        let mut gg = Vec::new();
        let g = self.violations(&f, None, |k, slope| {
            gg.push(match k {
                Some(Peak::S(k)) => chain(&d.s_peaks[k]).iter().map(|v| v * slope).collect(),
                Some(Peak::T(k)) => chain(&d.t_peaks[k]).iter().map(|v| v * slope).collect(),
                None => vec![0.0; x.len()],
            })
        });
        Some(WithGradients {
            f: j,
            g,
            gf: chain(&raw_j),
            gg,
        })
    }

    /// The normalised violations `g_i <= 0` of the constraints, each tightened by [`SAFETY`];
    /// for each, `slope(peak, dg/dvalue)` names the sensitivity peak it bounds (`None`: not a
    /// peak, or an empty peak slot, whose violation is constant).
    fn violations(
        &self,
        f: &LoopFigures,
        overshoot: Option<f64>,
        mut slope: impl FnMut(Option<Peak>, f64),
    ) -> Vec<f64> {
        let mut gvals = Vec::with_capacity(self.spec.constraints.len() + 4);
        for con in &self.spec.constraints {
            match con.quantity {
                Quantity::Ms | Quantity::Rho | Quantity::Mt => {
                    let t = con.quantity == Quantity::Mt;
                    let peaks = if t { &f.t_peaks } else { &f.s_peaks };
                    for (k, &pk) in peaks.iter().enumerate() {
                        let (v, dv) = match con.quantity {
                            Quantity::Rho if pk > 0.0 => (Some(1.0 / pk), -1.0 / (pk * pk)),
                            _ if pk > 0.0 => (Some(pk), 1.0),
                            _ => (None, 0.0),
                        };
                        let peak = v.map(|_| if t { Peak::T(k) } else { Peak::S(k) });
                        slope(peak, con.violation_slope() * dv);
                        gvals.push(con.violation(v) + SAFETY);
                    }
                }
                q => {
                    let v = match q {
                        Quantity::Gm => f.gm_upper,
                        Quantity::Gml => f.gm_lower,
                        Quantity::Pm => f.pm,
                        Quantity::Dm => f.dm,
                        _ => overshoot,
                    };
                    slope(None, 0.0);
                    gvals.push(con.violation(v) + SAFETY);
                }
            }
        }
        gvals
    }

    /// The exact penalty `f + mu sum max(g_i, 0)`, with the coarse peaks when `!refine`.
    fn penalty(&self, x: &[f64], mu: f64, refine: bool) -> f64 {
        match self.fg_at(x, refine) {
            Some((j, g)) => j + mu * g.iter().map(|v| v.max(0.0)).sum::<f64>(),
            None => 1e30,
        }
    }
}

/// A sensitivity peak slot of [`LoopFigures`].
#[derive(Clone, Copy)]
enum Peak {
    S(usize),
    T(usize),
}

/// The ISE objective of `disturbance` from the fast figures.
fn ise_objective(f: &LoopFigures, disturbance: Disturbance) -> f64 {
    match disturbance {
        Disturbance::Load => f.ise_load,
        Disturbance::Setpoint => f.ise_setpoint,
        Disturbance::Both { load_weight } => f.ise_setpoint + load_weight * f.ise_load,
    }
}

struct NmCost<'a, 'b> {
    p: &'a Problem<'b>,
    mu: f64,
}

impl CostFunction for NmCost<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, x: &Self::Param) -> Result<f64, argmin::core::Error> {
        Ok(self.p.penalty(x, self.mu, true))
    }
}

/// Starting points: the classical rules that apply, and a grid around them.
fn seeds(g: &Plant, param: &Param) -> Vec<Vec<f64>> {
    let structure = match param.structure {
        DesignStructure::P => Structure::P,
        DesignStructure::Pi => Structure::Pi,
        _ => Structure::Pid,
    };
    let mut base: Vec<(f64, f64, f64)> = Vec::new();
    for rule in [Rule::Simc, Rule::Amigo, Rule::Lee, Rule::ZnUltimate] {
        let o = TuneOptions {
            structure,
            ..Default::default()
        };
        if let Ok(TuneOutcome::Tuned(t)) = tune(g, rule, &o) {
            let i = t.ideal;
            if i.kc.is_finite() && i.kc != 0.0 {
                base.push((i.kc, i.ti, i.td));
            }
        }
    }
    // a generic start from the plant's scales
    let theta = g.delay;
    let tdom = g
        .poles()
        .iter()
        .filter(|p| p.norm() > 0.0)
        .map(|p| 1.0 / p.norm())
        .fold(0.0, f64::max)
        .max(theta)
        .max(1e-3);
    let fallback = 1.0 / g.static_gain().map(f64::abs).unwrap_or(1.0).max(1e-9);
    let k_mid = if g.class() == PlantClass::Unstable {
        match analyze_plant(g)
            .ok()
            .and_then(|a| a.stabilising_gain_interval)
        {
            Some([lo, hi]) if hi.is_finite() && lo > 0.0 => (lo * hi).sqrt(),
            _ => fallback,
        }
    } else {
        match crate::analysis::ultimate_point(g) {
            Ok(Some((_, ku))) => 0.4 * ku,
            _ => fallback,
        }
    };
    base.push((k_mid, 2.0 * tdom, 0.25 * theta.max(0.1 * tdom)));
    base.into_iter()
        .map(|(kc, ti, td)| {
            let ti = if ti.is_finite() { ti } else { 2.0 * tdom };
            let td = if td > 0.0 {
                td
            } else {
                0.2 * theta.max(0.1 * tdom)
            };
            param.x_of(kc, ti, td)
        })
        .collect()
}

/// A grid of starts around one point (factors on Kc, Ti, Td).
fn around(x: &[f64]) -> Vec<Vec<f64>> {
    let steps = [-0.5f64.ln(), 0.0, 0.6f64.ln()];
    let mut out = vec![x.to_vec()];
    let dims = x.len().min(3);
    let total = 3usize.pow(dims as u32);
    for code in 0..total {
        let mut y = x.to_vec();
        let mut c = code;
        for item in y.iter_mut().take(dims) {
            *item += steps[c % 3] * if c % 3 == 0 { -1.0 } else { 1.0 };
            c /= 3;
        }
        if code != total / 2 {
            out.push(y);
        }
    }
    out
}

/// Design by constrained optimisation.
pub fn design_optimal(g: &Plant, spec: &DesignSpec) -> Result<DesignOutcome, DesignError> {
    let t0 = Instant::now();
    validate(g, spec)?;
    let prob = Problem::new(g, spec, t0)?;
    // rank the starts by the exact penalty
    let Some((bases, j_ref)) = stabilising_starts(&prob) else {
        return Ok(failed(spec, t0, &prob, "no stabilising controller of this structure was found among the starts (the plant may not be stabilisable by it)"));
    };
    let mu = 100.0 * j_ref.abs().max(1e-6);
    let picks = pick_starts(&prob, bases, mu);
    let mut search = Search::default();
    search.sqp_from_starts(&prob, &picks);
    search.restore_feasibility(&prob);
    search.nelder_mead_fallback(&prob, &picks, mu);
    finish(&prob, search, t0)
}

/// The spec's checks that do not depend on the search.
fn validate(g: &Plant, spec: &DesignSpec) -> Result<(), DesignError> {
    if !(spec.filter_n > 0.0) {
        return Err(DesignError::Invalid(format!(
            "filter N = {} must be > 0",
            spec.filter_n
        )));
    }
    if matches!(spec.structure, DesignStructure::HighOrder(_)) {
        return Err(DesignError::Invalid(
            "high-order controllers are designed by the robust method (--method robust)".into(),
        ));
    }
    if spec.structure == DesignStructure::P
        && spec.objective.disturbance != Disturbance::Setpoint
        && g.integrators() == 0
    {
        return Err(DesignError::Invalid("a P controller leaves a steady load error: the load error integral is infinite (use pi or pid, or --disturbance setpoint on an integrating plant)".into()));
    }
    Ok(())
}

impl<'a> Problem<'a> {
    /// The transcription of `spec` on `g`: the parametrisation, the fast evaluator and what it
    /// must compute.
    fn new(g: &'a Plant, spec: &'a DesignSpec, t0: Instant) -> Result<Problem<'a>, DesignError> {
        let param = Param {
            structure: spec.structure,
            sign: gain_sign(g),
            n: spec.filter_n,
        };
        let margins = spec.constraints.iter().any(|c| {
            matches!(
                c.quantity,
                Quantity::Gm | Quantity::Gml | Quantity::Pm | Quantity::Dm
            )
        });
        let has = |q: Quantity| spec.constraints.iter().any(|c| c.quantity == q);
        let needs = Needs {
            setpoint_ise: spec.objective.criterion == Criterion::Ise
                && spec.objective.disturbance != Disturbance::Load,
            s_peaks: has(Quantity::Ms) || has(Quantity::Rho),
            t_peaks: has(Quantity::Mt),
            margins,
        };
        Ok(Problem {
            g,
            fast: FastEval::new(g)?,
            spec,
            param,
            needs,
            evaluations: std::cell::Cell::new(0),
            t0,
            exhausted: std::cell::Cell::new(false),
        })
    }
}

/// The starts and the best objective among the stabilising ones; `None` when none stabilises.
/// The rules' starts first, then a grid around each, then a coarse grid from the plant's scales.
fn stabilising_starts(prob: &Problem<'_>) -> Option<(Vec<Vec<f64>>, f64)> {
    let g = prob.g;
    let mut bases = seeds(g, &prob.param);
    let mut j_ref = f64::INFINITY;
    for x in &bases {
        if let Some((j, _)) = prob.fg_coarse(x) {
            j_ref = j_ref.min(j);
        }
    }
    if !j_ref.is_finite() {
        // none of the rules stabilises: widen the search around each
        for x in &bases {
            for y in around(x) {
                if let Some((j, _)) = prob.fg_coarse(&y) {
                    j_ref = j_ref.min(j);
                }
            }
        }
    }
    if !j_ref.is_finite() {
        // still none: a coarse grid over gain, integral and derivative time from the plant's
        // scales (plants that need derivative action to be stabilised at all, e.g. 1/(s^2 - 1))
        let tdom = g
            .poles()
            .iter()
            .filter(|p| p.norm() > 0.0)
            .map(|p| 1.0 / p.norm())
            .fold(0.0, f64::max)
            .max(g.delay)
            .max(1e-3);
        let k0 = 1.0 / g.static_gain().map(f64::abs).unwrap_or(1.0).max(1e-9);
        'grid: for km in [1.5, 3.0, 10.0, 30.0, 100.0] {
            for tim in [2.0, 5.0, 20.0] {
                for tdm in [0.3, 1.0, 3.0] {
                    let x = prob.param.x_of(km * k0, tim * tdom, tdm * tdom);
                    if let Some((j, _)) = prob.fg_coarse(&x) {
                        j_ref = j_ref.min(j);
                        bases.push(x);
                        if bases.len() > 40 {
                            break 'grid;
                        }
                    }
                }
            }
        }
    }
    j_ref.is_finite().then_some((bases, j_ref))
}

/// The two best distinct starts by the exact penalty with weight `mu`, after a grid around the
/// best base.
fn pick_starts(prob: &Problem<'_>, bases: Vec<Vec<f64>>, mu: f64) -> Vec<Vec<f64>> {
    let mut scored: Vec<(f64, Vec<f64>)> = Vec::new();
    for x in bases {
        let v = prob.penalty(&x, mu, false);
        if v < 1e29 {
            scored.push((v, x));
        }
    }
    scored.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal));
    // refine around the best base
    if let Some((_, x)) = scored.first().cloned() {
        for y in around(&x).into_iter().skip(1) {
            let v = prob.penalty(&y, mu, false);
            if v < 1e29 {
                scored.push((v, y));
            }
        }
        scored.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap_or(std::cmp::Ordering::Equal));
    }
    // distinct starts
    let mut picks: Vec<Vec<f64>> = Vec::new();
    for (_, x) in &scored {
        if picks.iter().all(|p| {
            p.iter()
                .zip(x)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
                > 0.3
        }) {
            picks.push(x.clone());
        }
        if picks.len() == 2 {
            break;
        }
    }
    picks
}

/// The state of the search: the best point so far `(violation, f, x)` and the solver counts.
#[derive(Default)]
struct Search {
    best: Option<(f64, f64, Vec<f64>)>,
    iterations: usize,
    any_converged: bool,
}

impl Search {
    /// Keep `x` when it is better: feasible and lower, or less violating while none is feasible.
    fn consider(&mut self, prob: &Problem<'_>, x: Vec<f64>) {
        if let Some((f, gv)) = prob.fg(&x) {
            let v = gv.iter().copied().fold(0.0, f64::max);
            let better = match &self.best {
                None => true,
                Some((bv, bf, _)) => {
                    (v <= 1e-9 && (*bv > 1e-9 || f < *bf)) || (v > 1e-9 && *bv > 1e-9 && v < *bv)
                }
            };
            if better {
                self.best = Some((v, f, x));
            }
        }
    }

    /// SQP from `x0`; with `join`, the run stops where it joins that optimum's basin.
    fn sqp_run(&mut self, prob: &Problem<'_>, x0: &[f64], cap: usize, join: Option<&[f64]>) {
        let r = if prob.analytic() {
            let mut fgd = |x: &[f64]| prob.fg_grad(x);
            sqp_with(Oracle::Analytic(&mut fgd), x0, cap, join)
        } else {
            let mut fg = |x: &[f64]| prob.fg(x);
            sqp_with(Oracle::Central(&mut fg, SQP_STEP), x0, cap, join)
        };
        if let Some(r) = r {
            self.any_converged |= r.converged;
            self.iterations += r.iterations;
            self.consider(prob, r.x);
        }
    }

    /// SQP from each start; the second start is insurance against a local optimum: a shorter
    /// run, kept if better.
    fn sqp_from_starts(&mut self, prob: &Problem<'_>, picks: &[Vec<f64>]) {
        let max = prob.spec.max_iterations;
        for (k, x0) in picks.iter().enumerate() {
            let cap = if k == 0 || max == 0 {
                max
            } else {
                (max / 4).max(6).min(max)
            };
            // a later start stops where it joins the feasible optimum found so far
            let join = self
                .best
                .as_ref()
                .filter(|b| b.0 <= 1e-9)
                .map(|b| b.2.clone());
            self.sqp_run(prob, x0, cap, join.as_deref());
        }
    }

    /// Feasibility restoration: lower the gain of the best point until the constraints hold
    /// (for margin and sensitivity bounds a smaller gain moves the curve away from -1), then SQP.
    fn restore_feasibility(&mut self, prob: &Problem<'_>) {
        let Some((v, _, xb)) = self.best.clone() else {
            return;
        };
        if v <= 1e-6 {
            return;
        }
        let mut x = xb;
        for _ in 0..40 {
            x[0] -= 0.1;
            if let Some((_, gv)) = prob.fg(&x) {
                if gv.iter().copied().fold(f64::NEG_INFINITY, f64::max) <= 0.0 {
                    self.sqp_run(prob, &x, prob.spec.max_iterations, None);
                    self.consider(prob, x.clone());
                    break;
                }
            }
        }
    }

    /// Nelder-Mead on the exact penalty when SQP did not reach feasibility.
    fn nelder_mead_fallback(&mut self, prob: &Problem<'_>, picks: &[Vec<f64>], mu: f64) {
        if !(self.best.as_ref().is_none_or(|b| b.0 > 1e-6) && prob.spec.max_iterations > 0) {
            return;
        }
        let x0 = picks.first().cloned().unwrap_or_default();
        let n = x0.len();
        let mut simplex = vec![x0.clone()];
        for j in 0..n {
            let mut v = x0.clone();
            v[j] += 0.3;
            simplex.push(v);
        }
        if let Ok(nm) = NelderMead::new(simplex).with_sd_tolerance(1e-10) {
            let cost = NmCost {
                p: prob,
                mu: 10.0 * mu,
            };
            if let Ok(res) = Executor::new(cost, nm)
                .configure(|s| s.max_iters(400))
                .run()
            {
                self.iterations += res.state.iter as usize;
                if let Some(x) = res.state.best_param {
                    self.consider(prob, x);
                }
            }
        }
    }
}

/// The outcome of the search: the best point verified by the independent paths, with its status.
fn finish(prob: &Problem<'_>, search: Search, t0: Instant) -> Result<DesignOutcome, DesignError> {
    let (g, spec) = (prob.g, prob.spec);
    let exhausted = prob.exhausted.get();
    let Some((_, f_opt, x)) = search.best else {
        let why = if exhausted {
            budget_reason(spec)
        } else {
            "the optimiser found no stabilising point".to_string()
        };
        let mut out = failed(spec, t0, prob, &why);
        if exhausted {
            out.status = DesignStatus::MaxIterations;
        }
        return Ok(out);
    };
    let pid = prob
        .param
        .pid_reported(&x)
        .ok_or_else(|| DesignError::Invalid("invalid parameters".into()))?;
    let c = Controller::Pid(pid.clone());
    let Verification {
        feasible: ok,
        constraints: reports,
        analysis: a,
        objective: j,
        load,
        setpoint: sp,
        reason: why,
    } = verify(&c, g, spec);
    let out_of_budget = exhausted || !search.any_converged;
    let status = if ok && out_of_budget {
        DesignStatus::MaxIterations
    } else if ok {
        DesignStatus::Converged
    } else {
        DesignStatus::Infeasible
    };
    let reason = if ok && out_of_budget {
        Some(if exhausted {
            budget_reason(spec)
        } else {
            format!(
                "the iteration limit ({}) was reached before the optimiser converged (the best point so far is returned)",
                spec.max_iterations
            )
        })
    } else if ok {
        None
    } else {
        Some(
            why.unwrap_or_else(|| "the constraints cannot be met".into())
                + " (the least-violating design is returned)",
        )
    };
    Ok(DesignOutcome {
        status,
        reason,
        pid: Some(PidReport::of(&pid, spec.form)),
        controller: Some(c),
        objective: j,
        objective_optimiser: Some(f_opt),
        constraints: reports,
        analysis: a,
        load,
        setpoint: sp,
        iterations: search.iterations,
        evaluations: prob.evaluations.get(),
        solve_time_s: t0.elapsed().as_secs_f64(),
        details: MethodDetails::Plain,
    })
}

fn budget_reason(spec: &DesignSpec) -> String {
    format!(
        "the work budget ran out ({} evaluations or {} s; max_evaluations / max_seconds in the problem's [settings]); the best point so far is returned",
        spec.budget.max_evaluations, spec.budget.max_seconds
    )
}

fn failed(spec: &DesignSpec, t0: Instant, prob: &Problem<'_>, why: &str) -> DesignOutcome {
    DesignOutcome::failed(&spec.constraints, why, prob.evaluations.get(), t0)
}

/// Issue 15 item 3: the gradients the SQP steps use (central differences with [`SQP_STEP`],
/// [`super::sqp::fd_gradients`], and the analytic ones of [`Problem::fg_grad`] where the problem
/// has them) agree with a Richardson-extrapolated central difference of the objective and of
/// every constraint at random points of each kind of problem.
#[cfg(test)]
mod gradient_checks {
    use super::*;
    use crate::design::problem::{Constraint, Objective};
    use crate::design::sqp::fd_gradients;

    /// xorshift64*: a fixed sequence of points.
    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// `[f, g_1, ..]` at `x` with `x_j` moved by `d`.
    fn values(prob: &Problem<'_>, x: &[f64], j: usize, d: f64) -> Option<Vec<f64>> {
        let mut y = x.to_vec();
        y[j] += d;
        let (f, g) = prob.fg(&y)?;
        Some(std::iter::once(f).chain(g).collect())
    }

    /// Richardson extrapolation of central differences with steps `H` and `H/2`, and the spread
    /// of the two levels (large where the function is not smooth on the stencil).
    fn reference(prob: &Problem<'_>, x: &[f64], j: usize) -> Option<(Vec<f64>, Vec<f64>)> {
        let big = 2e-3;
        let d = |h: f64| -> Option<Vec<f64>> {
            let (p, m) = (values(prob, x, j, h)?, values(prob, x, j, -h)?);
            (p.len() == m.len())
                .then(|| p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * h)).collect())
        };
        let (d1, d2) = (d(big)?, d(0.5 * big)?);
        let r: Vec<f64> = d1
            .iter()
            .zip(&d2)
            .map(|(a, b)| (4.0 * b - a) / 3.0)
            .collect();
        let spread = r.iter().zip(&d2).map(|(a, b)| (a - b).abs()).collect();
        Some((r, spread))
    }

    /// Check `points` random points around the first defined start; returns the number of
    /// gradients (objective and constraints) compared.
    fn check(
        plant: &str,
        structure: DesignStructure,
        objective: Objective,
        cons: &[&str],
        seed: u64,
        tol: f64,
    ) -> usize {
        let g = Plant::parse(plant).unwrap();
        let spec = DesignSpec::new(
            structure,
            objective,
            cons.iter().map(|c| Constraint::parse(c).unwrap()).collect(),
        );
        let prob = Problem::new(&g, &spec, Instant::now()).unwrap();
        let base = seeds(&g, &prob.param)
            .into_iter()
            .find(|x| prob.fg(x).is_some())
            .unwrap_or_else(|| panic!("{plant}: no defined start"));
        let mut rng = Rng(seed);
        let (mut compared, mut points) = (0, 0);
        let mut worst: f64 = 0.0;
        for _ in 0..40 {
            let x: Vec<f64> = base
                .iter()
                .enumerate()
                .map(|(k, v)| {
                    let u = rng.uniform();
                    if k >= 3 {
                        0.1 + 0.8 * u // the set-point weights b, c of the 2-dof PID
                    } else {
                        v + 0.5 * (u - 0.5)
                    }
                })
                .collect();
            let Some((f, gv)) = prob.fg(&x) else { continue };
            let mut evals = 0;
            let mut call = |y: &[f64], e: &mut usize| {
                *e += 1;
                prob.fg(y)
            };
            let (gf, gg, _) = fd_gradients(&x, f, &gv, gv.len(), SQP_STEP, &mut evals, &mut call);
            assert_eq!(evals, 2 * x.len(), "two evaluations per variable");
            // the analytic gradients, where the problem has them, are checked the same way
            let mut sets = vec![(gf, gg)];
            if prob.analytic() {
                let a = prob.fg_grad(&x).expect("defined where fg is");
                assert_eq!((a.f, &a.g), (f, &gv), "the same values on both paths");
                sets.push((a.gf, a.gg));
            }
            let mut this_point = 0;
            for (k, (gf, gg)) in (0..=gv.len()).flat_map(|k| sets.iter().map(move |s| (k, s))) {
                // the SQP's gradient of f (k = 0) or of constraint k - 1, and the reference
                let sqp: Vec<f64> = if k == 0 {
                    gf.clone()
                } else {
                    gg[k - 1].clone()
                };
                let mut refg = vec![0.0; x.len()];
                let mut smooth = true;
                for j in 0..x.len() {
                    match reference(&prob, &x, j) {
                        Some((r, spread)) if r.len() == gv.len() + 1 => {
                            refg[j] = r[k];
                            let scale = if k == 0 { f.abs() } else { 1.0 };
                            smooth &= spread[k] <= 1e-3 * (r[k].abs() + 1e-3 * scale);
                        }
                        _ => smooth = false,
                    }
                }
                // an absent peak or margin (violation -1) has no gradient; skip non-smooth stencils
                if !smooth || (k > 0 && (gv[k - 1] - (-1.0 + SAFETY)).abs() < 1e-12) {
                    continue;
                }
                let norm = |v: &[f64]| v.iter().map(|a| a * a).sum::<f64>().sqrt();
                let err: Vec<f64> = sqp.iter().zip(&refg).map(|(a, b)| a - b).collect();
                let floor = 1e-6 * if k == 0 { f.abs() } else { 1.0 };
                let rel = norm(&err) / norm(&refg).max(floor);
                worst = worst.max(rel);
                assert!(
                    rel < tol,
                    "{plant} {cons:?} at {x:?}, function {k}: SQP gradient {sqp:?}, central difference {refg:?}, relative error {rel:e}"
                );
                compared += 1;
                this_point += 1;
            }
            if this_point > 0 {
                points += 1;
            }
            if points == 8 {
                break;
            }
        }
        assert!(points >= 6, "{plant}: only {points} points checked");
        compared
    }

    fn ise(disturbance: Disturbance) -> Objective {
        Objective {
            criterion: Criterion::Ise,
            disturbance,
        }
    }

    #[test]
    fn pid_load_ise_with_ms() {
        let n = check(
            "exp(-s)/(s+1)",
            DesignStructure::Pid,
            ise(Disturbance::Load),
            &["ms<=1.6"],
            1,
            1e-6,
        );
        assert!(n >= 16, "{n}");
    }

    /// The analytic path's set-point ISE (with the delay-free tail) and both peak families.
    #[test]
    fn pid_setpoint_and_load_ise_with_ms_and_mt_delay_free() {
        let n = check(
            "1/((s+1)^3)",
            DesignStructure::Pid,
            ise(Disturbance::Both { load_weight: 2.0 }),
            &["ms<=1.8", "mt<=1.5"],
            3,
            1e-6,
        );
        assert!(n >= 16, "{n}");
    }

    #[test]
    fn pid_weighted_ise_with_margins_on_an_unstable_plant() {
        let o = ise(Disturbance::Both { load_weight: 1.0 });
        let n = check(
            "exp(-0.4s)/(s-1)",
            DesignStructure::Pid,
            o,
            &["gm>=1.3", "pm>=30"],
            2,
            1e-6,
        );
        assert!(n >= 16, "{n}");
    }

    #[test]
    fn pi_on_an_integrating_plant_with_mt_and_rho() {
        let n = check(
            "exp(-0.5s)/s",
            DesignStructure::Pi,
            ise(Disturbance::Load),
            &["mt<=1.6", "rho>=0.5"],
            3,
            1e-6,
        );
        assert!(n >= 16, "{n}");
    }

    #[test]
    fn two_dof_pid_setpoint_and_load_ise() {
        let o = ise(Disturbance::Both { load_weight: 0.5 });
        let n = check(
            "exp(-s)/(s+1)^2",
            DesignStructure::Pid2dof,
            o,
            &["ms<=1.8"],
            4,
            1e-6,
        );
        assert!(n >= 12, "{n}");
    }

    /// The IAE comes from a fixed-step simulation: its central differences at the SQP's step
    /// agree to about 0.4 % (ISE by Parseval: 2e-8), so the tolerance is 1 %.
    #[test]
    fn pi_iae_by_simulation() {
        let o = Objective {
            criterion: Criterion::Iae,
            disturbance: Disturbance::Load,
        };
        let n = check(
            "exp(-s)/(s+1)",
            DesignStructure::Pi,
            o,
            &["ms<=1.6"],
            5,
            1e-2,
        );
        assert!(n >= 8, "{n}");
    }
}
