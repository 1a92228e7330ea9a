//! Error types of the geometry crate.

use thiserror::Error;

/// Errors from the geometric algorithms; each names the offending input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeometryError {
    /// Umeyama needs at least 3 correspondences.
    #[error("need at least 3 point pairs, got {0}")]
    TooFewPoints(usize),
    /// An estimator needs more correspondences than it was given.
    #[error("need at least {need} correspondences, got {got}")]
    TooFewCorrespondences {
        /// Minimum the estimator needs.
        need: usize,
        /// Number given.
        got: usize,
    },
    /// The two point sets differ in length.
    #[error("point sets differ in length: {source_len} source vs {target_len} target points")]
    LengthMismatch {
        /// Number of source points.
        source_len: usize,
        /// Number of target points.
        target_len: usize,
    },
    /// All source points coincide (zero variance), so rotation and scale are undefined.
    #[error("source points have zero variance (all points coincide)")]
    ZeroVariance,
    /// The points lie on a line (rank-deficient cross-covariance): rotation about it is undefined.
    #[error("points are collinear: cross-covariance has rank {rank} (< 2)")]
    Collinear {
        /// Numerical rank of the cross-covariance.
        rank: usize,
    },
    /// A scale must be finite and positive.
    #[error("invalid scale {0}: must be finite and > 0")]
    InvalidScale(f64),
    /// A value that must be finite is NaN or infinite.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// A pose-graph edge refers to a node that does not exist.
    #[error("edge {edge} refers to node {node}, but the graph has {nodes} nodes")]
    UnknownNode {
        /// Edge index.
        edge: usize,
        /// Node index referred to.
        node: usize,
        /// Number of nodes.
        nodes: usize,
    },
    /// A pose-graph edge information matrix is not symmetric positive definite.
    #[error("edge {0}: information matrix is not symmetric positive definite")]
    BadInformation(usize),
    /// The sparse Cholesky factorisation of the normal equations failed.
    #[error("sparse Cholesky failed: {0}")]
    Solver(String),
    /// Invalid parameter.
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
}
