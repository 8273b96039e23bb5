//! State-feedback tracking MPC on a discrete linear model, the formulation of the Python peer's
//! speed case (`peers/python/mpc_qp.py`):
//!
//! `min sum_{i=1}^{N-1} |x_i - xs|_Q^2 + |x_N - xs|_Pf^2 + sum_{i=0}^{N-1} R (u_i - us)^2 + S (u_i - u_{i-1})^2`
//! subject to `x_{i+1} = A x_i + B u_i`, `u_min <= u_i <= u_max`, `|u_i - u_{i-1}| <= du_max`
//! (`u_{-1}` the applied input), `Pf` from the DARE of `(A, B, Q, R)` and `(xs, us)` the
//! steady target `(A - I) xs + B us = 0`, `c'xs = r`.
//!
//! Two QPs of the same problem, both built once and updated in place each sample:
//! * [`Formulation::Condensed`]: the inputs only (`N` variables, dense Hessian);
//! * [`Formulation::Sparse`]: inputs and states, ordered `u_0, x_1, u_1, x_2, ...`, the dynamics
//!   as equality rows: a banded KKT system.

use super::MpcError;
use crate::numeric::dare::dare;
use crate::numeric::qp::{Qp, QpOptions, QpStats, Sparse};
use nalgebra::{DMatrix, DVector};

/// Which QP.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Formulation {
    Condensed,
    Sparse,
}

impl Default for Formulation {
    /// The condensed one: measured faster on the peer's case with [`speed_options`]
    /// (`mpc/cstr-n30/*` benches on the 2-core machine under another build's load: 7.3 us
    /// against 262 us a closed-loop step, the condensed QP answered by the KKT-verified shortcut
    /// of [`crate::numeric::qp`] at 995 of 1000 samples, the sparse one, with equality rows,
    /// always by Clarabel; Clarabel alone: 256 against 276 us in the same session, 167 against
    /// 205 us on the quiet machine).
    fn default() -> Self {
        Formulation::Condensed
    }
}

/// The problem data.
#[derive(Clone, Debug, PartialEq)]
pub struct TrackingSettings {
    pub horizon: usize,
    pub q: DMatrix<f64>,
    pub r: f64,
    pub s: f64,
    pub u_min: f64,
    pub u_max: f64,
    pub du_max: f64,
    pub qp: QpOptions,
}

/// The controller: a QP and the precomputed maps from `(x0, u_prev, xs, us)` to its vectors.
pub struct TrackingMpc {
    a: DMatrix<f64>,
    b: DVector<f64>,
    c: DVector<f64>,
    set: TrackingSettings,
    form: Formulation,
    pf: DMatrix<f64>,
    qp: Qp,
    /// Condensed: `q = qx x0 + qxs xs + qus us + qup u_prev`; sparse: the same for its `q`.
    qx: DMatrix<f64>,
    qxs: DMatrix<f64>,
    qus: DVector<f64>,
    qup: DVector<f64>,
    target: DVector<f64>,
    qbuf: Vec<f64>,
    bbuf: Vec<f64>,
    hint: Vec<usize>,
}

/// The applied move of one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackingMove {
    pub u: f64,
    pub fallback: bool,
}

