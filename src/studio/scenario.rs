//! Scenario problems: a list of controllers run on one process (linear or nonlinear) through a
//! schedule of set-point and load changes with measurement noise, scored side by side: the
//! studio's controller benchmark (issue 11, METHODS 18.3 and 19.4).
//!
//! ```toml
//! [meta]
//! name = "tank-benchmark"
//! [process]
//! model = "tank"                        # tank | cstr-a | cstr-b, or file = "processes/x.toml"
//! # params = { c = 1.2 }                # parameter overrides of a process file
//! [[tasks]]
//! kind = "scenario"
//! ts = 0.05                             # controller sample period
//! duration = 120.0
//! setpoints = "0:1,1:3,41:1"            # t:value pairs; the first value is the start
//! load = "step:t=81,size=0.2"           # at the plant input, in the units of u
//! noise = 0.0                           # measurement noise (standard deviation)
//! u_limits = [0.0, 3.0]
//! range = [0.25, 4.0]                   # operating range of the output (scheduling)
//! design_at = 1.0                       # operating point of the fixed linear designs
//! controllers = ["local-imc:lambda=1,structure=pi", "nonlinear-pid:lambda=1",
//!                "nonlinear-imc:lambda=1", "rule:simc", "pid:kc=1,ti=2"]
//! ```
//!
//! The run starts at the equilibrium whose output is the first set point. Metrics per
//! controller (all on the sample grid, `e = r - y` with the measured `y`): IAE and ISE over the
//! run; the total variation of `u`; samples whose `u` left the limits; per set-point change the
//! settling time into `settle_band` times the step (at least 3 noise deviations) and staying
//! there until the next change;
//! per load change the peak deviation `max |r - y|` until the next change. A controller that
//! cannot be built on this process, or whose loop diverges, is an outcome with its reason.

use crate::controller::sampled::{sampled, Control};
use crate::controller::Controller;
use crate::design::rules::{tune, Rule, Structure, TuneOptions, TuneOutcome};
use crate::model::Plant;
use crate::nlcontrol::{
    design_gain_schedule, GainDesign, NonlinearImc, NonlinearImcSettings, NonlinearPid, Scheduling,
};
use crate::process::manifold::{equilibrium_at, trace_manifold};
use crate::process::{linearize, Cstr, LevelTank, OdeProcess, Process};
/// The trace a scenario result carries (the engine's), for the report's charts.
pub use crate::sim::engine::Trace;
use crate::sim::engine::{simulate_loop, LoopSettings, Scenario, Schedule};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

