//! Expansion of a study file into cells: each `[[case]]` merged into the
//! base, each `[sweep]` combination's leaves set, and the positions errors
//! point at.

use super::*;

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
