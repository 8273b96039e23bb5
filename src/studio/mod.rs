//! The studio: problem files, plant families with stable case ids, the rayon sweep runner
//! (one level of parallelism: across cases), resume, shards and merge.
//!
//! Each finished case is written to `cases/<id>.json` (temporary name, then rename) with the
//! problem's hash, so an interrupted run can be resumed and shards can be merged. Cases are
//! evaluated in blocks of consecutive cases (in parallel within a block) and handed to a
//! [`CaseSink`] in case order as each block finishes, so `cases.csv` is written as the run goes
//! and is byte-identical for any thread count, shard split or resume. A run of more than
//! `[report] list_limit` cases ([`streams`]) keeps no results in memory beyond the first few:
//! its memory does not grow with the number of cases.

/// The evaluation layer, by its former path.
pub use crate::eval::case as eval;
pub mod problem;
pub mod scenario;

use crate::eval::curves::{case_curves, CaseCurves};
use crate::files::{write_atomic, WriteError};
use eval::{evaluate_case_with, CaseResult};
use problem::{text_hash, Problem};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StudioError {
    #[error(transparent)]
    Problem(#[from] problem::ProblemFileError),
    #[error(transparent)]
    Write(#[from] WriteError),
    /// A file or folder could not be read or made (the message is the path; the cause is the
    /// source).
    #[error("{}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file that should hold JSON (a shard's manifest) does not parse.
    #[error("{}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{0}")]
    Invalid(String),
}

/// Options of a run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub out: PathBuf,
    pub threads: usize,
    pub resume: bool,
    /// `(k, n)`: run the k-th (1-based) of n slices.
    pub shard: Option<(usize, usize)>,
}

/// Observer of a run's progress: the library reports, the caller draws (the CLI's progress bar).
/// Called from the worker threads.
pub trait RunObserver: Sync {
    /// `todo` cases are about to be evaluated.
    fn started(&self, _todo: usize) {}
    /// One more case finished.
    fn case_done(&self) {}
    /// Every case of the run was evaluated.
    fn finished(&self) {}
}

/// The observer that ignores everything.
pub struct Quiet;

impl RunObserver for Quiet {}

/// What a run did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunSummary {
    pub cases: usize,
    pub rows: usize,
    pub failed_rows: usize,
    pub reused: usize,
    pub seconds: f64,
    pub complete: bool,
}

impl RunSummary {
    fn empty() -> RunSummary {
        RunSummary {
            cases: 0,
            rows: 0,
            failed_rows: 0,
            reused: 0,
            seconds: 0.0,
            complete: false,
        }
    }

    /// Count one more case.
    fn add(&mut self, r: &CaseResult) {
        self.cases += 1;
        self.rows += r.rows.len();
        self.failed_rows += r.rows.iter().filter(|x| x.failed()).count();
    }
}

/// Where a run's results go as they finish: one case at a time, in case order (the report's
/// streaming writers). Called on the caller's thread, never concurrently.
pub trait CaseSink {
    fn case(&mut self, r: &CaseResult) -> Result<(), WriteError>;
}

/// The sink that drops every result (a shard, or a caller that only wants [`RunOutput`]).
pub struct NoSink;

impl CaseSink for NoSink {
    fn case(&mut self, _: &CaseResult) -> Result<(), WriteError> {
        Ok(())
    }
}

/// Whether a run of `p` streams: more cases than `[report] list_limit`. Its [`RunOutput`] keeps
/// only the first [`head_len`] results, and its report summarises instead of listing every row.
pub fn streams(p: &Problem) -> bool {
    p.cases.len() > p.report.list_limit
}

/// How many leading results a streaming run keeps (the charted cases and the listed ones).
pub fn head_len(p: &Problem) -> usize {
    p.report.case_charts.max(LISTED_CASES)
}

/// The cases a streaming report lists in full.
pub const LISTED_CASES: usize = 20;

/// Cases evaluated per block for each thread: a block is evaluated in parallel and then handed
/// to the sink in order, so memory holds about this many results per thread.
const BLOCK_PER_THREAD: usize = 128;

#[derive(Serialize, Deserialize)]
struct CaseFile {
    problem_hash: String,
    result: CaseResult,
}

fn case_path(dir: &Path, id: &str) -> PathBuf {
    dir.join("cases").join(format!("{id}.json"))
}

