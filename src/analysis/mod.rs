//! Loop analysis with the exact delay: closed-loop stability by the Nyquist argument, all gain
//! and phase crossovers (refined), the interval of gain multipliers `k` for which `k L` is
//! stable, phase and delay margins, Ms, Mt, the robustness index `rho = min |1 + L(jw)|`
//! (METHODS 1.3, 10.2, 15), and the Parseval form of the ISE.
//!
//! Conventions: `L = C G`, negative feedback; a phase crossover is a frequency where `L(jw)` is
//! real and negative (w = 0 included when `L(0) < 0`); its critical multiplier is `1/|L|`.
//! `gain_margin_upper = min{k_i > 1}` and `gain_margin_lower = max{k_i < 1}` (null when none):
//! the loop `k L` is stable for every `k` strictly between them, and has imaginary-axis poles at
//! both ends. Phase margin: `min_i (180 + angle L(j w_g,i))`, angles wrapped to (-360, 0].
//! Crossings with `|L| < 1e-2` (multipliers above 100) are not listed: a delay makes them
//! infinitely many.

pub mod crossings;
pub mod relay_cycle;
pub mod response;
pub mod scan;

use crate::controller::Controller;
use crate::model::{Plant, PlantClass, Tf, UnstableType};
use crate::numeric::brent_min_from;
pub use crossings::{crossings, Crossings};
use num_complex::Complex64;
pub use response::{simulate, ResponseError};
pub use scan::{OpenLoop, Scan};
use serde::Serialize;

/// Errors of the analysis (outcomes such as instability are results, not errors).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AnalysisError {
    #[error("the loop C*G is improper (more zeros than poles): add a derivative filter (n)")]
    ImproperLoop,
    #[error("open-loop pole on the imaginary axis at +/-j{frequency}: the Nyquist count needs an indentation there, which is not supported")]
    ImaginaryAxisPole { frequency: f64 },
    #[error(
        "the Nyquist count is inconclusive (Z = {value}): the loop is at the edge of stability"
    )]
    Inconclusive { value: f64 },
    #[error("the closed loop is unstable: {0} has no finite value")]
    UnstableClosedLoop(&'static str),
    #[error("{0}")]
    NotApplicable(String),
    #[error("the loop cannot be analysed in bounded work: {0}")]
    TooLarge(String),
    #[error(
        "a coefficient of the loop is not finite (overflow from {0}): the loop cannot be analysed"
    )]
    NonFinite(&'static str),
}

/// Smallest |L| for which crossings are refined and listed.
pub const MAG_FLOOR: f64 = 1e-2;
/// Gaps between critical multipliers tested for stability (ascending k).
const MAX_GAP_TESTS: usize = 24;

/// A phase crossing of a plant with its critical proportional gain.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PhaseCrossing {
    pub frequency: f64,
    pub critical_gain: f64,
}

/// Phase crossings listed in a result at most (all are used for the margins).
pub const MAX_LISTED_CROSSINGS: usize = 200;

/// A gain crossover and its phase margin.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PhaseMarginAt {
    pub frequency: f64,
    pub margin_deg: f64,
}

/// A frequency in JSON: a number, or the string `"inf"` for the limit at infinity.
pub fn ser_freq<S: serde::Serializer>(w: &f64, s: S) -> Result<S::Ok, S::Error> {
    if w.is_infinite() {
        s.serialize_str("inf")
    } else {
        s.serialize_f64(*w)
    }
}

fn ser_freq_opt<S: serde::Serializer>(w: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match w {
        Some(w) => ser_freq(w, s),
        None => s.serialize_none(),
    }
}

/// Everything `analyze` reports for a loop `L = C G`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LoopAnalysis {
    /// All closed-loop poles in the open left half plane.
    pub closed_loop_stable: bool,
    /// Closed-loop poles on the imaginary axis (`1 + L(jw) = 0` at some w): not stable.
    pub closed_loop_marginal: bool,
    /// Closed-loop RHP poles; null for a neutral loop with infinitely many.
    pub closed_loop_rhp_poles: Option<usize>,
    pub open_loop_rhp_poles: usize,
    pub open_loop_integrators: usize,
    pub gain_margin_upper: Option<f64>,
    pub gain_margin_upper_frequency: Option<f64>,
    pub gain_margin_lower: Option<f64>,
    pub gain_margin_lower_frequency: Option<f64>,
    /// The margin of the crossover whose margin is smallest in absolute value (the convention of
    /// MATLAB's `allmargin` and python-control).
    pub phase_margin_deg: Option<f64>,
    pub phase_margin_frequency: Option<f64>,
    /// The most negative margin over all crossovers (what a `pm>=` design constraint bounds).
    pub phase_margin_min_deg: Option<f64>,
    /// Every gain crossover with its margin, ascending in frequency.
    pub phase_margins: Vec<PhaseMarginAt>,
    pub gain_crossover_frequencies: Vec<f64>,
    pub phase_crossover_frequencies: Vec<f64>,
    /// `1/|L|` at each phase crossover (same order).
    pub phase_crossover_multipliers: Vec<f64>,
    /// True when only the first phase crossings are listed (a delay gives infinitely many).
    pub crossings_truncated: bool,
    /// Conventional margins: GM at the first phase crossover, PM at the first gain crossover.
    pub gain_margin_first_crossing: Option<f64>,
    pub phase_margin_first_crossover_deg: Option<f64>,
    pub delay_margin: Option<f64>,
    /// `sup |S(jw)|` over all w, the limits included; its frequency is `"inf"` in JSON when the
    /// supremum is the limit at infinity.
    pub ms: Option<f64>,
    #[serde(serialize_with = "ser_freq_opt")]
    pub ms_frequency: Option<f64>,
    pub mt: Option<f64>,
    #[serde(serialize_with = "ser_freq_opt")]
    pub mt_frequency: Option<f64>,
    pub robustness_index: f64,
    #[serde(serialize_with = "ser_freq")]
    pub robustness_index_frequency: f64,
    /// For an unstable closed loop: the multipliers `k` for which `k L` is stable.
    pub stabilising_multipliers: Vec<[f64; 2]>,
}

/// Everything `analyze` reports for a plant alone.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PlantAnalysis {
    pub expression: String,
    pub class: PlantClass,
    pub unstable_type: Option<UnstableType>,
    pub rhp_poles: usize,
    pub integrators: usize,
    pub static_gain: Option<f64>,
    pub delay: f64,
    /// `[re, im]` pairs.
    pub poles: Vec<[f64; 2]>,
    pub zeros: Vec<[f64; 2]>,
    pub phase_crossings: Vec<PhaseCrossing>,
    /// True when only the first phase crossings are listed (a delay gives infinitely many).
    pub crossings_truncated: bool,
    /// The first phase crossing at w > 0.
    pub ultimate_frequency: Option<f64>,
    pub ultimate_gain: Option<f64>,
    pub ultimate_period: Option<f64>,
    /// The interval of proportional gains `k > 0` that stabilise the plant (the first one when
    /// there are several), null when no proportional gain does.
    pub stabilising_gain_interval: Option<[f64; 2]>,
    pub stabilising_gain_intervals: Vec<[f64; 2]>,
    pub stabilisable_by_proportional: bool,
}

// The shared root finder and minimiser (`crate::numeric`), also reachable by their old paths.
pub use crate::numeric::{find_root, golden_min};

/// Closed-loop RHP poles of `1 + L`.
pub fn closed_loop_rhp(lp: &OpenLoop) -> Result<Option<usize>, AnalysisError> {
    // refine for the winding only (|L| < 0.5 cannot wind around -1)
    let sc = scan::scan(lp, 0.5)?;
    sc.closed_loop_rhp(lp.delay)
}

