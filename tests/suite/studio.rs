//! The studio end to end: every bundled problem runs, reports are deterministic across thread
//! counts, shards plus merge equal one run, an interrupted run resumes to the same rows, and
//! broken problem files get file:line:column errors.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_loopstudio"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("loopstudio-studio-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str]) -> (i32, String) {
    let out = bin().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn problem(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("problems")
        .join(name)
        .display()
        .to_string()
}

fn csv(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("cases.csv")).unwrap()
}

/// The rows of `cases.csv` read by a CSV parser, each field by its header name.
fn rows(dir: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let mut r = ::csv::Reader::from_path(dir.join("cases.csv")).unwrap();
    let head = r.headers().unwrap().clone();
    for k in [
        "case_id",
        "label",
        "status",
        "failed",
        "reason",
        "controller_spec",
    ] {
        assert!(
            head.iter().any(|h| h == k),
            "cases.csv has no column '{k}': {head:?}"
        );
    }
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            assert_eq!(rec.len(), head.len(), "{rec:?}");
            head.iter()
                .zip(rec.iter())
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

/// The row of a case (the first one when it has several).
fn row_of<'a>(
    rows: &'a [std::collections::BTreeMap<String, String>],
    id: &str,
) -> &'a std::collections::BTreeMap<String, String> {
    rows.iter()
        .find(|r| r["case_id"] == id)
        .unwrap_or_else(|| panic!("no row of case '{id}'"))
}

#[test]
fn every_bundled_problem_runs() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|s| s.to_str()) != Some("toml") {
            continue;
        }
        // scenario problems (a [process] table) have their own report and tests (scenario.rs)
        let text = std::fs::read_to_string(&p).unwrap();
        if loopstudio::studio::scenario::is_scenario_file(&text) {
            continue;
        }
        // the peer's sweep reports infeasible designs by design (its own test below)
        if p.file_stem().and_then(|s| s.to_str()) == Some("peer-sweep") {
            continue;
        }
        n += 1;
        let out = tmp(p.file_stem().unwrap().to_str().unwrap());
        let (code, err) = run(&[
            "run",
            p.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "2",
        ]);
        assert_eq!(code, 0, "{}: {err}", p.display());
        for f in [
            "manifest.json",
            "cases.csv",
            "cases.json",
            "summary.md",
            "index.html",
        ] {
            assert!(out.join(f).exists(), "{}: no {f}", p.display());
        }
        // exit code 0: no row is failed, and each status is one that does not fail
        let rs = rows(&out);
        assert!(!rs.is_empty(), "{}: no rows", p.display());
        for r in &rs {
            assert_eq!(r["failed"], "false", "{}: {r:?}", p.display());
            assert!(
                ["ok", "not-applicable", "max_iterations", "no-limit-cycle"]
                    .contains(&r["status"].as_str()),
                "{}: {r:?}",
                p.display()
            );
            assert_ne!(r["constraints_ok"], "false", "{}: {r:?}", p.display());
        }
        assert!(rs.iter().any(|r| r["status"] == "ok"), "{}", p.display());
    }
    assert!(n >= 6, "bundled problems: {n}");
}

#[test]
fn quickstart_report_has_charts_and_the_amigo_batch_its_133_plants() {
    let out = tmp("qs");
    let (code, err) = run(&[
        "run",
        &problem("quickstart.toml"),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    for c in [
        "load-fopdt",
        "setpoint-unstable-fopdt",
        "nyquist-integrating",
        "bode-fopdt",
    ] {
        for ext in ["svg", "png"] {
            let f = out.join("charts").join(format!("{c}.{ext}"));
            assert!(
                std::fs::metadata(&f)
                    .map(|m| m.len() > 1000)
                    .unwrap_or(false),
                "{}",
                f.display()
            );
        }
    }
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("charts/load-fopdt.png") && html.contains("<table class=sortable"));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["resolved"]["cases"].as_array().unwrap().len(), 3);
    assert!(m["problem_hash"].is_string() && m["counts"]["rows"].as_u64().unwrap() == 15);
    // the catalogue
    let a = tmp("amigo");
    let body = "[meta]\nname = \"a\"\n[plants]\ncatalog = \"amigo\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"amigo\"]\n[report]\ncharts = false\n";
    let f = a.join("a.toml");
    std::fs::write(&f, body).unwrap();
    let (code, err) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        a.join("r").to_str().unwrap(),
    ]);
    assert!(code == 0 || code == 1, "{err}");
    assert_eq!(csv(&a.join("r")).lines().count(), 134);
}

