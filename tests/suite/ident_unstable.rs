//! Identification of second- and third-order unstable delayed models (issue 10 item 5;
//! METHODS 12): relay records, square-element records (held input), the joint fit of both, the
//! validation by the predicted limit cycle (within 2 %) and the type check. Reference: the
//! table of METHODS 12.2 (noise-free, Ts = 0.01) and the true plants.

use loopstudio::ident::{
    identify, identify_joint_with, predicted_cycle, type_check, Experiment, IdentOptions,
    IdentSettings, SquareParams,
};
use loopstudio::model::Plant;
use loopstudio::process::LinearProcess;
use loopstudio::sim::experiment::{
    process_experiment, ExperimentOutcome, OperatingPoint, ProcessExperiment,
};
use loopstudio::sim::relay::{relay_experiment, Relay, RelayExperiment};

const TYPE_II: &str = "(3*s+1)*exp(-0.3*s)/((2*s-1)*(s-1))";
const TYPE_III: &str = "(2*s+1)*exp(-0.2*s)/(s^2-0.4*s+1)";

fn settings(n: usize, m: usize) -> IdentSettings {
    IdentSettings {
        order: Some(n),
        numerator: Some(m),
        delay: None,
        q: 0,
        trim: false,
        integrator: false,
        bias_compensation: true,
    }
}

fn square_record(expr: &str, kq: f64) -> Experiment {
    let g = Plant::parse(expr).unwrap();
    let p = LinearProcess::new(&g).unwrap();
    let n = g.tf.den.degree().unwrap();
    let sq = SquareParams {
        kq,
        bias: 0.0,
        umax: 50.0,
        kick: 0.05,
        kick_time: 0.5,
    };
    let x = ProcessExperiment {
        element: sq.element(),
        duration: 40.0,
        dt: 0.01,
        step: 0.01,
        noise_std: 0.0,
        seed: 1,
        load: None,
    };
    let op = OperatingPoint {
        x: vec![0.0; n],
        u: 0.0,
        y: 0.0,
    };
    let ExperimentOutcome::Record(r) = process_experiment(&p, &op, &x).unwrap() else {
        panic!("diverged")
    };
    let mut e = Experiment::from_record(r.t, r.u, r.y, None, false).unwrap();
    assert!(e.held_input());
    e.square = Some(sq);
    e
}

fn relay_record(expr: &str) -> Experiment {
    let g = Plant::parse(expr).unwrap();
    let x = RelayExperiment {
        relay: Relay::from_amplitude(1.0, None, 0.0),
        integrator: false,
        duration: 40.0,
        dt: 0.01,
        noise_std: 0.0,
        seed: 1,
        load: None,
        sampled: false,
    };
    let r = relay_experiment(&g, &x).unwrap();
    Experiment::from_columns(r.t, r.u, r.y).unwrap()
}

/// `[a0, a1, b0, b1]` of a (2, 1) model, monic denominator.
fn coefficients(g: &Plant) -> [f64; 4] {
    let lead = g.tf.den.leading();
    let d = g.tf.den.coeffs();
    let n = g.tf.num.coeffs();
    [d[0] / lead, d[1] / lead, n[0] / lead, n[1] / lead]
}

fn assert_model(g: &Plant, theta: f64, want: [f64; 4], tol: f64, what: &str) {
    let c = coefficients(g);
    assert!(
        (g.delay - theta).abs() < 3e-3,
        "{what}: theta = {}",
        g.delay
    );
    for (got, w) in c.iter().zip(want) {
        assert!(
            (got - w).abs() <= tol * w.abs(),
            "{what}: {c:?} vs {want:?}"
        );
    }
}

