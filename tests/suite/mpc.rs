//! Predictive control (METHODS 19): the Cutler-Ramaker DMC number of issue 11, DMC
//! trajectories against an independent implementation written here from the definitions
//! (dense least squares; active-set enumeration with constraints), the pass criteria of
//! METHODS 19.4 on the tank and the CSTR, and the Python peer's speed case.

use loopstudio::controller::sampled::Control;
use loopstudio::model::Plant;
use loopstudio::mpc::control::Linearisation;
use loopstudio::mpc::tracking::{Formulation, PeerLoop};
use loopstudio::mpc::{Mpc, MpcSettings, ObserverKind, Qdmc};
use loopstudio::process::{Cstr, LevelTank, LinearProcess, Process};
use loopstudio::sim::engine::{LoopSettings, Scenario, Schedule, Trace};
use loopstudio::simulate_loop;
use nalgebra::{DMatrix, DVector};
use std::sync::Arc;

/// `a_i = y(i Ts)` of `exp(-s)/(s+1)` at `Ts = 0.5`, by hand.
fn fopdt_coefficients(nm: usize) -> Vec<f64> {
    (1..=nm)
        .map(|i| {
            let t = 0.5 * i as f64 - 1.0;
            if t > 0.0 {
                1.0 - (-t).exp()
            } else {
                0.0
            }
        })
        .collect()
}

fn dyn_matrix(a: &[f64], p: usize, m: usize) -> DMatrix<f64> {
    DMatrix::from_fn(p, m, |i, j| {
        if i >= j {
            a[(i - j).min(a.len() - 1)]
        } else {
            0.0
        }
    })
}

/// Minimise |Y_free + S dU - r|^2 + lambda |dU|^2 as the least-squares problem
/// `[S; sqrt(lambda) I] dU ~ [r - Y_free; 0]` (SVD).
fn least_squares_moves(s: &DMatrix<f64>, e: &DVector<f64>, lambda: f64) -> DVector<f64> {
    let (p, m) = s.shape();
    let mut big = DMatrix::<f64>::zeros(p + m, m);
    big.view_mut((0, 0), (p, m)).copy_from(s);
    for j in 0..m {
        big[(p + j, j)] = lambda.sqrt();
    }
    let mut rhs = DVector::<f64>::zeros(p + m);
    rhs.rows_mut(0, p).copy_from(e);
    big.svd(true, true).solve(&rhs, 1e-14).unwrap()
}

/// The QP `min 1/2 x'Hx + g'x, G x <= h` by enumerating every active set: the feasible
/// equality-constrained minimiser of least cost.
fn active_set_enumeration(
    h: &DMatrix<f64>,
    g: &DVector<f64>,
    gm: &DMatrix<f64>,
    hv: &DVector<f64>,
) -> DVector<f64> {
    let (nc, n) = gm.shape();
    let mut best: Option<(f64, DVector<f64>)> = None;
    for mask in 0u32..(1 << nc) {
        let act: Vec<usize> = (0..nc).filter(|i| mask & (1 << i) != 0).collect();
        if act.len() > n {
            continue;
        }
        let k = n + act.len();
        let mut kkt = DMatrix::<f64>::zeros(k, k);
        kkt.view_mut((0, 0), (n, n)).copy_from(h);
        let mut rhs = DVector::<f64>::zeros(k);
        rhs.rows_mut(0, n).copy_from(&-g);
        for (r, &i) in act.iter().enumerate() {
            for j in 0..n {
                kkt[(n + r, j)] = gm[(i, j)];
                kkt[(j, n + r)] = gm[(i, j)];
            }
            rhs[n + r] = hv[i];
        }
        let Some(sol) = kkt.lu().solve(&rhs) else {
            continue;
        };
        let x = sol.rows(0, n).into_owned();
        if (gm * &x - hv).max() > 1e-10 {
            continue;
        }
        let cost = 0.5 * x.dot(&(h * &x)) + g.dot(&x);
        if best.as_ref().is_none_or(|(c, _)| cost < *c) {
            best = Some((cost, x));
        }
    }
    best.expect("a feasible active set").1
}

