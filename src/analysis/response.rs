//! Step responses with their stability verdict: the simulation of `crate::sim` (the exact
//! continuous-time loop, unit set-point or load step) after the Nyquist count of the same loop
//! (`1 + C_y G e^{-theta s}`, negative feedback). An unstable loop is reported (`stable = false`,
//! no error integrals), not integrated to overflow; an inconclusive count (a loop at the edge of
//! stability) counts as unstable.

use super::{closed_loop_rhp, AnalysisError, OpenLoop};
use crate::controller::Controller;
use crate::model::Plant;
use crate::sim::{SimError, SimResult, SimSettings, StepInput, StepPlan};

/// Errors of a step response: the simulation's set-up, or the loop's analysis.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ResponseError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Analysis(#[from] AnalysisError),
}

/// Simulate a unit step of `input` for the loop of `c` and `g`, its stability decided by the
/// Nyquist count first.
pub fn simulate(
    c: &Controller,
    g: &Plant,
    input: StepInput,
    s: &SimSettings,
) -> Result<SimResult, ResponseError> {
    let plan = StepPlan::new(c, g, input, s)?;
    let (tf, delay) = plan.open_loop();
    let stable = match closed_loop_rhp(&OpenLoop { tf, delay }) {
        Ok(z) => z == Some(0),
        Err(AnalysisError::Inconclusive { .. }) => false,
        Err(e) => return Err(e.into()),
    };
    Ok(plan.run(stable)?)
}
