//! The step growth of the simulation (issue 12): steps of `2^level` base steps,
//! the level rising where the controller output is smooth and falling where the stretch of the
//! delay line a step reads is not (a kick's echo). Checked against the Parseval ISE (an
//! independent frequency-domain integral) and against the same loop simulated with a fixed
//! step a quarter of the first one (which never doubles), on loops outside the comfort zone:
//! lightly damped, gain above 100, a tiny delay against slow lags, integrating, unstable,
//! negative gain, a biproper plant.

use crate::close;
use loopstudio::analysis::{ise_parseval, StepInput};
use loopstudio::controller::{Controller, Pid};
use loopstudio::design::rules::{tune, Rule, TuneOptions, TuneOutcome};
use loopstudio::model::Plant;
use loopstudio::sim::simulate_load_and_setpoint;
use loopstudio::{simulate, SimSettings};

/// The loops: a controller spec or a rule tuned on the plant.
const LOOPS: [(&str, &str); 8] = [
    ("pid:kc=0.7925,ti=0.8196,td=0.4359,n=10", "exp(-s)/(s+1)"),
    // Ziegler-Nichols on a delay-dominated loop: lightly damped, a ringing tail of 1000 s
    ("zn-ultimate", "exp(-5s)/((0.1s+1)*(s+1))"),
    // SIMC with a tiny delay against slow lags: kc = 100
    ("simc", "exp(-0.05s)/((10s+1)*(s+1))"),
    ("pi:kc=0.4,ti=8", "exp(-1s)/(s*(s+1))"),
    ("pid:kc=1.6,ti=4,td=0.3,n=10", "exp(-0.3s)/(s-1)"),
    (
        "pid:kc=-0.9,ti=1.5,td=0.2,n=10",
        "-1.2*exp(-0.8s)/((s+1)*(0.5s+1))",
    ),
    ("pi:kc=0.3,ti=1", "exp(-0.5s)*(0.5s+1)/(2s+1)"),
    ("pi:kc=0.1,ti=1.5", "exp(-2s)/(s^2+0.4s+1)"),
];

fn controller(spec: &str, g: &Plant) -> Controller {
    let rule = match spec {
        "zn-ultimate" => Rule::ZnUltimate,
        "simc" => Rule::Simc,
        _ => return Controller::parse(spec).unwrap(),
    };
    match tune(g, rule, &TuneOptions::default()).unwrap() {
        TuneOutcome::Tuned(t) => Controller::Pid(t.pid.clone()),
        other => panic!("{other:?}"),
    }
}

#[test]
fn doubled_steps_keep_the_integrals_of_the_fixed_step() {
    let (doubled, _, _) = against_the_fixed_step(&LOOPS, 0.75);
    // the doubling is not a dead branch: most of these runs take far fewer steps
    assert!(doubled >= 4, "{doubled} of 16 runs doubled their step");
}

/// Delay-free loops (a fast lag chain of the AMIGO batch's P5 with lags down to 0.001 s, four
/// equal lags, a non-minimum-phase zero, a lightly damped pair, an integrator, an unstable
/// pole, a static gain of 200, a negative gain, a lag of 1e-5 s): after t = 0 their inputs
/// are constant, so their steps grow with the error's smoothness. Every run takes fewer steps
/// than the first step fixed would (the lightly damped pair and the gain of 200 about half;
/// the 18 runs 27,212 instead of 1,426,142), with the same integrals, overshoot and settling
/// time.
#[test]
fn delay_free_loops_grow_their_steps_too() {
    const FREE: [(&str, &str); 9] = [
        ("simc", "1/((1+s)*(1+0.1*s)*(1+0.01*s)*(1+0.001*s))"),
        ("pid:kc=1.1,ti=2.2,td=0.6,n=10", "1/(s+1)^4"),
        ("pid:kc=0.4,ti=2.5,td=0.5,n=10", "(1-2*s)/(s+1)^3"),
        ("pi:kc=0.05,ti=1", "9/((s+1)*(s^2+0.2*s+9))"),
        ("pid:kc=2,ti=4,td=0.5,n=10", "1/(s*(s+1))"),
        ("pid:kc=3,ti=2,td=0.2,n=10", "1/((s-1)*(0.2s+1))"),
        ("pi:kc=0.01,ti=0.5", "200/((s+1)*(0.5s+1))"),
        (
            "pid:kc=-0.8,ti=2,td=0.3,n=10",
            "-1.5/((s+1)*(0.5s+1)*(0.2s+1))",
        ),
        ("pi:kc=0.6,ti=1.2", "1/((s+1)*(1e-5s+1))"),
    ];
    let (grown, steps, fixed) = against_the_fixed_step(&FREE, 0.7);
    assert_eq!(grown, 18, "{grown} of 18 runs grew their step");
    assert!(steps < 0.05 * fixed, "{steps} steps against {fixed} fixed");
}

