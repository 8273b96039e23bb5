//! Identification-error studies (`[report] errors = { against = "noise", over = "seed" }`): the
//! relative parameter errors of the identify rows (K, the sum of lags T, the delay theta) of
//! every plant, grouped by the value of the `against` axis, with the mean and standard deviation
//! of |error| over the `over` axis (the seeds), one line per value of the remaining task-setting
//! axes (e.g. plain and bias-compensated least squares) and one for the describing-function
//! FOPDT (ATV). Statistics only: the per-seed rows stay in `cases.csv`.

use super::charts::{Area, LineChart};
use super::{chart, ReportError};
use crate::eval::{CaseResult, Row};
use crate::studio::problem::{ErrorChart, Problem};
use std::fmt::Write as _;
use std::path::Path;

/// The parameters of a study: tag, name, the model's error, the ATV model's error.
type Param = (
    &'static str,
    &'static str,
    fn(&Row) -> Option<f64>,
    fn(&Row) -> Option<f64>,
);

const PARAMS: [Param; 3] = [
    ("k", "K", |r| r.k_error, |r| r.atv_k_error),
    ("t", "T (sum of lags)", |r| r.t_error, |r| r.atv_t_error),
    ("theta", "theta", |r| r.theta_error, |r| r.atv_theta_error),
];

/// The mean and spread of |error| at one level.
#[derive(Clone, Debug, PartialEq)]
pub struct Stat {
    pub n: usize,
    pub mean: f64,
    /// Sample standard deviation (n - 1), 0 for one value.
    pub std: f64,
}

