//! Classical tuning rules (METHODS 20), each with its source. Every rule returns either a
//! controller or a `NotApplicable` outcome with the reason. Rules that need a low-order model
//! reduce the plant themselves (Skogestad's half rule, or an FOPDT fitted to the static gain and
//! the ultimate point when the half rule does not apply) and report the model they used.
//!
//! Rules give filterless PID parameters; conversions between forms are the textbook
//! (filterless) ones, and the derivative filter `N` (default 10) is attached afterwards.

use crate::analysis::analyze_plant;
use crate::controller::{ControllerError, FormParams, Pid, PidForm};
use crate::model::reduce::{as_unstable_fopdt, half_rule, Reduced, ReducedKind};
use crate::model::{Plant, PlantClass};
use crate::sim::relay::{relay_test, Relay};
use serde::Serialize;
use std::f64::consts::PI;

/// The tuning rules.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rule {
    ZnUltimate,
    ZnStep,
    TyreusLuyben,
    AhRelay,
    AhPhaseMargin,
    Imc,
    Simc,
    Amigo,
    Lee,
}

impl Rule {
    pub const ALL: [Rule; 9] = [
        Rule::ZnUltimate,
        Rule::ZnStep,
        Rule::TyreusLuyben,
        Rule::AhRelay,
        Rule::AhPhaseMargin,
        Rule::Imc,
        Rule::Simc,
        Rule::Amigo,
        Rule::Lee,
    ];
    pub fn as_str(&self) -> &'static str {
        match self {
            Rule::ZnUltimate => "zn-ultimate",
            Rule::ZnStep => "zn-step",
            Rule::TyreusLuyben => "tyreus-luyben",
            Rule::AhRelay => "ah-relay",
            Rule::AhPhaseMargin => "ah-phase-margin",
            Rule::Imc => "imc",
            Rule::Simc => "simc",
            Rule::Amigo => "amigo",
            Rule::Lee => "lee",
        }
    }
    pub fn parse(s: &str) -> Option<Rule> {
        Rule::ALL.iter().copied().find(|r| r.as_str() == s)
    }
    /// Where the rule comes from.
    pub fn source(&self) -> &'static str {
        match self {
            Rule::ZnUltimate => "Ziegler & Nichols (1942), Trans. ASME 64, 759-768: ultimate-sensitivity rules",
            Rule::ZnStep => "Ziegler & Nichols (1942), Trans. ASME 64, 759-768: reaction-curve rules, a = K theta/tau",
            Rule::TyreusLuyben => "Tyreus & Luyben (1992), Ind. Eng. Chem. Res. 31, 2625-2628",
            Rule::AhRelay => "Astrom & Hagglund (1984), Automatica 20, 645-651: relay auto-tuning, Ku = 4h/(pi a), then Ziegler-Nichols",
            Rule::AhPhaseMargin => "Astrom & Hagglund (1984), Automatica 20, 645-651: phase-margin design (Ti = 4 Td)",
            Rule::Imc => "Rivera, Morari & Skogestad (1986), Ind. Eng. Chem. Process Des. Dev. 25, 252-265: IMC-PID for FOPDT",
            Rule::Simc => "Skogestad (2003), J. Process Control 13, 291-309: SIMC with the half rule",
            Rule::Amigo => "Astrom & Hagglund (2004), J. Process Control 14, 635-650 (PID); Advanced PID Control (2006), ch. 7 (PI)",
            Rule::Lee => "Lee, Park, Lee & Brosilow (1998), AIChE J. 44, 106-115 (FOPDT); Lee, Lee & Park (2000), Ind. Eng. Chem. Res. 39, 1022-1032 (integrating, unstable)",
        }
    }
}

/// Controller structure for tuning and design.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Structure {
    P,
    Pi,
    Pid,
}

impl Structure {
    pub fn as_str(&self) -> &'static str {
        match self {
            Structure::P => "p",
            Structure::Pi => "pi",
            Structure::Pid => "pid",
        }
    }
    pub fn parse(s: &str) -> Option<Structure> {
        match s {
            "p" => Some(Structure::P),
            "pi" => Some(Structure::Pi),
            "pid" => Some(Structure::Pid),
            _ => None,
        }
    }
}

