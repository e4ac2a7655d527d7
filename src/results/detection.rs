//! The one-pass evaluation's tables (`[evaluate]`, docs/MODEL.md §7):
//! `alarms.parquet`, one row per instance and evaluated setting, and the
//! names of `detection.parquet` / `detection.csv`, the summary's detection
//! statistics per cell and setting, which [`crate::results::tally`] makes.

use polars::prelude::*;

use crate::Real;
use crate::model::evaluate::EvalGrid;
use crate::model::instance::{Instance, Outcome};
use crate::study::Study;

pub const ALARMS: &str = "alarms.parquet";
pub const DETECTION: &str = "detection.parquet";
pub const DETECTION_CSV: &str = "detection.csv";

/// The columns that tell the settings of one cell apart.
pub const SETTING_KEYS: [&str; 3] = ["h", "lambda", "cusum_threshold"];

/// The columns of alarms.parquet (and of its parts).
pub const ALARM_COLUMNS: [&str; 9] =
    ["index", "cell", "replicate", "h", "lambda", "cusum_threshold", "alarm_step", "alarm_channel", "isolated_joint"];

/// One row per instance and evaluated setting: identity, the setting and
/// its first alarm (step, channel, the joint it names). None when the
/// study evaluates nothing or keeps no alarm rows (`[evaluate] alarms = false`).
pub fn alarms_frame(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> PolarsResult<Option<DataFrame>> {
    let Some(grid) = study.context.evaluate.as_ref().filter(|_| study.write_alarms) else { return Ok(None) };
    let n: usize = instances.iter().map(|i| grid.len(i.detector.rule)).sum();
    let mut rows = Rows::with_capacity(n);
    for (inst, o) in instances.iter().zip(outcomes) {
        assert_eq!(o.evaluated.len(), grid.len(inst.detector.rule), "one alarm per evaluated setting");
        rows.push_instance(grid, inst, o);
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
}

impl Rows {
    fn with_capacity(n: usize) -> Rows {
        let mut r = Rows::default();
        r.index.reserve(n);
        r.alarm_step.reserve(n);
        r
    }

    fn push_instance(&mut self, grid: &EvalGrid, inst: &Instance, o: &Outcome) {
        let rule = inst.detector.rule;
        for (i, a) in o.evaluated.iter().enumerate() {
            let s = grid.setting(rule, i);
            let alarm = a.get();
            let joint = a.alarm(rule).map(|a| a.joint);
            self.index.push(o.index);
            self.cell.push(o.cell);
            self.replicate.push(o.replicate);
            self.h.push(s.h);
            self.lambda.push(s.lambda);
            self.cusum_threshold.push(s.cusum_threshold);
            self.alarm_step.push(alarm.map(|a| a.0));
            self.alarm_channel.push(alarm.map(|a| a.1 as u32));
            self.isolated_joint.push(joint);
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
            ],
        )
    }
}
