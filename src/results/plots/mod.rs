//! Figures of a study's output folder, as SVG and PNG (plotters): traces
//! (the paper's Figs. 3–13 counterparts), the detector's operating
//! characteristic with the analytic i.i.d. baseline, power curves, and the
//! gain trade-off. Each figure is built as data ([`Figure`]) first, so the
//! report can embed the same figures.
//!
//! Drawing conventions, the same in every figure: each panel's legend sits
//! in a column to the right of its plotting area (never over the data); a
//! filled circle is a measured value, a hollow ▽ a setting with no false
//! alarm seen, drawn at its 95 % upper bound; an interval is a shaded band
//! (or a bar where it has one point); a non-negative quantity's interval
//! stops at 0, and a log axis drops values that are not positive.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context as _, anyhow};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use polars::prelude::*;

use crate::Real;
use crate::model::CONTROL_PERIOD;
use crate::results::calibrate::{h_remark, shown_h};
use crate::results::detection::DETECTION;
use crate::results::ledger::{self, Check, Inputs};
use crate::results::stats::{normal_sf, sorted_distinct};
use crate::results::table::{CellTable, RunColumns, bools, f64s, strs};

mod detector;
mod draw;
mod evaluation;
mod gains;
mod traces;

use detector::*;
pub use draw::*;
pub use evaluation::*;
use gains::*;
pub use traces::*;

/// λ's unit in figure text. The embedded font does not place combining
/// accents (σ̂ draws as σˆ), so the estimate is spelt out.
const LAMBDA_AXIS: &str = "λ (in units of the residual's estimated spread σ)";

/// The files the figures are drawn from: checked against the folder's
/// ledger before any is read ([`Inputs`]).
pub const INPUTS: [&str; 5] = ["summary.parquet", "runs.parquet", "traces.parquet", DETECTION, "run.json"];

/// Every figure the folder's data supports, its inputs checked first.
pub fn figures(dir: &Path) -> anyhow::Result<Vec<Figure>> {
    Inputs::check(dir, &INPUTS, Check::Verify)?;
    ledger::guarded(dir, || figures_of(dir, &CellTable::read(dir)?))
}

/// The figures of `dir`, with its per-cell table already read (its inputs
/// checked by the caller).
pub(crate) fn figures_of(dir: &Path, cells: &CellTable) -> anyhow::Result<Vec<Figure>> {
    let (study, ts) = run_record(dir);
    let mut out = Vec::new();
    let traces = dir.join("traces.parquet");
    if traces.exists() {
        out.extend(trace_figures(&study, &crate::results::table::read_parquet(&traces)?)?);
    }
    let detection = dir.join(DETECTION);
    if detection.exists() {
        out.extend(evaluation_figures(&study, &crate::results::table::read_parquet(&detection)?, ts)?);
    }
    out.extend(detector_figures(&study, cells, dir, ts)?);
    out.extend(gain_figures(&study, cells, dir)?);
    Ok(out)
}

/// What a study needs for `plot` to draw anything, for when it draws nothing.
pub const WHAT_FIGURES_NEED: &str = "figures need traced runs ([study] trace = N), a one-pass evaluation ([evaluate]), fault-free and faulty cells of the threshold rule at two or more h or λ (a [sweep] of detector.h or detector.lambda), a swept controller.k2 or controller.phi, or cases that differ in controller.switching; this folder's study has none of these (power.csv, where written, still holds detection per fault type and magnitude)";

/// Writes every figure to `dir/figures/` and, for a study with faults,
/// the power table `dir/power.csv`, its inputs checked first; returns the
/// files written.
pub fn plot_dir(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    plot_dir_with(dir, Check::Verify)
}

/// [`plot_dir`], its inputs checked or not; what it writes is recorded in
/// the folder's ledger.
pub fn plot_dir_with(dir: &Path, check: Check) -> anyhow::Result<Vec<PathBuf>> {
    let mut inputs = Inputs::open(dir, &INPUTS, check)?;
    let files = ledger::guarded(dir, || write_figures(dir))?;
    inputs.record(&files, "plot")?;
    Ok(files)
}

fn write_figures(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let cells = CellTable::read(dir)?;
    let figs = figures_of(dir, &cells)?;
    let mut files = Vec::new();
    if let Some(mut table) = crate::results::power::power_table(dir)? {
        let path = dir.join("power.csv");
        crate::results::table::write_csv(&mut table, &path)?;
        files.push(path);
    }
    for f in &figs {
        files.extend(save(f, &dir.join("figures"))?);
    }
    Ok(files)
}

/// A figure file's name part for a label ("noise.sigma=1e-6, residual.generator=parallel"
/// → "noise.sigma=1e-6__parallel"): a number keeps its field, a word stands
/// alone, anything a file name should not hold becomes `_`.
pub fn slug(label: &str) -> String {
    // A word without `=` belongs to the one before it ("Case 3", a list's items).
    let mut words: Vec<String> = Vec::new();
    for w in label.split([',', ' ']).filter(|t| !t.is_empty()) {
        match words.last_mut() {
            Some(last) if !w.contains('=') => *last = format!("{last}_{w}"),
            _ => words.push(w.to_string()),
        }
    }
    let tokens = words.iter().map(|t| match t.split_once('=') {
        Some((k, v)) if v.parse::<f64>().is_ok() => format!("{k}={v}"),
        Some((_, v)) => v.to_string(),
        None => t.clone(),
    });
    let clean = |t: String| -> String {
        let mapped: String =
            t.chars().map(|c| if c.is_ascii_alphanumeric() || "._=-".contains(c) { c } else { '_' }).collect();
        mapped.split('_').filter(|p| !p.is_empty()).collect::<Vec<_>>().join("_")
    };
    let joined = tokens.map(clean).filter(|t| !t.is_empty()).collect::<Vec<_>>().join("__");
    joined.chars().take(120).collect()
}

#[cfg(test)]
#[test]
fn figure_names_say_what_they_show() {
    assert_eq!(slug("noise.sigma=1e-6, residual.generator=series_parallel"), "noise.sigma=1e-6__series_parallel");
    assert_eq!(slug("Case 3"), "Case_3");
    assert_eq!(slug("bias noise.sigma=1e-5 controller.law=sat"), "bias__noise.sigma=1e-5__sat");
    assert!(slug(&"x=y ".repeat(100)).len() <= 120);
}

/// `base__slug(label)`, with the group's number where two labels give one name.
fn named(base: &str, label: &str, n: usize, taken: &mut Vec<String>) -> String {
    let mut name = if label.is_empty() { base.to_string() } else { format!("{base}__{}", slug(label)) };
    if taken.contains(&name) {
        name = format!("{name}_{n}");
    }
    taken.push(name.clone());
    name
}
