//! Processes `x' = f(x, u)`, `y = h(x)`, with an input delay (on `u`) and a measurement delay
//! (on `y`): the home of nonlinear plants (the CSTR, the level tank) next to linear ones.
//!
//! * Jacobians `A = df/dx`, `B = df/du`, `C = dh/dx` are exact: forward-mode dual numbers over
//!   the right-hand side where the process provides them ([`Process::rhs_dual`]), else central
//!   differences with relative step `1e-6` (METHODS 17.1).
//! * Steady states by damped Newton on `f(x, u) = 0`.
//! * [`linearize`] gives the affine local model `f(x, u) ~ f0 + A (x - x0) + B (u - u0)` (the
//!   drift `f0` kept for points off the equilibrium manifold) and its transfer function
//!   `G(s) = C (sI - A)^{-1} B exp(-(theta_u + theta_y) s)` as a [`Plant`] (exact delay), in
//!   deviation variables.
//! * A linear [`Plant`] is a process too ([`LinearProcess`]), which the simulation engine
//!   propagates exactly.
//!
//! Units are the process's own (dimensionless for the Uppal-Ray-Poore CSTR, m and min for the
//! tank); time in the same unit as the delays.

pub mod bundled;
pub mod dual;
pub mod expr;
pub mod manifold;
pub mod ode;

pub use bundled::{Cstr, LevelTank};
pub use dual::{Dual, Scalar};
pub use manifold::{operating_point, steady_states, trace_manifold, Manifold, OperatingPoint};
pub use ode::{OdeProcess, ProcessFileError};

use crate::model::{Plant, Poly, StateSpace};
use nalgebra::{DMatrix, DVector};

/// Errors of process evaluation.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProcessError {
    #[error("no steady state found for u = {u} from x0 = {x0:?}: {reason}")]
    NoSteadyState {
        u: f64,
        x0: Vec<f64>,
        reason: String,
    },
    #[error("the Jacobian df/dx is singular at x = {x:?}")]
    SingularJacobian { x: Vec<f64> },
    #[error("{what} = {value} is invalid: {reason}")]
    Invalid {
        what: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("the linear model cannot be a process: {0}")]
    NotAProcess(String),
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
}

/// A process `x' = f(x, u)`, `y = h(x)` with delays on the input and the measurement.
pub trait Process: Send + Sync {
    fn name(&self) -> &str;
    fn states(&self) -> usize;
    /// `dx = f(x, u)`.
    fn rhs(&self, x: &[f64], u: f64, dx: &mut [f64]);
    /// The same over dual numbers, for exact Jacobians; `false` when not provided.
    fn rhs_dual(&self, _x: &[Dual], _u: Dual, _dx: &mut [Dual]) -> bool {
        false
    }
    /// `y = h(x)`.
    fn output(&self, x: &[f64]) -> f64;
    /// `dh/dx`; by default central differences.
    fn output_gradient(&self, x: &[f64]) -> Vec<f64> {
        let mut g = vec![0.0; x.len()];
        let mut xp = x.to_vec();
        for j in 0..x.len() {
            let h = 1e-6 * x[j].abs().max(1.0);
            xp[j] = x[j] + h;
            let fp = self.output(&xp);
            xp[j] = x[j] - h;
            let fm = self.output(&xp);
            xp[j] = x[j];
            g[j] = (fp - fm) / (2.0 * h);
        }
        g
    }
    fn input_delay(&self) -> f64 {
        0.0
    }
    fn measurement_delay(&self) -> f64 {
        0.0
    }
    /// A starting point for the steady-state search.
    fn initial_guess(&self) -> Vec<f64> {
        vec![0.0; self.states()]
    }
    /// The linear process behind this one, for the engine's exact propagation.
    fn as_linear(&self) -> Option<&LinearProcess> {
        None
    }
}

