//! Design problems as plain data: a controller structure, an objective and constraints.
//!
//! Objectives are error integrals of unit steps: the load step at the plant input, the set-point
//! step, or `J = J_setpoint + W J_load` (`both`, METHODS 13.1's weighted ISE with `W = 1`).
//! Constraints are written as engineers do: `gm>=2` (upper gain margin), `gml<=1.5` (lower gain
//! margin of an unstable loop), `pm>=45` (degrees), `ms<=1.6`, `mt<=1.3`, `rho>=0.5`,
//! `dm>=0.2` (seconds), `overshoot<=0.05` (fraction). Closed-loop stability is always required.

use serde::Serialize;
use std::fmt;

/// Errors of problem specification.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProblemError {
    #[error("constraint '{text}': {reason}")]
    Constraint { text: String, reason: String },
    #[error("{field} = '{value}': {reason}")]
    Invalid {
        field: &'static str,
        value: String,
        reason: String,
    },
}

/// Error integral of a unit step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Criterion {
    Ise,
    Iae,
    Itae,
    /// `int t^k e^2 dt`.
    Tise(u32),
}

impl Criterion {
    pub fn parse(s: &str) -> Result<Criterion, ProblemError> {
        let bad = |r: &str| ProblemError::Invalid {
            field: "objective",
            value: s.into(),
            reason: r.into(),
        };
        match s {
            "ise" => Ok(Criterion::Ise),
            "iae" => Ok(Criterion::Iae),
            "itae" => Ok(Criterion::Itae),
            _ => {
                let k = s
                    .strip_prefix("tise:")
                    .ok_or_else(|| bad("expected ise, iae, itae or tise:K"))?;
                let k: u32 = k
                    .parse()
                    .map_err(|_| bad("K in tise:K must be a whole number"))?;
                if k > 4 {
                    return Err(bad("K in tise:K must be at most 4"));
                }
                Ok(if k == 0 {
                    Criterion::Ise
                } else {
                    Criterion::Tise(k)
                })
            }
        }
    }
    pub fn name(&self) -> String {
        match self {
            Criterion::Ise => "ise".into(),
            Criterion::Iae => "iae".into(),
            Criterion::Itae => "itae".into(),
            Criterion::Tise(k) => format!("tise:{k}"),
        }
    }
}

/// Which steps the objective integrates.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Disturbance {
    Load,
    Setpoint,
    /// `J_setpoint + load_weight * J_load`.
    Both {
        load_weight: f64,
    },
}

impl Disturbance {
    pub fn parse(s: &str, load_weight: f64) -> Result<Disturbance, ProblemError> {
        if !(load_weight >= 0.0 && load_weight.is_finite()) {
            return Err(ProblemError::Invalid {
                field: "load-weight",
                value: load_weight.to_string(),
                reason: "must be >= 0".into(),
            });
        }
        match s {
            "load" => Ok(Disturbance::Load),
            "setpoint" => Ok(Disturbance::Setpoint),
            "both" => Ok(Disturbance::Both { load_weight }),
            _ => Err(ProblemError::Invalid {
                field: "disturbance",
                value: s.into(),
                reason: "expected load, setpoint or both".into(),
            }),
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Disturbance::Load => "load",
            Disturbance::Setpoint => "setpoint",
            Disturbance::Both { .. } => "both",
        }
    }
}

/// The objective of a design.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Objective {
    pub criterion: Criterion,
    pub disturbance: Disturbance,
}

/// What a constraint bounds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Quantity {
    /// Upper gain margin (the factor by which the loop gain may rise).
    Gm,
    /// Lower gain margin (the factor by which it may fall), unstable loops.
    Gml,
    /// Phase margin, degrees (minimum over all gain crossovers).
    Pm,
    Ms,
    Mt,
    /// Robustness index `min |1 + L(jw)|`.
    Rho,
    /// Delay margin, seconds.
    Dm,
    /// Set-point overshoot, fraction.
    Overshoot,
}

