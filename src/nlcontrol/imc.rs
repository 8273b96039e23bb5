//! Nonlinear IMC by successive linearisation (METHODS 18.2), for stable processes.
//!
//! The internal model is the nonlinear process itself, run on the sample grid (RK4) with the
//! applied, saturated input and both delays (whole samples); `d_hat = y - y_m`. At sigma (the
//! model output through the scheduling filter) the local model is
//! `G(s) = N(s)/D(s) e^{-theta s}` (`D` monic); its minimum-phase part has the RHP zeros
//! mirrored, `N_-(s)`, with `N_-(0) = N(0)`. The IMC controller
//! `Q = D(s)/(N_-(s) (lambda s + 1)^rho)`, `rho = deg D - deg N_-`, is realised through the
//! filtered target `w`:
//!
//! `P(s) w = r - d_hat`, `P(s) = N_-(s) (lambda s + 1)^rho / N(0)` (so `P(0) = 1`),
//! `u = u_e(w) + [(D(s) - D(0))/N(0)] w`,
//!
//! where `u_e(w)` is the model's exact steady-state input for output `w` (Newton on the
//! manifold) and the derivatives of `w` are the filter's states (the highest from its ODE).
//! Linearised at an equilibrium, `du_e/dw = D(0)/N(0)` and this is exactly `Q(s; sigma)`; in
//! steady state `w = r - d_hat` and `u = u_e(w)`, so the model output is `r - d_hat` and the
//! plant output `r`: offset-free for any model error that leaves a steady state. The filter's
//! states are derivatives of one signal, so a change of the coefficients with sigma does not
//! bump the output. The filter is advanced each sample by the exact ZOH discretisation of its
//! companion form with the current coefficients.

use super::{NlControlError, Scheduling, SchedulingFilter};
use crate::controller::sampled::{Control, ControlOutput, ControlStatus};
use crate::model::plant::is_rhp;
use crate::model::Poly;
use crate::process::manifold::{equilibrium_at, trace_manifold};
use crate::process::{integrate_held, linearize, steady_state, Process};
use crate::sim::discretize::foh;
use nalgebra::DMatrix;
use num_complex::Complex64;
use std::collections::VecDeque;
use std::sync::Arc;

/// Settings of the nonlinear IMC.
#[derive(Clone, Debug, PartialEq)]
pub struct NonlinearImcSettings {
    pub lambda: f64,
    pub ts: f64,
    /// The validated operating range of the output (sigma and the target are clamped to it).
    pub range: (f64, f64),
    pub limits: Option<(f64, f64)>,
    /// Default: the model output through a filter of time constant `lambda/2`.
    pub scheduling: Option<Scheduling>,
    /// Largest RK4 step of the internal model (default `ts/10`).
    pub max_step: Option<f64>,
}

/// The nonlinear IMC as a sampled controller.
pub struct NonlinearImc {
    model: Arc<dyn Process>,
    s: NonlinearImcSettings,
    sched: SchedulingFilter,
    n_u: usize,
    n_y: usize,
    x_m: Vec<f64>,
    u_line: VecDeque<f64>,
    y_line: VecDeque<f64>,
    /// `w, w', .., w^(n-1)`.
    w: Vec<f64>,
    u: f64,
    /// Warm starts of the two manifold solves.
    at_sigma: (Vec<f64>, f64),
    at_target: (Vec<f64>, f64),
    pub model_failures: usize,
}

fn whole_samples(which: &'static str, delay: f64, ts: f64) -> Result<usize, NlControlError> {
    let k = (delay / ts).round();
    if (delay - k * ts).abs() > 1e-9 * ts.max(delay) {
        return Err(NlControlError::DelayNotOnGrid { which, delay, ts });
    }
    Ok(k as usize)
}

