//! The GPU benchmarks: a smoke test, the rate at one size after a warm-up
//! that ramps the clocks, and the occupancy sweep whose knee says how many
//! workgroups an SM holds at once. Every figure comes with what it measured
//! (timestamps or wall clock, and how many timestamp pairs were refused).

use std::time::Instant;

use super::{FLOPS_PER_INSTANCE_STEP, bench_instances};
use crate::engine::gpu::{
    DispatchConfig, Gpu, GpuError, RUNTIME_CHECKS, Timing, WORKGROUP, entry, shader_source, stamp_seconds,
};

/// A GPU measurement with its dispatch configuration and time split.
pub struct GpuBench {
    pub instances: usize,
    pub steps: u32,
    /// End to end: tables, upload, dispatches, readback, outcomes.
    pub seconds: f64,
    pub config: DispatchConfig,
    pub timing: Timing,
    pub warm_up: WarmUp,
}

impl GpuBench {
    pub fn instance_steps_per_second(&self) -> f64 {
        self.instances as f64 * self.steps as f64 / self.seconds
    }

    /// The shader alone, by the timestamp pairs that passed their checks
    /// (None without timestamp queries or where every pair was refused).
    pub fn kernel_instance_steps_per_second(&self) -> Option<f64> {
        let seconds = self.timing.compute_timestamps.filter(|&s| s > 0.0)?;
        Some(self.timing.timestamp_instance_steps / seconds)
    }
}

/// What ran before the timing: real dispatches of the benchmark's own
/// kind, long enough for an idle GPU's clocks to ramp (an H200 idles near
/// 345 MHz and runs near 1,980 MHz), and the pipeline compiled on the way.
#[derive(Clone, Debug, Default)]
pub struct WarmUp {
    pub seconds: f64,
    pub runs: usize,
    /// The driver's compile of the benchmark's pipeline, s.
    pub compile: f64,
}

/// About `seconds` of dispatches on `n` benchmark instances (at least one run).
pub fn warm_up(gpu: &Gpu, n: usize, seconds: f64) -> anyhow::Result<WarmUp> {
    let (instances, ctx) = bench_instances(n.clamp(64, 1 << 16), 50);
    let start = Instant::now();
    let mut w = WarmUp::default();
    while w.runs == 0 || start.elapsed().as_secs_f64() < seconds {
        w.compile += gpu.run(&instances, &ctx, &|_| {})?.timing.compile;
        w.runs += 1;
    }
    w.seconds = start.elapsed().as_secs_f64();
    Ok(w)
}

/// Times the GPU path on `n` benchmark instances × `steps`, after a warm-up
/// of about a second (so neither the compile nor the clock ramp is counted).
pub fn bench_gpu(gpu: &Gpu, n: usize, steps: u32) -> anyhow::Result<GpuBench> {
    let warm_up = warm_up(gpu, n, 1.0)?;
    let (instances, ctx) = bench_instances(n, steps);
    let start = Instant::now();
    let run = gpu.run(&instances, &ctx, &|_| {})?;
    let seconds = start.elapsed().as_secs_f64();
    assert_eq!(run.outcomes.len(), n);
    Ok(GpuBench { instances: n, steps, seconds, config: run.config, timing: run.timing, warm_up })
}

/// One size of the occupancy sweep: `per_unit` workgroups for each of the
/// adapter's compute units (SMs on NVIDIA).
#[derive(Clone, Debug)]
pub struct OccupancyPoint {
    pub per_unit: u32,
    pub instances: usize,
    /// Kernel time by timestamps where every pair passed, else wall clock.
    pub seconds: f64,
    pub by_timestamps: bool,
}

/// Workgroups per compute unit the sweep tries.
pub const OCCUPANCY_STEPS: [u32; 5] = [1, 2, 4, 8, 16];

