//! One instance, end to end: plant, sensor, residual generator, detector and
//! controller advanced step by step, with the outcome accumulators of
//! MODEL.md §8. The order of work inside a step is the timing contract.

use bytemuck::{Pod, Zeroable};

use crate::Real;
use crate::controller::{Gains, SwitchRule, Tdc};
use crate::detector::{Alarm, Detector, DetectorParams};
use crate::faults::{FaultKind, FaultParams, Sensor};
use crate::mlp::{ClassifierWeights, PredictorWeights};
use crate::model::{JointState, PlantParams, Vec3};
use crate::trajectory::{Reference, forward_kinematics};

/// How the predictor is fed (MODEL.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u32)]
pub enum Generator {
    /// State inputs are the measurements at k (the paper's one-step predictor).
    SeriesParallel = 0,
    /// State inputs are the net's own previous prediction, re-anchored to the
    /// measurement at every step k with k mod W = 0.
    Parallel = 1,
}

/// True error beyond which an instance is declared diverged: rad on the
/// revolute joints, m on the prismatic one.
pub const DIVERGENCE_LIMIT: [Real; 3] = [1.0, 1.0, 1.0];

/// `classifier` value meaning the instance uses none.
pub const NO_CLASSIFIER: u32 = u32::MAX;

/// Everything that makes one simulated arm, flat and backend-neutral.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub struct Instance {
    pub plant: PlantParams,
    pub gains: Gains,
    pub fault: FaultParams,
    pub detector: DetectorParams,
    /// Measurement noise σ per joint, rad or m.
    pub noise_sigma: [Real; 3],
    /// Global index in the study: the random-number key.
    pub index: u32,
    /// Grid cell and replicate within it.
    pub cell: u32,
    pub replicate: u32,
    /// Indices into the [`Context`] tables.
    pub trajectory: u32,
    pub predictor: u32,
    pub classifier: u32,
    /// [`Generator`] as u32, and its re-anchoring window W (steps).
    pub generator: u32,
    pub window: u32,
    /// 1: start at rest on the path (q̇(0) = 0); 0: on the reference.
    pub start_at_rest: u32,
    pub _pad: u32,
}

/// Study-wide settings and the shared tables instances point into.
#[derive(Clone, Debug)]
pub struct Context {
    pub seed: u64,
    /// Control period t_s, s.
    pub ts: Real,
    /// Control steps per episode, K = T / t_s.
    pub steps: u32,
    pub substeps: u32,
    pub references: Vec<Reference>,
    pub predictors: Vec<PredictorWeights>,
    pub classifiers: Vec<ClassifierWeights>,
}

/// Per-joint (q1, q2, q3) and task-space (xyz) values of an error column.
pub type ErrCols = [Option<Real>; 4];

/// The per-instance outcome columns of MODEL.md §8.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub index: u32,
    pub cell: u32,
    pub replicate: u32,
    pub alarm_step: Option<u32>,
    pub alarm_time: Option<Real>,
    pub false_alarm: bool,
    pub detected: bool,
    pub detection_delay: Option<Real>,
    pub isolated_joint: Option<u32>,
    pub isolation_correct: Option<bool>,
    /// The step at which the controller switched to K2 (by any rule).
    pub switch_step: Option<u32>,
    pub rms_err_pre: ErrCols,
    pub rms_err_post: ErrCols,
    pub max_err_post: ErrCols,
    pub rms_meas_err_post: ErrCols,
    pub tau_rms: [Option<Real>; 3],
    pub tau_peak: [Option<Real>; 3],
    pub tau_tv: [Option<Real>; 3],
    pub diverged: bool,
    pub diverged_step: Option<u32>,
    /// Armed, fault-free time the detector watched, up to its first alarm, s.
    pub fault_free_exposure: Real,
}

/// What an observer sees of one step (for traces and training data).
#[derive(Clone, Copy, Debug)]
pub struct StepRecord {
    pub k: u32,
    pub t: Real,
    pub reference: crate::trajectory::JointRef,
    pub truth: JointState,
    pub qm: Vec3,
    pub qdm: Vec3,
    pub tau: Vec3,
    /// r_k, from k = 1.
    pub residual: Option<[Real; 6]>,
    /// The predictor's (q, q̇) for k + 1.
    pub prediction: [Real; 6],
    pub switched: bool,
    pub alarm: Option<Alarm>,
    /// The decision rule's per-channel state after this step ([`Detector::state`]).
    pub detector_state: [Real; 6],
}

/// Running sums of one error window.
#[derive(Clone, Copy, Default)]
pub(crate) struct Window {
    pub n: u32,
    pub sq: [Real; 4],
    pub max: [Real; 4],
}