/// Options of a tuning rule.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TuneOptions {
    pub structure: Structure,
    /// Form of the reported parameters.
    pub form: PidForm,
    /// IMC / Lee closed-loop time constant; default per rule (see [`tune`]).
    pub lambda: Option<f64>,
    /// SIMC closed-loop time constant; default `tau_c = theta`.
    pub tau_c: Option<f64>,
    /// Phase margin (deg) of `ah-phase-margin`; default 45.
    pub phase_margin_deg: f64,
    /// Derivative filter factor attached to the result (default 10).
    pub filter_n: f64,
}

impl Default for TuneOptions {
    fn default() -> Self {
        TuneOptions {
            structure: Structure::Pid,
            form: PidForm::Ideal,
            lambda: None,
            tau_c: None,
            phase_margin_deg: 45.0,
            filter_n: 10.0,
        }
    }
}

/// A tuned controller.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Tuning {
    pub rule: Rule,
    pub structure: Structure,
    /// Parameters in the requested form (filterless conversion).
    pub params: FormParams,
    /// The same controller in ideal form.
    pub ideal: FormParams,
    /// The controller with the derivative filter attached.
    #[serde(skip)]
    pub pid: Pid,
    pub model_used: String,
    pub source: &'static str,
}

/// Outcome of a tuning rule.
#[derive(Clone, Debug, PartialEq)]
pub enum TuneOutcome {
    Tuned(Box<Tuning>),
    NotApplicable { rule: Rule, reason: String },
}

/// Errors (bad options); a rule that does not fit the plant is an outcome, not an error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TuneError {
    #[error("{field} = {value} is invalid: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error(transparent)]
    Controller(#[from] ControllerError),
}

/// Filterless parameters in the rule's native form.
struct Native {
    form: PidForm,
    kc: f64,
    ti: f64,
    td: f64,
    model: String,
}

/// An FOPDT model of the plant: exact or half rule, else fitted to the static gain and the
/// ultimate point (`|G(j wu)| = K/sqrt(1 + tau^2 wu^2)`, phase `-pi`).
pub fn fopdt_model(g: &Plant) -> Result<Reduced, String> {
    match half_rule(g, 1) {
        Ok(r) if r.kind == ReducedKind::Fopdt => return Ok(r),
        Ok(r) => return Ok(r),
        Err(_) => {}
    }
    if g.class() != PlantClass::Stable {
        return Err(
            "no FOPDT model: the half rule needs a stable or integrating plant with real poles"
                .into(),
        );
    }
    let k = g.static_gain().ok_or("no static gain")?;
    let a = analyze_plant(g).map_err(|e| e.to_string())?;
    let (wu, ku) = match (a.ultimate_frequency, a.ultimate_gain) {
        (Some(w), Some(k)) => (w, k),
        _ => return Err("no ultimate point to fit an FOPDT model to".into()),
    };
    let kk = k.abs() * ku;
    if kk <= 1.0 {
        return Err("the ultimate point is inconsistent with an FOPDT model (|K| Ku <= 1)".into());
    }
    let tau = (kk * kk - 1.0).sqrt() / wu;
    let theta = (PI - (tau * wu).atan()) / wu;
    Ok(Reduced {
        kind: ReducedKind::Fopdt,
        gain: k,
        tau1: tau,
        tau2: 0.0,
        theta,
        method: "fit to K and the ultimate point".into(),
    })
}

fn describe(r: &Reduced) -> String {
    r.describe()
}

/// Ultimate gain and period of the plant (the first -180 deg crossing at w > 0).
fn ultimate(g: &Plant) -> Result<(f64, f64), String> {
    match crate::analysis::ultimate_point(g).map_err(|e| e.to_string())? {
        Some((w, k)) => Ok((k, 2.0 * PI / w)),
        None => Err("the plant has no -180 deg crossing (no ultimate point)".into()),
    }
}

/// Ziegler-Nichols ultimate-cycle formulas.
fn zn_cycle(s: Structure, ku: f64, pu: f64) -> (f64, f64, f64) {
    match s {
        Structure::P => (0.5 * ku, f64::INFINITY, 0.0),
        Structure::Pi => (0.45 * ku, pu / 1.2, 0.0),
        Structure::Pid => (0.6 * ku, pu / 2.0, pu / 8.0),
    }
}

