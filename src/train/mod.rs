//! Training the residual generator and the fault classifier on simulated
//! runs (docs/MODEL.md §6, §7): fault-free runs on four spherical paths, validated
//! on a fifth; the classifier on labelled faulty runs.

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::engine::reference as sim;
use crate::model::CONTROL_PERIOD;
use crate::model::controller::{Gains, SwitchRule};
use crate::model::detector::DetectorParams;
use crate::model::faults::{FaultKind, FaultParams, first_step_at};
use crate::model::instance::{Context, Generator, Instance};
use crate::model::mlp::{self, ClassifierWeights, Loss, Mlp, PredictorWeights, Target, TrainSettings};
use crate::model::plant::PlantParams;
use crate::model::trajectory::{Reference, Sphere};

/// `studies/training.toml`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingFile {
    pub training: TrainingSection,
    /// The arm the nets learn (the paper's where absent, and then not
    /// written into the weights' record, so old files read the same).
    #[serde(default, skip_serializing_if = "TrainingArm::is_paper")]
    pub plant: TrainingArm,
    pub classifier: ClassifierSection,
    /// Five or more paths: those with `validation = true` validate, the rest train.
    pub trajectory: Vec<TrainingPath>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSection {
    pub seed: u64,
    pub episode: Real,
    pub substeps: u32,
    pub hidden: usize,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: Real,
    /// Residual spread is measured from this time on (the detector's t_arm), s.
    pub t_arm: Real,
    /// t_s the nets learn the one-step map at, s (0.01 where absent).
    #[serde(default = "paper_period", skip_serializing_if = "is_paper_period")]
    pub control_period: Real,
}

fn paper_period() -> Real {
    CONTROL_PERIOD
}

fn is_paper_period(ts: &Real) -> bool {
    *ts == CONTROL_PERIOD
}

/// `[plant]` of a training file: the arm's fixed numbers (MODEL.md §1.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainingArm {
    pub link_lengths: [Real; 2],
    pub com_distances: [Real; 2],
    pub masses: [Real; 3],
    pub inertias: [Real; 3],
    pub gravity: Real,
}

impl Default for TrainingArm {
    fn default() -> Self {
        let p = PlantParams::default();
        TrainingArm {
            link_lengths: [p.a1, p.a2],
            com_distances: [p.lc1, p.lc2],
            masses: [p.m1, p.m2, p.m3],
            inertias: [p.i1, p.i2, p.i3],
            gravity: p.gravity,
        }
    }
}

impl TrainingArm {
    fn is_paper(&self) -> bool {
        *self == TrainingArm::default()
    }

    pub fn plant(&self) -> PlantParams {
        let ([a1, a2], [lc1, lc2]) = (self.link_lengths, self.com_distances);
        let ([m1, m2, m3], [i1, i2, i3]) = (self.masses, self.inertias);
        PlantParams { a1, a2, lc1, lc2, m1, m2, m3, i1, i2, i3, gravity: self.gravity, ..PlantParams::default() }
    }
}

