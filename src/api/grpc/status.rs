//! The one mapping from the domain error to gRPC status codes.

use tonic::{Code, Status};

use crate::error::Error;

/// The gRPC code of a domain error. Exhaustive on purpose: a new variant must be mapped here.
pub fn code(e: &Error) -> Code {
    match e {
        Error::InvalidArgument { .. } => Code::InvalidArgument,
        Error::NotFound { .. } => Code::NotFound,
        Error::AlreadyExists { .. } => Code::AlreadyExists,
        Error::ResourceExhausted(_) => Code::ResourceExhausted,
        Error::RateLimited { .. } => Code::ResourceExhausted,
        Error::Unauthenticated(_) => Code::Unauthenticated,
        Error::PermissionDenied(_) => Code::PermissionDenied,
        Error::FailedPrecondition(_) => Code::FailedPrecondition,
        Error::Unavailable(_) => Code::Unavailable,
        Error::Storage(_) => Code::Internal,
        Error::Internal(_) => Code::Internal,
    }
}

/// Metadata key of a rate-limited answer: milliseconds until a retry may succeed.
pub const RETRY_AFTER_MS: &str = "retry-after-ms";

/// The status returned for a domain error (a rate limit carries `retry-after-ms`).
pub fn status(e: Error) -> Status {
    let mut s = Status::new(code(&e), e.to_string());
    if let Error::RateLimited { retry_after_ms, .. } = &e
        && let Ok(v) = retry_after_ms.to_string().parse()
    {
        s.metadata_mut().insert(RETRY_AFTER_MS, v);
    }
    s
}