#[test]
fn reports_are_identical_for_any_thread_count_and_for_shards_plus_merge() {
    let p = problem("fopdt-tuning-table.toml");
    let one = tmp("t1");
    let two = tmp("t2");
    assert_eq!(
        run(&["run", &p, "--out", one.to_str().unwrap(), "--threads", "1"]).0,
        0
    );
    assert_eq!(
        run(&["run", &p, "--out", two.to_str().unwrap(), "--threads", "2"]).0,
        0
    );
    assert_eq!(csv(&one), csv(&two));
    assert_eq!(
        std::fs::read_to_string(one.join("cases.json")).unwrap(),
        std::fs::read_to_string(two.join("cases.json")).unwrap()
    );
    let base = tmp("shards");
    let mut dirs = Vec::new();
    for k in 1..=3 {
        let d = base.join(format!("s{k}"));
        assert_eq!(
            run(&[
                "run",
                &p,
                "--out",
                d.to_str().unwrap(),
                "--shard",
                &format!("{k}/3")
            ])
            .0,
            0
        );
        dirs.push(d.to_str().unwrap().to_string());
    }
    let merged = base.join("merged");
    let mut args = vec!["merge"];
    args.extend(dirs.iter().map(|s| s.as_str()));
    args.extend(["--out", merged.to_str().unwrap()]);
    let (code, err) = run(&args);
    assert_eq!(code, 0, "{err}");
    assert_eq!(csv(&merged), csv(&one));
    // merging an incomplete set says what is missing
    let (code, err) = run(&[
        "merge",
        &dirs[0],
        "--out",
        base.join("bad").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("missing"), "{err}");
}

#[test]
fn an_interrupted_run_resumes_to_the_same_rows() {
    let d = tmp("resume");
    let f = d.join("slow.toml");
    std::fs::write(&f, "[meta]\nname = \"slow\"\n[plants]\ntemplate = \"exp(-{theta}s)/(s+1)\"\naxes.theta = { linspace = [0.2, 2.0, 40] }\n[[tasks]]\nkind = \"design\"\nmethod = \"robust\"\nstructure = \"pid\"\n[report]\ncharts = false\n").unwrap();
    let full = d.join("full");
    assert_eq!(
        run(&[
            "run",
            f.to_str().unwrap(),
            "--out",
            full.to_str().unwrap(),
            "--threads",
            "1"
        ])
        .0,
        0
    );
    let part = d.join("part");
    let mut child = bin()
        .args([
            "run",
            f.to_str().unwrap(),
            "--out",
            part.to_str().unwrap(),
            "--threads",
            "1",
        ])
        .spawn()
        .unwrap();
    let cases = part.join("cases");
    let count = || {
        std::fs::read_dir(&cases)
            .map(|r| {
                r.filter(|e| {
                    e.as_ref()
                        .map(|e| e.path().extension().and_then(|s| s.to_str()) == Some("json"))
                        .unwrap_or(false)
                })
                .count()
            })
            .unwrap_or(0)
    };
    let t0 = std::time::Instant::now();
    while count() < 3 && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    let _ = child.wait();
    let at_kill = count();
    assert!(
        at_kill < 40,
        "the run finished before it could be interrupted"
    );
    assert!(!part.join("cases.csv").exists());
    // no half-written file: every case file parses
    for e in std::fs::read_dir(&cases).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|s| s.to_str()) == Some("json") {
            let t = std::fs::read_to_string(&p).unwrap();
            assert!(
                serde_json::from_str::<serde_json::Value>(&t).is_ok(),
                "{}",
                p.display()
            );
        }
    }
    let (code, err) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        part.to_str().unwrap(),
        "--threads",
        "2",
        "--resume",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains(&format!("({} reused)", at_kill)) || err.contains("reused"),
        "{err}"
    );
    assert_eq!(csv(&part), csv(&full));
}

#[test]
fn failing_cases_give_exit_code_1_and_are_marked() {
    let d = tmp("fail");
    let f = d.join("f.toml");
    std::fs::write(&f, "[meta]\nname = \"f\"\n[plants]\nlist = [{ id = \"u\", expression = \"exp(-0.4s)/(s-1)\" }, { id = \"s\", expression = \"exp(-s)/(s+1)\" }]\n[[tasks]]\nkind = \"design\"\nconstraints = [\"ms<=1.3\"]\n[report]\ncharts = false\n").unwrap();
    let (code, _) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        d.join("r").to_str().unwrap(),
    ]);
    assert_eq!(code, 1);
    let rs = rows(&d.join("r"));
    let u = row_of(&rs, "u");
    assert_eq!(
        (u["status"].as_str(), u["failed"].as_str()),
        ("infeasible", "true"),
        "{u:?}"
    );
    assert!(!u["reason"].is_empty(), "{u:?}");
    let s = row_of(&rs, "s");
    assert_eq!(
        (s["status"].as_str(), s["failed"].as_str()),
        ("ok", "false"),
        "{s:?}"
    );
    assert!(std::fs::read_to_string(d.join("r").join("summary.md"))
        .unwrap()
        .contains("**FAILED**"));
}

