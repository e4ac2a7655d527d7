//! The `scara-mc` command line: parses arguments, calls the library, and
//! prints errors with their whole cause chain.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};

use scara_mc::engine::{self, gpu};
use scara_mc::model::mlp;
use scara_mc::results::ledger::{self, Check, FolderState};
use scara_mc::results::{answers, calibrate, compare, plots, report, text, warnings};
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

/// What `bench` times.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BenchBackend {
    Cpu,
    Gpu,
    /// Both, in one run.
    Both,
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
        backend: engine::BackendChoice,
        /// Use the GPU adapter whose name contains NAME (see `scara-mc adapters`).
        #[arg(long, value_name = "NAME")]
        adapter: Option<String>,
        /// Precision of the CPU path: f64 (reference, default) or f32 (lane-batched).
        #[arg(long, value_enum, default_value = "f64")]
        precision: engine::Engine,
        /// Start even where the estimate says this machine's free disk or memory is short.
        #[arg(long)]
        yes: bool,
    },
    /// Write a commented study that runs as it is (a template), and say what to run next.
    New {
        /// The study file to write.
        study: PathBuf,
        #[arg(long, value_enum, default_value = "trade-off")]
        template: scara_mc::study::templates::Template,
        /// Replace an existing file.
        #[arg(long)]
        force: bool,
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
    Plot {
        dir: PathBuf,
        /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
        #[arg(long)]
        no_verify: bool,
    },
    /// Write a self-contained HTML report of a study's output folder to DIR/report.html.
    Report {
        dir: PathBuf,
        /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
        #[arg(long)]
        no_verify: bool,
    },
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
        /// Columns to compare (default: loss of control, post-fault errors, joint-1 torque, false_alarm,
        /// detected; loss_of_control is always among them).
        #[arg(long, value_delimiter = ',')]
        columns: Vec<String>,
        /// Print every row (by default at most 40 lines; compare.csv has every row).
        #[arg(long)]
        all: bool,
        /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
        #[arg(long)]
        no_verify: bool,
    },
    /// The threshold each h needs for false-alarm targets, from a one-pass evaluation (a study with
    /// [evaluate]): λ*(h) per group of cells, detection at it; writes DIR/calibration.csv.
    Calibrate {
        dir: PathBuf,
        /// Targets in false alarms per hour of armed fault-free operation (e.g. 1,10,100).
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true, required_unless_present = "target_fap")]
        target_fa_per_hour: Vec<f64>,
        /// Targets in false-alarm probability per episode (e.g. 0.01,0.05).
        #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
        target_fap: Vec<f64>,
        /// Confidence of the one-sided upper bound that must meet the target.
        #[arg(long, default_value_t = 0.95, allow_negative_numbers = true)]
        confidence: f64,
        /// Print every evaluated h (calibration.csv always has them all).
        #[arg(long)]
        all_h: bool,
        /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
        #[arg(long)]
        no_verify: bool,
    },
    /// Print the answers to a finished folder's questions again (its study's `[[question]]`s, or those of
    /// --study FILE, an edited copy), answered from the folder's data; writes DIR/answers/NAME.csv.
    Answer {
        dir: PathBuf,
        /// Only the question of this name.
        #[arg(long, value_name = "NAME")]
        question: Option<String>,
        /// Read the questions from this study file instead of DIR/study.toml.
        #[arg(long, value_name = "FILE")]
        study: Option<PathBuf>,
        /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
        #[arg(long)]
        no_verify: bool,
    },
    /// Run the study's fault-free cell (never switching) on a log-spaced grid of controller.mbar inside the range
    /// that keeps the time-delay estimate stable, on common random numbers: RMS error and torque variation per
    /// value with intervals, the Pareto front, the value to write into the study; writes DIR/tune.csv.
    Tune {
        study: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// The field to tune (controller.mbar, the only one so far).
        #[arg(long, default_value = scara_mc::tune::FIELD)]
        field: String,
        /// Values on the grid (the study's own M̄ is added where it is inside the range).
        #[arg(long, default_value_t = 9, value_parser = clap::value_parser!(u64).range(2..=100))]
        values: u64,
        /// Replicates per value (default: the study's).
        #[arg(long)]
        replicates: Option<u32>,
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Replace what an earlier tune wrote to DIR.
        #[arg(long)]
        force: bool,
        #[arg(long)]
        quiet: bool,
        /// Precision of the CPU path.
        #[arg(long, value_enum, default_value = "f32")]
        precision: engine::Engine,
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
        precision: Option<engine::Engine>,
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
        /// Only open the GPU and run 64 instances × 10 steps (the GPU check's
        /// first step: a hang or a wrong adapter shows here, in seconds).
        #[arg(long)]
        smoke: bool,
        /// The GPU's kernel time at 1, 2, 4, 8 and 16 workgroups for each of
        /// UNITS compute units (SMs) × --steps, and the knee where it grows.
        #[arg(long, value_name = "UNITS")]
        occupancy: Option<u32>,
    },
    /// Inverse dynamics of the states in IN.csv (q1..q3, qd1..qd3, qdd1..qdd3).
    Dynamics {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        output: PathBuf,
        /// Evaluate this study's arm (its `[plant]` lengths, masses,
        /// inertias and g) instead of the paper's.
        #[arg(long, value_name = "STUDY")]
        study: Option<PathBuf>,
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
    // Past a file-size limit (`ulimit -f`) a write should fail with EFBIG,
    // which the run reports and survives, rather than kill it unannounced.
    #[cfg(unix)]
    // SAFETY: as above, one disposition set before any thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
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
            let opts = RunArgs { threads, force, resume, chunk, shard, quiet, yes };
            run_cmd(&study, &out, backend, precision, adapter.as_deref(), opts)
        }
        Command::New { study, template, force } => {
            scara_mc::study::templates::write_new(&study, template, force)?;
            println!("{}", study.display());
            next(&template.next(&study));
            Ok(())
        }
        Command::Verify { dir } => verify_cmd(&dir),
        Command::Answer { dir, question, study, no_verify } => {
            answer_cmd(&dir, study.as_deref(), question.as_deref(), check(no_verify))
        }
        Command::Aggregate { dirs, out, force } => aggregate_cmd(&dirs, &out, force),
        Command::Train { config, out } => train_cmd(&config, &out),
        Command::Tune { study, out, field, values, replicates, threads, force, quiet, precision } => {
            if field != scara_mc::tune::FIELD {
                anyhow::bail!("`tune --field {field}`: only {} can be tuned so far", scara_mc::tune::FIELD);
            }
            let req = scara_mc::tune::TuneRequest {
                study,
                out,
                values: values as usize,
                replicates,
                backend: engine::Backend::Cpu(precision),
                threads,
                force,
                progress: !quiet,
            };
            runner::install_interrupt_handler();
            scara_mc::tune::tune(&req)?.iter().for_each(|l| println!("{l}"));
            Ok(())
        }
        Command::Plot { dir, no_verify } => plot_cmd(&dir, check(no_verify)),
        Command::Compare { dir, a, b, by, columns, all, no_verify } => {
            compare_cmd(&dir, &a, &b, &by, columns, all, check(no_verify))
        }
        Command::Calibrate { dir, target_fa_per_hour, target_fap, confidence, all_h, no_verify } => {
            let targets: Vec<calibrate::Target> = target_fa_per_hour
                .into_iter()
                .map(calibrate::Target::PerHour)
                .chain(target_fap.into_iter().map(calibrate::Target::PerEpisode))
                .collect();
            let rows = calibrate::calibrate_with(&dir, &targets, confidence, check(no_verify), "calibrate")?;
            calibrate::format_grouped(&rows, confidence, all_h).iter().for_each(|l| println!("{l}"));
            let path = dir.join(calibrate::CALIBRATION);
            let kept: Vec<String> = calibrate::earlier_targets(&path)?
                .into_iter()
                .filter(|(t, _)| !targets.contains(t))
                .map(|(t, c)| format!("{t} (at {:.0} %)", c * 100.0))
                .collect();
            if !kept.is_empty() {
                eprintln!("note: {} keeps the targets it had: {}", path.display(), kept.join("; "));
            }
            println!("{}", path.display());
            next(&format!("scara-mc plot {} draws the matched false-alarm figures", dir.display()));
            Ok(())
        }
        Command::Report { dir, no_verify } => {
            let path = report::write_report_with(&dir, check(no_verify))?;
            println!("{}", path.display());
            next("open it in a browser; it is one self-contained file");
            Ok(())
        }
        Command::Adapters => {
            adapters_cmd();
            Ok(())
        }
        Command::Bench { adapter, smoke: true, .. } => bench::gpu::smoke(adapter.as_deref()),
        Command::Bench { adapter, steps, occupancy: Some(units), .. } => {
            bench::gpu::print_occupancy(adapter.as_deref(), units, steps)
        }
        Command::Bench { backend, adapter, study: Some(path), chunk, precision, threads, .. } => {
            bench_study_cmd(&path, backend, adapter.as_deref(), chunk, precision, threads)
        }
        Command::Bench { backend, adapter, instances, steps, precision, threads, study: None, .. } => {
            bench_cmd(backend, adapter.as_deref(), instances, steps, precision, threads)
        }
        Command::Dynamics { input, output, study } => {
            let arm = match study {
                Some(path) => Study::load(&path)?.arm(),
                None => scara_mc::model::plant::PlantParams::default(),
            };
            let n = inspect::dynamics_csv(&input, &output, &arm)?;
            eprintln!("{n} rows -> {}", output.display());
            Ok(())
        }
        Command::Trajectory { study, output } => {
            let study = Study::load(&study)?;
            let n = inspect::trajectory_csv(&study, &output)?;
            eprintln!("{n} rows -> {}", output.display());
            Ok(())
        }
    }
}

