//! The `scara-mc` command line: parses arguments, calls the library, and
//! prints errors with their whole cause chain.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};

use scara_mc::{bench, inspect, mlp, runner, study::Study, training};

#[derive(Parser)]
#[command(name = "scara-mc", version, about = "Monte Carlo studies of fault detection and fault-tolerant control on SCARA arms")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Backend {
    Cpu,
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
    fn engine(self) -> runner::Engine {
        match self {
            Precision::F64 => runner::Engine::CpuF64,
            Precision::F32 => runner::Engine::CpuF32,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run a study and write runs.parquet, summary.parquet and summary.csv to DIR.
    Run {
        study: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Worker threads (default: all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Overwrite results already in DIR.
        #[arg(long)]
        force: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// f64 (reference, default) or f32 (lane-batched).
        #[arg(long, value_enum, default_value = "f64")]
        precision: Precision,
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
        #[arg(long, value_enum, default_value = "cpu")]
        backend: Backend,
        #[arg(long, default_value_t = 16_384)]
        instances: usize,
        #[arg(long, default_value_t = 1000)]
        steps: u32,
        /// Which CPU precisions to time (default both).
        #[arg(long, value_enum)]
        precision: Option<Precision>,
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
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run { study, out, threads, force, quiet, precision } => {
            let study = Study::load(&study)?;
            eprintln!(
                "{}: {} cells × {} replicates = {} instances, {} steps each, backend {}",
                study.name,
                study.cells.len(),
                study.replicates,
                study.instance_count(),
                study.context.steps,
                precision.engine().name()
            );
            let opts = runner::RunOptions { engine: precision.engine(), out: out.clone(), threads, force, progress: !quiet };
            let report = runner::run_study(&study, &opts)?;
            print!("{}", report.summary_text);
            eprintln!("{} instances in {:.2} s; results in {}", report.instances, report.seconds, out.display());
        }
        Command::Train { config, out } => {
            let file = training::load_training_file(&config)?;
            let trained = training::train(&file)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let channels = ["q1", "q2", "q3", "qd1", "qd2", "qd3"];
            for (name, w) in [("paper_absolute", &trained.absolute), ("paper_increment", &trained.increment)] {
                let path = out.join(format!("{name}.json"));
                mlp::write_json(&path, w)?;
                println!("{name} ({:?} target) -> {}", w.target, path.display());
                println!("  {:>10} {:>14} {:>14} {:>14}", "channel", "train RMSE", "val RMSE", "sigma_r");
                for c in 0..6 {
                    println!("  {:>10} {:>14.6e} {:>14.6e} {:>14.6e}", channels[c], w.train_rmse[c], w.validation_rmse[c], w.sigma_r[c]);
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
        Command::Bench { backend: Backend::Cpu, instances, steps, precision } => {
            println!("backend   threads  instances  steps   seconds   instance-steps/s");
            let precisions = match precision {
                Some(p) => vec![p],
                None => vec![Precision::F64, Precision::F32],
            };
            for (p, threads) in precisions.iter().flat_map(|&p| [(p, 1), (p, 0)]) {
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
                    let peak = bench::fma_peak_gflops(threads)?;
                    println!(
                        "          {:.1} GFLOP/s at {} flops per instance-step; an FMA loop on {} thread(s) reaches {:.1} GFLOP/s: {:.1} %",
                        gflops,
                        bench::FLOPS_PER_INSTANCE_STEP,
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
