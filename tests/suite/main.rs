//! One integration-test binary (nalgebra's pattern): reference values with their sources,
//! properties, and the command line.

mod accuracy;
mod analysis_reference;
mod cli;
mod cstr_unstable;
mod design_reference;
mod engine;
mod ident_reference;
mod ident_unstable;
mod ident_validation;
mod manifold;
mod mpc;
mod mpc_shortcut;
mod nlcontrol;
mod process_experiment;
mod properties;
mod scenario;
mod sim_reference;
mod spec_round_trip;
mod stabilisability;
mod step_doubling;
mod streaming;
mod structure;
mod studio;
mod tuning_reference;

/// Relative closeness.
pub fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * b.abs().max(1e-12)
}

/// Bisection on a bracket, for independent closed-form checks.
pub fn bisect(f: impl Fn(f64) -> f64, mut a: f64, mut b: f64) -> f64 {
    let fa = f(a);
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if (f(m) > 0.0) == (fa > 0.0) {
            a = m;
        } else {
            b = m;
        }
    }
    0.5 * (a + b)
}