/// The DMC loop of `exp(-s)/(s+1)` from the definitions: the exact sampled plant
/// `y+ = e^{-Ts} y + (1 - e^{-Ts}) u_{k-2}`, Cutler-Ramaker prediction with the output bias,
/// moves from `solve(S, r - Y_free, u_prev)`.
fn reference_dmc_loop(
    p: usize,
    m: usize,
    steps: usize,
    solve: impl Fn(&DMatrix<f64>, &DVector<f64>, f64) -> DVector<f64>,
) -> Vec<f64> {
    let a = fopdt_coefficients(40);
    let s = dyn_matrix(&a, p, m);
    let alpha = (-0.5f64).exp();
    let (mut y, mut u_prev) = (0.0, 0.0);
    let mut us: Vec<f64> = Vec::new();
    let mut moves: Vec<f64> = Vec::new(); // du_{k-1}, du_{k-2}, ...
    for k in 0..steps {
        let pred = |i: usize| -> f64 {
            moves
                .iter()
                .enumerate()
                .map(|(j, du)| a[(i + j).min(a.len() - 1)] * du)
                .sum()
        };
        let d = y - pred(0);
        let e = DVector::from_fn(p, |i, _| 1.0 - (pred(i + 1) + d));
        let du = solve(&s, &e, u_prev)[0];
        let u = u_prev + du;
        us.push(u);
        moves.insert(0, du);
        let u_seen = if k >= 2 { us[k - 2] } else { 0.0 };
        y = alpha * y + (1.0 - alpha) * u_seen;
        u_prev = u;
    }
    us
}

fn run_plant(c: &mut dyn Control, steps: usize) -> Trace {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let sc = Scenario {
        setpoint: Schedule::constant(1.0),
        duration: 0.5 * (steps - 1) as f64,
        ..Default::default()
    };
    let ls = LoopSettings {
        ts: 0.5,
        dt: 0.5,
        ..Default::default()
    };
    simulate_loop(&LinearProcess::new(&g).unwrap(), c, &sc, &ls).unwrap()
}

#[test]
fn dmc_first_move_is_the_cutler_ramaker_number() {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let mut c = Mpc::dmc(&g, 40, MpcSettings::new(0.5, 10, 3, 0.1)).unwrap();
    c.reset(0.0);
    let u = c.step(0.0, 1.0, 0.0).u;
    assert!((u - 1.56355).abs() < 5e-6, "first move {u}");
    // independently: the first row of (S'S + lambda I)^{-1} S' applied to r = 1
    let s = dyn_matrix(&fopdt_coefficients(40), 10, 3);
    let du = least_squares_moves(&s, &DVector::from_element(10, 1.0), 0.1);
    assert!((u - du[0]).abs() < 1e-10, "{u} vs {}", du[0]);
    let k = c.unconstrained_gain_first_row().unwrap();
    assert!((k.iter().sum::<f64>() - du[0]).abs() < 1e-10);
}

#[test]
fn unconstrained_dmc_loop_matches_the_least_squares_reference() {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let mut c = Mpc::dmc(&g, 40, MpcSettings::new(0.5, 10, 3, 0.1)).unwrap();
    let tr = run_plant(&mut c, 40);
    let reference = reference_dmc_loop(10, 3, 40, |s, e, _| least_squares_moves(s, e, 0.1));
    for k in 0..40 {
        assert!(
            (tr.u[k] - reference[k]).abs() < 1e-8,
            "k = {k}: {} vs {}",
            tr.u[k],
            reference[k]
        );
    }
    assert!((tr.y[39] - 1.0).abs() < 1e-3, "offset-free: {}", tr.y[39]);
    // the state-space model with the output-bias observer is the same law (Nm covers settling)
    let mut ss =
        Mpc::state_space(&g, ObserverKind::Dmc, MpcSettings::new(0.5, 10, 3, 0.1)).unwrap();
    let tr2 = run_plant(&mut ss, 40);
    for k in 0..40 {
        assert!(
            (tr2.u[k] - reference[k]).abs() < 1e-6,
            "k = {k}: {} vs {}",
            tr2.u[k],
            reference[k]
        );
    }
}

