//! The gain-scheduled PID in velocity form (METHODS 18.1):
//!
//! `D_k = (T_f D_{k-1} - kd (y_k - y_{k-1}))/(T_f + T_s)`, `T_f = kd/(kp N)`,
//! `du_k = kp [(b r_k - y_k) - (b r_{k-1} - y_{k-1})] + ki T_s (r_k - y_k) + (D_k - D_{k-1})`,
//! `u_k = sat(u_{k-1} + du_k)`,
//!
//! with `(kp, ki, kd)` read from the schedule at sigma_k. At an equilibrium every increment is
//! zero whatever sigma is, so `du/dsigma = 0` there and the linearisation of the controller is
//! the local design: no hidden coupling through the scheduling variable. Saturating `u_k`
//! itself is the anti-windup (the velocity form keeps no integral state).

use super::{GainSchedule, NlControlError, Scheduling, SchedulingFilter};
use crate::controller::sampled::{Control, ControlOutput, ControlStatus};

/// The scheduled PID as a sampled controller.
#[derive(Clone, Debug)]
pub struct NonlinearPid {
    pub schedule: GainSchedule,
    pub ts: f64,
    /// Set-point weight of the proportional term.
    pub b: f64,
    /// Derivative filter ratio `N`.
    pub n: f64,
    pub limits: Option<(f64, f64)>,
    sched: SchedulingFilter,
    u: f64,
    d: f64,
    prev: Option<(f64, f64)>,
    sigma: f64,
}

impl NonlinearPid {
    pub fn new(
        schedule: GainSchedule,
        scheduling: Scheduling,
        ts: f64,
        limits: Option<(f64, f64)>,
    ) -> Result<NonlinearPid, NlControlError> {
        if !(ts > 0.0 && ts.is_finite()) {
            return Err(NlControlError::Invalid {
                what: "ts",
                value: ts,
                reason: "the sample period must be > 0 and finite",
            });
        }
        if let Some((lo, hi)) = limits {
            if lo.partial_cmp(&hi) != Some(std::cmp::Ordering::Less) {
                return Err(NlControlError::Invalid {
                    what: "output limits",
                    value: hi - lo,
                    reason: "needs u_min < u_max",
                });
            }
        }
        let (lo, hi) = schedule.range();
        Ok(NonlinearPid {
            sched: SchedulingFilter::new(scheduling, lo, hi),
            schedule,
            ts,
            b: 1.0,
            n: 10.0,
            limits,
            u: 0.0,
            d: 0.0,
            prev: None,
            sigma: lo,
        })
    }

    /// The scheduling variable at the last sample.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }
}

impl Control for NonlinearPid {
    fn reset(&mut self, u0: f64) {
        self.u = u0;
        self.d = 0.0;
        self.prev = None;
        self.sched.reset();
    }

    fn step(&mut self, _t: f64, r: f64, y: f64) -> ControlOutput {
        self.sigma = self.sched.update(r, y, self.ts);
        let (kp, ki, kd) = self.schedule.at(self.sigma);
        let (rp, yp) = self.prev.unwrap_or((y, y));
        let tf = if kp != 0.0 {
            (kd / (kp * self.n)).abs()
        } else {
            0.0
        };
        let d_new = (tf * self.d - kd * (y - yp)) / (tf + self.ts);
        let du = kp * ((self.b * r - y) - (self.b * rp - yp))
            + ki * self.ts * (r - y)
            + (d_new - self.d);
        self.d = d_new;
        self.prev = Some((r, y));
        let mut u = self.u + du;
        let mut status = ControlStatus::Ok;
        if let Some((lo, hi)) = self.limits {
            if u <= lo || u >= hi {
                status = ControlStatus::Saturated;
            }
            u = u.clamp(lo, hi);
        }
        self.u = u;
        ControlOutput { u, status }
    }

    fn name(&self) -> String {
        "nonlinear PID".into()
    }
}