/// Apply a tuning rule to a plant.
/// Most samples of the ah-relay rule's simulated relay test.
pub const RELAY_RULE_SAMPLES: usize = 2_000_000;

pub fn tune(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<TuneOutcome, TuneError> {
    if let Some(l) = o.lambda {
        if !(l > 0.0 && l.is_finite()) {
            return Err(TuneError::Invalid {
                field: "lambda",
                value: l,
                reason: "must be > 0",
            });
        }
    }
    if let Some(t) = o.tau_c {
        if !(t >= 0.0 && t.is_finite()) {
            return Err(TuneError::Invalid {
                field: "tau_c",
                value: t,
                reason: "must be >= 0",
            });
        }
    }
    if !(o.filter_n > 0.0) {
        return Err(TuneError::Invalid {
            field: "filter",
            value: o.filter_n,
            reason: "must be > 0 (inf for none)",
        });
    }
    if !(o.phase_margin_deg > 0.0 && o.phase_margin_deg < 90.0) {
        return Err(TuneError::Invalid {
            field: "phase_margin",
            value: o.phase_margin_deg,
            reason: "must be in (0, 90) deg",
        });
    }
    let class = g.class();
    if class != PlantClass::Unstable && low_order_gain(g) < 0.0 {
        // a negative-gain plant: the rules are written for K > 0; tune -G and flip the sign
        let neg = Plant {
            tf: g.tf.scale(-1.0),
            delay: g.delay,
        };
        return tune_signed(&neg, rule, o, true);
    }
    tune_signed(g, rule, o, false)
}

/// The sign-bearing gain of a stable or integrating plant: the ratio of the lowest-order nonzero
/// coefficients of numerator and denominator (the static gain, or the velocity gain of an
/// integrating plant).
fn low_order_gain(g: &Plant) -> f64 {
    let first = |c: &[f64]| c.iter().copied().find(|x| *x != 0.0).unwrap_or(0.0);
    first(g.tf.num.coeffs()) / first(g.tf.den.coeffs())
}

fn tune_signed(
    g: &Plant,
    rule: Rule,
    o: &TuneOptions,
    flip: bool,
) -> Result<TuneOutcome, TuneError> {
    let native = match rule {
        Rule::ZnUltimate | Rule::TyreusLuyben => ultimate_cycle_rule(g, rule, o),
        Rule::AhRelay => ah_relay_rule(g, rule, o),
        Rule::AhPhaseMargin => ah_phase_margin_rule(g, rule, o),
        Rule::ZnStep => reaction_curve_rule(g, rule, o),
        Rule::Imc => imc_rule(g, rule, o),
        Rule::Simc => simc_rule(g, rule, o),
        Rule::Amigo => amigo_rule(g, rule, o),
        Rule::Lee => lee_rule(g, rule, o),
    };
    let native = match native {
        Ok(n) => n,
        Err(NoSettings::Outcome(out)) => return Ok(out),
        Err(NoSettings::Error(e)) => return Err(e),
    };
    let native = if flip {
        Native {
            kc: -native.kc,
            model: format!(
                "{} ; negative plant gain: tuned on -G, controller sign flipped",
                native.model
            ),
            ..native
        }
    } else {
        native
    };
    finish(rule, o, native)
}

/// Why a rule gives no settings: not applicable to the plant (an outcome), or an error.
enum NoSettings {
    Outcome(TuneOutcome),
    Error(TuneError),
}

impl From<TuneError> for NoSettings {
    fn from(e: TuneError) -> Self {
        NoSettings::Error(e)
    }
}

/// The rule does not apply, with the reason.
fn na(rule: Rule, reason: impl Into<String>) -> Result<Native, NoSettings> {
    Err(NoSettings::Outcome(TuneOutcome::NotApplicable {
        rule,
        reason: reason.into(),
    }))
}

/// Ziegler-Nichols ultimate-cycle and Tyreus-Luyben settings from the exact ultimate point.
fn ultimate_cycle_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    let unstable = g.class() == PlantClass::Unstable;
    Ok({
        if unstable {
            return na(
                rule,
                "ultimate-cycle rules are for open-loop stable or integrating plants",
            );
        }
        let (ku, pu) = match ultimate(g) {
            Ok(x) => x,
            Err(e) => return na(rule, e),
        };
        let (kc, ti, td) = if rule == Rule::ZnUltimate {
            zn_cycle(s, ku, pu)
        } else {
            match s {
                Structure::P => return na(rule, "Tyreus-Luyben gives PI and PID settings only"),
                Structure::Pi => (ku / 3.2, 2.2 * pu, 0.0),
                Structure::Pid => (ku / 2.2, 2.2 * pu, pu / 6.3),
            }
        };
        Native {
            form: PidForm::Ideal,
            kc,
            ti,
            td,
            model: format!("ultimate point of the plant: Ku = {ku:.6}, Pu = {pu:.6}"),
        }
    })
}

