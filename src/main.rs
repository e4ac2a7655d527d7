//! The `scara-mc` command line: parses arguments, calls the library, and
//! prints errors with their whole cause chain.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};

use scara_mc::engine::{self, gpu};
use scara_mc::model::mlp;
use scara_mc::results::{calibrate, compare, plots, report};
use scara_mc::{bench, inspect, runner, study::Study, train};

#[derive(Parser)]
#[command(
    name = "scara-mc",
    version,
    about = "Monte Carlo studies of fault detection and fault-tolerant control on SCARA arms"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// Where `run` simulates.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum RunBackend {
    /// A hardware GPU when there is one, else the CPU.
    Auto,
    /// Any GPU adapter, software ones (llvmpipe) included; fails if none.
    Gpu,
    Cpu,
}

impl RunBackend {
    fn choice(self) -> engine::BackendChoice {
        match self {
            RunBackend::Auto => engine::BackendChoice::Auto,
            RunBackend::Gpu => engine::BackendChoice::Gpu,
            RunBackend::Cpu => engine::BackendChoice::Cpu,
        }
    }
}

/// What `bench` times.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BenchBackend {
    Cpu,
    Gpu,
    /// Both, in one run.
    Both,
}

/// Working precision of the CPU path.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Precision {
    /// The f64 reference path.
    F64,
    /// The f32 lane-batched path (the GPU's mirror; faster).
    F32,
}