/// Kernel time at 1, 2, 4, 8 and 16 workgroups per compute unit × `steps`.
pub fn bench_occupancy(gpu: &Gpu, units: u32, steps: u32) -> anyhow::Result<Vec<OccupancyPoint>> {
    let per_step = units as usize * gpu.workgroup as usize;
    warm_up(gpu, per_step * 16, 1.0)?;
    let mut points = Vec::new();
    for per_unit in OCCUPANCY_STEPS {
        let n = per_step * per_unit as usize;
        let (instances, ctx) = bench_instances(n, steps);
        let t = gpu.run(&instances, &ctx, &|_| {})?.timing;
        let stamped = t.compute_timestamps.filter(|&s| s > 0.0 && t.timestamps_rejected == 0);
        points.push(OccupancyPoint {
            per_unit,
            instances: n,
            seconds: stamped.unwrap_or(t.compute),
            by_timestamps: stamped.is_some(),
        });
    }
    Ok(points)
}

/// How far a time may grow over the one-workgroup-per-unit time and still
/// count as flat (the device had room for the extra workgroups).
pub const KNEE_TOLERANCE: f64 = 1.25;

/// The largest workgroups per unit up to which the kernel time stays within
/// [`KNEE_TOLERANCE`] of the smallest size's: so many workgroups ran at
/// once on each unit. None with no points.
pub fn occupancy_knee(points: &[OccupancyPoint]) -> Option<u32> {
    let base = points.first()?.seconds;
    points.iter().take_while(|p| p.seconds <= KNEE_TOLERANCE * base).last().map(|p| p.per_unit)
}

/// Registers one SM of an NVIDIA GPU since Volta has for its invocations.
pub const REGISTERS_PER_SM: u32 = 65_536;

/// Opens the adapter and says which, in the line `gpu-check.sh` reads the
/// adapter's name and backend from.
fn open_named(adapter: Option<&str>) -> anyhow::Result<Gpu> {
    let g = Gpu::open(adapter)?;
    println!("gpu adapter: {} [{}], workgroup {}", g.adapter, g.adapter.driver, g.workgroup);
    Ok(g)
}

/// The adapter, the smoke run's figures and its verdict, in lines the GPU
/// check reads: 64 instances × 10 steps, outcomes finite.
pub fn smoke(adapter: Option<&str>) -> anyhow::Result<()> {
    let g = open_named(adapter)?;
    let (instances, ctx) = bench_instances(64, 10);
    let start = Instant::now();
    let run = g.run(&instances, &ctx, &|_| {})?;
    let wall = start.elapsed().as_secs_f64();
    // Ten steps of the paper's arm under a 0.01° bias cannot diverge.
    let finite =
        run.outcomes.len() == 64 && run.outcomes.iter().all(|o| !o.diverged && o.fault_free_exposure.is_finite());
    println!(
        "smoke     64 instances × 10 steps in {wall:.3} s (compile {:.3} s, {} dispatch(es)); outcomes {}",
        run.timing.compile,
        run.config.dispatches,
        if finite { "sound" } else { "NOT sound (diverged or not finite)" }
    );
    anyhow::ensure!(finite, "the smoke run's outcomes diverged or were not finite on {}", g.adapter);
    Ok(())
}

/// Prints the occupancy sweep and what its knee implies.
pub fn print_occupancy(adapter: Option<&str>, units: u32, steps: u32) -> anyhow::Result<()> {
    let g = open_named(adapter)?;
    let points = bench_occupancy(&g, units, steps)?;
    let base = points[0].seconds;
    for p in &points {
        println!(
            "occupancy {:>2} workgroup(s) per unit × {units} units: {:>8} instances × {steps} steps, kernel {:.4} s ({}), {:.2}× the first, {:.0} instance-steps/s",
            p.per_unit,
            p.instances,
            p.seconds,
            if p.by_timestamps { "timestamps" } else { "wall clock" },
            p.seconds / base,
            p.instances as f64 * steps as f64 / p.seconds
        );
    }
    let knee = occupancy_knee(&points).unwrap_or(1);
    let resident = knee * g.workgroup;
    println!(
        "occupancy knee at {knee} workgroup(s) per unit (time within {KNEE_TOLERANCE}× of the first): at least {resident} invocations ran at once per unit, so at most {} registers each where residency ends it ({REGISTERS_PER_SM} per NVIDIA SM; a throughput limit ends it sooner, and then the bound is loose)",
        REGISTERS_PER_SM / resident.max(1)
    );
    Ok(())
}

