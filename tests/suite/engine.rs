//! Issue 9: processes, the sampled face of controllers and the one simulation engine, each
//! against an independent reference (the continuous-time simulator, exact propagation, the
//! linearisation, METHODS 11.4).

use crate::close;
use loopstudio::analysis::StepInput;
use loopstudio::controller::sampled::{Control, DiscretePid, RelayControl, SquareElement};
use loopstudio::controller::Controller;
use loopstudio::model::Plant;
use loopstudio::process::{linearize, steady_state, Cstr, LinearProcess};
use loopstudio::sim::engine::{simulate_loop, LoopSettings, Scenario, Schedule, Trace};
use loopstudio::{simulate, SimSettings};

fn plant(e: &str) -> Plant {
    Plant::parse(e).unwrap()
}

/// The discrete PID in velocity form converges to the continuous PID with the sample period:
/// the error against the continuous simulation of the same loop shrinks like `Ts` (first order,
/// backward differences and the hold).
#[test]
fn discrete_pid_converges_to_the_continuous_pid() {
    let g = plant("exp(-s)/(s+1)");
    let c = Controller::parse("pid:kc=1,ti=1.2,td=0.2,n=10").unwrap();
    let Controller::Pid(pid) = &c else { panic!() };
    let cont = simulate(
        &c,
        &g,
        StepInput::Setpoint,
        &SimSettings {
            horizon: Some(15.0),
            dt: Some(1e-3),
            record: true,
            ..SimSettings::default()
        },
    )
    .unwrap();
    let tr_c = cont.trace.unwrap();
    let lp = LinearProcess::new(&g).unwrap();
    let err = |ts: f64| {
        let mut ctl = DiscretePid::new(pid, ts);
        let sc = Scenario {
            setpoint: Schedule::step(0.0, 1.0, 0.0),
            duration: 15.0,
            ..Scenario::default()
        };
        let tr = simulate_loop(
            &lp,
            &mut ctl,
            &sc,
            &LoopSettings {
                ts,
                dt: ts,
                ..Default::default()
            },
        )
        .unwrap();
        // compare y at the samples with the continuous trace (same grid points)
        let mut e: f64 = 0.0;
        for (t, y) in tr.t.iter().zip(&tr.y) {
            let i = (t / 1e-3).round() as usize;
            if i < tr_c.y.len() {
                e = e.max((y - tr_c.y[i]).abs());
            }
        }
        e
    };
    let (e1, e2) = (err(0.02), err(0.01));
    assert!(e2 < 0.03, "{e2}");
    let ratio = e1 / e2;
    assert!(
        ratio > 1.6 && ratio < 2.5,
        "first order in Ts: {e1} / {e2} = {ratio}"
    );
}

/// The exact linear path and RK4 on the same linear process agree (RK4's error at dt = 1e-3 is
/// about 1e-12 here); with a delay that is no whole number of samples.
#[test]
fn linear_fast_path_equals_rk4() {
    let g = plant("exp(-0.37s)*(0.5s+1)/((s+1)(2s+1)(0.3s+1))");
    let lp = LinearProcess::new(&g).unwrap();
    let c = Controller::parse("pid:kc=1.5,ti=2,td=0.3,n=10").unwrap();
    let Controller::Pid(pid) = &c else { panic!() };
    let sc = Scenario {
        setpoint: Schedule::step(0.0, 1.0, 0.0),
        load: Schedule::step(10.0, 0.5, 0.0),
        duration: 40.0,
        ..Scenario::default()
    };
    let run = |force: bool| -> Trace {
        let mut ctl = DiscretePid::new(pid, 0.05);
        simulate_loop(
            &lp,
            &mut ctl,
            &sc,
            &LoopSettings {
                ts: 0.05,
                dt: 1e-3,
                force_rk4: force,
                ..Default::default()
            },
        )
        .unwrap()
    };
    let (a, b) = (run(false), run(true));
    assert_eq!(a.t.len(), b.t.len());
    let d =
        a.y.iter()
            .zip(&b.y)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
    assert!(d < 1e-9, "{d}");
    // the load was rejected and the set point reached
    assert!((a.y.last().unwrap() - 1.0).abs() < 1e-3, "{:?}", a.y.last());
}