/// The intervals of `k > 0` for which `k L` is closed-loop stable (METHODS 10.2): the
/// closed-loop count in each gap between critical multipliers, from the ray crossings (no
/// frequency scan), or by a scan where the ray count is not available. For a delayed loop the
/// gaps up to the last listed multiplier are decided.
pub fn stabilising_multipliers(
    lp: &OpenLoop,
    cr: &Crossings,
) -> Result<Vec<[f64; 2]>, AnalysisError> {
    let mut ks: Vec<f64> = cr
        .phase
        .iter()
        .map(|(_, l)| 1.0 / l.norm())
        .filter(|k| k.is_finite() && *k > 0.0)
        .collect();
    ks.sort_by(f64::total_cmp);
    ks.dedup_by(|a, b| (*a - *b).abs() <= 1e-10 * b.abs());
    let mut edges = vec![0.0];
    edges.extend(ks.iter().copied());
    if !cr.truncated {
        edges.push(f64::INFINITY);
    }
    let mut out: Vec<[f64; 2]> = Vec::new();
    for (i, win) in edges.windows(2).enumerate() {
        let (a, b) = (win[0], win[1]);
        if cr.ray.is_none() && i >= MAX_GAP_TESTS {
            break;
        }
        let k = if a == 0.0 && b.is_infinite() {
            1.0
        } else if a == 0.0 {
            0.5 * b
        } else if b.is_infinite() {
            2.0 * a
        } else {
            (a * b).sqrt()
        };
        let z = match cr.ray {
            Some(_) => cr.rhp_at(k),
            None => closed_loop_rhp(&lp.scaled(k))?,
        };
        if z == Some(0) {
            match out.last_mut() {
                Some(last) if last[1] == a => last[1] = b,
                _ => out.push([a, b]),
            }
        }
    }
    Ok(out)
}

/// Analyse the loop of a controller and a plant.
pub fn analyze_loop(c: &Controller, g: &Plant) -> Result<LoopAnalysis, AnalysisError> {
    if let Controller::Pid(p) = c {
        // kc/ti and kc*td may overflow where kc, ti and td are finite
        if !(p.kp.is_finite() && p.ki.is_finite() && p.kd.is_finite()) {
            return Err(AnalysisError::NonFinite("the PID gains kc/ti or kc*td"));
        }
    }
    let lp = OpenLoop {
        tf: c.feedback_tf().mul(&g.tf),
        delay: g.delay,
    };
    analyze_open_loop(&lp)
}

fn wrap_deg(mut a: f64) -> f64 {
    while a > 0.0 {
        a -= 360.0;
    }
    while a <= -360.0 {
        a += 360.0;
    }
    a
}

/// Margins of a stable loop from its phase crossings: `(upper, its w, lower, its w)`.
fn gain_margins(
    phase: &[(f64, Complex64)],
) -> (Option<f64>, Option<f64>, Option<f64>, Option<f64>) {
    let (mut gmu, mut gmuf, mut gml, mut gmlf) = (None, None, None, None);
    for (w, l) in phase {
        let k = 1.0 / l.norm();
        if k > 1.0 && gmu.is_none_or(|g| k < g) {
            gmu = Some(k);
            gmuf = Some(*w);
        }
        if k < 1.0 && gml.is_none_or(|g| k > g) {
            gml = Some(k);
            gmlf = Some(*w);
        }
    }
    (gmu, gmuf, gml.map(|k| 1.0 / k), gmlf)
}

/// The supremum of |S| and |T| and the infimum of |1 + L| over all frequencies, the limits
/// `w -> 0` and `w -> inf` included (`f64::INFINITY` as the frequency of the limit at infinity).
struct Peaks {
    rho: f64,
    rho_w: f64,
    mt: f64,
    mt_w: f64,
}

fn sensitivity_peaks(lp: &OpenLoop, sc: &Scan, cr: &Crossings) -> Peaks {
    let n = sc.w.len();
    let s_abs: Vec<f64> = sc.l.iter().map(|l| (1.0 + l).norm()).collect();
    let neg_t: Vec<f64> =
        sc.l.iter()
            .zip(&s_abs)
            .map(|(l, s)| -(l.norm() / s))
            .collect();
    // grid minima refined in log w by Brent's method from the grid point (about ten
    // evaluations where golden section took 41, to the same figures)
    let refine_min = |vals: &[f64], f: &dyn Fn(f64) -> f64| -> (f64, f64) {
        let mut idx: Vec<usize> = (0..n)
            .filter(|&i| {
                (i == 0 || vals[i] <= vals[i - 1]) && (i + 1 == n || vals[i] <= vals[i + 1])
            })
            .collect();
        idx.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
        let first = idx.first().copied().unwrap_or(0);
        let mut best = (sc.w[first], vals[first]);
        for &i in idx.iter().take(3) {
            let a = sc.w[i.saturating_sub(1)].ln();
            let b = sc.w[(i + 1).min(n - 1)].ln();
            let (x, v) = if b > a {
                brent_min_from(|x| f(x.exp()), a, b, sc.w[i].ln(), vals[i], 1e-10)
            } else {
                (sc.w[i].ln(), vals[i])
            };
            if v < best.1 {
                best = (x.exp(), v);
            }
        }
        best
    };
    let fs = |w: f64| (1.0 + lp.eval(w)).norm();
    let ft = |w: f64| {
        let l = lp.eval(w);
        -(l.norm() / (1.0 + l).norm())
    };
    let (mut rho_w, mut rho) = refine_min(&s_abs, &fs);
    let (mut mt_w, mut mt_neg) = refine_min(&neg_t, &ft);
    let mut candidate = |w: f64, l: Complex64| {
        let s = (1.0 + l).norm();
        if s < rho {
            rho = s;
            rho_w = w;
        }
        let t = -(l.norm() / s);
        if t < mt_neg {
            mt_neg = t;
            mt_w = w;
        }
    };
    // the limits
    if sc.integrators == 0 {
        if let Some(l0) = lp.tf.dc_value() {
            candidate(0.0, Complex64::new(l0, 0.0));
        }
    }
    // strictly proper: |S| -> 1, |T| -> 0; biproper: L -> l_inf (times the delay's phase, whose
    // worst value -|l_inf| is approached without end)
    let l_inf = sc.l_inf;
    let l_end = if lp.delay > 0.0 {
        Complex64::new(-l_inf.abs(), 0.0)
    } else {
        Complex64::new(l_inf, 0.0)
    };
    candidate(f64::INFINITY, l_end);
    // the delay's tail crossings pass closest to -1
    for (w, l) in &cr.phase {
        if *w > sc.w_tail {
            candidate(*w, *l);
        }
    }
    Peaks {
        rho,
        rho_w,
        mt: -mt_neg,
        mt_w,
    }
}