/// Astrom-Hagglund relay auto-tuner: Ziegler-Nichols settings from a simulated relay test's limit cycle.
fn ah_relay_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    let unstable = g.class() == PlantClass::Unstable;
    Ok({
        if unstable {
            return na(rule, "the relay auto-tuner's Ziegler-Nichols settings are for open-loop stable or integrating plants");
        }
        let (_, pu_est) = match ultimate(g) {
            Ok(x) => x,
            Err(e) => return na(rule, e),
        };
        let relay = Relay::symmetric(1.0);
        let dt = (pu_est / 2000.0).min(if g.delay > 0.0 {
            g.delay / 20.0
        } else {
            f64::INFINITY
        });
        let dt = if g.delay > 0.0 {
            g.delay / (g.delay / dt).ceil()
        } else {
            dt
        };
        let slow = g
            .poles()
            .iter()
            .filter(|p| p.norm() > 0.0)
            .map(|p| 1.0 / p.norm())
            .fold(0.0, f64::max);
        let duration = 20.0 * pu_est + 5.0 * slow;
        let samples = duration / dt;
        let cap = (RELAY_RULE_SAMPLES as f64).min(crate::limits::max_samples() as f64);
        if !(samples <= cap) {
            return na(
                    rule,
                    format!(
                        "the simulated relay test would need {samples:.3e} samples (Pu = {pu_est:.3e} s against a slowest lag of {slow:.3e} s), more than the rule's limit of {cap}"
                    ),
                );
        }
        let rec = relay_test(g, &relay, duration, dt, 0.0, 1).map_err(|_| TuneError::Invalid {
            field: "relay",
            value: dt,
            reason: "relay simulation failed",
        })?;
        let lc = match rec.limit_cycle(&relay) {
            Some(lc) => lc,
            None => return na(rule, "the relay test gave no sustained oscillation"),
        };
        let (kc, ti, td) = zn_cycle(s, lc.ultimate_gain, lc.period);
        Native {
            form: PidForm::Ideal,
            kc,
            ti,
            td,
            model: format!(
                "simulated relay test h = 1: a = {:.6}, Pu = {:.6}, Ku = 4h/(pi a) = {:.6}",
                lc.amplitude, lc.period, lc.ultimate_gain
            ),
        }
    })
}

