//! The one mapping from [`Error`] to a gRPC status. Internal errors are logged here with their
//! details and reach the client only as "internal error".

use crate::error::Error;

impl From<Error> for tonic::Status {
    fn from(e: Error) -> Self {
        match e {
            Error::InvalidArgument { field, message } => {
                tonic::Status::invalid_argument(format!("invalid `{field}`: {message}"))
            }
            Error::Unauthenticated(m) => tonic::Status::unauthenticated(m),
            Error::NotFound(m) => tonic::Status::not_found(format!("{m} not found")),
            Error::FailedPrecondition(m) => tonic::Status::failed_precondition(m),
            Error::ResourceExhausted(m) => tonic::Status::resource_exhausted(m),
            Error::LeaseLost => tonic::Status::failed_precondition(Error::LeaseLost.to_string()),
            internal => {
                tracing::error!(error = %internal, "request failed");
                tonic::Status::internal("internal error")
            }
        }
    }
}
