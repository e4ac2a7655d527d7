//! The power table (`power.csv`, docs/MODEL.md §11.2): detection per fault
//! type and magnitude group, from an output folder's tables.

use std::collections::BTreeMap;
use std::path::Path;

use polars::prelude::*;

use crate::results::stats::{clopper_pearson, magnitude_bins};
use crate::results::table::{CellTable, RunColumns};

/// Swept fields the power table's key holds in other columns: the
/// magnitude in its groups, the rest as `fault_type`, `h` and `lambda`.
const GROUPED_ELSEWHERE: [&str; 4] = ["fault.magnitude", "fault.type", "detector.h", "detector.lambda"];

/// The power table of an output folder (power.csv): faulty runs grouped by
/// case, the swept fields other than those of [`GROUPED_ELSEWHERE`], then fault type, rule, h, λ and magnitude group (the distinct values of a
/// fault type when at most 12, else 8 log bins), with the runs, detections,
/// detection probability and its 95 % Clopper–Pearson interval, and the mean
/// and p95 delay. The identity comes from summary.parquet (per cell), the
/// magnitudes, detections and delays from runs.parquet column by column.
pub fn power_table(dir: &Path) -> anyhow::Result<Option<DataFrame>> {
    let cells = CellTable::read(dir)?;
    let kind = cells.strs("fault_type")?;
    if kind.iter().all(|k| k == "none") || !RunColumns::kept(dir) {
        return Ok(None);
    }
    let runs = RunColumns::read(&dir.join("runs.parquet"), &["fault_magnitude", "detected", "detection_delay"])?;
    let (cell, mag, detected, delay) =
        (&runs.cell, runs.get("fault_magnitude"), runs.get("detected"), runs.get("detection_delay"));
    // The key of a cell: everything that tells cells apart but the
    // magnitude, which is grouped on its own (columns named as in the
    // summary, one each).
    let swept: Vec<String> =
        cells.names().into_iter().filter(|n| n.contains('.') && !GROUPED_ELSEWHERE.contains(&n.as_str())).collect();
    let mut key_cols: Vec<String> = vec!["case".into()];
    key_cols.extend(swept.iter().cloned());
    key_cols.extend(["fault_type", "rule", "h", "lambda"].map(String::from));
    let labels: Vec<Vec<String>> = key_cols.iter().map(|n| cells.strs(n)).collect::<anyhow::Result<_>>()?;
    let key_of = |c: usize| -> Vec<String> { labels.iter().map(|l| l[c].clone()).collect() };
    let mut key_ids: BTreeMap<Vec<String>, usize> = BTreeMap::new();
    let mut cell_key = vec![usize::MAX; cells.len()];
    let mut first_cell = Vec::new();
    for c in 0..cells.len() {
        if kind[c] == "none" {
            continue;
        }
        let n = key_ids.len();
        let id = *key_ids.entry(key_of(c)).or_insert_with(|| {
            first_cell.push(c);
            n
        });
        cell_key[c] = id;
    }
    // Magnitude groups per fault type, over all its runs.
    let mut centre = vec![f64::NAN; cell.len()];
    let mut kinds: Vec<&String> = kind.iter().filter(|k| k.as_str() != "none").collect();
    kinds.sort();
    kinds.dedup();
    for k in kinds {
        let rows: Vec<usize> = (0..cell.len()).filter(|&r| kind[cell[r] as usize] == *k).collect();
        let (centres, bin) = magnitude_bins(&rows.iter().map(|&r| mag[r]).collect::<Vec<f64>>());
        for (r, b) in rows.into_iter().zip(bin) {
            centre[r] = centres.get(b).copied().unwrap_or(f64::NAN);
        }
    }
    // (key, magnitude) → runs, detections, delays.
    let mut groups: BTreeMap<(usize, u64), (f64, f64, Vec<f64>)> = BTreeMap::new();
    for r in 0..cell.len() {
        let id = cell_key[cell[r] as usize];
        if id == usize::MAX {
            continue;
        }
        let g = groups.entry((id, centre[r].to_bits())).or_default();
        g.0 += 1.0;
        g.1 += detected[r];
        if !delay[r].is_nan() {
            g.2.push(delay[r]);
        }
    }
    let mut rows: Vec<(usize, f64, f64, f64, Vec<f64>)> =
        groups.into_iter().map(|((id, m), (n, x, d))| (id, f64::from_bits(m), n, x, d)).collect();
    // Sorted by the key's fields (numbers as numbers), then magnitude.
    let sort_key = |id: usize| -> Vec<(f64, String)> {
        let k = key_of(first_cell[id]);
        k.into_iter().map(|v| (v.parse::<f64>().unwrap_or(f64::NAN), v)).collect()
    };
    rows.sort_by(|a, b| {
        let (ka, kb) = (sort_key(a.0), sort_key(b.0));
        for ((xa, sa), (xb, sb)) in ka.iter().zip(&kb) {
            let o = if xa.is_nan() || xb.is_nan() { sa.cmp(sb) } else { xa.total_cmp(xb) };
            if o != std::cmp::Ordering::Equal {
                return o;
            }
        }
        a.1.total_cmp(&b.1)
    });
    let mut cols: Vec<Column> = Vec::new();
    let summary_cells: Vec<usize> = rows.iter().map(|r| first_cell[r.0]).collect();
    for (i, name) in key_cols.iter().enumerate() {
        let numeric = ["h", "lambda"].contains(&name.as_str())
            || (swept.contains(name) && summary_cells.iter().all(|&c| labels[i][c].parse::<f64>().is_ok()));
        if numeric {
            let v: Vec<f64> = summary_cells.iter().map(|&c| labels[i][c].parse::<f64>().unwrap_or(f64::NAN)).collect();
            cols.push(Column::new(name.as_str().into(), v));
        } else {
            let v: Vec<String> = summary_cells.iter().map(|&c| labels[i][c].clone()).collect();
            cols.push(Column::new(name.as_str().into(), v));
        }
    }
    let quantile = |d: &[f64], q: f64| -> Option<f64> {
        if d.is_empty() {
            return None;
        }
        let mut s = d.to_vec();
        s.sort_by(f64::total_cmp);
        let pos = q * (s.len() - 1) as f64;
        let (i, f) = (pos.floor() as usize, pos - pos.floor());
        Some(if i + 1 < s.len() { s[i] + f * (s[i + 1] - s[i]) } else { s[i] })
    };
    cols.push(Column::new("magnitude".into(), rows.iter().map(|r| r.1).collect::<Vec<f64>>()));
    cols.push(Column::new("n_runs".into(), rows.iter().map(|r| r.2 as u32).collect::<Vec<u32>>()));
    cols.push(Column::new("n_detected".into(), rows.iter().map(|r| r.3 as u32).collect::<Vec<u32>>()));
    cols.push(Column::new(
        "delay_mean".into(),
        rows.iter().map(|r| (!r.4.is_empty()).then(|| r.4.iter().sum::<f64>() / r.4.len() as f64)).collect::<Vec<_>>(),
    ));
    cols.push(Column::new("delay_p95".into(), rows.iter().map(|r| quantile(&r.4, 0.95)).collect::<Vec<_>>()));
    let (p, (lo, hi)): (Vec<f64>, (Vec<f64>, Vec<f64>)) =
        rows.iter().map(|r| (r.3 / r.2, clopper_pearson(r.3, r.2, 0.95))).unzip();
    cols.push(Column::new("detection_prob".into(), p));
    cols.push(Column::new("detection_prob_lo".into(), lo));
    cols.push(Column::new("detection_prob_hi".into(), hi));
    Ok(Some(DataFrame::new(rows.len(), cols)?))
}