/// Astrom-Hagglund phase-margin design at the ultimate point (PID) or at the crossover with the required plant phase (PI, P).
fn ah_phase_margin_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    let unstable = g.class() == PlantClass::Unstable;
    let inf = f64::INFINITY;
    Ok({
        if unstable {
            return na(
                rule,
                "the phase-margin design at the ultimate point needs a stable or integrating plant",
            );
        }
        let pm = o.phase_margin_deg.to_radians();
        let a = match analyze_plant(g) {
            Ok(a) => a,
            Err(e) => return na(rule, e.to_string()),
        };
        let (wu, ku) = match (a.ultimate_frequency, a.ultimate_gain) {
            (Some(w), Some(k)) => (w, k),
            _ => return na(rule, "the plant has no ultimate point"),
        };
        match s {
            Structure::Pid => {
                let x = 0.5 * (pm.tan() + (pm.tan().powi(2) + 1.0).sqrt());
                let td = x / wu;
                Native {
                    form: PidForm::Ideal,
                    kc: ku * pm.cos(),
                    ti: 4.0 * td,
                    td,
                    model: format!("ultimate point: Ku = {ku:.6}, wu = {wu:.6}"),
                }
            }
            Structure::Pi | Structure::P => {
                // crossover where arg G = -180 + pm + lag of the PI (Ti = 4/wc: atan(1/4))
                let lag = if s == Structure::Pi {
                    (0.25f64).atan()
                } else {
                    0.0
                };
                let target = -PI + pm + lag;
                let f = |w: f64| {
                    // unwrapped phase: continuous from low frequency
                    phase_unwrapped(g, w) - target
                };
                let (lo, hi) = (wu * 1e-4, wu);
                if f(lo) * f(hi) > 0.0 {
                    return na(rule, "no frequency with the required plant phase");
                }
                let wc = crate::numeric::find_root(
                    |x| f(x.exp()),
                    lo.ln(),
                    hi.ln(),
                    f(lo),
                    f(hi),
                    1e-13,
                )
                .exp();
                let mag = g.freq_response(wc).norm();
                if s == Structure::Pi {
                    Native {
                        form: PidForm::Ideal,
                        kc: 1.0 / (mag * (1.0f64 + 1.0 / 16.0).sqrt()),
                        ti: 4.0 / wc,
                        td: 0.0,
                        model: format!("plant frequency response at wc = {wc:.6}"),
                    }
                } else {
                    Native {
                        form: PidForm::Ideal,
                        kc: 1.0 / mag,
                        ti: inf,
                        td: 0.0,
                        model: format!("plant frequency response at wc = {wc:.6}"),
                    }
                }
            }
        }
    })
}

/// Ziegler-Nichols reaction-curve (step-response) settings from the FOPDT or IPDT model.
fn reaction_curve_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    let inf = f64::INFINITY;
    Ok({
        let m = match fopdt_model(g) {
            Ok(m) => m,
            Err(e) => return na(rule, e),
        };
        let a = match m.kind {
            ReducedKind::Fopdt => m.gain * m.theta / m.tau1,
            ReducedKind::Ipdt => m.gain * m.theta,
            _ => {
                return na(
                    rule,
                    "the reaction-curve rules need an FOPDT or integrating model",
                )
            }
        };
        if m.theta <= 0.0 {
            return na(
                rule,
                "the reaction-curve rules need a delay (a = K theta/tau = 0)",
            );
        }
        let th = m.theta;
        let (kc, ti, td) = match s {
            Structure::P => (1.0 / a, inf, 0.0),
            Structure::Pi => (0.9 / a, th / 0.3, 0.0),
            Structure::Pid => (1.2 / a, 2.0 * th, 0.5 * th),
        };
        Native {
            form: PidForm::Ideal,
            kc,
            ti,
            td,
            model: describe(&m),
        }
    })
}

/// Rivera-Morari-Skogestad IMC-PID settings for an FOPDT model.
fn imc_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    Ok({
        let m = match fopdt_model(g) {
                Ok(m) if m.kind == ReducedKind::Fopdt => m,
                Ok(_) => return na(rule, "the Rivera-Morari-Skogestad IMC-PID rules are for FOPDT models (use lee or simc for integrating plants)"),
                Err(e) => return na(rule, e),
            };
        let (k, tau, th) = (m.gain, m.tau1, m.theta);
        match s {
            Structure::P => return na(rule, "IMC gives PI and PID settings"),
            Structure::Pi => {
                let lam = o.lambda.unwrap_or((1.7 * th).max(0.1 * tau));
                Native {
                    form: PidForm::Ideal,
                    kc: (2.0 * tau + th) / (2.0 * k * lam),
                    ti: tau + th / 2.0,
                    td: 0.0,
                    model: format!("{} ; lambda = {lam}", describe(&m)),
                }
            }
            Structure::Pid => {
                let lam = o.lambda.unwrap_or((0.8 * th).max(0.1 * tau));
                Native {
                    form: PidForm::Ideal,
                    kc: (2.0 * tau + th) / (k * (2.0 * lam + th)),
                    ti: tau + th / 2.0,
                    td: tau * th / (2.0 * tau + th),
                    model: format!("{} ; lambda = {lam}", describe(&m)),
                }
            }
        }
    })
}

