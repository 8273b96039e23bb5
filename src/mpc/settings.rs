//! The settings of the receding-horizon QP, validated before anything is built.

use super::MpcError;
use crate::numeric::qp::QpOptions;

/// Horizons, weights and limits (see the module doc of [`crate::mpc`]).
#[derive(Clone, Debug, PartialEq)]
pub struct MpcSettings {
    /// Sample period.
    pub ts: f64,
    /// Prediction horizon `P` (samples).
    pub prediction_horizon: usize,
    /// Control horizon `M` (moves), `1 <= M <= P`.
    pub control_horizon: usize,
    /// Output weight `q`.
    pub output_weight: f64,
    /// Move weight `lambda > 0`.
    pub move_weight: f64,
    pub u_min: f64,
    pub u_max: f64,
    /// `|du| <= du_max` per sample.
    pub du_max: f64,
    /// Soft output limits.
    pub y_min: f64,
    pub y_max: f64,
    /// Slack penalty `rho2 e^2 + rho1 e`.
    pub slack_quadratic: f64,
    pub slack_linear: f64,
    pub qp: QpOptions,
}

impl MpcSettings {
    /// No limits, `q = 1`, slack penalties `1e4 e^2 + 1e2 e`.
    pub fn new(ts: f64, p: usize, m: usize, move_weight: f64) -> MpcSettings {
        MpcSettings {
            ts,
            prediction_horizon: p,
            control_horizon: m,
            output_weight: 1.0,
            move_weight,
            u_min: f64::NEG_INFINITY,
            u_max: f64::INFINITY,
            du_max: f64::INFINITY,
            y_min: f64::NEG_INFINITY,
            y_max: f64::INFINITY,
            slack_quadratic: 1e4,
            slack_linear: 1e2,
            qp: QpOptions::default(),
        }
    }

    pub fn has_output_limits(&self) -> bool {
        self.y_min.is_finite() || self.y_max.is_finite()
    }

    /// Every field checked; the error names the field and its value.
    pub fn validate(&self) -> Result<(), MpcError> {
        let bad = |field, value: f64, reason| {
            Err(MpcError::Invalid {
                field,
                value,
                reason,
            })
        };
        if !(self.ts > 0.0 && self.ts.is_finite()) {
            return bad("ts", self.ts, "must be > 0 and finite");
        }
        let (p, m) = (self.prediction_horizon, self.control_horizon);
        if p == 0 {
            return bad("prediction_horizon", 0.0, "must be >= 1");
        }
        if m == 0 {
            return bad("control_horizon", 0.0, "must be >= 1");
        }
        if m > p {
            return bad(
                "control_horizon",
                m as f64,
                "must not exceed the prediction horizon",
            );
        }
        if p > 10_000 {
            return bad("prediction_horizon", p as f64, "must be <= 10000");
        }
        if !(self.output_weight > 0.0 && self.output_weight.is_finite()) {
            return bad(
                "output_weight",
                self.output_weight,
                "must be > 0 and finite",
            );
        }
        if !(self.move_weight > 0.0 && self.move_weight.is_finite()) {
            return bad(
                "move_weight",
                self.move_weight,
                "must be > 0 and finite (H must be positive definite)",
            );
        }
        for (field, v) in [
            ("u_min", self.u_min),
            ("u_max", self.u_max),
            ("y_min", self.y_min),
            ("y_max", self.y_max),
        ] {
            if v.is_nan() {
                return bad(field, v, "must be a number");
            }
        }
        if self.u_min == f64::INFINITY
            || self.u_max == f64::NEG_INFINITY
            || !(self.u_min <= self.u_max)
        {
            return bad("u_min", self.u_min, "must be below u_max");
        }
        if self.y_min == f64::INFINITY
            || self.y_max == f64::NEG_INFINITY
            || !(self.y_min <= self.y_max)
        {
            return bad("y_min", self.y_min, "must be below y_max");
        }
        if !(self.du_max > 0.0) {
            return bad("du_max", self.du_max, "must be > 0 (inf for none)");
        }
        for (field, v) in [
            ("slack_quadratic", self.slack_quadratic),
            ("slack_linear", self.slack_linear),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return bad(field, v, "must be >= 0 and finite");
            }
        }
        if self.has_output_limits() && self.slack_quadratic <= 0.0 {
            return bad(
                "slack_quadratic",
                self.slack_quadratic,
                "must be > 0 with output limits",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_settings_name_the_field() {
        let ok = MpcSettings::new(0.5, 10, 3, 0.1);
        assert!(ok.validate().is_ok());
        let cases: Vec<(MpcSettings, &str)> = vec![
            (
                MpcSettings {
                    prediction_horizon: 0,
                    ..ok.clone()
                },
                "prediction_horizon",
            ),
            (
                MpcSettings {
                    control_horizon: 0,
                    ..ok.clone()
                },
                "control_horizon",
            ),
            (
                MpcSettings {
                    control_horizon: 11,
                    ..ok.clone()
                },
                "control_horizon",
            ),
            (
                MpcSettings {
                    move_weight: 0.0,
                    ..ok.clone()
                },
                "move_weight",
            ),
            (
                MpcSettings {
                    move_weight: -1.0,
                    ..ok.clone()
                },
                "move_weight",
            ),
            (
                MpcSettings {
                    move_weight: f64::NAN,
                    ..ok.clone()
                },
                "move_weight",
            ),
            (
                MpcSettings {
                    ts: f64::NAN,
                    ..ok.clone()
                },
                "ts",
            ),
            (
                MpcSettings {
                    u_min: f64::NAN,
                    ..ok.clone()
                },
                "u_min",
            ),
            (
                MpcSettings {
                    u_min: 2.0,
                    u_max: 1.0,
                    ..ok.clone()
                },
                "u_min",
            ),
            (
                MpcSettings {
                    du_max: 0.0,
                    ..ok.clone()
                },
                "du_max",
            ),
            (
                MpcSettings {
                    y_max: f64::NAN,
                    ..ok.clone()
                },
                "y_max",
            ),
        ];
        for (s, field) in cases {
            match s.validate() {
                Err(MpcError::Invalid { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }
}
