//! [`Mpc`] and [`Qdmc`] as sampled controllers ([`Control`]): observer correction, local
//! model, free response, QP, move, model prediction, every sample (see [`crate::mpc`]).

use super::model::{AugmentedModel, NonlinearModel, PredictionModel};
use super::observer::{self, KalmanGain, ObserverKind};
use super::qp::{dynamic_matrix, MoveQp, Moves};
use super::{MpcError, MpcSettings};
use crate::controller::sampled::{Control, ControlOutput, ControlStatus};
use crate::model::Plant;
use crate::numeric::qp::QpStats;
use crate::process::Process;
use nalgebra::{DMatrix, DVector};
use std::collections::VecDeque;
use std::sync::Arc;

/// What happened at one sample.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct MpcRecord {
    pub du: f64,
    pub u: f64,
    /// A constraint changed the move (or the fallback was taken).
    pub binding: bool,
    pub fallback: bool,
    /// The QP status, or the reason the move was held (`error: ...`).
    pub status: String,
    pub solve_us: f64,
    /// Which path solved the QP (none when the move was held).
    pub path: Option<crate::numeric::qp::QpPath>,
}

/// How a process's model follows the operating point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Linearisation {
    /// Linearised once at the operating point.
    Fixed,
    /// Relinearised at the estimate every sample.
    Successive,
}

/// The receding-horizon controller (DMC, linear MPC, successive linearisation, QDMC).
pub struct Mpc {
    settings: MpcSettings,
    model: PredictionModel,
    observer: ObserverKind,
    nonlinear_free: bool,
    qp: MoveQp,
    x0: Vec<f64>,
    u_prev: f64,
    z: DVector<f64>,
    d: f64,
    moves: VecDeque<f64>,
    settled: f64,
    kalman: Option<KalmanGain>,
    records: Vec<MpcRecord>,
    first_gain: Option<Vec<f64>>,
    name: String,
}

impl Mpc {
    /// The general constructor: `x0` is the internal model's process state at rest with the
    /// input `u0` given to [`Control::reset`] (ignored by a step-response model).
    pub fn new(
        model: PredictionModel,
        observer: ObserverKind,
        settings: MpcSettings,
        x0: Vec<f64>,
    ) -> Result<Mpc, MpcError> {
        settings.validate()?;
        observer.validate()?;
        let (p, m) = (settings.prediction_horizon, settings.control_horizon);
        let (dm, n, name) = match &model {
            PredictionModel::StepResponse(a) => {
                if !matches!(observer, ObserverKind::Dmc) {
                    return Err(MpcError::Model(
                        "a step-response model has no state: use the dmc observer or a state-space model".into(),
                    ));
                }
                (dynamic_matrix(a, p, m), 0, format!("dmc(Nm={})", a.len()))
            }
            PredictionModel::Linear(lm) => (
                dynamic_matrix(&lm.step_response(p), p, m),
                lm.n,
                "mpc(state-space)".to_string(),
            ),
            PredictionModel::Successive(nl) => {
                let mut z = DVector::from_element(nl.dim(), 0.0);
                if x0.len() != nl.n() {
                    return Err(MpcError::Model(format!(
                        "x0 has {} entries, the process {}",
                        x0.len(),
                        nl.n()
                    )));
                }
                z.rows_mut(0, nl.n()).copy_from_slice(&x0);
                let lm = nl.linearise(&z, 0.0)?;
                (
                    dynamic_matrix(&lm.step_response(p), p, m),
                    nl.n(),
                    "mpc(successive)".to_string(),
                )
            }
        };
        if !x0.is_empty() && x0.len() != n {
            return Err(MpcError::Model(format!(
                "x0 has {} entries, the model {n}",
                x0.len()
            )));
        }
        if let Some(v) = x0.iter().find(|v| !v.is_finite()) {
            return Err(MpcError::Invalid {
                field: "x0",
                value: *v,
                reason: "must be finite",
            });
        }
        let qp = MoveQp::new(&settings, &dm)?;
        let mut c = Mpc {
            name: format!("{name},P={p},M={m}"),
            settings,
            model,
            observer,
            nonlinear_free: false,
            qp,
            x0,
            u_prev: 0.0,
            z: DVector::zeros(0),
            d: 0.0,
            moves: VecDeque::new(),
            settled: 0.0,
            kalman: None,
            records: Vec::new(),
            first_gain: None,
        };
        c.reset(0.0);
        Ok(c)
    }

