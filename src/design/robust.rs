//! Robust simple-structure design (METHODS 14-16): the desired-response controller of order `r`
//! (PI for r = 1, PID for r = 2, higher order above) with `alpha` from the internal-stability
//! conditions and the filter `T_f = 0.1 lambda`; the closed-loop time constant `lambda` is chosen
//! to minimise a load error integral (IAE by default) subject to closed-loop stability, the
//! phase margin over all crossovers and the robustness index (defaults by plant class: stable
//! 45 deg / 0.5, integrating 30 deg / 0.4, unstable 15 deg / 0.25). A global grid of 30 values of
//! `lambda/theta` in [0.1, 5] comes first (the objective is not unimodal across stability
//! boundaries), then a golden-section refinement that keeps feasibility. Both rank candidates by
//! screening simulations ([`crate::SimSettings::screening`]: 2-4x fewer steps, integrals
//! within about 3e-4 relative); the winner's reported figures are simulated accurately. With an
//! `overshoot<=` constraint the set-point prefilter `F_r = (beta alpha s + 1)/(alpha s + 1)` is
//! tuned by bisection on `beta` (METHODS 16.4): the feedback path, hence the load response and
//! the robustness, stay untouched.

use super::fast::{FastEval, LoopFigures, Needs};
use super::imc::{design as imc_design, ImcDesign};
use super::outcome::{
    ConstraintReport, DesignError, DesignOutcome, DesignStatus, MethodDetails, PidReport,
};
use super::problem::{Constraint, Quantity, Sense};
use super::spec::{DesignSpec, DesignStructure};
use super::verify::{objective_by_simulation, objective_lean, quantity_value};
use crate::analysis::simulate;
use crate::analysis::{analyze_loop, LoopAnalysis, StepInput};
use crate::controller::{Controller, Pid, PidForm};
use crate::model::{Plant, PlantClass, Poly, Tf};
use crate::sim::SimSettings;
use std::time::Instant;

/// The truncated controller `(f0 + ... + fr s^r)/(s (Tf s + 1)^(r-1))`.
pub fn truncated_controller(d: &ImcDesign, r: usize, tf: f64) -> Controller {
    let num = Poly::new(d.f[..=r].to_vec());
    let den = Poly::s().mul(&Poly::new(vec![1.0, tf]).powi(r.saturating_sub(1) as u32));
    Controller::rational(Tf { num, den })
}

/// Points of the global grid of `lambda/theta` over [0.1, 5], log-spaced.
const GRID: usize = 30;
/// Golden-section steps of the refinement: the bracket of two grid steps shrinks to about 1e-4
/// of lambda.
const GOLDEN_STEPS: usize = 18;

/// Default `(PM_min deg, rho_min)` by plant class (METHODS 16.1).
pub fn default_bounds(g: &Plant) -> (f64, f64) {
    match g.class() {
        PlantClass::Unstable => (15.0, 0.25),
        PlantClass::Integrating => (30.0, 0.4),
        _ => (45.0, 0.5),
    }
}

struct Candidate {
    lambda: f64,
    design: ImcDesign,
    /// The order of the truncation.
    r: usize,
    /// Built when it is needed (simulation, analysis, the answer): screening needs none, and
    /// building one writes its SPEC.
    controller: Option<Controller>,
    /// The independent analysis; the search screens PI and PID candidates with the fast
    /// evaluator and analyses only the answer ([`Candidate::analysed`]).
    analysis: Option<LoopAnalysis>,
    /// By simulation; only feasible candidates (and the least-violating one at the end) need it,
    /// so it is `NaN` until [`Candidate::with_objective`].
    objective: f64,
    /// The objective is a screening simulation's ([`crate::SimSettings::screening`]).
    screened: bool,
    violation: f64,
}

