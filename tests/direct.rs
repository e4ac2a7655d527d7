//! The summary's and the detection table's statistics computed directly,
//! from every row at once through polars (what the tool did before its
//! tables streamed): the independent computation the streamed tables
//! (src/results/summary.rs, src/results/tally.rs) are held to.

use polars::prelude::*;
use scara_mc::results::stats::{clopper_pearson, garwood, paired_t, quantile_interval};
use scara_mc::results::table::{CHANNELS, error_columns, f64_column};
use scara_mc::study::Study;

/// A count or sum column as f64, a null (empty group) read as zero.
fn count_column(df: &DataFrame, name: &str) -> PolarsResult<Vec<f64>> {
    Ok(f64_column(df, name)?.into_iter().map(|v| v.unwrap_or(0.0)).collect())
}

/// Per cell: counts, false-alarm probability with its Clopper–Pearson
/// interval, false alarms per hour of fault-free exposure with its exact
/// (Garwood) Poisson interval, detection probability with its interval, delay mean /
/// median / p95, isolation accuracy, and mean / p95 of every error column.
/// Nulls (diverged runs, windows that do not apply) are left out of every
/// mean, never counted as NaN.
pub fn summary_frame(study: &Study, runs: &DataFrame) -> PolarsResult<DataFrame> {
    // (k_d − k_f) t_s of each faulty run that lost control at or after the onset.
    let ts = study.context.ts;
    let step: Vec<Option<u32>> = runs.column("diverged_step")?.u32()?.iter().collect();
    let onset: Vec<Option<f64>> = runs.column("fault_onset")?.f64()?.iter().collect();
    let faulty: Vec<bool> = runs.column("fault_type")?.str()?.iter().map(|t| t != Some("none")).collect();
    let lost_after: Vec<Option<f64>> = (0..runs.height())
        .map(|r| {
            let k_f = scara_mc::model::faults::first_step_at(onset[r]?, ts);
            step[r].filter(|&k| faulty[r] && k >= k_f).map(|k| (k - k_f) as f64 * ts)
        })
        .collect();
    let mut runs = runs.clone();
    runs.with_column(Column::new("__lost_after".into(), lost_after))?;
    let mut trailing = vec![col("__lost_after").median().alias("loss_of_control_after_onset_median_s")];
    for c in error_columns() {
        trailing.push(col(c.as_str()).mean().alias(format!("{c}_mean")));
        trailing.push(col(c.as_str()).quantile(lit(0.95), QuantileMethod::Linear).alias(format!("{c}_p95")));
    }
    // The post-fault true error split by outcome: P(outcome) × mean given it,
    // over the runs that have the column; the four shares add up to its mean.
    let err = col("rms_err_post_xyz");
    let has = err.clone().is_not_null();
    let n_has = has.clone().cast(DataType::Float64).sum();
    for (name, when) in outcome_classes() {
        let sel = has.clone().and(when);
        // No run with the column (all diverged): null, never NaN.
        let p = sel.clone().cast(DataType::Float64).sum() / n_has.clone();
        let share = err.clone().filter(sel).sum() / n_has.clone();
        trailing.push(p.fill_nan(lit(NULL)).alias(format!("p_{name}")));
        trailing.push(share.fill_nan(lit(NULL)).alias(format!("rms_err_post_xyz_share_{name}")));
    }
    // Residual consistency over the armed fault-free steps of the cell's
    // runs: the pooled RMS of z (√(Σ n_i rms_i² / Σ n_i)) and the
    // step-weighted mean of the runs' lag-1 autocorrelations.
    for c in CHANNELS {
        let (rms, lag, n) =
            (col(format!("z_rms_{c}")), col(format!("z_lag1_{c}")), col("z_steps").cast(DataType::Float64));
        let has = rms.clone().is_not_null();
        let weight = n.clone().filter(has.clone()).sum();
        let pooled = (n.clone() * rms.clone() * rms).filter(has).sum() / weight;
        trailing.push(pooled.sqrt().fill_nan(lit(NULL)).alias(format!("z_rms_{c}")));
        let has_lag = lag.clone().is_not_null();
        let lag_mean = (n.clone() * lag).filter(has_lag.clone()).sum() / n.filter(has_lag).sum();
        trailing.push(lag_mean.fill_nan(lit(NULL)).alias(format!("z_lag1_{c}")));
    }
    let mut leading = vec![col("case").first().alias("case")];
    leading.extend(study.sweep_keys.iter().map(|k| col(k.as_str()).first().alias(k.as_str())));
    leading.extend([col("rule").first(), col("fault_type").first(), col("h").first(), col("lambda").first()]);
    let faulty = col("fault_type").neq(lit("none"));
    let cells = runs.column("cell")?.u32()?;
    let one_cell = cells.min() == cells.max();
    detection_stats(runs.lazy(), &["cell"], one_cell, leading, faulty, trailing)
}

