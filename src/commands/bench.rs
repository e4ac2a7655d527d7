//! `scara-mc bench`: instance-steps per second. `bench engine` (the
//! default) times the loop on synthetic instances, `bench study` a study's
//! own simulation alone, `bench smoke` and `bench occupancy` the GPU. Each
//! takes only its own options; another's is refused.

use std::path::PathBuf;

use clap::ValueEnum;
use scara_mc::engine::{self, gpu};
use scara_mc::study::Study;
use scara_mc::{bench, runner};

/// What `bench engine` and `bench study` time.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchBackend {
    Cpu,
    Gpu,
    /// Both, in one run.
    Both,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: Option<Bench>,
    /// Without a subcommand, `bench` is `bench engine`.
    #[command(flatten)]
    engine: EngineArgs,
}

#[derive(clap::Subcommand)]
enum Bench {
    /// The simulation loop on synthetic instances (the default).
    Engine(EngineArgs),
    /// A study's own instances simulated alone, chunk by chunk as `run` does, outputs dropped: to hold a run's
    /// wall time against.
    Study(StudyArgs),
    /// Only open the GPU and run 64 instances × 10 steps (the GPU check's first step: a hang or a wrong adapter
    /// shows here, in seconds).
    Smoke {
        /// The GPU adapter whose name contains NAME.
        #[arg(long, value_name = "NAME")]
        adapter: Option<String>,
    },
    /// The GPU's kernel time at 1, 2, 4, 8 and 16 workgroups for each of UNITS compute units (SMs) × --steps,
    /// and the knee where it grows.
    Occupancy(OccupancyArgs),
}

#[derive(clap::Args)]
struct EngineArgs {
    #[arg(long, value_enum, default_value = "both")]
    backend: BenchBackend,
    /// The GPU adapter whose name contains NAME.
    #[arg(long, value_name = "NAME")]
    adapter: Option<String>,
    #[arg(long, default_value_t = 16_384)]
    instances: usize,
    #[arg(long, default_value_t = 1000)]
    steps: u32,
    /// Which CPU precisions to time (default both).
    #[arg(long, value_enum)]
    precision: Option<engine::Engine>,
    /// CPU threads to time with, 0 for all cores (default: 1, then all).
    #[arg(long)]
    threads: Option<usize>,
    /// Also each stage's share of the f32 step (one thread, the counter
    /// read between stages), where the next optimisation should aim.
    #[arg(long)]
    stages: bool,
}

#[derive(clap::Args)]
struct StudyArgs {
    /// The study whose instances are simulated.
    study: PathBuf,
    #[arg(long, value_enum, default_value = "both")]
    backend: BenchBackend,
    /// The GPU adapter whose name contains NAME.
    #[arg(long, value_name = "NAME")]
    adapter: Option<String>,
    /// Which CPU precisions to time (default both).
    #[arg(long, value_enum)]
    precision: Option<engine::Engine>,
    /// CPU threads, 0 for all cores (default: all).
    #[arg(long)]
    threads: Option<usize>,
    /// Instances per chunk (default: as `run`).
    #[arg(long, value_name = "N")]
    chunk: Option<u64>,
}

#[derive(clap::Args)]
struct OccupancyArgs {
    /// The GPU's compute units (SMs).
    units: u32,
    /// The GPU adapter whose name contains NAME.
    #[arg(long, value_name = "NAME")]
    adapter: Option<String>,
    #[arg(long, default_value_t = 1000)]
    steps: u32,
}

pub fn run(a: BenchArgs) -> anyhow::Result<()> {
    match a.what {
        None => engine_bench(a.engine),
        Some(Bench::Engine(e)) => engine_bench(e),
        Some(Bench::Study(s)) => study_bench(s),
        Some(Bench::Smoke { adapter }) => bench::gpu::smoke(adapter.as_deref()),
        Some(Bench::Occupancy(o)) => bench::gpu::print_occupancy(o.adapter.as_deref(), o.units, o.steps),
    }
}

/// The CPU engines `bench` times: the one asked for, or both.
fn engines(precision: Option<engine::Engine>) -> Vec<engine::Engine> {
    precision.map_or(vec![engine::Engine::CpuF64, engine::Engine::CpuF32], |p| vec![p])
}

