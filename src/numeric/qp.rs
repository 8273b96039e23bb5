//! A convex QP on Clarabel, built once and updated in place:
//!
//! `min 1/2 x'Px + q'x` subject to `A_eq x = b_eq` (the first `n_eq` rows of `A x + s = b`,
//! `s = 0`) and `A_in x <= b_in` (the other rows, `s >= 0`).
//!
//! * The sparsity patterns of `P` (upper triangle) and `A` are fixed when the problem is built,
//!   structural zeros included, so that every later sample only overwrites values
//!   ([`Qp::update_q`], [`Qp::update_b`], [`Qp::update_p`], [`Qp::update_a`], Clarabel's
//!   `update_*`). Clarabel's presolve and `input_sparse_dropzeros` are off (either would forbid
//!   the updates) and it is quiet. Clarabel has no warm start; nothing else is carried over.
//! * Every solver status is an outcome, not an error: `Solved` and `AlmostSolved` return
//!   Clarabel's solution; any other status returns the **fallback**: the minimiser of the
//!   objective under the equality rows alone (`-P^{-1} q` without them), from the dense KKT
//!   system, clipped into the box set by [`Qp::set_fallback_box`]. Fallbacks are counted in
//!   [`QpStats`] with every status seen and the solve times.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
    SupportedConeT, ZeroConeT,
};
use nalgebra::{DMatrix, DVector};
use std::collections::BTreeMap;
use std::time::Instant;

/// Errors of building or updating a QP (a solve never fails: see [`QpSolution::fallback`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum QpError {
    #[error("QP {what}: expected {expected} values, got {got}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("QP {what}: entry {index} is {value} (must be finite)")]
    NotFinite {
        what: &'static str,
        index: usize,
        value: f64,
    },
    #[error("QP setup rejected by Clarabel: {0}")]
    Setup(String),
}

/// A sparse matrix by columns whose pattern is fixed (explicit zeros are kept).
#[derive(Clone, Debug, PartialEq)]
pub struct Sparse {
    pub rows: usize,
    pub cols: usize,
    pub colptr: Vec<usize>,
    pub rowval: Vec<usize>,
    pub nzval: Vec<f64>,
}

impl Sparse {
    /// From `(row, col, value)` triplets; repeated positions are summed, zeros kept.
    pub fn from_triplets(rows: usize, cols: usize, trip: &[(usize, usize, f64)]) -> Sparse {
        let mut t: Vec<(usize, usize, f64)> = trip.to_vec();
        t.sort_by(|a, b| (a.1, a.0).cmp(&(b.1, b.0)));
        let mut colptr = vec![0usize; cols + 1];
        let mut rowval: Vec<usize> = Vec::with_capacity(t.len());
        let mut nzval: Vec<f64> = Vec::with_capacity(t.len());
        let mut last: Option<(usize, usize)> = None;
        for &(i, j, v) in &t {
            if last == Some((i, j)) {
                *nzval.last_mut().expect("a previous entry") += v;
                continue;
            }
            rowval.push(i);
            nzval.push(v);
            colptr[j + 1] += 1;
            last = Some((i, j));
        }
        for j in 0..cols {
            colptr[j + 1] += colptr[j];
        }
        Sparse {
            rows,
            cols,
            colptr,
            rowval,
            nzval,
        }
    }
    /// Every entry of `m` (a dense pattern).
    pub fn dense(m: &DMatrix<f64>) -> Sparse {
        Sparse::from_dense_where(m, |_, _| true)
    }
    /// The upper triangle of `m`, every entry of it.
    pub fn dense_upper(m: &DMatrix<f64>) -> Sparse {
        Sparse::from_dense_where(m, |i, j| i <= j)
    }
    fn from_dense_where(m: &DMatrix<f64>, keep: impl Fn(usize, usize) -> bool) -> Sparse {
        let mut t = Vec::new();
        for j in 0..m.ncols() {
            for i in 0..m.nrows() {
                if keep(i, j) {
                    t.push((i, j, m[(i, j)]));
                }
            }
        }
        Sparse::from_triplets(m.nrows(), m.ncols(), &t)
    }
    /// The values of `m` at this pattern, in storage order.
    pub fn values_from(&self, m: &DMatrix<f64>) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.nzval.len());
        for j in 0..self.cols {
            for k in self.colptr[j]..self.colptr[j + 1] {
                v.push(m[(self.rowval[k], j)]);
            }
        }
        v
    }
    pub fn to_dense(&self) -> DMatrix<f64> {
        let mut m = DMatrix::<f64>::zeros(self.rows, self.cols);
        for j in 0..self.cols {
            for k in self.colptr[j]..self.colptr[j + 1] {
                m[(self.rowval[k], j)] += self.nzval[k];
            }
        }
        m
    }
    fn to_csc(&self) -> CscMatrix<f64> {
        CscMatrix::new(
            self.rows,
            self.cols,
            self.colptr.clone(),
            self.rowval.clone(),
            self.nzval.clone(),
        )
    }
}