#[test]
fn constrained_dmc_loop_matches_active_set_enumeration() {
    let (p, m, lambda, umax, dumax) = (8, 3, 0.1, 1.2, 0.4);
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let mut s = MpcSettings::new(0.5, p, m, lambda);
    s.u_max = umax;
    s.du_max = dumax;
    s.qp.tol = 1e-11;
    let mut c = Mpc::dmc(&g, 40, s).unwrap();
    let tr = run_plant(&mut c, 30);
    let reference = reference_dmc_loop(p, m, 30, |sm, e, u_prev| {
        let h = (sm.transpose() * sm + DMatrix::<f64>::identity(m, m) * lambda) * 2.0;
        let gv = -(sm.transpose() * e) * 2.0;
        // u_prev + T dU <= umax; dU <= dumax; -dU <= dumax
        let mut gm = DMatrix::<f64>::zeros(3 * m, m);
        let mut hv = DVector::<f64>::zeros(3 * m);
        for i in 0..m {
            for j in 0..=i {
                gm[(i, j)] = 1.0;
            }
            hv[i] = umax - u_prev;
            gm[(m + i, i)] = 1.0;
            hv[m + i] = dumax;
            gm[(2 * m + i, i)] = -1.0;
            hv[2 * m + i] = dumax;
        }
        active_set_enumeration(&h, &gv, &gm, &hv)
    });
    let mut bound = 0;
    for k in 0..30 {
        assert!(
            (tr.u[k] - reference[k]).abs() < 1e-6,
            "k = {k}: {} vs {}",
            tr.u[k],
            reference[k]
        );
        let du = tr.u[k] - if k == 0 { 0.0 } else { tr.u[k - 1] };
        assert!(tr.u[k] <= umax + 1e-8 && du.abs() <= dumax + 1e-8);
        bound += usize::from((du.abs() - dumax).abs() < 1e-6 || (tr.u[k] - umax).abs() < 1e-6);
    }
    assert!(
        bound >= 3,
        "the limits must bind in this case ({bound} samples)"
    );
    assert_eq!(c.qp_stats().fallbacks, 0);
}

#[test]
fn infeasible_hard_limits_fall_back_each_sample_and_the_loop_goes_on() {
    // u starts at 0 below u_min = 1 with |du| <= 0.1: the first samples have no feasible move
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let mut s = MpcSettings::new(0.5, 10, 3, 0.1);
    s.u_min = 1.0;
    s.u_max = 2.0;
    s.du_max = 0.1;
    let mut c = Mpc::dmc(&g, 40, s).unwrap();
    let tr = run_plant(&mut c, 30);
    assert!(tr.fallbacks >= 9, "{} fallbacks", tr.fallbacks);
    for k in 0..10 {
        assert!(
            (tr.u[k] - 0.1 * (k + 1) as f64).abs() < 1e-9,
            "k = {k}: {}",
            tr.u[k]
        );
    }
    assert!(
        c.records()[0].status.contains("Infeasible"),
        "{}",
        c.records()[0].status
    );
    assert!(tr.u[29] >= 1.0 - 1e-8 && tr.u.len() == 30);
}

