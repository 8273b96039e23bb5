//! Issue 10 item 2: the equilibrium manifold by pseudo-arclength continuation, through turning
//! points in the input and folds in the output (METHODS 13.3, 17.1, 17.3).

use super::bisect;
use loopstudio::process::manifold::{steady_states, trace_manifold};
use loopstudio::process::{integrate_held, jacobians, Cstr, OdeProcess, Process};

const DA: f64 = 0.072;
const GAMMA: f64 = 20.0;
const B: f64 = 8.0;
const BETA: f64 = 0.3;

/// METHODS 13.3's closed form: `(x1, u_ss)` at `x2`.
fn closed_form(x2: f64) -> (f64, f64) {
    let k = (x2 / (1.0 + x2 / GAMMA)).exp();
    let x1 = DA * k / (1.0 + DA * k);
    (x1, x2 - (B * DA * (1.0 - x1) * k - x2) / BETA)
}

/// `du_ss/dx2` of the closed form (differentiated by hand).
fn closed_form_slope(x2: f64) -> f64 {
    let q = 1.0 + x2 / GAMMA;
    let k = (x2 / q).exp();
    let dk = k / (q * q);
    // (1 - x1) k = k/(1 + Da k), its derivative dk/(1 + Da k)^2
    let r = dk / ((1.0 + DA * k) * (1.0 + DA * k));
    1.0 - (B * DA * r - 1.0) / BETA
}

fn residual(p: &dyn Process, x: &[f64], u: f64) -> f64 {
    let mut f = vec![0.0; p.states()];
    p.rhs(x, u, &mut f);
    f.iter().map(|v| v * v).sum::<f64>().sqrt()
}

/// The CSTR of set A measured by `output`.
fn cstr_file(output: &str) -> OdeProcess {
    let text = format!(
        "[process]\nname = \"cstr-fold\"\nstates = [\"x1\", \"x2\"]\nx0 = [0.45, 2.75]\n\
         input = \"u\"\noutput = \"{output}\"\n\
         parameters = {{ Da = 0.072, gamma = 20.0, B = 8.0, beta = 0.3 }}\n\
         equations.x1 = \"-x1 + Da*(1 - x1)*exp(x2/(1 + x2/gamma))\"\n\
         equations.x2 = \"-x2 + B*Da*(1 - x1)*exp(x2/(1 + x2/gamma)) - beta*(x2 - u)\"\n"
    );
    OdeProcess::parse("cstr-fold.toml", &text, &[]).unwrap()
}

/// Turning points of set A: the extrema of the closed form u_ss(x2) at x2 = 1.709717 and
/// 3.817478 (METHODS 17.3 rounds them to 1.7075 and 3.815; its u values 0.5269 and -0.5191
/// agree to 1e-4), every traced point on f(x, u) = 0.
#[test]
fn manifold_turning_points_of_cstr_set_a() {
    let p = Cstr::set_a();
    let m = trace_manifold(&p, 0.0, 6.0, 300).unwrap();
    assert_eq!(m.turning_points.len(), 2, "{:?}", m.turning_points);
    let want = [
        bisect(closed_form_slope, 1.5, 2.0),
        bisect(closed_form_slope, 3.5, 4.2),
    ];
    let methods = [(1.7075, 0.5269), (3.815, -0.5191)];
    for ((t, w), (mx, mu)) in m.turning_points.iter().zip(want).zip(methods) {
        assert!((t.0 - w).abs() < 1e-8, "{t:?} vs x2 = {w}");
        assert!((t.1 - closed_form(t.0).1).abs() < 1e-10, "{t:?}");
        assert!((t.1 - mu).abs() < 1e-4 && (t.0 - mx).abs() < 3e-3, "{t:?}");
        // A is singular there
        let q = m.points.iter().find(|q| q.y == t.0).expect("inserted");
        let (a, _) = jacobians(&p, &q.x, q.u);
        assert!(a.determinant().abs() < 1e-8, "{}", a.determinant());
    }
    assert!((want[0] - 1.709717).abs() < 1e-6 && (want[1] - 3.817478).abs() < 1e-6);
    // ascending in the output, dense, covering the range, on the manifold
    let ys: Vec<f64> = m.points.iter().map(|q| q.y).collect();
    assert!(ys
        .windows(2)
        .all(|w| w[1] > w[0] && w[1] - w[0] <= 1.5 * 6.0 / 300.0));
    assert_eq!((ys[0], *ys.last().unwrap()), (0.0, 6.0));
    for q in &m.points {
        assert!(residual(&p, &q.x, q.u) < 1e-10, "{q:?}");
        let (x1, u) = closed_form(q.x[1]);
        assert!(
            (q.x[0] - x1).abs() < 1e-10 && (q.u - u).abs() < 1e-9,
            "{q:?}"
        );
        // unstable exactly between the turning points (METHODS 17.3)
        if q.y < want[0] - 1e-6 || q.y > want[1] + 1e-6 {
            assert!(q.stable, "{q:?}");
        } else if q.y > want[0] + 1e-6 && q.y < want[1] - 1e-6 {
            assert!(!q.stable, "{q:?}");
        }
    }
    // a three-state process file (the jacketed CSTR): on f = 0, the same fold structure
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/problems/processes/jacketed-cstr.toml"
    );
    let j = OdeProcess::load(std::path::Path::new(path), &[]).unwrap();
    let m = trace_manifold(&j, 0.0, 6.0, 300).unwrap();
    assert_eq!(m.turning_points.len(), 2, "{:?}", m.turning_points);
    for q in &m.points {
        assert!(residual(&j, &q.x, q.u) < 1e-10, "{q:?}");
    }
}

