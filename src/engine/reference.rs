//! The f64 reference engine: one instance at a time, end to end, through
//! the model's own types (plant, sensor, residual generator, detector and
//! controller), stage by stage in the order of docs/MODEL.md §8; the f32
//! lanes engine and the shader have the same stages (docs/ARCHITECTURE.md).
//! It is the accuracy oracle the other two are held to.

use crate::Real;
use crate::model::controller::Tdc;
use crate::model::detector::{Alarm, Detector, Rule};
use crate::model::evaluate::Evaluator;
use crate::model::faults::{FaultKind, Sensor};
use crate::model::instance::{
    Accumulated, Consistency, Context, DIVERGENCE_LIMIT, Generator, Instance, Outcome, Window, finish,
};
use crate::model::mlp::{ClassifierWeights, PredictorWeights};
use crate::model::plant::{JointState, Vec3};
use crate::model::rng;
use crate::model::stages;
use crate::model::trajectory::{JointRef, Reference, forward_kinematics};

/// What an observer sees of one step (for traces and training data).
#[derive(Clone, Copy, Debug)]
pub struct StepRecord {
    pub k: u32,
    pub t: Real,
    pub reference: JointRef,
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

/// Joint errors |q_ref − q| per joint and the task-space distance
/// ‖FK(q_ref) − FK(q)‖, both on the instance's own links (a drawn arm's
/// reference is solved on the nominal links: docs/MODEL.md §10.3).
fn errors(a1: Real, a2: Real, q_ref: &Vec3, q: &Vec3) -> [Real; 4] {
    let d = q_ref - q;
    let (xyz_ref, xyz) = (forward_kinematics(a1, a2, q_ref), forward_kinematics(a1, a2, q));
    [d.x.abs(), d.y.abs(), d.z.abs(), (xyz_ref - xyz).norm()]
}

/// One instance in flight: the model's objects and the outcome accumulators.
struct Run<'a> {
    inst: &'a Instance,
    seed: u64,
    ts: Real,
    substeps: u32,
    predictor: &'a PredictorWeights,
    classifier: Option<&'a ClassifierWeights>,
    truth: JointState,
    sensor: Sensor,
    tdc: Tdc,
    detector: Detector,
    /// Every evaluated setting's rule memory (`[evaluate]`).
    evaluator: Option<Evaluator<Real>>,
    /// The prediction for this step, made at the step before.
    prediction: Option<[Real; 6]>,
    /// z of the last armed fault-free step (for the lag-1 sum).
    z_prev: [Real; 6],
    tau_prev: Option<Vec3>,
    /// The exposure counts armed steps before this one (the fault's onset).
    fault_free_end: u32,
    acc: Accumulated,
}

