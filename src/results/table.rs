//! The tables' storage: the column names every table shares, reading and
//! writing Parquet and CSV, and the readers of an output folder's tables
//! (per cell from summary.parquet, per run column by column from
//! runs.parquet). The bottom layer of `results`: it uses none of the others
//! but the Parquet layer of the parts (`pages`).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context as _;
use polars::prelude::*;

const JOINTS4: [&str; 4] = ["q1", "q2", "q3", "xyz"];
const JOINTS3: [&str; 3] = ["q1", "q2", "q3"];
/// The residual's channels, in order.
pub const CHANNELS: [&str; 6] = ["q1", "q2", "q3", "qd1", "qd2", "qd3"];

/// The error and torque columns that get a mean and a p95 per cell.
pub fn error_columns() -> Vec<String> {
    let mut out = Vec::new();
    for base in ["rms_err_pre", "rms_err_post", "max_err_post", "rms_meas_err_post"] {
        out.extend(JOINTS4.iter().map(|j| format!("{base}_{j}")));
    }
    for base in ["tau_rms", "tau_peak", "tau_tv"] {
        out.extend(JOINTS3.iter().map(|j| format!("{base}_{j}")));
    }
    out
}

/// The residual-consistency columns: RMS and lag-1 autocorrelation of z per channel.
pub fn z_columns() -> Vec<String> {
    ["z_rms", "z_lag1"].iter().flat_map(|b| CHANNELS.map(|c| format!("{b}_{c}"))).collect()
}

/// Whether a column of runs.parquet (or of alarms.parquet) gets min/max
/// statistics: every column but the floating-point outcomes, whose values
/// vary from run to run, so that no reader ever skips a row group by them.
pub fn min_max_pays(name: &str) -> bool {
    static OUTCOMES: std::sync::LazyLock<Vec<String>> = std::sync::LazyLock::new(|| {
        let mut v: Vec<String> =
            ["alarm_time", "detection_delay", "switch_time", "fault_free_exposure"].map(String::from).into();
        v.extend(error_columns());
        v.extend(z_columns());
        v
    });
    !OUTCOMES.iter().any(|c| c == name)
}

/// A numeric or boolean column as f64 (nulls kept).
pub fn f64_column(df: &DataFrame, name: &str) -> PolarsResult<Vec<Option<f64>>> {
    let s = df.column(name)?.cast(&DataType::Float64)?;
    Ok(s.f64()?.iter().collect())
}

/// A frame as Parquet (zstd).
pub fn parquet_bytes(df: &mut DataFrame) -> anyhow::Result<Vec<u8>> {
    let mut buf = Vec::new();
    ParquetWriter::new(&mut buf).with_compression(ParquetCompression::Zstd(None)).finish(df)?;
    Ok(buf)
}

/// A frame as CSV.
pub fn csv_bytes(df: &mut DataFrame) -> anyhow::Result<Vec<u8>> {
    let mut buf = Vec::new();
    CsvWriter::new(&mut buf).finish(df)?;
    Ok(buf)
}

/// Writes a frame as Parquet (zstd), atomically.
pub fn write_parquet(df: &mut DataFrame, path: &Path) -> anyhow::Result<()> {
    crate::io::write_atomic(path, &parquet_bytes(df)?)
}

/// Writes a frame as CSV, atomically.
pub fn write_csv(df: &mut DataFrame, path: &Path) -> anyhow::Result<()> {
    crate::io::write_atomic(path, &csv_bytes(df)?)
}

/// Reads a Parquet file back (tests and the summary printer use it).
pub fn read_parquet(path: &Path) -> anyhow::Result<DataFrame> {
    let f = std::fs::File::open(path)?;
    Ok(ParquetReader::new(f).finish()?)
}

/// The distinct items of `items`, in the order first met (groups, targets
/// and columns as a table's rows first name them).
pub fn distinct<T: PartialEq>(items: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut out: Vec<T> = Vec::new();
    for x in items {
        if !out.contains(&x) {
            out.push(x);
        }
    }
    out
}

/// Reads a CSV file with a header row.
pub fn read_csv(path: &Path) -> anyhow::Result<DataFrame> {
    let read = CsvReadOptions::default()
        .with_has_header(true)
        .try_into_reader_with_file_path(Some(path.into()))
        .and_then(|r| r.finish());
    anyhow::Context::with_context(read, || format!("reading {}", path.display()))
}

pub fn f64s(df: &DataFrame, name: &str) -> anyhow::Result<Vec<Option<f64>>> {
    anyhow::Context::with_context(f64_column(df, name), || format!("column `{name}`"))
}

pub fn strs(df: &DataFrame, name: &str) -> anyhow::Result<Vec<String>> {
    Ok(labels(df, name)?.into_iter().map(Option::unwrap_or_default).collect())
}