/// A manifold that folds in the output: the set-A CSTR measured by y = x2 - 6 x1, an S-curve
/// in y (folds at x2 = 1.79 and 3.72) as well as in u. A parameterisation by y is singular at
/// its folds; the arc passes them and finds every steady state.
#[test]
fn manifold_through_folds_in_the_output() {
    let p = cstr_file("x2 - 6*x1");
    let y_of = |x2: f64| x2 - 6.0 * closed_form(x2).0;
    let (lo, hi) = (-0.45, 1.0);
    let m = trace_manifold(&p, lo, hi, 300).unwrap();
    // arc order: x2 increases along the arc while y goes up, down and up again
    let x2: Vec<f64> = m.points.iter().map(|q| q.x[1]).collect();
    assert!(
        x2.windows(2).all(|w| w[1] > w[0]),
        "not one pass along the branch"
    );
    let ys: Vec<f64> = m.points.iter().map(|q| q.y).collect();
    let folds = ys
        .windows(3)
        .filter(|w| (w[1] - w[0]) * (w[2] - w[1]) < 0.0)
        .count();
    assert_eq!(folds, 2, "the output folds twice");
    let (x_lo, x_hi) = (
        bisect(|x| y_of(x) - lo, -1.0, 1.0),
        bisect(|x| y_of(x) - hi, 5.0, 8.0),
    );
    assert!((x2[0] - x_lo).abs() < 1e-9 && (x2.last().unwrap() - x_hi).abs() < 1e-9);
    for q in &m.points {
        assert!(residual(&p, &q.x, q.u) < 1e-10, "{q:?}");
        assert!((q.y - y_of(q.x[1])).abs() < 1e-12);
    }
    // the turning points in u are the same states as with y = x2
    assert_eq!(m.turning_points.len(), 2, "{:?}", m.turning_points);
    for (t, x2t) in m.turning_points.iter().zip([1.709717, 3.817478]) {
        assert!((t.0 - y_of(x2t)).abs() < 1e-5, "{t:?}");
        assert!((t.1 - closed_form(x2t).1).abs() < 1e-9, "{t:?}");
    }
    // every steady state, against the closed form's roots of u_ss(x2) = u
    let mut integrated = 0;
    for u in [-0.6, -0.519, -0.5, -0.3, 0.0, 0.3, 0.5, 0.5268, 0.6] {
        let ss = steady_states(&p, u, lo, hi).unwrap();
        let grid: Vec<f64> = (0..=4000)
            .map(|i| x_lo + (x_hi - x_lo) * i as f64 / 4000.0)
            .collect();
        let roots: Vec<f64> = grid
            .windows(2)
            .filter(|w| (closed_form(w[0]).1 - u) * (closed_form(w[1]).1 - u) < 0.0)
            .map(|w| bisect(|x| closed_form(x).1 - u, w[0], w[1]))
            .collect();
        let mut got: Vec<f64> = ss.iter().map(|s| s.x[1]).collect();
        got.sort_by(f64::total_cmp);
        assert_eq!(got.len(), roots.len(), "u = {u}: {got:?} vs {roots:?}");
        for (g, r) in got.iter().zip(&roots) {
            assert!((g - r).abs() < 1e-8, "u = {u}: {got:?} vs {roots:?}");
        }
        for s in &ss {
            assert!(residual(&p, &s.x, u) < 1e-10, "{s:?}");
            // ascending in y as documented
            assert!(ss.windows(2).all(|w| w[0].y <= w[1].y));
            let (a, _) = jacobians(&p, &s.x, u);
            let slowest = a
                .complex_eigenvalues()
                .iter()
                .map(|z| z.re)
                .fold(f64::NEG_INFINITY, f64::max);
            // a second method where the state is not at a fold (where its basin and rate vanish):
            // the ODE from a nearby point settles there
            if slowest < -0.02 {
                // away from the nearest other state (a saddle bounds the basin), and across
                let near = ss
                    .iter()
                    .filter(|o| o.x != s.x)
                    .map(|o| [o.x[0] - s.x[0], o.x[1] - s.x[1]])
                    .min_by(|a, b| a[0].hypot(a[1]).total_cmp(&b[0].hypot(b[1])))
                    .unwrap_or([0.05, 0.05]);
                let r = 0.2f64.min(0.01 / near[0].hypot(near[1]));
                let mut x = [
                    s.x[0] - r * (near[0] - 0.5 * near[1]),
                    s.x[1] - r * (near[1] + 0.5 * near[0]),
                ];
                integrate_held(&p, &mut x, u, 30.0 / -slowest, 0.01);
                integrated += 1;
                assert!(
                    (x[0] - s.x[0]).abs() < 1e-8 && (x[1] - s.x[1]).abs() < 1e-8,
                    "u = {u}: {x:?} vs {s:?}"
                );
            }
        }
    }
    assert!(integrated >= 10, "{integrated}");
    // u = 0: the three states of METHODS 13.3, now at y = 0.0222, 0.0688, 0.1176
    let ss = steady_states(&p, 0.0, lo, hi).unwrap();
    let x2s: Vec<f64> = ss.iter().map(|s| s.x[1]).collect();
    assert_eq!(x2s.len(), 3);
    for (x, want) in x2s.iter().zip([0.8860, 2.7517, 4.7050]) {
        assert!((x - want).abs() < 1e-4, "{x2s:?}");
    }
}