/// Write a finished case atomically, tagged with the problem's hash.
fn write_case(dir: &Path, hash: &str, r: &CaseResult) -> Result<(), WriteError> {
    let f = CaseFile {
        problem_hash: hash.to_string(),
        result: r.clone(),
    };
    write_atomic(
        &case_path(dir, &r.id),
        serde_json::to_string(&f).unwrap_or_default().as_bytes(),
    )
}

fn read_case(dir: &Path, id: &str, hash: &str) -> Option<CaseResult> {
    let text = std::fs::read_to_string(case_path(dir, id)).ok()?;
    let f: CaseFile = serde_json::from_str(&text).ok()?;
    (f.problem_hash == hash).then_some(f.result)
}

/// Load and resolve a problem file.
pub fn load_problem(path: &Path) -> Result<Problem, StudioError> {
    let text = std::fs::read_to_string(path).map_err(|source| StudioError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(problem::parse_problem(&path.display().to_string(), &text)?)
}

fn manifest(
    p: &Problem,
    summary: &RunSummary,
    o: &RunOptions,
    cases_done: usize,
) -> serde_json::Value {
    let tasks: Vec<String> = p.tasks.iter().map(|t| format!("{t:?}")).collect();
    // a streaming run lists the first cases only (the problem's source resolves them all)
    let listed = if streams(p) {
        LISTED_CASES
    } else {
        p.cases.len()
    };
    json!({
        "tool": "loopstudio",
        "version": env!("CARGO_PKG_VERSION"),
        "problem": p.name,
        "problem_file": p.file,
        "problem_hash": text_hash(&p.source),
        "problem_source": p.source,
        "resolved": {
            "cases": p.cases.iter().take(listed).map(|c| if c.settings.is_empty() {
                json!({"id": c.id, "expression": c.expression, "params": c.params})
            } else {
                json!({"id": c.id, "expression": c.expression, "params": c.params, "settings": c.settings})
            }).collect::<Vec<_>>(),
            "tasks": tasks,
            "cases_total": p.cases.len(),
            "task_axes": p.task_axes,
            "report": p.report,
            "axes": p.axes,
        },
        "threads": o.threads,
        "shard": o.shard.map(|(k, n)| format!("{k}/{n}")),
        "counts": {"cases": summary.cases, "rows": summary.rows, "failed_rows": summary.failed_rows, "reused_cases": summary.reused, "cases_in_this_folder": cases_done},
        "timings": {"seconds": summary.seconds},
        "complete": summary.complete,
    })
}

thread_local! {
    /// The message of the last panic inside a guarded case on this thread.
    static LAST_PANIC: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
    /// This thread is evaluating a guarded case.
    static IN_CASE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Install (once) a panic hook that records a panic inside a guarded case quietly (it becomes
/// the row's reason) and hands every other panic to the previous hook.
fn install_case_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CASE.with(|c| c.get()) {
                return prev(info);
            }
            let msg = match (
                info.payload().downcast_ref::<&str>().map(|s| s.to_string()),
                info.payload().downcast_ref::<String>().cloned(),
            ) {
                (Some(s), _) | (None, Some(s)) => s,
                _ => "panic".to_string(),
            };
            let at = info
                .location()
                .map(|l| format!(" at {}:{}", l.file(), l.line()))
                .unwrap_or_default();
            LAST_PANIC.with(|c| *c.borrow_mut() = Some(format!("{msg}{at}")));
        }));
    });
}

/// Evaluate one case behind a boundary: a panic inside becomes a failed row with its reason,
/// so one bad case never stops a sweep.
pub fn evaluate_guarded(index: usize, case: &problem::Case, tasks: &[problem::Task]) -> CaseResult {
    evaluate_guarded_with(index, case, tasks, true)
}

/// [`evaluate_guarded`]; `responses` as in [`eval::evaluate_case_with`].
pub fn evaluate_guarded_with(
    index: usize,
    case: &problem::Case,
    tasks: &[problem::Task],
    responses: bool,
) -> CaseResult {
    install_case_panic_hook();
    IN_CASE.with(|c| c.set(true));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        evaluate_case_with(index, case, tasks, responses)
    }));
    IN_CASE.with(|c| c.set(false));
    match r {
        Ok(r) => r,
        Err(payload) => {
            let msg = LAST_PANIC
                .with(|c| c.borrow_mut().take())
                .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".into());
            CaseResult::new(
                index,
                case,
                vec![eval::Row {
                    task: "case".into(),
                    label: "case".into(),
                    status: "error".into(),
                    reason: Some(format!("internal error, the case was abandoned: {msg}")),
                    ..Default::default()
                }],
                None,
            )
        }
    }
}

