//! The commands: each builds library inputs from the arguments, calls the library and prints.

use super::out::{errln, outln};
use super::{Command, DesignArgs, InputArg};
use anyhow::{anyhow, Context, Result};
use loopstudio::analysis::{analyze_loop, analyze_plant, StepInput};
use loopstudio::controller::Controller;
use loopstudio::design::rules::{tune, Rule, TuneOptions, TuneOutcome};
use loopstudio::model::Plant;
use loopstudio::{simulate, SimSettings};
use serde_json::{json, Value};
use std::process::ExitCode;

pub fn run(cmd: Command) -> Result<ExitCode> {
    match cmd {
        Command::Design(a) => design_cmd(&a),
        Command::Mpc(a) => super::mpc_cmd::mpc_cmd(&a),
        Command::Process {
            model,
            params,
            input,
            range,
            manifold,
            json,
        } => super::process_cmd::process_cmd(
            &model,
            &params,
            input,
            range.as_deref(),
            manifold.as_deref(),
            json,
        ),
        c @ Command::Experiment { .. } => experiment_dispatch(c),
        c @ Command::Identify { .. } => identify_dispatch(c),
        Command::Run {
            problem,
            out,
            threads,
            resume,
            shard,
        } => run_cmd(&problem, out, threads, resume, shard.as_deref()),
        Command::Merge { dirs, out } => merge_cmd(&dirs, &out),
        Command::Analyze {
            plant,
            controller,
            json,
        } => analyze(&plant, controller.as_deref(), json),
        Command::Simulate {
            plant,
            controller,
            input,
            horizon,
            dt,
            csv,
            noise,
            seed,
            json,
        } => {
            let s = SimSettings {
                dt,
                horizon,
                noise_std: noise,
                seed,
                record: csv.is_some(),
                ..Default::default()
            };
            simulate_cmd(&plant, &controller, input, &s, csv.as_deref(), json)
        }
        Command::Tune {
            plant,
            rule,
            structure,
            form,
            lambda,
            tau_c,
            phase_margin,
            filter,
            json,
        } => {
            let o = TuneOptions {
                structure: structure.structure(),
                form: form.form(),
                lambda,
                tau_c,
                phase_margin_deg: phase_margin,
                filter_n: filter,
            };
            tune_cmd(&plant, &rule, &o, json)
        }
    }
}

/// `experiment`: an element experiment (a process, or a square element) or a relay test of a plant.
fn experiment_dispatch(cmd: Command) -> Result<ExitCode> {
    match cmd {
        Command::Experiment {
            plant,
            process,
            params,
            input,
            at,
            relay,
            square,
            step,
            duration,
            dt,
            noise,
            seed,
            load,
            inner_gain,
            out,
        } if process.is_some() || square.is_some() => {
            super::experiment_cmd::element_experiment(&super::experiment_cmd::ElementArgs {
                plant: plant.as_deref(),
                process: process.as_deref(),
                params: &params,
                input,
                at: at.as_deref(),
                relay: relay.as_deref(),
                square: square.as_deref(),
                step,
                duration,
                dt,
                noise,
                seed,
                load: load.as_deref(),
                inner_gain,
                out: &out,
            })
        }
        Command::Experiment {
            plant,
            params,
            input,
            at,
            relay,
            step,
            duration,
            dt,
            noise,
            seed,
            load,
            inner_gain,
            out,
            ..
        } => {
            if !params.is_empty() || input.is_some() || at.is_some() || step.is_some() {
                return Err(anyhow!(
                    "--param, --input, --at and --step apply to --process experiments"
                ));
            }
            let plant = plant.ok_or_else(|| anyhow!("give --plant EXPR or --process FILE|NAME"))?;
            let relay = relay.ok_or_else(|| anyhow!("give --relay SPEC or --square SPEC"))?;
            experiment_cmd(
                &plant,
                &relay,
                duration,
                dt,
                noise,
                seed,
                load.as_deref(),
                inner_gain,
                &out,
            )
        }
        _ => Err(anyhow!("not an experiment command")),
    }
}

/// `identify`: the joint fit of two records, or one record.
fn identify_dispatch(cmd: Command) -> Result<ExitCode> {
    match cmd {
        Command::Identify {
            data,
            order,
            delay,
            disturbance,
            integrator,
            window,
            inner_gain,
            joint: Some(j),
            json,
        } => {
            if window != "P" || inner_gain.is_some() {
                return Err(anyhow!(
                    "--joint: the joint fit takes no --window or --inner-gain"
                ));
            }
            joint_cmd(
                &data,
                &j,
                &order,
                &delay,
                disturbance.name(),
                integrator,
                json,
            )
        }
        Command::Identify {
            data,
            order,
            delay,
            disturbance,
            integrator,
            window,
            inner_gain,
            joint: None,
            json,
        } => identify_cmd(
            &data,
            &order,
            &delay,
            disturbance.name(),
            integrator,
            &IdentFlags { window, inner_gain },
            json,
        ),
        _ => Err(anyhow!("not an identify command")),
    }
}