/// Solver options.
#[derive(Clone, Debug, PartialEq)]
pub struct QpOptions {
    pub max_iter: u32,
    /// Clarabel's gap and feasibility tolerances.
    pub tol: f64,
    /// Clarabel's iterative refinement of the KKT solves.
    pub refine: bool,
    /// Clarabel's Ruiz equilibration of the data (off saves its cost on well-scaled problems).
    pub equilibrate: bool,
}

impl Default for QpOptions {
    fn default() -> Self {
        QpOptions {
            max_iter: 100,
            tol: 1e-9,
            refine: true,
            equilibrate: true,
        }
    }
}

/// The result of one solve.
#[derive(Clone, Debug, PartialEq)]
pub struct QpSolution {
    pub x: Vec<f64>,
    /// Clarabel's duals of `A x + s = b` (zeros after a fallback).
    pub z: Vec<f64>,
    /// Clarabel's status, e.g. `Solved`, `AlmostSolved`, `PrimalInfeasible`, `MaxIterations`.
    pub status: String,
    /// `x` is the clipped equality-constrained minimiser, not Clarabel's solution.
    pub fallback: bool,
    pub iterations: u32,
    /// Wall time of the solve (microseconds).
    pub solve_us: f64,
}

/// Counts over the life of a [`Qp`].
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct QpStats {
    pub solves: usize,
    pub fallbacks: usize,
    pub total_us: f64,
    pub max_us: f64,
    /// Interior-point iterations, summed.
    pub iterations: usize,
    pub statuses: BTreeMap<String, usize>,
}

impl QpStats {
    pub fn mean_us(&self) -> f64 {
        if self.solves == 0 {
            0.0
        } else {
            self.total_us / self.solves as f64
        }
    }
    /// Add another's counts (several QPs reported as one).
    pub fn absorb(&mut self, o: &QpStats) {
        self.solves += o.solves;
        self.fallbacks += o.fallbacks;
        self.total_us += o.total_us;
        self.max_us = self.max_us.max(o.max_us);
        self.iterations += o.iterations;
        for (k, v) in &o.statuses {
            *self.statuses.entry(k.clone()).or_insert(0) += v;
        }
    }
}

/// The QP, assembled once (see the module doc).
pub struct Qp {
    solver: DefaultSolver<f64>,
    p: Sparse,
    a: Sparse,
    q: Vec<f64>,
    b: Vec<f64>,
    n_eq: usize,
    lo: Vec<f64>,
    hi: Vec<f64>,
    stats: QpStats,
}

fn check(what: &'static str, v: &[f64], n: usize) -> Result<(), QpError> {
    if v.len() != n {
        return Err(QpError::Dimension {
            what,
            expected: n,
            got: v.len(),
        });
    }
    if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(QpError::NotFinite { what, index, value });
    }
    Ok(())
}

impl Qp {
    /// `p_upper`: the upper triangle of `P` (n x n); `a`: all constraint rows, the `n_eq`
    /// equality rows first.
    pub fn new(
        p_upper: Sparse,
        q: Vec<f64>,
        a: Sparse,
        b: Vec<f64>,
        n_eq: usize,
        opts: &QpOptions,
    ) -> Result<Qp, QpError> {
        let n = p_upper.cols;
        if p_upper.rows != n || a.cols != n {
            return Err(QpError::Dimension {
                what: "matrix columns",
                expected: n,
                got: if p_upper.rows != n {
                    p_upper.rows
                } else {
                    a.cols
                },
            });
        }
        if n_eq > a.rows {
            return Err(QpError::Dimension {
                what: "equality rows",
                expected: a.rows,
                got: n_eq,
            });
        }
        check("q", &q, n)?;
        check("b", &b, a.rows)?;
        check("P", &p_upper.nzval, p_upper.nzval.len())?;
        check("A", &a.nzval, a.nzval.len())?;
        let mut cones: Vec<SupportedConeT<f64>> = Vec::new();
        if n_eq > 0 {
            cones.push(ZeroConeT(n_eq));
        }
        if a.rows > n_eq {
            cones.push(NonnegativeConeT(a.rows - n_eq));
        }
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(opts.max_iter)
            .tol_gap_abs(opts.tol)
            .tol_gap_rel(opts.tol)
            .tol_feas(opts.tol)
            .iterative_refinement_enable(opts.refine)
            .equilibrate_enable(opts.equilibrate)
            .build()
            .map_err(|e| QpError::Setup(e.to_string()))?;
        let solver = DefaultSolver::new(&p_upper.to_csc(), &q, &a.to_csc(), &b, &cones, settings)
            .map_err(|e| QpError::Setup(e.to_string()))?;
        Ok(Qp {
            solver,
            p: p_upper,
            a,
            q,
            b,
            n_eq,
            lo: vec![f64::NEG_INFINITY; n],
            hi: vec![f64::INFINITY; n],
            stats: QpStats::default(),
        })
    }