/// `N_-(s)`: the polynomial with the RHP roots of `n` mirrored, scaled so that `N_-(0) = N(0)`.
fn minimum_phase(n: &Poly) -> Poly {
    let roots = n.roots();
    let mut c = vec![Complex64::new(n.leading(), 0.0)];
    for z in roots {
        let z = if is_rhp(z) { -z } else { z };
        let mut next = vec![Complex64::new(0.0, 0.0); c.len() + 1];
        for (i, a) in c.iter().enumerate() {
            next[i + 1] += *a;
            next[i] -= *a * z;
        }
        c = next;
    }
    let p = Poly::new(c.iter().map(|v| v.re).collect());
    let k = n.coeff(0) / p.coeff(0);
    if k.is_finite() {
        p.scale(k)
    } else {
        p
    }
}

impl NonlinearImc {
    /// Check the range (every operating point stable) and start at rest.
    pub fn new(
        model: Arc<dyn Process>,
        s: NonlinearImcSettings,
    ) -> Result<NonlinearImc, NlControlError> {
        for (what, v) in [("lambda", s.lambda), ("ts", s.ts)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(NlControlError::Invalid {
                    what,
                    value: v,
                    reason: "must be > 0 and finite",
                });
            }
        }
        let (lo, hi) = s.range;
        let m = trace_manifold(model.as_ref(), lo, hi, 100)?;
        if let Some(p) = m.points.iter().find(|p| !p.stable) {
            return Err(NlControlError::UnstableOperatingPoint { sigma: p.y });
        }
        let n_u = whole_samples("input", model.input_delay(), s.ts)?;
        let n_y = whole_samples("measurement", model.measurement_delay(), s.ts)?;
        let start = (m.points[0].x.clone(), m.points[0].u);
        let sched = SchedulingFilter::new(
            s.scheduling.unwrap_or(Scheduling::FilteredOutput {
                tau: s.lambda / 2.0,
            }),
            lo,
            hi,
        );
        let mut c = NonlinearImc {
            x_m: model.initial_guess(),
            model,
            sched,
            n_u,
            n_y,
            u_line: VecDeque::new(),
            y_line: VecDeque::new(),
            w: Vec::new(),
            u: 0.0,
            at_sigma: start.clone(),
            at_target: start,
            model_failures: 0,
            s,
        };
        c.reset(0.0);
        Ok(c)
    }

    /// The local `(P, (D - D(0))/N(0))` at `sigma`, both ascending.
    fn local_filter(&mut self, sigma: f64) -> Option<(Poly, Poly)> {
        let p = self.model.as_ref();
        let (x, u) = equilibrium_at(p, sigma, &self.at_sigma.0, self.at_sigma.1).ok()?;
        let g = linearize(p, &x, u).plant().ok()?;
        self.at_sigma = (x, u);
        let (num, den) = (&g.tf.num, &g.tf.den);
        let n0 = num.coeff(0);
        if n0 == 0.0 || !n0.is_finite() {
            return None;
        }
        let nm = minimum_phase(num);
        let rho = den.degree()? - nm.degree()?;
        let pp = nm
            .mul(&Poly::new(vec![1.0, self.s.lambda]).powi(rho as u32))
            .scale(1.0 / n0);
        let mut dd = den.coeffs().to_vec();
        dd[0] = 0.0;
        Some((pp, Poly::new(dd).scale(1.0 / n0)))
    }

    fn steady_input(&mut self, target: f64) -> Option<f64> {
        let (lo, hi) = self.s.range;
        let target = target.clamp(lo, hi);
        let p = self.model.as_ref();
        let (x, u) = equilibrium_at(p, target, &self.at_target.0, self.at_target.1).ok()?;
        self.at_target = (x, u);
        Some(u)
    }
}