/// `merge`: shard folders into one report.
fn merge_cmd(dirs: &[std::path::PathBuf], out: &std::path::Path) -> Result<ExitCode> {
    let p = loopstudio::studio::merge_problem(dirs)?;
    let mut w = loopstudio::report::stream::ReportWriter::new(out, &p)?;
    let run = loopstudio::studio::merge_into(&p, dirs, out, &mut w)?;
    w.finish(&run)?;
    let s = run.summary;
    errln!(
        "merged {} cases ({} rows, {} failed) into {}",
        s.cases,
        s.rows,
        s.failed_rows,
        out.display()
    );
    Ok(if s.failed_rows > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

pub fn parse_plant(expr: &str) -> Result<Plant> {
    Plant::parse(expr).with_context(|| format!("--plant '{expr}'"))
}

pub fn parse_controller(spec: &str) -> Result<Controller> {
    Controller::parse(spec).with_context(|| format!("--controller '{spec}'"))
}

fn print_json(v: &Value) -> Result<()> {
    outln!("{}", serde_json::to_string_pretty(v).unwrap_or_default())?;
    Ok(())
}

fn merge(mut base: Value, extra: Value) -> Value {
    if let (Value::Object(b), Value::Object(e)) = (&mut base, extra) {
        for (k, v) in e {
            b.insert(k, v);
        }
    }
    base
}

fn fmt_opt(x: Option<f64>, unit: &str) -> String {
    match x {
        Some(v) if v.is_finite() => format!("{v:.6}{unit}"),
        _ => "none".into(),
    }
}

fn fmt_list(v: &[f64]) -> String {
    if v.is_empty() {
        return "none".into();
    }
    let mut out = v
        .iter()
        .take(12)
        .map(|x| format!("{x:.5}"))
        .collect::<Vec<_>>()
        .join(", ");
    if v.len() > 12 {
        out.push_str(&format!(", ... ({} more; --json lists all)", v.len() - 12));
    }
    out
}

fn analyze(plant: &str, controller: Option<&str>, json_out: bool) -> Result<ExitCode> {
    let g = parse_plant(plant)?;
    match controller {
        None => {
            let a = analyze_plant(&g).context("analysis of the plant")?;
            let st = loopstudio::analysis::relay_cycle::stabilisability(&g, &a);
            if json_out {
                print_json(&merge(
                    serde_json::to_value(&a)?,
                    serde_json::to_value(&st)?,
                ))?;
            } else {
                print_plant_analysis(&a, &st)?;
            }
        }
        Some(spec) => {
            let c = parse_controller(spec)?;
            let a = analyze_loop(&c, &g).context("analysis of the loop")?;
            if json_out {
                let v = merge(
                    serde_json::to_value(&a)?,
                    json!({"plant": g.to_expression(), "controller_spec": c.to_spec()}),
                );
                print_json(&v)?;
            } else {
                print_loop_analysis(&c, &g, &a)?;
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The human summary of `analyze --plant`.
fn print_plant_analysis(
    a: &loopstudio::PlantAnalysis,
    st: &loopstudio::analysis::relay_cycle::Stabilisability,
) -> Result<()> {
    outln!("plant            {}", a.expression)?;
    let ty = a
        .unstable_type
        .map(|t| format!(" (type {t:?})"))
        .unwrap_or_default();
    outln!(
        "class            {}{ty}; {} RHP pole(s), {} integrator(s)",
        a.class.as_str(),
        a.rhp_poles,
        a.integrators
    )?;
    outln!("static gain      {}", fmt_opt(a.static_gain, ""))?;
    let roots = |v: &[[f64; 2]]| {
        if v.is_empty() {
            "none".to_string()
        } else {
            v.iter()
                .map(|p| {
                    if p[1] == 0.0 {
                        format!("{:.6}", p[0])
                    } else {
                        format!("{:.6}{:+.6}j", p[0], p[1])
                    }
                })
                .collect::<Vec<_>>()
                .join(", ")
        }
    };
    outln!("poles            {}", roots(&a.poles))?;
    outln!("zeros            {}", roots(&a.zeros))?;
    outln!("delay            {} s", a.delay)?;
    outln!("-180 deg crossings (frequency rad/s : critical gain):")?;
    for p in a.phase_crossings.iter().take(12) {
        outln!("  {:>12.6} : {:.6}", p.frequency, p.critical_gain)?;
    }
    if a.phase_crossings.len() > 12 {
        outln!(
            "  ... {} more (--json lists all)",
            a.phase_crossings.len() - 12
        )?;
    }
    outln!(
        "ultimate point   wu = {}, Ku = {}, Pu = {}",
        fmt_opt(a.ultimate_frequency, " rad/s"),
        fmt_opt(a.ultimate_gain, ""),
        fmt_opt(a.ultimate_period, " s")
    )?;
    match a.stabilising_gain_interval {
        Some([lo, hi]) => outln!(
            "P-stabilising    k in ({lo:.6}, {})",
            if hi.is_finite() {
                format!("{hi:.6}")
            } else {
                "inf".into()
            }
        )?,
        None => outln!("P-stabilising    not stabilisable by proportional control")?,
    }
    let pt = |p: Option<loopstudio::analysis::relay_cycle::BoundaryPoint>| {
        p.map_or("none".to_string(), |p| {
            format!("w = {:.6} rad/s, k = {:.6}", p.frequency, p.gain)
        })
    };
    outln!("minimum point    {}", pt(st.minimum_point))?;
    outln!("maximum point    {}", pt(st.maximum_point))?;
    match &st.relay_limit_cycle {
        Some(c) => outln!(
            "relay cycle      P = {:.6} s (w = {:.6} rad/s), a = {:.6} h, DF gain {:.6}/h, multiplier {:.4}",
            c.period,
            c.frequency,
            c.amplitude,
            c.describing_gain,
            c.spectral_radius
        )?,
        None => outln!("relay cycle      none")?,
    }
    outln!(
        "relay-stabilisable {}{}",
        if st.relay_stabilisable { "yes" } else { "no" },
        st.relay_reason
            .as_ref()
            .map(|r| format!(" ({r})"))
            .unwrap_or_default()
    )?;
    outln!("experiments      {}", st.suited_experiments.join("; "))?;
    Ok(())
}

/// The human summary of `analyze --plant --controller`.
fn print_loop_analysis(c: &Controller, g: &Plant, a: &loopstudio::LoopAnalysis) -> Result<()> {
    outln!(
        "loop             C = {}, G = {}",
        c.to_spec(),
        g.to_expression()
    )?;
    let z = a
        .closed_loop_rhp_poles
        .map(|z| z.to_string())
        .unwrap_or_else(|| "infinitely many".into());
    outln!(
        "closed loop      {} ({z} RHP pole(s)); open loop {} RHP pole(s), {} integrator(s)",
        if a.closed_loop_stable {
            "stable"
        } else {
            "UNSTABLE"
        },
        a.open_loop_rhp_poles,
        a.open_loop_integrators
    )?;
    outln!(
        "gain margin      upper {} at {}; lower {} at {}",
        fmt_opt(a.gain_margin_upper, ""),
        fmt_opt(a.gain_margin_upper_frequency, " rad/s"),
        fmt_opt(a.gain_margin_lower, ""),
        fmt_opt(a.gain_margin_lower_frequency, " rad/s")
    )?;
    outln!(
        "phase margin     {} at {}",
        fmt_opt(a.phase_margin_deg, " deg"),
        fmt_opt(a.phase_margin_frequency, " rad/s")
    )?;
    outln!("delay margin     {}", fmt_opt(a.delay_margin, " s"))?;
    outln!(
        "Ms, Mt           {} at {}, {} at {}",
        fmt_opt(a.ms, ""),
        fmt_opt(a.ms_frequency, " rad/s"),
        fmt_opt(a.mt, ""),
        fmt_opt(a.mt_frequency, " rad/s")
    )?;
    outln!(
        "robustness index rho = min|1+L| = {:.6} at {:.6} rad/s",
        a.robustness_index,
        a.robustness_index_frequency
    )?;
    outln!(
        "gain crossovers  {}",
        fmt_list(&a.gain_crossover_frequencies)
    )?;
    outln!(
        "phase crossovers {}",
        fmt_list(&a.phase_crossover_frequencies)
    )?;
    if !a.closed_loop_stable {
        let iv: Vec<String> = a
            .stabilising_multipliers
            .iter()
            .map(|[l, h]| format!("({l:.5}, {h:.5})"))
            .collect();
        outln!(
            "stabilising loop-gain multipliers: {}",
            if iv.is_empty() {
                "none".into()
            } else {
                iv.join(", ")
            }
        )?;
    }
    Ok(())
}

fn simulate_cmd(
    plant: &str,
    controller: &str,
    input: InputArg,
    s: &SimSettings,
    csv: Option<&std::path::Path>,
    json_out: bool,
) -> Result<ExitCode> {
    let g = parse_plant(plant)?;
    let c = parse_controller(controller)?;
    let input = match input {
        InputArg::Load => StepInput::Load,
        InputArg::Setpoint => StepInput::Setpoint,
    };
    let r = simulate(&c, &g, input, s).context("simulation")?;
    if let (Some(path), Some(tr)) = (csv, &r.trace) {
        let mut out = String::from("t,r,d,u,y,e\n");
        for i in 0..tr.t.len() {
            out.push_str(&format!(
                "{},{},{},{},{},{}\n",
                tr.t[i],
                tr.r[i],
                tr.d[i],
                tr.u[i],
                tr.y[i],
                tr.r[i] - tr.y[i]
            ));
        }
        loopstudio::report::write_atomic(path, out.as_bytes())
            .with_context(|| format!("--csv '{}'", path.display()))?;
    }
    if json_out {
        let v = merge(
            serde_json::to_value(&r)?,
            json!({"plant": g.to_expression(), "controller_spec": c.to_spec()}),
        );
        print_json(&v)?;
    } else {
        outln!("loop        C = {}, G = {}", c.to_spec(), g.to_expression())?;
        outln!("input       unit {} step", input.as_str())?;
        outln!(
            "stable      {}{}",
            r.stable,
            if r.stable && !r.settled {
                " (not settled within the horizon)"
            } else {
                ""
            }
        )?;
        outln!("ISE         {}", fmt_opt(r.ise, ""))?;
        outln!("IAE         {}", fmt_opt(r.iae, ""))?;
        outln!("ITAE        {}", fmt_opt(r.itae, ""))?;
        if input == StepInput::Setpoint {
            outln!(
                "overshoot   {}",
                r.overshoot
                    .map(|o| format!("{:.4} %", 100.0 * o))
                    .unwrap_or("none".into())
            )?;
        }
        outln!("peak |e|    {}", fmt_opt(r.peak_abs_error, ""))?;
        outln!("settling    {}", fmt_opt(r.settling_time, " s (2 %)"))?;
        outln!("TV(u)       {}", fmt_opt(r.total_variation, ""))?;
        outln!("horizon     {:.4} s (dt {:.6} s)", r.horizon, r.dt)?;
        if r.delay_neglected {
            outln!(
                "note        the delay {} s is below 1e-6 of the loop's other time scales and was neglected",
                g.delay
            )?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// A rule's controller checked by the loop analysis: `Some(reason)` when it does not stabilise.
fn tuned_unstable(g: &Plant, out: &TuneOutcome) -> Result<Option<String>> {
    match out {
        TuneOutcome::Tuned(t) => {
            let a = analyze_loop(&Controller::Pid(t.pid.clone()), g)
                .context("analysis of the tuned loop")?;
            Ok(if a.closed_loop_stable {
                None
            } else {
                Some(format!(
                    "the rule's controller does not stabilise this plant (closed loop: {} RHP pole(s))",
                    a.closed_loop_rhp_poles
                        .map_or("infinitely many".to_string(), |z| z.to_string())
                ))
            })
        }
        TuneOutcome::NotApplicable { .. } => Ok(None),
    }
}

fn tune_json(o: &TuneOptions, out: &TuneOutcome, unstable: &Option<String>) -> Value {
    match out {
        TuneOutcome::Tuned(t) => json!({
            "status": if unstable.is_some() { "unstable" } else { "ok" },
            "reason": unstable,
            "rule": t.rule.as_str(),
            "structure": t.structure.as_str(),
            "form": o.form.as_str(),
            "kc": t.params.kc,
            "ti": t.params.ti,
            "td": t.params.td,
            "n": t.params.n,
            "ideal": {"kc": t.ideal.kc, "ti": t.ideal.ti, "td": t.ideal.td},
            "controller_spec": t.pid.to_spec(),
            "model_used": t.model_used,
            "source": t.source,
        }),
        TuneOutcome::NotApplicable { rule, reason } => json!({
            "status": "not-applicable",
            "rule": rule.as_str(),
            "structure": o.structure.as_str(),
            "form": o.form.as_str(),
            "reason": reason,
            "source": rule.source(),
        }),
    }
}

fn tune_cmd(plant: &str, rule: &str, o: &TuneOptions, json_out: bool) -> Result<ExitCode> {
    let g = parse_plant(plant)?;
    let rules: Vec<Rule> = if rule == "all" {
        Rule::ALL.to_vec()
    } else {
        vec![Rule::parse(rule).ok_or_else(|| {
            anyhow!(
                "--rule '{rule}': expected one of {} or all",
                Rule::ALL
                    .iter()
                    .map(|r| r.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        })?]
    };
    let mut outcomes = Vec::new();
    let mut checks = Vec::new();
    for r in &rules {
        let out = tune(&g, *r, o).with_context(|| format!("--rule {}", r.as_str()))?;
        checks.push(tuned_unstable(&g, &out)?);
        outcomes.push(out);
    }
    let all_ok = outcomes.iter().all(|x| matches!(x, TuneOutcome::Tuned(_)))
        && checks.iter().all(|c| c.is_none());
    if json_out {
        if rules.len() == 1 {
            print_json(&tune_json(o, &outcomes[0], &checks[0]))?;
        } else {
            print_json(
                &json!({"plant": g.to_expression(), "tunings": outcomes.iter().zip(&checks).map(|(x, c)| tune_json(o, x, c)).collect::<Vec<_>>()}),
            )?;
        }
    } else {
        outln!(
            "plant {}   ({} {} parameters; N = {})",
            g.to_expression(),
            o.structure.as_str(),
            o.form.as_str(),
            o.filter_n
        )?;
        outln!(
            "{:<16} {:>12} {:>12} {:>12}   model used",
            "rule",
            "Kc",
            "Ti",
            "Td"
        )?;
        for (x, c) in outcomes.iter().zip(&checks) {
            match x {
                TuneOutcome::Tuned(t) => outln!(
                    "{:<16} {:>12.6} {:>12} {:>12.6}   {}{}",
                    t.rule.as_str(),
                    t.params.kc,
                    if t.params.ti.is_finite() {
                        format!("{:.6}", t.params.ti)
                    } else {
                        "inf".into()
                    },
                    t.params.td,
                    t.model_used,
                    c.as_ref()
                        .map(|r| format!("   UNSTABLE: {r}"))
                        .unwrap_or_default()
                )?,
                TuneOutcome::NotApplicable { rule, reason } => {
                    outln!("{:<16} not applicable: {reason}", rule.as_str())?
                }
            }
        }
    }
    Ok(if all_ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn design_cmd(a: &DesignArgs) -> Result<ExitCode> {
    use loopstudio::design::{design, DesignStatus};
    let (g, spec) = design_problem(a)?;
    let out = design(&g, &spec).context("design")?;
    let spec_str = out.controller.as_ref().map(|c| c.to_spec());
    if a.json {
        print_json(&design_json(&g, &spec, &out, &spec_str))?;
    } else {
        print_design(&g, &spec, &out, &spec_str)?;
    }
    Ok(if out.status == DesignStatus::Converged {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// The plant and the design problem of the `design` arguments.
fn design_problem(a: &DesignArgs) -> Result<(Plant, loopstudio::design::DesignSpec)> {
    use loopstudio::design::problem::{Constraint, Criterion, Disturbance, Objective};
    use loopstudio::design::{DesignSpec, DesignStructure, Method};
    let g = parse_plant(&a.plant)?;
    let structure = DesignStructure::parse(&a.structure).ok_or_else(|| {
        anyhow!(
            "--structure '{}': expected p, pi, pid, pid2dof or high-order[:N] (N from 1 to 8)",
            a.structure
        )
    })?;
    let method = a.method.method();
    let default_obj = if method == Method::Robust {
        "iae"
    } else {
        "ise"
    };
    let criterion =
        Criterion::parse(a.objective.as_deref().unwrap_or(default_obj)).context("--objective")?;
    let default_dist = if method == Method::WisePid {
        "both"
    } else {
        "load"
    };
    let disturbance = Disturbance::parse(
        a.disturbance.as_deref().unwrap_or(default_dist),
        a.load_weight,
    )
    .context("--disturbance")?;
    let constraints = a
        .constraints
        .iter()
        .map(|c| Constraint::parse(c).with_context(|| format!("--constraint '{c}'")))
        .collect::<Result<Vec<_>>>()?;
    let form = a.form.form();
    if !(a.filter > 0.0) {
        return Err(anyhow!("--filter {}: must be > 0", a.filter));
    }
    let mut spec = DesignSpec::new(
        structure,
        Objective {
            criterion,
            disturbance,
        },
        constraints,
    );
    spec.method = method;
    spec.filter_n = a.filter;
    spec.form = form;
    spec.max_iterations = a.max_iterations;
    Ok((g, spec))
}

/// The JSON object of `design --json` (README: the keys).
fn design_json(
    g: &Plant,
    spec: &loopstudio::design::DesignSpec,
    out: &loopstudio::design::DesignOutcome,
    spec_str: &Option<String>,
) -> Value {
    let evaluation = match (&out.analysis, &out.load, &out.setpoint) {
        (Some(an), load, sp) => json!({
            "analysis": an,
            "load": load,
            "setpoint": sp,
        }),
        _ => Value::Null,
    };
    let controller = out.pid.as_ref().map(|p| json!({"kc": p.kc, "ti": p.ti, "td": p.td, "n": p.n, "b": p.b, "c": p.c, "form": p.form.as_str()}));
    json!({
        "status": out.status.name(),
        "reason": out.reason,
        "plant": g.to_expression(),
        "method": spec.method.name(),
        "structure": spec.structure.name(),
        "objective_kind": spec.objective.criterion.name(),
        "disturbance": spec.objective.disturbance.name(),
        "controller": controller,
        "controller_spec": spec_str,
        "objective": out.objective,
        "objective_optimiser": out.objective_optimiser,
        "constraints": out.constraints,
        "evaluation": evaluation,
        "iterations": out.iterations,
        "evaluations": out.evaluations,
        "solve_time_s": out.solve_time_s,
        "lambda": out.details.lambda(),
        "alpha": out.details.alpha(),
    })
}

/// The human summary of a design.
fn print_design(
    g: &Plant,
    spec: &loopstudio::design::DesignSpec,
    out: &loopstudio::design::DesignOutcome,
    spec_str: &Option<String>,
) -> Result<()> {
    {
        outln!("plant        {}", g.to_expression())?;
        outln!(
            "design       {} {} minimising {} ({})",
            spec.method.name(),
            spec.structure.name(),
            spec.objective.criterion.name(),
            spec.objective.disturbance.name()
        )?;
        outln!(
            "status       {}{}",
            out.status.name(),
            out.reason
                .as_ref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default()
        )?;
        if let Some(s) = &spec_str {
            outln!("controller   {s}")?;
        }
        if let Some(p) = &out.pid {
            outln!(
                "             Kc = {:.6}, Ti = {}, Td = {:.6} ({}), b = {}, c = {}",
                p.kc,
                if p.ti.is_finite() {
                    format!("{:.6}", p.ti)
                } else {
                    "inf".into()
                },
                p.td,
                p.form.as_str(),
                p.b,
                p.c
            )?;
        }
        if let Some(l) = out.details.lambda() {
            outln!(
                "             lambda = {l:.6}, alpha = {}",
                out.details
                    .alpha()
                    .map_or("-".into(), |x| format!("{x:.6}"))
            )?;
        }
        outln!(
            "objective    {} (simulation), {} (optimiser)",
            fmt_opt(out.objective, ""),
            fmt_opt(out.objective_optimiser, "")
        )?;
        for c in &out.constraints {
            outln!(
                "  {:<14} value {:<14} {}{}",
                c.name,
                c.value.map_or("none".into(), |x| format!("{x:.6}")),
                if c.satisfied { "ok" } else { "VIOLATED" },
                if c.active { " (active)" } else { "" }
            )?;
        }
        if let Some(an) = &out.analysis {
            outln!(
                "margins      GM {} / lower {}, PM {}, Ms {}, rho {:.4}",
                fmt_opt(an.gain_margin_upper, ""),
                fmt_opt(an.gain_margin_lower, ""),
                fmt_opt(an.phase_margin_deg, " deg"),
                fmt_opt(an.ms, ""),
                an.robustness_index
            )?;
        }
        outln!(
            "solver       {} iterations, {} evaluations, {:.4} s",
            out.iterations,
            out.evaluations,
            out.solve_time_s
        )?;
    }
    Ok(())
}

/// The progress bar of `run` on a terminal, fed by the studio's observer.
struct ProgressBarObserver(indicatif::ProgressBar);

impl ProgressBarObserver {
    fn new() -> ProgressBarObserver {
        ProgressBarObserver(indicatif::ProgressBar::hidden())
    }
}

impl loopstudio::studio::RunObserver for ProgressBarObserver {
    fn started(&self, todo: usize) {
        let b = &self.0;
        b.set_length(todo as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {pos}/{len} cases {elapsed} (eta {eta})",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_draw_target(indicatif::ProgressDrawTarget::stderr());
        b.reset_elapsed();
    }
    fn case_done(&self) {
        self.0.inc(1);
    }
    fn finished(&self) {
        self.0.finish_and_clear();
    }
}

/// `--threads` is capped at this multiple of the cores.
const MAX_THREADS_PER_CORE: usize = 4;

fn run_cmd(
    problem: &std::path::Path,
    out: Option<std::path::PathBuf>,
    threads: Option<usize>,
    resume: bool,
    shard: Option<&str>,
) -> Result<ExitCode> {
    use std::io::IsTerminal;
    if let Ok(text) = std::fs::read_to_string(problem) {
        if loopstudio::studio::scenario::is_scenario_file(&text) {
            return scenario_run(problem, &text, out, threads);
        }
    }
    let p = loopstudio::studio::load_problem(problem)?;
    let shard = match shard {
        None => None,
        Some(s) => Some(
            loopstudio::studio::parse_shard(s, &|v| std::env::var(v).ok())
                .map_err(|m| anyhow!(m))?,
        ),
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut threads = threads.unwrap_or(cores);
    if threads == 0 {
        return Err(anyhow!("--threads 0: must be at least 1"));
    }
    let cap = MAX_THREADS_PER_CORE * cores;
    if threads > cap {
        errln!(
            "warning: --threads {threads} capped at {cap} ({MAX_THREADS_PER_CORE} x {cores} cores)"
        );
        threads = cap;
    }
    let out = out.unwrap_or_else(|| std::path::PathBuf::from("reports").join(&p.name));
    let o = loopstudio::studio::RunOptions {
        out: out.clone(),
        threads,
        resume,
        shard,
    };
    let bar;
    let observer: &dyn loopstudio::studio::RunObserver = if std::io::stderr().is_terminal() {
        bar = ProgressBarObserver::new();
        &bar
    } else {
        &loopstudio::studio::Quiet
    };
    // a complete run streams its report as the cases finish; a shard writes case files only
    let run = if shard.is_none() {
        let mut w = loopstudio::report::stream::ReportWriter::new(&out, &p)?;
        let run = loopstudio::studio::run_streamed(&p, &o, observer, &mut w)?;
        w.finish(&run)?;
        run
    } else {
        loopstudio::studio::run_observed(&p, &o, observer)?
    };
    let s = run.summary;
    errln!(
        "{}: {} cases ({} reused), {} rows, {} failed or broke a constraint, {:.2} s -> {}",
        p.name,
        s.cases,
        s.reused,
        s.rows,
        s.failed_rows,
        s.seconds,
        out.display()
    );
    Ok(if s.failed_rows > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// `run` on a scenario problem (a `[process]` table): every controller through the scenario.
fn scenario_run(
    problem: &std::path::Path,
    text: &str,
    out: Option<std::path::PathBuf>,
    threads: Option<usize>,
) -> Result<ExitCode> {
    use loopstudio::studio::scenario::{parse_scenario, run_scenario};
    let dir = problem.parent().unwrap_or(std::path::Path::new("."));
    let p = parse_scenario(&problem.display().to_string(), text, dir)?;
    let out = out.unwrap_or_else(|| std::path::PathBuf::from("reports").join(&p.name));
    let t0 = std::time::Instant::now();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .map_err(|e| anyhow!("--threads: {e}"))?;
    let results = pool.install(|| run_scenario(&p))?;
    loopstudio::report::scenario::write_scenario_report(&out, &p, &results)?;
    let bad = results.iter().filter(|r| r.status != "ok").count();
    for r in &results {
        errln!(
            "  {:<48} {:<9} IAE {}{}",
            r.label,
            r.status,
            r.iae.map_or("-".into(), |v| format!("{v:.4}")),
            r.reason
                .as_deref()
                .map_or(String::new(), |m| format!("  ({m})"))
        );
    }
    errln!(
        "{}: {} controllers, {} failed or diverged, {:.2} s -> {}",
        p.name,
        results.len(),
        bad,
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(if bad > 0 {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

pub(super) fn parse_kv(spec: &str, what: &str) -> Result<(Vec<(String, f64)>, Vec<String>)> {
    let mut vals = Vec::new();
    let mut flags = Vec::new();
    for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        match item.split_once('=') {
            Some((k, v)) => {
                let x: f64 = v
                    .trim()
                    .parse()
                    .map_err(|_| anyhow!("{what} '{spec}': {k} = '{v}' is not a number"))?;
                if !x.is_finite() {
                    return Err(anyhow!("{what} '{spec}': {k} must be finite"));
                }
                if vals.iter().any(|(n, _)| n == k.trim()) {
                    return Err(anyhow!(
                        "{what} '{spec}': key '{}' is given twice",
                        k.trim()
                    ));
                }
                vals.push((k.trim().to_string(), x));
            }
            None => {
                if flags.iter().any(|f| f == item) {
                    return Err(anyhow!("{what} '{spec}': flag '{item}' is given twice"));
                }
                flags.push(item.to_string())
            }
        }
    }
    Ok((vals, flags))
}

#[allow(clippy::too_many_arguments)]
#[allow(clippy::too_many_arguments)]
fn experiment_cmd(
    plant: &str,
    relay: &str,
    duration: f64,
    dt: f64,
    noise: f64,
    seed: u64,
    load: Option<&str>,
    inner_gain: Option<f64>,
    out: &std::path::Path,
) -> Result<ExitCode> {
    use loopstudio::sim::relay::{relay_experiment, Load, Relay, RelayExperiment};
    let g = parse_plant(plant)?;
    let (relay_spec, integrator, sampled) = super::experiment_cmd::parse_relay(relay)?;
    let (high, low, hysteresis) = (relay_spec.high, relay_spec.low, relay_spec.hysteresis);
    let load = match load {
        None => None,
        Some(l) => Some(Load::parse(l).map_err(|e| anyhow!("--load '{l}': {e}"))?),
    };
    let x = RelayExperiment {
        relay: Relay {
            high,
            low,
            hysteresis,
        },
        integrator,
        duration,
        dt,
        noise_std: noise,
        seed,
        load,
        sampled,
    };
    if duration.is_finite() && dt.is_finite() && dt > 0.0 {
        loopstudio::limits::check_samples(duration / dt)
            .map_err(|e| anyhow!("--duration {duration} at --dt {dt}: {e}"))?;
    }
    let rec = match inner_gain {
        None => relay_experiment(&g, &x).context("experiment")?,
        Some(k) => loopstudio::sim::inner::inner_relay_experiment(&g, &x, k)
            .with_context(|| format!("--inner-gain {k}"))?,
    };
    if rec.diverged {
        let t_end = rec.t.last().copied().unwrap_or(0.0);
        // the prediction of the exact periodic solution (METHODS 10.4), where the analysis runs
        let prediction = loopstudio::analysis::analyze_plant(&g)
            .ok()
            .map(|a| loopstudio::analysis::relay_cycle::stabilisability(&g, &a))
            .map(|st| {
                let mut m = match (st.relay_stabilisable, &st.relay_reason) {
                    (false, Some(r)) => format!(" (predicted: not relay-stabilisable: {r})"),
                    (true, _) => {
                        " (predicted: relay-stabilisable; the start was too far from the cycle)"
                            .to_string()
                    }
                    (false, None) => String::new(),
                };
                if let Some(e) = st.suited_experiments.first() {
                    m.push_str(&format!("; suited: {e}"));
                }
                m
            })
            .unwrap_or_default();
        errln!(
            "experiment: the output diverged (|y| > 1e8 at t = {t_end}): the relay does not stabilise {}{prediction}; no record written",
            g.to_expression(),
        );
        return Ok(ExitCode::from(1));
    }
    let decision = if x.sampled { "sampled" } else { "continuous" };
    let mut text = format!("# loopstudio experiment\n# plant = {}\n# relay high = {high}, low = {low}, hysteresis = {hysteresis}, integrator = {}, decision = {decision}\n# duration = {duration}, dt = {dt}, noise = {noise}, seed = {seed}\n", g.to_expression(), x.integrator);
    if let Some(k) = inner_gain {
        text.push_str(&format!(
            "# inner loop: u_plant = {k} (u - y), u the relay output (identify with --inner-gain {k})\n"
        ));
    }
    if let Some(l) = &load {
        text.push_str(&format!(
            "# load = {}\n",
            serde_json::to_string(l).unwrap_or_default()
        ));
    }
    super::experiment_cmd::record_body(&mut text, Some(&rec.switches), &rec.t, &rec.u, &rec.y);
    loopstudio::report::write_atomic(out, text.as_bytes())
        .with_context(|| format!("--out '{}'", out.display()))?;
    errln!(
        "{} samples, {} relay switchings -> {}",
        rec.t.len(),
        rec.switches.len(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `--order auto | N | N,M` as `(order, numerator degree)`.
fn parse_order(o: &str) -> Result<(Option<usize>, Option<usize>)> {
    if o == "auto" {
        return Ok((None, None));
    }
    let bad = || anyhow!("--order '{o}': expected auto, N (1, 2 or 3) or N,M with 0 <= M < N");
    let (n, m) = match o.split_once(',') {
        Some((n, m)) => (n.trim(), Some(m.trim())),
        None => (o.trim(), None),
    };
    let n = n
        .parse::<usize>()
        .ok()
        .filter(|n| (1..=3).contains(n))
        .ok_or_else(bad)?;
    let m = match m {
        None => None,
        Some(m) => Some(m.parse::<usize>().ok().filter(|m| *m < n).ok_or_else(bad)?),
    };
    Ok((Some(n), m))
}

/// Read a record for `identify`: a UTF-8 BOM is skipped; duplicate column names, a last line
/// without its line end (a record cut off), more rows than the sample limit and values beyond
/// 1e100 are refused with the place.
fn read_record(p: &std::path::Path, flag: &str) -> Result<loopstudio::ident::Experiment> {
    use loopstudio::ident::read_csv;
    let ctx = || format!("{flag} '{}'", p.display());
    let raw = std::fs::read(p).with_context(ctx)?;
    let text = String::from_utf8(raw)
        .map_err(|e| anyhow!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()))
        .with_context(ctx)?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let mut data = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim_start().starts_with('#') && !l.trim().is_empty());
    if let Some((_, header)) = data.next() {
        let names: Vec<String> = header.split(',').map(|s| s.trim().to_lowercase()).collect();
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(anyhow!("the header names column '{n}' twice: {header}"))
                    .with_context(ctx);
            }
        }
        let mut rows = 0usize;
        for (k, line) in data {
            rows += 1;
            if rows > loopstudio::limits::max_samples() {
                return Err(anyhow!(
                    "more than {} rows (raise the limit with --max-samples or LOOPSTUDIO_MAX_SAMPLES)",
                    loopstudio::limits::max_samples()
                ))
                .with_context(ctx);
            }
            for (name, f) in names.iter().zip(line.split(',')) {
                if let Ok(v) = f.trim().parse::<f64>() {
                    if v.is_finite() && v.abs() > 1e100 {
                        return Err(anyhow!(
                            "line {}: {name} = {v:e} is out of range (|value| <= 1e100)",
                            k + 1
                        ))
                        .with_context(ctx);
                    }
                }
            }
        }
    }
    if !text.is_empty() && !text.ends_with('\n') {
        let last = text.lines().last().unwrap_or("");
        if !last.trim_start().starts_with('#') && !last.trim().is_empty() {
            return Err(anyhow!(
                "the last line '{last}' has no line end: the record looks cut off (end the file with a newline if it is complete)"
            ))
            .with_context(ctx);
        }
    }
    read_csv(text).with_context(ctx)
}

/// The identify flags beyond the fit settings.
struct IdentFlags {
    window: String,
    inner_gain: Option<f64>,
}

fn parse_window(w: &str) -> Result<loopstudio::ident::WindowChoice> {
    use loopstudio::ident::WindowChoice;
    Ok(match w {
        "auto" => WindowChoice::Auto,
        "P" | "p" => WindowChoice::Period,
        v => WindowChoice::Value(
            v.parse::<f64>()
                .ok()
                .filter(|l| *l > 0.0 && l.is_finite())
                .ok_or_else(|| anyhow!("--window '{v}': expected auto, P or a length > 0 (s)"))?,
        ),
    })
}

fn identify_cmd(
    data: &std::path::Path,
    order: &str,
    delay: &str,
    disturbance: &str,
    integrator: bool,
    flags: &IdentFlags,
    json_out: bool,
) -> Result<ExitCode> {
    use loopstudio::ident::{
        band_check, identify_with, supported_order, validate, IdentOptions, IdentSettings,
    };
    let opts = IdentOptions {
        window: parse_window(&flags.window)?,
        inner_gain: flags.inner_gain,
    };
    let x = read_record(data, "--data")?;
    let (order, numerator) = parse_order(order)?;
    let delay = match delay {
        "auto" => None,
        d => Some(
            d.parse::<f64>()
                .ok()
                .filter(|v| *v >= 0.0 && v.is_finite())
                .ok_or_else(|| anyhow!("--delay '{d}': expected auto or a value >= 0"))?,
        ),
    };
    let (q, trim) = match disturbance {
        "none" => (0, false),
        "step" => (1, true),
        "ramp" => (2, true),
        "auto" => (3, true),
        d => {
            return Err(anyhow!(
                "--disturbance '{d}': expected none, step, ramp or auto"
            ))
        }
    };
    let settings = IdentSettings {
        order,
        delay,
        q,
        trim,
        integrator,
        bias_compensation: true,
        numerator,
    };
    let r = identify_with(&x, &settings, &opts)
        .with_context(|| format!("--data '{}'", data.display()))?;
    // a requested order the data do not support is lowered, and the report says why
    let (r, reduction) = supported_order(&x, &settings, &opts, r);
    let (r, type_steering) = loopstudio::ident::steer_by_type(&x, &settings, &opts, r);
    let settings = IdentSettings {
        order: reduction.as_ref().map(|red| red.used).or(settings.order),
        numerator: match (&reduction, settings.numerator) {
            (Some(red), Some(m)) => Some(m.min(red.used.saturating_sub(1))),
            (_, m) => m,
        },
        ..settings
    };
    let val = validate(&x, &r, &settings, &opts);
    let p = &r.plant;
    let types = loopstudio::ident::type_check(&x, &r);
    let rejected = band_check(p, &x, r.relay.period)
        .map(|m| format!("{m}: the fit is not trustworthy, try a lower --order"))
        .or_else(|| {
            types.as_ref().filter(|t| !t.ok).map(|t| {
                format!(
                    "type check (METHODS 12.1): the model is {} but {}",
                    t.model_type, t.evidence
                )
            })
        });
    let v = json!({
        "status": if rejected.is_some() { "rejected" } else { "ok" },
        "reason": rejected,
        "type_check": types,
        "type_steering": type_steering,
        "input": if x.held_input() { "sampled (held): square element" } else { "relay" },
        "order_reduction": reduction,
        "model": {"num": p.tf.num.descending(), "den": p.tf.den.descending(), "delay": p.delay},
        "expression": p.to_expression(),
        "order": r.fit.n,
        "numerator_degree": r.fit.m,
        "class": p.class().as_str(),
        "static_gain": p.static_gain(),
        "fit": r.fit.loss,
        "windows": {"used": r.fit.rows_used, "total": r.fit.rows_total, "choice": r.windows.choice, "length": r.windows.length, "periods": r.windows.periods, "step": r.windows.step, "reason": r.windows.reason, "candidates": r.windows.candidates},
        "inner_gain": flags.inner_gain,
        "validation": val,
        "condition": r.fit.condition,
        "relay": {"amplitude": r.relay.amplitude, "period": r.relay.period, "ultimate_gain": r.relay.ultimate_gain, "ultimate_frequency": r.relay.ultimate_frequency, "static_gain": r.relay.static_gain, "integrating": r.relay.integrating, "cycles": r.relay.cycles, "point_phase_deg": r.relay.point_phase_deg, "ultimate_gain_corrected": r.relay.ultimate_gain_corrected},
        "candidates": r.candidates,
        "disturbance": {"requested": disturbance, "frequency_weight_q": q, "trimmed_windows": r.fit.rows_total - r.fit.rows_used},
        "noise_std": r.noise_std,
        "atv_fopdt": r.atv.as_ref().map(|a| a.to_expression()),
    });
    if json_out {
        print_json(&v)?;
    } else {
        print_identified(&r, reduction.as_ref(), &val, rejected.as_deref())?;
    }
    Ok(if rejected.is_some() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    })
}

/// The human summary of `identify`.
fn print_identified(
    r: &loopstudio::Identified,
    reduction: Option<&loopstudio::ident::validation::OrderReduction>,
    val: &loopstudio::ident::validation::Validation,
    rejected: Option<&str>,
) -> Result<()> {
    let p = &r.plant;
    outln!("model        {}", p.to_expression())?;
    if let Some(red) = reduction {
        outln!(
            "order        {} requested, {} used: {}",
            red.requested,
            red.used,
            red.reasons.join("; ")
        )?;
    }
    outln!(
        "class        {} (order {}, numerator degree {})",
        p.class().as_str(),
        r.fit.n,
        r.fit.m
    )?;
    outln!("static gain  {}", fmt_opt(p.static_gain(), ""))?;
    outln!(
        "fit          J = {:.3e} over {} of {} windows",
        r.fit.loss,
        r.fit.rows_used,
        r.fit.rows_total
    )?;
    outln!(
        "relay        a = {:.6}, P = {:.6}, Ku(DF) = {:.6}, wu = {:.6}, K(bias) = {}",
        r.relay.amplitude,
        r.relay.period,
        r.relay.ultimate_gain,
        r.relay.ultimate_frequency,
        fmt_opt(r.relay.static_gain, "")
    )?;
    for c in &r.candidates {
        outln!(
            "  candidate n={} m={}: theta = {:.6}, J = {:.3e}",
            c.n,
            c.m,
            c.theta,
            c.loss
        )?;
    }
    if let Some(a) = &r.atv {
        outln!("ATV FOPDT    {}", a.to_expression())?;
    }
    outln!(
        "window       L = {:.6} ({:.3} P, {}): {}",
        r.windows.length,
        r.windows.periods,
        r.windows.choice,
        r.windows.reason
    )?;
    match &val.limit_cycle {
        Some(c) => outln!(
            "validation   predicted cycle a = {:.6}, P = {:.6} ({:+.3} %, {:+.3} %): {}",
            c.predicted_amplitude,
            c.predicted_period,
            100.0 * c.amplitude_error,
            100.0 * c.period_error,
            if c.ok { "within 2 %" } else { "NOT within 2 %" }
        )?,
        None => outln!(
            "validation   {}",
            val.limit_cycle_note.as_deref().unwrap_or("no limit cycle")
        )?,
    }
    outln!(
        "             residual NRMS {:.3e} (data used), {} (held out); support {:.4} .. {:.4} rad/s",
        val.residual.data_used,
        val.residual.held_out.map_or("-".into(), |v| format!("{v:.3e}")),
        val.support.low,
        val.support.high
    )?;
    if let Some(why) = rejected {
        outln!("REJECTED     {why}")?;
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn joint_cmd(
    data: &std::path::Path,
    joint: &std::path::Path,
    order: &str,
    delay: &str,
    disturbance: &str,
    integrator: bool,
    json_out: bool,
) -> Result<ExitCode> {
    use loopstudio::ident::identify_joint_with;
    if integrator || delay != "auto" || disturbance != "none" {
        return Err(anyhow!("--joint: the joint fit takes the plain relay record in --data and the relay + integrator or square-element record in --joint, with auto delay and no disturbance option"));
    }
    let (n, num) = match parse_order(order)? {
        (None, _) => (2, 0),
        (Some(n), m) => (n, m.unwrap_or(0)),
    };
    let read = read_record;
    let second = read(joint, "--joint")?;
    let second_kind = if second.held_input() {
        "square-element"
    } else {
        "relay + integrator"
    };
    let (m, fit) =
        identify_joint_with(&read(data, "--data")?, &second, n, num).context("joint fit")?;
    let v = json!({
        "model": {"num": m.tf.num.descending(), "den": m.tf.den.descending(), "delay": m.delay},
        "expression": m.to_expression(),
        "order": n,
        "class": m.class().as_str(),
        "static_gain": m.static_gain(),
        "fit": fit.loss,
        "joint": true,
        "joint_record": second_kind,
        "numerator_degree": num,
    });
    if json_out {
        print_json(&v)?;
    } else {
        outln!("joint model  {}", m.to_expression())?;
        outln!("fit          J = {:.3e}", fit.loss)?;
    }
    Ok(ExitCode::SUCCESS)
}