/// `(A, B)` at `(x, u)`: dual numbers where the process provides them, else central
/// differences.
pub fn jacobians(p: &dyn Process, x: &[f64], u: f64) -> (DMatrix<f64>, DVector<f64>) {
    let n = p.states();
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut b = DVector::<f64>::zeros(n);
    let mut xd: Vec<Dual> = x.iter().map(|&v| Dual::constant(v)).collect();
    let mut dx = vec![Dual::default(); n];
    let exact = p.rhs_dual(&xd, Dual::constant(u), &mut dx);
    if exact {
        for j in 0..n {
            xd[j] = Dual::variable(x[j]);
            p.rhs_dual(&xd, Dual::constant(u), &mut dx);
            for i in 0..n {
                a[(i, j)] = dx[i].deriv;
            }
            xd[j] = Dual::constant(x[j]);
        }
        p.rhs_dual(&xd, Dual::variable(u), &mut dx);
        for i in 0..n {
            b[i] = dx[i].deriv;
        }
        return (a, b);
    }
    let mut fp = vec![0.0; n];
    let mut fm = vec![0.0; n];
    let mut xp = x.to_vec();
    for j in 0..n {
        let h = 1e-6 * x[j].abs().max(1.0);
        xp[j] = x[j] + h;
        p.rhs(&xp, u, &mut fp);
        xp[j] = x[j] - h;
        p.rhs(&xp, u, &mut fm);
        xp[j] = x[j];
        for i in 0..n {
            a[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
        }
    }
    let h = 1e-6 * u.abs().max(1.0);
    p.rhs(x, u + h, &mut fp);
    p.rhs(x, u - h, &mut fm);
    for i in 0..n {
        b[i] = (fp[i] - fm[i]) / (2.0 * h);
    }
    (a, b)
}

/// A steady state and its local model.
#[derive(Clone, Debug, PartialEq)]
pub struct SteadyState {
    pub x: Vec<f64>,
    pub u: f64,
    pub y: f64,
}

/// The steady state for input `u` reached by damped Newton from `x0`.
pub fn steady_state(p: &dyn Process, u: f64, x0: &[f64]) -> Result<SteadyState, ProcessError> {
    if !u.is_finite() {
        return Err(ProcessError::Invalid {
            what: "u",
            value: u,
            reason: "must be finite",
        });
    }
    let n = p.states();
    let mut x = DVector::from_column_slice(x0);
    let mut f = vec![0.0; n];
    let norm = |p: &dyn Process, x: &DVector<f64>, f: &mut Vec<f64>| {
        p.rhs(x.as_slice(), u, f);
        f.iter().map(|v| v * v).sum::<f64>().sqrt()
    };
    let mut r = norm(p, &x, &mut f);
    for _ in 0..100 {
        if r <= 1e-13 * (1.0 + x.norm()) {
            return Ok(SteadyState {
                y: p.output(x.as_slice()),
                x: x.as_slice().to_vec(),
                u,
            });
        }
        let (a, _) = jacobians(p, x.as_slice(), u);
        let rhs = -DVector::from_column_slice(&f);
        let Some(dx) = a.clone().lu().solve(&rhs) else {
            return Err(ProcessError::SingularJacobian {
                x: x.as_slice().to_vec(),
            });
        };
        let mut step = 1.0;
        let mut improved = false;
        for _ in 0..30 {
            let xt = &x + &dx * step;
            let rt = norm(p, &xt, &mut f);
            if rt.is_finite() && rt < r {
                x = xt;
                r = rt;
                improved = true;
                break;
            }
            step *= 0.5;
        }
        if !improved {
            break;
        }
    }
    p.rhs(x.as_slice(), u, &mut f);
    let r = f.iter().map(|v| v * v).sum::<f64>().sqrt();
    if r <= 1e-9 * (1.0 + x.norm()) {
        return Ok(SteadyState {
            y: p.output(x.as_slice()),
            x: x.as_slice().to_vec(),
            u,
        });
    }
    Err(ProcessError::NoSteadyState {
        u,
        x0: x0.to_vec(),
        reason: format!("Newton stalled with |f| = {r:.3e}"),
    })
}

/// The affine local model at `(x0, u0)`: `x' ~ drift + A (x - x0) + B (u - u0)`,
/// `y ~ y0 + C (x - x0)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linearization {
    pub x0: Vec<f64>,
    pub u0: f64,
    pub y0: f64,
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    pub c: DVector<f64>,
    /// `f(x0, u0)`: zero on the equilibrium manifold.
    pub drift: DVector<f64>,
    pub input_delay: f64,
    pub measurement_delay: f64,
}

/// Linearise `p` at `(x0, u0)`.
pub fn linearize(p: &dyn Process, x0: &[f64], u0: f64) -> Linearization {
    let n = p.states();
    let (a, b) = jacobians(p, x0, u0);
    let mut f = vec![0.0; n];
    p.rhs(x0, u0, &mut f);
    Linearization {
        x0: x0.to_vec(),
        u0,
        y0: p.output(x0),
        a,
        b,
        c: DVector::from_vec(p.output_gradient(x0)),
        drift: DVector::from_vec(f),
        input_delay: p.input_delay(),
        measurement_delay: p.measurement_delay(),
    }
}

