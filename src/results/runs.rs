//! runs.parquet's rows (docs/MODEL.md §10.1): one per instance, its
//! identity, swept values, realised parameters and every outcome column,
//! built from a chunk's instances and outcomes.
//!
//! Block by block, not a pass per column over the whole chunk: an outcome
//! is 712 bytes, so a chunk's outcomes (46 MB at 65,536) outgrow the
//! cache, and a pass per column read each of them from memory once per
//! column. On 65,536 instances of studies/million_short.toml, one thread,
//! in a one-off harness timing both builders on the same outcomes, medians
//! of 25 interleaved pairs, three times: 35.3, 34.9 and 36.4 ms a
//! pass per column over the chunk (the builder before this module), 21.5,
//! 22.1 and 22.7 ms in blocks of 256 rows with the next block prefetched and
//! each column's values appended in one stretch (2-core AMD EPYC, 2026-12-24).

use polars::prelude::*;

use crate::Real;
use crate::model::faults::FaultKind;
use crate::model::instance::{Instance, Outcome, alarm_within_deadline};
use crate::results::aggregate::cell_identity;
use crate::results::table::{error_columns, z_columns};
use crate::study::{Drawable, Study};

/// One row per instance. `outcomes[i]` belongs to `instances[i]`. The two
/// groups of columns are filled side by side on the current rayon pool.
pub fn runs_frame(study: &Study, instances: &[Instance], outcomes: &[Outcome]) -> PolarsResult<DataFrame> {
    assert_eq!(instances.len(), outcomes.len());
    let n = outcomes.len();
    let blocks: Vec<_> = instances.chunks(BLOCK).zip(outcomes.chunks(BLOCK)).collect();
    let next = |k: usize| blocks.get(k + 1).copied().unwrap_or_default();
    let (identity, results) = rayon::join(
        || {
            let mut rows = IdentityRows::new(study, n);
            for (k, &(inst, o)) in blocks.iter().enumerate() {
                prefetch(next(k).0);
                prefetch(next(k).1);
                rows.extend(study, inst, o);
            }
            rows.columns(study)
        },
        || {
            let mut rows = OutcomeRows::new(n);
            for (k, &(_, o)) in blocks.iter().enumerate() {
                prefetch(next(k).1);
                rows.extend(o);
            }
            rows.columns()
        },
    );
    let mut cols = identity?;
    cols.extend(results);
    DataFrame::new(n, cols)
}

/// Rows filled at a time: 256 outcomes (180 KB) stay in a core's L2 cache
/// while each column takes its values (and each column is written in one
/// stretch per block).
const BLOCK: usize = 256;

/// The rows of the runs frame `runs` whose replicate is below `n`: what a
/// study with `[output] runs = { sample = N }` keeps.
pub fn first_replicates(runs: &DataFrame, n: u32) -> PolarsResult<DataFrame> {
    let keep = runs.column("replicate")?.u32()?.lt(n);
    runs.filter(&keep)
}

/// A column's values as they are appended block by block, and which of
/// them are null: a validity mask only once a null appears (a column without nulls
/// is taken as it is; the builder behind `from_iter_options` costs several
/// times more per value).
struct Values<T> {
    data: Vec<T>,
    valid: Option<Vec<bool>>,
}

impl<T: Copy + Default> Values<T> {
    fn new(n: usize) -> Values<T> {
        Values { data: Vec::with_capacity(n), valid: None }
    }

    fn extend(&mut self, values: impl Iterator<Item = T>) {
        self.data.extend(values);
        if let Some(mask) = self.valid.as_mut() {
            mask.resize(self.data.len(), true);
        }
    }

    /// Appends values or nulls: the values in one stretch, and the mask
    /// from a second reading only where there is a null (a push per value,
    /// with its checks, was most of the cost of the outcome columns).
    fn extend_opt<I: Iterator<Item = Option<T>> + Clone>(&mut self, values: I) {
        let start = self.data.len();
        let mut nulls = false;
        self.data.extend(values.clone().map(|v| {
            nulls |= v.is_none();
            v.unwrap_or_default()
        }));
        if nulls || self.valid.is_some() {
            let capacity = self.data.capacity();
            let mask = self.valid.get_or_insert_with(|| {
                let mut m = Vec::with_capacity(capacity);
                m.resize(start, true);
                m
            });
            mask.extend(values.map(|v| v.is_some()));
        }
    }
}

impl<T> Values<T> {
    fn column<N: PolarsNumericType<Native = T>>(self, name: &str) -> Column {
        let valid = self.valid.map(|m| m.into_iter().collect());
        ChunkedArray::<N>::from_vec_validity(name.into(), self.data, valid).into_column()
    }
}

