//! Per-instance outcome tables and their per-cell summary, through polars
//! (docs/MODEL.md §10 and §11), and the Parquet/CSV readers and writers the
//! other result modules use.

use polars::prelude::*;

use crate::model::faults::FaultKind;
use crate::model::instance::Instance;
use crate::results::stats::newcombe_difference;
use crate::results::table::f64_column;
use crate::results::text::{WIDTH, fit};
use crate::results::warnings::{Kind, Warning};
use crate::study::{Study, value_label};

/// The case and the swept values of each of `cells` (one row each): the
/// columns that say which cell a row belongs to.
pub fn cell_identity(study: &Study, cells: &[u32]) -> Vec<Column> {
    let mut out = vec![Column::new(
        "case".into(),
        cells.iter().map(|&c| study.cells[c as usize].case.as_str()).collect::<Vec<&str>>(),
    )];
    for (i, key) in study.sweep_keys.iter().enumerate() {
        let values: Vec<&toml::Value> = cells.iter().map(|&c| &study.cells[c as usize].swept[i].1).collect();
        let numeric = values.iter().all(|v| v.is_integer() || v.is_float());
        if numeric {
            let xs: Vec<f64> =
                values.iter().map(|v| v.as_float().unwrap_or_else(|| v.as_integer().unwrap() as f64)).collect();
            out.push(Column::new(key.as_str().into(), xs));
        } else {
            out.push(Column::new(key.as_str().into(), values.iter().map(|v| value_label(v)).collect::<Vec<String>>()));
        }
    }
    out
}

/// One row per cell: `cell`, its identity ([`cell_identity`]), `rule` and `fault_type`.
pub fn cells_frame(study: &Study) -> PolarsResult<DataFrame> {
    let cells: Vec<u32> = (0..study.cells.len() as u32).collect();
    let mut cols = vec![Column::new("cell".into(), cells.clone())];
    cols.extend(cell_identity(study, &cells));
    cols.push(Column::new(
        "rule".into(),
        study.cells.iter().map(|c| c.rule_name().to_string()).collect::<Vec<String>>(),
    ));
    cols.push(Column::new(
        "fault_type".into(),
        cells.iter().map(|&c| study.instance(study.index_of(c, 0)).fault.kind.name().to_string()).collect::<Vec<_>>(),
    ));
    DataFrame::new(cells.len(), cols)
}

/// A count or sum column as f64, a null (empty group) read as zero.
fn count_column(df: &DataFrame, name: &str) -> PolarsResult<Vec<f64>> {
    Ok(f64_column(df, name)?.into_iter().map(|v| v.unwrap_or(0.0)).collect())
}

/// Each cell's fault-free partner: the one fault-free cell whose instances
/// are its own but for the fault (compared on the first replicate with the
/// fault, the drawn payload and the identity fields cleared, and the other
/// drawn fields compared by their distributions); None where the group has
/// no fault-free cell or several.
pub fn fault_free_partners(study: &Study) -> Vec<Option<u32>> {
    let first: Vec<Instance> = (0..study.cells.len() as u32).map(|c| study.instance(study.index_of(c, 0))).collect();
    let key = |i: usize| {
        let mut x = first[i];
        x.fault = crate::model::faults::FaultParams::none(0.0, 0);
        x.gains.oracle_step = None;
        x.plant.payload = 0.0;
        (x.index, x.cell, x.replicate, x.rng_key) = (0, 0, 0, 0);
        study.without_draws(i, x)
    };
    let keys: Vec<(Instance, String)> = (0..first.len()).map(key).collect();
    // Fault-free cells bucketed by a hash of their key, so a study of many
    // cells is not compared all against all (a -0.0 written where another
    // cell has 0.0 would hash apart: such cells are then not paired).
    let hash = |x: &(Instance, String)| {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        format!("{x:?}").hash(&mut h);
        h.finish()
    };
    let mut free: std::collections::HashMap<u64, Vec<usize>> = Default::default();
    for (j, x) in first.iter().enumerate() {
        if x.fault.kind == FaultKind::None {
            free.entry(hash(&keys[j])).or_default().push(j);
        }
    }
    (0..study.cells.len())
        .map(|i| {
            let k = &keys[i];
            let bucket = free.get(&hash(k)).map_or(&[][..], |v| &v[..]);
            let mut found = bucket.iter().copied().filter(|&j| keys[j] == *k);
            match (found.next(), found.next()) {
                (Some(j), None) => Some(j as u32),
                _ => None,
            }
        })
        .collect()
}