impl Quantity {
    pub fn name(&self) -> &'static str {
        match self {
            Quantity::Gm => "gm",
            Quantity::Gml => "gml",
            Quantity::Pm => "pm",
            Quantity::Ms => "ms",
            Quantity::Mt => "mt",
            Quantity::Rho => "rho",
            Quantity::Dm => "dm",
            Quantity::Overshoot => "overshoot",
        }
    }
    fn parse(s: &str) -> Option<Quantity> {
        Some(match s {
            "gm" => Quantity::Gm,
            "gml" => Quantity::Gml,
            "pm" => Quantity::Pm,
            "ms" => Quantity::Ms,
            "mt" => Quantity::Mt,
            "rho" => Quantity::Rho,
            "dm" => Quantity::Dm,
            "overshoot" => Quantity::Overshoot,
            _ => return None,
        })
    }
    /// The direction in which the quantity is natural to bound.
    fn natural(&self) -> Sense {
        match self {
            Quantity::Gm | Quantity::Pm | Quantity::Rho | Quantity::Dm => Sense::Ge,
            Quantity::Gml | Quantity::Ms | Quantity::Mt | Quantity::Overshoot => Sense::Le,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Sense {
    #[serde(rename = ">=")]
    Ge,
    #[serde(rename = "<=")]
    Le,
}

/// One constraint `quantity >= bound` or `quantity <= bound`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Constraint {
    pub quantity: Quantity,
    pub sense: Sense,
    pub bound: f64,
}

impl fmt::Display for Constraint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let op = if self.sense == Sense::Ge { ">=" } else { "<=" };
        write!(f, "{}{}{}", self.quantity.name(), op, self.bound)
    }
}

impl Constraint {
    /// Parse `gm>=2`, `ms<=1.6`, ... (spaces allowed).
    pub fn parse(text: &str) -> Result<Constraint, ProblemError> {
        let err = |r: &str| ProblemError::Constraint {
            text: text.into(),
            reason: r.into(),
        };
        let t: String = text.chars().filter(|c| !c.is_whitespace()).collect();
        let (name, sense, val) = if let Some((a, b)) = t.split_once(">=") {
            (a, Sense::Ge, b)
        } else if let Some((a, b)) = t.split_once("<=") {
            (a, Sense::Le, b)
        } else {
            return Err(err(
                "expected NAME>=VALUE or NAME<=VALUE, e.g. gm>=2, ms<=1.6",
            ));
        };
        let quantity = Quantity::parse(name).ok_or_else(|| {
            err("unknown quantity (expected gm, gml, pm, ms, mt, rho, dm, overshoot)")
        })?;
        let bound: f64 = val.parse().map_err(|_| err("the bound is not a number"))?;
        if !bound.is_finite() {
            return Err(err("the bound must be finite"));
        }
        if sense != quantity.natural() {
            return Err(err(match quantity.natural() {
                Sense::Ge => "this quantity takes a lower bound (>=)",
                Sense::Le => "this quantity takes an upper bound (<=)",
            }));
        }
        let ok = match quantity {
            Quantity::Gm | Quantity::Gml | Quantity::Ms | Quantity::Mt => bound > 1.0,
            Quantity::Pm => bound > 0.0 && bound < 180.0,
            Quantity::Rho => bound > 0.0 && bound < 1.0,
            Quantity::Dm => bound > 0.0,
            Quantity::Overshoot => bound >= 0.0,
        };
        if !ok {
            return Err(err("bound out of range (gm, gml, ms, mt > 1; 0 < pm < 180; 0 < rho < 1; dm > 0; overshoot >= 0)"));
        }
        Ok(Constraint {
            quantity,
            sense,
            bound,
        })
    }

    /// Normalised violation: <= 0 when satisfied. `value = None` means the quantity is absent
    /// (no crossing): satisfied for a lower-bounded margin, and for `gml` (no lower limit).
    /// `d violation / d value` (where the value is defined).
    pub fn violation_slope(&self) -> f64 {
        match self.sense {
            Sense::Ge => -1.0 / self.bound.abs().max(1e-12),
            Sense::Le => 1.0 / self.bound.abs().max(1e-3),
        }
    }