#[test]
fn broken_problem_files_name_file_line_and_column() {
    let d = tmp("broken");
    let cases: &[(&str, &str, &str)] = &[
        ("[meta]\nname = \"x\"\ncolour = 3\n[plants]\nexpression = \"1/(s+1)\"\n[[tasks]]\nkind = \"analyze\"\n", ":3:", "colour"),
        ("[meta]\nname = 7\n", ":2:", "string"),
        ("[meta]\nname = \"x\"\n[plants]\nexpression = \"exp(s^2)/(s+1)\"\n[[tasks]]\nkind = \"analyze\"\n", ":4:", "bad plant expression"),
        ("[meta]\nname = \"x\"\n[plants]\nexpression = \"1/(s+1)\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\", \"zz\"]\n", ":7:", "unknown rule 'zz'"),
        ("[meta]\nname = \"x\"\n[plants]\nexpression = \"1/(s+1)\"\n[[tasks]]\nkind = \"design\"\nconstraints = [\"ms>=2\"]\n", ":7:", "upper bound"),
        ("[meta]\nname = \"x\"\n[plants]\ntemplate = \"exp(-{t}s)/(s+1)\"\naxes.t = { linspace = [1, 2] }\n[[tasks]]\nkind = \"analyze\"\n", ":5:", "expected a tuple of size 3"),
        ("[meta]\nname = \"x\"\n[plants]\nexpression = \"1/(s+1)\"\n", "", "no [[tasks]]"),
        ("[meta]\nname = \"x\"\n[plants]\nexpression = \"1/(s+1)\"\n[[tasks]]\nkind = \"frobnicate\"\n", ":6:", "unknown task kind"),
        ("[meta]\nname = \"x\"\n[plants]\nexpression = \"1/(s+1)\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\nconstraints = [\"ms<=2\"]\n", ":6:", "does not belong"),
        ("[meta]\nname = \"x\"\n[plants]\ncatalog = \"amigo\"\nfamilies = [\"P42\"]\n[[tasks]]\nkind = \"analyze\"\n", ":4:", "selects no plant"),
    ];
    for (i, (body, pos, needle)) in cases.iter().enumerate() {
        let f = d.join(format!("b{i}.toml"));
        std::fs::write(&f, body).unwrap();
        let (code, err) = run(&[
            "run",
            f.to_str().unwrap(),
            "--out",
            d.join(format!("r{i}")).to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "case {i}: {err}");
        assert!(
            err.contains(&format!("b{i}.toml{pos}")),
            "case {i}: position '{pos}' not in {err}"
        );
        assert!(err.contains(needle), "case {i}: '{needle}' not in {err}");
        assert!(!err.contains("panicked"));
    }
    let (code, err) = run(&["run", d.join("nope.toml").to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("nope.toml"));
    let (code, err) = run(&[
        "run",
        &problem("quickstart.toml"),
        "--shard",
        "4/3",
        "--out",
        d.join("x").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("--shard"));
}

/// Issue 13 items 6 and 7: a case that cannot be done in bounded work (a delay of 1e6 against a
/// unit lag) and a case with a 1e-9 s delay among good ones: the sweep finishes with exit 1, the
/// bad row is failed with its reason, the others are fine, and --resume reuses every case.
#[test]
fn one_bad_case_does_not_stop_the_sweep_and_resume_works() {
    let d = tmp("badcase");
    let f = d.join("b.toml");
    std::fs::write(&f, "[meta]\nname = \"b\"\n[plants]\nlist = [{ id = \"good\", expression = \"exp(-s)/(s+1)\" }, { id = \"huge\", expression = \"exp(-1e6s)/(s+1)\" }, { id = \"tiny\", expression = \"exp(-1e-9s)/(s+1)\" }, { id = \"good2\", expression = \"exp(-0.5s)/(s+1)^2\" }]\n[[tasks]]\nkind = \"design\"\nconstraints = [\"ms<=1.4\"]\n[settings]\nmax_seconds = 20\n[report]\ncharts = false\n").unwrap();
    let out = d.join("r");
    let t0 = std::time::Instant::now();
    let (code, err) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "2",
    ]);
    assert_eq!(code, 1, "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(t0.elapsed().as_secs() < 60);
    let text = csv(&out);
    let rs = rows(&out);
    let huge = row_of(&rs, "huge");
    assert_eq!(
        (huge["status"].as_str(), huge["failed"].as_str()),
        ("error", "true"),
        "{huge:?}"
    );
    assert!(huge["reason"].contains("frequency points"), "{huge:?}");
    for id in ["good", "good2"] {
        let r = row_of(&rs, id);
        assert_eq!(
            (r["status"].as_str(), r["failed"].as_str()),
            ("ok", "false"),
            "{r:?}"
        );
    }
    let (code2, err2) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--resume",
    ]);
    assert_eq!(code2, 1, "{err2}");
    assert!(err2.contains("(4 reused)"), "{err2}");
    assert_eq!(csv(&out), text);
}

/// Issue 13 item 16: merge refuses folders of different problems; a different problem run into
/// a folder clears the old problem's studio files only.
#[test]
fn merge_of_different_problems_is_refused_and_reruns_clear_old_files() {
    let d = tmp("mix");
    let pa = d.join("a.toml");
    let pb = d.join("b.toml");
    let body = |expr: &str| {
        format!("[meta]\nname = \"m\"\n[plants]\nlist = [{{ id = \"x\", expression = \"{expr}\" }}, {{ id = \"y\", expression = \"exp(-2s)/(s+1)\" }}]\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\n[report]\ncharts = false\n")
    };
    std::fs::write(&pa, body("exp(-s)/(s+1)")).unwrap();
    std::fs::write(&pb, body("exp(-s)/(s+1)^2")).unwrap();
    let (sa, sb) = (d.join("sa"), d.join("sb"));
    let (c1, e1) = run(&[
        "run",
        pa.to_str().unwrap(),
        "--shard",
        "1/2",
        "--out",
        sa.to_str().unwrap(),
    ]);
    let (c2, e2) = run(&[
        "run",
        pb.to_str().unwrap(),
        "--shard",
        "2/2",
        "--out",
        sb.to_str().unwrap(),
    ]);
    assert_eq!((c1, c2), (0, 0), "{e1} {e2}");
    let merged = d.join("merged");
    let (code, err) = run(&[
        "merge",
        sa.to_str().unwrap(),
        sb.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("different problem"), "{err}");
    assert!(!merged.join("cases.csv").exists());
    // a different problem into a folder that holds a report: old case files go, a user's file stays
    let r = d.join("r");
    assert_eq!(
        run(&["run", pa.to_str().unwrap(), "--out", r.to_str().unwrap()]).0,
        0
    );
    std::fs::write(r.join("notes.txt"), "mine").unwrap();
    std::fs::write(r.join("cases").join("stale.json"), "{}").unwrap();
    assert_eq!(
        run(&["run", pb.to_str().unwrap(), "--out", r.to_str().unwrap()]).0,
        0
    );
    assert!(!r.join("cases").join("stale.json").exists());
    assert_eq!(
        std::fs::read_to_string(r.join("notes.txt")).unwrap(),
        "mine"
    );
    assert!(
        csv(&r).contains("(s + 1)^2") || csv(&r).contains("(s+1)^2"),
        "{}",
        csv(&r)
    );
}

/// Issue 13 items 4 and 19: a grid too large is refused before it is made; a bad axis value is named.
#[test]
fn oversized_grids_and_bad_axis_values_are_refused_with_the_place() {
    let d = tmp("grid");
    let f = d.join("g.toml");
    std::fs::write(&f, "[meta]\nname = \"g\"\n[plants]\ntemplate = \"exp(-{a}s)/({b}s+1)\"\naxes.a = { linspace = [0.1, 1.0, 100000] }\naxes.b = { linspace = [0.1, 1.0, 100000] }\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\n").unwrap();
    let t0 = std::time::Instant::now();
    let (code, err) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        d.join("r").to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("1.0000e10 cases"), "{err}");
    assert!(t0.elapsed().as_secs() < 10);
    std::fs::write(&f, "[meta]\nname = \"g\"\n[plants]\ntemplate = \"exp(-{a}s)/(s+1)\"\naxes.a = { values = [1.0, -2.0] }\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\n").unwrap();
    let (code, err) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        d.join("r").to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("a = -2"), "{err}");
    std::fs::write(&f, "[meta]\nname = \"g\"\n\n[plants]\nexpression = \"1/(s+1)\"\ncatalog = \"amigo\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\n").unwrap();
    let (code, err) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        d.join("r").to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(!err.contains(":1:1:"), "{err}");
}