/// The last line of a command: what to run next.
fn next(what: &str) {
    for line in text::wrap(&format!("next: {what}"), 6) {
        eprintln!("{line}");
    }
}

/// `run`'s flags that are not the study, folder or engine.
struct RunArgs {
    threads: usize,
    force: bool,
    resume: bool,
    chunk: Option<u64>,
    shard: Option<(u64, u64)>,
    quiet: bool,
    yes: bool,
}

fn run_cmd(
    study: &std::path::Path,
    out: &std::path::Path,
    backend: engine::BackendChoice,
    precision: engine::Engine,
    adapter: Option<&str>,
    args: RunArgs,
) -> anyhow::Result<()> {
    let study = Study::load(study)?;
    let (backend, line) = engine::Backend::select(backend, precision, adapter)?;
    let say = |lines: &[String]| {
        if !args.quiet {
            lines.iter().for_each(|l| eprintln!("{l}"));
        }
    };
    say(&warnings::grouped(&warnings::of_study(&study), None));
    say(&text::wrap(
        &format!(
            "{}: {} cells × {} replicates = {} instances, {} steps each; {line}",
            study.name,
            study.cells.len(),
            study.replicates,
            study.instance_count(),
            study.context.steps,
        ),
        4,
    ));
    let opts = runner::RunOptions {
        threads: args.threads,
        force: args.force,
        resume: args.resume,
        chunk: args.chunk,
        shard: args.shard.unwrap_or((1, 1)),
        progress: !args.quiet,
        estimate: true,
        yes: args.yes,
        quiet: args.quiet,
        ..runner::RunOptions::new(backend, out.to_path_buf())
    };
    runner::install_interrupt_handler();
    let report = runner::run_study(&study, &opts)?;
    if opts.shard.1 > 1 {
        say(std::slice::from_ref(&report.note));
        return Ok(());
    }
    // What the study asks comes first: who lost control, then the answers.
    if !args.quiet && !report.lost_control.is_empty() {
        println!("{}", report.lost_control.join("\n"));
    }
    // calibration.csv for the [evaluate] targets, as `calibrate` writes it
    // (what a later study's `lambda = { calibration = ... }` reads).
    if !study.targets.is_empty()
        && let Err(e) = calibrate::calibrate_with(out, &study.targets, answers::CONFIDENCE, Check::Verify, "run")
    {
        eprintln!("note: no calibration.csv written: {e:#}");
    }
    let questions = study.questions();
    let answered = match answers::answer_with(out, &questions, Check::Verify, "run") {
        Ok(a) => a,
        Err(e) => {
            eprintln!("note: the study's questions were not answered: {e:#}");
            Vec::new()
        }
    };
    print!("{}", answers::format(&answered));
    if args.quiet {
        return Ok(());
    }
    let settings = study.own_settings().join("; ");
    if study.targets.is_empty() {
        // The summary answers at each cell's own setting: the study's.
        println!("{}", text::fit(&format!("Summary at each cell's [detector] setting: {settings}")));
        print!("{}", report.summary_text);
    } else {
        // Not at the evaluated grid's settings: only pointed to.
        say(&text::wrap(
            &format!("summary.csv: each cell at its own [detector] setting ({settings}), not the grid"),
            4,
        ));
    }
    let file = out.join(scara_mc::results::folder::WARNINGS);
    say(&warnings::grouped(&report.warnings, Some(&file)));
    if !report.note.is_empty() {
        eprintln!("{}", report.note);
    }
    eprintln!("{} instances computed in {:.2} s; results in {}", report.instances, report.seconds, out.display());
    if answered.is_empty() {
        next(&format!("scara-mc plot {0}; scara-mc report {0}", out.display()));
    } else {
        next(&format!(
            "scara-mc answer {0} reprints the answers; scara-mc plot {0}; scara-mc report {0}",
            out.display()
        ));
    }
    Ok(())
}

