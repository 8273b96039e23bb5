//! Relay identification against the true plants, the [V] numbers of METHODS 3-9, the relay
//! limit-cycle closed forms, and the describing-function (ATV) baseline.

use crate::close;
use loopstudio::ident::{identify, relay_figures, Experiment, IdentSettings, Identified};
use loopstudio::model::Plant;
use loopstudio::sim::relay::{relay_experiment, Load, Relay, RelayExperiment};

const BIASED: Relay = Relay {
    high: 1.2,
    low: -0.8,
    hysteresis: 0.0,
};
const SYMMETRIC: Relay = Relay {
    high: 1.0,
    low: -1.0,
    hysteresis: 0.0,
};

fn record(
    g: &str,
    relay: Relay,
    integrator: bool,
    duration: f64,
    load: Option<Load>,
    noise: f64,
    seed: u64,
) -> Experiment {
    let p = Plant::parse(g).unwrap();
    let e = RelayExperiment {
        relay,
        integrator,
        duration,
        dt: 0.01,
        noise_std: noise,
        seed,
        load,
        sampled: false,
    };
    let r = relay_experiment(&p, &e).unwrap();
    Experiment::from_columns(r.t, r.u, r.y).unwrap()
}

fn settings(order: Option<usize>, q: usize) -> IdentSettings {
    IdentSettings {
        order,
        delay: None,
        q,
        trim: q > 0,
        integrator: false,
        bias_compensation: true,
        numerator: None,
    }
}

fn assert_model(r: &Identified, truth: &str, rel: f64) {
    let t = Plant::parse(truth).unwrap();
    let lead = t.tf.den.leading();
    let (a, b) = (t.tf.den.scale(1.0 / lead), t.tf.num.scale(1.0 / lead));
    assert!(
        close(r.fit.theta, t.delay, rel),
        "{truth}: theta {}",
        r.fit.theta
    );
    for (i, v) in r.fit.a.iter().enumerate() {
        let e = a.coeff(i);
        assert!(
            (v - e).abs() <= rel * e.abs().max(1e-2),
            "{truth}: a{i} {v} vs {e}"
        );
    }
    for (j, v) in r.fit.b.iter().enumerate() {
        let e = b.coeff(j);
        assert!(
            (v - e).abs() <= rel * e.abs().max(1e-2),
            "{truth}: b{j} {v} vs {e}"
        );
    }
}

/// METHODS 5.2 / T7: biased relay, noise-free: the structure, delay and parameters are exact
/// (within 1e-3 here: the digital relay and Simpson's rule on 0.01 s samples).
#[test]
fn exact_identification_of_stable_integrating_and_unstable_plants() {
    for g in [
        "exp(-0.5s)/(s+1)",
        "exp(-0.5s)/((2s+1)(s+1))",
        "exp(-0.4s)/(s-1)",
        "exp(-0.5s)/((2s-1)(0.5s+1))",
        "exp(-s)/(s(s+1))",
        "exp(-s)/(s+1)^3",
    ] {
        let x = record(g, BIASED, false, 40.0, None, 0.0, 1);
        let r = identify(&x, &settings(None, 0)).unwrap();
        let truth = Plant::parse(g).unwrap();
        assert_eq!(r.fit.n, truth.tf.den.degree().unwrap(), "{g}: order");
        assert_model(&r, g, 1e-3);
        assert_eq!(r.plant.class(), truth.class(), "{g}");
    }
}

