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
        Error::FailedPrecondition(_) => Code::FailedPrecondition,
        Error::Unavailable(_) => Code::Unavailable,
        Error::Storage(_) => Code::Internal,
        Error::Internal(_) => Code::Internal,
    }
}

/// The status returned for a domain error.
pub fn status(e: Error) -> Status {
    Status::new(code(&e), e.to_string())
}
