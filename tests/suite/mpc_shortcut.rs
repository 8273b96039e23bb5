//! The KKT-verified shortcut in front of Clarabel (`numeric::qp`, module doc): on random small
//! convex QPs it gives the QP's optimum (the same as Clarabel at a tight tolerance, KKT
//! residuals at rounding level), and on the Python peer's MPC case it answers most samples
//! without changing the closed loop.

use loopstudio::mpc::tracking::{speed_options, Formulation, PeerLoop};
use loopstudio::numeric::qp::{Qp, QpOptions, QpPath, QpSolution, Sparse};
use nalgebra::{DMatrix, DVector};

/// A 64-bit LCG (Knuth's MMIX constants), uniform on [-1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

/// A random QP: `H = R R' + 0.2 I` (n x n), `q`, the box rows `x <= hi`, `-x <= -lo` and `mg`
/// general rows `a'x <= a'x0 + slack` with `x0` inside the box (so the QP is feasible).
struct Random {
    h: DMatrix<f64>,
    q: Vec<f64>,
    a: DMatrix<f64>,
    b: Vec<f64>,
}

fn random_qp(rng: &mut Lcg, n: usize, mg: usize, q_scale: f64) -> Random {
    let r = DMatrix::from_fn(n, n, |_, _| rng.next());
    let h = &r * r.transpose() + DMatrix::<f64>::identity(n, n) * 0.2;
    let q: Vec<f64> = (0..n).map(|_| q_scale * rng.next()).collect();
    let lo: Vec<f64> = (0..n).map(|_| -0.2 - 0.8 * rng.next().abs()).collect();
    let hi: Vec<f64> = (0..n).map(|_| 0.2 + 0.8 * rng.next().abs()).collect();
    let x0: Vec<f64> = (0..n).map(|j| 0.5 * (lo[j] + hi[j])).collect();
    let m = 2 * n + mg;
    let mut a = DMatrix::<f64>::zeros(m, n);
    let mut b = vec![0.0; m];
    for j in 0..n {
        a[(j, j)] = 1.0;
        b[j] = hi[j];
        a[(n + j, j)] = -1.0;
        b[n + j] = -lo[j];
    }
    for i in 0..mg {
        let row = 2 * n + i;
        for j in 0..n {
            // sparse-ish rows: about half the entries zero
            let v = rng.next();
            a[(row, j)] = if v.abs() < 0.5 { 0.0 } else { v };
        }
        a[(row, i % n)] += 1.0;
        b[row] = (0..n).map(|j| a[(row, j)] * x0[j]).sum::<f64>() + 0.3 * rng.next().abs();
    }
    Random { h, q, a, b }
}

fn build(p: &Random, shortcut: bool) -> Qp {
    // Clarabel near its limits: x then agrees to 1e-7 (at 1e-10, the gap, x can be 1e-5 off
    // along a flat direction: measured 6e-6 with KKT-exact shortcut answers)
    let opts = QpOptions {
        tol: 1e-12,
        shortcut,
        ..QpOptions::default()
    };
    Qp::new(
        Sparse::dense_upper(&p.h),
        p.q.clone(),
        Sparse::dense(&p.a),
        p.b.clone(),
        0,
        &opts,
    )
    .unwrap()
}

fn objective(p: &Random, x: &[f64]) -> f64 {
    let x = DVector::from_column_slice(x);
    0.5 * (x.transpose() * &p.h * &x)[(0, 0)] + DVector::from_column_slice(&p.q).dot(&x)
}

/// Stationarity, primal and dual feasibility, complementarity (infinity norms).
fn kkt(p: &Random, s: &QpSolution) -> [f64; 4] {
    let x = DVector::from_column_slice(&s.x);
    let z = DVector::from_column_slice(&s.z);
    let stat = &p.h * &x + DVector::from_column_slice(&p.q) + p.a.transpose() * &z;
    let slack = DVector::from_column_slice(&p.b) - &p.a * &x;
    let comp = slack.component_mul(&z);
    [
        stat.amax(),
        (-slack.min()).max(0.0),
        (-z.min()).max(0.0),
        comp.amax(),
    ]
}

