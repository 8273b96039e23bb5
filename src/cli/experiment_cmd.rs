//! `experiment` with the signed-square element, or on a process around one of its steady
//! states (deviation variables in the CSV). The plain relay test on a plant expression stays in
//! `commands::experiment_cmd` (its exact event-driven engine).

use super::out::errln;
use anyhow::{anyhow, Context, Result};
use loopstudio::process::manifold::{equilibrium_at, steady_states, trace_manifold};
use loopstudio::process::{LinearProcess, Process};
use loopstudio::sim::experiment::{
    process_experiment, Element, ExperimentOutcome, ExperimentRecord, OperatingPoint,
    ProcessExperiment,
};
use loopstudio::sim::relay::{Load, Relay};
use std::process::ExitCode;

/// The arguments of an element experiment.
pub struct ElementArgs<'a> {
    pub plant: Option<&'a str>,
    pub process: Option<&'a str>,
    pub params: &'a [String],
    pub input: Option<f64>,
    pub at: Option<&'a str>,
    pub relay: Option<&'a str>,
    pub square: Option<&'a str>,
    pub step: Option<f64>,
    pub duration: f64,
    pub dt: f64,
    pub noise: f64,
    pub seed: u64,
    pub load: Option<&'a str>,
    pub inner_gain: Option<f64>,
    pub out: &'a std::path::Path,
}

/// `--relay` as `(relay, integrator, sampled)`.
pub(super) fn parse_relay(relay: &str) -> Result<(Relay, bool, bool)> {
    let (vals, flags) = super::commands::parse_kv(relay, "--relay")?;
    let get = |k: &str| vals.iter().find(|(x, _)| x == k).map(|(_, v)| *v);
    for (k, _) in &vals {
        if !["high", "low", "amplitude", "bias", "hysteresis"].contains(&k.as_str()) {
            return Err(anyhow!("--relay '{relay}': unknown key '{k}' (high, low, amplitude, bias, hysteresis, integrator)"));
        }
    }
    for f in &flags {
        if f != "integrator" && f != "sampled" {
            return Err(anyhow!(
                "--relay '{relay}': unknown flag '{f}' (integrator, sampled)"
            ));
        }
    }
    let (high, low) = match (get("high"), get("low"), get("amplitude")) {
        (Some(h), Some(l), None) => (h, l),
        (None, None, Some(a)) => {
            let r = Relay::from_amplitude(a, get("bias"), 0.0);
            (r.high, r.low)
        }
        _ => {
            return Err(anyhow!(
                "--relay '{relay}': give high=..,low=.. or amplitude=..[,bias=..]"
            ))
        }
    };
    if !(high > low) {
        return Err(anyhow!(
            "--relay '{relay}': high = {high} must exceed low = {low}"
        ));
    }
    let hysteresis = get("hysteresis").unwrap_or(0.0);
    if hysteresis < 0.0 {
        return Err(anyhow!(
            "--relay '{relay}': hysteresis = {hysteresis} must be >= 0"
        ));
    }
    Ok((
        Relay {
            high,
            low,
            hysteresis,
        },
        flags.iter().any(|f| f == "integrator"),
        flags.iter().any(|f| f == "sampled"),
    ))
}

