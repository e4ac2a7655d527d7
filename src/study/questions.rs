//! `[[question]]`: what a study asks (docs/MODEL.md §11.7). Each question has
//! a name and a kind; `run` answers every one into `DIR/answers/NAME.csv`
//! and prints the answers first, and `scara-mc answer DIR` answers them
//! again from the folder's data. Parsed with the rest of the study and
//! checked against its fields, so a misspelt field fails before anything
//! runs; the answers themselves are `results::answers`.

use serde::Deserialize;
use toml::Value;

use super::value_label;
use crate::Real;
use crate::error::FieldError;
use crate::model::evaluate::Target;

/// The most questions a study may ask.
pub const MAX_QUESTIONS: usize = 100;

/// One question of a study.
#[derive(Clone, Debug, PartialEq)]
pub struct Question {
    /// Names its answer file, `answers/NAME.csv`.
    pub name: String,
    pub ask: Ask,
    /// `half_width = { detection_prob = W }` of a calibrate or trade-off
    /// question: detection at each λ* is settled once its anytime-valid
    /// interval is at most ±W (None: detection is no decision).
    pub detection_half_width: Option<Real>,
}

/// `(field, value)` conditions, values written as the tables write them.
pub type Conditions = Vec<(String, String)>;

/// What a question asks.
#[derive(Clone, Debug, PartialEq)]
pub enum Ask {
    /// λ*(h) for each target: per group of cells (`on` empty), or fixed on
    /// the group `on` names and read off every group at that threshold.
    Calibrate { targets: Vec<Target>, on: Conditions },
    /// The paired comparison of the runs `b` against the runs `a`, within
    /// equal values of `by`, over `columns` (empty: the default columns);
    /// `resolution` settles a difference by its width; `ranges` states,
    /// for columns of no known range, the width of an interval every
    /// paired difference B − A lies in (so they get a sequence too).
    Compare {
        a: Conditions,
        b: Conditions,
        by: Vec<String>,
        columns: Vec<String>,
        resolution: Resolution,
        ranges: Vec<(String, Real)>,
    },
    /// Per group: λ*(h) and detection at it, rows h, one column per target.
    TradeOff { targets: Vec<Target> },
}

impl Ask {
    /// The kind as the study file names it.
    pub fn kind(&self) -> &'static str {
        match self {
            Ask::Calibrate { .. } => "calibrate",
            Ask::Compare { .. } => "compare",
            Ask::TradeOff { .. } => "trade-off",
        }
    }

    /// Whether answering needs the one-pass detection table (`[evaluate]`).
    pub fn needs_evaluate(&self) -> bool {
        !matches!(self, Ask::Compare { .. })
    }
}

/// A compare question's `resolution`: the half-width at which the
/// anytime-valid sequence of a column's B − A (a 0/1 column's, or one with
/// a stated `range`) settles it even where it does not exclude 0 (the
/// difference is then known to be that small), in the column's unit: one
/// for every column (`resolution = 0.01`) or per column (`resolution = {
/// loss_of_control = 0.01 }`). Empty: only the sign settles.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Resolution {
    pub every: Option<Real>,
    pub by_column: Vec<(String, Real)>,
}

impl Resolution {
    /// The resolution of `column`, if any.
    pub fn of(&self, column: &str) -> Option<Real> {
        self.by_column.iter().find(|(c, _)| c == column).map(|c| c.1).or(self.every)
    }

    fn read(value: Option<Value>) -> Result<Resolution, Refusal> {
        let width = |v: &Value, at: &str| positive("resolution", v, at, "a half-width of B − A");
        match value {
            None => Ok(Resolution::default()),
            Some(Value::Table(t)) => {
                let by_column = t.iter().map(|(c, v)| Ok((c.clone(), width(v, &format!("`{c}`: "))?)));
                Ok(Resolution { every: None, by_column: by_column.collect::<Result<_, Refusal>>()? })
            }
            Some(v) => Ok(Resolution { every: Some(width(&v, "")?), by_column: Vec::new() }),
        }
    }
}

/// A compare question's `range = { COLUMN = W, ... }`: for each column of
/// no known range, the width W > 0 (in the column's unit) of an interval
/// that every paired difference B − A lies in, as the user states it.
fn ranges(table: Option<toml::Table>) -> Result<Vec<(String, Real)>, Refusal> {
    let width = |(c, v): (String, Value)| {
        let w = positive("range", &v, &format!("`{c}`: "), "the width of B − A's range")?;
        Ok((c, w))
    };
    table.unwrap_or_default().into_iter().map(width).collect()
}

