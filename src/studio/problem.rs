//! Problem files (TOML): a raw serde layer that rejects unknown keys and wrong types, then a
//! resolved layer with parsed plants, rules, designs and controllers. Every error names the
//! file, the line and column, and what was expected.
//!
//! ```toml
//! [meta]
//! name = "fopdt-table"                 # the report folder name
//! description = "..."
//!
//! [plants]                             # one of: expression, template + axes, catalog, list
//! template = "exp(-{theta}s)/(s+1)"
//! axes.theta = { logspace = [0.1, 10.0, 9] }   # or linspace = [a, b, n], or values = [...]
//! # catalog = "amigo"  families = ["P1", "P2"]
//! # list = [{ id = "a", expression = "..." }]
//!
//! [[tasks]]
//! kind = "tune"                        # analyze | tune | design | simulate
//! rules = ["simc", "amigo"]
//! structure = "pid"
//!
//! [report]
//! case_charts = 12                     # per-case charts for the first K cases
//! table = "wide"                       # normalised tuning table: "long" (default) or "wide"
//! list_limit = 2000                   # above this many cases: stream, summarise the report
//! ```

use crate::controller::{Controller, PidForm};
use crate::design::optimal::{DesignSpec, DesignStructure, Method};
use crate::design::problem::{Constraint, Criterion, Disturbance, Objective};
use crate::design::rules::{Rule, Structure, TuneOptions};
pub use crate::eval::task::{id_matches, id_num, Case, IdentifyTask, SettingValue, Task};
use crate::model::Plant;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use toml::Spanned;

/// The AMIGO test batch (Astrom & Hagglund 2004; Advanced PID Control 2006, ch. 7).
pub const AMIGO_BATCH_CSV: &str = include_str!("amigo_batch.csv");