/// runs.parquet's first columns as they fill: identity, swept values,
/// realised parameters, and the first alarm and what it means for the run.
struct IdentityRows {
    // Identity and realised parameters.
    index: Values<u32>,
    cell: Values<u32>,
    replicate: Values<u32>,
    rng_key: Values<u32>,
    h: Values<u32>,
    lambda: Values<Real>,
    /// Per row, which fault type of `kinds` (labels gathered at the end).
    kind_rows: Vec<IdxSize>,
    kinds: Vec<FaultKind>,
    /// Per row, the joint set's mask (8: a fault-free run).
    joint_rows: Vec<IdxSize>,
    fault_magnitude: Values<Real>,
    fault_onset: Values<Real>,
    payload: Values<Real>,
    noise_sigma_q1: Values<Real>,
    drawn_fields: Vec<&'static Drawable>,
    drawn: Vec<Values<Real>>,
    // The first alarm and what it means for the run.
    alarm_time: Values<Real>,
    alarm_step: Values<u32>,
    false_alarm: Vec<bool>,
    detected: Vec<bool>,
    detection_delay: Values<Real>,
    in_time: Vec<bool>,
    isolated_joint: Values<u32>,
    isolation_correct: Vec<Option<bool>>,
    switch_time: Values<Real>,
}

/// runs.parquet's outcome columns as they fill, after [`IdentityRows`]'s.
struct OutcomeRows {
    /// The error and torque columns ([`error_columns`]).
    errors: Vec<Values<Real>>,
    // Divergence, fault-free exposure and the residual consistency.
    diverged: Vec<bool>,
    diverged_step: Values<u32>,
    fault_free_exposure: Values<Real>,
    z_steps: Values<u32>,
    /// z_rms, then z_lag1, per channel ([`z_columns`]).
    z: Vec<Values<Real>>,
}

impl IdentityRows {
    fn new(study: &Study, n: usize) -> IdentityRows {
        let drawn_fields = study.drawn_fields();
        IdentityRows {
            index: Values::new(n),
            cell: Values::new(n),
            replicate: Values::new(n),
            rng_key: Values::new(n),
            h: Values::new(n),
            lambda: Values::new(n),
            kind_rows: Vec::with_capacity(n),
            kinds: Vec::new(),
            joint_rows: Vec::with_capacity(n),
            fault_magnitude: Values::new(n),
            fault_onset: Values::new(n),
            payload: Values::new(n),
            noise_sigma_q1: Values::new(n),
            drawn: drawn_fields.iter().map(|_| Values::new(n)).collect(),
            drawn_fields,
            alarm_time: Values::new(n),
            alarm_step: Values::new(n),
            false_alarm: Vec::with_capacity(n),
            detected: Vec::with_capacity(n),
            detection_delay: Values::new(n),
            in_time: Vec::with_capacity(n),
            isolated_joint: Values::new(n),
            isolation_correct: Vec::with_capacity(n),
            switch_time: Values::new(n),
        }
    }

    /// Appends the rows of `inst` and `o`, column by column: a block's
    /// instances and outcomes stay in cache while each column takes its
    /// values, and each column is written in one stretch.
    fn extend(&mut self, study: &Study, inst: &[Instance], o: &[Outcome]) {
        let ts = study.context.ts;
        let faulty = |i: &Instance| i.fault.kind != FaultKind::None;
        self.index.extend(o.iter().map(|r| r.index));
        self.cell.extend(o.iter().map(|r| r.cell));
        self.replicate.extend(o.iter().map(|r| r.replicate));
        // The random-number key: runs with equal keys met the same draws (paired).
        self.rng_key.extend(inst.iter().map(|i| i.rng_key));
        self.h.extend(inst.iter().map(|i| i.detector.h));
        self.lambda.extend(inst.iter().map(|i| i.detector.lambda));
        for i in inst {
            let kind = match self.kinds.iter().position(|&k| k == i.fault.kind) {
                Some(p) => p,
                None => {
                    self.kinds.push(i.fault.kind);
                    self.kinds.len() - 1
                }
            };
            self.kind_rows.push(kind as IdxSize);
        }
        self.joint_rows.extend(inst.iter().map(|i| if faulty(i) { (i.fault.joint_mask & 7) as IdxSize } else { 8 }));
        self.fault_magnitude.extend_opt(inst.iter().map(|i| faulty(i).then_some(i.fault.magnitude)));
        self.fault_onset.extend(inst.iter().map(|i| i.fault.onset));
        self.payload.extend(inst.iter().map(|i| i.plant.payload));
        self.noise_sigma_q1.extend(inst.iter().map(|i| i.noise_sigma[0]));
        for (column, d) in self.drawn.iter_mut().zip(&self.drawn_fields) {
            column.extend(inst.iter().map(d.get));
        }
        self.alarm_time.extend_opt(o.iter().map(|r| r.alarm_time));
        self.alarm_step.extend_opt(o.iter().map(|r| r.alarm_step));
        self.false_alarm.extend(o.iter().map(|r| r.false_alarm));
        self.detected.extend(o.iter().map(|r| r.detected));
        self.detection_delay.extend_opt(o.iter().map(|r| r.detection_delay));
        let in_time = |(i, r): (&Instance, &Outcome)| alarm_within_deadline(&i.fault, r.alarm_step, ts, study.deadline);
        self.in_time.extend(inst.iter().zip(o).map(in_time));
        self.isolated_joint.extend_opt(o.iter().map(|r| r.isolated_joint));
        self.isolation_correct.extend(o.iter().map(|r| r.isolation_correct));
        self.switch_time.extend_opt(o.iter().map(|r| r.switch_step.map(|k| k as Real * ts)));
    }

