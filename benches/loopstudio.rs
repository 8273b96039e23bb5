//! Criterion benchmarks, grouped by stage; every group name says the method and the case.
//! Run: `cargo bench --bench loopstudio`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use loopstudio::analysis::{analyze_loop, analyze_plant, ise_parseval, StepInput};
use loopstudio::controller::Controller;
use loopstudio::model::Plant;
use loopstudio::sim::simulate_load_and_setpoint;
use loopstudio::{simulate, SimSettings};

fn foundation(c: &mut Criterion) {
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let pid = Controller::parse("pid:kc=0.7925,ti=0.8196,td=0.4359,n=10").unwrap();
    let w: Vec<f64> = (0..1000)
        .map(|i| 1e-2 * 1e4f64.powf(i as f64 / 999.0))
        .collect();
    c.bench_function("freq_response/fopdt/1000-points", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for &wi in &w {
                acc += g.freq_response(black_box(wi)).re;
            }
            acc
        })
    });
    c.bench_function("analysis/loop/pid-n10-on-fopdt-exp(-s)/(s+1)", |b| {
        b.iter(|| analyze_loop(black_box(&pid), black_box(&g)).unwrap())
    });
    c.bench_function("analysis/plant/unstable-fopdt-exp(-0.4s)/(s-1)", |b| {
        let u = Plant::parse("exp(-0.4s)/(s-1)").unwrap();
        b.iter(|| analyze_plant(black_box(&u)).unwrap())
    });
    // each step alone, and both from one load run (y_r = C_r y_d)
    for (id, input) in [
        (
            "sim/load-step-to-settling/pid-n10-on-fopdt",
            StepInput::Load,
        ),
        (
            "sim/setpoint-step-to-settling/pid-n10-on-fopdt",
            StepInput::Setpoint,
        ),
    ] {
        c.bench_function(id, |b| {
            b.iter(|| {
                simulate(
                    black_box(&pid),
                    black_box(&g),
                    input,
                    &SimSettings::default(),
                )
                .unwrap()
            })
        });
    }
    c.bench_function("sim/load-and-setpoint-one-run/pid-n10-on-fopdt", |b| {
        b.iter(|| {
            simulate_load_and_setpoint(
                black_box(&pid),
                black_box(&g),
                &SimSettings::default(),
                true,
            )
            .unwrap()
        })
    });
    c.bench_function("ise/parseval/load/pid-n10-on-fopdt", |b| {
        b.iter(|| ise_parseval(black_box(&pid), black_box(&g), StepInput::Load).unwrap())
    });
}

criterion_group!(benches, foundation);

fn kernels(c: &mut Criterion) {
    let p = loopstudio::model::Poly::new(vec![1.0, 3.2, 4.1, 2.3, 0.4]);
    c.bench_function("roots/companion-faer/degree-4", |b| {
        b.iter(|| black_box(&p).roots())
    });
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let pid = Controller::parse("pid:kc=0.7925,ti=0.8196,td=0.4359,n=10").unwrap();
    let lp = loopstudio::analysis::OpenLoop {
        tf: pid.feedback_tf().mul(&g.tf),
        delay: 1.0,
    };
    c.bench_function("sim/setup-only/horizon-0.05s/pid-n10-on-fopdt", |b| {
        let s = SimSettings {
            horizon: Some(0.05),
            ..Default::default()
        };
        b.iter(|| simulate(black_box(&pid), black_box(&g), StepInput::Load, &s).unwrap())
    });
    c.bench_function("analysis/nyquist-count/pid-n10-on-fopdt", |b| {
        b.iter(|| loopstudio::analysis::closed_loop_rhp(black_box(&lp)).unwrap())
    });
}