/// The noise-robustness study (issue 14 item 4): task-setting sweeps (noise, seed, least
/// squares) over the METHODS 5.2 plants, deterministic across thread counts, exact at zero noise,
/// and the METHODS 5.3 claim that the bias-compensated LS reduces the delay error of the plain LS
/// under noise (there: SOPDT e^{-0.5s}/((2s+1)(s+1)), theta 0.408 plain against 0.505 compensated
/// at sigma = 0.1).
#[test]
fn noise_study_sweeps_task_settings_deterministically() {
    let p = problem("identification-noise.toml");
    let one = tmp("noise1");
    let two = tmp("noise2");
    let (c1, e1) = run(&["run", &p, "--out", one.to_str().unwrap(), "--threads", "1"]);
    assert_eq!(c1, 0, "{e1}");
    assert_eq!(
        run(&["run", &p, "--out", two.to_str().unwrap(), "--threads", "2"]).0,
        0
    );
    let text = csv(&one);
    assert_eq!(text, csv(&two));
    let mut rd = text.lines();
    let head: Vec<&str> = rd.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (id, noise, ls, status) = (
        col("case_id"),
        col("noise"),
        col("least_squares"),
        col("status"),
    );
    let (ke, te, the) = (col("k_error"), col("t_error"), col("theta_error"));
    let rows: Vec<Vec<String>> = rd
        .map(|l| {
            // no quoted commas before the error columns in ok rows; split the rest loosely
            l.split(',').map(str::to_string).collect()
        })
        .collect();
    assert_eq!(rows.len(), 6 * 6 * 20 * 2);
    assert!(
        rows[0][id].starts_with("fopdt_noise=0_seed=1_plain"),
        "{}",
        rows[0][id]
    );
    let mut theta = std::collections::BTreeMap::<(String, String), Vec<f64>>::new();
    for r in &rows {
        if r[status] != "ok" {
            continue;
        }
        let v = |i: usize| r[i].parse::<f64>().unwrap_or(f64::NAN).abs();
        if r[noise] == "0" {
            for i in [ke, te, the] {
                assert!(v(i) < 1e-3, "{}: {} = {}", r[id], head[i], r[i]);
            }
        }
        if r[noise] == "0.1" {
            let plant = r[id].split("_noise").next().unwrap().to_string();
            theta
                .entry((plant, r[ls].clone()))
                .or_default()
                .push(v(the));
        }
    }
    let mean = |v: &Vec<f64>| v.iter().sum::<f64>() / v.len() as f64;
    let better: Vec<&String> = theta
        .keys()
        .filter(|(_, l)| l == "plain")
        .map(|(p, _)| p)
        .filter(|p| {
            let bc = &theta[&((*p).clone(), "bias-compensated".to_string())];
            mean(bc) < mean(&theta[&((*p).clone(), "plain".to_string())])
        })
        .collect();
    assert!(
        better.iter().any(|p| *p == "sopdt"),
        "compensated better on {better:?}"
    );
    // the charts and the summary table
    for plant in ["fopdt", "sopdt", "third-order"] {
        for par in ["k", "t", "theta"] {
            let f = one.join("charts").join(format!("errors-{plant}-{par}.svg"));
            let svg = std::fs::read_to_string(&f).unwrap_or_default();
            assert!(
                svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
                "{}",
                f.display()
            );
            assert!(
                svg.contains("<polygon") || svg.contains("<path"),
                "{}",
                f.display()
            );
        }
    }
    let md = std::fs::read_to_string(one.join("summary.md")).unwrap();
    assert!(
        md.contains("Identification errors against `noise`") && md.contains("| bias-compensated |")
    );
}