impl Linearization {
    /// `C (sI - A)^{-1} B` by the Faddeev-LeVerrier recursion, with both delays:
    /// `adj(sI - A) = sum_k M_k s^{n-k}`, `M_1 = I`, `M_k = A M_{k-1} + c_{n-k+1} I`,
    /// `c_{n-k} = -tr(A M_k)/k`.
    pub fn plant(&self) -> Result<Plant, ProcessError> {
        let n = self.a.nrows();
        let mut den = vec![0.0; n + 1]; // ascending, den[n] = 1
        den[n] = 1.0;
        let mut num = vec![0.0; n]; // ascending powers of s
        let mut m = DMatrix::<f64>::identity(n, n);
        for k in 1..=n {
            if k > 1 {
                m = &self.a * &m + DMatrix::<f64>::identity(n, n) * den[n - k + 1];
            }
            // numerator coefficient of s^{n-k}
            num[n - k] = self.c.dot(&(&m * &self.b));
            let am = &self.a * &m;
            den[n - k] = -am.trace() / k as f64;
        }
        let g = Plant::new(
            Poly::new(num),
            Poly::new(den),
            self.input_delay + self.measurement_delay,
        )?;
        Ok(g)
    }
}

/// A linear plant as a process: its controllable canonical realisation, the plant's delay as
/// the input delay (strictly proper plants; the engine propagates it exactly).
#[derive(Clone, Debug)]
pub struct LinearProcess {
    pub plant: Plant,
    pub ss: StateSpace,
    name: String,
}

impl LinearProcess {
    pub fn new(plant: &Plant) -> Result<LinearProcess, ProcessError> {
        let ss = StateSpace::from_tf(&plant.tf)
            .ok_or_else(|| ProcessError::NotAProcess("improper".into()))?;
        if ss.d != 0.0 {
            return Err(ProcessError::NotAProcess(
                "a biproper plant has a direct feedthrough; a process output is y = h(x)".into(),
            ));
        }
        Ok(LinearProcess {
            plant: plant.clone(),
            name: plant.to_expression(),
            ss,
        })
    }
}

impl Process for LinearProcess {
    fn name(&self) -> &str {
        &self.name
    }
    fn states(&self) -> usize {
        self.ss.order()
    }
    fn rhs(&self, x: &[f64], u: f64, dx: &mut [f64]) {
        let n = self.states();
        for (i, d) in dx.iter_mut().enumerate().take(n) {
            let mut acc = self.ss.b[i] * u;
            for (j, xj) in x.iter().enumerate().take(n) {
                acc += self.ss.a[(i, j)] * xj;
            }
            *d = acc;
        }
    }
    fn rhs_dual(&self, x: &[Dual], u: Dual, dx: &mut [Dual]) -> bool {
        let n = self.states();
        for (i, d) in dx.iter_mut().enumerate().take(n) {
            let mut acc = Dual::constant(self.ss.b[i]) * u;
            for (j, xj) in x.iter().enumerate().take(n) {
                acc = acc + Dual::constant(self.ss.a[(i, j)]) * *xj;
            }
            *d = acc;
        }
        true
    }
    fn output(&self, x: &[f64]) -> f64 {
        self.ss.c.iter().zip(x).map(|(c, x)| c * x).sum()
    }
    fn output_gradient(&self, _x: &[f64]) -> Vec<f64> {
        self.ss.c.iter().copied().collect()
    }
    fn input_delay(&self) -> f64 {
        self.plant.delay
    }
    fn as_linear(&self) -> Option<&LinearProcess> {
        Some(self)
    }
}

/// Integrate `x' = f(x, u)` with `u` held, over `duration`, by classical RK4 in equal steps of
/// at most `max_step` (the one-step map of a sampled model, METHODS 19.1).
pub fn integrate_held(p: &dyn Process, x: &mut [f64], u: f64, duration: f64, max_step: f64) {
    if duration <= 0.0 {
        return;
    }
    let steps = (duration / max_step).ceil().max(1.0) as usize;
    rk4_steps(p, x, u, duration, steps);
}

/// `steps` classical RK4 steps of `x' = f(x, u)` with `u` held, over `duration`.
pub fn rk4_steps(p: &dyn Process, x: &mut [f64], u: f64, duration: f64, steps: usize) {
    let n = x.len();
    if duration <= 0.0 || steps == 0 {
        return;
    }
    let h = duration / steps as f64;
    let (mut k1, mut k2, mut k3, mut k4) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut tmp = vec![0.0; n];
    for _ in 0..steps {
        p.rhs(x, u, &mut k1);
        for i in 0..n {
            tmp[i] = x[i] + 0.5 * h * k1[i];
        }
        p.rhs(&tmp, u, &mut k2);
        for i in 0..n {
            tmp[i] = x[i] + 0.5 * h * k2[i];
        }
        p.rhs(&tmp, u, &mut k3);
        for i in 0..n {
            tmp[i] = x[i] + h * k3[i];
        }
        p.rhs(&tmp, u, &mut k4);
        for i in 0..n {
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
    }
}