/// The arm and control period a predictor was trained for, from its
/// weights' training record; None where the record is not a training file
/// (a net made elsewhere).
pub fn trained_for(w: &PredictorWeights) -> Option<(PlantParams, Real)> {
    let file: TrainingFile = serde_json::from_value(w.training.clone()).ok()?;
    Some((file.plant.plant(), file.training.control_period))
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifierSection {
    pub hidden: usize,
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: Real,
    pub onset: Real,
    /// Magnitudes per fault kind: every kind × joint × magnitude is one run.
    pub bias: Vec<Real>,
    pub drift: Vec<Real>,
    pub stuck: Vec<Real>,
    pub noise: Vec<Real>,
    pub loss_of_effectiveness: Vec<Real>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingPath {
    #[serde(default)]
    pub validation: bool,
    pub sphere: Sphere,
}

/// What `train` produced.
pub struct Trained {
    pub absolute: PredictorWeights,
    pub increment: PredictorWeights,
    pub classifier: ClassifierWeights,
}

/// A placeholder predictor for runs whose residual is not used.
fn untrained_predictor() -> PredictorWeights {
    PredictorWeights {
        format: mlp::WEIGHTS_FORMAT.into(),
        version: mlp::WEIGHTS_VERSION,
        target: Target::Increment,
        net: Mlp::new(9, 1, 6, 0),
        sigma_r: [1.0; 6],
        train_rmse: [0.0; 6],
        validation_rmse: [0.0; 6],
        training: serde_json::Value::Null,
    }
}

/// One closed-loop run of the paper's controller (K1, never switching),
/// returning every step's record.
fn closed_loop_run(
    reference: &Reference,
    file: &TrainingFile,
    predictor: &PredictorWeights,
    fault: FaultParams,
    index: u32,
    generator: Generator,
    window: u32,
) -> Vec<sim::StepRecord> {
    let (cfg, arm) = (&file.training, file.plant.plant());
    let ctx = Context {
        seed: cfg.seed,
        ts: cfg.control_period,
        steps: reference.rows.len() as u32,
        substeps: cfg.substeps,
        references: vec![reference.clone()],
        predictors: vec![predictor.clone()],
        classifiers: vec![],
        evaluate: None,
    };
    let inst = Instance {
        plant: arm,
        gains: Gains { switching: SwitchRule::Never, m3_nominal: arm.m3, g_nominal: arm.gravity, ..Gains::default() },
        fault,
        // Never armed: the runs feed training, not detection.
        detector: DetectorParams {
            h: u32::MAX,
            arm_step: u32::MAX,
            lambda: 1.0,
            cusum_drift: 0.0,
            cusum_threshold: 1.0,
            sigma_r: predictor.sigma_r,
            ..DetectorParams::default()
        },
        index,
        rng_key: index,
        generator,
        window,
        ..Instance::default()
    };
    let mut rows = Vec::with_capacity(reference.rows.len());
    sim::simulate(&inst, &ctx, Some(&mut |r: &sim::StepRecord| rows.push(*r)));
    rows
}

fn no_fault(onset: Real, ts: Real) -> FaultParams {
    FaultParams::none(onset, first_step_at(onset, ts))
}

fn measured(r: &sim::StepRecord) -> [Real; 6] {
    [r.qm.x, r.qm.y, r.qm.z, r.qdm.x, r.qdm.y, r.qdm.z]
}

/// (input, target) pairs of one run for a predictor of `target` kind.
fn predictor_samples(run: &[sim::StepRecord], target: Target) -> (Vec<Vec<Real>>, Vec<Vec<Real>>) {
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for w in run.windows(2) {
        let (now, next) = (&w[0], &w[1]);
        let m = measured(now);
        let mn = measured(next);
        xs.push(vec![m[0], m[1], m[2], m[3], m[4], m[5], now.tau.x, now.tau.y, now.tau.z]);
        ys.push(match target {
            Target::Absolute => mn.to_vec(),
            Target::Increment => (0..6).map(|c| mn[c] - m[c]).collect(),
        });
    }
    (xs, ys)
}

/// Per-channel RMS of measured (q, q̇)_{k+1} − predicted, over steps from `from`.
fn prediction_rmse(w: &PredictorWeights, runs: &[Vec<sim::StepRecord>], from: usize) -> [Real; 6] {
    let mut sq = [0.0; 6];
    let mut n = 0usize;
    for run in runs {
        for (k, pair) in run.windows(2).enumerate() {
            if k + 1 < from {
                continue;
            }
            let m = measured(&pair[0]);
            let pred = w.predict(&m, &[pair[0].tau.x, pair[0].tau.y, pair[0].tau.z]);
            let mn = measured(&pair[1]);
            for c in 0..6 {
                sq[c] += (mn[c] - pred[c]).powi(2);
            }
            n += 1;
        }
    }
    sq.map(|s| (s / n as Real).sqrt())
}

fn train_predictor(
    file: &TrainingFile,
    train_runs: &[Vec<sim::StepRecord>],
    val_runs: &[Vec<sim::StepRecord>],
    target: Target,
) -> PredictorWeights {
    let cfg = &file.training;
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for run in train_runs {
        let (x, y) = predictor_samples(run, target);
        xs.extend(x);
        ys.extend(y);
    }
    let settings = TrainSettings {
        hidden: cfg.hidden,
        epochs: cfg.epochs,
        batch: cfg.batch,
        learning_rate: cfg.learning_rate,
        seed: cfg.seed,
    };
    let net = mlp::train(&xs, &ys, 6, Loss::MeanSquared, &settings);
    let mut w = PredictorWeights {
        format: mlp::WEIGHTS_FORMAT.into(),
        version: mlp::WEIGHTS_VERSION,
        target,
        net,
        sigma_r: [1.0; 6],
        train_rmse: [0.0; 6],
        validation_rmse: [0.0; 6],
        training: serde_json::to_value(file).expect("training file serializes"),
    };
    let arm = first_step_at(cfg.t_arm, cfg.control_period) as usize;
    w.train_rmse = prediction_rmse(&w, train_runs, 1);
    w.validation_rmse = prediction_rmse(&w, val_runs, 1);
    // σ̂_r: RMS of the fault-free residual on the validation run while armed.
    w.sigma_r = prediction_rmse(&w, val_runs, arm).map(|s| s.max(1e-12));
    w
}

/// Labelled (r / σ̂_r, class) samples of faulty and fault-free runs.
fn classifier_samples(
    file: &TrainingFile,
    refs: &[&Reference],
    predictor: &PredictorWeights,
    first_index: u32,
) -> (Vec<Vec<Real>>, Vec<Vec<Real>>) {
    let c = &file.classifier;
    let cfg = &file.training;
    let onset_step = first_step_at(c.onset, cfg.control_period);
    let arm = first_step_at(cfg.t_arm, cfg.control_period);
    let mut faults = vec![no_fault(c.onset, cfg.control_period)];
    let kinds = [
        (FaultKind::Bias, &c.bias),
        (FaultKind::Drift, &c.drift),
        (FaultKind::Stuck, &c.stuck),
        (FaultKind::Noise, &c.noise),
        (FaultKind::LossOfEffectiveness, &c.loss_of_effectiveness),
    ];
    for (kind, mags) in kinds {
        for j in 0..3 {
            for &m in mags {
                faults.push(FaultParams {
                    kind,
                    joint_mask: 1 << j,
                    magnitude: m,
                    ..no_fault(c.onset, cfg.control_period)
                });
            }
        }
    }
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    let mut index = first_index;
    for r in refs {
        for f in &faults {
            let run = closed_loop_run(r, file, predictor, *f, index, Generator::SeriesParallel, 1);
            index += 1;
            let label = if f.kind == FaultKind::None { 0.0 } else { (f.joint_mask.trailing_zeros() + 1) as Real };
            for rec in run.iter().filter(|rec| rec.k >= arm) {
                let Some(res) = rec.residual else { continue };
                xs.push((0..6).map(|ch| res[ch] / predictor.sigma_r[ch]).collect());
                ys.push(vec![if rec.k >= onset_step { label } else { 0.0 }]);
            }
        }
    }
    (xs, ys)
}

fn accuracy(w: &ClassifierWeights, xs: &[Vec<Real>], ys: &[Vec<Real>]) -> Real {
    let hits = xs.iter().zip(ys).filter(|(x, y)| w.classify(&std::array::from_fn(|i| x[i])) == y[0] as usize).count();
    hits as Real / xs.len() as Real
}

/// Trains the absolute and increment predictors and the classifier.
/// Deterministic: the same file gives the same weights, bit for bit.
pub fn train(file: &TrainingFile) -> anyhow::Result<Trained> {
    let cfg = &file.training;
    let ts = cfg.control_period;
    let steps = (cfg.episode / ts).round() as usize;
    let plant = file.plant.plant();
    let mut train_refs = Vec::new();
    let mut val_refs = Vec::new();
    for (i, t) in file.trajectory.iter().enumerate() {
        let r = Reference::build(&t.sphere.into(), plant.a1, plant.a2, ts, steps)
            .map_err(|e| anyhow::anyhow!("training field `trajectory[{i}]`: {e}"))?;
        if t.validation { val_refs.push(r) } else { train_refs.push(r) }
    }
    let placeholder = untrained_predictor();
    let onset = 0.5 * cfg.episode;
    let runs = |refs: &[Reference]| -> Vec<Vec<sim::StepRecord>> {
        refs.iter()
            .enumerate()
            .map(|(i, r)| {
                closed_loop_run(r, file, &placeholder, no_fault(onset, ts), i as u32, Generator::SeriesParallel, 1)
            })
            .collect()
    };
    let train_runs = runs(&train_refs);
    let val_runs = runs(&val_refs);
    let absolute = train_predictor(file, &train_runs, &val_runs, Target::Absolute);
    let increment = train_predictor(file, &train_runs, &val_runs, Target::Increment);

    let c = &file.classifier;
    let (xs, ys) = classifier_samples(file, &train_refs.iter().collect::<Vec<_>>(), &absolute, 1000);
    let (vx, vy) = classifier_samples(file, &val_refs.iter().collect::<Vec<_>>(), &absolute, 2000);
    let settings = TrainSettings {
        hidden: c.hidden,
        epochs: c.epochs,
        batch: c.batch,
        learning_rate: c.learning_rate,
        seed: cfg.seed.wrapping_add(1),
    };
    let net = mlp::train(&xs, &ys, 4, Loss::CrossEntropy, &settings);
    let mut classifier = ClassifierWeights {
        format: mlp::WEIGHTS_FORMAT.into(),
        version: mlp::WEIGHTS_VERSION,
        net,
        train_accuracy: 0.0,
        validation_accuracy: 0.0,
        training: serde_json::json!({ "predictor": "builtin:absolute", "file": file }),
    };
    classifier.train_accuracy = accuracy(&classifier, &xs, &ys);
    classifier.validation_accuracy = accuracy(&classifier, &vx, &vy);
    Ok(Trained { absolute, increment, classifier })
}

/// σ̂_r of `w` fed by `generator` with window W: the RMS, per channel, of the
/// fault-free residual over the armed part of the validation run recorded in
/// the weights file. For series-parallel this is the stored σ̂_r itself.
pub fn calibrate_sigma_r(w: &PredictorWeights, generator: Generator, window: u32) -> Result<[Real; 6], String> {
    let file: TrainingFile = serde_json::from_value(w.training.clone())
        .map_err(|e| format!("the weights file has no usable training record to calibrate σ̂_r from ({e})"))?;
    let cfg = &file.training;
    let ts = cfg.control_period;
    let steps = (cfg.episode / ts).round() as usize;
    let plant = file.plant.plant();
    let arm = first_step_at(cfg.t_arm, ts);
    let mut sq = [0.0; 6];
    let mut n = 0usize;
    for (i, t) in file.trajectory.iter().enumerate().filter(|(_, t)| t.validation) {
        let r = Reference::build(&t.sphere.into(), plant.a1, plant.a2, ts, steps).map_err(|e| e.to_string())?;
        let run = closed_loop_run(&r, &file, w, no_fault(0.5 * cfg.episode, ts), i as u32, generator, window);
        for rec in run.iter().filter(|rec| rec.k >= arm) {
            if let Some(res) = rec.residual {
                for c in 0..6 {
                    sq[c] += res[c] * res[c];
                }
                n += 1;
            }
        }
    }
    Ok(sq.map(|s| (s / n.max(1) as Real).sqrt().max(1e-12)))
}