/// Skogestad's SIMC settings (series form) from the half-rule model.
fn simc_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    let inf = f64::INFINITY;
    Ok({
        let order = if s == Structure::Pid { 2 } else { 1 };
        let m = match half_rule(g, order) {
            Ok(m) => m,
            Err(e) => return na(rule, e.to_string()),
        };
        let tc = o.tau_c.unwrap_or(m.theta);
        if tc + m.theta <= 0.0 {
            return na(rule, "theta = 0: SIMC needs tau_c > 0 (give --tau-c)");
        }
        let model = format!("{} ; tau_c = {tc}", describe(&m));
        let d = tc + m.theta;
        match m.kind {
            ReducedKind::Fopdt | ReducedKind::Sopdt => {
                let kc = m.tau1 / (m.gain * d);
                let ti = if s == Structure::P {
                    inf
                } else {
                    m.tau1.min(4.0 * d)
                };
                let td = if s == Structure::Pid { m.tau2 } else { 0.0 };
                Native {
                    form: PidForm::Series,
                    kc,
                    ti,
                    td,
                    model,
                }
            }
            ReducedKind::Ipdt | ReducedKind::IntegratingLag => {
                let kc = 1.0 / (m.gain * d);
                let ti = if s == Structure::P { inf } else { 4.0 * d };
                let td = if s == Structure::Pid { m.tau2 } else { 0.0 };
                Native {
                    form: PidForm::Series,
                    kc,
                    ti,
                    td,
                    model,
                }
            }
            ReducedKind::DoubleIntegrator => {
                if s != Structure::Pid {
                    return na(rule, "a double integrator needs PID (SIMC)");
                }
                Native {
                    form: PidForm::Series,
                    kc: 1.0 / (4.0 * m.gain * d * d),
                    ti: 4.0 * d,
                    td: 4.0 * d,
                    model,
                }
            }
            ReducedKind::UnstableFopdt => {
                return na(rule, "SIMC is not defined for unstable plants")
            }
        }
    })
}

/// AMIGO settings (Astrom-Hagglund) for FOPDT and integrating models.
fn amigo_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    Ok({
        let m = match fopdt_model(g) {
            Ok(m) => m,
            Err(e) => return na(rule, e),
        };
        let (k, t, l) = (m.gain, m.tau1, m.theta);
        if l <= 0.0 {
            return na(rule, "AMIGO needs a delay (L > 0)");
        }
        let model = describe(&m);
        match (m.kind, s) {
            (_, Structure::P) => return na(rule, "AMIGO gives PI and PID settings"),
            (ReducedKind::Fopdt, Structure::Pi) => {
                let kc = 0.15 / k + (0.35 - l * t / (l + t).powi(2)) * t / (k * l);
                let ti = 0.35 * l + 13.0 * l * t * t / (t * t + 12.0 * l * t + 7.0 * l * l);
                Native {
                    form: PidForm::Ideal,
                    kc,
                    ti,
                    td: 0.0,
                    model,
                }
            }
            (ReducedKind::Fopdt, Structure::Pid) => {
                let kc = (0.2 + 0.45 * t / l) / k;
                let ti = (0.4 * l + 0.8 * t) / (l + 0.1 * t) * l;
                let td = 0.5 * l * t / (0.3 * l + t);
                Native {
                    form: PidForm::Ideal,
                    kc,
                    ti,
                    td,
                    model,
                }
            }
            (ReducedKind::Ipdt, Structure::Pi) => Native {
                form: PidForm::Ideal,
                kc: 0.35 / (k * l),
                ti: 13.4 * l,
                td: 0.0,
                model,
            },
            (ReducedKind::Ipdt, Structure::Pid) => Native {
                form: PidForm::Ideal,
                kc: 0.45 / (k * l),
                ti: 8.0 * l,
                td: 0.5 * l,
                model,
            },
            _ => return na(rule, "AMIGO needs an FOPDT or integrating model"),
        }
    })
}

