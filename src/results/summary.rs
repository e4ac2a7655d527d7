//! `summary.parquet` / `summary.csv` as the runs stream by (docs/MODEL.md
//! §11.1): per cell, the detection counts of its own detector setting (the
//! one-pass tables' [`SettingTally`]), exact sums and quantile sketches of
//! every error and torque column, the outcome shares and the residual
//! consistency. A cell's state is a few counts per column, never its rows,
//! and every count and sum merges exactly, so chunking, shards and resume
//! give the same bytes.

use std::collections::BTreeMap;

use anyhow::Context as _;
use polars::prelude::*;

use crate::Real;
use crate::model::faults::first_step_at;
use crate::results::stats::{ExactSum, Sketch};
use crate::results::table::{CHANNELS, error_columns};
use crate::results::tally::{DetectionColumns, FinishedCells, SettingTally};
use crate::study::Study;

/// The four outcomes of a run, mutually exclusive: a false alarm (any alarm
/// before the onset, or in a fault-free run), a quiet fault-free run, a
/// detection, a missed fault.
const OUTCOMES: [&str; 4] = ["false_alarm", "fault_free", "detected", "missed"];

/// One column's mean and p95 over the runs that have it.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
struct ColumnStats {
    n: u64,
    sum: ExactSum,
    sketch: Sketch,
}

impl ColumnStats {
    /// For a column of at most `n` values (the sketch's form, [`Sketch::for_values`]).
    fn for_values(n: u64) -> ColumnStats {
        ColumnStats { sketch: Sketch::for_values(n), ..ColumnStats::default() }
    }

    fn merge(&mut self, o: &ColumnStats) {
        self.n += o.n;
        self.sum.merge(o.sum);
        self.sketch.merge(&o.sketch);
    }

    fn add(&mut self, x: f64) {
        self.n += 1;
        self.sum.add(x);
        self.sketch.add(x);
    }

    /// [`ColumnStats::add`] of each of `xs`, a column at a time.
    fn add_all(&mut self, xs: &[f64]) {
        self.n += xs.len() as u64;
        self.sum.add_all(xs);
        self.sketch.add_all(xs);
    }

    fn mean(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum.value() / self.n as f64)
    }
}

/// What the summary row of one cell is made of: its state, which a runs
/// part stores without the identity where the study keeps no rows.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct CellStats {
    /// The cell's identity columns, from its first run.
    #[serde(skip)]
    identity: DataFrame,
    detection: SettingTally,
    errors: Vec<ColumnStats>,
    /// Faulty runs that lost control at or after the onset: seconds from it.
    lost_after_onset: ColumnStats,
    /// Runs with `rms_err_post_xyz`; per outcome, their count and sum of it.
    n_post: u64,
    outcome_n: [u64; 4],
    outcome_sum: [ExactSum; 4],
    /// Per channel: Σ z_steps and Σ z_steps · z_rms² over the runs with
    /// `z_rms`, Σ z_steps and Σ z_steps · z_lag1 over those with `z_lag1`.
    z_weight: [u64; 6],
    z_sq: [ExactSum; 6],
    lag_weight: [u64; 6],
    lag_sum: [ExactSum; 6],
}

impl CellStats {
    /// A cell of `replicates` runs, none added yet.
    fn new(identity: DataFrame, replicates: u32) -> CellStats {
        let column = ColumnStats::for_values(replicates as u64);
        CellStats {
            identity,
            detection: SettingTally::default(),
            errors: vec![column.clone(); error_columns().len()],
            lost_after_onset: column,
            n_post: 0,
            outcome_n: [0; 4],
            outcome_sum: [ExactSum::default(); 4],
            z_weight: [0; 6],
            z_sq: [ExactSum::default(); 6],
            lag_weight: [0; 6],
            lag_sum: [ExactSum::default(); 6],
        }
    }

    /// Adds `o`'s runs (of the same cell): every count and sum exact, the
    /// sketches order-free, so the result is that of adding its rows.
    fn merge(&mut self, o: &CellStats) {
        self.detection.merge(&o.detection);
        self.errors.iter_mut().zip(&o.errors).for_each(|(a, b)| a.merge(b));
        self.lost_after_onset.merge(&o.lost_after_onset);
        self.n_post += o.n_post;
        for i in 0..4 {
            self.outcome_n[i] += o.outcome_n[i];
            self.outcome_sum[i].merge(o.outcome_sum[i]);
        }
        for j in 0..6 {
            self.z_weight[j] += o.z_weight[j];
            self.z_sq[j].merge(o.z_sq[j]);
            self.lag_weight[j] += o.lag_weight[j];
            self.lag_sum[j].merge(o.lag_sum[j]);
        }
    }
}