/// Each loop's load and set-point responses against the Parseval ISE and a fixed step a
/// quarter of the first; returns how many runs took fewer than `fraction` of the steps of the
/// first step fixed, and the steps taken and that count, summed over the runs.
fn against_the_fixed_step(loops: &[(&str, &str)], fraction: f64) -> (usize, f64, f64) {
    let (mut doubled_somewhere, mut steps, mut fixed) = (0, 0.0, 0.0);
    for &(c, g) in loops {
        let g = Plant::parse(g).unwrap();
        let c = controller(c, &g);
        for input in [StepInput::Load, StepInput::Setpoint] {
            let r = simulate(&c, &g, input, &SimSettings::default()).unwrap();
            assert!(r.stable, "{g:?} {input:?}");
            let fine = SimSettings {
                dt: Some(r.dt / 4.0),
                ..Default::default()
            };
            let f = simulate(&c, &g, input, &fine).unwrap();
            assert_eq!(
                f.steps as f64,
                (f.horizon / f.dt).round(),
                "a fixed step never doubles"
            );
            if (r.steps as f64) < fraction * r.horizon / r.dt {
                doubled_somewhere += 1;
            }
            steps += r.steps as f64;
            fixed += r.horizon / r.dt;
            let p = ise_parseval(&c, &g, input).unwrap();
            let ise = r.ise.unwrap();
            // the default step's own accuracy (about 1e-6) with or without doubling
            assert!(
                close(ise, p, 2e-6),
                "{g:?} {input:?}: ISE {ise} against Parseval {p}"
            );
            let ise_f = f.ise.unwrap();
            assert!(
                close(ise, ise_f, 1e-6),
                "{g:?} {input:?}: ISE {ise} against {ise_f}"
            );
            // the settling test ends both runs where the error is below 1e-6 of its peak, and
            // the tails beyond are estimated from the last slope: IAE and ITAE agree to ~1e-6
            let (iae, iae_f) = (r.iae.unwrap(), f.iae.unwrap());
            assert!(
                close(iae, iae_f, 1e-5),
                "{g:?} {input:?}: IAE {iae} against {iae_f}"
            );
            let (itae, itae_f) = (r.itae.unwrap(), f.itae.unwrap());
            assert!(
                close(itae, itae_f, 1e-4),
                "{g:?} {input:?}: ITAE {itae} against {itae_f}"
            );
            if input == StepInput::Setpoint {
                let (o, o_f) = (r.overshoot.unwrap(), f.overshoot.unwrap());
                assert!(
                    (o - o_f).abs() <= 1e-6 * (1.0 + o_f),
                    "{g:?}: overshoot {o} against {o_f}"
                );
                let (ts, ts_f) = (r.settling_time.unwrap(), f.settling_time.unwrap());
                assert!(close(ts, ts_f, 1e-5), "{g:?}: settling {ts} against {ts_f}");
            }
        }
    }
    (doubled_somewhere, steps, fixed)
}