/// Lee et al. (2000) IMC-based PID from the FOPDT, IPDT or unstable FOPDT model.
fn lee_rule(g: &Plant, rule: Rule, o: &TuneOptions) -> Result<Native, NoSettings> {
    let s = o.structure;
    let unstable = g.class() == PlantClass::Unstable;
    Ok({
        if s == Structure::P {
            return na(rule, "Lee et al. give PI and PID settings");
        }
        // the model: stable -> FOPDT; integrating -> IPDT; unstable -> unstable FOPDT
        let m = if unstable {
            match as_unstable_fopdt(g) {
                Some(m) => m,
                None => {
                    return na(
                        rule,
                        "Lee et al. (2000) treat unstable FOPDT plants; this plant is not one",
                    )
                }
            }
        } else {
            match fopdt_model(g) {
                Ok(m) if matches!(m.kind, ReducedKind::Fopdt | ReducedKind::Ipdt) => m,
                Ok(_) => return na(rule, "no FOPDT or integrating model"),
                Err(e) => return na(rule, e),
            }
        };
        let mp = m.to_plant().map_err(|_| TuneError::Invalid {
            field: "model",
            value: m.theta,
            reason: "invalid reduced model",
        })?;
        let scale = if m.kind == ReducedKind::Ipdt {
            m.theta
        } else {
            m.theta.max(0.1 * m.tau1)
        };
        let lam = o.lambda.unwrap_or(if scale > 0.0 { scale } else { 1.0 });
        let r = if s == Structure::Pid { 2 } else { 1 };
        let d = match crate::design::imc::design(&mp, lam, r, None) {
            Ok(d) => d,
            Err(e) => return na(rule, e.to_string()),
        };
        let (kc, ti, td) = d.pid();
        if !(ti > 0.0) || !kc.is_finite() {
            return na(
                rule,
                format!("lambda = {lam} gives a non-positive integral time (Ti = {ti})"),
            );
        }
        let td = if s == Structure::Pid {
            td.max(0.0)
        } else {
            0.0
        };
        Native {
            form: PidForm::Ideal,
            kc,
            ti,
            td,
            model: format!("{} ; lambda = {lam}, alpha = {}", describe(&m), d.alpha()),
        }
    })
}

/// Continuous phase of the plant from low frequency (rad).
fn phase_unwrapped(g: &Plant, w: f64) -> f64 {
    let n = 400;
    let lo = w * 1e-4;
    let mut prev = g.freq_response(lo);
    let mut ph = prev.arg();
    for i in 1..=n {
        let wi = lo * (w / lo).powf(i as f64 / n as f64);
        let cur = g.freq_response(wi);
        ph += (cur / prev).arg();
        prev = cur;
    }
    ph
}