impl Candidate {
    /// The candidate with its analysis (`None` when the analysis fails).
    fn analysed(mut self, g: &Plant) -> Option<Candidate> {
        if self.analysis.is_none() {
            self.analysis = Some(analyze_loop(self.controller(), g).ok()?);
        }
        Some(self)
    }

    /// The truncated controller with the filter `0.1 lambda`.
    fn controller(&mut self) -> &Controller {
        let (d, r, tf) = (&self.design, self.r, 0.1 * self.lambda);
        self.controller
            .get_or_insert_with(|| truncated_controller(d, r, tf))
    }

    /// The candidate with its objective simulated (`None` when the simulation fails); by a
    /// screening simulation when `screening`, else by an accurate one (replacing a screening
    /// value).
    fn with_objective(
        mut self,
        g: &Plant,
        spec: &DesignSpec,
        screening: bool,
    ) -> Option<Candidate> {
        if self.objective.is_nan() || (self.screened && !screening) {
            let (j, _) = objective_lean(
                self.controller(),
                g,
                &spec.objective,
                false,
                Some(true),
                screening,
            );
            self.objective = j?;
            self.screened = screening;
        }
        Some(self)
    }
}

/// The truncated controller of order `r <= 2` with filter `tf` as a parallel PID for the fast
/// evaluator: `(f0 + f1 s + f2 s^2)/(s (tf s + 1)) = ki/s + kp + kd s/(tf s + 1)` with `ki = f0`,
/// `kp = f1 - f0 tf`, `kd = f2 - kp tf` (`r = 1`: `kp = f1`, no derivative).
fn as_parallel_pid(f: &[f64], r: usize, tf: f64) -> Option<Pid> {
    let mut p = Pid::pi(1.0, 1.0).ok()?;
    p.ki = f[0];
    if r == 1 {
        p.kp = f[1];
    } else {
        p.kp = f[1] - f[0] * tf;
        p.kd = f[2] - p.kp * tf;
        p.tf = tf;
    }
    Some(p)
}

/// The value of a feedback quantity from the fast evaluator's figures.
fn fast_value(q: Quantity, f: &LoopFigures) -> Option<f64> {
    match q {
        Quantity::Gm => f.gm_upper,
        Quantity::Gml => f.gm_lower,
        Quantity::Pm => f.pm,
        Quantity::Ms => Some(f.ms),
        Quantity::Mt => Some(f.mt),
        Quantity::Rho => Some(f.rho),
        Quantity::Dm => f.dm,
        Quantity::Overshoot => None,
    }
}

/// The candidate of `lambda`: stable, its violation of `cons` (feedback constraints only, no
/// overshoot), and its objective when it is feasible. PI and PID candidates are screened by
/// `fast` (the plant's fixed-grid evaluator, when it has one); higher orders by the analysis.
fn evaluate(
    g: &Plant,
    spec: &DesignSpec,
    cons: &[Constraint],
    r: usize,
    lambda: f64,
    fast: Option<&FastEval>,
    screening: bool,
) -> Option<Candidate> {
    let design = imc_design(g, lambda, r, None).ok()?;
    if design.f.iter().any(|x| !x.is_finite()) || design.f[0] == 0.0 {
        return None;
    }
    let tf = 0.1 * lambda;
    let screened = match fast {
        Some(fe) if r <= 2 => {
            let p = as_parallel_pid(&design.f, r, tf)?;
            let needs = Needs {
                setpoint_ise: false,
                s_peaks: true,
                t_peaks: cons.iter().any(|c| c.quantity == Quantity::Mt),
                margins: true,
            };
            let f = fe.eval_with(&p, &needs);
            if !f.stable {
                return None;
            }
            let v = cons
                .iter()
                .map(|c| c.violation(fast_value(c.quantity, &f)))
                .fold(f64::NEG_INFINITY, f64::max);
            Some(v)
        }
        _ => None,
    };
    let (violation, analysis, controller) = match screened {
        Some(v) => (v, None, None),
        None => {
            let controller = truncated_controller(&design, r, tf);
            // the cheap stability count first: the full analysis of an unstable loop is not needed
            let lp = crate::analysis::OpenLoop {
                tf: controller.feedback_tf().mul(&g.tf),
                delay: g.delay,
            };
            if crate::analysis::closed_loop_rhp(&lp).ok()? != Some(0) {
                return None;
            }
            let analysis = analyze_loop(&controller, g).ok()?;
            if !analysis.closed_loop_stable {
                return None;
            }
            let v = cons
                .iter()
                .map(|c| c.violation(quantity_value(c.quantity, &analysis, None)))
                .fold(f64::NEG_INFINITY, f64::max);
            (v, Some(analysis), Some(controller))
        }
    };
    let c = Candidate {
        lambda,
        design,
        r,
        controller,
        analysis,
        objective: f64::NAN,
        screened: false,
        violation,
    };
    if violation <= 0.0 {
        c.with_objective(g, spec, screening)
    } else {
        Some(c)
    }
}