/// A problem-file error with its position.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}:{column}: {message}")]
pub struct ProblemFileError {
    pub file: String,
    pub line: usize,
    pub column: usize,
    pub message: String,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawProblem {
    meta: RawMeta,
    plants: Spanned<RawPlants>,
    #[serde(default)]
    tasks: Vec<RawTask>,
    #[serde(default)]
    report: RawReport,
    #[serde(default)]
    settings: RawSettings,
}

#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
struct RawSettings {
    max_evaluations: Option<usize>,
    max_seconds: Option<f64>,
    max_cases: Option<usize>,
    max_samples: Option<usize>,
}

/// Per-case limits of a run (`[settings]`): the work budget of each design and the size limits.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RunSettings {
    /// Most loop evaluations of one design (default 200000).
    pub max_evaluations: usize,
    /// Most wall-clock seconds of one design (default 120).
    pub max_seconds: f64,
    /// Most cases of the problem (default [`crate::limits::max_cases`]).
    pub max_cases: usize,
    /// Most time samples of one simulation or relay test (default [`crate::limits::max_samples`]).
    pub max_samples: usize,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawMeta {
    name: Spanned<String>,
    #[serde(default)]
    description: String,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawPlants {
    expression: Option<Spanned<String>>,
    template: Option<Spanned<String>>,
    #[serde(default)]
    axes: BTreeMap<String, Spanned<RawAxis>>,
    catalog: Option<Spanned<String>>,
    families: Option<Vec<String>>,
    list: Option<Vec<RawNamed>>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct RawAxis {
    linspace: Option<(f64, f64, usize)>,
    logspace: Option<(f64, f64, usize)>,
    values: Option<Vec<f64>>,
    /// Whole numbers `a, a + 1, .., b` (seeds).
    range: Option<(i64, i64)>,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawNamed {
    id: Spanned<String>,
    expression: Spanned<String>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct RawTask {
    kind: Spanned<String>,
    rules: Option<Vec<Spanned<String>>>,
    structure: Option<Spanned<String>>,
    form: Option<Spanned<String>>,
    lambda: Option<f64>,
    tau_c: Option<f64>,
    filter: Option<f64>,
    method: Option<Spanned<String>>,
    objective: Option<Spanned<String>>,
    disturbance: Option<Spanned<String>>,
    load_weight: Option<f64>,
    constraints: Option<Vec<Spanned<String>>>,
    controllers: Option<Vec<Spanned<String>>>,
    label: Option<String>,
    relay: Option<RawRelay>,
    duration: Option<f64>,
    dt: Option<f64>,
    noise: Option<f64>,
    seed: Option<u64>,
    load: Option<Spanned<String>>,
    order: Option<Spanned<RawOrder>>,
    least_squares: Option<Spanned<String>>,
    /// Run the task only on the cases whose id matches one of these patterns (`*` wildcards).
    cases: Option<Vec<Spanned<String>>>,
    /// Task-setting sweep axes: `[tasks.sweep] noise = { linspace = [0, 0.1, 6] }`.
    sweep: Option<BTreeMap<String, Spanned<toml::Value>>>,
}

/// An identify task's order: 1, 2, 3, or `"plant"` (the true plant's order, for studies).
#[derive(Debug, Clone, PartialEq)]
enum RawOrder {
    N(i64),
    Name(String),
}

impl<'de> Deserialize<'de> for RawOrder {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = RawOrder;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an order 1, 2 or 3, or \"plant\"")
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<RawOrder, E> {
                Ok(RawOrder::N(v))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<RawOrder, E> {
                Ok(RawOrder::N(v.min(i64::MAX as u64) as i64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<RawOrder, E> {
                Ok(RawOrder::Name(v.to_string()))
            }
        }
        d.deserialize_any(V)
    }
}

#[derive(Deserialize, Debug, Clone, Copy)]
#[serde(deny_unknown_fields)]
struct RawRelay {
    high: Option<f64>,
    low: Option<f64>,
    amplitude: Option<f64>,
    bias: Option<f64>,
    hysteresis: Option<f64>,
    integrator: Option<bool>,
}

#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
struct RawReport {
    charts: Option<bool>,
    case_charts: Option<usize>,
    errors: Option<Spanned<RawErrors>>,
    table: Option<Spanned<String>>,
    ms_bound: Option<Spanned<f64>>,
    list_limit: Option<Spanned<i64>>,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawErrors {
    against: String,
    over: Option<String>,
}

/// A task-setting sweep axis: the task (0-based, in file order), the setting and its values.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskAxis {
    pub task: usize,
    pub name: String,
    pub values: Vec<SettingValue>,
}

/// `[report] errors = { against = "noise", over = "seed" }`: chart the identification errors
/// of every plant against a task-setting axis, the mean and spread over another.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ErrorChart {
    pub against: String,
    pub over: Option<String>,
}

/// Report settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReportSettings {
    pub charts: bool,
    /// Per-case charts for the first K cases (sweep charts always).
    pub case_charts: usize,
    /// Identification-error charts against a task-setting axis.
    pub errors: Option<ErrorChart>,
    /// The layout of the normalised tuning table (`summary.md`, `index.html`, `table.tex`).
    pub table: TableLayout,
    /// The Ms bound of the best-method map (default: the tightest `ms<=` constraint of the
    /// design tasks, else 1.4).
    pub ms_bound: f64,
    /// Above this many cases the run streams: `cases.csv`, `cases.json` and `table-wide.csv`
    /// still hold every row, while `summary.md`, `index.html` and the charts summarise (per
    /// method statistics, the first cases, heat maps on a thinned grid) and the runner keeps no
    /// results in memory (default 2000).
    pub list_limit: usize,
}

/// The default of `[report] list_limit`.
pub const LIST_LIMIT: usize = 2000;

/// `[report] table`: `"long"` (one row per case and controller, the default) or `"wide"` (one
/// row per sweep point, a column group per rule or method).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TableLayout {
    #[default]
    Long,
    Wide,
}

/// A resolved problem.
#[derive(Clone, Debug, PartialEq)]
pub struct Problem {
    pub name: String,
    pub description: String,
    pub settings: RunSettings,
    pub cases: Vec<Case>,
    /// The tasks as written (without the task-setting sweeps).
    pub tasks: Vec<Task>,
    /// The task-setting sweep axes, in the file's order (the last varies fastest).
    pub task_axes: Vec<TaskAxis>,
    /// The tasks resolved at each point of the task-setting grid (empty without task sweeps).
    pub variants: Vec<Vec<Task>>,
    pub report: ReportSettings,
    /// The sweep axes in order (for sweep charts).
    pub axes: Vec<String>,
    /// The sweep axes given as `logspace` (charts draw them on logarithmic axes).
    pub log_axes: Vec<String>,
    /// The file's text (kept in the manifest so that shards can be merged).
    pub source: String,
    pub file: String,
}

impl Problem {
    /// The tasks of a case: resolved with its task-setting sweep values.
    pub fn tasks_for(&self, case: &Case) -> &[Task] {
        self.variants
            .get(case.variant)
            .map_or(&self.tasks[..], |v| &v[..])
    }
}

struct Ctx<'a> {
    file: &'a str,
    text: &'a str,
}

impl Ctx<'_> {
    fn err(&self, span: std::ops::Range<usize>, message: impl Into<String>) -> ProblemFileError {
        let (line, column) = line_col(self.text, span.start);
        ProblemFileError {
            file: self.file.to_string(),
            line,
            column,
            message: message.into(),
        }
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// The fewest significant digits (at least 4, at most 12) at which [`id_num`] tells the
/// distinct `values` of an axis apart: ids depend on the axis alone, so they are stable.
pub fn id_digits(values: &[f64]) -> usize {
    let distinct = |v: Vec<String>| {
        let mut v = v;
        v.sort();
        v.dedup();
        v.len()
    };
    let n = distinct(values.iter().map(|v| format!("{v:e}")).collect());
    (4..12)
        .find(|&d| distinct(values.iter().map(|v| id_num(*v, d)).collect()) == n)
        .unwrap_or(12)
}

fn axis_values(ctx: &Ctx, name: &str, ax: &Spanned<RawAxis>) -> Result<Vec<f64>, ProblemFileError> {
    axis_values_at(ctx, name, ax.get_ref(), ax.span())
}

fn axis_values_at(
    ctx: &Ctx,
    name: &str,
    a: &RawAxis,
    span: std::ops::Range<usize>,
) -> Result<Vec<f64>, ProblemFileError> {
    let given = [
        a.linspace.is_some(),
        a.logspace.is_some(),
        a.values.is_some(),
        a.range.is_some(),
    ]
    .iter()
    .filter(|x| **x)
    .count();
    if given != 1 {
        return Err(ctx.err(span, format!("axis '{name}': give exactly one of linspace = [a, b, n], logspace = [a, b, n], values = [...], range = [a, b]")));
    }
    let v: Vec<f64> = if let Some((lo, hi)) = a.range {
        if hi < lo || hi - lo >= 10_000_000 {
            return Err(ctx.err(
                span,
                format!("axis '{name}': range = [{lo}, {hi}] needs a <= b (whole numbers a, a + 1, .., b)"),
            ));
        }
        (lo..=hi).map(|i| i as f64).collect()
    } else if let Some((lo, hi, n)) = a.linspace {
        if n < 1 || !lo.is_finite() || !hi.is_finite() {
            return Err(ctx.err(
                span,
                format!("axis '{name}': linspace needs finite ends and n >= 1"),
            ));
        }
        (0..n)
            .map(|i| {
                if n == 1 {
                    lo
                } else {
                    lo + (hi - lo) * i as f64 / (n - 1) as f64
                }
            })
            .collect()
    } else if let Some((lo, hi, n)) = a.logspace {
        if n < 1 || !(lo > 0.0) || !(hi > 0.0) || !lo.is_finite() || !hi.is_finite() {
            return Err(ctx.err(
                span,
                format!("axis '{name}': logspace needs positive finite ends and n >= 1"),
            ));
        }
        (0..n)
            .map(|i| {
                if n == 1 {
                    lo
                } else {
                    lo * (hi / lo).powf(i as f64 / (n - 1) as f64)
                }
            })
            .collect()
    } else {
        a.values.clone().unwrap_or_default()
    };
    if v.is_empty() || v.iter().any(|x| !x.is_finite()) {
        return Err(ctx.err(
            span,
            format!("axis '{name}': values must be finite and not empty"),
        ));
    }
    Ok(v.into_iter().map(crate::controller::round_sig).collect())
}

fn parse_plant(
    ctx: &Ctx,
    expr: &str,
    span: std::ops::Range<usize>,
) -> Result<Plant, ProblemFileError> {
    Plant::parse(expr).map_err(|e| {
        ctx.err(
            span,
            format!(
                "bad plant expression: {}",
                e.to_string().lines().next().unwrap_or("")
            ),
        )
    })
}

/// The number of values an axis gives, before they are made.
fn axis_len(a: &RawAxis) -> f64 {
    if let Some((lo, hi)) = a.range {
        (hi as f64 - lo as f64 + 1.0).max(0.0)
    } else if let Some((_, _, n)) = a.linspace {
        n as f64
    } else if let Some((_, _, n)) = a.logspace {
        n as f64
    } else {
        a.values.as_ref().map_or(0.0, |v| v.len() as f64)
    }
}

fn resolve_cases(
    ctx: &Ctx,
    p: &RawPlants,
    span: std::ops::Range<usize>,
    max_cases: usize,
) -> Result<(Vec<Case>, Vec<String>), ProblemFileError> {
    let sources = [
        p.expression.is_some(),
        p.template.is_some(),
        p.catalog.is_some(),
        p.list.is_some(),
    ]
    .iter()
    .filter(|x| **x)
    .count();
    if sources != 1 {
        return Err(ctx.err(
            span,
            "[plants] needs exactly one of expression, template (with axes), catalog, list",
        ));
    }
    if let Some(e) = &p.expression {
        let plant = parse_plant(ctx, e.get_ref(), e.span())?;
        return Ok((
            vec![Case {
                id: "plant".into(),
                expression: e.get_ref().clone(),
                params: vec![],
                settings: vec![],
                plant_id: "plant".into(),
                plant,
                variant: 0,
            }],
            vec![],
        ));
    }
    if let Some(t) = &p.template {
        return template_cases(ctx, p, t, max_cases);
    }
    if let Some(c) = &p.catalog {
        return catalog_cases(ctx, p, c);
    }
    list_cases(ctx, p, span, max_cases)
}

/// The cases of a template over the product of its axes (the last axis fastest), with ids
/// from the axis values.
fn template_cases(
    ctx: &Ctx,
    p: &RawPlants,
    t: &Spanned<String>,
    max_cases: usize,
) -> Result<(Vec<Case>, Vec<String>), ProblemFileError> {
    if p.axes.is_empty() {
        return Err(ctx.err(t.span(), "a template needs [plants.axes]"));
    }
    let count: f64 = p.axes.values().map(|a| axis_len(a.get_ref())).product();
    if count > max_cases as f64 {
        return Err(ctx.err(
            t.span(),
            format!(
                "the axes make {count:.4e} cases, more than the limit of {max_cases} (raise it with [settings] max_cases, --max-cases or LOOPSTUDIO_MAX_CASES)"
            ),
        ));
    }
    let mut grid: Vec<Vec<(String, f64)>> = vec![vec![]];
    let names: Vec<String> = p.axes.keys().cloned().collect();
    let mut digits = BTreeMap::new();
    for (name, ax) in &p.axes {
        if !t.get_ref().contains(&format!("{{{name}}}")) {
            return Err(ctx.err(
                ax.span(),
                format!("axis '{name}' does not appear in the template as {{{name}}}"),
            ));
        }
        let vals = axis_values(ctx, name, ax)?;
        digits.insert(name.clone(), id_digits(&vals));
        grid = grid
            .into_iter()
            .flat_map(|row| {
                vals.iter().map(move |&v| {
                    let mut r = row.clone();
                    r.push((name.clone(), v));
                    r
                })
            })
            .collect();
    }
    let mut cases = Vec::new();
    for params in grid {
        let mut expr = t.get_ref().clone();
        for (n, v) in &params {
            expr = expr.replace(&format!("{{{n}}}"), &format!("({v})"));
        }
        if expr.contains('{') {
            return Err(ctx.err(
                t.span(),
                format!("the template has a placeholder without an axis: {expr}"),
            ));
        }
        let plant = parse_plant(ctx, &expr, t.span()).map_err(|mut e| {
            let vals = params
                .iter()
                .map(|(n, v)| format!("{n} = {v}"))
                .collect::<Vec<_>>()
                .join(", ");
            e.message = format!("at {vals}: {} (the template gives '{expr}')", e.message);
            e
        })?;
        let id = params
            .iter()
            .map(|(n, v)| format!("{n}={}", id_num(*v, digits[n])))
            .collect::<Vec<_>>()
            .join("_");
        cases.push(Case {
            plant_id: id.clone(),
            id,
            expression: expr,
            params,
            settings: vec![],
            plant,
            variant: 0,
        });
    }
    Ok((cases, names))
}

/// The cases of a bundled catalog (the AMIGO batch), optionally filtered by family.
fn catalog_cases(
    ctx: &Ctx,
    p: &RawPlants,
    c: &Spanned<String>,
) -> Result<(Vec<Case>, Vec<String>), ProblemFileError> {
    if c.get_ref() != "amigo" {
        return Err(ctx.err(
            c.span(),
            format!("unknown catalog '{}' (expected amigo)", c.get_ref()),
        ));
    }
    let mut cases = Vec::new();
    for line in AMIGO_BATCH_CSV
        .lines()
        .filter(|l| !l.starts_with('#'))
        .skip(1)
    {
        let f = split_csv(line);
        if f.len() != 5 {
            continue;
        }
        if let Some(fams) = &p.families {
            if !fams.iter().any(|x| *x == f[1]) {
                continue;
            }
        }
        // one or more parameters: "T" / "1" or "T,L1" / "1,0.01"
        let params: Vec<(String, f64)> = f[2]
            .split(',')
            .zip(f[3].split(','))
            .map(|(n, v)| {
                (
                    format!("{}:{}", f[1], n.trim()),
                    v.trim().parse().unwrap_or(f64::NAN),
                )
            })
            .collect();
        let plant = parse_plant(ctx, &f[4], c.span())?;
        cases.push(Case {
            id: f[0].clone(),
            expression: f[4].clone(),
            params,
            settings: vec![],
            plant_id: f[0].clone(),
            plant,
            variant: 0,
        });
    }
    if cases.is_empty() {
        return Err(ctx.err(
            c.span(),
            "the family filter selects no plant (families are P1 ... P9)",
        ));
    }
    let single = p.families.as_ref().is_some_and(|f| f.len() == 1);
    let axes = if single {
        vec![cases[0].params[0].0.clone()]
    } else {
        vec![]
    };
    Ok((cases, axes))
}

/// The cases of an explicit list of named plants.
fn list_cases(
    ctx: &Ctx,
    p: &RawPlants,
    span: std::ops::Range<usize>,
    max_cases: usize,
) -> Result<(Vec<Case>, Vec<String>), ProblemFileError> {
    let list = p.list.as_ref().map(|l| l.as_slice()).unwrap_or(&[]);
    let mut cases: Vec<Case> = Vec::new();
    for item in list {
        let id = item.id.get_ref().clone();
        if id.is_empty()
            || !id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.=".contains(c))
            || id.starts_with('.')
        {
            return Err(ctx.err(
                item.id.span(),
                "a case id must be letters, digits, '-', '_', '.' or '=' (not starting with '.')",
            ));
        }
        if cases.iter().any(|c| c.id == id) {
            return Err(ctx.err(item.id.span(), format!("duplicate case id '{id}'")));
        }
        let plant = parse_plant(ctx, item.expression.get_ref(), item.expression.span())?;
        cases.push(Case {
            plant_id: id.clone(),
            id,
            expression: item.expression.get_ref().clone(),
            params: vec![],
            settings: vec![],
            plant,
            variant: 0,
        });
    }
    if cases.is_empty() {
        return Err(ctx.err(span, "[plants] list is empty"));
    }
    if cases.len() > max_cases {
        return Err(ctx.err(
            span,
            format!(
                "the list has {} cases, more than the limit of {max_cases}",
                cases.len()
            ),
        ));
    }
    Ok((cases, vec![]))
}

fn controllers(
    ctx: &Ctx,
    list: &Option<Vec<Spanned<String>>>,
) -> Result<Vec<(String, Controller)>, ProblemFileError> {
    list.iter()
        .flatten()
        .map(|s| {
            Controller::parse(s.get_ref())
                .map(|c| (s.get_ref().clone(), c))
                .map_err(|e| ctx.err(s.span(), e.to_string()))
        })
        .collect()
}

/// A task, restricted to the cases whose id matches one of `cases = ["glob", ..]` if given.
fn resolve_task(ctx: &Ctx, t: &RawTask) -> Result<Task, ProblemFileError> {
    let task = resolve_task_kind(ctx, t)?;
    let Some(pats) = &t.cases else {
        return Ok(task);
    };
    if pats.is_empty() {
        return Err(ctx.err(t.kind.span(), "cases = []: give at least one id pattern"));
    }
    Ok(Task::Only {
        cases: pats.iter().map(|p| p.get_ref().clone()).collect(),
        task: Box::new(task),
    })
}

fn resolve_task_kind(ctx: &Ctx, t: &RawTask) -> Result<Task, ProblemFileError> {
    let kind = t.kind.get_ref().as_str();
    let allowed: &[&str] = match kind {
        "analyze" => &["controllers"],
        "tune" => &["rules", "structure", "form", "lambda", "tau_c", "filter"],
        "design" => &[
            "method",
            "structure",
            "objective",
            "disturbance",
            "load_weight",
            "constraints",
            "filter",
            "form",
            "label",
        ],
        "simulate" => &["controllers"],
        "identify" => &[
            "relay",
            "duration",
            "dt",
            "noise",
            "seed",
            "load",
            "order",
            "disturbance",
            "least_squares",
        ],
        other => {
            return Err(ctx.err(
                t.kind.span(),
                format!(
                "unknown task kind '{other}' (expected analyze, tune, design, simulate, identify)"
            ),
            ))
        }
    };
    check_keys(ctx, t, kind, allowed)?;
    let form = match &t.form {
        Some(f) => PidForm::parse(f.get_ref()).ok_or_else(|| {
            ctx.err(
                f.span(),
                format!("form '{}': expected ideal, parallel or series", f.get_ref()),
            )
        })?,
        None => PidForm::Ideal,
    };
    let filter = t.filter.unwrap_or(10.0);
    if !(filter > 0.0) {
        return Err(ctx.err(t.kind.span(), format!("filter = {filter} must be > 0")));
    }
    match kind {
        "identify" => resolve_identify(ctx, t).map(Task::Identify),
        "analyze" => Ok(Task::Analyze {
            controllers: controllers(ctx, &t.controllers)?,
        }),
        "simulate" => {
            let c = controllers(ctx, &t.controllers)?;
            if c.is_empty() {
                return Err(ctx.err(t.kind.span(), "a simulate task needs controllers = [...]"));
            }
            Ok(Task::Simulate { controllers: c })
        }
        "tune" => resolve_tune(ctx, t, form, filter),
        _ => resolve_design(ctx, t, form, filter),
    }
}

/// A task's keys must be its kind's (one flat raw table for every kind, each kind with exactly
/// its keys: the problem file's spans stay exact, which serde's tagged enums lose).
fn check_keys(
    ctx: &Ctx,
    t: &RawTask,
    kind: &str,
    allowed: &[&str],
) -> Result<(), ProblemFileError> {
    let present: Vec<(&str, bool)> = vec![
        ("rules", t.rules.is_some()),
        ("structure", t.structure.is_some()),
        ("form", t.form.is_some()),
        ("lambda", t.lambda.is_some()),
        ("tau_c", t.tau_c.is_some()),
        ("filter", t.filter.is_some()),
        ("method", t.method.is_some()),
        ("objective", t.objective.is_some()),
        ("disturbance", t.disturbance.is_some()),
        ("load_weight", t.load_weight.is_some()),
        ("constraints", t.constraints.is_some()),
        ("controllers", t.controllers.is_some()),
        ("label", t.label.is_some()),
        ("relay", t.relay.is_some()),
        ("duration", t.duration.is_some()),
        ("dt", t.dt.is_some()),
        ("noise", t.noise.is_some()),
        ("seed", t.seed.is_some()),
        ("load", t.load.is_some()),
        ("order", t.order.is_some()),
        ("least_squares", t.least_squares.is_some()),
    ];
    for (k, p) in present {
        if p && !allowed.contains(&k) {
            return Err(ctx.err(
                t.kind.span(),
                format!(
                    "key '{k}' does not belong to a {kind} task (allowed: {})",
                    allowed.join(", ")
                ),
            ));
        }
    }
    Ok(())
}

/// A tune task: its rules and the options they share.
fn resolve_tune(
    ctx: &Ctx,
    t: &RawTask,
    form: PidForm,
    filter: f64,
) -> Result<Task, ProblemFileError> {
    let rules = t
        .rules
        .as_ref()
        .ok_or_else(|| ctx.err(t.kind.span(), "a tune task needs rules = [...]"))?;
    let rules = rules
        .iter()
        .map(|r| {
            Rule::parse(r.get_ref()).ok_or_else(|| {
                ctx.err(
                    r.span(),
                    format!(
                        "unknown rule '{}' (expected {})",
                        r.get_ref(),
                        Rule::ALL
                            .iter()
                            .map(|x| x.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let structure = match &t.structure {
        Some(s) => Structure::parse(s.get_ref()).ok_or_else(|| {
            ctx.err(
                s.span(),
                format!("structure '{}': expected p, pi or pid", s.get_ref()),
            )
        })?,
        None => Structure::Pid,
    };
    Ok(Task::Tune {
        rules,
        options: TuneOptions {
            structure,
            form,
            lambda: t.lambda,
            tau_c: t.tau_c,
            phase_margin_deg: 45.0,
            filter_n: filter,
        },
    })
}

/// A design task: method, structure, objective (default ISE, IAE for robust), disturbance
/// (default load, both for wise-pid) and constraints, with its label.
fn resolve_design(
    ctx: &Ctx,
    t: &RawTask,
    form: PidForm,
    filter: f64,
) -> Result<Task, ProblemFileError> {
    let method = match &t.method {
        Some(m) => Method::parse(m.get_ref()).ok_or_else(|| {
            ctx.err(
                m.span(),
                format!(
                    "method '{}': expected optimal, wise-pid or robust",
                    m.get_ref()
                ),
            )
        })?,
        None => Method::Optimal,
    };
    let structure = match &t.structure {
        Some(s) => DesignStructure::parse(s.get_ref()).ok_or_else(|| {
            ctx.err(
                s.span(),
                format!(
                    "structure '{}': expected p, pi, pid, pid2dof or high-order[:N]",
                    s.get_ref()
                ),
            )
        })?,
        None => DesignStructure::Pid,
    };
    let default_obj = if method == Method::Robust {
        "iae"
    } else {
        "ise"
    };
    let criterion = match &t.objective {
        Some(o) => Criterion::parse(o.get_ref()).map_err(|e| ctx.err(o.span(), e.to_string()))?,
        None => Criterion::parse(default_obj).map_err(|e| ctx.err(t.kind.span(), e.to_string()))?,
    };
    let dist_s = t
        .disturbance
        .as_ref()
        .map(|d| d.get_ref().as_str())
        .unwrap_or(if method == Method::WisePid {
            "both"
        } else {
            "load"
        });
    let disturbance = Disturbance::parse(dist_s, t.load_weight.unwrap_or(1.0)).map_err(|e| {
        ctx.err(
            t.disturbance.as_ref().map_or(t.kind.span(), |d| d.span()),
            e.to_string(),
        )
    })?;
    let constraints = t
        .constraints
        .iter()
        .flatten()
        .map(|c| Constraint::parse(c.get_ref()).map_err(|e| ctx.err(c.span(), e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    let mut spec = DesignSpec::new(
        structure,
        Objective {
            criterion,
            disturbance,
        },
        constraints.clone(),
    );
    spec.method = method;
    spec.filter_n = filter;
    spec.form = form;
    let label = t.label.clone().unwrap_or_else(|| {
        let cons = constraints
            .iter()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(",");
        if cons.is_empty() {
            format!("{}-{}", method.name(), structure.name())
        } else {
            format!("{}-{}[{cons}]", method.name(), structure.name())
        }
    });
    Ok(Task::Design { label, spec })
}

fn resolve_identify(ctx: &Ctx, t: &RawTask) -> Result<IdentifyTask, ProblemFileError> {
    use crate::sim::relay::{Load, Relay};
    let sp = t.kind.span();
    let r = t.relay.unwrap_or(RawRelay {
        high: None,
        low: None,
        amplitude: None,
        bias: None,
        hysteresis: None,
        integrator: None,
    });
    let (high, low) = match (r.high, r.low, r.amplitude) {
        (Some(h), Some(l), None) => (h, l),
        (None, None, a) => {
            let r = crate::sim::relay::Relay::from_amplitude(a.unwrap_or(1.0), r.bias, 0.0);
            (r.high, r.low)
        }
        _ => {
            return Err(ctx.err(
                sp.clone(),
                "relay: give high and low, or amplitude (and bias)",
            ))
        }
    };
    if !(high > low) || !high.is_finite() || !low.is_finite() {
        return Err(ctx.err(
            sp.clone(),
            format!("relay: high = {high} must exceed low = {low}"),
        ));
    }
    for (k, v) in [("duration", t.duration), ("dt", t.dt)] {
        if let Some(v) = v {
            if !(v > 0.0 && v.is_finite()) {
                return Err(ctx.err(sp.clone(), format!("{k} = {v} must be > 0")));
            }
        }
    }
    let noise = t.noise.unwrap_or(0.0);
    if !(noise >= 0.0 && noise.is_finite()) {
        return Err(ctx.err(sp.clone(), format!("noise = {noise} must be >= 0")));
    }
    // a noisy test needs a hysteresis, else the relay chatters on the noise: 3 sigma (METHODS 5.3)
    let hysteresis = r.hysteresis.unwrap_or(3.0 * noise);
    if !(hysteresis >= 0.0) {
        return Err(ctx.err(sp.clone(), "relay.hysteresis must be >= 0"));
    }
    let load = match &t.load {
        None => None,
        Some(l) => Some(
            Load::parse(l.get_ref())
                .map_err(|e| ctx.err(l.span(), format!("load '{}': {e}", l.get_ref())))?,
        ),
    };
    let (q, trim) = match t.disturbance.as_ref().map(|d| d.get_ref().as_str()) {
        None | Some("none") => (0, false),
        Some("step") => (1, true),
        Some("ramp") => (2, true),
        Some("auto") => (3, true),
        Some(other) => {
            return Err(ctx.err(
                t.disturbance.as_ref().map_or(sp.clone(), |d| d.span()),
                format!("disturbance '{other}': expected none, step, ramp or auto"),
            ))
        }
    };
    let (order, order_from_plant) = match &t.order {
        None => (None, false),
        Some(o) => match o.get_ref() {
            RawOrder::N(n) if (1..=3).contains(n) => (Some(*n as usize), false),
            RawOrder::Name(w) if w == "plant" => (None, true),
            RawOrder::N(n) => {
                return Err(ctx.err(
                    o.span(),
                    format!("order = {n}: expected 1, 2, 3 or \"plant\""),
                ))
            }
            RawOrder::Name(w) => {
                return Err(ctx.err(
                    o.span(),
                    format!("order = '{w}': expected 1, 2, 3 or \"plant\""),
                ))
            }
        },
    };
    let bias_compensation = match t.least_squares.as_ref().map(|l| l.get_ref().as_str()) {
        None | Some("bias-compensated") => true,
        Some("plain") => false,
        Some(other) => {
            return Err(ctx.err(
                t.least_squares.as_ref().map_or(sp.clone(), |l| l.span()),
                format!("least_squares '{other}': expected plain or bias-compensated"),
            ))
        }
    };
    let integrator = r.integrator.unwrap_or(false);
    Ok(IdentifyTask {
        relay: Relay {
            high,
            low,
            hysteresis,
        },
        integrator,
        duration: t.duration,
        dt: t.dt,
        noise,
        seed: t.seed.unwrap_or(1),
        load,
        settings: crate::ident::IdentSettings {
            order,
            delay: None,
            q,
            trim,
            integrator,
            bias_compensation,
            numerator: None,
        },
        order_from_plant,
    })
}

/// Keys a `[tasks.sweep]` axis may set: a task's scalar settings.
const SWEEPABLE: &[&str] = &[
    "structure",
    "form",
    "lambda",
    "tau_c",
    "filter",
    "method",
    "objective",
    "disturbance",
    "load_weight",
    "label",
    "duration",
    "dt",
    "noise",
    "seed",
    "load",
    "order",
    "least_squares",
];

/// The values of a task-setting axis: a list `[...]` of numbers or words, or a table
/// `{ linspace | logspace | values | range }` as for plant axes.
fn sweep_values(
    ctx: &Ctx,
    name: &str,
    v: &Spanned<toml::Value>,
) -> Result<Vec<SettingValue>, ProblemFileError> {
    let span = v.span();
    match v.get_ref() {
        toml::Value::Array(items) => {
            if items.is_empty() {
                return Err(ctx.err(span, format!("axis '{name}': the list is empty")));
            }
            let mut out = Vec::new();
            for it in items {
                out.push(match it {
                    toml::Value::Integer(i) => SettingValue::Num(*i as f64),
                    toml::Value::Float(f) if f.is_finite() => {
                        SettingValue::Num(crate::controller::round_sig(*f))
                    }
                    toml::Value::String(w) => SettingValue::Text(w.clone()),
                    other => {
                        return Err(ctx.err(
                            span,
                            format!("axis '{name}': {other} is not a finite number or a word"),
                        ))
                    }
                });
            }
            let words = out.iter().filter(|x| x.as_f64().is_none()).count();
            if words != 0 && words != out.len() {
                return Err(ctx.err(
                    span,
                    format!("axis '{name}': give numbers or words, not both"),
                ));
            }
            for (i, a) in out.iter().enumerate() {
                if out[..i].contains(a) {
                    return Err(ctx.err(
                        span,
                        format!("axis '{name}': the value {} is given twice", a.text()),
                    ));
                }
            }
            Ok(out)
        }
        toml::Value::Table(t) => {
            let a: RawAxis = toml::Value::Table(t.clone())
                .try_into()
                .map_err(|e: toml::de::Error| {
                    ctx.err(span.clone(), format!("axis '{name}': {}", e.message()))
                })?;
            Ok(axis_values_at(ctx, name, &a, span)?
                .into_iter()
                .map(SettingValue::Num)
                .collect())
        }
        _ => Err(ctx.err(
            span,
            format!(
                "axis '{name}': give a list [...] or one of linspace = [a, b, n], logspace = [a, b, n], values = [...], range = [a, b]"
            ),
        )),
    }
}

/// Set one scalar setting of a raw task from a sweep value (the span is the axis's).
fn set_field(
    t: &mut RawTask,
    key: &str,
    v: &SettingValue,
    span: std::ops::Range<usize>,
) -> Result<(), String> {
    let num = || {
        v.as_f64()
            .ok_or_else(|| format!("'{key}' takes a number, not '{}'", v.text()))
    };
    let word = || match v {
        SettingValue::Text(w) => Ok(Spanned::new(span.clone(), w.clone())),
        SettingValue::Num(x) => Err(format!("'{key}' takes a word, not {x}")),
    };
    let whole = |x: f64| -> Result<i64, String> {
        if x.fract() == 0.0 && x.abs() < 9e15 {
            Ok(x as i64)
        } else {
            Err(format!("'{key}' takes a whole number, not {x}"))
        }
    };
    let set = |given: bool| -> Result<(), String> {
        if given {
            Err(format!(
                "'{key}' is both set in the task and swept: give it in one place"
            ))
        } else {
            Ok(())
        }
    };
    match key {
        "lambda" => (set(t.lambda.is_some())?, t.lambda = Some(num()?)).1,
        "tau_c" => (set(t.tau_c.is_some())?, t.tau_c = Some(num()?)).1,
        "filter" => (set(t.filter.is_some())?, t.filter = Some(num()?)).1,
        "load_weight" => (set(t.load_weight.is_some())?, t.load_weight = Some(num()?)).1,
        "duration" => (set(t.duration.is_some())?, t.duration = Some(num()?)).1,
        "dt" => (set(t.dt.is_some())?, t.dt = Some(num()?)).1,
        "noise" => (set(t.noise.is_some())?, t.noise = Some(num()?)).1,
        "seed" => {
            set(t.seed.is_some())?;
            let n = whole(num()?)?;
            if n < 0 {
                return Err(format!("'seed' takes a whole number >= 0, not {n}"));
            }
            t.seed = Some(n as u64);
        }
        "order" => {
            set(t.order.is_some())?;
            let o = match v {
                SettingValue::Num(x) => RawOrder::N(whole(*x)?),
                SettingValue::Text(w) => RawOrder::Name(w.clone()),
            };
            t.order = Some(Spanned::new(span, o));
        }
        "structure" => (set(t.structure.is_some())?, t.structure = Some(word()?)).1,
        "form" => (set(t.form.is_some())?, t.form = Some(word()?)).1,
        "method" => (set(t.method.is_some())?, t.method = Some(word()?)).1,
        "objective" => (set(t.objective.is_some())?, t.objective = Some(word()?)).1,
        "disturbance" => (set(t.disturbance.is_some())?, t.disturbance = Some(word()?)).1,
        "load" => (set(t.load.is_some())?, t.load = Some(word()?)).1,
        "least_squares" => {
            (
                set(t.least_squares.is_some())?,
                t.least_squares = Some(word()?),
            )
                .1
        }
        "label" => {
            (
                set(t.label.is_some())?,
                t.label = Some(word()?.into_inner()),
            )
                .1
        }
        _ => {
            return Err(format!(
                "'{key}' cannot be swept (task settings that can: {})",
                SWEEPABLE.join(", ")
            ))
        }
    }
    Ok(())
}

/// The task-setting axes of the raw tasks, in file order, each value checked on its own.
fn resolve_task_axes(
    ctx: &Ctx,
    tasks: &[RawTask],
    plant_axes: &[String],
) -> Result<(Vec<TaskAxis>, Vec<std::ops::Range<usize>>), ProblemFileError> {
    let mut axes: Vec<TaskAxis> = Vec::new();
    let mut spans = Vec::new();
    for (ti, t) in tasks.iter().enumerate() {
        let Some(sw) = &t.sweep else { continue };
        if sw.is_empty() {
            return Err(ctx.err(t.kind.span(), "[tasks.sweep] is empty"));
        }
        let mut list: Vec<(&String, &Spanned<toml::Value>)> = sw.iter().collect();
        list.sort_by_key(|(_, v)| v.span().start);
        for (name, v) in list {
            if axes.iter().any(|a| &a.name == name) {
                return Err(ctx.err(
                    v.span(),
                    format!("axis '{name}' is swept by two tasks: give the axes different names"),
                ));
            }
            if plant_axes.contains(name) {
                return Err(ctx.err(
                    v.span(),
                    format!("axis '{name}' is also a plant axis: give the axes different names"),
                ));
            }
            if !SWEEPABLE.contains(&name.as_str()) {
                return Err(ctx.err(
                    v.span(),
                    format!(
                        "'{name}' cannot be swept (task settings that can: {})",
                        SWEEPABLE.join(", ")
                    ),
                ));
            }
            let values = sweep_values(ctx, name, v)?;
            for val in &values {
                let mut rt = t.clone();
                rt.sweep = None;
                set_field(&mut rt, name, val, v.span()).map_err(|m| {
                    ctx.err(v.span(), format!("sweep '{name}' = {}: {m}", val.text()))
                })?;
                resolve_task(ctx, &rt).map_err(|e| {
                    ctx.err(
                        v.span(),
                        format!("sweep '{name}' = {}: {}", val.text(), e.message),
                    )
                })?;
            }
            axes.push(TaskAxis {
                task: ti,
                name: name.clone(),
                values,
            });
            spans.push(v.span());
        }
    }
    Ok((axes, spans))
}

/// The plant cases times the task-setting grid (plants outer, the last axis fastest), and the
/// tasks resolved at each grid point.
fn expand_task_grid(
    ctx: &Ctx,
    raw_tasks: &[RawTask],
    plants: Vec<Case>,
    axes: &[TaskAxis],
    spans: &[std::ops::Range<usize>],
    max_cases: usize,
) -> Result<(Vec<Case>, Vec<Vec<Task>>), ProblemFileError> {
    if axes.is_empty() {
        return Ok((plants, vec![]));
    }
    let points: f64 = axes.iter().map(|a| a.values.len() as f64).product();
    if points * plants.len() as f64 > max_cases as f64 {
        return Err(ctx.err(
            spans[0].clone(),
            format!(
                "{} plant(s) times {points} task-setting points make {:.4e} cases, more than the limit of {max_cases} (raise it with [settings] max_cases, --max-cases or LOOPSTUDIO_MAX_CASES)",
                plants.len(),
                points * plants.len() as f64
            ),
        ));
    }
    let points = points as usize;
    let mut variants = Vec::with_capacity(points);
    let mut grid: Vec<Vec<(String, SettingValue)>> = Vec::with_capacity(points);
    for k in 0..points {
        // mixed radix, the last axis fastest
        let mut rest = k;
        let mut idx = vec![0; axes.len()];
        for (i, a) in axes.iter().enumerate().rev() {
            idx[i] = rest % a.values.len();
            rest /= a.values.len();
        }
        let mut raws: Vec<RawTask> = raw_tasks
            .iter()
            .cloned()
            .map(|mut t| {
                t.sweep = None;
                t
            })
            .collect();
        let point: Vec<(String, SettingValue)> = axes
            .iter()
            .zip(&idx)
            .map(|(a, &i)| (a.name.clone(), a.values[i].clone()))
            .collect();
        let describe = || {
            point
                .iter()
                .map(|(n, v)| format!("{n} = {}", v.text()))
                .collect::<Vec<_>>()
                .join(", ")
        };
        for ((a, &i), sp) in axes.iter().zip(&idx).zip(spans) {
            set_field(&mut raws[a.task], &a.name, &a.values[i], sp.clone())
                .map_err(|m| ctx.err(sp.clone(), format!("at {}: {m}", describe())))?;
        }
        let tasks = raws
            .iter()
            .map(|t| resolve_task(ctx, t))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| {
                ctx.err(
                    spans[0].clone(),
                    format!("at {}: {}", describe(), e.message),
                )
            })?;
        variants.push(tasks);
        grid.push(point);
    }
    let mut cases = Vec::with_capacity(points * plants.len());
    let mut seen = std::collections::HashSet::new();
    let digits: Vec<usize> = axes
        .iter()
        .map(|a| {
            id_digits(
                &a.values
                    .iter()
                    .filter_map(|v| v.as_f64())
                    .collect::<Vec<_>>(),
            )
        })
        .collect();
    for c in plants {
        for (k, point) in grid.iter().enumerate() {
            let frag = point
                .iter()
                .zip(&digits)
                .map(|((n, v), d)| v.id_fragment(n, *d))
                .collect::<Vec<_>>()
                .join("_");
            let id = format!("{}_{frag}", c.id);
            if !seen.insert(id.clone()) {
                return Err(ctx.err(
                    spans[0].clone(),
                    format!("two cases get the id '{id}': the axis values must give distinct ids"),
                ));
            }
            cases.push(Case {
                id,
                expression: c.expression.clone(),
                params: c.params.clone(),
                settings: point.clone(),
                plant_id: c.plant_id.clone(),
                plant: c.plant.clone(),
                variant: k,
            });
        }
    }
    Ok((cases, variants))
}

/// Parse and resolve a problem file's text.
pub fn parse_problem(file: &str, text: &str) -> Result<Problem, ProblemFileError> {
    let ctx = Ctx { file, text };
    let raw: RawProblem = toml::from_str(text).map_err(|e| {
        let span = e.span().unwrap_or(0..0);
        let msg = e.message().to_string();
        ctx.err(span, msg)
    })?;
    let name = raw.meta.name.get_ref().clone();
    if name.is_empty()
        || !name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(ctx.err(
            raw.meta.name.span(),
            "meta.name must be letters, digits, '-' or '_' (it names the report folder)",
        ));
    }
    let settings = resolve_settings(&ctx, &raw.settings)?;
    let (cases, axes) = resolve_cases(
        &ctx,
        raw.plants.get_ref(),
        raw.plants.span(),
        settings.max_cases,
    )?;
    let log_axes: Vec<String> = raw
        .plants
        .get_ref()
        .axes
        .iter()
        .filter(|(_, a)| a.get_ref().logspace.is_some())
        .map(|(n, _)| n.clone())
        .collect();
    let mut tasks = raw
        .tasks
        .iter()
        .map(|t| resolve_task(&ctx, t))
        .collect::<Result<Vec<_>, _>>()?;
    if tasks.is_empty() {
        return Err(ctx.err(text.len()..text.len(), "the problem has no [[tasks]]"));
    }
    let (task_axes, spans) = resolve_task_axes(&ctx, &raw.tasks, &axes)?;
    let (cases, mut variants) = expand_task_grid(
        &ctx,
        &raw.tasks,
        cases,
        &task_axes,
        &spans,
        settings.max_cases,
    )?;
    let budget = crate::design::optimal::Budget {
        max_evaluations: settings.max_evaluations,
        max_seconds: settings.max_seconds,
    };
    for t in tasks.iter_mut().chain(variants.iter_mut().flatten()) {
        if let Task::Design { spec, .. } = t.inner_mut() {
            spec.budget = budget;
        }
    }
    let report = resolve_report(&ctx, &raw.report, &task_axes, &tasks)?;
    Ok(Problem {
        name,
        description: raw.meta.description,
        settings,
        cases,
        tasks,
        task_axes,
        variants,
        report,
        axes,
        log_axes,
        source: text.to_string(),
        file: file.to_string(),
    })
}

/// `[settings]`: the budgets, each checked, with their defaults.
fn resolve_settings(ctx: &Ctx, rs: &RawSettings) -> Result<RunSettings, ProblemFileError> {
    if let Some(x) = rs.max_seconds {
        if !(x > 0.0 && x.is_finite()) {
            return Err(ctx.err(0..0, format!("[settings] max_seconds = {x} must be > 0")));
        }
    }
    for (k, v) in [
        ("max_evaluations", rs.max_evaluations),
        ("max_cases", rs.max_cases),
        ("max_samples", rs.max_samples),
    ] {
        if v == Some(0) {
            return Err(ctx.err(0..0, format!("[settings] {k} = 0 must be at least 1")));
        }
    }
    let budget = crate::design::optimal::Budget::default();
    Ok(RunSettings {
        max_evaluations: rs.max_evaluations.unwrap_or(budget.max_evaluations),
        max_seconds: rs.max_seconds.unwrap_or(budget.max_seconds),
        max_cases: rs.max_cases.unwrap_or_else(crate::limits::max_cases),
        max_samples: rs.max_samples.unwrap_or_else(crate::limits::max_samples),
    })
}

/// `[report]`: charts, the error study's axes (task-setting sweep axes, numeric), the table
/// layout and the Ms bound of the normalised tables (default: the tightest design constraint,
/// else 1.4).
fn resolve_report(
    ctx: &Ctx,
    rr: &RawReport,
    task_axes: &[TaskAxis],
    tasks: &[Task],
) -> Result<ReportSettings, ProblemFileError> {
    let errors = match &rr.errors {
        None => None,
        Some(e) => {
            let r = e.get_ref();
            let numeric = |n: &str| {
                task_axes
                    .iter()
                    .find(|a| a.name == n)
                    .map(|a| a.values.iter().all(|v| v.as_f64().is_some()))
            };
            match numeric(&r.against) {
                Some(true) => {}
                Some(false) => {
                    return Err(ctx.err(
                        e.span(),
                        format!("errors.against = '{}': the axis must be numeric", r.against),
                    ))
                }
                None => {
                    return Err(ctx.err(
                        e.span(),
                        format!(
                            "errors.against = '{}': not a task-setting sweep axis ([tasks.sweep])",
                            r.against
                        ),
                    ))
                }
            }
            if let Some(o) = &r.over {
                if o == &r.against || numeric(o).is_none() {
                    return Err(ctx.err(
                        e.span(),
                        format!("errors.over = '{o}': expected another task-setting sweep axis"),
                    ));
                }
            }
            Some(ErrorChart {
                against: r.against.clone(),
                over: r.over.clone(),
            })
        }
    };
    let table = match &rr.table {
        None => TableLayout::Long,
        Some(t) => match t.get_ref().as_str() {
            "long" => TableLayout::Long,
            "wide" => TableLayout::Wide,
            other => {
                return Err(ctx.err(
                    t.span(),
                    format!("[report] table = \"{other}\": expected \"long\" or \"wide\""),
                ))
            }
        },
    };
    let ms_bound = match &rr.ms_bound {
        Some(b) if !(*b.get_ref() > 1.0 && b.get_ref().is_finite()) => {
            return Err(ctx.err(
                b.span(),
                format!("[report] ms_bound = {}: expected a number > 1", b.get_ref()),
            ))
        }
        Some(b) => *b.get_ref(),
        None => design_ms_bound(tasks).unwrap_or(1.4),
    };
    let list_limit = match &rr.list_limit {
        Some(v) if *v.get_ref() < 1 => {
            return Err(ctx.err(
                v.span(),
                format!(
                    "[report] list_limit = {}: expected a whole number >= 1",
                    v.get_ref()
                ),
            ))
        }
        Some(v) => *v.get_ref() as usize,
        None => LIST_LIMIT,
    };
    Ok(ReportSettings {
        charts: rr.charts.unwrap_or(true),
        case_charts: rr.case_charts.unwrap_or(12),
        errors,
        table,
        ms_bound,
        list_limit,
    })
}

/// The tightest `ms<=` constraint of the design tasks.
fn design_ms_bound(tasks: &[Task]) -> Option<f64> {
    tasks
        .iter()
        .filter_map(|t| match t.inner() {
            Task::Design { spec, .. } => Some(&spec.constraints),
            _ => None,
        })
        .flatten()
        .filter(|c| c.quantity == crate::design::problem::Quantity::Ms)
        .map(|c| c.bound)
        .min_by(f64::total_cmp)
}

/// Split a CSV line with double-quoted fields.
fn split_csv(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    for ch in line.chars() {
        match ch {
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(std::mem::take(&mut cur)),
            _ => cur.push(ch),
        }
    }
    out.push(cur);
    out
}

/// A short, stable hash of the problem text (FNV-1a, hex).
pub fn text_hash(text: &str) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn case_ids_are_short_decimals_that_tell_the_values_apart() {
        assert_eq!(id_num(0.177827941004, 4), "0.1778");
        assert_eq!(id_num(10.0, 4), "10");
        assert_eq!(id_num(-0.5, 4), "-0.5");
        assert_eq!(id_num(0.0, 4), "0");
        let vals = [0.1, 0.177827941004, 0.316227766017, 1.0];
        assert_eq!(id_digits(&vals), 4);
        // a collision at 4 digits takes more
        assert_eq!(id_digits(&[1.00001, 1.00002]), 6);
        assert_eq!(id_num(1.00002, 6), "1.00002");
        assert_eq!(id_digits(&[1.0, 1.0]), 4);
    }

    #[test]
    fn template_case_ids_read_name_equals_value() {
        let p = parse_problem(
            "t.toml",
            "[meta]\nname = \"t\"\n[plants]\ntemplate = \"exp(-{theta}s)/({tau}s+1)\"\naxes.theta = { logspace = [0.1, 10.0, 5] }\naxes.tau = { values = [1.0, 2.5] }\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\n",
        )
        .unwrap();
        let ids: Vec<&str> = p.cases.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(ids[0], "tau=1_theta=0.1");
        assert_eq!(ids[1], "tau=1_theta=0.3162");
        assert_eq!(ids[9], "tau=2.5_theta=10");
        assert_eq!(p.log_axes, vec!["theta".to_string()]);
        assert_eq!(p.report.table, TableLayout::Long);
        assert_eq!(p.report.ms_bound, 1.4);
    }
}
