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
    let kept =
        std::fs::read(dir.join("run.json")).ok().and_then(|t| serde_json::from_slice::<serde_json::Value>(&t).ok());
    if let Some(n) = kept.as_ref().and_then(|v| v["runs_rows"]["sample"].as_u64()) {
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
