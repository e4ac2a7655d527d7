//! Throughput of the simulation loop, in instance-steps per second: one
//! instance advanced one 0.01 s control step (10 RK4 substeps, MLP inference
//! and the detector included).

use std::time::Instant;

use crate::Real;
use crate::controller::Gains;
use crate::detector::DetectorParams;
use crate::faults::{FaultKind, FaultParams, first_step_at};
use crate::mlp::PredictorWeights;
use crate::model::PlantParams;
use crate::runner::Engine;
use crate::sim::{Context, Generator, Instance, NO_CLASSIFIER};
use crate::study::{BUILTIN_ABSOLUTE, CONTROL_PERIOD};
use crate::trajectory::{Reference, Sphere};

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
    let reference = Reference::build(&Sphere::default(), plant.a1, plant.a2, CONTROL_PERIOD, steps as usize)
        .expect("the paper's path lies in the workspace");
    let horizon = steps as Real * CONTROL_PERIOD;
    let instances = (0..n as u32)
        .map(|index| {
            let onset = horizon * (0.3 + 0.4 * (index as Real / n.max(1) as Real));
            Instance {
                plant,
                gains: Gains::default(),
                fault: FaultParams {
                    kind: FaultKind::Bias as u32,
                    joint_mask: 0b011,
                    onset_step: first_step_at(onset, CONTROL_PERIOD),
                    _pad: 0,
                    magnitude: 0.01_f64.to_radians(),
                    onset,
                },
                detector: DetectorParams {
                    rule: 0,
                    h: 3,
                    arm_step: 50,
                    _pad: 0,
                    lambda: 5.0,
                    cusum_drift: 1.0,
                    cusum_threshold: 20.0,
                    sigma_r: predictor.sigma_r,
                },
                noise_sigma: [1e-5; 3],
                index,
                cell: 0,
                replicate: index,
                trajectory: 0,
                predictor: 0,
                classifier: NO_CLASSIFIER,
                generator: Generator::SeriesParallel as u32,
                window: 1,
                start_at_rest: 0,
                _pad: 0,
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
