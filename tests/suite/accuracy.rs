//! Issue 8: every crossing, honest margins, limits included. References: closed-loop
//! characteristic-polynomial roots (nalgebra's eigenvalues of the companion matrix, a code path
//! independent of the crate's roots), closed forms, and a brute-force scan at 10^6 points.

use crate::{bisect, close};
use loopstudio::analysis::{analyze_loop, analyze_plant, OpenLoop};
use loopstudio::controller::Controller;
use loopstudio::model::{Plant, Poly};
use nalgebra::DMatrix;

fn plant(e: &str) -> Plant {
    Plant::parse(e).unwrap()
}

/// Roots of a polynomial (ascending coefficients) by nalgebra's companion eigenvalues.
fn roots_nalgebra(c: &[f64]) -> Vec<num_complex::Complex64> {
    let mut c = c.to_vec();
    while c.last() == Some(&0.0) {
        c.pop();
    }
    let n = c.len() - 1;
    let lead = c[n];
    let mut m = DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        m[(0, i)] = -c[n - 1 - i] / lead;
        if i + 1 < n {
            m[(i + 1, i)] = 1.0;
        }
    }
    m.complex_eigenvalues()
        .iter()
        .map(|z| num_complex::Complex64::new(z.re, z.im))
        .collect()
}

/// Is `den + k num` Hurwitz?
fn stable_at(g: &Plant, k: f64) -> bool {
    let p = g.tf.den.add(&g.tf.num.scale(k));
    roots_nalgebra(p.coeffs()).iter().all(|z| z.re < 0.0)
}

/// The boundaries of every interval are checked at gains 0.1 % inside and outside.
fn check_intervals_by_roots(g: &Plant, intervals: &[[f64; 2]]) {
    for iv in intervals {
        let (a, b) = (iv[0], iv[1]);
        assert!(stable_at(g, a * 1.001 + 1e-12), "inside {a}");
        assert!(stable_at(g, b * 0.999), "inside {b}");
        if a > 0.0 {
            assert!(!stable_at(g, a * 0.999), "outside {a}");
        }
        assert!(!stable_at(g, b * 1.001), "outside {b}");
    }
}

/// Sign changes of Im G (with Re G < 0) on 10^6 log-spaced points: the brute-force count of
/// the phase crossings of a rational plant.
fn brute_force_crossings(g: &Plant, lo: f64, hi: f64) -> usize {
    let n = 1_000_000;
    let mut prev = g.freq_response(lo);
    let mut count = 0;
    for i in 1..=n {
        let w = lo * (hi / lo).powf(i as f64 / n as f64);
        let l = g.freq_response(w);
        if prev.im * l.im < 0.0 && (l.re < 0.0 || prev.re < 0.0) {
            count += 1;
        }
        prev = l;
    }
    count
}

#[test]
fn crossings_with_critical_gains_above_100_are_found() {
    // closed form for exp(-s)/(100s+1): atan(100 w) + w = pi, Ku = sqrt(1 + (100 w)^2)
    let wu = bisect(|w| (100.0 * w).atan() + w - std::f64::consts::PI, 0.1, 3.0);
    let ku = (1.0 + (100.0 * wu).powi(2)).sqrt();
    let a = analyze_plant(&plant("exp(-s)/(100s+1)")).unwrap();
    assert!(close(a.ultimate_frequency.unwrap(), wu, 1e-9));
    assert!(close(a.ultimate_gain.unwrap(), ku, 1e-9));
    assert!(close(wu, 1.57714, 1e-5) && close(ku, 157.717, 1e-5));
    assert_eq!(a.stabilising_gain_intervals.len(), 1);
    assert!(close(a.stabilising_gain_intervals[0][1], ku, 1e-9));
    // the loop analysis of the same plant agrees: k inside and outside by the Nyquist count
    for (k, stable) in [(ku * 0.999, true), (ku * 1.001, false)] {
        let c = Controller::parse(&format!("p:kc={k}")).unwrap();
        assert_eq!(
            analyze_loop(&c, &plant("exp(-s)/(100s+1)"))
                .unwrap()
                .closed_loop_stable,
            stable
        );
    }
    // 1/((s+1)(0.005s+1)^2): Ku = 404.01 at wu = 200.998 (closed form: w^2 = 1/0.005^2 + 2/0.005)
    let g = plant("1/((s+1)(0.005s+1)^2)");
    let a = analyze_plant(&g).unwrap();
    let wu = (1.0f64 / 0.005f64.powi(2) + 2.0 / 0.005).sqrt();
    assert!(
        close(a.ultimate_frequency.unwrap(), wu, 1e-9),
        "{:?}",
        a.ultimate_frequency
    );
    assert!(close(a.ultimate_gain.unwrap(), 404.01, 1e-9));
    check_intervals_by_roots(&g, &a.stabilising_gain_intervals);
}

