//! Delay and order search (METHODS 7): the delay scan (a grid, then golden-section refinement)
//! and the order selection (the smallest structure at the noise floor, else the AIC).

use super::lsq::fit_at;
use super::transform::{windows, Windows};
use super::{model_of, Candidate, Experiment, Fit, IdentSettings, RelayFigures, Transform};

/// Delay scan (METHODS 7.1): a grid then golden-section refinement of the loss.
pub fn scan_delay(
    x: &Experiment,
    n: usize,
    m: usize,
    tr: &Transform,
    theta_max: f64,
    keep: Option<&[bool]>,
) -> Option<Fit> {
    let w = windows(x, n, tr);
    scan_with(x, &w, n, m, tr, theta_max, keep)
}

pub(super) fn scan_with(
    x: &Experiment,
    w: &Windows,
    n: usize,
    m: usize,
    tr: &Transform,
    theta_max: f64,
    keep: Option<&[bool]>,
) -> Option<Fit> {
    let grid = 61;
    let mut best: Option<(f64, f64)> = None;
    let mut losses = Vec::with_capacity(grid);
    for i in 0..grid {
        let th = theta_max * i as f64 / (grid - 1) as f64;
        let l = fit_at(x, w, n, m, th, tr, keep).map_or(f64::INFINITY, |f| f.0.loss);
        losses.push(l);
        if l.is_finite() && best.is_none_or(|b| l < b.1) {
            best = Some((th, l));
        }
    }
    let (th0, _) = best?;
    let h = theta_max / (grid - 1) as f64;
    let (a, b) = ((th0 - h).max(0.0), (th0 + h).min(theta_max));
    let (th, _) = crate::analysis::golden_min(
        |t| fit_at(x, w, n, m, t, tr, keep).map_or(f64::INFINITY, |f| f.0.loss),
        a,
        b,
        40,
    );
    let f1 = fit_at(x, w, n, m, th, tr, keep)?.0;
    let f0 = fit_at(x, w, n, m, th0, tr, keep)?.0;
    Some(if f1.loss <= f0.loss { f1 } else { f0 })
}

/// One structure's fit (METHODS 7.1, 8.3): the delay scan (or the fixed delay), then, with
/// trimming, up to four rounds that drop the windows whose residual exceeds 5 medians (windows
/// that straddle a disturbance onset) and refit.
pub(super) fn fit_structure(
    x: &Experiment,
    s: &IdentSettings,
    tr: &Transform,
    theta_max: f64,
    n: usize,
    m: usize,
) -> Option<Fit> {
    let w = windows(x, n, tr);
    let mut f = match s.delay {
        Some(th) => fit_at(x, &w, n, m, th, tr, None)?.0,
        None => scan_with(x, &w, n, m, tr, theta_max, None)?,
    };
    if s.trim {
        let mut keep: Option<Vec<bool>> = None;
        for _ in 0..4 {
            // a fit at the rounding floor has no disturbance left to trim (its residuals are
            // the quadrature's, and dropping them only repeats the delay scan)
            if f.loss <= 1e-10 {
                break;
            }
            let (_, res) = fit_at(x, &w, n, m, f.theta, tr, keep.as_deref())?;
            let mut a: Vec<f64> = res.iter().map(|v| v.abs()).collect();
            let mut sorted = a.clone();
            sorted.sort_by(|p, q| p.partial_cmp(q).unwrap_or(std::cmp::Ordering::Equal));
            let med = sorted[sorted.len() / 2].max(1e-300);
            let k: Vec<bool> = a.iter_mut().map(|v| *v <= 5.0 * med).collect();
            if keep.as_ref() == Some(&k) {
                break;
            }
            keep = Some(k);
            f = match s.delay {
                Some(th) => fit_at(x, &w, n, m, th, tr, keep.as_deref())?.0,
                None => scan_with(x, &w, n, m, tr, theta_max, keep.as_deref())?,
            };
        }
    }
    Some(f)
}