#[test]
fn peer_cstr_case_closed_loop_cost_in_both_formulations() {
    let mut runs = Vec::new();
    let tight = loopstudio::numeric::qp::QpOptions {
        max_iter: 100,
        tol: 1e-10,
        refine: true,
        equilibrate: true,
        ..Default::default()
    };
    let cases = [
        (
            Formulation::Condensed,
            loopstudio::mpc::tracking::speed_options(),
        ),
        (
            Formulation::Sparse,
            loopstudio::mpc::tracking::speed_options(),
        ),
        (Formulation::Condensed, tight.clone()),
        (Formulation::Sparse, tight),
    ];
    for (form, opts) in cases {
        let mut l = PeerLoop::with(form, opts).unwrap();
        let mut u = Vec::with_capacity(1000);
        for _ in 0..1000 {
            u.push(l.step().unwrap());
        }
        assert_eq!(l.fallbacks, 0);
        // the peer: 68.27182570 (Clarabel), 68.27183604 (OSQP)
        assert!(
            (l.cost - 68.2718257).abs() < 1e-4 * 68.2718257,
            "{form:?}: cost {}",
            l.cost
        );
        runs.push(u);
    }
    let dmax = runs[2]
        .iter()
        .zip(&runs[3])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // two interior-point solutions of the same QPs at a tight tolerance (at Clarabel's default
    // 1e-8 the closed loops differ by up to 5e-4 in u, the peer's OSQP and Clarabel by 2.8e-4)
    assert!(dmax < 1e-4, "condensed vs sparse: {dmax}");
}

/// IAE of `r - y` over samples `from..to`.
fn iae(tr: &Trace, from: usize, to: usize, ts: f64) -> f64 {
    (from..to.min(tr.y.len()))
        .map(|k| (tr.r[k] - tr.y[k]).abs() * ts)
        .sum()
}

#[test]
fn tank_receding_horizon_with_the_dmc_observer_methods_19_4() {
    let tank = LevelTank::default();
    let p: Arc<dyn Process> = Arc::new(tank.clone());
    let mut s = MpcSettings::new(0.1, 60, 4, 0.05);
    s.u_min = 0.0;
    s.u_max = 3.0;
    s.du_max = 0.5;
    let sc = Scenario {
        setpoint: Schedule {
            steps: vec![(0.0, 3.0), (25.0, 1.0)],
            ramps: vec![],
            initial: 1.0,
        },
        load: Schedule::step(50.0, 0.2, 0.0),
        duration: 75.0,
        ..Default::default()
    };
    let ls = LoopSettings {
        ts: 0.1,
        dt: 0.01,
        x0: Some(vec![1.0]),
        u0: 1.0,
        force_rk4: false,
        ..Default::default()
    };
    let mut out = Vec::new();
    for lin in [Linearisation::Successive, Linearisation::Fixed] {
        let mut c = Mpc::for_process(
            p.clone(),
            &[1.0],
            1.0,
            lin,
            ObserverKind::Dmc,
            s.clone(),
            10,
        )
        .unwrap();
        let tr = simulate_loop(&tank, &mut c, &sc, &ls).unwrap();
        assert!(!tr.diverged);
        for k in 0..tr.u.len() {
            let du = tr.u[k] - if k == 0 { 1.0 } else { tr.u[k - 1] };
            assert!(
                tr.u[k] >= -1e-8 && tr.u[k] <= 3.0 + 1e-8 && du.abs() <= 0.5 + 1e-8,
                "{lin:?} k = {k}"
            );
        }
        // offset-free at the end of each phase (up, down, load)
        for end in [249, 499, 750] {
            assert!(
                (tr.r[end] - tr.y[end]).abs() < 5e-3,
                "{lin:?} t = {}: y = {}",
                tr.t[end],
                tr.y[end]
            );
        }
        out.push(iae(&tr, 250, 500, 0.1));
    }
    assert!(
        out[0] < out[1],
        "down-step IAE: successive {} vs fixed {}",
        out[0],
        out[1]
    );
}

