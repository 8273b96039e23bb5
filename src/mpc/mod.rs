//! Constrained predictive control as Clarabel QPs: DMC (Cutler and Ramaker), linear MPC on a
//! state-space model, successive linearisation of a nonlinear process and QDMC with state
//! estimation (METHODS 17.1, 19).
//!
//! ## The receding-horizon law (METHODS 19.2)
//! At sample `k` the controller has the measurement `y_k` and the input `u_{k-1}` applied
//! since the last sample; it chooses the moves `dU = [du_k, ..., du_{k+M-1}]`, with
//! `u_{k+j} = u_{k+M-1}` for `j >= M`, minimising
//! `J = sum_{i=1..P} q (r_k - y_{k+i})^2 + lambda sum_{j<M} du_{k+j}^2`
//! (the set point is held over the horizon: no preview) subject to
//! `u_min <= u_{k-1} + T_M dU <= u_max`, `|dU| <= du_max` (hard) and
//! `y_min - e <= Y <= y_max + e`, `e >= 0` with the slack penalised by
//! `rho2 e^2 + rho1 e` (soft). The prediction is `Y = Y_free + S dU` with the dynamic matrix
//! `S_ij = g_{i-j+1}` (`i >= j`), `g_l` the step-response coefficients of the prediction model
//! (delay included) and `Y_free` the response with `u` held at `u_{k-1}`, plus the
//! disturbance estimate. As a QP in `dU` (and `e`): `H = 2 (q S'S + lambda I)`,
//! `g = -2 q S' (r 1 - Y_free)`; only `u_k = u_{k-1} + du_k` is applied.
//!
//! ## Prediction models ([`model`])
//! * **Step response** (DMC): `a_i = y(i Ts)`, `i = 1..Nm`, the unit step response of the
//!   ZOH-sampled plant, delay included (for `e^{-s}/(s+1)` at `Ts = 0.5`: `a_1 = a_2 = 0`,
//!   `a_3 = 1 - e^{-0.5}`). The free response is Cutler and Ramaker's:
//!   `y_free(k+i) = sum_{j>=1} a_{min(i+j, Nm)} du_{k-j} + d_k` with the output bias
//!   `d_k = y_k - sum_{j>=1} a_{min(j, Nm)} du_{k-j}` (the model is truncated at `Nm`).
//! * **State space**: the exact ZOH discretisation of the plant or of the local model with
//!   the delay `theta = nd Ts + eps` as shift registers of past inputs: over a sample the
//!   process sees `u_{k-nd-1}` for `eps` and `u_{k-nd}` for `Ts - eps`, so
//!   `x_{k+1} = Phi x_k + Gamma_a u_{k-nd-1} + Gamma_b u_{k-nd} + c`; the augmented state is
//!   `z = [x; u_{k-1}; ...; u_{k-L}]`. A process's input and measurement delays are one input
//!   delay for the internal model (a time-invariant system commutes with a delay).
//! * **Successive linearisation** (METHODS 17.1, 19.1): each sample the process is linearised
//!   at the estimate `(x_k, u_{k-1})`, discretised exactly, and the affine term
//!   `c_k = F(z_k, u_{k-1}) - Phi_k z_k - Gamma_k u_{k-1}` keeps the drift (`F` the nonlinear
//!   one-step map, RK4). **QDMC** (METHODS 19.3) takes `Y_free` from the nonlinear model
//!   integrated over `P` samples with `u` held, and `S` from the local model.
//!
//! ## Observers ([`observer`])
//! * DMC output bias: the model runs open loop on the applied inputs; `d_k = y_k - y_model`.
//! * Augmented Kalman filter: `x+ = Phi x + Gamma u + w`, `d+ = d + w_d`, `y = C x + d + v`
//!   (output disturbance) or `x+ = Phi x + Gamma (u + d) + w`, `y = C x + v` (input
//!   disturbance, for integrating plants where the output model is not detectable), with the
//!   steady-state gain from the DARE, `cov w = qx I`, `cov w_d = qd`, `cov v = rv`.
//!
//! ## Units and conventions
//! Time in the plant's unit; `u_k` is held from sample `k` on; `y_k` is measured before the
//! move at `k`. A plant expression is in deviation variables from rest; a process is in its own
//! absolute variables, starting at the operating point given.
//!
//! [`tracking`] holds the state-feedback MPC of the Python peer's speed case (condensed and
//! sparse formulations).

pub mod control;
pub mod model;
pub mod observer;
pub mod qp;
pub mod settings;
pub mod tracking;

pub use control::{Linearisation, Mpc, MpcRecord, Qdmc};
pub use model::{AugmentedModel, PredictionModel};
pub use observer::{DisturbanceModel, ObserverKind};
pub use settings::MpcSettings;

/// Errors of the predictive controllers (a failed QP is an outcome, not an error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MpcError {
    #[error("{field} = {value} is invalid: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("the prediction model: {0}")]
    Model(String),
    #[error(transparent)]
    Qp(#[from] crate::numeric::qp::QpError),
    #[error("the Kalman gain: {0}")]
    Dare(#[from] crate::numeric::dare::DareError),
    #[error(transparent)]
    Process(#[from] crate::process::ProcessError),
}