/// A runs part's columns that the summary reads.
struct PartColumns<'a> {
    cell: Vec<u32>,
    alarm_step: Vec<Option<u32>>,
    isolation_correct: Vec<Option<bool>>,
    detected: Vec<bool>,
    false_alarm: Vec<bool>,
    in_time: Vec<bool>,
    diverged: Vec<bool>,
    diverged_step: Vec<Option<u32>>,
    /// A fault-free run has no magnitude.
    faulty: Vec<bool>,
    onset: Vec<f64>,
    exposure: Vec<f64>,
    z_steps: Vec<u32>,
    errors: Vec<&'a Float64Chunked>,
    post: &'a Float64Chunked,
    z_rms: Vec<&'a Float64Chunked>,
    z_lag: Vec<&'a Float64Chunked>,
}

impl<'a> PartColumns<'a> {
    fn of(runs: &'a DataFrame) -> PolarsResult<PartColumns<'a>> {
        let flags = |n: &str| -> PolarsResult<Vec<bool>> {
            Ok(runs.column(n)?.bool()?.iter().map(|v| v.unwrap_or(false)).collect())
        };
        let floats = |n: &str| -> PolarsResult<&'a Float64Chunked> { runs.column(n)?.f64() };
        Ok(PartColumns {
            cell: runs.column("cell")?.u32()?.into_no_null_iter().collect(),
            alarm_step: runs.column("alarm_step")?.u32()?.iter().collect(),
            isolation_correct: runs.column("isolation_correct")?.bool()?.iter().collect(),
            detected: flags("detected")?,
            false_alarm: flags("false_alarm")?,
            in_time: flags("alarm_within_deadline")?,
            diverged: flags("diverged")?,
            diverged_step: runs.column("diverged_step")?.u32()?.iter().collect(),
            faulty: runs.column("fault_magnitude")?.is_not_null().iter().map(|v| v.unwrap_or(false)).collect(),
            onset: floats("fault_onset")?.into_no_null_iter().collect(),
            exposure: floats("fault_free_exposure")?.into_no_null_iter().collect(),
            z_steps: runs.column("z_steps")?.u32()?.into_no_null_iter().collect(),
            errors: error_columns().iter().map(|c| floats(c)).collect::<PolarsResult<_>>()?,
            post: floats("rms_err_post_xyz")?,
            z_rms: CHANNELS.iter().map(|c| floats(&format!("z_rms_{c}"))).collect::<PolarsResult<_>>()?,
            z_lag: CHANNELS.iter().map(|c| floats(&format!("z_lag1_{c}"))).collect::<PolarsResult<_>>()?,
        })
    }

    /// Adds rows `rows` (all of one cell) to the cell's statistics: the
    /// flags row by row, each float column as one run over its slice
    /// (every sum is exact and every sketch order-free, so the result is
    /// that of any order).
    fn add_rows(&self, rows: std::ops::Range<usize>, c: &mut CellStats, ts: Real) {
        let d = &mut c.detection;
        for r in rows.clone() {
            d.n_faulty += self.faulty[r] as u64;
            d.n_diverged += self.diverged[r] as u64;
            d.n_alarm_within_deadline += self.in_time[r] as u64;
            // The engines count the exposure in steps and report steps · t_s.
            let steps = (self.exposure[r] / ts).round() as u32;
            d.exposure[self.false_alarm[r] as usize].add(steps, 1);
            let k_f = first_step_at(self.onset[r], ts);
            if let (true, Some(k)) = (self.faulty[r], self.diverged_step[r].filter(|&k| k >= k_f)) {
                c.lost_after_onset.add((k - k_f) as f64 * ts);
            }
            if let (true, Some(k)) = (self.detected[r], self.alarm_step[r]) {
                let k_f = first_step_at(self.onset[r], ts);
                d.delay[(self.isolation_correct[r] == Some(true)) as usize].add(k - k_f, 1);
            }
        }
        for (stats, col) in c.errors.iter_mut().zip(&self.errors) {
            match values_in(col, rows.clone()) {
                Some(values) => stats.add_all(values),
                None => each_value(col, rows.clone(), |_, x| stats.add(x)),
            }
        }
        each_value(self.post, rows.clone(), |r, err| {
            let (fa, faulty, det) = (self.false_alarm[r], self.faulty[r], self.detected[r]);
            let o = if fa {
                0
            } else if !faulty {
                1
            } else if det {
                2
            } else {
                3
            };
            c.n_post += 1;
            c.outcome_n[o] += 1;
            c.outcome_sum[o].add(err);
        });
        let mut terms = Vec::with_capacity(rows.len());
        for j in 0..6 {
            let steps = &self.z_steps;
            let (w, sq) = (&mut c.z_weight[j], &mut c.z_sq[j]);
            weighted_sum(self.z_rms[j], rows.clone(), steps, |n, rms| n * rms * rms, w, sq, &mut terms);
            let (w, sum) = (&mut c.lag_weight[j], &mut c.lag_sum[j]);
            weighted_sum(self.z_lag[j], rows.clone(), steps, |n, lag| n * lag, w, sum, &mut terms);
        }
    }
}

/// Adds `term(z_steps, value)` to `sum` and z_steps to `weight` for each
/// row of `rows` where `col` has a value: a column without nulls a column
/// at a time ([`ExactSum::add_all`], the terms gathered in `terms`).
fn weighted_sum(
    col: &Float64Chunked,
    rows: std::ops::Range<usize>,
    steps: &[u32],
    term: impl Fn(f64, f64) -> f64,
    weight: &mut u64,
    sum: &mut ExactSum,
    terms: &mut Vec<f64>,
) {
    let Some(values) = values_in(col, rows.clone()) else {
        return each_value(col, rows, |r, x| {
            *weight += steps[r] as u64;
            sum.add(term(steps[r] as f64, x));
        });
    };
    let steps = &steps[rows];
    *weight += steps.iter().map(|&n| n as u64).sum::<u64>();
    terms.clear();
    terms.extend(steps.iter().zip(values).map(|(&n, &x)| term(n as f64, x)));
    sum.add_all(terms);
}

/// The values of `rows` as a slice, where `col` is in one piece (as a run
/// builds it) and has no null among them: read without the iterator's
/// validity check per value.
fn values_in(col: &Float64Chunked, rows: std::ops::Range<usize>) -> Option<&[f64]> {
    let [_] = col.chunks().as_slice() else { return None };
    let array = col.downcast_iter().next()?;
    let clean = array.validity().is_none_or(|v| v.null_count_range(rows.start, rows.len()) == 0);
    clean.then(|| &array.values()[rows])
}

/// Calls `f(row, value)` for each row of `rows` where `col` has a value.
fn each_value(col: &Float64Chunked, rows: std::ops::Range<usize>, mut f: impl FnMut(usize, f64)) {
    match values_in(col, rows.clone()) {
        Some(values) => rows.zip(values).for_each(|(r, &x)| f(r, x)),
        None => {
            let part = col.slice(rows.start as i64, rows.len());
            rows.zip(part.iter()).for_each(|(r, x)| x.into_iter().for_each(|x| f(r, x)))
        }
    }
}

/// The runs of equal values of `cell` (rows in instance order): each cell
/// and its rows.
fn cell_runs(cell: &[u32]) -> impl Iterator<Item = (u32, std::ops::Range<usize>)> + '_ {
    let mut start = 0;
    std::iter::from_fn(move || {
        let &c = cell.get(start)?;
        let end = start + cell[start..].iter().take_while(|&&x| x == c).count();
        let run = (c, start..end);
        start = end;
        Some(run)
    })
}