/// Files a run writes into its folder (and may remove when a different problem is run there).
fn clear_studio_files(dir: &Path) {
    for f in [
        "manifest.json",
        "cases.csv",
        "cases.json",
        "summary.md",
        "index.html",
        "table-wide.csv",
        "table.tex",
    ] {
        let _ = std::fs::remove_file(dir.join(f));
    }
    for (sub, exts) in [("cases", &["json"][..]), ("charts", &["svg", "png"][..])] {
        if let Ok(rd) = std::fs::read_dir(dir.join(sub)) {
            for e in rd.flatten() {
                let path = e.path();
                let ext = path.extension().and_then(|x| x.to_str()).unwrap_or("");
                let tmp = path.to_string_lossy().ends_with(".tmp");
                if exts.contains(&ext) || tmp {
                    let _ = std::fs::remove_file(&path);
                }
            }
        }
    }
}

/// The problem hash of the manifest in `dir`, if there is one.
fn manifest_hash(dir: &Path) -> Option<String> {
    let text = std::fs::read_to_string(dir.join("manifest.json")).ok()?;
    let m: serde_json::Value = serde_json::from_str(&text).ok()?;
    m["problem_hash"].as_str().map(str::to_string)
}

/// The curves of the charted cases: the first `case_charts` results.
pub fn chart_curves(p: &Problem, results: &[CaseResult]) -> Vec<CaseCurves> {
    if !p.report.charts {
        return vec![];
    }
    results
        .iter()
        .take(p.report.case_charts)
        .map(|r| {
            let case = &p.cases[r.index];
            case_curves(case, p.tasks_for(case), r)
        })
        .collect()
}

/// Whether the report draws the small multiples of the load responses (more cases than
/// `case_charts`), so that the runner keeps the responses in the results.
pub fn keeps_responses(p: &Problem) -> bool {
    p.report.charts && p.cases.len() > p.report.case_charts && !streams(p)
}

/// What a run produced. The runner knows no sink: a complete (unsharded) run's report is written
/// from this by `crate::report::write_report`; a shard has already written its case files and
/// manifest.
#[derive(Clone, Debug)]
pub struct RunOutput {
    pub summary: RunSummary,
    /// The selected cases' results, in case order; of a streaming run ([`streams`]) only the
    /// first [`head_len`] (the sink saw them all).
    pub results: Vec<CaseResult>,
    /// The curves of the charted cases (the first `case_charts` results; none for a shard).
    pub curves: Vec<CaseCurves>,
    pub manifest: serde_json::Value,
    /// Whether the report is still to be written (false for a shard).
    pub report_due: bool,
}

/// Run a problem: evaluate its cases (or a shard of them), writing each case file.
pub fn run(p: &Problem, o: &RunOptions) -> Result<RunOutput, StudioError> {
    run_observed(p, o, &Quiet)
}

/// [`run`], reporting progress to `observer`.
pub fn run_observed(
    p: &Problem,
    o: &RunOptions,
    observer: &dyn RunObserver,
) -> Result<RunOutput, StudioError> {
    run_streamed(p, o, observer, &mut NoSink)
}

