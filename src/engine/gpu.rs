//! The GPU path: the shader of `shaders/stages/` advances every instance of a batch
//! in parallel through wgpu (Vulkan, Metal, DX12), a chunk of control steps
//! per dispatch, and only the per-instance accumulators come back.
//!
//! Instances are grouped by (predictor, classifier), because a workgroup
//! holds one set of weights, and each group is cut into batches that fit the
//! adapter's buffer limits and its 65,535 workgroups per dimension. Results
//! do not depend on the batching: every instance's numbers are its own
//! (no atomics, no reductions across invocations). The one exception is
//! the tally pass ([`super::gpu_tally`]): integer atomic sums, the same in
//! any order.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use wgpu::util::DeviceExt;

use super::gpu_tally::{DeviceTally, TallyBins};
use super::layout::{Globals32, NO_STEP, Params32, State32, TallyKey32};
use super::tables::Tables32;
use super::{NetKey, Tallying, groups_by_nets};
use crate::model::detector::Rule;
use crate::model::evaluate::{EvalAlarm, EvalGrid};
use crate::model::instance::{Context, Instance, Outcome};

/// The simulation shader but for its `mulhilo` ([`shader_source`] appends
/// it), one file per stage as src/engine/lanes.rs has them, in their order.
const STAGES: [&str; 14] = [
    include_str!("../../shaders/stages/layout.wgsl"),
    include_str!("../../shaders/stages/math.wgsl"),
    include_str!("../../shaders/stages/mlp.wgsl"),
    include_str!("../../shaders/stages/plant.wgsl"),
    include_str!("../../shaders/stages/state.wgsl"),
    include_str!("../../shaders/stages/errors.wgsl"),
    include_str!("../../shaders/stages/measure.wgsl"),
    include_str!("../../shaders/stages/decide.wgsl"),
    include_str!("../../shaders/stages/switch.wgsl"),
    include_str!("../../shaders/stages/control.wgsl"),
    include_str!("../../shaders/stages/predict.wgsl"),
    include_str!("../../shaders/stages/integrate.wgsl"),
    include_str!("../../shaders/stages/main.wgsl"),
    include_str!("../../shaders/stages/tally.wgsl"),
];
/// Philox's 32×32 → 64-bit product from 16-bit halves (every adapter).
const MULHILO_INT32: &str = include_str!("../../shaders/mulhilo_int32.wgsl");
/// The same product in one 64-bit multiply (adapters with `SHADER_INT64`).
const MULHILO_INT64: &str = include_str!("../../shaders/mulhilo_int64.wgsl");

/// The simulation shader, with Philox's 32×32 → 64-bit products in one
/// 64-bit multiply (`int64`) or from 16-bit halves (every adapter). Both
/// compute the exact product, so they give the same bits.
pub fn shader_source(int64: bool) -> String {
    let mut source = STAGES.concat();
    source.push('\n');
    source.push_str(if int64 { MULHILO_INT64 } else { MULHILO_INT32 });
    source
}

/// Invocations per workgroup (the shader's `WORKGROUP` override) unless
/// `SCARA_MC_WORKGROUP` names another (the GPU check tries 32, 64 and 128;
/// every instance's numbers are its own, so the bits do not change).
pub const WORKGROUP: u32 = 64;

/// How long one wait for the device may take before the run stops with
/// the batch and dispatch that did not finish (`SCARA_MC_GPU_TIMEOUT_S`
/// overrides): a dispatch is aimed at 0.2 s, so 30 s means a hang.
pub const WAIT_TIMEOUT: Duration = Duration::from_secs(30);

/// A number from the environment variable `name`, or None when unset;
/// an unreadable value is an error that names the variable.
fn env_number<T: std::str::FromStr>(name: &str) -> Result<Option<T>, GpuError> {
    match std::env::var(name) {
        Err(_) => Ok(None),
        Ok(v) => v.trim().parse().map(Some).map_err(|_| GpuError::Setting(format!("{name}={v} is not a number"))),
    }
}

/// Why the GPU path could not run.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (wgpu saw none on Vulkan, Metal, DX12 or GL); install a driver (e.g. Debian's mesa-vulkan-drivers) or use --backend cpu"
    )]
    NoAdapter,
    #[error("no adapter named like `{wanted}`; adapters found: {available}")]
    NoSuchAdapter { wanted: String, available: String },
    #[error("requesting a device from {adapter}: {source}")]
    Device { adapter: String, source: wgpu::RequestDeviceError },
    #[error(
        "the GPU path needs a predictor with 9 inputs and 6 outputs and a classifier with 6 inputs and 4 outputs; got {0}"
    )]
    Shape(String),
    #[error("reading results back from the GPU: {0}")]
    Readback(String),
    #[error("the GPU reported an error: {0}")]
    Validation(String),
    #[error(
        "{what} did not finish within {seconds} s (a hang, or a dispatch far slower than planned); SCARA_MC_GPU_TIMEOUT_S sets the limit"
    )]
    Timeout { what: String, seconds: f64 },
    #[error("the GPU device was lost, or reported an error outside any check: {0}; the run stops")]
    Lost(String),
    #[error("compiling the simulation pipeline for {shape} failed: {reason}")]
    Pipeline { shape: String, reason: String },
    #[error(
        "the nets of this group need {need} bytes of workgroup memory (their {words} weight words) and {adapter} allows {limit}; use smaller nets or --backend cpu"
    )]
    WorkgroupMemory { need: u64, words: u32, limit: u32, adapter: String },
    #[error("{0}")]
    Setting(String),
}

/// What a run records about the adapter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
}

impl AdapterSummary {
    fn of(info: &wgpu::AdapterInfo) -> AdapterSummary {
        let driver = format!("{} {}", info.driver, info.driver_info).trim().to_string();
        AdapterSummary {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver,
        }
    }

    /// A hardware GPU (not a software rasterizer such as llvmpipe).
    pub fn is_hardware(&self) -> bool {
        matches!(self.device_type.as_str(), "DiscreteGpu" | "IntegratedGpu" | "VirtualGpu")
    }
}

impl std::fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}, {})", self.name, self.backend, self.device_type)
    }
}

