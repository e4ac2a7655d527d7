//! `scara-mc dynamics` and `scara-mc trajectory`: the model's inverse
//! dynamics and a study's reference path, as CSV.

use std::path::PathBuf;

use scara_mc::inspect;
use scara_mc::study::Study;

#[derive(clap::Args)]
pub struct DynamicsArgs {
    #[arg(long)]
    input: PathBuf,
    #[arg(long)]
    output: PathBuf,
    /// Evaluate this study's arm (its `[plant]` lengths, masses,
    /// inertias and g) instead of the paper's.
    #[arg(long, value_name = "STUDY")]
    study: Option<PathBuf>,
}

pub fn dynamics(a: DynamicsArgs) -> anyhow::Result<()> {
    let arm = match a.study {
        Some(path) => Study::load(&path)?.arm(),
        None => scara_mc::model::plant::PlantParams::default(),
    };
    let n = inspect::dynamics_csv(&a.input, &a.output, &arm)?;
    eprintln!("{n} rows -> {}", a.output.display());
    Ok(())
}

#[derive(clap::Args)]
pub struct TrajectoryArgs {
    study: PathBuf,
    #[arg(long)]
    output: PathBuf,
}

pub fn trajectory(a: TrajectoryArgs) -> anyhow::Result<()> {
    let study = Study::load(&a.study)?;
    let n = inspect::trajectory_csv(&study, &a.output)?;
    eprintln!("{n} rows -> {}", a.output.display());
    Ok(())
}