#[test]
fn a_noisy_or_fixed_horizon_run_keeps_its_step_and_a_recorded_one_its_numbers() {
    let g = Plant::parse("exp(-5s)/((0.1s+1)*(s+1))").unwrap();
    let c = controller("simc", &g);
    for s in [
        SimSettings {
            horizon: Some(30.0),
            ..Default::default()
        },
        SimSettings {
            noise_std: 0.01,
            ..Default::default()
        },
    ] {
        let r = simulate(&c, &g, StepInput::Load, &s).unwrap();
        assert_eq!(r.steps as f64, (r.horizon / r.dt).round(), "{s:?}");
    }
    // recording the trace changes no number; the trace holds every step, times increasing
    let plain = simulate(&c, &g, StepInput::Load, &SimSettings::default()).unwrap();
    let rec = SimSettings {
        record: true,
        ..Default::default()
    };
    let r = simulate(&c, &g, StepInput::Load, &rec).unwrap();
    assert_eq!(
        (r.iae, r.ise, r.itae, r.steps),
        (plain.iae, plain.ise, plain.itae, plain.steps)
    );
    let tr = r.trace.unwrap();
    assert_eq!(tr.t.len(), r.steps + 1);
    assert!(tr.t.windows(2).all(|w| w[1] > w[0]));
    assert!((tr.t[r.steps] - r.horizon).abs() < 1e-9 * r.horizon);
    assert!(r.steps < (r.horizon / r.dt) as usize, "the step doubled");
}

/// Loops whose default-step ISE missed the Parseval ISE before the step rules were revised
/// (issue 12): the old relative error is in each comment. The causes: a load step into a plant
/// of relative degree 1 makes dy/dt jump, which the derivative filter turns into a fast
/// exponential in u (resolved only for set-point kicks before), and a slow plant whose step was
/// floored at slow/20000, far above its derivative filter. `ise_parseval` is an independent
/// frequency-domain integral (its set-point tail was cut 6e-6 short with a delay before the
/// analytic remainder `1/w` of its `1/w^2` tail was added). Held to 2e-6 unless noted.
#[test]
fn the_default_step_meets_the_parseval_ise_where_it_used_to_miss() {
    let cases = [
        // 6.4e-4: a lag of 1000 s, kc = 445, filter 0.044 s, step floored at 0.05 s
        (
            "exp(-s)/(1+1000*s)",
            "pid:kc=445.371659051,ti=3.73050414215,td=0.439300612195,n=10",
            StepInput::Setpoint,
            2e-6,
        ),
        // 7x (ISE 10.67 against 1.3236): a derivative kick of kc N = 50,000 with a filter of
        // 4e-4 s on a lag of 100 s, step floored at 5e-3 s; held to 1e-5 (the floor slow/8e5 is
        // 1.25e-4 s, a third of the filter)
        (
            "exp(-0.5s)/(100s+1)",
            "pid:kc=50,ti=2,td=0.4,n=1000",
            StepInput::Setpoint,
            1e-5,
        ),
        // 5.5e-5: unstable FOPDT, load
        (
            "exp(-0.1s)/(s-1)",
            "pid:kc=10.4428254785,ti=0.1963009365,td=0.0478843350828,n=10",
            StepInput::Load,
            2e-6,
        ),
        // 4.6e-5: FOPDT, load
        (
            "exp(-s)/(s+1)",
            "pid:kc=1.05901954254,ti=0.857373509407,td=0.428373793683,n=10",
            StepInput::Load,
            2e-6,
        ),
        // 2.4e-5 (3.4e-5 with the step rules of the first doubling): integrating, load
        (
            "exp(-0.5s)/s",
            "pid:kc=1.59139155147,ti=0.975377968731,td=0.232218309655,n=10",
            StepInput::Load,
            2e-6,
        ),
        // 2.2e-5: unstable FOPDT, set point with c = 0 (no kick from r, one from dy/dt)
        (
            "exp(-0.4s)/(s-1)",
            "pid:kc=2.259387990950883,ti=1.4538317303821604,td=0.1942986015794405,n=10,c=0",
            StepInput::Setpoint,
            2e-6,
        ),
        // 1.4e-5: a rational controller with a fast pole (0.0072 s), load
        (
            "exp(-0.1s)/(s-1)",
            "tf:(0.4725424822477599*s^2 + 12.08771198092241*s + 38.60275511044183)/(0.007162107341524376*s^2 + s)",
            StepInput::Load,
            2e-6,
        ),
    ];
    for (g, c, input, tol) in cases {
        let g = Plant::parse(g).unwrap();
        let c = Controller::parse(c).unwrap();
        let r = simulate(&c, &g, input, &SimSettings::default()).unwrap();
        let p = ise_parseval(&c, &g, input).unwrap();
        let ise = r.ise.unwrap();
        assert!(
            close(ise, p, tol),
            "{g:?} {input:?}: ISE {ise} against Parseval {p} ({:.1e})",
            (ise - p).abs() / p
        );
    }
}

