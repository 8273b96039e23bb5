//! Scenario problems (`[process]` + `kind = "scenario"`): the bundled tank and CSTR benchmarks
//! run end to end, their scores checked against the traces they come from, and bad files
//! rejected with the field and value named.

use loopstudio::studio::scenario::{parse_entry, parse_scenario, run_scenario, ControllerEntry};
use std::path::Path;
use std::process::Command;

fn problem(name: &str) -> loopstudio::studio::scenario::ScenarioProblem {
    let path = format!("{}/problems/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    parse_scenario(&path, &text, Path::new(&path).parent().unwrap()).unwrap()
}

#[test]
fn tank_benchmark_scores_follow_from_the_traces() {
    let p = problem("tank-benchmark");
    let res = run_scenario(&p).unwrap();
    assert_eq!(res.len(), p.task.controllers.len());
    for r in &res {
        assert_eq!(r.status, "ok", "{}: {:?}", r.label, r.reason);
        let tr = r.trace.as_ref().unwrap();
        // IAE recomputed from the trace (rectangle rule on the sample grid)
        let iae: f64 =
            tr.y.iter()
                .zip(&tr.r)
                .map(|(y, s)| r.entry.ts(p.task.ts) * (s - y).abs())
                .sum();
        assert!((r.iae.unwrap() - iae).abs() < 1e-9, "{}", r.label);
        assert_eq!(r.constraint_violations, 0, "{}", r.label);
        assert!(tr.u.iter().all(|u| (0.0..=3.0).contains(u)));
        // offset-free after the load: the last sample is at the set point
        assert!((tr.y.last().unwrap() - 1.0).abs() < 2e-3, "{}", r.label);
        assert_eq!(r.settling_times.len(), 2);
        assert!(
            r.settling_times.iter().all(|s| s.1.is_some()),
            "{}",
            r.label
        );
        // the load peak is the largest |r - y| after t = 81
        let peak =
            tr.t.iter()
                .zip(tr.y.iter().zip(&tr.r))
                .filter(|(t, _)| **t >= 81.0)
                .map(|(_, (y, s))| (s - y).abs())
                .fold(0.0, f64::max);
        assert!((r.peak_deviations[0].1 - peak).abs() < 1e-12);
        assert!(peak > 0.05 && peak < 0.3, "{}: {peak}", r.label);
        // QP statistics exactly for the predictive controllers
        assert_eq!(r.qp.is_some(), r.label.starts_with("mpc"), "{}", r.label);
        if let Some(q) = &r.qp {
            assert_eq!(q.solves, tr.t.len(), "{}", r.label);
            assert_eq!(q.fallbacks, 0);
        }
    }
    // METHODS 19.4: successive linearisation beats the model fixed at h = 1 on IAE
    let iae = |l: &str| {
        res.iter()
            .find(|r| r.label.contains(l))
            .unwrap()
            .iae
            .unwrap()
    };
    assert!(iae("linearisation=successive") < iae("linearisation=fixed"));
}

#[test]
fn cstr_benchmark_imc_is_refused_on_the_unstable_branch() {
    let p = problem("cstr-benchmark");
    let res = run_scenario(&p).unwrap();
    let by = |l: &str| res.iter().find(|r| r.label.starts_with(l)).unwrap();
    let nl = by("nonlinear-pid");
    assert_eq!(nl.status, "ok");
    let imc = by("nonlinear-imc");
    assert_eq!(imc.status, "failed");
    assert!(imc
        .reason
        .as_deref()
        .unwrap()
        .contains("open-loop unstable"));
    // with noise and the load, the scheduled PID and the PID fixed at the middle steady state
    // (both with the derivative on the measurement) are within 5 % on IAE (measured 3.81 and
    // 3.74)
    let fixed = by("local-imc");
    let (a, b) = (nl.iae.unwrap(), fixed.iae.unwrap());
    assert!((a - b).abs() < 0.05 * b, "{a} {b}");
    // METHODS 19.4: QDMC with the Kalman filter holds every set point within |du| <= 0.2 and
    // -1 <= u <= 1; with the pure DMC observer the unmeasured load at t = 10 makes its open-loop
    // model drift from the unstable plant and the set point 3.3 is lost (the report says so)
    let kal = by("qdmc:p=40,m=4,lambda=0.1,du_max=0.2,observer=kalman");
    assert_eq!(kal.status, "ok", "{:?}", kal.reason);
    assert_eq!(kal.constraint_violations, 0);
    let tr = kal.trace.as_ref().unwrap();
    assert!(tr.u.windows(2).all(|w| (w[1] - w[0]).abs() <= 0.2 + 1e-9));
    assert!(tr.u.iter().all(|u| (-1.0..=1.0).contains(u)));
    assert!((tr.y.last().unwrap() - 2.2).abs() < 0.02);
    let q = kal.qp.as_ref().unwrap();
    assert_eq!((q.solves, q.fallbacks), (tr.t.len(), 0));
    let dmc = by("qdmc:p=40,m=4,lambda=0.1,du_max=0.2,observer=dmc");
    assert_eq!(dmc.status, "offset", "{:?}", dmc.reason);
    assert_eq!(dmc.not_held, vec![1.0]);
    assert!(dmc.iae.unwrap() > 1.5 * kal.iae.unwrap());
}

#[test]
fn run_writes_the_scenario_report_and_exits_1_on_a_refused_controller() {
    let dir = std::env::temp_dir().join(format!("ls-scenario-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_loopstudio"))
        .args([
            "run",
            concat!(env!("CARGO_MANIFEST_DIR"), "/problems/cstr-benchmark.toml"),
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "scenario.csv",
        "scenario.json",
        "traces.csv",
        "summary.md",
        "index.html",
        "charts/response.svg",
        "charts/input.png",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let csv = std::fs::read_to_string(dir.join("scenario.csv")).unwrap();
    assert_eq!(csv.lines().count(), 6);
    assert!(csv
        .lines()
        .any(|l| l.contains("nonlinear-imc") && l.contains(",failed,")));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_entries_and_files_name_the_field_and_value() {
    assert!(matches!(
        parse_entry("nonlinear-pid:lambda=2").unwrap(),
        ControllerEntry::NonlinearPid { .. }
    ));
    for (spec, needle) in [
        ("nonlinear-pid:lambda=-1", "lambda = -1"),
        (
            "nonlinear-pid:lambda=1,scheduling=fast",
            "scheduling = 'fast'",
        ),
        ("local-imc:lambda=1,structure=pd", "structure = 'pd'"),
        ("rule:nosuch", "unknown rule 'nosuch'"),
        ("nonlinear-imc:lambda=1,tau=2", "key 'tau'"),
        ("pid:kc=nan", "pid:kc=nan"),
        ("mpc:p=10,m=20,lambda=1", "m = 20 must not exceed p = 10"),
        ("mpc:p=0,m=1,lambda=1", "p = '0'"),
        (
            "qdmc:p=10,m=2,lambda=1,linearisation=fixed",
            "key 'linearisation'",
        ),
        ("mpc:p=10,m=2,lambda=0", "lambda = 0"),
        (
            "mpc:p=10,m=2,lambda=1,observer=luenberger",
            "observer = 'luenberger'",
        ),
    ] {
        let e = parse_entry(spec).unwrap_err();
        assert!(e.contains(needle), "{spec}: {e}");
    }
    let base = "[meta]\nname = \"x\"\n[process]\nmodel = \"tank\"\n[[tasks]]\nkind = \"scenario\"\nts = 0.05\nduration = 10.0\nrange = [0.25, 4.0]\ncontrollers = [\"nonlinear-imc:lambda=1\"]\n";
    for (extra, needle) in [
        ("setpoints = \"0:1,2:x\"", "value 'x'"),
        ("setpoints = \"0:1,2:2,1:3\"", "times must increase"),
        (
            "setpoints = \"0:1\"\nload = \"ramp:t=1\"",
            "load 'ramp:t=1'",
        ),
        (
            "setpoints = \"0:1\"\nu_limits = [3.0, 0.0]",
            "u_limits = [3, 0]",
        ),
        ("setpoints = \"0:1\"\nnoise = -1.0", "noise = -1"),
        ("setpoints = \"0:1\"\nbogus = 1", "bogus"),
    ] {
        let text = format!("{base}{extra}\n");
        let e = parse_scenario("f.toml", &text, Path::new("."))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains(needle), "{extra}: {e}");
    }
    let e = parse_scenario(
        "f.toml",
        &base
            .replace("\"tank\"", "\"boiler\"")
            .replace("range", "setpoints = \"0:1\"\nrange"),
        Path::new("."),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("model = 'boiler'"), "{e}");
}

/// On a linear process every operating point has the same local model, so the scheduled PID
/// and the PID fixed at `design_at` (same design, same velocity form, derivative on the
/// measurement) must give the same run, to rounding. A fifth-order lag with gain -150 and a
/// delay of 0.2 (high order, a gain above 100, a negative gain).
#[test]
fn scheduled_and_fixed_pid_coincide_on_a_linear_process() {
    let dir = std::env::temp_dir().join(format!("ls-linear-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("lin.toml"),
        "[process]\nname = \"lin\"\nstates = [\"a\", \"b\", \"c\", \"d\", \"e\"]\ninput = \"u\"\noutput = \"e\"\n\
         parameters = { k = -150.0 }\nequations.a = \"-a + k*u\"\nequations.b = \"-b + a\"\nequations.c = \"-c + b\"\n\
         equations.d = \"-d + c\"\nequations.e = \"-e + d\"\ninput_delay = 0.2\n",
    )
    .unwrap();
    let text = "[meta]\nname = \"lin\"\n[process]\nfile = \"lin.toml\"\n[[tasks]]\nkind = \"scenario\"\nts = 0.05\n\
                duration = 60.0\nsetpoints = \"0:0,1:1\"\nload = \"step:t=30,size=0.001\"\nrange = [-5.0, 5.0]\n\
                controllers = [\"nonlinear-pid:lambda=2,structure=pi\", \"local-imc:lambda=2,structure=pi\", \"nonlinear-pid:lambda=2\"]\n";
    let p = parse_scenario("lin", text, &dir).unwrap();
    let res = run_scenario(&p).unwrap();
    // the PID truncation of this fifth-order lag has Td < 0: refused with the reason
    assert_eq!(res[2].status, "failed");
    assert!(
        res[2].reason.as_deref().unwrap().contains("Td = -"),
        "{:?}",
        res[2].reason
    );
    let (a, b) = (
        res[0].trace.as_ref().unwrap(),
        res[1].trace.as_ref().unwrap(),
    );
    assert_eq!(res[0].status, "ok", "{:?}", res[0].reason);
    let diff =
        a.y.iter()
            .zip(&b.y)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f64::max);
    assert!(diff < 1e-9, "{diff}");
    assert!((a.y.last().unwrap() - 1.0).abs() < 1e-3);
    let _ = std::fs::remove_dir_all(&dir);
}