/// Adds `excess_detection_prob` (with `_lo`, `_hi`) after
/// `alarm_within_deadline_prob_hi`: a faulty row's probability of an alarm
/// within [t_f, t_f + D] minus that of its fault-free partner's row with the
/// same `keys` (the same window's false-alarm baseline), so late false alarms
/// are not counted as detections. The interval is Newcombe's for two
/// independent proportions (conservative under the positive pairing of
/// common random numbers). Null for fault-free rows and rows without a partner.
pub fn add_excess_detection(df: &mut DataFrame, study: &Study, keys: &[&str]) -> PolarsResult<()> {
    let partners = fault_free_partners(study);
    let cells: Vec<Option<u32>> = df.column("cell")?.u32()?.iter().collect();
    let key_cols: Vec<Vec<Option<f64>>> = keys.iter().map(|k| f64_column(df, k)).collect::<PolarsResult<_>>()?;
    let x = count_column(df, "n_alarm_within_deadline")?;
    let n = count_column(df, "n_runs")?;
    let row_key = |i: usize| -> Vec<Option<u64>> { key_cols.iter().map(|c| c[i].map(f64::to_bits)).collect() };
    let mut index: std::collections::HashMap<(u32, Vec<Option<u64>>), usize> = Default::default();
    for (i, c) in cells.iter().enumerate() {
        if let Some(c) = c {
            index.insert((*c, row_key(i)), i);
        }
    }
    let mut cols: [Vec<Option<f64>>; 3] = Default::default();
    for (i, c) in cells.iter().enumerate() {
        let base = c
            .and_then(|c| partners[c as usize].filter(|&p| p != c))
            .and_then(|p| index.get(&(p, row_key(i))).copied())
            .filter(|&j| n[i] > 0.0 && n[j] > 0.0);
        let (d, lo, hi) = match base {
            Some(j) => {
                let (lo, hi) = newcombe_difference(x[i], n[i], x[j], n[j], 0.95);
                (Some(x[i] / n[i] - x[j] / n[j]), Some(lo), Some(hi))
            }
            None => (None, None, None),
        };
        cols[0].push(d);
        cols[1].push(lo);
        cols[2].push(hi);
    }
    let at = df.get_column_index("alarm_within_deadline_prob_hi").expect("a detection table") + 1;
    for (k, (name, v)) in ["excess_detection_prob", "excess_detection_prob_lo", "excess_detection_prob_hi"]
        .into_iter()
        .zip(cols)
        .enumerate()
    {
        df.insert_column(at + k, Column::new(name.into(), v))?;
    }
    Ok(())
}

/// Where false alarms per hour mislead: the hazard is not constant.
fn hazard_warnings(study: &Study, summary: &DataFrame) -> anyhow::Result<Vec<Warning>> {
    let p = f64_column(summary, "hazard_constant_p")?;
    let (early, late) =
        (f64_column(summary, "false_alarms_per_hour_early")?, f64_column(summary, "false_alarms_per_hour_late")?);
    let mut out = Vec::new();
    for r in 0..summary.height() {
        if let (Some(p), Some(a), Some(b)) = (p[r], early[r], late[r])
            && p < 0.01
        {
            out.push(Warning {
                kind: Kind::Hazard,
                cell: study.cell_label(r),
                text: format!(
                    "the false-alarm hazard is not constant (first half of the armed time {a:.3} per hour, second half {b:.3}; p = {p:.2e}): false alarms per hour depend on which part of the episode is watched"
                ),
            });
        }
    }
    Ok(out)
}

/// The range of a fault-free cell's z RMS (per channel) inside which λ
/// reads as "λ standard deviations", and the largest lag-1
/// autocorrelation that still lets h successive steps count as h pieces
/// of evidence (docs/MODEL.md §11.1).
pub const Z_RMS_RANGE: [f64; 2] = [0.8, 1.25];
pub const Z_LAG1_MAX: f64 = 0.3;