fn designs(c: &mut Criterion) {
    use loopstudio::design::optimal::{design, DesignSpec, DesignStructure, Method};
    use loopstudio::design::problem::{Constraint, Criterion as Crit, Disturbance, Objective};
    let g = Plant::parse("exp(-s)/(s+1)").unwrap();
    let spec = DesignSpec::new(
        DesignStructure::Pid,
        Objective {
            criterion: Crit::Ise,
            disturbance: Disturbance::Load,
        },
        vec![Constraint::parse("ms<=1.6").unwrap()],
    );
    c.bench_function(
        "design/optimal/pid-n10-min-load-ise-ms<=1.6/exp(-s)/(s+1)",
        |b| b.iter(|| design(black_box(&g), &spec).unwrap()),
    );
    let mut robust = DesignSpec::new(
        DesignStructure::Pid,
        Objective {
            criterion: Crit::Iae,
            disturbance: Disturbance::Load,
        },
        vec![],
    );
    robust.method = Method::Robust;
    c.bench_function("design/robust/pid-lambda-search-iae/exp(-s)/(s+1)", |b| {
        b.iter(|| design(black_box(&g), &robust).unwrap())
    });
}

fn identification(c: &mut Criterion) {
    use loopstudio::ident::{identify, Experiment, IdentSettings};
    use loopstudio::sim::relay::{relay_experiment, Relay, RelayExperiment};
    let g = Plant::parse("exp(-0.5s)/((2s+1)(s+1))").unwrap();
    let e = RelayExperiment {
        relay: Relay {
            high: 1.2,
            low: -0.8,
            hysteresis: 0.0,
        },
        integrator: false,
        duration: 199.99,
        dt: 0.01,
        noise_std: 0.0,
        seed: 1,
        sampled: false,
        load: None,
    };
    c.bench_function("relay/experiment/200s-dt0.01-exact-switching/sopdt", |b| {
        b.iter(|| relay_experiment(black_box(&g), &e).unwrap())
    });
    let r = relay_experiment(&g, &e).unwrap();
    let x = Experiment::from_columns(r.t, r.u, r.y).unwrap();
    assert_eq!(x.t.len(), 20_000);
    let auto = IdentSettings {
        order: None,
        delay: None,
        q: 0,
        trim: false,
        integrator: false,
        bias_compensation: true,
        numerator: None,
    };
    c.bench_function(
        "identify/20000-samples/order-and-delay-search/sopdt-biased-relay",
        |b| b.iter(|| identify(black_box(&x), &auto).unwrap()),
    );
    let dist = IdentSettings {
        order: Some(2),
        delay: None,
        q: 3,
        trim: true,
        integrator: false,
        bias_compensation: true,
        numerator: None,
    };
    c.bench_function("identify/20000-samples/q3-trimmed/order-2", |b| {
        b.iter(|| identify(black_box(&x), &dist).unwrap())
    });
}

/// One closed-loop sample of the Python peer's MPC case (`peers/python/mpc_qp.py`): target,
/// QP update and Clarabel solve, cost, plant step; the 1000-sample schedule restarts as needed.
fn predictive(c: &mut Criterion) {
    use loopstudio::mpc::tracking::{Formulation, PeerLoop};
    for (id, form) in [
        (
            "mpc/cstr-n30/sparse-states-as-variables",
            Formulation::Sparse,
        ),
        (
            "mpc/cstr-n30/condensed-dense-30-variables",
            Formulation::Condensed,
        ),
    ] {
        c.bench_function(id, |b| {
            let mut l = PeerLoop::new(form).unwrap();
            b.iter(|| {
                if l.k == 1000 {
                    l = PeerLoop::new(form).unwrap();
                }
                black_box(l.step().unwrap())
            })
        });
    }
}

