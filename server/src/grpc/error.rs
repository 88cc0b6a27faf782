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
            Error::LeaseLost => {
                let mut md = tonic::metadata::MetadataMap::new();
                md.insert(
                    coalition_proto::REASON_KEY,
                    tonic::metadata::MetadataValue::from_static(coalition_proto::REASON_LEASE_LOST),
                );
                tonic::Status::with_metadata(
                    tonic::Code::FailedPrecondition,
                    Error::LeaseLost.to_string(),
                    md,
                )
            }
            internal => {
                tracing::error!(error = %internal, "request failed");
                tonic::Status::internal("internal error")
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lost_lease_is_marked_by_kind_not_by_its_message() {
        assert!(coalition_proto::is_lease_lost(&Error::LeaseLost.into()));
        let look_alike = Error::FailedPrecondition("lease is not held".into());
        assert!(!coalition_proto::is_lease_lost(&look_alike.into()));
    }
}
