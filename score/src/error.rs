//! Why a score could not be computed; every variant names the file.

use pignav_core::InputError;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ScoreError {
    /// A file of the contract is malformed (names file, line and field).
    #[error(transparent)]
    Input(#[from] InputError),
    /// A file the score needs is absent.
    #[error("{}: required file is missing ({why})", file.display())]
    Missing { file: PathBuf, why: String },
    /// The output and the truth do not belong to the same run.
    #[error("{}: does not match the truth run: {message}", file.display())]
    Mismatch { file: PathBuf, message: String },
    #[error("{}: cannot write: {source}", file.display())]
    Io {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
}