/// A pure delay of unit gain: |G(jw)| = 1, so the load error `-G/(s(1+L))` and the set-point
/// error `1/(s(1+L))` of a PI (b = 1, no derivative) have the same magnitude at every frequency
/// and, by Parseval, the same ISE. The error jumps at every multiple of the delay (a biproper
/// loop): the old delay line, which kept the jumps only at t = 0 and t = theta, gave 2.52031
/// and 2.52095 (2.5e-4 apart); a fixed step of 1e-3 over 100 s gives 2.5203110.
#[test]
fn a_pure_delay_has_the_same_load_and_set_point_ise() {
    let g = Plant::parse("exp(-2s)").unwrap();
    let c = Controller::parse("pi:kc=0.2,ti=0.6").unwrap();
    let s = SimSettings::default();
    let load = simulate(&c, &g, StepInput::Load, &s).unwrap();
    let sp = simulate(&c, &g, StepInput::Setpoint, &s).unwrap();
    let (a, b) = (load.ise.unwrap(), sp.ise.unwrap());
    assert!(close(a, b, 1e-9), "load ISE {a}, set-point ISE {b}");
    assert!(close(a, 2.520_311_0, 1e-7), "ISE {a}");
}

/// A screening run (the robust design's lambda search ranks by it) takes less than half the
/// steps and stays within 3e-4 of the accurate run's integrals, on the same loops outside the
/// comfort zone; its ISE is held against the Parseval ISE, an independent integral.
#[test]
fn a_screening_run_is_cheaper_and_within_its_stated_accuracy() {
    let (mut accurate_steps, mut screening_steps) = (0usize, 0usize);
    for (c, g) in LOOPS {
        let g = Plant::parse(g).unwrap();
        let c = controller(c, &g);
        for input in [StepInput::Load, StepInput::Setpoint] {
            let r = simulate(&c, &g, input, &SimSettings::default()).unwrap();
            let screening = SimSettings {
                screening: true,
                ..Default::default()
            };
            let s = simulate(&c, &g, input, &screening).unwrap();
            assert!(s.stable && s.settled, "{g:?} {input:?}");
            accurate_steps += r.steps;
            screening_steps += s.steps;
            let p = ise_parseval(&c, &g, input).unwrap();
            let ise = s.ise.unwrap();
            assert!(
                close(ise, p, 3e-4),
                "{g:?} {input:?}: screening ISE {ise} against Parseval {p}"
            );
            let (iae, iae_r) = (s.iae.unwrap(), r.iae.unwrap());
            assert!(
                close(iae, iae_r, 3e-4),
                "{g:?} {input:?}: screening IAE {iae} against {iae_r}"
            );
            // and it is not the accurate run under another name
            assert!(s.dt > r.dt, "{g:?} {input:?}: steps {} and {}", s.dt, r.dt);
        }
    }
    assert!(
        2 * screening_steps < accurate_steps,
        "screening {screening_steps} steps against {accurate_steps}"
    );
}

