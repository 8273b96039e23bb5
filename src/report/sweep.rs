//! Charts over a sweep, from the typed results only: with one sweep axis, Kc, Ti, Td, load IAE
//! and Ms against it (one line per rule or method, a marker at each sweep point, a logarithmic
//! axis for a `logspace` axis); the trade-off chart (load IAE against Ms, one marker per method
//! and case, joined along a one-axis sweep); with two axes, heat maps of Kc, load IAE and Ms per
//! method and the best-method map (the lowest load IAE with Ms within the bound).

use super::charts::{write_heat_map, write_multiples, HeatMap, LineChart, Multiples, Panel};
use super::{chart, ReportError};
use crate::eval::{CaseResult, Row};
use crate::studio::problem::Problem;
use std::path::Path;

type Metric = (&'static str, &'static str, fn(&Row) -> Option<f64>);
/// A heat-map metric: file tag, name, colour-bar title with the unit, value.
type HeatMetric = (
    &'static str,
    &'static str,
    &'static str,
    fn(&Row) -> Option<f64>,
);

/// The swept metrics: file tag, label with unit, value.
fn metrics() -> [Metric; 5] {
    [
        ("kc", "Kc (ideal form)", |r| r.kc),
        ("ti", "Ti (s)", |r| r.ti),
        ("td", "Td (s)", |r| r.td),
        ("iae-load", "IAE of a unit load step", |r| r.iae_load),
        ("ms", "Ms", |r| r.ms),
    ]
}

/// Rules and methods with a controller, in order of first appearance.
fn methods(results: &[CaseResult]) -> Vec<String> {
    let mut labels: Vec<String> = Vec::new();
    for r in results {
        for row in r.rows.iter().filter(|x| x.controller_spec.is_some()) {
            if !labels.contains(&row.label) {
                labels.push(row.label.clone());
            }
        }
    }
    labels
}

/// A logarithmic y axis for positive values that span more than a factor of 20.
fn spans_decades(series: &[(String, Vec<(f64, f64)>)]) -> bool {
    let ys = series.iter().flat_map(|s| s.1.iter().map(|p| p.1));
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
        (a.min(y), b.max(y))
    });
    lo > 0.0 && hi / lo > 20.0
}

fn param(r: &CaseResult, axis: &str) -> Option<f64> {
    r.params.iter().find(|(k, _)| k == axis).map(|p| p.1)
}

fn ok_row<'a>(r: &'a CaseResult, label: &str) -> Option<&'a Row> {
    r.rows.iter().find(|x| x.label == label && !x.failed())
}

/// A file-name fragment for a method label: `optimal-pid[ms<=1.4]` -> `optimal-pid-ms-1-4`.
pub fn slug(label: &str) -> String {
    let mut s = String::new();
    for c in label.chars() {
        if c.is_ascii_alphanumeric() {
            s.push(c.to_ascii_lowercase());
        } else if !s.ends_with('-') {
            s.push('-');
        }
    }
    s.trim_matches('-').to_string()
}

/// The Ms bound of the best-method map: `[report] ms_bound`.
pub fn ms_bound(p: &Problem) -> f64 {
    p.report.ms_bound
}

/// All sweep charts of the problem.
pub fn sweep_charts(
    dir: &Path,
    p: &Problem,
    results: &[CaseResult],
) -> Result<Vec<String>, ReportError> {
    let mut names = Vec::new();
    let labels = methods(results);
    if labels.is_empty() || p.axes.is_empty() {
        return Ok(names);
    }
    if p.axes.len() == 1 {
        names.extend(line_charts(dir, p, results, &labels)?);
    }
    names.extend(tradeoff(dir, p, results, &labels)?);
    if p.axes.len() == 2 {
        names.extend(heat_maps(dir, p, results, &labels)?);
    }
    Ok(names)
}

