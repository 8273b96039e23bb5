//! Constrained designs against reference optima, dense grid searches, and the METHODS [V]
//! numbers; every returned constraint is re-checked by the analysis path.

use crate::close;
use loopstudio::analysis::{analyze_loop, ise_parseval, StepInput};
use loopstudio::controller::{Controller, Pid};
use loopstudio::design::optimal::{design_optimal, DesignSpec, DesignStatus, DesignStructure};
use loopstudio::design::problem::{Constraint, Criterion, Disturbance, Objective};
use loopstudio::model::Plant;
use loopstudio::{simulate, SimSettings};

fn spec(
    structure: DesignStructure,
    crit: Criterion,
    dist: Disturbance,
    cons: &[&str],
) -> DesignSpec {
    DesignSpec::new(
        structure,
        Objective {
            criterion: crit,
            disturbance: dist,
        },
        cons.iter().map(|c| Constraint::parse(c).unwrap()).collect(),
    )
}

/// Issue 3's reference: PID (N = 10) on e^{-s}/(s+1), min load ISE s.t. Ms <= 1.6. A careful
/// SciPy implementation reaches Kc 0.7925, Ti 0.8196, Td 0.4359 with exact ISE 0.59958.
#[test]
fn pid_min_load_ise_ms_1_6() {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let s = spec(
        DesignStructure::Pid,
        Criterion::Ise,
        Disturbance::Load,
        &["ms<=1.6"],
    );
    let out = design_optimal(&g, &s).unwrap();
    assert_eq!(out.status, DesignStatus::Converged, "{out:?}");
    let c = out.controller.clone().unwrap();
    let a = analyze_loop(&c, &g).unwrap();
    assert!(a.ms.unwrap() <= 1.6 * (1.0 + 1e-6), "Ms {}", a.ms.unwrap());
    let ise = ise_parseval(&c, &g, StepInput::Load).unwrap();
    assert!(ise <= 0.5996, "ISE {ise} {:?}", out.pid);
    assert!(out.constraints[0].active && out.constraints[0].satisfied);
    let p = out.pid.unwrap();
    assert!(
        close(p.kc, 0.7925, 0.02) && close(p.ti, 0.8196, 0.03) && close(p.td, 0.4359, 0.03),
        "{p:?}"
    );
}

/// On a small problem the optimum agrees with a dense grid search: PI on e^{-s}/(s+1),
/// load ISE, Ms <= 1.4.
#[test]
fn pi_optimum_matches_dense_grid() {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let s = spec(
        DesignStructure::Pi,
        Criterion::Ise,
        Disturbance::Load,
        &["ms<=1.4"],
    );
    let out = design_optimal(&g, &s).unwrap();
    assert_eq!(out.status, DesignStatus::Converged);
    let best_opt = ise_parseval(out.controller.as_ref().unwrap(), &g, StepInput::Load).unwrap();
    let mut best_grid = f64::INFINITY;
    for i in 0..30 {
        for j in 0..30 {
            let kc = 0.1 + 0.9 * i as f64 / 29.0;
            let ti = 0.3 + 2.2 * j as f64 / 29.0;
            let c = Controller::Pid(Pid::pi(kc, ti).unwrap());
            let Ok(a) = analyze_loop(&c, &g) else {
                continue;
            };
            if !a.closed_loop_stable || a.ms.unwrap() > 1.4 {
                continue;
            }
            best_grid = best_grid.min(ise_parseval(&c, &g, StepInput::Load).unwrap());
        }
    }
    assert!(
        best_opt <= best_grid * (1.0 + 1e-6),
        "optimiser {best_opt} vs grid {best_grid}"
    );
    assert!(best_opt > best_grid * 0.95);
}

use loopstudio::design::optimal::{design, Method};
use loopstudio::design::robust::truncated_controller;

fn robust(
    g: &str,
    structure: DesignStructure,
    cons: &[&str],
) -> loopstudio::design::optimal::DesignOutcome {
    let mut s = spec(structure, Criterion::Iae, Disturbance::Load, cons);
    s.method = Method::Robust;
    design(&Plant::parse(g).unwrap(), &s).unwrap()
}