#[test]
fn plant_intervals_agree_with_characteristic_roots() {
    let cases: [(&str, &[[f64; 2]]); 4] = [
        ("100/(s+10)^2 * (1/(s+1) + 0.5/(s+0.05))", &[[0.0, 15.2394]]),
        (
            "50000*(s^2+2s+100)/((s^2+3s+200)*s*(s+1)*(s+500))",
            &[[0.0, 11.0262]],
        ),
        (
            "2*(s+0.02)(s+0.05)(s+5)(s+10)/((s-0.0005)(s+0.0001)(s+0.01)(s+0.2)(s+1)(s+100)^2)",
            &[[0.17941, 22.798], [15949.6, 724786.0]],
        ),
        ("-7/(s+1)^3", &[[0.0, 1.0 / 7.0]]),
    ];
    for (e, want) in cases {
        let g = plant(e);
        let a = analyze_plant(&g).unwrap();
        assert_eq!(a.stabilising_gain_intervals.len(), want.len(), "{e}: {a:?}");
        for (got, w) in a.stabilising_gain_intervals.iter().zip(want) {
            assert!(
                close(got[0], w[0], 1e-4) && close(got[1], w[1], 1e-4),
                "{e}: {got:?}"
            );
        }
        check_intervals_by_roots(&g, &a.stabilising_gain_intervals);
        let n = a
            .phase_crossings
            .iter()
            .filter(|p| p.frequency > 0.0)
            .count();
        assert_eq!(n, brute_force_crossings(&g, 1e-7, 1e5), "{e}");
        assert!(!a.crossings_truncated);
    }
}

/// Nine lightly damped modes (zeta 0.002 to 0.01): resonances far narrower than any fixed
/// grid. Every boundary is checked against the characteristic roots.
#[test]
fn lightly_damped_18_state_plant() {
    let mut den = Poly::constant(1.0);
    let mut num = Poly::constant(1.0);
    for i in 1..=9 {
        let w = i as f64;
        let z = 0.002 + 0.001 * i as f64;
        den = den.mul(&Poly::new(vec![w * w, 2.0 * z * w, 1.0]));
        if i % 3 == 0 {
            // some zeros between the modes keep the crossings from being trivial
            let wz = w + 0.5;
            num = num.mul(&Poly::new(vec![wz * wz, 2.0 * 0.05 * wz, 1.0]));
        }
    }
    let g = Plant::new(num, den, 0.0).unwrap();
    let a = analyze_plant(&g).unwrap();
    assert!(!a.stabilising_gain_intervals.is_empty());
    let last = a.stabilising_gain_intervals.last().unwrap()[1];
    assert!(last.is_finite(), "{a:?}");
    check_intervals_by_roots(&g, &a.stabilising_gain_intervals);
    let n = a
        .phase_crossings
        .iter()
        .filter(|p| p.frequency > 0.0)
        .count();
    assert_eq!(n, brute_force_crossings(&g, 1e-3, 1e3));
    assert!(n >= 3, "{n}");
}

#[test]
fn no_magnitude_cut_hides_a_margin() {
    // 0.01 (10 - s)/((2 + s)(1 + s)): Im L = 0 at w^2 = 32, L = -1/300 there
    let c = Controller::parse("p:kc=1").unwrap();
    let a = analyze_loop(&c, &plant("0.01*(10-s)/((2+s)(1+s))")).unwrap();
    assert!(a.closed_loop_stable);
    assert!(close(a.gain_margin_upper.unwrap(), 300.0, 1e-9));
    assert!(close(
        a.gain_margin_upper_frequency.unwrap(),
        32f64.sqrt(),
        1e-9
    ));
    assert!(!a.crossings_truncated);
}

