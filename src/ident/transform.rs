//! The time-weighted (and time-and-frequency-weighted) integral transform (METHODS 4, 8): the
//! kernels, the windows with their output transforms (Simpson), and the window rows with the
//! exact input transforms from the switching list.

use super::Experiment;
use crate::model::Poly;
use serde::Serialize;

/// Transform settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Transform {
    /// Order of the frequency weight (0: the time-weighted transform of METHODS 4).
    pub q: usize,
    /// Window length L (s); default one relay period.
    pub window: f64,
    /// Window step (s); default L/8.
    pub step: f64,
    /// First window start (s).
    pub start: f64,
    /// The record comes from a relay + integrator test (the model is `p A y = B u`).
    pub integrator: bool,
    /// Impose `a_0 = 0` (an integrating plant, METHODS 2.3).
    pub drop_a0: bool,
    /// White measurement-noise variance for the bias-compensated LS (METHODS 5.3); 0: plain LS.
    pub noise_var: f64,
    /// The record is a relay test around the inner loop `u = K (v - y)` of this gain, `u` the
    /// relay output `v` (METHODS 10.4); 0: a plain relay test. The rows then model the plant
    /// with the input `K (v - y)(t - theta)`.
    pub inner_gain: f64,
}

/// The window rows for a structure `(n, m)` and delay `theta`.
pub(super) struct Rows {
    pub(super) phi: RowMatrix,
    pub(super) r: Vec<f64>,
}

/// Rows of equal length in one row-major allocation (the regression matrix: one row per
/// window; the delay scan builds thousands of them per fit).
#[derive(Clone, Debug, Default, PartialEq)]
pub(super) struct RowMatrix {
    data: Vec<f64>,
    cols: usize,
    rows: usize,
}

impl RowMatrix {
    pub(super) fn with_capacity(rows: usize, cols: usize) -> RowMatrix {
        RowMatrix {
            data: Vec::with_capacity(rows * cols),
            cols,
            rows: 0,
        }
    }

    /// Append a row of `cols` values (`cols >= 1`).
    pub(super) fn push_iter(&mut self, row: impl IntoIterator<Item = f64>) {
        assert!(self.cols > 0, "a row without columns");
        let before = self.data.len();
        self.data.extend(row);
        assert_eq!(
            self.data.len() - before,
            self.cols,
            "a row of the wrong length"
        );
        self.rows += 1;
    }

    pub(super) fn len(&self) -> usize {
        self.rows
    }

    pub(super) fn cols(&self) -> usize {
        self.cols
    }

    pub(super) fn is_empty(&self) -> bool {
        self.rows == 0
    }

    pub(super) fn iter(&self) -> std::slice::ChunksExact<'_, f64> {
        // a matrix without columns has no rows (`push_iter` refuses them)
        self.data.chunks_exact(self.cols.max(1))
    }
}