fn finish(rule: Rule, o: &TuneOptions, nat: Native) -> Result<TuneOutcome, TuneError> {
    let inf = f64::INFINITY;
    if !(nat.kc.is_finite() && nat.ti > 0.0 && nat.td >= 0.0 && nat.td.is_finite()) {
        return Ok(TuneOutcome::NotApplicable {
            rule,
            reason: format!(
                "the rule gives invalid settings (Kc = {}, Ti = {}, Td = {})",
                nat.kc, nat.ti, nat.td
            ),
        });
    }
    let build = |form: PidForm, kc: f64, ti: f64, td: f64, n: f64| match form {
        PidForm::Ideal => Pid::ideal(kc, ti, td, n),
        PidForm::Parallel => Pid::parallel(kc, ti, td, n),
        PidForm::Series => Pid::series(kc, ti, td, n),
    };
    let filterless = build(nat.form, nat.kc, nat.ti, nat.td, inf)?;
    let params = filterless.in_form(o.form)?;
    let ideal = filterless.in_form(PidForm::Ideal)?;
    // the settings at the 12 significant digits the SPEC prints: the SPEC reads back exactly
    let r = crate::controller::round_sig;
    let mut pid = build(
        o.form,
        r(params.kc),
        r(params.ti),
        r(params.td),
        if params.td > 0.0 { o.filter_n } else { inf },
    )?;
    pid.form = o.form;
    let params = FormParams {
        n: if params.td > 0.0 { o.filter_n } else { inf },
        ..params
    };
    let ideal = FormParams {
        n: if ideal.td > 0.0 { o.filter_n } else { inf },
        ..ideal
    };
    Ok(TuneOutcome::Tuned(Box::new(Tuning {
        rule,
        structure: o.structure,
        params,
        ideal,
        pid,
        model_used: nat.model,
        source: rule.source(),
    })))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tuned(g: &str, rule: Rule, s: Structure) -> Tuning {
        let o = TuneOptions {
            structure: s,
            ..Default::default()
        };
        match tune(&Plant::parse(g).unwrap(), rule, &o).unwrap() {
            TuneOutcome::Tuned(t) => *t,
            TuneOutcome::NotApplicable { reason, .. } => panic!("{g} {rule:?}: {reason}"),
        }
    }

    #[test]
    fn every_rule_names_its_source() {
        // (rule, the authors and year the text begins with, the journal reference that follows)
        let want: [(Rule, &str, &str); 9] = [
            (
                Rule::ZnUltimate,
                "Ziegler & Nichols (1942)",
                "Trans. ASME 64, 759-768",
            ),
            (
                Rule::ZnStep,
                "Ziegler & Nichols (1942)",
                "Trans. ASME 64, 759-768",
            ),
            (
                Rule::TyreusLuyben,
                "Tyreus & Luyben (1992)",
                "Ind. Eng. Chem. Res. 31, 2625-2628",
            ),
            (
                Rule::AhRelay,
                "Astrom & Hagglund (1984)",
                "Automatica 20, 645-651",
            ),
            (
                Rule::AhPhaseMargin,
                "Astrom & Hagglund (1984)",
                "Automatica 20, 645-651",
            ),
            (
                Rule::Imc,
                "Rivera, Morari & Skogestad (1986)",
                "Ind. Eng. Chem. Process Des. Dev. 25, 252-265",
            ),
            (
                Rule::Simc,
                "Skogestad (2003)",
                "J. Process Control 13, 291-309",
            ),
            (
                Rule::Amigo,
                "Astrom & Hagglund (2004)",
                "J. Process Control 14, 635-650",
            ),
            (
                Rule::Lee,
                "Lee, Park, Lee & Brosilow (1998)",
                "AIChE J. 44, 106-115",
            ),
        ];
        assert_eq!(want.len(), Rule::ALL.len());
        for (r, (rule, authors, journal)) in Rule::ALL.iter().zip(want) {
            assert_eq!(*r, rule);
            let src = r.source();
            assert!(
                src.starts_with(authors),
                "{r:?}: '{src}' does not begin with '{authors}'"
            );
            assert!(
                src.contains(journal),
                "{r:?}: '{src}' does not cite '{journal}'"
            );
            assert_eq!(Rule::parse(r.as_str()), Some(*r));
        }
        // Lee's integrating and unstable rules have their own paper
        assert!(Rule::Lee
            .source()
            .contains("Lee, Lee & Park (2000), Ind. Eng. Chem. Res. 39, 1022-1032"));
        // the tuning carries its rule's source
        let g = Plant::parse("exp(-s)/(s+1)^3").unwrap();
        for r in [
            Rule::ZnUltimate,
            Rule::Simc,
            Rule::Amigo,
            Rule::Imc,
            Rule::Lee,
        ] {
            match tune(&g, r, &TuneOptions::default()).unwrap() {
                TuneOutcome::Tuned(t) => assert_eq!(t.source, r.source()),
                other => panic!("{r:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn not_applicable_is_an_outcome() {
        let o = TuneOptions::default();
        let g = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
        assert!(matches!(
            tune(&g, Rule::ZnUltimate, &o).unwrap(),
            TuneOutcome::NotApplicable { .. }
        ));
        assert!(matches!(
            tune(&g, Rule::Simc, &o).unwrap(),
            TuneOutcome::NotApplicable { .. }
        ));
        let t = tuned("exp(-0.4s)/(s-1)", Rule::Lee, Structure::Pid);
        assert!(t.params.kc > 0.0);
    }

    #[test]
    fn simc_series_pid_converts_to_ideal_textbook() {
        let t = tuned("exp(-0.5s)/((2s+1)(0.5s+1))", Rule::Simc, Structure::Pid);
        // series: Kc = 2/(1*(0.5+0.5)) = 2, Ti = min(2, 4) = 2, Td = 0.5; ideal: Kc(1+Td/Ti)
        assert!(
            (t.ideal.kc - 2.5).abs() < 1e-12
                && (t.ideal.ti - 2.5).abs() < 1e-12
                && (t.ideal.td - 0.4).abs() < 1e-12
        );
    }
}