    /// The columns in runs.parquet's order.
    fn columns(self, study: &Study) -> PolarsResult<Vec<Column>> {
        // The cell's identity and rule: built once per cell of the chunk, then
        // gathered row by row (no string per row), by the cells already
        // gathered (the outcomes are not read again).
        let cells = &self.cell.data;
        let first = cells.iter().copied().min().unwrap_or(0);
        let last = cells.iter().copied().max().unwrap_or(0);
        let present: Vec<u32> = (first..=last).collect();
        let rows = IdxCa::from_vec("".into(), cells.iter().map(|&c| (c - first) as IdxSize).collect());
        let mut cols = vec![
            self.index.column::<UInt32Type>("index"),
            self.cell.column::<UInt32Type>("cell"),
            self.replicate.column::<UInt32Type>("replicate"),
            self.rng_key.column::<UInt32Type>("rng_key"),
        ];
        let mut per_cell = cell_identity(study, &present);
        per_cell.push(Column::new(
            "rule".into(),
            present.iter().map(|&c| study.cells[c as usize].rule_name()).collect::<Vec<&str>>(),
        ));
        for c in &per_cell {
            cols.push(c.take(&rows)?);
        }
        cols.push(self.h.column::<UInt32Type>("h"));
        cols.push(self.lambda.column::<Float64Type>("lambda"));
        // The fault's type and joints, likewise: a label per kind present and
        // per joint set, gathered row by row.
        let names: Vec<&str> = self.kinds.iter().map(|k| k.name()).collect();
        cols.push(Column::new("fault_type".into(), names).take(&IdxCa::from_vec("".into(), self.kind_rows))?);
        let labels: Vec<Option<String>> = (0..8).map(|m| Some(joints_label(m))).chain([None]).collect();
        cols.push(Column::new("fault_joints".into(), labels).take(&IdxCa::from_vec("".into(), self.joint_rows))?);
        cols.push(self.fault_magnitude.column::<Float64Type>("fault_magnitude"));
        cols.push(self.fault_onset.column::<Float64Type>("fault_onset"));
        cols.push(self.payload.column::<Float64Type>("payload"));
        cols.push(self.noise_sigma_q1.column::<Float64Type>("noise_sigma_q1"));
        // Each drawn arm, friction, noise or gain value under its field path
        // (`.drawn` added where a sweep already names that column).
        for (d, values) in self.drawn_fields.into_iter().zip(self.drawn) {
            let swept = study.sweep_keys.iter().any(|k| k == d.path);
            let name = if swept { format!("{}.drawn", d.path) } else { d.path.into() };
            cols.push(values.column::<Float64Type>(&name));
        }
        cols.extend([
            self.alarm_time.column::<Float64Type>("alarm_time"),
            self.alarm_step.column::<UInt32Type>("alarm_step"),
            flags("false_alarm", self.false_alarm),
            flags("detected", self.detected),
            self.detection_delay.column::<Float64Type>("detection_delay"),
            flags("alarm_within_deadline", self.in_time),
            self.isolated_joint.column::<UInt32Type>("isolated_joint"),
            BooleanChunked::from_iter(self.isolation_correct).with_name("isolation_correct".into()).into_column(),
            self.switch_time.column::<Float64Type>("switch_time"),
        ]);
        Ok(cols)
    }
}

impl OutcomeRows {
    fn new(n: usize) -> OutcomeRows {
        OutcomeRows {
            errors: error_columns().iter().map(|_| Values::new(n)).collect(),
            diverged: Vec::with_capacity(n),
            diverged_step: Values::new(n),
            fault_free_exposure: Values::new(n),
            z_steps: Values::new(n),
            z: z_columns().iter().map(|_| Values::new(n)).collect(),
        }
    }