#[test]
fn shortcut_matches_forced_clarabel_on_random_convex_qps() {
    let mut rng = Lcg(0x5eed_2024);
    let mut paths = [0usize; 3];
    for case in 0..60 {
        let n = 2 + case % 11;
        let mg = case % 5;
        // a small linear term every fourth case: the unconstrained minimiser is often inside
        let q_scale = if case % 4 == 0 { 0.05 } else { 3.0 };
        let mut p = random_qp(&mut rng, n, mg, q_scale);
        let mut on = build(&p, true);
        let mut off = build(&p, false);
        // three solves each: new data, then q perturbed (the last active set is the guess)
        for round in 0..3 {
            if round > 0 {
                for v in p.q.iter_mut() {
                    *v += 0.1 * q_scale * rng.next();
                }
                on.update_q(&p.q).unwrap();
                off.update_q(&p.q).unwrap();
            }
            let (a, b) = (on.solve(), off.solve());
            assert!(
                !a.fallback && !b.fallback,
                "case {case}: {} {}",
                a.status,
                b.status
            );
            assert_eq!(b.path, QpPath::Clarabel);
            paths[match a.path {
                QpPath::Unconstrained => 0,
                QpPath::ActiveSet => 1,
                QpPath::Clarabel => 2,
            }] += 1;
            let dx =
                a.x.iter()
                    .zip(&b.x)
                    .map(|(u, v)| (u - v).abs())
                    .fold(0.0, f64::max);
            // relative to |x| (an interior point keeps the slack of a weakly active row at about
            // its gap over the row's small multiplier: one case here has |dx| = 1.26e-7 at
            // |x| = 0.98 and objectives 3e-12 apart, the KKT-exact shortcut's the lower; the
            // other 179 solves |dx| < 3e-10)
            let xmax = b.x.iter().fold(0.0, |m: f64, v| m.max(v.abs()));
            assert!(
                dx < 1e-7 * (1.0 + xmax),
                "case {case}/{round} ({:?}): |dx| = {dx:e}, KKT {:?} vs Clarabel's {:?}, objective {} vs {}, {} iterations",
                a.path,
                kkt(&p, &a),
                kkt(&p, &b),
                objective(&p, &a.x),
                objective(&p, &b.x),
                b.iterations
            );
            let (fa, fb) = (objective(&p, &a.x), objective(&p, &b.x));
            assert!(
                (fa - fb).abs() < 1e-7 * (1.0 + fb.abs()),
                "case {case}/{round}: {fa} vs {fb}"
            );
            let r = kkt(&p, &a);
            assert!(
                r.iter().all(|v| *v < 1e-8),
                "case {case}/{round} ({:?}): KKT residuals {r:?}",
                a.path
            );
        }
        let st = on.stats();
        assert_eq!(st.solves, 3);
        assert_eq!(
            st.clarabel_calls + st.shortcut_hits(),
            st.solves,
            "case {case}"
        );
        assert_eq!(off.stats().clarabel_calls, 3);
        assert_eq!(off.stats().shortcut_hits(), 0);
    }
    // every path taken somewhere, so that each was compared
    eprintln!("paths (unconstrained, active set, Clarabel): {paths:?}");
    assert!(paths.iter().all(|&c| c > 0), "paths {paths:?}");
}

#[test]
fn shortcut_leaves_infeasible_and_degenerate_qps_to_clarabel() {
    // x0 <= -1 and x0 >= 1: no working set is consistent; Clarabel reports it, the fallback
    let h = DMatrix::<f64>::identity(2, 2);
    let a = Sparse::from_triplets(2, 2, &[(0, 0, 1.0), (1, 0, -1.0)]);
    let mut qp = Qp::new(
        Sparse::dense_upper(&h),
        vec![0.0, 1.0],
        a,
        vec![-1.0, -1.0],
        0,
        &QpOptions::default(),
    )
    .unwrap();
    let s = qp.solve();
    assert!(s.fallback && s.path == QpPath::Clarabel, "{}", s.status);
    assert_eq!(qp.stats().clarabel_calls, 1);
    // a singular P (no Cholesky factor): Clarabel every time, the same optimum
    let h = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]);
    let a = Sparse::from_triplets(2, 2, &[(0, 1, 1.0), (1, 1, -1.0)]);
    let mut qp = Qp::new(
        Sparse::dense_upper(&h),
        vec![-1.0, -1.0],
        a,
        vec![0.5, 0.5],
        0,
        &QpOptions::default(),
    )
    .unwrap();
    let s = qp.solve();
    assert_eq!(s.path, QpPath::Clarabel);
    assert!(
        (s.x[0] - 1.0).abs() < 1e-7 && (s.x[1] - 0.5).abs() < 1e-7,
        "{:?}",
        s.x
    );
    // a degenerate optimum: three rows active at x = (1, 1) in the plane, the third redundant
    let h = DMatrix::<f64>::identity(2, 2);
    let a = Sparse::from_triplets(3, 2, &[(0, 0, 1.0), (1, 1, 1.0), (2, 0, 1.0), (2, 1, 1.0)]);
    let mut qp = Qp::new(
        Sparse::dense_upper(&h),
        vec![-3.0, -3.0],
        a,
        vec![1.0, 1.0, 2.0],
        0,
        &QpOptions::default(),
    )
    .unwrap();
    let s = qp.solve();
    assert!(!s.fallback);
    assert!(
        (s.x[0] - 1.0).abs() < 1e-7 && (s.x[1] - 1.0).abs() < 1e-7,
        "{:?}",
        s.x
    );
}