/// A scenario-problem error (the message names the field and the value).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ScenarioError {
    pub file: String,
    pub message: String,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawMeta {
    name: String,
    description: Option<String>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct RawProcess {
    model: Option<String>,
    file: Option<String>,
    params: Option<BTreeMap<String, f64>>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct RawScenarioTask {
    kind: String,
    ts: f64,
    duration: f64,
    setpoints: String,
    load: Option<String>,
    noise: Option<f64>,
    seed: Option<u64>,
    u_limits: Option<(f64, f64)>,
    range: (f64, f64),
    design_at: Option<f64>,
    settle_band: Option<f64>,
    controllers: Vec<String>,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawReportSettings {
    charts: Option<bool>,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct RawScenarioProblem {
    meta: RawMeta,
    process: RawProcess,
    tasks: Vec<RawScenarioTask>,
    report: Option<RawReportSettings>,
    /// Axes of a sweep: a process parameter each, or a `{name}` placeholder in the controllers.
    sweep: Option<BTreeMap<String, Vec<f64>>>,
}

/// How one controller of a scenario is made.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "kebab-case", tag = "kind")]
pub enum ControllerEntry {
    /// A fixed controller SPEC (`pid:...`, `pi:...`, `tf:...`).
    Fixed { spec: String },
    /// A tuning rule applied to the local model at `design_at`.
    Rule { rule: String, pid: bool },
    /// The desired-response (METHODS 14) design on the local model at `design_at`, derivative on
    /// the measurement.
    LocalImc { lambda: f64, pid: bool },
    /// The scheduled PID of METHODS 18.1.
    NonlinearPid {
        lambda: f64,
        pid: bool,
        scheduling: Scheduling,
    },
    /// The nonlinear IMC of METHODS 18.2.
    NonlinearImc { lambda: f64 },
    /// The chain of METHODS 13.3 on the process itself: a biased relay of amplitude `h` (bias
    /// `bias`, default 0.2 h) at the equilibrium at `design_at` for `duration`, sampled at 0.01
    /// (RK4 at 1e-3); the `(n, m)` model identified from the record; the weighted-ISE PID with
    /// the maximum-gain-margin criterion (METHODS 13.1) designed on it.
    IdentifiedWisePid {
        h: f64,
        bias: Option<f64>,
        duration: f64,
        n: usize,
        m: usize,
        /// Also a square-element test (METHODS 11.2) with this `kq` (umax = 10 h): its static
        /// point's `y/u` is a second estimate of `G(0)` for type I, its cycle the minimum point
        /// for types II and III.
        kq: Option<f64>,
    },
    /// Receding-horizon MPC on the process's local model (METHODS 19.2), linearised once at the
    /// start or every sample; `qdmc` adds the nonlinear free response (METHODS 19.3). `ts`
    /// overrides the task's sample period.
    Mpc {
        qdmc: bool,
        p: usize,
        m: usize,
        lambda: f64,
        du_max: Option<f64>,
        kalman: bool,
        successive: bool,
        ts: Option<f64>,
    },
}

impl ControllerEntry {
    /// The sample period this controller runs at.
    pub fn ts(&self, task_ts: f64) -> f64 {
        match self {
            ControllerEntry::Mpc { ts: Some(t), .. } => *t,
            _ => task_ts,
        }
    }
}

fn parse_mpc(spec: &str, qdmc: bool, body: &str) -> Result<ControllerEntry, String> {
    let (mut p, mut m, mut lambda, mut du_max, mut ts) = (None, None, None, None, None);
    let mut kalman = qdmc;
    let mut successive = qdmc;
    for (k, v) in kv(spec, body)? {
        let whole = |v: &str| -> Result<usize, String> {
            v.parse::<usize>().ok().filter(|n| *n >= 1).ok_or_else(|| {
                format!("controller '{spec}': {k} = '{v}' must be a whole number >= 1")
            })
        };
        match k.as_str() {
            "p" => p = Some(whole(&v)?),
            "m" => m = Some(whole(&v)?),
            "lambda" => lambda = Some(num_of(spec, "lambda", &v)?),
            "du_max" => du_max = Some(num_of(spec, "du_max", &v)?),
            "ts" => ts = Some(num_of(spec, "ts", &v)?),
            "observer" => {
                kalman = match v.as_str() {
                    "dmc" => false,
                    "kalman" => true,
                    o => return Err(format!("controller '{spec}': observer = '{o}' (expected dmc or kalman)")),
                }
            }
            "linearisation" if !qdmc => {
                successive = match v.as_str() {
                    "fixed" => false,
                    "successive" => true,
                    o => return Err(format!("controller '{spec}': linearisation = '{o}' (expected fixed or successive)")),
                }
            }
            o => {
                return Err(format!(
                    "controller '{spec}': key '{o}' does not belong to {} (allowed: p, m, lambda, du_max, ts, observer{})",
                    if qdmc { "qdmc" } else { "mpc" },
                    if qdmc { "" } else { ", linearisation" }
                ))
            }
        }
    }
    let (Some(p), Some(m), Some(lambda)) = (p, m, lambda) else {
        return Err(format!(
            "controller '{spec}': needs p=.., m=.. and lambda=.."
        ));
    };
    if m > p {
        return Err(format!(
            "controller '{spec}': m = {m} must not exceed p = {p}"
        ));
    }
    Ok(ControllerEntry::Mpc {
        qdmc,
        p,
        m,
        lambda,
        du_max,
        kalman,
        successive,
        ts,
    })
}

/// A resolved scenario task.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScenarioTask {
    pub ts: f64,
    pub duration: f64,
    pub setpoint: Schedule,
    pub load: Schedule,
    pub noise: f64,
    pub seed: u64,
    pub u_limits: Option<(f64, f64)>,
    pub range: (f64, f64),
    pub design_at: f64,
    pub settle_band: f64,
    /// `(label as written, entry)`.
    pub controllers: Vec<(String, ControllerEntry)>,
}

/// A resolved scenario problem.
pub struct ScenarioProblem {
    pub name: String,
    pub description: String,
    pub process_label: String,
    pub process: Arc<dyn Process>,
    pub task: ScenarioTask,
    pub charts: bool,
    /// A sweep's cases (`name=value,...`, the problem of each); empty without a `[sweep]`.
    pub cases: Vec<(String, ScenarioProblem)>,
}

/// Whether a problem file is a scenario problem (it has a `[process]` table).
pub fn is_scenario_file(text: &str) -> bool {
    text.parse::<toml::Table>()
        .map(|t| t.contains_key("process"))
        .unwrap_or(false)
}

fn kv(spec: &str, body: &str) -> Result<Vec<(String, String)>, String> {
    body.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|item| {
            item.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| format!("controller '{spec}': '{item}' is not KEY=VALUE"))
        })
        .collect()
}

fn num_of(spec: &str, k: &str, v: &str) -> Result<f64, String> {
    let x: f64 = v
        .parse()
        .map_err(|_| format!("controller '{spec}': {k} = '{v}' is not a number"))?;
    if !(x > 0.0 && x.is_finite()) {
        return Err(format!(
            "controller '{spec}': {k} = {x} must be > 0 and finite"
        ));
    }
    Ok(x)
}

fn structure_of(spec: &str, v: &str) -> Result<bool, String> {
    match v {
        "pi" => Ok(false),
        "pid" => Ok(true),
        o => Err(format!(
            "controller '{spec}': structure = '{o}' (expected pi or pid)"
        )),
    }
}

/// Parse one controller entry of a scenario task.
pub fn parse_entry(spec: &str) -> Result<ControllerEntry, String> {
    let (head, body) = spec.split_once(':').unwrap_or((spec, ""));
    let mut lambda = None;
    let mut pid = true;
    let mut scheduling = None;
    let allowed: &[&str] = match head {
        "rule" => {
            let rule = body.split(',').next().unwrap_or("").trim();
            Rule::parse(rule)
                .ok_or_else(|| format!("controller '{spec}': unknown rule '{rule}'"))?;
            let pid = match body.split_once(',') {
                Some((_, rest)) => match kv(spec, rest)?.as_slice() {
                    [(k, v)] if k == "structure" => structure_of(spec, v)?,
                    [] => true,
                    _ => {
                        return Err(format!(
                            "controller '{spec}': only structure=pi|pid after the rule"
                        ))
                    }
                },
                None => true,
            };
            return Ok(ControllerEntry::Rule {
                rule: rule.to_string(),
                pid,
            });
        }
        "mpc" => return parse_mpc(spec, false, body),
        "qdmc" => return parse_mpc(spec, true, body),
        "identified-wise-pid" => return parse_identified(spec, body),
        "local-imc" | "nonlinear-imc" => &["lambda", "structure"],
        "nonlinear-pid" => &["lambda", "structure", "scheduling", "tau"],
        _ => {
            Controller::parse(spec).map_err(|e| format!("controller '{spec}': {e}"))?;
            return Ok(ControllerEntry::Fixed {
                spec: spec.to_string(),
            });
        }
    };
    let mut tau = None;
    for (k, v) in kv(spec, body)? {
        match k.as_str() {
            k if !allowed.contains(&k) => {
                return Err(format!(
                    "controller '{spec}': key '{k}' does not belong to {head} (allowed: {})",
                    allowed.join(", ")
                ))
            }
            "lambda" => lambda = Some(num_of(spec, "lambda", &v)?),
            "tau" => tau = Some(num_of(spec, "tau", &v)?),
            "structure" => pid = structure_of(spec, &v)?,
            _ => scheduling = Some(v),
        }
    }
    let lambda = lambda.ok_or_else(|| format!("controller '{spec}': needs lambda=..."))?;
    Ok(match head {
        "local-imc" => ControllerEntry::LocalImc { lambda, pid },
        "nonlinear-imc" => ControllerEntry::NonlinearImc { lambda },
        _ => ControllerEntry::NonlinearPid {
            lambda,
            pid,
            scheduling: match scheduling.as_deref() {
                None | Some("filtered") => Scheduling::FilteredOutput {
                    tau: tau.unwrap_or(lambda / 2.0),
                },
                Some("output") => Scheduling::Output,
                Some("setpoint") => Scheduling::Setpoint,
                Some(o) => {
                    return Err(format!(
                        "controller '{spec}': scheduling = '{o}' (expected filtered, output or setpoint)"
                    ))
                }
            },
        },
    })
}

/// `identified-wise-pid:h=..[,bias=..][,duration=60][,n=2][,m=1][,kq=..]`.
fn parse_identified(spec: &str, body: &str) -> Result<ControllerEntry, String> {
    let (mut h, mut bias, mut duration, mut n, mut m) = (None, None, 60.0, 2usize, 1usize);
    let mut kq = None;
    for (k, v) in kv(spec, body)? {
        let x = num_of(spec, &k, &v)?;
        match k.as_str() {
            "h" => h = Some(x),
            "bias" => bias = Some(x),
            "kq" if x > 0.0 => kq = Some(x),
            "kq" => return Err(format!("controller '{spec}': kq = {v} must be > 0")),
            "duration" => duration = x,
            "n" | "m" => {
                if !(x >= 0.0 && x.fract() == 0.0 && x <= 3.0) {
                    return Err(format!("controller '{spec}': {k} = {v} must be 0..3"));
                }
                if k == "n" {
                    n = x as usize;
                } else {
                    m = x as usize;
                }
            }
            _ => {
                return Err(format!(
                    "controller '{spec}': key '{k}' does not belong to identified-wise-pid (allowed: h, bias, duration, n, m, kq)"
                ))
            }
        }
    }
    let h = h.ok_or_else(|| format!("controller '{spec}': needs h=... (the relay amplitude)"))?;
    if !(h > 0.0) || !(duration > 0.0) || n == 0 || m >= n {
        return Err(format!(
            "controller '{spec}': needs h > 0, duration > 0 and 0 <= m < n <= 3"
        ));
    }
    Ok(ControllerEntry::IdentifiedWisePid {
        h,
        bias,
        duration,
        n,
        m,
        kq,
    })
}

/// `"t:v,t:v,..."`: the first value is the start.
pub fn parse_setpoints(s: &str) -> Result<Schedule, String> {
    let mut steps = Vec::new();
    for item in s.split(',').map(str::trim).filter(|x| !x.is_empty()) {
        let (t, v) = item
            .split_once(':')
            .ok_or_else(|| format!("setpoints '{s}': '{item}' is not T:VALUE"))?;
        let t: f64 = t
            .trim()
            .parse()
            .map_err(|_| format!("setpoints '{s}': time '{t}' is not a number"))?;
        let v: f64 = v
            .trim()
            .parse()
            .map_err(|_| format!("setpoints '{s}': value '{v}' is not a number"))?;
        if !(t.is_finite() && v.is_finite() && t >= 0.0) {
            return Err(format!(
                "setpoints '{s}': '{item}' needs a finite time >= 0 and value"
            ));
        }
        if steps.last().is_some_and(|&(tp, _)| t <= tp) {
            return Err(format!("setpoints '{s}': times must increase ('{item}')"));
        }
        steps.push((t, v));
    }
    let Some(&(_, first)) = steps.first() else {
        return Err(format!("setpoints '{s}': at least one T:VALUE"));
    };
    Ok(Schedule {
        initial: first,
        steps: steps.into_iter().skip(1).collect(),
        ramps: vec![],
    })
}

/// `"step:t=..,size=.."`.
pub fn parse_load(s: &str) -> Result<Schedule, String> {
    // several steps, `;`-separated, add up
    if s.contains(';') {
        let mut out = Schedule::constant(0.0);
        let mut level = 0.0;
        let mut last = f64::NEG_INFINITY;
        for part in s.split(';').map(str::trim).filter(|p| !p.is_empty()) {
            let one = parse_load(part)?;
            let (t, size) = one.steps[0];
            if t <= last {
                return Err(format!("load '{s}': the steps must be in increasing time"));
            }
            last = t;
            level += size;
            out.steps.push((t, level));
        }
        return Ok(out);
    }
    let body = s
        .strip_prefix("step:")
        .ok_or_else(|| format!("load '{s}': expected step:t=T,size=S"))?;
    let (mut t, mut size) = (None, None);
    for (k, v) in kv(s, body)? {
        let x: f64 = v
            .parse()
            .map_err(|_| format!("load '{s}': {k} = '{v}' is not a number"))?;
        if !x.is_finite() {
            return Err(format!("load '{s}': {k} must be finite"));
        }
        match k.as_str() {
            "t" => t = Some(x),
            "size" => size = Some(x),
            o => return Err(format!("load '{s}': unknown key '{o}' (t, size)")),
        }
    }
    match (t, size) {
        (Some(t), Some(size)) if t >= 0.0 => Ok(Schedule::step(t, size, 0.0)),
        _ => Err(format!("load '{s}': needs t >= 0 and size")),
    }
}

fn resolve_process(raw: &RawProcess, dir: &Path) -> Result<(String, Arc<dyn Process>), String> {
    let params: Vec<(String, f64)> = raw.params.clone().unwrap_or_default().into_iter().collect();
    match (&raw.model, &raw.file) {
        (Some(m), None) => {
            let cstr = |mut c: Cstr| -> Result<Arc<dyn Process>, String> {
                for (k, v) in &params {
                    let slot = match k.to_lowercase().as_str() {
                        "da" => &mut c.da,
                        "gamma" => &mut c.gamma,
                        "b" => &mut c.b,
                        "beta" => &mut c.beta,
                        "measurement_delay" => &mut c.measurement_delay,
                        o => {
                            return Err(format!(
                                "[process] params: '{o}' is not a parameter of {m} (Da, gamma, B, beta, measurement_delay)"
                            ))
                        }
                    };
                    if !(v.is_finite() && *v >= 0.0) {
                        return Err(format!(
                            "[process] params: {k} = {v} must be finite and >= 0"
                        ));
                    }
                    *slot = *v;
                }
                if !(c.da > 0.0 && c.b > 0.0 && c.beta > 0.0 && c.gamma > 0.0) {
                    return Err("[process] params: Da, gamma, B and beta must be > 0".into());
                }
                Ok(Arc::new(c))
            };
            if !params.is_empty() && !m.starts_with("cstr") {
                return Err(format!(
                    "[process] params: the bundled {m} takes no overrides here; write a process file"
                ));
            }
            let p: Arc<dyn Process> = match m.as_str() {
                "tank" => Arc::new(LevelTank::default()),
                "cstr-a" => cstr(Cstr::set_a())?,
                "cstr-b" => cstr(Cstr::set_b())?,
                o => {
                    return Err(format!(
                        "[process] model = '{o}' (expected tank, cstr-a, cstr-b)"
                    ))
                }
            };
            Ok((m.clone(), p))
        }
        (None, Some(f)) => {
            let path = dir.join(f);
            let p = OdeProcess::load(&path, &params).map_err(|e| format!("[process] file: {e}"))?;
            Ok((f.clone(), Arc::new(p)))
        }
        _ => Err("[process]: give exactly one of model = \"...\" or file = \"...\"".into()),
    }
}

fn resolve_task(t: RawScenarioTask) -> Result<ScenarioTask, String> {
    if t.kind != "scenario" {
        return Err(format!(
            "[[tasks]] kind = '{}': a problem with [process] takes scenario tasks",
            t.kind
        ));
    }
    for (f, v) in [("ts", t.ts), ("duration", t.duration)] {
        if !(v > 0.0 && v.is_finite()) {
            return Err(format!("[[tasks]] {f} = {v}: must be > 0 and finite"));
        }
    }
    let noise = t.noise.unwrap_or(0.0);
    if !(noise >= 0.0 && noise.is_finite()) {
        return Err(format!(
            "[[tasks]] noise = {noise}: must be >= 0 and finite"
        ));
    }
    if let Some((a, b)) = t.u_limits {
        if a.partial_cmp(&b) != Some(std::cmp::Ordering::Less) {
            return Err(format!("[[tasks]] u_limits = [{a}, {b}]: needs min < max"));
        }
    }
    let (lo, hi) = t.range;
    if !(lo < hi && lo.is_finite() && hi.is_finite()) {
        return Err(format!(
            "[[tasks]] range = [{lo}, {hi}]: needs finite lo < hi"
        ));
    }
    let band = t.settle_band.unwrap_or(0.02);
    if !(band > 0.0 && band < 1.0) {
        return Err(format!("[[tasks]] settle_band = {band}: must be in (0, 1)"));
    }
    if t.controllers.is_empty() {
        return Err("[[tasks]] controllers: at least one".into());
    }
    if let Some(a) = t.design_at {
        if !a.is_finite() {
            return Err(format!("[[tasks]] design_at = {a}: must be finite"));
        }
    }
    let setpoint = parse_setpoints(&t.setpoints)?;
    let controllers = t
        .controllers
        .iter()
        .map(|s| parse_entry(s).map(|e| (s.clone(), e)))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(ScenarioTask {
        ts: t.ts,
        duration: t.duration,
        design_at: t.design_at.unwrap_or(setpoint.initial),
        load: t
            .load
            .as_deref()
            .map(parse_load)
            .transpose()?
            .unwrap_or_default(),
        setpoint,
        noise,
        seed: t.seed.unwrap_or(1),
        u_limits: t.u_limits,
        range: t.range,
        settle_band: band,
        controllers,
    })
}

/// Parse a scenario problem (`dir` resolves a process file).
pub fn parse_scenario(
    file: &str,
    text: &str,
    dir: &Path,
) -> Result<ScenarioProblem, ScenarioError> {
    let err = |message: String| ScenarioError {
        file: file.to_string(),
        message,
    };
    let raw: RawScenarioProblem = toml::from_str(text).map_err(|e| err(e.to_string()))?;
    let (process_label, process) = resolve_process(&raw.process, dir).map_err(err)?;
    let mut tasks = raw.tasks.into_iter();
    let (Some(task), None) = (tasks.next(), tasks.next()) else {
        return Err(err(
            "a scenario problem has exactly one [[tasks]] of kind = \"scenario\"".into(),
        ));
    };
    let charts = raw.report.and_then(|r| r.charts).unwrap_or(true);
    let cases = match &raw.sweep {
        None => vec![],
        Some(axes) => {
            sweep_cases(axes, &raw.process, &task, dir, &raw.meta.name, charts).map_err(err)?
        }
    };
    // the base problem: the first case's controllers when they hold placeholders
    let base_task = match cases.first() {
        Some((_, c)) => c.task.clone(),
        None => resolve_task(task).map_err(err)?,
    };
    Ok(ScenarioProblem {
        name: raw.meta.name,
        description: raw.meta.description.unwrap_or_default(),
        process_label,
        process,
        task: base_task,
        charts,
        cases,
    })
}

/// The cases of a `[sweep]`: the cartesian product of the axes (the last axis fastest). An axis
/// named in a controller as `{name}` is substituted there; any other axis overrides the process
/// parameter of that name (`resolve_process` refuses unknown ones).
fn sweep_cases(
    axes: &BTreeMap<String, Vec<f64>>,
    process: &RawProcess,
    task: &RawScenarioTask,
    dir: &Path,
    name: &str,
    charts: bool,
) -> Result<Vec<(String, ScenarioProblem)>, String> {
    let mut total = 1usize;
    for (k, v) in axes {
        if v.is_empty() || v.iter().any(|x| !x.is_finite()) {
            return Err(format!("[sweep] {k}: needs at least one finite value"));
        }
        total = total.saturating_mul(v.len());
    }
    if total > 10_000 {
        return Err(format!(
            "[sweep]: {total} cases; a scenario sweep takes at most 10000"
        ));
    }
    let names: Vec<&String> = axes.keys().collect();
    let placeholder = |k: &str| {
        task.controllers
            .iter()
            .any(|c| c.contains(&format!("{{{k}}}")))
    };
    let mut out = Vec::with_capacity(total);
    for i in 0..total {
        let mut rest = i;
        let mut values = vec![0.0; names.len()];
        for (j, k) in names.iter().enumerate().rev() {
            let v = &axes[*k];
            values[j] = v[rest % v.len()];
            rest /= v.len();
        }
        let mut pr = process.clone();
        let mut tk = task.clone();
        let mut params = pr.params.clone().unwrap_or_default();
        for (k, v) in names.iter().zip(&values) {
            if placeholder(k) {
                for c in &mut tk.controllers {
                    *c = c.replace(&format!("{{{k}}}"), &v.to_string());
                }
            } else {
                params.insert((*k).clone(), *v);
            }
        }
        pr.params = Some(params);
        let label = names
            .iter()
            .zip(&values)
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(",");
        let (process_label, proc_) =
            resolve_process(&pr, dir).map_err(|e| format!("[sweep] case {label}: {e}"))?;
        let task = resolve_task(tk).map_err(|e| format!("[sweep] case {label}: {e}"))?;
        out.push((
            label,
            ScenarioProblem {
                name: name.to_string(),
                description: String::new(),
                process_label,
                process: proc_,
                task,
                charts,
                cases: vec![],
            },
        ));
    }
    Ok(out)
}

/// One controller's run and its scores.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScenarioResult {
    pub label: String,
    pub entry: ControllerEntry,
    /// `ok`, `diverged` or `failed`.
    pub status: String,
    pub reason: Option<String>,
    pub iae: Option<f64>,
    pub ise: Option<f64>,
    pub total_variation_u: Option<f64>,
    pub constraint_violations: usize,
    pub saturated_samples: usize,
    pub fallbacks: usize,
    /// `(t of the change, settling time or None)` per set-point change.
    pub settling_times: Vec<(f64, Option<f64>)>,
    /// `(t of the change, max |r - y| until the next change)` per load change.
    pub peak_deviations: Vec<(f64, f64)>,
    /// The QP statistics of a predictive controller.
    pub qp: Option<crate::numeric::qp::QpStats>,
    /// Segment starts (0, then every set-point change) at whose end the mean
    /// `|r - y|` over the last fifth of the segment exceeds the tolerance: the controller did
    /// not hold the set point there. Tolerance: the settling band of the largest set-point
    /// step, and at least 3 noise standard deviations.
    pub not_held: Vec<f64>,
    /// How an identified controller was made (experiment, model, design).
    pub derivation: Option<Derivation>,
    /// The sweep case (`name=value,...`); absent without a `[sweep]`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub case: Option<String>,
    #[serde(skip)]
    pub trace: Option<Trace>,
}