/// Design by the desired-response method with the lambda search.
pub fn design_robust(g: &Plant, spec: &DesignSpec) -> Result<DesignOutcome, DesignError> {
    let t0 = Instant::now();
    let r = match spec.structure {
        DesignStructure::Pi => 1,
        DesignStructure::Pid => 2,
        DesignStructure::HighOrder(r) => r,
        other => {
            return Err(DesignError::Invalid(format!(
                "the robust method designs pi, pid and high-order[:N] controllers, not {}",
                other.name()
            )))
        }
    };
    let (pm_def, rho_def) = default_bounds(g);
    let mut cons: Vec<Constraint> = spec.constraints.clone();
    if !cons.iter().any(|c| c.quantity == Quantity::Pm) {
        cons.push(Constraint {
            quantity: Quantity::Pm,
            sense: Sense::Ge,
            bound: pm_def,
        });
    }
    if !cons.iter().any(|c| c.quantity == Quantity::Rho) {
        cons.push(Constraint {
            quantity: Quantity::Rho,
            sense: Sense::Ge,
            bound: rho_def,
        });
    }
    // the overshoot is met by the prefilter afterwards, not by lambda
    let feedback_cons: Vec<Constraint> = cons
        .iter()
        .copied()
        .filter(|c| c.quantity != Quantity::Overshoot)
        .collect();
    let scale = if g.delay > 0.0 {
        g.delay
    } else {
        g.poles()
            .iter()
            .filter(|p| p.norm() > 0.0)
            .map(|p| 1.0 / p.norm())
            .fold(0.0, f64::max)
            .max(1e-3)
            * 0.1
    };
    let fast = FastEval::new(g).ok();
    let mut evals = 0usize;
    let mut best: Option<Candidate> = None;
    let mut least: Option<Candidate> = None;
    for i in 0..GRID {
        let lambda = scale * 0.1 * (50f64).powf(i as f64 / (GRID - 1) as f64);
        evals += 1;
        let Some(c) = evaluate(g, spec, &feedback_cons, r, lambda, fast.as_ref(), true) else {
            continue;
        };
        if c.violation <= 0.0 {
            if best.as_ref().is_none_or(|b| c.objective < b.objective) {
                best = Some(c);
            }
        } else if least.as_ref().is_none_or(|b| c.violation < b.violation) {
            least = Some(c);
        }
    }
    let Some(grid_best) = best else {
        let least = least.and_then(|c| c.analysed(g)?.with_objective(g, spec, false));
        let reason = match &least {
            Some(c) => format!("no lambda in [0.1, 5] theta meets the constraints (least violation {:.4} at lambda = {:.4})", c.violation, c.lambda),
            None => "no lambda in [0.1, 5] theta gives a stable loop".to_string(),
        };
        return Ok(outcome(
            g,
            spec,
            &cons,
            least,
            DesignStatus::Infeasible,
            Some(reason),
            evals,
            t0,
            None,
        ));
    };
    // refine: golden section over the grid step on either side of lambda*, keeping feasibility
    let l0 = grid_best.lambda;
    // the ratio of neighbouring grid points
    let grid_ratio = 50f64.powf(1.0 / (GRID - 1) as f64);
    // the grid and the refinement rank by screening simulations (about 3e-4 relative); the
    // reported objective is the winner's accurate simulation (`outcome`), the screening value
    // its `objective_optimiser`
    let mut best = grid_best;
    crate::numeric::golden_min(
        |l| {
            evals += 1;
            match evaluate(g, spec, &feedback_cons, r, l, fast.as_ref(), true) {
                Some(c) if c.violation <= 0.0 => {
                    let j = c.objective;
                    if j < best.objective {
                        best = c;
                    }
                    j
                }
                _ => f64::INFINITY,
            }
        },
        l0 / grid_ratio,
        l0 * grid_ratio,
        GOLDEN_STEPS,
    );
    // set-point adjustment by the prefilter
    let beta = tune_prefilter(g, &cons, &mut best, &mut evals);
    let status_hint = None;
    let out = outcome(
        g,
        spec,
        &cons,
        Some(best),
        DesignStatus::Converged,
        status_hint,
        evals,
        t0,
        beta,
    );
    Ok(out)
}

