//! Prediction models: the delay-augmented discrete state space (exact ZOH), the step
//! response of a plant, and the nonlinear one-step map of a process with its input delay.

use super::MpcError;
use crate::model::{Plant, StateSpace};
use crate::process::{jacobians, Process};
use crate::sim::discretize::foh;
use nalgebra::{DMatrix, DVector};
use std::sync::Arc;

/// The split of a delay `theta = nd Ts + eps` into whole samples and a fraction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DelaySplit {
    pub nd: usize,
    pub eps: f64,
}

impl DelaySplit {
    pub fn new(theta: f64, ts: f64) -> Result<DelaySplit, MpcError> {
        if !(theta >= 0.0 && theta.is_finite()) {
            return Err(MpcError::Invalid {
                field: "delay",
                value: theta,
                reason: "must be >= 0 and finite",
            });
        }
        let r = theta / ts;
        if r > 10_000.0 {
            return Err(MpcError::Invalid {
                field: "delay",
                value: theta,
                reason: "more than 10000 samples",
            });
        }
        let mut nd = (r + 1e-9).floor() as usize;
        let mut eps = theta - nd as f64 * ts;
        if eps <= 1e-9 * ts {
            eps = 0.0;
        }
        if eps >= ts * (1.0 - 1e-9) {
            nd += 1;
            eps = 0.0;
        }
        Ok(DelaySplit { nd, eps })
    }
    /// Past inputs held in registers: `u_{k-1} .. u_{k-L}`.
    pub fn registers(&self) -> usize {
        self.nd + usize::from(self.eps > 0.0)
    }
}

/// `z_{k+1} = Phi z_k + Gamma u_k + c`, `y_k = C z_k + y0`, with
/// `z = [x; u_{k-1}; ...; u_{k-L}]` (see [`DelaySplit`]).
#[derive(Clone, Debug, PartialEq)]
pub struct AugmentedModel {
    pub phi: DMatrix<f64>,
    pub gamma: DVector<f64>,
    pub c: DVector<f64>,
    pub affine: DVector<f64>,
    pub y0: f64,
    /// The process states (the first `n` entries of `z`).
    pub n: usize,
    pub delay: DelaySplit,
    /// `Gamma_a + Gamma_b`: the effect of a constant input change over one sample on `x`.
    pub gamma_x: DVector<f64>,
}

impl AugmentedModel {
    /// The exact ZOH discretisation of `x' = A x + B u`, `y = C x` with the input delay
    /// `theta`.
    pub fn from_continuous(
        a: &DMatrix<f64>,
        b: &DVector<f64>,
        c: &DVector<f64>,
        theta: f64,
        ts: f64,
    ) -> Result<AugmentedModel, MpcError> {
        let n = a.nrows();
        let split = DelaySplit::new(theta, ts)?;
        let bm = DMatrix::from_column_slice(n, 1, b.as_slice());
        // Gamma_b = int_0^{Ts-eps} e^{A s} ds B, Gamma_a = e^{A (Ts-eps)} int_0^eps e^{A s} ds B
        let late = foh(a, &bm, ts - split.eps);
        let phi_x = foh(a, &bm, ts).phi;
        let gb = late.g0.column(0).into_owned();
        let ga = if split.eps > 0.0 {
            &late.phi * foh(a, &bm, split.eps).g0.column(0)
        } else {
            DVector::zeros(n)
        };
        let l = split.registers();
        let na = n + l;
        let mut phi = DMatrix::<f64>::zeros(na, na);
        phi.view_mut((0, 0), (n, n)).copy_from(&phi_x);
        let mut gamma = DVector::<f64>::zeros(na);
        // u_{k-nd}: the input itself when nd = 0, else register nd
        if split.nd == 0 {
            gamma.rows_mut(0, n).copy_from(&gb);
        } else {
            for i in 0..n {
                phi[(i, n + split.nd - 1)] += gb[i];
            }
        }
        if split.eps > 0.0 {
            for i in 0..n {
                phi[(i, n + split.nd)] += ga[i];
            }
        }
        // the shift registers: u_{k-1} <- u_k, u_{k-j} <- u_{k-j+1}
        if l > 0 {
            gamma[n] = 1.0;
            for j in 1..l {
                phi[(n + j, n + j - 1)] = 1.0;
            }
        }
        let mut cz = DVector::<f64>::zeros(na);
        cz.rows_mut(0, n).copy_from(c);
        Ok(AugmentedModel {
            phi,
            gamma,
            c: cz,
            affine: DVector::zeros(na),
            y0: 0.0,
            n,
            delay: split,
            gamma_x: &ga + &gb,
        })
    }