/// The experiment, the identified model and the design behind an `identified-wise-pid`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Derivation {
    /// The equilibrium the relay ran around.
    pub x_e: Vec<f64>,
    pub u_e: f64,
    pub y_e: f64,
    /// Relay levels as deviations from `u_e`.
    pub relay_high: f64,
    pub relay_low: f64,
    pub relay_period: f64,
    pub relay_amplitude: f64,
    /// `mean y / mean u` over whole periods of the record.
    pub dc_ratio: Option<f64>,
    /// The identified model (the delay included) and the exact linearisation at the same point.
    pub identified: String,
    pub linearisation: String,
    pub identified_static_gain: Option<f64>,
    pub linearisation_static_gain: Option<f64>,
    /// The period of the identified model under the same relay against the record's (< 2 %).
    pub predicted_period_error: Option<f64>,
    pub controller_spec: String,
    /// `Kc / Kc_lo` and `Kc_hi / Kc` by the independent loop analysis (equal at the optimum).
    pub gain_margin_lower: Option<f64>,
    pub gain_margin_upper: Option<f64>,
    /// `ISE_setpoint + ISE_load` of the design on the identified model.
    pub design_objective: Option<f64>,
    /// The square-element test: its `kq`, the static point's `y/u` (type I: `G(0)`), or the
    /// frequency of its cycle (types II, III: the minimum point).
    pub square_kq: Option<f64>,
    pub square_dc_gain: Option<f64>,
    pub square_frequency: Option<f64>,
    #[serde(skip)]
    pub square_record: Option<crate::sim::experiment::ExperimentRecord>,
    #[serde(skip)]
    pub record: Option<crate::sim::experiment::ExperimentRecord>,
    #[serde(skip)]
    pub models: Option<(Plant, Plant)>,
}

