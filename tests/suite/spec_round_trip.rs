//! Issue 15 item 2 (and issue 9 item 2): the SPEC grammar is lossless. Every controller a SPEC
//! can express (the PID forms with their filter, set-point weights b and c, output limits and
//! the tracking time, rational controllers with a set-point prefilter) reads back from its SPEC
//! to exactly the same controller, with identical feedback and set-point frequency responses.

use loopstudio::controller::{tf_expr, Controller, Pid, PidForm};
use loopstudio::model::{Poly, Tf};
use proptest::prelude::*;

const FREQS: [f64; 6] = [1e-3, 0.1, 0.7, 3.0, 40.0, 1e3];

/// `parse(to_spec(c)) == c`, both paths' responses identical, and the SPEC a fixed point.
fn round_trip(c: &Controller) -> Result<String, TestCaseError> {
    let spec = c.to_spec();
    let back = Controller::parse(&spec).map_err(|e| {
        TestCaseError::fail(format!("{c:?} wrote '{spec}', which does not parse: {e}"))
    })?;
    prop_assert_eq!(&back, c, "SPEC '{}'", spec);
    for w in FREQS {
        prop_assert_eq!(
            back.feedback_tf().eval_jw(w),
            c.feedback_tf().eval_jw(w),
            "C at w = {}",
            w
        );
        prop_assert_eq!(
            back.setpoint_tf().eval_jw(w),
            c.setpoint_tf().eval_jw(w),
            "C_r at w = {}",
            w
        );
    }
    prop_assert_eq!(back.to_spec(), spec.clone());
    Ok(spec)
}

/// A number with all 53 bits in use, of either magnitude.
fn wide(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo.ln()..hi.ln()).prop_map(f64::exp)
}

/// A number as a user types it: up to four significant digits.
fn typed(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    wide(lo, hi).prop_map(|x| format!("{x:.3e}").parse().unwrap())
}

fn form() -> impl Strategy<Value = PidForm> {
    prop_oneof![
        Just(PidForm::Ideal),
        Just(PidForm::Parallel),
        Just(PidForm::Series)
    ]
}

/// Structure 0 = P, 1 = PI, 2 = PID.
fn build(form: PidForm, s: u8, kc: f64, ti: f64, td: f64, n: f64) -> Pid {
    let inf = f64::INFINITY;
    let (ti, td, n) = match s {
        0 => (inf, 0.0, inf),
        1 => (ti, 0.0, inf),
        _ => (ti, td, n),
    };
    match form {
        PidForm::Ideal => Pid::ideal(kc, ti, td, n),
        PidForm::Parallel => Pid::parallel(kc, ti, td, n),
        PidForm::Series => Pid::series(kc, ti, td, n),
    }
    .unwrap()
}

/// Weights, limits (none, two-sided, one-sided either way) and the tracking time.
fn extras() -> impl Strategy<Value = (Option<f64>, Option<f64>, u8, f64, f64, Option<f64>)> {
    (
        prop::option::of(0.0f64..1.5),
        prop::option::of(-0.5f64..1.5),
        0u8..4,
        -10.0f64..-0.01,
        0.01f64..10.0,
        prop::option::of(wide(1e-3, 1e3)),
    )
}

fn with_extras(mut p: Pid, e: (Option<f64>, Option<f64>, u8, f64, f64, Option<f64>)) -> Pid {
    let (b, c, lim, lo, hi, tt) = e;
    p.b = b.unwrap_or(1.0);
    p.c = c.unwrap_or(1.0);
    p.limits = match lim {
        0 => None,
        1 => Some((lo, hi)),
        2 => Some((f64::NEG_INFINITY, hi)),
        _ => Some((lo, f64::INFINITY)),
    };
    p.tt = tt;
    p
}

/// Coefficients of a polynomial of degree `deg` with a nonzero leading one.
fn poly(deg: usize) -> impl Strategy<Value = Poly> {
    prop::collection::vec((any::<bool>(), wide(1e-6, 1e6), 0u8..5), deg + 1).prop_map(|c| {
        let n = c.len();
        Poly::new(
            c.into_iter()
                .enumerate()
                .map(|(k, (neg, x, zero))| {
                    let x = if zero == 0 && k + 1 < n { 0.0 } else { x };
                    if neg {
                        -x
                    } else {
                        x
                    }
                })
                .collect(),
        )
    })
}

