//! Gain and relay stabilisability (issue 10 item 4; METHODS 3.5, 10.2-10.4, 11.3): the minimum
//! and maximum points, the exact relay limit cycle (Tsypkin-type periodic solution) against the
//! closed forms, the thesis's verified values and the event-driven relay engine as a second
//! method, and the ln 2 boundary of the unstable FOPDT.

use loopstudio::analysis::analyze_plant;
use loopstudio::analysis::relay_cycle::{stabilisability, symmetric_relay_cycle};
use loopstudio::model::Plant;
use loopstudio::sim::relay::{relay_experiment, Relay, RelayExperiment};

fn plant(e: &str) -> Plant {
    Plant::parse(e).unwrap()
}

/// METHODS 3.5 [V]: e^{-s}/(s+1)^3 has a spurious root at P = 2.365 that violates condition (i);
/// the true cycle is P = 6.8373, a = 0.52626. The type I SOPDT: P = 5.5212, a = 0.44643.
#[test]
fn verified_cycles_and_the_spurious_root() {
    let c = symmetric_relay_cycle(&plant("exp(-s)/(s+1)^3"), 1.0, 0.0).unwrap();
    assert!((c.period - 6.8373).abs() < 1e-4, "{c:?}");
    assert!((c.amplitude - 0.52626).abs() < 1e-5, "{c:?}");
    assert!(c.spectral_radius < 1.0);
    let c = symmetric_relay_cycle(&plant("exp(-0.5*s)/((2*s-1)*(0.5*s+1))"), 1.0, 0.0).unwrap();
    assert!(
        (c.period - 5.5212).abs() < 1e-4 && (c.amplitude - 0.44643).abs() < 1e-5,
        "{c:?}"
    );
    // the amplitude scales with h, the period does not
    let c2 = symmetric_relay_cycle(&plant("exp(-0.5*s)/((2*s-1)*(0.5*s+1))"), 2.5, 0.0).unwrap();
    assert!((c2.period - c.period).abs() < 1e-9 && (c2.amplitude - 2.5 * c.amplitude).abs() < 1e-9);
}

/// The periodic solution against the exact event-driven relay engine (a second method) on the
/// type II and III plants of METHODS 11.4 and a lightly damped lag with a gain of 150. (The
/// relay columns of METHODS 11.4, w = 2.4905 and 7.0501, come from a sampled simulation: the
/// exact cycles are at 2.5309 and 7.0679, and the event-driven engine agrees with them.)
#[test]
fn cycles_agree_with_the_relay_engine() {
    for e in [
        "(3*s+1)*exp(-0.3*s)/((2*s-1)*(s-1))",
        "(2*s+1)*exp(-0.2*s)/(s^2-0.4*s+1)",
        "150*exp(-0.05*s)/(s^2+0.1*s+1)",
    ] {
        let g = plant(e);
        let c = symmetric_relay_cycle(&g, 1.0, 0.0).unwrap();
        let x = RelayExperiment {
            relay: Relay::symmetric(1.0),
            integrator: false,
            // the transient decays like the multiplier per half period (0.89 for the last plant)
            duration: 150.0 * c.period,
            dt: c.period / 1000.0,
            noise_std: 0.0,
            seed: 1,
            load: None,
            sampled: false,
        };
        let rec = relay_experiment(&g, &x).unwrap();
        let lc = rec.limit_cycle(&Relay::symmetric(1.0)).unwrap();
        assert!(
            (lc.period - c.period).abs() < 1e-6 * c.period,
            "{e}: {} vs {}",
            lc.period,
            c.period
        );
        assert!(
            (lc.amplitude - c.amplitude).abs() < 1e-4 * c.amplitude,
            "{e}: {} vs {}",
            lc.amplitude,
            c.amplitude
        );
    }
}

/// METHODS 10.4: the unstable FOPDT is relay-stabilisable only for theta/tau < ln 2 (closed
/// form of the cycle at 0.69), although a P gain stabilises up to theta/tau = 1.
#[test]
fn unstable_fopdt_ln2_boundary() {
    let g = plant("exp(-0.69*s)/(s-1)");
    let st = stabilisability(&g, &analyze_plant(&g).unwrap());
    assert!(st.relay_stabilisable);
    let c = st.relay_limit_cycle.unwrap();
    let p = 2.0 * 0.69 - 2.0 * (2.0 - 0.69f64.exp()).ln();
    assert!((c.period - p).abs() < 1e-7 * p, "{c:?} vs {p}");
    assert!((c.amplitude - (0.69f64.exp() - 1.0)).abs() < 1e-7);
    for theta in [0.70, 0.9] {
        let g = plant(&format!("exp(-{theta}*s)/(s-1)"));
        let a = analyze_plant(&g).unwrap();
        assert!(
            a.stabilisable_by_proportional,
            "theta = {theta} < 1 is P-stabilisable"
        );
        let st = stabilisability(&g, &a);
        assert!(
            !st.relay_stabilisable && st.relay_limit_cycle.is_none(),
            "{theta}"
        );
        assert!(
            st.suited_experiments[0].contains("--inner-gain"),
            "{:?}",
            st.suited_experiments
        );
    }
    let g = plant("exp(-1.1*s)/(s-1)");
    let st = stabilisability(&g, &analyze_plant(&g).unwrap());
    assert!(!st.relay_stabilisable);
    assert!(st.relay_reason.unwrap().contains("proportional"));
}

