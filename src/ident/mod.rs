//! Relay identification (METHODS 3-9): relay limit-cycle figures, the time-weighted integral
//! transform with moving-window least squares, the delay scan, order selection, model reduction
//! (the apparent delay of a specified order), and the time-and-frequency-weighted transform that
//! removes unknown load disturbances.
//!
//! The model is `A(p) y(t) = B(p) u(t - theta)` with `A` monic of degree n. Each data window
//! `[t0, t0 + L]` is multiplied by the kernel `phi(tau) = d^q/dtau^q [sigma^N (1 - sigma)^N]`,
//! `sigma = tau/L`, `N = n + q + 1`, and integrated; integration by parts removes the unknown
//! initial conditions exactly (the kernel and its first N - q - 1 >= n derivatives vanish at both
//! ends), and `q >= 1` annihilates polynomial disturbances of degree < q. Every window gives one
//! equation linear in the parameters:
//! `sum_i a_i (-1)^i Y_i = sum_j b_j (-1)^j U_j`, `Y_i = int phi^(i) y`, `U_j = int phi^(j) u(. - theta)`.
//! The output integrals use Simpson's rule; the relay input integrals are exact from the
//! switching list (for every real theta). Deviation variables: `u = y = 0` before `t = 0`.
//!
//! Conventions (METHODS 0.3): deviation variables; polynomials in ascending coefficients; `A`
//! monic, stored as `a_0 .. a_{n-1}`; the relay acts on `e = -y` (`r = 0`) and starts high.
//!
//! The submodules follow the flow of one identification:
//! [`experiment`] (the record, CSV reading, switch-instant recovery, the noise level) ->
//! [`limit_cycle`] (the relay figures) -> [`transform`] (kernels, windows, rows) -> [`lsq`]
//! (plain and bias-compensated least squares) -> [`search`] (delay scan, order selection) ->
//! [`identify`](mod@identify) (the entry points, the interval-length choice) -> [`validation`]
//! (predicted limit cycle, residuals, support, uncertainty band).

pub mod experiment;
pub mod identify;
pub mod limit_cycle;
pub mod lsq;
pub mod search;
pub mod transform;
pub mod validation;

pub use experiment::{noise_std, read_csv, Experiment, IdentError, SquareParams};
pub use identify::{
    identify, identify_joint, identify_joint_with, identify_with, Candidate, IdentOptions,
    IdentSettings, Identified, WindowCandidate, WindowChoice, WindowReport, WINDOW_FACTORS,
};
pub use limit_cycle::{atv_fopdt, relay_figures, RelayFigures};
pub use lsq::{model_of, Fit};
pub use search::scan_delay;
pub use transform::Transform;
pub use validation::{
    band_check, predicted_cycle, steer_by_type, supported_order, type_check, validate,
    OrderReduction, TypeCheck, Validation,
};