/// `scara-mc answer DIR`: the questions of DIR's study (or of `study`, an
/// edited copy) answered again from the folder's data.
fn answer_cmd(
    dir: &std::path::Path,
    study: Option<&std::path::Path>,
    only: Option<&str>,
    check: Check,
) -> anyhow::Result<()> {
    if !dir.is_dir() {
        return Err(ledger::no_such_folder(dir));
    }
    let path = study.map_or_else(|| dir.join("study.toml"), std::path::Path::to_path_buf);
    let text = scara_mc::io::read_input_text(&path, scara_mc::io::MAX_STUDY_BYTES)
        .with_context(|| format!("reading the study's questions from {}", path.display()))?;
    let mut questions = Study::questions_in(&text, &path.display().to_string())?;
    if let Some(name) = only {
        let names: Vec<String> = questions.iter().map(|q| q.name.clone()).collect();
        questions.retain(|q| q.name == name);
        if questions.is_empty() {
            anyhow::bail!("{} asks no question `{name}`; it asks: {}", path.display(), names.join(", "));
        }
    }
    if questions.is_empty() {
        anyhow::bail!(
            "{} asks no question ([[question]]) and has no [evaluate]: add one (docs/GUIDE.md, \"Questions\"), then `scara-mc answer {} --study FILE`",
            path.display(),
            dir.display()
        );
    }
    let answered = answers::answer_with(dir, &questions, check, "answer")?;
    print!("{}", answers::format(&answered));
    Ok(())
}

