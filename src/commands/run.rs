//! `scara-mc run`: a study into its folder, then its answers first.

use std::path::PathBuf;

use scara_mc::engine;
use scara_mc::results::{answers, text, warnings};
use scara_mc::runner;
use scara_mc::study::Study;

use super::next;

#[derive(clap::Args)]
pub struct RunArgs {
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

pub fn run(a: RunArgs) -> anyhow::Result<()> {
    let (args, out) = (&a, a.out.as_path());
    let study = Study::load(&a.study)?;
    let (backend, line) = engine::Backend::select(a.backend, a.precision, a.adapter.as_deref())?;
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
    if let scara_mc::study::Stop::WhenAnswered { rounds } = &study.stop {
        say(&text::wrap(
            &format!(
                "stop = \"when_answered\": rounds of {rounds:?} replicates per cell, each continuing the one before \
                 it, until the questions are settled: at most the {} replicates per cell of a fixed run, and a look \
                 after each round",
                study.replicates
            ),
            4,
        ));
    }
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
    let (done, looks) = runner::run_to_stop(&study, &opts, |look| say(&look_lines(&study, look)))?;
    let report = done.report;
    if opts.shard.1 > 1 {
        say(std::slice::from_ref(&report.note));
        return Ok(());
    }
    if let Some(last) = looks.last() {
        say(&stop_lines(&study, last, looks.len()));
    }
    // What the study asks comes first: who lost control, then the answers.
    if !args.quiet && !report.lost_control.is_empty() {
        println!("{}", report.lost_control.join("\n"));
    }
    done.notes.iter().for_each(|n| eprintln!("{n}"));
    let answered = match done.answers {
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

/// A look of a `when_answered` run as it is made.
fn look_lines(study: &Study, look: &runner::Look) -> Vec<String> {
    let scara_mc::study::Stop::WhenAnswered { rounds } = &study.stop else { return Vec::new() };
    // The rounds left at this round's pace (what stopping here saves), and
    // where the rates seen so far say the run will stop.
    let later = |last: u64| {
        let from = std::iter::once(look.replicates).chain(rounds.iter().copied().filter(|&b| b > look.replicates));
        from.clone().zip(from.skip(1)).filter(move |&(_, b)| b as u64 <= last)
    };
    let seconds = |last: u64| -> f64 { later(last).map(|(a, b)| look.round_seconds(a, b)).sum() };
    let left = (study.replicates - look.replicates) as u64;
    let mut line = format!(
        "round of {} replicates per cell (of at most {}): {} of {} decisions settled in {:.1} s",
        look.replicates, study.replicates, look.settled, look.decisions, look.seconds
    );
    if left > 0 && look.settled < look.decisions {
        line +=
            &format!("; the rounds left, {left} replicates, would take about {:.0} s at this pace", seconds(u64::MAX));
        line += &match look.expected_replicates.map(|e| e as u64) {
            Some(e) => match rounds.iter().map(|&b| b as u64).find(|&b| b >= e) {
                Some(b) => format!(
                    "; at the rates seen every decision settles by about {e} replicates per cell: expected to stop at \
                     the round of {b}, about {:.0} s more",
                    seconds(b)
                ),
                None => format!(
                    "; at the rates seen they need about {e} replicates per cell, more than the most: expected to run \
                     to {}",
                    study.replicates
                ),
            },
            None => "; at the rates seen some settle at no number of replicates (a difference of exactly 0, or no \
                     λ* yet): expected to run to the most"
                .to_string(),
        };
    }
    text::wrap(&line, 4)
}

/// Where a `when_answered` run stopped, and what it left unsettled.
fn stop_lines(study: &Study, last: &runner::Look, rounds: usize) -> Vec<String> {
    let mut lines = match last.settled == last.decisions {
        true => text::wrap(
            &format!(
                "stopped at {} of at most {} replicates per cell, after {rounds} rounds: every decision settled (rounds.json)",
                last.replicates, study.replicates
            ),
            4,
        ),
        false => text::wrap(
            &format!(
                "ran to the most, {} replicates per cell: {} of {} decisions not settled (rounds.json):",
                last.replicates,
                last.decisions - last.settled,
                last.decisions
            ),
            4,
        ),
    };
    lines.extend(last.open.iter().take(10).map(|o| text::fit(&format!("  {o}"))));
    lines
}