fn study_bench(a: StudyArgs) -> anyhow::Result<()> {
    let (backend, adapter, chunk, precision, threads) =
        (a.backend, a.adapter.as_deref(), a.chunk, a.precision, a.threads);
    let study = Study::load(&a.study)?;
    let mut backends = Vec::new();
    if backend != BenchBackend::Gpu {
        backends.extend(engines(precision).into_iter().map(engine::Backend::Cpu));
    }
    if backend != BenchBackend::Cpu {
        backends.push(engine::Backend::Gpu(std::sync::Arc::new(gpu::Gpu::open(adapter)?)));
    }
    let steps = study.instance_count() as f64 * study.context.steps as f64;
    println!(
        "{}: {} instances × {} steps, simulated chunk by chunk as `run` does (no output written)",
        study.name,
        study.instance_count(),
        study.context.steps
    );
    for b in &backends {
        let gpu = matches!(b, engine::Backend::Gpu(_));
        if gpu {
            // The first pass compiles the pipelines and ramps the clocks; the second is kept.
            let seconds = runner::simulate_study(&study, b, threads.unwrap_or(0), chunk)?;
            println!(
                "{:<9} {:>8.3} s   (first pass: pipelines compiled, clocks ramping; not kept)",
                "gpu-first", seconds
            );
        }
        let seconds = runner::simulate_study(&study, b, threads.unwrap_or(0), chunk)?;
        println!("{:<9} {:>8.3} s   {:>16.0} instance-steps/s", b.name(), seconds, steps / seconds);
    }
    Ok(())
}

fn engine_bench(a: EngineArgs) -> anyhow::Result<()> {
    let (backend, adapter, instances, steps, precision, threads) =
        (a.backend, a.adapter.as_deref(), a.instances, a.steps, a.precision, a.threads);
    if backend != BenchBackend::Cpu {
        bench::gpu::print_bench(adapter, instances, steps)?;
    }
    if backend == BenchBackend::Gpu {
        return Ok(());
    }
    println!("backend   threads  instances  steps   seconds   instance-steps/s");
    let counts = threads.map_or(vec![1, 0], |t| vec![t]);
    for (p, threads) in engines(precision).into_iter().flat_map(|p| counts.iter().map(move |&t| (p, t))) {
        let r = bench::bench_cpu(p, instances, steps, threads)?;
        println!(
            "{:<9} {:>7}  {:>9}  {:>5}  {:>8.3}   {:>16.0}",
            r.backend,
            r.threads,
            r.instances,
            r.steps,
            r.seconds,
            r.instance_steps_per_second()
        );
        if r.backend == "cpu-f32" {
            let gflops = r.instance_steps_per_second() * bench::FLOPS_PER_INSTANCE_STEP / 1e9;
            let (peak, isa) = bench::fma_peak_gflops(threads)?;
            println!(
                "          {:.1} GFLOP/s at {} flops per instance-step ({} code); an FMA loop ({isa}) on {} thread(s) reaches {:.1} GFLOP/s: {:.1} %",
                gflops,
                bench::FLOPS_PER_INSTANCE_STEP,
                scara_mc::engine::lanes::Isa::best().name(),
                r.threads,
                peak,
                100.0 * gflops / peak
            );
        }
    }
    if a.stages {
        print_stage_shares(instances, steps);
    }
    Ok(())
}

/// Each stage's share of the f32 step on the bench's instances.
fn print_stage_shares(instances: usize, steps: u32) {
    use scara_mc::engine::lanes;
    let (inst, ctx) = bench::bench_instances(instances, steps);
    let shares = lanes::stage_shares(&inst, &scara_mc::engine::tables::Tables32::new(&ctx));
    let parts: Vec<String> =
        lanes::STAGE_NAMES.iter().zip(shares).map(|(n, s)| format!("{n} {:.1} %", 100.0 * s)).collect();
    println!(
        "cpu-f32 step by stage (1 thread, {} code, {instances} instances × {steps} steps): {}",
        lanes::Isa::best().name(),
        parts.join(", ")
    );
}

/// `scara-mc adapters`: the GPU adapters wgpu finds, best first.
pub fn adapters() {
    let list = gpu::adapters();
    if list.is_empty() {
        println!("no GPU adapter found");
    }
    for a in list {
        let info = a.get_info();
        println!("{:<40} {:?} {:?} {} {}", info.name, info.backend, info.device_type, info.driver, info.driver_info);
    }
}
