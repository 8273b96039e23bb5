//! Issue 14: the interval-length choice (METHODS 5.4), the relay test around a P-stabilised
//! inner loop (METHODS 10.4), the validation of identified models (METHODS 12.1 step 5) and the
//! calibration of the covariance band (METHODS 5.3 noise model).

use crate::close;
use loopstudio::ident::{
    identify_with, validate, Experiment, IdentOptions, IdentSettings, WindowChoice,
};
use loopstudio::model::Plant;
use loopstudio::sim::relay::{relay_experiment, Relay, RelayExperiment};

fn exp(relay: Relay, duration: f64, noise: f64, seed: u64) -> RelayExperiment {
    RelayExperiment {
        relay,
        integrator: false,
        duration,
        dt: 0.01,
        noise_std: noise,
        seed,
        load: None,
        sampled: false,
    }
}

fn record(g: &Plant, e: &RelayExperiment) -> Experiment {
    let r = relay_experiment(g, e).unwrap();
    Experiment::from_record(r.t, r.u, r.y, Some(e.relay.hysteresis), false).unwrap()
}

fn settings(order: Option<usize>) -> IdentSettings {
    IdentSettings {
        order,
        delay: None,
        q: 0,
        trim: false,
        integrator: false,
        bias_compensation: true,
        numerator: None,
    }
}

const BIASED: Relay = Relay {
    high: 1.2,
    low: -0.8,
    hysteresis: 0.0,
};

/// METHODS 5.4: SOPDT exp(-0.5s)/((2s+1)(s+1)), sigma_v = 0.03, bias-compensated LS, 4 seeds:
/// the automatic choice picks L in [0.5 P, 2 P], and the errors of (theta, a0, a1, b0) have the
/// table's magnitude (1-3 %; asserted: mean below 5 %, none above 12 %).
#[test]
fn automatic_window_on_the_methods_5_4_case() {
    let g = Plant::parse("exp(-0.5s)/((2s+1)(s+1))").unwrap();
    let truth = [0.5, 0.5, 1.5, 0.5];
    let relay = Relay {
        hysteresis: 0.09,
        ..BIASED
    };
    let o = IdentOptions {
        window: WindowChoice::Auto,
        inner_gain: None,
    };
    let mut errs = Vec::new();
    for seed in 1..=4 {
        let x = record(&g, &exp(relay, 60.0, 0.03, seed));
        let r = identify_with(&x, &settings(Some(2)), &o).unwrap();
        assert_eq!(r.windows.choice, "auto");
        assert_eq!(r.windows.candidates.len(), 4);
        assert!(
            (0.49..=2.01).contains(&r.windows.periods),
            "L/P = {}",
            r.windows.periods
        );
        // the chosen candidate is the one with the smallest score
        let best = r
            .windows
            .candidates
            .iter()
            .min_by(|a, b| a.score.partial_cmp(&b.score).unwrap())
            .unwrap();
        assert_eq!(best.length, r.windows.length);
        let est = [r.fit.theta, r.fit.a[0], r.fit.a[1], r.fit.b[0]];
        for k in 0..4 {
            errs.push(((est[k] - truth[k]) / truth[k]).abs());
        }
    }
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let max = errs.iter().copied().fold(0.0, f64::max);
    eprintln!("window choice: mean relative error {mean:.4}, max {max:.4}");
    assert!(mean < 0.05 && max < 0.12, "mean {mean}, max {max}");
}