/// Order selection (METHODS 7.2): the smallest structure at the noise floor (noise-free records:
/// `J <= 1e-7`), otherwise the smallest AIC; structures with a spurious pole are passed over.
pub(super) fn select_order(
    fits: &[Fit],
    candidates: &[Candidate],
    noisy: bool,
    period: f64,
) -> Fit {
    // the smallest structure at the noise floor; otherwise the AIC
    let tol = if noisy { f64::NAN } else { 1e-7 };
    // a pole beyond the band the record can see, or a pole that a zero cancels (within 1 %):
    // the structure is larger than the data support
    let spurious = |f: &Fit| {
        model_of(f)
            .map(|p| {
                let zeros = p.zeros();
                p.poles().iter().any(|z| {
                    z.norm() > 50.0 / period.min(f.theta + period)
                        || zeros
                            .iter()
                            .any(|q| (q - z).norm() < 1e-2 * z.norm().max(1e-9))
                })
            })
            .unwrap_or(true)
    };
    match fits.iter().find(|f| f.loss <= tol && !spurious(f)) {
        Some(f) => f.clone(),
        None => {
            let i = (0..fits.len())
                .filter(|&i| !spurious(&fits[i]))
                .min_by(|&a, &b| {
                    candidates[a]
                        .aic
                        .partial_cmp(&candidates[b].aic)
                        .unwrap_or(std::cmp::Ordering::Equal)
                })
                .unwrap_or(0);
            fits[i].clone()
        }
    }
}

/// An integrating plant (METHODS 2.3): `|a_0|` negligible, or the relay says so: refit with
/// `a_0 = 0`.
pub(super) fn refit_integrating(
    x: &Experiment,
    s: &IdentSettings,
    tr: &Transform,
    rf: &RelayFigures,
    theta_max: f64,
    chosen: Fit,
) -> Fit {
    let amax = chosen.a.iter().skip(1).map(|v| v.abs()).fold(1.0, f64::max);
    if !s.integrator && (chosen.a[0].abs() <= 1e-3 * amax || rf.integrating) {
        let tr0 = Transform {
            drop_a0: true,
            ..*tr
        };
        let w = windows(x, chosen.n, &tr0);
        let f = match s.delay {
            Some(th) => fit_at(x, &w, chosen.n, chosen.m, th, &tr0, None).map(|r| r.0),
            None => scan_with(x, &w, chosen.n, chosen.m, &tr0, theta_max, None),
        };
        f.unwrap_or(chosen)
    } else {
        chosen
    }
}

#[cfg(test)]
mod tests {
    use super::super::transform::tests::{
        first_order, integrator, plain_transform, record, relay_switches,
    };
    use super::*;

    fn tr(q: usize) -> Transform {
        plain_transform(q, 5.0, 1.3, 0.4)
    }

    fn settings(delay: Option<f64>, trim: bool) -> IdentSettings {
        IdentSettings {
            order: Some(1),
            delay,
            q: 0,
            trim,
            integrator: false,
            bias_compensation: false,
            numerator: None,
        }
    }

    /// y' + 0.4 y = 0.8 u(t - theta) from rest, plus `d` from t = 20.03 s on.
    fn fo_record(theta: f64, d: f64) -> Experiment {
        let sw = relay_switches(2.513, 16, 1.0, -1.0);
        let s2 = sw.clone();
        record(0.005, 8001, &sw, move |t| {
            first_order(0.4, 0.8, theta, &s2, t) + if t >= 20.03 { d } else { 0.0 }
        })
    }

    #[test]
    fn delay_scan_finds_an_off_grid_delay() {
        // theta_max 3: grid step 0.05; 1.1234 lies 0.0234 from the nearest grid point
        for (theta, theta_max) in [(1.1234, 3.0), (0.013, 3.0), (1.1234, 1.13)] {
            let x = fo_record(theta, 0.0);
            let f = scan_delay(&x, 1, 0, &tr(0), theta_max, None).unwrap();
            assert!((f.theta - theta).abs() < 1e-4, "{theta}: {}", f.theta);
            assert!(
                (f.a[0] - 0.4).abs() < 1e-4 && (f.b[0] - 0.8).abs() < 1e-4,
                "{f:?}"
            );
        }
        // no window fits in the record: no fit at any delay
        let x = fo_record(1.0, 0.0);
        let long = Transform {
            window: 100.0,
            ..tr(0)
        };
        assert!(scan_delay(&x, 1, 0, &long, 3.0, None).is_none());
    }