/// Every adapter wgpu finds, best first: hardware before software, then
/// Vulkan/Metal/DX12 before GL.
/// `WGPU_BACKEND` (e.g. `vulkan`) limits the search, so that a GPU whose
/// Vulkan driver is missing is not taken through GL unnoticed.
pub fn adapters() -> Vec<wgpu::Adapter> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::all());
    let mut list = pollster::block_on(instance.enumerate_adapters(backends));
    list.retain(|a| a.get_downlevel_capabilities().flags.contains(wgpu::DownlevelFlags::COMPUTE_SHADERS));
    list.sort_by_key(|a| {
        let info = a.get_info();
        let kind = match info.device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            wgpu::DeviceType::Cpu => 3,
            wgpu::DeviceType::Other => 4,
        };
        (kind, info.backend == wgpu::Backend::Gl)
    });
    list
}

/// An open device with the simulation shader compiled.
pub struct Gpu {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub adapter: AdapterSummary,
    pub(crate) limits: wgpu::Limits,
    timestamps: bool,
    /// Whether Philox multiplies in 64 bits (the adapter has `SHADER_INT64`).
    pub int64: bool,
    module: wgpu::ShaderModule,
    /// Compiled pipelines by net shape (predictor inputs, hidden, outputs,
    /// increment, classifier hidden), features and workgroup size.
    pipelines: std::sync::Mutex<HashMap<[u32; 10], wgpu::ComputePipeline>>,
    /// The tally pass's pipelines, by workgroup size.
    tally_pipelines: std::sync::Mutex<HashMap<u32, wgpu::ComputePipeline>>,
    /// Where a chunk's detection tally is counted (tests force each place).
    pub tally_place: TallyPlace,
    /// Largest batch a run may use (tests lower it to check that batching
    /// does not change results).
    pub batch_limit: usize,
    /// Target wall time of one dispatch, s: short enough for watchdogs and
    /// a moving progress bar, long enough to hide the submission overhead.
    pub dispatch_seconds: f64,
    /// Invocations per workgroup ([`WORKGROUP`] or `SCARA_MC_WORKGROUP`;
    /// tests set it to check that the bits do not depend on it).
    pub workgroup: u32,
    /// The longest one wait for the device may take ([`WAIT_TIMEOUT`]).
    pub wait_timeout: Duration,
    /// Why the device was lost, or the first error no scope caught, as the
    /// driver said it (set by wgpu's callbacks, read after every wait).
    fault: Arc<Mutex<Option<String>>>,
    /// Seconds spent compiling pipelines since the device opened.
    compiled_seconds: Mutex<f64>,
}

/// How a run was cut into batches and dispatches.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct DispatchConfig {
    pub workgroup: u32,
    pub batches: usize,
    pub max_batch: usize,
    pub dispatches: usize,
    /// Control steps per dispatch, smallest and largest used.
    pub min_steps_per_dispatch: u32,
    pub max_steps_per_dispatch: u32,
    /// Philox's products in one 64-bit multiply (`SHADER_INT64`), not from
    /// 16-bit halves; the same bits either way.
    pub int64_multiply: bool,
    /// Pipelines compiled in this run (cached ones are not counted).
    pub pipelines_compiled: usize,
    /// Chunks whose detection tally the device counted (the others' the
    /// host counted from their evaluation words).
    pub chunks_tallied_on_device: usize,
}

/// Where a chunk's detection tally is counted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TallyPlace {
    /// On the device where its bins read back fewer bytes than the
    /// evaluation words would and the outcomes need no alarms of their own.
    Auto,
    /// On the device wherever its bins fit one buffer (the words too where
    /// the outcomes keep their alarms: the tests compare the two counts).
    Device,
    /// On the host, from the evaluation words.
    Host,
}

/// Where the time went, s.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Timing {
    /// Compiling pipelines (the driver's shader compiler), apart from upload.
    pub compile: f64,
    /// Writing the tables, parameters and weights to the device.
    pub upload: f64,
    /// Dispatches, wall clock (submit to completion).
    pub compute: f64,
    /// The dispatches' time by the adapter's timestamp queries, over the
    /// pairs that pass [`stamp_seconds`]'s checks (None without queries).
    pub compute_timestamps: Option<f64>,
    /// Instance-steps of the dispatches those pairs cover: the kernel rate
    /// is this over `compute_timestamps`.
    pub timestamp_instance_steps: f64,
    /// Timestamp pairs refused (t0 = 0, t1 ≤ t0, or longer than the wall time).
    pub timestamps_rejected: u32,
    /// Copying the accumulators back and mapping them (the tally's bins
    /// included).
    pub readback: f64,
    /// The tally passes, wall clock (their keys' upload included, their
    /// pipeline's compile not).
    pub tally: f64,
}

/// The bytes a run read back from the device (run.json's
/// `gpu_readback_bytes`): the instances' final states, and their one-pass
/// evaluation words.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ReadbackBytes {
    pub outcomes: u64,
    pub evaluation: u64,
}

/// A finished GPU run.
pub struct GpuRun {
    /// In instance order; `evaluated` is empty where the device counted the
    /// tally and the outcomes were not asked to keep their alarms.
    pub outcomes: Vec<Outcome>,
    /// The device's tally of the run's instances, where it counted one.
    pub tally: Option<DeviceTally>,
    pub config: DispatchConfig,
    pub timing: Timing,
    pub readback: ReadbackBytes,
}

/// What a run records of the GPU: the adapter, the dispatch configuration
/// and the time split.
#[derive(Clone, Debug)]
pub struct RunInfo {
    pub adapter: AdapterSummary,
    pub config: DispatchConfig,
    pub timing: Timing,
    pub readback: ReadbackBytes,
}

impl RunInfo {
    /// Adds a later chunk's record: times and counts summed, extremes kept.
    pub fn absorb(&mut self, later: RunInfo) {
        let (c, l) = (&mut self.config, later.config);
        c.batches += l.batches;
        c.max_batch = c.max_batch.max(l.max_batch);
        c.dispatches += l.dispatches;
        c.min_steps_per_dispatch = c.min_steps_per_dispatch.min(l.min_steps_per_dispatch);
        c.max_steps_per_dispatch = c.max_steps_per_dispatch.max(l.max_steps_per_dispatch);
        c.pipelines_compiled += l.pipelines_compiled;
        c.chunks_tallied_on_device += l.chunks_tallied_on_device;
        self.readback.outcomes += later.readback.outcomes;
        self.readback.evaluation += later.readback.evaluation;
        let (t, l) = (&mut self.timing, later.timing);
        t.compile += l.compile;
        t.upload += l.upload;
        t.compute += l.compute;
        t.compute_timestamps = match (t.compute_timestamps, l.compute_timestamps) {
            (None, None) => None,
            (a, b) => Some(a.unwrap_or(0.0) + b.unwrap_or(0.0)),
        };
        t.timestamp_instance_steps += l.timestamp_instance_steps;
        t.timestamps_rejected += l.timestamps_rejected;
        t.readback += l.readback;
        t.tally += l.tally;
    }
}

