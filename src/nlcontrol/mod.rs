//! Nonlinear control by successive linearisation (METHODS 17-18): controllers whose linear
//! design is redone along the equilibrium manifold of a [`Process`](crate::process::Process)
//! and which run sample by sample as [`Control`](crate::controller::sampled::Control).
//!
//! * The **scheduling variable** sigma is the set point, the measured output, or (default) the
//!   output through a first-order filter of time constant `lambda/2`, clamped to the validated
//!   range of the manifold ([`Scheduling`]).
//! * The **nonlinear PID** ([`NonlinearPid`]) has gains designed at a grid of operating points
//!   (21 by default, clustered at turning points and range ends) with the desired-response
//!   design of METHODS 14 (unstable poles by interpolation), interpolated in sigma by a monotone
//!   cubic ([`Pchip`]), and runs in velocity form, so that its linearisation at every
//!   equilibrium is the local design (Rugh's extended-linearisation condition).
//! * The **nonlinear IMC** ([`NonlinearImc`]) runs the nonlinear model beside the plant; its
//!   controller `Q = G_-^{-1} (lambda s + 1)^{-rho}` is realised through the filtered target
//!   `w` (`P(s) w = r - d_hat`, `P(0) = 1`) as `u = u_e(w) + [(D(s) - D(0))/N(0)] w`, with the
//!   exact steady-state inverse `u_e` of the model: offset-free by construction and equal to
//!   the local IMC controller at every equilibrium. It is for stable processes; at unstable
//!   operating points the equivalent feedback form is the nonlinear PID with the same design.
//!
//! Conventions: negative feedback, `e = r - y`; the PID is in parallel gains
//! `u = kp (b r - y) + ki int e + kd d(-y)/dt` (derivative filtered by `kd/(kp N)`), whose
//! ideal-form equivalents are `Kc = kp`, `Ti = kp/ki`, `Td = kd/kp`.

pub mod imc;
pub mod pchip;
pub mod pid;
pub mod schedule;

pub use imc::{NonlinearImc, NonlinearImcSettings};
pub use pchip::Pchip;
pub use pid::NonlinearPid;
pub use schedule::{
    design_gain_schedule, local_models, sigma_grid, GainDesign, GainPoint, GainSchedule,
    LocalModel, Scheduling, SchedulingFilter,
};

use crate::process::ProcessError;

/// Errors of the nonlinear controllers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NlControlError {
    #[error("{what} = {value} is invalid: {reason}")]
    Invalid {
        what: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("the local design failed at every operating point but {designed} (needs 2): {first}")]
    TooFewDesigns { designed: usize, first: String },
    #[error(
        "the process is open-loop unstable at sigma = {sigma}: an IMC with an unstable internal \
         model is not internally stable; use the scheduled feedback form (nonlinear PID with \
         the same desired-response design)"
    )]
    UnstableOperatingPoint { sigma: f64 },
    #[error(
        "{which} delay {delay} is not a whole number of samples of {ts} (the internal model \
         runs on the sample grid)"
    )]
    DelayNotOnGrid {
        which: &'static str,
        delay: f64,
        ts: f64,
    },
    #[error(transparent)]
    Process(#[from] ProcessError),
}
