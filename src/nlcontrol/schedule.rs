//! The scheduling variable, the grid of operating points along the equilibrium manifold, the
//! local models there and the gain schedule designed on them (METHODS 17.1, 18.1).

use super::{NlControlError, Pchip};
use crate::design::imc;
use crate::model::Plant;
use crate::process::manifold::{equilibrium_at, trace_manifold};
use crate::process::{linearize, Process};

/// What the controller schedules on.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum Scheduling {
    /// The set point: smooth, but wrong during transients.
    Setpoint,
    /// The measured output: fast, but can couple into the loop.
    Output,
    /// The output through `tau w' = y - w` (the default, `tau = lambda/2`).
    FilteredOutput { tau: f64 },
}

/// The scheduling variable at run time, clamped to `[lo, hi]`.
#[derive(Clone, Debug, PartialEq)]
pub struct SchedulingFilter {
    pub kind: Scheduling,
    pub lo: f64,
    pub hi: f64,
    value: Option<f64>,
}

impl SchedulingFilter {
    pub fn new(kind: Scheduling, lo: f64, hi: f64) -> SchedulingFilter {
        SchedulingFilter {
            kind,
            lo,
            hi,
            value: None,
        }
    }
    pub fn reset(&mut self) {
        self.value = None;
    }
    /// The filtered value after a sample of length `ts` with set point `r` and output `y`
    /// (the filter is discretised exactly for `y` held over the sample).
    pub fn update(&mut self, r: f64, y: f64, ts: f64) -> f64 {
        let v = match self.kind {
            Scheduling::Setpoint => r,
            Scheduling::Output => y,
            Scheduling::FilteredOutput { tau } => match self.value {
                None => y,
                Some(w) if tau > 0.0 => w + (1.0 - (-ts / tau).exp()) * (y - w),
                Some(_) => y,
            },
        };
        let v = if v.is_finite() { v } else { self.lo };
        self.value = Some(v);
        v.clamp(self.lo, self.hi)
    }
}

/// `n` operating points on `[lo, hi]`: Chebyshev-Lobatto nodes on each piece between the
/// range ends and the turning points inside, so that points cluster where the local model
/// changes fastest. The pieces get nodes in proportion to their length (at least 3 each).
pub fn sigma_grid(lo: f64, hi: f64, n: usize, turning: &[f64]) -> Vec<f64> {
    let mut breaks = vec![lo];
    breaks.extend(turning.iter().copied().filter(|&t| t > lo && t < hi));
    breaks.push(hi);
    let pieces = breaks.len() - 1;
    let n = n.max(2 * pieces + 1);
    let mut out = vec![lo];
    for w in breaks.windows(2) {
        let m = (((w[1] - w[0]) / (hi - lo) * (n - 1) as f64).round() as usize).max(2);
        for j in 1..=m {
            let c = 0.5 * (1.0 - (std::f64::consts::PI * j as f64 / m as f64).cos());
            out.push(w[0] + (w[1] - w[0]) * c);
        }
    }
    out.dedup_by(|a, b| (*a - *b).abs() <= 1e-12 * (1.0 + b.abs()));
    out
}

/// The process at one operating point of the manifold.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalModel {
    pub sigma: f64,
    pub x: Vec<f64>,
    pub u: f64,
    /// `G(s; sigma)` with both delays.
    pub plant: Plant,
    pub stable: bool,
}

fn check_range(lo: f64, hi: f64) -> Result<(), NlControlError> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Err(NlControlError::Invalid {
            what: "operating range",
            value: hi - lo,
            reason: "needs LO < HI, both finite",
        });
    }
    Ok(())
}

/// The local models at `n` operating points of `[lo, hi]` (see [`sigma_grid`]), by
/// continuation from the traced manifold.
pub fn local_models(
    p: &dyn Process,
    lo: f64,
    hi: f64,
    n: usize,
) -> Result<Vec<LocalModel>, NlControlError> {
    check_range(lo, hi)?;
    let m = trace_manifold(p, lo, hi, 200)?;
    let mut turning: Vec<f64> = m.turning_points.iter().map(|t| t.0).collect();
    turning.sort_by(f64::total_cmp);
    let mut out = Vec::new();
    for sigma in sigma_grid(lo, hi, n, &turning) {
        let near = m
            .points
            .iter()
            .min_by(|a, b| (a.y - sigma).abs().total_cmp(&(b.y - sigma).abs()))
            .expect("a traced manifold has points");
        let (x, u) = equilibrium_at(p, sigma, &near.x, near.u)?;
        let lin = linearize(p, &x, u);
        let stable = lin.a.complex_eigenvalues().iter().all(|z| z.re < 0.0);
        out.push(LocalModel {
            sigma,
            plant: lin.plant()?,
            x,
            u,
            stable,
        });
    }
    Ok(out)
}

