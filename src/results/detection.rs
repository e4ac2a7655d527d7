//! The one-pass evaluation's tables (`[evaluate]`, docs/MODEL.md §7):
//! `alarms.parquet`, one row per instance and evaluated setting, and
//! `detection.parquet` / `detection.csv`, the summary's detection statistics
//! per cell and setting.

use std::path::{Path, PathBuf};

use polars::prelude::*;

use crate::Real;
use crate::model::detector::Alarm;
use crate::model::detector::{Rule, channel_joint};
use crate::model::evaluate::EvalGrid;
use crate::model::faults::FaultKind;
use crate::model::instance::{AlarmMeaning, Instance, Outcome, alarm_within_deadline};
use crate::results::aggregate::{cells_frame, detection_stats};
use crate::study::Study;

pub const ALARMS: &str = "alarms.parquet";
pub const DETECTION: &str = "detection.parquet";
pub const DETECTION_CSV: &str = "detection.csv";

/// The columns that tell the settings of one cell apart.
pub const SETTING_KEYS: [&str; 3] = ["h", "lambda", "cusum_threshold"];

/// The columns of alarms.parquet; the parts also hold what each alarm means
/// for the run (the detection table's inputs), which follows from these and
/// runs.parquet.
pub const ALARM_COLUMNS: [&str; 9] =
    ["index", "cell", "replicate", "h", "lambda", "cusum_threshold", "alarm_step", "alarm_channel", "isolated_joint"];

pub fn alarms_part_path(dir: &Path, chunk: u64) -> PathBuf {
    dir.join("parts").join(format!("alarms-{chunk:06}.parquet"))
}

