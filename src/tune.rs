//! `scara-mc tune STUDY --out DIR`: the study's fault-free cell on a
//! log-spaced grid of M̄ inside the range that keeps the time-delay
//! estimate stable (docs/MODEL.md §5), all values on the same replicates
//! (common random numbers); per value the RMS true error before the onset
//! and the torque's total variation with 95 % intervals, and loss of
//! control; the Pareto front of the two, and the value to write into the
//! study. Writes DIR/tune.csv (the summary's rows with these columns).

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use polars::prelude::*;

use crate::Real;
use crate::engine::Backend;
use crate::results::ledger::{Check, Inputs};
use crate::results::stats::{clopper_pearson, t_interval};
use crate::results::table::{f64_column, read_parquet, write_csv};
use crate::results::text::{self, Table};
use crate::runner::{self, RunOptions};
use crate::study::{Study, number_label, per_joint_label, round_significant, tuning_text};

/// The field `tune` varies (the only one so far).
pub const FIELD: &str = "controller.mbar";

pub use crate::results::folder::TUNE_CSV;

/// What `tune` is asked.
pub struct TuneRequest {
    pub study: PathBuf,
    pub out: PathBuf,
    /// Values on the grid (the study's own M̄ is added where it is inside).
    pub values: usize,
    pub replicates: Option<u32>,
    pub backend: Backend,
    pub threads: usize,
    pub force: bool,
    pub progress: bool,
}

/// One value of the grid, summarised.
pub struct Tuned {
    pub mbar: [Real; 3],
    /// M̄ over the study's own.
    pub scale: Real,
    pub n: usize,
    pub lost: usize,
    pub lost_interval: (f64, f64),
    /// Mean and 95 % t interval over the runs that kept control.
    pub error: Option<(f64, f64, f64)>,
    pub torque_tv: Option<(f64, f64, f64)>,
    pub pareto: bool,
}

/// The grid's scales: `values` log-spaced over [c̄/100, 0.9 c̄], and 1 (the
/// study's own M̄) where it lies inside (c̄ > 1).
pub fn scales(limit: Real, values: usize) -> Vec<Real> {
    let (lo, hi) = (limit / 100.0, 0.9 * limit);
    let n = values.max(2);
    let mut out: Vec<Real> = (0..n).map(|i| lo * (hi / lo).powf(i as Real / (n - 1) as Real)).collect();
    out = out.into_iter().map(|c| round_significant(c, 3)).collect();
    if limit > 1.0 && !out.contains(&1.0) {
        out.push(1.0);
    }
    out.sort_by(Real::total_cmp);
    out.dedup();
    out
}

/// Runs the tuning study and summarises it; the lines to print.
pub fn tune(req: &TuneRequest) -> anyhow::Result<Vec<String>> {
    let file = req.study.display().to_string();
    let source = crate::io::read_input_text(&req.study, crate::io::MAX_STUDY_BYTES)
        .map_err(|e| crate::error::InputError::unreadable(&file, &e))?;
    let base_dir = req.study.parent().map(Path::to_path_buf).unwrap_or_default();
    let stem = req.study.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    // The range comes from a probe of the cell at its own M̄, parsed only:
    // σ̂_r's validation runs (Study::measure_sigma_r) would lose control at
    // an M̄ outside it.
    let (probe, _) = tuning_text(&source, &file, None, Some(1))?;
    let (mbar, limit) = Study::parse(&probe, &file, &base_dir, &stem)?.mbar_range();
    let Some(limit) = limit else {
        bail!(
            "no multiple of controller.mbar = {:?} keeps the time-delay estimate stable along this study's reference (MODEL.md §5): give the joints M̄ in the proportions of the arm's inertia",
            mbar
        );
    };
    let grid: Vec<Real> = scales(limit, req.values);
    let values: Vec<[Real; 3]> = grid.iter().map(|c| mbar.map(|m| round_significant(m * c, 3))).collect();
    let (text, from) = tuning_text(&source, &file, Some(&values), req.replicates)?;
    let tuning = Study::from_text(&text, &file, &base_dir, &stem)?;
    let opts = RunOptions {
        threads: req.threads,
        force: req.force,
        progress: req.progress,
        estimate: true,
        quiet: !req.progress,
        ..RunOptions::new(req.backend.clone(), req.out.clone())
    };
    runner::run_study(&tuning, &opts)?;
    let mut inputs = Inputs::open(&req.out, &["runs.parquet", "summary.parquet"], Check::Verify)?;
    let tuned = summarise(&req.out, &values, mbar)?;
    write_table(&req.out, &tuned)?;
    inputs.record(&[req.out.join(TUNE_CSV)], "tune")?;
    Ok(lines(&tuned, limit, mbar, &from, &req.out))
}

