//! Properties (proptest): PID form round trips, the exact delay response, and the gain margin
//! as a stability boundary, over random parameters.

use loopstudio::analysis::{analyze_loop, OpenLoop};
use loopstudio::controller::{Controller, Pid, PidForm};
use loopstudio::model::Plant;
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    /// ideal -> parallel -> series -> ideal is the identity on the transfer function.
    #[test]
    fn pid_forms_round_trip(kc in 0.1f64..10.0, ti in 0.5f64..20.0, ratio in 0.0f64..0.2, n in 2.0f64..30.0) {
        let td = ratio * ti;
        let p = Pid::ideal(kc, ti, td, n).unwrap();
        for form in [PidForm::Parallel, PidForm::Series] {
            if let Ok(f) = p.in_form(form) {
                let q = match form { PidForm::Parallel => Pid::parallel(f.kc, f.ti, f.td, f.n), _ => Pid::series(f.kc, f.ti, f.td, f.n) }.unwrap();
                for w in [0.01, 0.3, 2.0, 40.0] {
                    let (a, b) = (q.feedback_tf().eval_jw(w), p.feedback_tf().eval_jw(w));
                    prop_assert!((a - b).norm() <= 1e-9 * (1.0 + b.norm()));
                }
            }
        }
    }

    /// The delay multiplies the response by exactly exp(-j w theta).
    #[test]
    fn delay_response_is_exact(theta in 0.0f64..5.0, tau in 0.1f64..10.0, w in 0.0f64..100.0) {
        let g = Plant::fopdt(1.0, tau, theta).unwrap();
        let r = Plant::fopdt(1.0, tau, 0.0).unwrap();
        let e = num_complex::Complex64::from_polar(1.0, -w * theta);
        prop_assert!((g.freq_response(w) - r.freq_response(w) * e).norm() < 1e-14);
    }

    /// At the upper gain margin of a stable PI loop on an FOPDT the loop passes through -1.
    #[test]
    fn gain_margin_is_a_boundary(theta in 0.1f64..3.0, tau in 0.2f64..5.0, f in 0.2f64..0.9) {
        let g = Plant::fopdt(1.0, tau, theta).unwrap();
        let c = Controller::Pid(Pid::pi(f * tau / theta.max(0.1) * 0.5, tau).unwrap());
        let a = analyze_loop(&c, &g).unwrap();
        prop_assume!(a.closed_loop_stable);
        let (k, w) = (a.gain_margin_upper.unwrap(), a.gain_margin_upper_frequency.unwrap());
        let lp = OpenLoop { tf: c.feedback_tf().mul(&g.tf), delay: g.delay };
        prop_assert!((1.0 + lp.eval(w) * k).norm() < 1e-8);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// The set-point response a load run carries (`y_r = C_r y_d`) is the set-point run's, on
    /// random delayed second-order plants (gains of either sign) under a damped PID with random
    /// set-point weights, and its ISE is Parseval's.
    #[test]
    fn the_carried_setpoint_response_is_the_setpoint_runs(
        k in 0.2f64..50.0, negative in any::<bool>(), tau in 0.05f64..10.0, theta in 0.02f64..4.0,
        b in 0.0f64..1.0, c in 0.0f64..1.0, n in 5.0f64..20.0,
    ) {
        use loopstudio::analysis::{ise_parseval, StepInput};
        use loopstudio::sim::{simulate_load_and_setpoint, SimSettings};
        let k = if negative { -k } else { k };
        let g = Plant::parse(&format!("{k}*exp(-{theta}s)/(({tau}s+1)*(s+1))")).unwrap();
        // a conservative PID (lambda = 2 theta + 1): the loop is stable for every draw
        let kc = (1.0 + tau) / (k * (2.0 * theta + 1.0 + theta));
        let pid = Pid::ideal(kc, 1.0 + tau, tau / (1.0 + tau), n).unwrap();
        let pid = Pid { b, c, ..pid };
        let ctrl = Controller::Pid(pid);
        let a = analyze_loop(&ctrl, &g).unwrap();
        prop_assume!(a.closed_loop_stable);
        let s = SimSettings::default();
        let (_, r) = simulate_load_and_setpoint(&ctrl, &g, &s, true).unwrap();
        let alone = loopstudio::simulate(&ctrl, &g, StepInput::Setpoint, &s).unwrap();
        let p = ise_parseval(&ctrl, &g, StepInput::Setpoint).unwrap();
        let close = |x: f64, y: f64, rel: f64| (x - y).abs() <= rel * y.abs().max(1e-12);
        prop_assert!(close(r.ise.unwrap(), p, 3e-6), "ISE {} against Parseval {p}", r.ise.unwrap());
        prop_assert!(close(r.iae.unwrap(), alone.iae.unwrap(), 2e-5));
        prop_assert!((r.overshoot.unwrap() - alone.overshoot.unwrap()).abs() <= 1e-6);
        prop_assert!(close(r.settling_time.unwrap(), alone.settling_time.unwrap(), 1e-4),
            "settling {:?} against {:?}", r.settling_time, alone.settling_time);
    }
}
