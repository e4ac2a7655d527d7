//! Expansion of a study file into cells: each `[[case]]` merged into the
//! base, each `[sweep]` combination's leaves set, and the positions errors
//! point at. Nothing here reads a file other than the study's text.

use super::*;

/// A study file's cases, sweep and `[evaluate]`, before any cell is
/// deserialized.
pub(super) struct Expanded {
    explicit_cases: bool,
    cases: Vec<(String, Value)>,
    combos: Vec<Vec<(String, Value)>>,
    base: Value,
    pub sweep_keys: Vec<String>,
    pub evaluate: Option<EvaluateSection>,
    pub output: OutputSection,
    pub questions: Vec<questions::Question>,
}

/// Parses the TOML and splits off its cases, sweep leaves and `[evaluate]`.
pub(super) fn read(text: &str, file: &str) -> Result<Expanded, StudyError> {
    let err = |field: &str, reason: String| FieldError::new(field, reason).in_file(file, "");
    let mut root: toml::Table = toml::from_str(text).map_err(|e| {
        let msg = e.message().to_string();
        let at = e.span().map(|s| line_col(text, s.start)).unwrap_or_default();
        err("(syntax)", format!("{msg}{at}"))
    })?;
    let explicit_cases = root.contains_key("case");
    let cases = read_cases(root.remove("case")).map_err(|e| e.in_file(file, ""))?;
    let mut leaves = Vec::new();
    if let Some(sweep) = root.remove("sweep") {
        let Value::Table(t) = sweep else {
            return Err(err("sweep", "must be a table of field = [values]".into()));
        };
        sweep_leaves("", &t, &mut leaves).map_err(|e| e.in_file(file, ""))?;
    }
    let evaluate: Option<EvaluateSection> = match root.remove("evaluate") {
        None => None,
        Some(v) => Some(serde_path_to_error::deserialize(v).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." { "evaluate".to_string() } else { format!("evaluate.{path}") };
            err(&field, plain(&e.into_inner().to_string()))
        })?),
    };
    let output: OutputSection = match root.remove("output") {
        None => OutputSection::default(),
        Some(v) => serde_path_to_error::deserialize(v).map_err(|e| {
            let path = e.path().to_string();
            let field = if path == "." { "output".to_string() } else { format!("output.{path}") };
            err(&field, plain(&e.into_inner().to_string()))
        })?,
    };
    let fields: Vec<String> =
        std::iter::once("case".to_string()).chain(leaves.iter().map(|(k, _)| k.clone())).collect();
    let questions =
        questions::read(root.remove("question"), &fields, evaluate.is_some()).map_err(|e| e.in_file(file, ""))?;
    let n_cells = leaves.iter().fold(cases.len() as u64, |n, (_, v)| n.saturating_mul(v.len() as u64));
    if n_cells > MAX_CELLS {
        return Err(err("sweep", format!("{n_cells} cells (cases × sweep values) exceed the limit of {MAX_CELLS}")));
    }
    // The first leaf outermost, the last varying fastest (MODEL.md §9.4).
    let combos = leaves.iter().fold(vec![Vec::<(String, Value)>::new()], |acc, (k, values)| {
        acc.iter()
            .flat_map(|prefix| {
                values.iter().map(move |v| {
                    let mut p = prefix.clone();
                    p.push((k.clone(), v.clone()));
                    p
                })
            })
            .collect()
    });
    Ok(Expanded {
        explicit_cases,
        cases,
        combos,
        base: Value::Table(root),
        sweep_keys: leaves.iter().map(|(k, _)| k.clone()).collect(),
        evaluate,
        output,
        questions,
    })
}