/// Times the GPU path and prints the adapter, the warm-up, the dispatch
/// configuration, the time split and the fraction of the adapter's FMA rate.
pub fn print_bench(adapter: Option<&str>, instances: usize, steps: u32) -> anyhow::Result<()> {
    let g = open_named(adapter)?;
    let r = bench_gpu(&g, instances, steps)?;
    let (c, t, w) = (&r.config, &r.timing, &r.warm_up);
    println!(
        "warm-up   {} run(s) in {:.2} s before timing; pipeline compile {:.3} s (not counted below)",
        w.runs, w.seconds, w.compile
    );
    println!(
        "gpu       {} instances × {} steps in {:.3} s: {:.0} instance-steps/s",
        r.instances,
        r.steps,
        r.seconds,
        r.instance_steps_per_second()
    );
    println!(
        "          workgroup {}, {} batch(es) of up to {} instances, {} dispatches of {}–{} steps; Philox {}",
        c.workgroup,
        c.batches,
        c.max_batch,
        c.dispatches,
        c.min_steps_per_dispatch,
        c.max_steps_per_dispatch,
        if c.int64_multiply { "in 64-bit multiplies (SHADER_INT64)" } else { "from 16-bit halves" }
    );
    let stamps = t.compute_timestamps.map_or("no timestamp queries".to_string(), |s| {
        format!("{s:.3} s by timestamps, {} of {} pairs refused", t.timestamps_rejected, c.dispatches)
    });
    println!(
        "          compile {:.3} s, upload {:.3} s, compute {:.3} s ({stamps}), readback {:.3} s",
        t.compile, t.upload, t.compute, t.readback
    );
    if let Some(kernel) = r.kernel_instance_steps_per_second() {
        println!(
            "kernel    {kernel:.0} instance-steps/s by timestamps (the shader alone), against {:.0} end to end",
            r.instance_steps_per_second()
        );
    }
    if g.int64 {
        // The fallback form on the same adapter, for the peer of the line above.
        let narrow = Gpu::open_with(adapter, false)?;
        let r32 = bench_gpu(&narrow, instances, steps)?;
        let kernel =
            r32.kernel_instance_steps_per_second().map_or("no timestamps".into(), |k| format!("{k:.0} by timestamps"));
        println!(
            "          Philox from 16-bit halves instead (the same bits), in the same run: {kernel}, {:.0} end to end",
            r32.instance_steps_per_second()
        );
    }
    match (spirv_size(false, g.int64), spirv_size(true, g.int64)) {
        (Ok((words, instructions)), Ok((_, checked))) => println!(
            "shader    {instructions} SPIR-V instructions ({words} words) as naga writes it for Vulkan ({checked} with wgpu's default runtime checks), before the driver prunes the branches a group's override constants turn off"
        ),
        (Err(e), _) | (_, Err(e)) => println!("shader    SPIR-V size unavailable: {e}"),
    }
    let gflops = r.instance_steps_per_second() * FLOPS_PER_INSTANCE_STEP / 1e9;
    let peak = g.fma_peak_gflops()?;
    println!(
        "          {:.1} GFLOP/s at {} flops per instance-step; an FMA loop on this adapter reaches {:.1} GFLOP/s: {:.1} %",
        gflops,
        FLOPS_PER_INSTANCE_STEP,
        peak,
        100.0 * gflops / peak
    );
    Ok(())
}