impl Window {
    fn add(&mut self, e: &[Real; 4]) {
        self.n += 1;
        for i in 0..4 {
            self.sq[i] += e[i] * e[i];
            self.max[i] = self.max[i].max(e[i].abs());
        }
    }

    fn rms(&self) -> ErrCols {
        std::array::from_fn(|i| (self.n > 0).then(|| (self.sq[i] / self.n as Real).sqrt()))
    }

    fn peak(&self) -> ErrCols {
        std::array::from_fn(|i| (self.n > 0).then_some(self.max[i]))
    }
}

/// Joint errors |q_ref − q| per joint and the task-space distance.
fn errors(a1: Real, a2: Real, q_ref: &Vec3, xyz_ref: &Vec3, q: &Vec3) -> [Real; 4] {
    let d = q_ref - q;
    let xyz = forward_kinematics(a1, a2, q);
    [d.x.abs(), d.y.abs(), d.z.abs(), (xyz_ref - xyz).norm()]
}

/// Runs one instance over the whole episode. `observe`, when given, sees
/// every step that ran.
pub fn simulate(inst: &Instance, ctx: &Context, mut observe: Option<&mut dyn FnMut(&StepRecord)>) -> Outcome {
    let ts = ctx.ts;
    let reference = &ctx.references[inst.trajectory as usize];
    let predictor = &ctx.predictors[inst.predictor as usize];
    let classifier = (inst.classifier != NO_CLASSIFIER).then(|| &ctx.classifiers[inst.classifier as usize]);
    let plant = &inst.plant;
    let fault = inst.fault;
    let k_f = fault.onset_step;
    let k_arm = inst.detector.arm_step;
    let switching = SwitchRule::from_u32(inst.gains.switching);
    let generator =
        if inst.generator == Generator::Parallel as u32 { Generator::Parallel } else { Generator::SeriesParallel };
    let window = inst.window.max(1);

    let r0 = &reference.rows[0];
    let mut truth = JointState { q: r0.q, qd: if inst.start_at_rest != 0 { Vec3::zeros() } else { r0.qd } };
    let mut sensor = Sensor::new(ctx.seed, inst.index, inst.noise_sigma, fault, ts);
    let mut tdc = Tdc::new(inst.gains, ts);
    let mut detector = Detector::new(inst.detector);

    let (mut pre, mut post, mut meas_post) = (Window::default(), Window::default(), Window::default());
    let (mut tau_sq, mut tau_peak, mut tau_tv) = ([0.0; 3], [0.0 as Real; 3], [0.0; 3]);
    let mut tau_prev: Option<Vec3> = None;
    let mut prediction: Option<[Real; 6]> = None;
    let mut switch_step = None;
    let mut diverged_step = None;
    let mut exposure_steps = 0u32;
    let fault_free_end = if fault.kind() == FaultKind::None { ctx.steps } else { k_f };

    for k in 0..ctx.steps {
        let rf = &reference.rows[k as usize];
        let t = k as Real * ts;
        let err = errors(plant.a1, plant.a2, &rf.q, &rf.xyz, &truth.q);
        if !truth.is_finite() || (0..3).any(|j| !(err[j] <= DIVERGENCE_LIMIT[j])) {
            diverged_step = Some(k);
            break;
        }
        if k >= k_arm && k < k_f {
            pre.add(&err);
        } else if k >= k_f {
            post.add(&err);
        }

        let (qm, qdm) = sensor.measure(k, &truth.q, &truth.qd);
        if k >= k_f {
            meas_post.add(&errors(plant.a1, plant.a2, &rf.q, &rf.xyz, &qm));
        }
        let measured = [qm.x, qm.y, qm.z, qdm.x, qdm.y, qdm.z];
        let residual = prediction.map(|p| std::array::from_fn(|c| measured[c] - p[c]));
        let alarm = residual.and_then(|r| detector.update(k, &r, classifier));
        if k >= k_arm && k >= 1 && k < fault_free_end && detector.alarm.is_none_or(|a| a.step == k) {
            exposure_steps += 1;
        }

        let e_meas = rf.q - qm;
        let switch_now = match switching {
            SwitchRule::Detector => alarm.is_some(),
            SwitchRule::Tracking => tdc.tracking_alarm(&e_meas),
            SwitchRule::Either => alarm.is_some() || tdc.tracking_alarm(&e_meas),
            SwitchRule::Never => false,
        };
        if switch_now && switch_step.is_none() {
            switch_step = Some(k);
        }
        let out = tdc.step(&qm, &qdm, &rf.q, &rf.qd, &rf.qdd, switch_now);
        let tau = out.tau;
        for j in 0..3 {
            tau_sq[j] += tau[j] * tau[j];
            tau_peak[j] = tau_peak[j].max(tau[j].abs());
            if let Some(p) = tau_prev {
                tau_tv[j] += (tau[j] - p[j]).abs();
            }
        }
        tau_prev = Some(tau);

        let state_in = match (generator, prediction) {
            (Generator::Parallel, Some(p)) if k % window != 0 => p,
            _ => measured,
        };
        let pred = predictor.predict(&state_in, &[tau.x, tau.y, tau.z]);
        prediction = Some(pred);

        if let Some(obs) = observe.as_mut() {
            obs(&StepRecord {
                k,
                t,
                reference: *rf,
                truth,
                qm,
                qdm,
                tau,
                residual,
                prediction: pred,
                switched: tdc.switched,
                alarm,
                detector_state: detector.state(),
            });
        }

        let applied = fault.applied_torque(&tau, k);
        plant.integrate(&mut truth, &applied, t, ts, ctx.substeps);
    }

    let acc = Accumulated {
        alarm: detector.alarm,
        switch_step,
        diverged_step,
        pre,
        post,
        meas_post,
        tau_sq,
        tau_peak,
        tau_tv,
        exposure_steps,
    };
    finish(inst, ctx.steps, ts, &acc)
}