impl Gpu {
    /// Opens the first adapter whose name contains `name` (any case), or
    /// the best adapter when `name` is `None`.
    pub fn open(name: Option<&str>) -> Result<Gpu, GpuError> {
        Gpu::open_with(name, true)
    }

    /// [`Gpu::open`], with Philox's 64-bit multiply only where `int64`
    /// allows it and the adapter has `SHADER_INT64` (the tests compare the
    /// two forms on one adapter).
    pub fn open_with(name: Option<&str>, int64: bool) -> Result<Gpu, GpuError> {
        let list = adapters();
        let adapter = match name {
            None => list.into_iter().next().ok_or(GpuError::NoAdapter)?,
            Some(wanted) => {
                let names: Vec<String> = list.iter().map(|a| AdapterSummary::of(&a.get_info()).to_string()).collect();
                let lower = wanted.to_lowercase();
                list.into_iter().find(|a| a.get_info().name.to_lowercase().contains(&lower)).ok_or_else(|| {
                    GpuError::NoSuchAdapter {
                        wanted: wanted.to_string(),
                        available: if names.is_empty() { "none".into() } else { names.join("; ") },
                    }
                })?
            }
        };
        Gpu::from_adapter(adapter, int64)
    }

    fn from_adapter(adapter: wgpu::Adapter, int64: bool) -> Result<Gpu, GpuError> {
        let summary = AdapterSummary::of(&adapter.get_info());
        let limits = adapter.limits();
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let int64 = int64 && adapter.features().contains(wgpu::Features::SHADER_INT64);
        let mut features = wgpu::Features::empty();
        features.set(wgpu::Features::TIMESTAMP_QUERY, timestamps);
        features.set(wgpu::Features::SHADER_INT64, int64);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("scara-mc"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|source| GpuError::Device { adapter: summary.to_string(), source })?;
        let fault = watch_faults(&device);
        let workgroup = env_number::<u32>("SCARA_MC_WORKGROUP")?.unwrap_or(WORKGROUP);
        let most = limits.max_compute_invocations_per_workgroup.min(limits.max_compute_workgroup_size_x);
        if workgroup == 0 || workgroup > most {
            return Err(GpuError::Setting(format!(
                "SCARA_MC_WORKGROUP={workgroup}: {summary} takes 1 to {most} invocations per workgroup"
            )));
        }
        let wait_timeout = match env_number::<f64>("SCARA_MC_GPU_TIMEOUT_S")? {
            Some(s) if s.is_finite() && s > 0.0 => Duration::from_secs_f64(s),
            Some(s) => return Err(GpuError::Setting(format!("SCARA_MC_GPU_TIMEOUT_S={s}: must be above 0"))),
            None => WAIT_TIMEOUT,
        };
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let desc = wgpu::ShaderModuleDescriptor {
            label: Some("shaders/stages"),
            source: wgpu::ShaderSource::Wgsl(shader_source(int64).into()),
        };
        // SAFETY: see [`RUNTIME_CHECKS`]: the shader indexes its own arrays
        // only below their sizes, and every loop it has is counted.
        let module = unsafe { device.create_shader_module_trusted(desc, RUNTIME_CHECKS) };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Validation(e.to_string()));
        }
        let mut gpu = Gpu {
            device,
            queue,
            adapter: summary,
            limits,
            timestamps,
            int64,
            module,
            pipelines: Default::default(),
            tally_pipelines: Default::default(),
            tally_place: TallyPlace::Auto,
            batch_limit: 0,
            dispatch_seconds: 0.2,
            workgroup,
            wait_timeout,
            fault,
            compiled_seconds: Mutex::new(0.0),
        };
        gpu.batch_limit = gpu.max_batch();
        Ok(gpu)
    }

    /// The most instances one batch may hold on this device.
    pub fn max_batch(&self) -> usize {
        let per = std::mem::size_of::<State32>().max(std::mem::size_of::<Params32>()) as u64;
        let by_binding = self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size) / per;
        let by_grid = self.limits.max_compute_workgroups_per_dimension as u64 * self.workgroup as u64;
        // 2^22 instances: 1.2 GB of state, a bound on host memory for the readback too.
        by_binding.min(by_grid).min(1 << 22) as usize
    }

    /// Simulates `instances` and returns their outcomes in order (builds
    /// the study's f32 tables first; a run of many chunks prepares them once
    /// through [`super::Backend::prepare`]). The outcomes keep their one-pass
    /// alarms; nothing is tallied.
    pub fn run(&self, instances: &[Instance], ctx: &Context, progress: &dyn Fn(usize)) -> Result<GpuRun, GpuError> {
        self.run_with(instances, &Tables32::new(ctx), None, progress)
    }

    /// Simulates `instances` on the study's f32 `tables`, and with
    /// `tallying` counts their detection tally on the device where
    /// [`Gpu::tally_place`] says ([`Gpu::device_tally`]). `progress` gets a
    /// count of instances' worth of finished work after every dispatch; the
    /// counts add up to `instances.len()`.
    pub fn run_with(
        &self,
        instances: &[Instance],
        tables: &Tables32,
        tallying: Option<&Tallying>,
        progress: &dyn Fn(usize),
    ) -> Result<GpuRun, GpuError> {
        // The shader's arrays are sized for these shapes, unchecked (RUNTIME_CHECKS).
        check_shapes(tables)?;
        let start = Instant::now();
        let eval = EvalLayout::of(tables.evaluate.as_ref());
        let shared = Shared {
            step_rows: self.storage("step rows", bytemuck::cast_slice(&tables.step_rows)),
            fine: self.storage("stages", bytemuck::cast_slice(&padded_fine(&tables.fine))),
            tally: self.device_tally(instances, tables, &eval, tallying)?,
            eval,
        };
        let keep_alarms = shared.eval.stride > 0 && (shared.tally.is_none() || tallying.is_some_and(|t| t.keep_alarms));
        let mut run = RunRecord {
            timing: Timing { upload: start.elapsed().as_secs_f64(), ..Timing::default() },
            readback: ReadbackBytes::default(),
            config: DispatchConfig {
                workgroup: self.workgroup,
                min_steps_per_dispatch: u32::MAX,
                int64_multiply: self.int64,
                ..DispatchConfig::default()
            },
            // Steps per dispatch, adapted to the measured speed (results do not depend on it).
            chunk_steps: 8,
        };
        let grid_buf = self.storage("evaluated settings", bytemuck::cast_slice(&shared.eval.grid));
        // The evaluation buffer is one binding too: it bounds the batch.
        let eval_cap = match shared.eval.stride {
            0 => usize::MAX,
            w => (self.binding_limit() / (4 * w as u64)) as usize,
        };
        let batch = self.batch_limit.clamp(1, self.max_batch()).min(eval_cap.max(1));
        let groups = groups_by_nets(instances, batch);
        let n_batches = groups.len();
        let mut blocks: Vec<(Vec<usize>, Vec<Outcome>)> = Vec::new();
        for (b, (key, members)) in groups.into_iter().enumerate() {
            let name = format!("batch {} of {n_batches} ({} instances)", b + 1, members.len());
            let batch = Batch { key, members: &members, name: &name, grid: &grid_buf, keep_alarms };
            let converted = self.run_batch(instances, tables, &shared, batch, &mut run, progress)?;
            blocks.push((members, converted));
        }
        if run.config.dispatches == 0 {
            run.config.min_steps_per_dispatch = 0;
        }
        let tally = match shared.tally {
            Some((plan, bins)) => {
                let t = Instant::now();
                let words: Vec<u32> = self.read_buffer(&bins, plan.bytes(), "the chunk's tally")?;
                run.readback.evaluation += plan.bytes();
                run.config.chunks_tallied_on_device += 1;
                run.timing.readback += t.elapsed().as_secs_f64();
                Some(plan.counted(words))
            }
            None => None,
        };
        let outcomes = super::in_instance_order(blocks, instances.len());
        let RunRecord { config, timing, readback, .. } = run;
        Ok(GpuRun { outcomes, tally, config, timing, readback })
    }

    /// The bins of `instances`' tally on the device, zeroed, where
    /// `tallying` asks for a tally and [`Gpu::tally_place`] puts it here:
    /// `Auto` where the outcomes need no alarms of their own and the bins
    /// are fewer bytes than the evaluation words (a chunk's cells hold more
    /// than about 4 · steps runs each), `Device` wherever they fit one
    /// binding. Every bin counts instances of this chunk, fewer than 2^32.
    fn device_tally(
        &self,
        instances: &[Instance],
        tables: &Tables32,
        eval: &EvalLayout,
        tallying: Option<&Tallying>,
    ) -> Result<Option<(TallyBins, wgpu::Buffer)>, GpuError> {
        let (Some(t), Some(grid)) = (tallying, tables.evaluate.as_ref()) else { return Ok(None) };
        let asked = match self.tally_place {
            TallyPlace::Host => false,
            TallyPlace::Auto => !t.keep_alarms,
            TallyPlace::Device => true,
        };
        // An episode of no steps has no dispatch to give the pass its globals.
        if !asked || instances.is_empty() || instances.len() >= u32::MAX as usize || tables.steps == 0 {
            return Ok(None);
        }
        let Some(plan) = TallyBins::plan(instances, grid, tables.steps, tables.ts64, t.deadline) else {
            return Ok(None);
        };
        let words_bytes = instances.len() as u64 * 4 * eval.stride as u64;
        let fits = plan.bytes() <= self.binding_limit();
        if !fits || (self.tally_place == TallyPlace::Auto && plan.bytes() > words_bytes) {
            return Ok(None);
        }
        // wgpu hands out every new buffer zeroed.
        let bins = self.buffer("tally bins", plan.bytes(), wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC);
        Ok(Some((plan, bins)))
    }

    /// The largest buffer one binding may hold.
    fn binding_limit(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size)
    }

    /// One batch: uploaded, advanced through every step in dispatches of
    /// `run.chunk_steps`, tallied on the device where the run has bins,
    /// and read back as outcomes in the batch's order.
    fn run_batch(
        &self,
        instances: &[Instance],
        tables: &Tables32,
        shared: &Shared,
        batch: Batch,
        run: &mut RunRecord,
        progress: &dyn Fn(usize),
    ) -> Result<Vec<Outcome>, GpuError> {
        let Batch { key, members, name: batch_name, grid: grid_buf, keep_alarms } = batch;
        let eval = &shared.eval;
        let words = weights(tables, key);
        let t0 = Instant::now();
        let params: Vec<Params32> = members.iter().map(|&i| Params32::from_instance(&instances[i])).collect();
        let features = Features {
            eval: eval.stride > 0,
            cusum: params.iter().any(|p| p.rule == Rule::Cusum as u32),
            classifier: key.1.is_some(),
            disturbance: params.iter().any(Params32::disturbed),
        };
        let tp = Instant::now();
        let (pipeline, compiled) = self.pipeline(tables, key, features, words.len())?;
        run.config.pipelines_compiled += compiled as usize;
        let compile = tp.elapsed().as_secs_f64();
        run.timing.compile += compile;
        let params_buf = self.storage("params", bytemuck::cast_slice(&params));
        let weights_buf = self.storage("weights", bytemuck::cast_slice(&words));
        let state_bytes = (members.len() * std::mem::size_of::<State32>()) as u64;
        let states = self.buffer("states", state_bytes, wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC);
        let eval_init: Vec<u32> = members.iter().flat_map(|&i| eval.initial(instances[i].detector.rule)).collect();
        let evals = self.storage_rw("evaluation", bytemuck::cast_slice(&eval_init));
        let globals_buf = self.buffer(
            "globals",
            std::mem::size_of::<Globals32>() as u64,
            wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        );
        let bind = self.bind(
            "simulate",
            &pipeline,
            &[
                entry(0, &globals_buf),
                entry(1, &params_buf),
                entry(2, &states),
                entry(3, &shared.step_rows),
                entry(4, &shared.fine),
                entry(5, &weights_buf),
                entry(6, grid_buf),
                entry(7, &evals),
            ],
        );
        run.timing.upload += t0.elapsed().as_secs_f64() - compile;

        let t1 = Instant::now();
        let groups_x = (members.len() as u32).div_ceil(self.workgroup);
        let mut done = 0u32;
        let mut reported = 0usize;
        while done < tables.steps {
            let n = run.chunk_steps.min(tables.steps - done);
            let globals = Globals32 {
                seed_lo: tables.seed as u32,
                seed_hi: (tables.seed >> 32) as u32,
                ts: tables.ts,
                steps: tables.steps,
                substeps: tables.substeps,
                fine_rows: tables.fine_rows,
                count: members.len() as u32,
                step_begin: done,
                step_end: done + n,
                eval_stride: eval.stride,
                eval_h: eval.n_h,
                eval_lambda: eval.n_lambda,
                eval_cusum: eval.n_cusum,
                eval_h_max: eval.h_max,
                _pad0: 0,
                _pad1: 0,
            };
            self.queue.write_buffer(&globals_buf, 0, bytemuck::bytes_of(&globals));
            let tc = Instant::now();
            let what = format!("{batch_name}, dispatch {} (steps {done}–{})", run.config.dispatches + 1, done + n);
            let stamps = self.dispatch(&pipeline, &bind, groups_x, &what)?;
            let wall = tc.elapsed().as_secs_f64();
            run.timed(stamps, self.queue.get_timestamp_period() as f64, wall, members.len() as f64 * n as f64);
            run.config.dispatches += 1;
            run.config.min_steps_per_dispatch = run.config.min_steps_per_dispatch.min(n);
            run.config.max_steps_per_dispatch = run.config.max_steps_per_dispatch.max(n);
            done += n;
            let now = members.len() * done as usize / tables.steps as usize;
            progress(now - reported);
            reported = now;
            // Aim the next dispatch at `dispatch_seconds`, growing at most 4× at a time.
            let per_step = wall / n as f64;
            let want = (self.dispatch_seconds / per_step.max(1e-9)).clamp(1.0, 4.0 * n as f64);
            run.chunk_steps = (want as u32).clamp(1, tables.steps);
        }
        run.timing.compute += t1.elapsed().as_secs_f64();

        if let Some((plan, bins)) = &shared.tally {
            let t = Instant::now();
            let keys: Vec<TallyKey32> = members.iter().map(|&i| plan.keys[i]).collect();
            let keys_buf = self.storage("tally keys", bytemuck::cast_slice(&keys));
            let (tally, compiled) = self.tally_pipeline()?;
            run.config.pipelines_compiled += compiled.is_some() as usize;
            run.timing.compile += compiled.unwrap_or(0.0);
            let entries = [
                entry(0, &globals_buf),
                entry(1, &params_buf),
                entry(2, &states),
                entry(7, &evals),
                entry(8, &keys_buf),
                entry(9, bins),
            ];
            let bind = self.bind("tally", &tally, &entries);
            self.dispatch(&tally, &bind, groups_x, &format!("{batch_name}, tally"))?;
            run.timing.tally += t.elapsed().as_secs_f64() - compiled.unwrap_or(0.0);
        }

        let t2 = Instant::now();
        let back = self.read_states(&states, state_bytes, batch_name)?;
        run.readback.outcomes += state_bytes;
        let alarms: Vec<u32> = if keep_alarms {
            let bytes = (eval_init.len() * 4) as u64;
            run.readback.evaluation += bytes;
            self.read_buffer::<u32>(&evals, bytes, batch_name)?
        } else {
            Vec::new()
        };
        // Converted on the rayon pool (about 0.2 s of one core per 10^6
        // outcomes on the CPU engine's machine); placed after the last batch.
        let converted: Vec<Outcome> = {
            use rayon::prelude::*;
            members
                .par_iter()
                .zip(&back)
                .enumerate()
                .map(|(m, (&i, s))| {
                    let evaluated = if keep_alarms {
                        let words = &alarms[m * eval.stride as usize..(m + 1) * eval.stride as usize];
                        eval.alarms(words, instances[i].detector.rule)
                    } else {
                        Vec::new()
                    };
                    tables.outcome(&instances[i], s, evaluated)
                })
                .collect()
        };
        run.timing.readback += t2.elapsed().as_secs_f64();
        run.config.batches += 1;
        run.config.max_batch = run.config.max_batch.max(members.len());
        Ok(converted)
    }

    /// The bind group of `pipeline`'s group 0 (its layout derived from the
    /// bindings its entry point uses): `entries`, exactly those.
    pub(crate) fn bind(
        &self,
        label: &str,
        pipeline: &wgpu::ComputePipeline,
        entries: &[wgpu::BindGroupEntry],
    ) -> wgpu::BindGroup {
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &pipeline.get_bind_group_layout(0),
            entries,
        })
    }

    pub(crate) fn buffer(&self, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage,
            mapped_at_creation: false,
        })
    }

    /// A storage buffer the shader writes and the host reads back.
    fn storage_rw(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        self.storage_with(label, bytes, wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC)
    }

    fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        self.storage_with(label, bytes, wgpu::BufferUsages::STORAGE)
    }

    fn storage_with(&self, label: &str, bytes: &[u8], usage: wgpu::BufferUsages) -> wgpu::Buffer {
        // A binding may not be empty: pad to one word.
        let pad = [0u8; 4];
        let contents = if bytes.is_empty() { &pad[..] } else { bytes };
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage })
    }

    /// The pipeline for a (predictor, classifier) pair whose weights take
    /// `weight_words`, compiled once per shape, and whether this call
    /// compiled it ([`Gpu::compile`]).
    fn pipeline(
        &self,
        tables: &Tables32,
        key: NetKey,
        features: Features,
        weight_words: usize,
    ) -> Result<(wgpu::ComputePipeline, bool), GpuError> {
        let (pred, increment) = (&tables.predictors[key.0 as usize].mlp, &tables.predictors[key.0 as usize].increment);
        let cls_hidden = key.1.map_or(1, |c| tables.classifiers[c as usize].hidden);
        let shape = [
            pred.inputs as u32,
            pred.hidden as u32,
            pred.outputs as u32,
            *increment as u32,
            cls_hidden as u32,
            features.eval as u32,
            features.cusum as u32,
            features.classifier as u32,
            features.disturbance as u32,
            self.workgroup,
        ];
        let mut cache = self.pipelines.lock().expect("pipeline cache lock");
        if let Some(p) = cache.get(&shape) {
            return Ok((p.clone(), false));
        }
        self.check_workgroup_memory(weight_words)?;
        let constants = [
            ("WORKGROUP", self.workgroup as f64),
            ("INPUTS", pred.inputs as f64),
            ("HIDDEN", pred.hidden as f64),
            ("OUTPUTS", pred.outputs as f64),
            ("INCREMENT", if *increment { 1.0 } else { 0.0 }),
            ("CLS_HIDDEN", cls_hidden as f64),
            ("HAS_EVAL", features.eval as u8 as f64),
            ("HAS_CUSUM", features.cusum as u8 as f64),
            ("HAS_CLASSIFIER", features.classifier as u8 as f64),
            ("HAS_DISTURBANCE", features.disturbance as u8 as f64),
        ];
        let started = Instant::now();
        let compiled = self.compile("main", &constants).map_err(|reason| {
            let shape = format!(
                "a {}-{}-{} predictor{} with a classifier of {} hidden units, workgroup {}",
                pred.inputs,
                pred.hidden,
                pred.outputs,
                if *increment { " (increment)" } else { "" },
                cls_hidden,
                self.workgroup
            );
            GpuError::Pipeline { shape, reason }
        })?;
        cache.insert(shape, compiled.clone());
        *self.compiled_seconds.lock().expect("compile time lock") += started.elapsed().as_secs_f64();
        Ok((compiled, true))
    }

    /// The tally pass's pipeline ([`TallyBins`]), compiled once per
    /// workgroup size, and the seconds this call took to compile it.
    fn tally_pipeline(&self) -> Result<(wgpu::ComputePipeline, Option<f64>), GpuError> {
        let mut cache = self.tally_pipelines.lock().expect("pipeline cache lock");
        if let Some(p) = cache.get(&self.workgroup) {
            return Ok((p.clone(), None));
        }
        let started = Instant::now();
        let compiled = self.compile("tally", &[("WORKGROUP", self.workgroup as f64)]).map_err(|reason| {
            GpuError::Pipeline { shape: format!("the tally pass, workgroup {}", self.workgroup), reason }
        })?;
        cache.insert(self.workgroup, compiled.clone());
        let seconds = started.elapsed().as_secs_f64();
        *self.compiled_seconds.lock().expect("compile time lock") += seconds;
        Ok((compiled, Some(seconds)))
    }

    /// Compiles the shader's entry point `entry` with override `constants`
    /// inside out-of-memory, internal and validation scopes, so a failure
    /// comes back with the driver's reason instead of losing the device
    /// unexplained.
    fn compile(&self, entry: &str, constants: &[(&str, f64)]) -> Result<wgpu::ComputePipeline, String> {
        let scopes = [wgpu::ErrorFilter::OutOfMemory, wgpu::ErrorFilter::Internal, wgpu::ErrorFilter::Validation]
            .map(|f| self.device.push_error_scope(f));
        let pipeline = self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: None,
            module: &self.module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants,
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        // Scopes pop innermost first.
        let reasons: Vec<String> = scopes
            .into_iter()
            .rev()
            .filter_map(|scope| pollster::block_on(scope.pop()))
            .map(|e| e.to_string())
            .collect();
        match self.fault().or(if reasons.is_empty() { None } else { Some(reasons.join("; ")) }) {
            Some(reason) => Err(reason),
            None => Ok(pipeline),
        }
    }

    /// Seconds this device has spent compiling pipelines since it opened
    /// (a run's estimate probe compiles what its chunks then reuse).
    pub fn compile_seconds(&self) -> f64 {
        *self.compiled_seconds.lock().expect("compile time lock")
    }

    /// The shader keeps a group's weights in workgroup memory: refused
    /// here, with the sizes, where the adapter has less than they need.
    fn check_workgroup_memory(&self, words: usize) -> Result<(), GpuError> {
        let need = 4 * words as u64;
        let limit = self.limits.max_compute_workgroup_storage_size;
        if need > limit as u64 {
            return Err(GpuError::WorkgroupMemory {
                need,
                words: words as u32,
                limit,
                adapter: self.adapter.to_string(),
            });
        }
        Ok(())
    }

    /// What the device-lost or uncaptured-error callbacks recorded, if anything.
    fn fault(&self) -> Option<String> {
        self.fault.lock().ok().and_then(|f| f.clone())
    }

    /// One dispatch (`what` names it in errors), waited for, with its pair
    /// of raw timestamps where the adapter has timestamp queries.
    pub(crate) fn dispatch(
        &self,
        pipeline: &wgpu::ComputePipeline,
        bind: &wgpu::BindGroup,
        groups_x: u32,
        what: &str,
    ) -> Result<Option<[u64; 2]>, GpuError> {
        let queries = self.timestamps.then(|| {
            let set = self.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("dispatch"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            });
            let resolve =
                self.buffer("timestamps", 16, wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC);
            let read = self.buffer("timestamps read", 16, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
            (set, resolve, read)
        });
        let mut encoder =
            self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("simulate") });
        {
            let timestamp_writes = queries.as_ref().map(|(set, _, _)| wgpu::ComputePassTimestampWrites {
                query_set: set,
                beginning_of_pass_write_index: Some(0),
                end_of_pass_write_index: Some(1),
            });
            let mut pass =
                encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("simulate"), timestamp_writes });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, bind, &[]);
            pass.dispatch_workgroups(groups_x, 1, 1);
        }
        if let Some((set, resolve, read)) = &queries {
            encoder.resolve_query_set(set, 0..2, resolve, 0);
            encoder.copy_buffer_to_buffer(resolve, 0, read, 0, 16);
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let index = self.queue.submit([encoder.finish()]);
        self.wait(Some(index), what)?;
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Validation(e.to_string()));
        }
        let Some((_, _, read)) = queries else { return Ok(None) };
        let stamps: Vec<u64> = self.map(&read, 16, &format!("{what}: its timestamps"))?;
        Ok(Some([stamps[0], stamps[1]]))
    }

    /// Waits for `submission` (the latest when None) at most `wait_timeout`.
    fn wait(&self, submission: Option<wgpu::SubmissionIndex>, what: &str) -> Result<(), GpuError> {
        let polled =
            self.device.poll(wgpu::PollType::Wait { submission_index: submission, timeout: Some(self.wait_timeout) });
        if let Some(reason) = self.fault() {
            return Err(GpuError::Lost(reason));
        }
        match polled {
            Ok(_) => Ok(()),
            Err(wgpu::PollError::Timeout) => {
                Err(GpuError::Timeout { what: what.to_string(), seconds: self.wait_timeout.as_secs_f64() })
            }
            Err(e) => Err(GpuError::Readback(format!("{what}: {e}"))),
        }
    }

    /// `size` bytes of `buffer` as a vector of `T`, through a mappable
    /// staging buffer and one copy out of the mapping.
    fn read_buffer<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer, size: u64, what: &str) -> Result<Vec<T>, GpuError> {
        let staging = self.buffer("readback", size, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
        let mut encoder =
            self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
        self.queue.submit([encoder.finish()]);
        self.map(&staging, size, &format!("reading back {what}"))
    }

    /// The final states in `buffer`.
    fn read_states(&self, buffer: &wgpu::Buffer, size: u64, what: &str) -> Result<Vec<State32>, GpuError> {
        self.read_buffer(buffer, size, what)
    }

    fn map<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer, size: u64, what: &str) -> Result<Vec<T>, GpuError> {
        let (tx, rx) = std::sync::mpsc::channel();
        buffer.map_async(wgpu::MapMode::Read, 0..size, move |r| {
            let _ = tx.send(r);
        });
        self.wait(None, what)?;
        rx.recv().map_err(|e| GpuError::Readback(e.to_string()))?.map_err(|e| GpuError::Readback(e.to_string()))?;
        let out = {
            let view = buffer.get_mapped_range(0..size).map_err(|e| GpuError::Readback(e.to_string()))?;
            // A mapping is aligned for any Pod type of 4-byte words.
            bytemuck::try_cast_slice::<u8, T>(&view).map_err(|e| GpuError::Readback(e.to_string()))?.to_vec()
        };
        buffer.unmap();
        Ok(out)
    }
}