/// Issue 10: every steady state of the CSTR with its linearisation (what `loopstudio process
/// --model cstr-a` computes), a 200-time-unit relay experiment on the nonlinear CSTR (RK4 at
/// 1 ms, located switches through the measurement delay, record at 0.01), and the exact relay
/// cycle of a delayed plant.
fn processes(c: &mut Criterion) {
    use loopstudio::analysis::relay_cycle::symmetric_relay_cycle;
    use loopstudio::process::bundled::Cstr;
    use loopstudio::process::manifold::{operating_point, steady_states};
    use loopstudio::sim::experiment::{
        process_experiment, Element, OperatingPoint, ProcessExperiment,
    };
    use loopstudio::sim::relay::Relay;
    let cstr = Cstr::set_a();
    c.bench_function("process/cstr-a/all-steady-states-and-linearisations", |b| {
        b.iter(|| {
            let ss = steady_states(black_box(&cstr), 0.0, 0.0, 8.0).unwrap();
            assert_eq!(ss.len(), 3);
            ss.iter()
                .map(|s| operating_point(&cstr, s).unwrap())
                .collect::<Vec<_>>()
        })
    });
    let mut delayed = Cstr::set_a();
    delayed.measurement_delay = 0.2;
    let ss = steady_states(&delayed, 0.0, 0.0, 8.0).unwrap();
    let op = OperatingPoint {
        x: ss[1].x.clone(),
        u: ss[1].u,
        y: ss[1].y,
    };
    let x = ProcessExperiment {
        element: Element::Relay {
            relay: Relay::from_amplitude(0.05, None, 0.0),
            sampled: false,
        },
        duration: 200.0,
        dt: 0.01,
        step: 1e-3,
        noise_std: 0.0,
        seed: 1,
        load: None,
    };
    c.bench_function(
        "relay/experiment/200s-nonlinear-cstr-rk4-1ms-delay0.2",
        |b| b.iter(|| process_experiment(black_box(&delayed), &op, &x).unwrap()),
    );
    let g = Plant::parse("(3*s+1)*exp(-0.3*s)/((2*s-1)*(s-1))").unwrap();
    c.bench_function(
        "analysis/relay-cycle/exact-periodic-solution/type-II",
        |b| b.iter(|| symmetric_relay_cycle(black_box(&g), 1.0, 0.0).unwrap()),
    );
}

/// The studio's case throughput (issue 12 item 5): a 20 x 20 grid of
/// `exp(-theta s)/((tau s+1)(s+1))` with analyze and the SIMC, AMIGO and ZN PID, 2 threads,
/// case files written, no report (cases per second = 400 / time).
fn sweeps(c: &mut Criterion) {
    use loopstudio::studio::{problem::parse_problem, run_streamed, NoSink, Quiet, RunOptions};
    let text = "[meta]\nname = \"bench-grid\"\n[plants]\ntemplate = \"exp(-{theta}s)/(({tau}s+1)*(s+1))\"\naxes.theta = { logspace = [0.05, 5.0, 20] }\naxes.tau = { logspace = [0.1, 10.0, 20] }\n[[tasks]]\nkind = \"analyze\"\n[[tasks]]\nkind = \"tune\"\nrules = [\"simc\", \"amigo\", \"zn-ultimate\"]\nstructure = \"pid\"\n[report]\nlist_limit = 100\n";
    let p = parse_problem("bench-grid.toml", text).unwrap();
    let out = std::env::temp_dir().join(format!("loopstudio-bench-grid-{}", std::process::id()));
    let o = RunOptions {
        out: out.clone(),
        threads: 2,
        resume: false,
        shard: None,
    };
    let mut g = c.benchmark_group("studio");
    g.sample_size(10);
    g.bench_function("sweep/400-cases-analyze+simc+amigo+zn/2-threads", |b| {
        b.iter(|| run_streamed(&p, &o, &Quiet, &mut NoSink).unwrap())
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&out);
}

criterion_group!(process_benches, processes);
criterion_group!(sweep_benches, sweeps);
criterion_group!(kernel_benches, kernels);
criterion_group!(mpc_benches, predictive);
criterion_group!(ident_benches, identification);
criterion_group!(design_benches, designs);
criterion_main!(
    benches,
    kernel_benches,
    design_benches,
    ident_benches,
    mpc_benches,
    process_benches,
    sweep_benches
);