/// An isola: a closed curve of equilibria is traced once around and closes on its start.
#[test]
fn manifold_closed_curve() {
    // equilibria on the circle x1^2 + (u - 0.5)^2 = 1, x2 = x1
    let text = "[process]\nname = \"circle\"\nstates = [\"x1\", \"x2\"]\nx0 = [0.6, 0.6]\n\
                input = \"u\"\noutput = \"x1\"\n\
                equations.x1 = \"1 - x1*x1 - (u - 0.5)*(u - 0.5)\"\n\
                equations.x2 = \"x1 - x2\"\n";
    let p = OdeProcess::parse("circle.toml", text, &[]).unwrap();
    let m = trace_manifold(&p, -2.0, 2.0, 200).unwrap();
    let (a, b) = (&m.points[0], m.points.last().unwrap());
    assert!(a.x == b.x && a.u == b.u, "closes on its first point");
    for q in &m.points {
        assert!(residual(&p, &q.x, q.u) < 1e-10, "{q:?}");
    }
    // u extremal at x1 = 0 (u = 1.5 and -0.5)
    assert_eq!(m.turning_points.len(), 2, "{:?}", m.turning_points);
    for t in &m.turning_points {
        assert!(
            t.0.abs() < 1e-8 && ((t.1 - 0.5).abs() - 1.0).abs() < 1e-12,
            "{t:?}"
        );
    }
    let ss = steady_states(&p, 1.1, -2.0, 2.0).unwrap();
    let ys: Vec<f64> = ss.iter().map(|s| s.y).collect();
    assert_eq!(ys.len(), 2, "{ys:?}");
    assert!((ys[0] + 0.8).abs() < 1e-12 && (ys[1] - 0.8).abs() < 1e-12);
}
