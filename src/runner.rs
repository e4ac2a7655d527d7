//! Running a study on the CPU reference path and writing its output folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::aggregate;
use crate::sim::{self, Outcome};
use crate::study::Study;

/// Which engine advances the instances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Engine {
    /// The f64 reference path ([`sim`]).
    #[default]
    CpuF64,
    /// The f32 lane-batched path ([`crate::batch`]), the GPU's mirror.
    CpuF32,
}

impl Engine {
    pub fn name(self) -> &'static str {
        match self {
            Engine::CpuF64 => "cpu-f64",
            Engine::CpuF32 => "cpu-f32",
        }
    }

    /// Outcomes of `instances`, in their order, on the current rayon pool.
    pub fn run(self, instances: &[sim::Instance], ctx: &sim::Context, progress: &(dyn Fn(usize) + Sync)) -> Vec<Outcome> {
        match self {
            Engine::CpuF64 => sim::run_batch(instances, ctx, progress),
            Engine::CpuF32 => crate::batch::run_batch32(instances, ctx, progress),
        }
    }
}

/// How a run is carried out.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub engine: Engine,
    pub out: PathBuf,
    /// Worker threads; 0 means all cores.
    pub threads: usize,
    /// Overwrite an output folder that already holds results.
    pub force: bool,
    /// Show a progress bar on stderr.
    pub progress: bool,
}

/// What a finished run reports.
pub struct RunReport {
    pub instances: usize,
    pub seconds: f64,
    pub summary_text: String,
}

/// A rayon pool with `threads` workers (0: one per core).
pub fn thread_pool(threads: usize) -> anyhow::Result<rayon::ThreadPool> {
    Ok(rayon::ThreadPoolBuilder::new().num_threads(threads).build()?)
}

/// Simulates the study's instances, in their order.
pub fn simulate_study(
    study: &Study,
    instances: &[sim::Instance],
    engine: Engine,
    threads: usize,
    progress: bool,
) -> anyhow::Result<Vec<Outcome>> {
    let bar = if progress {
        let b = ProgressBar::new(instances.len() as u64);
        b.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} instances, eta {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let pool = thread_pool(threads)?;
    let outcomes = pool.install(|| engine.run(instances, &study.context, &|n| bar.inc(n as u64)));
    bar.finish_and_clear();
    Ok(outcomes)
}

fn refuse_existing(out: &Path, force: bool) -> anyhow::Result<()> {
    if force || !out.exists() {
        return Ok(());
    }
    let holds_results = ["runs.parquet", "summary.parquet", "summary.csv"].iter().any(|f| out.join(f).exists());
    if holds_results {
        bail!("{} already holds results; pass --force to overwrite them", out.display());
    }
    Ok(())
}

/// Runs the study and writes `runs.parquet`, `summary.parquet`,
/// `summary.csv`, `study.toml` (the study as run) and `run.json`.
pub fn run_study(study: &Study, opts: &RunOptions) -> anyhow::Result<RunReport> {
    refuse_existing(&opts.out, opts.force)?;
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let start = Instant::now();
    let instances = study.instances();
    let outcomes = simulate_study(study, &instances, opts.engine, opts.threads, opts.progress)?;
    let sim_seconds = start.elapsed().as_secs_f64();

    let mut runs = aggregate::runs_frame(study, &instances, &outcomes)?;
    let mut summary = aggregate::summary_frame(study, &runs)?;
    aggregate::write_parquet(&mut runs, &opts.out.join("runs.parquet"))?;
    aggregate::write_parquet(&mut summary, &opts.out.join("summary.parquet"))?;
    aggregate::write_csv(&mut summary, &opts.out.join("summary.csv"))?;
    let study_text = std::fs::read(&study.path).with_context(|| format!("re-reading {}", study.path.display()))?;
    crate::io::write_atomic(&opts.out.join("study.toml"), &study_text)?;
    let threads = if opts.threads == 0 { rayon::current_num_threads() } else { opts.threads };
    let steps = instances.len() as f64 * study.context.steps as f64;
    let meta = serde_json::json!({
        "tool": "scara-mc",
        "version": env!("CARGO_PKG_VERSION"),
        "study": study.name,
        "seed": study.seed,
        "backend": opts.engine.name(),
        "threads": threads,
        "instances": instances.len(),
        "cells": study.cells.len(),
        "simulation_seconds": sim_seconds,
        "instance_steps_per_second": steps / sim_seconds,
    });
    let meta_text = serde_json::to_string_pretty(&meta)? + "\n";
    crate::io::write_atomic(&opts.out.join("run.json"), meta_text.as_bytes())?;
    let diverged = outcomes.iter().filter(|o| o.diverged).count();
    let mut summary_text = aggregate::format_summary(study, &summary)?;
    if diverged > 0 {
        summary_text.push_str(&format!(
            "{diverged} of {} instances diverged (see `diverged_step` in runs.parquet); they are left out of the error means\n",
            instances.len()
        ));
    }
    Ok(RunReport { instances: instances.len(), seconds: start.elapsed().as_secs_f64(), summary_text })
}