impl Control for NonlinearImc {
    fn reset(&mut self, u0: f64) {
        let p = self.model.as_ref();
        if let Ok(ss) = steady_state(p, u0, &self.at_sigma.0) {
            self.x_m = ss.x;
        }
        let y0 = p.output(&self.x_m);
        self.u = u0;
        self.u_line = std::iter::repeat_n(u0, self.n_u).collect();
        self.y_line = std::iter::repeat_n(y0, self.n_y).collect();
        let order = p.states();
        self.w = vec![0.0; order];
        self.w[0] = y0;
        self.sched.reset();
        self.at_target = (self.x_m.clone(), u0);
    }

    fn step(&mut self, _t: f64, r: f64, y: f64) -> ControlOutput {
        let p = Arc::clone(&self.model);
        let y_now = p.output(&self.x_m);
        self.y_line.push_back(y_now);
        let y_model = self.y_line.pop_front().unwrap_or(y_now);
        let e = r - (y - y_model);
        let sigma = self.sched.update(r, y_now, self.s.ts);
        let mut status = ControlStatus::Ok;
        let (u, next_w) = match self.local_filter(sigma) {
            Some((pp, dd)) => {
                let n = self.w.len().min(pp.degree().unwrap_or(0));
                let pn = pp.coeff(n);
                // the highest derivative from the filter's ODE, with the current input
                let top = (e - (0..n).map(|i| pp.coeff(i) * self.w[i]).sum::<f64>()) / pn;
                let ue = self.steady_input(self.w[0]);
                let deriv = |i: usize| if i < n { self.w[i] } else { top };
                let dyn_part: f64 = (1..=n).map(|i| dd.coeff(i) * deriv(i)).sum();
                // advance the companion form over the sample with e held
                let mut a = DMatrix::<f64>::zeros(n, n);
                for i in 0..n.saturating_sub(1) {
                    a[(i, i + 1)] = 1.0;
                }
                for i in 0..n {
                    a[(n - 1, i)] = -pp.coeff(i) / pn;
                }
                let mut b = DMatrix::<f64>::zeros(n, 1);
                b[(n - 1, 0)] = 1.0 / pn;
                let d = foh(&a, &b, self.s.ts);
                let wv = DMatrix::from_column_slice(n, 1, &self.w[..n]);
                let next = &d.phi * wv + &d.g0 * e;
                match ue {
                    Some(ue) => (ue + dyn_part, next.as_slice().to_vec()),
                    None => {
                        self.model_failures += 1;
                        status = ControlStatus::Fallback;
                        (self.u, next.as_slice().to_vec())
                    }
                }
            }
            None => {
                self.model_failures += 1;
                status = ControlStatus::Fallback;
                (self.u, self.w.clone())
            }
        };
        let mut u = u;
        if let Some((lo, hi)) = self.s.limits {
            if u <= lo || u >= hi {
                status = ControlStatus::Saturated;
            }
            u = u.clamp(lo, hi);
        }
        self.w[..next_w.len()].copy_from_slice(&next_w);
        self.u = u;
        // the model sees the applied input through the input delay
        self.u_line.push_back(u);
        let u_in = self.u_line.pop_front().unwrap_or(u);
        let h = self.s.max_step.unwrap_or(self.s.ts / 10.0);
        integrate_held(p.as_ref(), &mut self.x_m, u_in, self.s.ts, h);
        ControlOutput { u, status }
    }

    fn name(&self) -> String {
        "nonlinear IMC".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimum_phase_mirrors_rhp_zeros_and_keeps_the_dc_value() {
        // N = 2 (1 - s)(s + 3) = -2 s^2 - 4 s + 6  ->  N_- = 2 (1 + s)(s + 3)/... with N_-(0) = 6
        let n = Poly::new(vec![6.0, -4.0, -2.0]);
        let m = minimum_phase(&n);
        assert!((m.coeff(0) - 6.0).abs() < 1e-12);
        let mut r: Vec<f64> = m.roots().iter().map(|z| z.re).collect();
        r.sort_by(f64::total_cmp);
        assert!(
            (r[0] + 3.0).abs() < 1e-9 && (r[1] + 1.0).abs() < 1e-9,
            "{r:?}"
        );
    }
}
