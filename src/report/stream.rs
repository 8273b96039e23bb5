//! The report of a run as its cases arrive ([`ReportWriter`], a [`CaseSink`]): `cases.csv` and
//! `cases.json` are written case by case to temporary files and renamed when the run completes,
//! so an interrupted run leaves no partial file under the final name and a resumed one writes
//! the same bytes. A run of at most `[report] list_limit` cases gets the listed report (every
//! case in `summary.md`, `index.html` and the tables, as [`super::write_report`]). A larger
//! (streaming) run keeps a digest of bounded size instead: per task and method, the count, the
//! failures and min / mean / max of every quantity; the first cases in full; and the cases on a
//! thinned sweep grid (at most [`THIN_2D`] values per axis, [`THIN_1D`] on one axis, the axes'
//! end points kept) for the sweep charts.

use super::{chart_dir, html, per_case_charts, sweep, write_listed, write_manifest};
use super::{summary_body, summary_title, CsvColumns, ReportError, METRIC_COLUMNS};
use crate::eval::CaseResult;
use crate::files::WriteError;
use crate::studio::problem::Problem;
use crate::studio::{streams, CaseSink, RunOutput};
use std::collections::HashSet;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// Values kept per axis for the heat maps of a two-axis streaming sweep.
pub const THIN_2D: usize = 64;
/// Values kept for the charts of a one-axis streaming sweep.
pub const THIN_1D: usize = 512;

/// A file written as the run goes, under `<name>.tmp` until [`Stream::finish`].
struct Stream {
    path: PathBuf,
    tmp: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
}

impl Stream {
    fn open(path: PathBuf) -> Result<Stream, WriteError> {
        let tmp = path.with_extension(format!(
            "{}.tmp",
            path.extension().and_then(|s| s.to_str()).unwrap_or("")
        ));
        let file = std::fs::File::create(&tmp).map_err(|source| WriteError {
            path: tmp.clone(),
            source,
        })?;
        Ok(Stream {
            path,
            tmp,
            file: std::io::BufWriter::with_capacity(1 << 16, file),
        })
    }

    fn write(&mut self, text: &str) -> Result<(), WriteError> {
        self.file
            .write_all(text.as_bytes())
            .map_err(|source| WriteError {
                path: self.tmp.clone(),
                source,
            })
    }

    fn finish(self) -> Result<(), WriteError> {
        let io = |source| WriteError {
            path: self.path.clone(),
            source,
        };
        let file = self.file.into_inner().map_err(|e| io(e.into_error()))?;
        drop(file);
        std::fs::rename(&self.tmp, &self.path).map_err(io)
    }
}

/// Streaming statistics of one quantity.
#[derive(Clone, Debug, Default)]
struct Stat {
    n: usize,
    sum: f64,
    min: f64,
    max: f64,
}

impl Stat {
    fn add(&mut self, x: f64) {
        if self.n == 0 {
            (self.min, self.max) = (x, x);
        } else {
            self.min = self.min.min(x);
            self.max = self.max.max(x);
        }
        self.n += 1;
        self.sum += x;
    }
}

/// The statistics of one task and label (a rule, a method, `plant`, ...).
#[derive(Clone, Debug)]
struct Group {
    task: String,
    label: String,
    rows: usize,
    failed: usize,
    stats: Vec<Stat>,
}

/// What a streaming run's report is drawn from: bounded whatever the number of cases.
#[derive(Default)]
struct Digest {
    groups: Vec<Group>,
    /// The kept values of each sweep axis (as bits), for the thinned grid.
    kept: Vec<(String, HashSet<u64>)>,
    /// The cases on the thinned grid, without their responses.
    thinned: Vec<CaseResult>,
}

impl Digest {
    fn new(p: &Problem) -> Digest {
        let per_axis = if p.axes.len() == 1 { THIN_1D } else { THIN_2D };
        let kept = p
            .axes
            .iter()
            .map(|axis| {
                let mut vals: Vec<f64> = p
                    .cases
                    .iter()
                    .filter_map(|c| c.params.iter().find(|(k, _)| k == axis).map(|x| x.1))
                    .collect();
                vals.sort_by(f64::total_cmp);
                vals.dedup();
                (axis.clone(), thin_values(&vals, per_axis))
            })
            .collect();
        Digest {
            kept,
            ..Default::default()
        }
    }

