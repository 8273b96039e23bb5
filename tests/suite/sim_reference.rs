//! Closed-loop simulation against Parseval's theorem (an independent, frequency-domain path)
//! and closed forms.

use crate::close;
use loopstudio::analysis::{ise_parseval, StepInput};
use loopstudio::controller::Controller;
use loopstudio::model::Plant;
use loopstudio::sim::relay::{relay_test, Relay};
use loopstudio::{simulate, SimSettings};

fn run(ctrl: &str, g: &str, input: StepInput) -> loopstudio::sim::SimResult {
    simulate(
        &Controller::parse(ctrl).unwrap(),
        &Plant::parse(g).unwrap(),
        input,
        &SimSettings::default(),
    )
    .unwrap()
}

#[test]
fn simulated_ise_equals_parseval_integral() {
    let cases = [
        (
            "pid:kc=0.7925,ti=0.8196,td=0.4359,n=10",
            "exp(-s)/(s+1)",
            StepInput::Load,
            0.59958,
        ),
        (
            "pi:kc=0.5,ti=1.2",
            "exp(-s)/(s+1)",
            StepInput::Load,
            f64::NAN,
        ),
        (
            "pi:kc=0.5,ti=1.2",
            "exp(-s)/(s+1)",
            StepInput::Setpoint,
            f64::NAN,
        ),
        (
            "pid:kc=2.253,ti=1.473,td=0.1945,n=10,c=0",
            "exp(-0.4s)/(s-1)",
            StepInput::Load,
            f64::NAN,
        ),
        (
            "pid:kc=2.253,ti=1.473,td=0.1945,n=10,c=0",
            "exp(-0.4s)/(s-1)",
            StepInput::Setpoint,
            f64::NAN,
        ),
        ("pi:kc=0.35,ti=13.4", "exp(-s)/s", StepInput::Load, f64::NAN),
        (
            "pid:kc=1.2,ti=3,td=0.5,n=8,b=0.5,c=0",
            "1/(s+1)^3",
            StepInput::Setpoint,
            f64::NAN,
        ),
        (
            "pi:kc=1,ti=2",
            "2/((s+1)(0.5s+1))",
            StepInput::Load,
            f64::NAN,
        ),
    ];
    for (ctrl, g, input, published) in cases {
        let c = Controller::parse(ctrl).unwrap();
        let gp = Plant::parse(g).unwrap();
        let sim = simulate(&c, &gp, input, &SimSettings::default()).unwrap();
        let p = ise_parseval(&c, &gp, input).unwrap();
        assert!(sim.stable && sim.settled, "{ctrl} {g}");
        assert!(
            close(sim.ise.unwrap(), p, 2e-4),
            "{ctrl} on {g} ({input:?}): sim {} vs Parseval {p}",
            sim.ise.unwrap()
        );
        if published.is_finite() {
            // issue 3's SciPy reference: exact load ISE 0.59958 for this PID
            assert!(close(p, published, 5e-5), "Parseval {p} vs {published}");
        }
        // a finer step converges to the same value
        let fine = simulate(
            &c,
            &gp,
            input,
            &SimSettings {
                dt: Some(sim.dt / 4.0),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(
            close(fine.ise.unwrap(), p, 2e-5),
            "{ctrl} {g}: fine {} vs {p}",
            fine.ise.unwrap()
        );
    }
}

#[test]
fn pi_on_first_order_closed_forms() {
    // 1/(s+1) with PI kc, ti = 1 (pole cancellation): L = kc/s, set-point e = e^{-kc t}
    // ISE = 1/(2 kc), IAE = 1/kc, ITAE = 1/kc^2, no overshoot
    let r = run("pi:kc=2,ti=1", "1/(s+1)", StepInput::Setpoint);
    assert!(
        close(r.ise.unwrap(), 0.25, 1e-6) && close(r.iae.unwrap(), 0.5, 1e-6),
        "{r:?}"
    );
    assert!(close(r.itae.unwrap(), 0.25, 3e-5), "{r:?}");
    assert!(r.overshoot.unwrap() < 1e-9);
    // settling (2 %): e^{-2t} = 0.02
    assert!(
        close(r.settling_time.unwrap(), (50f64).ln() / 2.0, 1e-2),
        "{r:?}"
    );
    // load: y = e^{-t} - e^{-(1+kc)t}... with ti = 1 the load error is t e^{-t}-like; IAE = 1/ki
    let l = run("pi:kc=2,ti=1", "1/(s+1)", StepInput::Load);
    // e = -y, y(s) = s/((s+1)(s+2)) * 1/s  -> y = e^{-t} - e^{-2t}, IAE = 1/2, ISE = 1/12
    assert!(
        close(l.iae.unwrap(), 0.5, 1e-6) && close(l.ise.unwrap(), 1.0 / 12.0, 1e-6),
        "{l:?}"
    );
}

#[test]
fn delayed_integrator_p_control_is_exact() {
    // e^{-s}/s under P control: s + k e^{-s} has real dominant roots for k <= 1/e, and the
    // set-point response does not overshoot; above 1/e it oscillates. P control is stable for
    // k < pi/2, and the set-point ISE equals the Parseval integral.
    let r = run("p:kc=0.3", "exp(-s)/s", StepInput::Setpoint);
    assert!(r.stable && r.settled);
    assert!(r.overshoot.unwrap() < 1e-6, "{r:?}");
    let r = run("p:kc=0.6", "exp(-s)/s", StepInput::Setpoint);
    assert!(r.overshoot.unwrap() > 0.01, "{r:?}");
    let c = Controller::parse("p:kc=0.6").unwrap();
    let g = Plant::parse("exp(-s)/s").unwrap();
    assert!(close(
        r.ise.unwrap(),
        ise_parseval(&c, &g, StepInput::Setpoint).unwrap(),
        1e-5
    ));
    assert!(!run("p:kc=1.6", "exp(-s)/s", StepInput::Setpoint).stable);
    assert!(run("p:kc=1.5", "exp(-s)/s", StepInput::Setpoint).stable);
}

#[test]
fn unstable_loop_is_reported_not_integrated() {
    let r = run("pi:kc=3,ti=1", "exp(-s)/(s+1)", StepInput::Setpoint);
    assert!(!r.stable);
    assert!(r.ise.is_none() && r.iae.is_none());
    // an open-loop unstable plant under a stabilising PID simulates fine
    let r = run(
        "pid:kc=2.253,ti=1.473,td=0.1945,n=10",
        "exp(-0.4s)/(s-1)",
        StepInput::Load,
    );
    assert!(r.stable && r.settled && r.iae.unwrap() > 0.0);
}

#[test]
fn noise_is_seeded_and_reproducible() {
    let c = Controller::parse("pi:kc=0.5,ti=1.2").unwrap();
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let s = SimSettings {
        noise_std: 0.01,
        seed: 7,
        horizon: Some(30.0),
        ..Default::default()
    };
    let a = simulate(&c, &g, StepInput::Load, &s).unwrap();
    let b = simulate(&c, &g, StepInput::Load, &s).unwrap();
    assert_eq!(a.ise, b.ise);
    let c2 = simulate(
        &c,
        &g,
        StepInput::Load,
        &SimSettings {
            seed: 8,
            ..s.clone()
        },
    )
    .unwrap();
    assert_ne!(a.ise, c2.ise);
    let clean = simulate(
        &c,
        &g,
        StepInput::Load,
        &SimSettings {
            noise_std: 0.0,
            ..s
        },
    )
    .unwrap();
    assert!(close(a.ise.unwrap(), clean.ise.unwrap(), 0.05));
}

/// METHODS 21.2 T2, T3 [V]: symmetric relay limit cycles (dt = 1e-3: within 0.3 %).
#[test]
fn relay_limit_cycles() {
    for (g, p, a) in [
        ("exp(-0.5s)/(s+1)", 1.66359, 0.39347),
        ("exp(-0.4s)/(s-1)", 2.15386, 0.49182),
    ] {
        let relay = Relay::symmetric(1.0);
        let rec = relay_test(&Plant::parse(g).unwrap(), &relay, 40.0, 1e-3, 0.0, 1).unwrap();
        let lc = rec.limit_cycle(&relay).unwrap();
        assert!(
            close(lc.period, p, 3e-3) && close(lc.amplitude, a, 3e-3),
            "{g}: {lc:?}"
        );
    }
}
