//! Error type of the crate.

use std::path::PathBuf;

/// Everything that can go wrong while loading weights, reading images or running the networks.
#[derive(Debug, thiserror::Error)]
pub enum FeaturesError {
    /// A weights file is not where it is looked for.
    #[error(
        "weights file `{file}` not found at {path}; fetch it with `{fetch_command}` \
         (or set LOOPD_MODELS_DIR to the folder that holds it)"
    )]
    WeightsMissing {
        /// File name, e.g. `disk-depth-save.pth`.
        file: &'static str,
        /// Where it was looked for.
        path: PathBuf,
        /// Shell command that installs it.
        fetch_command: String,
    },
    /// A weights file exists but is not the expected one.
    #[error(
        "weights file `{file}` at {path} is corrupt or a different version: SHA-256 {actual}, \
         expected {expected}; delete it and fetch it again with `{fetch_command}`"
    )]
    WeightsCorrupt {
        /// File name.
        file: &'static str,
        /// Its path.
        path: PathBuf,
        /// SHA-256 found.
        actual: String,
        /// SHA-256 expected.
        expected: &'static str,
        /// Shell command that installs it.
        fetch_command: String,
    },
    /// The checkpoint could be read, but a tensor is missing or has the wrong shape or type.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// Checkpoint path.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// I/O error on a named file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// An image could not be decoded or has an unusable size.
    #[error("image {what}: {problem}")]
    Image {
        /// Which image (path or description).
        what: String,
        /// What is wrong.
        problem: String,
    },
    /// Invalid input to a network (shape, non-finite values, inconsistent lengths).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A backend failed to hand back a tensor's data.
    #[error("backend error: {0}")]
    Backend(String),
    /// A serialised feature set could not be decoded.
    #[error("feature set bytes: {0}")]
    Decode(String),
}

/// Result alias.
pub type Result<T, E = FeaturesError> = std::result::Result<T, E>;