/// Per value (cell): runs, losses, and the two columns' means with intervals.
fn summarise(dir: &Path, values: &[[Real; 3]], own: [Real; 3]) -> anyhow::Result<Vec<Tuned>> {
    let runs =
        read_parquet(&dir.join("runs.parquet")).with_context(|| format!("reading {}/runs.parquet", dir.display()))?;
    let cell: Vec<u32> = runs.column("cell")?.u32()?.into_no_null_iter().collect();
    let lost: Vec<bool> = runs.column("diverged")?.bool()?.iter().map(|v| v == Some(true)).collect();
    let err = f64_column(&runs, "rms_err_pre_xyz")?;
    let tv: Vec<[Option<f64>; 3]> = {
        let cols: Vec<Vec<Option<f64>>> =
            (1..=3).map(|j| f64_column(&runs, &format!("tau_tv_q{j}"))).collect::<PolarsResult<_>>()?;
        (0..runs.height()).map(|r| [cols[0][r], cols[1][r], cols[2][r]]).collect()
    };
    let mut out = Vec::new();
    for (c, &mbar) in values.iter().enumerate() {
        let rows: Vec<usize> = (0..runs.height()).filter(|&r| cell[r] == c as u32).collect();
        let kept: Vec<usize> = rows.iter().copied().filter(|&r| !lost[r]).collect();
        let mean_ci = |xs: Vec<f64>| -> Option<(f64, f64, f64)> {
            let n = xs.len() as u64;
            let mean = xs.iter().sum::<f64>() / n.max(1) as f64;
            let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n.max(2) - 1) as f64;
            (n > 0).then(|| t_interval(n, mean, var, 0.95).map_or((mean, mean, mean), |t| (mean, t.lo, t.hi)))
        };
        let e: Vec<f64> = kept.iter().filter_map(|&r| err[r]).collect();
        let t: Vec<f64> = kept.iter().filter_map(|&r| tv[r].iter().copied().sum::<Option<f64>>()).collect();
        let n_lost = rows.len() - kept.len();
        out.push(Tuned {
            mbar,
            scale: mbar[0] / own[0],
            n: rows.len(),
            lost: n_lost,
            lost_interval: clopper_pearson(n_lost as f64, rows.len() as f64, 0.95),
            error: mean_ci(e),
            torque_tv: mean_ci(t),
            pareto: false,
        });
    }
    // The Pareto front: values that lose no run and no other such value
    // beats on both the error and the torque variation.
    let ok = |t: &Tuned| t.lost == 0 && t.error.is_some() && t.torque_tv.is_some();
    let points: Vec<(usize, f64, f64)> = out
        .iter()
        .enumerate()
        .filter(|(_, t)| ok(t))
        .map(|(i, t)| (i, t.error.unwrap().0, t.torque_tv.unwrap().0))
        .collect();
    for &(i, e, v) in &points {
        out[i].pareto = !points.iter().any(|&(j, e2, v2)| j != i && e2 <= e && v2 <= v && (e2 < e || v2 < v));
    }
    Ok(out)
}

