//! Error type of the evaluation crate.

use thiserror::Error;

/// Evaluation errors; each names the file or the inputs at fault.
#[derive(Debug, Error)]
pub enum EvalError {
    /// A file could not be read.
    #[error("cannot read {path}: {reason}")]
    Io {
        /// File.
        path: String,
        /// OS error.
        reason: String,
    },
    /// A line could not be parsed.
    #[error("{path}:{line}: {reason}")]
    Parse {
        /// File.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// The file holds no poses.
    #[error("{0}: no poses")]
    Empty(String),
    /// Association found no pairs.
    #[error("found no matching timestamps with max. time diff {max_diff} s")]
    NoMatches {
        /// The association threshold.
        max_diff: f64,
    },
    /// Trajectories without timestamps must have equal length.
    #[error("trajectories have different lengths ({0} vs {1}) and no timestamps to associate")]
    LengthMismatch(usize, usize),
    /// One trajectory has timestamps and the other has none.
    #[error("cannot associate a stamped with an unstamped trajectory")]
    MixedStamps,
    /// Alignment failed.
    #[error("alignment failed: {0}")]
    Alignment(#[from] loopd_geometry::GeometryError),
    /// Not enough poses for the requested relative-pose delta.
    #[error("no pose pairs for delta {0}")]
    NoPairs(f64),
    /// Invalid argument.
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}