    /// DMC on a plant: its step-response model with `nm` coefficients and the output bias.
    pub fn dmc(g: &Plant, nm: usize, settings: MpcSettings) -> Result<Mpc, MpcError> {
        let ts = settings.ts;
        Mpc::new(
            PredictionModel::step_response(g, ts, nm)?,
            ObserverKind::Dmc,
            settings,
            vec![],
        )
    }

    /// MPC on the delay-augmented state-space model of a plant (deviation variables).
    pub fn state_space(
        g: &Plant,
        observer: ObserverKind,
        settings: MpcSettings,
    ) -> Result<Mpc, MpcError> {
        let m = AugmentedModel::from_plant(g, settings.ts)?;
        let n = m.n;
        Mpc::new(PredictionModel::Linear(m), observer, settings, vec![0.0; n])
    }

    /// MPC on a process started at rest at `(x_op, u_op)` (pass `u_op` to [`Control::reset`]
    /// as well, as the engine's `LoopSettings::u0`), its model linearised once there or
    /// every sample at the estimate. `substeps`: RK4 steps per sample of the internal model.
    pub fn for_process(
        process: Arc<dyn Process>,
        x_op: &[f64],
        u_op: f64,
        linearisation: Linearisation,
        observer: ObserverKind,
        settings: MpcSettings,
        substeps: usize,
    ) -> Result<Mpc, MpcError> {
        let nl = NonlinearModel::new(process, settings.ts, substeps)?;
        if x_op.len() != nl.n() || !u_op.is_finite() {
            return Err(MpcError::Model(format!(
                "the operating point has {} states (u = {u_op}), the process {}",
                x_op.len(),
                nl.n()
            )));
        }
        let model = match linearisation {
            Linearisation::Successive => PredictionModel::Successive(nl),
            Linearisation::Fixed => {
                let mut z = DVector::from_element(nl.dim(), u_op);
                z.rows_mut(0, nl.n()).copy_from_slice(x_op);
                PredictionModel::Linear(nl.linearise(&z, u_op)?)
            }
        };
        let mut c = Mpc::new(model, observer, settings, x_op.to_vec())?;
        c.reset(u_op);
        Ok(c)
    }

    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }
    /// One record per sample since the last reset.
    pub fn records(&self) -> &[MpcRecord] {
        &self.records
    }
    pub fn qp_stats(&self) -> &QpStats {
        self.qp.stats()
    }
    /// The first row of the unconstrained gain at the first sample since reset:
    /// `du_k = K_1 (r 1 - Y_free)`.
    pub fn unconstrained_gain_first_row(&self) -> Option<&[f64]> {
        self.first_gain.as_deref()
    }
    /// The current disturbance estimate.
    pub fn disturbance(&self) -> f64 {
        self.d
    }

    fn step_model_output(&self, a: &[f64], i: usize) -> f64 {
        let nm = a.len();
        let mut y = a[nm - 1] * self.settled;
        for (j, du) in self.moves.iter().enumerate() {
            y += a[(i + j).min(nm - 1)] * du;
        }
        y
    }

    /// Observer correction, local model and free response: `(Y_free, new S or None)`.
    fn predict(&mut self, y: f64) -> Result<(Vec<f64>, Option<DMatrix<f64>>), MpcError> {
        let (p, m) = (
            self.settings.prediction_horizon,
            self.settings.control_horizon,
        );
        let u = self.u_prev;
        match &self.model {
            PredictionModel::StepResponse(a) => {
                self.d = y - self.step_model_output(a, 0);
                let yf = (1..=p)
                    .map(|i| self.step_model_output(a, i) + self.d)
                    .collect();
                Ok((yf, None))
            }
            PredictionModel::Linear(lm) => {
                let lm = lm.clone();
                self.correct(&lm, y, |z| lm.output(z))?;
                let yf = self.linear_free(&lm, p);
                Ok((yf, None))
            }
            PredictionModel::Successive(nl) => {
                let nl = nl.clone();
                let prior = nl.linearise(&self.z, u)?;
                self.correct(&prior, y, |z| nl.output(z))?;
                let lm = nl.linearise(&self.z, u)?;
                let sm = dynamic_matrix(&lm.step_response(p), p, m);
                let yf = if self.nonlinear_free {
                    let (din, dout) = self.split_disturbance();
                    nl.free_response(&self.z, u, din, p)
                        .iter()
                        .map(|v| v + dout)
                        .collect()
                } else {
                    self.linear_free(&lm, p)
                };
                Ok((yf, Some(sm)))
            }
        }
    }

    fn split_disturbance(&self) -> (f64, f64) {
        match &self.kalman {
            Some(k) if k.input_disturbance => (self.d, 0.0),
            _ => (0.0, self.d),
        }
    }

    fn linear_free(&self, lm: &AugmentedModel, p: usize) -> Vec<f64> {
        let (din, dout) = self.split_disturbance();
        let mut z = self.z.clone();
        let mut push = DVector::<f64>::zeros(lm.dim());
        push.rows_mut(0, lm.n).copy_from(&(&lm.gamma_x * din));
        (0..p)
            .map(|_| {
                z = lm.next(&z, self.u_prev) + &push;
                lm.output(&z) + dout
            })
            .collect()
    }

    /// The measurement update of the state and disturbance estimates.
    fn correct(
        &mut self,
        lm: &AugmentedModel,
        y: f64,
        out: impl Fn(&DVector<f64>) -> f64,
    ) -> Result<(), MpcError> {
        match self.observer {
            ObserverKind::Dmc => {
                self.d = y - out(&self.z);
            }
            ObserverKind::Kalman {
                qx,
                qd,
                rv,
                disturbance,
            } => {
                let refresh =
                    self.kalman.is_none() || matches!(self.model, PredictionModel::Successive(_));
                if refresh {
                    self.kalman = Some(observer::gain(lm, qx, qd, rv, disturbance)?);
                }
                let k = self.kalman.as_ref().expect("set above");
                let dout = if k.input_disturbance { 0.0 } else { self.d };
                let nu = y - out(&self.z) - dout;
                self.z += &k.kz * nu;
                self.d += k.kd * nu;
            }
        }
        Ok(())
    }

    /// Propagate the internal model with the applied input.
    fn advance(&mut self, u: f64, du: f64) {
        let (din, _) = self.split_disturbance();
        match &self.model {
            PredictionModel::StepResponse(a) => {
                self.moves.push_front(du);
                if self.moves.len() > a.len() {
                    self.settled += self.moves.pop_back().unwrap_or(0.0);
                }
            }
            PredictionModel::Linear(lm) => {
                let mut z = lm.next(&self.z, u);
                for i in 0..lm.n {
                    z[i] += lm.gamma_x[i] * din;
                }
                self.z = z;
            }
            PredictionModel::Successive(nl) => {
                self.z = nl.next_with(&self.z, u, din);
            }
        }
    }

    fn sample(&mut self, r: f64, y: f64) -> Result<Moves, MpcError> {
        if !y.is_finite() || !r.is_finite() {
            return Err(MpcError::Invalid {
                field: if y.is_finite() { "r" } else { "y" },
                value: if y.is_finite() { r } else { y },
                reason: "must be finite",
            });
        }
        let (yf, sm) = self.predict(y)?;
        if let Some(sm) = sm {
            self.qp.set_dynamic_matrix(&sm)?;
        }
        let mv = self.qp.solve(&yf, r, self.u_prev)?;
        if self.records.is_empty() {
            self.first_gain = Some(
                self.qp
                    .unconstrained_gain()
                    .row(0)
                    .iter()
                    .copied()
                    .collect(),
            );
        }
        Ok(mv)
    }
}