    pub fn variables(&self) -> usize {
        self.p.cols
    }
    pub fn update_q(&mut self, q: &[f64]) -> Result<(), QpError> {
        check("q", q, self.q.len())?;
        self.q.copy_from_slice(q);
        self.solver
            .update_q(&self.q)
            .map_err(|e| QpError::Setup(e.to_string()))
    }
    pub fn update_b(&mut self, b: &[f64]) -> Result<(), QpError> {
        check("b", b, self.b.len())?;
        self.b.copy_from_slice(b);
        self.solver
            .update_b(&self.b)
            .map_err(|e| QpError::Setup(e.to_string()))
    }
    /// New values of `P`'s upper triangle, in the storage order of the pattern.
    pub fn update_p(&mut self, values: &[f64]) -> Result<(), QpError> {
        check("P", values, self.p.nzval.len())?;
        self.p.nzval.copy_from_slice(values);
        self.solver
            .update_P(&self.p.nzval)
            .map_err(|e| QpError::Setup(e.to_string()))
    }
    /// New values of `A`, in the storage order of the pattern.
    pub fn update_a(&mut self, values: &[f64]) -> Result<(), QpError> {
        check("A", values, self.a.nzval.len())?;
        self.a.nzval.copy_from_slice(values);
        self.solver
            .update_A(&self.a.nzval)
            .map_err(|e| QpError::Setup(e.to_string()))
    }
    pub fn p_pattern(&self) -> &Sparse {
        &self.p
    }
    pub fn a_pattern(&self) -> &Sparse {
        &self.a
    }
    /// The box the fallback clips into (`+-inf` for none).
    pub fn set_fallback_box(&mut self, lo: &[f64], hi: &[f64]) {
        let n = self.p.cols;
        for j in 0..n {
            let (l, h) = (lo.get(j).copied(), hi.get(j).copied());
            self.lo[j] = l.filter(|v| !v.is_nan()).unwrap_or(f64::NEG_INFINITY);
            self.hi[j] = h.filter(|v| !v.is_nan()).unwrap_or(f64::INFINITY);
        }
    }
    pub fn stats(&self) -> &QpStats {
        &self.stats
    }