fn cstr_run(observer: ObserverKind) -> Trace {
    let cstr = Cstr::set_a();
    let (x1, u0) = cstr.equilibrium(2.7517);
    let p: Arc<dyn Process> = Arc::new(cstr.clone());
    let mut s = MpcSettings::new(0.1, 40, 4, 0.05);
    s.u_min = -1.0;
    s.u_max = 1.0;
    s.du_max = 0.2;
    let x0 = [x1, 2.7517];
    let mut c = Qdmc::new(p, &x0, u0, observer, s, 5).unwrap();
    let sc = Scenario {
        setpoint: Schedule {
            steps: vec![(2.0, 3.3), (22.0, 2.2)],
            ramps: vec![],
            initial: 2.7517,
        },
        noise_std: 0.005,
        seed: 7,
        duration: 42.0,
        ..Default::default()
    };
    // the reactor starts 0.01 hotter than the controller's model believes: an unknown initial
    // state, which only a state estimate corrects on an open-loop unstable process
    let plant_x0 = vec![x1, 2.7517 + 0.01];
    let ls = LoopSettings {
        ts: 0.1,
        dt: 0.005,
        x0: Some(plant_x0),
        u0,
        force_rk4: false,
        ..Default::default()
    };
    simulate_loop(&cstr, &mut c, &sc, &ls).unwrap()
}

#[test]
fn cstr_qdmc_with_state_estimation_methods_19_4() {
    let kal = ObserverKind::Kalman {
        qx: 1e-6,
        qd: 1e-2,
        rv: 0.005f64.powi(2),
        disturbance: loopstudio::mpc::DisturbanceModel::Output,
    };
    let tr = cstr_run(kal);
    assert!(!tr.diverged);
    for k in 0..tr.u.len() {
        let du = tr.u[k] - if k == 0 { tr.u[0] } else { tr.u[k - 1] };
        assert!(
            tr.u[k].abs() <= 1.0 + 1e-8 && du.abs() <= 0.2 + 1e-8,
            "k = {k}"
        );
    }
    // offset-free: the mean error over the last 5 time units of each phase
    for (from, to, r) in [(170, 220, 3.3), (370, 420, 2.2)] {
        let mean: f64 = (from..to).map(|k| tr.y[k]).sum::<f64>() / (to - from) as f64;
        assert!((mean - r).abs() < 5e-3, "mean y {mean} vs r {r}");
    }
    // the pure DMC observer (K_x = 0, K_d = 1) on the unstable reactor
    let bad = cstr_run(ObserverKind::Dmc);
    // here (an exact model, the initial state off by 0.01) it does not diverge: it fails the
    // criteria, the temperature running away from the model's belief to 0.35 above the set
    // point of the first step (saturation then drags model and reactor together again)
    let peak = |t: &Trace| (20..220).map(|k| t.y[k] - 3.3).fold(f64::MIN, f64::max);
    let (i_good, i_bad) = (iae(&tr, 0, 421, 0.1), iae(&bad, 0, 421, 0.1));
    assert!(
        peak(&tr) < 0.05,
        "QDMC with the Kalman filter: overshoot {}",
        peak(&tr)
    );
    assert!(
        bad.diverged || (peak(&bad) > 0.2 && i_bad > 1.5 * i_good),
        "DMC observer: overshoot {}, IAE {i_bad} vs {i_good}",
        peak(&bad)
    );
}

