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
use crate::model::{Plant, PlantClass, UnstableType};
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
    // grid minima refined by golden section in log w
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
                golden_min(|x| f(x.exp()), a, b, 40)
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
    if !e0.is_finite() || e0 > 1e12 {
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