impl<'a> Run<'a> {
    fn new(inst: &'a Instance, ctx: &'a Context, reference: &Reference) -> Run<'a> {
        let r0 = &reference.rows[0];
        let fault = inst.fault;
        Run {
            inst,
            seed: ctx.seed,
            ts: ctx.ts,
            substeps: ctx.substeps,
            predictor: &ctx.predictors[inst.predictor as usize],
            classifier: inst.classifier.map(|c| &ctx.classifiers[c as usize]),
            truth: JointState { q: r0.q, qd: if inst.start_at_rest { Vec3::zeros() } else { r0.qd } },
            sensor: Sensor::new(ctx.seed, inst.rng_key, inst.noise_sigma, inst.resolution, fault, ctx.ts),
            tdc: Tdc::new(inst.gains, ctx.ts),
            detector: Detector::new(inst.detector),
            evaluator: ctx.evaluate.as_ref().map(|g| Evaluator::new(g, inst.detector.rule, inst.detector.cusum_drift)),
            prediction: None,
            z_prev: [0.0; 6],
            tau_prev: None,
            fault_free_end: if fault.kind == FaultKind::None { ctx.steps } else { fault.onset_step },
            acc: Accumulated {
                alarm: None,
                switch_step: None,
                diverged_step: None,
                pre: Window::default(),
                post: Window::default(),
                meas_post: Window::default(),
                tau_sq: [0.0; 3],
                tau_peak: [0.0; 3],
                tau_tv: [0.0; 3],
                exposure_steps: 0,
                evaluated: Vec::new(),
                consistency: Consistency::default(),
            },
        }
    }

    /// Stage 1, errors: the divergence check on the true state at t_k, then
    /// the true-error windows. False once the instance has stopped.
    fn errors_stage(&mut self, k: u32, rf: &JointRef) -> bool {
        let (plant, k_f) = (&self.inst.plant, self.inst.fault.onset_step);
        let err = errors(plant.a1, plant.a2, &rf.q, &self.truth.q);
        if !self.truth.is_finite() || (0..3).any(|j| !(err[j] <= DIVERGENCE_LIMIT[j])) {
            self.acc.diverged_step = Some(k);
            return false;
        }
        if k >= self.inst.detector.arm_step && k < k_f {
            self.acc.pre.add(&err);
        } else if k >= k_f {
            self.acc.post.add(&err);
        }
        true
    }

    /// Stage 2, measure: q_m,k with noise and the sensor fault, and the
    /// backward-difference velocity.
    fn measure(&mut self, k: u32) -> (Vec3, Vec3) {
        self.sensor.measure(k, &self.truth.q, &self.truth.qd)
    }

    /// Stage 3, decide: the residual r_k and the decision rule, then the
    /// fault-free exposure. Returns the residual and an alarm fired now.
    fn decide(&mut self, k: u32, measured: &[Real; 6]) -> (Option<[Real; 6]>, Option<Alarm>) {
        let mut residual: Option<[Real; 6]> = self.prediction.map(|p| std::array::from_fn(|c| measured[c] - p[c]));
        let sigma = self.inst.detector.sigma_r;
        let z: Option<[Real; 6]> = if self.inst.generator == Generator::Iid {
            // The null model: z i.i.d. N(0, 1), from k = 1 like any residual.
            let (seed, key) = (self.seed, self.inst.rng_key);
            let z: Option<[Real; 6]> =
                residual.map(|_| std::array::from_fn(|c| rng::normal(seed, key, k, rng::IID_RESIDUAL + c as u32)));
            residual = z.map(|z| std::array::from_fn(|c| z[c] * sigma[c]));
            z
        } else {
            residual.map(|r| self.inst.detector.normalise(&r))
        };
        let alarm = z.and_then(|z| self.detector.update_z(k, &z, self.classifier));
        let armed = k >= self.inst.detector.arm_step && k >= 1;
        if let (Some(z), true) = (z, armed && k < self.fault_free_end) {
            let acc = &mut self.acc.consistency;
            for c in 0..6 {
                acc.sum[c] += z[c];
                acc.sq[c] += z[c] * z[c];
                if acc.n > 0 {
                    acc.lag[c] += z[c] * self.z_prev[c];
                }
            }
            self.z_prev = z;
            acc.n += 1;
        }
        if let (Some(ev), Some(z), true) = (self.evaluator.as_mut(), z, armed)
            && !ev.done()
        {
            let class = match (self.inst.detector.rule, self.classifier) {
                (Rule::Classifier, Some(c)) => c.classify(&z),
                _ => 0,
            };
            ev.feed(k, &z, class);
        }
        if armed && k < self.fault_free_end && self.detector.alarm.is_none_or(|a| a.step == k) {
            self.acc.exposure_steps += 1;
        }
        self.acc.alarm = self.detector.alarm;
        (residual, alarm)
    }

    /// Stage 4, switch: whether the rule switches to K2 now (the TDC latches it).
    fn switch_gain(&mut self, k: u32, alarm: Option<Alarm>, e_meas: &Vec3) -> bool {
        let gains = &self.inst.gains;
        let tracking = stages::switch::tracking(&[e_meas.x, e_meas.y, e_meas.z], gains.alpha);
        let switch_now = gains.switching.fires(alarm.is_some(), tracking, gains.oracle_step.is_some_and(|ko| k >= ko));
        if switch_now && self.acc.switch_step.is_none() {
            self.acc.switch_step = Some(k);
        }
        switch_now
    }

    /// Stage 5, control: τ_k of the switched TDC, with the torque and
    /// measured-error accumulators.
    fn control(&mut self, k: u32, rf: &JointRef, qm: &Vec3, qdm: &Vec3, switch_now: bool) -> Vec3 {
        let tau = self.tdc.step(qm, qdm, &rf.q, &rf.qd, &rf.qdd, switch_now).tau;
        let acc = &mut self.acc;
        for j in 0..3 {
            acc.tau_sq[j] += tau[j] * tau[j];
            acc.tau_peak[j] = acc.tau_peak[j].max(tau[j].abs());
            if let Some(p) = self.tau_prev {
                acc.tau_tv[j] += (tau[j] - p[j]).abs();
            }
        }
        self.tau_prev = Some(tau);
        if k >= self.inst.fault.onset_step {
            let plant = &self.inst.plant;
            acc.meas_post.add(&errors(plant.a1, plant.a2, &rf.q, qm));
        }
        tau
    }

    /// Stage 6, predict: the residual generator's (q, q̇) for k + 1.
    fn predict(&mut self, k: u32, measured: &[Real; 6], tau: &Vec3) -> [Real; 6] {
        let window = self.inst.window.max(1);
        let state_in = match (self.inst.generator, self.prediction) {
            (Generator::Parallel, Some(p)) if !k.is_multiple_of(window) => p,
            _ => *measured,
        };
        let pred = self.predictor.predict(&state_in, &[tau.x, tau.y, tau.z]);
        self.prediction = Some(pred);
        pred
    }

    /// Stage 7, integrate: the actuator fault, then RK4 over [t_k, t_k+1]
    /// with the torque held.
    fn integrate(&mut self, k: u32, tau: &Vec3) {
        let applied = self.inst.fault.applied_torque(tau, k);
        self.inst.plant.integrate(&mut self.truth, &applied, k as Real * self.ts, self.ts, self.substeps);
    }
}

/// Runs one instance over the whole episode. `observe`, when given, sees
/// every step that ran.
pub fn simulate(inst: &Instance, ctx: &Context, mut observe: Option<&mut dyn FnMut(&StepRecord)>) -> Outcome {
    let reference = &ctx.references[inst.trajectory as usize];
    let mut run = Run::new(inst, ctx, reference);
    for k in 0..ctx.steps {
        let rf = &reference.rows[k as usize];
        if !run.errors_stage(k, rf) {
            break;
        }
        let (qm, qdm) = run.measure(k);
        let measured = [qm.x, qm.y, qm.z, qdm.x, qdm.y, qdm.z];
        let (residual, alarm) = run.decide(k, &measured);
        let switch_now = run.switch_gain(k, alarm, &(rf.q - qm));
        let tau = run.control(k, rf, &qm, &qdm, switch_now);
        let prediction = run.predict(k, &measured, &tau);
        if let Some(obs) = observe.as_mut() {
            obs(&StepRecord {
                k,
                t: k as Real * ctx.ts,
                reference: *rf,
                truth: run.truth,
                qm,
                qdm,
                tau,
                residual,
                prediction,
                switched: run.tdc.switched,
                alarm,
                detector_state: run.detector.state(),
            });
        }
        run.integrate(k, &tau);
    }
    if let Some(ev) = run.evaluator {
        run.acc.evaluated = ev.alarms;
    }
    finish(inst, ctx.steps, ctx.ts, run.acc)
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
