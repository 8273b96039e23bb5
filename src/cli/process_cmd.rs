//! `loopstudio process`: the steady states of a bundled process for one input, their local
//! models, and the equilibrium manifold with its turning points.

use super::out::outln;
use anyhow::{anyhow, Result};
use loopstudio::process::{
    operating_point, steady_states, trace_manifold, Cstr, LevelTank, Process,
};
use serde_json::json;
use std::process::ExitCode;

/// `FROM..TO`.
fn parse_range(s: &str, flag: &str) -> Result<(f64, f64)> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| anyhow!("{flag} '{s}': expected FROM..TO"))?;
    let num = |v: &str| -> Result<f64> {
        let x: f64 = v
            .trim()
            .parse()
            .map_err(|_| anyhow!("{flag} '{s}': '{v}' is not a number"))?;
        if !x.is_finite() {
            return Err(anyhow!("{flag} '{s}': '{v}' must be finite"));
        }
        Ok(x)
    };
    let (a, b) = (num(a)?, num(b)?);
    if !(b > a) {
        return Err(anyhow!("{flag} '{s}': FROM = {a} must be below TO = {b}"));
    }
    Ok((a, b))
}

/// `KEY=VALUE` pairs as given (names kept: a process file's parameters are case-sensitive).
fn kv_raw(params: &[String]) -> Result<Vec<(String, f64)>> {
    let mut kv: Vec<(String, f64)> = Vec::new();
    for p in params {
        let (k, v) = p
            .split_once('=')
            .ok_or_else(|| anyhow!("--param '{p}': expected KEY=VALUE"))?;
        let x: f64 = v
            .trim()
            .parse()
            .map_err(|_| anyhow!("--param '{p}': '{v}' is not a number"))?;
        if x.is_nan() {
            return Err(anyhow!("--param '{p}': NaN"));
        }
        if kv.iter().any(|(n, _)| n == k.trim()) {
            return Err(anyhow!("--param: '{}' given twice", k.trim()));
        }
        kv.push((k.trim().to_string(), x));
    }
    Ok(kv)
}

/// The bundled process with its parameter overrides, its default input and output range.
pub(super) fn bundled(
    model: &str,
    params: &[String],
) -> Result<(Box<dyn Process>, f64, (f64, f64), serde_json::Value)> {
    // the bundled processes' parameter names are case-insensitive
    let kv: Vec<(String, f64)> = kv_raw(params)?
        .into_iter()
        .map(|(k, v)| (k.to_lowercase(), v))
        .collect();
    for (i, (k, _)) in kv.iter().enumerate() {
        if kv[..i].iter().any(|(n, _)| n == k) {
            return Err(anyhow!("--param: '{k}' given twice"));
        }
    }
    let take = |name: &str, v: &mut f64, allowed: &[&str]| -> Result<()> {
        for (k, x) in &kv {
            if !allowed.contains(&k.as_str()) {
                return Err(anyhow!(
                    "--param '{k}': unknown for {model} (one of {})",
                    allowed.join(", ")
                ));
            }
            if k == name {
                *v = *x;
            }
        }
        Ok(())
    };
    match model {
        "cstr-a" | "cstr-b" => {
            let mut c = if model == "cstr-a" { Cstr::set_a() } else { Cstr::set_b() };
            let keys = ["da", "gamma", "b", "beta", "measurement_delay"];
            take("da", &mut c.da, &keys)?;
            take("gamma", &mut c.gamma, &keys)?;
            take("b", &mut c.b, &keys)?;
            take("beta", &mut c.beta, &keys)?;
            take("measurement_delay", &mut c.measurement_delay, &keys)?;
            for (k, v) in [("da", c.da), ("b", c.b), ("beta", c.beta)] {
                if !(v > 0.0 && v.is_finite()) {
                    return Err(anyhow!("--param {k} = {v}: must be > 0 and finite"));
                }
            }
            if !(c.gamma > 0.0) || !(c.measurement_delay >= 0.0 && c.measurement_delay.is_finite()) {
                return Err(anyhow!("--param: gamma must be > 0 (inf allowed), measurement_delay >= 0"));
            }
            let pj = json!({"da": c.da, "gamma": if c.gamma.is_infinite() { json!("inf") } else { json!(c.gamma) }, "b": c.b, "beta": c.beta, "measurement_delay": c.measurement_delay});
            Ok((Box::new(c), 0.0, (0.0, 8.0), pj))
        }
        "tank" => {
            let mut t = LevelTank::default();
            let keys = ["area", "c", "delay"];
            take("area", &mut t.area, &keys)?;
            take("c", &mut t.c, &keys)?;
            take("delay", &mut t.delay, &keys)?;
            if !(t.area > 0.0 && t.c > 0.0 && t.delay >= 0.0 && t.area.is_finite() && t.c.is_finite() && t.delay.is_finite()) {
                return Err(anyhow!("--param: area and c must be > 0, delay >= 0, all finite"));
            }
            let pj = json!({"area": t.area, "c": t.c, "delay": t.delay});
            Ok((Box::new(t), 1.0, (0.01, 16.0), pj))
        }
        file if file.ends_with(".toml") || file.contains('/') => {
            let p = loopstudio::process::OdeProcess::load(std::path::Path::new(file), &kv_raw(params)?)
                .map_err(|e| anyhow!("{e}"))?;
            let y0 = p.output(&p.initial_guess());
            let span = 5.0 * (1.0 + y0.abs());
            let pj = json!(p.parameters);
            Ok((Box::new(p), 0.0, (y0 - span, y0 + span), pj))
        }
        other => Err(anyhow!(
            "--model '{other}': not a bundled process (cstr-a, cstr-b, tank) nor a process file (.toml)"
        )),
    }
}