impl TrackingMpc {
    /// `c`: the tracked output `y = c'x`.
    pub fn new(
        a: &DMatrix<f64>,
        b: &DVector<f64>,
        c: &DVector<f64>,
        set: &TrackingSettings,
        form: Formulation,
    ) -> Result<TrackingMpc, MpcError> {
        let n = a.nrows();
        let nn = set.horizon;
        if nn == 0 {
            return Err(MpcError::Invalid {
                field: "horizon",
                value: 0.0,
                reason: "must be >= 1",
            });
        }
        if !(set.r > 0.0 && set.s >= 0.0 && set.r.is_finite() && set.s.is_finite()) {
            return Err(MpcError::Invalid {
                field: "r",
                value: set.r,
                reason: "R must be > 0, S >= 0",
            });
        }
        if !(set.u_min < set.u_max) || !(set.du_max > 0.0) {
            return Err(MpcError::Invalid {
                field: "u_min",
                value: set.u_min,
                reason: "needs u_min < u_max, du_max > 0",
            });
        }
        let bm = DMatrix::from_column_slice(n, 1, b.as_slice());
        let pf = dare(a, &bm, &set.q, &DMatrix::from_element(1, 1, set.r))?;
        // the steady target (xs, us) = target * r
        let mut kk = DMatrix::<f64>::zeros(n + 1, n + 1);
        kk.view_mut((0, 0), (n, n))
            .copy_from(&(a - DMatrix::<f64>::identity(n, n)));
        kk.view_mut((0, n), (n, 1)).copy_from(&bm);
        for j in 0..n {
            kk[(n, j)] = c[j];
        }
        let mut e = DVector::<f64>::zeros(n + 1);
        e[n] = 1.0;
        let target = kk.lu().solve(&e).ok_or_else(|| {
            MpcError::Model("no steady target: (A - I, B; c', 0) is singular".into())
        })?;
        let (p, q, am, bv, neq, maps) = match form {
            Formulation::Condensed => condensed(a, b, &pf, set),
            Formulation::Sparse => sparse(a, b, &pf, set),
        };
        let qp = Qp::new(p, q.clone(), am, bv.clone(), neq, &set.qp)?;
        Ok(TrackingMpc {
            a: a.clone(),
            b: b.clone(),
            c: c.clone(),
            set: set.clone(),
            form,
            pf,
            qp,
            qx: maps.0,
            qxs: maps.1,
            qus: maps.2,
            qup: maps.3,
            target,
            qbuf: q,
            bbuf: bv,
            hint: Vec::new(),
        })
    }

    pub fn terminal_cost(&self) -> &DMatrix<f64> {
        &self.pf
    }
    pub fn stats(&self) -> &QpStats {
        self.qp.stats()
    }
    pub fn formulation(&self) -> Formulation {
        self.form
    }
    /// `(xs, us)` for the output set point `r`.
    pub fn target(&self, r: f64) -> (DVector<f64>, f64) {
        let n = self.a.nrows();
        (self.target.rows(0, n) * r, self.target[n] * r)
    }
    /// The tracked output `c'x`.
    pub fn output(&self, x: &DVector<f64>) -> f64 {
        self.c.dot(x)
    }

    /// Solve the sample's QP; the first input clipped into its limits.
    pub fn step(
        &mut self,
        x0: &DVector<f64>,
        u_prev: f64,
        xs: &DVector<f64>,
        us: f64,
    ) -> Result<TrackingMove, MpcError> {
        let nn = self.set.horizon;
        let n = self.a.nrows();
        // q = qx x0 + qxs xs + qus us + qup u_prev, without temporaries
        for (i, qi) in self.qbuf.iter_mut().enumerate() {
            let mut v = self.qus[i] * us + self.qup[i] * u_prev;
            for j in 0..n {
                v += self.qx[(i, j)] * x0[j] + self.qxs[(i, j)] * xs[j];
            }
            *qi = v;
        }
        // the vector b: [A x0 (sparse); u_max; -u_min; du_max + e1 u_prev; du_max - e1 u_prev]
        let off = match self.form {
            Formulation::Condensed => 0,
            Formulation::Sparse => {
                for i in 0..n {
                    self.bbuf[i] = (0..n).map(|j| self.a[(i, j)] * x0[j]).sum();
                }
                n * nn
            }
        };
        self.bbuf[off + 2 * nn] = self.set.du_max + u_prev;
        self.bbuf[off + 3 * nn] = self.set.du_max - u_prev;
        self.qp.update_q(&self.qbuf)?;
        self.qp.update_b(&self.bbuf)?;
        // the fallback box: the first input only (the rest unbounded)
        let lo = self.set.u_min.max(u_prev - self.set.du_max);
        let hi = self.set.u_max.min(u_prev + self.set.du_max);
        self.qp.set_fallback_box(&[lo], &[hi]);
        if self.form == Formulation::Condensed {
            // the last active set one stage on (rows in blocks of N by stage), the last
            // stage's rows kept: the shortcut's first working set
            self.hint.clear();
            for &r in self.qp.active_set() {
                let (blk, i) = (r / nn, r % nn);
                if i > 0 {
                    self.hint.push(blk * nn + i - 1);
                }
                if i + 1 == nn {
                    self.hint.push(r);
                }
            }
            self.qp.set_active_hint(&self.hint);
        }
        let sol = self.qp.solve();
        Ok(TrackingMove {
            u: sol.x[0].clamp(self.set.u_min, self.set.u_max),
            fallback: sol.fallback,
        })
    }

