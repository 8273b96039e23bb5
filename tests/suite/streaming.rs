//! Streaming runs (issue 12 item 5): a run of more cases than `[report] list_limit` writes the
//! same `cases.csv` and `cases.json` as a listed run, keeps only its first results in memory,
//! summarises its report with statistics that match the rows, and resumes, shards and merges
//! to the same bytes.

use loopstudio::eval::CaseResult;
use loopstudio::files::WriteError;
use loopstudio::studio::problem::parse_problem;
use loopstudio::studio::{head_len, run_streamed, streams, CaseSink, Quiet, RunOptions};
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("loopstudio-stream-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A 6 x 5 SOPDT grid with two rules; `limit` sets `[report] list_limit`.
fn grid(limit: Option<usize>) -> String {
    let mut s = String::from(
        "[meta]\nname = \"stream-grid\"\n[plants]\ntemplate = \"exp(-{theta}s)/(({tau}s+1)*(s+1))\"\naxes.theta = { logspace = [0.1, 2.0, 6] }\naxes.tau = { linspace = [0.2, 1.0, 5] }\n[[tasks]]\nkind = \"analyze\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\", \"amigo\"]\nstructure = \"pid\"\n[report]\ncase_charts = 1\n",
    );
    if let Some(l) = limit {
        s.push_str(&format!("list_limit = {l}\n"));
    }
    s
}

fn run_cli(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_loopstudio"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn run_file(text: &str, dir: &Path, extra: &[&str]) {
    let f = dir.with_extension("toml");
    std::fs::write(&f, text).unwrap();
    let mut args = vec!["run", f.to_str().unwrap(), "--out", dir.to_str().unwrap()];
    args.extend(extra);
    let (code, err) = run_cli(&args);
    assert_eq!(code, 0, "{err}");
}

fn read(dir: &Path, f: &str) -> String {
    std::fs::read_to_string(dir.join(f))
        .unwrap_or_else(|e| panic!("{}: {e}", dir.join(f).display()))
}

#[test]
fn a_streaming_run_writes_the_rows_of_a_listed_run_and_summarises_them() {
    let base = tmp("same");
    let listed = base.join("listed");
    let streamed = base.join("streamed");
    run_file(&grid(None), &listed, &["--threads", "2"]);
    run_file(&grid(Some(7)), &streamed, &["--threads", "2"]);
    // the rows do not depend on how the report is written
    assert_eq!(read(&listed, "cases.csv"), read(&streamed, "cases.csv"));
    // and cases.json too, but for the load responses a listed run keeps for its small multiples
    let strip = |dir: &Path| {
        let mut v: serde_json::Value = serde_json::from_str(&read(dir, "cases.json")).unwrap();
        for case in v.as_array_mut().unwrap() {
            for row in case["rows"].as_array_mut().unwrap() {
                row.as_object_mut().unwrap().remove("load_response");
            }
        }
        v
    };
    assert_eq!(strip(&listed), strip(&streamed));
    assert!(!streamed.join("cases.csv.tmp").exists());
    // the listed report lists all 30 cases, the streamed one summarises
    let md = read(&streamed, "summary.md");
    assert!(md.contains("## Statistics per task and method"), "{md}");
    assert!(md.contains("30 cases, 90 rows"), "{md}");
    assert!(!read(&listed, "summary.md").contains("Statistics per task"));
    assert!(read(&streamed, "index.html").contains("id=\"digest\""));
    assert!(!streamed.join("table-wide.csv").exists());
    // the statistics agree with the rows of cases.csv, read independently
    let mut r = ::csv::Reader::from_path(streamed.join("cases.csv")).unwrap();
    let head = r.headers().unwrap().clone();
    let col = |name: &str| head.iter().position(|h| h == name).unwrap();
    let (label, kc, ms) = (col("label"), col("kc"), col("ms"));
    let mut simc_kc = Vec::new();
    let mut amigo_ms = Vec::new();
    for rec in r.records() {
        let rec = rec.unwrap();
        match &rec[label] {
            "simc" => simc_kc.push(rec[kc].parse::<f64>().unwrap()),
            "amigo" => amigo_ms.push(rec[ms].parse::<f64>().unwrap()),
            _ => {}
        }
    }
    for (tag, vals) in [
        ("| tune | simc | kc |", &simc_kc),
        ("| tune | amigo | ms |", &amigo_ms),
    ] {
        let line = md
            .lines()
            .find(|l| l.starts_with(tag))
            .unwrap_or_else(|| panic!("{tag}\n{md}"));
        let cells: Vec<f64> = line
            .split('|')
            .map(str::trim)
            .filter_map(|c| c.parse::<f64>().ok())
            .collect();
        // rows, failed rows, values, min, mean, max
        assert_eq!(&cells[..3], &[30.0, 0.0, 30.0], "{line}");
        let min = vals.iter().copied().fold(f64::INFINITY, f64::min);
        let max = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        for (got, want) in cells[3..].iter().zip([min, mean, max]) {
            assert!(
                crate::close(*got, want, 6e-4),
                "{line}: {got} against {want}"
            );
        }
    }
    // sweep charts over the two axes are still drawn
    assert!(streamed.join("charts").join("heat-kc-simc.svg").exists());
    assert!(streamed.join("charts").join("best-method.svg").exists());
}

/// Counts the cases and checks their order.
struct Order(Vec<usize>);

impl CaseSink for Order {
    fn case(&mut self, r: &CaseResult) -> Result<(), WriteError> {
        self.0.push(r.index);
        Ok(())
    }
}

#[test]
fn a_streaming_run_keeps_only_its_first_results_and_hands_every_case_over_in_order() {
    let p = parse_problem("grid.toml", &grid(Some(7))).unwrap();
    assert!(streams(&p));
    let dir = tmp("lib");
    let o = RunOptions {
        out: dir.clone(),
        threads: 2,
        resume: false,
        shard: None,
    };
    let mut sink = Order(Vec::new());
    let run = run_streamed(&p, &o, &Quiet, &mut sink).unwrap();
    assert_eq!(sink.0, (0..30).collect::<Vec<_>>());
    assert_eq!(run.summary.cases, 30);
    assert_eq!(run.summary.rows, 90);
    assert_eq!(head_len(&p), 20);
    assert_eq!(run.results.len(), 20);
    assert!(run.results.iter().enumerate().all(|(i, r)| r.index == i));
    // a listed run keeps them all
    let p = parse_problem("grid.toml", &grid(None)).unwrap();
    assert!(!streams(&p));
    let run = run_streamed(&p, &o, &Quiet, &mut Order(Vec::new())).unwrap();
    assert_eq!(run.results.len(), 30);
}

#[test]
fn a_streaming_run_resumes_and_merges_to_the_same_bytes() {
    let base = tmp("resume");
    let full = base.join("full");
    let text = grid(Some(7));
    run_file(&text, &full, &["--threads", "1"]);
    // an interrupted run: some case files missing, no cases.csv, a stale temporary file
    let part = base.join("part");
    run_file(&text, &part, &["--threads", "2"]);
    let mut removed = 0;
    for (k, e) in std::fs::read_dir(part.join("cases")).unwrap().enumerate() {
        if k % 3 == 0 {
            std::fs::remove_file(e.unwrap().path()).unwrap();
            removed += 1;
        }
    }
    assert!(removed >= 10);
    for f in ["cases.csv", "cases.json", "summary.md", "index.html"] {
        std::fs::remove_file(part.join(f)).unwrap();
    }
    std::fs::write(part.join("cases.csv.tmp"), "half a line").unwrap();
    run_file(&text, &part, &["--threads", "2", "--resume"]);
    for f in ["cases.csv", "cases.json", "summary.md"] {
        assert_eq!(read(&part, f), read(&full, f), "{f}");
    }
    // shards plus merge
    let mut dirs = Vec::new();
    for k in 1..=3 {
        let d = base.join(format!("s{k}"));
        run_file(&text, &d, &["--shard", &format!("{k}/3")]);
        assert!(!d.join("cases.csv").exists());
        dirs.push(d.to_str().unwrap().to_string());
    }
    let merged = base.join("merged");
    let mut args = vec!["merge"];
    args.extend(dirs.iter().map(|s| s.as_str()));
    args.extend(["--out", merged.to_str().unwrap()]);
    let (code, err) = run_cli(&args);
    assert_eq!(code, 0, "{err}");
    for f in ["cases.csv", "cases.json", "summary.md"] {
        assert_eq!(read(&merged, f), read(&full, f), "{f}");
    }
}

#[test]
fn list_limit_is_checked_with_the_place() {
    let e = parse_problem("grid.toml", &grid(Some(0)))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("list_limit = 0") && e.contains("grid.toml:"),
        "{e}"
    );
}
