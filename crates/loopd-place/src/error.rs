//! Error type of the place-recognition crate.

use std::path::PathBuf;

/// Everything that can go wrong while loading weights or vocabularies, or describing images.
#[derive(Debug, thiserror::Error)]
pub enum PlaceError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating-system error.
        source: std::io::Error,
    },
    /// A weights / vocabulary file is malformed or of an unsupported kind.
    #[error("{path}: {message}")]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A tensor the model needs is not in the weights.
    #[error("weight `{name}` is missing ({layout} layout)")]
    MissingWeight {
        /// Checkpoint key that was looked up.
        name: String,
        /// Which key naming was being read.
        layout: &'static str,
    },
    /// A tensor has the wrong shape.
    #[error("weight `{name}` has shape {got:?}, expected {expected:?}")]
    WeightShape {
        /// Checkpoint key.
        name: String,
        /// Shape found in the file.
        got: Vec<usize>,
        /// Shape the model needs.
        expected: Vec<usize>,
    },
    /// The model configuration is inconsistent.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The input (image, descriptors, arguments) is unusable.
    #[error("invalid input: {0}")]
    Input(String),
    /// An image could not be decoded.
    #[error("image {path}: {message}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// The tensor backend failed (reading a tensor back, device error).
    #[error("tensor backend: {0}")]
    Backend(String),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, PlaceError>;

impl PlaceError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn bad_file(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::BadFile {
            path: path.into(),
            message: message.into(),
        }
    }
}