    /// A strictly proper plant in deviation variables (its controllable realisation).
    pub fn from_plant(g: &Plant, ts: f64) -> Result<AugmentedModel, MpcError> {
        let ss = StateSpace::from_tf(&g.tf)
            .ok_or_else(|| MpcError::Model(format!("{} is improper", g.to_expression())))?;
        if ss.d != 0.0 {
            return Err(MpcError::Model(format!(
                "{} has a direct feedthrough; a strictly proper plant is needed",
                g.to_expression()
            )));
        }
        AugmentedModel::from_continuous(&ss.a, &ss.b, &ss.c, g.delay, ts)
    }

    pub fn dim(&self) -> usize {
        self.phi.nrows()
    }
    pub fn output(&self, z: &DVector<f64>) -> f64 {
        self.c.dot(z) + self.y0
    }
    pub fn next(&self, z: &DVector<f64>, u: f64) -> DVector<f64> {
        &self.phi * z + &self.gamma * u + &self.affine
    }
    /// The step-response coefficients `g_1..g_len`: `g_l = C sum_{i<l} Phi^i Gamma`.
    pub fn step_response(&self, len: usize) -> Vec<f64> {
        let mut g = Vec::with_capacity(len);
        let mut v = self.gamma.clone();
        let mut acc = DVector::<f64>::zeros(self.dim());
        for _ in 0..len {
            acc += &v;
            g.push(self.c.dot(&acc));
            v = &self.phi * v;
        }
        g
    }
    /// The output over `p` samples from `z` with `u` held (the free response).
    pub fn free_response(&self, z: &DVector<f64>, u: f64, p: usize) -> Vec<f64> {
        let mut z = z.clone();
        (0..p)
            .map(|_| {
                z = self.next(&z, u);
                self.output(&z)
            })
            .collect()
    }
}

/// The nonlinear process as an internal model: `z = [x; u_{k-1}; ...; u_{k-L}]`, the one-step
/// map by RK4 with `substeps` steps per sample, split at the delay's fraction.
#[derive(Clone)]
pub struct NonlinearModel {
    pub process: Arc<dyn Process>,
    pub ts: f64,
    pub delay: DelaySplit,
    pub substeps: usize,
}

impl NonlinearModel {
    pub fn new(
        process: Arc<dyn Process>,
        ts: f64,
        substeps: usize,
    ) -> Result<NonlinearModel, MpcError> {
        let theta = process.input_delay() + process.measurement_delay();
        Ok(NonlinearModel {
            delay: DelaySplit::new(theta, ts)?,
            process,
            ts,
            substeps: substeps.max(1),
        })
    }
    pub fn n(&self) -> usize {
        self.process.states()
    }
    pub fn dim(&self) -> usize {
        self.n() + self.delay.registers()
    }
    /// The inputs the process sees over the sample: `(u_{k-nd-1}` for `eps`, `u_{k-nd})`.
    fn seen(&self, z: &DVector<f64>, u: f64) -> (f64, f64) {
        let n = self.n();
        let d = self.delay;
        let late = if d.nd == 0 { u } else { z[n + d.nd - 1] };
        let early = if d.eps > 0.0 { z[n + d.nd] } else { late };
        (early, late)
    }
    fn integrate(&self, x: &mut [f64], u: f64, h: f64, steps: usize) {
        crate::process::rk4_steps(self.process.as_ref(), x, u, h, steps);
    }
    /// `F(z, u)`: one sample of the nonlinear model.
    pub fn next(&self, z: &DVector<f64>, u: f64) -> DVector<f64> {
        self.next_with(z, u, 0.0)
    }
    /// One sample with an input disturbance `d` added to the input the process sees.
    pub fn next_with(&self, z: &DVector<f64>, u: f64, d: f64) -> DVector<f64> {
        let n = self.n();
        let (early, late) = self.seen(z, u);
        let mut x: Vec<f64> = z.as_slice()[..n].to_vec();
        let eps = self.delay.eps;
        if eps > 0.0 {
            let s = ((self.substeps as f64 * eps / self.ts).ceil() as usize).max(1);
            self.integrate(&mut x, early + d, eps, s);
        }
        let s = ((self.substeps as f64 * (self.ts - eps) / self.ts).ceil() as usize).max(1);
        self.integrate(&mut x, late + d, self.ts - eps, s);
        let mut out = z.clone();
        out.rows_mut(0, n).copy_from_slice(&x);
        let l = self.delay.registers();
        for j in (1..l).rev() {
            out[n + j] = z[n + j - 1];
        }
        if l > 0 {
            out[n] = u;
        }
        out
    }
    pub fn output(&self, z: &DVector<f64>) -> f64 {
        self.process.output(&z.as_slice()[..self.n()])
    }
    /// The local affine model at `(z, u_prev)` (METHODS 19.1): exact ZOH of the Jacobians at
    /// the estimate, `c = F(z, u_prev) - Phi z - Gamma u_prev`, `C` the output gradient and
    /// `y0 = h(x) - C x`.
    pub fn linearise(&self, z: &DVector<f64>, u_prev: f64) -> Result<AugmentedModel, MpcError> {
        let n = self.n();
        let x = &z.as_slice()[..n];
        let (a, b) = jacobians(self.process.as_ref(), x, u_prev);
        let cx = DVector::from_vec(self.process.output_gradient(x));
        if !(a
            .iter()
            .chain(b.iter())
            .chain(cx.iter())
            .all(|v| v.is_finite()))
        {
            return Err(MpcError::Model(format!(
                "a non-finite Jacobian at x = {x:?}"
            )));
        }
        let theta = self.delay.nd as f64 * self.ts + self.delay.eps;
        let mut m = AugmentedModel::from_continuous(&a, &b, &cx, theta, self.ts)?;
        let f = self.next(z, u_prev);
        m.affine = f - &m.phi * z - &m.gamma * u_prev;
        m.y0 = self.output(z) - m.c.dot(z);
        Ok(m)
    }
    /// The free response of the nonlinear model over `p` samples with `u` held.
    pub fn free_response(&self, z: &DVector<f64>, u: f64, d_in: f64, p: usize) -> Vec<f64> {
        let mut z = z.clone();
        (0..p)
            .map(|_| {
                z = self.next_with(&z, u, d_in);
                self.output(&z)
            })
            .collect()
    }
}