/// The set-point prefilter weight `beta` that meets an `overshoot<=` bound (METHODS 16.4), set
/// into the candidate's controller; `None` without such a bound or a prefilter to tune.
fn tune_prefilter(
    g: &Plant,
    cons: &[Constraint],
    best: &mut Candidate,
    evals: &mut usize,
) -> Option<f64> {
    let mut beta = None;
    if let Some(os) = cons.iter().find(|c| c.quantity == Quantity::Overshoot) {
        let alpha = best.design.alpha();
        if best.design.nd.len() == 2 && alpha > 0.0 {
            let base = best.controller().clone();
            let with = |beta: f64| -> Controller {
                match &base {
                    Controller::Rational { tf, expr, .. } => Controller::Rational {
                        tf: tf.clone(),
                        expr: expr.clone(),
                        prefilter: Some(Tf {
                            num: Poly::new(vec![1.0, beta * alpha]),
                            den: Poly::new(vec![1.0, alpha]),
                        }),
                    },
                    c => c.clone(),
                }
            };
            let overshoot = |beta: f64| {
                simulate(&with(beta), g, StepInput::Setpoint, &SimSettings::default())
                    .ok()
                    .and_then(|s| s.overshoot)
                    .unwrap_or(f64::INFINITY)
            };
            if overshoot(1.0) > os.bound {
                // the overshoot grows with beta: largest beta that meets the bound
                let lo = crate::numeric::bisect_boundary(
                    |m| {
                        *evals += 1;
                        overshoot(m) <= os.bound
                    },
                    0.0,
                    1.0,
                    30,
                );
                beta = Some(lo);
                best.controller = Some(with(lo));
            } else {
                beta = Some(1.0);
            }
        }
    }
    beta
}