#[test]
fn biproper_loop_limits_are_analytic() {
    let c = Controller::parse("p:kc=1").unwrap();
    let g = plant("((s+0.1)^2+1)(s-0.1)/(((s+0.1)^2+4)(s+1))");
    let a = analyze_loop(&c, &g).unwrap();
    assert_eq!(a.gain_crossover_frequencies.len(), 1, "{a:?}");
    // |N(jw)|^2 = |D(jw)|^2 by bisection on the polynomial identity
    let f = |w: f64| g.freq_response(w).norm() - 1.0;
    let wc = bisect(f, 1.0, 3.0);
    assert!(close(a.gain_crossover_frequencies[0], wc, 1e-9));
    assert!(close(wc, 1.623, 1e-3));
    let pm = 180.0 + g.freq_response(wc).arg().to_degrees();
    assert!(close(a.phase_margin_deg.unwrap(), pm, 1e-7));
    assert!(close(pm, 10.5819, 1e-4));
    // 2 s^3 + 1.3 s^2 + 5.2 s + 3.909: Routh 1.3 * 5.2 < 2 * 3.909, unstable
    assert!(!a.closed_loop_stable);
}

#[test]
fn sensitivity_peaks_include_the_limits() {
    let c = Controller::parse("p:kc=1").unwrap();
    let a = analyze_loop(&c, &plant("1/(s+1)")).unwrap();
    // |S| = |jw + 1|/|jw + 2| rises to 1 as w -> inf; |T| = 1/|jw + 2| is 0.5 at w = 0
    assert_eq!(a.ms, Some(1.0));
    assert_eq!(a.ms_frequency, Some(f64::INFINITY));
    assert!(close(a.mt.unwrap(), 0.5, 1e-12));
    assert_eq!(a.mt_frequency, Some(0.0));
    // every loop's Ms is at least 1 when L is strictly proper
    for (e, spec) in [
        ("exp(-s)/(s+1)", "pid:kc=0.5,ti=1,td=0.1,n=10"),
        ("1/(s+1)^3", "pi:kc=0.2,ti=3"),
        ("exp(-0.1s)/(10s+1)", "p:kc=0.1"),
    ] {
        let a = analyze_loop(&Controller::parse(spec).unwrap(), &plant(e)).unwrap();
        assert!(a.ms.unwrap() >= 1.0, "{e}: {:?}", a.ms);
    }
}

/// A loop with three gain crossovers around a resonance: `phase_margin_deg` is the margin of
/// smallest magnitude (allmargin's convention), `phase_margin_min_deg` the most negative one.
#[test]
fn phase_margin_convention() {
    let c = Controller::parse("p:kc=1").unwrap();
    let g = plant("3*(s+3)/((s+1)(s^2+0.05s+9))*exp(-0.05s)");
    let a = analyze_loop(&c, &g).unwrap();
    assert!(a.phase_margins.len() >= 3, "{:?}", a.phase_margins);
    let min_abs = a
        .phase_margins
        .iter()
        .map(|p| p.margin_deg)
        .min_by(|x, y| x.abs().total_cmp(&y.abs()))
        .unwrap();
    let min = a
        .phase_margins
        .iter()
        .map(|p| p.margin_deg)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(a.phase_margin_deg, Some(min_abs));
    assert_eq!(a.phase_margin_min_deg, Some(min));
    // each listed margin is 180 + arg L at its crossover, |L| = 1 there
    for p in &a.phase_margins {
        let l = g.freq_response(p.frequency);
        assert!((l.norm() - 1.0).abs() < 1e-9);
        let want = 180.0 + l.arg().to_degrees();
        let d = (p.margin_deg - want).rem_euclid(360.0);
        assert!(d < 1e-6 || d > 360.0 - 1e-6, "{p:?} {want}");
    }
    assert_eq!(
        a.phase_margin_first_crossover_deg,
        Some(a.phase_margins[0].margin_deg)
    );
}

#[test]
fn delayed_loop_lists_past_every_margin() {
    let g = plant("exp(-s)/(s+1)");
    let c = Controller::parse("pid:kc=1,ti=1,td=0.2,n=10").unwrap();
    let a = analyze_loop(&c, &g).unwrap();
    assert!(a.crossings_truncated);
    let ks = &a.phase_crossover_multipliers;
    let gm = a.gain_margin_upper.unwrap();
    assert!(ks.iter().any(|k| *k > gm));
    // the margin is the boundary: 1 + gm L = 0 at its frequency
    let lp = OpenLoop {
        tf: c.feedback_tf().mul(&g.tf),
        delay: 1.0,
    };
    let l = lp.eval(a.gain_margin_upper_frequency.unwrap());
    assert!((1.0 + gm * l).norm() < 1e-9);
}