/// `--no-verify` as the readers take it.
fn check(no_verify: bool) -> Check {
    if no_verify { Check::Trust } else { Check::Verify }
}

/// Prints what matched; an unfinished run is a failure (exit 1) that says
/// how to finish it, a shard's parts a success that says it is a shard.
fn verify_cmd(dir: &std::path::Path) -> anyhow::Result<()> {
    let checked = ledger::verify_folder(dir)?;
    for line in &checked.lines {
        println!("{line}");
    }
    for note in &checked.notes {
        eprintln!("note: {note}");
    }
    match checked.state {
        FolderState::Finished => {
            println!("{}: all {} files and parts match their SHA-256", dir.display(), checked.lines.len())
        }
        FolderState::Shard { done, total } => println!(
            "{}: a shard with {done} of its {total} chunks, all matching their SHA-256{}",
            dir.display(),
            if done == total { "; merge the shards with `scara-mc aggregate`" } else { "; resume it to finish" }
        ),
        FolderState::Unfinished { done, total } => anyhow::bail!(
            "{} is unfinished: {done} of {total} chunks done (those match), nothing published; finish it with `scara-mc run STUDY --out {} --resume`",
            dir.display(),
            dir.display()
        ),
    }
    Ok(())
}

fn aggregate_cmd(dirs: &[PathBuf], out: &std::path::Path, force: bool) -> anyhow::Result<()> {
    let report = runner::aggregate_shards(dirs, out, force, true)?;
    print!("{}", report.summary_text);
    eprintln!("{} shards merged in {:.2} s; results in {}", dirs.len(), report.seconds, out.display());
    let calibrate_hint = if out.join(scara_mc::results::detection::DETECTION).exists() {
        format!("scara-mc calibrate {} --target-fa-per-hour 1,10,100; ", out.display())
    } else {
        String::new()
    };
    next(&format!("{calibrate_hint}scara-mc plot {0}; scara-mc report {0}", out.display()));
    Ok(())
}