    /// The plant is the model: `x+ = A x + B u`.
    pub fn plant_step(&self, x: &DVector<f64>, u: f64) -> DVector<f64> {
        &self.a * x + &self.b * u
    }
    /// The peer's stage cost `|x - xs|_Q^2 + R (u - us)^2 + S (u - u_prev)^2`.
    pub fn stage_cost(
        &self,
        x: &DVector<f64>,
        u: f64,
        u_prev: f64,
        xs: &DVector<f64>,
        us: f64,
    ) -> f64 {
        let n = x.len();
        let mut xq = 0.0;
        for i in 0..n {
            for j in 0..n {
                xq += (x[i] - xs[i]) * self.set.q[(i, j)] * (x[j] - xs[j]);
            }
        }
        xq + self.set.r * (u - us).powi(2) + self.set.s * (u - u_prev).powi(2)
    }
}

type Built = (
    Sparse,
    Vec<f64>,
    Sparse,
    Vec<f64>,
    usize,
    (DMatrix<f64>, DMatrix<f64>, DVector<f64>, DVector<f64>),
);

/// The inequality rows on the inputs at column `col(i)`: `u <= u_max`, `-u <= -u_min`,
/// `u_i - u_{i-1} <= du_max (+u_prev for i = 0)`, `-(u_i - u_{i-1}) <= du_max (-u_prev)`.
fn input_rows(
    set: &TrackingSettings,
    r0: usize,
    col: impl Fn(usize) -> usize,
    t: &mut Vec<(usize, usize, f64)>,
    b: &mut Vec<f64>,
) {
    let nn = set.horizon;
    for i in 0..nn {
        t.push((r0 + i, col(i), 1.0));
        t.push((r0 + nn + i, col(i), -1.0));
        t.push((r0 + 2 * nn + i, col(i), 1.0));
        t.push((r0 + 3 * nn + i, col(i), -1.0));
        if i > 0 {
            t.push((r0 + 2 * nn + i, col(i - 1), -1.0));
            t.push((r0 + 3 * nn + i, col(i - 1), 1.0));
        }
    }
    b.extend(std::iter::repeat(set.u_max).take(nn));
    b.extend(std::iter::repeat(-set.u_min).take(nn));
    b.extend(std::iter::repeat(set.du_max).take(2 * nn));
}