/// The detection statistics of the summary, per group of `keys` (sorted by
/// them): the `leading` aggregates (a cell's identity), the counts, every
/// probability and rate with its interval, the delay with its intervals,
/// isolation accuracy, then the `trailing` aggregates. `runs` holds the
/// outcome columns of runs.parquet (or of alarms.parquet); `faulty` says
/// which of its rows had a fault. With `one_group` (the caller knows that
/// every row has the same keys) the statistics are one selection over the
/// rows instead of a grouping: the same row, without gathering every column
/// by the group's row indices once per statistic.
pub fn detection_stats(
    runs: LazyFrame,
    keys: &[&str],
    one_group: bool,
    leading: Vec<Expr>,
    faulty: Expr,
    trailing: Vec<Expr>,
) -> PolarsResult<DataFrame> {
    const DELAYS: &str = "__delays";
    const EXPOSURES: &str = "__exposures";
    const EVENTS: &str = "__events";
    let mut aggs = leading;
    aggs.extend([
        len().cast(DataType::UInt32).alias("n_runs"),
        col("diverged").cast(DataType::UInt32).sum().alias("n_diverged"),
        col("false_alarm").cast(DataType::UInt32).sum().alias("n_false_alarm"),
        col("fault_free_exposure").sum().alias("fault_free_exposure_hours"),
        faulty.cast(DataType::UInt32).sum().alias("n_faulty"),
        col("detected").cast(DataType::UInt32).sum().alias("n_detected"),
        col("alarm_within_deadline").cast(DataType::UInt32).sum().alias("n_alarm_within_deadline"),
        col("detection_delay").mean().alias("delay_mean"),
        col("detection_delay").median().alias("delay_median"),
        col("detection_delay").quantile(lit(0.95), QuantileMethod::Linear).alias("delay_p95"),
        col("isolation_correct").cast(DataType::Float64).mean().alias("isolation_accuracy"),
    ]);
    // Whole columns, as lists: a list per group, or the one group's imploded.
    let list = |e: Expr| if one_group { e.implode(true) } else { e };
    aggs.extend([
        list(col("detection_delay").drop_nulls()).alias(DELAYS),
        list(col("fault_free_exposure")).alias(EXPOSURES),
        list(col("false_alarm")).alias(EVENTS),
    ]);
    aggs.extend(trailing);
    let grouped = if one_group {
        let mut exprs: Vec<Expr> = keys.iter().map(|k| col(*k).first()).collect();
        exprs.extend(aggs);
        runs.select(exprs)
    } else {
        let key_exprs: Vec<Expr> = keys.iter().map(|k| col(*k)).collect();
        runs.group_by(key_exprs).agg(aggs)
    };
    let mut df = grouped
        .with_column(col("fault_free_exposure_hours") / lit(3600.0))
        .sort(keys.iter().map(|k| k.to_string()).collect::<Vec<_>>(), SortMultipleOptions::default())
        .collect()?;

    let n_runs = count_column(&df, "n_runs")?;
    let n_fa = count_column(&df, "n_false_alarm")?;
    let hours = count_column(&df, "fault_free_exposure_hours")?;
    let n_faulty = count_column(&df, "n_faulty")?;
    let n_det = count_column(&df, "n_detected")?;
    let ratio = |x: f64, n: f64| (n > 0.0).then(|| x / n);
    let fa: Vec<_> = n_fa.iter().zip(&n_runs).map(|(&x, &n)| ratio(x, n)).collect();
    let fa_ci: Vec<_> = n_fa.iter().zip(&n_runs).map(|(&x, &n)| clopper_pearson(x, n, 0.95)).collect();
    let per_hour: Vec<_> = n_fa.iter().zip(&hours).map(|(&x, &h)| ratio(x, h)).collect();
    let per_hour_ci: Vec<_> = n_fa.iter().zip(&hours).map(|(&x, &h)| garwood(x, h, 0.95)).collect();
    let det: Vec<_> = n_det.iter().zip(&n_faulty).map(|(&x, &n)| ratio(x, n)).collect();
    let det_ci: Vec<_> = n_det.iter().zip(&n_faulty).map(|(&x, &n)| clopper_pearson(x, n, 0.95)).collect();
    let n_in_time = count_column(&df, "n_alarm_within_deadline")?;
    let in_time: Vec<_> = n_in_time.iter().zip(&n_runs).map(|(&x, &n)| ratio(x, n)).collect();
    let in_time_ci: Vec<_> = n_in_time.iter().zip(&n_runs).map(|(&x, &n)| clopper_pearson(x, n, 0.95)).collect();
    let finite = |v: f64| v.is_finite().then_some(v);
    // Loss of control, over every run, after n_diverged.
    let n_lost = count_column(&df, "n_diverged")?;
    let lost_ci: Vec<_> = n_lost.iter().zip(&n_runs).map(|(&x, &n)| clopper_pearson(x, n, 0.95)).collect();
    let lost_cols = [
        Column::new(
            "loss_of_control_prob".into(),
            n_lost.iter().zip(&n_runs).map(|(&x, &n)| ratio(x, n)).collect::<Vec<_>>(),
        ),
        Column::new("loss_of_control_prob_lo".into(), lost_ci.iter().map(|c| finite(c.0)).collect::<Vec<_>>()),
        Column::new("loss_of_control_prob_hi".into(), lost_ci.iter().map(|c| finite(c.1)).collect::<Vec<_>>()),
    ];
    let at = df.get_column_index("n_diverged").expect("aggregated above") + 1;
    for (i, c) in lost_cols.into_iter().enumerate() {
        df.insert_column(at + i, c)?;
    }
    let at = df.get_column_index("n_false_alarm").expect("aggregated above") + 1;
    let new_cols = [
        Column::new("false_alarm_prob".into(), fa),
        Column::new("false_alarm_prob_lo".into(), fa_ci.iter().map(|c| finite(c.0)).collect::<Vec<_>>()),
        Column::new("false_alarm_prob_hi".into(), fa_ci.iter().map(|c| finite(c.1)).collect::<Vec<_>>()),
        Column::new("false_alarms_per_hour".into(), per_hour),
        Column::new("false_alarms_per_hour_lo".into(), per_hour_ci.iter().map(|c| finite(c.0)).collect::<Vec<_>>()),
        Column::new("false_alarms_per_hour_hi".into(), per_hour_ci.iter().map(|c| finite(c.1)).collect::<Vec<_>>()),
        Column::new("detection_prob".into(), det),
        Column::new("detection_prob_lo".into(), det_ci.iter().map(|c| finite(c.0)).collect::<Vec<_>>()),
        Column::new("detection_prob_hi".into(), det_ci.iter().map(|c| finite(c.1)).collect::<Vec<_>>()),
        Column::new("alarm_within_deadline_prob".into(), in_time),
        Column::new("alarm_within_deadline_prob_lo".into(), in_time_ci.iter().map(|c| finite(c.0)).collect::<Vec<_>>()),
        Column::new("alarm_within_deadline_prob_hi".into(), in_time_ci.iter().map(|c| finite(c.1)).collect::<Vec<_>>()),
    ];
    for (i, c) in new_cols.into_iter().enumerate() {
        df.insert_column(at + i, c)?;
    }
    // Intervals for the delay: t for the mean, order statistics (distribution-free)
    // for the median and p95, per group over its detected runs.
    let groups = df.column(DELAYS)?.list()?.clone();
    let mut cell_delays: Vec<Vec<f64>> = Vec::with_capacity(groups.len());
    for g in groups.amortized_iter() {
        let v = match g {
            Some(s) => s.as_ref().cast(&DataType::Float64)?.f64()?.into_no_null_iter().collect(),
            None => Vec::new(),
        };
        cell_delays.push(v);
    }
    df.drop_in_place(DELAYS)?;
    // Time to the first false alarm: Kaplan–Meier median and a test of a
    // constant hazard (early against late armed time), per group.
    let (exposures, events) = (df.column(EXPOSURES)?.list()?.clone(), df.column(EVENTS)?.list()?.clone());
    // (Kaplan–Meier median, (early rate, late rate, p)) per group.
    type Survival = (Option<f64>, Option<(f64, f64, f64)>);
    let mut survival: Vec<Survival> = Vec::with_capacity(df.height());
    for (t, e) in exposures.amortized_iter().zip(events.amortized_iter()) {
        let (Some(t), Some(e)) = (t, e) else {
            survival.push((None, None));
            continue;
        };
        let t: Vec<f64> = t.as_ref().cast(&DataType::Float64)?.f64()?.iter().map(|v| v.unwrap_or(0.0)).collect();
        let e: Vec<bool> = e.as_ref().bool()?.iter().map(|v| v.unwrap_or(false)).collect();
        survival.push((scara_mc::results::stats::km_median(&t, &e), scara_mc::results::stats::hazard_split(&t, &e)));
    }
    df.drop_in_place(EXPOSURES)?;
    df.drop_in_place(EVENTS)?;
    let at = df.get_column_index("false_alarms_per_hour_hi").expect("inserted above") + 1;
    let hazard_cols = [
        Column::new("fa_km_median_s".into(), survival.iter().map(|s| s.0).collect::<Vec<_>>()),
        Column::new(
            "false_alarms_per_hour_early".into(),
            survival.iter().map(|s| s.1.map(|h| 3600.0 * h.0)).collect::<Vec<_>>(),
        ),
        Column::new(
            "false_alarms_per_hour_late".into(),
            survival.iter().map(|s| s.1.map(|h| 3600.0 * h.1)).collect::<Vec<_>>(),
        ),
        Column::new("hazard_constant_p".into(), survival.iter().map(|s| s.1.map(|h| h.2)).collect::<Vec<_>>()),
    ];
    for (i, c) in hazard_cols.into_iter().enumerate() {
        df.insert_column(at + i, c)?;
    }
    let mean: Vec<_> = cell_delays.iter().map(|d| paired_t(d, 0.95)).collect();
    let median: Vec<_> = cell_delays.iter().map(|d| quantile_interval(d, 0.5, 0.95)).collect();
    let p95: Vec<_> = cell_delays.iter().map(|d| quantile_interval(d, 0.95, 0.95)).collect();
    let at = df.get_column_index("delay_p95").expect("the summary has delay_p95") + 1;
    let delay_cols = [
        Column::new("delay_mean_lo".into(), mean.iter().map(|t| t.map(|t| t.lo)).collect::<Vec<_>>()),
        Column::new("delay_mean_hi".into(), mean.iter().map(|t| t.map(|t| t.hi)).collect::<Vec<_>>()),
        Column::new("delay_median_lo".into(), median.iter().map(|q| q.0).collect::<Vec<_>>()),
        Column::new("delay_median_hi".into(), median.iter().map(|q| q.1).collect::<Vec<_>>()),
        Column::new("delay_p95_lo".into(), p95.iter().map(|q| q.0).collect::<Vec<_>>()),
        Column::new("delay_p95_hi".into(), p95.iter().map(|q| q.1).collect::<Vec<_>>()),
    ];
    for (i, c) in delay_cols.into_iter().enumerate() {
        df.insert_column(at + i, c)?;
    }
    Ok(df)
}

/// The four outcomes of a run, mutually exclusive: a false alarm (any alarm
/// before the onset, or in a fault-free run), a quiet fault-free run, a
/// detection, a missed fault.
fn outcome_classes() -> [(&'static str, Expr); 4] {
    let faulty = col("fault_type").neq(lit("none"));
    let fa = col("false_alarm");
    [
        ("false_alarm", fa.clone()),
        ("fault_free", fa.clone().not().and(faulty.clone().not())),
        ("detected", col("detected")),
        ("missed", fa.not().and(faulty).and(col("detected").not())),
    ]
}
