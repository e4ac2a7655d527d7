//! The engines that advance instances through the model, and the choice
//! between them.
//!
//! - [`reference`]: f64, one instance at a time through the model's own
//!   types; the accuracy oracle.
//! - [`lanes`]: f32, [`simd::LANES`] instances at a time on the CPU; the
//!   shader's mirror and the fast CPU path.
//! - [`gpu`]: the shader of `shaders/stages/` through wgpu.
//!
//! The last two share one f32 host side: [`layout`] (the structs the shader
//! reads) and [`tables`] (the reference paths and nets in f32, built once
//! per run, and the one conversion of a final state into an outcome).
//! docs/ARCHITECTURE.md maps each stage of a step to its function in each
//! engine.

use std::sync::Arc;

use crate::Real;
use crate::model::instance::{Context, Instance, Outcome};

pub mod gpu;
pub mod gpu_tally;
pub mod lane_eval;
pub mod lanes;
pub mod layout;
pub mod reference;
pub mod simd;
pub mod tables;

use gpu::{Gpu, GpuError};
use tables::Tables32;

/// Which CPU engine advances the instances (`--precision f64|f32`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Engine {
    /// The f64 reference engine ([`reference`]).
    #[default]
    #[value(name = "f64", help = "the f64 reference path")]
    CpuF64,
    /// The f32 lanes engine ([`lanes`]), the GPU's mirror.
    #[value(name = "f32", help = "the f32 lane-batched path (the GPU's mirror; faster)")]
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
    pub fn run(self, instances: &[Instance], ctx: &Context, progress: &(dyn Fn(usize) + Sync)) -> Vec<Outcome> {
        match self {
            Engine::CpuF64 => reference::run_batch(instances, ctx, progress),
            Engine::CpuF32 => lanes::run_batch(instances, ctx, progress),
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

/// The backend a user asks for (`--backend`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    /// A hardware GPU when there is one, else the CPU engine.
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

    /// The backend with what it needs of the study built once: the f32
    /// tables for the lanes engine and the GPU, reused for every chunk.
    pub fn prepare<'a>(&'a self, ctx: &'a Context) -> Result<Prepared<'a>, GpuError> {
        let tables = match self {
            Backend::Cpu(Engine::CpuF64) => None,
            Backend::Cpu(Engine::CpuF32) => Some(Tables32::new(ctx)),
            Backend::Gpu(_) => {
                let t = Tables32::new(ctx);
                gpu::check_shapes(&t)?;
                Some(t)
            }
        };
        Ok(Prepared { backend: self, ctx, tables })
    }
}

/// A backend ready to run chunks of one study ([`Backend::prepare`]).
pub struct Prepared<'a> {
    backend: &'a Backend,
    ctx: &'a Context,
    tables: Option<Tables32>,
}

/// What a run of a study with `[evaluate]` counts besides its outcomes:
/// the detection tally (docs/MODEL.md §11.4), for the deadline D.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tallying {
    pub deadline: Real,
    /// Whether each outcome must keep its one-pass alarms too
    /// (`Outcome::evaluated`, for alarms.parquet or the host's count).
    pub keep_alarms: bool,
}

/// A chunk's outcomes in instance order and, where the GPU counted it, the
/// chunk's tally (then the outcomes may leave `evaluated` empty); the host
/// counts the rest from the outcomes.
pub struct Simulated {
    pub outcomes: Vec<Outcome>,
    pub tally: Option<gpu_tally::DeviceTally>,
    /// What the GPU recorded of its dispatches.
    pub info: Option<gpu::RunInfo>,
}

impl Prepared<'_> {
    /// Outcomes of `instances`, in their order (CPU engines on the current
    /// rayon pool), what the GPU recorded of its dispatches and, on the GPU
    /// with `tallying`, the tally it counted where that reads back less.
    pub fn run(
        &self,
        instances: &[Instance],
        tallying: Option<&Tallying>,
        progress: &(dyn Fn(usize) + Sync),
    ) -> Result<Simulated, GpuError> {
        let tables = || self.tables.as_ref().expect("prepared with f32 tables");
        let cpu = |outcomes| Simulated { outcomes, tally: None, info: None };
        Ok(match self.backend {
            Backend::Cpu(Engine::CpuF64) => cpu(reference::run_batch(instances, self.ctx, progress)),
            Backend::Cpu(Engine::CpuF32) => cpu(lanes::run(instances, tables(), progress)),
            Backend::Gpu(g) => {
                let run = g.run_with(instances, tables(), tallying, progress)?;
                let info = gpu::RunInfo {
                    adapter: g.adapter.clone(),
                    config: run.config,
                    timing: run.timing,
                    readback: run.readback,
                };
                Simulated { outcomes: run.outcomes, tally: run.tally, info: Some(info) }
            }
        })
    }
}

/// The nets an instance uses: (predictor, classifier) indices into the context.
pub type NetKey = (u32, Option<u32>);

/// The outcomes of `blocks` (instance indices, their outcomes) in instance
/// order, `n` of them: moved in parallel where the blocks hold 0..n in
/// order (one pair of nets, the usual case), else placed one by one. The
/// lanes engine's blocks and the GPU's batches both end here.
pub fn in_instance_order(blocks: Vec<(Vec<usize>, Vec<Outcome>)>, n: usize) -> Vec<Outcome> {
    use rayon::prelude::*;
    if blocks.iter().flat_map(|(members, _)| members).copied().eq(0..n) {
        assert_eq!(blocks.iter().map(|(_, o)| o.len()).sum::<usize>(), n, "an outcome per instance");
        // Each block's outcomes moved straight into its own slice of the
        // result (a parallel flat-map collect moved them twice, through
        // growing buffers of its own).
        let mut out: Vec<Outcome> = Vec::with_capacity(n);
        let mut rest = &mut out.spare_capacity_mut()[..n];
        let mut slots = Vec::with_capacity(blocks.len());
        for (_, outcomes) in &blocks {
            let (slot, tail) = std::mem::take(&mut rest).split_at_mut(outcomes.len());
            slots.push(slot);
            rest = tail;
        }
        blocks.into_par_iter().zip(slots).for_each(|((_, outcomes), slot)| {
            for (s, o) in slot.iter_mut().zip(outcomes) {
                s.write(o);
            }
        });
        // SAFETY: the slots cover 0..n, one per outcome (asserted above), and
        // every one was written.
        unsafe { out.set_len(n) };
        return out;
    }
    let mut slots: Vec<Option<Outcome>> = vec![None; n];
    for (members, outcomes) in blocks {
        for (i, o) in members.into_iter().zip(outcomes) {
            slots[i] = Some(o);
        }
    }
    slots.into_iter().map(|o| o.expect("every instance ran")).collect()
}

/// Instance indices grouped by their nets (predictor, classifier), in
/// instance order within a group, cut into pieces of at most `max`: a block
/// of the lanes engine or a GPU batch shares one set of weights.
pub fn groups_by_nets(instances: &[Instance], max: usize) -> Vec<(NetKey, Vec<usize>)> {
    let mut by_key: Vec<(NetKey, Vec<usize>)> = Vec::new();
    for (i, inst) in instances.iter().enumerate() {
        let key = (inst.predictor, inst.classifier);
        match by_key.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(i),
            None => by_key.push((key, vec![i])),
        }
    }
    by_key
        .into_iter()
        .flat_map(|(key, members)| members.chunks(max.max(1)).map(|c| (key, c.to_vec())).collect::<Vec<_>>())
        .collect()
}