/// 1/(s(s+1)) under p:kc=1: y = 1 - exp(-t/2) (cos(w t) + sin(w t)/sqrt 3), w = sqrt(3)/2. The
/// 2 % settling time is the last instant |1 - y| = 0.02 (bisection on the closed form), found
/// inside the step, and also with a fixed horizon.
#[test]
fn settling_time_from_the_continuous_trace() {
    use loopstudio::analysis::StepInput;
    use loopstudio::{simulate, SimSettings};
    let w = 3f64.sqrt() / 2.0;
    let e =
        |t: f64| ((-t / 2.0).exp() * ((w * t).cos() + (w * t).sin() / 3f64.sqrt())).abs() - 0.02;
    let exact = bisect(e, 7.5, 8.5);
    assert!(close(exact, 8.0763, 1e-5));
    let c = Controller::parse("p:kc=1").unwrap();
    let g = plant("1/(s(s+1))");
    let free = simulate(&c, &g, StepInput::Setpoint, &SimSettings::default()).unwrap();
    assert!(
        (free.settling_time.unwrap() - exact).abs() < 1e-5,
        "{:?}",
        free.settling_time
    );
    let fixed = SimSettings {
        horizon: Some(20.0),
        dt: Some(0.001),
        ..SimSettings::default()
    };
    let r = simulate(&c, &g, StepInput::Setpoint, &fixed).unwrap();
    assert!(
        (r.settling_time.unwrap() - exact).abs() < 1e-7,
        "{:?}",
        r.settling_time
    );
}

// ---- relay experiments at the exact switching instants (issue 8 items 8-10) ----

use loopstudio::ident::{identify, read_csv, Experiment, IdentSettings};
use loopstudio::sim::relay::{relay_experiment, Relay, RelayExperiment, RelayRecord};

fn relay_run(g: &str, relay: Relay, dt: f64, duration: f64, sampled: bool) -> RelayRecord {
    let x = RelayExperiment {
        relay,
        integrator: false,
        duration,
        dt,
        noise_std: 0.0,
        seed: 1,
        load: None,
        sampled,
    };
    relay_experiment(&plant(g), &x).unwrap()
}

/// The symmetric limit cycle of a delay-free plant by shooting, independently of the crate's
/// engine: with `u = +h` on a half period `tau`, `x(tau) = -x(0)` gives
/// `x0 = -(I + Phi)^{-1} Gamma h`, and the switching condition `C x0 = 0` fixes `tau`
/// (bisection); the amplitude is the largest `|C x(t)|` on a fine grid of the half period.
fn shooting_limit_cycle(den_desc: &[f64], h: f64, lo: f64, hi: f64) -> (f64, f64) {
    let n = den_desc.len() - 1;
    let lead = den_desc[0];
    // controllable canonical form of 1/den
    let mut a = DMatrix::<f64>::zeros(n, n);
    for i in 0..n - 1 {
        a[(i, i + 1)] = 1.0;
    }
    for j in 0..n {
        a[(n - 1, j)] = -den_desc[n - j] / lead;
    }
    let mut b = DMatrix::<f64>::zeros(n, 1);
    b[(n - 1, 0)] = 1.0 / lead;
    let mut c = DMatrix::<f64>::zeros(1, n);
    c[(0, 0)] = 1.0;
    let prop = |t: f64| {
        let mut big = DMatrix::<f64>::zeros(n + 1, n + 1);
        big.view_mut((0, 0), (n, n)).copy_from(&(&a * t));
        big.view_mut((0, n), (n, 1)).copy_from(&(&b * t));
        let e = big.exp();
        (
            e.view((0, 0), (n, n)).into_owned(),
            e.view((0, n), (n, 1)).into_owned(),
        )
    };
    let x0 = |tau: f64| {
        let (phi, gam) = prop(tau);
        let m = DMatrix::<f64>::identity(n, n) + phi;
        -(m.lu().solve(&(gam * h)).unwrap())
    };
    let tau = bisect(|t| (&c * x0(t))[(0, 0)], lo, hi);
    let x = x0(tau);
    let mut amp: f64 = 0.0;
    for i in 0..=20_000 {
        let t = tau * i as f64 / 20_000.0;
        let (phi, gam) = prop(t);
        amp = amp.max((&c * (phi * &x + gam * h))[(0, 0)].abs());
    }
    (2.0 * tau, amp)
}

