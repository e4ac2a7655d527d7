//! `scara-mc plot DIR`: the figures of a folder, to DIR/figures.

use std::path::PathBuf;

use scara_mc::results::plots;

use super::{check, next};

#[derive(clap::Args)]
pub struct PlotArgs {
    dir: PathBuf,
    /// Read the folder's files without checking them against its manifest (what is written is marked unverified).
    #[arg(long)]
    no_verify: bool,
}

pub fn run(a: PlotArgs) -> anyhow::Result<()> {
    let dir = a.dir.as_path();
    let files = plots::plot_dir_with(dir, check(a.no_verify))?;
    for f in &files {
        println!("{}", f.display());
    }
    if let Some(n) = scara_mc::results::table::RunColumns::sample(dir) {
        eprintln!(
            "note: {} keeps a sample of its rows ([output] runs = {{ sample = {n} }}): the figures drawn per run and power.csv show each cell's first {n} replicates, the tables every run",
            dir.display()
        );
    }
    if !scara_mc::results::table::RunColumns::kept(dir) {
        eprintln!(
            "note: {} keeps no runs.parquet ([output] runs = false): the figures drawn per run (power curves, the gain trade-off, switching regret) and power.csv are left out",
            dir.display()
        );
    }
    if !files.iter().any(|f| f.extension().is_some_and(|e| e == "svg")) {
        eprintln!("note: no figure drawn: {}", plots::WHAT_FIGURES_NEED);
    }
    next(&format!("scara-mc report {}", dir.display()));
    Ok(())
}
