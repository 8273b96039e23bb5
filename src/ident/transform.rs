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
    pub(super) phi: Vec<Vec<f64>>,
    pub(super) r: Vec<f64>,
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
    let mut phi = Vec::with_capacity(w.t0.len());
    let mut r = Vec::with_capacity(w.t0.len());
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
        let mut row = Vec::with_capacity(nn + m + 1);
        for i in usize::from(integrator || drop_a0)..nn {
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
        phi.push(row);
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
