//! A calibration carried forward: `[detector] lambda = { calibration =
//! "PATH", target_fa_per_hour = R }` (or `target_fap = P`) takes λ*(h) from
//! a calibration.csv (docs/MODEL.md §11.5) instead of a copied number. The
//! row is the one whose target, rule and h are the cell's and whose group
//! fields (the columns between `target_value` and `rule`) hold the cell's
//! own values of those fields.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::Real;
use crate::error::FieldError;
use crate::model::detector::Rule;

use super::{CellConfig, value_label};
use toml::Value;

/// `lambda` as a study file gives it.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged, expecting = "a number, or { calibration = \"PATH\", target_fa_per_hour = R } (or target_fap = P)")]
pub enum LambdaSpec {
    Value(Real),
    Calibrated(Calibrated),
}

#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Calibrated {
    /// A calibration.csv, relative to the study file.
    pub calibration: String,
    pub target_fa_per_hour: Option<Real>,
    pub target_fap: Option<Real>,
}

impl LambdaSpec {
    /// λ; NaN for a calibrated one not yet resolved (the study resolves
    /// every one when it loads).
    pub fn value(&self) -> Real {
        match self {
            LambdaSpec::Value(x) => *x,
            LambdaSpec::Calibrated(_) => Real::NAN,
        }
    }
}

/// A calibration file, read once per study.
pub struct CalibrationFile {
    path: PathBuf,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

const FIELD: &str = "detector.lambda";

impl CalibrationFile {
    pub fn read(path: &Path) -> Result<CalibrationFile, FieldError> {
        let fail = |why: String| FieldError::new(FIELD, format!("{}: {why}", path.display()));
        let bytes = crate::io::read_input(path, crate::io::MAX_TABLE_BYTES).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => fail(
                "no such file (write one with `scara-mc run` of a study with [evaluate], or `scara-mc calibrate`)"
                    .into(),
            ),
            _ => fail(e.to_string()),
        })?;
        let mut reader = csv::Reader::from_reader(bytes.as_slice());
        let header: Vec<String> = reader.headers().map_err(|e| fail(e.to_string()))?.iter().map(String::from).collect();
        for need in ["target", "target_value", "rule", "h", "lambda_star"] {
            if !header.iter().any(|h| h == need) {
                return Err(fail(format!("not a calibration file: it has no column `{need}`")));
            }
        }
        let rows = reader
            .records()
            .map(|r| r.map(|r| r.iter().map(String::from).collect()).map_err(|e| fail(e.to_string())))
            .collect::<Result<_, _>>()?;
        Ok(CalibrationFile { path: path.to_path_buf(), header, rows })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn col(&self, name: &str) -> usize {
        self.header.iter().position(|h| h == name).expect("checked when read")
    }

    /// The group fields: the columns between `target_value` and `rule`.
    fn group_fields(&self) -> &[String] {
        &self.header[self.col("target_value") + 1..self.col("rule")]
    }

    /// λ* for a cell: its rule, its h, and `value_of(field)` its value of a
    /// group field (None where it has none).
    pub fn lambda_star(
        &self,
        spec: &Calibrated,
        rule: &str,
        h: u32,
        value_of: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Real, FieldError> {
        let fail = |why: String| FieldError::new(FIELD, format!("{}: {why}", self.path.display()));
        let (kind, target) = match (spec.target_fa_per_hour, spec.target_fap) {
            (Some(r), None) => ("fa_per_hour", r),
            (None, Some(p)) => ("fap", p),
            _ => return Err(FieldError::new(FIELD, "give exactly one of target_fa_per_hour and target_fap")),
        };
        let (t, tv, r, hc, star) =
            (self.col("target"), self.col("target_value"), self.col("rule"), self.col("h"), self.col("lambda_star"));
        let mut wanted: Vec<(usize, String, String)> = Vec::new();
        for f in self.group_fields() {
            let mine =
                value_of(f).ok_or_else(|| fail(format!("its group field `{f}` is not a field of this study")))?;
            wanted.push((self.col(f), f.clone(), mine));
        }
        let same_target = |row: &Vec<String>| row[t] == kind && same(&row[tv], &target.to_string());
        let rows: Vec<&Vec<String>> = self.rows.iter().filter(|row| same_target(row)).collect();
        if rows.is_empty() {
            let have: std::collections::BTreeSet<String> =
                self.rows.iter().map(|row| format!("{} = {}", row[t], row[tv])).collect();
            return Err(fail(format!(
                "no row for the target {kind} = {target}; it holds {}",
                have.into_iter().collect::<Vec<_>>().join(", ")
            )));
        }
        let matching: Vec<&&Vec<String>> = rows
            .iter()
            .filter(|row| row[r] == rule && row[hc] == h.to_string())
            .filter(|row| wanted.iter().all(|(c, _, mine)| same(&row[*c], mine)))
            .collect();
        let Some(row) = matching.first() else {
            let mine: Vec<String> = wanted.iter().map(|(_, f, v)| format!("{f} = {v}")).collect();
            return Err(fail(format!(
                "no row for this cell ({rule}, h = {h}{}{}): calibrate for its conditions first",
                if mine.is_empty() { "" } else { ", " },
                mine.join(", ")
            )));
        };
        row[star].parse::<Real>().map_err(|_| {
            fail(format!(
                "no threshold qualified for h = {h} at {kind} = {target} (its note: {})",
                self.header.iter().position(|c| c == "note").map_or("", |n| row[n].as_str())
            ))
        })
    }
}

/// Two values as files print them: numbers compared as numbers.
fn same(a: &str, b: &str) -> bool {
    match (a.parse::<f64>(), b.parse::<f64>()) {
        (Ok(x), Ok(y)) => x == y || (x - y).abs() <= 1e-9 * x.abs().max(y.abs()),
        _ => a == b,
    }
}

/// Replaces a `lambda = { calibration = ... }` by the λ* it names (files
/// read once per study, in `files`).
pub(super) fn carry_lambda(
    config: &mut CellConfig,
    base_dir: &Path,
    files: &mut Vec<CalibrationFile>,
) -> Result<(), FieldError> {
    let LambdaSpec::Calibrated(spec) = &config.detector.lambda else { return Ok(()) };
    if config.detector.rule != Rule::Threshold {
        return Err(FieldError::new("detector.lambda", "a calibrated λ serves the threshold rule only"));
    }
    let path = base_dir.join(&spec.calibration);
    let i = match files.iter().position(|f| f.path() == path) {
        Some(i) => i,
        None => {
            files.push(CalibrationFile::read(&path)?);
            files.len() - 1
        }
    };
    let full = Value::try_from(&*config).map_err(|e| FieldError::new("detector.lambda", e.to_string()))?;
    let value_of =
        |field: &str| -> Option<String> { field.split('.').try_fold(&full, |v, key| v.get(key)).map(value_label) };
    let star = files[i].lambda_star(spec, "threshold", config.detector.h, &value_of)?;
    config.detector.lambda = LambdaSpec::Value(star);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::same;

    #[test]
    fn numbers_match_however_they_are_written() {
        assert!(same("0.00001", "1e-5") && same("1e-6", "0.000001") && same("10", "10.0"));
        assert!(!same("1e-6", "1e-5") && same("parallel", "parallel") && !same("parallel", "series_parallel"));
    }
}