/// The CSTR (set A) at its lower, stable steady state: a small input step on the nonlinear
/// reactor matches the step response of its linearisation within 1e-3 relative.
#[test]
fn nonlinear_step_matches_the_linearisation() {
    let p = Cstr::set_a();
    let ss = steady_state(&p, 0.0, &[0.144, 0.886]).unwrap();
    let g = linearize(&p, &ss.x, 0.0).plant().unwrap();
    let du = 1e-3;
    struct Hold(f64);
    impl Control for Hold {
        fn reset(&mut self, _u0: f64) {}
        fn step(
            &mut self,
            _t: f64,
            _r: f64,
            _y: f64,
        ) -> loopstudio::controller::sampled::ControlOutput {
            loopstudio::controller::sampled::ControlOutput::ok(self.0)
        }
        fn name(&self) -> String {
            "hold".into()
        }
    }
    let sc = Scenario {
        duration: 15.0,
        ..Scenario::default()
    };
    let nl = simulate_loop(
        &p,
        &mut Hold(du),
        &sc,
        &LoopSettings {
            ts: 0.05,
            dt: 1e-3,
            x0: Some(ss.x.clone()),
            ..Default::default()
        },
    )
    .unwrap();
    let lin = simulate_loop(
        &LinearProcess::new(&g).unwrap(),
        &mut Hold(du),
        &sc,
        &LoopSettings {
            ts: 0.05,
            ..Default::default()
        },
    )
    .unwrap();
    let scale = lin.y.iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(close(scale, du * g.static_gain().unwrap(), 0.05));
    for (a, b) in nl.y.iter().zip(&lin.y) {
        assert!(((a - ss.y) - b).abs() < 1e-3 * scale, "{a} {b}");
    }
}

/// Periods and DF gains of the limit cycles of METHODS 11.4 (type III plant
/// `(2s+1) exp(-0.2s)/(s^2 - 0.4s + 1)`): the relay (h = 1) at w = 7.0501 with DF gain 2.819,
/// the signed-square element (kq = 1, umax = 50) at w = 1.1551 with DF gain 0.2298.
#[test]
fn relay_and_square_element_limit_cycles() {
    let g = plant("(2s+1)*exp(-0.2s)/(s^2-0.4s+1)");
    let lp = LinearProcess::new(&g).unwrap();
    let cycle = |tr: &Trace, from: f64| -> (f64, f64) {
        // upward zero crossings of y after `from`, interpolated; amplitude over the last period
        let mut ups = Vec::new();
        for i in 1..tr.t.len() {
            if tr.t[i] > from && tr.y[i - 1] < 0.0 && tr.y[i] >= 0.0 {
                let s = -tr.y[i - 1] / (tr.y[i] - tr.y[i - 1]);
                ups.push(tr.t[i - 1] + s * (tr.t[i] - tr.t[i - 1]));
            }
        }
        let m = ups.len();
        assert!(m >= 4, "{m} cycles");
        let period = (ups[m - 1] - ups[m - 4]) / 3.0;
        let (t0, t1) = (ups[m - 2], ups[m - 1]);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (t, y) in tr.t.iter().zip(&tr.y) {
            if *t >= t0 && *t < t1 {
                lo = lo.min(*y);
                hi = hi.max(*y);
            }
        }
        (2.0 * std::f64::consts::PI / period, 0.5 * (hi - lo))
    };
    let mut relay = RelayControl::new(1.0, -1.0, 0.0, false);
    let sc = Scenario {
        duration: 20.0,
        ..Scenario::default()
    };
    let tr = simulate_loop(
        &lp,
        &mut relay,
        &sc,
        &LoopSettings {
            ts: 0.002,
            dt: 0.002,
            ..Default::default()
        },
    )
    .unwrap();
    let (w, a) = cycle(&tr, 10.0);
    let df = 4.0 / (std::f64::consts::PI * a);
    assert!(
        close(w, 7.0501, 1e-2) && close(df, 2.819, 2e-2),
        "relay: w {w}, DF {df}"
    );
    assert!(!tr.events.is_empty(), "switches located between samples");
    let mut sq = SquareElement {
        kq: 1.0,
        delta: 0.0,
        umax: 50.0,
        kick: 0.05,
        kick_time: 0.5,
    };
    let sc = Scenario {
        duration: 120.0,
        ..Scenario::default()
    };
    let tr = simulate_loop(
        &lp,
        &mut sq,
        &sc,
        &LoopSettings {
            ts: 0.01,
            dt: 0.01,
            ..Default::default()
        },
    )
    .unwrap();
    let (w, a) = cycle(&tr, 80.0);
    let df = 8.0 * a / (3.0 * std::f64::consts::PI);
    assert!(
        close(w, 1.1551, 1e-2) && close(df, 0.2298, 2e-2),
        "square: w {w}, DF {df}"
    );
}