/// The local model at output `sigma`, with the equilibrium.
fn local_at(
    p: &dyn Process,
    sigma: f64,
    range: (f64, f64),
) -> Result<(Vec<f64>, f64, Plant), String> {
    let m = trace_manifold(p, range.0.min(sigma), range.1.max(sigma), 100)
        .map_err(|e| e.to_string())?;
    let near = m
        .points
        .iter()
        .min_by(|a, b| (a.y - sigma).abs().total_cmp(&(b.y - sigma).abs()))
        .ok_or("empty manifold")?;
    let (x, u) = equilibrium_at(p, sigma, &near.x, near.u).map_err(|e| e.to_string())?;
    let g = linearize(p, &x, u).plant().map_err(|e| e.to_string())?;
    Ok((x, u, g))
}

fn with_limits(mut c: Controller, limits: Option<(f64, f64)>) -> Controller {
    if let Controller::Pid(p) = &mut c {
        if p.limits.is_none() {
            p.limits = limits;
        }
    }
    c
}

fn build_mpc(
    p: &ScenarioProblem,
    e: &ControllerEntry,
    x0: &[f64],
    u0: f64,
) -> Result<Box<dyn Control>, String> {
    use crate::mpc::{Linearisation, Mpc, MpcSettings, ObserverKind, Qdmc};
    let ControllerEntry::Mpc {
        qdmc,
        p: ph,
        m,
        lambda,
        du_max,
        kalman,
        successive,
        ..
    } = e
    else {
        return Err("not an MPC entry".into());
    };
    let mut s = MpcSettings::new(e.ts(p.task.ts), *ph, *m, *lambda);
    if let Some((lo, hi)) = p.task.u_limits {
        s.u_min = lo;
        s.u_max = hi;
    }
    if let Some(d) = du_max {
        s.du_max = *d;
    }
    let observer = if *kalman {
        ObserverKind::Kalman {
            qx: 1e-6,
            qd: 1e-2,
            rv: if p.task.noise > 0.0 {
                p.task.noise.powi(2)
            } else {
                1e-4
            },
            disturbance: crate::mpc::DisturbanceModel::Auto,
        }
    } else {
        ObserverKind::Dmc
    };
    let proc = Arc::clone(&p.process);
    Ok(if *qdmc {
        Box::new(Qdmc::new(proc, x0, u0, observer, s, 10).map_err(|e| e.to_string())?)
    } else {
        let lin = if *successive {
            Linearisation::Successive
        } else {
            Linearisation::Fixed
        };
        Box::new(Mpc::for_process(proc, x0, u0, lin, observer, s, 10).map_err(|e| e.to_string())?)
    })
}