/// [`run_observed`], handing every result to `sink` in case order as its block finishes.
pub fn run_streamed(
    p: &Problem,
    o: &RunOptions,
    observer: &dyn RunObserver,
    sink: &mut dyn CaseSink,
) -> Result<RunOutput, StudioError> {
    let t0 = Instant::now();
    if o.threads == 0 {
        return Err(StudioError::Invalid("--threads must be at least 1".into()));
    }
    if p.cases.len() > p.settings.max_cases {
        return Err(StudioError::Invalid(format!(
            "{} cases exceed the limit of {} ([settings] max_cases, --max-cases or LOOPSTUDIO_MAX_CASES)",
            p.cases.len(),
            p.settings.max_cases
        )));
    }
    crate::limits::set_max_samples(p.settings.max_samples);
    let hash = text_hash(&p.source);
    // a folder that holds another problem's report: remove only the files a run writes
    if let Some(h) = manifest_hash(&o.out) {
        if h != hash {
            clear_studio_files(&o.out);
        }
    }
    let selected: Vec<usize> = (0..p.cases.len())
        .filter(|i| match o.shard {
            Some((k, n)) => i % n == k - 1,
            None => true,
        })
        .collect();
    std::fs::create_dir_all(o.out.join("cases")).map_err(|source| StudioError::Io {
        path: o.out.clone(),
        source,
    })?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(o.threads)
        .build()
        .map_err(|e| StudioError::Invalid(e.to_string()))?;
    install_case_panic_hook();
    observer.started(selected.len());
    let keep = if streams(p) { head_len(p) } else { usize::MAX };
    let mut summary = RunSummary::empty();
    let mut results = Vec::new();
    for block in selected.chunks(BLOCK_PER_THREAD * o.threads) {
        let done: Vec<Result<(CaseResult, bool), StudioError>> = pool.install(|| {
            block
                .par_iter()
                .map(|&i| {
                    let r = obtain_case(p, i, o, &hash);
                    observer.case_done();
                    r
                })
                .collect()
        });
        for r in done {
            let (r, reused) = r?;
            summary.add(&r);
            summary.reused += usize::from(reused);
            sink.case(&r)?;
            if results.len() < keep {
                results.push(r);
            }
        }
    }
    observer.finished();
    summary.seconds = t0.elapsed().as_secs_f64();
    summary.complete = o.shard.is_none();
    let m = manifest(p, &summary, o, summary.cases);
    let report_due = o.shard.is_none();
    if !report_due {
        write_atomic(
            &o.out.join("manifest.json"),
            serde_json::to_string_pretty(&m)
                .unwrap_or_default()
                .as_bytes(),
        )?;
    }
    let curves = if report_due {
        chart_curves(p, &results)
    } else {
        vec![]
    };
    Ok(RunOutput {
        summary,
        results,
        curves,
        manifest: m,
        report_due,
    })
}

/// Case `i`'s result: its case file's when resuming and the file holds this problem's result
/// (`true`: reused), else evaluated and written to its case file.
fn obtain_case(
    p: &Problem,
    i: usize,
    o: &RunOptions,
    hash: &str,
) -> Result<(CaseResult, bool), StudioError> {
    if o.resume {
        if let Some(r) = read_case(&o.out, &p.cases[i].id, hash) {
            return Ok((r, true));
        }
    }
    let responses = keeps_responses(p);
    let mut r = evaluate_guarded_with(i, &p.cases[i], p.tasks_for(&p.cases[i]), responses);
    if !responses {
        r.rows.iter_mut().for_each(|x| x.load_response = None);
    }
    write_case(&o.out, hash, &r)?;
    Ok((r, false))
}

/// Merge shard folders into one run identical to an unsharded one (its report is written from the
/// output as a run's), with the problem it read from the first shard's manifest.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<(Problem, RunOutput), StudioError> {
    let p = merge_problem(dirs)?;
    let run = merge_into(&p, dirs, out, &mut NoSink)?;
    Ok((p, run))
}

/// The problem of shard folders: the first one's manifest's, after checking that every folder
/// holds a shard of it.
pub fn merge_problem(dirs: &[PathBuf]) -> Result<Problem, StudioError> {
    let first = dirs
        .first()
        .ok_or_else(|| StudioError::Invalid("merge needs at least one folder".into()))?;
    let mpath = first.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).map_err(|source| StudioError::Io {
        path: mpath.clone(),
        source,
    })?;
    let m: serde_json::Value = serde_json::from_str(&text).map_err(|source| StudioError::Json {
        path: mpath.clone(),
        source,
    })?;
    let source = m["problem_source"]
        .as_str()
        .ok_or_else(|| StudioError::Invalid(format!("{}: no problem_source", mpath.display())))?;
    let file = m["problem_file"].as_str().unwrap_or("problem.toml");
    let p = problem::parse_problem(file, source)?;
    let hash = text_hash(source);
    for d in dirs {
        match manifest_hash(d) {
            Some(h) if h == hash => {}
            Some(h) => {
                return Err(StudioError::Invalid(format!(
                    "{} holds a different problem (problem hash {h}) than {} ({hash}): only shards of one problem can be merged",
                    d.display(),
                    first.display()
                )))
            }
            None => {
                return Err(StudioError::Invalid(format!(
                    "{}: no readable manifest.json with a problem_hash (not a shard folder)",
                    d.display()
                )))
            }
        }
    }
    Ok(p)
}