/// The summary, made cell by cell as runs parts arrive in instance order:
/// a cell's row is made once a part of a later cell arrives (cells are
/// contiguous in instance order), so only the open cells are held.
pub struct SummaryTable<'a> {
    study: &'a Study,
    open: BTreeMap<u32, CellStats>,
    finished: FinishedCells,
}

impl<'a> SummaryTable<'a> {
    pub fn new(study: &'a Study) -> SummaryTable<'a> {
        SummaryTable { study, open: BTreeMap::new(), finished: FinishedCells::of(study) }
    }

    /// The identity columns a summary row starts with, after `cell`.
    fn identity_names(&self) -> Vec<String> {
        let mut v = vec!["case".to_string()];
        v.extend(self.study.sweep_keys.iter().cloned());
        v.extend(["rule", "fault_type", "h", "lambda"].map(String::from));
        v
    }

    /// Takes the next runs part (rows in instance order).
    pub fn push(&mut self, runs: &DataFrame) -> anyhow::Result<()> {
        let cols = PartColumns::of(runs)?;
        let Some(&first) = cols.cell.first() else { return Ok(()) };
        self.close_below(first)?;
        self.finished.check_open(first, "runs")?;
        let names = self.identity_names();
        let ts = self.study.context.ts;
        for (cell, rows) in cell_runs(&cols.cell) {
            let stats = match self.open.entry(cell) {
                std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::btree_map::Entry::Vacant(e) => {
                    let identity = runs.slice(rows.start as i64, 1).select(names.iter().map(|s| s.as_str()))?;
                    e.insert(CellStats::new(identity, self.study.replicates))
                }
            };
            cols.add_rows(rows, stats, ts);
        }
        let last = cols.cell.iter().copied().max().unwrap_or(first);
        self.close_below(last)
    }

    /// What a runs part holds where the study keeps no rows (`[output]
    /// runs = false`): for each cell of the runs part `runs`, one row with
    /// `cell`, the identity columns and `state`, the cell's statistics of
    /// those runs (postcard-encoded). [`SummaryTable::push_states`] takes
    /// them as [`SummaryTable::push`] takes the rows, to the same bytes.
    pub fn states_frame(&self, runs: &DataFrame) -> anyhow::Result<DataFrame> {
        let cols = PartColumns::of(runs)?;
        let names = self.identity_names();
        let (mut firsts, mut states) = (Vec::new(), Vec::new());
        for (_, rows) in cell_runs(&cols.cell) {
            let mut stats = CellStats::new(DataFrame::empty(), self.study.replicates);
            cols.add_rows(rows.clone(), &mut stats, self.study.context.ts);
            states.push(postcard::to_stdvec(&stats)?);
            firsts.push(rows.start as IdxSize);
        }
        let mut picked = vec!["cell"];
        picked.extend(names.iter().map(|s| s.as_str()));
        let mut frame = runs.select(picked)?.take(&IdxCa::from_vec("first".into(), firsts))?;
        let state = BinaryChunked::from_iter_values("state".into(), states.iter().map(|v| v.as_slice()));
        frame.with_column(state.into_column())?;
        Ok(frame)
    }

    /// Takes the next runs part of a study that keeps no rows (a
    /// [`SummaryTable::states_frame`], parts in instance order); returns
    /// how many of its runs lost control.
    pub fn push_states(&mut self, states: &DataFrame) -> anyhow::Result<u64> {
        let cells: Vec<u32> = states.column("cell")?.u32()?.into_no_null_iter().collect();
        let Some(&first) = cells.first() else { return Ok(0) };
        self.close_below(first)?;
        self.finished.check_open(first, "runs")?;
        let names = self.identity_names();
        let bytes = states.column("state")?.binary()?;
        let mut diverged = 0;
        for (i, (&cell, b)) in cells.iter().zip(bytes.iter()).enumerate() {
            let b = b.context("a cell's summary state is missing")?;
            let mut stats: CellStats = postcard::from_bytes(b).context("decoding a cell's summary state")?;
            diverged += stats.detection.n_diverged;
            match self.open.entry(cell) {
                std::collections::btree_map::Entry::Occupied(e) => e.into_mut().merge(&stats),
                std::collections::btree_map::Entry::Vacant(e) => {
                    stats.identity = states.slice(i as i64, 1).select(names.iter().map(|s| s.as_str()))?;
                    e.insert(stats);
                }
            }
        }
        let last = cells.iter().copied().max().unwrap_or(first);
        self.close_below(last)?;
        Ok(diverged)
    }

    /// Makes the rows of the open cells below `cell`.
    fn close_below(&mut self, cell: u32) -> anyhow::Result<()> {
        let ts = self.study.context.ts;
        self.finished.close_below(&mut self.open, cell, |c, stats| row(c, stats, ts))
    }

    /// The summary, one row per cell, sorted by cell.
    pub fn finish(mut self) -> anyhow::Result<DataFrame> {
        self.close_below(u32::MAX)?;
        self.finished.stack()
    }
}

/// One cell's summary row.
fn row(cell: u32, c: CellStats, ts: Real) -> PolarsResult<DataFrame> {
    let mut cols = vec![Column::new("cell".into(), [cell])];
    cols.extend(c.identity.columns().iter().cloned());
    let mut detection = DetectionColumns::default();
    detection.row(&c.detection, ts);
    cols.extend(detection.into_columns());
    let one = |name: String, v: Option<f64>| Column::new(name.into(), [v]);
    cols.push(one("loss_of_control_after_onset_median_s".into(), c.lost_after_onset.sketch.quantile(0.5)));
    for (name, s) in error_columns().into_iter().zip(&c.errors) {
        cols.push(one(format!("{name}_mean"), s.mean()));
        cols.push(one(format!("{name}_p95"), s.sketch.quantile(0.95)));
    }
    let over_post = |x: f64| (c.n_post > 0).then(|| x / c.n_post as f64);
    for (o, name) in OUTCOMES.iter().enumerate() {
        cols.push(one(format!("p_{name}"), over_post(c.outcome_n[o] as f64)));
        cols.push(one(format!("rms_err_post_xyz_share_{name}"), over_post(c.outcome_sum[o].value())));
    }
    for (j, ch) in CHANNELS.iter().enumerate() {
        let rms = (c.z_weight[j] > 0).then(|| (c.z_sq[j].value() / c.z_weight[j] as f64).sqrt());
        cols.push(one(format!("z_rms_{ch}"), rms));
        let lag = (c.lag_weight[j] > 0).then(|| c.lag_sum[j].value() / c.lag_weight[j] as f64);
        cols.push(one(format!("z_lag1_{ch}"), lag));
    }
    DataFrame::new(1, cols)
}
