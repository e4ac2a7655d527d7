//! The GPU path: the shader's struct layouts against the Rust ones, and the
//! GPU against the f32 CPU engine (docs/MODEL.md §13). On a machine without an
//! adapter the tests that need one fail (CI installs Mesa's lavapipe so the
//! real WGSL runs there); `--profile no-gpu` leaves them out as skipped.

use std::mem::{offset_of, size_of};

use scara_mc::bench::gpu::{OccupancyPoint, occupancy_knee};
use scara_mc::engine::gpu::{self, Gpu, GpuError, shader_source, stamp_seconds};
use scara_mc::engine::lanes::run_batch as run_batch32;
use scara_mc::engine::layout::{Globals32, Params32, State32, StepRow32, TallyKey32};
use scara_mc::model::instance::Outcome;
use scara_mc::study::Study;

use crate::parity::{MIXED, aggregates_agree, agreement, worst_column_difference};
use crate::repo;

/// The adapter (the one `SCARA_MC_ADAPTER` names, as the GPU check sets
/// it); a test that needs one fails without it.
pub fn open_gpu() -> Gpu {
    match Gpu::open(std::env::var("SCARA_MC_ADAPTER").ok().as_deref()) {
        Ok(g) => {
            eprintln!("GPU tests on {}", g.adapter);
            g
        }
        // A test that cannot run fails: it never passes unrun. Where there
        // is no adapter on purpose, the no-gpu profile leaves these tests
        // out, and nextest lists them as skipped.
        Err(e) => panic!(
            "no GPU adapter opens ({e}): install one (on Debian `apt-get install -y mesa-vulkan-drivers` gives lavapipe), \
             or run `cargo nextest run --release --profile no-gpu`, which skips the tests that need one"
        ),
    }
}

/// The tests that open an adapter, by name: what the no-gpu profile of
/// .config/nextest.toml leaves out (`gpu::gpu_…`, and `…on_the_gpu`, [`crate::engine_tests!`]'s GPU
/// tests included).
pub fn needs_an_adapter(module: &str, test: &str) -> bool {
    (module == "gpu" && test.starts_with("gpu_")) || test.ends_with("on_the_gpu")
}

/// (field, offset) of a Rust struct, in declaration order.
macro_rules! fields {
    ($t:ty { $($f:ident),* $(,)? }) => {
        vec![$((stringify!($f).to_string(), offset_of!($t, $f) as u32)),*]
    };
}

/// (field, offset) and size of the shader's struct `name`, as naga lays it out.
fn wgsl_struct(module: &naga::Module, name: &str) -> (Vec<(String, u32)>, u32) {
    let ty = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("no struct {name}"));
    match &ty.1.inner {
        naga::TypeInner::Struct { members, span } => {
            (members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset)).collect(), *span)
        }
        other => panic!("{name} is {other:?}"),
    }
}

/// The numbers a `const` of the shader holds (one for a scalar, each
/// component of an array), from naga's parse.
fn wgsl_const(module: &naga::Module, name: &str) -> Vec<f64> {
    let (_, c) = module
        .constants
        .iter()
        .find(|(_, c)| c.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("the shader has no const {name}"));
    fn value(module: &naga::Module, e: naga::Handle<naga::Expression>) -> Vec<f64> {
        use naga::{Expression, Literal};
        match &module.global_expressions[e] {
            Expression::Literal(l) => vec![match *l {
                Literal::U32(v) => v as f64,
                Literal::I32(v) => v as f64,
                Literal::F32(v) => v as f64,
                Literal::F64(v) => v,
                Literal::AbstractInt(v) => v as f64,
                Literal::AbstractFloat(v) => v,
                ref other => panic!("unexpected literal {other:?}"),
            }],
            Expression::Compose { components, .. } => components.iter().flat_map(|&c| value(module, c)).collect(),
            other => panic!("const initialiser {other:?}"),
        }
    }
    value(module, c.init)
}

