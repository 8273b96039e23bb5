//! One evaluation, used by the studio's sweeps: a case (a plant with its parameters) through its
//! tasks (analyze, tune, design, simulate, identify) into typed rows with every metric
//! ([`case`]), and the curves of the charted cases ([`curves`]), so that the report only draws.
//! The conventions of the whole crate hold: negative feedback, `e = r - y`, a load step at the
//! plant input, ideal-form PID parameters in the rows.

pub mod case;
pub mod curves;
pub mod task;

pub use case::{evaluate_case, CaseResult, NormKind, NormModel, Row};
pub use curves::CaseCurves;
pub use task::{Case, Task};
