//! The binary: JSON contracts, exit codes, and bad input that must give exit code 2 with a
//! message naming the argument and value, never a panic.

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_loopstudio"))
}

fn run(args: &[&str]) -> (i32, String, String) {
    let out = bin().args(args).output().expect("binary runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn json(args: &[&str]) -> serde_json::Value {
    let (code, out, err) = run(args);
    assert_eq!(code, 0, "{args:?}: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{args:?}: {e}\n{out}"))
}

#[test]
fn analyze_plant_json_contract() {
    let v = json(&["analyze", "--plant", "exp(-0.4s)/(s-1)", "--json"]);
    for k in [
        "class",
        "rhp_poles",
        "integrators",
        "static_gain",
        "poles",
        "zeros",
        "phase_crossings",
        "ultimate_frequency",
        "ultimate_gain",
        "stabilising_gain_interval",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["class"], "unstable");
    assert_eq!(v["rhp_poles"], 1);
    let iv = v["stabilising_gain_interval"].as_array().unwrap();
    assert!(
        (iv[0].as_f64().unwrap() - 1.0).abs() < 1e-9
            && (iv[1].as_f64().unwrap() - 3.3154).abs() < 1e-3
    );
    assert!(v["phase_crossings"][0].get("critical_gain").is_some());
    let v = json(&["analyze", "--plant", "exp(-1.2s)/(s-1)", "--json"]);
    assert!(v["stabilising_gain_interval"].is_null());
}

#[test]
fn analyze_loop_json_contract() {
    let v = json(&[
        "analyze",
        "--plant",
        "exp(-0.4s)/(s-1)",
        "--controller",
        "pid:kc=2.253,ti=1.473,td=0.1945,n=10",
        "--json",
    ]);
    for k in [
        "closed_loop_stable",
        "closed_loop_rhp_poles",
        "gain_margin_upper",
        "gain_margin_upper_frequency",
        "gain_margin_lower",
        "gain_margin_lower_frequency",
        "phase_margin_deg",
        "phase_margin_frequency",
        "gain_crossover_frequencies",
        "phase_crossover_frequencies",
        "delay_margin",
        "ms",
        "ms_frequency",
        "mt",
        "robustness_index",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["closed_loop_stable"], true);
    assert!((v["gain_margin_upper"].as_f64().unwrap() - 1.660).abs() < 2e-3);
    // a stable plant has no lower gain margin: null
    let v = json(&[
        "analyze",
        "--plant",
        "exp(-s)/(s+1)",
        "--controller",
        "pi:kc=0.5,ti=1.2",
        "--json",
    ]);
    assert!(v["gain_margin_lower"].is_null());
}