/// One row per instance and evaluated setting: identity, the setting, the
/// first alarm (step, channel, the joint it names) and what it means for the
/// run, under runs.parquet's names: `false_alarm`, `detected`,
/// `detection_delay`, `isolation_correct`, `alarm_within_deadline`,
/// `fault_free_exposure` (armed fault-free time up to this setting's first
/// alarm, s), `faulty` and `diverged`. None when the study evaluates nothing.
pub fn alarms_frame(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> PolarsResult<Option<DataFrame>> {
    let Some(grid) = study.context.evaluate.as_ref() else { return Ok(None) };
    let ts = study.context.ts;
    let steps = study.context.steps;
    let n: usize = instances.iter().map(|i| grid.len(i.detector.rule)).sum();
    let mut rows = Rows::with_capacity(n);
    for (inst, o) in instances.iter().zip(outcomes) {
        assert_eq!(o.evaluated.len(), grid.len(inst.detector.rule), "one alarm per evaluated setting");
        rows.push_instance(grid, inst, o, ts, steps, study.deadline);
    }
    rows.frame().map(Some)
}

/// The columns of [`alarms_frame`] as they fill.
#[derive(Default)]
struct Rows {
    index: Vec<u32>,
    cell: Vec<u32>,
    replicate: Vec<u32>,
    h: Vec<Option<u32>>,
    lambda: Vec<Option<Real>>,
    cusum_threshold: Vec<Option<Real>>,
    alarm_step: Vec<Option<u32>>,
    alarm_channel: Vec<Option<u32>>,
    isolated_joint: Vec<Option<u32>>,
    false_alarm: Vec<bool>,
    detected: Vec<bool>,
    detection_delay: Vec<Option<Real>>,
    isolation_correct: Vec<Option<bool>>,
    alarm_within_deadline: Vec<bool>,
    fault_free_exposure: Vec<Real>,
    faulty: Vec<bool>,
    diverged: Vec<bool>,
}

impl Rows {
    fn with_capacity(n: usize) -> Rows {
        let mut r = Rows::default();
        r.index.reserve(n);
        r.alarm_step.reserve(n);
        r
    }

    /// The rows of one instance. The meaning of an alarm is runs.parquet's
    /// ([`AlarmMeaning`]), the exposure that of the engines:
    /// armed steps before the fault's onset (the episode's end when there is
    /// none) and the divergence step, up to and including the alarm.
    fn push_instance(&mut self, grid: &EvalGrid, inst: &Instance, o: &Outcome, ts: Real, steps: u32, deadline: Real) {
        let fault = inst.fault;
        let faulty = fault.kind != FaultKind::None;
        let k_f = fault.onset_step;
        let rule = inst.detector.rule;
        let first_armed = inst.detector.arm_step.max(1);
        let run_end = o.diverged_step.unwrap_or(steps);
        let watch_end = if faulty { k_f } else { steps }.min(run_end);
        for (i, a) in o.evaluated.iter().enumerate() {
            let s = grid.setting(rule, i);
            let alarm = a.get();
            let joint =
                alarm.map(|(_, ch)| if rule == Rule::Classifier { ch as u32 } else { channel_joint(ch as usize) });
            let meaning =
                AlarmMeaning::of(&fault, alarm.zip(joint).map(|((step, _), joint)| Alarm { step, joint }), ts);
            let end = alarm.map_or(watch_end, |(k, _)| watch_end.min(k + 1));
            self.index.push(o.index);
            self.cell.push(o.cell);
            self.replicate.push(o.replicate);
            self.h.push(s.h);
            self.lambda.push(s.lambda);
            self.cusum_threshold.push(s.cusum_threshold);
            self.alarm_step.push(alarm.map(|a| a.0));
            self.alarm_channel.push(alarm.map(|a| a.1 as u32));
            self.isolated_joint.push(joint);
            self.false_alarm.push(meaning.false_alarm);
            self.detected.push(meaning.detected);
            self.detection_delay.push(meaning.detection_delay);
            self.isolation_correct.push(meaning.isolation_correct);
            self.alarm_within_deadline.push(alarm_within_deadline(&fault, alarm.map(|a| a.0), ts, deadline));
            self.fault_free_exposure.push(end.saturating_sub(first_armed) as Real * ts);
            self.faulty.push(faulty);
            self.diverged.push(o.diverged);
        }
    }

    fn frame(self) -> PolarsResult<DataFrame> {
        let n = self.index.len();
        DataFrame::new(
            n,
            vec![
                Column::new("index".into(), self.index),
                Column::new("cell".into(), self.cell),
                Column::new("replicate".into(), self.replicate),
                Column::new("h".into(), self.h),
                Column::new("lambda".into(), self.lambda),
                Column::new("cusum_threshold".into(), self.cusum_threshold),
                Column::new("alarm_step".into(), self.alarm_step),
                Column::new("alarm_channel".into(), self.alarm_channel),
                Column::new("isolated_joint".into(), self.isolated_joint),
                Column::new("false_alarm".into(), self.false_alarm),
                Column::new("detected".into(), self.detected),
                Column::new("detection_delay".into(), self.detection_delay),
                Column::new("isolation_correct".into(), self.isolation_correct),
                Column::new("alarm_within_deadline".into(), self.alarm_within_deadline),
                Column::new("fault_free_exposure".into(), self.fault_free_exposure),
                Column::new("faulty".into(), self.faulty),
                Column::new("diverged".into(), self.diverged),
            ],
        )
    }
}

/// The detection statistics per cell and setting, from the alarm rows of
/// whole cells: `cell`, the cell's case, swept fields, rule and fault type,
/// `h`, `lambda`, `cusum_threshold`, then the summary's detection columns.
pub fn detection_frame(study: &Study, alarms: &DataFrame) -> PolarsResult<DataFrame> {
    let mut keys = vec!["cell"];
    keys.extend(SETTING_KEYS);
    let stats = detection_stats(alarms.clone().lazy(), &keys, false, Vec::new(), col("faulty"), Vec::new())?;
    let cells = cells_frame(study)?;
    let identity: Vec<String> = cells.get_column_names().iter().map(|c| c.to_string()).collect();
    let mut order: Vec<Expr> = identity.iter().map(|c| col(c.as_str())).collect();
    order.extend(stats.get_column_names().iter().filter(|c| c.as_str() != "cell").map(|c| col(c.as_str())));
    stats.lazy().join(cells.lazy(), [col("cell")], [col("cell")], JoinArgs::new(JoinType::Left)).select(order).collect()
}