/// The simulation shader as naga writes it for Vulkan, for the paper's net
/// shape: (SPIR-V words, instructions), with the runtime checks wgpu adds
/// by default (`checked`) or with the shader's own [`RUNTIME_CHECKS`]
/// (what the driver gets), Philox in 64-bit multiplies or not
/// ([`shader_source`]), on a device with robustBufferAccess2 (whose
/// storage buffers wgpu leaves to the driver either way). The size the
/// shader's instruction diet is measured by, independent of the adapter.
/// naga substitutes the override constants but keeps the branches they turn
/// off (the driver prunes those), so the count is the same for every group
/// of features.
pub fn spirv_size(checked: bool, int64: bool) -> Result<(usize, usize), String> {
    let module = naga::front::wgsl::parse_str(&shader_source(int64)).map_err(|e| e.to_string())?;
    let info = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .map_err(|e| e.to_string())?;
    let mut constants = naga::back::PipelineConstants::default();
    constants.insert("WORKGROUP".into(), WORKGROUP as f64);
    for f in ["HAS_EVAL", "HAS_CUSUM", "HAS_CLASSIFIER", "HAS_DISTURBANCE"] {
        constants.insert(f.into(), 1.0);
    }
    let stage = naga::ShaderStage::Compute;
    let (module, info) =
        naga::back::pipeline_constants::process_overrides(&module, &info, Some((stage, "main")), &constants)
            .map_err(|e| e.to_string())?;
    let pipeline = naga::back::spv::PipelineOptions { shader_stage: stage, entry_point: "main".into() };
    use naga::proc::BoundsCheckPolicy::{Restrict, Unchecked};
    let checks = if checked { wgpu::ShaderRuntimeChecks::checked() } else { RUNTIME_CHECKS };
    // As wgpu's Vulkan backend sets them (pipelines here do not zero the
    // workgroup memory: the shader fills it before reading it).
    let options = naga::back::spv::Options {
        bounds_check_policies: naga::proc::BoundsCheckPolicies {
            index: if checks.bounds_checks { Restrict } else { Unchecked },
            ..Default::default()
        },
        force_loop_bounding: checks.force_loop_bounding,
        emit_int_div_checks: checks.int_div_checks,
        zero_initialize_workgroup_memory: naga::back::spv::ZeroInitializeWorkgroupMemoryMode::None,
        ..Default::default()
    };
    let words = naga::back::spv::write_vec(&module, &info, &options, Some(&pipeline)).map_err(|e| e.to_string())?;
    // After the 5-word header each instruction's first word holds its length in its high half.
    let (mut at, mut instructions) = (5, 0);
    while at < words.len() {
        at += ((words[at] >> 16) as usize).max(1);
        instructions += 1;
    }
    Ok((words.len(), instructions))
}

/// The FMA microbenchmark (`shaders/fma_peak.wgsl`).
const FMA_SHADER: &str = include_str!("../../shaders/fma_peak.wgsl");

/// The GPU's yardstick, kept with the benchmarks rather than the engine.
pub trait FmaPeak {
    fn fma_peak_gflops(&self) -> Result<f64, GpuError>;
}

impl FmaPeak for Gpu {
    /// GFLOP/s of a plain FMA loop on this adapter (2 flops per FMA): the
    /// yardstick for the simulation's flop rate. Grows the work until one
    /// dispatch takes at least 0.2 s.
    fn fma_peak_gflops(&self) -> Result<f64, GpuError> {
        let module = self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("fma_peak.wgsl"),
            source: wgpu::ShaderSource::Wgsl(FMA_SHADER.into()),
        });
        let pipeline = self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("fma_peak"),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        let max_groups = self.limits.max_compute_workgroups_per_dimension.min(16_384);
        let threads = max_groups as u64 * 256;
        let sink = self.buffer("sink", threads * 4, wgpu::BufferUsages::STORAGE);
        let settings = self.buffer("settings", 16, wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST);
        let bind = self.bind("fma_peak", &pipeline, &[entry(0, &settings), entry(1, &sink)]);
        let mut iterations = 16u32;
        loop {
            let words: [u32; 4] = [iterations, 0.999_999_9f32.to_bits(), 1e-7f32.to_bits(), 0];
            self.queue.write_buffer(&settings, 0, bytemuck::cast_slice(&words));
            let start = Instant::now();
            let stamps = self.dispatch(&pipeline, &bind, max_groups, "the FMA loop")?;
            let wall = start.elapsed().as_secs_f64();
            let period = self.queue.get_timestamp_period() as f64;
            let seconds = stamps.and_then(|pair| stamp_seconds(pair, period, wall)).unwrap_or(wall);
            if seconds >= 0.2 || iterations >= 1 << 24 {
                return Ok(threads as f64 * iterations as f64 * 64.0 / seconds / 1e9);
            }
            let grow = (0.25 / seconds.max(1e-6)).clamp(2.0, 64.0);
            iterations = (iterations as f64 * grow) as u32;
        }
    }
}
