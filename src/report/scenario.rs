//! The scenario report: a table of scores per controller (`scenario.csv`, `scenario.json`,
//! `summary.md`, `index.html`), the traces (`traces.csv`: one row per controller and sample)
//! and overlaid response and input charts. It only writes what the runner computed.

use super::charts::LineChart;
use super::{chart, html_escape, num, write_atomic, ReportError};
use crate::studio::scenario::{ScenarioProblem, ScenarioResult};
use std::fmt::Write;
use std::path::Path;

/// 4 significant digits for tables people read (the CSV and JSON keep 12).
fn sig4(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() && v != 0.0 => {
            let e = v.abs().log10().floor() as i32;
            let d = (3 - e).clamp(0, 12) as usize;
            let s = format!("{v:.d$}");
            if s.contains('.') {
                s.trim_end_matches('0').trim_end_matches('.').to_string()
            } else {
                s
            }
        }
        Some(v) if v.is_finite() => "0".into(),
        _ => String::new(),
    }
}

fn settle_text(r: &ScenarioResult, f: fn(Option<f64>) -> String) -> String {
    r.settling_times
        .iter()
        .map(|(t0, s)| match s {
            Some(s) => format!("{}@{}", f(Some(*s)), f(Some(*t0))),
            None => format!("never@{}", f(Some(*t0))),
        })
        .collect::<Vec<_>>()
        .join(" ")
}

fn peak_text(r: &ScenarioResult, f: fn(Option<f64>) -> String) -> String {
    r.peak_deviations
        .iter()
        .map(|(t0, p)| format!("{}@{}", f(Some(*p)), f(Some(*t0))))
        .collect::<Vec<_>>()
        .join(" ")
}

const HEADER: [&str; 13] = [
    "controller",
    "status",
    "iae",
    "ise",
    "total_variation_u",
    "constraint_violations",
    "saturated_samples",
    "fallbacks",
    "settling_times",
    "peak_deviations",
    "qp_solves_fallbacks",
    "qp_mean_max_us",
    "reason",
];