    #[test]
    fn fit_structure_with_a_fixed_delay_and_with_trimming() {
        let x = fo_record(1.1234, 0.0);
        let f = fit_structure(&x, &settings(Some(0.9), false), &tr(0), 3.0, 1, 0).unwrap();
        assert_eq!(f.theta, 0.9);
        let g = fit_structure(&x, &settings(None, false), &tr(0), 3.0, 1, 0).unwrap();
        assert!((g.theta - 1.1234).abs() < 1e-4);
        // an exact record is at the rounding floor: trimming keeps every window
        let h = fit_structure(&x, &settings(None, true), &tr(1), 3.0, 1, 0).unwrap();
        assert_eq!(h.rows_used, h.rows_total);
        // a load step of 0.5 at 20.03 s: q = 1 removes it from the windows after it, the
        // windows across it are trimmed, and the model comes back
        let xd = fo_record(1.1234, 0.5);
        for delay in [None, Some(1.1234)] {
            let plain = fit_structure(&xd, &settings(delay, false), &tr(1), 3.0, 1, 0).unwrap();
            let trimmed = fit_structure(&xd, &settings(delay, true), &tr(1), 3.0, 1, 0).unwrap();
            let err = |f: &Fit| (f.a[0] - 0.4).abs().max((f.b[0] - 0.8).abs());
            assert!(err(&plain) > 1e-2, "{plain:?}");
            assert!(err(&trimmed) < 1e-4, "{trimmed:?}");
            assert!((trimmed.theta - 1.1234).abs() < 1e-4);
            // windows of 5 s starting every 1.3 s hold 20.03 s: 4 of them
            assert_eq!(trimmed.rows_total - trimmed.rows_used, 4, "{trimmed:?}");
            assert!(trimmed.loss < 1e-9);
        }
    }

    fn fit(n: usize, a: Vec<f64>, b: Vec<f64>, theta: f64, loss: f64) -> Fit {
        Fit {
            n,
            m: b.len() - 1,
            theta,
            a,
            b,
            loss,
            rows_used: 20,
            rows_total: 20,
            condition: 10.0,
        }
    }

    fn cand(f: &Fit, aic: f64) -> Candidate {
        Candidate {
            n: f.n,
            m: f.m,
            theta: f.theta,
            loss: f.loss,
            aic,
        }
    }

    #[test]
    fn order_selection_by_hand() {
        // period 10: a pole beyond 50/min(10, theta + 10) = 5 rad/s is spurious
        let f1 = fit(1, vec![0.5], vec![1.0], 1.0, 1e-3); // pole -0.5
        let f2 = fit(2, vec![0.5, 1.5], vec![1.0], 1.0, 1e-8); // poles -1, -0.5
        let f3 = fit(2, vec![36.0, 12.5], vec![1.0], 1.0, 1e-9); // poles -4.5, -8 (spurious)
        let f4 = fit(2, vec![0.5, 1.5], vec![1.0, 1.004], 1.0, 1e-10); // zero -0.996 on the pole -1
                                                                       // zero -0.51: 2 % from the pole -0.5 (more than 1 %; and less than 1e-2/0.5 = 2e-2)
        let f5 = fit(2, vec![0.5, 1.5], vec![1.0, 1.0 / 0.51], 1.0, 2e-10);
        let cands = |fs: &[&Fit], aic: &[f64]| -> Vec<Candidate> {
            fs.iter().zip(aic).map(|(f, a)| cand(f, *a)).collect()
        };
        let pick = |fs: &[&Fit], aic: &[f64], noisy: bool| {
            let v: Vec<Fit> = fs.iter().map(|f| (*f).clone()).collect();
            select_order(&v, &cands(fs, aic), noisy, 10.0)
        };
        // noise-free: the first at the floor (1e-7) that is not spurious
        assert_eq!(pick(&[&f1, &f3, &f4, &f2, &f5], &[0.0; 5], false), f2);
        assert_eq!(pick(&[&f1, &f3, &f4, &f5, &f2], &[0.0; 5], false), f5);
        // a loss of exactly 1e-7 is at the floor
        let f6 = fit(1, vec![0.5], vec![1.0], 1.0, 1e-7);
        assert_eq!(pick(&[&f6, &f2], &[5.0, 1.0], false), f6);
        // none at the floor, or noisy: the smallest AIC among the non-spurious
        assert_eq!(pick(&[&f1, &f3, &f2], &[-3.0, -9.0, -5.0], true), f2);
        assert_eq!(pick(&[&f1, &f3, &f2], &[-6.0, -9.0, -5.0], true), f1);
        assert_eq!(pick(&[&f2, &f1], &[-6.0, -7.0], true), f1);
        // the band: with theta 0 the bound is 50/min(10, 10) = 5; with period 100 and theta
        // 1 it is 50/min(100, 101) = 0.5, so f2 (pole 1) is spurious there and f1 (0.5) not
        let v = vec![f2.clone(), f1.clone()];
        assert_eq!(
            select_order(&v, &cands(&[&f2, &f1], &[-9.0, -1.0]), true, 100.0),
            f1
        );
        let f7 = fit(1, vec![4.9], vec![1.0], 0.0, 1e-3); // pole 4.9 < 5
        let f8 = fit(1, vec![5.1], vec![1.0], 0.0, 1e-3); // pole 5.1 > 5
        assert_eq!(pick(&[&f8, &f7], &[-9.0, -1.0], true), f7);
        // theta enters the bound only below the period: theta + period = 10.5 > 10 = period
        let f9 = fit(1, vec![4.9], vec![1.0], 0.5, 1e-3);
        assert_eq!(pick(&[&f8, &f9], &[-9.0, -1.0], true), f9);
        // all spurious: the first
        assert_eq!(pick(&[&f3, &f8], &[0.0, -1.0], true), f3);
    }