#[test]
fn simulate_json_contract_and_csv() {
    let dir = std::env::temp_dir().join(format!("loopstudio-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("trace.csv");
    let v = json(&[
        "simulate",
        "--plant",
        "exp(-s)/(s+1)",
        "--controller",
        "pid:kc=0.7925,ti=0.8196,td=0.4359",
        "--input",
        "load",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    for k in [
        "stable",
        "ise",
        "iae",
        "itae",
        "overshoot",
        "peak_abs_error",
        "settling_time",
        "horizon",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    // the exact (Parseval) load ISE of this PID is 0.59957
    assert!((v["ise"].as_f64().unwrap() - 0.59957).abs() < 1e-4);
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.starts_with("t,r,d,u,y,e\n") && text.lines().count() > 100);
    let v = json(&[
        "simulate",
        "--plant",
        "exp(-s)/(s+1)",
        "--controller",
        "pi:kc=3,ti=1",
        "--input",
        "setpoint",
        "--json",
    ]);
    assert_eq!(v["stable"], false);
    assert!(v["ise"].is_null());
}

#[test]
fn tune_json_contract() {
    let v = json(&[
        "tune",
        "--plant",
        "exp(-s)/(s+1)",
        "--rule",
        "amigo",
        "--json",
    ]);
    for k in [
        "rule",
        "structure",
        "form",
        "kc",
        "ti",
        "td",
        "ideal",
        "model_used",
        "source",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert!((v["kc"].as_f64().unwrap() - 0.65).abs() < 1e-12);
    let v = json(&[
        "tune",
        "--plant",
        "exp(-0.5s)/((2s+1)(0.5s+1))",
        "--rule",
        "simc",
        "--form",
        "series",
        "--json",
    ]);
    assert_eq!(v["form"], "series");
    assert!(
        (v["kc"].as_f64().unwrap() - 2.0).abs() < 1e-12
            && (v["td"].as_f64().unwrap() - 0.5).abs() < 1e-12
    );
    assert!((v["ideal"]["kc"].as_f64().unwrap() - 2.5).abs() < 1e-12);
    // the spec it prints is accepted by analyze
    let spec = v["controller_spec"].as_str().unwrap().to_string();
    let a = json(&[
        "analyze",
        "--plant",
        "exp(-0.5s)/((2s+1)(0.5s+1))",
        "--controller",
        &spec,
        "--json",
    ]);
    assert_eq!(a["closed_loop_stable"], true);
    // a rule that does not apply: exit 1 with the reason
    let (code, out, _) = run(&[
        "tune",
        "--plant",
        "exp(-0.4s)/(s-1)",
        "--rule",
        "simc",
        "--json",
    ]);
    assert_eq!(code, 1);
    assert!(out.contains("not-applicable"));
}

#[test]
fn bad_input_exits_2_with_a_message() {
    let cases: &[(&[&str], &str)] = &[
        (&["analyze", "--plant", "exp(s^2)"], "column 5"),
        (&["analyze", "--plant", "exp(+s)"], "prediction"),
        (&["analyze", "--plant", "s^2/(s+1)"], "improper"),
        (&["analyze", "--plant", ""], "empty"),
        (&["analyze", "--plant", "1/(s+1"], "column 7"),
        (
            &["analyze", "--plant", "exp(-s)/(s+1) + 1"],
            "different delays",
        ),
        (
            &[
                "analyze",
                "--plant",
                "1/(s+1)",
                "--controller",
                "pi:kc=1,ti=0",
            ],
            "ti",
        ),
        (
            &[
                "analyze",
                "--plant",
                "1/(s+1)",
                "--controller",
                "pi:kc=1,ti=-1",
            ],
            "ti",
        ),
        (
            &[
                "analyze",
                "--plant",
                "1/(s+1)",
                "--controller",
                "pid:kc=1,ti=1,td=1,zz=2",
            ],
            "zz",
        ),
        (
            &[
                "analyze",
                "--plant",
                "1/(s+1)",
                "--controller",
                "pi:kc=nan,ti=1",
            ],
            "NaN",
        ),
        (
            &["analyze", "--plant", "1/(s+1)", "--controller", "xyz"],
            "--controller 'xyz'",
        ),
        (
            &["tune", "--plant", "1/(s+1)", "--rule", "nope"],
            "--rule 'nope'",
        ),
        (
            &[
                "tune",
                "--plant",
                "exp(-s)/(s+1)",
                "--rule",
                "imc",
                "--lambda=-1",
            ],
            "lambda",
        ),
        (
            &[
                "tune",
                "--plant",
                "exp(-s)/(s+1)",
                "--rule",
                "imc",
                "--structure",
                "pidd",
            ],
            "--structure",
        ),
        (
            &[
                "simulate",
                "--plant",
                "exp(-s)/(s+1)",
                "--controller",
                "pi:kc=1,ti=1",
                "--dt=-0.1",
            ],
            "dt",
        ),
        (
            &[
                "simulate",
                "--plant",
                "exp(-s)/(s+1)",
                "--controller",
                "pi:kc=1,ti=1",
                "--dt",
                "nan",
            ],
            "dt",
        ),
        (
            &[
                "simulate",
                "--plant",
                "exp(-s)/(s+1)",
                "--controller",
                "pi:kc=1,ti=1",
                "--input",
                "ramp",
            ],
            "ramp",
        ),
        (
            &[
                "simulate",
                "--plant",
                "exp(-s)/(s+1)",
                "--controller",
                "pid:kc=1,ti=1,td=0.3,n=inf",
            ],
            "filter",
        ),
        (
            &[
                "analyze",
                "--plant",
                "1/(s^2+1)",
                "--controller",
                "pi:kc=1,ti=1",
            ],
            "imaginary axis",
        ),
        (&["frobnicate"], "frobnicate"),
    ];
    for (args, needle) in cases {
        let (code, _, err) = run(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: '{needle}' not in: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn design_json_contract() {
    let v = json(&[
        "design",
        "--plant",
        "exp(-s)/(s+1)",
        "--structure",
        "pid",
        "--method",
        "optimal",
        "--objective",
        "ise",
        "--disturbance",
        "load",
        "--constraint",
        "ms<=1.6",
        "--json",
    ]);
    for k in [
        "status",
        "controller",
        "controller_spec",
        "objective",
        "constraints",
        "evaluation",
        "iterations",
        "evaluations",
        "solve_time_s",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    assert_eq!(v["status"], "converged");
    for k in ["kc", "ti", "td", "n", "b", "c", "form"] {
        assert!(v["controller"].get(k).is_some(), "controller.{k}");
    }
    let c0 = &v["constraints"][0];
    for k in ["name", "bound", "value", "satisfied", "active"] {
        assert!(c0.get(k).is_some(), "constraints[].{k}");
    }
    assert!(c0["value"].as_f64().unwrap() <= 1.6 + 1e-9 && c0["active"] == true);
    assert!(v["objective"].as_f64().unwrap() < 0.5997);
    // the controller_spec is accepted by analyze, and the analysis confirms the constraint
    let spec = v["controller_spec"].as_str().unwrap().to_string();
    let a = json(&[
        "analyze",
        "--plant",
        "exp(-s)/(s+1)",
        "--controller",
        &spec,
        "--json",
    ]);
    assert!(a["ms"].as_f64().unwrap() <= 1.6 * (1.0 + 1e-6));
    assert!(v["evaluation"]["analysis"]["closed_loop_stable"] == true);
    // infeasible: exit code 1 and the status
    let (code, out, _) = run(&[
        "design",
        "--plant",
        "exp(-2s)/(s-1)",
        "--structure",
        "pid",
        "--constraint",
        "gm>=1.2",
        "--json",
    ]);
    assert_eq!(code, 1);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["status"], "infeasible");
    assert!(v["reason"].is_string());
    // the robust method with a high-order controller
    let v = json(&[
        "design",
        "--plant",
        "exp(-s)/(s+1)",
        "--structure",
        "high-order:3",
        "--method",
        "robust",
        "--json",
    ]);
    assert_eq!(v["status"], "converged");
    assert!(v["controller_spec"].as_str().unwrap().starts_with("tf:"));
}

#[test]
fn design_bad_input() {
    let cases: &[(&[&str], &str)] = &[
        (
            &[
                "design",
                "--plant",
                "exp(-s)/(s+1)",
                "--constraint",
                "ms>=1.6",
            ],
            "upper bound",
        ),
        (
            &[
                "design",
                "--plant",
                "exp(-s)/(s+1)",
                "--constraint",
                "foo<=2",
            ],
            "unknown quantity",
        ),
        (
            &[
                "design",
                "--plant",
                "exp(-s)/(s+1)",
                "--constraint",
                "ms<=abc",
            ],
            "not a number",
        ),
        (
            &[
                "design",
                "--plant",
                "exp(-s)/(s+1)",
                "--constraint",
                "rho>=1.5",
            ],
            "out of range",
        ),
        (
            &["design", "--plant", "exp(-s)/(s+1)", "--structure", "pidd"],
            "--structure",
        ),
        (
            &["design", "--plant", "exp(-s)/(s+1)", "--method", "magic"],
            "--method",
        ),
        (
            &[
                "design",
                "--plant",
                "exp(-s)/(s+1)",
                "--objective",
                "tise:x",
            ],
            "tise",
        ),
        (
            &[
                "design",
                "--plant",
                "exp(-s)/(s+1)",
                "--disturbance",
                "noise",
            ],
            "disturbance",
        ),
        (
            &["design", "--plant", "exp(-s)/(s+1)", "--filter=-3"],
            "--filter",
        ),
        (
            &["design", "--plant", "exp(-s)/(s+1)", "--structure", "p"],
            "steady load error",
        ),
    ];
    for (args, needle) in cases {
        let (code, _, err) = run(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: '{needle}' not in: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn experiment_and_identify_round_trip() {
    let dir = std::env::temp_dir().join(format!("loopstudio-ident-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("relay.csv");
    let (code, _, err) = run(&[
        "experiment",
        "--plant",
        "exp(-0.5s)/((2s-1)(0.5s+1))",
        "--relay",
        "amplitude=1,bias=0.2",
        "--duration",
        "40",
        "--dt",
        "0.01",
        "--out",
        f.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&f).unwrap();
    assert!(text.starts_with('#') && text.contains("\nt,u,y\n"));
    let v = json(&["identify", "--data", f.to_str().unwrap(), "--json"]);
    for k in [
        "model",
        "expression",
        "order",
        "class",
        "static_gain",
        "fit",
        "relay",
        "candidates",
        "disturbance",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    for k in [
        "amplitude",
        "period",
        "ultimate_gain",
        "ultimate_frequency",
        "static_gain",
    ] {
        assert!(v["relay"].get(k).is_some(), "relay.{k}");
    }
    assert_eq!(v["order"], 2);
    assert_eq!(v["class"], "unstable");
    let den: Vec<f64> = v["model"]["den"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        (den[1] / den[0] - 1.5).abs() < 1e-4 && (den[2] / den[0] + 1.0).abs() < 1e-4,
        "{den:?}"
    );
    assert!((v["model"]["delay"].as_f64().unwrap() - 0.5).abs() < 1e-4);
    // the expression is accepted by analyze
    let a = json(&[
        "analyze",
        "--plant",
        v["expression"].as_str().unwrap(),
        "--json",
    ]);
    assert_eq!(a["rhp_poles"], 1);
    // a load disturbance removed
    let g = dir.join("load.csv");
    let (code, _, err) = run(&[
        "experiment",
        "--plant",
        "exp(-0.5s)/((2s+1)(s+1))",
        "--relay",
        "high=1,low=-1",
        "--duration",
        "40",
        "--dt",
        "0.01",
        "--load",
        "step:t=12,size=0.3",
        "--out",
        g.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let v = json(&[
        "identify",
        "--data",
        g.to_str().unwrap(),
        "--order",
        "2",
        "--disturbance",
        "auto",
        "--json",
    ]);
    assert!(
        (v["model"]["delay"].as_f64().unwrap() - 0.5).abs() < 1e-3,
        "{v}"
    );
}

#[test]
fn identify_bad_data() {
    let dir = std::env::temp_dir().join(format!("loopstudio-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut good = String::from("t,u,y\n");
    for k in 0..100 {
        good.push_str(&format!(
            "{:.1},{},{:.2}\n",
            k as f64 * 0.1,
            if (k / 10) % 2 == 0 { 1 } else { -1 },
            0.01 * k as f64
        ));
    }
    let cases: &[(&str, String, &str)] = &[
        ("nocol", "t,u\n0,1\n".to_string(), "missing column 'y'"),
        (
            "nan",
            good.replacen("0.3,1,0.03", "0.3,1,NaN", 1),
            "non-finite",
        ),
        (
            "time",
            good.replacen("0.3,1,0.03", "0.1,1,0.03", 1),
            "not increasing",
        ),
        (
            "noswitch",
            (0..100)
                .map(|k| format!("{},1,{}\n", k, k))
                .fold("t,u,y\n".to_string(), |a, b| a + &b),
            "no switching",
        ),
        (
            "short",
            (0..60)
                .map(|k| format!("{},{},0\n", k, if k < 20 || k >= 40 { 1 } else { -1 }))
                .fold("t,u,y\n".to_string(), |a, b| a + &b),
            "cycles",
        ),
        ("text", "t,u,y\n0,1,abc\n".to_string(), "not a number"),
    ];
    for (name, body, needle) in cases {
        let f = dir.join(format!("{name}.csv"));
        std::fs::write(&f, body).unwrap();
        let (code, _, err) = run(&["identify", "--data", f.to_str().unwrap()]);
        assert_eq!(code, 2, "{name}: {err}");
        assert!(err.contains(needle), "{name}: '{needle}' not in {err}");
        assert!(!err.contains("panicked"));
    }
    let (code, _, err) = run(&[
        "experiment",
        "--plant",
        "exp(-0.005s)/(s+1)",
        "--relay",
        "high=1,low=-1",
        "--duration",
        "10",
        "--dt",
        "0.01",
        "--out",
        dir.join("x.csv").to_str().unwrap(),
    ]);
    // any real delay: the delayed switches are propagated exactly (issue 8 item 9)
    assert_eq!(code, 0, "{err}");
    let (code, _, err) = run(&[
        "experiment",
        "--plant",
        "exp(-s)/(s+1)",
        "--relay",
        "high=1,low=2",
        "--duration",
        "10",
        "--dt",
        "0.01",
        "--out",
        dir.join("x.csv").to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("must exceed"), "{err}");
}

/// Run the binary under a time limit (killed after `secs`) and a 4 GiB address-space limit.
fn run_limited(args: &[&str], secs: u64) -> (i32, String, String) {
    use std::io::Read;
    let mut child = Command::new("sh")
        .arg("-c")
        .arg("ulimit -v 4194304 2>/dev/null; exec \"$0\" \"$@\"")
        .arg(env!("CARGO_BIN_EXE_loopstudio"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("binary runs");
    // drain the pipes on threads so a chatty child cannot block
    let mut so = child.stdout.take().unwrap();
    let mut se = child.stderr.take().unwrap();
    let to = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = so.read_to_string(&mut s);
        s
    });
    let te = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = se.read_to_string(&mut s);
        s
    });
    let t0 = std::time::Instant::now();
    let code = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st.code().unwrap_or(-1);
        }
        if t0.elapsed().as_secs() >= secs {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{args:?}: still running after {secs} s (killed)");
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    (code, to.join().unwrap(), te.join().unwrap())
}

/// The bad-input catalogue (issue 13): each input with its exit code and a word the message must
/// hold, under a time and memory limit, never a panic.
#[test]
fn bad_input_catalogue() {
    let dir = std::env::temp_dir().join(format!("loopstudio-catalogue-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.display().to_string()
    };
    let good_rows: String = (0..400)
        .map(|i| {
            format!(
                "{},{},{}\n",
                i as f64 * 0.05,
                if (i / 40) % 2 == 0 { 1 } else { -1 },
                0.1 * (i as f64 * 0.157).sin()
            )
        })
        .collect();
    let bom = file("bom.csv", &format!("\u{feff}t,u,y\n{good_rows}"));
    let dup = file("dup.csv", &format!("t,u,t,y\n0,1,0,0\n"));
    let cut = file("cut.csv", "t,u,y\n0,1,0\n0.05,1,0.0012");
    let huge = file("huge.csv", "t,u,y\n0,1,0\n0.05,1,1e300\n");
    let deep = format!("{}s{}", "(".repeat(5000), ")".repeat(5000));
    let minus = format!("{}1/(s+1)", "-".repeat(50_000));
    let out = dir.join("x.csv").display().to_string();
    let p = "exp(-s)/(s+1)";
    let pid = "pid:kc=1,ti=1,td=0.1";
    let cases: Vec<(Vec<&str>, i32, &str)> = vec![
        // 1: dt so small the delay line cannot be allocated
        (
            vec![
                "simulate",
                "--plant",
                p,
                "--controller",
                pid,
                "--dt",
                "1e-30",
            ],
            2,
            "samples exceed",
        ),
        // 10: a step so small that the horizon cannot be reached
        (
            vec![
                "simulate",
                "--plant",
                "1/(s+1)",
                "--controller",
                pid,
                "--dt",
                "1e-12",
            ],
            2,
            "too small",
        ),
        (
            vec![
                "simulate",
                "--plant",
                p,
                "--controller",
                pid,
                "--dt",
                "1e-12",
            ],
            2,
            "samples exceed",
        ),
        // 4: sizes that must be refused with the number
        (
            vec![
                "simulate",
                "--plant",
                p,
                "--controller",
                pid,
                "--horizon",
                "1e12",
            ],
            2,
            "samples exceed the limit of 10000000",
        ),
        (
            vec![
                "simulate",
                "--plant",
                p,
                "--controller",
                pid,
                "--horizon",
                "1e6",
                "--dt",
                "1e-6",
            ],
            2,
            "1.0000e12 samples",
        ),
        (
            vec![
                "experiment",
                "--plant",
                p,
                "--relay",
                "high=1,low=-1",
                "--duration",
                "1e12",
                "--dt",
                "0.01",
                "--out",
                &out,
            ],
            2,
            "samples exceed",
        ),
        (
            vec!["tune", "--plant", "exp(-1e-9s)/(s+1)", "--rule", "ah-relay"],
            1,
            "",
        ),
        (
            vec![
                "simulate",
                "--plant",
                p,
                "--controller",
                pid,
                "--horizon",
                "100",
                "--max-samples",
                "1000",
            ],
            2,
            "limit of 1000",
        ),
        // 5: nesting depth
        (
            vec!["analyze", "--plant", &deep],
            2,
            "nesting deeper than 200",
        ),
        (
            vec!["analyze", "--plant", &minus],
            2,
            "nesting deeper than 200",
        ),
        (
            vec!["analyze", "--plant", "((((s+1)^64)^64)^64)"],
            2,
            "degree 4096",
        ),
        // 7: a delay too long for bounded design work
        (
            vec![
                "design",
                "--plant",
                "exp(-1e6s)/(s+1)",
                "--constraint",
                "ms<=1.4",
            ],
            2,
            "frequency points",
        ),
        // 8: a negative-gain plant gets the sign flipped
        (
            vec!["tune", "--plant=-exp(-s)/(s+1)", "--rule", "zn-ultimate"],
            0,
            "",
        ),
        (
            vec!["tune", "--plant=-exp(-s)/(s+1)", "--rule", "simc"],
            0,
            "",
        ),
        // 13: an exhausted iteration budget is said so
        (
            vec![
                "design",
                "--plant",
                p,
                "--constraint",
                "ms<=1.4",
                "--max-iterations",
                "0",
            ],
            1,
            "",
        ),
        // 17: duplicate keys
        (
            vec![
                "experiment",
                "--plant",
                p,
                "--relay",
                "high=1,high=2,low=-1",
                "--duration",
                "50",
                "--dt",
                "0.01",
                "--out",
                &out,
            ],
            2,
            "given twice",
        ),
        (vec!["identify", "--data", &dup], 2, "column 't' twice"),
        // 18 and issue 8 item 7: values beginning with '-'
        (vec!["analyze", "--plant", "-7/(s+1)"], 0, ""),
        (vec!["analyze", "--plant", "-(s-1)/(s+1)^2"], 0, ""),
        (
            vec!["simulate", "--plant", p, "--controller", pid, "--dt", "-1"],
            2,
            "dt = -1",
        ),
        (
            vec![
                "simulate",
                "--plant",
                p,
                "--controller",
                pid,
                "--horizon",
                "-5",
            ],
            2,
            "horizon = -5",
        ),
        (
            vec![
                "simulate",
                "--plant",
                p,
                "--controller",
                pid,
                "--noise",
                "-1",
            ],
            2,
            "noise = -1",
        ),
        (
            vec!["tune", "--plant", p, "--rule", "imc", "--lambda", "-1"],
            2,
            "lambda = -1",
        ),
        (
            vec!["tune", "--plant", p, "--rule", "simc", "--tau-c", "-1"],
            2,
            "tau_c = -1",
        ),
        (
            vec!["tune", "--plant", p, "--rule", "imc", "--filter", "-1"],
            2,
            "filter = -1",
        ),
        (
            vec!["design", "--plant", p, "--filter", "-1"],
            2,
            "--filter -1",
        ),
        (
            vec!["run", "problems/quickstart.toml", "--shard", "-1/3"],
            2,
            "--shard '-1/3'",
        ),
        (
            vec![
                "experiment",
                "--plant",
                p,
                "--relay",
                "high=1,low=-1",
                "--duration",
                "-5",
                "--dt",
                "0.01",
                "--out",
                &out,
            ],
            2,
            "duration",
        ),
        // 19: messages that name the real problem
        (vec!["analyze", "--plant", "1/s^400"], 2, "limit of 64"),
        (vec!["identify", "--data", &huge], 2, "out of range"),
        // 20: a record cut mid-line
        (vec!["identify", "--data", &cut], 2, "cut off"),
    ];
    let t0 = std::time::Instant::now();
    for (args, want, needle) in &cases {
        let (code, _, err) = run_limited(args, 20);
        assert_eq!(code, *want, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: '{needle}' not in: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    // a UTF-8 BOM is not part of the first column's name
    let (_, _, err) = run_limited(&["identify", "--data", &bom], 20);
    assert!(!err.contains("missing column"), "{err}");
    assert!(
        !std::path::Path::new(&out).exists(),
        "a failed experiment left {out}"
    );
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "temporary files left: {left:?}");
    assert!(
        t0.elapsed().as_secs() < 60,
        "catalogue took {:?}",
        t0.elapsed()
    );
}

/// Issue 13 item 2: a closed pipe ends quietly (status 141), a full disk is an I/O error (exit 2).
#[test]
fn closed_and_full_stdout() {
    let bin = env!("CARGO_BIN_EXE_loopstudio");
    if std::path::Path::new("/dev/full").exists() {
        let o = Command::new(bin)
            .args(["analyze", "--plant", "exp(-s)/(s+1)"])
            .stdout(std::fs::File::create("/dev/full").unwrap())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("No space left"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // a closed stdout (the reader went away before the first write): quiet exit 141; the read
    // end is closed before the child starts, so the outcome does not depend on scheduling
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let child = Command::new(bin)
        .args(["analyze", "--plant", "exp(-s)/(s+1)", "--json"])
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(141), "{err}");
    assert!(err.is_empty(), "{err}");
}

/// Issue 13 item 9: a delay far below the loop's time scales does not cut the horizon short.
#[test]
fn tiny_delay_simulation_has_the_delay_free_answer() {
    let v = json(&[
        "simulate",
        "--plant",
        "exp(-1e-9s)/(s+1)",
        "--controller",
        "pid:kc=1,ti=1,td=0.1",
        "--json",
    ]);
    let iae = v["iae"].as_f64().unwrap();
    assert!((iae - 1.0).abs() < 2e-3, "IAE {iae}");
    assert!(v["horizon"].as_f64().unwrap() > 5.0, "{v}");
    assert_eq!(v["delay_neglected"], true);
}

/// Issue 13 items 8 and 13: statuses that say what happened.
#[test]
fn tune_and_design_statuses_are_honest() {
    // a negative-gain plant: the flipped controllers stabilise, kc < 0
    let (code, out, err) = run(&["tune", "--plant=-exp(-s)/(s+1)", "--rule", "all", "--json"]);
    assert!(code == 0 || code == 1, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for t in v["tunings"].as_array().unwrap() {
        if t["status"] == "ok" {
            assert!(t["kc"].as_f64().unwrap() < 0.0, "{t}");
        }
        if matches!(t["rule"].as_str(), Some("zn-ultimate" | "tyreus-luyben")) {
            assert_eq!(t["status"], "ok", "{t}");
        }
    }
    // a controller that destabilises is reported as such
    let (code, out, _) = run(&[
        "tune",
        "--plant",
        "exp(-s)/(s+1)",
        "--rule",
        "ah-phase-margin",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let stable = {
        let spec = v["controller_spec"].as_str().unwrap();
        let a = json(&[
            "analyze",
            "--plant",
            "exp(-s)/(s+1)",
            "--controller",
            spec,
            "--json",
        ]);
        a["closed_loop_stable"].as_bool().unwrap()
    };
    assert_eq!(v["status"] == "unstable", !stable, "{v}");
    assert_eq!(code, if stable { 0 } else { 1 });
    // the iteration limit
    let (code, out, _) = run(&[
        "design",
        "--plant",
        "exp(-s)/(s+1)",
        "--constraint",
        "ms<=1.4",
        "--max-iterations",
        "0",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["status"], "max_iterations", "{v}");
    assert_eq!(code, 1);
    let v = json(&[
        "design",
        "--plant",
        "exp(-s)/(s+1)",
        "--constraint",
        "ms<=1.4",
        "--json",
    ]);
    assert_eq!(v["status"], "converged");
    // item 14: a plant that only derivative action stabilises (pid:kc=3,ti=2,td=1 does)
    let v = json(&["design", "--plant", "1/(s^2-1)", "--json"]);
    assert_eq!(v["status"], "converged", "{v}");
    assert_eq!(
        v["evaluation"]["analysis"]["closed_loop_stable"], true,
        "{v}"
    );
}

/// Issue 10 item 2: `process --json` on the bundled CSTR (METHODS 13.3, 17.3) and bad input.
#[test]
fn process_json_contract() {
    let v = json(&[
        "process",
        "--model",
        "cstr-a",
        "--manifold",
        "0..6",
        "--json",
    ]);
    let ss = v["steady_states"].as_array().unwrap();
    assert_eq!(ss.len(), 3);
    let ys: Vec<f64> = ss.iter().map(|s| s["y"].as_f64().unwrap()).collect();
    for (y, want) in ys.iter().zip([0.8860, 2.7517, 4.7050]) {
        assert!((y - want).abs() < 1e-4, "{ys:?}");
    }
    let mid = &ss[1];
    assert_eq!(mid["stable"], false);
    assert_eq!(mid["unstable_type"], "I");
    let lin = &mid["linearisation"];
    let den: Vec<f64> = lin["den"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(den[0], 1.0);
    assert!((den[1] - 0.3446).abs() < 1e-4 && (den[2] + 0.4128).abs() < 1e-4);
    assert!((lin["static_gain"].as_f64().unwrap() + 1.3146).abs() < 2e-4);
    for k in ["a", "b", "c", "num", "expression"] {
        assert!(!lin[k].is_null(), "{k}");
    }
    // the expression is accepted by analyze --plant
    let a = json(&[
        "analyze",
        "--plant",
        lin["expression"].as_str().unwrap(),
        "--json",
    ]);
    assert_eq!(a["class"], "unstable");
    let eig = mid["eigenvalues"].as_array().unwrap();
    assert!((eig[1][0].as_f64().unwrap() - 0.4929).abs() < 1e-4);
    let tp = v["turning_points"].as_array().unwrap();
    assert_eq!(tp.len(), 2);
    assert!((tp[0]["u"].as_f64().unwrap() - 0.5269).abs() < 1e-4);
    assert!(v["manifold"].as_array().unwrap().len() > 100);
    // a process file whose output folds along the manifold (y = x2 - 6 x1): traced through
    // the folds by arclength, the three steady states at u = 0 found
    let file = std::env::temp_dir().join(format!("ls-fold-{}.toml", std::process::id()));
    std::fs::write(
        &file,
        "[process]\nname = \"fold\"\nstates = [\"x1\", \"x2\"]\nx0 = [0.45, 2.75]\n\
         input = \"u\"\noutput = \"x2 - 6*x1\"\n\
         parameters = { Da = 0.072, gamma = 20.0, B = 8.0, beta = 0.3 }\n\
         equations.x1 = \"-x1 + Da*(1 - x1)*exp(x2/(1 + x2/gamma))\"\n\
         equations.x2 = \"-x2 + B*Da*(1 - x1)*exp(x2/(1 + x2/gamma)) - beta*(x2 - u)\"\n",
    )
    .unwrap();
    let f = file.to_str().unwrap();
    let v = json(&[
        "process",
        "--model",
        f,
        "--range=-0.45..1",
        "--manifold=-0.45..1",
        "--json",
    ]);
    std::fs::remove_file(&file).ok();
    assert_eq!(v["steady_states"].as_array().unwrap().len(), 3, "{v}");
    assert_eq!(v["turning_points"].as_array().unwrap().len(), 2, "{v}");
    let ys: Vec<f64> = v["manifold"]
        .as_array()
        .unwrap()
        .iter()
        .map(|q| q["y"].as_f64().unwrap())
        .collect();
    assert!(ys.windows(2).any(|w| w[1] < w[0]) && ys[0] == -0.45 && ys[ys.len() - 1] == 1.0);
    // set B: one unstable focus (type III), G(0) = 5.948
    let v = json(&["process", "--model", "cstr-b", "--json"]);
    let ss = v["steady_states"].as_array().unwrap();
    assert_eq!(ss.len(), 1);
    assert_eq!(ss[0]["unstable_type"], "III");
    assert!((ss[0]["linearisation"]["static_gain"].as_f64().unwrap() - 5.948).abs() < 2e-3);
    // no steady state in the range: an outcome (exit 1) with the reason
    let (code, out, _) = run(&[
        "process", "--model", "tank", "--input", "1", "--range", "2..3", "--json",
    ]);
    assert_eq!(code, 1);
    assert!(out.contains("no steady state"), "{out}");
    for bad in [
        vec!["process", "--model", "nope"],
        vec!["process", "--model", "cstr-a", "--param", "da=-1"],
        vec!["process", "--model", "cstr-a", "--param", "zz=1"],
        vec![
            "process", "--model", "cstr-a", "--param", "da=1", "--param", "da=2",
        ],
        vec!["process", "--model", "cstr-a", "--range", "3..1"],
        vec!["process", "--model", "cstr-a", "--manifold", "a..b"],
        vec!["process", "--model", "tank", "--input", "nan"],
    ] {
        let (code, _, err) = run(&bad);
        assert_eq!(code, 2, "{bad:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// Issue 15 item 2: the command line takes the same lossless SPEC grammar as problem files: a
/// prefilter changes the set-point response only (`1/(2s+1)` adds its time constant 2 to the
/// IAE of a response without overshoot), and `analyze` echoes a SPEC that reads back.
#[test]
fn cli_takes_the_full_spec_grammar() {
    let sim = |c: &str, input: &str| {
        json(&[
            "simulate",
            "--plant",
            "exp(-s)/(s+1)^2",
            "--controller",
            c,
            "--input",
            input,
            "--json",
        ])
    };
    let (plain, filt) = ("tf:(0.5s+0.28)/s", "tf:(0.5s+0.28)/s,prefilter=1/(2s+1)");
    let (a, b) = (sim(plain, "setpoint"), sim(filt, "setpoint"));
    assert_eq!(a["overshoot"].as_f64(), Some(0.0), "{a}");
    let extra = b["iae"].as_f64().unwrap() - a["iae"].as_f64().unwrap();
    assert!((extra - 2.0).abs() < 1e-4, "{extra}");
    // the load response does not see the prefilter (the realisation has more states: rounding)
    let (la, lb) = (
        sim(plain, "load")["iae"].as_f64().unwrap(),
        sim(filt, "load")["iae"].as_f64().unwrap(),
    );
    assert!((la - lb).abs() <= 1e-12 * la, "{la} {lb}");
    let spec = "pid:kc=0.8,ti=2,td=0.5,n=8,b=0.5,c=0,umin=-2,umax=3,tt=1.5";
    for c in [filt, spec] {
        let v = json(&[
            "analyze",
            "--plant",
            "exp(-s)/(s+1)^2",
            "--controller",
            c,
            "--json",
        ]);
        let echoed = v["controller_spec"].as_str().unwrap();
        assert_eq!(
            loopstudio::controller::Controller::parse(echoed).unwrap(),
            loopstudio::controller::Controller::parse(c).unwrap(),
            "{echoed}"
        );
    }
    let (code, _, err) = run(&[
        "analyze",
        "--plant",
        "exp(-s)/(s+1)",
        "--controller",
        "tf:(s+1)/s,prefilter=",
        "--json",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("prefilter"), "{err}");
}