/// What a backend accumulated over one instance's episode.
pub(crate) struct Accumulated {
    pub alarm: Option<Alarm>,
    pub switch_step: Option<u32>,
    pub diverged_step: Option<u32>,
    pub pre: Window,
    pub post: Window,
    pub meas_post: Window,
    pub tau_sq: [Real; 3],
    pub tau_peak: [Real; 3],
    pub tau_tv: [Real; 3],
    pub exposure_steps: u32,
}

/// The outcome columns from the accumulators: one definition for every backend.
pub(crate) fn finish(inst: &Instance, steps: u32, ts: Real, acc: &Accumulated) -> Outcome {
    let fault = inst.fault;
    let k_f = fault.onset_step;
    let alarm = acc.alarm;
    let faulty = fault.kind() != FaultKind::None;
    let detected = faulty && alarm.is_some_and(|a| a.step >= k_f);
    let alarm_time = alarm.map(|a| a.step as Real * ts);
    let diverged_step = acc.diverged_step;
    let diverged = diverged_step.is_some();
    let pre_done = !diverged || diverged_step.is_some_and(|k| k >= k_f);
    let k_run = diverged_step.unwrap_or(steps).max(1) as Real;
    let (none3, none4) = ([None; 3], [None; 4]);
    Outcome {
        index: inst.index,
        cell: inst.cell,
        replicate: inst.replicate,
        alarm_step: alarm.map(|a| a.step),
        alarm_time,
        false_alarm: alarm.is_some_and(|a| !faulty || a.step < k_f),
        detected,
        detection_delay: if detected { alarm_time.map(|t| t - fault.onset) } else { None },
        isolated_joint: alarm.map(|a| a.joint),
        isolation_correct: if detected { alarm.map(|a| fault.hits(a.joint as usize - 1)) } else { None },
        switch_step: acc.switch_step,
        rms_err_pre: if pre_done { acc.pre.rms() } else { none4 },
        rms_err_post: if diverged { none4 } else { acc.post.rms() },
        max_err_post: if diverged { none4 } else { acc.post.peak() },
        rms_meas_err_post: if diverged { none4 } else { acc.meas_post.rms() },
        tau_rms: if diverged { none3 } else { std::array::from_fn(|j| Some((acc.tau_sq[j] / k_run).sqrt())) },
        tau_peak: if diverged { none3 } else { acc.tau_peak.map(Some) },
        tau_tv: if diverged { none3 } else { acc.tau_tv.map(Some) },
        diverged,
        diverged_step,
        fault_free_exposure: acc.exposure_steps as Real * ts,
    }
}

/// Runs instances in parallel on the current rayon pool; `progress` is
/// called with the number finished after each chunk.
pub fn run_batch(instances: &[Instance], ctx: &Context, progress: &(dyn Fn(usize) + Sync)) -> Vec<Outcome> {
    use rayon::prelude::*;
    const CHUNK: usize = 64;
    instances
        .par_chunks(CHUNK)
        .flat_map_iter(|chunk| {
            let out: Vec<Outcome> = chunk.iter().map(|i| simulate(i, ctx, None)).collect();
            progress(out.len());
            out
        })
        .collect()
}
