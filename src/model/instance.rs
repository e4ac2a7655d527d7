//! The backend-neutral description of one simulated arm ([`Instance`]), the
//! study-wide [`Context`] it points into, and its per-instance [`Outcome`]
//! (docs/MODEL.md §10), with the one function every engine uses to turn its
//! accumulators into outcome columns.

use crate::Real;
use crate::model::controller::Gains;
use crate::model::detector::{Alarm, DetectorParams};
use crate::model::evaluate::{EvalAlarm, EvalGrid};
use crate::model::faults::{FaultKind, FaultParams};
use crate::model::mlp::{ClassifierWeights, PredictorWeights};
use crate::model::plant::PlantParams;
use crate::model::trajectory::Reference;

/// How the predictor is fed (docs/MODEL.md §6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Generator {
    /// State inputs are the measurements at k (the paper's one-step predictor).
    #[default]
    SeriesParallel,
    /// State inputs are the net's own previous prediction, re-anchored to the
    /// measurement at every step k with k mod W = 0.
    Parallel,
    /// A null model for checking the statistics: the normalised residual
    /// z = r/σ̂_r is i.i.d. N(0, 1) per channel and step from the counter
    /// generator (channels `rng::IID_RESIDUAL` + c); plant and controller run.
    Iid,
}

/// True error beyond which an instance is declared diverged: rad on the
/// revolute joints, m on the prismatic one.
pub const DIVERGENCE_LIMIT: [Real; 3] = [1.0, 1.0, 1.0];

/// Everything that makes one simulated arm, flat and backend-neutral.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Instance {
    pub plant: PlantParams,
    pub gains: Gains,
    pub fault: FaultParams,
    pub detector: DetectorParams,
    /// Measurement noise σ per joint, rad or m.
    pub noise_sigma: [Real; 3],
    /// The encoder's count per joint (rad, rad, m); 0: a continuous reading.
    pub resolution: [Real; 3],
    /// Global index in the study.
    pub index: u32,
    /// The random-number key of every draw and noise sample: the replicate
    /// (common random numbers: replicate r meets the same plant, fault and
    /// noise in every cell), or the global index where a study asks for
    /// independent cells.
    pub rng_key: u32,
    /// Grid cell and replicate within it.
    pub cell: u32,
    pub replicate: u32,
    /// Indices into the [`Context`] tables.
    pub trajectory: u32,
    pub predictor: u32,
    pub classifier: Option<u32>,
    pub generator: Generator,
    /// The parallel generator's re-anchoring window W, steps (≥ 1).
    pub window: u32,
    /// Start at rest on the path (q̇(0) = 0) instead of on the reference.
    pub start_at_rest: bool,
}

impl Default for Instance {
    /// The paper's arm, gains and detector on path 0 with predictor 0, no
    /// fault, no noise.
    fn default() -> Self {
        Instance {
            plant: PlantParams::default(),
            gains: Gains::default(),
            fault: FaultParams::none(0.0, 0),
            detector: DetectorParams::default(),
            noise_sigma: [0.0; 3],
            resolution: [0.0; 3],
            index: 0,
            rng_key: 0,
            cell: 0,
            replicate: 0,
            trajectory: 0,
            predictor: 0,
            classifier: None,
            generator: Generator::SeriesParallel,
            window: 1,
            start_at_rest: false,
        }
    }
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
    /// The detector settings evaluated on every instance in one pass
    /// (`[evaluate]`), if any.
    pub evaluate: Option<EvalGrid>,
}

/// Per-joint (q1, q2, q3) and task-space (xyz) values of an error column.
pub type ErrCols = [Option<Real>; 4];

/// The per-instance outcome columns of docs/MODEL.md §10.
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
    /// The first alarm of every evaluated setting ([`EvalGrid::setting`]
    /// order); empty when the study evaluates none.
    pub evaluated: Vec<EvalAlarm>,
    /// Armed fault-free steps the residual consistency is measured on, and
    /// per channel the RMS of z and its lag-1 autocorrelation there.
    pub z_steps: u32,
    pub z_rms: [Option<Real>; 6],
    pub z_lag1: [Option<Real>; 6],
}

/// Running sums of one error window.
#[derive(Clone, Copy, Default)]
pub struct Window {
    pub n: u32,
    pub sq: [Real; 4],
    pub max: [Real; 4],
}