fn build(
    p: &ScenarioProblem,
    e: &ControllerEntry,
    x0: &[f64],
    u0: f64,
) -> Result<Box<dyn Control>, String> {
    let t = &p.task;
    let proc = p.process.as_ref();
    let not_sampled =
        || "the controller has no sampled realisation (a pure derivative?)".to_string();
    match e {
        ControllerEntry::Fixed { spec } => {
            let c = with_limits(
                Controller::parse(spec).map_err(|e| e.to_string())?,
                t.u_limits,
            );
            sampled(&c, t.ts).ok_or_else(not_sampled)
        }
        ControllerEntry::Rule { rule, pid } => {
            let (_, _, g) = local_at(proc, t.design_at, t.range)?;
            let rule = Rule::parse(rule).ok_or("unknown rule")?;
            let o = TuneOptions {
                structure: if *pid { Structure::Pid } else { Structure::Pi },
                ..TuneOptions::default()
            };
            match tune(&g, rule, &o).map_err(|e| e.to_string())? {
                TuneOutcome::Tuned(tn) => {
                    let c = with_limits(Controller::Pid(tn.pid.clone()), t.u_limits);
                    sampled(&c, t.ts).ok_or_else(not_sampled)
                }
                TuneOutcome::NotApplicable { reason, .. } => Err(reason),
            }
        }
        ControllerEntry::LocalImc { lambda, pid } => {
            let (_, _, g) = local_at(proc, t.design_at, t.range)?;
            let (kp, ki, kd) = GainDesign::Imc {
                lambda: *lambda,
                pid: *pid,
            }
            .gains(&g)?;
            // derivative on the measurement (c = 0), as the scheduled PID of METHODS 18.1: the
            // two differ only by the scheduling
            let mut c = crate::controller::Pid::ideal(kp, kp / ki, kd / kp, 10.0)
                .map_err(|e| e.to_string())?
                .with_weights(1.0, 0.0);
            c.limits = t.u_limits;
            sampled(&Controller::Pid(c), t.ts).ok_or_else(not_sampled)
        }
        ControllerEntry::NonlinearPid {
            lambda,
            pid,
            scheduling,
        } => {
            let s = design_gain_schedule(
                proc,
                t.range.0,
                t.range.1,
                21,
                &GainDesign::Imc {
                    lambda: *lambda,
                    pid: *pid,
                },
            )
            .map_err(|e| e.to_string())?;
            Ok(Box::new(
                NonlinearPid::new(s, *scheduling, t.ts, t.u_limits).map_err(|e| e.to_string())?,
            ))
        }
        ControllerEntry::Mpc { .. } => build_mpc(p, e, x0, u0),
        ControllerEntry::IdentifiedWisePid {
            h,
            bias,
            duration,
            n,
            m,
            kq,
        } => identified_wise(p, *h, *bias, *duration, (*n, *m), *kq).map(|(c, _)| c),
        ControllerEntry::NonlinearImc { lambda } => Ok(Box::new(
            NonlinearImc::new(
                Arc::clone(&p.process),
                NonlinearImcSettings {
                    lambda: *lambda,
                    ts: t.ts,
                    range: t.range,
                    limits: t.u_limits,
                    scheduling: None,
                    max_step: None,
                },
            )
            .map_err(|e| e.to_string())?,
        )),
    }
}