#[test]
fn peer_loop_with_the_shortcut_keeps_the_cost_and_mostly_skips_clarabel() {
    // the exact closed loop: Clarabel alone at a tight tolerance
    let tight = QpOptions {
        tol: 1e-10,
        refine: true,
        equilibrate: true,
        shortcut: false,
        ..QpOptions::default()
    };
    let run = |opts: QpOptions| {
        let mut l = PeerLoop::with(Formulation::Condensed, opts).unwrap();
        let u: Vec<f64> = (0..1000).map(|_| l.step().unwrap()).collect();
        (l.cost, u, l.mpc.stats().clone(), l.fallbacks)
    };
    let (c_exact, u_exact, s_exact, _) = run(tight);
    assert_eq!(s_exact.clarabel_calls, 1000);
    let (c_fast, _, s_fast, _) = run(QpOptions {
        shortcut: false,
        ..speed_options()
    });
    assert_eq!(s_fast.shortcut_hits(), 0);
    let (cost, u, st, fallbacks) = run(speed_options());
    assert_eq!(fallbacks, 0);
    // the peer: 68.27182570 (Clarabel), 68.27183604 (OSQP)
    assert!((cost - 68.2718257).abs() < 1e-4 * 68.2718257, "cost {cost}");
    // the shortcut's answers are exact: the loop is the tight one (Clarabel at the speed
    // options' 1e-6 is itself about 1.4e-5 away from it, measured: it answers only a few
    // samples here)
    assert!(
        (cost - c_exact).abs() < 1e-7 * c_exact,
        "cost {cost} vs Clarabel at 1e-10: {c_exact} (at 1e-6: {c_fast})"
    );
    let du = u
        .iter()
        .zip(&u_exact)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(du < 1e-5, "max |u - u_exact| = {du:e}");
    // both paths used, every solve accounted for
    assert_eq!(st.solves, 1000);
    assert_eq!(st.clarabel_calls + st.shortcut_hits(), 1000);
    assert!(
        st.shortcut_unconstrained > 0 && st.shortcut_active_set > 0,
        "{st:?}"
    );
    assert!(st.clarabel_calls > 0, "{st:?}");
    // measured 5 of 1000 (the first sample and the set-point changes)
    assert!(st.clarabel_calls <= 50, "{st:?}");
    assert_eq!(st.statuses.values().sum::<usize>(), 1000);
    assert!(st.statuses.get("Solved").copied().unwrap_or(0) >= st.shortcut_hits());
}

#[test]
fn cli_mpc_json_counts_the_shortcut() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_loopstudio"))
        .args([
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
            "--steps",
            "40",
            "--du-max",
            "0.5",
            "--u-max",
            "1.2",
            "--json",
        ])
        .output()
        .expect("binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let q = &v["qp"];
    for k in [
        "solves",
        "fallbacks",
        "mean_solve_us",
        "max_solve_us",
        "statuses",
    ] {
        assert!(!q[k].is_null(), "{k}");
    }
    let (solves, clarabel, hits) = (
        q["solves"].as_u64().unwrap(),
        q["clarabel_calls"].as_u64().unwrap(),
        q["shortcut_hits"].as_u64().unwrap(),
    );
    assert_eq!(solves, 40);
    assert_eq!(clarabel + hits, solves);
    assert_eq!(
        hits,
        q["shortcut_unconstrained"].as_u64().unwrap() + q["shortcut_active_set"].as_u64().unwrap()
    );
    assert!(hits > 0, "{q}");
    assert_eq!(v["constraint_violations"].as_u64(), Some(0));
}