    pub fn violation(&self, value: Option<f64>) -> f64 {
        match (self.sense, value) {
            (_, None) => -1.0,
            (Sense::Ge, Some(v)) => (self.bound - v) / self.bound.abs().max(1e-12),
            (Sense::Le, Some(v)) => (v - self.bound) / self.bound.abs().max(1e-3),
        }
    }
}

pub use super::outcome::ConstraintReport;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn criteria_parse_and_name() {
        for (s, c) in [
            ("ise", Criterion::Ise),
            ("iae", Criterion::Iae),
            ("itae", Criterion::Itae),
            ("tise:0", Criterion::Ise),
            ("tise:1", Criterion::Tise(1)),
            ("tise:4", Criterion::Tise(4)),
        ] {
            assert_eq!(Criterion::parse(s).unwrap(), c, "{s}");
        }
        for (c, n) in [
            (Criterion::Ise, "ise"),
            (Criterion::Iae, "iae"),
            (Criterion::Itae, "itae"),
            (Criterion::Tise(3), "tise:3"),
        ] {
            assert_eq!(c.name(), n);
            assert_eq!(Criterion::parse(n).unwrap(), c);
        }
        for (bad, why) in [
            ("tise:5", "at most 4"),
            ("tise:x", "whole number"),
            ("tise:-1", "whole number"),
            ("isE", "expected ise"),
            ("", "expected ise"),
        ] {
            match Criterion::parse(bad) {
                Err(ProblemError::Invalid { field, reason, .. }) => {
                    assert_eq!(field, "objective");
                    assert!(reason.contains(why), "{bad}: {reason}");
                }
                other => panic!("{bad}: {other:?}"),
            }
        }
    }

    #[test]
    fn disturbances_parse_and_name() {
        assert_eq!(Disturbance::parse("load", 1.0).unwrap(), Disturbance::Load);
        assert_eq!(
            Disturbance::parse("setpoint", 1.0).unwrap(),
            Disturbance::Setpoint
        );
        assert_eq!(
            Disturbance::parse("both", 0.25).unwrap(),
            Disturbance::Both { load_weight: 0.25 }
        );
        assert_eq!(
            Disturbance::parse("both", 0.0).unwrap(),
            Disturbance::Both { load_weight: 0.0 }
        );
        for w in [-0.1, f64::INFINITY, f64::NAN] {
            assert!(
                matches!(
                    Disturbance::parse("both", w),
                    Err(ProblemError::Invalid {
                        field: "load-weight",
                        ..
                    })
                ),
                "{w}"
            );
        }
        assert!(matches!(
            Disturbance::parse("loads", 1.0),
            Err(ProblemError::Invalid {
                field: "disturbance",
                ..
            })
        ));
        assert_eq!(Disturbance::Load.name(), "load");
        assert_eq!(Disturbance::Setpoint.name(), "setpoint");
        assert_eq!(Disturbance::Both { load_weight: 2.0 }.name(), "both");
    }

    #[test]
    fn constraints_parse_with_their_sense_and_range() {
        let all = [
            ("gm>=2", Quantity::Gm, Sense::Ge, 2.0),
            ("gml<=1.5", Quantity::Gml, Sense::Le, 1.5),
            ("pm >= 45", Quantity::Pm, Sense::Ge, 45.0),
            ("ms<=1.6", Quantity::Ms, Sense::Le, 1.6),
            ("mt<=1.3", Quantity::Mt, Sense::Le, 1.3),
            ("rho>=0.5", Quantity::Rho, Sense::Ge, 0.5),
            ("dm>=0.2", Quantity::Dm, Sense::Ge, 0.2),
            ("overshoot<=0.05", Quantity::Overshoot, Sense::Le, 0.05),
            ("overshoot<=0", Quantity::Overshoot, Sense::Le, 0.0),
        ];
        for (text, q, s, b) in all {
            let c = Constraint::parse(text).unwrap();
            assert_eq!((c.quantity, c.sense, c.bound), (q, s, b), "{text}");
            // Display writes what parse reads
            assert_eq!(Constraint::parse(&c.to_string()).unwrap(), c);
            assert_eq!(c.to_string(), text.replace(' ', ""));
        }
        // every name, each with its natural sense only
        for (name, sense) in [
            ("gm", ">="),
            ("gml", "<="),
            ("pm", ">="),
            ("ms", "<="),
            ("mt", "<="),
            ("rho", ">="),
            ("dm", ">="),
            ("overshoot", "<="),
        ] {
            let other = if sense == ">=" { "<=" } else { ">=" };
            let e = Constraint::parse(&format!("{name}{other}0.5"))
                .unwrap_err()
                .to_string();
            let want = if sense == ">=" {
                "lower bound (>=)"
            } else {
                "upper bound (<=)"
            };
            assert!(e.contains(want), "{name}{other}: {e}");
            assert_eq!(Quantity::parse(name).unwrap().name(), name);
        }
        // the range of each bound, at its edges
        for bad in [
            "gm>=1",
            "gml<=1",
            "ms<=1",
            "mt<=0.5",
            "pm>=0",
            "pm>=180",
            "rho>=0",
            "rho>=1",
            "dm>=0",
            "overshoot<=-0.01",
            "gm>=inf",
            "ms<=nan",
        ] {
            let e = Constraint::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{bad}: {e}");
            assert!(
                e.contains("out of range") || e.contains("finite") || e.contains("not a number"),
                "{bad}: {e}"
            );
        }
        for good in [
            "gm>=1.0001",
            "pm>=179.9",
            "rho>=0.999",
            "dm>=1e-6",
            "mt<=1.0001",
        ] {
            assert!(Constraint::parse(good).is_ok(), "{good}");
        }
        for (bad, why) in [
            ("gm=2", "expected NAME>=VALUE"),
            ("gain>=2", "unknown quantity"),
            ("gm>=two", "not a number"),
        ] {
            let e = Constraint::parse(bad).unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    /// The normalised violation the optimiser sees: relative to the bound, <= 0 when met.
    #[test]
    fn violations_are_relative_to_the_bound() {
        let ms = Constraint::parse("ms<=1.6").unwrap();
        assert_eq!(ms.violation(Some(2.0)), (2.0 - 1.6) / 1.6);
        assert_eq!(ms.violation(Some(1.2)), (1.2 - 1.6) / 1.6);
        assert_eq!(ms.violation(None), -1.0);
        let gm = Constraint::parse("gm>=2").unwrap();
        assert_eq!(gm.violation(Some(1.5)), 0.25);
        assert_eq!(gm.violation(Some(3.0)), -0.5);
        assert_eq!(gm.violation(None), -1.0);
        // a zero overshoot bound is normalised by 1e-3, not divided by zero
        let os = Constraint::parse("overshoot<=0").unwrap();
        assert_eq!(os.violation(Some(0.002)), 2.0);
        assert_eq!(os.violation(Some(0.0)), 0.0);
        let os = Constraint::parse("overshoot<=0.05").unwrap();
        assert!((os.violation(Some(0.1)) - 1.0).abs() < 1e-15);
        let dm = Constraint::parse("dm>=0.2").unwrap();
        assert!((dm.violation(Some(0.1)) - 0.5).abs() < 1e-15);
        // the slope is the violation's derivative: (v(x + 1) - v(x)) for these affine maps
        for c in [&ms, &gm, &os, &dm] {
            let want = c.violation(Some(1.25)) - c.violation(Some(0.25));
            assert!(
                (c.violation_slope() - want).abs() < 1e-12,
                "{:?}",
                c.quantity
            );
        }
        assert_eq!(ms.violation_slope(), 1.0 / 1.6);
        assert_eq!(gm.violation_slope(), -0.5);
    }

    #[test]
    fn quantity_names() {
        for (q, n) in [
            (Quantity::Gm, "gm"),
            (Quantity::Gml, "gml"),
            (Quantity::Pm, "pm"),
            (Quantity::Ms, "ms"),
            (Quantity::Mt, "mt"),
            (Quantity::Rho, "rho"),
            (Quantity::Dm, "dm"),
            (Quantity::Overshoot, "overshoot"),
        ] {
            assert_eq!(q.name(), n);
            assert_eq!(Quantity::parse(n), Some(q));
        }
        assert_eq!(Quantity::parse("GM"), None);
    }
}