/// IAE, ISE and ITAE of the default run against a run at a quarter of its first step
/// without step growth (fourth-order method: 256 times more accurate), and the steps.
fn against_fine(g: &Plant, c: &Controller, input: StepInput) -> (f64, f64, f64, usize) {
    let r = simulate(c, g, input, &SimSettings::default()).unwrap();
    let fine = SimSettings {
        dt: Some(r.dt / 4.0),
        horizon: Some(1.5 * r.horizon),
        ..Default::default()
    };
    let f = simulate(c, g, input, &fine).unwrap();
    let rel = |x: Option<f64>, y: Option<f64>| (x.unwrap() - y.unwrap()).abs() / y.unwrap();
    (
        rel(r.iae, f.iae),
        rel(r.ise, f.ise),
        rel(r.itae, f.itae),
        r.steps,
    )
}

#[test]
fn long_steps_between_the_echoes_of_a_derivative_kick() {
    // a delay-dominant loop (theta = 4.27 against lags of 0.117 and 1): the set-point kick
    // of the derivative (Tf = Td/10 = 0.0117) comes back every delay; the base step is
    // 1/20 of 2 Tf, and only the echoes need it. SIMC PID: kc = 1/(k (tau_c + theta)) with
    // tau_c = theta, ti = min(tau1, 4 (tau_c + theta)), td = tau2.
    let g = Plant::parse("exp(-4.266s)/((s+1)*(0.117s+1))").unwrap();
    let c = Controller::Pid(Pid::ideal(1.0 / (2.0 * 4.266), 1.0, 0.117, 10.0).unwrap());
    let (iae, ise, itae, steps) = against_fine(&g, &c, StepInput::Setpoint);
    assert!(
        iae < 1e-6 && ise < 1e-6 && itae < 1e-5,
        "{iae:e} {ise:e} {itae:e}"
    );
    // at the base step throughout it would take horizon / dt = 88 / 1.04e-3, about 85,000
    // steps; with one step for the whole line (doubled once the whole line was smooth) it
    // took 12,636; with short steps only where the echoes are, 946
    assert!(steps < 2000, "{steps}");
    let (iae, ise, itae, _) = against_fine(&g, &c, StepInput::Load);
    assert!(
        iae < 1e-6 && ise < 1e-6 && itae < 1e-5,
        "{iae:e} {ise:e} {itae:e}"
    );
}

#[test]
fn oscillating_errors_keep_their_absolute_integrals() {
    // Ziegler-Nichols on a lag-dominant SOPDT: a lightly damped set-point response whose
    // error crosses zero many times, each crossing inside a step
    let g = Plant::parse("exp(-0.2s)/((3s+1)*(s+1))").unwrap();
    let pa = loopstudio::analyze_plant(&g).unwrap();
    let (ku, wu) = (pa.ultimate_gain.unwrap(), pa.ultimate_frequency.unwrap());
    let pu = 2.0 * std::f64::consts::PI / wu;
    let c = Controller::Pid(Pid::ideal(0.6 * ku, 0.5 * pu, 0.125 * pu, 10.0).unwrap());
    for input in [StepInput::Setpoint, StepInput::Load] {
        let (iae, ise, itae, _) = against_fine(&g, &c, input);
        assert!(
            iae < 1e-6 && ise < 1e-6 && itae < 1e-5,
            "{input:?}: {iae:e} {ise:e} {itae:e}"
        );
    }
    // and the ISE agrees with Parseval's
    let r = simulate(&c, &g, StepInput::Setpoint, &SimSettings::default()).unwrap();
    let p = ise_parseval(&c, &g, StepInput::Setpoint).unwrap();
    assert!(
        (r.ise.unwrap() - p).abs() < 2e-6 * p,
        "{:?} against {p}",
        r.ise
    );
}