/// Every tag and limit the shader spells out equals its Rust value: enum
/// discriminants, random-number channels, "no step" and the divergence
/// limits. A new variant or a changed limit that is not mirrored fails here.
#[test]
fn shader_constants_match_the_rust_values() {
    use scara_mc::engine::gpu::{CLASSIFIER_SHAPE, PREDICTOR_SHAPE};
    use scara_mc::engine::layout::NO_STEP;
    use scara_mc::model::controller::SwitchRule;
    use scara_mc::model::detector::Rule;
    use scara_mc::model::faults::FaultKind;
    use scara_mc::model::instance::DIVERGENCE_LIMIT;
    use scara_mc::model::rng;
    // Exhaustive matches: a variant added in Rust does not compile here
    // until it has its shader tag.
    let fault_tag = |k: FaultKind| match k {
        FaultKind::None => "FAULT_NONE",
        FaultKind::Bias => "FAULT_BIAS",
        FaultKind::Drift => "FAULT_DRIFT",
        FaultKind::Stuck => "FAULT_STUCK",
        FaultKind::Noise => "FAULT_NOISE",
        FaultKind::LossOfEffectiveness => "FAULT_LOE",
    };
    let rule_tag = |r: Rule| match r {
        Rule::Threshold => "RULE_THRESHOLD",
        Rule::Classifier => "RULE_CLASSIFIER",
        Rule::Cusum => "RULE_CUSUM",
    };
    // `never` is the shader's fall-through: it has no tag.
    let switch_tag = |r: SwitchRule| match r {
        SwitchRule::Detector => Some("SWITCH_DETECTOR"),
        SwitchRule::Tracking => Some("SWITCH_TRACKING"),
        SwitchRule::Either => Some("SWITCH_EITHER"),
        SwitchRule::Oracle => Some("SWITCH_ORACLE"),
        SwitchRule::Never => None,
    };
    let faults = [
        FaultKind::None,
        FaultKind::Bias,
        FaultKind::Drift,
        FaultKind::Stuck,
        FaultKind::Noise,
        FaultKind::LossOfEffectiveness,
    ];
    let rules = [Rule::Threshold, Rule::Classifier, Rule::Cusum];
    let switches =
        [SwitchRule::Detector, SwitchRule::Tracking, SwitchRule::Either, SwitchRule::Never, SwitchRule::Oracle];
    let mut expected: Vec<(&str, Vec<f64>)> = vec![
        ("NO_STEP", vec![NO_STEP as f64]),
        ("CH_MEAS_NOISE", vec![rng::MEAS_NOISE as f64]),
        ("CH_FAULT_NOISE", vec![rng::FAULT_NOISE as f64]),
        ("CH_IID_RESIDUAL", vec![rng::IID_RESIDUAL as f64]),
        ("DIVERGENCE_LIMIT", DIVERGENCE_LIMIT.to_vec()),
        ("MAX_IN", vec![PREDICTOR_SHAPE.0 as f64]),
        ("MAX_OUT", vec![PREDICTOR_SHAPE.1 as f64]),
        ("CLS_IN", vec![CLASSIFIER_SHAPE.0 as f64]),
        ("CLS_OUT", vec![CLASSIFIER_SHAPE.1 as f64]),
        ("EV_ARMED", vec![gpu::EV_ARMED as f64]),
        ("EV_HEAD", vec![gpu::EV_HEAD as f64]),
        ("EV_REMAINING", vec![gpu::EV_REMAINING as f64]),
        ("EV_COUNTS", vec![gpu::EV_COUNTS as f64]),
        ("EV_CUSUM", vec![gpu::EV_CUSUM as f64]),
        ("EV_RING", vec![gpu::EV_RING as f64]),
    ];
    expected.extend(faults.iter().map(|&k| (fault_tag(k), vec![k as u32 as f64])));
    expected.extend(rules.iter().map(|&r| (rule_tag(r), vec![r as u32 as f64])));
    expected.extend(switches.iter().filter_map(|&r| Some((switch_tag(r)?, vec![r as u32 as f64]))));
    let module = naga::front::wgsl::parse_str(&shader_source(false)).expect("the shader parses");
    for (name, want) in &expected {
        assert_eq!(&wgsl_const(&module, name), want, "shader const {name}");
    }
    // And the shader has no tag that Rust lacks.
    let count = |prefix: &str| {
        module.constants.iter().filter(|(_, c)| c.name.as_deref().is_some_and(|n| n.starts_with(prefix))).count()
    };
    assert_eq!(count("FAULT_"), faults.len());
    assert_eq!(count("RULE_"), rules.len());
    assert_eq!(count("SWITCH_"), switches.iter().filter_map(|&r| switch_tag(r)).count());
    assert_eq!(count("EV_"), 6, "an evaluation offset the Rust side does not hold");
}

/// Every file of shaders/stages/ is in the joined shader, each once, and
/// each names its Rust twin in its first lines.
#[test]
fn the_shader_is_every_stage_file_joined() {
    let source = shader_source(false);
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders/stages");
    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    assert!(files.len() >= 10, "{files:?}");
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        assert_eq!(source.matches(text.as_str()).count(), 1, "{} is not joined once", f.display());
        let head: String = text.lines().take(3).collect();
        assert!(head.contains("twin"), "{}: its first lines name no Rust twin", f.display());
    }
}

/// Both forms of the shader (Philox's product from 16-bit halves, or in one
/// 64-bit multiply) parse and validate, the 64-bit one only where the
/// device has 64-bit integers; each has its one `mulhilo`.
#[test]
fn both_shader_forms_validate() {
    use naga::valid::{Capabilities, ValidationFlags, Validator};
    for int64 in [false, true] {
        let source = shader_source(int64);
        assert_eq!(source.matches("fn mulhilo(").count(), 1, "int64 {int64}");
        let module = naga::front::wgsl::parse_str(&source).expect("the shader parses");
        let without = Capabilities::all() - Capabilities::SHADER_INT64;
        let narrow = Validator::new(ValidationFlags::all(), without).validate(&module);
        assert_eq!(narrow.is_ok(), !int64, "int64 {int64}: validates without SHADER_INT64");
        Validator::new(ValidationFlags::all(), Capabilities::all()).validate(&module).expect("validates");
    }
}

