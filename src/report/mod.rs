//! Report sinks over one stream of case results: `cases.csv`, `cases.json`, `summary.md`,
//! `index.html` and `charts/` (step responses, Nyquist with the -1 point and the Ms circle, Bode
//! magnitude per case; sweep charts of Kc, Ti, Td, IAE and Ms against the sweep axis, one line
//! per rule or method). Every file is written to a temporary name and renamed, so an interrupted
//! run never leaves a half-written file. Charts never recompute metrics.

pub mod charts;
mod html;
pub mod latex;
pub mod scenario;
pub mod stream;
pub mod study;
pub mod sweep;
pub mod table;

pub(crate) use html::html_escape;
pub use html::index_html;

use crate::eval::curves::CaseCurves;
use crate::eval::task::SettingValue;
use crate::eval::{CaseResult, Row};
use crate::studio::problem::{Problem, TableLayout};
use charts::{write_line_chart, LineChart};
use std::fmt::Write as _;
use std::path::Path;

/// Errors of writing a report.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    #[error(transparent)]
    Write(#[from] crate::files::WriteError),
    #[error("cannot make {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("chart {path}: {message}")]
    Chart { path: String, message: String },
}

pub use crate::files::write_atomic;

pub(crate) fn num(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{}", crate::controller::round_sig(v)),
        _ => String::new(),
    }
}

