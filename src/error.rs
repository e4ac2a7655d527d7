//! The one refusal type for bad input (study files and weights files): the
//! file, where in it, the field, and why. Everything below the CLI that
//! validates input returns it, so every refusal reads the same:
//! "studies/x.toml: case \"Case 2\", detector.h = 0: field `detector.h`: must be at least 1".

/// A refused input file.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{file}: {context}field `{field}`: {reason}")]
pub struct InputError {
    pub file: String,
    /// Where in the file, ending in ": " (e.g. `case "Case 2", detector.h = 0: `), or empty.
    pub context: String,
    /// The dotted field, or `(file)` / `(syntax)` for the file as a whole.
    pub field: String,
    pub reason: String,
}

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
    /// A file that could not be read at all.
    pub fn unreadable(file: impl Into<String>, e: &std::io::Error) -> InputError {
        FieldError::new("(file)", format!("cannot read: {e}")).in_file(file, "")
    }
}