fn tf(max_deg: usize) -> impl Strategy<Value = Tf> {
    (0..=max_deg, 0..=max_deg)
        .prop_flat_map(|(a, b)| (poly(a), poly(b)))
        .prop_map(|(n, d)| Tf::new(n, d).unwrap())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, .. ProptestConfig::default() })]

    /// Any PID of any form, with parameters that use every bit, and every extra field.
    #[test]
    fn pid_specs_are_lossless(
        form in form(), s in 0u8..3, neg in any::<bool>(), kc in wide(1e-3, 1e3),
        ti_inf in 0u8..5, ti in wide(1e-2, 1e3), ratio in wide(1e-3, 0.25),
        n_inf in 0u8..5, n in wide(1.0, 100.0), e in extras(),
    ) {
        let kc = if neg { -kc } else { kc };
        let ti = if ti_inf == 0 { f64::INFINITY } else { ti };
        let td = ratio * if ti.is_finite() { ti } else { 10.0 };
        let n = if n_inf == 0 { f64::INFINITY } else { n };
        let p = with_extras(build(form, s, kc, ti, td, n), e);
        let spec = round_trip(&Controller::Pid(p.clone()))?;
        // the kind follows the structure
        let kind = match (p.ki == 0.0, p.kd == 0.0 && p.tf == 0.0) {
            (true, true) => "p:",
            (false, true) => "pi:",
            _ => "pid:",
        };
        // (a form that does not read back exactly is written as the canonical gains)
        prop_assert!(spec.starts_with(kind) || spec.starts_with("pid:kp="), "{}", spec);
        prop_assert_eq!(spec.contains(",tt="), p.tt.is_some(), "{}", spec);
        prop_assert_eq!(spec.contains(",b="), p.b != 1.0, "{}", spec);
        prop_assert_eq!(spec.contains(",form="), p.form != PidForm::Ideal, "{}", spec);
    }

    /// What a user types reads back, and is written back the way it was typed (twelve digits
    /// that round to the typed numbers), in the form it was typed in.
    #[test]
    fn typed_pid_specs_are_written_as_typed(
        form in form(), kc in typed(1e-2, 1e2), ti in typed(0.1, 100.0),
        ratio in typed(0.01, 0.2), n in typed(2.0, 50.0), b in typed(0.1, 1.0),
    ) {
        let td: f64 = format!("{:.3e}", ratio * ti).parse().unwrap();
        let form_key = match form { PidForm::Ideal => String::new(), f => format!(",form={}", f.as_str()) };
        // b = 1 is the default, which the writer leaves out (a draw near 1 rounds to it)
        let b_key = if b == 1.0 { String::new() } else { format!(",b={b}") };
        let typed = format!("pid:kc={kc},ti={ti},td={td},n={n}{form_key}{b_key}");
        let c = Controller::parse(&typed).unwrap();
        let spec = round_trip(&c)?;
        if form != PidForm::Series {
            // the ideal and parallel parameters are the typed ones (series: exact conversions of
            // a typed series PID can need more digits)
            prop_assert_eq!(&spec, &typed);
        }
        prop_assert!(spec.starts_with("pid:"), "{}", spec);
    }

    /// Rational controllers, improper and with integrators included, with and without a
    /// set-point prefilter; coefficients of every magnitude and sign.
    #[test]
    fn rational_specs_are_lossless(c in tf(3), f in prop::option::of(tf(2))) {
        prop_assume!(!c.num.is_zero() && f.as_ref().is_none_or(|f| !f.num.is_zero()));
        let mut r = Controller::rational(c.clone());
        if let Controller::Rational { prefilter, .. } = &mut r {
            *prefilter = f.clone();
        }
        let spec = round_trip(&r)?;
        prop_assert_eq!(spec.contains(",prefilter="), f.is_some(), "{}", spec);
        // the expression reads back to the transfer function on its own
        let e = tf_expr(&c);
        let back = Controller::parse(&format!("tf:{e}")).unwrap();
        prop_assert_eq!(back.feedback_tf(), c);
    }
}