pub fn process_cmd(
    model: &str,
    params: &[String],
    input: Option<f64>,
    range: Option<&str>,
    manifold: Option<&str>,
    json_out: bool,
) -> Result<ExitCode> {
    let (p, u_default, range_default, pj) = bundled(model, params)?;
    let u = input.unwrap_or(u_default);
    if !u.is_finite() {
        return Err(anyhow!("--input {u}: must be finite"));
    }
    let (lo, hi) = match range {
        Some(r) => parse_range(r, "--range")?,
        None => range_default,
    };
    let ss = steady_states(p.as_ref(), u, lo, hi).map_err(|e| anyhow!("{e}"))?;
    let ops = ss
        .iter()
        .map(|s| operating_point(p.as_ref(), s))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow!("{e}"))?;
    let mf = match manifold {
        Some(r) => {
            let (a, b) = parse_range(r, "--manifold")?;
            Some(trace_manifold(p.as_ref(), a, b, 400).map_err(|e| anyhow!("--manifold: {e}"))?)
        }
        None => None,
    };
    let code = if ops.is_empty() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    };
    if json_out {
        let mut v = json!({
            "process": model,
            "parameters": pj,
            "input": u,
            "output_range": [lo, hi],
            "steady_states": ops,
        });
        if ops.is_empty() {
            v["reason"] = json!(format!(
                "no steady state with output in [{lo}, {hi}] for u = {u}"
            ));
        }
        if let Some(m) = &mf {
            v["turning_points"] = json!(m
                .turning_points
                .iter()
                .map(|(y, u)| json!({"y": y, "u": u}))
                .collect::<Vec<_>>());
            v["manifold"] = json!(m
                .points
                .iter()
                .map(|q| json!({"y": q.y, "u": q.u, "stable": q.stable}))
                .collect::<Vec<_>>());
        }
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
        return Ok(code);
    }
    outln!(
        "process {model}, u = {u}: {} steady state(s) with output in [{lo}, {hi}]",
        ops.len()
    )?;
    for o in &ops {
        let eig: Vec<String> = o
            .eigenvalues
            .iter()
            .map(|z| {
                if z[1] == 0.0 {
                    format!("{:.4}", z[0])
                } else {
                    format!("{:.4}{:+.4}j", z[0], z[1])
                }
            })
            .collect();
        outln!(
            "  y = {:.6}  x = {:?}  eigenvalues [{}]  {}{}",
            o.y,
            o.x.iter()
                .map(|v| (v * 1e6).round() / 1e6)
                .collect::<Vec<_>>(),
            eig.join(", "),
            if o.stable { "stable" } else { "unstable" },
            o.unstable_type
                .map_or(String::new(), |t| format!(" (type {t:?})"))
        )?;
        outln!("    G(s) = {}", o.linearisation.expression)?;
    }
    if ops.is_empty() {
        outln!("no steady state with output in [{lo}, {hi}] for u = {u} (widen --range)")?;
    }
    if let Some(m) = &mf {
        for (y, u) in &m.turning_points {
            outln!("  turning point  y = {y:.6}, u = {u:.6}")?;
        }
    }
    Ok(code)
}