/// METHODS 13.3 on the process: relay experiment at `design_at`, identification, weighted-ISE
/// PID with the maximum-gain-margin `Kc` (see [`ControllerEntry::IdentifiedWisePid`]).
fn identified_wise(
    p: &ScenarioProblem,
    h: f64,
    bias: Option<f64>,
    duration: f64,
    (n, m): (usize, usize),
    kq: Option<f64>,
) -> Result<(Box<dyn Control>, Derivation), String> {
    use crate::design::problem::{Criterion, Disturbance, Objective};
    use crate::design::spec::{DesignSpec, DesignStructure, Method};
    use crate::ident::{identify_with, predicted_cycle, Experiment, IdentOptions, IdentSettings};
    use crate::sim::experiment::{
        process_experiment, Element, ExperimentOutcome, OperatingPoint, ProcessExperiment,
    };
    use crate::sim::relay::Relay;
    let t = &p.task;
    let proc = p.process.as_ref();
    let (x_e, u_e, g_lin) = local_at(proc, t.design_at, t.range)?;
    let y_e = proc.output(&x_e);
    let relay = Relay::from_amplitude(h, bias, 0.0);
    let x = ProcessExperiment {
        element: Element::Relay {
            relay,
            sampled: false,
        },
        duration,
        dt: 0.01,
        step: 1e-3,
        noise_std: 0.0,
        seed: 1,
        load: None,
    };
    let op = OperatingPoint {
        x: x_e.clone(),
        u: u_e,
        y: y_e,
    };
    let rec = match process_experiment(proc, &op, &x).map_err(|e| e.to_string())? {
        ExperimentOutcome::Record(r) => r,
        ExperimentOutcome::Diverged { t, .. } => {
            return Err(format!(
                "the relay experiment (h = {h}) diverged at t = {t}: the process is not relay-stabilisable there"
            ))
        }
    };
    // the square element: a second DC estimate (type I) or the minimum point (II, III)
    let square = match kq {
        None => None,
        Some(kq) => {
            let xs = ProcessExperiment {
                element: Element::Square {
                    kq,
                    bias: 0.0,
                    umax: 10.0 * h,
                    kick: 0.1 * h,
                    kick_time: 0.5,
                },
                ..x.clone()
            };
            match process_experiment(proc, &op, &xs).map_err(|e| e.to_string())? {
                ExperimentOutcome::Record(r) => Some((kq, r)),
                ExperimentOutcome::Diverged { t, .. } => {
                    return Err(format!(
                        "the square-element experiment (kq = {kq}) diverged at t = {t}"
                    ))
                }
            }
        }
    };
    let square_figures = square.as_ref().map(
        |(kq, r)| match crate::ident::limit_cycle::static_point(&r.u, &r.y) {
            Some(g) => (*kq, Some(g), None),
            None => {
                let w = Experiment::from_record(r.t.clone(), r.u.clone(), r.y.clone(), None, true)
                    .ok()
                    .and_then(|e| crate::ident::limit_cycle::oscillation_figures(&e).ok())
                    .map(|f| f.ultimate_frequency);
                (*kq, None, w)
            }
        },
    );
    let ex = Experiment::from_record(rec.t.clone(), rec.u.clone(), rec.y.clone(), None, false)
        .map_err(|e| format!("the relay record: {e}"))?;
    let s = IdentSettings {
        order: Some(n),
        numerator: Some(m),
        delay: None,
        q: 0,
        trim: false,
        integrator: false,
        bias_compensation: true,
    };
    let o = IdentOptions::default();
    let r = identify_with(&ex, &s, &o).map_err(|e| format!("identification: {e}"))?;
    let period_err = predicted_cycle(&ex, &r.plant, &s, &o)
        .ok()
        .map(|c| (c.period - r.relay.period) / r.relay.period);
    let spec = DesignSpec {
        method: Method::WisePid,
        ..DesignSpec::new(
            DesignStructure::Pid,
            Objective {
                criterion: Criterion::Ise,
                disturbance: Disturbance::Both { load_weight: 1.0 },
            },
            vec![],
        )
    };
    let d = crate::design::wise::design_wise_pid(&r.plant, &spec)
        .map_err(|e| format!("the weighted-ISE design on the identified model: {e}"))?;
    let c = d.controller.clone().ok_or_else(|| {
        format!(
            "the weighted-ISE design found no controller: {:?}",
            d.reason
        )
    })?;
    let c = with_limits(c, t.u_limits);
    let control = sampled(&c, t.ts).ok_or("the designed PID has no sampled realisation")?;
    let deriv = Derivation {
        x_e,
        u_e,
        y_e,
        relay_high: relay.high,
        relay_low: relay.low,
        relay_period: r.relay.period,
        relay_amplitude: r.relay.amplitude,
        dc_ratio: r.relay.static_gain,
        identified: r.plant.to_expression(),
        linearisation: g_lin.to_expression(),
        identified_static_gain: r.plant.static_gain(),
        linearisation_static_gain: g_lin.static_gain(),
        predicted_period_error: period_err,
        controller_spec: c.to_spec(),
        gain_margin_lower: d.analysis.as_ref().and_then(|a| a.gain_margin_lower),
        gain_margin_upper: d.analysis.as_ref().and_then(|a| a.gain_margin_upper),
        design_objective: d.objective,
        square_kq: square_figures.map(|f| f.0),
        square_dc_gain: square_figures.and_then(|f| f.1),
        square_frequency: square_figures.and_then(|f| f.2),
        square_record: square.map(|(_, r)| r),
        record: Some(rec),
        models: Some((r.plant, g_lin)),
    };
    Ok((control, deriv))
}

