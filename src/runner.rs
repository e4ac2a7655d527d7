//! Running a study on a backend (CPU f64, CPU f32 or GPU) and writing its
//! output folder.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context as _, bail};
use indicatif::{ProgressBar, ProgressStyle};

use crate::aggregate;
use crate::gpu::{self, Gpu};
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

/// What advances a study's instances.
#[derive(Clone)]
pub enum Backend {
    Cpu(Engine),
    Gpu(Arc<Gpu>),
}

impl Default for Backend {
    fn default() -> Backend {
        Backend::Cpu(Engine::default())
    }
}

/// The backend a user asks for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendChoice {
    /// A hardware GPU when there is one, else the CPU path.
    Auto,
    /// Any adapter wgpu offers (a software one such as llvmpipe included).
    Gpu,
    Cpu,
}

impl Backend {
    /// Resolves a choice: `cpu` is the CPU `engine`; `gpu` opens the adapter
    /// named like `adapter` (or the best one) and fails if there is none;
    /// `auto` takes a hardware GPU when one opens, else the CPU `engine`.
    /// Also returns a line saying what was chosen and why.
    pub fn select(choice: BackendChoice, engine: Engine, adapter: Option<&str>) -> anyhow::Result<(Backend, String)> {
        match choice {
            BackendChoice::Cpu => Ok((Backend::Cpu(engine), format!("backend {}", engine.name()))),
            BackendChoice::Gpu => {
                let g = Gpu::open(adapter)?;
                let line = format!("backend gpu on {}", g.adapter);
                Ok((Backend::Gpu(Arc::new(g)), line))
            }
            BackendChoice::Auto => match Gpu::open(adapter) {
                Ok(g) if g.adapter.is_hardware() || adapter.is_some() => {
                    let line = format!("backend gpu on {} (auto)", g.adapter);
                    Ok((Backend::Gpu(Arc::new(g)), line))
                }
                Ok(g) => Ok((
                    Backend::Cpu(engine),
                    format!("backend {} (auto: the only adapter, {}, is a software one)", engine.name(), g.adapter),
                )),
                Err(e) => Ok((Backend::Cpu(engine), format!("backend {} (auto: {e})", engine.name()))),
            },
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            Backend::Cpu(e) => e.name(),
            Backend::Gpu(_) => "gpu",
        }
    }
}

/// How a run is carried out.
#[derive(Clone)]
pub struct RunOptions {
    pub backend: Backend,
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

/// What a simulation reports beside its outcomes.
#[derive(Default)]
pub struct SimulationInfo {
    /// For the GPU: the adapter, the dispatch configuration and the time split.
    pub gpu: Option<(gpu::AdapterSummary, gpu::DispatchConfig, gpu::Timing)>,
}

/// Simulates the study's instances, in their order.
pub fn simulate_study(
    study: &Study,
    instances: &[sim::Instance],
    backend: &Backend,
    threads: usize,
    progress: bool,
) -> anyhow::Result<(Vec<Outcome>, SimulationInfo)> {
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
    let result = match backend {
        Backend::Cpu(engine) => {
            let pool = thread_pool(threads)?;
            let outcomes = pool.install(|| engine.run(instances, &study.context, &|n| bar.inc(n as u64)));
            (outcomes, SimulationInfo::default())
        }
        Backend::Gpu(g) => {
            let run = g.run(instances, &study.context, &|n| bar.inc(n as u64))?;
            (run.outcomes, SimulationInfo { gpu: Some((g.adapter.clone(), run.config, run.timing)) })
        }
    };
    bar.finish_and_clear();
    Ok(result)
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
/// `summary.csv`, `traces.parquet` (when the study traces), `study.toml`
/// (the study as run) and `run.json`.
pub fn run_study(study: &Study, opts: &RunOptions) -> anyhow::Result<RunReport> {
    refuse_existing(&opts.out, opts.force)?;
    std::fs::create_dir_all(&opts.out).with_context(|| format!("creating {}", opts.out.display()))?;
    let start = Instant::now();
    let instances = study.instances();
    let expand_seconds = start.elapsed().as_secs_f64();
    let (outcomes, info) = simulate_study(study, &instances, &opts.backend, opts.threads, opts.progress)?;
    let sim_seconds = start.elapsed().as_secs_f64() - expand_seconds;

    let t_tables = Instant::now();
    let mut runs = aggregate::runs_frame(study, &instances, &outcomes)?;
    let mut summary = aggregate::summary_frame(study, &runs)?;
    let tables_seconds = t_tables.elapsed().as_secs_f64();
    let t_write = Instant::now();
    aggregate::write_parquet(&mut runs, &opts.out.join("runs.parquet"))?;
    aggregate::write_parquet(&mut summary, &opts.out.join("summary.parquet"))?;
    aggregate::write_csv(&mut summary, &opts.out.join("summary.csv"))?;
    if study.trace > 0 {
        let mut traces = crate::traces::trace_frame(study, &instances)?;
        aggregate::write_parquet(&mut traces, &opts.out.join("traces.parquet"))?;
    }
    let study_text = std::fs::read(&study.path).with_context(|| format!("re-reading {}", study.path.display()))?;
    crate::io::write_atomic(&opts.out.join("study.toml"), &study_text)?;
    let write_seconds = t_write.elapsed().as_secs_f64();
    let threads = if opts.threads == 0 { rayon::current_num_threads() } else { opts.threads };
    let steps = instances.len() as f64 * study.context.steps as f64;
    let mut meta = serde_json::json!({
        "tool": "scara-mc",
        "version": env!("CARGO_PKG_VERSION"),
        "study": study.name,
        "seed": study.seed,
        "backend": opts.backend.name(),
        "threads": threads,
        "instances": instances.len(),
        "cells": study.cells.len(),
        "simulation_seconds": sim_seconds,
        // Where the rest of the wall time went: expanding the study into
        // instances, building the polars tables, writing the files.
        "expand_seconds": expand_seconds,
        "tables_seconds": tables_seconds,
        "write_seconds": write_seconds,
        "instance_steps_per_second": steps / sim_seconds,
    });
    if let Some((adapter, config, timing)) = &info.gpu {
        meta["adapter"] = serde_json::to_value(adapter)?;
        meta["dispatch"] = serde_json::to_value(config)?;
        meta["gpu_seconds"] = serde_json::to_value(timing)?;
    }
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