fn cells(r: &ScenarioResult, f: fn(Option<f64>) -> String) -> [String; 13] {
    [
        r.label.clone(),
        r.status.clone(),
        f(r.iae),
        f(r.ise),
        f(r.total_variation_u),
        r.constraint_violations.to_string(),
        r.saturated_samples.to_string(),
        r.fallbacks.to_string(),
        settle_text(r, f),
        peak_text(r, f),
        r.qp.as_ref()
            .map_or(String::new(), |q| format!("{}/{}", q.solves, q.fallbacks)),
        r.qp.as_ref().map_or(String::new(), |q| {
            format!("{:.0}/{:.0}", q.mean_us(), q.max_us)
        }),
        r.reason.clone().unwrap_or_default(),
    ]
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `scenario.csv`: one row per controller.
pub fn scenario_csv(results: &[ScenarioResult]) -> String {
    // a sweep adds the case as the first column
    let swept = results.iter().any(|r| r.case.is_some());
    let mut s = if swept {
        "case,".to_string()
    } else {
        String::new()
    } + &HEADER.join(",")
        + "\n";
    for r in results {
        let mut row: Vec<String> = cells(r, num).iter().map(|c| csv_field(c)).collect();
        if swept {
            row.insert(0, csv_field(r.case.as_deref().unwrap_or("")));
        }
        s += &(row.join(",") + "\n");
    }
    s
}

/// `traces.csv`: `controller,t,r,y,u` per sample.
pub fn traces_csv(results: &[ScenarioResult]) -> String {
    let mut s = String::from("controller,t,r,y,u\n");
    for r in results {
        if let Some(tr) = &r.trace {
            let name = csv_field(&r.label);
            for k in 0..tr.t.len() {
                let _ = writeln!(
                    s,
                    "{name},{},{},{},{}",
                    num(Some(tr.t[k])),
                    num(Some(tr.r[k])),
                    num(Some(tr.y[k])),
                    num(Some(tr.u[k]))
                );
            }
        }
    }
    s
}

fn table_md(results: &[ScenarioResult]) -> String {
    let mut s = format!(
        "| {} |\n|{}\n",
        HEADER.join(" | "),
        "---|".repeat(HEADER.len())
    );
    for r in results {
        let c = cells(r, sig4).map(|x| x.replace('|', "\\|"));
        s += &format!("| {} |\n", c.join(" | "));
    }
    s
}

fn intro(p: &ScenarioProblem) -> String {
    let t = &p.task;
    let steps = |s: &[(f64, f64)]| {
        s.iter()
            .map(|(t, v)| format!("{v} at t = {t}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let limits = t
        .u_limits
        .map_or("none".to_string(), |(a, b)| format!("{a} <= u <= {b}"));
    format!(
        "Process `{}`, sample period {}, duration {}. Set point {} at the start, then {}; load \
         {}; measurement noise {}; input limits {}; operating range {}..{}; fixed designs at \
         output {}. Settling: into {} % of each set-point step (at least 3 noise deviations) until the next change \
         (`time@change`); peak deviation `max |r - y|` after each load change.",
        p.process_label,
        t.ts,
        t.duration,
        t.setpoint.initial,
        steps(&t.setpoint.steps),
        if t.load.steps.is_empty() {
            "none".into()
        } else {
            steps(&t.load.steps)
        },
        t.noise,
        limits,
        t.range.0,
        t.range.1,
        t.design_at,
        100.0 * t.settle_band
    )
}

const DERIVATION_HEADER: [&str; 11] = [
    "controller",
    "relay (dev.)",
    "period",
    "DC ratio",
    "square element",
    "identified model",
    "linearisation",
    "predicted period error",
    "designed PID",
    "GM lo / hi",
    "J (design)",
];

/// The identified controllers: experiment, model against the exact linearisation, design.
fn derivation_cells(results: &[ScenarioResult]) -> Vec<[String; 11]> {
    results
        .iter()
        .filter_map(|r| {
            let d = r.derivation.as_ref()?;
            Some([
                r.label.clone(),
                format!(
                    "{} / {} at y = {}",
                    sig4(Some(d.relay_high)),
                    sig4(Some(d.relay_low)),
                    sig4(Some(d.y_e))
                ),
                sig4(Some(d.relay_period)),
                sig4(d.dc_ratio),
                match (d.square_kq, d.square_dc_gain, d.square_frequency) {
                    (None, ..) => String::new(),
                    (Some(k), Some(g), _) => {
                        format!("kq = {}: static, y/u = {}", sig4(Some(k)), sig4(Some(g)))
                    }
                    (Some(k), None, Some(w)) => {
                        format!("kq = {}: cycle at w = {}", sig4(Some(k)), sig4(Some(w)))
                    }
                    (Some(k), None, None) => {
                        format!("kq = {}: neither static nor a cycle", sig4(Some(k)))
                    }
                },
                d.identified.clone(),
                d.linearisation.clone(),
                d.predicted_period_error
                    .map_or(String::new(), |e| format!("{:.2e}", e)),
                d.controller_spec.clone(),
                format!(
                    "{} / {}",
                    sig4(d.gain_margin_lower),
                    sig4(d.gain_margin_upper)
                ),
                sig4(d.design_objective),
            ])
        })
        .collect()
}

fn derivation_md(results: &[ScenarioResult]) -> String {
    let rows = derivation_cells(results);
    if rows.is_empty() {
        return String::new();
    }
    let mut s = format!(
        "\n\n## Identified controllers\n\nA biased relay on the process at the design point (deviation levels; the square element's static point y/u gives a second G(0)), the model identified from the record against the exact linearisation there, the period the model predicts under the same relay, and the weighted-ISE PID with the maximum-gain-margin Kc designed on the model (METHODS 13).\n\n| {} |\n|{}\n",
        DERIVATION_HEADER.join(" | "),
        "---|".repeat(DERIVATION_HEADER.len())
    );
    for r in rows {
        s += &format!("| {} |\n", r.map(|c| c.replace('|', "\\|")).join(" | "));
    }
    s
}

/// `summary.md`.
pub fn summary_md(p: &ScenarioProblem, results: &[ScenarioResult]) -> String {
    format!(
        "# {}\n\n{}\n\n{}\n\n{}{}",
        p.name,
        p.description,
        intro(p),
        table_md(results),
        derivation_md(results)
    )
}

fn index_html(p: &ScenarioProblem, results: &[ScenarioResult], charts: &[String]) -> String {
    let mut rows = String::new();
    for r in results {
        let cls = if r.status == "ok" {
            ""
        } else {
            " class=\"failed\""
        };
        let tds: String = cells(r, sig4)
            .iter()
            .map(|c| format!("<td>{}</td>", html_escape(c)))
            .collect();
        rows += &format!("<tr{cls}>{tds}</tr>\n");
    }
    let head: String = HEADER.iter().map(|h| format!("<th>{h}</th>")).collect();
    let deriv = derivation_cells(results);
    let deriv = if deriv.is_empty() {
        String::new()
    } else {
        let h: String = DERIVATION_HEADER
            .iter()
            .map(|h| format!("<th>{h}</th>"))
            .collect();
        let rows: String = deriv
            .iter()
            .map(|r| {
                let tds: String = r
                    .iter()
                    .map(|c| format!("<td>{}</td>", html_escape(c)))
                    .collect();
                format!("<tr>{tds}</tr>\n")
            })
            .collect();
        format!("<h2>Identified controllers</h2><p>A biased relay on the process at the design point, the model identified from the record against the exact linearisation, and the weighted-ISE PID with the maximum-gain-margin Kc designed on the model (METHODS 13).</p><table><tr>{h}</tr>\n{rows}</table>\n")
    };
    let imgs: String = charts
        .iter()
        .map(|c| format!("<figure><img src=\"charts/{c}.svg\" alt=\"{c}\"><figcaption>{c}</figcaption></figure>\n"))
        .collect();
    format!(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>{name}</title><style>\
         body{{font-family:sans-serif;margin:2em;max-width:1250px}}table{{border-collapse:collapse}}\
         td,th{{border:1px solid #ccc;padding:3px 6px;font-size:13px;vertical-align:top}}\
         td:last-child{{min-width:28em}}tr.failed{{background:#fde2e2}}\
         img{{max-width:900px}}</style></head><body><h1>{name}</h1><p>{desc}</p><p>{intro}</p>\
         <table><tr>{head}</tr>\n{rows}</table>\n{deriv}{imgs}</body></html>\n",
        name = html_escape(&p.name),
        desc = html_escape(&p.description),
        intro = html_escape(&intro(p)),
    )
}

fn series(
    results: &[ScenarioResult],
    pick: fn(&crate::studio::scenario::Trace, usize) -> f64,
) -> Vec<(String, Vec<(f64, f64)>)> {
    results
        .iter()
        .filter(|r| r.status == "ok" || r.status == "offset")
        .filter_map(|r| {
            let tr = r.trace.as_ref()?;
            Some((
                r.label.clone(),
                (0..tr.t.len()).map(|k| (tr.t[k], pick(tr, k))).collect(),
            ))
        })
        .collect()
}

/// Write the whole scenario report into `dir`.
pub fn write_scenario_report(
    dir: &Path,
    p: &ScenarioProblem,
    results: &[ScenarioResult],
) -> Result<(), ReportError> {
    write_atomic(&dir.join("scenario.csv"), scenario_csv(results).as_bytes())?;
    write_atomic(&dir.join("traces.csv"), traces_csv(results).as_bytes())?;
    let json = serde_json::to_string_pretty(results).unwrap_or_default();
    write_atomic(&dir.join("scenario.json"), json.as_bytes())?;
    write_atomic(&dir.join("summary.md"), summary_md(p, results).as_bytes())?;
    let mut charts = Vec::new();
    if p.charts && results.iter().any(|r| r.trace.is_some()) {
        let cdir = dir.join("charts");
        let mut ys = series(results, |tr, k| tr.y[k]);
        if let Some(tr) = results.iter().find_map(|r| r.trace.as_ref()) {
            ys.push((
                "set point".into(),
                (0..tr.t.len()).map(|k| (tr.t[k], tr.r[k])).collect(),
            ));
        }
        let charts_spec = [
            ("response", "output y", ys),
            ("input", "input u", series(results, |tr, k| tr.u[k])),
        ];
        for (stem, label, s) in charts_spec {
            let title = format!("{}: {label}", p.name);
            chart(
                &cdir.join(stem),
                &LineChart {
                    title: &title,
                    x_label: "t",
                    y_label: label,
                    series: s,
                    points: vec![],
                    square: false,
                    areas: vec![],
                    ..Default::default()
                },
            )?;
            charts.push(stem.to_string());
        }
        identification_charts(&cdir, p, results, &mut charts)?;
    }
    write_atomic(
        &dir.join("index.html"),
        index_html(p, results, &charts).as_bytes(),
    )?;
    Ok(())
}

/// The relay records behind identified controllers, and the identified models' Nyquist curves
/// against the exact linearisation.
fn identification_charts(
    cdir: &Path,
    p: &ScenarioProblem,
    results: &[ScenarioResult],
    charts: &mut Vec<String>,
) -> Result<(), ReportError> {
    let derived: Vec<(&str, &crate::studio::scenario::Derivation)> = results
        .iter()
        .filter_map(|r| Some((r.label.as_str(), r.derivation.as_ref()?)))
        .collect();
    if derived.is_empty() {
        return Ok(());
    }
    let records: Vec<(String, Vec<(f64, f64)>)> = derived
        .iter()
        .filter_map(|(l, d)| {
            let r = d.record.as_ref()?;
            Some((
                format!("y - y_e, {l}"),
                r.t.iter().copied().zip(r.y.iter().copied()).collect(),
            ))
        })
        .chain(derived.iter().filter_map(|(l, d)| {
            let r = d.square_record.as_ref()?;
            Some((
                format!("y - y_e, square element, {l}"),
                r.t.iter().copied().zip(r.y.iter().copied()).collect(),
            ))
        }))
        .collect();
    let title = format!(
        "{}: relay and square-element experiments on the process",
        p.name
    );
    chart(
        &cdir.join("identification-record"),
        &LineChart {
            title: &title,
            x_label: "t",
            y_label: "y - y_e",
            series: records,
            ..Default::default()
        },
    )?;
    charts.push("identification-record".into());
    let ws: Vec<f64> = (0..=400)
        .map(|i| 10f64.powf(-2.0 + 3.5 * i as f64 / 400.0))
        .collect();
    let curve = |g: &crate::model::Plant| -> Vec<(f64, f64)> {
        ws.iter()
            .map(|&w| {
                let z = g.eval(num_complex::Complex64::new(0.0, w));
                (z.re, z.im)
            })
            .collect()
    };
    let mut series = Vec::new();
    if let Some((_, lin)) = derived[0].1.models.as_ref() {
        series.push(("exact linearisation".to_string(), curve(lin)));
    }
    for (l, d) in &derived {
        if let Some((g, _)) = d.models.as_ref() {
            series.push((format!("identified, {l}"), curve(g)));
        }
    }
    let title = format!(
        "{}: Nyquist, identified against linearised (w = 0.01..30)",
        p.name
    );
    chart(
        &cdir.join("identification-nyquist"),
        &LineChart {
            title: &title,
            x_label: "Re G(jw)",
            y_label: "Im G(jw)",
            series,
            square: true,
            ..Default::default()
        },
    )?;
    charts.push("identification-nyquist".into());
    Ok(())
}
