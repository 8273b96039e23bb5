//! The receding-horizon QP of METHODS 19.2 in the moves `dU` (and the output slack `e`),
//! assembled once on Clarabel and updated in place: `P = H`, `A` (the input, move and soft
//! output rows) and the vectors each sample; `H` and the output rows of `A` only when the
//! dynamic matrix changed.

use super::{MpcError, MpcSettings};
use crate::numeric::qp::{Qp, QpPath, QpSolution, QpStats, Sparse};
use nalgebra::{DMatrix, DVector};

/// The outcome of one sample's QP.
#[derive(Clone, Debug, PartialEq)]
pub struct Moves {
    pub du: Vec<f64>,
    /// The unconstrained moves `-H^{-1} g` of the same sample.
    pub unconstrained: Vec<f64>,
    /// Some constraint changed the solution (the QP moves differ from the unconstrained).
    pub binding: bool,
    pub fallback: bool,
    pub status: String,
    pub slack: f64,
    pub solve_us: f64,
    /// Which path solved the QP (the KKT-verified shortcut or Clarabel).
    pub path: QpPath,
}

/// The QP in `dU` for fixed horizons and limits.
pub struct MoveQp {
    s: MpcSettings,
    qp: Qp,
    nv: usize,
    slack: bool,
    /// The dynamic matrix the current `P` and `A` were built from.
    dyn_matrix: DMatrix<f64>,
    /// `(q S'S + lambda I)^{-1} q S'` for the current dynamic matrix.
    gain: DMatrix<f64>,
}

/// Row blocks of `A` in order: `u <= u_max` (M), `-u <= -u_min` (M), `du <= du_max` (M),
/// `-du <= du_max` (M), `y - e <= y_max` (P), `-y - e <= -y_min` (P), `-e <= 0`; each block
/// only when its limit is finite.
fn rows(s: &MpcSettings, sm: &DMatrix<f64>, slack: bool) -> (Vec<(usize, usize, f64)>, usize) {
    let (p, m) = (s.prediction_horizon, s.control_horizon);
    let mut t = Vec::new();
    let mut r = 0;
    for (on, sign) in [(s.u_max.is_finite(), 1.0), (s.u_min.is_finite(), -1.0)] {
        if on {
            for i in 0..m {
                for j in 0..=i {
                    t.push((r + i, j, sign));
                }
            }
            r += m;
        }
    }
    if s.du_max.is_finite() {
        for sign in [1.0, -1.0] {
            for i in 0..m {
                t.push((r + i, i, sign));
            }
            r += m;
        }
    }
    for (on, sign) in [(s.y_max.is_finite(), 1.0), (s.y_min.is_finite(), -1.0)] {
        if on {
            for i in 0..p {
                for j in 0..m.min(i + 1) {
                    t.push((r + i, j, sign * sm[(i, j)]));
                }
                t.push((r + i, m, -1.0));
            }
            r += p;
        }
    }
    if slack {
        t.push((r, m, -1.0));
        r += 1;
    }
    (t, r)
}

impl MoveQp {
    pub fn new(s: &MpcSettings, dyn_matrix: &DMatrix<f64>) -> Result<MoveQp, MpcError> {
        s.validate()?;
        let (p, m) = (s.prediction_horizon, s.control_horizon);
        if dyn_matrix.shape() != (p, m) {
            return Err(MpcError::Model(format!(
                "dynamic matrix {}x{}, expected {p}x{m}",
                dyn_matrix.nrows(),
                dyn_matrix.ncols()
            )));
        }
        let slack = s.has_output_limits();
        let nv = m + usize::from(slack);
        let h = Self::hessian(s, dyn_matrix, nv);
        let (t, nr) = rows(s, dyn_matrix, slack);
        let a = Sparse::from_triplets(nr, nv, &t);
        let qp = Qp::new(
            Sparse::dense_upper(&h),
            vec![0.0; nv],
            a,
            vec![0.0; nr],
            0,
            &s.qp,
        )?;
        Ok(MoveQp {
            s: s.clone(),
            qp,
            nv,
            slack,
            dyn_matrix: dyn_matrix.clone(),
            gain: Self::gain(s, dyn_matrix)?,
        })
    }

    fn hessian(s: &MpcSettings, sm: &DMatrix<f64>, nv: usize) -> DMatrix<f64> {
        let m = s.control_horizon;
        let mut h = DMatrix::<f64>::zeros(nv, nv);
        let core = (sm.transpose() * sm * s.output_weight
            + DMatrix::<f64>::identity(m, m) * s.move_weight)
            * 2.0;
        h.view_mut((0, 0), (m, m)).copy_from(&core);
        if nv > m {
            h[(m, m)] = 2.0 * s.slack_quadratic;
        }
        h
    }

    fn gain(s: &MpcSettings, sm: &DMatrix<f64>) -> Result<DMatrix<f64>, MpcError> {
        let m = s.control_horizon;
        let h =
            sm.transpose() * sm * s.output_weight + DMatrix::<f64>::identity(m, m) * s.move_weight;
        let hinv = h
            .cholesky()
            .ok_or_else(|| MpcError::Model("S'QS + W is not positive definite".into()))?
            .inverse();
        Ok(hinv * sm.transpose() * s.output_weight)
    }