impl std::ops::Index<usize> for RowMatrix {
    type Output = [f64];
    fn index(&self, i: usize) -> &[f64] {
        assert!(i < self.rows, "row {i} of {}", self.rows);
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
}

impl From<Vec<Vec<f64>>> for RowMatrix {
    fn from(rows: Vec<Vec<f64>>) -> RowMatrix {
        let cols = rows.first().map_or(0, Vec::len);
        let mut m = RowMatrix::with_capacity(rows.len(), cols);
        for row in rows {
            m.push_iter(row);
        }
        m
    }
}

/// Kernel `K = d^q/dsigma^q [sigma^N (1 - sigma)^N]` and its derivatives `K^(-1) .. K^(nn)`.
pub(super) fn kernels(nn: usize, q: usize) -> Vec<Poly> {
    let big_n = nn + q + 1;
    let base = Poly::new(vec![0.0, 1.0])
        .powi(big_n as u32)
        .mul(&Poly::new(vec![1.0, -1.0]).powi(big_n as u32));
    let mut k = base.clone();
    for _ in 0..q {
        k = k.derivative();
    }
    // antiderivative (for q >= 1 it is the (q-1)-th derivative of the base; integrate generally)
    let anti = Poly::new(
        std::iter::once(0.0)
            .chain(
                k.coeffs()
                    .iter()
                    .enumerate()
                    .map(|(i, c)| c / (i + 1) as f64),
            )
            .collect(),
    );
    let mut out = vec![anti, k.clone()];
    let mut d = k;
    for _ in 0..nn {
        d = d.derivative();
        out.push(d.clone());
    }
    out
}

/// The windows of a record and their output transforms for a model order (independent of the
/// delay, so a delay scan only recomputes the exact input transforms).
pub(super) struct Windows {
    pub(super) nn: usize,
    pub(super) ks: Vec<Poly>,
    pub(super) l: f64,
    pub(super) t0: Vec<f64>,
    /// `Y_i` per window.
    pub(super) y: Vec<Vec<f64>>,
    /// `c_i`: `Y_i = c_i . y[window]` (Simpson weights x kernel x L^(1-i)), the same for every
    /// window; for the bias compensation.
    pub(super) c: Vec<Vec<f64>>,
}

pub(super) fn windows(x: &Experiment, n: usize, tr: &Transform) -> Windows {
    let nn = if tr.integrator { n + 1 } else { n };
    let ks = kernels(nn, tr.q);
    let dt = x.dt;
    let half = ((tr.window / dt) / 2.0).round().max(4.0) as usize;
    let wlen = 2 * half;
    let l = wlen as f64 * dt;
    let step = ((tr.step / dt).round() as usize).max(1);
    let first = ((tr.start - x.t[0]) / dt).round().max(0.0) as usize;
    let sig: Vec<f64> = (0..=wlen).map(|k| k as f64 / wlen as f64).collect();
    let wts: Vec<f64> = (0..=wlen).map(|k| if k == 0 || k == wlen { 1.0 } else if k % 2 == 1 { 4.0 } else { 2.0 } / (3.0 * wlen as f64)).collect();
    // Simpson weight times kernel value, per derivative order
    let kw: Vec<Vec<f64>> = (0..=nn)
        .map(|i| {
            sig.iter()
                .zip(&wts)
                .map(|(&s, &w)| w * ks[i + 1].eval(s))
                .collect()
        })
        .collect();
    let mut t0 = Vec::new();
    let mut y = Vec::new();
    let mut start = first;
    while start + wlen < x.y.len() {
        t0.push(x.t[start]);
        let seg = &x.y[start..=start + wlen];
        y.push(
            (0..=nn)
                .map(|i| {
                    kw[i].iter().zip(seg).map(|(a, b)| a * b).sum::<f64>() * l.powi(1 - i as i32)
                })
                .collect(),
        );
        start += step;
    }
    let c = (0..=nn)
        .map(|i| kw[i].iter().map(|v| v * l.powi(1 - i as i32)).collect())
        .collect();
    Windows {
        nn,
        ks,
        l,
        t0,
        y,
        c,
    }
}

pub(super) fn build_rows(
    x: &Experiment,
    w: &Windows,
    m: usize,
    theta: f64,
    integrator: bool,
    drop_a0: bool,
    inner_gain: f64,
) -> Rows {
    let (nn, l) = (w.nn, w.l);
    let sgn = |k: usize| if k % 2 == 0 { 1.0 } else { -1.0 };
    let lo = usize::from(integrator || drop_a0);
    let mut phi = RowMatrix::with_capacity(w.t0.len(), nn - lo + m + 1);
    let mut r = Vec::with_capacity(w.t0.len());
    let mut row = Vec::with_capacity(nn - lo + m + 1);
    // the exact input transform of a piecewise-constant u telescopes over the switches:
    // sum_pieces level (F(b) - F(a)) = level_end F(1) - level_start F(0)
    //                                  + sum_switches (level_before - level_after) F(s_k)
    let ends: Vec<(f64, f64)> = (0..=m)
        .map(|j| (w.ks[j].eval(0.0), w.ks[j].eval(1.0)))
        .collect();
    let mut acc = vec![0.0; m + 1];
    // the switch index advances with the windows
    let mut first_sw = 0usize;
    for (q, &t0) in w.t0.iter().enumerate() {
        let (ws, we) = (t0 - theta, t0 - theta + l);
        while first_sw < x.switches.len() && x.switches[first_sw].0 <= ws {
            first_sw += 1;
        }
        // the level of u at the window's start, then each switch inside the window
        let start_level = if first_sw == 0 {
            if ws >= x.switches[0].0 {
                x.switches[0].1
            } else {
                0.0
            }
        } else {
            x.switches[first_sw - 1].1
        };
        acc.iter_mut().for_each(|a| *a = 0.0);
        let mut level = start_level;
        let mut k = first_sw;
        while k < x.switches.len() && x.switches[k].0 < we {
            let (ts, next) = x.switches[k];
            let jump = level - next;
            if jump != 0.0 {
                let sk = (ts.max(ws) - ws) / l;
                for (a, f) in acc.iter_mut().zip(&w.ks) {
                    *a += jump * f.eval(sk);
                }
            }
            level = next;
            k += 1;
        }
        row.clear();
        for i in lo..nn {
            row.push(-sgn(i) * w.y[q][i]);
        }
        for (j, (&a, &(f0, f1))) in acc.iter().zip(&ends).enumerate() {
            let acc = a + level * f1 - start_level * f0;
            if inner_gain != 0.0 {
                // the plant input K (v - y): the relay part exact, the delayed output by quadrature
                let yd = delayed_output(x, &w.ks[j + 1], ws, l) * l.powi(-(j as i32));
                row.push(sgn(j) * inner_gain * (acc * l.powi(1 - j as i32) - yd));
            } else {
                row.push(sgn(j) * acc * l.powi(1 - j as i32));
            }
        }
        phi.push_iter(row.iter().copied());
        r.push(sgn(nn) * w.y[q][nn]);
    }
    Rows { phi, r }
}

/// `int_0^L K(tau/L) y(ws + tau) dtau` by the trapezoidal rule on the samples (the kernel and
/// its first derivatives vanish at both ends, so the rule is of high order); `y = 0` before the
/// record.
fn delayed_output(x: &Experiment, k: &Poly, ws: f64, l: f64) -> f64 {
    let (t0, dt) = (x.t[0], x.dt);
    let lo = ((ws - t0) / dt).ceil().max(0.0) as usize;
    let hi = (((ws + l - t0) / dt).floor().max(-1.0) + 1.0) as usize;
    let hi = hi.min(x.y.len());
    (lo..hi)
        .map(|i| {
            let s = (x.t[i] - ws) / l;
            if s > 0.0 && s < 1.0 {
                k.eval(s) * x.y[i]
            } else {
                0.0
            }
        })
        .sum::<f64>()
        * dt
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    #[test]
    fn a_row_matrix_keeps_its_rows() {
        let rows = vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]];
        let m = RowMatrix::from(rows.clone());
        assert_eq!((m.len(), m.cols(), m.is_empty()), (2, 3, false));
        assert_eq!(&m[1], &[4.0, 5.0, 6.0][..]);
        let back: Vec<Vec<f64>> = m.iter().map(<[f64]>::to_vec).collect();
        assert_eq!(back, rows);
        assert!(RowMatrix::default().is_empty());
        assert_eq!(RowMatrix::default().iter().count(), 0);
        let short = std::panic::catch_unwind(|| {
            let mut m = RowMatrix::with_capacity(1, 3);
            m.push_iter([1.0, 2.0]);
        });
        assert!(short.is_err(), "a short row is refused");
    }

    /// `d^d/ds^d [s^N (1 - s)^N]` at `s` from the binomial expansion
    /// `sum_k C(N, k) (-1)^k s^(N + k)`, differentiated term by term; `d = -1` is the
    /// antiderivative vanishing at 0 (`s^(N + k + 1)/(N + k + 1)`).
    pub(in crate::ident) fn base_deriv(big_n: usize, d: i32, s: f64) -> f64 {
        let mut binom = 1.0;
        let mut sum = 0.0;
        for k in 0..=big_n {
            if k > 0 {
                binom *= (big_n - k + 1) as f64 / k as f64;
            }
            let p = (big_n + k) as i32;
            // falling factorial p (p - 1) .. (p - d + 1), or 1/(p + 1) for d = -1
            let coef = if d < 0 {
                1.0 / (p + 1) as f64
            } else {
                (0..d).map(|r| (p - r) as f64).product::<f64>()
            };
            if p - d >= 0 {
                let sign = if k % 2 == 0 { 1.0 } else { -1.0 };
                sum += sign * binom * coef * s.powi(p - d);
            }
        }
        sum
    }

    /// `int_0^1 s^N (1 - s)^N e^(beta s) ds` from the series of the exponential and the Beta
    /// integrals `int s^(N+k) (1-s)^N = (N+k)! N!/(2N+k+1)!`.
    pub(in crate::ident) fn beta_exp(big_n: usize, beta: f64) -> f64 {
        let nf = big_n as f64;
        // (N! N!)/(2N + 1)!
        let mut term = (1..=big_n)
            .map(|r| r as f64 / (nf + r as f64))
            .product::<f64>()
            / (2.0 * nf + 1.0);
        let mut sum = term;
        for k in 0..200 {
            term *= beta / (k + 1) as f64 * (nf + k as f64 + 1.0) / (2.0 * nf + k as f64 + 2.0);
            sum += term;
        }
        sum
    }

    /// A record on `t = 0, dt, ..`: `y(t)` given, the relay switching list, u held from it.
    pub(in crate::ident) fn record(
        dt: f64,
        n: usize,
        switches: &[(f64, f64)],
        y: impl Fn(f64) -> f64,
    ) -> Experiment {
        let t: Vec<f64> = (0..n).map(|i| i as f64 * dt).collect();
        let u = t.iter().map(|&ti| level_at(switches, ti)).collect();
        Experiment {
            y: t.iter().map(|&ti| y(ti)).collect(),
            t,
            u,
            switches: switches.to_vec(),
            dt,
            hysteresis: None,
            square: None,
        }
    }

    /// The input level at `t` (0 before the first switch).
    pub(in crate::ident) fn level_at(switches: &[(f64, f64)], t: f64) -> f64 {
        switches
            .iter()
            .take_while(|s| s.0 <= t)
            .last()
            .map_or(0.0, |s| s.1)
    }

    /// Relay switchings between samples: up at 0, then alternating every `half` s (`half` a
    /// little off the grid), levels `hi`/`lo`.
    pub(in crate::ident) fn relay_switches(
        half: f64,
        count: usize,
        hi: f64,
        lo: f64,
    ) -> Vec<(f64, f64)> {
        (0..count)
            .map(|k| (k as f64 * half, if k % 2 == 0 { hi } else { lo }))
            .collect()
    }

    /// A transform without integrator, `a_0` dropping, noise compensation or inner loop.
    pub(in crate::ident) fn plain_transform(
        q: usize,
        window: f64,
        step: f64,
        start: f64,
    ) -> Transform {
        Transform {
            q,
            window,
            step,
            start,
            integrator: false,
            drop_a0: false,
            noise_var: 0.0,
            inner_gain: 0.0,
        }
    }

    /// The exact response of `y' = b u(t - theta)` from rest (u piecewise constant).
    pub(in crate::ident) fn integrator(b: f64, theta: f64, sw: &[(f64, f64)], t: f64) -> f64 {
        let (mut y, mut tp, mut lev) = (0.0, 0.0, 0.0);
        for &(ts, next) in sw {
            if ts + theta > t {
                break;
            }
            y += b * lev * (ts + theta - tp);
            tp = ts + theta;
            lev = next;
        }
        y + b * lev * (t - tp)
    }

    /// The exact response of `y' + a y = b u(t - theta)` from rest (u piecewise constant).
    pub(in crate::ident) fn first_order(
        a: f64,
        b: f64,
        theta: f64,
        sw: &[(f64, f64)],
        t: f64,
    ) -> f64 {
        let (mut y, mut tp, mut lev) = (0.0, 0.0, 0.0);
        for &(ts, next) in sw {
            let ts = ts + theta;
            if ts > t {
                break;
            }
            if ts > tp {
                let g = b * lev / a;
                y = g + (y - g) * (-a * (ts - tp)).exp();
                tp = ts;
            }
            lev = next;
        }
        let g = b * lev / a;
        g + (y - g) * (-a * (t - tp)).exp()
    }

    #[test]
    fn kernels_are_the_derivatives_of_the_binomial_base() {
        for (nn, q) in [(2, 0), (1, 1), (3, 2), (0, 1)] {
            let ks = kernels(nn, q);
            assert_eq!(ks.len(), nn + 2);
            let big_n = nn + q + 1;
            for s in [0.0, 0.13, 0.5, 0.77, 1.0] {
                for (i, k) in ks.iter().enumerate() {
                    let d = q as i32 + i as i32 - 1;
                    let want = base_deriv(big_n, d, s);
                    assert!(
                        (k.eval(s) - want).abs() < 1e-9,
                        "nn {nn} q {q} i {i} s {s}: {} vs {want}",
                        k.eval(s)
                    );
                }
            }
        }
        // the antiderivative at 1 for q = 0: Beta(N+1, N+1) = N!^2/(2N+1)!, 1/140 for N = 3
        assert!((kernels(2, 0)[0].eval(1.0) - 1.0 / 140.0).abs() < 1e-15);
    }

    #[test]
    fn window_geometry_by_hand() {
        // dt 0.1, 201 samples; L = 4 (40 samples), step 1 (10 samples), first at 0.5 (sample 5):
        // windows start at samples 5, 15, .., 155 (start + 40 < 201), 16 of them
        let sw = relay_switches(3.03, 7, 1.0, -1.0);
        let x = record(0.1, 201, &sw, |t| t);
        let tr = plain_transform(0, 4.0, 1.0, 0.5);
        let w = windows(&x, 2, &tr);
        assert_eq!(w.nn, 2);
        assert!((w.l - 4.0).abs() < 1e-12);
        assert_eq!(w.t0.len(), 16);
        for (k, t0) in w.t0.iter().enumerate() {
            assert!((t0 - (0.5 + k as f64)).abs() < 1e-9, "{k}: {t0}");
        }
        // an integrator adds one to the order; a tiny window is 8 samples; a start before the
        // record is its first sample; a step below dt is one sample
        let tr2 = Transform {
            window: 0.05,
            step: 0.01,
            start: -3.0,
            integrator: true,
            ..tr
        };
        let w2 = windows(&x, 1, &tr2);
        assert_eq!(w2.nn, 2);
        assert!((w2.l - 0.8).abs() < 1e-12);
        assert_eq!(w2.t0.len(), 201 - 8);
        assert_eq!(w2.t0[0], 0.0);
        assert!((w2.t0[7] - 0.7).abs() < 1e-12);
        // a window of 4.25 s is 42 samples (half 21.25 rounds to 21)
        let w3 = windows(
            &x,
            1,
            &Transform {
                window: 4.25,
                step: 3.0,
                start: 0.0,
                ..tr
            },
        );
        assert!((w3.l - 4.2).abs() < 1e-12);
        assert_eq!(w3.t0.len(), 6); // 0, 30, .., 150: start + 42 < 201
                                    // a record starting at t = 7: the first window at 7.5 is sample 5 again
        let mut late = x.clone();
        late.t.iter_mut().for_each(|t| *t += 7.0);
        let w4 = windows(&late, 2, &Transform { start: 7.5, ..tr });
        assert_eq!(w4.t0.len(), 16);
        assert!((w4.t0[0] - 7.5).abs() < 1e-9 && (w4.t0[15] - 22.5).abs() < 1e-9);
    }

    #[test]
    fn output_transforms_of_an_exponential_match_the_beta_series() {
        // y = e^(alpha t): Y_i = int_0^L phi^(i) y = (-alpha)^i int phi y (by parts), and
        // int_0^L K(tau/L) e^(alpha (t0 + tau)) dtau = L^q (-alpha)^q L e^(alpha t0) S(N, alpha L)
        for (alpha, q, n) in [(-0.3, 0, 2), (0.2, 1, 1), (-0.5, 2, 1)] {
            let dt = 0.01;
            let x = record(dt, 3001, &relay_switches(2.003, 10, 1.0, -1.0), |t| {
                (alpha * t).exp()
            });
            let tr = plain_transform(q, 6.0, 2.5, 1.0);
            let w = windows(&x, n, &tr);
            let l = w.l;
            let big_n = n + q + 1;
            assert_eq!(w.t0.len(), 10); // starts 1, 3.5, .., 23.5 (+ 6 < 30)
            for (k, t0) in w.t0.iter().enumerate() {
                let base = l.powi(q as i32)
                    * (-alpha).powi(q as i32)
                    * l
                    * (alpha * t0).exp()
                    * beta_exp(big_n, alpha * l);
                for i in 0..=n {
                    let want = (-alpha).powi(i as i32) * base;
                    let got = w.y[k][i];
                    assert!(
                        (got - want).abs() < 1e-7 * want.abs().max(1e-3),
                        "alpha {alpha} q {q} window {k} i {i}: {got} vs {want}"
                    );
                    // the noise vectors give the same number as a dot product with the samples
                    let first = (t0 / dt).round() as usize;
                    let dot: f64 = w.c[i].iter().zip(&x.y[first..]).map(|(a, b)| a * b).sum();
                    assert!((dot - got).abs() < 1e-12 * got.abs().max(1e-3));
                }
            }
        }
    }

    /// `U_j = int_0^L phi^(j)(tau) u(ws + tau) dtau`, summed piece by piece from the kernel's
    /// antiderivative (`base_deriv` of order q + j - 1).
    fn u_ref(sw: &[(f64, f64)], big_n: usize, q: usize, j: usize, ws: f64, l: f64) -> f64 {
        let f = |s: f64| base_deriv(big_n, q as i32 + j as i32 - 1, s);
        let mut cuts = vec![0.0];
        cuts.extend(
            sw.iter()
                .map(|s| (s.0 - ws) / l)
                .filter(|s| *s > 0.0 && *s < 1.0),
        );
        cuts.push(1.0);
        let sum: f64 = cuts
            .windows(2)
            .map(|c| level_at(sw, ws + 0.5 * (c[0] + c[1]) * l) * (f(c[1]) - f(c[0])))
            .sum();
        sum * l.powi(1 - j as i32)
    }

    #[test]
    fn input_transforms_are_exact_for_the_switching_list() {
        let dt = 0.01;
        // three levels 1.5, -0.5, 0.7 in turn (a held input), switchings off the grid; theta
        // puts the first windows before the first switch (u = 0 there)
        let sw: Vec<(f64, f64)> = (0..20)
            .map(|k| (k as f64 * 1.737, [1.5, -0.5, 0.7][k % 3]))
            .collect();
        let x = record(dt, 3001, &sw, |t| (0.3 * t).sin());
        for (q, n, m, theta, integrator, drop_a0) in [
            (0, 2, 1, 0.83, false, false),
            (1, 1, 1, 0.0, false, true),
            (0, 1, 0, 2.2, true, false),
            (2, 2, 2, 1.3, false, false),
        ] {
            let tr = Transform {
                q,
                window: 4.0,
                step: 0.7,
                start: 0.0,
                integrator,
                drop_a0,
                noise_var: 0.0,
                inner_gain: 0.0,
            };
            let w = windows(&x, n, &tr);
            let rows = build_rows(&x, &w, m, theta, integrator, drop_a0, 0.0);
            let nn = w.nn;
            let lo = usize::from(integrator || drop_a0);
            let big_n = nn + q + 1;
            assert_eq!(rows.phi.len(), w.t0.len());
            for (k, row) in rows.phi.iter().enumerate() {
                assert_eq!(row.len(), nn - lo + m + 1);
                let sg = |i: usize| if i % 2 == 0 { 1.0 } else { -1.0 };
                for i in lo..nn {
                    assert_eq!(row[i - lo], -sg(i) * w.y[k][i]);
                }
                assert_eq!(rows.r[k], sg(nn) * w.y[k][nn]);
                for j in 0..=m {
                    let want = sg(j) * u_ref(&sw, big_n, q, j, w.t0[k] - theta, w.l);
                    let got = row[nn - lo + j];
                    assert!(
                        (got - want).abs() < 1e-10 * (1.0 + want.abs()),
                        "q {q} theta {theta} window {k} j {j}: {got} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn rows_of_a_first_order_response_hold_the_true_parameters() {
        // y' + 0.4 y = 0.8 u(t - 1.1) from rest: every row satisfies phi . (a0, b0) = r,
        // -a0 Y0 + b0 U0 = -Y1 (integration by parts; the kernel removes the initial state);
        // the last switch is at 17.6 s, so the windows from 18.7 s on start after it
        let (a0, b0, theta) = (0.4, 0.8, 1.1);
        let sw = relay_switches(2.513, 8, 1.0, -1.0);
        let x = record(0.005, 8001, &sw, |t| first_order(a0, b0, theta, &sw, t));
        let tr = plain_transform(0, 5.0, 1.3, 0.4);
        let w = windows(&x, 1, &tr);
        let rows = build_rows(&x, &w, 0, theta, false, false, 0.0);
        assert!(rows.phi.len() > 20);
        for (row, r) in rows.phi.iter().zip(&rows.r) {
            let e = row[0] * a0 + row[1] * b0 - r;
            // Simpson's error at the kinks of y (y' jumps at the delayed switchings)
            assert!(e.abs() < 1e-5 * r.abs().max(row[1].abs()), "{e} of {r}");
        }
        // at a wrong delay the rows do not hold
        let off = build_rows(&x, &w, 0, theta + 0.2, false, false, 0.0);
        let worst = off
            .phi
            .iter()
            .zip(&off.r)
            .map(|(row, r)| (row[0] * a0 + row[1] * b0 - r).abs())
            .fold(0.0, f64::max);
        assert!(worst > 1e-3, "{worst}");
    }

    /// `int_0^L phi^(j)(tau) y(ws + tau) dtau` with `y = 0` before `start`, by Simpson on 4000
    /// intervals of the part inside the record.
    fn yd_ref(
        y: &dyn Fn(f64) -> f64,
        big_n: usize,
        q: usize,
        j: usize,
        ws: f64,
        l: f64,
        start: f64,
    ) -> f64 {
        let a = ws.max(start);
        let b = ws + l;
        let m = 4000;
        let h = (b - a) / m as f64;
        let f = |t: f64| base_deriv(big_n, (q + j) as i32, (t - ws) / l) * y(t);
        let mut s = f(a) + f(b);
        for k in 1..m {
            s += f(a + k as f64 * h) * if k % 2 == 1 { 4.0 } else { 2.0 };
        }
        s * h / 3.0 * l.powi(-(j as i32))
    }

    #[test]
    fn inner_loop_rows_take_the_delayed_output_by_quadrature() {
        // the plant input K (v - y)(t - theta): U_j(v) exact, the output part by the
        // trapezoidal rule on the samples, y = 0 before the record (windows starting before
        // it: y = t^2 e^(-t/5) from the record's start starts smoothly); the rule is O(dt^2)
        // where K^(j) does not vanish to high order at the window's end. Records starting at
        // t = 0, 3 and -3 s, and one 200 times slower (dt = 2 s) starting at 600 s.
        let yf = |t: f64| {
            if t < 0.0 {
                0.0
            } else {
                t * t * (-t / 5.0).exp()
            }
        };
        for (shift, c) in [(0.0, 1.0), (3.0, 1.0), (-3.0, 1.0), (600.0, 200.0)] {
            let (dt, kg, theta) = (0.01 * c, 0.7, 1.234 * c);
            let sw: Vec<(f64, f64)> = relay_switches(1.911 * c, 20, 1.0, -1.0)
                .iter()
                .map(|s| (s.0 + shift, s.1))
                .collect();
            let mut x = record(dt, 2001, &sw, |t| yf(t / c));
            x.t.iter_mut().for_each(|t| *t += shift);
            let y_abs = |t: f64| yf((t - shift) / c);
            for (q, n, m) in [(0, 1, 1), (1, 2, 2)] {
                let tr = Transform {
                    q,
                    window: 3.0 * c,
                    step: 0.9 * c,
                    start: shift,
                    integrator: false,
                    drop_a0: false,
                    noise_var: 0.0,
                    inner_gain: kg,
                };
                let w = windows(&x, n, &tr);
                let rows = build_rows(&x, &w, m, theta, false, false, kg);
                let big_n = w.nn + q + 1;
                assert!(rows.phi.len() > 15);
                for (k, row) in rows.phi.iter().enumerate() {
                    let ws = w.t0[k] - theta;
                    for j in 0..=m {
                        let sg = if j % 2 == 0 { 1.0 } else { -1.0 };
                        let uj = u_ref(&sw, big_n, q, j, ws, w.l);
                        let want = sg * kg * (uj - yd_ref(&y_abs, big_n, q, j, ws, w.l, shift));
                        let got = row[n + j];
                        assert!(
                            (got - want).abs() < 2e-5 * (1.0 + want.abs()),
                            "shift {shift} q {q} window {k} (ws {ws}) j {j}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn delayed_output_is_the_sum_over_the_samples_inside_the_window() {
        // brute force: every sample with 0 < s < 1, for records starting at 0, 3 and -3 s with
        // dt 0.01, 2 and 3.7 s (coarse samples against a window of 16 s), and window starts
        // before, across and inside the record (0.05 L: inside the first sample step for dt 2
        // and 3.7)
        let k = Poly::new(vec![0.0, 2.0, -6.0, 4.0]); // K' of s^2 (1 - s)^2
        for (t0, dt) in [(0.0, 0.01), (3.0, 2.0), (-3.0, 3.7), (3.0, 0.01)] {
            let n = 60;
            let t: Vec<f64> = (0..n).map(|i| t0 + i as f64 * dt).collect();
            let y: Vec<f64> = t.iter().map(|v| 1.0 + (0.3 * v).sin()).collect();
            let x = Experiment {
                t: t.clone(),
                u: vec![0.0; n],
                y: y.clone(),
                switches: vec![(t0, 1.0)],
                dt,
                hysteresis: None,
                square: None,
            };
            let l = 16.0 * dt.max(0.1);
            for f in [-0.9, -0.3, 0.0, 0.05, 0.17, 0.4, 0.63, 1.0, 2.5, 7.3, 20.0] {
                let ws = t0 + f * l;
                let want: f64 = (0..n)
                    .filter_map(|i| {
                        let s = (t[i] - ws) / l;
                        (s > 0.0 && s < 1.0).then(|| k.eval(s) * y[i])
                    })
                    .sum::<f64>()
                    * dt;
                let got = delayed_output(&x, &k, ws, l);
                assert!(
                    (got - want).abs() <= 1e-13 * (1.0 + want.abs()),
                    "t0 {t0} dt {dt} ws {ws}: {got} vs {want}"
                );
            }
        }
    }
}