/// Analyse an open loop `L`.
pub fn analyze_open_loop(lp: &OpenLoop) -> Result<LoopAnalysis, AnalysisError> {
    let sc = scan::scan(lp, MAG_FLOOR)?;
    let cr = crossings(lp);
    // 1 + L = 0 on the imaginary axis: closed-loop poles there, neither stable nor unstable
    let marginal = cr
        .gain
        .iter()
        .chain(&cr.phase)
        .any(|(_, l)| (1.0 + l).norm() <= 1e-9);
    // the count from the ray crossings (exact bookkeeping of every crossing and indentation);
    // the winding count on the scan where it is not available
    let z = match cr.ray {
        Some(_) => cr.rhp_at(1.0),
        None => match sc.closed_loop_rhp(lp.delay) {
            Ok(z) => z,
            Err(_) if marginal => None,
            Err(e) => return Err(e),
        },
    };
    let stable = z == Some(0) && !marginal;
    let ks: Vec<f64> = cr.phase.iter().map(|(_, l)| 1.0 / l.norm()).collect();
    let (gmu, gmuf, gml, gmlf) = if stable {
        gain_margins(&cr.phase)
    } else {
        (None, None, None, None)
    };
    let phase_margins: Vec<PhaseMarginAt> = cr
        .gain
        .iter()
        .map(|(w, l)| PhaseMarginAt {
            frequency: *w,
            margin_deg: 180.0 + wrap_deg(l.arg().to_degrees()),
        })
        .collect();
    // the crossover whose margin is smallest in absolute value (MATLAB allmargin, python-control)
    let pm_at = phase_margins
        .iter()
        .min_by(|a, b| a.margin_deg.abs().total_cmp(&b.margin_deg.abs()));
    let delay_margin = if stable {
        cr.gain
            .iter()
            .map(|(w, l)| {
                let phi = (l.arg() + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI);
                phi / w
            })
            .fold(None, |acc: Option<f64>, x| {
                Some(acc.map_or(x, |a| a.min(x)))
            })
    } else {
        None
    };
    let pk = sensitivity_peaks(lp, &sc, &cr);
    let stabilising = if stable {
        vec![]
    } else {
        stabilising_multipliers(lp, &cr)?
    };
    let listed = cr.phase.len().min(MAX_LISTED_CROSSINGS);
    Ok(LoopAnalysis {
        closed_loop_stable: stable,
        closed_loop_marginal: marginal,
        closed_loop_rhp_poles: z,
        open_loop_rhp_poles: sc.open_rhp,
        open_loop_integrators: sc.integrators,
        gain_margin_upper: gmu,
        gain_margin_upper_frequency: gmuf,
        gain_margin_lower: gml,
        gain_margin_lower_frequency: gmlf,
        phase_margin_deg: pm_at.map(|p| p.margin_deg),
        phase_margin_frequency: pm_at.map(|p| p.frequency),
        phase_margin_min_deg: phase_margins
            .iter()
            .map(|p| p.margin_deg)
            .min_by(f64::total_cmp),
        gain_crossover_frequencies: cr.gain.iter().map(|x| x.0).collect(),
        phase_crossover_frequencies: cr.phase[..listed].iter().map(|x| x.0).collect(),
        phase_crossover_multipliers: ks[..listed].to_vec(),
        crossings_truncated: cr.truncated || listed < cr.phase.len(),
        gain_margin_first_crossing: cr
            .phase
            .iter()
            .find(|(w, _)| *w > 0.0)
            .map(|(_, l)| 1.0 / l.norm()),
        phase_margin_first_crossover_deg: phase_margins.first().map(|p| p.margin_deg),
        phase_margins,
        delay_margin,
        ms: if stable { Some(1.0 / pk.rho) } else { None },
        ms_frequency: if stable { Some(pk.rho_w) } else { None },
        mt: if stable { Some(pk.mt) } else { None },
        mt_frequency: if stable { Some(pk.mt_w) } else { None },
        robustness_index: pk.rho,
        robustness_index_frequency: pk.rho_w,
        stabilising_multipliers: stabilising,
    })
}

/// The ultimate point of a plant, `(frequency, critical gain)` of its first -180 deg crossing at
/// w > 0, without the stabilising-interval tests of [`analyze_plant`].
pub fn ultimate_point(g: &Plant) -> Result<Option<(f64, f64)>, AnalysisError> {
    let lp = OpenLoop {
        tf: g.tf.clone(),
        delay: g.delay,
    };
    scan::structure(&lp)?;
    let cr = crossings(&lp);
    Ok(cr
        .phase
        .iter()
        .find(|(w, _)| *w > 0.0)
        .map(|(w, l)| (*w, 1.0 / l.norm())))
}

/// Analyse a plant alone: class, poles and zeros, -180 deg crossings with their critical
/// proportional gains, the ultimate point and the stabilising proportional-gain intervals.
/// Every crossing counts, whatever its magnitude: the result is that of the loop `k G` for
/// every `k > 0` (the same as `analyze` with `p:kc=k`).
pub fn analyze_plant(g: &Plant) -> Result<PlantAnalysis, AnalysisError> {
    let lp = OpenLoop {
        tf: g.tf.clone(),
        delay: g.delay,
    };
    // poles on the imaginary axis are indented in the ray count (no scan is needed)
    match scan::structure(&lp) {
        Ok(_) | Err(AnalysisError::ImaginaryAxisPole { .. }) => {}
        Err(e) => return Err(e),
    }
    let cr = crossings(&lp);
    let listed = cr.phase.len().min(MAX_LISTED_CROSSINGS);
    let phase_crossings: Vec<PhaseCrossing> = cr.phase[..listed]
        .iter()
        .map(|(w, l)| PhaseCrossing {
            frequency: *w,
            critical_gain: 1.0 / l.norm(),
        })
        .collect();
    let ult = phase_crossings.iter().find(|p| p.frequency > 0.0).copied();
    let intervals = stabilising_multipliers(&lp, &cr)?;
    let pair = |z: &Complex64| [z.re, z.im];
    Ok(PlantAnalysis {
        expression: g.to_expression(),
        class: g.class(),
        unstable_type: g.unstable_type(),
        rhp_poles: g.rhp_poles(),
        integrators: g.integrators(),
        static_gain: g.static_gain(),
        delay: g.delay,
        poles: g.poles().iter().map(pair).collect(),
        zeros: g.zeros().iter().map(pair).collect(),
        phase_crossings,
        crossings_truncated: cr.truncated || listed < cr.phase.len(),
        ultimate_frequency: ult.map(|p| p.frequency),
        ultimate_gain: ult.map(|p| p.critical_gain),
        ultimate_period: ult.map(|p| 2.0 * std::f64::consts::PI / p.frequency),
        stabilising_gain_interval: intervals.first().copied(),
        stabilisable_by_proportional: !intervals.is_empty(),
        stabilising_gain_intervals: intervals,
    })
}

// The step inputs are the simulation's (`crate::sim`), also reachable here by their old path.
pub use crate::sim::StepInput;

/// Whether the step error settles off zero: its final value `lim_{s->0} s E(s)` (the delay is 1
/// at s = 0) is `-G(0)/(1 + L(0))` for a load and `1 - G(0) C_r(0)/(1 + L(0))` for the set
/// point, here by exact rational algebra (common factors `s^k` cancel structurally, so integral
/// action gives an exact 0 for a load). Nonzero beyond 1e-9 of the step's scale (1 for the set
/// point, `|G(0)|` or 1 for an integrating plant for a load); a pole of the ratio at the origin
/// (a closed-loop pole at 0) counts as nonzero.
fn final_error_is_nonzero(cy: &Tf, cr: &Tf, g: &Plant, input: StepInput) -> bool {
    let one_plus_l = Tf::gain(1.0).add(&cy.mul(&g.tf));
    let at_zero = |n: &Tf| {
        Tf::new(n.num.mul(&one_plus_l.den), n.den.mul(&one_plus_l.num))
            .ok()
            .and_then(|r| r.dc_value())
    };
    let (value, scale) = match input {
        StepInput::Load => (at_zero(&g.tf), g.tf.dc_value().map_or(1.0, f64::abs)),
        StepInput::Setpoint => (at_zero(&g.tf.mul(cr)).map(|v| 1.0 - v), 1.0),
    };
    value.is_none_or(|v| !(v.abs() <= 1e-9 * scale))
}