fn write_table(dir: &Path, tuned: &[Tuned]) -> anyhow::Result<()> {
    let mut summary = read_parquet(&dir.join("summary.parquet"))?;
    let get = |f: fn(&Tuned) -> Option<f64>| tuned.iter().map(f).collect::<Vec<_>>();
    let columns = [
        ("mbar_scale", get(|t| Some(t.scale))),
        ("rms_err_pre_xyz_mean_kept", get(|t| t.error.map(|e| e.0))),
        ("rms_err_pre_xyz_mean_kept_lo", get(|t| t.error.map(|e| e.1))),
        ("rms_err_pre_xyz_mean_kept_hi", get(|t| t.error.map(|e| e.2))),
        ("tau_tv_sum_mean", get(|t| t.torque_tv.map(|e| e.0))),
        ("tau_tv_sum_mean_lo", get(|t| t.torque_tv.map(|e| e.1))),
        ("tau_tv_sum_mean_hi", get(|t| t.torque_tv.map(|e| e.2))),
    ];
    for (name, v) in columns {
        summary.with_column(Column::new(name.into(), v))?;
    }
    summary.with_column(Column::new("pareto".into(), tuned.iter().map(|t| t.pareto).collect::<Vec<_>>()))?;
    write_csv(&mut summary, &dir.join(TUNE_CSV))
}

/// The printed table, the front, and the value to write into the study.
fn lines(tuned: &[Tuned], limit: Real, own: [Real; 3], from: &str, dir: &Path) -> Vec<String> {
    let shown = per_joint_label;
    let mut out = text::wrap(
        &format!(
            "tune {FIELD} on {from} (fault-free, never switching): the stable range is below {} ({}× the study's {}); 95 % intervals over the runs that keep control",
            shown(own.map(|m| round_significant(m * limit, 3))),
            number_label(round_significant(limit, 3)),
            shown(own)
        ),
        4,
    );
    let mut t = Table::new(&[FIELD, "runs", "lost control", "RMS error mm", "torque TV N·m", "front"]);
    let mm = |v: Option<(f64, f64, f64)>, scale: f64, d: usize| {
        v.map_or("-".into(), |(m, lo, hi)| format!("{:.d$} [{:.d$}, {:.d$}]", m * scale, lo * scale, hi * scale))
    };
    for x in tuned {
        t.row(vec![
            format!("{}{}", shown(x.mbar), if x.scale == 1.0 { " (the study's)" } else { "" }),
            x.n.to_string(),
            format!(
                "{} ({})",
                x.lost,
                text::percent(x.lost as f64 / x.n.max(1) as f64, x.lost_interval.0, x.lost_interval.1)
            ),
            mm(x.error, 1e3, 3),
            mm(x.torque_tv, 1.0, 1),
            if x.pareto { "*".into() } else { String::new() },
        ]);
    }
    out.extend(t.lines(2));
    out.push(
        "  (* the Pareto front: no other value without a lost run has both a lower error and a lower torque TV)".into(),
    );
    match recommended(tuned) {
        Some(b) => out.extend(text::wrap(
            &format!(
                "write `mbar = {}` into the study's [controller]: its error is within the 95 % interval of the lowest on the grid, at the least torque variation of those (the front trades one for the other: pick along it); {}",
                shown(b.mbar),
                dir.join(TUNE_CSV).display()
            ),
            4,
        )),
        None => out.push("every value of the grid lost control in some run: the arm is not held in this range".into()),
    }
    out
}

/// The value to write: among the front, those whose mean error is within
/// the lowest one's 95 % interval, the one with the least torque variation.
pub fn recommended(tuned: &[Tuned]) -> Option<&Tuned> {
    let front: Vec<&Tuned> = tuned.iter().filter(|t| t.pareto).collect();
    let best = front.iter().min_by(|a, b| a.error.unwrap().0.total_cmp(&b.error.unwrap().0))?;
    let within = best.error.unwrap().2;
    front
        .into_iter()
        .filter(|t| t.error.unwrap().0 <= within)
        .min_by(|a, b| a.torque_tv.unwrap().0.total_cmp(&b.torque_tv.unwrap().0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_grid_spans_the_stable_range_and_holds_the_studys_own_value_where_it_is_inside() {
        let g = scales(3.39, 7);
        assert_eq!(g.first(), Some(&0.0339));
        assert!(g.last().is_some_and(|&c| c <= 0.9 * 3.39 + 1e-9));
        assert!(g.contains(&1.0), "{g:?}");
        assert!(g.windows(2).all(|w| w[0] < w[1]));
        let outside = scales(0.42, 7);
        assert!(!outside.contains(&1.0) && outside.iter().all(|&c| c < 0.42), "{outside:?}");
    }
}