impl Precision {
    fn engine(self) -> engine::Engine {
        match self {
            Precision::F64 => engine::Engine::CpuF64,
            Precision::F32 => engine::Engine::CpuF32,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run a study chunk by chunk into DIR (parts, manifest), then write runs.parquet, summary.parquet and summary.csv.
    Run {
        /// The study file (TOML).
        study: PathBuf,
        /// The output folder (DIR).
        #[arg(long)]
        out: PathBuf,
        /// Worker threads (default: all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Start over in a DIR that holds an earlier run (its files are removed).
        #[arg(long, conflicts_with = "resume")]
        force: bool,
        /// Continue the run in DIR: compute only the chunks it lacks.
        #[arg(long)]
        resume: bool,
        /// Instances per chunk (default: a few seconds' work, see `runner::default_chunk`; a resume keeps the folder's).
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
        chunk: Option<u64>,
        /// Run shard K of N (1-based) of the chunks; merge with `aggregate`.
        #[arg(long, value_name = "K/N", value_parser = parse_shard)]
        shard: Option<(u64, u64)>,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// auto: a hardware GPU when there is one, else the CPU.
        #[arg(long, value_enum, default_value = "auto")]
        backend: RunBackend,
        /// Use the GPU adapter whose name contains NAME (see `scara-mc adapters`).
        #[arg(long, value_name = "NAME")]
        adapter: Option<String>,
        /// Precision of the CPU path: f64 (reference, default) or f32 (lane-batched).
        #[arg(long, value_enum, default_value = "f64")]
        precision: Precision,
        /// Start even where the estimate says this machine's free disk or memory is short.
        #[arg(long)]
        yes: bool,
    },
    /// Check a finished output folder (or a shard's parts) against the SHA-256 recorded when it was written.
    Verify { dir: PathBuf },
    /// Merge shard folders (`run --shard K/N`) into the files one run writes.
    Aggregate {
        /// Shard folders (a shell glob works: out/shard-*).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
        /// Replace what an earlier run wrote to OUT.
        #[arg(long)]
        force: bool,
    },
    /// List the GPU adapters wgpu finds, best first.
    Adapters,
    /// Write the figures of a study's output folder to DIR/figures (SVG and PNG).
    Plot { dir: PathBuf },
    /// Write a self-contained HTML report of a study's output folder to DIR/report.html.
    Report { dir: PathBuf },
    /// Paired comparison of two sets of runs of DIR, replicate by replicate: B − A per column with a t and a
    /// bootstrap interval, the Wilcoxon signed-rank and (booleans) exact McNemar p-values; writes DIR/compare.csv.
    Compare {
        dir: PathBuf,
        /// The runs of side A: FIELD=VALUE[,FIELD=VALUE...] over runs.parquet columns (e.g. case=never).
        #[arg(long)]
        a: compare::Filter,
        /// The runs of side B, disjoint from A.
        #[arg(long)]
        b: compare::Filter,
        /// Pair A and B only within equal values of these fields (and the same replicate).
        #[arg(long, value_delimiter = ',')]
        by: Vec<String>,
        /// Columns to compare (default: post-fault errors, joint-1 torque, false_alarm, detected).
        #[arg(long, value_delimiter = ',')]
        columns: Vec<String>,
    },
    /// The threshold each h needs for a false-alarm target, from a one-pass evaluation (a study with
    /// [evaluate]): λ*(h) per group of cells, detection at it; writes DIR/calibration.csv.
    Calibrate {
        dir: PathBuf,
        /// Target false alarms per hour of armed fault-free operation.
        #[arg(long, conflicts_with = "target_fap", required_unless_present = "target_fap")]
        target_fa_per_hour: Option<f64>,
        /// Target false-alarm probability per episode.
        #[arg(long)]
        target_fap: Option<f64>,
        /// Confidence of the one-sided upper bound that must meet the target.
        #[arg(long, default_value_t = 0.95)]
        confidence: f64,
    },
    /// Train the residual generators and the classifier from a training file.
    Train {
        #[arg(long, default_value = "studies/training.toml")]
        config: PathBuf,
        /// Folder for paper_absolute.json, paper_increment.json and classifier.json.
        #[arg(long, default_value = "weights")]
        out: PathBuf,
    },
    /// Instance-steps per second of the simulation loop.
    Bench {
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
        precision: Option<Precision>,
        /// CPU threads to time with, 0 for all cores (default: 1, then all).
        #[arg(long)]
        threads: Option<usize>,
        /// Time this study's own instances instead (chunk by chunk as `run`
        /// does, outputs dropped): the simulation alone, to hold a run's wall
        /// time against. --instances and --steps do not apply.
        #[arg(long, value_name = "STUDY")]
        study: Option<PathBuf>,
        /// Instances per chunk with --study (default: as `run`).
        #[arg(long, value_name = "N")]
        chunk: Option<u64>,
    },
    /// Inverse dynamics of the states in IN.csv (q1..q3, qd1..qd3, qdd1..qdd3).
    Dynamics {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        output: PathBuf,
    },
    /// A study's reference trajectory, one row per control step.
    Trajectory {
        study: PathBuf,
        #[arg(long)]
        output: PathBuf,
    },
}

fn main() -> ExitCode {
    // Die quietly when stdout is closed early (`scara-mc bench | head`), as
    // command-line tools do, instead of panicking on the broken pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Keep freed memory for the next chunk instead of returning it to the
    // system and faulting it back in (large buffers are mmap'ed by default).
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only tunes glibc's allocator, before any thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
    quiet_mesa();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is::<runner::Interrupted>() => {
            eprintln!("{e}");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Mesa's Vulkan drivers print "error: XDG_RUNTIME_DIR is invalid or not
/// set" on headless machines, which reads like a failure of this tool; give
/// them a private runtime folder instead. Runs first, before any thread.
fn quiet_mesa() {
    #[cfg(unix)]
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        use std::os::unix::fs::PermissionsExt;
        // SAFETY: getuid has no preconditions.
        let dir = std::env::temp_dir().join(format!("scara-mc-runtime-{}", unsafe { libc::getuid() }));
        if std::fs::create_dir_all(&dir).is_ok()
            && std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_ok()
        {
            // SAFETY: called at the start of main, before any other thread exists.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
        }
    }
}

/// `K/N` with 1 ≤ K ≤ N.
fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let (k, n) = s.split_once('/').ok_or_else(|| format!("`{s}`: expected K/N, e.g. 2/8"))?;
    let k: u64 = k.trim().parse().map_err(|_| format!("`{s}`: K is not a whole number"))?;
    let n: u64 = n.trim().parse().map_err(|_| format!("`{s}`: N is not a whole number"))?;
    if n == 0 || k == 0 || k > n {
        return Err(format!("`{s}`: K must be in 1..=N"));
    }
    Ok((k, n))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run { study, out, threads, force, resume, chunk, shard, quiet, backend, adapter, precision, yes } => {
            let study = Study::load(&study)?;
            let (backend, line) = engine::Backend::select(backend.choice(), precision.engine(), adapter.as_deref())?;
            eprintln!(
                "{}: {} cells × {} replicates = {} instances, {} steps each; {line}",
                study.name,
                study.cells.len(),
                study.replicates,
                study.instance_count(),
                study.context.steps,
            );
            let opts = runner::RunOptions {
                threads,
                force,
                resume,
                chunk,
                shard: shard.unwrap_or((1, 1)),
                progress: !quiet,
                estimate: true,
                yes,
                ..runner::RunOptions::new(backend, out.clone())
            };
            runner::install_interrupt_handler();
            let report = runner::run_study(&study, &opts)?;
            print!("{}", report.summary_text);
            if !report.note.is_empty() {
                eprintln!("{}", report.note);
            }
            eprintln!(
                "{} instances computed in {:.2} s; results in {}",
                report.instances,
                report.seconds,
                out.display()
            );
        }
        Command::Verify { dir } => {
            let checked = scara_mc::results::folder::verify(&dir)?;
            for line in &checked {
                println!("{line}");
            }
            println!("{}: all {} files and parts match their SHA-256", dir.display(), checked.len());
        }
        Command::Aggregate { dirs, out, force } => {
            let report = runner::aggregate_shards(&dirs, &out, force, true)?;
            print!("{}", report.summary_text);
            eprintln!("{} shards merged in {:.2} s; results in {}", dirs.len(), report.seconds, out.display());
        }
        Command::Train { config, out } => {
            let file = train::load_training_file(&config)?;
            let trained = train::train(&file)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let channels = ["q1", "q2", "q3", "qd1", "qd2", "qd3"];
            for (name, w) in [("paper_absolute", &trained.absolute), ("paper_increment", &trained.increment)] {
                let path = out.join(format!("{name}.json"));
                mlp::write_json(&path, w)?;
                println!("{name} ({:?} target) -> {}", w.target, path.display());
                println!("  {:>10} {:>14} {:>14} {:>14}", "channel", "train RMSE", "val RMSE", "sigma_r");
                for c in 0..6 {
                    println!(
                        "  {:>10} {:>14.6e} {:>14.6e} {:>14.6e}",
                        channels[c], w.train_rmse[c], w.validation_rmse[c], w.sigma_r[c]
                    );
                }
            }
            let path = out.join("classifier.json");
            mlp::write_json(&path, &trained.classifier)?;
            println!(
                "classifier -> {}: accuracy train {:.4}, validation {:.4} (per step, 4 classes)",
                path.display(),
                trained.classifier.train_accuracy,
                trained.classifier.validation_accuracy
            );
        }
        Command::Plot { dir } => {
            for f in plots::plot_dir(&dir)? {
                println!("{}", f.display());
            }
        }
        Command::Compare { dir, a, b, by, columns } => {
            let columns: Vec<String> = if columns.is_empty() {
                compare::DEFAULT_COLUMNS.iter().map(|c| c.to_string()).collect()
            } else {
                columns
            };
            let rows = compare::compare(&dir, &a, &b, &by, &columns)?;
            let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4e}"));
            println!("B = {b} against A = {a}; mean B − A with 95 % t and bootstrap intervals");
            println!(
                "{:<28} {:<24} {:>7} {:>11} {:>25} {:>25} {:>10} {:>8} {:>10}",
                "by", "column", "pairs", "mean B−A", "t interval", "bootstrap", "p Wilcox", "B lower", "p McNemar"
            );
            for r in &rows {
                println!(
                    "{:<28} {:<24} {:>7} {:>11} {:>25} {:>25} {:>10} {:>8} {:>10}",
                    r.by.join(","),
                    r.column,
                    r.n_pairs,
                    opt(r.mean_diff),
                    format!("[{}, {}]", opt(r.mean_diff_lo), opt(r.mean_diff_hi)),
                    format!("[{}, {}]", opt(r.boot_lo), opt(r.boot_hi)),
                    opt(r.p_wilcoxon),
                    r.frac_b_lower.map_or("-".into(), |f| format!("{f:.3}")),
                    opt(r.p_mcnemar)
                );
                if r.n_dropped > 0 || r.n_diverged > 0 {
                    println!(
                        "{:<28} {:<24} ({} pairs with a diverged run; {} left out for a null value)",
                        "", "", r.n_diverged, r.n_dropped
                    );
                }
            }
            println!("{}", dir.join("compare.csv").display());
        }
        Command::Calibrate { dir, target_fa_per_hour, target_fap, confidence } => {
            let target = match (target_fa_per_hour, target_fap) {
                (Some(r), _) => calibrate::Target::PerHour(r),
                (None, Some(p)) => calibrate::Target::PerEpisode(p),
                (None, None) => unreachable!("clap requires one target"),
            };
            let rows = calibrate::calibrate(&dir, target, confidence)?;
            print!("{}", calibrate::format_rows(&rows, target, confidence));
            println!("{}", dir.join("calibration.csv").display());
        }
        Command::Report { dir } => {
            let path = report::write_report(&dir)?;
            println!("{}", path.display());
        }
        Command::Adapters => {
            let list = gpu::adapters();
            if list.is_empty() {
                println!("no GPU adapter found");
            }
            for a in list {
                let info = a.get_info();
                println!(
                    "{:<40} {:?} {:?} {} {}",
                    info.name, info.backend, info.device_type, info.driver, info.driver_info
                );
            }
        }
        Command::Bench { backend, adapter, study: Some(path), chunk, precision, threads, .. } => {
            let study = Study::load(&path)?;
            let mut backends = Vec::new();
            if backend != BenchBackend::Gpu {
                let precisions = precision.map_or(vec![Precision::F64, Precision::F32], |p| vec![p]);
                backends.extend(precisions.into_iter().map(|p| engine::Backend::Cpu(p.engine())));
            }
            if backend != BenchBackend::Cpu {
                backends.push(engine::Backend::Gpu(std::sync::Arc::new(gpu::Gpu::open(adapter.as_deref())?)));
            }
            let steps = study.instance_count() as f64 * study.context.steps as f64;
            println!(
                "{}: {} instances × {} steps, simulated chunk by chunk as `run` does (no output written)",
                study.name,
                study.instance_count(),
                study.context.steps
            );
            for b in &backends {
                let seconds = runner::simulate_study(&study, b, threads.unwrap_or(0), chunk)?;
                println!("{:<9} {:>8.3} s   {:>16.0} instance-steps/s", b.name(), seconds, steps / seconds);
            }
        }
        Command::Bench { backend, adapter, instances, steps, precision, threads, study: None, .. } => {
            if backend != BenchBackend::Cpu {
                bench_gpu(adapter.as_deref(), instances, steps)?;
            }
            if backend == BenchBackend::Gpu {
                return Ok(());
            }
            println!("backend   threads  instances  steps   seconds   instance-steps/s");
            let precisions = match precision {
                Some(p) => vec![p],
                None => vec![Precision::F64, Precision::F32],
            };
            let counts = threads.map_or(vec![1, 0], |t| vec![t]);
            for (p, threads) in precisions.iter().flat_map(|&p| counts.iter().map(move |&t| (p, t))) {
                let r = bench::bench_cpu(p.engine(), instances, steps, threads)?;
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
        }
        Command::Dynamics { input, output } => {
            let n = inspect::dynamics_csv(&input, &output)?;
            eprintln!("{n} rows -> {}", output.display());
        }
        Command::Trajectory { study, output } => {
            let study = Study::load(&study)?;
            let n = inspect::trajectory_csv(&study, &output)?;
            eprintln!("{n} rows -> {}", output.display());
        }
    }
    Ok(())
}

/// Times the GPU path and prints the adapter, the dispatch configuration,
/// the time split and the fraction of the adapter's measured FMA rate.
fn bench_gpu(adapter: Option<&str>, instances: usize, steps: u32) -> anyhow::Result<()> {
    let g = gpu::Gpu::open(adapter)?;
    println!("gpu adapter: {} [{}]", g.adapter, g.adapter.driver);
    let r = bench::bench_gpu(&g, instances, steps)?;
    let c = &r.config;
    println!(
        "gpu       {} instances × {} steps in {:.3} s: {:.0} instance-steps/s",
        r.instances,
        r.steps,
        r.seconds,
        r.instance_steps_per_second()
    );
    println!(
        "          workgroup {}, {} batch(es) of up to {} instances, {} dispatches of {}–{} steps; Philox {}",
        c.workgroup,
        c.batches,
        c.max_batch,
        c.dispatches,
        c.min_steps_per_dispatch,
        c.max_steps_per_dispatch,
        if c.int64_multiply { "in 64-bit multiplies (SHADER_INT64)" } else { "from 16-bit halves" }
    );
    let t = &r.timing;
    let stamps = t.compute_timestamps.map_or("no timestamp queries".to_string(), |s| format!("{s:.3} s by timestamps"));
    println!("          upload {:.3} s, compute {:.3} s ({stamps}), readback {:.3} s", t.upload, t.compute, t.readback);
    if let Some(kernel) = r.kernel_instance_steps_per_second() {
        println!(
            "kernel    {kernel:.0} instance-steps/s by timestamps (the shader alone), against {:.0} end to end",
            r.instance_steps_per_second()
        );
    }
    if g.int64 {
        // The fallback form on the same adapter, for the peer of the line above.
        let narrow = gpu::Gpu::open_with(adapter, false)?;
        let r32 = bench::bench_gpu(&narrow, instances, steps)?;
        let kernel =
            r32.kernel_instance_steps_per_second().map_or("no timestamps".into(), |k| format!("{k:.0} by timestamps"));
        println!(
            "          Philox from 16-bit halves instead (the same bits), in the same run: {kernel}, {:.0} end to end",
            r32.instance_steps_per_second()
        );
    }
    match (gpu::spirv_size(false, g.int64), gpu::spirv_size(true, g.int64)) {
        (Ok((words, instructions)), Ok((_, checked))) => println!(
            "shader    {instructions} SPIR-V instructions ({words} words) as naga writes it for Vulkan ({checked} with wgpu's default runtime checks), before the driver prunes the branches a group's override constants turn off"
        ),
        (Err(e), _) | (_, Err(e)) => println!("shader    SPIR-V size unavailable: {e}"),
    }
    let gflops = r.instance_steps_per_second() * bench::FLOPS_PER_INSTANCE_STEP / 1e9;
    let peak = g.fma_peak_gflops()?;
    println!(
        "          {:.1} GFLOP/s at {} flops per instance-step; an FMA loop on this adapter reaches {:.1} GFLOP/s: {:.1} %",
        gflops,
        bench::FLOPS_PER_INSTANCE_STEP,
        peak,
        100.0 * gflops / peak
    );
    Ok(())
}
