//! The sampled face of a controller: [`Control`] runs sample by sample, `u_k = step(t_k, r_k,
//! y_k)`, held until the next sample (zero-order hold). Negative feedback, `e = r - y`.
//!
//! * [`DiscretePid`]: the PID of [`Pid`] in velocity form, `u_k = sat(u_{k-1} + dP + dI + dD)`
//!   with `dP = kp ((b r - y)_k - (b r - y)_{k-1})`, `dI = ki Ts e_k` (backward rectangle) and the
//!   filtered derivative `D_k = Tf/(Tf + Ts) D_{k-1} + kd/(Tf + Ts) ((c r - y)_k - (c r - y)_{k-1})`
//!   (backward difference). Saturating the accumulated output is the anti-windup: the integral
//!   cannot run away while `u` sits at a limit, and nothing is hidden in a separate integrator.
//! * [`DiscreteRational`]: `u = C(s) (F(s) r - y)` with each block discretised exactly for
//!   sample-and-hold inputs (ZOH equivalent).
//! * [`RelayControl`]: the relay on `e` (high when `e > hysteresis`, low when `e < -hysteresis`),
//!   deciding at the samples, or, for an engine that locates events, at the exact crossing
//!   ([`Control::switching_level`]).
//! * [`SquareElement`]: `u = delta + kq e |e|`, saturated to `|u - delta| <= umax`, with a
//!   start-up kick `u = delta + kick` for `t < kick_time` (METHODS 11.2).

use super::{Controller, Pid};
use crate::model::{StateSpace, Tf};
use nalgebra::{DMatrix, DVector};

/// What happened in a control step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControlStatus {
    Ok,
    /// The output sits at a limit.
    Saturated,
    /// A constrained solve failed and a fallback move was applied.
    Fallback,
}

/// The output of a control step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlOutput {
    pub u: f64,
    pub status: ControlStatus,
}

impl ControlOutput {
    pub fn ok(u: f64) -> ControlOutput {
        ControlOutput {
            u,
            status: ControlStatus::Ok,
        }
    }
}

/// A switching level for event location: the element switches when `y` crosses `level` in
/// the direction given (`rising: true` for upwards).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SwitchingLevel {
    pub level: f64,
    pub rising: bool,
}

/// A controller that runs sample by sample.
pub trait Control: Send {
    /// Start from rest with the output `u0` (bumpless).
    fn reset(&mut self, u0: f64);
    /// The output for the sample at `t` (held until the next sample).
    fn step(&mut self, t: f64, r: f64, y: f64) -> ControlOutput;
    /// For an element that switches on a level of `y` between samples (a continuous relay).
    fn switching_level(&self, _r: f64) -> Option<SwitchingLevel> {
        None
    }
    /// Switch at the located instant `t`; returns the new output.
    fn switch(&mut self, _t: f64) -> f64 {
        f64::NAN
    }
    fn name(&self) -> String;
    /// The statistics of the QPs solved so far, for controllers that solve one each sample.
    fn qp_stats(&self) -> Option<crate::numeric::qp::QpStats> {
        None
    }
}

/// The PID in velocity form (see the module doc).
#[derive(Clone, Debug)]
pub struct DiscretePid {
    pub pid: Pid,
    pub ts: f64,
    u: f64,
    d: f64,
    prev: Option<(f64, f64)>,
}

impl DiscretePid {
    pub fn new(pid: &Pid, ts: f64) -> DiscretePid {
        DiscretePid {
            pid: pid.clone(),
            ts,
            u: 0.0,
            d: 0.0,
            prev: None,
        }
    }
}

impl Control for DiscretePid {
    fn reset(&mut self, u0: f64) {
        self.u = u0;
        self.d = 0.0;
        self.prev = None;
    }
    fn step(&mut self, _t: f64, r: f64, y: f64) -> ControlOutput {
        let p = &self.pid;
        // before the first sample the loop was at rest with zero error (r = y)
        let (rp, ry) = self.prev.unwrap_or((y, y));
        let dp = p.kp * ((p.b * r - y) - (p.b * rp - ry));
        let di = p.ki * self.ts * (r - y);
        let d_new = if p.kd == 0.0 {
            0.0
        } else {
            (p.tf * self.d + p.kd * ((p.c * r - y) - (p.c * rp - ry))) / (p.tf + self.ts)
        };
        let dd = d_new - self.d;
        self.d = d_new;
        self.prev = Some((r, y));
        let mut u = self.u + dp + di + dd;
        let mut status = ControlStatus::Ok;
        if let Some((lo, hi)) = p.limits {
            if u < lo || u > hi {
                u = u.clamp(lo, hi);
                status = ControlStatus::Saturated;
            }
        }
        self.u = u;
        ControlOutput { u, status }
    }
    fn name(&self) -> String {
        format!("discrete PID (Ts = {})", self.ts)
    }
}

/// One SISO block `x_{k+1} = Phi x_k + Gam v_k`, `w_k = c x_k + d v_k` (ZOH equivalent).
#[derive(Clone, Debug)]
struct DiscreteBlock {
    phi: DMatrix<f64>,
    gam: DVector<f64>,
    c: DVector<f64>,
    d: f64,
    x: DVector<f64>,
}

