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
//! * **The KKT-verified shortcut** ([`QpOptions::shortcut`], on by default; only for QPs
//!   without equality rows and with `P` positive definite): before Clarabel, the solve tries
//!   (a) the unconstrained minimiser `-P^{-1} q` (Cholesky factor of `P` kept until `P`
//!   changes), accepted when it satisfies every row; (b) the previous solve's active set (from
//!   the shortcut, or Clarabel's rows with `z > s`), the equality-constrained QP on it solved by
//!   the Schur complement `A_W P^{-1} A_W'`, with at most [`QpOptions::shortcut_iterations`]
//!   primal-dual active-set changes (add the most violated row, else drop the most negative
//!   multiplier). A candidate is accepted only when the KKT conditions hold to a tolerance
//!   (every row satisfied within `1e-9 (1 + |b_i|)`, every multiplier `>= -1e-9 (1 + |q|)`,
//!   stationarity residual checked): it is then the optimum of the convex QP (exact, not an
//!   approximation; with Clarabel's own tolerance the two agree to that tolerance). Otherwise
//!   Clarabel solves as before and stays the authority. An accepted shortcut has the status
//!   `Solved` and `z` its multipliers; [`QpSolution::path`] and the counts in [`QpStats`]
//!   (`shortcut_unconstrained`, `shortcut_active_set`, `clarabel_calls`) say which path ran.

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
    /// Try the KKT-verified shortcut before Clarabel (see the module doc); off forces Clarabel
    /// on every solve.
    pub shortcut: bool,
    /// Active-set changes the shortcut may make from the previous active set before it gives
    /// the solve to Clarabel.
    pub shortcut_iterations: u32,
}

impl Default for QpOptions {
    fn default() -> Self {
        QpOptions {
            max_iter: 100,
            tol: 1e-9,
            refine: true,
            equilibrate: true,
            shortcut: true,
            shortcut_iterations: 8,
        }
    }
}

/// Which path produced a [`QpSolution`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum QpPath {
    /// The unconstrained minimiser satisfied every row.
    Unconstrained,
    /// The equality-constrained QP on a working set passed the KKT check.
    ActiveSet,
    /// Clarabel solved it (its solution, or the fallback).
    Clarabel,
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
    /// Wall time of the solve (microseconds), the shortcut's attempt included.
    pub solve_us: f64,
    pub path: QpPath,
}

/// Counts over the life of a [`Qp`].
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct QpStats {
    /// Solves requested (every path).
    pub solves: usize,
    pub fallbacks: usize,
    /// Solves that reached Clarabel.
    pub clarabel_calls: usize,
    /// Solves answered by the unconstrained minimiser (KKT-verified).
    pub shortcut_unconstrained: usize,
    /// Solves answered by an active-set candidate (KKT-verified).
    pub shortcut_active_set: usize,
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
    /// Solves the shortcut answered.
    pub fn shortcut_hits(&self) -> usize {
        self.shortcut_unconstrained + self.shortcut_active_set
    }
    /// Count one solve.
    pub fn record(&mut self, path: QpPath, fallback: bool, us: f64, iterations: u32, status: &str) {
        self.solves += 1;
        self.fallbacks += usize::from(fallback);
        match path {
            QpPath::Unconstrained => self.shortcut_unconstrained += 1,
            QpPath::ActiveSet => self.shortcut_active_set += 1,
            QpPath::Clarabel => self.clarabel_calls += 1,
        }
        self.total_us += us;
        self.max_us = self.max_us.max(us);
        self.iterations += iterations as usize;
        if let Some(v) = self.statuses.get_mut(status) {
            *v += 1;
        } else {
            self.statuses.insert(status.to_string(), 1);
        }
    }
    /// Add another's counts (several QPs reported as one).
    pub fn absorb(&mut self, o: &QpStats) {
        self.solves += o.solves;
        self.fallbacks += o.fallbacks;
        self.clarabel_calls += o.clarabel_calls;
        self.shortcut_unconstrained += o.shortcut_unconstrained;
        self.shortcut_active_set += o.shortcut_active_set;
        self.total_us += o.total_us;
        self.max_us = self.max_us.max(o.max_us);
        self.iterations += o.iterations;
        for (k, v) in &o.statuses {
            *self.statuses.entry(k.clone()).or_insert(0) += v;
        }
    }
}