/// METHODS 16.3 [V] (T31): optimal robust designs, lambda* and gains within 5 %, IAE within 2 %.
#[test]
fn robust_designs_of_methods_16_3() {
    // (plant, r, lambda*, Kc, Ti, Td, IAE)
    let rows: &[(&str, DesignStructure, f64, f64, f64, f64, f64)] = &[
        (
            "exp(-s)/(s+1)",
            DesignStructure::Pi,
            0.587,
            0.829,
            1.315,
            0.0,
            1.593,
        ),
        (
            "exp(-s)/(s+1)",
            DesignStructure::Pid,
            0.230,
            1.144,
            1.407,
            0.310,
            1.230,
        ),
        (
            "exp(-s)/(10s+1)",
            DesignStructure::Pid,
            0.234,
            8.429,
            10.405,
            0.392,
            1.208,
        ),
        (
            "exp(-s)/s",
            DesignStructure::Pid,
            1.093,
            0.916,
            3.553,
            0.332,
            3.880,
        ),
        (
            "exp(-0.4s)/(s-1)",
            DesignStructure::Pi,
            1.141,
            1.890,
            5.968,
            0.0,
            3.158,
        ),
        (
            "exp(-0.4s)/(s-1)",
            DesignStructure::Pid,
            0.545,
            2.540,
            2.719,
            0.151,
            1.070,
        ),
        (
            "exp(-0.5s)/((2s-1)(0.5s+1))",
            DesignStructure::Pid,
            0.528,
            3.428,
            3.775,
            0.506,
            1.115,
        ),
    ];
    for &(g, st, lam, kc, ti, td, iae) in rows {
        let out = robust(g, st, &[]);
        assert_eq!(out.status, DesignStatus::Converged, "{g}: {:?}", out.reason);
        let p = out.pid.clone().unwrap();
        let l = out.details.lambda().unwrap();
        assert!(close(l, lam, 0.05), "{g} {st:?}: lambda {l} vs {lam}");
        assert!(
            close(p.kc, kc, 0.05) && close(p.ti, ti, 0.05),
            "{g} {st:?}: {p:?}"
        );
        if td > 0.0 {
            assert!(close(p.td, td, 0.05), "{g} {st:?}: Td {}", p.td);
        }
        // METHODS integrates the IAE to T_end = max(40, 30 (lambda + theta)); our simulation runs
        // to settling. The two agree except for the lag-dominant plant, whose slow tail beyond 40 s
        // is cut off in the METHODS figure: compare it on the METHODS horizon.
        let c = out.controller.clone().unwrap();
        let t_end = (40f64).max(30.0 * (l + Plant::parse(g).unwrap().delay));
        let truncated = simulate(
            &c,
            &Plant::parse(g).unwrap(),
            StepInput::Load,
            &SimSettings {
                horizon: Some(t_end),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(
            close(truncated.iae.unwrap(), iae, 0.02),
            "{g} {st:?}: IAE to {t_end} {:?} vs {iae}",
            truncated.iae
        );
        assert!(
            out.objective.unwrap() >= truncated.iae.unwrap() * (1.0 - 1e-4),
            "{g} {st:?}: {:?} vs {:?}",
            out.objective,
            truncated.iae
        );
        // every constraint confirmed by the analysis path, rho active at the optimum
        assert!(out.constraints.iter().all(|c| c.satisfied));
        assert!(out
            .constraints
            .iter()
            .any(|c| c.name.starts_with("rho") && c.active));
    }
}

/// METHODS 16.3: "PID beats PI", and the infeasible cases are reported as such.
#[test]
fn robust_observations_and_infeasible_cases() {
    let pi = robust("exp(-s)/(s+1)", DesignStructure::Pi, &[]);
    let pid = robust("exp(-s)/(s+1)", DesignStructure::Pid, &[]);
    assert!(pid.objective.unwrap() < pi.objective.unwrap());
    for (g, st) in [
        ("exp(-0.4s)/(s-1)", DesignStructure::HighOrder(3)),
        ("exp(-0.5s)/((2s-1)(0.5s+1))", DesignStructure::Pi),
        ("exp(-0.5s)/((2s-1)(0.5s+1))", DesignStructure::HighOrder(3)),
    ] {
        let out = robust(g, st, &[]);
        assert_eq!(
            out.status,
            DesignStatus::Infeasible,
            "{g} {st:?}: {:?}",
            out.pid
        );
        assert!(out.reason.is_some());
    }
}

/// METHODS 15.3 [V] (T30): the 4th-order truncation on e^{-s}/(s+1) (lambda 0.5, Tf 0.05) has
/// good conventional margins (PM 58.0 deg, first-crossing GM 2.364) but rho = 0.067 near
/// w = 25.5; the 5th order (lambda 0.6, Tf 0.06) is closed-loop unstable.
#[test]
fn high_order_controllers_defeat_gm_and_pm_but_not_rho() {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let d = loopstudio::design::imc::design(&g, 0.5, 4, None).unwrap();
    let c = truncated_controller(&d, 4, 0.05);
    let a = analyze_loop(&c, &g).unwrap();
    assert!(a.closed_loop_stable);
    assert!(
        (a.phase_margin_deg.unwrap() - 58.0).abs() < 0.2,
        "{:?}",
        a.phase_margin_deg
    );
    assert!(
        close(a.gain_margin_first_crossing.unwrap(), 2.364, 2e-3),
        "{:?}",
        a.gain_margin_first_crossing
    );
    assert!(
        close(a.robustness_index, 0.067, 0.03) && close(a.robustness_index_frequency, 25.5, 0.02),
        "{} at {}",
        a.robustness_index,
        a.robustness_index_frequency
    );
    let d5 = loopstudio::design::imc::design(&g, 0.6, 5, None).unwrap();
    let c5 = truncated_controller(&d5, 5, 0.06);
    assert!(!analyze_loop(&c5, &g).unwrap().closed_loop_stable);
    // the rho constraint of the robust design rejects the 4th order at this lambda
    let out = robust("exp(-s)/(s+1)", DesignStructure::HighOrder(4), &[]);
    assert_eq!(out.status, DesignStatus::Converged, "{:?}", out.reason);
    let lambda = out.details.lambda().unwrap();
    assert!(
        lambda > 0.5,
        "the robust design moves lambda from 0.5 to {lambda}"
    );
    let a = out.analysis.unwrap();
    assert!(a.closed_loop_stable);
    assert!(
        a.robustness_index >= 0.5 - 1e-6,
        "rho {}",
        a.robustness_index
    );
}

/// METHODS 16.4 [V] (T32): the set-point prefilter on the r = 2 design of e^{-0.4s}/(s-1):
/// beta = 0.245 gives 5 % overshoot (151 % without it), the load response is unchanged.
#[test]
fn setpoint_prefilter_for_low_overshoot() {
    let plain = robust("exp(-0.4s)/(s-1)", DesignStructure::Pid, &[]);
    let adj = robust(
        "exp(-0.4s)/(s-1)",
        DesignStructure::Pid,
        &["overshoot<=0.05"],
    );
    let os0 = plain.setpoint.as_ref().unwrap().overshoot.unwrap();
    assert!(close(os0, 1.51, 0.02), "overshoot without filter {os0}");
    let beta = adj.details.prefilter_beta().unwrap();
    assert!(close(beta, 0.245, 0.04), "beta {beta}");
    let sp = adj.setpoint.as_ref().unwrap();
    assert!(sp.overshoot.unwrap() <= 0.05 + 1e-6);
    assert!(
        close(sp.rise_time_90.unwrap(), 1.15, 0.05),
        "t90 {:?}",
        sp.rise_time_90
    );
    assert!(close(
        adj.load.as_ref().unwrap().iae.unwrap(),
        plain.load.as_ref().unwrap().iae.unwrap(),
        1e-9
    ));
}

/// METHODS 13.2 [V] (T24): weighted ISE + maximum gain margin on e^{-0.4s}/(s-1): Ti 1.473,
/// Td 0.1945, Kc 2.253 (the geometric mean of (1.3569, 3.7408)), GM_lo = GM_hi = 1.660.
/// METHODS quotes J = 2.778; our simulation and Parseval integral (two independent paths, see
/// sim_reference) give 2.7433 for the quoted controller, and the optimum found is below it.
#[test]
fn wise_pid_on_unstable_fopdt() {
    let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
    let mut s = spec(
        DesignStructure::Pid,
        Criterion::Ise,
        Disturbance::Both { load_weight: 1.0 },
        &[],
    );
    s.method = Method::WisePid;
    let out = design(&g, &s).unwrap();
    assert_eq!(out.status, DesignStatus::Converged);
    let p = out.pid.clone().unwrap();
    assert!(
        close(p.ti, 1.473, 0.05) && close(p.td, 0.1945, 0.05) && close(p.kc, 2.253, 0.05),
        "{p:?}"
    );
    let a = out.analysis.unwrap();
    assert!(close(
        a.gain_margin_upper.unwrap(),
        a.gain_margin_lower.unwrap(),
        1e-3
    ));
    assert!(close(a.gain_margin_upper.unwrap(), 1.660, 0.01));
    let j = out.objective.unwrap();
    assert!(j <= 2.7433 && j > 2.70, "J {j}");
    // the quoted controller's J by simulation (load ISE + set-point ISE)
    let c = Controller::parse("pid:kc=2.253,ti=1.473,td=0.1945,n=10,c=0").unwrap();
    let jq = ise_parseval(&c, &g, StepInput::Load).unwrap()
        + ise_parseval(&c, &g, StepInput::Setpoint).unwrap();
    assert!(close(jq, 2.7433, 1e-3), "{jq}");
}

/// Issue 3: an unstable FOPDT whose delay is too long for any PID is infeasible, with a reason.
#[test]
fn unstabilisable_plant_is_infeasible_not_a_panic() {
    let g = Plant::parse("exp(-2s)/(s-1)").unwrap();
    let s = spec(
        DesignStructure::Pid,
        Criterion::Ise,
        Disturbance::Load,
        &["gm>=1.2"],
    );
    let out = design_optimal(&g, &s).unwrap();
    assert_eq!(out.status, DesignStatus::Infeasible);
    assert!(out.reason.is_some());
    // Ms <= 1.05 and PM >= 80 on a stable plant look hard but are met by a low-gain PI (no
    // gain crossover at all: the phase margin is absent, which satisfies a lower bound)
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let s = spec(
        DesignStructure::Pi,
        Criterion::Ise,
        Disturbance::Load,
        &["ms<=1.05", "pm>=80"],
    );
    let out = design_optimal(&g, &s).unwrap();
    assert_eq!(out.status, DesignStatus::Converged, "{:?}", out.reason);
    assert!(
        out.constraints.iter().all(|c| c.satisfied),
        "{:?}",
        out.constraints
    );
    let a = out.analysis.unwrap();
    assert!(
        a.closed_loop_stable && a.ms.unwrap() <= 1.05 * (1.0 + 1e-6),
        "{:?}",
        a.ms
    );
    assert!(
        a.phase_margin_deg.is_none_or(|pm| pm >= 80.0 - 1e-6),
        "{:?}",
        a.phase_margin_deg
    );
    // a constraint set that cannot be met: an unstable plant needs a gain above 1/K, and with
    // the delay no PID reaches Ms <= 1.3 (the studio's failing case)
    let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
    let s = spec(
        DesignStructure::Pid,
        Criterion::Ise,
        Disturbance::Load,
        &["ms<=1.3"],
    );
    let out = design_optimal(&g, &s).unwrap();
    assert_eq!(out.status, DesignStatus::Infeasible, "{:?}", out.reason);
    let reason = out.reason.unwrap();
    assert!(reason.contains("not met"), "{reason}");
    assert_eq!(out.constraints.len(), 1);
    assert!(!out.constraints[0].satisfied, "{:?}", out.constraints);
    assert!(
        out.constraints[0].value.unwrap() > 1.3,
        "{:?}",
        out.constraints
    );
}