/// `--square kq=..,umax=..[,bias=..][,kick=..][,kick_time=..]`.
fn parse_square(spec: &str) -> Result<Element> {
    let (vals, flags) = super::commands::parse_kv(spec, "--square")?;
    if let Some(f) = flags.first() {
        return Err(anyhow!(
            "--square '{spec}': '{f}' is not KEY=VALUE (kq, umax, bias, kick, kick_time)"
        ));
    }
    for (k, _) in &vals {
        if !["kq", "umax", "bias", "kick", "kick_time"].contains(&k.as_str()) {
            return Err(anyhow!(
                "--square '{spec}': unknown key '{k}' (kq, umax, bias, kick, kick_time)"
            ));
        }
    }
    let get = |k: &str| vals.iter().find(|(x, _)| x == k).map(|(_, v)| *v);
    let kq = get("kq").ok_or_else(|| anyhow!("--square '{spec}': kq=.. is required"))?;
    let umax = get("umax").ok_or_else(|| {
        anyhow!("--square '{spec}': umax=.. is required (the saturation |u - bias| <= umax)")
    })?;
    if !(kq > 0.0) {
        return Err(anyhow!("--square '{spec}': kq = {kq} must be > 0"));
    }
    if !(umax > 0.0) {
        return Err(anyhow!("--square '{spec}': umax = {umax} must be > 0"));
    }
    let kick_time = get("kick_time").unwrap_or(0.5);
    if !(kick_time >= 0.0) {
        return Err(anyhow!(
            "--square '{spec}': kick_time = {kick_time} must be >= 0"
        ));
    }
    Ok(Element::Square {
        kq,
        umax,
        bias: get("bias").unwrap_or(0.0),
        kick: get("kick").unwrap_or(0.05),
        kick_time,
    })
}

