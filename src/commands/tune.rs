//! `scara-mc tune STUDY --out DIR`: M̄ on a grid inside its stable range,
//! the Pareto front of error and torque variation, the value to write.

use std::path::PathBuf;

use scara_mc::{engine, runner, tune};

#[derive(clap::Args)]
pub struct TuneArgs {
    study: PathBuf,
    #[arg(long)]
    out: PathBuf,
    /// The field to tune (controller.mbar, the only one so far).
    #[arg(long, default_value = tune::FIELD)]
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
}

pub fn run(a: TuneArgs) -> anyhow::Result<()> {
    if a.field != tune::FIELD {
        anyhow::bail!("`tune --field {}`: only {} can be tuned so far", a.field, tune::FIELD);
    }
    let req = tune::TuneRequest {
        study: a.study,
        out: a.out,
        values: a.values as usize,
        replicates: a.replicates,
        backend: engine::Backend::Cpu(a.precision),
        threads: a.threads,
        force: a.force,
        progress: !a.quiet,
    };
    runner::install_interrupt_handler();
    tune::tune(&req)?.iter().for_each(|l| println!("{l}"));
    Ok(())
}
