//! Throughput of the simulation loop, in instance-steps per second: one
//! instance advanced one 0.01 s control step (10 RK4 substeps, MLP inference
//! and the detector included).

use std::time::Instant;

use crate::Real;
use crate::engine::Engine;
use crate::model::CONTROL_PERIOD;
use crate::model::detector::DetectorParams;
use crate::model::faults::{FaultKind, FaultParams, first_step_at};
use crate::model::instance::{Context, Instance};
use crate::model::mlp::PredictorWeights;
use crate::model::plant::PlantParams;
use crate::model::trajectory::{Reference, Sphere};
use crate::study::BUILTIN_ABSOLUTE;

pub mod gpu;

/// One benchmark measurement.
#[derive(Clone, Debug)]
pub struct BenchResult {
    pub backend: &'static str,
    pub threads: usize,
    pub instances: usize,
    pub steps: u32,
    pub seconds: f64,
}

impl BenchResult {
    pub fn instance_steps_per_second(&self) -> f64 {
        self.instances as f64 * self.steps as f64 / self.seconds
    }
}

/// The paper's Case 3 with measurement noise, varied per instance in onset
/// so that no two instances are the same.
pub fn bench_instances(n: usize, steps: u32) -> (Vec<Instance>, Context) {
    let predictor: PredictorWeights = serde_json::from_str(BUILTIN_ABSOLUTE).expect("builtin weights parse");
    let plant = PlantParams::default();
    let reference = Reference::build(&Sphere::default().into(), plant.a1, plant.a2, CONTROL_PERIOD, steps as usize)
        .expect("the paper's path lies in the workspace");
    let horizon = steps as Real * CONTROL_PERIOD;
    let instances = (0..n as u32)
        .map(|index| {
            let onset = horizon * (0.3 + 0.4 * (index as Real / n.max(1) as Real));
            Instance {
                plant,
                fault: FaultParams {
                    kind: FaultKind::Bias,
                    joint_mask: 0b011,
                    onset_step: first_step_at(onset, CONTROL_PERIOD),
                    magnitude: 0.01_f64.to_radians(),
                    onset,
                },
                detector: DetectorParams { sigma_r: predictor.sigma_r, ..DetectorParams::default() },
                noise_sigma: [1e-5; 3],
                index,
                rng_key: index,
                replicate: index,
                ..Instance::default()
            }
        })
        .collect();
    let ctx = Context {
        seed: 1,
        ts: CONTROL_PERIOD,
        steps,
        substeps: 10,
        references: vec![reference],
        predictors: vec![predictor],
        classifiers: vec![],
        evaluate: None,
    };
    (instances, ctx)
}

/// Times one CPU engine on `threads` threads (0: all cores).
pub fn bench_cpu(engine: Engine, n: usize, steps: u32, threads: usize) -> anyhow::Result<BenchResult> {
    let (instances, ctx) = bench_instances(n, steps);
    let pool = crate::runner::thread_pool(threads)?;
    let threads = pool.current_num_threads();
    let start = Instant::now();
    let outcomes = pool.install(|| engine.run(&instances, &ctx, &|_| {}));
    let seconds = start.elapsed().as_secs_f64();
    assert_eq!(outcomes.len(), n);
    Ok(BenchResult { backend: engine.name(), threads, instances: n, steps, seconds })
}

/// Floating-point operations of one instance-step of the f32 engine, counted
/// from its code (sin/cos 25, tanh 20, ln 25 each; docs/PERFORMANCE.md):
/// RK4 3620, two error evaluations 240, the 9-15-6 MLP 780, three noise
/// samples 180, detector, controller and measurement 95.
pub const FLOPS_PER_INSTANCE_STEP: f64 = 4915.0;

/// GFLOP/s of a plain multiply-add loop on `threads` threads: many
/// independent FMA chains in vector registers, with the widest instructions
/// this CPU has (AVX-512, else AVX2 + FMA, else what the compiler makes of
/// the portable loop), the best it does with the engine's own instruction
/// set. Counts 2 flops per fused multiply-add. Returns the rate and the
/// instruction set it ran.
pub fn fma_peak_gflops(threads: usize) -> anyhow::Result<(f64, &'static str)> {
    use rayon::prelude::*;
    const ITERS: usize = 20_000_000;
    let pool = crate::runner::thread_pool(threads)?;
    let n = pool.current_num_threads();
    let start = Instant::now();
    let runs: Vec<FmaRun> = pool.install(|| (0..n).into_par_iter().map(|i| fma_loop(i as f32, ITERS)).collect());
    let seconds = start.elapsed().as_secs_f64();
    assert!(runs.iter().all(|r| r.sink.is_finite()));
    let lanes: usize = runs.iter().map(|r| r.lanes).sum();
    Ok(((lanes * ITERS * 2) as f64 / seconds / 1e9, runs[0].isa))
}

/// One thread's FMA loop: its result (kept, so the loop is not optimised
/// away), the f32 multiply-adds per iteration and the instruction set.
struct FmaRun {
    sink: f32,
    lanes: usize,
    isa: &'static str,
}

fn fma_loop(seed: f32, iters: usize) -> FmaRun {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX-512F and FMA, checked just above.
            let sink = unsafe { fma_loop_avx512(seed, iters) };
            return FmaRun { sink, lanes: 12 * 16, isa: "avx512" };
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            let sink = unsafe { fma_loop_avx2(seed, iters) };
            return FmaRun { sink, lanes: 12 * 8, isa: "avx2+fma" };
        }
    }
    FmaRun { sink: fma_loop_generic(seed, iters), lanes: 16 * 12, isa: "portable" }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn fma_loop_avx512(seed: f32, iters: usize) -> f32 {
    use std::arch::x86_64::*;
    // 12 independent chains in registers hide the FMA latency.
    let mut acc = [_mm512_set1_ps(seed); 12];
    for (i, a) in acc.iter_mut().enumerate() {
        *a = _mm512_add_ps(*a, _mm512_set1_ps(i as f32 * 1e-3));
    }
    let m = _mm512_set1_ps(std::hint::black_box(0.999_999));
    let b = _mm512_set1_ps(std::hint::black_box(1e-7));
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = _mm512_fmadd_ps(*a, m, b);
        }
    }
    let mut sum = 0.0;
    for a in acc {
        sum += _mm512_reduce_add_ps(a);
    }
    sum
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_loop_avx2(seed: f32, iters: usize) -> f32 {
    use std::arch::x86_64::*;
    // 12 independent chains: with the two constants, 14 of the 16 ymm registers.
    let mut acc = [_mm256_set1_ps(seed); 12];
    for (i, a) in acc.iter_mut().enumerate() {
        *a = _mm256_add_ps(*a, _mm256_set1_ps(i as f32 * 1e-3));
    }
    let m = _mm256_set1_ps(std::hint::black_box(0.999_999));
    let b = _mm256_set1_ps(std::hint::black_box(1e-7));
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, m, b);
        }
    }
    let mut lanes = [0.0f32; 8];
    let mut sum = 0.0;
    for a in acc {
        // SAFETY: `lanes` holds the 8 floats the store writes.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), a) };
        sum += lanes.iter().sum::<f32>();
    }
    sum
}

/// The portable fallback: 16-lane chains the compiler may vectorize.
fn fma_loop_generic(seed: f32, iters: usize) -> f32 {
    let mut acc = [seed; 16 * 12];
    for _ in 0..iters {
        for x in acc.iter_mut() {
            *x = x.mul_add(0.999_999, 1e-7);
        }
    }
    acc.iter().sum()
}