impl Control for Mpc {
    fn reset(&mut self, u0: f64) {
        self.u_prev = u0;
        self.d = 0.0;
        self.moves.clear();
        self.settled = 0.0;
        self.kalman = None;
        self.records.clear();
        self.first_gain = None;
        let dim = match &self.model {
            PredictionModel::StepResponse(_) => 0,
            PredictionModel::Linear(m) => m.dim(),
            PredictionModel::Successive(nl) => nl.dim(),
        };
        let mut z = DVector::from_element(dim, u0);
        for (i, v) in self.x0.iter().enumerate().take(dim) {
            z[i] = *v;
        }
        self.z = z;
    }

    fn step(&mut self, _t: f64, r: f64, y: f64) -> ControlOutput {
        let (du, status, rec) = match self.sample(r, y) {
            Ok(mv) => {
                let du = mv.du[0];
                let st = if mv.fallback {
                    ControlStatus::Fallback
                } else if mv.binding {
                    ControlStatus::Saturated
                } else {
                    ControlStatus::Ok
                };
                (
                    du,
                    st,
                    (
                        mv.binding,
                        mv.fallback,
                        mv.status,
                        mv.solve_us,
                        Some(mv.path),
                    ),
                )
            }
            // no usable data this sample: hold the input, an outcome, not a panic
            Err(e) => (
                0.0,
                ControlStatus::Fallback,
                (true, true, format!("error: {e}"), 0.0, None),
            ),
        };
        let mut u = self.u_prev + du;
        let mut du = du;
        if !rec.1 {
            // a QP solution on an active input limit (the KKT-verified shortcut's lies on it, not
            // strictly inside like an interior point's) can be an ulp beyond it after the sum
            let s = &self.settings;
            let near = |lim: f64| 1e-9 * (1.0 + lim.abs());
            let lim = if u > s.u_max && u - s.u_max <= near(s.u_max) {
                Some(s.u_max)
            } else if u < s.u_min && s.u_min - u <= near(s.u_min) {
                Some(s.u_min)
            } else {
                None
            };
            if let Some(l) = lim {
                u = l;
                du = u - self.u_prev;
            }
        }
        self.advance(u, du);
        self.u_prev = u;
        self.records.push(MpcRecord {
            du,
            u,
            binding: rec.0,
            fallback: rec.1,
            status: rec.2,
            solve_us: rec.3,
            path: rec.4,
        });
        ControlOutput { u, status }
    }