/// Where λ does not mean what it says: a fault-free cell of a rule on z
/// whose residual, in units of σ̂_r, is far from unit RMS or far from white.
/// Names the worst channel of each and both remedies.
fn consistency_warnings(study: &Study, summary: &DataFrame) -> anyhow::Result<Vec<Warning>> {
    let channels = crate::results::table::CHANNELS;
    let rms: Vec<Vec<Option<f64>>> =
        channels.iter().map(|c| f64_column(summary, &format!("z_rms_{c}"))).collect::<PolarsResult<_>>()?;
    let lag: Vec<Vec<Option<f64>>> =
        channels.iter().map(|c| f64_column(summary, &format!("z_lag1_{c}"))).collect::<PolarsResult<_>>()?;
    let (kind, rule) =
        (crate::results::table::strs(summary, "fault_type")?, crate::results::table::strs(summary, "rule")?);
    let mut out = Vec::new();
    for r in 0..summary.height() {
        if kind[r] != "none" || rule[r] == "classifier" {
            continue;
        }
        let worst = |v: &[Vec<Option<f64>>], bad: &dyn Fn(f64) -> f64| {
            (0..channels.len()).filter_map(|c| v[c][r].map(|x| (c, x))).max_by(|a, b| bad(a.1).total_cmp(&bad(b.1)))
        };
        let far = |x: f64| x.ln().abs();
        let (Some((cr, xr)), Some((cl, xl))) = (worst(&rms, &far), worst(&lag, &|x| x)) else { continue };
        let rms_off = !(Z_RMS_RANGE[0]..=Z_RMS_RANGE[1]).contains(&xr);
        if !rms_off && xl <= Z_LAG1_MAX {
            continue;
        }
        out.push(Warning {
            kind: Kind::Residual,
            cell: study.cell_label(r),
            text: format!(
                "its fault-free residual is not unit white noise in units of σ̂_r (z RMS {xr:.2} on {}, lag-1 {xl:.2} on {}; unit white noise reads 1 and 0), so λ is not in standard deviations of this cell's residual: calibrate λ on this study ([evaluate], then λ*(h) in calibration.csv){}",
                channels[cr],
                channels[cl],
                if rms_off {
                    ", or set residual.sigma_r = \"at_noise\" to measure σ̂_r at the cell's noise"
                } else {
                    ""
                }
            ),
        });
    }
    Ok(out)
}

/// Every warning the summary gives (hazard, residual consistency).
pub fn summary_warnings(study: &Study, summary: &DataFrame) -> anyhow::Result<Vec<Warning>> {
    let mut out = hazard_warnings(study, summary)?;
    out.extend(consistency_warnings(study, summary)?);
    Ok(out)
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.prec$}"),
        _ => "-".into(),
    }
}

/// The summary rows (and warnings) printed to the terminal; the rest are
/// in the files, and the printout says so.
pub const PRINTED_ROWS: usize = 40;

