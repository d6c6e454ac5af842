//! Input errors that point at the exact place in a run folder.

use std::fmt;
use std::path::{Path, PathBuf};

/// A bad input: the file, the 1-based line (when the problem is on a line), the field
/// (a CSV column or a TOML key), and what is wrong. Displays as one line:
/// `imu.csv:12: field 'gx': not a number: 'abc'`.
#[derive(Debug, Clone, PartialEq)]
pub struct InputError {
    pub file: PathBuf,
    pub line: Option<u64>,
    pub field: Option<String>,
    pub message: String,
}

impl InputError {
    pub fn new(file: &Path, line: Option<u64>, field: Option<&str>, message: impl Into<String>) -> Self {
        Self {
            file: file.to_path_buf(),
            line,
            field: field.map(str::to_owned),
            message: message.into(),
        }
    }

    /// An error about a whole file (missing, unreadable, empty).
    pub fn file(file: &Path, message: impl Into<String>) -> Self {
        Self::new(file, None, None, message)
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(field) = &self.field {
            // A field may be a column name from the file's own header.
            write!(f, ": field '{}'", Printable(field))?;
        }
        write!(f, ": {}", Printable(&self.message))
    }
}

/// Text quoted from the input with its control characters (a lone CR, a NUL) escaped:
/// they would break a one-line error or log line on a terminal.
pub struct Printable<'a>(pub &'a str);

impl fmt::Display for Printable<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for c in self.0.chars() {
            if c.is_control() {
                write!(f, "{}", c.escape_default())?;
            } else {
                write!(f, "{c}")?;
            }
        }
        Ok(())
    }
}

impl std::error::Error for InputError {}