    fn figures(integrating: bool) -> RelayFigures {
        RelayFigures {
            amplitude: 1.0,
            period: 5.0,
            ultimate_frequency: 1.2566,
            ultimate_gain: 1.27,
            static_gain: None,
            integrating,
            relay_amplitude: 1.0,
            relay_bias: 0.0,
            cycles: 7,
            point_phase_deg: -180.0,
            ultimate_gain_corrected: 1.27,
        }
    }

    #[test]
    fn integrating_refit_when_a0_is_negligible_or_the_relay_says_so() {
        // y' = 0.6 u(t - 0.7): the refit with a_0 = 0 gives 0.6/s
        let sw = relay_switches(2.513, 16, 1.0, -1.0);
        let x = record(0.005, 8001, &sw, |t| integrator(0.6, 0.7, &sw, t));
        let t = tr(0);
        let chosen = fit(1, vec![2e-4], vec![0.61], 0.69, 1e-6);
        for delay in [None, Some(0.7)] {
            let f = refit_integrating(
                &x,
                &settings(delay, false),
                &t,
                &figures(false),
                3.0,
                chosen.clone(),
            );
            assert_eq!(f.a, vec![0.0]);
            assert!(
                (f.b[0] - 0.6).abs() < 1e-5 && (f.theta - 0.7).abs() < 1e-4,
                "{f:?}"
            );
        }
        // a_0 not negligible (1e-3 of max(1, |a_1|, ..)): kept, unless the relay says integrating
        let big = fit(1, vec![2e-3], vec![0.61], 0.69, 1e-6);
        assert_eq!(
            refit_integrating(
                &x,
                &settings(None, false),
                &t,
                &figures(false),
                3.0,
                big.clone()
            ),
            big
        );
        let f = refit_integrating(
            &x,
            &settings(None, false),
            &t,
            &figures(true),
            3.0,
            big.clone(),
        );
        assert_eq!(f.a, vec![0.0]);
        // 2e-3 is below 1e-3 |a_1| for a_1 = 3 (n = 2, fixed delay)
        let two = fit(2, vec![2e-3, 3.0], vec![0.61], 0.7, 1e-6);
        let f = refit_integrating(
            &x,
            &settings(Some(0.7), false),
            &t,
            &figures(false),
            3.0,
            two.clone(),
        );
        assert_eq!(f.a[0], 0.0);
        assert_eq!(f.a.len(), 2);
        // an integrator test is not refit
        let mut s = settings(None, false);
        s.integrator = true;
        assert_eq!(
            refit_integrating(&x, &s, &t, &figures(true), 3.0, chosen.clone()),
            chosen
        );
    }
}