fn condensed(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    pf: &DMatrix<f64>,
    set: &TrackingSettings,
) -> Built {
    let n = a.nrows();
    let nn = set.horizon;
    // x_{i+1} = A^{i+1} x0 + sum_j A^{i-j} B u_j: Phi (N n x n), Gam (N n x N)
    let mut phi = DMatrix::<f64>::zeros(nn * n, n);
    let mut gam = DMatrix::<f64>::zeros(nn * n, nn);
    let mut ak = DMatrix::<f64>::identity(n, n);
    let mut akb = vec![b.clone()];
    for i in 0..nn {
        ak = a * ak;
        phi.view_mut((i * n, 0), (n, n)).copy_from(&ak);
        if i > 0 {
            let next = a * &akb[i - 1];
            akb.push(next);
        }
    }
    for i in 0..nn {
        for j in 0..=i {
            gam.view_mut((i * n, j), (n, 1)).copy_from(&akb[i - j]);
        }
    }
    let mut qbar = DMatrix::<f64>::zeros(nn * n, nn * n);
    for i in 0..nn {
        let w = if i + 1 < nn { &set.q } else { pf };
        qbar.view_mut((i * n, i * n), (n, n)).copy_from(w);
    }
    let mut d = DMatrix::<f64>::identity(nn, nn);
    for i in 1..nn {
        d[(i, i - 1)] = -1.0;
    }
    let gtq = gam.transpose() * &qbar;
    let h =
        (&gtq * &gam + DMatrix::<f64>::identity(nn, nn) * set.r + d.transpose() * &d * set.s) * 2.0;
    let h = (&h + h.transpose()) * 0.5;
    let mut tile = DMatrix::<f64>::zeros(nn * n, n);
    for i in 0..nn {
        tile.view_mut((i * n, 0), (n, n)).fill_with_identity();
    }
    let qx = &gtq * &phi * 2.0;
    let qxs = -(&gtq * &tile) * 2.0;
    let qus = DVector::from_element(nn, -2.0 * set.r);
    let mut qup = DVector::<f64>::zeros(nn);
    qup[0] = -2.0 * set.s;
    let (mut t, mut bv) = (Vec::new(), Vec::new());
    input_rows(set, 0, |i| i, &mut t, &mut bv);
    let am = Sparse::from_triplets(4 * nn, nn, &t);
    (
        Sparse::dense_upper(&h),
        vec![0.0; nn],
        am,
        bv,
        0,
        (qx, qxs, qus, qup),
    )
}

fn sparse(a: &DMatrix<f64>, b: &DVector<f64>, pf: &DMatrix<f64>, set: &TrackingSettings) -> Built {
    let n = a.nrows();
    let nn = set.horizon;
    let nv = nn * (n + 1);
    let ui = |i: usize| i * (n + 1);
    let xi = |i: usize| i * (n + 1) + 1; // x_{i+1}
    let mut pt = Vec::new();
    for i in 0..nn {
        let diag = 2.0 * (set.r + set.s * if i + 1 < nn { 2.0 } else { 1.0 });
        pt.push((ui(i), ui(i), diag));
        if i > 0 {
            pt.push((ui(i - 1), ui(i), -2.0 * set.s));
        }
        let w = if i + 1 < nn { &set.q } else { pf };
        for r in 0..n {
            for c in r..n {
                pt.push((xi(i) + r, xi(i) + c, 2.0 * w[(r, c)]));
            }
        }
    }
    let p = Sparse::from_triplets(nv, nv, &pt);
    // q = qx x0 + qxs xs + qus us + qup u_prev
    let qx = DMatrix::<f64>::zeros(nv, n);
    let mut qxs = DMatrix::<f64>::zeros(nv, n);
    let mut qus = DVector::<f64>::zeros(nv);
    let mut qup = DVector::<f64>::zeros(nv);
    for i in 0..nn {
        qus[ui(i)] = -2.0 * set.r;
        let w = if i + 1 < nn { &set.q } else { pf };
        qxs.view_mut((xi(i), 0), (n, n)).copy_from(&(w * -2.0));
    }
    qup[0] = -2.0 * set.s;
    // the dynamics: x_{i+1} - A x_i - B u_i = 0 (x_0 known: right-hand side A x0)
    let mut t = Vec::new();
    for i in 0..nn {
        for r in 0..n {
            t.push((i * n + r, xi(i) + r, 1.0));
            t.push((i * n + r, ui(i), -b[r]));
            if i > 0 {
                for c in 0..n {
                    t.push((i * n + r, xi(i - 1) + c, -a[(r, c)]));
                }
            }
        }
    }
    let mut bv = vec![0.0; nn * n];
    input_rows(set, nn * n, ui, &mut t, &mut bv);
    let am = Sparse::from_triplets(nn * n + 4 * nn, nv, &t);
    (p, vec![0.0; nv], am, bv, nn * n, (qx, qxs, qus, qup))
}

