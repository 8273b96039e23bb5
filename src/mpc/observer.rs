//! Observers: the DMC output bias and the augmented steady-state Kalman filter (METHODS 19.3).

use super::model::AugmentedModel;
use super::MpcError;
use crate::numeric::dare::kalman_gain;
use nalgebra::{DMatrix, DVector};

/// Where the estimated disturbance enters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisturbanceModel {
    /// `y = C x + d` (a step at the output).
    Output,
    /// `x+ = Phi x + Gamma (u + d)` (a step at the input; integrating plants).
    Input,
    /// Input when the local model has an eigenvalue at 1 (an integrator), else output.
    Auto,
}

/// The observer of an [`super::Mpc`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ObserverKind {
    /// The model runs open loop; `d_k = y_k - y_model` (`K_x = 0`, `K_d = 1`).
    Dmc,
    /// The augmented Kalman filter with `cov w = qx I`, `cov w_d = qd`, `cov v = rv`.
    Kalman {
        qx: f64,
        qd: f64,
        rv: f64,
        disturbance: DisturbanceModel,
    },
}

impl ObserverKind {
    /// METHODS 19.3 defaults: `qx = 1e-6`, `qd = 1e-2`, `rv = 1e-4`.
    pub fn kalman_default() -> ObserverKind {
        ObserverKind::Kalman {
            qx: 1e-6,
            qd: 1e-2,
            rv: 1e-4,
            disturbance: DisturbanceModel::Auto,
        }
    }
    pub fn validate(&self) -> Result<(), MpcError> {
        if let ObserverKind::Kalman { qx, qd, rv, .. } = *self {
            for (field, v) in [("qx", qx), ("qd", qd), ("rv", rv)] {
                if !(v >= 0.0 && v.is_finite()) {
                    return Err(MpcError::Invalid {
                        field,
                        value: v,
                        reason: "must be >= 0 and finite",
                    });
                }
            }
            if !(rv > 0.0 && qd > 0.0) {
                return Err(MpcError::Invalid {
                    field: if rv > 0.0 { "qd" } else { "rv" },
                    value: if rv > 0.0 { qd } else { rv },
                    reason: "must be > 0",
                });
            }
        }
        Ok(())
    }
}

/// The gain of the correction `z += kz nu`, `d += kd nu`.
#[derive(Clone, Debug, PartialEq)]
pub struct KalmanGain {
    pub kz: DVector<f64>,
    pub kd: f64,
    /// The disturbance model the gain is for (never `Auto`).
    pub input_disturbance: bool,
}

/// Whether the process part of the model has an eigenvalue at 1 (within 1e-9).
pub fn has_integrator(m: &AugmentedModel) -> bool {
    let n = m.n;
    let phi = m.phi.view((0, 0), (n, n)).into_owned();
    phi.complex_eigenvalues()
        .iter()
        .any(|z| (z.re - 1.0).abs() < 1e-9 && z.im.abs() < 1e-9)
}

/// The steady-state Kalman gain of the model augmented with the disturbance state.
pub fn gain(
    m: &AugmentedModel,
    qx: f64,
    qd: f64,
    rv: f64,
    disturbance: DisturbanceModel,
) -> Result<KalmanGain, MpcError> {
    let input = match disturbance {
        DisturbanceModel::Input => true,
        DisturbanceModel::Output => false,
        DisturbanceModel::Auto => has_integrator(m),
    };
    let na = m.dim();
    let ne = na + 1;
    let mut a = DMatrix::<f64>::zeros(ne, ne);
    a.view_mut((0, 0), (na, na)).copy_from(&m.phi);
    a[(na, na)] = 1.0;
    let mut c = DMatrix::<f64>::zeros(1, ne);
    for j in 0..na {
        c[(0, j)] = m.c[j];
    }
    if input {
        for i in 0..m.n {
            a[(i, na)] = m.gamma_x[i];
        }
    } else {
        c[(0, na)] = 1.0;
    }
    let mut q = DMatrix::<f64>::zeros(ne, ne);
    for i in 0..m.n {
        q[(i, i)] = qx;
    }
    q[(na, na)] = qd;
    let r = DMatrix::from_element(1, 1, rv);
    let (_, k) = kalman_gain(&a, &c, &q, &r)?;
    Ok(KalmanGain {
        kz: k.rows(0, na).column(0).into_owned(),
        kd: k[(na, 0)],
        input_disturbance: input,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Plant;

    #[test]
    fn the_output_bias_gain_of_a_first_order_plant_matches_the_scalar_riccati_solution() {
        // with qx = 0 the state carries no noise: the filter is a random walk d seen through
        // v, P = (qd + sqrt(qd^2 + 4 qd rv))/2, K_d = P/(P + rv), K_x = 0
        let g = Plant::parse("1/(s+1)").unwrap();
        let m = AugmentedModel::from_plant(&g, 0.5).unwrap();
        let (qd, rv) = (1e-2, 1e-4);
        let k = gain(&m, 0.0, qd, rv, DisturbanceModel::Output).unwrap();
        let p = (qd + (qd * qd + 4.0 * qd * rv).sqrt()) / 2.0;
        assert!((k.kd - p / (p + rv)).abs() < 1e-10, "{}", k.kd);
        assert!(k.kz.amax() < 1e-10 && !k.input_disturbance);
        let gi = Plant::parse("exp(-0.5s)/s").unwrap();
        let mi = AugmentedModel::from_plant(&gi, 0.5).unwrap();
        assert!(has_integrator(&mi));
        let k = gain(&mi, 1e-6, qd, rv, DisturbanceModel::Auto).unwrap();
        assert!(k.input_disturbance && k.kd.abs() > 0.0);
    }
}