fn train_cmd(config: &std::path::Path, out: &std::path::Path) -> anyhow::Result<()> {
    let file = scara_mc::study::load_training_file(config)?;
    let trained = train::train(&file)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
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
    Ok(())
}

fn plot_cmd(dir: &std::path::Path, check: Check) -> anyhow::Result<()> {
    let files = plots::plot_dir_with(dir, check)?;
    for f in &files {
        println!("{}", f.display());
    }
    if !files.iter().any(|f| f.extension().is_some_and(|e| e == "svg")) {
        eprintln!("note: no figure drawn: {}", plots::WHAT_FIGURES_NEED);
    }
    next(&format!("scara-mc report {}", dir.display()));
    Ok(())
}

fn compare_cmd(
    dir: &std::path::Path,
    a: &compare::Filter,
    b: &compare::Filter,
    by: &[String],
    columns: Vec<String>,
    all: bool,
    check: Check,
) -> anyhow::Result<()> {
    let columns: Vec<String> = if columns.is_empty() {
        compare::DEFAULT_COLUMNS.iter().map(|c| c.to_string()).collect()
    } else {
        compare::with_loss_of_control(&columns)
    };
    let rows = compare::compare_with(dir, a, b, by, &columns, check)?;
    let limit = (!all).then_some(compare::PRINTED_LINES);
    print!("{}", compare::format_rows(&rows, a, b, by, limit));
    println!("{}", dir.join("compare.csv").display());
    next(&format!("scara-mc report {} puts compare.csv first", dir.display()));
    Ok(())
}

fn adapters_cmd() {
    let list = gpu::adapters();
    if list.is_empty() {
        println!("no GPU adapter found");
    }
    for a in list {
        let info = a.get_info();
        println!("{:<40} {:?} {:?} {} {}", info.name, info.backend, info.device_type, info.driver, info.driver_info);
    }
}

/// The CPU engines `bench` times: the one asked for, or both.
fn engines(precision: Option<engine::Engine>) -> Vec<engine::Engine> {
    precision.map_or(vec![engine::Engine::CpuF64, engine::Engine::CpuF32], |p| vec![p])
}

fn bench_study_cmd(
    path: &std::path::Path,
    backend: BenchBackend,
    adapter: Option<&str>,
    chunk: Option<u64>,
    precision: Option<engine::Engine>,
    threads: Option<usize>,
) -> anyhow::Result<()> {
    let study = Study::load(path)?;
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

fn bench_cmd(
    backend: BenchBackend,
    adapter: Option<&str>,
    instances: usize,
    steps: u32,
    precision: Option<engine::Engine>,
    threads: Option<usize>,
) -> anyhow::Result<()> {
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
    Ok(())
}