/// METHODS 10.4: exp(-0.8s)/(s-1) (theta/tau = 0.8 > ln 2): the relay alone diverges, the relay
/// around the inner loop u = 1.2 (v - y) oscillates, and the plant is recovered within 1 % on K,
/// tau and theta.
#[test]
fn relay_around_a_p_stabilised_inner_loop() {
    let g = Plant::parse("exp(-0.8s)/(s-1)").unwrap();
    let alone = relay_experiment(&g, &exp(BIASED, 40.0, 0.0, 1)).unwrap();
    let ymax = alone.y.iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(
        ymax > 1e3,
        "the relay alone should diverge (max |y| = {ymax})"
    );
    let rec = loopstudio::sim::inner::inner_relay_experiment(&g, &exp(BIASED, 40.0, 0.0, 1), 1.2)
        .unwrap();
    let x = Experiment::from_record(rec.t, rec.u, rec.y, Some(0.0), false).unwrap();
    let o = IdentOptions {
        window: WindowChoice::Period,
        inner_gain: Some(1.2),
    };
    let r = identify_with(&x, &settings(None), &o).unwrap();
    assert_eq!((r.fit.n, r.fit.m), (1, 0));
    // G = (K/tau)/(s - 1/tau) e^{-theta s}: a0 = -1/tau, b0 = K/tau
    let (tau, k) = (-1.0 / r.fit.a[0], -r.fit.b[0] / r.fit.a[0]);
    eprintln!("inner loop: K = {k}, tau = {tau}, theta = {}", r.fit.theta);
    assert!(close(k, 1.0, 0.01) && close(tau, 1.0, 0.01) && close(r.fit.theta, 0.8, 0.01));
    // the model under the same relay and inner loop predicts the measured cycle
    let v = validate(&x, &r, &settings(None), &o);
    let c = v.limit_cycle.unwrap();
    assert!(c.ok && c.period_error.abs() < 1e-3, "{c:?}");
}

/// METHODS 12.1 step 5: an exactly identified model predicts the measured limit cycle to 0.1 %;
/// for exp(-0.4s)/(s-1) under a symmetric relay the prediction also meets the closed form of
/// METHODS 3.5, P = 2 theta - 2 tau ln(2 - e^{theta/tau}), a = K h (e^{theta/tau} - 1).
#[test]
fn predicted_limit_cycle_of_an_exact_model() {
    let cases = [
        ("exp(-0.5s)/((2s+1)(s+1))", BIASED),
        ("exp(-0.4s)/(s-1)", Relay::symmetric(1.0)),
    ];
    for (g, relay) in cases {
        let p = Plant::parse(g).unwrap();
        let x = record(&p, &exp(relay, 40.0, 0.0, 1));
        let o = IdentOptions::default();
        let r = identify_with(&x, &settings(None), &o).unwrap();
        let v = validate(&x, &r, &settings(None), &o);
        let c = v.limit_cycle.expect("a predicted cycle");
        eprintln!("{g}: {c:?} residual {:?}", v.residual);
        assert!(
            c.amplitude_error.abs() < 1e-3 && c.period_error.abs() < 1e-3,
            "{c:?}"
        );
        assert!(v.residual.data_used < 1e-3, "{:?}", v.residual);
        if relay.high == 1.0 {
            let th: f64 = 0.4;
            let per = 2.0 * th - 2.0 * (2.0 - th.exp()).ln();
            let amp = th.exp() - 1.0;
            assert!(
                close(c.predicted_period, per, 1e-3),
                "{} vs {per}",
                c.predicted_period
            );
            // the amplitude is read from the samples (the peak of the unstable FOPDT is a kink,
            // where the parabola through three samples falls short by about dt x slope)
            assert!(
                close(c.predicted_amplitude, amp, 5e-3),
                "{} vs {amp}",
                c.predicted_amplitude
            );
        }
    }
}

/// A wrong model fails the check: the FOPDT of the half rule for the SOPDT (exp(-1s)/(2.5s+1))
/// predicts a cycle more than 2 % off.
#[test]
fn a_wrong_model_fails_the_cycle_check() {
    let p = Plant::parse("exp(-0.5s)/((2s+1)(s+1))").unwrap();
    let x = record(&p, &exp(BIASED, 40.0, 0.0, 1));
    let wrong = Plant::parse("exp(-1s)/(2.5s+1)").unwrap();
    let c = loopstudio::ident::validation::predicted_cycle(
        &x,
        &wrong,
        &settings(None),
        &IdentOptions::default(),
    )
    .unwrap();
    let rf = loopstudio::ident::relay_figures(&x).unwrap();
    let e = ((c.period - rf.period) / rf.period).abs();
    assert!(e > 0.02, "period error {e}");
}

