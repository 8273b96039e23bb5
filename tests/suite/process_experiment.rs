//! Experiments on processes (issue 10 item 3): the relay and the signed-square element on the
//! one engine, around a chosen steady state, in deviation variables. References: METHODS 13.3
//! (the CSTR identification table of the thesis, set A), METHODS 11.2/11.4 (the square
//! element's static point and limit cycles), and the exact relay engine on the same linear
//! plant as a second method.

use loopstudio::ident::{identify, Experiment, IdentSettings};
use loopstudio::model::Plant;
use loopstudio::process::bundled::Cstr;
use loopstudio::process::manifold::steady_states;
use loopstudio::process::{LinearProcess, OdeProcess};
use loopstudio::sim::experiment::{
    process_experiment, Element, ExperimentOutcome, ExperimentRecord, OperatingPoint,
    ProcessExperiment,
};
use loopstudio::sim::relay::{relay_experiment, Relay, RelayExperiment};

fn relay_x(h: f64, duration: f64, dt: f64) -> ProcessExperiment {
    ProcessExperiment {
        element: Element::Relay {
            relay: Relay::from_amplitude(h, None, 0.0),
            sampled: false,
        },
        duration,
        dt,
        step: 1e-3,
        noise_std: 0.0,
        seed: 1,
        load: None,
    }
}

fn square_x(kq: f64, duration: f64, dt: f64) -> ProcessExperiment {
    ProcessExperiment {
        element: Element::Square {
            kq,
            bias: 0.0,
            umax: 50.0,
            kick: 0.05,
            kick_time: 0.5,
        },
        duration,
        dt,
        step: dt.min(1e-3),
        noise_std: 0.0,
        seed: 1,
        load: None,
    }
}

fn record(o: ExperimentOutcome) -> ExperimentRecord {
    match o {
        ExperimentOutcome::Record(r) => r,
        ExperimentOutcome::Diverged { t, .. } => panic!("diverged at t = {t}"),
    }
}

fn fit_21(r: &ExperimentRecord) -> Plant {
    let x = Experiment::from_columns(r.t.clone(), r.u.clone(), r.y.clone()).unwrap();
    let s = IdentSettings {
        order: Some(2),
        numerator: Some(1),
        delay: None,
        q: 0,
        trim: false,
        integrator: false,
        bias_compensation: true,
    };
    identify(&x, &s).unwrap().plant
}

fn middle_state(c: &Cstr) -> OperatingPoint {
    let ss = steady_states(c, 0.0, 0.0, 8.0).unwrap();
    assert_eq!(ss.len(), 3, "set A has three steady states");
    OperatingPoint {
        x: ss[1].x.clone(),
        u: ss[1].u,
        y: ss[1].y,
    }
}

/// METHODS 13.3, the thesis's CSTR identification table (set A, middle steady state, biased
/// relay h with bias 0.2 h, measurement delay 0.2, RK4 dt = 1e-3, data at Ts = 0.01, (n, m) =
/// (2, 1)): theta, B and A for h = 0.05, 0.2 and 0.5.
#[test]
fn cstr_relay_identification_matches_the_thesis_table() {
    let mut c = Cstr::set_a();
    c.measurement_delay = 0.2;
    let op = middle_state(&c);
    assert!((op.y - 2.7517).abs() < 1e-4);
    // h, theta, b1, b0, a1, a0
    let table = [
        (0.05, 0.2000, 0.2997, 0.5531, 0.3778, -0.4263),
        (0.2, 0.1999, 0.2989, 0.5875, 0.4857, -0.4707),
        (0.5, 0.1998, 0.2973, 0.654, 0.6942, -0.5633),
    ];
    for (h, theta, b1, b0, a1, a0) in table {
        let r = record(process_experiment(&c, &op, &relay_x(h, 60.0, 0.01)).unwrap());
        let g = fit_21(&r);
        let lead = g.tf.den.leading();
        let num: Vec<f64> = g.tf.num.descending().iter().map(|v| v / lead).collect();
        let den: Vec<f64> = g.tf.den.descending().iter().map(|v| v / lead).collect();
        assert!((g.delay - theta).abs() < 1e-3, "h = {h}: theta {}", g.delay);
        for (got, want, what) in [
            (num[0], b1, "b1"),
            (num[1], b0, "b0"),
            (den[1], a1, "a1"),
            (den[2], a0, "a0"),
        ] {
            assert!(
                (got - want).abs() <= 0.02 * want.abs() + 2e-3,
                "h = {h}: {what} = {got}, thesis {want}"
            );
        }
    }
}