/// The process and the operating point of `--process` / `--at`, with a description.
fn operating_point(
    a: &ElementArgs,
    name: &str,
) -> Result<(Box<dyn Process>, OperatingPoint, String)> {
    let (p, u_default, range, _) = super::process_cmd::bundled(name, a.params)?;
    let u = a.input.unwrap_or(u_default);
    if !u.is_finite() {
        return Err(anyhow!("--input {u}: must be finite"));
    }
    let op = match a.at {
        Some(at) if at.trim_start().starts_with("y=") => {
            let v = at.trim_start()[2..].trim();
            let y: f64 = v
                .parse()
                .map_err(|_| anyhow!("--at '{at}': '{v}' is not a number"))?;
            if !y.is_finite() {
                return Err(anyhow!("--at '{at}': the output must be finite"));
            }
            if name == "tank" && !(y > 0.0) {
                return Err(anyhow!(
                    "--at '{at}': the tank's level must be > 0 (an empty tank has no outflow to balance)"
                ));
            }
            if a.input.is_some() {
                return Err(anyhow!(
                    "--at y=VALUE fixes the input by the equilibrium; drop --input"
                ));
            }
            // start Newton from the nearest traced equilibrium
            let (lo, hi) = (range.0.min(y), range.1.max(y));
            let guess = trace_manifold(p.as_ref(), lo, hi, 400)
                .ok()
                .and_then(|m| {
                    m.points
                        .into_iter()
                        .min_by(|a, b| (a.y - y).abs().total_cmp(&(b.y - y).abs()))
                })
                .map(|q| (q.x, q.u))
                .unwrap_or_else(|| (p.initial_guess(), u_default));
            let (x, u) = equilibrium_at(p.as_ref(), y, &guess.0, guess.1)
                .map_err(|e| anyhow!("--at '{at}': no equilibrium with output {y}: {e}"))?;
            OperatingPoint {
                y: p.output(&x),
                x,
                u,
            }
        }
        at => {
            let all = steady_states(p.as_ref(), u, range.0, range.1)
                .map_err(|e| anyhow!("steady states of {name} for u = {u}: {e}"))?;
            let ys = || {
                all.iter()
                    .enumerate()
                    .map(|(i, s)| format!("{i}: y = {:.6}", s.y))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let i = match at {
                None if all.len() == 1 => 0,
                None if all.is_empty() => {
                    return Err(anyhow!(
                        "{name} has no steady state with output in [{}, {}] for u = {u}: give --at y=VALUE or another --input",
                        range.0,
                        range.1
                    ))
                }
                None => {
                    return Err(anyhow!(
                        "{name} has {} steady states for u = {u} ({}): choose one with --at N or --at y=VALUE",
                        all.len(),
                        ys()
                    ))
                }
                Some(n) => n.trim().parse::<usize>().map_err(|_| {
                    anyhow!("--at '{n}': expected N (a steady-state index) or y=VALUE")
                })?,
            };
            let s = all.get(i).ok_or_else(|| {
                anyhow!(
                    "--at {i}: {name} has {} steady state(s) for u = {u}{}",
                    all.len(),
                    if all.is_empty() {
                        String::new()
                    } else {
                        format!(" ({})", ys())
                    }
                )
            })?;
            OperatingPoint {
                x: s.x.clone(),
                u: s.u,
                y: s.y,
            }
        }
    };
    let desc = format!(
        "process = {name}, operating point x = {:?}, u_e = {}, y_e = {}",
        op.x, op.u, op.y
    );
    Ok((p, op, desc))
}

/// Run an experiment with the square element or on a process and write the CSV.
pub fn element_experiment(a: &ElementArgs) -> Result<ExitCode> {
    if a.inner_gain.is_some() {
        return Err(anyhow!(
            "--inner-gain applies to relay experiments on --plant expressions"
        ));
    }
    let (element, integrator) = match (a.relay, a.square) {
        (Some(r), None) => {
            let (relay, integrator, sampled) = parse_relay(r)?;
            (Element::Relay { relay, sampled }, integrator)
        }
        (None, Some(s)) => (parse_square(s)?, false),
        (Some(_), Some(_)) => return Err(anyhow!("give --relay or --square, not both")),
        (None, None) => return Err(anyhow!("give --relay SPEC or --square SPEC")),
    };
    if integrator {
        return Err(anyhow!(
            "--relay ...,integrator: the relay + integrator test runs on --plant expressions"
        ));
    }
    let (p, op, desc): (Box<dyn Process>, OperatingPoint, String) = match (a.plant, a.process) {
        (Some(expr), None) => {
            if !a.params.is_empty() || a.input.is_some() || a.at.is_some() {
                return Err(anyhow!(
                    "--param, --input and --at apply to --process experiments"
                ));
            }
            let g = super::commands::parse_plant(expr)?;
            let lp = LinearProcess::new(&g).map_err(|e| anyhow!("--plant '{expr}': {e}"))?;
            let n = lp.states();
            (
                Box::new(lp),
                OperatingPoint {
                    x: vec![0.0; n],
                    u: 0.0,
                    y: 0.0,
                },
                format!("plant = {}", g.to_expression()),
            )
        }
        (None, Some(name)) => operating_point(a, name)?,
        (Some(_), Some(_)) => return Err(anyhow!("give --plant or --process, not both")),
        (None, None) => return Err(anyhow!("give --plant EXPR or --process FILE|NAME")),
    };
    let load = match a.load {
        None => None,
        Some(l) => Some(Load::parse(l).map_err(|e| anyhow!("--load '{l}': {e}"))?),
    };
    for (flag, v) in [("--duration", a.duration), ("--dt", a.dt)] {
        if !(v > 0.0 && v.is_finite()) {
            return Err(anyhow!("{flag} {v}: must be > 0 and finite"));
        }
    }
    if !(a.noise >= 0.0 && a.noise.is_finite()) {
        return Err(anyhow!("--noise {}: must be >= 0 and finite", a.noise));
    }
    let step = a.step.unwrap_or(a.dt.min(1e-3));
    if !(step > 0.0 && step.is_finite()) {
        return Err(anyhow!("--step {step}: must be > 0 and finite"));
    }
    loopstudio::limits::check_samples(a.duration / step.min(a.dt))
        .map_err(|e| anyhow!("--duration {} at --step {step}: {e}", a.duration))?;
    let x = ProcessExperiment {
        element: element.clone(),
        duration: a.duration,
        dt: a.dt,
        step,
        noise_std: a.noise,
        seed: a.seed,
        load,
    };
    let rec = match process_experiment(p.as_ref(), &op, &x).context("experiment")? {
        ExperimentOutcome::Record(r) => r,
        ExperimentOutcome::Diverged { t, .. } => {
            // the prediction of the exact relay cycle on the local model (METHODS 10.4)
            let prediction = match element {
                Element::Relay { .. } => {
                    loopstudio::process::linearize(p.as_ref(), &op.x, op.u)
                        .plant()
                        .ok()
                        .and_then(|g| {
                            let an = loopstudio::analysis::analyze_plant(&g).ok()?;
                            let st = loopstudio::analysis::relay_cycle::stabilisability(&g, &an);
                            Some(match (st.relay_stabilisable, st.relay_reason) {
                                (false, Some(r)) => format!(
                                    " (the local model {} is predicted not relay-stabilisable: {r}{})",
                                    g.to_expression(),
                                    st.suited_experiments
                                        .first()
                                        .map(|e| format!("; suited: {e}"))
                                        .unwrap_or_default()
                                ),
                                _ => format!(
                                    " (the local model {} is relay-stabilisable: the nonlinearity or the start took the loop away)",
                                    g.to_expression()
                                ),
                            })
                        })
                        .unwrap_or_default()
                }
                Element::Square { .. } => String::new(),
            };
            errln!(
                "experiment: the loop diverged (|y - y_e| > {:e} or a non-finite state at t = {t}): the {} does not stabilise {desc}{prediction}; no record written",
                loopstudio::sim::experiment::DIVERGENCE_LIMIT,
                element_header(&element)
            );
            return Ok(ExitCode::from(1));
        }
    };
    write_record(a, &desc, &element, &rec)?;
    let what = match element {
        Element::Relay { .. } => format!("{} relay switchings", rec.switches.len()),
        Element::Square { .. } => format!("{} saturated samples", rec.saturated),
    };
    errln!("{} samples, {what} -> {}", rec.t.len(), a.out.display());
    Ok(ExitCode::SUCCESS)
}

/// The element as the record's comment states it (`identify` reads `hysteresis = X`).
fn element_header(e: &Element) -> String {
    match e {
        Element::Relay { relay, sampled } => format!(
            "relay high = {}, low = {}, hysteresis = {}, integrator = false, decision = {}",
            relay.high,
            relay.low,
            relay.hysteresis,
            if *sampled { "sampled" } else { "continuous" }
        ),
        Element::Square {
            kq,
            bias,
            umax,
            kick,
            kick_time,
        } => format!(
            "square kq = {kq}, bias = {bias}, umax = {umax}, kick = {kick}, kick_time = {kick_time} (sampled at dt, held)"
        ),
    }
}

/// The CSV body shared by every experiment: the switching list (for reference) and `t,u,y`.
pub(super) fn record_body(
    text: &mut String,
    switches: Option<&[(f64, f64)]>,
    t: &[f64],
    u: &[f64],
    y: &[f64],
) {
    if let Some(sw) = switches {
        // the exact switching instants, for reference only (identify recovers them from t, u, y)
        text.push_str("# switches =");
        for (t, level) in sw {
            text.push_str(&format!(" {t}:{level}"));
        }
        text.push('\n');
    }
    text.push_str("t,u,y\n");
    for i in 0..t.len() {
        text.push_str(&format!("{},{},{}\n", t[i], u[i], y[i]));
    }
}

fn write_record(
    a: &ElementArgs,
    desc: &str,
    element: &Element,
    rec: &ExperimentRecord,
) -> Result<()> {
    let mut text =
        format!("# loopstudio experiment\n# {desc}\n# deviation variables: u - u_e, y_m - y_e\n",);
    text.push_str(&format!("# {}\n", element_header(element)));
    text.push_str(&format!(
        "# duration = {}, dt = {}, noise = {}, seed = {}\n",
        a.duration, a.dt, a.noise, a.seed
    ));
    if let Some(l) = a.load {
        text.push_str(&format!("# load = {l}\n"));
    }
    let relay = matches!(element, Element::Relay { .. });
    record_body(
        &mut text,
        relay.then_some(&rec.switches[..]),
        &rec.t,
        &rec.u,
        &rec.y,
    );
    loopstudio::report::write_atomic(a.out, text.as_bytes())
        .with_context(|| format!("--out '{}'", a.out.display()))
}