impl Window {
    pub fn add(&mut self, e: &[Real; 4]) {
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

/// What a backend accumulated over one instance's episode.
pub struct Accumulated {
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
    pub evaluated: Vec<EvalAlarm>,
    pub consistency: Consistency,
}

/// Running sums of the normalised residual z over the armed fault-free
/// steps, per channel: Σz, Σz², Σ z_k z_(k−1), and the steps.
#[derive(Clone, Copy, Debug, Default)]
pub struct Consistency {
    pub n: u32,
    pub sum: [Real; 6],
    pub sq: [Real; 6],
    pub lag: [Real; 6],
}

impl Consistency {
    /// The RMS of z per channel (1 where σ̂_r fits) and its lag-1
    /// autocorrelation (0 for white residuals):
    /// (Σ z_k z_(k−1) / (n − 1) − m²) / (Σz²/n − m²), m = Σz/n.
    pub fn columns(&self) -> ([Option<Real>; 6], [Option<Real>; 6]) {
        let n = self.n as Real;
        let rms = std::array::from_fn(|c| (self.n > 0).then(|| (self.sq[c] / n).sqrt()));
        let lag = std::array::from_fn(|c| {
            (self.n > 1).then(|| {
                let m = self.sum[c] / n;
                let var = self.sq[c] / n - m * m;
                (self.lag[c] / (n - 1.0) - m * m) / var
            })
        });
        (rms, lag)
    }
}

/// What a first alarm means for a run with `fault` (docs/MODEL.md §10): the
/// one definition behind runs.parquet's and alarms.parquet's columns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlarmMeaning {
    pub false_alarm: bool,
    pub detected: bool,
    pub detection_delay: Option<Real>,
    pub isolation_correct: Option<bool>,
}

impl AlarmMeaning {
    pub fn of(fault: &FaultParams, alarm: Option<Alarm>, ts: Real) -> AlarmMeaning {
        let faulty = fault.kind != FaultKind::None;
        let k_f = fault.onset_step;
        let detected = faulty && alarm.is_some_and(|a| a.step >= k_f);
        let when = alarm.filter(|_| detected);
        AlarmMeaning {
            false_alarm: alarm.is_some_and(|a| !faulty || a.step < k_f),
            detected,
            detection_delay: when.map(|a| a.step as Real * ts - fault.onset),
            isolation_correct: when.map(|a| fault.hits(a.joint as usize - 1)),
        }
    }
}

/// Whether an alarm at `step` falls in [t_f, t_f + D]: a detection in time in
/// a faulty run, its baseline (an alarm in the same window) in a fault-free one.
pub fn alarm_within_deadline(fault: &FaultParams, step: Option<u32>, ts: Real, deadline: Real) -> bool {
    step.is_some_and(|k| k >= fault.onset_step && k as Real * ts <= fault.onset + deadline)
}

/// The steps k < `end` of 0..`steps` at which k·t_s ≤ t_f + D, as one
/// integer (the product grows with k, so they are a prefix): an alarm at
/// k < `steps` is within the deadline exactly when `onset_step ≤ k < end`,
/// the comparison the device's tally makes (shaders/stages/tally.wgsl)
/// where it has no f64.
pub fn deadline_end(fault: &FaultParams, ts: Real, deadline: Real, steps: u32) -> u32 {
    let limit = fault.onset + deadline;
    let (mut lo, mut hi) = (0u32, steps);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if mid as Real * ts <= limit {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

/// The outcome columns from the accumulators: one definition for every backend.
pub fn finish(inst: &Instance, steps: u32, ts: Real, acc: Accumulated) -> Outcome {
    let fault = inst.fault;
    let k_f = fault.onset_step;
    let alarm = acc.alarm;
    let meaning = AlarmMeaning::of(&fault, alarm, ts);
    let diverged_step = acc.diverged_step;
    let diverged = diverged_step.is_some();
    let pre_done = !diverged || diverged_step.is_some_and(|k| k >= k_f);
    let k_run = diverged_step.unwrap_or(steps).max(1) as Real;
    let (none3, none4) = ([None; 3], [None; 4]);
    let (z_rms, z_lag1) = acc.consistency.columns();
    Outcome {
        index: inst.index,
        cell: inst.cell,
        replicate: inst.replicate,
        alarm_step: alarm.map(|a| a.step),
        alarm_time: alarm.map(|a| a.step as Real * ts),
        false_alarm: meaning.false_alarm,
        detected: meaning.detected,
        detection_delay: meaning.detection_delay,
        isolated_joint: alarm.map(|a| a.joint),
        isolation_correct: meaning.isolation_correct,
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
        evaluated: acc.evaluated,
        z_steps: acc.consistency.n,
        z_rms,
        z_lag1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The integer bound says what the f64 comparison says, step for step,
    /// at onsets and deadlines that fall on, just off and between steps.
    #[test]
    fn the_deadline_end_is_the_f64_comparison() {
        let steps = 400;
        for ts in [0.01, 0.005, 0.003] {
            for i in 0..300 {
                // Every third onset on a step exactly.
                let drawn = crate::model::rng::uniform(7, i, 0, 0) * 3.0;
                let onset = if i % 3 == 0 { (drawn / ts).floor() * ts } else { drawn };
                let step = crate::model::faults::first_step_at(onset, ts);
                for deadline in [0.0, 0.1, 0.25, 0.3, 0.7 * ts, 1.0, 1e9] {
                    let fault = FaultParams::none(onset, step);
                    let end = deadline_end(&fault, ts, deadline, steps);
                    for k in 0..steps {
                        let within = k >= fault.onset_step && k < end;
                        assert_eq!(
                            alarm_within_deadline(&fault, Some(k), ts, deadline),
                            within,
                            "ts {ts} t_f {onset} D {deadline} k {k}"
                        );
                    }
                }
            }
        }
    }
}