/// What the controller predicts with.
#[derive(Clone)]
pub enum PredictionModel {
    /// Cutler and Ramaker's step-response model `a_1..a_Nm` (deviation variables from the
    /// state at reset).
    StepResponse(Vec<f64>),
    /// A fixed linear (affine) state-space model.
    Linear(AugmentedModel),
    /// A nonlinear process, linearised at the estimate every sample.
    Successive(NonlinearModel),
}

impl PredictionModel {
    /// The step-response model of a plant: `a_i = y(i Ts)`, `i = 1..nm`, of the ZOH-sampled
    /// plant (delay included).
    pub fn step_response(g: &Plant, ts: f64, nm: usize) -> Result<PredictionModel, MpcError> {
        if nm == 0 {
            return Err(MpcError::Invalid {
                field: "step model length Nm",
                value: 0.0,
                reason: "must be >= 1",
            });
        }
        if g.rhp_poles() > 0 || g.integrators() > 0 {
            return Err(MpcError::Model(format!(
                "a step-response model needs a stable plant; {} is not (use state-space)",
                g.to_expression()
            )));
        }
        let m = AugmentedModel::from_plant(g, ts)?;
        Ok(PredictionModel::StepResponse(m.step_response(nm)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_of_a_delayed_first_order_plant_is_exact() {
        // a_i = 1 - exp(-(i Ts - theta)) for i Ts > theta, 0 before; fractional and whole delays
        for (theta, ts) in [(1.0, 0.5), (0.7, 0.5), (0.0, 0.3), (0.25, 0.1)] {
            let g = Plant::parse(&format!("exp(-{theta}s)/(s+1)")).unwrap();
            let m = AugmentedModel::from_plant(&g, ts).unwrap();
            let a = m.step_response(30);
            for (i, ai) in a.iter().enumerate() {
                let t = (i + 1) as f64 * ts - theta;
                let exact = if t > 0.0 { 1.0 - (-t).exp() } else { 0.0 };
                assert!(
                    (ai - exact).abs() < 1e-12,
                    "theta {theta}: a_{} = {ai} vs {exact}",
                    i + 1
                );
            }
        }
    }

    #[test]
    fn nonlinear_map_of_a_linear_process_equals_the_exact_discretisation() {
        let g = Plant::parse("exp(-0.35s)/((2s+1)(s+1))").unwrap();
        let lp = crate::process::LinearProcess::new(&g).unwrap();
        let nl = NonlinearModel::new(Arc::new(lp), 0.2, 40).unwrap();
        let lin = nl.linearise(&DVector::zeros(nl.dim()), 0.0).unwrap();
        let mut z1 = DVector::zeros(nl.dim());
        let mut z2 = z1.clone();
        for k in 0..40 {
            let u = if k < 20 { 1.0 } else { -0.5 };
            z1 = nl.next(&z1, u);
            z2 = lin.next(&z2, u);
            assert!((nl.output(&z1) - lin.output(&z2)).abs() < 1e-9, "{k}");
        }
        assert!(lin.affine.amax() < 1e-12);
    }
}