/// METHODS 3.5 / T6: the biased relay's DC ratio gives the static gain: 1, 1, -1, -1,
/// "integrating"; and the exact limit cycles of the FOPDTs (T2, T3).
#[test]
fn biased_relay_static_gains_and_limit_cycles() {
    for (g, k) in [
        ("exp(-0.5s)/(s+1)", Some(1.0)),
        ("exp(-s)/(s+1)^3", Some(1.0)),
        ("exp(-0.4s)/(s-1)", Some(-1.0)),
        ("exp(-0.5s)/((2s-1)(0.5s+1))", Some(-1.0)),
        ("exp(-s)/(s(s+1))", None),
    ] {
        let f = relay_figures(&record(g, BIASED, false, 80.0, None, 0.0, 1)).unwrap();
        match k {
            Some(k) => assert!(
                close(f.static_gain.unwrap(), k, 3e-3),
                "{g}: {:?}",
                f.static_gain
            ),
            None => assert!(f.integrating && f.static_gain.is_none(), "{g}: {f:?}"),
        }
    }
    // closed forms: P = 2 tau ln(2 e^{theta/tau} - 1), a = K h (1 - e^{-theta/tau}) (stable);
    // P = 2 theta - 2 tau ln(2 - e^{theta/tau}), a = K h (e^{theta/tau} - 1) (unstable)
    // a digital relay decides every dt: the closed forms are for dt -> 0 (METHODS: dt = 1e-3, 0.3 %)
    let fine = |g: &str| {
        let e = RelayExperiment {
            relay: SYMMETRIC,
            integrator: false,
            duration: 30.0,
            dt: 1e-3,
            noise_std: 0.0,
            seed: 1,
            load: None,
            sampled: false,
        };
        let r = relay_experiment(&Plant::parse(g).unwrap(), &e).unwrap();
        Experiment::from_columns(r.t, r.u, r.y).unwrap()
    };
    let f = relay_figures(&fine("exp(-0.5s)/(s+1)")).unwrap();
    assert!(
        close(f.period, 2.0 * (2.0 * 0.5f64.exp() - 1.0).ln(), 3e-3)
            && close(f.amplitude, 1.0 - (-0.5f64).exp(), 3e-3),
        "{f:?}"
    );
    let f = relay_figures(&fine("exp(-0.4s)/(s-1)")).unwrap();
    assert!(
        close(f.period, 0.8 - 2.0 * (2.0 - 0.4f64.exp()).ln(), 3e-3)
            && close(f.amplitude, 0.4f64.exp() - 1.0, 3e-3),
        "{f:?}"
    );
}

/// METHODS 7.2 / T11: the order scan picks 2 and 3; J falls by orders of magnitude at the true order.
#[test]
fn order_selection() {
    for (g, n) in [("exp(-s)/(s+1)^2", 2), ("exp(-s)/(s+1)^3", 3)] {
        let r = identify(
            &record(g, BIASED, false, 40.0, None, 0.0, 1),
            &settings(None, 0),
        )
        .unwrap();
        assert_eq!(r.fit.n, n, "{g}: {:?}", r.candidates);
        let j1 = r.candidates.iter().find(|c| c.n == 1).unwrap().loss;
        assert!(
            j1 > 1e-5 && r.fit.loss < 1e-10,
            "{g}: J1 {j1}, J {}",
            r.fit.loss
        );
    }
}

/// METHODS 7.3 / T12: apparent delays of reduced models of e^{-s}/(s+1)^5 (theta +-0.01,
/// K +-1 %): 3.671 / 2.429 / 1.724 with K 1.008 / 0.983 / 1.0015; the reduced models beat the
/// describing-function FOPDT (ATV) on [0, w180].
#[test]
fn model_reduction_and_the_atv_baseline() {
    let g = Plant::parse("exp(-s)/(s+1)^5").unwrap();
    let x = record("exp(-s)/(s+1)^5", BIASED, false, 60.0, None, 0.0, 1);
    let w180 = loopstudio::analysis::ultimate_point(&g).unwrap().unwrap().0;
    let mut atv_err = 0.0;
    for (n, th, k) in [(1, 3.671, 1.008), (2, 2.429, 0.983), (3, 1.724, 1.0015)] {
        let r = identify(&x, &settings(Some(n), 0)).unwrap();
        assert!(
            (r.fit.theta - th).abs() < 0.01,
            "order {n}: theta {}",
            r.fit.theta
        );
        assert!(
            close(r.plant.static_gain().unwrap(), k, 0.01),
            "order {n}: K {:?}",
            r.plant.static_gain()
        );
        let err = |m: &Plant| {
            (0..=50)
                .map(|i| w180 * i as f64 / 50.0)
                .map(|w| {
                    (m.freq_response(w) - g.freq_response(w)).norm() / g.freq_response(w).norm()
                })
                .fold(0.0, f64::max)
        };
        let atv = r.atv.clone().unwrap();
        atv_err = err(&atv);
        if n >= 2 {
            assert!(
                err(&r.plant) < atv_err,
                "order {n}: {} vs ATV {atv_err}",
                err(&r.plant)
            );
        }
    }
    assert!(atv_err > 0.05);
}