/// ISE by Parseval's theorem: `(1/pi) int_0^inf |E(jw)|^2 dw` with
/// `E = -G/(s(1+L))` (load) or `E = (1 + L - G C_r)/(s(1+L))` (set point), on the adaptive grid
/// of the loop with 3-point Gauss-Legendre panels, plus the tails.
pub fn ise_parseval(c: &Controller, g: &Plant, input: StepInput) -> Result<f64, AnalysisError> {
    let cy = c.feedback_tf();
    let cr = c.setpoint_tf();
    let lp = OpenLoop {
        tf: cy.mul(&g.tf),
        delay: g.delay,
    };
    let sc = scan::scan(&lp, MAG_FLOOR)?;
    if sc.closed_loop_rhp(lp.delay)? != Some(0) {
        return Err(AnalysisError::UnstableClosedLoop("the ISE"));
    }
    let e = |w: f64| -> f64 {
        let gw = g.freq_response(w);
        let l = cy.eval_jw(w) * gw;
        let s = Complex64::new(0.0, w);
        let ev = match input {
            StepInput::Load => -gw / (s * (1.0 + l)),
            StepInput::Setpoint => (1.0 + l - gw * cr.eval_jw(w)) / (s * (1.0 + l)),
        };
        ev.norm_sqr()
    };
    let e0 = e(sc.w[0]);
    if !e0.is_finite() || final_error_is_nonzero(&cy, &cr, g, input) {
        return Err(AnalysisError::NotApplicable(
            "the error does not return to zero (no integral action?): the ISE is infinite".into(),
        ));
    }
    let gl = [
        (-0.774_596_669_241_483_4, 5.0 / 9.0),
        (0.0, 8.0 / 9.0),
        (0.774_596_669_241_483_4, 5.0 / 9.0),
    ];
    let panel = |a: f64, b: f64| -> f64 {
        let (xa, xb) = (a.ln(), b.ln());
        let (m, h) = (0.5 * (xa + xb), 0.5 * (xb - xa));
        gl.iter()
            .map(|&(t, wt)| {
                let w = (m + h * t).exp();
                wt * e(w) * w
            })
            .sum::<f64>()
            * h
    };
    let mut sum = e0 * sc.w[0];
    for i in 1..sc.w.len() {
        // split each grid interval in 2 for accuracy
        let (a, b) = (sc.w[i - 1], sc.w[i]);
        let m = (a * b).sqrt();
        sum += panel(a, m) + panel(m, b);
    }
    // tail: panels of at most 0.25 rad of delay phase, geometric growth otherwise
    let mut a = sc.w_tail;
    let mut end = a;
    let mut quiet = 0;
    for _ in 0..200_000 {
        let mut b = a * 1.05;
        if g.delay > 0.0 {
            b = b.min(a + 0.25 / g.delay);
        }
        let p = panel(a, b);
        sum += p;
        end = b;
        if p < 1e-14 * sum {
            quiet += 1;
            if quiet > 50 && (g.delay == 0.0 || p * (a / (b - a)) < 1e-13 * sum) {
                break;
            }
        } else {
            quiet = 0;
        }
        a = b;
    }
    // a set-point error jumps to e(0+) = 1 through a strictly proper plant, so |E|^2 = 1/w^2
    // + O(1/w^3) far out: its remainder beyond the last panel's end is 1/end (with a delay the
    // panels above stop at 200,000 x 0.25/theta, where 1/end is still ~1e-5 theta of the sum)
    if input == StepInput::Setpoint && g.tf.relative_degree().is_some_and(|d| d >= 1) {
        sum += 1.0 / end;
    }
    Ok(sum / std::f64::consts::PI)
}