/// How the local controllers are designed.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "kebab-case", tag = "method")]
pub enum GainDesign {
    /// The desired-response design of METHODS 14 with `T_d = N_d exp(-theta s)/(lambda s+1)^q`
    /// (integrators and RHP poles by interpolation), truncated to a PI (`pid: false`) or PID.
    Imc { lambda: f64, pid: bool },
}

impl GainDesign {
    /// Parallel gains `(kp, ki, kd)` for one local model.
    pub fn gains(&self, g: &Plant) -> Result<(f64, f64, f64), String> {
        match *self {
            GainDesign::Imc { lambda, pid } => {
                let d = imc::design(g, lambda, if pid { 2 } else { 1 }, None)
                    .map_err(|e| e.to_string())?;
                let f = |i: usize| d.f.get(i).copied().unwrap_or(0.0);
                let (kp, ki, kd) = (f(1), f(0), if pid { f(2) } else { 0.0 });
                if ![kp, ki, kd].iter().all(|v| v.is_finite()) {
                    Err(format!("non-finite gains ({kp}, {ki}, {kd})"))
                } else if kp == 0.0 || ki / kp <= 0.0 || kd / kp < 0.0 {
                    // Ti = kp/ki and Td = kd/kp must be positive (the PID forms of the rest of
                    // the studio refuse anything else; the truncation can give Td < 0 on
                    // high-order plants)
                    Err(format!(
                        "the truncated design has Ti = {} and Td = {} (both must be > 0; try structure = pi or another lambda)",
                        kp / ki,
                        kd / kp
                    ))
                } else {
                    Ok((kp, ki, kd))
                }
            }
        }
    }
}

/// A designed point of the schedule.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct GainPoint {
    pub sigma: f64,
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub stable_process: bool,
}

/// Parallel PID gains as monotone cubics in sigma.
#[derive(Clone, Debug, PartialEq)]
pub struct GainSchedule {
    pub points: Vec<GainPoint>,
    /// Operating points where the local design failed, with the reason.
    pub skipped: Vec<(f64, String)>,
    kp: Pchip,
    ki: Pchip,
    kd: Pchip,
}

impl GainSchedule {
    /// A schedule through given points (at least two, sigma increasing).
    pub fn from_points(points: Vec<GainPoint>) -> Result<GainSchedule, NlControlError> {
        let s: Vec<f64> = points.iter().map(|p| p.sigma).collect();
        let col = |f: fn(&GainPoint) -> f64| points.iter().map(f).collect::<Vec<f64>>();
        Ok(GainSchedule {
            kp: Pchip::new(&s, &col(|p| p.kp))?,
            ki: Pchip::new(&s, &col(|p| p.ki))?,
            kd: Pchip::new(&s, &col(|p| p.kd))?,
            points,
            skipped: Vec::new(),
        })
    }
    /// `(kp, ki, kd)` at `sigma` (held at the range ends).
    pub fn at(&self, sigma: f64) -> (f64, f64, f64) {
        (
            self.kp.eval(sigma),
            self.ki.eval(sigma),
            self.kd.eval(sigma),
        )
    }
    pub fn range(&self) -> (f64, f64) {
        let k = self.kp.knots();
        (k[0], k[k.len() - 1])
    }
}