/// One load run carries the set-point response (`y_r = C_r y_d`, exact for any linear loop):
/// on the loops above, a PID with set-point weights (`b = 0.5`, `c = 0`: the filter read from
/// the controller's own modes), a one-degree-of-freedom rational controller (`q = -xc`) and a
/// rational one with a prefilter (the filter with states of its own), each set-point metric
/// agrees with the set-point run's and the set-point ISE with Parseval's, in about half the
/// steps of the two runs.
#[test]
fn one_load_run_carries_the_setpoint_response() {
    let mut loops: Vec<(&str, &str)> = LOOPS.to_vec();
    loops.extend([
        (
            "pid:kc=0.7925,ti=0.8196,td=0.4359,n=10,b=0.5,c=0",
            "exp(-s)/(s+1)",
        ),
        (
            "pid:kc=0.005,ti=1,td=0.1,n=10,b=0.3,c=0.5",
            "200*exp(-0.05s)/((s+1)*(0.5s+1))",
        ),
        (
            "tf:(0.6*s+0.5)/(s*(0.1*s+1))",
            "exp(-0.5s)/((s+1)*(0.3s+1))",
        ),
        (
            "tf:(0.6*s+0.5)/(s*(0.1*s+1)),prefilter=1/(0.8*s+1)",
            "exp(-0.5s)/((s+1)*(0.3s+1))",
        ),
    ]);
    let s = SimSettings::default();
    let (mut together, mut apart) = (0usize, 0usize);
    for &(c, g) in &loops {
        let g = Plant::parse(g).unwrap();
        let c = controller(c, &g);
        let (l, r) = simulate_load_and_setpoint(&c, &g, &s, true).unwrap();
        let l_alone = simulate(&c, &g, StepInput::Load, &s).unwrap();
        let r_alone = simulate(&c, &g, StepInput::Setpoint, &s).unwrap();
        assert_eq!(l.steps, r.steps, "{g:?}: one run");
        together += l.steps;
        apart += l_alone.steps + r_alone.steps;
        assert_eq!(r.input, StepInput::Setpoint);
        assert!(r.stable && r.settled, "{g:?}");
        assert_eq!(
            r.total_variation, None,
            "the load run's u is not the set-point run's"
        );
        let p = ise_parseval(&c, &g, StepInput::Setpoint).unwrap();
        let pl = ise_parseval(&c, &g, StepInput::Load).unwrap();
        let (ise, ise_l) = (r.ise.unwrap(), l.ise.unwrap());
        assert!(
            close(ise, p, 2e-6),
            "{g:?}: set-point ISE {ise} against Parseval {p}"
        );
        assert!(
            close(ise_l, pl, 2e-6),
            "{g:?}: load ISE {ise_l} against Parseval {pl}"
        );
        let pairs = [
            ("ISE", r.ise, r_alone.ise, 1e-6),
            ("IAE", r.iae, r_alone.iae, 1e-5),
            ("ITAE", r.itae, r_alone.itae, 1e-4),
            ("settling", r.settling_time, r_alone.settling_time, 1e-4),
            ("load IAE", l.iae, l_alone.iae, 1e-5),
            ("load ITAE", l.itae, l_alone.itae, 1e-4),
        ];
        for (what, a, b, tol) in pairs {
            let (a, b) = (a.unwrap(), b.unwrap());
            assert!(close(a, b, tol), "{g:?}: {what} {a} against {b}");
        }
        let (o, o_alone) = (r.overshoot.unwrap(), r_alone.overshoot.unwrap());
        assert!(
            (o - o_alone).abs() <= 1e-6 * (1.0 + o_alone),
            "{g:?}: overshoot {o} against {o_alone}"
        );
    }
    println!("{together} steps together against {apart} apart");
    assert!(
        (together as f64) < 0.7 * apart as f64,
        "{together} steps together against {apart} apart"
    );
}