    /// The unconstrained gain `K` (M x P): `dU = K (r 1 - Y_free)`.
    pub fn unconstrained_gain(&self) -> &DMatrix<f64> {
        &self.gain
    }
    pub fn dynamic_matrix(&self) -> &DMatrix<f64> {
        &self.dyn_matrix
    }
    pub fn stats(&self) -> &QpStats {
        self.qp.stats()
    }

    /// A new dynamic matrix (successive linearisation): `P` and the output rows of `A`.
    pub fn set_dynamic_matrix(&mut self, sm: &DMatrix<f64>) -> Result<(), MpcError> {
        if sm == &self.dyn_matrix {
            return Ok(());
        }
        if !sm.iter().all(|v| v.is_finite()) {
            return Err(MpcError::Model("a non-finite dynamic matrix".into()));
        }
        let gain = Self::gain(&self.s, sm)?;
        let h = Self::hessian(&self.s, sm, self.nv);
        let pv = self.qp.p_pattern().values_from(&h);
        self.qp.update_p(&pv)?;
        if self.s.has_output_limits() {
            let (t, nr) = rows(&self.s, sm, self.slack);
            let a = Sparse::from_triplets(nr, self.nv, &t);
            self.qp.update_a(&a.nzval)?;
        }
        self.dyn_matrix = sm.clone();
        self.gain = gain;
        Ok(())
    }

    /// Solve for the moves given the free response, the set point and `u_{k-1}`.
    pub fn solve(&mut self, y_free: &[f64], r: f64, u_prev: f64) -> Result<Moves, MpcError> {
        let s = &self.s;
        let (p, m) = (s.prediction_horizon, s.control_horizon);
        if y_free.len() != p
            || !y_free.iter().all(|v| v.is_finite())
            || !r.is_finite()
            || !u_prev.is_finite()
        {
            return Err(MpcError::Model(format!(
                "non-finite or mis-sized QP data (r = {r}, u = {u_prev})"
            )));
        }
        let err = DVector::from_fn(p, |i, _| r - y_free[i]);
        let sq = self.dyn_matrix.transpose() * &err * (-2.0 * s.output_weight);
        let mut q = vec![0.0; self.nv];
        q[..m].copy_from_slice(sq.as_slice());
        if self.slack {
            q[m] = s.slack_linear;
        }
        let mut b = Vec::new();
        if s.u_max.is_finite() {
            b.extend(std::iter::repeat(s.u_max - u_prev).take(m));
        }
        if s.u_min.is_finite() {
            b.extend(std::iter::repeat(u_prev - s.u_min).take(m));
        }
        if s.du_max.is_finite() {
            b.extend(std::iter::repeat(s.du_max).take(2 * m));
        }
        if s.y_max.is_finite() {
            b.extend(y_free.iter().map(|y| s.y_max - y));
        }
        if s.y_min.is_finite() {
            b.extend(y_free.iter().map(|y| y - s.y_min));
        }
        if self.slack {
            b.push(0.0);
        }
        self.qp.update_q(&q)?;
        self.qp.update_b(&b)?;
        // the fallback box: |du| <= du_max, and the first move keeps u within its limits
        let mut lo = vec![-s.du_max; self.nv];
        let mut hi = vec![s.du_max; self.nv];
        lo[0] = lo[0].max(s.u_min - u_prev);
        hi[0] = hi[0].min(s.u_max - u_prev);
        if lo[0] > hi[0] {
            // u_{k-1} itself is outside the input limits: move towards them as far as allowed
            let target = (s.u_min - u_prev).max((s.u_max - u_prev).min(0.0));
            lo[0] = target.clamp(-s.du_max, s.du_max);
            hi[0] = lo[0];
        }
        if self.slack {
            lo[m] = 0.0;
            hi[m] = f64::INFINITY;
        }
        self.qp.set_fallback_box(&lo, &hi);
        let sol: QpSolution = self.qp.solve();
        let unc = &self.gain * &err;
        let du: Vec<f64> = sol.x[..m].to_vec();
        let scale = 1.0 + unc.amax();
        let binding = sol.fallback
            || du
                .iter()
                .zip(unc.iter())
                .any(|(a, b)| (a - b).abs() > 1e-6 * scale);
        Ok(Moves {
            du,
            unconstrained: unc.as_slice().to_vec(),
            binding,
            fallback: sol.fallback,
            status: sol.status,
            slack: if self.slack { sol.x[m] } else { 0.0 },
            solve_us: sol.solve_us,
            path: sol.path,
        })
    }
}

/// The dynamic matrix `S_ij = g_{i-j+1}` (`i >= j`) from step coefficients `g_1..` (the
/// last coefficient is held beyond the model length).
pub fn dynamic_matrix(g: &[f64], p: usize, m: usize) -> DMatrix<f64> {
    let at = |l: usize| -> f64 {
        if g.is_empty() {
            0.0
        } else {
            g[(l - 1).min(g.len() - 1)]
        }
    };
    DMatrix::from_fn(p, m, |i, j| if i >= j { at(i - j + 1) } else { 0.0 })
}