/// Merge the shard folders of `p` into `out`, handing every case to `sink` in case order.
pub fn merge_into(
    p: &Problem,
    dirs: &[PathBuf],
    out: &Path,
    sink: &mut dyn CaseSink,
) -> Result<RunOutput, StudioError> {
    let t0 = Instant::now();
    let hash = text_hash(&p.source);
    if let Some(h) = manifest_hash(out) {
        if h != hash {
            clear_studio_files(out);
        }
    }
    // every case first (by its file; a stale file is caught when it is read), then one at a time
    let missing: Vec<&str> = p
        .cases
        .iter()
        .filter(|c| !dirs.iter().any(|d| case_path(d, &c.id).is_file()))
        .map(|c| c.id.as_str())
        .collect();
    if !missing.is_empty() {
        return Err(StudioError::Invalid(format!(
            "{} case(s) missing from the shard folders (e.g. {}): run the remaining shards first",
            missing.len(),
            missing[0]
        )));
    }
    std::fs::create_dir_all(out.join("cases")).map_err(|source| StudioError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let keep = if streams(p) { head_len(p) } else { usize::MAX };
    let mut summary = RunSummary::empty();
    let mut results = Vec::new();
    for c in &p.cases {
        let r = dirs
            .iter()
            .find_map(|d| read_case(d, &c.id, &hash))
            .ok_or_else(|| {
                StudioError::Invalid(format!(
                    "case {}: its file in the shard folders is unreadable or of another problem: run its shard again",
                    c.id
                ))
            })?;
        if !dirs.iter().any(|d| d == out) {
            write_case(out, &hash, &r)?;
        }
        summary.add(&r);
        sink.case(&r)?;
        if results.len() < keep {
            results.push(r);
        }
    }
    summary.reused = summary.cases;
    summary.seconds = t0.elapsed().as_secs_f64();
    summary.complete = true;
    let o = RunOptions {
        out: out.to_path_buf(),
        threads: 1,
        resume: false,
        shard: None,
    };
    let manifest = manifest(p, &summary, &o, summary.cases);
    let curves = chart_curves(p, &results);
    Ok(RunOutput {
        summary,
        results,
        curves,
        manifest,
        report_due: true,
    })
}

/// The shard `(k, n)` (1-based `k`) from a `--shard` value: `K/N`, or `auto` / `auto/N` taken
/// from the scheduler's environment (`env` looks a variable up):
/// * a SLURM job array: `SLURM_ARRAY_TASK_ID` with `SLURM_ARRAY_TASK_COUNT`, or with
///   `SLURM_ARRAY_TASK_MIN` and `SLURM_ARRAY_TASK_MAX` (`k = id - min + 1`, `n = max - min + 1`);
/// * a Kubernetes Indexed Job: `JOB_COMPLETION_INDEX` (0-based) with the completions count from
///   `auto/N` or `JOB_COMPLETIONS` (set it in the pod spec from the Job's `completions`).
///
/// `auto/N` also checks a SLURM array's count against `N`.
pub fn parse_shard(
    spec: &str,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<(usize, usize), String> {
    let num = |name: &str, v: &str| -> Result<i64, String> {
        v.trim()
            .parse::<i64>()
            .map_err(|_| format!("--shard '{spec}': {name} = '{v}' is not a whole number"))
    };
    let check = |k: i64, n: i64, from: &str| -> Result<(usize, usize), String> {
        if n >= 1 && k >= 1 && k <= n {
            Ok((k as usize, n as usize))
        } else {
            Err(format!(
                "--shard '{spec}': {from} gives shard {k} of {n}; expected 1 <= K <= N"
            ))
        }
    };
    let (head, given_n) = match spec.split_once('/') {
        Some((h, n)) => (h.trim(), Some(num("N", n)?)),
        None => (spec.trim(), None),
    };
    if head != "auto" {
        let n = given_n.ok_or_else(|| format!("--shard '{spec}': expected K/N, auto or auto/N"))?;
        return check(num("K", head)?, n, "K/N");
    }
    if let Some(id) = env("SLURM_ARRAY_TASK_ID") {
        let id = num("SLURM_ARRAY_TASK_ID", &id)?;
        let (k, n) = match (env("SLURM_ARRAY_TASK_MIN"), env("SLURM_ARRAY_TASK_MAX"), env("SLURM_ARRAY_TASK_COUNT")) {
            (Some(lo), Some(hi), _) => {
                let (lo, hi) = (num("SLURM_ARRAY_TASK_MIN", &lo)?, num("SLURM_ARRAY_TASK_MAX", &hi)?);
                (id - lo + 1, hi - lo + 1)
            }
            (_, _, Some(c)) => (id, num("SLURM_ARRAY_TASK_COUNT", &c)?),
            _ => {
                return Err(format!(
                    "--shard '{spec}': SLURM_ARRAY_TASK_ID is set but neither SLURM_ARRAY_TASK_COUNT nor SLURM_ARRAY_TASK_MIN/MAX"
                ))
            }
        };
        if let Some(g) = given_n {
            if g != n {
                return Err(format!(
                    "--shard '{spec}': the SLURM array has {n} tasks, not {g}"
                ));
            }
        }
        return check(k, n, "the SLURM array");
    }
    if let Some(idx) = env("JOB_COMPLETION_INDEX") {
        let idx = num("JOB_COMPLETION_INDEX", &idx)?;
        let n = match (given_n, env("JOB_COMPLETIONS")) {
            (Some(g), _) => g,
            (None, Some(c)) => num("JOB_COMPLETIONS", &c)?,
            (None, None) => {
                return Err(format!(
                    "--shard '{spec}': JOB_COMPLETION_INDEX is set; give the completions count as --shard auto/N or JOB_COMPLETIONS"
                ))
            }
        };
        return check(idx + 1, n, "the Kubernetes Indexed Job");
    }
    Err(format!(
        "--shard '{spec}': no scheduler found (neither SLURM_ARRAY_TASK_ID nor JOB_COMPLETION_INDEX is set)"
    ))
}

#[cfg(test)]
mod shard_tests {
    use super::parse_shard;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| vars.iter().find(|v| v.0 == k).map(|v| v.1.to_string())
    }

    #[test]
    fn explicit_slurm_and_kubernetes_shards() {
        assert_eq!(parse_shard("2/5", &env(&[])), Ok((2, 5)));
        assert!(parse_shard("0/5", &env(&[]))
            .unwrap_err()
            .contains("1 <= K <= N"));
        assert!(parse_shard("6/5", &env(&[])).is_err());
        assert!(parse_shard("3", &env(&[])).is_err());
        // SLURM: --array=1-16 gives ID and COUNT; --array=0-7 gives MIN/MAX
        let s = [
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "16"),
        ];
        assert_eq!(parse_shard("auto", &env(&s)), Ok((3, 16)));
        let s = [
            ("SLURM_ARRAY_TASK_ID", "0"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "7"),
            ("SLURM_ARRAY_TASK_COUNT", "8"),
        ];
        assert_eq!(parse_shard("auto", &env(&s)), Ok((1, 8)));
        assert_eq!(parse_shard("auto/8", &env(&s)), Ok((1, 8)));
        assert!(parse_shard("auto/4", &env(&s))
            .unwrap_err()
            .contains("has 8 tasks"));
        // Kubernetes Indexed Job: 0-based index, the count given
        let k = [("JOB_COMPLETION_INDEX", "4")];
        assert_eq!(parse_shard("auto/5", &env(&k)), Ok((5, 5)));
        assert!(parse_shard("auto/4", &env(&k)).is_err());
        assert!(parse_shard("auto", &env(&k))
            .unwrap_err()
            .contains("completions count"));
        let k = [("JOB_COMPLETION_INDEX", "0"), ("JOB_COMPLETIONS", "3")];
        assert_eq!(parse_shard("auto", &env(&k)), Ok((1, 3)));
        assert!(parse_shard("auto", &env(&[]))
            .unwrap_err()
            .contains("no scheduler"));
        let bad = [
            ("SLURM_ARRAY_TASK_ID", "x"),
            ("SLURM_ARRAY_TASK_COUNT", "2"),
        ];
        assert!(parse_shard("auto", &env(&bad))
            .unwrap_err()
            .contains("SLURM_ARRAY_TASK_ID = 'x'"));
    }
}