/// A column's values as text, as the tables' labels print them: numbers
/// by [`number_label`](crate::study::number_label) (σ = 1e-6 and 1e-5 alike,
/// never 0.00001), the rest as they are; None for null.
pub fn labels(df: &DataFrame, name: &str) -> anyhow::Result<Vec<Option<String>>> {
    let c = anyhow::Context::with_context(df.column(name), || format!("column `{name}`"))?;
    if c.dtype().is_float() {
        let x = c.cast(&DataType::Float64)?;
        return Ok(x.f64()?.iter().map(|v| v.map(crate::study::number_label)).collect());
    }
    let c = c.cast(&DataType::String)?;
    Ok(c.str()?.iter().map(|s| s.map(str::to_string)).collect())
}

pub fn bools(df: &DataFrame, name: &str) -> anyhow::Result<Vec<bool>> {
    let c = anyhow::Context::with_context(df.column(name), || format!("column `{name}`"))?.cast(&DataType::Boolean)?;
    Ok(c.bool()?.iter().map(|b| b.unwrap_or(false)).collect())
}

/// Per cell, from summary.parquet: the cell's identity (case, swept fields,
/// rule, fault type, h, λ) and its counts. The figures take everything that
/// is constant within a cell from here, and only numbers from runs.parquet.
pub struct CellTable {
    df: DataFrame,
}

impl CellTable {
    pub fn read(dir: &Path) -> anyhow::Result<CellTable> {
        if !dir.is_dir() {
            anyhow::bail!("{}: no such folder (give the --out folder of a run)", dir.display());
        }
        let path = dir.join("summary.parquet");
        if !path.exists() {
            anyhow::bail!(
                "{} holds no finished study output (no summary.parquet): run a study into it, or finish one with `scara-mc run STUDY --out {} --resume`",
                dir.display(),
                dir.display()
            );
        }
        let df = read_parquet(&path).with_context(|| format!("reading {}", path.display()))?;
        Ok(CellTable { df })
    }

    pub fn len(&self) -> usize {
        self.df.height()
    }

    pub fn is_empty(&self) -> bool {
        self.df.height() == 0
    }

    pub fn names(&self) -> Vec<String> {
        self.df.get_column_names().into_iter().map(|n| n.to_string()).collect()
    }

    /// A column as labels (numbers printed), one per cell.
    pub fn strs(&self, name: &str) -> anyhow::Result<Vec<String>> {
        strs(&self.df, name)
    }

    /// A column as numbers, NaN for null, one per cell.
    pub fn nums(&self, name: &str) -> anyhow::Result<Vec<f64>> {
        Ok(f64s(&self.df, name)?.into_iter().map(|v| v.unwrap_or(f64::NAN)).collect())
    }
}

/// The per-run columns a figure needs, read from runs.parquet one column at
/// a time: `cell`, and each named column as f64 (null → NaN, booleans as 0
/// or 1). Twelve bytes a run for the first column, eight for each further
/// one: a 10^7-run folder stays in a few hundred MB.
pub struct RunColumns {
    pub cell: Vec<u32>,
    cols: BTreeMap<String, Vec<f64>>,
}

impl RunColumns {
    /// Whether `dir` keeps runs.parquet (a study with `[output] runs =
    /// false` keeps no per-instance rows, and the figures and tables drawn
    /// from them are left out).
    pub fn kept(dir: &Path) -> bool {
        dir.join("runs.parquet").exists()
    }

    /// N where `dir`'s runs.parquet keeps only each cell's first N
    /// replicates (`[output] runs = { sample = N }`, run.json's `runs_rows`).
    pub fn sample(dir: &Path) -> Option<u64> {
        let text = std::fs::read(dir.join("run.json")).ok()?;
        serde_json::from_slice::<serde_json::Value>(&text).ok()?["runs_rows"]["sample"].as_u64()
    }

    pub fn read(path: &Path, names: &[&str]) -> anyhow::Result<RunColumns> {
        let column = |name: &str| -> anyhow::Result<DataFrame> {
            let f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
            Ok(ParquetReader::new(f).with_columns(Some(vec![name.to_string()])).finish()?)
        };
        let cell: Vec<u32> = column("cell")?.column("cell")?.u32()?.into_no_null_iter().collect();
        let mut cols = BTreeMap::new();
        for &n in names {
            let df = column(n)?;
            let c = df.column(n)?.cast(&DataType::Float64)?;
            cols.insert(n.to_string(), c.f64()?.iter().map(|v| v.unwrap_or(f64::NAN)).collect());
        }
        Ok(RunColumns { cell, cols })
    }

    pub fn get(&self, name: &str) -> &[f64] {
        &self.cols[name]
    }
}