/// METHODS 8.4 / T13: an input step inside the record (t = 12) defeats the plain transform and
/// q = 1; the frequency weight q = 3 with trimming recovers the exact SOPDT. Ramps and lags too.
#[test]
fn load_disturbances_are_removed_by_the_frequency_weight() {
    let g = "exp(-0.5s)/((2s+1)(s+1))";
    let step = Some(Load::Step { t: 12.0, size: 0.3 });
    let plain = identify(
        &record(g, SYMMETRIC, false, 40.0, step, 0.0, 1),
        &IdentSettings {
            order: Some(2),
            delay: None,
            q: 0,
            trim: false,
            integrator: false,
            bias_compensation: true,
            numerator: None,
        },
    )
    .unwrap();
    assert!(
        (plain.fit.theta - 0.5).abs() > 0.3,
        "plain {}",
        plain.fit.theta
    );
    let r = identify(
        &record(g, SYMMETRIC, false, 40.0, step, 0.0, 1),
        &settings(Some(2), 3),
    )
    .unwrap();
    assert_model(&r, g, 1e-3);
    assert!(r.fit.rows_used < r.fit.rows_total);
    let ramp = Some(Load::Ramp {
        t: 10.0,
        slope: 0.02,
    });
    assert_model(
        &identify(
            &record(g, SYMMETRIC, false, 40.0, ramp, 0.0, 1),
            &settings(Some(2), 2),
        )
        .unwrap(),
        g,
        1e-3,
    );
    let lag = Some(Load::Lag {
        t: 8.0,
        size: 0.3,
        tau: 2.0,
    });
    assert_model(
        &identify(
            &record(g, SYMMETRIC, false, 40.0, lag, 0.0, 1),
            &settings(Some(2), 3),
        )
        .unwrap(),
        g,
        1e-3,
    );
    // a step of 20 % of the relay amplitude on the unstable FOPDT, within 2 %
    let u = "exp(-0.4s)/(s-1)";
    let r = identify(
        &record(
            u,
            SYMMETRIC,
            false,
            40.0,
            Some(Load::Step { t: 10.0, size: 0.2 }),
            0.0,
            1,
        ),
        &settings(Some(1), 3),
    )
    .unwrap();
    assert_model(&r, u, 0.02);
}

/// METHODS 9.1 / T14: with an integrator between relay and process the test oscillates near
/// w90 = 0.2669 of e^{-s}/(s+1)^5 (0.264 +- 1 %).
#[test]
fn relay_with_integrator_locks_near_w90() {
    let x = record(
        "exp(-s)/(s+1)^5",
        Relay {
            high: 0.1,
            low: -0.1,
            hysteresis: 0.0,
        },
        true,
        150.0,
        None,
        0.0,
        1,
    );
    let r = identify(
        &x,
        &IdentSettings {
            order: Some(2),
            delay: None,
            q: 0,
            trim: false,
            integrator: true,
            bias_compensation: true,
            numerator: None,
        },
    )
    .unwrap();
    assert!(
        close(r.relay.ultimate_frequency, 0.264, 0.01),
        "{}",
        r.relay.ultimate_frequency
    );
    assert!(close(r.plant.static_gain().unwrap(), 1.0, 0.05));
}

/// Issue 5: measurement noise of 5 % of the output amplitude, the mean over 20 seeds within 5 %
/// (SOPDT, hysteresis 3 sigma); and an unstable FOPDT under the same noise.
#[test]
fn noisy_records_mean_over_seeds() {
    let g = "exp(-0.5s)/((2s+1)(s+1))";
    let amp = relay_figures(&record(g, BIASED, false, 60.0, None, 0.0, 1))
        .unwrap()
        .amplitude;
    let sigma = 0.05 * amp;
    let relay = Relay {
        hysteresis: 3.0 * sigma,
        ..BIASED
    };
    let (mut th, mut a0, mut a1, mut b0) = (0.0, 0.0, 0.0, 0.0);
    for seed in 1..=20 {
        let r = identify(
            &record(g, relay, false, 60.0, None, sigma, seed),
            &settings(Some(2), 0),
        )
        .unwrap();
        th += r.fit.theta / 20.0;
        a0 += r.fit.a[0] / 20.0;
        a1 += r.fit.a[1] / 20.0;
        b0 += r.fit.b[0] / 20.0;
    }
    assert!(
        close(th, 0.5, 0.05)
            && close(a0, 0.5, 0.05)
            && close(a1, 1.5, 0.05)
            && close(b0, 0.5, 0.05),
        "{th} {a0} {a1} {b0}"
    );
}