/// What every batch of a run shares: the reference tables, the evaluation's
/// layout and the chunk's tally bins, where the device counts them.
struct Shared {
    step_rows: wgpu::Buffer,
    fine: wgpu::Buffer,
    eval: EvalLayout,
    tally: Option<(TallyBins, wgpu::Buffer)>,
}

/// One batch: instances of one pair of nets.
struct Batch<'a> {
    key: NetKey,
    members: &'a [usize],
    /// The batch as errors name it.
    name: &'a str,
    grid: &'a wgpu::Buffer,
    /// Whether the outcomes keep their one-pass alarms (the words are read back).
    keep_alarms: bool,
}

/// What a run records as its batches go, and the dispatch length it has
/// adapted to.
struct RunRecord {
    timing: Timing,
    readback: ReadbackBytes,
    config: DispatchConfig,
    chunk_steps: u32,
}

impl RunRecord {
    /// Counts a dispatch's timestamp pair (`period_ns` a tick) where it
    /// passes [`stamp_seconds`]'s checks against the `wall` time.
    fn timed(&mut self, stamps: Option<[u64; 2]>, period_ns: f64, wall: f64, instance_steps: f64) {
        let Some(pair) = stamps else { return };
        let t = &mut self.timing;
        let total = t.compute_timestamps.get_or_insert(0.0);
        match stamp_seconds(pair, period_ns, wall) {
            Some(s) => {
                *total += s;
                t.timestamp_instance_steps += instance_steps;
            }
            None => t.timestamps_rejected += 1,
        }
    }
}