#[test]
fn shader_structs_match_the_rust_layout() {
    let module = naga::front::wgsl::parse_str(&shader_source(false)).expect("the shader parses");
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .expect("the shader validates");
    let params = fields!(Params32 {
        a1,
        a2,
        m_a,
        m_c,
        beta,
        m33,
        gravity3,
        gravity_nominal,
        friction,
        dist_offset,
        dist_amplitude,
        dist_omega,
        mbar,
        kd,
        k1,
        k2,
        torque_limit,
        alpha,
        inv_phi,
        magnitude,
        onset,
        h,
        lambda,
        cusum_drift,
        cusum_threshold,
        inv_sigma,
        noise_sigma,
        resolution,
        inv_resolution,
        sat,
        switching,
        kind,
        joint_mask,
        onset_step,
        rule,
        arm_step,
        rng_key,
        trajectory,
        parallel,
        window,
        start_at_rest,
        oracle_step,
        iid,
    });
    let state = fields!(State32 {
        dq,
        dqd,
        tau_prev,
        dqm_prev,
        dqm_prev2,
        frozen,
        dpred,
        counts,
        cusum,
        pre_sq,
        post_sq,
        post_max,
        meas_sq,
        tau_sq,
        tau_peak,
        tau_tv,
        pre_n,
        post_n,
        exposure,
        z_sum,
        z_sq,
        z_lag,
        z_prev,
        z_n,
        frozen_step,
        switched,
        alarm_step,
        alarm_joint,
        switch_step,
        diverged_step,
        alive,
        _pad,
    });
    let rows = fields!(StepRow32 { q_hi, q_lo, qd, qdd, vel_corr, acc_corr, inc });
    let globals = fields!(Globals32 {
        seed_lo,
        seed_hi,
        ts,
        steps,
        substeps,
        fine_rows,
        count,
        step_begin,
        step_end,
        eval_stride,
        eval_h,
        eval_lambda,
        eval_cusum,
        eval_h_max,
        _pad0,
        _pad1
    });
    for (name, rust, size) in [
        ("Params", params, size_of::<Params32>()),
        ("State", state, size_of::<State32>()),
        ("StepRow", rows, size_of::<StepRow32>()),
        ("Globals", globals, size_of::<Globals32>()),
        ("TallyKey", fields!(TallyKey32 { bins, deadline_end }), size_of::<TallyKey32>()),
    ] {
        let (wgsl, span) = wgsl_struct(&module, name);
        assert_eq!(rust, wgsl, "{name}: Rust (field, offset) against WGSL");
        assert_eq!(size as u32, span, "{name}: size");
    }
}

/// A GPU parity study: the CPU parity study's cases (every fault type,
/// noise, payload, all three rules, both laws, both generators, every
/// switching rule, disturbances, friction, torque limits, a start at rest)
/// with h ∈ {1, 2, 5} and 38 replicates per cell: 2,736 instances.
fn gpu_parity_study() -> Study {
    let text =
        MIXED.replace("replicates = 10", "replicates = 38").replace("detector.h = [1, 3]", "detector.h = [1, 2, 5]");
    Study::from_text(&text, "gpu_parity.toml", &repo().join("studies"), "gpu_parity").unwrap()
}

/// The order-statistic 95 % interval of the q-quantile of `xs`.
fn in_cells<'a>(o: &'a [Outcome], cells: &[u32]) -> Vec<&'a Outcome> {
    o.iter().filter(|x| cells.contains(&x.cell)).collect()
}

#[test]
fn gpu_agrees_with_the_f32_cpu_engine() {
    let gpu = open_gpu();
    let study = gpu_parity_study();
    let instances = study.instances();
    assert!(instances.len() >= 2000);
    let start = std::time::Instant::now();
    let run = gpu.run(&instances, &study.context, &|_| {}).unwrap();
    let gpu_seconds = start.elapsed().as_secs_f64();
    let cpu = run_batch32(&instances, &study.context, &|_| {});
    let a = agreement(&cpu, &run.outcomes);
    let mut ws: Vec<f64> = cpu.iter().zip(&run.outcomes).map(|(x, y)| worst_column_difference(x, y)).collect();
    let outside: Vec<(u32, f64)> =
        cpu.iter().zip(&ws).filter(|(_, w)| **w > 1e-2).map(|(o, w)| (o.index, *w)).collect();
    ws.sort_by(f64::total_cmp);
    eprintln!(
        "GPU ({}) vs CPU f32 on {} instances ({gpu_seconds:.1} s on the GPU path): alarm step and joint identical for {}, \
         every column within 1 % for {}; worst-column difference median {:.2e}, p99 {:.2e}, max {:.2e}; \
         beyond 1 % (a sign(s) flip decorrelates the chattering): {} instances {:?}",
        gpu.adapter,
        a.n,
        a.alarm_same,
        a.columns_within_1pct,
        ws[ws.len() / 2],
        ws[ws.len() * 99 / 100],
        ws[ws.len() - 1],
        outside.len(),
        &outside[..outside.len().min(10)],
    );
    assert!(a.alarm_same as f64 >= 0.99 * a.n as f64, "alarm agreement {}/{}", a.alarm_same, a.n);
    assert!(a.columns_within_1pct as f64 >= 0.99 * a.n as f64, "column agreement {}/{}", a.columns_within_1pct, a.n);
    let all = |o: &[Outcome]| -> Vec<u32> { o.iter().map(|x| x.cell).collect() };
    aggregates_agree("all", &in_cells(&cpu, &all(&cpu)), &in_cells(&run.outcomes, &all(&cpu)));
    for case in ["none", "bias", "drift", "stuck", "noise", "loe", "plant", "offset", "arm"] {
        let cells: Vec<u32> =
            study.cells.iter().enumerate().filter(|(_, c)| c.case == case).map(|(i, _)| i as u32).collect();
        aggregates_agree(case, &in_cells(&cpu, &cells), &in_cells(&run.outcomes, &cells));
    }
}