/// The open loop of a plant expression (unit controller), for the unit tests.
#[cfg(test)]
pub(crate) fn open_loop_of(expr: &str) -> OpenLoop {
    let g = Plant::parse(expr).unwrap();
    OpenLoop {
        tf: g.tf,
        delay: g.delay,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Pid;
    use crate::model::Poly;
    use std::f64::consts::PI;

    fn rel(x: f64, y: f64) -> f64 {
        (x - y).abs() / y.abs()
    }

    /// `x` is `Some` and within `tol` (relative) of `y`.
    fn near(x: Option<f64>, y: f64, tol: f64) {
        let v = x.unwrap_or_else(|| panic!("None, want {y}"));
        assert!(rel(v, y) <= tol, "{v} vs {y} (tol {tol})");
    }

    /// A root of `f` on `[a, b]` (a sign change), by 200 bisections (shared by the analysis
    /// modules' tests).
    pub(super) fn bisect(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
        let fa = f(a);
        assert!(fa * f(b) <= 0.0, "no sign change on [{a}, {b}]");
        for _ in 0..200 {
            let m = 0.5 * (a + b);
            if (f(m) > 0.0) == (fa > 0.0) {
                a = m;
            } else {
                b = m;
            }
        }
        0.5 * (a + b)
    }

    /// `(w, f(w))` at the maximum of `f` on `[lo, hi]`: the best of 1e5 log points, refined by
    /// 200 ternary steps in ln w between its neighbours (the maximum located to ~1e-8, its value
    /// to rounding).
    fn brute_max(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> (f64, f64) {
        let n = 100_000;
        let x = |i: usize| lo.ln() + (hi / lo).ln() * i as f64 / (n - 1) as f64;
        let v: Vec<f64> = (0..n).map(|i| f(x(i).exp())).collect();
        let best = (0..n).max_by(|&i, &j| v[i].total_cmp(&v[j])).unwrap();
        assert!(
            best > 0 && best + 1 < n,
            "the maximum is at an end of [{lo}, {hi}]"
        );
        let (mut a, mut b) = (x(best - 1), x(best + 1));
        for _ in 0..200 {
            let (m1, m2) = (a + (b - a) / 3.0, b - (b - a) / 3.0);
            if f(m1.exp()) < f(m2.exp()) {
                a = m1;
            } else {
                b = m2;
            }
        }
        let w = (0.5 * (a + b)).exp();
        (w, f(w))
    }

    fn tf(num: Poly, den: Poly) -> OpenLoop {
        OpenLoop {
            tf: Tf::new(num, den).unwrap(),
            delay: 0.0,
        }
    }

    /// The closed loop `den + k num` has all its roots in the open left half plane.
    fn roots_stable(num: &Poly, den: &Poly, k: f64) -> bool {
        den.add(&num.scale(k)).roots().iter().all(|r| r.re < 0.0)
    }

    /// The first `n` phase crossings of `e^(-s)/(s+1)` (`w + atan w = (2m+1) pi`) or, for the
    /// negative gain, of `-e^(-s)/(s+1)` at w > 0 (`w + atan w = 2 m pi`, m >= 1), bisected on
    /// `[level - pi/2, level]`.
    fn fopdt_crossings(negative: bool, n: usize) -> Vec<f64> {
        (0..n)
            .map(|m| {
                let lev = if negative {
                    2.0 * (m + 1) as f64 * PI
                } else {
                    (2 * m + 1) as f64 * PI
                };
                bisect(|w| w + w.atan() - lev, lev - 0.5 * PI, lev)
            })
            .collect()
    }

    /// wrap_deg maps every angle into (-360, 0] by whole turns: `a - 360 ceil(a/360)` (exact
    /// for these halves of a degree), including the ends 0 and -360 and several turns off.
    #[test]
    fn wrap_deg_maps_into_the_turn_below_zero() {
        for a in [
            0.0, 90.0, 180.0, 359.5, 360.0, 540.0, 720.5, -0.5, -180.0, -359.5, -360.0, -400.0,
            -719.0, -1080.0,
        ] {
            let want: f64 = a - 360.0 * (a / 360.0f64).ceil();
            assert!(want > -360.0 && want <= 0.0, "{a}");
            assert_eq!(wrap_deg(a), want, "{a}");
        }
    }

    /// gain_margins on a list of phase crossings `(w, L)` with L = -|L|: the multipliers are
    /// 1/|L| = 2.5, 0.5, 1.25, 1.25, 0.625, 0.625, 4, 0.25, so the upper margin is the smallest
    /// above 1 (1.25, at its first frequency 1.1), the lower the factor 1/0.625 = 1.6 of the
    /// largest below 1 (first at 1.9); equal multipliers keep the lowest frequency. All four
    /// values are neither 0 nor +-1.
    #[test]
    fn gain_margins_take_the_nearest_multiplier_on_each_side() {
        let neg = |x: f64| Complex64::new(-x, 0.0);
        let phase = [
            (0.3, neg(0.4)),
            (0.7, neg(2.0)),
            (1.1, neg(0.8)),
            (1.5, neg(0.8)),
            (1.9, neg(1.6)),
            (2.3, neg(1.6)),
            (2.6, neg(0.25)),
            (3.2, neg(4.0)),
        ];
        let (gmu, gmuf, gml, gmlf) = gain_margins(&phase);
        near(gmu, 1.25, 1e-15);
        assert_eq!(gmuf, Some(1.1));
        near(gml, 1.6, 1e-15);
        assert_eq!(gmlf, Some(1.9));
        // only one side
        let (gmu, gmuf, gml, gmlf) = gain_margins(&phase[..1]);
        near(gmu, 2.5, 1e-15);
        assert_eq!((gmuf, gml, gmlf), (Some(0.3), None, None));
        let (gmu, gmuf, gml, gmlf) = gain_margins(&phase[1..2]);
        near(gml, 2.0, 1e-15);
        assert_eq!((gmu, gmuf, gmlf), (None, None, Some(0.7)));
        assert_eq!(gain_margins(&[]), (None, None, None, None));
    }

    /// L = 300 (s+1)^2/(s^3 (s+10)^2), conditionally stable. Its phase, -270 + 2 atan w -
    /// 2 atan(w/10) degrees, is -180 where tan(atan w - atan(w/10)) = 1, i.e. w^2 - 9w + 10 = 0:
    /// w = (9 -+ sqrt 41)/2, with |L| = 300 (1 + w^2)/(w^3 (100 + w^2)) = 3.620 and 0.2486 there
    /// (|L| falls monotonically: one gain crossover, bisected). Both gain margins (the lower one
    /// the factor |L(j w1)|), the phase margin -90 + 2 (atan w_c - atan(w_c/10)) = 19.8 deg,
    /// the delay margin PM/w_c, Ms and Mt by a brute-force scan, and stability by the roots of
    /// the characteristic polynomial.
    #[test]
    fn conditionally_stable_loop_has_both_gain_margins() {
        let num = Poly::new(vec![300.0, 600.0, 300.0]);
        let den = Poly::from_real_roots(&[0.0, 0.0, 0.0, -10.0, -10.0]);
        let lp = tf(num.clone(), den.clone());
        let l = |w: f64| {
            let s = Complex64::new(0.0, w);
            300.0 * (s + 1.0).powi(2) / (s.powi(3) * (s + 10.0).powi(2))
        };
        let mag = |w: f64| 300.0 * (1.0 + w * w) / (w.powi(3) * (100.0 + w * w));
        let (w1, w2) = ((9.0 - 41f64.sqrt()) / 2.0, (9.0 + 41f64.sqrt()) / 2.0);
        for w in [w1, w2] {
            assert!(l(w).re < 0.0 && l(w).im.abs() < 1e-12 * mag(w), "{w}");
            assert!(rel(l(w).norm(), mag(w)) < 1e-13);
        }
        assert!(roots_stable(&num, &den, 1.0));
        let a = analyze_open_loop(&lp).unwrap();
        assert!(a.closed_loop_stable && !a.closed_loop_marginal);
        assert_eq!(a.closed_loop_rhp_poles, Some(0));
        assert_eq!((a.open_loop_rhp_poles, a.open_loop_integrators), (0, 3));
        near(a.gain_margin_upper, 1.0 / mag(w2), 1e-9);
        near(a.gain_margin_upper_frequency, w2, 1e-9);
        near(a.gain_margin_lower, mag(w1), 1e-9);
        near(a.gain_margin_lower_frequency, w1, 1e-9);
        near(a.gain_margin_first_crossing, 1.0 / mag(w1), 1e-9);
        assert!(!a.crossings_truncated);
        assert_eq!(a.phase_crossover_frequencies.len(), 2);
        for (i, w) in [w1, w2].into_iter().enumerate() {
            near(Some(a.phase_crossover_frequencies[i]), w, 1e-9);
            near(Some(a.phase_crossover_multipliers[i]), 1.0 / mag(w), 1e-9);
        }
        let wc = bisect(|w| mag(w) - 1.0, w1, w2);
        let pm = -90.0 + 2.0 * (wc.atan() - (wc / 10.0).atan()).to_degrees();
        assert!((pm - 19.77).abs() < 0.01, "{pm}");
        near(a.phase_margin_deg, pm, 1e-9);
        near(a.phase_margin_min_deg, pm, 1e-9);
        near(a.phase_margin_first_crossover_deg, pm, 1e-9);
        near(a.phase_margin_frequency, wc, 1e-9);
        assert_eq!(a.phase_margins.len(), 1);
        assert_eq!(a.gain_crossover_frequencies.len(), 1);
        near(Some(a.gain_crossover_frequencies[0]), wc, 1e-9);
        near(a.delay_margin, pm.to_radians() / wc, 1e-9);
        let (ws, ms) = brute_max(|w| 1.0 / (1.0 + l(w)).norm(), 1e-3, 1e3);
        near(a.ms, ms, 1e-10);
        near(a.ms_frequency, ws, 1e-6);
        near(Some(a.robustness_index), 1.0 / ms, 1e-10);
        near(Some(a.robustness_index_frequency), ws, 1e-6);
        let (wt, mt) = brute_max(|w| (l(w) / (1.0 + l(w))).norm(), 1e-3, 1e3);
        near(a.mt, mt, 1e-10);
        near(a.mt_frequency, wt, 1e-6);
        assert!(a.stabilising_multipliers.is_empty());
    }

    /// A stable loop with a negative phase margin: L = 5 s^2/(s+1)^2 (closed loop 6 s^2 + 2 s +
    /// 1) crosses |L| = 5 w^2/(1 + w^2) = 1 at w = 1/2, where arg L = pi - 2 atan(1/2) =
    /// +126.9 deg: the margin is 180 + (126.9 - 360) = -2 atan(1/2) = -53.1 deg, and the delay
    /// that turns L(j/2) onto -1 is (2 pi - 2 atan(1/2))/(1/2). No phase crossing (arg L in
    /// (0, 180) at every w > 0); Ms and Mt by a brute-force scan.
    #[test]
    fn stable_loop_with_a_negative_phase_margin() {
        let num = Poly::new(vec![0.0, 0.0, 5.0]);
        let den = Poly::from_real_roots(&[-1.0, -1.0]);
        assert!(roots_stable(&num, &den, 1.0));
        let l = |w: f64| {
            let s = Complex64::new(0.0, w);
            5.0 * s * s / (s + 1.0).powi(2)
        };
        let a = analyze_open_loop(&tf(num, den)).unwrap();
        assert!(a.closed_loop_stable);
        let pm = -2.0 * 0.5f64.atan().to_degrees();
        near(a.phase_margin_deg, pm, 1e-10);
        near(a.phase_margin_frequency, 0.5, 1e-10);
        near(
            a.delay_margin,
            (2.0 * PI - 2.0 * 0.5f64.atan()) / 0.5,
            1e-10,
        );
        assert!(a.phase_crossover_frequencies.is_empty());
        assert_eq!((a.gain_margin_upper, a.gain_margin_lower), (None, None));
        let (ws, ms) = brute_max(|w| 1.0 / (1.0 + l(w)).norm(), 1e-3, 1e3);
        near(a.ms, ms, 1e-10);
        near(a.ms_frequency, ws, 1e-6);
        let (wt, mt) = brute_max(|w| (l(w) / (1.0 + l(w))).norm(), 1e-3, 1e3);
        near(a.mt, mt, 1e-10);
        near(a.mt_frequency, wt, 1e-6);
    }

    /// The limits w -> 0 and w -> inf as the peaks, closed forms of stable first-order loops:
    /// * -0.5 e^(-s)/(s+1): |1 + L| >= 1 - |L| = 1 - 0.5/sqrt(1 + w^2) > 0.5 for w > 0, so
    ///   inf |1 + L| = 0.5 (Ms = 2) and sup |T| <= 1/(2 sqrt(1 + w^2) - 1) = 1 at w = 0; its
    ///   crossings are w = 0 (multiplier 2, the upper margin) and w + atan w = 2 m pi (the first
    ///   at w > 0 has multiplier 2 sqrt(1 + w^2));
    /// * 1/(s+1): |1 + L|^2 = (4 + w^2)/(1 + w^2) falls to 1 (Ms = 1 at inf), |T| = 1/|2 + jw|
    ///   is 1/2 at 0;
    /// * -0.5 (s+0.5)/(s+1): |1 + L|^2 = (w^2/4 + 9/16)/(1 + w^2) falls to 1/4 (Ms = 2 at inf),
    ///   |T|^2 = (w^2 + 1/4)/(w^2 + 9/4) rises to 1;
    /// * 0.5 (s+0.5)/(s+1): |1 + L|^2 = (9 w^2/4 + 25/16)/(1 + w^2) rises from 25/16 (Ms = 0.8
    ///   at 0), |T|^2 = (w^2 + 1/4)/(9 w^2 + 25/4) rises to 1/9 (Mt = 1/3 at inf);
    /// * 0.5 (s+0.5) e^(-s)/(s+1): |L| < 1/2 rises to 1/2, so |1 + L| >= 1 - |L| > 1/2 with the
    ///   infimum 1/2 approached at the tail's crossings (Ms = 2 at inf), and |T| <= |L|/(1 - |L|)
    ///   < 1 approaches 1 there.
    #[test]
    fn peaks_at_the_limits_of_the_frequency_axis() {
        let inf = f64::INFINITY;
        let cases = [
            ("-0.5exp(-s)/(s+1)", 2.0, 0.0, 1.0, 0.0),
            ("1/(s+1)", 1.0, inf, 0.5, 0.0),
            ("-0.5*(s+0.5)/(s+1)", 2.0, inf, 1.0, inf),
            ("0.5*(s+0.5)/(s+1)", 0.8, 0.0, 1.0 / 3.0, inf),
            ("0.5*(s+0.5)*exp(-s)/(s+1)", 2.0, inf, 1.0, inf),
        ];
        for (expr, ms, ms_w, mt, mt_w) in cases {
            let a = analyze_open_loop(&open_loop_of(expr)).unwrap();
            assert!(a.closed_loop_stable, "{expr}");
            near(a.ms, ms, 1e-12);
            near(Some(a.robustness_index), 1.0 / ms, 1e-12);
            assert_eq!(a.ms_frequency, Some(ms_w), "{expr}");
            assert_eq!(a.robustness_index_frequency, ms_w, "{expr}");
            near(a.mt, mt, 1e-12);
            assert_eq!(a.mt_frequency, Some(mt_w), "{expr}");
        }
        let a = analyze_open_loop(&open_loop_of("-0.5exp(-s)/(s+1)")).unwrap();
        let w = fopdt_crossings(true, 1)[0];
        assert!(a.crossings_truncated);
        assert_eq!(a.phase_crossover_frequencies[0], 0.0);
        near(Some(a.phase_crossover_frequencies[1]), w, 1e-10);
        near(a.gain_margin_upper, 2.0, 1e-12);
        assert_eq!(a.gain_margin_upper_frequency, Some(0.0));
        assert_eq!(
            (a.gain_margin_lower, a.gain_margin_lower_frequency),
            (None, None)
        );
        near(
            a.gain_margin_first_crossing,
            2.0 * (1.0 + w * w).sqrt(),
            1e-10,
        );
        assert!(a.phase_margins.is_empty() && a.phase_margin_deg.is_none());
        assert_eq!(a.delay_margin, None);
    }

    /// A biproper delayed loop whose |L| falls towards |L(j inf)| = 1/2: L = 0.5 (s+2) e^(-theta
    /// s)/(s+1), |L| = 0.5 sqrt((w^2 + 4)/(w^2 + 1)) < 1 for w > 0 (stable by the small gain
    /// theorem). It passes closest to -1 near its first phase crossings, where |1 + L| = 1 - |L|
    /// is smallest: Ms and Mt against a brute-force scan over [1e-3, 1e3] (the frequencies to
    /// the scan's 1e-6), for theta = 1 and 10.
    #[test]
    fn peaks_of_a_biproper_delayed_loop_with_falling_gain() {
        for theta in [1.0, 10.0] {
            let expr = format!("0.5*(s+2)*exp(-{theta}s)/(s+1)");
            let a = analyze_open_loop(&open_loop_of(&expr)).unwrap();
            assert!(a.closed_loop_stable, "{expr}");
            let l = |w: f64| {
                let s = Complex64::new(0.0, w);
                0.5 * (s + 2.0) * (-s * theta).exp() / (s + 1.0)
            };
            let (ws, ms) = brute_max(|w| 1.0 / (1.0 + l(w)).norm(), 1e-3, 1e3);
            near(a.ms, ms, 1e-9);
            near(a.ms_frequency, ws, 1e-6);
            let (wt, mt) = brute_max(|w| (l(w) / (1.0 + l(w))).norm(), 1e-3, 1e3);
            near(a.mt, mt, 1e-9);
            near(a.mt_frequency, wt, 1e-6);
        }
    }

    /// 8/(s+1)^3 meets -1 at w = sqrt 3 (8/(1 + j sqrt 3)^3 = 8/(8 e^(j pi))): closed-loop poles
    /// +-j sqrt 3, marginal, no margins; the stabilising multipliers are (0, 1) (the critical gain
    /// 8 of 1/(s+1)^3). 10/(s+1)^3 has the two RHP roots -1 + 10^(1/3) e^(+-j pi/3) of
    /// (s+1)^3 + 10 and multipliers (0, 0.8); 20/(s+1)^3 (0, 0.4). The robustness index is
    /// min |1 + L| (a brute-force scan) for unstable loops as well.
    #[test]
    fn marginal_and_unstable_loops() {
        let a = analyze_open_loop(&open_loop_of("8/(s+1)^3")).unwrap();
        assert!(a.closed_loop_marginal && !a.closed_loop_stable);
        assert_eq!((a.ms, a.mt, a.delay_margin), (None, None, None));
        assert_eq!((a.gain_margin_upper, a.gain_margin_lower), (None, None));
        assert_eq!(a.stabilising_multipliers.len(), 1);
        assert_eq!(a.stabilising_multipliers[0][0], 0.0);
        near(Some(a.stabilising_multipliers[0][1]), 1.0, 1e-10);
        for (k, top) in [(10.0, 0.8), (20.0, 0.4)] {
            let num = Poly::constant(k);
            let den = Poly::from_real_roots(&[-1.0, -1.0, -1.0]);
            let rhp = den.add(&num).roots().iter().filter(|r| r.re > 0.0).count();
            assert_eq!(rhp, 2);
            let a = analyze_open_loop(&tf(num, den)).unwrap();
            assert!(!a.closed_loop_stable && !a.closed_loop_marginal);
            assert_eq!(a.closed_loop_rhp_poles, Some(rhp));
            assert_eq!(
                closed_loop_rhp(&open_loop_of(&format!("{k}/(s+1)^3"))),
                Ok(Some(2))
            );
            assert_eq!(a.stabilising_multipliers.len(), 1, "{k}");
            assert_eq!(a.stabilising_multipliers[0][0], 0.0);
            near(Some(a.stabilising_multipliers[0][1]), top, 1e-10);
            assert_eq!(
                (a.ms, a.gain_margin_upper, a.delay_margin),
                (None, None, None)
            );
            let l = |w: f64| k / (Complex64::new(1.0, w)).powi(3);
            let (w, s) = brute_max(|w| 1.0 / (1.0 + l(w)).norm(), 1e-3, 1e3);
            near(Some(a.robustness_index), 1.0 / s, 1e-10);
            near(Some(a.robustness_index_frequency), w, 1e-6);
        }
        assert_eq!(closed_loop_rhp(&open_loop_of("5/(s+1)^3")), Ok(Some(0)));
        // 4/(s^2 - 1) is real on the axis (-4/(1 + w^2), along the negative real axis, so no
        // ray count) and passes through -1 at w = sqrt 3: closed loop s^2 + 3, marginal
        let a = analyze_open_loop(&open_loop_of("4/(s^2-1)")).unwrap();
        assert!(a.closed_loop_marginal && !a.closed_loop_stable);
        assert!(crossings(&open_loop_of("4/(s^2-1)")).ray.is_none());
    }

    /// The stabilising multipliers of `L` against the phase crossings (bisected on the phase
    /// written as a sum of atans) and the characteristic polynomial's roots:
    /// * K 36 (s+1)^2/(s^3 (s+6)^2), phase -270 + 2 atan w - 2 atan(w/6) deg: -180 at w = 2 and
    ///   3 (tan(atan w - atan(w/6)) = 1: w^2 - 5w + 6 = 0), |L| = 9K/16 and 8K/27 there, so k in
    ///   (16/(9K), 27/(8K)), for K = 1, 1e6 and 1e-12 (multipliers 1.9 apart, near 1e-6, 1e12);
    /// * the same times the lead (s/30 + 1)^2/(s/300 + 1)^2, whose phase rises back above -180
    ///   and falls again: four crossings, two disjoint intervals;
    /// * K (s+1)^2/s^3 (-180 at w = 1 only, |L| = 2K): k > 1/(2K), here 2 (K = 1/4);
    /// * 1/(s+1), no crossing: every k > 0.
    #[test]
    fn stabilising_multipliers_match_the_characteristic_roots() {
        let inf = f64::INFINITY;
        let base_num = Poly::new(vec![36.0, 72.0, 36.0]);
        let base_den = Poly::from_real_roots(&[0.0, 0.0, 0.0, -6.0, -6.0]);
        let lead = |w: f64| 2.0 * ((w / 30.0).atan() - (w / 300.0).atan());
        let base_phase = |w: f64| -1.5 * PI + 2.0 * (w.atan() - (w / 6.0).atan());
        let lead_num = Poly::from_real_roots(&[-30.0, -30.0]).scale(100.0);
        let lead_den = Poly::from_real_roots(&[-300.0, -300.0]);
        let mut cases: Vec<(Poly, Poly, Vec<f64>, bool)> = Vec::new();
        for k in [1.0, 1e6, 1e-12] {
            let ks = vec![16.0 / (9.0 * k), 27.0 / (8.0 * k)];
            cases.push((base_num.scale(k), base_den.clone(), ks, false));
        }
        // the lead: crossings where base + lead phase = -pi, bisected between sign changes on
        // a log grid
        let ph = |w: f64| base_phase(w) + lead(w) + PI;
        let grid: Vec<f64> = (0..=6000)
            .map(|i| 10f64.powf(-2.0 + f64::from(i) / 1000.0))
            .collect();
        let ws: Vec<f64> = grid
            .windows(2)
            .filter(|c| ph(c[0]) * ph(c[1]) < 0.0)
            .map(|c| bisect(ph, c[0], c[1]))
            .collect();
        assert_eq!(ws.len(), 4, "{ws:?}");
        let (n2, d2) = (base_num.mul(&lead_num), base_den.mul(&lead_den));
        let ks: Vec<f64> = ws
            .iter()
            .map(|w| (d2.eval_jw(*w) / n2.eval_jw(*w)).norm())
            .collect();
        cases.push((n2.clone(), d2.clone(), ks, false));
        cases.push((
            Poly::new(vec![0.25, 0.5, 0.25]),
            Poly::new(vec![0.0, 0.0, 0.0, 1.0]),
            vec![2.0],
            true,
        ));
        cases.push((Poly::constant(1.0), Poly::new(vec![1.0, 1.0]), vec![], true));
        for (num, den, ks, last_open) in cases {
            let lp = tf(num.clone(), den.clone());
            let cr = crossings(&lp);
            let got = stabilising_multipliers(&lp, &cr).unwrap();
            // the expected intervals: stable gaps between the multipliers, by the roots at the
            // gap's geometric midpoint (2 k_last for the last, open one)
            let mut edges = vec![0.0];
            edges.extend(ks.iter().copied());
            edges.push(inf);
            let mut want: Vec<[f64; 2]> = Vec::new();
            for g in edges.windows(2) {
                let k = match (g[0] == 0.0, g[1].is_infinite()) {
                    (true, true) => 1.0,
                    (true, false) => 0.5 * g[1],
                    (false, true) => 2.0 * g[0],
                    (false, false) => (g[0] * g[1]).sqrt(),
                };
                if roots_stable(&num, &den, k) {
                    want.push([g[0], g[1]]);
                }
            }
            assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
            for (g, w) in got.iter().zip(&want) {
                assert!(
                    g[0] == w[0] || rel(g[0], w[0]) < 1e-9,
                    "{got:?} vs {want:?}"
                );
                assert!(
                    g[1] == w[1] || rel(g[1], w[1]) < 1e-9,
                    "{got:?} vs {want:?}"
                );
            }
            assert_eq!(want.last().is_some_and(|w| w[1] == inf), last_open);
        }
    }

    /// A pure delay L = c e^(-s) meets the negative real axis at every crossing with the same
    /// |L| = |c|: w = (2m+1) pi for c = 1/2, w = 0 and 2 m pi for c = -1/2. The equal
    /// multipliers 2 are one edge, and k c e^(-s) is stable exactly for k |c| < 1 (the
    /// characteristic equation e^s = -k c has roots with Re s = ln(k |c|)): the one interval
    /// (0, 2), open above because the listed crossings are truncated.
    #[test]
    fn stabilising_multipliers_of_a_pure_delay() {
        for c in [0.5, -0.5] {
            let lp = OpenLoop {
                tf: Tf::gain(c),
                delay: 1.0,
            };
            let cr = crossings(&lp);
            assert!(
                cr.truncated && cr.phase.len() >= 3,
                "{c}: {}",
                cr.phase.len()
            );
            for (i, (w, l)) in cr.phase.iter().enumerate() {
                let m = i as f64;
                let want = if c > 0.0 {
                    (2.0 * m + 1.0) * PI
                } else {
                    2.0 * m * PI
                };
                assert!(
                    (w - want).abs() <= 1e-9 * want.max(1.0),
                    "{c}: {w} vs {want}"
                );
                near(Some(1.0 / l.norm()), 2.0, 1e-12);
            }
            assert_eq!(
                stabilising_multipliers(&lp, &cr).unwrap(),
                vec![[0.0, 2.0]],
                "{c}"
            );
            let a = analyze_open_loop(&lp.scaled(1.5)).unwrap();
            assert!(a.closed_loop_stable, "{c}");
            near(a.gain_margin_upper, 4.0 / 3.0, 1e-12);
        }
    }

    /// L = e^(-s) passes through -1 at every crossing w = (2m+1) pi (closed-loop poles on the
    /// axis, the roots of e^s = -1): marginal, with no RHP count (the winding of the scan is
    /// undefined there) and no margins; 0.999 e^(-s) is stable and 1.001 e^(-s) unstable.
    #[test]
    fn a_pure_delay_of_unit_gain_is_marginal() {
        let pure = |c: f64| OpenLoop {
            tf: Tf::gain(c),
            delay: 1.0,
        };
        let a = analyze_open_loop(&pure(1.0)).unwrap();
        assert!(a.closed_loop_marginal && !a.closed_loop_stable);
        assert_eq!(a.closed_loop_rhp_poles, None);
        assert_eq!(
            (a.gain_margin_upper, a.ms, a.delay_margin),
            (None, None, None)
        );
        assert!(analyze_open_loop(&pure(0.999)).unwrap().closed_loop_stable);
        let u = analyze_open_loop(&pure(1.001)).unwrap();
        assert!(!u.closed_loop_stable && !u.closed_loop_marginal);
        // e^(-s)/(s+1) at its ultimate gain sqrt(1 + w^2), w + atan w = pi: marginal too, by
        // the crossing through -1 (whatever side of it the scan's winding passes)
        let w = bisect(|w| w + w.atan() - PI, 1.0, 3.0);
        let ku = (1.0 + w * w).sqrt();
        let a = analyze_open_loop(&open_loop_of(&format!("{ku}*exp(-s)/(s+1)"))).unwrap();
        assert!(a.closed_loop_marginal && !a.closed_loop_stable, "{ku}");
        assert_eq!(
            (a.gain_margin_upper, a.ms, a.delay_margin),
            (None, None, None)
        );
    }

    /// A static loop L = -1/2 has no closed-loop poles at all (1 + k L = 1 - k/2 is a number),
    /// so every k > 0 but its critical multiplier 2 (the crossing at w = 0) is stable; its curve
    /// is a point on the negative real axis, which the ray count does not cover (the scan's
    /// count decides each gap), and the two stable gaps on either side of 2 are reported as one.
    #[test]
    fn stabilising_multipliers_of_a_static_loop_come_from_the_scan() {
        let lp = OpenLoop {
            tf: Tf::gain(-0.5),
            delay: 0.0,
        };
        let cr = crossings(&lp);
        assert!(cr.ray.is_none());
        assert_eq!(cr.phase.len(), 1);
        assert_eq!(cr.phase[0], (0.0, Complex64::new(-0.5, 0.0)));
        assert_eq!(
            stabilising_multipliers(&lp, &cr).unwrap(),
            vec![[0.0, f64::INFINITY]]
        );
    }

    /// Plants: e^(-s)/(s+1) (crossings w + atan w = (2m+1) pi, critical gains sqrt(1 + w^2),
    /// stabilised by k in (0, K_u)) and -e^(-s)/(s+1) (a crossing at w = 0 with gain 1, then
    /// w + atan w = 2 m pi: stabilised by k < 1, where |k G| < 1 at every w, and not beyond,
    /// where (s+1) e^s = k has a real root s > 0; the ultimate point is the first crossing at
    /// w > 0).
    #[test]
    fn plant_analysis_matches_the_phase_equation() {
        for negative in [false, true] {
            let expr = if negative {
                "-exp(-s)/(s+1)"
            } else {
                "exp(-s)/(s+1)"
            };
            let g = Plant::parse(expr).unwrap();
            let a = analyze_plant(&g).unwrap();
            let ws = fopdt_crossings(negative, 3);
            let mut pc = a.phase_crossings.clone();
            if negative {
                assert_eq!(pc[0].frequency, 0.0);
                near(Some(pc[0].critical_gain), 1.0, 1e-12);
                pc.remove(0);
            }
            assert!(pc.len() >= 3 && a.crossings_truncated, "{expr}");
            for (p, w) in pc.iter().zip(&ws) {
                near(Some(p.frequency), *w, 1e-10);
                near(Some(p.critical_gain), (1.0 + w * w).sqrt(), 1e-10);
            }
            let (wu, ku) = (ws[0], (1.0 + ws[0] * ws[0]).sqrt());
            near(a.ultimate_frequency, wu, 1e-10);
            near(a.ultimate_gain, ku, 1e-10);
            near(a.ultimate_period, 2.0 * PI / wu, 1e-10);
            let (w, k) = ultimate_point(&g).unwrap().unwrap();
            near(Some(w), wu, 1e-10);
            near(Some(k), ku, 1e-10);
            let top = if negative { 1.0 } else { ku };
            assert!(a.stabilisable_by_proportional);
            assert_eq!(a.stabilising_gain_intervals.len(), 1, "{expr}");
            assert_eq!(
                a.stabilising_gain_interval,
                Some(a.stabilising_gain_intervals[0])
            );
            let iv = a.stabilising_gain_intervals[0];
            assert_eq!(iv[0], 0.0);
            near(Some(iv[1]), top, 1e-10);
        }
        // theta > tau for an unstable FOPDT: no proportional gain stabilises it
        let a = analyze_plant(&Plant::parse("exp(-1.2s)/(s-1)").unwrap()).unwrap();
        assert!(!a.stabilisable_by_proportional && a.stabilising_gain_interval.is_none());
        // a rational plant lists all its crossings: 1/(s+1)^4 at w = 1, K_u = 4
        let a = analyze_plant(&Plant::parse("1/(s+1)^4").unwrap()).unwrap();
        assert!(!a.crossings_truncated && a.phase_crossings.len() == 1);
        near(a.ultimate_gain, 4.0, 1e-10);
    }

    /// kc/ti or kc td may overflow where kc, ti and td are finite: each infinite gain is
    /// refused as such; finite gains are analysed.
    #[test]
    fn infinite_pid_gains_are_refused() {
        let g = Plant::parse("1/(s+1)").unwrap();
        let p0 = Pid::ideal(1.0, 2.0, 0.5, 10.0).unwrap();
        assert!(analyze_loop(&Controller::Pid(p0.clone()), &g).is_ok());
        for j in 0..3 {
            let mut p = p0.clone();
            let v = [&mut p.kp, &mut p.ki, &mut p.kd];
            *v[j] = f64::INFINITY;
            assert_eq!(
                analyze_loop(&Controller::Pid(p), &g),
                Err(AnalysisError::NonFinite("the PID gains kc/ti or kc*td")),
                "{j}"
            );
        }
    }

    /// Parseval ISE against closed forms:
    /// * PI (kp, ki) on 1/(s+1): the load error is -1/(s^2 + (1 + kp) s + ki) and the set-point
    ///   error (s + 1 + kp (1 - b))/(s^2 + (1 + kp) s + ki), whose ISE (the impulse response of
    ///   (b1 s + b0)/(s^2 + a1 s + a0)) is (b1^2 a0 + b0^2)/(2 a0 a1);
    /// * P (k) on e^(-theta s)/s, set point: E = 1/(s + k e^(-theta s)), the fundamental solution
    ///   x of x' = -k x(t - theta). Its U(tau) = int x(t) x(t + tau) dt has U(theta) = 1/(2k)
    ///   (from int d(x^2) = -1) and U'(tau) = -k U(theta - tau) on [0, theta], so U = A cos k tau
    ///   + B sin k tau with B = -1/(2k), A (1 - sin k theta) = -B cos k theta: the ISE is U(0) =
    ///   (1 + sin k theta)/(2 k cos k theta).
    #[test]
    fn ise_matches_closed_forms() {
        let g = Plant::parse("1/(s+1)").unwrap();
        // ki = 1e-8: an error that settles, but slowly (E(0) = -1/ki, |E|^2 = 1e16 at w -> 0)
        for (kp, ki, b) in [
            (1.0, 0.5, 1.0),
            (1.0, 0.5, 0.5),
            (0.4, 2.0, 0.0),
            (1.0, 1e-8, 1.0),
        ] {
            let c = Controller::parse(&format!("pid:kp={kp},ki={ki},kd=0,tf=0,b={b}")).unwrap();
            let (a1, a0) = (1.0 + kp, ki);
            let ise = |b1: f64, b0: f64| (b1 * b1 * a0 + b0 * b0) / (2.0 * a0 * a1);
            let load = ise_parseval(&c, &g, StepInput::Load).unwrap();
            assert!(rel(load, ise(0.0, 1.0)) < 1e-9, "{kp} {ki}: {load}");
            let sp = ise_parseval(&c, &g, StepInput::Setpoint).unwrap();
            let want = ise(1.0, 1.0 + kp * (1.0 - b));
            assert!(rel(sp, want) < 1e-9, "{kp} {ki} {b}: {sp} vs {want}");
        }
        for (k, theta) in [(0.5, 1.0), (1.0, 0.5), (0.3, 2.0)] {
            let g = Plant::parse(&format!("exp(-{theta}s)/s")).unwrap();
            let c = Controller::parse(&format!("p:kc={k}")).unwrap();
            let sp = ise_parseval(&c, &g, StepInput::Setpoint).unwrap();
            let kt: f64 = k * theta;
            let want = (1.0 + kt.sin()) / (2.0 * k * kt.cos());
            assert!(rel(sp, want) < 1e-9, "{k} {theta}: {sp} vs {want}");
        }
    }

    /// The ISE of an unstable loop (PI with kc = 10 on 1/(s+1)^3, beyond the critical gain 8)
    /// and of an error that settles off zero (P control of 1/(s+1): the load error tends to
    /// -1/(1 + k); of e^(-s)/s: the load error to -1/k) are refused.
    #[test]
    fn ise_refuses_unstable_loops_and_steady_errors() {
        let c = Controller::parse("pi:kc=10,ti=5").unwrap();
        let g = Plant::parse("1/(s+1)^3").unwrap();
        assert_eq!(
            ise_parseval(&c, &g, StepInput::Load),
            Err(AnalysisError::UnstableClosedLoop("the ISE"))
        );
        // the load error's final value -G(0)/(1 + k G(0)): -1/2, -1/201 and -1/k; the set
        // point's 1 - k G(0)/(1 + k G(0)) = 1/(1 + k): 1/2 (an integrating plant has none)
        let cases = [
            ("p:kc=1", "1/(s+1)", StepInput::Load),
            ("p:kc=200", "1/(s+1)", StepInput::Load),
            ("p:kc=0.5", "exp(-s)/s", StepInput::Load),
            ("p:kc=1", "1/(s+1)", StepInput::Setpoint),
        ];
        for (ctrl, plant, input) in cases {
            let c = Controller::parse(ctrl).unwrap();
            let g = Plant::parse(plant).unwrap();
            let r = ise_parseval(&c, &g, input);
            assert!(
                matches!(r, Err(AnalysisError::NotApplicable(_))),
                "{plant}: {r:?}"
            );
        }
    }
}