/// The `[[case]]` tables with their names (`case N` where unnamed), or one
/// empty case `base` without any.
fn read_cases(cases: Option<Value>) -> Result<Vec<(String, Value)>, FieldError> {
    let items = match cases {
        None => return Ok(vec![(String::from("base"), Value::Table(toml::Table::new()))]),
        Some(Value::Array(items)) => items,
        Some(_) => return Err(FieldError::new("case", "write cases as [[case]] tables")),
    };
    let mut out: Vec<(String, Value)> = Vec::with_capacity(items.len());
    // Each name's case, so that 200,000 cases are checked in linear time.
    let mut seen: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
    for (i, mut item) in items.into_iter().enumerate() {
        let Some(t) = item.as_table_mut() else {
            return Err(FieldError::new(format!("case[{i}]"), "each case is a table ([[case]])"));
        };
        let name = match t.remove("name") {
            Some(Value::String(s)) => s,
            Some(_) => return Err(FieldError::new(format!("case[{i}].name"), "must be a string")),
            None => format!("case {}", i + 1),
        };
        check_label(&format!("case[{i}].name"), &name)?;
        // Cells, compare filters and tables tell cases apart by name.
        if let Some(j) = seen.insert(name.clone(), i) {
            return Err(FieldError::new(
                format!("case[{i}].name"),
                format!("{name:?} is already the name of case[{j}]: give each case its own name"),
            ));
        }
        out.push((name, item));
    }
    if out.is_empty() {
        return Err(FieldError::new("case", "lists no cases"));
    }
    Ok(out)
}

/// A name that tables, filters and the terminal show: not empty, and no
/// control character (an escape sequence would reach the terminal raw, a
/// NUL or newline would break the tables' rows).
pub(super) fn check_label(field: &str, name: &str) -> Result<(), FieldError> {
    if name.trim().is_empty() {
        return Err(FieldError::new(field, "is empty: give it a name that tells it apart"));
    }
    if let Some(c) = name.chars().find(|c| c.is_control()) {
        return Err(FieldError::new(
            field,
            format!(
                "contains the control character U+{:04X}: names are printed and written into tables, so use visible characters",
                c as u32
            ),
        ));
    }
    Ok(())
}

impl Expanded {
    /// How many cells [`Expanded::cells`] gives.
    pub(super) fn cell_count(&self) -> usize {
        self.cases.len() * self.combos.len()
    }

    /// Each cell in order (cases outer, sweep combinations inner): its case,
    /// its swept values, the label errors name it by, and its merged table.
    pub(super) fn cells(&self) -> impl Iterator<Item = (&str, &[(String, Value)], String, Value)> + '_ {
        self.cases.iter().flat_map(move |(case_name, over)| {
            self.combos.iter().map(move |combo| {
                let mut v = self.base.clone();
                merge(&mut v, over);
                for (k, val) in combo {
                    set_path(&mut v, k, val.clone());
                }
                let mut parts = Vec::new();
                if self.explicit_cases {
                    parts.push(format!("case {case_name:?}"));
                }
                parts.extend(combo.iter().map(|(k, val)| format!("{k} = {val}")));
                let label = if parts.is_empty() { String::new() } else { format!("{}: ", parts.join(", ")) };
                (case_name.as_str(), &combo[..], label, v)
            })
        })
    }
}

pub(super) fn merge(base: &mut Value, over: &Value) {
    match (base, over) {
        (Value::Table(b), Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot @ Value::Table(_)) if v.is_table() => merge(slot, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, o) => *b = o.clone(),
    }
}

/// Sets the value at a dotted path, creating tables on the way.
pub(super) fn set_path(root: &mut Value, path: &str, value: Value) {
    let mut node = root;
    let parts: Vec<&str> = path.split('.').collect();
    for part in &parts[..parts.len() - 1] {
        let table = node.as_table_mut().expect("sweep paths go through tables");
        node = table.entry(part.to_string()).or_insert_with(|| Value::Table(toml::Table::new()));
        if !node.is_table() {
            *node = Value::Table(toml::Table::new());
        }
    }
    node.as_table_mut().unwrap().insert(parts[parts.len() - 1].to_string(), value);
}

/// The sweep's leaves as (dotted path, values).
pub(super) fn sweep_leaves(prefix: &str, table: &toml::Table, out: &mut Vec<(String, Vec<Value>)>) -> Check {
    for (k, v) in table {
        let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            Value::Table(t) => sweep_leaves(&path, t, out)?,
            Value::Array(values) if !values.is_empty() => out.push((path, values.clone())),
            Value::Array(_) => {
                return Err(FieldError::new(format!("sweep.{path}"), "a swept field needs at least one value"));
            }
            _ => {
                return Err(FieldError::new(
                    format!("sweep.{path}"),
                    "a swept field takes a list of values, e.g. [1, 2, 3]",
                ));
            }
        }
    }
    Ok(())
}

pub(super) fn line_col(text: &str, offset: usize) -> String {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.len() - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
    format!(" (line {line}, column {col})")
}