#[test]
fn task_sweeps_are_checked_with_the_place() {
    let d = tmp("sweepbad");
    let cases = [
        ("[tasks.sweep]\nnoise = [-1.0]\n", "noise = -1"),
        ("[tasks.sweep]\nbogus = [1]\n", "cannot be swept"),
        ("[tasks.sweep]\nseed = { range = [3, 1] }\n", "range"),
        (
            "[tasks.sweep]\nleast_squares = [\"fancy\"]\n",
            "plain or bias-compensated",
        ),
        ("noise = 0.1\n[tasks.sweep]\nnoise = [0.2]\n", "both set"),
    ];
    for (i, (sweep, want)) in cases.iter().enumerate() {
        let body = format!(
            "[meta]\nname = \"s\"\n[plants]\nexpression = \"exp(-s)/(s+1)\"\n[[tasks]]\nkind = \"identify\"\n{sweep}"
        );
        let f = d.join(format!("p{i}.toml"));
        std::fs::write(&f, &body).unwrap();
        let (code, err) = run(&[
            "run",
            f.to_str().unwrap(),
            "--out",
            d.join("o").to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{body}: {err}");
        assert!(
            err.contains(want) && err.contains(&format!("p{i}.toml:")),
            "{body}: {err}"
        );
    }
}

#[test]
fn task_sweeps_shard_merge_and_resume_like_plant_sweeps() {
    let d = tmp("sweepshard");
    let body = "[meta]\nname = \"ts\"\n[plants]\nlist = [{ id = \"a\", expression = \"exp(-0.5s)/((2s+1)(s+1))\" }, { id = \"b\", expression = \"exp(-0.4s)/(s-1)\" }]\n[[tasks]]\nkind = \"identify\"\nduration = 30.0\ndt = 0.01\n[tasks.sweep]\nnoise = [0.0, 0.03]\nseed = { range = [1, 2] }\nleast_squares = [\"plain\", \"bias-compensated\"]\n[report]\ncharts = false\n";
    let f = d.join("ts.toml");
    std::fs::write(&f, body).unwrap();
    let f = f.to_str().unwrap();
    let full = d.join("full");
    assert_eq!(run(&["run", f, "--out", full.to_str().unwrap()]).0, 0);
    let text = csv(&full);
    assert_eq!(text.lines().count(), 1 + 2 * 2 * 2 * 2);
    assert!(
        text.contains("\na_noise=0.03_seed=2_bias-compensated,"),
        "{text}"
    );
    let (s1, s2) = (d.join("s1"), d.join("s2"));
    for (k, s) in [("1/2", &s1), ("2/2", &s2)] {
        assert_eq!(
            run(&["run", f, "--out", s.to_str().unwrap(), "--shard", k]).0,
            0
        );
    }
    let merged = d.join("merged");
    let (code, err) = run(&[
        "merge",
        s1.to_str().unwrap(),
        s2.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(csv(&merged), text);
    // resume: drop two case files, the rerun rebuilds the same rows
    for id in ["a_noise=0_seed=1_plain", "b_noise=0.03_seed=2_plain"] {
        std::fs::remove_file(full.join("cases").join(format!("{id}.json"))).unwrap();
    }
    assert_eq!(
        run(&["run", f, "--out", full.to_str().unwrap(), "--resume"]).0,
        0
    );
    assert_eq!(csv(&full), text);
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(full.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(m["counts"]["reused_cases"].as_u64(), Some(14));
    assert_eq!(m["resolved"]["task_axes"].as_array().unwrap().len(), 3);
}

/// Issue 15 item 2: the problem text the studio writes into `manifest.json` re-runs to the same
/// `cases.csv` (byte for byte) and the same problem hash and resolved settings.
#[test]
fn the_problem_in_the_manifest_reruns_to_the_same_cases() {
    let d = tmp("manifest-rerun");
    let first = d.join("first");
    let (code, err) = run(&[
        "run",
        &problem("quickstart.toml"),
        "--out",
        first.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let m1: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(first.join("manifest.json")).unwrap())
            .unwrap();
    let text = m1["problem_source"].as_str().unwrap();
    assert_eq!(
        text,
        std::fs::read_to_string(problem("quickstart.toml")).unwrap()
    );
    let again = d.join("again.toml");
    std::fs::write(&again, text).unwrap();
    let second = d.join("second");
    let (code, err) = run(&[
        "run",
        again.to_str().unwrap(),
        "--out",
        second.to_str().unwrap(),
        "--threads",
        "1",
    ]);
    assert_eq!(code, 0, "{err}");
    let m2: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(second.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(m1["problem_hash"], m2["problem_hash"]);
    assert_eq!(m1["resolved"], m2["resolved"]);
    assert_eq!(m2["counts"]["rows"].as_u64(), Some(15));
    assert_eq!(csv(&first), csv(&second));
    // every controller SPEC of the report reads back, and writes itself again
    let mut specs = 0;
    for r in rows(&first) {
        let spec = &r["controller_spec"];
        if spec.is_empty() {
            continue;
        }
        let c = loopstudio::controller::Controller::parse(spec)
            .unwrap_or_else(|e| panic!("{spec}: {e}"));
        assert_eq!(&c.to_spec(), spec);
        specs += 1;
    }
    assert_eq!(specs, 10);
}

/// Issue 15 item 2 / issue 9 item 2: a problem file takes the SPEC grammar of the command line,
/// the prefilter, limits and `tt` included; the report's SPEC column reads back to the same
/// controllers, and the prefilter changes the set-point response only.
#[test]
fn problem_files_take_the_full_spec_grammar() {
    let d = tmp("specs");
    let f = d.join("s.toml");
    let specs = [
        "tf:(0.5s+0.28)/s",
        "tf:(0.5s+0.28)/s,prefilter=1/(2s+1)",
        "pid:kc=0.8,ti=2,td=0.5,n=8,b=0.5,c=0,umin=-2,umax=3,tt=1.5",
        "pi:kc=0.5,ti=1.8,form=parallel",
    ];
    let list = specs
        .iter()
        .map(|s| format!("\"{s}\""))
        .collect::<Vec<_>>()
        .join(", ");
    std::fs::write(&f, format!("[meta]\nname = \"s\"\n[plants]\nexpression = \"exp(-s)/(s+1)^2\"\n[[tasks]]\nkind = \"simulate\"\ncontrollers = [{list}]\n[report]\ncharts = false\n")).unwrap();
    let out = d.join("r");
    let (code, err) = run(&["run", f.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let rs = rows(&out);
    assert_eq!(rs.len(), specs.len());
    for (r, s) in rs.iter().zip(specs) {
        assert_eq!(r["label"], s);
        let want = loopstudio::controller::Controller::parse(s).unwrap();
        let got = loopstudio::controller::Controller::parse(&r["controller_spec"]).unwrap();
        assert_eq!(got, want, "{}", r["controller_spec"]);
        assert_eq!(r["status"], "ok", "{r:?}");
    }
    assert!(
        rs[1]["controller_spec"].contains(",prefilter="),
        "{:?}",
        rs[1]
    );
    assert!(rs[2]["controller_spec"].contains(",tt=1.5"), "{:?}", rs[2]);
    let num =
        |r: &std::collections::BTreeMap<String, String>, k: &str| -> f64 { r[k].parse().unwrap() };
    // the same feedback path: the same load response and margins
    assert_eq!(rs[0]["iae_load"], rs[1]["iae_load"]);
    assert_eq!(rs[0]["ms"], rs[1]["ms"]);
    // no overshoot either way, so IAE = -d/ds [F T](0) and the prefilter 1/(2s+1) adds exactly
    // its time constant 2 to the set-point IAE
    assert_eq!(
        (num(&rs[0], "overshoot"), num(&rs[1], "overshoot")),
        (0.0, 0.0)
    );
    let extra = num(&rs[1], "iae_setpoint") - num(&rs[0], "iae_setpoint");
    assert!((extra - 2.0).abs() < 1e-4, "{extra}");
}

/// A CSV file read by a CSV parser: the header and the records as maps.
fn csv_maps(path: &Path) -> Vec<std::collections::BTreeMap<String, String>> {
    let mut r = ::csv::Reader::from_path(path).unwrap();
    let head = r.headers().unwrap().clone();
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            head.iter()
                .zip(rec.iter())
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

fn f(m: &std::collections::BTreeMap<String, String>, k: &str) -> f64 {
    m.get(k)
        .unwrap_or_else(|| panic!("no column {k}"))
        .parse()
        .unwrap_or_else(|_| panic!("{k} = '{}' is not a number", m[k]))
}

/// Run a problem body in a fresh folder; the report folder.
fn run_body(name: &str, body: &str) -> PathBuf {
    let d = tmp(name);
    let file = d.join(format!("{name}.toml"));
    std::fs::write(&file, body).unwrap();
    let out = d.join("out");
    let (code, err) = run(&[
        "run",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "2",
    ]);
    assert_eq!(code, 0, "{err}");
    out
}

const SIMC_TABLE: &str = "[meta]\nname = \"simc-table\"\n[plants]\ntemplate = \"exp(-{theta}s)/(s+1)\"\naxes.theta = { logspace = [0.01, 10.0, 7] }\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\", \"amigo\"]\nstructure = \"pid\"\n[report]\ntable = \"wide\"\ncase_charts = 1\n";

/// Issue 16: the normalised wide table of SIMC on exp(-theta s)/(s+1) is Skogestad's
/// K Kc = 0.5 tau/theta, Ti/tau = min(1, 8 theta/tau) at every row; one row per sweep point with
/// the numbers of the long `cases.csv`; readable case ids.
#[test]
fn normalised_wide_table_reproduces_simc_and_the_long_table() {
    let out = run_body("simc-table", SIMC_TABLE);
    let wide = csv_maps(&out.join("table-wide.csv"));
    let long = rows(&out);
    assert_eq!(wide.len(), 7, "one row per sweep point");
    let mut ids: Vec<&String> = wide.iter().map(|r| &r["case_id"]).collect();
    ids.dedup();
    assert_eq!(ids.len(), 7);
    assert_eq!(wide[0]["case_id"], "theta=0.01");
    assert_eq!(wide[1]["case_id"], "theta=0.03162");
    let mut branches = (0, 0);
    for w in &wide {
        assert_eq!(w["model_kind"], "fopdt");
        let (k, tau, theta) = (f(w, "k"), f(w, "tau"), f(w, "theta"));
        let r = theta / tau;
        assert!((f(w, "theta_over_tau") - r).abs() < 1e-9 * r);
        let kkc = f(w, "simc:k_kc");
        assert!((kkc - 0.5 / r).abs() < 1e-9 * kkc, "{w:?}");
        let ti = f(w, "simc:ti_norm");
        assert!((ti - (8.0 * r).min(1.0)).abs() < 1e-9, "{w:?}");
        if 8.0 * r < 1.0 {
            branches.0 += 1;
        } else {
            branches.1 += 1;
        }
        // the same numbers as the long table
        for label in ["simc", "amigo"] {
            let l = long
                .iter()
                .find(|x| x["case_id"] == w["case_id"] && x["label"] == label)
                .unwrap();
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-10 * a.abs().max(1.0);
            assert!(close(f(w, &format!("{label}:k_kc")), k * f(l, "kc")));
            assert!(close(f(w, &format!("{label}:ti_norm")), f(l, "ti") / tau));
            assert!(close(f(w, &format!("{label}:td_norm")), f(l, "td") / tau));
            for (a, b) in [("ms", "ms"), ("iae_load", "iae_load"), ("pm_deg", "pm_deg")] {
                assert_eq!(w[&format!("{label}:{a}")], l[b]);
            }
        }
    }
    assert!(branches.0 >= 2 && branches.1 >= 2, "{branches:?}");
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.contains("## Normalised tuning table") && md.contains("simc: K Kc"));
    assert!(md.contains("| theta=0.01 |"), "{md}");
}

/// The numbers of a `table.tex` body row: the cells after the first, `$` and `\times 10^{e}`
/// undone (`--` is none).
fn tex_numbers(line: &str) -> (String, Vec<Option<f64>>) {
    let line = line.trim_end().trim_end_matches("\\\\").trim();
    let mut cells = line.split(" & ");
    let first = cells.next().unwrap().replace("\\_", "_");
    let nums = cells
        .map(|c| {
            let c = c.trim().trim_matches('$');
            if c == "--" {
                return None;
            }
            let c = c.replace("\\times 10^{", "e").replace('}', "");
            Some(c.parse::<f64>().unwrap_or_else(|_| panic!("cell '{c}'")))
        })
        .collect();
    (first, nums)
}

/// Issue 16: `table.tex` has the CSV's numbers (to 4 significant digits) and compiles in a
/// minimal document when pdflatex is installed.
#[test]
fn table_tex_has_the_csv_numbers_and_compiles() {
    let out = run_body("simc-tex", SIMC_TABLE);
    let tex = std::fs::read_to_string(out.join("table.tex")).unwrap();
    assert!(tex.contains("\\toprule") && tex.contains("\\cmidrule(lr)") && tex.contains("(s)"));
    let wide = csv_maps(&out.join("table-wide.csv"));
    let body: Vec<&str> = tex
        .lines()
        .skip_while(|l| *l != "\\midrule")
        .skip(1)
        .take_while(|l| *l != "\\bottomrule")
        .collect();
    assert_eq!(body.len(), wide.len());
    let keys = ["k_kc", "ti_norm", "td_norm", "ms", "iae_load"];
    for (line, w) in body.iter().zip(&wide) {
        let (id, nums) = tex_numbers(line);
        assert_eq!(id, w["case_id"]);
        let mut want = vec![
            f(w, "k"),
            f(w, "tau"),
            f(w, "theta"),
            f(w, "theta_over_tau"),
        ];
        for m in ["simc", "amigo"] {
            want.extend(keys.iter().map(|k| f(w, &format!("{m}:{k}"))));
        }
        assert_eq!(nums.len(), want.len(), "{line}");
        for (got, want) in nums.iter().zip(&want) {
            let got = got.unwrap();
            assert!(
                (got - want).abs() <= 5e-4 * want.abs(),
                "{line}: {got} against {want}"
            );
        }
    }
    let has_latex = Command::new("pdflatex")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_latex {
        eprintln!("pdflatex not installed: table.tex not compiled");
        return;
    }
    let doc = out.join("doc.tex");
    std::fs::write(
        &doc,
        "\\documentclass{article}\n\\usepackage{booktabs}\n\\usepackage[landscape,margin=1cm]{geometry}\n\\begin{document}\n\\tiny\n\\input{table.tex}\n\\end{document}\n",
    )
    .unwrap();
    let o = Command::new("pdflatex")
        .args(["-interaction=nonstopmode", "-halt-on-error", "doc.tex"])
        .current_dir(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success() && out.join("doc.pdf").exists(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

fn valid_svg(path: &Path) -> String {
    let svg = std::fs::read_to_string(path).unwrap_or_else(|_| panic!("{}", path.display()));
    assert!(
        svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
        "{}",
        path.display()
    );
    svg
}

/// The texts of an SVG's `<text>` elements, trimmed.
fn svg_texts(svg: &str) -> Vec<String> {
    svg.split("</text>")
        .filter_map(|p| p.rfind('>').map(|i| p[i + 1..].trim().to_string()))
        .collect()
}

fn valid_png(path: &Path) {
    let b = std::fs::read(path).unwrap_or_else(|_| panic!("{}", path.display()));
    assert!(b.len() > 1000 && b.starts_with(b"\x89PNG\r\n\x1a\n") && &b[12..16] == b"IHDR");
}

/// Issue 16: sweep charts on a logspace axis have ticks at the decades; the trade-off chart; the
/// page sorts, filters and links each row to its charts; heat maps and the best-method map of a
/// two-axis sweep.
#[test]
fn charts_have_log_axes_tradeoff_and_heat_maps() {
    let out = run_body("simc-charts", SIMC_TABLE);
    let c = out.join("charts");
    for n in [
        "sweep-kc",
        "sweep-ms",
        "tradeoff",
        "load-theta=0.01",
        "cases-load",
    ] {
        valid_svg(&c.join(format!("{n}.svg")));
        valid_png(&c.join(format!("{n}.png")));
    }
    let svg = valid_svg(&c.join("sweep-kc.svg"));
    let texts = svg_texts(&svg);
    for tick in ["0.01", "0.1", "1", "10"] {
        assert!(
            texts.iter().any(|t| t == tick),
            "no decade tick {tick}: {texts:?}"
        );
    }
    assert!(!texts.iter().any(|t| t == "0.5"), "{texts:?}");
    assert!(
        !svg.contains("log10"),
        "a log axis, not log10 of the values"
    );
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("class=sortable") && html.contains("class=filter"));
    assert!(html.contains("<script>") && !html.contains("src=\"http"));
    assert!(
        html.contains("href=\"#chart-load-theta=0.01\"")
            && html.contains("id=\"chart-load-theta=0.01\"")
    );
    let two = run_body(
        "heat",
        "[meta]\nname = \"heat\"\n[plants]\ntemplate = \"exp(-{theta}s)/((s+1)*({t2}s+1))\"\naxes.theta = { logspace = [0.1, 1.0, 3] }\naxes.t2 = { values = [0.1, 0.5] }\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\", \"amigo\"]\n[report]\ncase_charts = 0\nms_bound = 1.6\n",
    );
    let c = two.join("charts");
    for n in [
        "heat-iae-load-simc",
        "heat-ms-amigo",
        "heat-kc-simc",
        "best-method",
        "tradeoff",
    ] {
        valid_svg(&c.join(format!("{n}.svg")));
        valid_png(&c.join(format!("{n}.png")));
    }
    let best = valid_svg(&c.join("best-method.svg"));
    assert!(best.contains("Ms &lt;= 1.6") || best.contains("Ms <= 1.6"));
    assert!(svg_texts(&valid_svg(&c.join("heat-ms-simc.svg"))).contains(&"Ms (-)".to_string()));
}

#[test]
fn unknown_report_options_name_the_field_and_the_value() {
    let d = tmp("badtable");
    let file = d.join("p.toml");
    std::fs::write(
        &file,
        "[meta]\nname = \"p\"\n[plants]\nexpression = \"exp(-s)/(s+1)\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\n[report]\ntable = \"tall\"\n",
    )
    .unwrap();
    let (code, err) = run(&[
        "run",
        file.to_str().unwrap(),
        "--out",
        d.join("o").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("p.toml:9:") && err.contains("table = \"tall\"") && err.contains("\"wide\""),
        "{err}"
    );
}

/// `--shard auto` from a SLURM job array (ID and COUNT, or MIN/MAX) and a Kubernetes Indexed
/// Job (0-based index with the completions count): the same slices as `--shard K/N`, merged
/// into the unsharded `cases.csv`.
#[test]
fn shard_auto_reads_slurm_and_kubernetes_variables() {
    let p = problem("fopdt-tuning-table.toml");
    let one = tmp("auto-one");
    assert_eq!(run(&["run", &p, "--out", one.to_str().unwrap()]).0, 0);
    let base = tmp("auto-shards");
    let mut dirs = Vec::new();
    for k in 1..=3usize {
        let d = base.join(format!("s{k}"));
        let mut cmd = bin();
        cmd.args(["run", &p, "--out", d.to_str().unwrap(), "--shard"]);
        match k {
            // SLURM --array=1-3
            1 => cmd
                .arg("auto")
                .env("SLURM_ARRAY_TASK_ID", "1")
                .env("SLURM_ARRAY_TASK_COUNT", "3"),
            // SLURM --array=10-12
            2 => cmd
                .arg("auto")
                .env("SLURM_ARRAY_TASK_ID", "11")
                .env("SLURM_ARRAY_TASK_MIN", "10")
                .env("SLURM_ARRAY_TASK_MAX", "12"),
            // Kubernetes Indexed Job, completions = 3
            _ => cmd.arg("auto/3").env("JOB_COMPLETION_INDEX", "2"),
        };
        let out = cmd.output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(m["shard"], format!("{k}/3"), "{m}");
        dirs.push(d.to_str().unwrap().to_string());
    }
    let merged = base.join("merged");
    let mut args = vec!["merge"];
    args.extend(dirs.iter().map(|s| s.as_str()));
    args.extend(["--out", merged.to_str().unwrap()]);
    assert_eq!(run(&args).0, 0);
    assert_eq!(csv(&merged), csv(&one));
    // no scheduler in the environment: exit 2 with the reason
    let out = bin()
        .args([
            "run",
            &p,
            "--out",
            base.join("x").to_str().unwrap(),
            "--shard",
            "auto",
        ])
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no scheduler"));
}

/// `problems/peer-sweep.toml`: the Python peer's 38 designs in one file (a task restricted to
/// the unstable cases by `cases = ["unstable-*"]`). Reference: the peer's `pid_opt.py` on
/// exp(-s)/(s+1), Ms <= 1.6: J = 0.599448 (its results/pid_opt_fopdt_theta1.last.json); the
/// unstable plants with theta >= 0.4 cannot reach Ms <= 1.6 (the peer's sweep.py docstring).
#[test]
fn peer_sweep_in_one_problem_file() {
    let out = tmp("peer-sweep");
    let (code, err) = run(&[
        "run",
        &problem("peer-sweep.toml"),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "infeasible rows by design: {err}");
    let rs = rows(&out);
    let designs: Vec<_> = rs.iter().filter(|r| r["task"] == "design").collect();
    assert_eq!(designs.len(), 38);
    for r in &designs {
        let case = &r["case_id"];
        let label = &r["label"];
        let theta: f64 = case.rsplit('=').next().unwrap().parse().unwrap();
        let infeasible = r["status"] == "infeasible";
        let expect = case.starts_with("unstable") && label == "ms1.6" && theta >= 0.4 - 1e-9;
        assert_eq!(infeasible, expect, "{case} {label}: {}", r["status"]);
        if label == "ms3" {
            assert!(case.starts_with("unstable"), "{case}");
        }
    }
    let j = designs
        .iter()
        .find(|r| r["case_id"] == "fopdt-theta=1" && r["label"] == "ms1.6")
        .unwrap();
    let ise: f64 = j["objective"].parse().unwrap();
    assert!((ise - 0.599448).abs() < 1e-3, "{ise}");
}

/// Each task kind has its own table (issue 9): the plant analysis with the ultimate point and the
/// stabilising gains in columns of their own, not in the PID columns of the tuning table.
/// References: e^{-s}/(s+1): w + atan(w) = pi gives wu = 2.0288, Ku = sqrt(1 + wu^2) = 2.2618,
/// Pu = 2 pi/wu = 3.0971; e^{-0.4s}/(s-1) is P-stabilised for k in (1, sqrt(1 + w^2)) with
/// atan(w) = 0.4 w (w = 3.1610), i.e. (1, 3.3154).
#[test]
fn each_task_kind_has_its_own_table() {
    let d = tmp("kinds");
    let f = d.join("k.toml");
    std::fs::write(&f, "[meta]\nname = \"k\"\n[plants]\nlist = [{ id = \"s\", expression = \"exp(-s)/(s+1)\" }, { id = \"u\", expression = \"exp(-0.4s)/(s-1)\" }]\n[[tasks]]\nkind = \"analyze\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\"]\n[report]\ncharts = false\n").unwrap();
    let (code, err) = run(&[
        "run",
        f.to_str().unwrap(),
        "--out",
        d.join("r").to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let md = std::fs::read_to_string(d.join("r").join("summary.md")).unwrap();
    let plant = md
        .split("## Plant analysis")
        .nth(1)
        .expect("a plant table")
        .split("## Tuning table")
        .next()
        .unwrap();
    assert!(
        plant.contains("| case | plant | status | Ku | wu (rad/s) | Pu (s) | P-stabilising k |"),
        "{plant}"
    );
    assert!(
        plant
            .contains("| s | `exp(-s)/(s+1)` | ok | 2.2618 | 2.0288 | 3.0971 | (0.0000, 2.2618) |"),
        "{plant}"
    );
    assert!(
        plant.contains(
            "| u | `exp(-0.4s)/(s-1)` | ok | 3.3154 | 3.1610 | 1.9877 | (1.0000, 3.3154) |"
        ),
        "{plant}"
    );
    let tuning = md
        .split("## Tuning table")
        .nth(1)
        .expect("a tuning table")
        .split("## Normalised")
        .next()
        .unwrap();
    assert!(
        !tuning.contains("| plant | ok |") && !tuning.contains("Ku "),
        "{tuning}"
    );
    assert_eq!(
        tuning
            .lines()
            .filter(|l| l.starts_with("| s |") || l.starts_with("| u |"))
            .count(),
        2,
        "{tuning}"
    );
    let html = std::fs::read_to_string(d.join("r").join("index.html")).unwrap();
    let t = html
        .split("id=\"t-plant\"")
        .nth(1)
        .expect("an HTML plant table")
        .split("</table>")
        .next()
        .unwrap();
    assert_eq!(
        t.matches("<tr>").count() + t.matches("<tr class=failed>").count(),
        3,
        "header + 2 rows: {t}"
    );
    assert!(
        t.contains("<td>2.2618</td><td>2.0288</td><td>3.0971</td>"),
        "{t}"
    );
}
