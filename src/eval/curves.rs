//! The curves that a case's charts draw, computed by the evaluation so that the report only
//! draws: the step responses of every controller (unit load step at the plant input and unit
//! set-point step, negative feedback), the loop's Nyquist and Bode curves `L = C_y G`, and for an
//! identify task the relay record beside the identified model's open-loop response, the Nyquist
//! curves of the true, identified and describing-function models, and the 95 % ellipses of the
//! identified model's covariance band. Deterministic: the relay test and the validation are rerun
//! with the case's seed.

use super::case::{case_controllers, experiment_for, identify_case, CaseResult};
use super::task::{Case, IdentifyTask, Task};
use crate::analysis::{simulate, OpenLoop, StepInput};
use crate::model::{Plant, PlantClass, Poly, StateSpace, Tf};
use crate::sim::SimSettings;

/// A named curve of `(x, y)` points.
pub type Curve = (String, Vec<(f64, f64)>);

/// The curves of one case's charts.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CaseCurves {
    /// `(t, y)` for a unit load step at the plant input, per controller (up to 1500 points).
    pub load_steps: Vec<Curve>,
    /// `(t, y)` for a unit set-point step, per controller.
    pub setpoint_steps: Vec<Curve>,
    /// `L(jw)` for w in [1e-2, 1e2] where |L| < 4, per controller.
    pub nyquist: Vec<Curve>,
    /// `(w, 20 log10 |L(jw)|)`, per controller.
    pub bode: Vec<Curve>,
    /// The identify task's curves.
    pub ident: Option<IdentCurves>,
}

/// The curves of an identify task's charts.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IdentCurves {
    /// The relay output, the measured output and the identified model driven by the relay output.
    pub record: Vec<Curve>,
    /// `G(jw)` of the true plant, the identified model and the describing-function FOPDT, for
    /// w in [1e-3, 2] w180 where |G| < 10.
    pub nyquist: Vec<Curve>,
    /// The 95 % ellipses of the identified model's frequency response (closed polygons).
    pub band: Vec<Vec<(f64, f64)>>,
}

/// The curves of one case, run with `tasks` (the case's resolved tasks).
pub fn case_curves(case: &Case, tasks: &[Task], r: &CaseResult) -> CaseCurves {
    let ctrls = case_controllers(case, &r.rows);
    let mut out = CaseCurves {
        ident: ident_curves(case, tasks, r),
        ..Default::default()
    };
    for (label, c) in &ctrls {
        for (input, steps) in [
            (StepInput::Load, &mut out.load_steps),
            (StepInput::Setpoint, &mut out.setpoint_steps),
        ] {
            let s = SimSettings {
                record: true,
                ..Default::default()
            };
            if let Some(tr) = simulate(c, &case.plant, input, &s)
                .ok()
                .and_then(|r| r.trace)
            {
                let step = (tr.t.len() / 1500).max(1);
                steps.push((
                    label.clone(),
                    tr.t.iter()
                        .zip(&tr.y)
                        .step_by(step)
                        .map(|(a, b)| (*a, *b))
                        .collect(),
                ));
            }
        }
        let lp = OpenLoop {
            tf: c.feedback_tf().mul(&case.plant.tf),
            delay: case.plant.delay,
        };
        out.nyquist.push((
            label.clone(),
            (0..1500)
                .map(|i| 1e-2 * 1e4f64.powf(i as f64 / 1499.0))
                .map(|w| lp.eval(w))
                .filter(|l| l.norm() < 4.0)
                .map(|l| (l.re, l.im))
                .collect(),
        ));
        out.bode.push((
            label.clone(),
            (0..600)
                .map(|i| 1e-2 * 1e4f64.powf(i as f64 / 599.0))
                .map(|w| (w, 20.0 * lp.eval(w).norm().log10()))
                .collect(),
        ));
    }
    out
}