#[allow(clippy::too_many_arguments)]
fn outcome(
    g: &Plant,
    spec: &DesignSpec,
    cons: &[Constraint],
    cand: Option<Candidate>,
    status: DesignStatus,
    reason: Option<String>,
    evals: usize,
    t0: Instant,
    beta: Option<f64>,
) -> DesignOutcome {
    let analysed = cand
        .and_then(|c| c.analysed(g))
        .and_then(|c| Some((c.analysis.clone()?, c)));
    let Some((analysis, c)) = analysed else {
        let mut out =
            DesignOutcome::failed(cons, reason.as_deref().unwrap_or("no design"), evals, t0);
        out.status = status;
        return out;
    };
    let mut c = c;
    let (j, load, sp) = objective_by_simulation(c.controller(), g, &spec.objective);
    let mut ok = true;
    let mut worst = None;
    let reports = cons
        .iter()
        .map(|con| {
            let v = quantity_value(con.quantity, &analysis, sp.as_ref());
            let viol = con.violation(v);
            let satisfied = viol <= 1e-3;
            if !satisfied {
                ok = false;
                worst.get_or_insert(format!(
                    "{con} not met: {} = {}",
                    con.quantity.name(),
                    v.map_or("none".into(), |x| format!("{x:.6}"))
                ));
            }
            ConstraintReport {
                name: con.to_string(),
                bound: con.bound,
                value: v,
                satisfied,
                active: viol.abs() <= 1e-2,
            }
        })
        .collect();
    let r = c.design.f.len() - 1;
    let pid = if r <= 2 {
        let (kc, ti, td) = c.design.pid();
        Some(PidReport {
            kc,
            ti,
            td: if r == 2 { td } else { 0.0 },
            n: f64::INFINITY,
            b: 1.0,
            c: 1.0,
            form: PidForm::Ideal,
        })
    } else {
        None
    };
    let status = if status == DesignStatus::Converged && !ok {
        DesignStatus::Infeasible
    } else {
        status
    };
    let reason = reason.or(worst);
    DesignOutcome {
        status,
        reason,
        pid,
        objective: j,
        objective_optimiser: Some(c.objective),
        constraints: reports,
        analysis: Some(analysis),
        load,
        setpoint: sp,
        iterations: 0,
        evaluations: evals,
        solve_time_s: t0.elapsed().as_secs_f64(),
        details: MethodDetails::Robust {
            lambda: c.lambda,
            alpha: c.design.alpha(),
            prefilter_beta: beta,
        },
        controller: c.controller,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::problem::{Criterion, Disturbance, Objective};
    use num_complex::Complex64;

    /// The parallel PID the search screens with is the truncated controller itself: the same
    /// frequency response (a second evaluation of `(f0 + f1 s + f2 s^2)/(s (tf s + 1))`).
    #[test]
    fn parallel_pid_is_the_truncated_controller() {
        for (plant, r) in [
            ("exp(-s)/(s+1)", 1),
            ("exp(-s)/(s+1)", 2),
            ("exp(-0.4s)/(s-1)", 2),
        ] {
            let g = Plant::parse(plant).unwrap();
            let d = imc_design(&g, 0.8, r, None).unwrap();
            let tf = 0.08;
            let c = truncated_controller(&d, r, tf);
            let p = as_parallel_pid(&d.f, r, tf).unwrap();
            for w in [1e-3, 0.1, 1.0, 7.0, 300.0] {
                let s = Complex64::new(0.0, w);
                let want = c.feedback_tf().eval(s);
                let got = p.kp + p.ki / s + p.kd * s / (1.0 + p.tf * s);
                assert!(
                    (got - want).norm() <= 1e-12 * want.norm(),
                    "{plant} r={r} w={w}: {got} vs {want}"
                );
            }
        }
    }

    /// Screening PI and PID candidates with the fast evaluator gives the violations the
    /// analysis gives (to 1e-6), unstable candidates included, and so the same design.
    #[test]
    fn fast_screening_agrees_with_the_analysis() {
        let spec = DesignSpec::new(
            DesignStructure::Pid,
            Objective {
                criterion: Criterion::Iae,
                disturbance: Disturbance::Load,
            },
            vec![],
        );
        for plant in ["exp(-s)/(s+1)", "exp(-0.4s)/(s-1)", "exp(-s)/s"] {
            let g = Plant::parse(plant).unwrap();
            let fe = FastEval::new(&g).unwrap();
            let (pm, rho) = default_bounds(&g);
            let cons = [
                Constraint::parse(&format!("pm>={pm}")).unwrap(),
                Constraint::parse(&format!("rho>={rho}")).unwrap(),
                Constraint::parse("gm>=1.5").unwrap(),
            ];
            let mut compared = 0;
            for i in 0..24 {
                let lambda = g.delay * 0.1 * 50f64.powf(i as f64 / 23.0);
                for r in [1, 2] {
                    let a = evaluate(&g, &spec, &cons, r, lambda, None, false);
                    let b = evaluate(&g, &spec, &cons, r, lambda, Some(&fe), false);
                    assert_eq!(a.is_some(), b.is_some(), "{plant} r={r} lambda={lambda}");
                    if let (Some(a), Some(b)) = (a, b) {
                        assert!(
                            (a.violation - b.violation).abs() < 1e-6,
                            "{plant} r={r} lambda={lambda}: {} vs {}",
                            a.violation,
                            b.violation
                        );
                        if a.violation <= 0.0 {
                            assert_eq!(a.objective, b.objective);
                        }
                        compared += 1;
                    }
                }
            }
            assert!(compared >= 20, "{plant}: {compared}");
        }
    }

    /// The lambda search ranks by screening simulations: the lambda it finds is still the
    /// accurate optimum. Held against accurate simulations of its neighbours `lambda (1 +- d)`
    /// (d = 1e-3 .. 3e-2): none that is feasible beats it by more than 2e-5 relative, and the
    /// screening value it kept (`objective_optimiser`) is within 3e-4 of the accurate one.
    #[test]
    fn the_screened_search_finds_the_accurate_optimum() {
        let plants = [
            "exp(-s)/(s+1)",
            "exp(-5s)/(s+1)",
            "exp(-0.2s)/(s+1)^3",
            "exp(-0.4s)/(s-1)",
            "exp(-s)/s",
            "-3*exp(-0.1s)/((10s+1)*(s+1))",
            "exp(-10s)/(s+1)",
            "exp(-3s)/(s+1)^2",
            "exp(-2s)/(s^2+0.4s+1)",
            "exp(-s)/(s*(s+1))",
        ];
        let mut interior = 0;
        for plant in plants {
            let g = Plant::parse(plant).unwrap();
            let (pm, rho) = default_bounds(&g);
            let cons = [
                Constraint::parse(&format!("pm>={pm}")).unwrap(),
                Constraint::parse(&format!("rho>={rho}")).unwrap(),
            ];
            for (structure, r) in [(DesignStructure::Pi, 1), (DesignStructure::Pid, 2)] {
                let mut spec = DesignSpec::new(
                    structure,
                    Objective {
                        criterion: Criterion::Iae,
                        disturbance: Disturbance::Load,
                    },
                    vec![],
                );
                spec.method = crate::design::Method::Robust;
                let out = design_robust(&g, &spec).unwrap();
                assert_eq!(out.status, DesignStatus::Converged, "{plant} r={r}");
                let MethodDetails::Robust { lambda, .. } = out.details else {
                    panic!("{plant}: {:?}", out.details)
                };
                let j = out.objective.unwrap();
                let j_screen = out.objective_optimiser.unwrap();
                assert!(
                    (j - j_screen).abs() <= 3e-4 * j,
                    "{plant} r={r}: accurate {j}, screening {j_screen}"
                );
                let mut feasible_below = false;
                for d in [1e-3, 3e-3, 1e-2, 3e-2] {
                    for l in [lambda * (1.0 - d), lambda * (1.0 + d)] {
                        let Some(c) = evaluate(&g, &spec, &cons, r, l, None, false) else {
                            continue;
                        };
                        if c.violation > 0.0 {
                            continue;
                        }
                        feasible_below |= l < lambda;
                        assert!(
                            c.objective >= j * (1.0 - 2e-5),
                            "{plant} r={r}: lambda {l} gives {} below {j} at lambda* {lambda}",
                            c.objective
                        );
                    }
                }
                interior += usize::from(feasible_below);
            }
        }
        // not every optimum sits on a constraint: some are checked from both sides
        assert!(interior >= 3, "{interior} interior optima");
    }
}