impl DiscreteBlock {
    fn new(tf: &Tf, ts: f64) -> Option<DiscreteBlock> {
        let ss = StateSpace::from_tf(tf)?;
        let n = ss.order();
        let mut big = DMatrix::<f64>::zeros(n + 1, n + 1);
        big.view_mut((0, 0), (n, n)).copy_from(&(&ss.a * ts));
        for i in 0..n {
            big[(i, n)] = ss.b[i] * ts;
        }
        let e = big.exp();
        Some(DiscreteBlock {
            phi: e.view((0, 0), (n, n)).into_owned(),
            gam: e.view((0, n), (n, 1)).column(0).into_owned(),
            c: ss.c,
            d: ss.d,
            x: DVector::zeros(n),
        })
    }
    fn out(&self, v: f64) -> f64 {
        self.c.dot(&self.x) + self.d * v
    }
    fn advance(&mut self, v: f64) {
        self.x = &self.phi * &self.x + &self.gam * v;
    }
    /// The state at rest with constant input `v` (steady state `(I - Phi) x = Gam v`).
    fn rest(&mut self, v: f64) {
        let n = self.x.len();
        let m = DMatrix::<f64>::identity(n, n) - &self.phi;
        self.x = m
            .lu()
            .solve(&(&self.gam * v))
            .unwrap_or_else(|| DVector::zeros(n));
    }
}

/// `u = C(s) (F(s) r - y)` discretised for sampled, held inputs.
#[derive(Clone, Debug)]
pub struct DiscreteRational {
    c: DiscreteBlock,
    f: Option<DiscreteBlock>,
    pub ts: f64,
    limits: Option<(f64, f64)>,
}

impl DiscreteRational {
    /// `None` for an improper `C` or `F`.
    pub fn new(c: &Tf, prefilter: Option<&Tf>, ts: f64) -> Option<DiscreteRational> {
        Some(DiscreteRational {
            c: DiscreteBlock::new(c, ts)?,
            f: match prefilter {
                Some(f) => Some(DiscreteBlock::new(f, ts)?),
                None => None,
            },
            ts,
            limits: None,
        })
    }
}

impl Control for DiscreteRational {
    fn reset(&mut self, _u0: f64) {
        let n = self.c.x.len();
        self.c.x = DVector::zeros(n);
        if let Some(f) = &mut self.f {
            f.rest(0.0);
        }
    }
    fn step(&mut self, _t: f64, r: f64, y: f64) -> ControlOutput {
        let v = match &mut self.f {
            Some(f) => {
                let v = f.out(r);
                f.advance(r);
                v
            }
            None => r,
        };
        let e = v - y;
        let mut u = self.c.out(e);
        self.c.advance(e);
        let mut status = ControlStatus::Ok;
        if let Some((lo, hi)) = self.limits {
            if u < lo || u > hi {
                u = u.clamp(lo, hi);
                status = ControlStatus::Saturated;
            }
        }
        ControlOutput { u, status }
    }
    fn name(&self) -> String {
        format!("discrete rational (Ts = {})", self.ts)
    }
}

/// The sampled face of a linear controller: a [`DiscretePid`] for a PID (a pure derivative
/// has no sampled form), a [`DiscreteRational`] otherwise.
pub fn sampled(c: &Controller, ts: f64) -> Option<Box<dyn Control>> {
    match c {
        Controller::Pid(p) => {
            if p.kd != 0.0 && p.tf == 0.0 {
                None
            } else {
                Some(Box::new(DiscretePid::new(p, ts)))
            }
        }
        Controller::Rational { tf, prefilter, .. } => {
            Some(Box::new(DiscreteRational::new(tf, prefilter.as_ref(), ts)?))
        }
    }
}

/// The relay as a sampled element (see the module doc); starts high.
#[derive(Clone, Debug)]
pub struct RelayControl {
    pub high: f64,
    pub low: f64,
    pub hysteresis: f64,
    /// Decide at the samples only (no event location).
    pub sampled: bool,
    level: f64,
}

impl RelayControl {
    pub fn new(high: f64, low: f64, hysteresis: f64, sampled: bool) -> RelayControl {
        RelayControl {
            high,
            low,
            hysteresis,
            sampled,
            level: high,
        }
    }
}

impl Control for RelayControl {
    fn reset(&mut self, _u0: f64) {
        self.level = self.high;
    }
    fn step(&mut self, _t: f64, r: f64, y: f64) -> ControlOutput {
        let e = r - y;
        if e > self.hysteresis {
            self.level = self.high;
        } else if e < -self.hysteresis {
            self.level = self.low;
        }
        ControlOutput::ok(self.level)
    }
    fn switching_level(&self, r: f64) -> Option<SwitchingLevel> {
        if self.sampled {
            return None;
        }
        // high: switch when e < -hyst, i.e. y rises above r + hyst
        Some(if self.level == self.high {
            SwitchingLevel {
                level: r + self.hysteresis,
                rising: true,
            }
        } else {
            SwitchingLevel {
                level: r - self.hysteresis,
                rising: false,
            }
        })
    }
    fn switch(&mut self, _t: f64) -> f64 {
        self.level = if self.level == self.high {
            self.low
        } else {
            self.high
        };
        self.level
    }
    fn name(&self) -> String {
        format!("relay ({}, {})", self.high, self.low)
    }
}

/// The signed-square element of METHODS 11.2.
#[derive(Clone, Debug)]
pub struct SquareElement {
    pub kq: f64,
    pub delta: f64,
    pub umax: f64,
    pub kick: f64,
    pub kick_time: f64,
}

impl Control for SquareElement {
    fn reset(&mut self, _u0: f64) {}
    fn step(&mut self, t: f64, r: f64, y: f64) -> ControlOutput {
        if t < self.kick_time {
            return ControlOutput::ok(self.delta + self.kick);
        }
        let e = r - y;
        let v = self.kq * e * e.abs();
        if v.abs() > self.umax {
            ControlOutput {
                u: self.delta + v.clamp(-self.umax, self.umax),
                status: ControlStatus::Saturated,
            }
        } else {
            ControlOutput::ok(self.delta + v)
        }
    }
    fn name(&self) -> String {
        format!("signed square (kq = {})", self.kq)
    }
}