/// A TOML number (an integer read as a float).
fn number(v: &Value) -> Option<Real> {
    v.as_float().or(v.as_integer().map(|i| i as Real))
}

/// A positive, finite number of field `field`, `what` in words; `at` names
/// the entry of a table.
fn positive(field: &'static str, v: &Value, at: &str, what: &str) -> Result<Real, Refusal> {
    match number(v) {
        Some(x) if x > 0.0 && x.is_finite() => Ok(x),
        Some(x) => Err((field, format!("{at}{x} is not {what} (a positive number)"))),
        None => Err((field, format!("{at}must be a number ({what})"))),
    }
}

/// A `[[question]]` table as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QuestionTable {
    name: String,
    kind: String,
    target_fa_per_hour: Option<Vec<Real>>,
    target_fap: Option<Vec<Real>>,
    on: Option<toml::Table>,
    a: Option<toml::Table>,
    b: Option<toml::Table>,
    by: Option<Vec<String>>,
    columns: Option<Vec<String>>,
    resolution: Option<Value>,
    range: Option<toml::Table>,
    half_width: Option<toml::Table>,
}

/// The study's questions from its `question` entry (None: it asks none).
/// `fields` are the fields a condition or `by` may name (`case` and the
/// swept fields); `evaluated` whether the study has `[evaluate]`.
pub fn read(entry: Option<Value>, fields: &[String], evaluated: bool) -> Result<Vec<Question>, FieldError> {
    let Some(entry) = entry else { return Ok(Vec::new()) };
    let Value::Array(items) = entry else {
        return Err(FieldError::new("question", "write questions as [[question]] tables"));
    };
    if items.len() > MAX_QUESTIONS {
        return Err(FieldError::new(
            "question",
            format!("{} questions exceed the limit of {MAX_QUESTIONS}", items.len()),
        ));
    }
    let mut out: Vec<Question> = Vec::new();
    for (i, item) in items.into_iter().enumerate() {
        let at = |field: &str| format!("question[{i}].{field}");
        let table: QuestionTable = serde_path_to_error::deserialize(item).map_err(|e| {
            let path = e.path().to_string();
            FieldError::new(at(&path), crate::error::plain(&e.into_inner().to_string()))
        })?;
        let q = question(table, fields, evaluated).map_err(|(field, why)| FieldError::new(at(field), why))?;
        if out.iter().any(|o| o.name == q.name) {
            return Err(FieldError::new(at("name"), format!("`{}` names two questions", q.name)));
        }
        out.push(q);
    }
    Ok(out)
}

