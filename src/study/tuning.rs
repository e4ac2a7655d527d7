//! The study `scara-mc tune` runs: a study's first fault-free cell (its
//! first cell, the fault removed, where it has none), never switching, with
//! `controller.mbar` swept over given values. Written as a study file, so
//! the tuning folder holds a study that runs as it is.

use super::*;

/// The tuning study's text for `text` (a study file) and the M̄ `values`,
/// with `replicates` per value where given; also the cell it was made
/// from, by label. Without `values`, the probe that tells M̄'s range: the
/// cell with its own M̄ and σ̂_r noise-free (no validation run, which an
/// M̄ outside the range would lose).
pub fn tuning_text(
    text: &str,
    file: &str,
    values: Option<&[[Real; 3]]>,
    replicates: Option<u32>,
) -> Result<(String, String), StudyError> {
    let expanded = expand::read(text, file)?;
    let is_free = |v: &Value| v.get("fault").and_then(|f| f.get("type")).and_then(Value::as_str) == Some("none");
    let cell = expanded.cells().find(|c| is_free(&c.3)).or_else(|| expanded.cells().next());
    let (case, combo, _, merged) = cell.expect("a study has a cell");
    let mut v = merged;
    expand::set_path(&mut v, "fault.type", Value::String("none".into()));
    expand::set_path(&mut v, "controller.switching", Value::String("never".into()));
    expand::set_path(&mut v, "study.trace", Value::Integer(0));
    if let Some(r) = replicates {
        expand::set_path(&mut v, "study.replicates", Value::Integer(r as i64));
    }
    let name = v.get("study").and_then(|s| s.get("name")).and_then(Value::as_str).map(str::to_string);
    let stem = std::path::Path::new(file).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let name = format!("{}-tune", name.unwrap_or(stem));
    expand::set_path(&mut v, "study.name", Value::String(name));
    match values {
        Some(values) => {
            // A drawn M̄ has no one value to tune: the grid replaces it.
            if let Some(c) = v.get_mut("controller").and_then(Value::as_table_mut) {
                c.remove("mbar");
            }
            let grid = values.iter().map(|m| Value::Array(m.iter().map(|&x| Value::Float(x)).collect())).collect();
            expand::set_path(&mut v, "sweep.controller.mbar", Value::Array(grid));
        }
        None => expand::set_path(&mut v, "residual.sigma_r", Value::String("noise_free".into())),
    }
    let mut label = vec![format!("case {case:?}")];
    label.extend(combo.iter().map(|(k, val)| format!("{k} = {}", value_label(val))));
    let body = toml::to_string(&v).map_err(|e| FieldError::new("(study)", e.to_string()).in_file(file, ""))?;
    let head = format!(
        "# `scara-mc tune` of {file}: its cell {}, fault-free, never switching,\n# controller.mbar swept.\n",
        label.join(", ")
    );
    Ok((head + &body, label.join(", ")))
}

impl Study {
    /// The first fault-free cell (or the first cell): its nominal M̄ and the
    /// largest scale of it that keeps the time-delay estimate stable along
    /// its reference ([`crate::model::controller::stable_mbar_scale`]).
    pub fn mbar_range(&self) -> ([Real; 3], Option<Real>) {
        let cell = self.cells.iter().find(|c| c.config.fault.kind == FaultKind::None).unwrap_or(&self.cells[0]);
        let mbar = cell.config.controller.mbar.nominal();
        let rows = &self.context.references[cell.trajectory as usize].rows;
        let arm = cell.config.plant.arm();
        (mbar, crate::model::controller::stable_mbar_scale(&arm, mbar, rows.iter().map(|r| r.q)))
    }
}