/// Relative feasibility, multiplier and stationarity tolerance of the shortcut.
const KKT_TOL: f64 = 1e-9;

/// `L` (row-major, lower) with `L L' = a` in place; `false` when `a` is not (numerically)
/// positive definite.
fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    let big = (0..n).map(|i| a[i * n + i].abs()).fold(0.0, f64::max);
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        // NaN fails too
        if d.partial_cmp(&(1e-13 * big)) != Some(std::cmp::Ordering::Greater) || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
        for i in 0..j {
            a[i * n + j] = 0.0;
        }
    }
    true
}

/// `L y = b` in place, `b[..start]` zero on entry.
fn forward(l: &[f64], n: usize, b: &mut [f64], start: usize) {
    for i in start..n {
        let row = &l[i * n..i * n + i];
        let mut s = b[i];
        for k in start..i {
            s -= row[k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// `L' x = b` in place.
fn backward(l: &[f64], n: usize, b: &mut [f64]) {
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// The dense data and work space of the KKT-verified shortcut (module doc).
struct Shortcut {
    n: usize,
    m: usize,
    /// `P` in full, row-major.
    h: Vec<f64>,
    /// Its Cholesky factor (row-major lower), valid when `factored`.
    l: Vec<f64>,
    factored: bool,
    /// The rows of `A` (CSR, columns ascending) and the CSR position of every CSC entry.
    rptr: Vec<usize>,
    rcol: Vec<usize>,
    rval: Vec<f64>,
    pos: Vec<usize>,
    max_changes: u32,
    /// The active set of the last solve (row indices).
    active: Vec<usize>,
    /// A working set to try first at the next solve ([`Qp::set_active_hint`]).
    hint: Vec<usize>,
    xu: Vec<f64>,
    x: Vec<f64>,
    ax: Vec<f64>,
    w: Vec<usize>,
    in_w: Vec<bool>,
    /// `V = L^{-1} A_W'`, column `i` at `v[i n..(i + 1) n]`.
    v: Vec<f64>,
    mm: Vec<f64>,
    lam: Vec<f64>,
    y: Vec<f64>,
}

impl Shortcut {
    fn new(p: &Sparse, a: &Sparse, max_changes: u32) -> Shortcut {
        let (n, m) = (p.cols, a.rows);
        // CSR of A
        let mut count = vec![0usize; m + 1];
        for &r in &a.rowval {
            count[r + 1] += 1;
        }
        for i in 0..m {
            count[i + 1] += count[i];
        }
        let rptr = count.clone();
        let mut next = count;
        let nnz = a.rowval.len();
        let (mut rcol, mut pos) = (vec![0usize; nnz], vec![0usize; nnz]);
        for j in 0..a.cols {
            for (k, &r) in a
                .rowval
                .iter()
                .enumerate()
                .take(a.colptr[j + 1])
                .skip(a.colptr[j])
            {
                rcol[next[r]] = j;
                pos[k] = next[r];
                next[r] += 1;
            }
        }
        let mut sc = Shortcut {
            n,
            m,
            h: vec![0.0; n * n],
            l: vec![0.0; n * n],
            factored: false,
            rptr,
            rcol,
            rval: vec![0.0; nnz],
            pos,
            max_changes,
            active: Vec::new(),
            hint: Vec::new(),
            xu: vec![0.0; n],
            x: vec![0.0; n],
            ax: vec![0.0; m],
            w: Vec::with_capacity(n),
            in_w: vec![false; m],
            v: vec![0.0; n * n],
            mm: vec![0.0; n * n],
            lam: vec![0.0; n],
            y: vec![0.0; n],
        };
        sc.set_p(p);
        sc.set_a(&a.nzval);
        sc
    }

    fn set_p(&mut self, p: &Sparse) {
        let n = self.n;
        self.h.iter_mut().for_each(|v| *v = 0.0);
        for j in 0..p.cols {
            for k in p.colptr[j]..p.colptr[j + 1] {
                let i = p.rowval[k];
                if i <= j {
                    self.h[i * n + j] = p.nzval[k];
                    self.h[j * n + i] = p.nzval[k];
                }
            }
        }
        self.l.copy_from_slice(&self.h);
        // the active set is kept: still a good first guess, and every candidate is verified
        self.factored = cholesky_in_place(&mut self.l, n);
    }

    fn set_a(&mut self, nzval: &[f64]) {
        for (k, &v) in nzval.iter().enumerate() {
            self.rval[self.pos[k]] = v;
        }
    }

    fn row_dot(&self, r: usize, x: &[f64]) -> f64 {
        (self.rptr[r]..self.rptr[r + 1])
            .map(|k| self.rval[k] * x[self.rcol[k]])
            .sum()
    }

    /// The most violated row at `self.ax` (not in the working set), if any beyond tolerance.
    fn most_violated(&self, b: &[f64]) -> Option<usize> {
        let mut best = None;
        let mut worst = 0.0;
        for (i, &bi) in b.iter().enumerate().take(self.m) {
            let v = self.ax[i] - bi;
            if v > KKT_TOL * (1.0 + bi.abs()) && !self.in_w[i] && v > worst {
                worst = v;
                best = Some(i);
            }
        }
        best
    }

    /// Any row (working set included) violated beyond tolerance at `self.ax`.
    fn any_violated(&self, b: &[f64]) -> bool {
        (0..self.m).any(|i| self.ax[i] - b[i] > KKT_TOL * (1.0 + b[i].abs()))
    }

    fn compute_ax(&mut self, use_x: bool) {
        for i in 0..self.m {
            let x = if use_x { &self.x } else { &self.xu };
            self.ax[i] = self.row_dot(i, x);
        }
    }

    /// Column `i` of `V` for row `r`.
    fn fill_v(&mut self, i: usize, r: usize) {
        let n = self.n;
        let col = &mut self.v[i * n..(i + 1) * n];
        col.iter_mut().for_each(|v| *v = 0.0);
        let start = self.rcol[self.rptr[r]..self.rptr[r + 1]]
            .iter()
            .copied()
            .min()
            .unwrap_or(n);
        for k in self.rptr[r]..self.rptr[r + 1] {
            col[self.rcol[k]] += self.rval[k];
        }
        forward(&self.l, n, col, start);
    }

    /// Row `i` of the Cholesky factor of `M = V'V` (stride `n` in `mm`) from rows `..i`;
    /// `false` when column `i` of `V` depends on the columns before it.
    fn factor_row(&mut self, i: usize) -> bool {
        let n = self.n;
        let vi = &self.v[i * n..(i + 1) * n];
        let mut d: f64 = vi.iter().map(|a| a * a).sum();
        let norm = d;
        for j in 0..i {
            let vj = &self.v[j * n..(j + 1) * n];
            let mut s: f64 = vi.iter().zip(vj).map(|(a, b)| a * b).sum();
            for k in 0..j {
                s -= self.mm[i * n + k] * self.mm[j * n + k];
            }
            let lij = s / self.mm[j * n + j];
            self.mm[i * n + j] = lij;
            d -= lij * lij;
        }
        if d.partial_cmp(&(1e-10 * norm)) != Some(std::cmp::Ordering::Greater) || !d.is_finite() {
            return false;
        }
        self.mm[i * n + i] = d.sqrt();
        true
    }

    /// Add row `r` to the working set unless it depends on the rows there (`false`).
    fn add(&mut self, r: usize) -> bool {
        let i = self.w.len();
        if i >= self.n {
            return false;
        }
        self.fill_v(i, r);
        if !self.factor_row(i) {
            return false;
        }
        self.w.push(r);
        self.in_w[r] = true;
        true
    }

    fn drop_at(&mut self, i: usize) {
        let n = self.n;
        self.in_w[self.w[i]] = false;
        self.w.remove(i);
        let k = self.w.len();
        self.v.copy_within((i + 1) * n..(k + 1) * n, i * n);
        for j in i..k {
            // the columns after `i` keep their independence from the ones before them
            let ok = self.factor_row(j);
            debug_assert!(ok);
        }
    }

    fn clear_working_set(&mut self) {
        for &r in &self.w {
            self.in_w[r] = false;
        }
        self.w.clear();
    }

    /// The equality-constrained QP on the working set: `self.x`, `self.lam`.
    fn eqp(&mut self, b: &[f64]) -> bool {
        let (n, k) = (self.n, self.w.len());
        for i in 0..k {
            self.lam[i] = self.row_dot(self.w[i], &self.xu) - b[self.w[i]];
        }
        // M lam = A_W xu - b_W with M = L_M L_M'
        for i in 0..k {
            let mut s = self.lam[i];
            for j in 0..i {
                s -= self.mm[i * n + j] * self.lam[j];
            }
            self.lam[i] = s / self.mm[i * n + i];
        }
        for i in (0..k).rev() {
            let mut s = self.lam[i];
            for j in i + 1..k {
                s -= self.mm[j * n + i] * self.lam[j];
            }
            self.lam[i] = s / self.mm[i * n + i];
        }
        self.y.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..k {
            let li = self.lam[i];
            for (y, v) in self.y.iter_mut().zip(&self.v[i * n..(i + 1) * n]) {
                *y += li * v;
            }
        }
        backward(&self.l, n, &mut self.y);
        for j in 0..n {
            self.x[j] = self.xu[j] - self.y[j];
        }
        self.lam[..k].iter().all(|v| v.is_finite()) && self.x.iter().all(|v| v.is_finite())
    }

    /// `|P x + q + A_W' lam|_inf` within tolerance.
    fn stationary(&self, q: &[f64]) -> bool {
        let n = self.n;
        let mut r: Vec<f64> = q.to_vec();
        let mut scale: f64 = q.iter().fold(0.0, |a, v| a.max(v.abs()));
        for (i, ri) in r.iter_mut().enumerate() {
            let hx: f64 = self.h[i * n..(i + 1) * n]
                .iter()
                .zip(&self.x)
                .map(|(a, b)| a * b)
                .sum();
            scale = scale.max(hx.abs());
            *ri += hx;
        }
        for (i, &row) in self.w.iter().enumerate() {
            for k in self.rptr[row]..self.rptr[row + 1] {
                r[self.rcol[k]] += self.lam[i] * self.rval[k];
            }
        }
        r.iter().all(|v| v.abs() <= KKT_TOL * (1.0 + scale))
    }

    /// A KKT-certified solution `(path, x, z)`, or `None` (Clarabel's turn).
    fn try_solve(&mut self, q: &[f64], b: &[f64]) -> Option<(QpPath, Vec<f64>, Vec<f64>)> {
        let hint = std::mem::take(&mut self.hint);
        if !self.factored {
            return None;
        }
        let n = self.n;
        for (x, &qj) in self.xu.iter_mut().zip(q) {
            *x = -qj;
        }
        forward(&self.l, n, &mut self.xu, 0);
        backward(&self.l, n, &mut self.xu);
        if !self.xu.iter().all(|v| v.is_finite()) {
            return None;
        }
        self.compute_ax(false);
        self.clear_working_set();
        let Some(first) = self.most_violated(b) else {
            self.active.clear();
            return Some((QpPath::Unconstrained, self.xu.clone(), vec![0.0; self.m]));
        };
        let prev = std::mem::take(&mut self.active);
        let dtol = KKT_TOL * (1.0 + q.iter().fold(0.0, |a: f64, v| a.max(v.abs())));
        let mut budget = self.max_changes;
        let mut tried_empty = false;
        for cand in [&hint, &prev] {
            if std::ptr::eq(cand, &prev) && !hint.is_empty() && hint == prev {
                continue;
            }
            if cand.is_empty() {
                if tried_empty {
                    continue;
                }
                tried_empty = true;
            }
            self.clear_working_set();
            for &r in cand.iter() {
                if r < self.m && !self.in_w[r] {
                    // a row dependent on the ones already there is left out (degenerate)
                    self.add(r);
                }
            }
            if self.w.is_empty() {
                self.add(first);
            }
            if let Some(out) = self.iterate(q, b, dtol, &mut budget) {
                return Some(out);
            }
        }
        self.clear_working_set();
        None
    }

    /// Active-set changes from the current working set until the KKT conditions hold (the
    /// solution) or the budget is spent (`None`).
    fn iterate(
        &mut self,
        q: &[f64],
        b: &[f64],
        dtol: f64,
        budget: &mut u32,
    ) -> Option<(QpPath, Vec<f64>, Vec<f64>)> {
        loop {
            if !self.eqp(b) {
                return None;
            }
            self.compute_ax(true);
            let add = self.most_violated(b);
            let k = self.w.len();
            let (mut at, mut low) = (usize::MAX, -dtol);
            for i in 0..k {
                if self.lam[i] < low {
                    low = self.lam[i];
                    at = i;
                }
            }
            if add.is_none() && at == usize::MAX {
                if self.any_violated(b) || !self.stationary(q) {
                    return None;
                }
                let mut z = vec![0.0; self.m];
                for i in 0..k {
                    z[self.w[i]] = self.lam[i];
                }
                self.active.clear();
                self.active.extend_from_slice(&self.w);
                return Some((QpPath::ActiveSet, self.x.clone(), z));
            }
            if *budget == 0 {
                return None;
            }
            *budget -= 1;
            match add {
                Some(r) => {
                    if !self.add(r) {
                        // violated but dependent on the working set: one of those must go
                        if at == usize::MAX {
                            return None;
                        }
                        self.drop_at(at);
                    }
                }
                None => self.drop_at(at),
            }
        }
    }

    /// Clarabel's active set: the rows whose dual exceeds their slack.
    fn learn(&mut self, z: &[f64], s: &[f64]) {
        self.active.clear();
        for i in 0..self.m.min(z.len()).min(s.len()) {
            if z[i] > s[i] {
                self.active.push(i);
            }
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
    shortcut: Option<Shortcut>,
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
        let shortcut = (opts.shortcut && n_eq == 0 && n > 0)
            .then(|| Shortcut::new(&p_upper, &a, opts.shortcut_iterations));
        Ok(Qp {
            shortcut,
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
        if let Some(sc) = self.shortcut.as_mut() {
            sc.set_p(&self.p);
        }
        self.solver
            .update_P(&self.p.nzval)
            .map_err(|e| QpError::Setup(e.to_string()))
    }
    /// New values of `A`, in the storage order of the pattern.
    pub fn update_a(&mut self, values: &[f64]) -> Result<(), QpError> {
        check("A", values, self.a.nzval.len())?;
        self.a.nzval.copy_from_slice(values);
        if let Some(sc) = self.shortcut.as_mut() {
            sc.set_a(&self.a.nzval);
        }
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
    /// The rows active at the last solve (the shortcut's working set, or Clarabel's rows with
    /// dual above slack); empty without the shortcut.
    pub fn active_set(&self) -> &[usize] {
        self.shortcut.as_ref().map_or(&[], |s| &s.active)
    }
    /// A working set for the shortcut to try first at the next solve (e.g. the last active set
    /// shifted one stage along a horizon), before the last active set itself.
    pub fn set_active_hint(&mut self, rows: &[usize]) {
        if let Some(sc) = self.shortcut.as_mut() {
            sc.hint.clear();
            sc.hint.extend_from_slice(rows);
        }
    }

    /// Solve with the current data (never fails: a status other than solved gives the
    /// fallback). The shortcut first, when on (module doc).
    pub fn solve(&mut self) -> QpSolution {
        let t0 = Instant::now();
        if let Some(sc) = self.shortcut.as_mut() {
            if let Some((path, x, z)) = sc.try_solve(&self.q, &self.b) {
                let us = t0.elapsed().as_secs_f64() * 1e6;
                self.stats.record(path, false, us, 0, "Solved");
                return QpSolution {
                    x,
                    z,
                    status: "Solved".to_string(),
                    fallback: false,
                    iterations: 0,
                    solve_us: us,
                    path,
                };
            }
        }
        self.solver.solve();
        let us = t0.elapsed().as_secs_f64() * 1e6;
        let sol = &self.solver.solution;
        let status = format!("{:?}", sol.status);
        let ok = matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) && sol.x.iter().all(|v| v.is_finite());
        let out = if ok {
            if let Some(sc) = self.shortcut.as_mut() {
                sc.learn(&sol.z, &sol.s);
            }
            QpSolution {
                x: sol.x.clone(),
                z: sol.z.clone(),
                status,
                fallback: false,
                iterations: sol.iterations,
                solve_us: us,
                path: QpPath::Clarabel,
            }
        } else {
            if let Some(sc) = self.shortcut.as_mut() {
                sc.active.clear();
            }
            QpSolution {
                x: self.fallback(),
                z: vec![0.0; self.b.len()],
                status,
                fallback: true,
                iterations: sol.iterations,
                solve_us: us,
                path: QpPath::Clarabel,
            }
        };
        self.stats.record(
            QpPath::Clarabel,
            out.fallback,
            us,
            out.iterations,
            &out.status,
        );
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
            // the tests of Clarabel's statuses need Clarabel
            shortcut: false,
            ..QpOptions::default()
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