#[test]
fn relay_limit_cycle_at_exact_instants_third_order() {
    // (s + 1)(0.005 s + 1)^2 = 2.5e-5 s^3 + 0.010025 s^2 + 1.01 s + 1
    let den = [2.5e-5, 0.010025, 1.01, 1.0];
    let (period, amp) = shooting_limit_cycle(&den, 1.0, 0.012, 0.02);
    assert!(
        close(period, 0.031957, 1e-4) && close(amp, 0.0032583, 1e-4),
        "{period} {amp}"
    );
    for dt in [period / 50.0, 1e-4] {
        let rec = relay_run(
            "1/((s+1)(0.005s+1)^2)",
            Relay::symmetric(1.0),
            dt,
            0.6,
            false,
        );
        let lc = rec.limit_cycle(&Relay::symmetric(1.0)).unwrap();
        assert!(
            close(lc.period, period, 1e-3),
            "dt {dt}: period {}",
            lc.period
        );
        assert!(
            close(lc.amplitude, amp, 1e-3),
            "dt {dt}: amplitude {}",
            lc.amplitude
        );
    }
    // the sampled relay (a relay inside a sampled controller) decides at the samples only
    let dt = 1e-3;
    let rec = relay_run(
        "1/((s+1)(0.005s+1)^2)",
        Relay::symmetric(1.0),
        dt,
        0.6,
        true,
    );
    for (t, _) in &rec.switches {
        assert!(((t / dt) - (t / dt).round()).abs() < 1e-6, "{t}");
    }
    let lc = rec.limit_cycle(&Relay::symmetric(1.0)).unwrap();
    assert!(lc.period > 1.05 * period, "{}", lc.period);
}

/// FOPDT closed forms (METHODS 3): `a = K h (1 - exp(-theta/tau))`,
/// `T = 2 tau ln(2 exp(theta/tau) - 1)`, with a delay that is no whole number of steps.
#[test]
fn relay_with_any_real_delay() {
    let (theta, tau): (f64, f64) = (0.3, 1.0);
    let a = 1.0 - (-theta / tau).exp();
    let p = 2.0 * tau * (2.0 * (theta / tau).exp() - 1.0).ln();
    for dt in [0.007, p / 50.0, 0.0013] {
        let rec = relay_run("exp(-0.3s)/(s+1)", Relay::symmetric(1.0), dt, 20.0, false);
        let lc = rec.limit_cycle(&Relay::symmetric(1.0)).unwrap();
        assert!(
            close(lc.period, p, 1e-3) && close(lc.amplitude, a, 1e-3),
            "dt {dt}: {lc:?}"
        );
    }
    // unstable FOPDT exp(-0.4s)/(s-1): a = h (exp(theta) - 1), T = 2 theta - 2 ln(2 - exp(theta))
    let a = 0.4f64.exp() - 1.0;
    let p = 0.8 - 2.0 * (2.0 - 0.4f64.exp()).ln();
    let rec = relay_run(
        "exp(-0.4s)/(s-1)",
        Relay::symmetric(1.0),
        0.0123,
        20.0,
        false,
    );
    let lc = rec.limit_cycle(&Relay::symmetric(1.0)).unwrap();
    assert!(
        close(lc.period, p, 1e-3) && close(lc.amplitude, a, 1e-3),
        "{lc:?}"
    );
}