/// What a dispatch group of instances uses at all: the shader's `HAS_`
/// overrides, so a pipeline compiled for a group leaves out what none of
/// its instances needs (a pipeline per combination, cached).
#[derive(Clone, Copy, Debug)]
struct Features {
    eval: bool,
    cusum: bool,
    classifier: bool,
    disturbance: bool,
}

/// The evaluation buffer's layout, as the shader's `EV_` offsets read it:
/// per instance [armed steps, ring head, settings left, class run lengths
/// (3), CUSUM sums (6), ring of |z| (6 · h_max), alarmed count per h (n_h),
/// first alarms (the most settings any rule has)].
struct EvalLayout {
    stride: u32,
    n_h: u32,
    n_lambda: u32,
    n_cusum: u32,
    h_max: u32,
    /// h values, then λ, then H, as f32.
    grid: Vec<f32>,
    grid_src: Option<EvalGrid>,
}

/// Where each instance's evaluation words begin, by what they hold (the
/// shader's `EV_*`, held against it by tests/gpu.rs).
pub const EV_ARMED: u32 = 0;
pub const EV_HEAD: u32 = 1;
pub const EV_REMAINING: u32 = 2;
pub const EV_COUNTS: u32 = 3;
pub const EV_CUSUM: u32 = 6;
pub const EV_RING: u32 = 12;

