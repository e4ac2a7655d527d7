//! `scara-mc aggregate`: shard folders (`run --shard K/N`) merged into the
//! files one run writes.

use std::path::PathBuf;

use scara_mc::runner;

use super::next;

#[derive(clap::Args)]
pub struct AggregateArgs {
    /// Shard folders (a shell glob works: out/shard-*).
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    #[arg(long)]
    out: PathBuf,
    /// Replace what an earlier run wrote to OUT.
    #[arg(long)]
    force: bool,
}

pub fn run(a: AggregateArgs) -> anyhow::Result<()> {
    let (dirs, out) = (&a.dirs, a.out.as_path());
    let report = runner::aggregate_shards(dirs, out, a.force, true)?;
    print!("{}", report.summary_text);
    if !report.note.is_empty() {
        eprintln!("{}", report.note);
    }
    eprintln!("{} shards merged in {:.2} s; results in {}", dirs.len(), report.seconds, out.display());
    let calibrate_hint = if out.join(scara_mc::results::detection::DETECTION).exists() {
        format!("scara-mc calibrate {} --target-fa-per-hour 1,10,100; ", out.display())
    } else {
        String::new()
    };
    next(&format!("{calibrate_hint}scara-mc plot {0}; scara-mc report {0}", out.display()));
    Ok(())
}