/// A logged relay test: u changes at the first sample after each switch. identify recovers the
/// instants from y (the record's own `# switches` comment is not read).
#[test]
fn identification_from_continuously_switched_records() {
    let cases = [
        ("exp(-0.4s)/(s-1)", 0.002, Some(1), 1e-2),
        ("exp(-0.5s)/((s+1)(0.5s+1))", 0.01, Some(2), 5e-3),
        ("exp(-0.5s)/((2s+1)(s+1))", 0.01, None, 5e-3),
    ];
    for (g, dt, order, rel) in cases {
        let rec = relay_run(g, Relay::from_amplitude(1.0, None, 0.0), dt, 40.0, false);
        // the instants really lie between samples
        assert!(rec
            .switches
            .iter()
            .skip(2)
            .all(|(t, _)| ((t / dt) - (t / dt).round()).abs() > 1e-9));
        let x = Experiment::from_columns(rec.t.clone(), rec.u.clone(), rec.y.clone()).unwrap();
        let s = IdentSettings {
            order,
            delay: None,
            q: 0,
            trim: false,
            integrator: false,
            bias_compensation: true,
            numerator: None,
        };
        let r = identify(&x, &s).unwrap();
        let truth = plant(g);
        assert!(
            close(r.plant.delay, truth.delay, rel),
            "{g}: theta {}",
            r.plant.delay
        );
        let (k, kt) = (r.plant.tf.dc_value().unwrap(), truth.tf.dc_value().unwrap());
        assert!(close(k, kt, rel), "{g}: K {k}");
        let mut p: Vec<f64> = r.plant.poles().iter().map(|z| z.re).collect();
        let mut pt: Vec<f64> = truth.poles().iter().map(|z| z.re).collect();
        p.sort_by(f64::total_cmp);
        pt.sort_by(f64::total_cmp);
        assert_eq!(p.len(), pt.len(), "{g}");
        for (a, b) in p.iter().zip(&pt) {
            assert!(close(*a, *b, rel), "{g}: pole {a} vs {b}");
        }
    }
    // the sampled-decision record says so and keeps its instants
    let rec = relay_run("exp(-0.4s)/(s-1)", Relay::symmetric(1.0), 0.002, 20.0, true);
    let mut csv =
        String::from("# relay high = 1, low = -1, hysteresis = 0, decision = sampled\nt,u,y\n");
    for i in 0..rec.t.len() {
        csv.push_str(&format!("{},{},{}\n", rec.t[i], rec.u[i], rec.y[i]));
    }
    let x = read_csv(&csv).unwrap();
    for (a, b) in x.switches.iter().zip(&rec.switches) {
        assert!((a.0 - b.0).abs() < 1e-12, "{a:?} {b:?}");
    }
}

/// The closed-loop count from the ray crossings against a second method on every kind of loop:
/// the characteristic roots (nalgebra) for rational loops, the argument-principle count on the
/// adaptive scan for delayed ones.
#[test]
fn ray_count_agrees_with_the_winding_count() {
    use loopstudio::analysis::{closed_loop_rhp, crossings};
    let plants = [
        "exp(-s)/(s+1)",
        "exp(-0.4s)/(s-1)",
        "exp(-0.5s)/((2s-1)(0.5s+1))",
        "exp(-0.2s)/((s-1)(s-2))",
        "exp(-s)/(s(s+1))",
        "1/(s(s+1)(s+2))",
        "1/(s^2(s+1))",
        "(s+0.5)/(s^2(s+1)(0.1s+1))",
        "exp(-0.1s)*(s+1)/(s^2*(s-1))",
        "-2*exp(-s)/(3s+1)",
        "0.01*(10-s)/((2+s)(1+s))",
        "((s+0.1)^2+1)(s-0.1)/(((s+0.1)^2+4)(s+1))",
        "(2s+1)/(s+3)",
        "(-2s+1)/(s+3)",
        "100/(s+10)^2 * (1/(s+1) + 0.5/(s+0.05))",
        "50000*(s^2+2s+100)/((s^2+3s+200)*s*(s+1)*(s+500))",
        "2*(s+0.02)(s+0.05)(s+5)(s+10)/((s-0.0005)(s+0.0001)(s+0.01)(s+0.2)(s+1)(s+100)^2)",
        "3*(s+3)/((s+1)(s^2+0.05s+9))*exp(-0.05s)",
        "exp(-0.3s)*(s^2+0.02s+4)/((s+1)^2(s^2+0.1s+1))",
    ];
    let mut checked = 0;
    for e in plants {
        let g = plant(e);
        let lp = OpenLoop {
            tf: g.tf.clone(),
            delay: g.delay,
        };
        let cr = crossings(&lp);
        let mut ks: Vec<f64> = cr.phase.iter().map(|(_, l)| 1.0 / l.norm()).collect();
        ks.sort_by(f64::total_cmp);
        let top = ks.last().copied().unwrap_or(1.0);
        let mut probes: Vec<f64> = vec![1e-3, 0.3, 1.0, 3.0];
        for w in ks.windows(2) {
            probes.push((w[0] * w[1]).sqrt());
        }
        if let Some(k) = ks.first() {
            probes.push(0.5 * k);
        }
        for k in probes {
            if k >= top && cr.truncated {
                continue;
            }
            if ks.iter().any(|c| (c / k - 1.0).abs() < 1e-6) {
                continue;
            }
            if g.delay == 0.0 {
                // rational: the characteristic roots decide
                let p = g.tf.den.add(&g.tf.num.scale(k));
                let z = roots_nalgebra(p.coeffs())
                    .iter()
                    .filter(|r| r.re > 0.0)
                    .count();
                assert_eq!(cr.rhp_at(k), Some(z), "{e} at k = {k} (roots)");
                checked += 1;
            } else if let Ok(z) = closed_loop_rhp(&lp.scaled(k)) {
                assert_eq!(cr.rhp_at(k), z, "{e} at k = {k} (scan)");
                checked += 1;
            }
        }
    }
    assert!(checked > 80, "{checked}");
}