/// The peer's case: the CSTR of `mpc_qp.py` (set A) linearised at its middle steady state,
/// ZOH at `Ts = 0.2`, `N = 30`, `Q = I`, `R = 0.1`, `S = 1`, `|u| <= 1`, `|du| <= 0.1`.
pub fn peer_cstr_case(form: Formulation) -> Result<TrackingMpc, MpcError> {
    peer_cstr_case_with(form, speed_options())
}

/// Tolerances 1e-6, no iterative refinement and no equilibration (the data are well scaled):
/// measured about 35 % faster than Clarabel's 1e-8 without refinement on this case (167 against
/// 257 us a closed-loop step, condensed, Clarabel alone); the 1000-step cost stays within 1e-4
/// relative of the tight solve (tested). The KKT-verified shortcut is on (the default of
/// [`QpOptions`]): with it only the few samples it cannot certify reach Clarabel, and its
/// answers are exact, so the closed loop is the tight solve's to 1e-7 relative (tested).
pub fn speed_options() -> QpOptions {
    QpOptions {
        max_iter: 100,
        tol: 1e-6,
        refine: false,
        equilibrate: false,
        ..QpOptions::default()
    }
}

/// The peer's case with other solver options.
pub fn peer_cstr_case_with(form: Formulation, qp: QpOptions) -> Result<TrackingMpc, MpcError> {
    use crate::process::{linearize, steady_state, Cstr};
    let cstr = Cstr::set_a();
    let ss = steady_state(&cstr, 0.0, &[0.45, 2.75])?;
    let lin = linearize(&cstr, &ss.x, 0.0);
    let bm = DMatrix::from_column_slice(2, 1, lin.b.as_slice());
    let z = crate::sim::discretize::foh(&lin.a, &bm, 0.2);
    let set = TrackingSettings {
        horizon: 30,
        q: DMatrix::<f64>::identity(2, 2),
        r: 0.1,
        s: 1.0,
        u_min: -1.0,
        u_max: 1.0,
        du_max: 0.1,
        qp,
    };
    let c = DVector::from_vec(vec![0.0, 1.0]);
    TrackingMpc::new(&z.phi, &z.g0.column(0).into_owned(), &c, &set, form)
}

/// The peer's set-point schedule for `x2` (deviation).
pub fn peer_reference(k: usize) -> f64 {
    for (k0, r) in [(800, -1.0), (650, 0.0), (450, 1.0), (250, -0.5), (50, 0.5)] {
        if k >= k0 {
            return r;
        }
    }
    0.0
}

/// A closed loop of the peer's case: `x0 = (0, 0.3)`.
pub struct PeerLoop {
    pub mpc: TrackingMpc,
    pub x: DVector<f64>,
    pub u_prev: f64,
    pub k: usize,
    pub cost: f64,
    pub fallbacks: usize,
}

impl PeerLoop {
    pub fn new(form: Formulation) -> Result<PeerLoop, MpcError> {
        PeerLoop::with(form, speed_options())
    }
    pub fn with(form: Formulation, qp: QpOptions) -> Result<PeerLoop, MpcError> {
        Ok(PeerLoop {
            mpc: peer_cstr_case_with(form, qp)?,
            x: DVector::from_vec(vec![0.0, 0.3]),
            u_prev: 0.0,
            k: 0,
            cost: 0.0,
            fallbacks: 0,
        })
    }
    /// One closed-loop sample: target, QP, cost, plant; returns the applied input.
    pub fn step(&mut self) -> Result<f64, MpcError> {
        let (xs, us) = self.mpc.target(peer_reference(self.k));
        let mv = self.mpc.step(&self.x, self.u_prev, &xs, us)?;
        self.fallbacks += usize::from(mv.fallback);
        self.cost += self.mpc.stage_cost(&self.x, mv.u, self.u_prev, &xs, us);
        self.x = self.mpc.plant_step(&self.x, mv.u);
        self.u_prev = mv.u;
        self.k += 1;
        Ok(mv.u)
    }
}