/// The scores of one run (see the module doc).
struct Scores {
    iae: f64,
    ise: f64,
    tv: f64,
    violations: usize,
    settling: Vec<(f64, Option<f64>)>,
    peaks: Vec<(f64, f64)>,
}

fn score(t: &ScenarioTask, ts: f64, tr: &Trace) -> Scores {
    let (mut iae, mut ise, mut tv) = (0.0, 0.0, 0.0);
    for k in 0..tr.t.len() {
        let e = tr.r[k] - tr.y[k];
        iae += ts * e.abs();
        ise += ts * e * e;
        if k > 0 {
            tv += (tr.u[k] - tr.u[k - 1]).abs();
        }
    }
    let violations = match t.u_limits {
        Some((lo, hi)) => {
            tr.u.iter()
                .filter(|u| **u < lo - 1e-9 || **u > hi + 1e-9)
                .count()
        }
        None => 0,
    };
    let mut events: Vec<f64> = t
        .setpoint
        .steps
        .iter()
        .chain(&t.load.steps)
        .map(|s| s.0)
        .collect();
    events.push(t.duration);
    events.sort_by(f64::total_cmp);
    let next_after = |t0: f64| {
        events
            .iter()
            .copied()
            .find(|&e| e > t0)
            .unwrap_or(t.duration)
    };
    let mut settling = Vec::new();
    let mut prev = t.setpoint.initial;
    for &(t0, r) in &t.setpoint.steps {
        // the band: a fraction of the step, and never inside the measurement noise (3 sigma)
        let band = (t.settle_band * (r - prev).abs()).max(3.0 * t.noise);
        let t1 = next_after(t0);
        let mut last_out = None;
        let mut seen = false;
        for (tk, yk) in
            tr.t.iter()
                .zip(&tr.y)
                .filter(|(tk, _)| **tk >= t0 && **tk < t1)
        {
            seen = true;
            if (yk - r).abs() > band {
                last_out = Some(*tk);
            }
        }
        let ts = match last_out {
            None if seen => Some(0.0),
            Some(l) if l + 2.0 * t.ts < t1 => Some(l + t.ts - t0),
            _ => None,
        };
        settling.push((t0, ts));
        prev = r;
    }
    let peaks = t
        .load
        .steps
        .iter()
        .map(|&(t0, _)| {
            let t1 = next_after(t0);
            let peak = (0..tr.t.len())
                .filter(|&k| tr.t[k] >= t0 && tr.t[k] < t1)
                .map(|k| (tr.r[k] - tr.y[k]).abs())
                .fold(0.0, f64::max);
            (t0, peak)
        })
        .collect();
    Scores {
        iae,
        ise,
        tv,
        violations,
        settling,
        peaks,
    }
}

