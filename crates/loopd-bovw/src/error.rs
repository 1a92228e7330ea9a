//! Typed errors of the BoVW baseline.

/// Everything that can go wrong in ORB extraction, vocabulary handling and evaluation.
#[derive(Debug, thiserror::Error)]
pub enum BovwError {
    #[error("image: {0}")]
    Image(String),
    #[error("cannot decode image {path}: {message}")]
    Decode { path: String, message: String },
    #[error("invalid parameters: {0}")]
    Params(String),
    #[error("no training descriptors (the images gave no ORB features)")]
    EmptyTraining,
    #[error("vocabulary file: {0}")]
    Format(String),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("no images (.jpg, .jpeg, .png) in {0}")]
    NoImages(String),
    #[error(transparent)]
    GroundTruth(#[from] loopd_index::vpr::GroundTruthError),
    #[error("evaluation: {0}")]
    Eval(String),
}