type Refusal = (&'static str, String);

fn question(t: QuestionTable, fields: &[String], evaluated: bool) -> Result<Question, Refusal> {
    check_name(&t.name)?;
    let unused = |given: &[(&'static str, bool)]| -> Result<(), Refusal> {
        match given.iter().find(|(_, g)| *g) {
            Some((f, _)) => Err((*f, format!("a `{}` question takes no `{f}`", t.kind))),
            None => Ok(()),
        }
    };
    let ask = match t.kind.as_str() {
        "calibrate" | "trade-off" => {
            unused(&[("a", t.a.is_some()), ("b", t.b.is_some()), ("by", t.by.is_some())])?;
            unused(&[("columns", t.columns.is_some()), ("resolution", t.resolution.is_some())])?;
            unused(&[("range", t.range.is_some())])?;
            if !evaluated {
                return Err(("kind", format!("a `{}` question reads the one-pass evaluation: add [evaluate]", t.kind)));
            }
            let targets = targets(&t.target_fa_per_hour, &t.target_fap)?;
            if t.half_width.is_some() && t.on.is_some() {
                return Err((
                    "half_width",
                    "a calibrate question read on a reference group (`on`) takes no `half_width`".into(),
                ));
            }
            if t.kind == "calibrate" {
                Ask::Calibrate { targets, on: conditions("on", t.on, fields, true)? }
            } else {
                unused(&[("on", t.on.is_some())])?;
                Ask::TradeOff { targets }
            }
        }
        "compare" => {
            unused(&[("target_fa_per_hour", t.target_fa_per_hour.is_some())])?;
            unused(&[("target_fap", t.target_fap.is_some()), ("on", t.on.is_some())])?;
            unused(&[("half_width", t.half_width.is_some())])?;
            let a = conditions("a", t.a, fields, false)?;
            let b = conditions("b", t.b, fields, false)?;
            if a.is_empty() || b.is_empty() {
                return Err(("a", "a `compare` question names both sides: a = { FIELD = VALUE }, b = { ... }".into()));
            }
            let by = t.by.unwrap_or_default();
            for f in &by {
                known("by", f, fields)?;
            }
            let resolution = Resolution::read(t.resolution)?;
            let ranges = ranges(t.range)?;
            Ask::Compare { a, b, by, columns: t.columns.unwrap_or_default(), resolution, ranges }
        }
        other => {
            return Err(("kind", format!("`{other}` is not a kind of question: calibrate, compare or trade-off")));
        }
    };
    let detection_half_width = detection_half_width(t.half_width)?;
    Ok(Question { name: t.name, ask, detection_half_width })
}

/// `half_width = { detection_prob = W }`, W in (0, 0.5].
fn detection_half_width(table: Option<toml::Table>) -> Result<Option<Real>, Refusal> {
    let Some(table) = table else { return Ok(None) };
    let mut width = None;
    for (column, v) in table {
        if column != "detection_prob" {
            return Err((
                "half_width",
                format!(
                    "`{column}`: half_width settles detection_prob at λ* (the false alarms are settled by λ* itself)"
                ),
            ));
        }
        match number(&v) {
            Some(w) if w > 0.0 && w <= 0.5 => width = Some(w),
            _ => {
                return Err(("half_width", format!("detection_prob = {v}: a half-width in (0, 0.5] of a probability")));
            }
        }
    }
    Ok(width)
}

/// A name that can name a file: letters, digits, `_`, `-` and `.`, not
/// starting with a dot.
fn check_name(name: &str) -> Result<(), Refusal> {
    let ok = !name.is_empty()
        && name.len() <= 100
        && !name.starts_with('.')
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
    if !ok {
        return Err((
            "name",
            format!(
                "`{}` cannot name an answer file: use letters, digits, `_`, `-` and `.` (at most 100)",
                name.escape_debug()
            ),
        ));
    }
    Ok(())
}

fn targets(per_hour: &Option<Vec<Real>>, fap: &Option<Vec<Real>>) -> Result<Vec<Target>, Refusal> {
    let mut out: Vec<Target> = per_hour.iter().flatten().map(|&r| Target::PerHour(r)).collect();
    out.extend(fap.iter().flatten().map(|&p| Target::PerEpisode(p)));
    if out.is_empty() {
        return Err((
            "target_fa_per_hour",
            "lists no target: give target_fa_per_hour = [...] or target_fap = [...]".into(),
        ));
    }
    for t in &out {
        let field = if matches!(t, Target::PerHour(_)) { "target_fa_per_hour" } else { "target_fap" };
        t.check().map_err(|e| (field, e))?;
    }
    Ok(out)
}

/// `{ FIELD = VALUE, ... }` with each field known; `grouping` refuses
/// `case` (a calibrate question's reference is a group of cells, across
/// its fault cases).
fn conditions(
    what: &'static str,
    table: Option<toml::Table>,
    fields: &[String],
    grouping: bool,
) -> Result<Conditions, Refusal> {
    let mut out = Vec::new();
    for (field, value) in table.unwrap_or_default() {
        known(what, &field, fields)?;
        if grouping && (field == "case" || field.starts_with("fault.")) {
            return Err((
                what,
                format!("`{field}` tells fault cases apart, not groups: name the group's other fields"),
            ));
        }
        out.push((field, value_label(&value)));
    }
    Ok(out)
}

fn known(what: &'static str, field: &str, fields: &[String]) -> Result<(), Refusal> {
    if fields.iter().any(|f| f == field) {
        return Ok(());
    }
    Err((what, format!("`{field}` is not a field of this study's cells; it has: {}", fields.join(", "))))
}

/// The question a study with `[evaluate]` and no `[[question]]` is asked:
/// λ*(h) per group for its targets.
pub fn default_for(targets: &[Target]) -> Question {
    Question {
        name: "lambda_star".into(),
        ask: Ask::Calibrate { targets: targets.to_vec(), on: Vec::new() },
        detection_half_width: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, evaluated: bool) -> Result<Vec<Question>, String> {
        let mut root: toml::Table = toml::from_str(text).unwrap();
        let fields: Vec<String> = ["case", "plant.masses", "noise.sigma"].map(String::from).to_vec();
        read(root.remove("question"), &fields, evaluated).map_err(|e| e.in_file("t.toml", "").to_string())
    }

    #[test]
    fn a_calibrate_question_on_a_reference_group() {
        let q = parse(
            "[[question]]\nname = \"nominal\"\nkind = \"calibrate\"\ntarget_fa_per_hour = [10]\non = { \"plant.masses\" = [0.5, 0.3, 0.1] }",
            true,
        )
        .unwrap();
        assert_eq!(q[0].name, "nominal");
        let Ask::Calibrate { targets, on } = &q[0].ask else { panic!("{q:?}") };
        assert_eq!(targets, &[Target::PerHour(10.0)]);
        assert_eq!(on, &[("plant.masses".to_string(), "[0.5, 0.3, 0.1]".to_string())]);
    }

    #[test]
    fn refusals_name_the_question_and_field() {
        let cases = [
            ("[[question]]\nname = \"x\"\nkind = \"calibrate\"\ntarget_fa_per_hour = [10]", false, "question[0].kind"),
            ("[[question]]\nname = \"x\"\nkind = \"guess\"", true, "not a kind"),
            ("[[question]]\nname = \"a/b\"\nkind = \"trade-off\"\ntarget_fap = [0.1]", true, "question[0].name"),
            ("[[question]]\nname = \"x\"\nkind = \"calibrate\"", true, "lists no target"),
            (
                "[[question]]\nname = \"x\"\nkind = \"calibrate\"\ntarget_fap = [0.1]\non = { mass = 1 }",
                true,
                "`mass` is not a field",
            ),
            (
                "[[question]]\nname = \"x\"\nkind = \"compare\"\na = { case = \"p\" }\nb = { case = \"q\" }\nby = [\"nope\"]",
                false,
                "question[0].by",
            ),
            ("[[question]]\nname = \"x\"\nkind = \"compare\"\na = { case = \"p\" }", false, "names both sides"),
            (
                "[[question]]\nname = \"x\"\nkind = \"trade-off\"\ntarget_fap = [0.1]\n[[question]]\nname = \"x\"\nkind = \"trade-off\"\ntarget_fap = [0.2]",
                true,
                "names two questions",
            ),
            ("[[question]]\nname = \"x\"\nkind = \"trade-off\"\ntarget_fap = [1.5]", true, "below 1"),
            ("[[question]]\nname = \"x\"\nkind = \"compare\"\nwhat = 1", false, "unknown field"),
            (
                "[[question]]\nname = \"x\"\nkind = \"trade-off\"\ntarget_fap = [0.1]\nresolution = 0.1",
                true,
                "takes no `resolution`",
            ),
            (
                "[[question]]\nname = \"x\"\nkind = \"compare\"\na = { case = \"p\" }\nb = { case = \"q\" }\nresolution = 0",
                false,
                "is not a half-width of B − A",
            ),
            (
                "[[question]]\nname = \"x\"\nkind = \"compare\"\na = { case = \"p\" }\nb = { case = \"q\" }\nresolution = { detected = \"small\" }",
                false,
                "`detected`: must be a number",
            ),
        ];
        for (text, evaluated, want) in cases {
            let e = parse(text, evaluated).expect_err(text);
            assert!(e.contains(want), "{text}: {e}");
        }
    }

    #[test]
    fn compare_keeps_its_sides_and_fields() {
        let q = parse(
            "[[question]]\nname = \"sw\"\nkind = \"compare\"\na = { case = \"never\" }\nb = { case = \"detector\" }\nby = [\"noise.sigma\"]\ncolumns = [\"detected\"]\nresolution = { detected = 0.02 }",
            false,
        )
        .unwrap();
        let want = Ask::Compare {
            a: vec![("case".into(), "never".into())],
            b: vec![("case".into(), "detector".into())],
            by: vec!["noise.sigma".into()],
            columns: vec!["detected".into()],
            resolution: Resolution { every: None, by_column: vec![("detected".into(), 0.02)] },
            ranges: Vec::new(),
        };
        assert_eq!(q[0].ask, want);
    }
}