impl EvalLayout {
    fn of(grid: Option<&EvalGrid>) -> EvalLayout {
        let Some(g) = grid else {
            return EvalLayout {
                stride: 0,
                n_h: 0,
                n_lambda: 0,
                n_cusum: 0,
                h_max: 1,
                grid: Vec::new(),
                grid_src: None,
            };
        };
        let (n_h, n_lambda, n_cusum) = (g.h.len() as u32, g.lambda.len() as u32, g.cusum_threshold.len() as u32);
        let h_max = g.h_max();
        let most = (n_h * n_lambda).max(n_h).max(n_cusum);
        let values = g.h.iter().map(|&h| h as f32).chain(g.lambda.iter().chain(&g.cusum_threshold).map(|&x| x as f32));
        EvalLayout {
            stride: EV_RING + 6 * h_max + n_h.max(1) + most,
            n_h,
            n_lambda,
            n_cusum,
            h_max,
            grid: values.collect(),
            grid_src: Some(g.clone()),
        }
    }

    fn alarms_at(&self) -> usize {
        (EV_RING + 6 * self.h_max + self.n_h.max(1)) as usize
    }

    /// One instance's words before its first step.
    fn initial(&self, rule: Rule) -> Vec<u32> {
        let Some(g) = &self.grid_src else { return Vec::new() };
        let mut w = vec![0u32; self.stride as usize];
        w[EV_REMAINING as usize] = g.len(rule) as u32;
        w[self.alarms_at()..].fill(NO_STEP);
        w
    }