    fn name(&self) -> String {
        self.name.clone()
    }
    fn qp_stats(&self) -> Option<QpStats> {
        Some(self.qp.stats().clone())
    }
}

/// QDMC (Garcia 1984; METHODS 19.3): successive linearisation for the dynamic matrix, the free
/// response from the nonlinear model, and (by default) the augmented Kalman filter.
pub struct Qdmc(Mpc);

impl Qdmc {
    /// QDMC on a process started at rest at `(x_op, u_op)`.
    pub fn new(
        process: Arc<dyn Process>,
        x_op: &[f64],
        u_op: f64,
        observer: ObserverKind,
        settings: MpcSettings,
        substeps: usize,
    ) -> Result<Qdmc, MpcError> {
        let mut m = Mpc::for_process(
            process,
            x_op,
            u_op,
            Linearisation::Successive,
            observer,
            settings,
            substeps,
        )?;
        m.nonlinear_free = true;
        let (p, mm) = (m.settings.prediction_horizon, m.settings.control_horizon);
        m.name = format!("qdmc,P={p},M={mm}");
        Ok(Qdmc(m))
    }
    pub fn inner(&self) -> &Mpc {
        &self.0
    }
}

impl Control for Qdmc {
    fn reset(&mut self, u0: f64) {
        self.0.reset(u0)
    }
    fn step(&mut self, t: f64, r: f64, y: f64) -> ControlOutput {
        self.0.step(t, r, y)
    }
    fn name(&self) -> String {
        self.0.name()
    }
    fn qp_stats(&self) -> Option<QpStats> {
        Some(self.0.qp.stats().clone())
    }
}