/// Settings a load run cannot carry the set-point response under (a fixed step, noise, a
/// delay-free loop) give the two runs, exactly as simulated apart.
#[test]
fn without_a_shared_run_the_two_responses_are_simulated_apart() {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let c = Controller::parse("pid:kc=0.7925,ti=0.8196,td=0.4359,n=10").unwrap();
    let free = Plant::parse("1/((s+1)*(0.5s+1))").unwrap();
    let fixed = SimSettings {
        dt: Some(0.01),
        ..Default::default()
    };
    let noisy = SimSettings {
        noise_std: 0.01,
        horizon: Some(30.0),
        ..Default::default()
    };
    for (g, s) in [(&g, &fixed), (&g, &noisy), (&free, &SimSettings::default())] {
        let (l, r) = simulate_load_and_setpoint(&c, g, s, true).unwrap();
        assert_eq!(l, simulate(&c, g, StepInput::Load, s).unwrap());
        assert_eq!(r, simulate(&c, g, StepInput::Setpoint, s).unwrap());
    }
}

/// A ringing set-point response whose third peak just reaches over the 2 % band (ZN on
/// `exp(-0.08s)/((0.2812s+1)(s+1))`: |e| = 0.020027 at t = 2.268, and on a second loop 0.020048
/// at 2.297) settles after that peak, wherever the steps end: a bump over the band between two
/// step ends inside it counts (the settling time was 1.94 s and 2.01 s when only the ends were
/// tested). Checked against a fixed step an eighth of the first, in one run and in the load
/// run that carries the set-point response.
#[test]
fn a_bump_over_the_band_inside_a_step_counts_for_the_settling_time() {
    for (g, after) in [
        ("exp(-0.07999s)/((0.2812s+1)*(s+1))", 2.268),
        ("exp(-0.05s)/((0.3089s+1)*(s+1))", 2.297),
    ] {
        let g = Plant::parse(g).unwrap();
        let c = controller("zn-ultimate", &g);
        let s = SimSettings::default();
        let r = simulate(&c, &g, StepInput::Setpoint, &s).unwrap();
        let (_, carried) = simulate_load_and_setpoint(&c, &g, &s, true).unwrap();
        let fine = SimSettings {
            dt: Some(r.dt / 8.0),
            horizon: Some(r.horizon),
            ..Default::default()
        };
        let f = simulate(&c, &g, StepInput::Setpoint, &fine).unwrap();
        let want = f.settling_time.unwrap();
        assert!(want > after, "{g:?}: {want}");
        for got in [r.settling_time.unwrap(), carried.settling_time.unwrap()] {
            assert!(
                close(got, want, 2e-5),
                "{g:?}: settling {got} against {want}"
            );
        }
    }
}

/// A set-point response that diverges where the load response does not (an unstable prefilter
/// `1/(s - 0.5)` on a stable loop): the shared run stops there and the two are simulated apart,
/// so the load metrics are the load run's and the set-point run reports its divergence (found
/// in review: the shared run had run on until its filter overflowed).
#[test]
fn a_diverging_carried_setpoint_response_falls_back_to_two_runs() {
    let g = Plant::parse("exp(-0.5s)/((s+1)*(0.3s+1))").unwrap();
    let c = Controller::parse("tf:(s+1)/s,prefilter=1/(s-0.5)").unwrap();
    let s = SimSettings::default();
    let (l, r) = simulate_load_and_setpoint(&c, &g, &s, true).unwrap();
    let l_alone = simulate(&c, &g, StepInput::Load, &s).unwrap();
    assert!(l_alone.stable && l_alone.settled);
    assert_eq!(l, l_alone);
    assert!(!r.stable, "{r:?}");
    assert_eq!((r.ise, r.iae, r.settling_time), (None, None, None));
    assert_eq!(r, simulate(&c, &g, StepInput::Setpoint, &s).unwrap());
}
