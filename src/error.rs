//! The one refusal type for bad input (study files and weights files): the
//! file, where in it, the field, and why. Everything below the CLI that
//! validates input returns it, so every refusal reads the same:
//! "studies/x.toml: case \"Case 2\", detector.h = 0: field `detector.h`: must be at least 1".

/// A refused input file.
#[derive(Clone, Debug, PartialEq)]
pub struct InputError {
    pub file: String,
    /// Where in the file, ending in ": " (e.g. `case "Case 2", detector.h = 0: `), or empty.
    pub context: String,
    /// The dotted field, or `(file)` / `(syntax)` for the file as a whole.
    pub field: String,
    pub reason: String,
}

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // A file that cannot be read has no field to name.
        if self.field == FILE {
            return write!(f, "{}: {}{}", self.file, self.context, self.reason);
        }
        write!(f, "{}: {}field `{}`: {}", self.file, self.context, self.field, self.reason)
    }
}

impl std::error::Error for InputError {}

/// The field of a refusal about the file as a whole (missing, unreadable).
const FILE: &str = "(file)";

/// A refused field before its file is known; [`FieldError::in_file`] places it.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub reason: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> FieldError {
        FieldError { field: field.into(), reason: reason.into() }
    }

    /// The same refusal one level down: field `net` of a weights file
    /// becomes `residual.weights.net` of the study that names it.
    pub fn within(self, parent: &str) -> FieldError {
        FieldError { field: format!("{parent}.{}", self.field), reason: self.reason }
    }

    pub fn in_file(self, file: impl Into<String>, context: impl Into<String>) -> InputError {
        InputError { file: file.into(), context: context.into(), field: self.field, reason: self.reason }
    }
}

impl InputError {
    /// A file that could not be read at all: a missing one says so.
    pub fn unreadable(file: impl Into<String>, e: &std::io::Error) -> InputError {
        let reason = match e.kind() {
            std::io::ErrorKind::NotFound => "no such file".to_string(),
            std::io::ErrorKind::IsADirectory => "is a folder, not a file".to_string(),
            // read_input's own refusals (a FIFO or device, too large, not UTF-8) read as they are.
            _ if e.get_ref().is_some() => e.to_string(),
            _ => format!("cannot read it: {e}"),
        };
        FieldError::new(FILE, reason).in_file(file, "")
    }
}

/// A value as the input file spells it (`"detector"`, not `Detector`).
pub fn as_in_file<T: serde::Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => format!("\"{s}\""),
        Ok(v) => v.to_string(),
        Err(_) => "?".into(),
    }
}

/// A deserializer's message in the input file's words: "invalid type:
/// string \"2\", expected u32" becomes "must be a whole number, got the text
/// \"2\"". Messages it does not recognise pass through unchanged.
pub fn plain(message: &str) -> String {
    // toml adds "\nin `field`\n": the field is named already.
    let message = match message.split_once("\nin `") {
        Some((first, _)) => first,
        None => message.trim_end(),
    };
    let rewrite = |rest: &str| -> Option<(String, String)> {
        let (got, expected) = rest.rsplit_once(", expected ")?;
        Some((plain_got(got), plain_expected(expected)))
    };
    if let Some(rest) = message.strip_prefix("invalid type: ")
        && let Some((got, expected)) = rewrite(rest)
    {
        return format!("must be {expected}, got {got}");
    }
    if let Some(rest) = message.strip_prefix("invalid value: ")
        && let Some((got, expected)) = rewrite(rest)
    {
        let got = got.trim_start_matches("the whole number ").trim_start_matches("the number ");
        return format!("must be {expected}, got {got}");
    }
    if let Some(rest) = message.strip_prefix("invalid length ")
        && let Some((n, expected)) = rest.split_once(", expected ")
    {
        return format!("must be {}, got a list of {n}", plain_expected(expected));
    }
    message.to_string()
}

/// The value a deserializer found ("string \"2\"", "integer `5`").
fn plain_got(got: &str) -> String {
    let quoted = |s: &str| s.trim_matches('`').to_string();
    if let Some(s) = got.strip_prefix("string ") {
        return format!("the text {s}");
    }
    if let Some(s) = got.strip_prefix("integer ") {
        return format!("the whole number {}", quoted(s));
    }
    if let Some(s) = got.strip_prefix("floating point ") {
        return format!("the number {}", quoted(s));
    }
    if let Some(s) = got.strip_prefix("boolean ") {
        return quoted(s);
    }
    match got {
        "sequence" => "a list".into(),
        "map" => "a table".into(),
        other => other.into(),
    }
}

/// What a deserializer expected, in words ("u32" → "a whole number from 0 to 4294967295").
fn plain_expected(expected: &str) -> String {
    let range = |lo: i128, hi: i128| format!("a whole number from {lo} to {hi}");
    match expected {
        "u8" => range(0, u8::MAX as i128),
        "u16" => range(0, u16::MAX as i128),
        "u32" => range(0, u32::MAX as i128),
        "u64" | "usize" => range(0, u64::MAX as i128),
        "i32" => range(i32::MIN as i128, i32::MAX as i128),
        "i64" | "isize" => "a whole number".into(),
        "f32" | "f64" => "a number".into(),
        "a boolean" | "bool" => "true or false".into(),
        "a string" => "a text in quotes".into(),
        "a sequence" => "a list [...]".into(),
        "a map" => "a table".into(),
        other if other.starts_with("struct ") => "a table".into(),
        other if other.starts_with("an array of length ") => {
            format!("a list of {}", other.trim_start_matches("an array of length "))
        }
        other => other.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deserializer_messages_read_in_the_files_words() {
        assert_eq!(
            plain("invalid type: string \"2\", expected u32"),
            "must be a whole number from 0 to 4294967295, got the text \"2\""
        );
        assert_eq!(plain("invalid type: integer `2`, expected f64"), "must be a number, got the whole number 2");
        assert_eq!(
            plain("invalid value: integer `-1`, expected u32"),
            "must be a whole number from 0 to 4294967295, got -1"
        );
        assert_eq!(plain("invalid type: boolean `true`, expected a string"), "must be a text in quotes, got true");
        assert_eq!(plain("invalid length 2, expected an array of length 3"), "must be a list of 3, got a list of 2");
        assert_eq!(plain("missing field `seed`"), "missing field `seed`");
        assert_eq!(
            plain("invalid type: string \"2\", expected u32\nin `study.replicates`\n"),
            "must be a whole number from 0 to 4294967295, got the text \"2\""
        );
    }

    #[test]
    fn a_missing_file_says_so_and_names_no_field() {
        let e = InputError::unreadable("x.toml", &std::io::Error::from(std::io::ErrorKind::NotFound));
        assert_eq!(e.to_string(), "x.toml: no such file");
    }

    #[test]
    fn values_are_spelled_as_in_the_file() {
        assert_eq!(as_in_file(&crate::model::controller::SwitchRule::Detector), "\"detector\"");
    }
}