fn stat(v: &[f64]) -> Option<Stat> {
    if v.is_empty() {
        return None;
    }
    let n = v.len();
    let mean = v.iter().sum::<f64>() / n as f64;
    let std = if n > 1 {
        (v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    Some(Stat { n, mean, std })
}

/// One line of a study: a label and, per level of the `against` axis, the statistics of the
/// three parameters (and how many rows failed).
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    pub label: String,
    pub levels: Vec<(f64, [Option<Stat>; 3], usize)>,
}

/// The study of one plant.
#[derive(Clone, Debug, PartialEq)]
pub struct PlantStudy {
    pub plant_id: String,
    pub expression: String,
    pub lines: Vec<Line>,
}

fn setting_num(r: &CaseResult, name: &str) -> Option<f64> {
    r.settings
        .iter()
        .find(|(n, _)| n == name)
        .and_then(|(_, v)| v.as_f64())
}

/// The group label of a case: its values of the axes other than `against` and `over`.
fn group_of(r: &CaseResult, e: &ErrorChart) -> String {
    let g: Vec<String> = r
        .settings
        .iter()
        .filter(|(n, _)| *n != e.against && Some(n) != e.over.as_ref())
        .map(|(n, v)| match v.as_f64() {
            Some(_) => format!("{n} = {}", v.text()),
            None => v.text(),
        })
        .collect();
    if g.is_empty() {
        "identified".into()
    } else {
        g.join(", ")
    }
}

/// The statistics of every plant.
pub fn studies(e: &ErrorChart, results: &[CaseResult]) -> Vec<PlantStudy> {
    let mut plants: Vec<(String, String)> = Vec::new();
    for r in results {
        if !plants.iter().any(|p| p.0 == r.plant_id) {
            plants.push((r.plant_id.clone(), r.expression.clone()));
        }
    }
    let mut out = Vec::new();
    for (pid, expr) in plants {
        let cases: Vec<&CaseResult> = results.iter().filter(|r| r.plant_id == pid).collect();
        let mut levels: Vec<f64> = Vec::new();
        let mut groups: Vec<String> = Vec::new();
        for r in &cases {
            if let Some(x) = setting_num(r, &e.against) {
                if !levels.contains(&x) {
                    levels.push(x);
                }
            }
            let g = group_of(r, e);
            if !groups.contains(&g) {
                groups.push(g);
            }
        }
        levels.sort_by(f64::total_cmp);
        let line = |label: String, pick: &dyn Fn(&CaseResult) -> bool, atv: bool| Line {
            label,
            levels: levels
                .iter()
                .map(|&x| {
                    let rows: Vec<&Row> = cases
                        .iter()
                        .filter(|r| setting_num(r, &e.against) == Some(x) && pick(r))
                        .flat_map(|r| r.rows.iter().filter(|w| w.task == "identify"))
                        .collect();
                    let failed = rows.iter().filter(|w| w.status != "ok").count();
                    let st = PARAMS.map(|(_, _, f, g)| {
                        let v: Vec<f64> = rows
                            .iter()
                            .filter(|w| w.status == "ok")
                            .filter_map(|w| if atv { g(w) } else { f(w) })
                            .map(f64::abs)
                            .collect();
                        stat(&v)
                    });
                    (x, st, failed)
                })
                .collect(),
        };
        let mut lines: Vec<Line> = groups
            .iter()
            .map(|g| line(g.clone(), &|r: &CaseResult| group_of(r, e) == *g, false))
            .collect();
        // the ATV model comes from the relay figures alone: one line when every group has the
        // same ATV errors (the groups differ in the fit only), else one per group
        let atv: Vec<Line> = groups
            .iter()
            .map(|g| {
                line(
                    format!("ATV FOPDT ({g})"),
                    &|r: &CaseResult| group_of(r, e) == *g,
                    true,
                )
            })
            .collect();
        let same = atv.windows(2).all(|w| w[0].levels == w[1].levels);
        let has_atv = atv
            .iter()
            .any(|l| l.levels.iter().any(|lv| lv.1.iter().any(|s| s.is_some())));
        if has_atv {
            if same {
                let mut l = atv[0].clone();
                l.label = "ATV FOPDT (describing function)".into();
                lines.push(l);
            } else {
                lines.extend(atv);
            }
        }
        out.push(PlantStudy {
            plant_id: pid,
            expression: expr,
            lines,
        });
    }
    out
}

fn fmt(s: &Option<Stat>) -> String {
    match s {
        Some(s) => format!("{:.3e} ± {:.2e}", s.mean, s.std),
        None => "-".into(),
    }
}

/// The Markdown table of the study: per plant, level and line, mean ± std of |relative error|.
pub fn summary_table(e: &ErrorChart, st: &[PlantStudy]) -> String {
    let over = e
        .over
        .as_ref()
        .map_or(String::new(), |o| format!(" over the values of `{o}`"));
    let mut s = format!(
        "## Identification errors against `{}`\n\n|relative error| of the static gain K (velocity gain for integrating plants), the sum of lags T = a1/a0 and the delay theta: mean ± standard deviation{over}. The per-case rows are in `cases.csv` (signed errors `k_error`, `t_error`, `theta_error`).\n\n",
        e.against
    );
    s.push_str(&format!(
        "| plant | {} | estimator | n | K | T | theta |\n|---|---|---|---|---|---|---|\n",
        e.against
    ));
    for p in st {
        for (i, _) in p
            .lines
            .first()
            .map_or(&[][..], |l| &l.levels[..])
            .iter()
            .enumerate()
        {
            for l in &p.lines {
                let Some((x, stats, failed)) = l.levels.get(i) else {
                    continue;
                };
                let n = stats.iter().flatten().map(|s| s.n).max().unwrap_or(0);
                let n = if *failed > 0 {
                    format!("{n} ({failed} not identified)")
                } else {
                    n.to_string()
                };
                let _ = writeln!(
                    s,
                    "| {} `{}` | {} | {} | {} | {} | {} | {} |",
                    p.plant_id,
                    p.expression,
                    crate::controller::round_sig(*x),
                    l.label,
                    n,
                    fmt(&stats[0]),
                    fmt(&stats[1]),
                    fmt(&stats[2])
                );
            }
        }
    }
    s
}

/// The same table as HTML.
pub fn summary_html(e: &ErrorChart, st: &[PlantStudy]) -> String {
    let mut s = format!(
        "<h2>Identification errors against {}</h2><p>|relative error|, mean ± standard deviation{}; per-case rows in cases.csv.</p>\n<table><tr><th class=l>plant</th><th>{}</th><th class=l>estimator</th><th>n</th><th>K</th><th>T (sum of lags)</th><th>theta</th></tr>\n",
        super::html_escape(&e.against),
        e.over
            .as_ref()
            .map_or(String::new(), |o| format!(" over {}", super::html_escape(o))),
        super::html_escape(&e.against)
    );
    for p in st {
        for (i, _) in p
            .lines
            .first()
            .map_or(&[][..], |l| &l.levels[..])
            .iter()
            .enumerate()
        {
            for l in &p.lines {
                let Some((x, stats, failed)) = l.levels.get(i) else {
                    continue;
                };
                let n = stats.iter().flatten().map(|s| s.n).max().unwrap_or(0);
                let cls = if *failed > 0 { " class=failed" } else { "" };
                let _ = writeln!(
                    s,
                    "<tr{cls}><td class=l>{} <code>{}</code></td><td>{}</td><td class=l>{}</td><td>{n}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                    super::html_escape(&p.plant_id),
                    super::html_escape(&p.expression),
                    crate::controller::round_sig(*x),
                    super::html_escape(&l.label),
                    fmt(&stats[0]),
                    fmt(&stats[1]),
                    fmt(&stats[2])
                );
            }
        }
    }
    s.push_str("</table>\n");
    s
}

/// The charts: per plant and parameter, mean |relative error| against the level with a band of
/// ± one standard deviation (clipped at 0), one line per estimator.
pub fn error_charts(
    dir: &Path,
    p: &Problem,
    e: &ErrorChart,
    st: &[PlantStudy],
) -> Result<Vec<String>, ReportError> {
    let spread = e
        .over
        .as_ref()
        .map(|o| {
            let n = p
                .task_axes
                .iter()
                .find(|a| &a.name == o)
                .map_or(0, |a| a.values.len());
            format!(", mean ± std over {n} {o}s")
        })
        .unwrap_or_default();
    let mut names = Vec::new();
    for ps in st {
        for (k, (tag, pname, _, _)) in PARAMS.iter().enumerate() {
            let mut series = Vec::new();
            let mut areas = Vec::new();
            for l in &ps.lines {
                let pts: Vec<(f64, f64, f64)> = l
                    .levels
                    .iter()
                    .filter_map(|(x, stats, _)| {
                        stats[k]
                            .as_ref()
                            .map(|s| (*x, (s.mean - s.std).max(0.0), s.mean + s.std))
                    })
                    .collect();
                let means: Vec<(f64, f64)> = l
                    .levels
                    .iter()
                    .filter_map(|(x, stats, _)| stats[k].as_ref().map(|s| (*x, s.mean)))
                    .collect();
                if means.is_empty() {
                    continue;
                }
                areas.push(Area::band(series.len(), &pts));
                series.push((l.label.clone(), means));
            }
            if series.is_empty() {
                continue;
            }
            let name = format!("errors-{}-{tag}", ps.plant_id);
            let title = format!("|{pname} error|, {}{spread}", ps.expression);
            let ylab = format!("|relative error| of {pname}");
            chart(
                &dir.join(&name),
                &LineChart {
                    title: &title,
                    x_label: &e.against,
                    y_label: &ylab,
                    series,
                    points: vec![],
                    square: false,
                    areas,
                    ..Default::default()
                },
            )?;
            names.push(name);
        }
    }
    Ok(names)
}
