//! The domain error: every failure a request can meet, as one enum.
//!
//! `api::grpc` maps it to `tonic::Code` and `api::http` to HTTP statuses, each in one exhaustive
//! `match` without a catch-all arm, so a new variant must be mapped in both places.

use thiserror::Error;

/// A failure of a service call.
#[derive(Debug, Error)]
pub enum Error {
    /// A field of the request is malformed. `field` names it (`keyframe.world_from_camera.qw`).
    #[error("invalid argument `{field}`: {reason}")]
    InvalidArgument {
        /// Path of the offending field.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The named object does not exist.
    #[error("{kind} `{id}` not found")]
    NotFound {
        /// What was looked up (`session`, `keyframe`).
        kind: &'static str,
        /// Its id as given.
        id: String,
    },
    /// The object exists with different content.
    #[error("{kind} `{id}` already exists: {reason}")]
    AlreadyExists {
        /// What kind of object (`keyframe`).
        kind: &'static str,
        /// Its id.
        id: String,
        /// How the new content differs.
        reason: String,
    },
    /// A request exceeded a configured limit (message size, queue length).
    #[error("resource exhausted: {0}")]
    ResourceExhausted(String),
    /// A rate or concurrency limit refused the request for now; it may be retried after
    /// `retry_after_ms`.
    #[error("rate limited: {reason}; retry after {retry_after_ms} ms")]
    RateLimited {
        /// Which limit (`keyframes per second of this token`).
        reason: String,
        /// When a retry may succeed, milliseconds.
        retry_after_ms: u64,
    },
    /// The request carries no usable credentials: no token, a malformed, unknown, revoked or
    /// expired one. The message says which and what to do.
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// The credentials are valid but do not allow this operation.
    #[error("permission denied: {0}")]
    PermissionDenied(String),
    /// The request needs something the server is not set up for (a backend, weights).
    #[error("failed precondition: {0}")]
    FailedPrecondition(String),
    /// The server is shutting down and takes no new work.
    #[error("unavailable: {0}")]
    Unavailable(String),
    /// The store failed; nothing was acknowledged.
    #[error("storage error: {0}")]
    Storage(String),
    /// A bug or an unexpected state.
    #[error("internal error: {0}")]
    Internal(String),
}

impl Error {
    /// An [`Error::InvalidArgument`] for `field`.
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Error::InvalidArgument {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// A short, stable label for metrics (`invalid_argument`, `not_found`, ...).
    pub fn kind_label(&self) -> &'static str {
        match self {
            Error::InvalidArgument { .. } => "invalid_argument",
            Error::NotFound { .. } => "not_found",
            Error::AlreadyExists { .. } => "already_exists",
            Error::ResourceExhausted(_) => "resource_exhausted",
            Error::RateLimited { .. } => "rate_limited",
            Error::Unauthenticated(_) => "unauthenticated",
            Error::PermissionDenied(_) => "permission_denied",
            Error::FailedPrecondition(_) => "failed_precondition",
            Error::Unavailable(_) => "unavailable",
            Error::Storage(_) => "storage",
            Error::Internal(_) => "internal",
        }
    }
}

/// A geometry routine failed on the pipeline's own data (RANSAC, refinement, the pose graph).
impl From<loopd_geometry::GeometryError> for Error {
    fn from(e: loopd_geometry::GeometryError) -> Self {
        Error::Internal(format!("geometry: {e}"))
    }
}

/// DISK, LightGlue or their feature sets failed.
impl From<loopd_features::FeaturesError> for Error {
    fn from(e: loopd_features::FeaturesError) -> Self {
        Error::Internal(format!("local features: {e}"))
    }
}

/// A place-recognition model (VLAD, DINOv2, AnyLoc) failed on an image.
impl From<loopd_place::PlaceError> for Error {
    fn from(e: loopd_place::PlaceError) -> Self {
        Error::Internal(format!("place descriptor: {e}"))
    }
}

/// The descriptor index refused an operation (a wrong dimension or settings id).
impl From<loopd_index::IndexError> for Error {
    fn from(e: loopd_index::IndexError) -> Self {
        Error::Internal(format!("descriptor index: {e}"))
    }
}

/// A value stored by the server itself (the pipeline's JSON state) could not be read or written.
impl From<serde_json::Error> for Error {
    fn from(e: serde_json::Error) -> Self {
        Error::Storage(format!("pipeline state: {e}"))
    }
}

impl From<rusqlite::Error> for Error {
    fn from(e: rusqlite::Error) -> Self {
        Error::Storage(e.to_string())
    }
}

/// Result with the domain [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
