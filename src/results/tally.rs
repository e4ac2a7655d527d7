//! The one-pass evaluation's detection statistics as they stream
//! (docs/MODEL.md §11.4): per cell and evaluated setting, integer counts and
//! histograms over control steps, added chunk by chunk. Integer sums do not
//! depend on the order they are added in, so chunking, shards and resume
//! give the same table, and a cell's memory is its settings × steps, never
//! its instances × settings.

use std::collections::BTreeMap;

use anyhow::{Context as _, bail};
use polars::prelude::*;

use crate::Real;
use crate::engine::gpu_tally::DeviceTally;
use crate::model::faults::FaultKind;
use crate::model::instance::{AlarmMeaning, Instance, Outcome, alarm_within_deadline};
use crate::results::aggregate::cells_frame;
use crate::results::stats::{Histogram, clopper_pearson, garwood, hazard_split_counts, km_median_counts};
use crate::study::Study;

/// The counts of one (cell, setting).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SettingTally {
    pub n_faulty: u64,
    pub n_diverged: u64,
    pub n_alarm_within_deadline: u64,
    /// Fault-free exposure in armed steps, of the runs without [0] and
    /// with [1] a false alarm (every run is in one of the two).
    pub exposure: [Histogram; 2],
    /// Detection delay in steps, k_a − k_f, of the detected runs whose
    /// alarm names a wrong [0] or a right [1] joint.
    pub delay: [Histogram; 2],
}

impl SettingTally {
    pub(crate) fn merge(&mut self, o: &SettingTally) {
        self.n_faulty += o.n_faulty;
        self.n_diverged += o.n_diverged;
        self.n_alarm_within_deadline += o.n_alarm_within_deadline;
        for i in 0..2 {
            self.exposure[i].merge(&o.exposure[i]);
            self.delay[i].merge(&o.delay[i]);
        }
    }

    pub fn n_runs(&self) -> u64 {
        self.exposure[0].n() + self.exposure[1].n()
    }

    /// Both delay histograms in one.
    pub fn delays(&self) -> Histogram {
        let mut d = self.delay[0].clone();
        d.merge(&self.delay[1]);
        d
    }
}

/// What a row of a tally part counts (its `what` column).
const EXPOSURE_QUIET: u32 = 0;
const EXPOSURE_ALARMED: u32 = 1;
const DELAY_WRONG_JOINT: u32 = 2;
const DELAY_RIGHT_JOINT: u32 = 3;
const FAULTY: u32 = 4;
const DIVERGED: u32 = 5;
const WITHIN_DEADLINE: u32 = 6;

/// The counts of some instances: per cell, one tally per evaluated setting
/// of the cell's rule (in [`crate::model::evaluate::EvalGrid::setting`] order).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Tally {
    pub cells: BTreeMap<u32, Vec<SettingTally>>,
}