fn short(x: Option<f64>) -> String {
    match x {
        Some(v) if v.is_finite() => {
            let a = v.abs();
            if a != 0.0 && !(1e-3..1e5).contains(&a) {
                format!("{v:.3e}")
            } else {
                format!("{:.4}", v)
            }
        }
        _ => "-".into(),
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Names of the parameter columns, in order of first appearance.
fn param_names(results: &[CaseResult]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for r in results {
        for (n, _) in &r.params {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
    }
    names
}

/// The numeric columns of `cases.csv`, in order, with the row field each one holds.
#[allow(clippy::type_complexity)]
pub(crate) const METRIC_COLUMNS: [(&str, fn(&Row) -> Option<f64>); 45] = [
    ("kc", |r| r.kc),
    ("ti", |r| r.ti),
    ("td", |r| r.td),
    ("n", |r| r.n),
    ("b", |r| r.b),
    ("c", |r| r.c),
    ("gm_upper", |r| r.gm_upper),
    ("gm_lower", |r| r.gm_lower),
    ("pm_deg", |r| r.pm_deg),
    ("dm", |r| r.dm),
    ("ms", |r| r.ms),
    ("mt", |r| r.mt),
    ("rho", |r| r.rho),
    ("iae_load", |r| r.iae_load),
    ("ise_load", |r| r.ise_load),
    ("itae_load", |r| r.itae_load),
    ("iae_setpoint", |r| r.iae_setpoint),
    ("ise_setpoint", |r| r.ise_setpoint),
    ("overshoot", |r| r.overshoot),
    ("settling_time_setpoint", |r| r.settling_time_setpoint),
    ("objective", |r| r.objective),
    ("ultimate_gain", |r| r.ultimate_gain),
    ("ultimate_frequency", |r| r.ultimate_frequency),
    ("kp_min", |r| r.kp_min),
    ("kp_max", |r| r.kp_max),
    ("fit_loss", |r| r.fit_loss),
    ("relay_period", |r| r.relay_period),
    ("relay_amplitude", |r| r.relay_amplitude),
    ("relay_ultimate_gain", |r| r.relay_ultimate_gain),
    ("relay_static_gain", |r| r.relay_static_gain),
    ("freq_error", |r| r.freq_error),
    ("atv_freq_error", |r| r.atv_freq_error),
    ("k_error", |r| r.k_error),
    ("t_error", |r| r.t_error),
    ("theta_error", |r| r.theta_error),
    ("atv_k_error", |r| r.atv_k_error),
    ("atv_t_error", |r| r.atv_t_error),
    ("atv_theta_error", |r| r.atv_theta_error),
    ("cycle_amplitude_error", |r| r.cycle_amplitude_error),
    ("cycle_period_error", |r| r.cycle_period_error),
    ("residual_nrms", |r| r.residual_nrms),
    ("residual_held_out", |r| r.residual_held_out),
    ("support_low", |r| r.support_low),
    ("support_high", |r| r.support_high),
    ("band_relative", |r| r.band_relative),
];

/// The columns of `cases.csv` that vary with the problem: the sweep parameters and the task
/// settings, in order of first appearance over the cases.
pub(crate) struct CsvColumns {
    params: Vec<String>,
    settings: Vec<String>,
}

impl CsvColumns {
    /// The columns of cases with these parameters and settings (in case order).
    pub(crate) fn of<'a>(
        cases: impl Iterator<Item = (&'a [(String, f64)], &'a [(String, SettingValue)])>,
    ) -> CsvColumns {
        let mut c = CsvColumns {
            params: Vec::new(),
            settings: Vec::new(),
        };
        for (params, settings) in cases {
            for (n, _) in params {
                if !c.params.contains(n) {
                    c.params.push(n.clone());
                }
            }
            for (n, _) in settings {
                if !c.settings.contains(n) {
                    c.settings.push(n.clone());
                }
            }
        }
        c
    }

    /// The header line.
    pub(crate) fn header(&self) -> String {
        let mut out = String::from("case_id,expression");
        for n in self.params.iter().chain(&self.settings) {
            out.push(',');
            out.push_str(&csv_field(n));
        }
        out.push_str(
            ",task,label,status,failed,reason,controller_spec,model,atv_model,stable,constraints_ok",
        );
        for (m, _) in METRIC_COLUMNS {
            out.push(',');
            out.push_str(m);
        }
        out.push_str(",cycle_ok,validation_note");
        out.push('\n');
        out
    }

    /// The lines of one case, appended to `out`.
    pub(crate) fn rows(&self, r: &CaseResult, out: &mut String) {
        for row in &r.rows {
            let _ = write!(out, "{},{}", csv_field(&r.id), csv_field(&r.expression));
            for n in &self.params {
                let v = r.params.iter().find(|(k, _)| k == n).map(|(_, v)| *v);
                let _ = write!(out, ",{}", num(v));
            }
            for n in &self.settings {
                let v = r
                    .settings
                    .iter()
                    .find(|(k, _)| k == n)
                    .map(|(_, v)| v.text());
                let _ = write!(out, ",{}", csv_field(&v.unwrap_or_default()));
            }
            let b = |x: Option<bool>| x.map_or(String::new(), |v| v.to_string());
            let _ = write!(
                out,
                ",{},{},{},{},{},{},{},{},{},{}",
                csv_field(&row.task),
                csv_field(&row.label),
                row.status,
                row.failed(),
                csv_field(row.reason.as_deref().unwrap_or("")),
                csv_field(row.controller_spec.as_deref().unwrap_or("")),
                csv_field(row.model.as_deref().unwrap_or("")),
                csv_field(row.atv_model.as_deref().unwrap_or("")),
                b(row.stable),
                b(row.constraints_ok)
            );
            for (_, field) in METRIC_COLUMNS {
                let _ = write!(out, ",{}", num(field(row)));
            }
            let _ = write!(
                out,
                ",{},{}",
                b(row.cycle_ok),
                csv_field(row.validation_note.as_deref().unwrap_or(""))
            );
            out.push('\n');
        }
    }
}

/// `cases.csv`: one row per case and controller.
pub fn cases_csv(results: &[CaseResult]) -> String {
    let cols = CsvColumns::of(
        results
            .iter()
            .map(|r| (r.params.as_slice(), r.settings.as_slice())),
    );
    let mut out = cols.header();
    for r in results {
        cols.rows(r, &mut out);
    }
    out
}

/// One case of `cases.json` (a pretty-printed array): the case's pretty JSON indented by two
/// spaces, as `serde_json::to_string_pretty` prints an array element.
pub(crate) fn json_element(r: &CaseResult) -> String {
    let text = serde_json::to_string_pretty(r).unwrap_or_default();
    let mut out = String::with_capacity(text.len() + text.len() / 16);
    for (k, line) in text.lines().enumerate() {
        if k > 0 {
            out.push('\n');
        }
        out.push_str("  ");
        out.push_str(line);
    }
    out
}

/// A row of a controller on the case (tuned, designed, analysed or simulated; a failed one
/// without a controller too), not the plant's own analysis and not an identification.
fn is_controller_row(r: &Row) -> bool {
    !is_plant_row(r) && r.task != "identify" && (r.controller_spec.is_some() || r.status != "ok")
}

/// The analysis of the plant alone (an analyze task's first row).
fn is_plant_row(r: &Row) -> bool {
    r.task == "analyze" && r.label == "plant"
}

fn has_plant_rows(results: &[CaseResult]) -> bool {
    results.iter().flat_map(|r| &r.rows).any(is_plant_row)
}

fn has_controller_rows(results: &[CaseResult]) -> bool {
    results.iter().flat_map(|r| &r.rows).any(is_controller_row)
}

/// The columns of the plant-analysis table (summary and HTML page).
const PLANT_HEADER: [&str; 7] = [
    "case",
    "plant",
    "status",
    "Ku",
    "wu (rad/s)",
    "Pu (s)",
    "P-stabilising k",
];

/// The plant-analysis row's cells: the ultimate point and the stabilising proportional gains.
fn plant_cells(r: &CaseResult, row: &Row) -> [String; 7] {
    let period = row
        .ultimate_frequency
        .filter(|w| *w > 0.0)
        .map(|w| 2.0 * std::f64::consts::PI / w);
    let interval = match (row.kp_min, row.kp_max) {
        (Some(lo), Some(hi)) if hi.is_infinite() => format!("({}, inf)", short(Some(lo))),
        (Some(lo), Some(hi)) => format!("({}, {})", short(Some(lo)), short(Some(hi))),
        _ => "none".into(),
    };
    let status = match &row.reason {
        Some(why) if row.status != "ok" => format!("{}: {why}", row.status),
        _ => row.status.clone(),
    };
    [
        r.id.clone(),
        format!("`{}`", r.expression),
        status,
        short(row.ultimate_gain),
        short(row.ultimate_frequency),
        short(period),
        interval,
    ]
}

fn plant_md(results: &[CaseResult]) -> String {
    let mut s = String::from("## Plant analysis\n\nThe ultimate point (the first -180 deg crossing: Ku, wu, Pu = 2 pi/wu) and the interval of proportional gains k that stabilise the plant.\n\n");
    let _ = writeln!(s, "| {} |", PLANT_HEADER.join(" | "));
    let _ = writeln!(s, "|{}", "---|".repeat(PLANT_HEADER.len()));
    for r in results {
        for row in r.rows.iter().filter(|x| is_plant_row(x)) {
            let _ = writeln!(s, "| {} |", plant_cells(r, row).join(" | "));
        }
    }
    s.push('\n');
    s
}

/// `summary.md`: the tuning table.
pub fn summary_md(p: &Problem, results: &[CaseResult]) -> String {
    let failed: usize = results
        .iter()
        .flat_map(|r| &r.rows)
        .filter(|r| r.failed())
        .count();
    let rows = results.iter().map(|r| r.rows.len()).sum::<usize>();
    let mut s = summary_title(p, results.len(), rows, failed);
    s.push_str(&summary_body(p, results));
    s
}

/// The title of `summary.md` with the counts.
pub(crate) fn summary_title(p: &Problem, cases: usize, rows: usize, failed: usize) -> String {
    let mut s = format!("# {}\n\n", p.name);
    if !p.description.is_empty() {
        let _ = writeln!(s, "{}\n", p.description);
    }
    let _ = writeln!(
        s,
        "{cases} cases, {rows} rows, {failed} failed or broke a constraint (marked **FAILED**).\n"
    );
    s
}

/// The tables of `summary.md` for `results`.
pub(crate) fn summary_body(p: &Problem, results: &[CaseResult]) -> String {
    let mut s = String::new();
    if has_plant_rows(results) {
        s.push_str(&plant_md(results));
    }
    if has_controller_rows(results) {
        s.push_str("## Tuning table\n\nIdeal-form PID parameters; margins of the loop; IAE of unit load (plant input) and set-point steps.\n\n");
        s.push_str("| case | plant | controller | status | Kc | Ti | Td | GM | GM low | PM deg | Ms | IAE load | IAE sp | overshoot |\n");
        s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    }
    for r in results {
        for row in r.rows.iter().filter(|x| is_controller_row(x)) {
            let status = if row.failed() {
                format!("**FAILED** {}", row.status)
            } else {
                row.status.clone()
            };
            let _ = writeln!(
                s,
                "| {} | `{}` | {} | {} | {} |",
                r.id,
                r.expression,
                row.label,
                status,
                table_metrics(row).join(" | ")
            );
        }
    }
    let tables = table::norm_tables(results);
    if !tables.is_empty() {
        s.push_str("\n## Normalised tuning table\n\nK, tau and theta of the plant as the tuning rules see it (exact, or Skogestad's half rule; `table-wide.csv` names the method); GM, PM and Ms of the loop; IAE of a unit load step at the plant input. 4 significant digits; full precision in `table-wide.csv` and `cases.csv`.\n");
        s.push_str(&match p.report.table {
            TableLayout::Long => table::long_md(&tables),
            TableLayout::Wide => table::wide_md(&tables),
        });
    }
    if let Some(e) = &p.report.errors {
        s.push('\n');
        s.push_str(&study::summary_table(e, &study::studies(e, results)));
    } else if has_ident(results) {
        s.push_str(&ident_md(results));
    }
    s
}

/// The columns of the identification table (summary and HTML page): the fit, the relay
/// figures, the frequency-response errors, and the validation.
const IDENT_HEADER: [&str; 14] = [
    "case",
    "plant",
    "identified model",
    "status",
    "J",
    "freq. error",
    "ATV freq. error",
    "cycle a err",
    "cycle P err",
    "cycle ok",
    "NRMS",
    "NRMS held out",
    "support (rad/s)",
    "band",
];

fn pct(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{:+.3} %", 100.0 * v))
}

fn ident_cells(r: &CaseResult, row: &Row) -> [String; 14] {
    let status = if row.failed() {
        format!("**FAILED** {}", row.status)
    } else {
        row.status.clone()
    };
    [
        r.id.clone(),
        format!("`{}`", r.expression),
        format!("`{}`", row.model.as_deref().unwrap_or("-")),
        status,
        short(row.fit_loss),
        short(row.freq_error),
        short(row.atv_freq_error),
        pct(row.cycle_amplitude_error),
        pct(row.cycle_period_error),
        row.cycle_ok
            .map_or("-".into(), |b| if b { "yes".into() } else { "NO".into() }),
        short(row.residual_nrms),
        short(row.residual_held_out),
        match (row.support_low, row.support_high) {
            (Some(a), Some(b)) => format!("{} .. {}", short(Some(a)), short(Some(b))),
            _ => "-".into(),
        },
        row.band_relative
            .map_or("-".into(), |b| format!("{:.2} %", 100.0 * b)),
    ]
}

fn has_ident(results: &[CaseResult]) -> bool {
    results
        .iter()
        .any(|r| r.rows.iter().any(|x| x.task == "identify"))
}

/// The identification table of `summary.md`.
fn ident_md(results: &[CaseResult]) -> String {
    let mut s = String::from("\n## Identified models\n\nJ the normalised loss; freq. error the largest relative error of the frequency response on [0, w180] of the true plant (the model's and the describing-function FOPDT's); the validation: the limit cycle the model predicts under the same relay against the measured one (amplitude and period, ok within 2 %), the residual NRMS of the model's simulated response (on the data used and held out), the frequency range the test supports, and the largest 95 % band semi-axis relative to |G(jw)|.\n\n");
    let _ = writeln!(s, "| {} |", IDENT_HEADER.join(" | "));
    let _ = writeln!(s, "|{}", "---|".repeat(IDENT_HEADER.len()));
    for r in results {
        for row in r.rows.iter().filter(|x| x.task == "identify") {
            let _ = writeln!(s, "| {} |", ident_cells(r, row).join(" | "));
        }
    }
    s
}

/// The metric columns of the tuning table (summary and HTML page).
fn table_metrics(row: &Row) -> [String; 10] {
    [
        row.kc,
        row.ti,
        row.td,
        row.gm_upper,
        row.gm_lower,
        row.pm_deg,
        row.ms,
        row.iae_load,
        row.iae_setpoint,
        row.overshoot,
    ]
    .map(short)
}

fn case_charts(dir: &Path, r: &CaseResult, cv: &CaseCurves) -> Result<Vec<String>, ReportError> {
    if cv.nyquist.is_empty() {
        return Ok(vec![]);
    }
    let mut names = Vec::new();
    for (series, tag, ylab) in [
        (&cv.load_steps, "load", "y (load step at the plant input)"),
        (&cv.setpoint_steps, "setpoint", "y (unit set-point step)"),
    ] {
        let name = format!("{tag}-{}", r.id);
        let path = dir.join(&name);
        let title = format!("{} step response, {}", tag, r.expression);
        chart(
            &path,
            &LineChart {
                title: &title,
                x_label: "time (s)",
                y_label: ylab,
                series: series.clone(),
                points: vec![],
                square: false,
                areas: vec![],
                ..Default::default()
            },
        )?;
        names.push(name);
    }
    // Nyquist with the -1 point and the Ms circle of the first controller
    let mut series = cv.nyquist.clone();
    let ms0 = cv
        .nyquist
        .first()
        .and_then(|(label, _)| r.rows.iter().find(|x| &x.label == label).and_then(|x| x.ms));
    if let Some(ms) = ms0 {
        let rad = 1.0 / ms;
        series.push((
            format!("Ms circle ({})", short(Some(ms))),
            (0..=200)
                .map(|i| 2.0 * std::f64::consts::PI * i as f64 / 200.0)
                .map(|a| (-1.0 + rad * a.cos(), rad * a.sin()))
                .collect(),
        ));
    }
    let name = format!("nyquist-{}", r.id);
    let path = dir.join(&name);
    let title = format!("Nyquist curve of L = C G, {}", r.expression);
    chart(
        &path,
        &LineChart {
            title: &title,
            x_label: "Re L(jw)",
            y_label: "Im L(jw)",
            series,
            points: vec![("-1".into(), (-1.0, 0.0))],
            square: true,
            areas: vec![],
            ..Default::default()
        },
    )?;
    names.push(name);
    let name = format!("bode-{}", r.id);
    let path = dir.join(&name);
    let title = format!("Bode magnitude of L = C G, {}", r.expression);
    chart(
        &path,
        &LineChart {
            title: &title,
            x_label: "frequency (rad/s)",
            y_label: "|L(jw)| (dB)",
            series: cv.bode.clone(),
            points: vec![],
            square: false,
            areas: vec![],
            log_x: true,
            ..Default::default()
        },
    )?;
    names.push(name);
    Ok(names)
}

fn ident_charts(dir: &Path, r: &CaseResult, cv: &CaseCurves) -> Result<Vec<String>, ReportError> {
    let Some(ic) = &cv.ident else {
        return Ok(vec![]);
    };
    let name = format!("relay-{}", r.id);
    let path = dir.join(&name);
    let title = format!("relay test of {} and the identified model", r.expression);
    chart(
        &path,
        &LineChart {
            title: &title,
            x_label: "time (s)",
            y_label: "u, y",
            series: ic.record.clone(),
            points: vec![],
            square: false,
            areas: vec![],
            ..Default::default()
        },
    )?;
    let mut names = vec![name];
    // the band's ellipses in the colour of the identified curve (series 1)
    let areas = ic
        .band
        .iter()
        .enumerate()
        .map(|(i, points)| charts::Area {
            label: (i == 0).then(|| "95 % band of the identified model".to_string()),
            series: 1,
            points: points.clone(),
        })
        .collect();
    let name = format!("nyquist-ident-{}", r.id);
    let path = dir.join(&name);
    let title = format!("Nyquist curves (w up to 2 w180): {}", r.expression);
    chart(
        &path,
        &LineChart {
            title: &title,
            x_label: "Re G(jw)",
            y_label: "Im G(jw)",
            series: ic.nyquist.clone(),
            points: vec![],
            square: true,
            areas,
            ..Default::default()
        },
    )?;
    names.push(name);
    Ok(names)
}

/// Write one chart (SVG and PNG), naming the file in the error.
pub(crate) fn chart(path: &Path, c: &LineChart) -> Result<(), ReportError> {
    write_line_chart(path, c).map_err(|m| ReportError::Chart {
        path: path.display().to_string(),
        message: m,
    })
}

/// Write the whole report for `results` (all cases, in order) into `dir`.
pub fn write_report(
    dir: &Path,
    p: &Problem,
    results: &[CaseResult],
    curves: &[CaseCurves],
    manifest: &serde_json::Value,
) -> Result<(), ReportError> {
    write_atomic(&dir.join("cases.csv"), cases_csv(results).as_bytes())?;
    let json = serde_json::to_string_pretty(results).unwrap_or_default();
    write_atomic(&dir.join("cases.json"), json.as_bytes())?;
    write_listed(dir, p, results, curves, manifest)
}

/// Everything of the report but `cases.csv` and `cases.json`, listing every case of `results`.
pub(crate) fn write_listed(
    dir: &Path,
    p: &Problem,
    results: &[CaseResult],
    curves: &[CaseCurves],
    manifest: &serde_json::Value,
) -> Result<(), ReportError> {
    write_atomic(&dir.join("summary.md"), summary_md(p, results).as_bytes())?;
    let tables = table::norm_tables(results);
    if !tables.is_empty() {
        write_atomic(
            &dir.join("table-wide.csv"),
            table::wide_csv(results, &tables).as_bytes(),
        )?;
        write_atomic(
            &dir.join("table.tex"),
            latex::table_tex(&p.name, &tables, p.report.table).as_bytes(),
        )?;
    }
    let mut charts = Vec::new();
    if p.report.charts {
        let cdir = chart_dir(dir)?;
        if let Some(e) = &p.report.errors {
            charts.extend(study::error_charts(
                &cdir,
                p,
                e,
                &study::studies(e, results),
            )?);
        }
        charts.extend(sweep::sweep_charts(&cdir, p, results)?);
        if crate::studio::keeps_responses(p) {
            charts.extend(sweep::small_multiples(&cdir, results)?);
        }
        charts.extend(per_case_charts(&cdir, results, curves)?);
    }
    write_atomic(
        &dir.join("index.html"),
        index_html(p, results, &charts).as_bytes(),
    )?;
    write_manifest(dir, manifest)
}

/// `charts/`, made if missing.
pub(crate) fn chart_dir(dir: &Path) -> Result<std::path::PathBuf, ReportError> {
    let cdir = dir.join("charts");
    std::fs::create_dir_all(&cdir).map_err(|e| ReportError::Io {
        path: cdir.display().to_string(),
        source: e,
    })?;
    Ok(cdir)
}

/// The charts of the charted cases (`curves` holds the first ones' curves).
pub(crate) fn per_case_charts(
    cdir: &Path,
    results: &[CaseResult],
    curves: &[CaseCurves],
) -> Result<Vec<String>, ReportError> {
    let mut charts = Vec::new();
    for (r, cv) in results.iter().zip(curves) {
        charts.extend(case_charts(cdir, r, cv)?);
        charts.extend(ident_charts(cdir, r, cv)?);
    }
    Ok(charts)
}

pub(crate) fn write_manifest(dir: &Path, manifest: &serde_json::Value) -> Result<(), ReportError> {
    write_atomic(
        &dir.join("manifest.json"),
        serde_json::to_string_pretty(manifest)
            .unwrap_or_default()
            .as_bytes(),
    )?;
    Ok(())
}