    /// The first alarm of each of `rule`'s settings from an instance's words.
    fn alarms(&self, words: &[u32], rule: Rule) -> Vec<EvalAlarm> {
        let n = self.grid_src.as_ref().map_or(0, |g| g.len(rule));
        words[self.alarms_at()..self.alarms_at() + n]
            .iter()
            .map(|&w| if w == NO_STEP { EvalAlarm::QUIET } else { EvalAlarm { step: w / 8, channel: (w % 8) as u8 } })
            .collect()
    }
}

/// The runtime checks wgpu puts into the simulation shader: none of its
/// own. What wgpu would add, and why the shader does not need it:
/// - a clamp on every dynamic index into a function or workgroup array: the
///   shader's indices are loop counters below the array's length (the nets'
///   inputs and outputs equal `MAX_IN` and `MAX_OUT`, held by
///   [`check_shapes`] before every run) and offsets into the
///   weights below `WEIGHT_WORDS`, which is their sum;
/// - a counter in every loop, against loops that never end: every loop of
///   the shader counts up (or down) to a bound fixed before it starts.
///
/// Storage buffers: wgpu leaves their indices to the driver either way on
/// a Vulkan device with robustBufferAccess2 (lavapipe, NVIDIA); elsewhere
/// (older Vulkan robustness, Metal, DX12, GL) they rely on the host's
/// sizes, which give every index the shader forms a place (instances below
/// `count`, the step and fine rows of each trajectory, the evaluation words
/// of `EvalLayout`, a tally key per instance, and the tally's bins, whose
/// layout `TallyBins::plan` sizes and each histogram index clamped below
/// `steps`). Integer division keeps its guard against a zero
/// divisor.
pub const RUNTIME_CHECKS: wgpu::ShaderRuntimeChecks = wgpu::ShaderRuntimeChecks {
    bounds_checks: false,
    force_loop_bounding: false,
    int_div_checks: true,
    ..wgpu::ShaderRuntimeChecks::checked()
};