/// A compact text table of the summary, one line per cell (the first
/// [`PRINTED_ROWS`]), no line wider than [`WIDTH`]: where a cell's label
/// does not fit beside its numbers, it gets a line of its own above them.
pub fn format_summary(study: &Study, summary: &DataFrame) -> anyhow::Result<String> {
    let get = |name: &str| f64_column(summary, name);
    // Errors are kept in m and printed in mm, as the report shows them.
    let mm = |v: Vec<Option<f64>>| -> Vec<Option<f64>> { v.into_iter().map(|x| x.map(|m| m * 1e3)).collect() };
    let cells: Vec<u32> = summary.column("cell")?.u32()?.iter().map(|v| v.unwrap_or(0)).collect();
    let cols = [
        ("n", get("n_runs")?, 0),
        ("lost %", get("loss_of_control_prob")?.into_iter().map(|p| p.map(|p| 100.0 * p)).collect(), 1),
        ("P(FA)", get("false_alarm_prob")?, 3),
        ("FA/h", get("false_alarms_per_hour")?, 1),
        ("P(det)", get("detection_prob")?, 3),
        ("delay s", get("delay_mean")?, 3),
        ("isol", get("isolation_accuracy")?, 3),
        ("pre mm", mm(get("rms_err_pre_xyz_mean")?), 3),
        ("post mm", mm(get("rms_err_post_xyz_mean")?), 3),
        ("TV τ1 N·m", get("tau_tv_q1_mean")?, 2),
    ];
    let labels: Vec<String> = cells.iter().map(|&c| study.cell_label(c as usize)).collect();
    let numbers = |row: usize| -> String {
        cols.iter()
            .map(|(name, v, p)| format!(" {:>w$}", fmt_opt(v[row], *p), w = name.chars().count().max(8)))
            .collect()
    };
    let header: String =
        cols.iter().map(|(name, _, _)| format!(" {name:>w$}", w = name.chars().count().max(8))).collect();
    let w0 = labels.iter().map(|l| l.chars().count()).max().unwrap_or(4).max(4);
    let beside = w0 + header.chars().count() <= WIDTH;
    let mut out = String::new();
    if beside {
        out += &format!("{:<w0$}{header}\n", "cell");
    } else {
        out += &format!("cell (its label on the line above its numbers)\n    {header}\n");
    }
    for (row, label) in labels.iter().enumerate().take(PRINTED_ROWS) {
        if beside {
            out += &format!("{label:<w0$}{}\n", numbers(row));
        } else {
            out += &format!("{}\n    {}\n", fit(label), numbers(row));
        }
    }
    if labels.len() > PRINTED_ROWS {
        out.push_str(&format!(
            "… {} more cells (of {}): every row is in summary.csv and summary.parquet\n",
            labels.len() - PRINTED_ROWS,
            labels.len()
        ));
    }
    Ok(out)
}

/// The share of a cell's runs that loses control from which `run` names it
/// first.
pub const LOST_CONTROL_NAMED: f64 = 0.05;

/// Per case, the cells where at least [`LOST_CONTROL_NAMED`] of the runs
/// lose control (true error past MODEL.md §10.2's bound): the pooled share
/// with its Clopper–Pearson interval, in how many of the case's cells, and
/// how long after the onset (the cells' medians). A lost run has no
/// post-fault error or torque: it is an outcome, never a gap.
pub fn loss_of_control_lines(summary: &DataFrame) -> anyhow::Result<Vec<String>> {
    let case = crate::results::table::strs(summary, "case")?;
    let (n, lost) = (f64_column(summary, "n_runs")?, f64_column(summary, "n_diverged")?);
    let after = f64_column(summary, "loss_of_control_after_onset_median_s")?;
    let cases = crate::results::table::distinct(&case);
    let mut lines = Vec::new();
    for c in cases {
        let of: Vec<usize> = (0..summary.height()).filter(|&r| &case[r] == c).collect();
        let share = |r: usize| lost[r].unwrap_or(0.0) / n[r].unwrap_or(0.0).max(1.0);
        let named: Vec<usize> = of.iter().copied().filter(|&r| share(r) >= LOST_CONTROL_NAMED).collect();
        if named.is_empty() {
            continue;
        }
        let (x, m): (f64, f64) =
            named.iter().fold((0.0, 0.0), |(x, m), &r| (x + lost[r].unwrap_or(0.0), m + n[r].unwrap_or(0.0)));
        let (lo, hi) = crate::results::stats::clopper_pearson(x, m, 0.95);
        let cells = match (named.len(), of.len()) {
            (1, 1) => "in its one cell".to_string(),
            (k, all) if k == all => format!("in every one of its {all} cells"),
            (k, all) => format!("in {k} of its {all} cells"),
        };
        let mut medians: Vec<f64> = named.iter().filter_map(|&r| after[r]).collect();
        medians.sort_by(f64::total_cmp);
        let when = match (medians.first(), medians.last()) {
            (Some(a), Some(b)) if (b - a).abs() < 0.05 => format!(", {a:.1} s after onset (median)"),
            (Some(a), Some(b)) => format!(", {a:.1}–{b:.1} s after onset (the cells' medians)"),
            _ => String::new(),
        };
        lines.extend(crate::results::text::wrap(
            &format!("lost control: {c}: {} of runs {cells}{when}", crate::results::text::percent(x / m, lo, hi)),
            4,
        ));
    }
    if !lines.is_empty() {
        lines.push(
            "  (true error past the divergence bound; such runs count in loss_of_control_prob, not in the error means)"
                .into(),
        );
    }
    Ok(lines)
}