/// Batches and dispatch lengths change nothing: each instance's numbers
/// are its own, so the outcomes are bit-identical however the work is cut.
#[test]
fn gpu_results_do_not_depend_on_batching() {
    let mut gpu = open_gpu();
    let text = MIXED.replace("replicates = 10", "replicates = 2");
    let study = Study::from_text(&text, "mixed.toml", &repo().join("studies"), "mixed").unwrap();
    let instances = study.instances();
    let whole = gpu.run(&instances, &study.context, &|_| {}).unwrap();
    gpu.batch_limit = 16;
    gpu.dispatch_seconds = 1e-3;
    let cut = gpu.run(&instances, &study.context, &|_| {}).unwrap();
    assert!(cut.config.batches > whole.config.batches && cut.config.dispatches > whole.config.dispatches);
    assert_eq!(whole.outcomes, cut.outcomes);
}

/// Philox's products in one 64-bit multiply (where the adapter has
/// SHADER_INT64) and from 16-bit halves give the same outcomes, bit for bit:
/// the mixed study draws noise, payloads, onsets and the i.i.d. residuals.
#[test]
fn gpu_philox_forms_agree() {
    let wide = open_gpu();
    if !wide.int64 {
        eprintln!("skipping: {} has no SHADER_INT64, so only the 32-bit form runs", wide.adapter);
        return;
    }
    let narrow = Gpu::open_with(Some(&wide.adapter.name), false).unwrap();
    assert!(!narrow.int64);
    let text = MIXED.replace("replicates = 10", "replicates = 4");
    let study = Study::from_text(&text, "mixed.toml", &repo().join("studies"), "mixed").unwrap();
    let instances = study.instances();
    let a = wide.run(&instances, &study.context, &|_| {}).unwrap();
    let b = narrow.run(&instances, &study.context, &|_| {}).unwrap();
    assert!(a.config.int64_multiply && !b.config.int64_multiply);
    assert_eq!(a.outcomes, b.outcomes);
}

/// The same GPU study twice gives bit-identical output files.
#[test]
fn gpu_runs_are_bit_identical() {
    use scara_mc::engine::Backend;
    use scara_mc::runner::{RunOptions, run_study};
    let gpu = open_gpu();
    let study = Study::load(&repo().join("studies/paper_variants.toml")).unwrap();
    let backend = Backend::Gpu(std::sync::Arc::new(gpu));
    let dirs = [crate::scratch("gpu_run_a"), crate::scratch("gpu_run_b")];
    for d in &dirs {
        let opts = RunOptions { threads: 1, ..RunOptions::new(backend.clone(), d.clone()) };
        run_study(&study, &opts).unwrap();
    }
    for f in ["runs.parquet", "summary.parquet", "summary.csv"] {
        let (a, b) = (std::fs::read(dirs[0].join(f)).unwrap(), std::fs::read(dirs[1].join(f)).unwrap());
        assert!(a == b, "{f} differs between two GPU runs");
    }
    let meta = std::fs::read_to_string(dirs[0].join("run.json")).unwrap();
    assert!(meta.contains("\"backend\": \"gpu\"") && meta.contains("\"adapter\""), "{meta}");
}

/// A sequential run (`stop = "when_answered"`) on the GPU makes the looks
/// of the f32 CPU engine and stops at the same round with the same answer:
/// its rounds continue each other on the device as on the CPU. (Its
/// decisions are on loss of control, a count; the tracking columns differ
/// in their last digits between the engines, as the parity test allows.)
#[test]
fn a_sequential_run_on_the_gpu_stops_where_the_cpu_does() {
    use scara_mc::engine::{Backend, Engine};
    use scara_mc::runner::{RunOptions, run_to_stop};
    let text = crate::answers::STUCK
        .replace("replicates = 40", "replicates = 400\nstop = \"when_answered\"\ncheck_every = 10");
    let study = crate::support::parse_study(&text, "stuck").unwrap();
    let gpu = Backend::Gpu(std::sync::Arc::new(open_gpu()));
    let (on_gpu, on_cpu) = (crate::scratch("gpu_rounds"), crate::scratch("cpu_rounds"));
    let run = |backend: Backend, out: &std::path::Path| {
        let opts = RunOptions { chunk: Some(20), threads: 2, ..RunOptions::new(backend, out) };
        let (_, looks) = run_to_stop(&study, &opts, |_| {}).unwrap();
        looks.iter().map(|l| (l.replicates, l.settled, l.decisions, l.simulated_replicates)).collect::<Vec<_>>()
    };
    let looks = run(gpu, &on_gpu);
    assert!(looks.len() > 1, "more than one round: {looks:?}");
    assert_eq!(looks, run(Backend::Cpu(Engine::CpuF32), &on_cpu));
    let f = "answers/stuck_against_fault_free.csv";
    let read = |d: &std::path::Path| std::fs::read(d.join(f)).unwrap();
    assert!(read(&on_gpu) == read(&on_cpu), "{f} differs between the GPU and the f32 CPU engine");
}