    fn add(&mut self, r: &CaseResult) {
        for row in &r.rows {
            let k = match self
                .groups
                .iter()
                .position(|g| g.task == row.task && g.label == row.label)
            {
                Some(k) => k,
                None => {
                    self.groups.push(Group {
                        task: row.task.clone(),
                        label: row.label.clone(),
                        rows: 0,
                        failed: 0,
                        stats: vec![Stat::default(); METRIC_COLUMNS.len()],
                    });
                    self.groups.len() - 1
                }
            };
            let g = &mut self.groups[k];
            g.rows += 1;
            g.failed += usize::from(row.failed());
            for (stat, (_, field)) in g.stats.iter_mut().zip(METRIC_COLUMNS) {
                if let Some(x) = field(row).filter(|x| x.is_finite()) {
                    stat.add(x);
                }
            }
        }
        let on_grid = !self.kept.is_empty()
            && self.kept.iter().all(|(axis, set)| {
                r.params
                    .iter()
                    .find(|(k, _)| k == axis)
                    .is_some_and(|(_, v)| set.contains(&v.to_bits()))
            });
        if on_grid {
            let mut lean = r.clone();
            lean.rows.iter_mut().for_each(|x| x.load_response = None);
            self.thinned.push(lean);
        }
    }

    /// The table's rows: task, label, quantity, rows, failed rows, values, min, mean, max.
    fn cells(&self) -> Vec<[String; 9]> {
        let mut out = Vec::new();
        for g in &self.groups {
            for (st, (name, _)) in g
                .stats
                .iter()
                .zip(METRIC_COLUMNS)
                .filter(|(st, _)| st.n > 0)
            {
                out.push([
                    g.task.clone(),
                    g.label.clone(),
                    name.to_string(),
                    g.rows.to_string(),
                    g.failed.to_string(),
                    st.n.to_string(),
                    sig(st.min),
                    sig(st.sum / st.n as f64),
                    sig(st.max),
                ]);
            }
        }
        out
    }

    /// The statistics as a Markdown table.
    fn markdown(&self) -> String {
        let mut s = String::from(
            "| task | label | quantity | rows | failed rows | values | min | mean | max |\n|---|---|---|---|---|---|---|---|---|\n",
        );
        for c in self.cells() {
            let _ = writeln!(s, "| {} |", c.join(" | "));
        }
        s
    }

    /// The statistics as an HTML section.
    fn html(&self, p: &Problem, cases: usize) -> String {
        let mut s = format!(
            "<h2>Statistics per task and method</h2>\n<p>{cases} cases: more than <code>[report] list_limit</code> = {}, so this page summarises; every row is in <code>cases.csv</code> and <code>cases.json</code>. The tables further down list the first cases only.</p>\n<table class=\"sortable\" id=\"digest\"><thead><tr><th>task</th><th>label</th><th>quantity</th><th>rows</th><th>failed rows</th><th>values</th><th>min</th><th>mean</th><th>max</th></tr></thead><tbody>\n",
            p.report.list_limit
        );
        for c in self.cells() {
            s.push_str("<tr>");
            for x in c {
                let _ = write!(s, "<td>{}</td>", html::html_escape(&x));
            }
            s.push_str("</tr>\n");
        }
        s.push_str("</tbody></table>\n");
        s
    }
}

/// At most `n` of the sorted `vals`, evenly spaced by index, both ends kept (as bits).
fn thin_values(vals: &[f64], n: usize) -> HashSet<u64> {
    if vals.len() <= n {
        return vals.iter().map(|v| v.to_bits()).collect();
    }
    let last = vals.len() - 1;
    (0..n)
        .map(|k| vals[(k * last + (n - 1) / 2) / (n - 1)].to_bits())
        .collect()
}

fn sig(x: f64) -> String {
    super::table::sig4(Some(x))
}

/// The report of a run, written as its cases arrive: hand it to
/// [`crate::studio::run_streamed`] or [`crate::studio::merge_into`], then [`ReportWriter::finish`].
pub struct ReportWriter<'p> {
    p: &'p Problem,
    dir: PathBuf,
    columns: CsvColumns,
    csv: Stream,
    json: Stream,
    cases: usize,
    line: String,
    digest: Option<Digest>,
}