/// Issue 10 item 1: a user-written process file of the CSTR agrees with the built-in model (a
/// second implementation): steady states, exact Jacobians, outputs; errors name file:line:col.
#[test]
fn user_written_process_files() {
    use loopstudio::process::{jacobians, steady_states, OdeProcess};
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/problems/processes/cstr-a.toml"
    );
    let user = OdeProcess::load(std::path::Path::new(file), &[]).unwrap();
    let built = Cstr::set_a();
    let a = steady_states(&user, 0.0, 0.0, 6.0).unwrap();
    let b = steady_states(&built, 0.0, 0.0, 6.0).unwrap();
    assert_eq!(a.len(), 3);
    for (p, q) in a.iter().zip(&b) {
        assert!((p.y - q.y).abs() < 1e-12 && (p.x[0] - q.x[0]).abs() < 1e-12);
        let (ja, ba) = jacobians(&user, &p.x, 0.3);
        let (jb, bb) = jacobians(&built, &p.x, 0.3);
        assert!((&ja - &jb).abs().max() < 1e-12 && (&ba - &bb).abs().max() < 1e-15);
    }
    // overrides by name
    let user_b = OdeProcess::load(
        std::path::Path::new(file),
        &[
            ("Da".into(), 0.12),
            ("B".into(), 12.0),
            ("beta".into(), 1.5),
        ],
    )
    .unwrap();
    let s = steady_states(&user_b, 0.0, 0.0, 6.0).unwrap();
    assert_eq!(s.len(), 1);
    assert!((s[0].y - 2.7932).abs() < 1e-4, "{s:?}");
    // gamma -> inf: the built-in model with gamma = inf and the file with exp(x2) agree
    let inf_file = format!(
        "{}/problems/processes/cstr-gamma-inf.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let user_inf = OdeProcess::load(std::path::Path::new(&inf_file), &[]).unwrap();
    let built_inf = Cstr {
        gamma: f64::INFINITY,
        ..Cstr::set_a()
    };
    let (a, b) = (
        steady_states(&user_inf, 0.0, 0.0, 8.0).unwrap(),
        steady_states(&built_inf, 0.0, 0.0, 8.0).unwrap(),
    );
    assert_eq!(a.len(), b.len());
    assert!(a.iter().zip(&b).all(|(p, q)| (p.y - q.y).abs() < 1e-12));
    // every bundled process file parses and has a steady state at u = 0 or u = 1
    for f in ["cstr-b", "cstr-gamma-inf", "level-tank", "jacketed-cstr"] {
        let path = format!("{}/problems/processes/{f}.toml", env!("CARGO_MANIFEST_DIR"));
        let p = OdeProcess::load(std::path::Path::new(&path), &[]).unwrap();
        let u = if f == "level-tank" { 1.0 } else { 0.0 };
        assert!(!steady_states(&p, u, 0.01, 6.0).unwrap().is_empty(), "{f}");
    }
    let bad = |text: &str| {
        OdeProcess::parse("p.toml", text, &[])
            .unwrap_err()
            .to_string()
    };
    let head = "[process]\nname = \"x\"\nstates = [\"a\", \"b\"]\ninput = \"u\"\noutput = \"a\"\n";
    let e = bad(&format!(
        "{head}equations.a = \"-a + zz*u\"\nequations.b = \"-b\"\n"
    ));
    assert!(
        e.starts_with("p.toml:6:21:") && e.contains("unknown name 'zz'"),
        "{e}"
    );
    let e = bad(&format!("{head}equations.a = \"-a\"\n"));
    assert!(e.contains("state 'b' has no equation"), "{e}");
    let e = bad(&format!(
        "{head}equations.a = \"-a\"\nequations.b = \"-b\"\nequations.c = \"1\"\n"
    ));
    assert!(
        e.contains("'c' is not a state") && e.starts_with("p.toml:8:"),
        "{e}"
    );
    let e = bad(&format!(
        "{head}equations.a = \"a/0\"\nequations.b = \"-b\"\n"
    ));
    assert!(
        e.contains("division by zero") && e.starts_with("p.toml:6:18:"),
        "{e}"
    );
    let e = bad(&format!(
        "{head}equations.a = \"-a\"\nequations.b = \"-b\"\ncolour = 1\n"
    ));
    assert!(
        e.contains("unknown field") && e.starts_with("p.toml:8:"),
        "{e}"
    );
}