/// METHODS 12.2: type II and III from square-element records (theta 0.3005 and 0.2005 in the
/// thesis; the true values here) and from relay records, the true parameters to 1 %.
#[test]
fn methods_12_2_table() {
    for (expr, theta, want) in [
        (TYPE_II, 0.3, [0.5, -1.5, 0.5, 1.5]),
        (TYPE_III, 0.2, [1.0, -0.4, 1.0, 2.0]),
    ] {
        let sq = square_record(expr, 1.0);
        let r = identify(&sq, &settings(2, 1)).unwrap();
        assert_model(&r.plant, theta, want, 0.01, &format!("{expr} square"));
        let rl = relay_record(expr);
        let r = identify(&rl, &settings(2, 1)).unwrap();
        assert_model(&r.plant, theta, want, 0.01, &format!("{expr} relay"));
    }
    // type I from the relay, m = 0: [-1, 1.5, 1] (den a0, a1, b0 with the monic s^2)
    let rl = relay_record("exp(-0.5*s)/((2*s-1)*(0.5*s+1))");
    let g = identify(&rl, &settings(2, 0)).unwrap().plant;
    let lead = g.tf.den.leading();
    let d = g.tf.den.coeffs();
    let b0 = g.tf.num.coeffs()[0] / lead;
    assert!((g.delay - 0.5).abs() < 1e-3);
    assert!(
        (d[0] / lead + 1.0).abs() < 0.01
            && (d[1] / lead - 1.5).abs() < 0.015
            && (b0 - 1.0).abs() < 0.01
    );
}

/// METHODS 12.1 step 3: the joint fit of a relay and a square-element record of the type III
/// plant (maximum and minimum point) is at least as close as either alone.
#[test]
fn joint_relay_and_square_fit() {
    let rl = relay_record(TYPE_III);
    let sq = square_record(TYPE_III, 1.0);
    let (g, fit) = identify_joint_with(&rl, &sq, 2, 1).unwrap();
    assert_eq!((fit.n, fit.m), (2, 1));
    let err = |g: &Plant| {
        coefficients(g)
            .iter()
            .zip([1.0, -0.4, 1.0, 2.0])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    };
    let e_joint = err(&g);
    let e_relay = err(&identify(&rl, &settings(2, 1)).unwrap().plant);
    let e_square = err(&identify(&sq, &settings(2, 1)).unwrap().plant);
    assert!(e_joint < 1e-3, "{e_joint}");
    assert!(
        e_joint <= e_relay.min(e_square) * 1.01,
        "{e_joint} {e_relay} {e_square}"
    );
    assert!((g.delay - 0.2).abs() < 1e-4);
}

/// METHODS 12.1 step 5: the identified model under the record's square element (simulated)
/// predicts the measured period within 2 %; a wrong model does not.
#[test]
fn square_record_validation_by_the_predicted_cycle() {
    let sq = square_record(TYPE_II, 1.0);
    let s = settings(2, 1);
    let o = IdentOptions::default();
    let r = identify(&sq, &s).unwrap();
    let c = predicted_cycle(&sq, &r.plant, &s, &o).unwrap();
    assert!(
        ((c.period - r.relay.period) / r.relay.period).abs() < 0.02,
        "{} vs {}",
        c.period,
        r.relay.period
    );
    let wrong = Plant::parse("(3.3*s+1)*exp(-0.3*s)/((2*s-1)*(s-1))").unwrap();
    let c = predicted_cycle(&sq, &wrong, &s, &o).unwrap();
    assert!(((c.period - r.relay.period) / r.relay.period).abs() > 0.02);
}

/// METHODS 12.1 step 4: a square-element oscillation excludes type I (a first-order fit of the
/// type III record is type I and is rejected); the CSTR's relay DC ratio < 0 demands type I.
#[test]
fn type_check_against_the_experiment() {
    let sq = square_record(TYPE_III, 1.0);
    let ok = identify(&sq, &settings(2, 1)).unwrap();
    assert!(type_check(&sq, &ok).unwrap().ok);
    let first = identify(&sq, &settings(1, 0)).unwrap();
    let t = type_check(&sq, &first).unwrap();
    assert!(!t.ok && t.model_type == "I", "{t:?}");
    let rl = relay_record("exp(-0.5*s)/((2*s-1)*(0.5*s+1))");
    let r = identify(&rl, &settings(2, 0)).unwrap();
    let t = type_check(&rl, &r).unwrap();
    assert!(t.ok && t.model_type == "I");
}

/// A type I plant under the square element settles to a static point (METHODS 11.2): no cycle
/// to identify from, and the error gives y/u = G(0) = -1.
#[test]
fn static_square_record_says_why() {
    let sq = square_record("exp(-0.5*s)/((2*s-1)*(0.5*s+1))", 1.0);
    let e = identify(&sq, &settings(2, 0)).unwrap_err().to_string();
    assert!(
        e.contains("static point") && (e.contains("y/u = -0.99") || e.contains("y/u = -1.00")),
        "{e}"
    );
}