fn line_charts(
    dir: &Path,
    p: &Problem,
    results: &[CaseResult],
    labels: &[String],
) -> Result<Vec<String>, ReportError> {
    let axis = &p.axes[0];
    let xs: Vec<f64> = results.iter().filter_map(|r| param(r, axis)).collect();
    let (lo, hi) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    // a logspace axis, or one that spans decades
    let log_x = lo > 0.0 && (p.log_axes.contains(axis) || hi / lo > 20.0);
    let mut names = Vec::new();
    for (tag, ylab, f) in metrics() {
        let series: Vec<(String, Vec<(f64, f64)>)> = labels
            .iter()
            .map(|l| {
                let pts = results
                    .iter()
                    .filter_map(|r| Some((param(r, axis)?, f(ok_row(r, l)?)?)))
                    .collect();
                (l.clone(), pts)
            })
            .collect();
        let log_y = spans_decades(&series);
        let name = format!("sweep-{tag}");
        let title = format!("{ylab} against {axis}");
        chart(
            &dir.join(&name),
            &LineChart {
                title: &title,
                x_label: axis,
                y_label: ylab,
                series,
                log_x,
                log_y,
                markers: true,
                ..Default::default()
            },
        )?;
        names.push(name);
    }
    Ok(names)
}

/// `tradeoff`: load IAE against Ms, a marker per method and case, joined along a one-axis sweep.
fn tradeoff(
    dir: &Path,
    p: &Problem,
    results: &[CaseResult],
    labels: &[String],
) -> Result<Vec<String>, ReportError> {
    let series: Vec<(String, Vec<(f64, f64)>)> = labels
        .iter()
        .map(|l| {
            let pts = results
                .iter()
                .filter_map(|r| {
                    let row = ok_row(r, l)?;
                    Some((row.ms?, row.iae_load?))
                })
                .collect();
            (l.clone(), pts)
        })
        .collect();
    if series.iter().all(|s| s.1.is_empty()) {
        return Ok(vec![]);
    }
    let name = "tradeoff".to_string();
    let title = if p.axes.len() == 1 {
        format!(
            "Load IAE against Ms, along the sweep of {} (performance-robustness trade-off)",
            p.axes[0]
        )
    } else {
        "Load IAE against Ms, one marker per case (performance-robustness trade-off)".into()
    };
    chart(
        &dir.join(&name),
        &LineChart {
            title: &title,
            x_label: "Ms (maximum sensitivity)",
            y_label: "IAE of a unit load step",
            log_y: spans_decades(&series),
            series,
            markers: true,
            points_only: p.axes.len() != 1,
            ..Default::default()
        },
    )?;
    Ok(vec![name])
}