/// A small relay on the nonlinear reactor recovers its exact linearisation (METHODS 13.3: B =
/// 0.3 s + 0.5426, A = s^2 + 0.3446 s - 0.4128): the smaller h, the closer.
#[test]
fn a_small_relay_recovers_the_linearisation() {
    let mut c = Cstr::set_a();
    c.measurement_delay = 0.2;
    let op = middle_state(&c);
    let r = record(process_experiment(&c, &op, &relay_x(0.005, 60.0, 0.01)).unwrap());
    let g = fit_21(&r);
    let lead = g.tf.den.leading();
    let den: Vec<f64> = g.tf.den.descending().iter().map(|v| v / lead).collect();
    let num: Vec<f64> = g.tf.num.descending().iter().map(|v| v / lead).collect();
    assert!((den[1] - 0.3446).abs() < 0.01, "a1 = {}", den[1]);
    assert!((den[2] + 0.4128).abs() < 0.005, "a0 = {}", den[2]);
    assert!((num[0] - 0.3).abs() < 0.003 && (num[1] - 0.5426).abs() < 0.005);
    assert!((g.delay - 0.2).abs() < 1e-3);
}

/// The engine on a linear ODE process (RK4 between samples, located switches through the
/// measurement delay) against the exact event-driven relay engine on the same transfer
/// function: the same switching instants.
#[test]
fn process_relay_switches_match_the_exact_relay_engine() {
    let text = r#"
[process]
name = "lin"
states = ["x1", "x2"]
input = "u"
output = "x2"
equations.x1 = "-1.8088*x1 + 0.3455*x2"
equations.x2 = "-6.4705*x1 + 1.4640*x2 + 0.3*u"
measurement_delay = 0.2
"#;
    let p = OdeProcess::parse("lin.toml", text, &[]).unwrap();
    let op = OperatingPoint {
        x: vec![0.0, 0.0],
        u: 0.0,
        y: 0.0,
    };
    let r = record(process_experiment(&p, &op, &relay_x(0.05, 30.0, 0.01)).unwrap());
    // the same plant as a transfer function: C (sI - A)^-1 B e^{-0.2 s}
    let a = [[-1.8088, 0.3455], [-6.4705, 1.4640]];
    let tr = a[0][0] + a[1][1];
    let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
    // x2/u = 0.3 (s - a11) / (s^2 - tr s + det)
    let g = Plant::parse(&format!(
        "0.3*(s - ({}))*exp(-0.2*s)/(s^2 - ({tr})*s + ({det}))",
        a[0][0]
    ))
    .unwrap();
    let e = RelayExperiment {
        relay: Relay::from_amplitude(0.05, None, 0.0),
        integrator: false,
        duration: 30.0,
        dt: 0.01,
        noise_std: 0.0,
        seed: 1,
        load: None,
        sampled: false,
    };
    let exact = relay_experiment(&g, &e).unwrap();
    // the exact engine lists the start (t = 0) as a switch
    let ex: Vec<f64> = exact
        .switches
        .iter()
        .map(|s| s.0)
        .filter(|t| *t > 0.0)
        .collect();
    let got: Vec<f64> = r.switches.iter().map(|s| s.0).collect();
    assert!(got.len() >= 50 && (got.len() as i64 - ex.len() as i64).abs() <= 1);
    for (a, b) in got.iter().zip(&ex) {
        assert!((a - b).abs() < 2e-6, "switch {a} vs exact {b}");
    }
}

/// METHODS 11.2: on a type I plant the square element settles to a static point with
/// `kq |e| = 1/|G(0)|` and `y/u = G(0)` (METHODS writes u/y, which is the same only for |G(0)| = 1);
/// here `e^{-0.5s}/((2s-1)(0.5s+1))`, G(0) = -1, and the CSTR below.
#[test]
fn square_element_static_point_on_type_one() {
    let g = Plant::parse("exp(-0.5*s)/((2*s-1)*(0.5*s+1))").unwrap();
    let p = LinearProcess::new(&g).unwrap();
    let op = OperatingPoint {
        x: vec![0.0; 2],
        u: 0.0,
        y: 0.0,
    };
    for kq in [0.5, 1.0, 2.0] {
        let r = record(process_experiment(&p, &op, &square_x(kq, 60.0, 0.01)).unwrap());
        let (u, y) = (*r.u.last().unwrap(), *r.y.last().unwrap());
        assert!((y.abs() - 1.0 / kq).abs() < 1e-4, "kq = {kq}: y = {y}");
        assert!((u / y + 1.0).abs() < 1e-4, "u/y = {}", u / y);
    }
}