fn run_one(
    p: &ScenarioProblem,
    label: &str,
    e: &ControllerEntry,
    x0: &[f64],
    u0: f64,
) -> ScenarioResult {
    let t = &p.task;
    let mut res = ScenarioResult {
        label: label.to_string(),
        entry: e.clone(),
        status: "failed".into(),
        reason: None,
        iae: None,
        ise: None,
        total_variation_u: None,
        constraint_violations: 0,
        saturated_samples: 0,
        fallbacks: 0,
        settling_times: vec![],
        peak_deviations: vec![],
        qp: None,
        not_held: vec![],
        derivation: None,
        case: None,
        trace: None,
    };
    let built = match e {
        ControllerEntry::IdentifiedWisePid {
            h,
            bias,
            duration,
            n,
            m,
            kq,
        } => identified_wise(p, *h, *bias, *duration, (*n, *m), *kq).map(|(c, d)| {
            res.derivation = Some(d);
            c
        }),
        _ => build(p, e, x0, u0),
    };
    let mut c = match built {
        Ok(c) => c,
        Err(reason) => {
            res.reason = Some(reason);
            return res;
        }
    };
    let sc = Scenario {
        setpoint: t.setpoint.clone(),
        load: t.load.clone(),
        noise_std: t.noise,
        seed: t.seed,
        duration: t.duration,
    };
    let ts = e.ts(t.ts);
    let s = LoopSettings {
        ts,
        dt: (ts / 10.0).min(0.01 * t.duration),
        x0: Some(x0.to_vec()),
        u0,
        ..Default::default()
    };
    match simulate_loop(p.process.as_ref(), c.as_mut(), &sc, &s) {
        Err(e) => res.reason = Some(e.to_string()),
        Ok(tr) => {
            let Scores {
                iae,
                ise,
                tv,
                violations: viol,
                settling,
                peaks,
            } = score(t, ts, &tr);
            let blew_up = tr.diverged || !iae.is_finite() || tr.y.iter().any(|y| y.abs() > 1e6);
            res.status = if blew_up {
                "diverged".into()
            } else {
                "ok".into()
            };
            if blew_up {
                res.reason = Some("the loop left the finite numbers or ran away".into());
            } else {
                res.iae = Some(iae);
                res.ise = Some(ise);
                res.total_variation_u = Some(tv);
                res.settling_times = settling;
                res.peak_deviations = peaks;
            }
            res.constraint_violations = viol;
            res.saturated_samples = tr.saturated;
            res.fallbacks = tr.fallbacks;
            res.qp = c.qp_stats();
            res.not_held = not_held(t, &tr);
            if !res.not_held.is_empty() && res.status == "ok" {
                res.status = "offset".into();
                res.reason = Some(format!(
                    "the set point is not held at the end of the segment(s) starting at t = {:?}",
                    res.not_held
                ));
            }
            res.trace = Some(tr);
        }
    }
    res
}

fn not_held(t: &ScenarioTask, tr: &Trace) -> Vec<f64> {
    let mut starts: Vec<f64> = std::iter::once(0.0)
        .chain(t.setpoint.steps.iter().map(|s| s.0))
        .collect();
    starts.sort_by(f64::total_cmp);
    starts.dedup();
    let mut prev = t.setpoint.initial;
    let biggest = t.setpoint.steps.iter().fold(0.0f64, |b, &(_, r)| {
        let d = (r - prev).abs();
        prev = r;
        b.max(d)
    });
    let tol = (t.settle_band * biggest).max(3.0 * t.noise).max(1e-9);
    let mut out = Vec::new();
    for (i, &t0) in starts.iter().enumerate() {
        let t1 = starts.get(i + 1).copied().unwrap_or(t.duration);
        let from = t1 - 0.2 * (t1 - t0);
        let errs: Vec<f64> = (0..tr.t.len())
            .filter(|&k| tr.t[k] >= from && tr.t[k] < t1)
            .map(|k| (tr.r[k] - tr.y[k]).abs())
            .collect();
        if !errs.is_empty() && errs.iter().sum::<f64>() / errs.len() as f64 > tol {
            out.push(t0);
        }
    }
    out
}

/// Run every controller of the problem (in parallel; results in the file's order).
pub fn run_scenario(p: &ScenarioProblem) -> Result<Vec<ScenarioResult>, ScenarioError> {
    if !p.cases.is_empty() {
        let mut all = Vec::new();
        for (label, c) in &p.cases {
            for mut r in run_scenario(c)? {
                r.label = format!("{label}: {}", r.label);
                r.case = Some(label.clone());
                all.push(r);
            }
        }
        return Ok(all);
    }
    let t = &p.task;
    let (x0, u0, _) =
        local_at(p.process.as_ref(), t.setpoint.initial, t.range).map_err(|m| ScenarioError {
            file: p.name.clone(),
            message: format!(
                "no equilibrium with output {} (the first set point): {m}",
                t.setpoint.initial
            ),
        })?;
    Ok(t.controllers
        .par_iter()
        .map(|(label, e)| run_one(p, label, e, &x0, u0))
        .collect())
}