    /// Appends the outcomes `o`, column by column ([`IdentityRows::extend`]).
    fn extend(&mut self, o: &[Outcome]) {
        let e = &mut self.errors;
        columns_of(&mut e[0..4], o, |r| &r.rms_err_pre);
        columns_of(&mut e[4..8], o, |r| &r.rms_err_post);
        columns_of(&mut e[8..12], o, |r| &r.max_err_post);
        columns_of(&mut e[12..16], o, |r| &r.rms_meas_err_post);
        columns_of(&mut e[16..19], o, |r| &r.tau_rms);
        columns_of(&mut e[19..22], o, |r| &r.tau_peak);
        columns_of(&mut e[22..25], o, |r| &r.tau_tv);
        self.diverged.extend(o.iter().map(|r| r.diverged));
        self.diverged_step.extend_opt(o.iter().map(|r| r.diverged_step));
        self.fault_free_exposure.extend(o.iter().map(|r| r.fault_free_exposure));
        self.z_steps.extend(o.iter().map(|r| r.z_steps));
        columns_of(&mut self.z[0..6], o, |r| &r.z_rms);
        columns_of(&mut self.z[6..12], o, |r| &r.z_lag1);
    }

    /// The columns in runs.parquet's order, after [`IdentityRows::columns`].
    fn columns(self) -> Vec<Column> {
        let mut cols = Vec::new();
        cols.extend(error_columns().iter().zip(self.errors).map(|(name, v)| v.column::<Float64Type>(name)));
        cols.extend([
            flags("diverged", self.diverged),
            self.diverged_step.column::<UInt32Type>("diverged_step"),
            self.fault_free_exposure.column::<Float64Type>("fault_free_exposure"),
            self.z_steps.column::<UInt32Type>("z_steps"),
        ]);
        cols.extend(z_columns().iter().zip(self.z).map(|(name, v)| v.column::<Float64Type>(name)));
        cols
    }
}

/// Asks the processor to bring `items` into its cache while the block
/// before them is filled: a pass per column over a block strides through
/// its outcomes, which the hardware prefetches less well than it streams
/// them (no effect off x86-64).
fn prefetch<T>(items: &[T]) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T1, _mm_prefetch};
        let start = items.as_ptr() as *const i8;
        for offset in (0..std::mem::size_of_val(items)).step_by(64) {
            // SAFETY: a prefetch hint reads nothing and cannot fault, and
            // every address lies within `items`.
            unsafe { _mm_prefetch::<_MM_HINT_T1>(start.add(offset)) };
        }
    }
}

fn flags(name: &str, values: Vec<bool>) -> Column {
    BooleanChunked::from_iter_values(name.into(), values.into_iter()).into_column()
}

/// Appends to each of `columns` its value of `field` (an array of the
/// same width) for each of the outcomes `o`.
fn columns_of<const N: usize>(
    columns: &mut [Values<Real>],
    o: &[Outcome],
    field: impl Fn(&Outcome) -> &[Option<Real>; N],
) {
    assert_eq!(columns.len(), N, "one column per value");
    for (j, column) in columns.iter_mut().enumerate() {
        column.extend_opt(o.iter().map(|r| field(r)[j]));
    }
}

fn joints_label(mask: u32) -> String {
    (0..3).filter(|j| mask & (1 << j) != 0).map(|j| (j + 1).to_string()).collect::<Vec<_>>().join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The values and nulls read back from `v`, as one vector of options.
    fn read_back(v: Values<u32>) -> Vec<Option<u32>> {
        let column = v.column::<UInt32Type>("x");
        column.u32().unwrap().iter().collect()
    }

    #[test]
    fn values_keep_every_null_wherever_it_falls_across_blocks() {
        let blocks: [&[Option<u32>]; 5] =
            [&[Some(1), Some(2)], &[Some(3)], &[None, Some(5), None], &[Some(7), Some(8)], &[None]];
        let mut v = Values::new(2);
        for b in blocks {
            v.extend_opt(b.iter().copied());
        }
        assert_eq!(read_back(v), blocks.concat());
        // A null in the first row, a null-free column, and nulls only.
        for rows in [vec![None, Some(1), Some(2)], vec![Some(4), Some(5)], vec![None, None]] {
            let mut v = Values::new(0);
            v.extend_opt(rows.iter().copied());
            let nulls = rows.iter().any(Option::is_none);
            assert_eq!(v.valid.is_some(), nulls, "a mask only where there is a null");
            assert_eq!(read_back(v), rows);
        }
    }

    #[test]
    fn plain_values_after_a_null_are_marked_valid() {
        let mut v = Values::new(4);
        v.extend_opt([Some(1), None].into_iter());
        v.extend([3, 4].into_iter());
        assert_eq!(read_back(v), vec![Some(1), None, Some(3), Some(4)]);
    }
}