/// Frequency of a record's oscillation from the upward crossings of its mean (second half).
fn frequency(r: &ExperimentRecord) -> f64 {
    let n = r.y.len();
    let m = r.y[n / 2..].iter().sum::<f64>() / (n - n / 2) as f64;
    let ups: Vec<f64> = (n / 2 + 1..n)
        .filter(|&i| r.y[i - 1] < m && r.y[i] >= m)
        .map(|i| r.t[i - 1] + (r.t[i] - r.t[i - 1]) * (m - r.y[i - 1]) / (r.y[i] - r.y[i - 1]))
        .collect();
    2.0 * std::f64::consts::PI * (ups.len() - 1) as f64 / (ups[ups.len() - 1] - ups[0])
}

/// METHODS 11.4: the square element oscillates near the minimum point of types II and III at a
/// frequency that does not depend on kq: 1.7096 (type II) and 1.1551 (type III), with a fine
/// element period (1e-3; at 0.01 the hold's delay moves the type II cycle by 3 %).
#[test]
fn square_element_limit_cycles_of_types_two_and_three() {
    for (expr, w, states) in [
        ("(3*s+1)*exp(-0.3*s)/((2*s-1)*(s-1))", 1.7096, 2),
        ("(2*s+1)*exp(-0.2*s)/(s^2-0.4*s+1)", 1.1551, 2),
    ] {
        let g = Plant::parse(expr).unwrap();
        let p = LinearProcess::new(&g).unwrap();
        let op = OperatingPoint {
            x: vec![0.0; states],
            u: 0.0,
            y: 0.0,
        };
        let mut ws = vec![];
        for kq in [0.5, 2.0] {
            let r = record(process_experiment(&p, &op, &square_x(kq, 60.0, 1e-3)).unwrap());
            assert_eq!(
                r.saturated, 0,
                "the saturation must not be active in the cycle"
            );
            ws.push(frequency(&r));
        }
        for x in &ws {
            assert!((x - w).abs() < 2e-3 * w, "{expr}: w = {x}, METHODS {w}");
        }
        assert!(
            (ws[0] - ws[1]).abs() < 1e-4 * w,
            "independent of kq: {ws:?}"
        );
    }
}

/// METHODS 10.4: the relay on the unstable FOPDT diverges for theta/tau = 0.70 > ln 2, an
/// outcome (not an error), and stays bounded at 0.69.
#[test]
fn relay_divergence_is_an_outcome() {
    for (theta, bounded) in [(0.69, true), (0.70, false)] {
        let g = Plant::parse(&format!("exp(-{theta}*s)/(s-1)")).unwrap();
        let p = LinearProcess::new(&g).unwrap();
        let op = OperatingPoint {
            x: vec![0.0],
            u: 0.0,
            y: 0.0,
        };
        let mut x = relay_x(1.0, 100.0, 0.01);
        x.element = Element::Relay {
            relay: Relay::symmetric(1.0),
            sampled: false,
        };
        match process_experiment(&p, &op, &x).unwrap() {
            ExperimentOutcome::Record(r) => {
                assert!(bounded, "theta = {theta} must diverge");
                assert!(r.y.iter().all(|y| y.abs() < 10.0));
            }
            ExperimentOutcome::Diverged { t, .. } => {
                assert!(!bounded, "theta = {theta} diverged at {t}");
                assert!(t < 100.0);
            }
        }
    }
}