/// METHODS 10.2/10.3 [V]: minimum and maximum points of the three types, and the experiments
/// of METHODS 11.3.
#[test]
fn minimum_and_maximum_points_and_suited_experiments() {
    let cases = [
        (
            "exp(-0.5*s)/((2*s-1)*(0.5*s+1))",
            Some((0.0, 1.0)),
            (1.2614, 3.2085),
            "square element (settles",
        ),
        (
            "(3*s+1)*exp(-0.3*s)/((2*s-1)*(s-1))",
            Some((1.5224, 1.2485)),
            (3.5355, 2.4629),
            "square element (minimum",
        ),
        (
            "(2*s+1)*exp(-0.2*s)/(s^2-0.4*s+1)",
            Some((1.1596, 0.2288)),
            (7.2267, 3.5414),
            "square element (minimum",
        ),
        (
            "exp(-0.4*s)/(s-1)",
            Some((0.0, 1.0)),
            (3.1610, 3.3154),
            "biased relay",
        ),
        ("exp(-s)/(s+1)^3", None, (0.9163, 2.4952), "biased relay"),
    ];
    for (e, mn, (w2, k2), exp) in cases {
        let g = plant(e);
        let st = stabilisability(&g, &analyze_plant(&g).unwrap());
        match (mn, st.minimum_point) {
            (Some((w, k)), Some(p)) => {
                assert!(
                    (p.frequency - w).abs() < 1e-4 && (p.gain - k).abs() < 1e-4,
                    "{e}: {p:?}"
                )
            }
            (None, None) => {}
            (a, b) => panic!("{e}: minimum point {a:?} vs {b:?}"),
        }
        let p = st.maximum_point.unwrap();
        assert!(
            (p.frequency - w2).abs() < 1e-4 && (p.gain - k2).abs() < 1e-4,
            "{e}: {p:?}"
        );
        assert!(
            st.suited_experiments.iter().any(|s| s.starts_with(exp)),
            "{e}: {:?}",
            st.suited_experiments
        );
    }
}

/// `analyze --plant --json` carries the keys; a divergent `experiment` names the prediction.
#[test]
fn command_line_keys_and_the_divergence_prediction() {
    let bin = env!("CARGO_BIN_EXE_loopstudio");
    let o = std::process::Command::new(bin)
        .args(["analyze", "--plant", "exp(-0.4s)/(s-1)", "--json"])
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in [
        "minimum_point",
        "maximum_point",
        "relay_stabilisable",
        "relay_limit_cycle",
        "suited_experiments",
    ] {
        assert!(v.get(k).is_some(), "missing {k}: {v}");
    }
    let p = v["relay_limit_cycle"]["period"].as_f64().unwrap();
    assert!((p - 2.15386).abs() < 1e-5, "{p}");
    assert_eq!(v["relay_stabilisable"], true);
    let dir = std::env::temp_dir().join(format!("loopstudio-stab-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("x.csv");
    let o = std::process::Command::new(bin)
        .args([
            "experiment",
            "--plant",
            "exp(-0.7s)/(s-1)",
            "--relay",
            "high=1,low=-1",
            "--duration",
            "100",
            "--dt",
            "0.01",
            "--out",
        ])
        .arg(&csv)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("predicted: not relay-stabilisable") && err.contains("--inner-gain"),
        "{err}"
    );
    assert!(!csv.exists());
}

/// Outside the comfort zone: a tiny delay (the FOPDT closed form at theta = 1e-6, P = 4e-6 to
/// first order), a huge one (1e6), a gain of 1e4, a pure delay (a square wave of period
/// 2 theta and amplitude K h), and a pure delay of negative gain (no cycle).
#[test]
fn extreme_plants() {
    for (e, theta, k) in [
        ("exp(-1e-6*s)/(s+1)", 1e-6f64, 1.0f64),
        ("exp(-1e6*s)/(s+1)", 1e6, 1.0),
        ("1e4*exp(-0.01*s)/(s+1)", 0.01, 1e4),
    ] {
        let c = symmetric_relay_cycle(&plant(e), 1.0, 0.0).unwrap();
        // 2 ln(2 e^theta - 1) = 2 (theta + ln(2 - e^-theta)), which does not overflow
        let p = 2.0 * (theta + (2.0 - (-theta).exp()).ln());
        assert!((c.period - p).abs() < 1e-6 * p, "{e}: {} vs {p}", c.period);
        let a = k * (1.0 - (-theta).exp());
        assert!(
            (c.amplitude - a).abs() < 1e-6 * a,
            "{e}: {} vs {a}",
            c.amplitude
        );
    }
    let c = symmetric_relay_cycle(&plant("2.5*exp(-0.3*s)"), 1.0, 0.0).unwrap();
    assert!((c.period - 0.6).abs() < 1e-12 && (c.amplitude - 2.5).abs() < 1e-12);
    assert!(symmetric_relay_cycle(&plant("-2*exp(-0.3*s)"), 1.0, 0.0).is_err());
}