    /// Solve with the current data (never fails: a status other than solved gives the
    /// fallback).
    pub fn solve(&mut self) -> QpSolution {
        let t0 = Instant::now();
        self.solver.solve();
        let us = t0.elapsed().as_secs_f64() * 1e6;
        let sol = &self.solver.solution;
        let status = format!("{:?}", sol.status);
        let ok = matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) && sol.x.iter().all(|v| v.is_finite());
        let out = if ok {
            QpSolution {
                x: sol.x.clone(),
                z: sol.z.clone(),
                status,
                fallback: false,
                iterations: sol.iterations,
                solve_us: us,
            }
        } else {
            QpSolution {
                x: self.fallback(),
                z: vec![0.0; self.b.len()],
                status,
                fallback: true,
                iterations: sol.iterations,
                solve_us: us,
            }
        };
        let s = &mut self.stats;
        s.solves += 1;
        s.fallbacks += usize::from(out.fallback);
        s.total_us += us;
        s.max_us = s.max_us.max(us);
        s.iterations += out.iterations as usize;
        *s.statuses.entry(out.status.clone()).or_insert(0) += 1;
        out
    }

    /// The minimiser under the equality rows alone, clipped into the fallback box.
    pub fn fallback(&self) -> Vec<f64> {
        let n = self.p.cols;
        let m = self.n_eq;
        let pu = self.p.to_dense();
        let mut k = DMatrix::<f64>::zeros(n + m, n + m);
        for i in 0..n {
            for j in 0..n {
                k[(i, j)] = if i <= j { pu[(i, j)] } else { pu[(j, i)] };
            }
        }
        let a = self.a.to_dense();
        let mut rhs = DVector::<f64>::zeros(n + m);
        for i in 0..n {
            rhs[i] = -self.q[i];
        }
        for r in 0..m {
            for j in 0..n {
                k[(n + r, j)] = a[(r, j)];
                k[(j, n + r)] = a[(r, j)];
            }
            rhs[n + r] = self.b[r];
        }
        let x = k
            .lu()
            .solve(&rhs)
            .filter(|x| x.iter().all(|v| v.is_finite()));
        (0..n)
            .map(|j| {
                let v = x.as_ref().map_or(0.0, |x| x[j]);
                v.max(self.lo[j]).min(self.hi[j])
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fixed well-conditioned SPD matrix and a linear term.
    fn problem(n: usize) -> (DMatrix<f64>, Vec<f64>) {
        let r = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.3 - 0.5);
        let h = &r * r.transpose() + DMatrix::<f64>::identity(n, n) * 0.8;
        let g = (0..n).map(|i| (i as f64 * 1.3).sin() * 2.0).collect();
        (h, g)
    }

    fn box_rows(n: usize, lo: &[f64], hi: &[f64]) -> (Sparse, Vec<f64>) {
        let mut t = Vec::new();
        let mut b = vec![0.0; 2 * n];
        for j in 0..n {
            t.push((j, j, 1.0));
            b[j] = hi[j];
            t.push((n + j, j, -1.0));
            b[n + j] = -lo[j];
        }
        (Sparse::from_triplets(2 * n, n, &t), b)
    }

    /// The QP `h, g` under the box `lo <= x <= hi` as rows.
    fn boxed(h: &DMatrix<f64>, g: &[f64], lo: &[f64], hi: &[f64], max_iter: u32, tol: f64) -> Qp {
        let (a, b) = box_rows(g.len(), lo, hi);
        let opts = QpOptions {
            max_iter,
            tol,
            refine: true,
            equilibrate: true,
        };
        Qp::new(Sparse::dense_upper(h), g.to_vec(), a, b, 0, &opts).unwrap()
    }

    #[test]
    fn unconstrained_is_minus_h_inverse_g() {
        let (h, g) = problem(6);
        let exact = h
            .clone()
            .lu()
            .solve(&-DVector::from_vec(g.clone()))
            .unwrap();
        // no constraint rows at all, and wide inactive box rows
        let none = Sparse::from_triplets(0, 6, &[]);
        let mut qp = Qp::new(
            Sparse::dense_upper(&h),
            g.clone(),
            none,
            vec![],
            0,
            &QpOptions::default(),
        )
        .unwrap();
        let s = qp.solve();
        assert!(!s.fallback, "{}", s.status);
        for j in 0..6 {
            assert!(
                (s.x[j] - exact[j]).abs() < 1e-10,
                "{j}: {} vs {}",
                s.x[j],
                exact[j]
            );
        }
        let mut qp = boxed(&h, &g, &[-1e3; 6], &[1e3; 6], 100, 1e-12);
        let s = qp.solve();
        for j in 0..6 {
            assert!(
                (s.x[j] - exact[j]).abs() < 1e-10,
                "{j}: {} vs {}",
                s.x[j],
                exact[j]
            );
        }
    }

    /// Projected gradient with step 1/L (L from the Gershgorin bound) to convergence.
    fn projected_gradient(h: &DMatrix<f64>, g: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
        let n = g.len();
        let l: f64 = (0..n)
            .map(|i| (0..n).map(|j| h[(i, j)].abs()).sum::<f64>())
            .fold(0.0, f64::max);
        let mut x = vec![0.0; n];
        for _ in 0..200_000 {
            let mut change: f64 = 0.0;
            let grad: Vec<f64> = (0..n)
                .map(|i| (0..n).map(|j| h[(i, j)] * x[j]).sum::<f64>() + g[i])
                .collect();
            for i in 0..n {
                let xn = (x[i] - grad[i] / l).max(lo[i]).min(hi[i]);
                change = change.max((xn - x[i]).abs());
                x[i] = xn;
            }
            if change < 1e-15 {
                break;
            }
        }
        x
    }

    #[test]
    fn box_constrained_matches_projected_gradient_and_kkt_holds() {
        let (h, g) = problem(5);
        let lo = [-0.3, -0.2, -1.0, -0.1, -0.5];
        let hi = [0.3, 0.25, 1.0, 0.1, 0.5];
        let reference = projected_gradient(&h, &g, &lo, &hi);
        let (a, b) = box_rows(5, &lo, &hi);
        let mut qp = boxed(&h, &g, &lo, &hi, 100, 1e-12);
        let s = qp.solve();
        assert_eq!(s.status, "Solved");
        let active = (0..5)
            .filter(|&j| (s.x[j] - lo[j]).abs() < 1e-7 || (s.x[j] - hi[j]).abs() < 1e-7)
            .count();
        assert!(active >= 2, "the case must have active bounds: {:?}", s.x);
        for j in 0..5 {
            assert!(
                (s.x[j] - reference[j]).abs() < 1e-8,
                "{j}: {} vs {}",
                s.x[j],
                reference[j]
            );
        }
        // KKT: stationarity P x + q + A'z = 0, feasibility A x <= b, z >= 0, z'(b - A x) = 0
        let ad = a.to_dense();
        let x = DVector::from_vec(s.x.clone());
        let z = DVector::from_vec(s.z.clone());
        let stat = &h * &x + DVector::from_vec(g) + ad.transpose() * &z;
        let slack = DVector::from_vec(b) - &ad * &x;
        assert!(stat.amax() < 1e-8, "stationarity {}", stat.amax());
        assert!(slack.min() > -1e-8 && z.min() > -1e-8);
        assert!(
            slack.dot(&z).abs() < 1e-8,
            "complementarity {}",
            slack.dot(&z)
        );
    }

    #[test]
    fn equality_rows_and_updates_in_place() {
        // min 1/2 |x|^2 - x0 s.t. x0 + x1 = c: x = ((1 + c)/2, (c - 1)/2)
        let p = DMatrix::<f64>::identity(2, 2);
        let a = Sparse::from_triplets(1, 2, &[(0, 0, 1.0), (0, 1, 1.0)]);
        let mut qp = Qp::new(
            Sparse::dense_upper(&p),
            vec![-1.0, 0.0],
            a,
            vec![2.0],
            1,
            &QpOptions::default(),
        )
        .unwrap();
        for c in [2.0, -1.0, 0.5] {
            qp.update_b(&[c]).unwrap();
            let s = qp.solve();
            assert!(
                (s.x[0] - (1.0 + c) / 2.0).abs() < 1e-9 && (s.x[1] - (c - 1.0) / 2.0).abs() < 1e-9
            );
            assert!((qp.fallback()[0] - (1.0 + c) / 2.0).abs() < 1e-12);
        }
        // a new P (2 I): x = ((1 + 2c)/4, (2c - 1)/4)... with c = 0.5: (0.5, 0)
        let vals = qp
            .p_pattern()
            .values_from(&(DMatrix::<f64>::identity(2, 2) * 2.0));
        qp.update_p(&vals).unwrap();
        let s = qp.solve();
        assert!(
            (s.x[0] - 0.5).abs() < 1e-9 && s.x[1].abs() < 1e-9,
            "{:?}",
            s.x
        );
        assert_eq!(qp.stats().solves, 4);
        assert!(qp.update_q(&[f64::NAN, 0.0]).is_err() && qp.update_b(&[1.0, 2.0]).is_err());
    }

    #[test]
    fn a_status_other_than_solved_falls_back_to_the_clipped_unconstrained_move() {
        let (h, g) = problem(4);
        let unc = h
            .clone()
            .lu()
            .solve(&-DVector::from_vec(g.clone()))
            .unwrap();
        let lo = [-0.05; 4];
        let hi = [0.05; 4];
        // infeasible rows: x0 <= -1 and -x0 <= -1 (x0 >= 1)
        let a = Sparse::from_triplets(2, 4, &[(0, 0, 1.0), (1, 0, -1.0)]);
        let mut qp = Qp::new(
            Sparse::dense_upper(&h),
            g.clone(),
            a,
            vec![-1.0, -1.0],
            0,
            &QpOptions::default(),
        )
        .unwrap();
        qp.set_fallback_box(&lo, &hi);
        let s = qp.solve();
        assert!(
            s.fallback && s.status.contains("Infeasible"),
            "{}",
            s.status
        );
        for j in 0..4 {
            assert_eq!(s.x[j], unc[j].clamp(lo[j], hi[j]));
        }
        // an iteration limit of 1 on a feasible problem
        let mut qp = boxed(&h, &g, &lo, &hi, 1, 1e-9);
        qp.set_fallback_box(&lo, &hi);
        let s = qp.solve();
        assert!(s.fallback && s.status == "MaxIterations", "{}", s.status);
        assert_eq!(qp.stats().fallbacks, 1);
        assert_eq!(qp.stats().statuses.get("MaxIterations"), Some(&1));
    }
}