fn cli(args: &[&str]) -> (i32, String, String) {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_loopstudio"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

/// The command line: `experiment --process NAME --at N|y=VALUE` writes deviation variables
/// that `identify --order 2,1` reads back to the thesis's model; choosing among several steady
/// states is required and bad choices name the flag; a divergent relay is exit 1 without CSV.
#[test]
fn experiment_on_a_process_from_the_command_line() {
    let dir = std::env::temp_dir().join(format!("loopstudio-pexp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("cstr.csv");
    let c = csv.to_str().unwrap();
    let common = [
        "experiment",
        "--process",
        "cstr-a",
        "--param",
        "measurement_delay=0.2",
        "--relay",
        "amplitude=0.05",
        "--duration",
        "60",
        "--dt",
        "0.01",
        "--out",
        c,
    ];
    let (code, _, err) = cli(&common);
    assert_eq!(code, 2, "three steady states need --at: {err}");
    assert!(err.contains("--at") && err.contains("2.751747"), "{err}");
    for at in ["1", "y=2.7517471244683698"] {
        let mut a = common.to_vec();
        a.extend(["--at", at]);
        let (code, _, err) = cli(&a);
        assert_eq!(code, 0, "{err}");
        let text = std::fs::read_to_string(&csv).unwrap();
        assert!(text.contains("y_e = 2.75174712446"), "{}", &text[..300]);
        let (code, out, err) = cli(&["identify", "--data", c, "--order", "2,1", "--json"]);
        assert_eq!(code, 0, "{err}");
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        let den = v["model"]["den"].as_array().unwrap();
        assert!((den[1].as_f64().unwrap() - 0.3778).abs() < 0.01, "{v}");
        assert!((v["model"]["delay"].as_f64().unwrap() - 0.2).abs() < 1e-3);
    }
    for (at, needle) in [
        ("3", "--at 3"),
        ("y=abc", "--at 'y=abc'"),
        ("-1", "--at '-1'"),
    ] {
        let mut a = common.to_vec();
        a.extend(["--at", at]);
        let (code, _, err) = cli(&a);
        assert_eq!(code, 2, "{at}: {err}");
        assert!(err.contains(needle), "{at}: {err}");
    }
    let (code, _, err) = cli(&[
        "experiment",
        "--plant",
        "exp(-0.5s)/((2s-1)(0.5s+1))",
        "--square",
        "kq=1",
        "--duration",
        "10",
        "--dt",
        "0.01",
        "--out",
        c,
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("umax"), "{err}");
    let _ = std::fs::remove_file(&csv);
    let (code, _, err) = cli(&[
        "experiment",
        "--process",
        "/nonexistent/unstable.toml",
        "--relay",
        "amplitude=1",
        "--duration",
        "10",
        "--dt",
        "0.01",
        "--out",
        c,
    ]);
    assert_eq!(code, 2, "{err}");
    // the unstable FOPDT beyond ln 2 under a relay: an outcome, exit 1, no record
    let proc_file = dir.join("ufopdt.toml");
    std::fs::write(
        &proc_file,
        "[process]\nname = \"u\"\nstates = [\"x\"]\ninput = \"u\"\noutput = \"x\"\nequations.x = \"x + u\"\ninput_delay = 0.75\n",
    )
    .unwrap();
    let (code, _, err) = cli(&[
        "experiment",
        "--process",
        proc_file.to_str().unwrap(),
        "--relay",
        "high=1,low=-1",
        "--duration",
        "100",
        "--dt",
        "0.01",
        "--out",
        c,
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("diverged"), "{err}");
    assert!(err.contains("predicted not relay-stabilisable"), "{err}");
    assert!(!csv.exists());
}

/// METHODS 11.2 on the nonlinear CSTR (type I at its middle state, G(0) = -1.3146): the square
/// element settles to the static point with `|y| = 1/(kq |G(0)|)` and `y/u = G(0)` (a secant of
/// the steady-state map over 0.04, so within 0.5 %).
#[test]
fn square_element_static_point_on_the_cstr() {
    let mut c = Cstr::set_a();
    c.measurement_delay = 0.2;
    let op = middle_state(&c);
    let mut x = square_x(20.0, 60.0, 0.01);
    x.element = Element::Square {
        kq: 20.0,
        bias: 0.0,
        umax: 0.5,
        kick: 0.005,
        kick_time: 0.5,
    };
    let r = record(process_experiment(&c, &op, &x).unwrap());
    let (u, y) = (*r.u.last().unwrap(), *r.y.last().unwrap());
    assert!(((y / u) + 1.3146).abs() < 0.005 * 1.3146, "y/u = {}", y / u);
    assert!(
        (y.abs() - 1.0 / (20.0 * 1.3146)).abs() < 0.005 * y.abs(),
        "y = {y}"
    );
}