/// METHODS 5.3 [V] (T9): with sigma_v = 0.05 (12-15 % of the oscillation) plain LS is biased
/// (theta ~0.44, a1 ~1.28); the bias-compensated LS (noise variance from second differences)
/// recovers theta ~0.49, a1 ~1.46 (truth 0.5 and 1.5).
#[test]
fn bias_compensated_ls_removes_the_noise_bias() {
    let g = "exp(-0.5s)/((2s+1)(s+1))";
    let relay = Relay {
        hysteresis: 0.15,
        ..BIASED
    };
    let mean = |bc: bool| {
        let (mut th, mut a1) = (0.0, 0.0);
        for seed in 1..=6 {
            let s = IdentSettings {
                bias_compensation: bc,
                numerator: None,
                ..settings(Some(2), 0)
            };
            let r = identify(&record(g, relay, false, 60.0, None, 0.05, seed), &s).unwrap();
            th += r.fit.theta / 6.0;
            a1 += r.fit.a[1] / 6.0;
        }
        (th, a1)
    };
    let (tp, ap) = mean(false);
    let (tb, ab) = mean(true);
    assert!(
        tp < 0.47 && ap < 1.40,
        "plain LS should be biased: {tp} {ap}"
    );
    assert!(
        (tb - 0.5).abs() < 0.03 && (ab - 1.5).abs() < 0.1,
        "bias-compensated: {tb} {ab}"
    );
    assert!((tb - 0.5).abs() < (tp - 0.5).abs() && (ab - 1.5).abs() < (ap - 1.5).abs());
}

/// METHODS 20.2: with hysteresis eps the relay oscillates where G(jw) has the phase
/// -180 + asin(eps/a) deg (describing-function prediction; within a few degrees for an FOPDT).
#[test]
fn hysteresis_moves_the_relay_point() {
    let text = {
        let p = Plant::parse("exp(-0.5s)/(s+1)").unwrap();
        let e = RelayExperiment {
            relay: Relay {
                high: 1.0,
                low: -1.0,
                hysteresis: 0.1,
            },
            integrator: false,
            duration: 30.0,
            dt: 1e-3,
            noise_std: 0.0,
            seed: 1,
            load: None,
            sampled: false,
        };
        let r = relay_experiment(&p, &e).unwrap();
        let mut s = String::from(
            "# relay high = 1, low = -1, hysteresis = 0.1, integrator = false\nt,u,y\n",
        );
        for i in 0..r.t.len() {
            s.push_str(&format!("{},{},{}\n", r.t[i], r.u[i], r.y[i]));
        }
        s
    };
    let x = loopstudio::ident::read_csv(&text).unwrap();
    assert_eq!(x.hysteresis, Some(0.1));
    let f = relay_figures(&x).unwrap();
    let g = Plant::parse("exp(-0.5s)/(s+1)").unwrap();
    let phase = g.freq_response(f.ultimate_frequency).arg().to_degrees();
    assert!(
        (phase - f.point_phase_deg).abs() < 4.0,
        "{phase} vs {}",
        f.point_phase_deg
    );
    assert!(f.point_phase_deg > -180.0 + 5.0);
}

/// METHODS 9.4 [V] (T15): the joint plain + integrator SOPDT of e^{-s}/(s+1)^5 (theta 2.50,
/// about 0.2385/(s^2 + 0.8336 s + 0.2463)) is within 4 % on [0, w180] and 0.5 % at w90 and w180,
/// and, at w90, far better than the plain-relay SOPDT (whose band error is similar, METHODS 9.4).
#[test]
fn joint_plain_and_integrator_fit() {
    let g = Plant::parse("exp(-s)/(s+1)^5").unwrap();
    let plain = record("exp(-s)/(s+1)^5", BIASED, false, 120.0, None, 0.0, 1);
    let integ = record(
        "exp(-s)/(s+1)^5",
        Relay {
            high: 0.1,
            low: -0.1,
            hysteresis: 0.0,
        },
        true,
        200.0,
        None,
        0.0,
        1,
    );
    let (m, fit) = loopstudio::ident::identify_joint(&plain, &integ, 2).unwrap();
    assert!((fit.theta - 2.50).abs() < 0.05, "theta {}", fit.theta);
    let w180 = loopstudio::analysis::ultimate_point(&g).unwrap().unwrap().0;
    let w90 = {
        let f = |w: f64| g.freq_response(w).arg() + std::f64::consts::FRAC_PI_2;
        crate::bisect(f, 0.05, 0.5)
    };
    let rel = |p: &Plant, w: f64| {
        (p.freq_response(w) - g.freq_response(w)).norm() / g.freq_response(w).norm()
    };
    let band = |p: &Plant| {
        (0..=60)
            .map(|i| w180 * i as f64 / 60.0)
            .map(|w| rel(p, w))
            .fold(0.0, f64::max)
    };
    assert!(band(&m) <= 0.04, "joint band error {}", band(&m));
    assert!(
        rel(&m, w90) <= 0.005 && rel(&m, w180) <= 0.005,
        "{} {}",
        rel(&m, w90),
        rel(&m, w180)
    );
    let sopdt = identify(&plain, &settings(Some(2), 0)).unwrap().plant;
    assert!(
        rel(&m, w90) < 0.5 * rel(&sopdt, w90),
        "at w90: joint {} vs plain {}",
        rel(&m, w90),
        rel(&sopdt, w90)
    );
}