fn cli(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_loopstudio"))
        .args(args)
        .output()
        .expect("binary runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

const DMC_CASE: [&str; 14] = [
    "mpc",
    "--plant",
    "exp(-s)/(s+1)",
    "--ts",
    "0.5",
    "--prediction-horizon",
    "10",
    "--control-horizon",
    "3",
    "--model",
    "step:40",
    "--move-weight",
    "0.1",
    "--json",
];

#[test]
fn cli_mpc_json_contract_and_sample_conventions() {
    let mut args = DMC_CASE.to_vec();
    args.extend(["--steps", "30"]);
    let (code, out, err) = cli(&args);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(
        (v["first_move"].as_f64().unwrap() - 1.56355).abs() < 5e-6,
        "{}",
        v["first_move"]
    );
    for k in ["t", "y", "u", "du"] {
        assert_eq!(v[k].as_array().unwrap().len(), 30, "{k}");
    }
    let (y, u, du) = (&v["y"], &v["u"], &v["du"]);
    // y[0] is measured before the first move; u[k] = u[k-1] + du[k]
    assert_eq!(y[0].as_f64(), Some(0.0));
    assert_eq!(u[0].as_f64(), du[0].as_f64());
    for k in 1..30 {
        let d = u[k].as_f64().unwrap() - u[k - 1].as_f64().unwrap();
        assert!((d - du[k].as_f64().unwrap()).abs() < 1e-12);
    }
    let cost: f64 = (0..30)
        .map(|k| (1.0 - y[k].as_f64().unwrap()).powi(2) + 0.1 * du[k].as_f64().unwrap().powi(2))
        .sum();
    assert!((v["cost"].as_f64().unwrap() - cost).abs() < 1e-9);
    let row = v["unconstrained_gain_first_row"].as_array().unwrap();
    assert_eq!(row.len(), 10);
    let q = &v["qp"];
    assert_eq!(q["solves"].as_u64(), Some(30));
    assert_eq!(q["fallbacks"].as_u64(), Some(0));
    assert!(
        q["mean_solve_us"].as_f64().unwrap() > 0.0 && q["statuses"]["Solved"].as_u64().is_some()
    );
    assert_eq!(v["constraint_violations"].as_u64(), Some(0));
    // limits that bind: no unconstrained gain; the CSV has the same samples
    let csv = std::env::temp_dir().join(format!("loopstudio-mpc-{}.csv", std::process::id()));
    let mut args = DMC_CASE.to_vec();
    let path = csv.to_str().unwrap();
    args.extend([
        "--steps", "20", "--du-max", "0.5", "--u-max", "1.2", "--csv", path,
    ]);
    let (code, out, err) = cli(&args);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["unconstrained_gain_first_row"].is_null());
    assert!((v["first_move"].as_f64().unwrap() - 0.5).abs() < 1e-7);
    let text = std::fs::read_to_string(&csv).unwrap();
    let _ = std::fs::remove_file(&csv);
    assert_eq!(text.lines().next(), Some("t,r,y,u,du"));
    assert_eq!(text.lines().count(), 21);
}

#[test]
fn cli_mpc_on_processes() {
    // the tank from h = 1 to 2 by successive linearisation (QDMC) and by a fixed model
    for lin in ["successive", "fixed"] {
        let (code, out, err) = cli(&[
            "mpc",
            "--process",
            "tank",
            "--at",
            "1",
            "--ts",
            "0.1",
            "--prediction-horizon",
            "40",
            "--control-horizon",
            "3",
            "--u-min",
            "0",
            "--u-max",
            "3",
            "--du-max",
            "0.5",
            "--setpoint",
            "2",
            "--linearisation",
            lin,
            "--steps",
            "300",
            "--json",
        ]);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        let y = v["y"].as_array().unwrap();
        assert!(
            (y[299].as_f64().unwrap() - 2.0).abs() < 1e-2,
            "{lin}: {}",
            y[299]
        );
        assert_eq!(v["constraint_violations"].as_u64(), Some(0));
        assert!((v["operating_point"]["u"].as_f64().unwrap() - 1.0).abs() < 1e-9);
    }
}

#[test]
fn cli_mpc_bad_input_is_a_clear_error() {
    let base = [
        "mpc",
        "--plant",
        "exp(-s)/(s+1)",
        "--ts",
        "0.5",
        "--steps",
        "5",
    ];
    let ph = "--prediction-horizon 5 --control-horizon 2";
    for (extra, needle) in [
        (
            "--prediction-horizon 0 --control-horizon 1".to_string(),
            "prediction_horizon",
        ),
        (
            "--prediction-horizon 5 --control-horizon 0".to_string(),
            "control_horizon",
        ),
        (
            "--prediction-horizon 3 --control-horizon 4".to_string(),
            "control_horizon",
        ),
        (format!("{ph} --move-weight 0"), "move_weight"),
        (format!("{ph} --move-weight -1"), "move_weight"),
        (format!("{ph} --u-max NaN"), "--u-max"),
        (format!("{ph} --model step:0"), "NM"),
        (format!("{ph} --observer kalman:rv=-1"), "rv"),
        (
            format!("{ph} --observer kalman --model step:40"),
            "step-response",
        ),
    ] {
        let mut args = base.to_vec();
        args.extend(extra.split_whitespace());
        let (code, _, err) = cli(&args);
        assert_eq!(code, 2, "{args:?}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // infeasible hard limits are an outcome: the loop runs, every fallback counted
    let mut args = DMC_CASE.to_vec();
    args.extend([
        "--u-min", "1", "--u-max", "2", "--du-max", "0.1", "--steps", "20",
    ]);
    let (code, out, err) = cli(&args);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["qp"]["fallbacks"].as_u64().unwrap() >= 9);
    assert!(v["qp"]["statuses"]
        .as_object()
        .unwrap()
        .keys()
        .any(|k| k.contains("Infeasible")));
}

#[test]
fn soft_output_limit_holds_the_prediction_below_it() {
    // set point 1 above the soft limit 0.8: the slack is dear, so y settles at the limit
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let mut s = MpcSettings::new(0.5, 10, 3, 0.1);
    s.y_max = 0.8;
    let mut c = Mpc::dmc(&g, 40, s).unwrap();
    let tr = run_plant(&mut c, 60);
    let peak = tr.y.iter().copied().fold(f64::MIN, f64::max);
    assert!((tr.y[59] - 0.8).abs() < 1e-3, "final y {}", tr.y[59]);
    assert!(peak < 0.8 + 1e-2, "peak {peak}");
    assert_eq!(c.qp_stats().fallbacks, 0);
    // without the limit the loop reaches the set point
    let mut free = Mpc::dmc(&g, 40, MpcSettings::new(0.5, 10, 3, 0.1)).unwrap();
    assert!((run_plant(&mut free, 60).y[59] - 1.0).abs() < 1e-3);
}

#[test]
fn integrating_plant_with_the_input_disturbance_kalman_filter_rejects_a_load() {
    // exp(-0.5s)/s: the output-disturbance model is not detectable; the input one is (auto)
    let g = Plant::parse("exp(-0.5s)/s").unwrap();
    let mut s = MpcSettings::new(0.25, 30, 3, 0.5);
    s.u_min = -2.0;
    s.u_max = 2.0;
    let mut c = Mpc::state_space(&g, ObserverKind::kalman_default(), s).unwrap();
    let sc = Scenario {
        setpoint: Schedule::step(1.0, 1.0, 0.0),
        load: Schedule::step(20.0, 0.3, 0.0),
        duration: 50.0,
        ..Default::default()
    };
    let ls = LoopSettings {
        ts: 0.25,
        dt: 0.25,
        ..Default::default()
    };
    let tr = simulate_loop(&LinearProcess::new(&g).unwrap(), &mut c, &sc, &ls).unwrap();
    let n = tr.y.len();
    assert!((tr.y[79] - 1.0).abs() < 1e-3, "set point: {}", tr.y[79]);
    assert!(
        (tr.y[n - 1] - 1.0).abs() < 1e-3,
        "after the load: {}",
        tr.y[n - 1]
    );
    // the input disturbance estimate is the load, the input compensates it
    assert!(
        (c.disturbance() - 0.3).abs() < 1e-3,
        "d = {}",
        c.disturbance()
    );
    assert!((tr.u[n - 1] + 0.3).abs() < 1e-3, "u = {}", tr.u[n - 1]);
}