fn ident_curves(case: &Case, tasks: &[Task], r: &CaseResult) -> Option<IdentCurves> {
    let Some(Task::Identify(it)) = tasks
        .iter()
        .map(|t| t.inner())
        .find(|t| matches!(t, Task::Identify(_)))
    else {
        return None;
    };
    let row = r
        .rows
        .iter()
        .find(|x| x.task == "identify" && x.model.is_some())?;
    let model = Plant::parse(row.model.as_deref().unwrap_or("")).ok()?;
    let x = experiment_for(case, it).ok()?;
    let rec = crate::sim::relay::relay_experiment(&case.plant, &x).ok()?;
    // the model driven by the recorded relay output (open loop), over the first periods for an
    // unstable model (its open-loop response diverges from any rounding)
    let t_show = if model.class() == PlantClass::Unstable {
        (4.0 * row.relay_period.unwrap_or(1.0)).min(x.duration)
    } else {
        x.duration
    };
    let ym = open_loop(&model, &rec.t, &rec.u, x.dt, it.integrator);
    let step = (rec.t.len() / 2000).max(1);
    let pick = |v: &[f64]| {
        rec.t
            .iter()
            .zip(v)
            .step_by(step)
            .filter(|(t, _)| **t <= t_show)
            .map(|(a, b)| (*a, *b))
            .collect::<Vec<_>>()
    };
    let record = vec![
        ("relay output u".to_string(), pick(&rec.u)),
        ("measured y".to_string(), pick(&rec.y)),
        (
            format!("model {}", row.model.clone().unwrap_or_default()),
            pick(&ym),
        ),
    ];
    let mut plants = vec![
        ("true plant".to_string(), case.plant.clone()),
        ("identified".to_string(), model),
    ];
    if let Some(a) = row.atv_model.as_deref().and_then(|e| Plant::parse(e).ok()) {
        plants.push(("describing-function FOPDT".to_string(), a));
    }
    let w180 = crate::analysis::ultimate_point(&case.plant)
        .ok()
        .flatten()
        .map_or(1.0, |u| u.0);
    let nyquist = plants
        .iter()
        .map(|(n, g)| {
            (
                n.clone(),
                (0..=800)
                    .map(|i| 1e-3 * w180 * (2000f64).powf(i as f64 / 800.0))
                    .map(|w| g.freq_response(w))
                    .filter(|z| z.norm() < 10.0)
                    .map(|z| (z.re, z.im))
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    Some(IdentCurves {
        record,
        nyquist,
        band: band_ellipses(case, it),
    })
}

/// The 95 % ellipses of the identified model's covariance band (the validation of the identify
/// task, rerun on the case's record: deterministic): `chi2(2, 0.95)` times the covariance's
/// eigenvalues as squared semi-axes, 49 points each.
fn band_ellipses(case: &Case, it: &IdentifyTask) -> Vec<Vec<(f64, f64)>> {
    let Ok((data, settings, r, _)) = identify_case(case, it) else {
        return vec![];
    };
    let v = crate::ident::validate(&data, &r, &settings, &crate::ident::IdentOptions::default());
    let Some(band) = v.band else {
        return vec![];
    };
    let chi = crate::ident::validation::CHI2_2_95;
    band.points
        .iter()
        .map(|p| {
            let [a, b, c] = p.cov;
            let m = 0.5 * (a + c);
            let d = (0.25 * (a - c) * (a - c) + b * b).sqrt();
            let (l1, l2) = ((m + d).max(0.0), (m - d).max(0.0));
            let phi = 0.5 * (2.0 * b).atan2(a - c);
            let (r1, r2) = ((chi * l1).sqrt(), (chi * l2).sqrt());
            (0..=48)
                .map(|k| {
                    let t = 2.0 * std::f64::consts::PI * k as f64 / 48.0;
                    let (x, y) = (r1 * t.cos(), r2 * t.sin());
                    (
                        p.re + x * phi.cos() - y * phi.sin(),
                        p.im + x * phi.sin() + y * phi.cos(),
                    )
                })
                .collect()
        })
        .collect()
}

/// The open-loop response of `g` to the sampled input `u` (held over each step; the delay rounded
/// to whole steps), for charts.
fn open_loop(g: &Plant, t: &[f64], u: &[f64], dt: f64, integrator: bool) -> Vec<f64> {
    let tf = if integrator {
        g.tf.mul(&Tf {
            num: Poly::constant(1.0),
            den: Poly::s(),
        })
    } else {
        g.tf.clone()
    };
    let Some(ss) = StateSpace::from_tf(&tf) else {
        return vec![0.0; t.len()];
    };
    let n = ss.order();
    let b = nalgebra::DMatrix::from_column_slice(n, 1, ss.b.as_slice());
    let f = crate::sim::discretize::foh(&ss.a, &b, dt);
    let gam = f.g0.column(0).into_owned();
    let nd = (g.delay / dt).round() as usize;
    let mut x = nalgebra::DVector::<f64>::zeros(n);
    let mut out = Vec::with_capacity(t.len());
    for k in 0..t.len() {
        let w = if k >= nd { u[k - nd] } else { 0.0 };
        out.push(ss.c.dot(&x) + ss.d * w);
        x = &f.phi * &x + &gam * w;
    }
    out
}