/// Poles on the imaginary axis are indented: 1/(s(s^2+4)) under k has s^3 + 4s + k, never
/// Hurwitz (marginal at k = 0, unstable for k > 0); (s+1)/(s^2+1): s^2 + k s + 1 + k, stable
/// for every k > 0.
#[test]
fn plants_with_poles_on_the_imaginary_axis() {
    let a = analyze_plant(&plant("1/(s(s^2+4))")).unwrap();
    assert!(a.stabilising_gain_intervals.is_empty(), "{a:?}");
    let a = analyze_plant(&plant("(s+1)/(s^2+1)")).unwrap();
    assert_eq!(a.stabilising_gain_intervals.len(), 1, "{a:?}");
    assert_eq!(a.stabilising_gain_intervals[0][0], 0.0);
    assert!(a.stabilising_gain_intervals[0][1].is_infinite());
    // with a delay: exp(-0.1s)(s+1)/(s^2+1): stable up to a finite gain (roots of the Pade(8)
    // characteristic polynomial are the second method)
    let g = plant("exp(-0.1s)*(s+1)/(s^2+1)");
    let a = analyze_plant(&g).unwrap();
    assert_eq!(a.stabilising_gain_intervals.len(), 1, "{a:?}");
    let kmax = a.stabilising_gain_intervals[0][1];
    let pade = g.pade(8);
    let stable_pade = |k: f64| {
        let p = pade.den.add(&pade.num.scale(k));
        roots_nalgebra(p.coeffs()).iter().all(|z| z.re < 0.0)
    };
    assert!(
        stable_pade(kmax * 0.99) && !stable_pade(kmax * 1.01),
        "{kmax}"
    );
}

/// METHODS 10.4: the relay bounds the unstable FOPDT only for theta/tau < ln 2 = 0.693: at 0.69
/// the record is a bounded limit cycle, at 0.70 it diverges and says so (CLI: exit 1, no CSV).
/// A loop that slides on the switching surface (no delay) is an error, not a hang.
#[test]
fn relay_stabilisability_boundary_and_chattering() {
    let bounded = relay_run(
        "exp(-0.69s)/(s-1)",
        Relay::symmetric(1.0),
        0.01,
        100.0,
        false,
    );
    assert!(!bounded.diverged);
    assert!(bounded.y.iter().all(|y| y.abs() < 10.0));
    let lc = bounded.limit_cycle(&Relay::symmetric(1.0)).unwrap();
    // a = h (exp(theta) - 1) for the unstable FOPDT (METHODS 3)
    assert!(close(lc.amplitude, 0.69f64.exp() - 1.0, 1e-3), "{lc:?}");
    let divergent = relay_run(
        "exp(-0.70s)/(s-1)",
        Relay::symmetric(1.0),
        0.01,
        100.0,
        false,
    );
    assert!(divergent.diverged);
    let x = RelayExperiment {
        relay: Relay::symmetric(1.0),
        integrator: false,
        duration: 10.0,
        dt: 0.01,
        noise_std: 0.0,
        seed: 1,
        load: None,
        sampled: false,
    };
    let e = relay_experiment(&plant("1/(s-1)"), &x).unwrap_err();
    assert!(e.to_string().contains("chatters"), "{e}");
    // the sampled relay on the same loop is a sampled limit cycle, not an error
    let s = RelayExperiment { sampled: true, ..x };
    assert!(!relay_experiment(&plant("1/(s-1)"), &s).unwrap().diverged);
}