impl Tally {
    /// The counts of a chunk's instances and their outcomes; empty when the
    /// study evaluates nothing.
    /// Pieces of 2,048 instances are counted on the rayon pool's idle
    /// workers and merged (integer sums: the same counts in any order).
    pub fn of(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> Tally {
        use rayon::prelude::*;
        const PIECE: usize = 2048;
        instances.par_chunks(PIECE).zip(outcomes.par_chunks(PIECE)).map(|(i, o)| Tally::of_piece(study, i, o)).reduce(
            Tally::default,
            |mut a, b| {
                a.merge(b);
                a
            },
        )
    }

    fn of_piece(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> Tally {
        let mut t = Tally::default();
        let Some(grid) = study.context.evaluate.as_ref() else { return t };
        let (ts, steps) = (study.context.ts, study.context.steps);
        for (inst, o) in instances.iter().zip(outcomes) {
            let rule = inst.detector.rule;
            assert_eq!(o.evaluated.len(), grid.len(rule), "one alarm per evaluated setting");
            let cell = t.cells.entry(o.cell).or_insert_with(|| vec![SettingTally::default(); grid.len(rule)]);
            add_instance(cell, inst, o, ts, steps, study.deadline);
        }
        t
    }

    /// The tally the device counted (shaders/stages/tally.wgsl): the same
    /// integers [`Tally::of`] makes from the same alarms, with only the
    /// nonzero histogram values added, as counting run by run adds them.
    pub fn from_device(device: &DeviceTally) -> Tally {
        let histogram = |words: &[u32]| {
            let mut h = Histogram::default();
            for (v, &c) in words.iter().enumerate().filter(|(_, c)| **c > 0) {
                h.add(v as u32, c as u64);
            }
            h
        };
        let mut t = Tally::default();
        for (cell, bins) in device.cells() {
            let settings = bins
                .settings
                .iter()
                .map(|s| SettingTally {
                    n_faulty: bins.n_faulty as u64,
                    n_diverged: bins.n_diverged as u64,
                    n_alarm_within_deadline: s.within_deadline as u64,
                    exposure: [histogram(s.histograms[0]), histogram(s.histograms[1])],
                    delay: [histogram(s.histograms[2]), histogram(s.histograms[3])],
                })
                .collect();
            t.cells.insert(cell, settings);
        }
        t
    }

    pub fn merge(&mut self, other: Tally) {
        for (c, settings) in other.cells {
            match self.cells.get_mut(&c) {
                Some(mine) => mine.iter_mut().zip(&settings).for_each(|(a, b)| a.merge(b)),
                None => {
                    self.cells.insert(c, settings);
                }
            }
        }
    }

    /// The tally as a part: one row per nonzero count, (cell, setting,
    /// what, value, count), sorted.
    pub fn frame(&self) -> PolarsResult<DataFrame> {
        let mut cols: [Vec<u32>; 4] = Default::default();
        let mut counts: Vec<u64> = Vec::new();
        for (&cell, settings) in &self.cells {
            for (i, s) in settings.iter().enumerate() {
                let mut row = |what: u32, value: u32, count: u64| {
                    if count > 0 {
                        for (c, v) in cols.iter_mut().zip([cell, i as u32, what, value]) {
                            c.push(v);
                        }
                        counts.push(count);
                    }
                };
                for (what, h) in [
                    (EXPOSURE_QUIET, &s.exposure[0]),
                    (EXPOSURE_ALARMED, &s.exposure[1]),
                    (DELAY_WRONG_JOINT, &s.delay[0]),
                    (DELAY_RIGHT_JOINT, &s.delay[1]),
                ] {
                    h.iter().for_each(|(v, c)| row(what, v, c));
                }
                row(FAULTY, 0, s.n_faulty);
                row(DIVERGED, 0, s.n_diverged);
                row(WITHIN_DEADLINE, 0, s.n_alarm_within_deadline);
            }
        }
        let [cell, setting, what, value] = cols;
        let n = counts.len();
        DataFrame::new(
            n,
            vec![
                Column::new("cell".into(), cell),
                Column::new("setting".into(), setting),
                Column::new("what".into(), what),
                Column::new("value".into(), value),
                Column::new("count".into(), counts),
            ],
        )
    }

    /// A tally part read back; `study` gives each cell's number of settings.
    pub fn from_frame(study: &Study, df: &DataFrame) -> anyhow::Result<Tally> {
        let grid = study.context.evaluate.as_ref().context("a tally part of a study that evaluates nothing")?;
        let u32s = |name: &str| -> anyhow::Result<Vec<u32>> {
            Ok(df.column(name)?.u32()?.into_no_null_iter().collect::<Vec<u32>>())
        };
        let (cell, setting, what, value) = (u32s("cell")?, u32s("setting")?, u32s("what")?, u32s("value")?);
        let count: Vec<u64> = df.column("count")?.u64()?.into_no_null_iter().collect();
        let mut t = Tally::default();
        for r in 0..df.height() {
            let Some(c) = study.cells.get(cell[r] as usize) else { bail!("a tally part names cell {}", cell[r]) };
            let n = grid.len(c.rule());
            let settings = t.cells.entry(cell[r]).or_insert_with(|| vec![SettingTally::default(); n]);
            let Some(s) = settings.get_mut(setting[r] as usize) else {
                bail!("a tally part names setting {} of cell {}, which has {n}", setting[r], cell[r])
            };
            match what[r] {
                EXPOSURE_QUIET => s.exposure[0].add(value[r], count[r]),
                EXPOSURE_ALARMED => s.exposure[1].add(value[r], count[r]),
                DELAY_WRONG_JOINT => s.delay[0].add(value[r], count[r]),
                DELAY_RIGHT_JOINT => s.delay[1].add(value[r], count[r]),
                FAULTY => s.n_faulty += count[r],
                DIVERGED => s.n_diverged += count[r],
                WITHIN_DEADLINE => s.n_alarm_within_deadline += count[r],
                w => bail!("a tally part row of unknown kind {w}"),
            }
        }
        Ok(t)
    }
}

/// Adds one instance to its cell's tallies: for each setting, its first
/// alarm's meaning (docs/MODEL.md §10.3) and the fault-free exposure as the
/// engines count it (armed steps before the onset, the episode's end without
/// a fault, and the divergence step, up to and including the alarm).
fn add_instance(cell: &mut [SettingTally], inst: &Instance, o: &Outcome, ts: Real, steps: u32, deadline: Real) {
    let fault = inst.fault;
    let faulty = fault.kind != FaultKind::None;
    let k_f = fault.onset_step;
    let first_armed = inst.detector.arm_step.max(1);
    let run_end = o.diverged_step.unwrap_or(steps);
    let watch_end = if faulty { k_f } else { steps }.min(run_end);
    for (s, a) in cell.iter_mut().zip(&o.evaluated) {
        s.n_faulty += faulty as u64;
        s.n_diverged += o.diverged as u64;
        let alarm = a.alarm(inst.detector.rule);
        let step = alarm.map(|a| a.step);
        s.n_alarm_within_deadline += alarm_within_deadline(&fault, step, ts, deadline) as u64;
        let meaning = AlarmMeaning::of(&fault, alarm, ts);
        let end = step.map_or(watch_end, |k| watch_end.min(k + 1));
        s.exposure[meaning.false_alarm as usize].add(end.saturating_sub(first_armed), 1);
        if let Some(k) = step.filter(|_| meaning.detected) {
            s.delay[(meaning.isolation_correct == Some(true)) as usize].add(k - k_f, 1);
        }
    }
}

/// The rows of the cells a streaming table has finished, in cell order:
/// what the detection table and the summary share. Cells are contiguous in
/// instance order, so a cell is finished once a part of a later one
/// arrives; in a round after the first, whose blocks each hold every cell
/// ([`Study::cells_recur`]), only at the end.
pub struct FinishedCells {
    rows: Vec<DataFrame>,
    recur: bool,
}

impl FinishedCells {
    pub fn of(study: &Study) -> FinishedCells {
        FinishedCells { rows: Vec::new(), recur: study.cells_recur() }
    }

    /// Makes the rows of the `open` cells below `bound` with `make` (all
    /// of them at the end, `bound` = u32::MAX).
    pub fn close_below<S>(
        &mut self,
        open: &mut BTreeMap<u32, S>,
        bound: u32,
        mut make: impl FnMut(u32, S) -> PolarsResult<DataFrame>,
    ) -> anyhow::Result<()> {
        if self.recur && bound < u32::MAX {
            return Ok(());
        }
        let done: Vec<u32> = open.keys().copied().filter(|&c| c < bound).collect();
        for c in done {
            let state = open.remove(&c).expect("listed above");
            self.rows.push(make(c, state)?);
        }
        Ok(())
    }

    /// Refuses data of `cell` once its rows are made (`what` names the data).
    pub fn check_open(&self, cell: u32, what: &str) -> anyhow::Result<()> {
        let last = self.rows.last().and_then(|r| r.column("cell").ok()?.u32().ok()?.max());
        if last.is_some_and(|last| last >= cell) {
            bail!("{what} of cell {cell} arrived after its rows were made: parts out of order");
        }
        Ok(())
    }

    /// The rows stacked, in cell order.
    pub fn stack(self) -> anyhow::Result<DataFrame> {
        let mut frames = self.rows.into_iter();
        let Some(mut all) = frames.next() else { bail!("no rows to make a table of") };
        for f in frames {
            all.vstack_mut(&f)?;
        }
        all.rechunk_mut();
        Ok(all)
    }
}

/// Merges chunk tallies in instance order and turns each cell into its rows
/// of the detection table as soon as a later cell arrives, so only the open
/// cells' counts are held.
pub struct DetectionTable<'a> {
    study: &'a Study,
    open: Tally,
    finished: FinishedCells,
}

impl<'a> DetectionTable<'a> {
    pub fn new(study: &'a Study) -> DetectionTable<'a> {
        DetectionTable { study, open: Tally::default(), finished: FinishedCells::of(study) }
    }

    /// Takes the next chunk's tally.
    pub fn push(&mut self, chunk: Tally) -> anyhow::Result<()> {
        let Some(&first) = chunk.cells.keys().next() else { return Ok(()) };
        let study = self.study;
        self.finished.close_below(&mut self.open.cells, first, |c, s| cell_rows(study, c, &s))?;
        self.finished.check_open(first, "the tally")?;
        self.open.merge(chunk);
        Ok(())
    }

    /// The table: per cell and setting, the cell's identity (`cell`, `case`,
    /// swept fields, `rule`, `fault_type`), the setting, then the detection
    /// columns; sorted by cell and setting.
    pub fn finish(mut self) -> anyhow::Result<DataFrame> {
        let study = self.study;
        self.finished.close_below(&mut self.open.cells, u32::MAX, |c, s| cell_rows(study, c, &s))?;
        let stats = self.finished.stack()?;
        let cells = cells_frame(self.study)?;
        let mut order: Vec<Expr> = cells.get_column_names().iter().map(|c| col(c.as_str())).collect();
        order.extend(stats.get_column_names().iter().filter(|c| c.as_str() != "cell").map(|c| col(c.as_str())));
        Ok(stats
            .lazy()
            .join(cells.lazy(), [col("cell")], [col("cell")], JoinArgs::new(JoinType::Left))
            .select(order)
            .collect()?)
    }
}

/// The detection table's rows of one cell, one per setting.
fn cell_rows(study: &Study, cell: u32, settings: &[SettingTally]) -> PolarsResult<DataFrame> {
    let grid = study.context.evaluate.as_ref().expect("tallies exist only where the study evaluates");
    let rule = study.cells[cell as usize].rule();
    let ts = study.context.ts;
    let mut stats = DetectionColumns::default();
    let (mut h, mut lambda, mut cusum) = (Vec::new(), Vec::new(), Vec::new());
    for (i, s) in settings.iter().enumerate() {
        let setting = grid.setting(rule, i);
        h.push(setting.h);
        lambda.push(setting.lambda);
        cusum.push(setting.cusum_threshold);
        stats.row(s, ts);
    }
    let mut cols = vec![
        Column::new("cell".into(), vec![cell; settings.len()]),
        Column::new("h".into(), h),
        Column::new("lambda".into(), lambda),
        Column::new("cusum_threshold".into(), cusum),
    ];
    cols.extend(stats.into_columns());
    DataFrame::new(settings.len(), cols)
}

/// The detection columns (docs/MODEL.md §11.1) of rows of tallies, as
/// they fill, in the tables' order: the detection table's and the summary's.
#[derive(Default)]
pub struct DetectionColumns {
    counts: BTreeMap<&'static str, Vec<u32>>,
    values: Vec<(&'static str, Vec<Option<f64>>)>,
}

/// The table's columns after the keys, in order; `n_*` are counts.
const COLUMNS: [&str; 36] = [
    "n_runs",
    "n_diverged",
    "loss_of_control_prob",
    "loss_of_control_prob_lo",
    "loss_of_control_prob_hi",
    "n_false_alarm",
    "false_alarm_prob",
    "false_alarm_prob_lo",
    "false_alarm_prob_hi",
    "false_alarms_per_hour",
    "false_alarms_per_hour_lo",
    "false_alarms_per_hour_hi",
    "fa_km_median_s",
    "false_alarms_per_hour_early",
    "false_alarms_per_hour_late",
    "hazard_constant_p",
    "detection_prob",
    "detection_prob_lo",
    "detection_prob_hi",
    "alarm_within_deadline_prob",
    "alarm_within_deadline_prob_lo",
    "alarm_within_deadline_prob_hi",
    "fault_free_exposure_hours",
    "n_faulty",
    "n_detected",
    "n_alarm_within_deadline",
    "delay_mean",
    "delay_median",
    "delay_p95",
    "delay_mean_lo",
    "delay_mean_hi",
    "delay_median_lo",
    "delay_median_hi",
    "delay_p95_lo",
    "delay_p95_hi",
    "isolation_accuracy",
];

impl DetectionColumns {
    fn push(&mut self, name: &'static str, v: Option<f64>) {
        match self.values.iter_mut().find(|(n, _)| *n == name) {
            Some((_, col)) => col.push(v),
            None => self.values.push((name, vec![v])),
        }
    }