/// The fine rows as the shader's `fine` reads them: three `vec4`s a row,
/// the nine values and three words of padding.
pub fn padded_fine(rows: &[[f32; 9]]) -> Vec<[f32; 12]> {
    rows.iter()
        .map(|r| {
            let mut p = [0.0; 12];
            p[..9].copy_from_slice(r);
            p
        })
        .collect()
}

/// A dispatch's span in seconds from its pair of timestamps, `period` ns a
/// tick, or None where the pair cannot be right: a start of 0 (never
/// written), an end not after the start, or a span longer than the wall
/// time the host measured around the same dispatch.
pub fn stamp_seconds([t0, t1]: [u64; 2], period_ns: f64, wall_seconds: f64) -> Option<f64> {
    if t0 == 0 || t1 <= t0 {
        return None;
    }
    let seconds = (t1 - t0) as f64 * period_ns * 1e-9;
    (seconds.is_finite() && seconds <= wall_seconds).then_some(seconds)
}

/// Records why the device was lost, or the first error no scope caught,
/// where the next wait reads it, and says it at once on stderr: wgpu's
/// default handler panics without the driver's reason.
fn watch_faults(device: &wgpu::Device) -> Arc<Mutex<Option<String>>> {
    let fault: Arc<Mutex<Option<String>>> = Arc::default();
    let lost = fault.clone();
    device.set_device_lost_callback(move |reason, message| {
        if reason == wgpu::DeviceLostReason::Destroyed {
            return; // dropped on purpose
        }
        eprintln!("error: the GPU device was lost ({reason:?}): {message}");
        lost.lock().map(|mut f| f.get_or_insert(format!("{reason:?}: {message}")).clone()).ok();
    });
    let uncaught = fault.clone();
    device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
        eprintln!("error: the GPU reported an error outside any check: {e}");
        uncaught.lock().map(|mut f| f.get_or_insert(e.to_string()).clone()).ok();
    }));
    fault
}

pub(crate) fn entry(binding: u32, buffer: &wgpu::Buffer) -> wgpu::BindGroupEntry<'_> {
    wgpu::BindGroupEntry { binding, resource: buffer.as_entire_binding() }
}

/// (inputs, outputs) of the predictor the shader runs: (q_m, q̇_m, τ) → (q, q̇)
/// (its `MAX_IN`, `MAX_OUT`).
pub const PREDICTOR_SHAPE: (usize, usize) = (9, 6);
/// (inputs, outputs) of the classifier: z → 4 scores (its `CLS_IN`, `CLS_OUT`).
pub const CLASSIFIER_SHAPE: (usize, usize) = (6, 4);

/// The GPU path's fixed net shapes ([`PREDICTOR_SHAPE`], [`CLASSIFIER_SHAPE`]).
pub fn check_shapes(tables: &Tables32) -> Result<(), GpuError> {
    for m in tables.predictors.iter().map(|p| &p.mlp) {
        if (m.inputs, m.outputs) != PREDICTOR_SHAPE {
            return Err(GpuError::Shape(format!("a predictor with {} inputs and {} outputs", m.inputs, m.outputs)));
        }
    }
    for m in &tables.classifiers {
        if (m.inputs, m.outputs) != CLASSIFIER_SHAPE {
            return Err(GpuError::Shape(format!("a classifier with {} inputs and {} outputs", m.inputs, m.outputs)));
        }
    }
    Ok(())
}

/// The predictor's words, then the classifier's (zeros when there is none).
fn weights(tables: &Tables32, key: NetKey) -> Vec<f32> {
    let mut words = tables.predictors[key.0 as usize].mlp.words();
    match key.1 {
        // A placeholder net with CLS_HIDDEN = 1, never read.
        None => {
            let (i, o) = CLASSIFIER_SHAPE;
            words.extend(std::iter::repeat_n(0.0, i + 1 + o + o + 2 * i + 2 * o))
        }
        Some(c) => words.extend(tables.classifiers[c as usize].words()),
    }
    words
}