/// Typed rational SPECs keep the text the user wrote; the prefilter enters the set-point path
/// only: `C_r = C F`.
#[test]
fn typed_rational_specs_and_the_prefilter_path() {
    for s in [
        "tf:(2s+1)/s",
        "tf:(0.3s^2 + 0.46s + 0.065)/(0.22s^2 + s),prefilter=(0.5s + 1)/(2s + 1)",
    ] {
        let c = Controller::parse(s).unwrap();
        assert_eq!(
            c.to_spec(),
            s.replacen(
                ",prefilter=(0.5s + 1)/(2s + 1)",
                ",prefilter=(0.5*s + 1)/(2*s + 1)",
                1
            )
        );
        assert_eq!(Controller::parse(&c.to_spec()).unwrap(), c);
    }
    let c = Controller::parse("tf:(2s+1)/s,prefilter=1/(s+1)").unwrap();
    for w in [0.1, 1.0, 10.0] {
        let (cw, crw) = (c.feedback_tf().eval_jw(w), c.setpoint_tf().eval_jw(w));
        let f = num_complex::Complex64::new(1.0, w).inv();
        assert!((crw - cw * f).norm() < 1e-14 * cw.norm(), "w {w}");
        assert!((cw - num_complex::Complex64::new(2.0, -1.0 / w)).norm() < 1e-14 * cw.norm());
    }
    for bad in [
        "tf:(2s+1)/s,prefilter=",
        "tf:(2s+1)/s,prefilter=0",
        "tf:(2s+1)/s,prefilter=1/(s+1),prefilter=1",
        "tf:(2s+1)/s,f=1/(s+1)",
        "tf:(2s+1)/s,1/(s+1)",
        "pid:kp=1,ki=1,kd=0.1,tf=0.01,n=10",
        "pid:kc=1,ti=1,tf=0.01",
        "pid:kp=1,tf=-1",
        "p:kc=1,ti=2",
    ] {
        assert!(Controller::parse(bad).is_err(), "{bad}");
    }
}

/// The canonical gains are taken as they are; a PID that no form reproduces exactly is written
/// that way, with its display form kept.
#[test]
fn canonical_gains_spec() {
    let c = Controller::parse("pid:kp=-1.5,ki=-0.25,kd=-0.1,tf=0.02,form=series,b=0").unwrap();
    let p = c.as_pid().unwrap();
    assert_eq!(
        (p.kp, p.ki, p.kd, p.tf, p.b, p.form),
        (-1.5, -0.25, -0.1, 0.02, 0.0, PidForm::Series)
    );
    let p = Pid::ideal(0.1 + 0.2, 3.0_f64.sqrt(), 0.1, 7.0).unwrap();
    let spec = Controller::Pid(p.clone()).to_spec();
    let back = Controller::parse(&spec).unwrap();
    assert_eq!(back.as_pid().unwrap(), &p, "{spec}");
}

/// Designs: the optimal PID and the robust PID with its set-point prefilter (issue 9 item 2:
/// the prefilter was dropped) come back from their SPECs unchanged, and the set-point response
/// of the SPEC's controller is the design's.
#[test]
fn designed_controllers_survive_their_specs() {
    use loopstudio::analysis::StepInput;
    use loopstudio::design::optimal::{design, DesignSpec, DesignStructure, Method};
    use loopstudio::design::problem::{Constraint, Criterion, Disturbance, Objective};
    use loopstudio::model::Plant;
    use loopstudio::{simulate, SimSettings};
    let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
    let mut s = DesignSpec::new(
        DesignStructure::Pid,
        Objective {
            criterion: Criterion::Iae,
            disturbance: Disturbance::Load,
        },
        vec![Constraint::parse("overshoot<=0.05").unwrap()],
    );
    s.method = Method::Robust;
    let out = design(&g, &s).unwrap();
    let c = out.controller.clone().unwrap();
    let spec = c.to_spec();
    assert!(
        spec.starts_with("tf:") && spec.contains(",prefilter="),
        "{spec}"
    );
    let back = Controller::parse(&spec).unwrap();
    assert_eq!(back, c);
    let sp = simulate(&back, &g, StepInput::Setpoint, &SimSettings::default()).unwrap();
    assert!(sp.overshoot.unwrap() <= 0.05 + 1e-6, "{:?}", sp.overshoot);
    assert_eq!(sp.overshoot, out.setpoint.as_ref().unwrap().overshoot);
    // the optimal PID
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let s = DesignSpec::new(
        DesignStructure::Pid,
        Objective {
            criterion: Criterion::Ise,
            disturbance: Disturbance::Load,
        },
        vec![Constraint::parse("ms<=1.6").unwrap()],
    );
    let c = design(&g, &s).unwrap().controller.unwrap();
    assert_eq!(
        Controller::parse(&c.to_spec()).unwrap(),
        c,
        "{}",
        c.to_spec()
    );
}
