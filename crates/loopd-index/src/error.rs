//! Typed errors of the descriptor index.

/// Everything that can go wrong when building, filling or querying an index.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IndexError {
    /// A descriptor or query was made with other settings (model, dimension, whitening) than
    /// the index holds. Mixing them would give meaningless scores, so it is refused.
    #[error("descriptor settings mismatch: index holds `{expected}`, got `{got}`")]
    SettingsMismatch { expected: String, got: String },
    /// A vector has the wrong number of components.
    #[error("{what}: expected {expected} values, got {got}")]
    DimensionMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A vector contains NaN or infinity.
    #[error("{what}: value {index} is not finite")]
    NonFinite { what: &'static str, index: usize },
    /// `k` must be at least 1.
    #[error("k must be at least 1")]
    ZeroK,
    /// PCA fit input is unusable (too few samples, requested dimension above the rank, ...).
    #[error("PCA whitening: {0}")]
    Pca(String),
    /// The eigen-decomposition did not converge.
    #[error("PCA whitening: eigen-decomposition failed: {0}")]
    Eigen(String),
    /// A serialised whitening model could not be read.
    #[error("whitening file: {0}")]
    Format(String),
}