    fn count(&mut self, name: &'static str, v: u64) {
        self.counts.entry(name).or_default().push(v as u32);
    }

    /// One setting's statistics (docs/MODEL.md §11.1, §11.4).
    pub fn row(&mut self, s: &SettingTally, ts: Real) {
        let finite = |v: f64| v.is_finite().then_some(v);
        let ratio = |x: f64, n: f64| (n > 0.0).then(|| x / n);
        let n_runs = s.n_runs() as f64;
        let n_fa = s.exposure[1].n() as f64;
        let exposure_steps = s.exposure[0].sum() + s.exposure[1].sum();
        let hours = exposure_steps as f64 * ts / 3600.0;
        let delays = s.delays();
        let n_det = delays.n() as f64;
        let n_faulty = s.n_faulty as f64;
        let n_in_time = s.n_alarm_within_deadline as f64;
        self.count("n_runs", s.n_runs());
        self.count("n_diverged", s.n_diverged);
        self.count("n_false_alarm", s.exposure[1].n());
        let interval = |t: &mut DetectionColumns, name: &'static str, names: [&'static str; 2], x: f64, n: f64| {
            t.push(name, ratio(x, n));
            let (lo, hi) = clopper_pearson(x, n, 0.95);
            t.push(names[0], finite(lo));
            t.push(names[1], finite(hi));
        };
        // A lost run is an outcome (MODEL.md §10.2), counted over every run.
        let n_lost = s.n_diverged as f64;
        interval(self, "loss_of_control_prob", ["loss_of_control_prob_lo", "loss_of_control_prob_hi"], n_lost, n_runs);
        interval(self, "false_alarm_prob", ["false_alarm_prob_lo", "false_alarm_prob_hi"], n_fa, n_runs);
        self.push("false_alarms_per_hour", ratio(n_fa, hours));
        let (lo, hi) = garwood(n_fa, hours, 0.95);
        self.push("false_alarms_per_hour_lo", finite(lo));
        self.push("false_alarms_per_hour_hi", finite(hi));
        let km = km_median_counts(&s.exposure[0], &s.exposure[1]);
        self.push("fa_km_median_s", km.map(|k| k as Real * ts));
        let hazard = hazard_split_counts(&s.exposure[0], &s.exposure[1]);
        self.push("false_alarms_per_hour_early", hazard.map(|h| 3600.0 * h.0 / ts));
        self.push("false_alarms_per_hour_late", hazard.map(|h| 3600.0 * h.1 / ts));
        self.push("hazard_constant_p", hazard.map(|h| h.2));
        interval(self, "detection_prob", ["detection_prob_lo", "detection_prob_hi"], n_det, n_faulty);
        let names = ["alarm_within_deadline_prob_lo", "alarm_within_deadline_prob_hi"];
        interval(self, "alarm_within_deadline_prob", names, n_in_time, n_runs);
        self.push("fault_free_exposure_hours", Some(hours));
        self.count("n_faulty", s.n_faulty);
        self.count("n_detected", delays.n());
        self.count("n_alarm_within_deadline", s.n_alarm_within_deadline);
        let t = delays.t_interval(0.95);
        let mean = (delays.n() > 0).then(|| delays.sum() as f64 / delays.n() as f64 * ts);
        self.push("delay_mean", mean);
        self.push("delay_median", delays.quantile(0.5).map(|d| d * ts));
        self.push("delay_p95", delays.quantile(0.95).map(|d| d * ts));
        self.push("delay_mean_lo", t.map(|t| t.lo * ts));
        self.push("delay_mean_hi", t.map(|t| t.hi * ts));
        for (q, names) in [(0.5, ["delay_median_lo", "delay_median_hi"]), (0.95, ["delay_p95_lo", "delay_p95_hi"])] {
            let (lo, hi) = delays.quantile_interval(q, 0.95);
            self.push(names[0], lo.map(|d| d as Real * ts));
            self.push(names[1], hi.map(|d| d as Real * ts));
        }
        self.push("isolation_accuracy", ratio(s.delay[1].n() as f64, n_det));
    }

    /// The columns, in order.
    pub fn into_columns(mut self) -> Vec<Column> {
        let mut cols = Vec::new();
        for name in COLUMNS {
            if let Some(v) = self.counts.remove(name) {
                cols.push(Column::new(name.into(), v));
            } else {
                let i = self.values.iter().position(|(c, _)| *c == name).expect("every column filled");
                cols.push(Column::new(name.into(), std::mem::take(&mut self.values[i].1)));
            }
        }
        cols
    }
}