/// The covariance band (METHODS 5.3 noise model): 50 seeded noisy relay tests of
/// exp(-0.4s)/(s-1) (sigma_v = 0.03, where plain LS is nearly unbiased, METHODS 5.3), the
/// switching list recorded with the test (METHODS 3.4; the band covers the measurement noise);
/// the 95 % ellipses contain the true G(jw) at every band frequency in at least 90 % of the runs.
#[test]
fn covariance_band_calibration() {
    let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
    let relay = Relay {
        hysteresis: 0.1,
        ..BIASED
    };
    let (mut inside, mut pointwise, mut points) = (0, 0, 0);
    let runs = 50;
    let mut widths = Vec::new();
    for seed in 1..=runs {
        let rec = relay_experiment(&g, &exp(relay, 25.0, 0.03, seed)).unwrap();
        let x = Experiment {
            t: rec.t,
            u: rec.u,
            y: rec.y,
            switches: rec.switches,
            dt: 0.01,
            hysteresis: Some(0.1),
            square: None,
        };
        let o = IdentOptions::default();
        let s = settings(Some(1));
        let r = identify_with(&x, &s, &o).unwrap();
        let v = validate(&x, &r, &s, &o);
        let band = v.band.expect("a band");
        let last = band.points.last().unwrap();
        widths.push(last.semi_axes[0] / g.freq_response(last.w).norm());
        let mut all = true;
        for (i, pt) in band.points.iter().enumerate() {
            let ok = band.contains(i, g.freq_response(pt.w));
            points += 1;
            pointwise += usize::from(ok);
            all &= ok;
        }
        inside += usize::from(all);
    }
    let rate = inside as f64 / runs as f64;
    eprintln!(
        "band calibration: {inside}/{runs} runs inside everywhere, {pointwise}/{points} points"
    );
    assert!(rate >= 0.9, "coverage {rate}");
    assert!(
        widths.iter().all(|w| *w < 0.1),
        "the band is not vacuous: {widths:?}"
    );
}

/// Issue 13 item 15: an order the data do not support is lowered, with the reason. Clean
/// records of first- and second-order plants fitted at order 3 (all disturbance settings)
/// come back at their true order, with the true parameters; a third-order plant keeps order 3.
#[test]
fn unsupported_orders_are_lowered_with_the_reason() {
    use loopstudio::ident::{band_check, supported_order};
    let o = IdentOptions::default();
    for (g, true_order, duration) in [
        ("exp(-s)/(s+1)", 1, 40.0),
        ("exp(-0.5s)/(s+1)^2", 2, 40.0),
        ("exp(-0.3s)/(s+1)^3", 3, 60.0),
    ] {
        let plant = Plant::parse(g).unwrap();
        let x = record(&plant, &exp(BIASED, duration, 0.0, 1));
        for (q, trim) in [(0, false), (1, true), (3, true)] {
            let s = IdentSettings {
                q,
                trim,
                ..settings(Some(3))
            };
            let r = identify_with(&x, &s, &o).unwrap();
            let (r, red) = supported_order(&x, &s, &o, r);
            assert_eq!(
                r.fit.n,
                true_order,
                "{g} q={q}: {}",
                r.plant.to_expression()
            );
            assert_eq!(red.is_some(), true_order < 3, "{g} q={q}");
            if let Some(red) = &red {
                assert_eq!((red.requested, red.used), (3, true_order));
                assert!(!red.reasons.is_empty());
            }
            assert!(band_check(&r.plant, &x, r.relay.period).is_none());
            assert_eq!(r.plant.rhp_poles(), 0, "{g} q={q}");
            assert!(
                close(r.plant.static_gain().unwrap(), 1.0, 1e-3),
                "{g} q={q}"
            );
            assert!((r.plant.delay - plant.delay).abs() < 1e-3, "{g} q={q}");
        }
    }
}
