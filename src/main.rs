//! The `scara-mc` command line: parses arguments and hands each command to
//! its module in `commands/` (its arguments and the one function that
//! carries it out); prints errors with their whole cause chain.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use scara_mc::runner;

mod commands;

use commands::*;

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

#[derive(Subcommand)]
enum Command {
    /// Run a study chunk by chunk into DIR (parts, manifest), then write runs.parquet, summary.parquet and summary.csv.
    Run(run::RunArgs),
    /// Write a commented study that runs as it is (a template), and say what to run next.
    New(new::NewArgs),
    /// Check a finished output folder (or a shard's parts) against the checksums recorded when it was written.
    Verify(verify::VerifyArgs),
    /// Merge shard folders (`run --shard K/N`) into the files one run writes.
    Aggregate(aggregate::AggregateArgs),
    /// List the GPU adapters wgpu finds, best first.
    Adapters,
    /// Write the figures of a study's output folder to DIR/figures (SVG and PNG).
    Plot(plot::PlotArgs),
    /// Write a self-contained HTML report of a study's output folder to DIR/report.html.
    Report(report::ReportArgs),
    /// Paired comparison of two sets of runs of DIR, replicate by replicate: B − A per column with a t and a
    /// bootstrap interval, the Wilcoxon signed-rank and (booleans) exact McNemar p-values; writes DIR/compare.csv.
    Compare(compare::CompareArgs),
    /// The threshold each h needs for false-alarm targets, from a one-pass evaluation (a study with
    /// [evaluate]): λ*(h) per group of cells, detection at it; writes DIR/calibration.csv.
    Calibrate(calibrate::CalibrateArgs),
    /// Print the answers to a finished folder's questions again (its study's `[[question]]`s, or those of
    /// --study FILE, an edited copy), answered from the folder's data; writes DIR/answers/NAME.csv.
    Answer(answer::AnswerArgs),
    /// Run the study's fault-free cell (never switching) on a log-spaced grid of controller.mbar inside the range
    /// that keeps the time-delay estimate stable, on common random numbers: RMS error and torque variation per
    /// value with intervals, the Pareto front, the value to write into the study; writes DIR/tune.csv.
    Tune(tune::TuneArgs),
    /// Train the residual generators and the classifier from a training file.
    Train(train::TrainArgs),
    /// Instance-steps per second: `bench engine` (the default), `bench study STUDY`, `bench smoke`,
    /// `bench occupancy UNITS`.
    Bench(bench::BenchArgs),
    /// Inverse dynamics of the states in IN.csv (q1..q3, qd1..qd3, qdd1..qdd3).
    Dynamics(inspect::DynamicsArgs),
    /// A study's reference trajectory, one row per control step.
    Trajectory(inspect::TrajectoryArgs),
}

fn main() -> ExitCode {
    // Die quietly when stdout is closed early (`scara-mc bench | head`), as
    // command-line tools do, instead of panicking on the broken pipe.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Past a file-size limit (`ulimit -f`) a write should fail with EFBIG,
    // which the run reports and survives, rather than kill it unannounced.
    #[cfg(unix)]
    // SAFETY: as above, one disposition set before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    // Keep freed memory for the next chunk instead of returning it to the
    // system and faulting it back in (large buffers are mmap'ed by default),
    // and in one arena: a worker thread's own arena is a 64 MB heap that a
    // chunk's buffers outgrow, so they were mapped and unmapped every chunk.
    // One arena halved the system time of a 10^6-instance run (0.87 to
    // 0.45 s) and cut `bench study`'s peak memory from 231 to 143 MB.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only tunes glibc's allocator, before any thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_ARENA_MAX, 1);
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

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(a) => run::run(a),
        Command::New(a) => new::run(a),
        Command::Verify(a) => verify::run(a),
        Command::Aggregate(a) => aggregate::run(a),
        Command::Adapters => {
            bench::adapters();
            Ok(())
        }
        Command::Plot(a) => plot::run(a),
        Command::Report(a) => report::run(a),
        Command::Compare(a) => compare::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Answer(a) => answer::run(a),
        Command::Tune(a) => tune::run(a),
        Command::Train(a) => train::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Dynamics(a) => inspect::dynamics(a),
        Command::Trajectory(a) => inspect::trajectory(a),
    }
}
