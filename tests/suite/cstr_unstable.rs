//! The CSTR case end to end (issue 10 item 6; METHODS 13.3) through the bundled
//! `problems/cstr-unstable.toml`: a biased relay on the nonlinear reactor at its unstable middle
//! steady state with a measurement delay of 0.2, the (2,1) model identified from the record, the
//! weighted-ISE PID with the maximum-gain-margin Kc designed on it, and the loop closed on the
//! nonlinear reactor. References: the thesis's tables in METHODS 13.3, the exact linearisation,
//! and an independent simulation of the thesis's own PID.

use loopstudio::studio::scenario::{parse_scenario, run_scenario};
use std::path::Path;

#[test]
fn cstr_identify_design_and_close_the_loop_on_the_nonlinear_reactor() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/problems/cstr-unstable.toml");
    let text = std::fs::read_to_string(path).unwrap();
    let p = parse_scenario(path, &text, Path::new(path).parent().unwrap()).unwrap();
    let res = run_scenario(&p).unwrap();
    assert_eq!(res.len(), 3);
    // the identified controller (h = 0.05)
    let r = &res[0];
    let d = r.derivation.as_ref().expect("a derivation");
    assert!((d.y_e - 2.7517).abs() < 1e-4);
    // METHODS 13.3: G(0) of the model -1.298 (DC ratio -1.265 in the thesis's run; ours from the
    // exact whole periods), the linearisation's -1.315
    assert!(
        (d.identified_static_gain.unwrap() + 1.298).abs() < 5e-3,
        "{d:?}"
    );
    assert!((d.linearisation_static_gain.unwrap() + 1.3146).abs() < 1e-3);
    assert!(d.predicted_period_error.unwrap().abs() < 0.02);
    // the square element's static point: y/u = G(0) of the reactor (a secant over 0.04)
    assert!(
        (d.square_dc_gain.unwrap() + 1.3146).abs() < 0.01,
        "{:?}",
        d.square_dc_gain
    );
    // the design: Ti = 1.287, Td = 0.0847, Kc = 7.407 in the thesis (parameters within 5 %, the
    // criterion is flat); GM_lo = GM_hi (3.44 there); J = 0.741 there, but the thesis's own PID
    // simulates to 0.7338 on its model, and ours must not be worse
    let c = loopstudio::controller::Controller::parse(&d.controller_spec).unwrap();
    let loopstudio::controller::Controller::Pid(pid) = c else {
        panic!("a PID")
    };
    // ideal form: kp = Kc, ki = Kc/Ti, kd = Kc Td
    let (kc, ti, td) = (pid.kp, pid.kp / pid.ki, pid.kd / pid.kp);
    for (got, want, what) in [(kc, 7.407, "Kc"), (ti, 1.287, "Ti"), (td, 0.0847, "Td")] {
        assert!(
            (got - want).abs() <= 0.05 * want,
            "{what} = {got}, thesis {want}"
        );
    }
    let (glo, ghi) = (d.gain_margin_lower.unwrap(), d.gain_margin_upper.unwrap());
    assert!(
        (glo - ghi).abs() < 1e-3 * ghi && (ghi - 3.44).abs() < 0.1,
        "{glo} {ghi}"
    );
    assert!(d.design_objective.unwrap() <= 0.7338 + 1e-3);
    // the closed loop on the nonlinear reactor: stable, offset-free before every next change,
    // x2 in [2.2, 3.4] throughout (no escape), the thesis's peaks (3.303 after +0.3, 2.278 after
    // -0.3, load peaks 0.015/0.016)
    for r in &res {
        assert_eq!(r.status, "ok", "{}: {:?}", r.label, r.reason);
        let tr = r.trace.as_ref().unwrap();
        let (lo, hi) =
            tr.y.iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &y| {
                    (a.min(y), b.max(y))
                });
        assert!(lo > 2.2 && hi < 3.4, "{}: {lo}..{hi}", r.label);
        let at = |t0: f64, t1: f64| -> Vec<f64> {
            tr.t.iter()
                .zip(&tr.y)
                .filter(|(t, _)| **t >= t0 && **t < t1)
                .map(|(_, y)| *y)
                .collect()
        };
        let peak = at(1.0, 40.0).into_iter().fold(f64::NEG_INFINITY, f64::max);
        let dip = at(80.0, 120.0).into_iter().fold(f64::INFINITY, f64::min);
        assert!((peak - 3.303).abs() < 0.015, "{}: peak {peak}", r.label);
        assert!((dip - 2.278).abs() < 0.01, "{}: min {dip}", r.label);
        for (t0, r_end) in [
            (1.0, 3.0517),
            (40.0, 2.7517),
            (80.0, 2.4517),
            (120.0, 2.7517),
        ] {
            let end = *at(t0 + 38.0, t0 + 39.0).last().unwrap();
            assert!(
                (end - r_end).abs() < 1e-4,
                "{}: offset after t = {t0}: {end}",
                r.label
            );
        }
        for (t, pk) in &r.peak_deviations {
            assert!(
                *pk > 0.012 && *pk < 0.018,
                "{}: load peak {pk} at {t}",
                r.label
            );
        }
    }
}

/// Issue 10 item 7: a `[sweep]` over a process parameter (the measurement delay) and a
/// controller placeholder (the relay amplitude `{h}`): every case identifies its own delay; an
/// unknown parameter is refused with its name.
#[test]
fn sweep_over_process_parameters_and_the_relay_amplitude() {
    let text = r#"
[meta]
name = "cstr-sweep"
[process]
model = "cstr-a"
[sweep]
measurement_delay = [0.1, 0.3]
h = [0.05, 0.1]
[[tasks]]
kind = "scenario"
ts = 0.01
duration = 20.0
setpoints = "0:2.7517,1:2.9"
range = [2.0, 3.6]
controllers = ["identified-wise-pid:h={h},duration=40"]
"#;
    let p = parse_scenario("sweep.toml", text, Path::new(".")).unwrap();
    assert_eq!(p.cases.len(), 4);
    let res = run_scenario(&p).unwrap();
    assert_eq!(res.len(), 4);
    for r in &res {
        let case = r.case.as_deref().unwrap();
        let delay: f64 = case
            .split(',')
            .find_map(|kv| kv.strip_prefix("measurement_delay="))
            .unwrap()
            .parse()
            .unwrap();
        let h: f64 = case
            .split(',')
            .find_map(|kv| kv.strip_prefix("h="))
            .unwrap()
            .parse()
            .unwrap();
        let d = r.derivation.as_ref().unwrap();
        assert!(
            (d.relay_high - 1.2 * h).abs() < 1e-12,
            "{case}: {}",
            d.relay_high
        );
        let g = loopstudio::model::Plant::parse(&d.identified).unwrap();
        assert!((g.delay - delay).abs() < 1e-3, "{case}: {}", g.delay);
        assert_eq!(r.status, "ok", "{case}: {:?}", r.reason);
        assert!(r.label.starts_with(case));
    }
    let csv = loopstudio::report::scenario::scenario_csv(&res);
    assert!(csv.starts_with("case,controller,"));
    let bad = text.replace("measurement_delay = [0.1, 0.3]", "Dq = [0.1]");
    let e = parse_scenario("sweep.toml", &bad, Path::new("."))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("Dq") || e.contains("dq"), "{e}");
}