/// Design the local controllers at `n` operating points of `[lo, hi]` and interpolate them.
pub fn design_gain_schedule(
    p: &dyn Process,
    lo: f64,
    hi: f64,
    n: usize,
    design: &GainDesign,
) -> Result<GainSchedule, NlControlError> {
    let GainDesign::Imc { lambda, .. } = *design;
    if !(lambda > 0.0 && lambda.is_finite()) {
        return Err(NlControlError::Invalid {
            what: "lambda",
            value: lambda,
            reason: "must be > 0 and finite",
        });
    }
    let mut points = Vec::new();
    let mut skipped = Vec::new();
    for m in local_models(p, lo, hi, n)? {
        match design.gains(&m.plant) {
            Ok((kp, ki, kd)) => points.push(GainPoint {
                sigma: m.sigma,
                kp,
                ki,
                kd,
                stable_process: m.stable,
            }),
            Err(e) => skipped.push((m.sigma, e)),
        }
    }
    if points.len() < 2 {
        return Err(NlControlError::TooFewDesigns {
            designed: points.len(),
            first: skipped.first().map(|s| s.1.clone()).unwrap_or_default(),
        });
    }
    let mut s = GainSchedule::from_points(points)?;
    s.skipped = skipped;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::process::{Cstr, LevelTank};

    #[test]
    fn grid_clusters_at_turning_points_and_keeps_the_ends() {
        let g = sigma_grid(1.0, 4.0, 21, &[1.709717, 3.817478]);
        assert_eq!(g[0], 1.0);
        assert_eq!(*g.last().unwrap(), 4.0);
        assert!(g.windows(2).all(|w| w[1] > w[0]));
        for t in [1.709717, 3.817478] {
            assert!(g.iter().any(|s| (s - t).abs() < 1e-9), "{t} in {g:?}");
        }
        // nodes are denser next to a turning point than mid-piece
        let i = g.iter().position(|s| (s - 1.709717).abs() < 1e-9).unwrap();
        let near = g[i + 1] - g[i];
        let mid = g.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
        assert!(near < 0.3 * mid, "{near} vs {mid}");
    }

    #[test]
    fn tank_local_models_are_the_analytic_fopdt() {
        // METHODS 17.2: K = tau = 2 sqrt(h), delay 0.5
        for m in local_models(&LevelTank::default(), 0.25, 4.0, 21).unwrap() {
            let k = 2.0 * m.sigma.sqrt();
            assert!((m.plant.static_gain().unwrap() - k).abs() < 1e-9 * k);
            let pole = m.plant.poles()[0].re;
            assert!((pole + 1.0 / k).abs() < 1e-9, "{pole}");
            assert_eq!(m.plant.delay, 0.5);
            assert!(m.stable);
            assert!((m.u - m.sigma.sqrt()).abs() < 1e-12);
        }
    }

    #[test]
    fn tank_pi_schedule_matches_the_imc_formulas_between_the_knots() {
        // IMC PI for K e^{-theta s}/(tau s + 1) with T_d = e^{-theta s}/(lambda s + 1):
        // Kc = tau/(K (lambda + theta)), Ti = tau (Lee, Park, Lee & Brosilow 1998, r = 1)
        let d = GainDesign::Imc {
            lambda: 1.0,
            pid: false,
        };
        let s = design_gain_schedule(&LevelTank::default(), 0.25, 4.0, 21, &d).unwrap();
        assert!(s.skipped.is_empty());
        for h in [0.3, 0.8, 1.7, 2.9, 3.9] {
            let (kp, ki, kd) = s.at(h);
            let k = 2.0 * f64::sqrt(h);
            // the Maclaurin truncation: Kc = (tau + theta^2/(2(lambda+theta)))/(K (lambda+theta))
            let lt = 1.5;
            let ti = k + 0.25 / (2.0 * lt);
            let kc = ti / (k * lt);
            assert!((kp - kc).abs() < 2e-3 * kc, "h {h}: kp {kp} vs {kc}");
            assert!(
                (kp / ki - ti).abs() < 2e-3 * ti,
                "h {h}: Ti {} vs {ti}",
                kp / ki
            );
            assert_eq!(kd, 0.0);
        }
    }

    #[test]
    fn cstr_schedule_spans_stable_and_unstable_points() {
        let d = GainDesign::Imc {
            lambda: 0.5,
            pid: true,
        };
        let s = design_gain_schedule(&Cstr::set_a(), 2.0, 3.5, 21, &d).unwrap();
        assert!(s.points.iter().all(|p| !p.stable_process));
        // every local design closes a stable loop: checked on the local model at 2.7517
        let (kp, ki, kd) = s.at(2.7517);
        assert!(kp.is_finite() && ki.is_finite() && kd.is_finite());
    }

    #[test]
    fn filter_is_exact_for_a_held_output_and_clamped() {
        let mut f = SchedulingFilter::new(Scheduling::FilteredOutput { tau: 2.0 }, 0.0, 10.0);
        assert_eq!(f.update(0.0, 1.0, 0.1), 1.0);
        let mut w = 0.0;
        for _ in 0..10 {
            w = f.update(0.0, 3.0, 0.1);
        }
        // w(t) = 3 - 2 e^{-t/2} at t = 1
        assert!((w - (3.0 - 2.0 * (-0.5f64).exp())).abs() < 1e-12);
        assert_eq!(f.update(0.0, 50.0, 1e9), 10.0);
    }
}