/// The sorted distinct values of an axis.
fn grid(results: &[CaseResult], axis: &str) -> Vec<f64> {
    let mut v: Vec<f64> = results.iter().filter_map(|r| param(r, axis)).collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// `z[j][i]` of `f` at the grid points (the first case at each point).
fn surface(
    results: &[CaseResult],
    axes: (&str, &str),
    (x, y): (&[f64], &[f64]),
    f: impl Fn(&CaseResult) -> Option<f64>,
) -> Vec<Vec<Option<f64>>> {
    let mut z = vec![vec![None; x.len()]; y.len()];
    for r in results {
        let (Some(a), Some(b)) = (param(r, axes.0), param(r, axes.1)) else {
            continue;
        };
        let i = x.iter().position(|v| *v == a);
        let j = y.iter().position(|v| *v == b);
        if let (Some(i), Some(j)) = (i, j) {
            if z[j][i].is_none() {
                z[j][i] = f(r);
            }
        }
    }
    z
}

fn heat_maps(
    dir: &Path,
    p: &Problem,
    results: &[CaseResult],
    labels: &[String],
) -> Result<Vec<String>, ReportError> {
    let (ax, ay) = (p.axes[0].as_str(), p.axes[1].as_str());
    let (x, y) = (grid(results, ax), grid(results, ay));
    let mut names = Vec::new();
    // tag, name, colour-bar title with the unit (u the plant input, y the output)
    let maps: [HeatMetric; 3] = [
        ("kc", "Kc (ideal form)", "Kc (u/y)", |r| r.kc),
        (
            "iae-load",
            "IAE of a unit load step",
            "IAE load (y s)",
            |r| r.iae_load,
        ),
        ("ms", "Ms", "Ms (-)", |r| r.ms),
    ];
    let base = HeatMap {
        x_label: ax,
        y_label: ay,
        x: x.clone(),
        y: y.clone(),
        ..Default::default()
    };
    let mut used = Vec::new();
    for l in labels {
        let mut s = slug(l);
        while used.contains(&s) {
            s.push('x');
        }
        used.push(s.clone());
        for (tag, what, unit, f) in maps {
            let z = surface(results, (ax, ay), (&x, &y), |r| f(ok_row(r, l)?));
            let name = format!("heat-{tag}-{s}");
            let title = format!("{what} of {l} over {ax} and {ay}");
            heat(
                &dir.join(&name),
                &HeatMap {
                    title: &title,
                    z,
                    unit,
                    ..base.clone()
                },
            )?;
            names.push(name);
        }
    }
    let bound = ms_bound(p);
    let z = surface(results, (ax, ay), (&x, &y), |r| {
        labels
            .iter()
            .enumerate()
            .filter_map(|(k, l)| {
                let row = ok_row(r, l)?;
                (row.ms? <= bound).then_some((k, row.iae_load?))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(k, _)| k as f64)
    });
    let name = "best-method".to_string();
    let title = format!("Lowest load IAE with Ms <= {bound}, over {ax} and {ay}");
    let missing = format!("none with Ms <= {bound}");
    heat(
        &dir.join(&name),
        &HeatMap {
            title: &title,
            z,
            categories: labels.to_vec(),
            missing: &missing,
            ..base
        },
    )?;
    names.push(name);
    Ok(names)
}

/// Cases per small-multiples page.
const PAGE: usize = 36;

/// The small-multiples panels: the cases with kept load responses, in order.
fn panels(results: &[CaseResult], labels: &[String]) -> Vec<Panel> {
    results
        .iter()
        .filter_map(|r| {
            let series: Vec<(usize, Vec<(f64, f64)>)> = labels
                .iter()
                .enumerate()
                .filter_map(|(k, l)| Some((k, ok_row(r, l)?.load_response.clone()?)))
                .collect();
            (!series.is_empty()).then(|| (r.id.clone(), series))
        })
        .collect()
}

/// The name of small-multiples page `k` (0-based).
fn page_name(k: usize) -> String {
    if k == 0 {
        "cases-load".to_string()
    } else {
        format!("cases-load-{}", k + 1)
    }
}

/// The small-multiples chart that shows each case: `(case id, chart name)`.
pub fn multiples_pages(results: &[CaseResult]) -> Vec<(String, String)> {
    panels(results, &methods(results))
        .into_iter()
        .enumerate()
        .map(|(i, (id, _))| (id, page_name(i / PAGE)))
        .collect()
}

/// `cases-load` (`cases-load-2`, ... past 36 cases): the load-step response of every case, one
/// panel per case, from the responses the studio kept.
pub fn small_multiples(dir: &Path, results: &[CaseResult]) -> Result<Vec<String>, ReportError> {
    let labels = methods(results);
    let panels = panels(results, &labels);
    let mut names = Vec::new();
    let pages = panels.len().div_ceil(PAGE);
    for (k, chunk) in panels.chunks(PAGE).enumerate() {
        let name = page_name(k);
        let title = if pages > 1 {
            format!("Unit load step responses, page {} of {pages}", k + 1)
        } else {
            "Unit load step responses".to_string()
        };
        let path = dir.join(&name);
        write_multiples(
            &path,
            &Multiples {
                title: &title,
                x_label: "time (s)",
                y_label: "y",
                labels: labels.clone(),
                panels: chunk.to_vec(),
            },
        )
        .map_err(|m| ReportError::Chart {
            path: path.display().to_string(),
            message: m,
        })?;
        names.push(name);
    }
    Ok(names)
}

fn heat(path: &Path, h: &HeatMap) -> Result<(), ReportError> {
    write_heat_map(path, h).map_err(|m| ReportError::Chart {
        path: path.display().to_string(),
        message: m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs_are_file_name_safe() {
        assert_eq!(slug("optimal-pid[ms<=1.4]"), "optimal-pid-ms-1-4");
        assert_eq!(slug("SIMC"), "simc");
    }
}