/// The workgroup size changes nothing either: every invocation simulates
/// its own instance, and the weights reach workgroup memory whole.
#[test]
fn gpu_results_do_not_depend_on_the_workgroup_size() {
    let mut gpu = open_gpu();
    let text = MIXED.replace("replicates = 10", "replicates = 2");
    let study = Study::from_text(&text, "mixed.toml", &repo().join("studies"), "mixed").unwrap();
    let instances = study.instances();
    let at_64 = gpu.run(&instances, &study.context, &|_| {}).unwrap();
    gpu.workgroup = 32;
    let at_32 = gpu.run(&instances, &study.context, &|_| {}).unwrap();
    assert_eq!((at_64.config.workgroup, at_32.config.workgroup), (64, 32));
    assert_eq!(at_64.outcomes, at_32.outcomes);
}

/// A dispatch that cannot finish within the wait's limit stops the run
/// with a message that names the batch, the dispatch and its steps.
#[test]
fn gpu_wait_times_out_with_the_dispatch_named() {
    let mut gpu = open_gpu();
    let (instances, ctx) = scara_mc::bench::bench_instances(4096, 400);
    // 4,096 instances × 8 steps is tens of milliseconds on lavapipe, far more
    // on any GPU than the microsecond allowed here.
    gpu.wait_timeout = std::time::Duration::from_micros(1);
    let err = match gpu.run(&instances, &ctx, &|_| {}) {
        Err(e) => e,
        Ok(_) => panic!("the run finished within 1 µs"),
    };
    assert!(matches!(err, GpuError::Timeout { .. }), "{err}");
    let message = err.to_string();
    for part in ["batch 1 of 1 (4096 instances), dispatch 1 (steps 0–8)", "did not finish within 0.000001 s"] {
        assert!(message.contains(part), "{message}");
    }
}

/// Timestamp pairs: the span in seconds from ticks of `period` ns, and
/// none for a start never written, an end not after the start, or a span
/// longer than the wall time around it.
#[test]
fn timestamp_pairs_are_checked() {
    let near = |got: Option<f64>, want: f64| got.is_some_and(|s| (s - want).abs() <= 1e-12 * want);
    assert!(near(stamp_seconds([1_000, 3_000], 1.0, 1.0), 2e-6));
    assert!(near(stamp_seconds([10, 20], 2.5, 1.0), 25e-9));
    assert_eq!(stamp_seconds([0, 3_000], 1.0, 1.0), None);
    assert_eq!(stamp_seconds([3_000, 3_000], 1.0, 1.0), None);
    assert_eq!(stamp_seconds([3_000, 1_000], 1.0, 1.0), None);
    assert_eq!(stamp_seconds([1, 2_000_000_001], 1.0, 1.5), None);
}

/// The knee of an occupancy sweep: flat while the units have room, then
/// linear; the last flat size is the knee.
#[test]
fn occupancy_knee_is_the_last_flat_size() {
    let sweep = |times: [f64; 5]| -> Vec<OccupancyPoint> {
        [1, 2, 4, 8, 16]
            .iter()
            .zip(times)
            .map(|(&per_unit, seconds)| OccupancyPoint { per_unit, instances: 0, seconds, by_timestamps: true })
            .collect()
    };
    assert_eq!(occupancy_knee(&sweep([1.0, 1.0, 1.1, 2.0, 4.0])), Some(4));
    assert_eq!(occupancy_knee(&sweep([1.0, 2.0, 4.0, 8.0, 16.0])), Some(1));
    assert_eq!(occupancy_knee(&sweep([1.0, 1.0, 1.0, 1.0, 1.2])), Some(16));
    // A flat size after a step up is not counted: the first step up ends it.
    assert_eq!(occupancy_knee(&sweep([1.0, 1.5, 1.0, 1.0, 1.0])), Some(1));
    assert_eq!(occupancy_knee(&[]), None);
}

/// The GPU against the f32 CPU engine at a 5 ms clock: alarms and the
/// study-level aggregates as at 10 ms, the per-instance columns as
/// MODEL.md §13 holds t_s < 10 ms (95 %).
#[test]
fn gpu_agrees_with_the_f32_cpu_engine_at_5_ms() {
    let gpu = open_gpu();
    let text =
        MIXED.replace("replicates = 10", "replicates = 4").replace("[study]\n", "[study]\ncontrol_period = 0.005\n");
    let study = Study::from_text(&text, "mixed5.toml", &repo().join("studies"), "mixed5").unwrap();
    assert_eq!(study.context.ts, 0.005);
    let instances = study.instances();
    let run = gpu.run(&instances, &study.context, &|_| {}).unwrap();
    let a = agreement(&run_batch32(&instances, &study.context, &|_| {}), &run.outcomes);
    eprintln!(
        "GPU vs CPU f32 at 5 ms on {}: alarms {}, columns within 1 % {}",
        a.n, a.alarm_same, a.columns_within_1pct
    );
    assert!(a.alarm_same as f64 >= 0.99 * a.n as f64, "alarm agreement {}/{}", a.alarm_same, a.n);
    // 255 of 264 within 1 % when measured: a chattering sign(s) flips on
    // rounding twice as often per second as at 10 ms.
    assert!(a.columns_within_1pct as f64 >= 0.95 * a.n as f64, "column agreement {}/{}", a.columns_within_1pct, a.n);
    let cpu = run_batch32(&instances, &study.context, &|_| {});
    let all: Vec<u32> = cpu.iter().map(|x| x.cell).collect();
    aggregates_agree("all at 5 ms", &in_cells(&cpu, &all), &in_cells(&run.outcomes, &all));
}