impl<'p> ReportWriter<'p> {
    /// Start the report of `p` in `dir` (made if missing).
    pub fn new(dir: &Path, p: &'p Problem) -> Result<ReportWriter<'p>, ReportError> {
        std::fs::create_dir_all(dir).map_err(|e| ReportError::Io {
            path: dir.display().to_string(),
            source: e,
        })?;
        let columns = CsvColumns::of(
            p.cases
                .iter()
                .map(|c| (c.params.as_slice(), c.settings.as_slice())),
        );
        let mut csv = Stream::open(dir.join("cases.csv"))?;
        csv.write(&columns.header())?;
        Ok(ReportWriter {
            p,
            dir: dir.to_path_buf(),
            columns,
            csv,
            json: Stream::open(dir.join("cases.json"))?,
            cases: 0,
            line: String::new(),
            digest: streams(p).then(|| Digest::new(p)),
        })
    }

    /// Complete the report: the files written so far under their final names, then the rest
    /// of the report (listed, or summarised for a streaming run) from `run`.
    pub fn finish(mut self, run: &RunOutput) -> Result<(), ReportError> {
        self.json
            .write(if self.cases == 0 { "[]" } else { "\n]" })?;
        self.csv.finish()?;
        self.json.finish()?;
        let p = self.p;
        match &self.digest {
            None => write_listed(&self.dir, p, &run.results, &run.curves, &run.manifest),
            Some(d) => write_summarised(&self.dir, p, d, run),
        }
    }
}

impl CaseSink for ReportWriter<'_> {
    fn case(&mut self, r: &CaseResult) -> Result<(), WriteError> {
        self.line.clear();
        self.columns.rows(r, &mut self.line);
        self.csv.write(&self.line)?;
        self.json
            .write(if self.cases == 0 { "[\n" } else { ",\n" })?;
        self.json.write(&super::json_element(r))?;
        self.cases += 1;
        if let Some(d) = &mut self.digest {
            d.add(r);
        }
        Ok(())
    }
}

/// The summarised report of a streaming run: the digest, the first cases, the sweep charts on
/// the thinned grid, the charted cases' charts.
fn write_summarised(
    dir: &Path,
    p: &Problem,
    d: &Digest,
    run: &RunOutput,
) -> Result<(), ReportError> {
    let s = &run.summary;
    let head = &run.results[..run.results.len().min(crate::studio::LISTED_CASES)];
    let mut md = summary_title(p, s.cases, s.rows, s.failed_rows);
    let _ = writeln!(
        md,
        "More cases than `[report] list_limit` = {}: this summary gives statistics per task and method; every row is in `cases.csv` and `cases.json`. The sweep charts are drawn on a grid thinned to at most {THIN_2D} values per axis ({THIN_1D} on a single axis).\n\n## Statistics per task and method\n\n{}\n## The first {} cases\n",
        p.report.list_limit,
        d.markdown(),
        head.len()
    );
    md.push_str(&summary_body(p, head));
    super::write_atomic(&dir.join("summary.md"), md.as_bytes())?;
    let mut charts = Vec::new();
    if p.report.charts {
        let cdir = chart_dir(dir)?;
        charts.extend(sweep::sweep_charts(&cdir, p, &d.thinned)?);
        charts.extend(per_case_charts(&cdir, &run.results, &run.curves)?);
    }
    let digest = d.html(p, s.cases);
    super::write_atomic(
        &dir.join("index.html"),
        html::index_html_with(p, head, &charts, Some(&digest)).as_bytes(),
    )?;
    write_manifest(dir, &run.manifest)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_both_ends_and_at_most_n_values() {
        let vals: Vec<f64> = (0..317).map(|k| 0.1 * 1.01f64.powi(k)).collect();
        let kept = thin_values(&vals, 64);
        assert_eq!(kept.len(), 64);
        assert!(kept.contains(&vals[0].to_bits()) && kept.contains(&vals[316].to_bits()));
        let short = thin_values(&vals[..10], 64);
        assert_eq!(short.len(), 10);
    }
}