/// The GPU against the f32 CPU engine behind an encoder: the study-level
/// aggregates (a count boundary within rounding reads one count apart, as
/// between f32 and f64: tests/encoder.rs).
#[test]
fn gpu_agrees_with_the_f32_cpu_engine_behind_an_encoder() {
    let gpu = open_gpu();
    let study = crate::encoder::encoded();
    let instances = study.instances();
    let run = gpu.run(&instances, &study.context, &|_| {}).unwrap();
    let cpu = run_batch32(&instances, &study.context, &|_| {});
    let a = agreement(&cpu, &run.outcomes);
    eprintln!(
        "encoder, GPU vs CPU f32 on {}: alarms {}, columns within 1 % {}",
        a.n, a.alarm_same, a.columns_within_1pct
    );
    // Per law, as tests/encoder.rs pools them.
    for (name, law) in [("sign", [0, 1, 2, 3]), ("sat", [4, 5, 6, 7])] {
        aggregates_agree(name, &in_cells(&cpu, &law), &in_cells(&run.outcomes, &law));
    }
}

/// Every test that opens an adapter is named so that the no-gpu profile
/// leaves it out, and that profile's filter is the one [`needs_an_adapter`]
/// describes: a GPU test added under another name would fail there instead
/// of being listed as skipped.
#[test]
fn the_no_gpu_profile_leaves_out_exactly_the_tests_that_open_an_adapter() {
    // The call, spelt so that this test's own text does not contain it.
    let call = ["open_gpu", "();"].concat();
    let mut opening = 0;
    for entry in std::fs::read_dir(repo().join("tests")).unwrap() {
        let path = entry.unwrap().path();
        let module = path.file_stem().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        // Each test function's name and body (to its closing brace).
        for chunk in text.split("\n#[test]\nfn ").skip(1) {
            let name = chunk.split('(').next().unwrap().trim().to_string();
            let body = chunk.split("\n}\n").next().unwrap();
            if body.contains(&call) {
                opening += 1;
                assert!(
                    needs_an_adapter(&module, &name),
                    "{module}::{name} opens an adapter but the no-gpu profile runs it"
                );
            }
        }
    }
    assert!(opening >= 9, "{opening} tests open an adapter");
    let config = std::fs::read_to_string(repo().join(".config/nextest.toml")).unwrap();
    assert!(
        config.contains(r#"default-filter = 'not (test(/^gpu::gpu_/) | test(/on_the_gpu$/))'"#),
        "the no-gpu profile's filter is needs_an_adapter's"
    );
}

/// run.json counts what the GPU read back: each instance's final state,
/// and its one-pass evaluation words (armed steps, ring head, settings
/// left, 3 class runs, 6 CUSUM sums, a ring of 6 |z| per step of the
/// longest h, an alarmed count per h, then a first alarm per setting of
/// the rule with the most).
#[test]
fn gpu_readback_bytes_are_counted_in_run_json() {
    use scara_mc::engine::Backend;
    use scara_mc::runner::{RunOptions, run_study};
    let text = "[study]\nseed = 4\nreplicates = 100\nepisode = 1.5\n[residual]\ngenerator = \"iid\"\n\
                [controller]\nswitching = \"never\"\n[evaluate]\nh = [1, 2, 3]\nlambda = [2, 3, 4, 5]\n";
    let dir = crate::scratch("gpu_readback");
    std::fs::write(dir.join("r.toml"), text).unwrap();
    let study = Study::load(&dir.join("r.toml")).unwrap();
    let out = dir.join("out");
    let backend = Backend::Gpu(std::sync::Arc::new(open_gpu()));
    run_study(&study, &RunOptions { threads: 2, ..RunOptions::new(backend, &out) }).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    let bytes = &meta["gpu_readback_bytes"];
    let n = study.instance_count() as u64;
    assert_eq!(bytes["outcomes"].as_u64(), Some(n * size_of::<State32>() as u64), "{bytes}");
    let (n_h, n_lambda, h_max) = (3u64, 4u64, 3u64);
    let words = 3 + 3 + 6 + 6 * h_max + n_h + n_h * n_lambda;
    assert_eq!(bytes["evaluation"].as_u64(), Some(n * words * 4), "{bytes}");
}

/// The evaluate parity study (every fault type, both generators, the three
/// rules) with runs that lose control after the onset (the quill's actuator
/// lost), before arming (lost at 0.2 s), and before the onset, in faulty
/// and fault-free runs (torque limits too low to hold the quill), a fault at the episode's
/// last step, and detectors armed at 0, 0.3 and 1.2 s, at `control_period`.
fn tally_study(control_period: f64) -> Study {
    let cases = "[[case]]\nname = \"quill lost\"\nfault.type = \"loss_of_effectiveness\"\nfault.joints = [3]\nfault.magnitude = 1.0\n\
                 [[case]]\nname = \"quill lost early\"\nfault.type = \"loss_of_effectiveness\"\nfault.joints = [3]\nfault.magnitude = 1.0\nfault.onset = 0.2\n\
                 [[case]]\nname = \"weak\"\nfault.type = \"none\"\ncontroller.torque_limit = [0.01, 0.01, 0.01]\n\
                 [[case]]\nname = \"weak biased\"\nfault.type = \"bias\"\nfault.magnitude = 1e-3\ncontroller.torque_limit = [0.01, 0.01, 0.01]\n\
                 [[case]]\nname = \"late\"\nfault.type = \"bias\"\nfault.magnitude = 1e-2\nfault.onset = 2.995\n";
    let text = crate::evaluate::MIXED
        .replace("replicates = 30", "replicates = 6")
        .replace("[study]\n", &format!("[study]\ncontrol_period = {control_period}\n"))
        .replace("[sweep]\n", &format!("{cases}[sweep]\nstudy.t_arm = [0.0, 0.3, 1.2]\n"));
    Study::from_text(&text, "tally.toml", &repo().join("studies"), "tally").unwrap()
}

/// The device's tally pass counts what the host counts from the same
/// evaluation words, bin for bin: every rule, staggered arming, false
/// alarms, runs that lose control after the onset, before arming and in
/// fault-free runs, at 10 and 5 ms, with batches that split cells (their
/// counts meet in the one buffer of bins).
#[test]
fn gpu_tally_on_the_device_equals_the_host_count() {
    use scara_mc::engine::Tallying;
    use scara_mc::engine::gpu::TallyPlace;
    use scara_mc::engine::tables::Tables32;
    use scara_mc::model::faults::FaultKind;
    use scara_mc::results::tally::Tally;
    let mut gpu = open_gpu();
    gpu.tally_place = TallyPlace::Device;
    for (ts, batch) in [(0.01, usize::MAX), (0.01, 100), (0.005, 256)] {
        let study = tally_study(ts);
        let instances = study.instances();
        let ctx = &study.context;
        gpu.batch_limit = batch;
        let tallying = Tallying { deadline: study.deadline, keep_alarms: true };
        let run = gpu.run_with(&instances, &Tables32::new(ctx), Some(&tallying), &|_| {}).unwrap();
        assert_eq!(run.config.chunks_tallied_on_device, 1);
        // What the study must hold for the comparison to mean something.
        let pairs = || instances.iter().zip(&run.outcomes);
        let lost = |f: &dyn Fn(&scara_mc::model::instance::Instance, u32) -> bool| {
            pairs().filter(|(i, o)| o.diverged_step.is_some_and(|k| f(i, k))).count()
        };
        let before_arming = lost(&|i, k| k < i.detector.arm_step);
        let fault_free = lost(&|i, _| i.fault.kind == FaultKind::None);
        let before_onset = lost(&|i, k| i.fault.kind != FaultKind::None && k < i.fault.onset_step);
        let last_step = instances.iter().filter(|i| i.fault.onset_step + 1 >= ctx.steps).count();
        eprintln!(
            "t_s {ts}: lost before arming {before_arming}, fault-free {fault_free}, faulty before the onset {before_onset}; onset at the last step {last_step}"
        );
        assert!(before_arming > 0 && fault_free > 0 && before_onset > 0 && last_step > 0);
        let device = Tally::from_device(&run.tally.expect("the device counted"));
        let host = Tally::of(&study, &instances, &run.outcomes);
        assert_eq!(device.cells.len(), study.cells.len());
        let sum = |f: &dyn Fn(&scara_mc::results::tally::SettingTally) -> u64| -> u64 {
            host.cells.values().flat_map(|s| s.iter().map(f)).sum()
        };
        let (false_alarms, detected) = (sum(&|t| t.exposure[1].n()), sum(&|t| t.delays().n()));
        let (in_time, wrong) = (sum(&|t| t.n_alarm_within_deadline), sum(&|t| t.delay[0].n()));
        eprintln!(
            "  false alarms {false_alarms}, detected {detected} ({wrong} naming a wrong joint), in time {in_time}"
        );
        assert!(false_alarms > 0 && detected > 0 && in_time > 0 && wrong > 0);
        for (cell, settings) in &host.cells {
            assert_eq!(&device.cells[cell], settings, "t_s {ts}, batches of {batch}: cell {cell}");
        }
        assert_eq!(device, host);
    }
}

/// `replicates` fault-free runs of 50 steps evaluating 10 h × 30 λ = 300
/// settings, keeping no rows and no alarm rows.
fn three_hundred_settings(replicates: u32) -> String {
    let lambda = "[2, 2.5, 3, 3.5, 4, 4.5, 5, 5.5, 6, 7, 8, 9, 10, 12, 14, 16, 18, 20, 25, 30, 35, 40, 50, 60, 70, 80, 100, 120, 150, 200]";
    format!(
        "[study]\nseed = 9\nreplicates = {replicates}\nepisode = 0.5\nt_arm = 0.1\n[residual]\ngenerator = \"iid\"\n\
         [controller]\nswitching = \"never\"\n[evaluate]\nh = {{ from = 1, to = 10, step = 1 }}\nlambda = {lambda}\n\
         alarms = false\n[output]\nruns = false\n"
    )
}

/// A study of 16,000 fault-free runs evaluating 10 h × 30 λ = 300 settings
/// and keeping no rows: on the GPU its tally is counted on the device, so
/// the evaluation reads back one chunk's bins, under 16 bytes per
/// instance, and every table is the one the host's count of the same
/// alarms gives, byte for byte.
#[test]
fn gpu_tally_reads_back_bins_and_leaves_the_tables_unchanged() {
    use scara_mc::engine::Backend;
    use scara_mc::engine::gpu::TallyPlace;
    use scara_mc::runner::{RunOptions, run_study};
    let text = three_hundred_settings(16000);
    let dir = crate::scratch("gpu_tally_bins");
    std::fs::write(dir.join("t.toml"), text).unwrap();
    let study = Study::load(&dir.join("t.toml")).unwrap();
    let n = study.instance_count() as u64;
    let mut metas = Vec::new();
    for (place, name) in [(TallyPlace::Auto, "device"), (TallyPlace::Host, "host")] {
        let mut gpu = open_gpu();
        gpu.tally_place = place;
        let out = dir.join(name);
        run_study(&study, &RunOptions { threads: 2, ..RunOptions::new(Backend::Gpu(std::sync::Arc::new(gpu)), &out) })
            .unwrap();
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
        metas.push(meta);
    }
    let (device, host) = (&metas[0], &metas[1]);
    let steps = 50u64;
    let bins = 4 * (2 + 300 * (1 + 4 * steps));
    let chunks = device["dispatch"]["chunks_tallied_on_device"].as_u64().unwrap();
    assert!(chunks >= 1, "{}", device["dispatch"]);
    assert_eq!(
        device["gpu_readback_bytes"]["evaluation"].as_u64(),
        Some(chunks * bins),
        "{}",
        device["gpu_readback_bytes"]
    );
    // The estimate counts no alarms in memory where it is sure of this.
    assert!(scara_mc::engine::gpu_tally::surely_on_device(1, 300, steps as u32, n / chunks));
    assert!(!scara_mc::engine::gpu_tally::surely_on_device(1, 300, steps as u32, 100));
    let per_instance = (chunks * bins) as f64 / n as f64;
    assert!(per_instance <= 16.0, "{per_instance} bytes per instance");
    let words = 3 + 3 + 6 + 6 * 10 + 10 + 300;
    assert_eq!(host["gpu_readback_bytes"]["evaluation"].as_u64(), Some(n * words * 4));
    assert_eq!(host["dispatch"]["chunks_tallied_on_device"].as_u64(), Some(0));
    // (calibrate and the answers read detection.parquet.)
    for f in ["detection.parquet", "detection.csv", "summary.parquet", "summary.csv"] {
        let (a, b) =
            (std::fs::read(dir.join("device").join(f)).unwrap(), std::fs::read(dir.join("host").join(f)).unwrap());
        assert!(a == b, "{f} differs between the device's tally and the host's");
    }
}

/// Tallied on the device chunk by chunk, a study without rows resumes after
/// an interrupt and aggregates from shards to the same tables as its whole
/// run, and the resumed folder verifies: the tally parts the device's counts
/// become are the host's.
#[test]
fn gpu_tally_parts_resume_and_aggregate_to_the_same_tables() {
    use scara_mc::engine::Backend;
    use scara_mc::runner::{RunOptions, aggregate_shards, run_study};
    let dir = crate::scratch("gpu_tally_resume");
    std::fs::write(dir.join("t.toml"), three_hundred_settings(8000)).unwrap();
    let study = Study::load(&dir.join("t.toml")).unwrap();
    let backend = Backend::Gpu(std::sync::Arc::new(open_gpu()));
    let opts =
        |out: &std::path::Path| RunOptions { chunk: Some(2000), threads: 2, ..RunOptions::new(backend.clone(), out) };
    let (whole, cut) = (dir.join("whole"), dir.join("cut"));
    run_study(&study, &opts(&whole)).unwrap();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(whole.join("run.json")).unwrap()).unwrap();
    assert_eq!(meta["dispatch"]["chunks_tallied_on_device"].as_u64(), Some(4), "{}", meta["dispatch"]);
    run_study(&study, &RunOptions { stop_after: Some(2), ..opts(&cut) }).unwrap_err();
    let resumed = run_study(&study, &RunOptions { resume: true, ..opts(&cut) }).unwrap();
    assert_eq!(resumed.instances, 4000, "the two chunks left");
    scara_mc::results::ledger::verify_folder(&cut).unwrap();
    let shards: Vec<std::path::PathBuf> = (1..=2u64).map(|k| dir.join(format!("shard{k}"))).collect();
    for (k, d) in shards.iter().enumerate() {
        run_study(&study, &RunOptions { shard: (k as u64 + 1, 2), ..opts(d) }).unwrap();
    }
    let merged = dir.join("merged");
    aggregate_shards(&shards, &merged, false, false).unwrap();
    for f in ["detection.parquet", "detection.csv", "summary.parquet", "summary.csv"] {
        let want = std::fs::read(whole.join(f)).unwrap();
        for other in [&cut, &merged] {
            assert!(
                std::fs::read(other.join(f)).unwrap() == want,
                "{f} of {} differs from the whole run's",
                other.display()
            );
        }
    }
}
