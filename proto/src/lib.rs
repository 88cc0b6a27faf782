//! Generated `coalition.v1` protobuf types and tonic stubs; these types stop at the gRPC layer.

#![allow(clippy::all, missing_docs)] // generated code

/// The `coalition.v1` package.
pub mod v1 {
    tonic::include_proto!("coalition.v1");
}

/// Encoded `FileDescriptorSet` of every coalition proto, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/coalition_descriptor.bin"));

/// Response metadata key that names why a call was refused, for the refusals a client acts on
/// by kind rather than by message.
pub const REASON_KEY: &str = "coalition-reason";

/// [`REASON_KEY`]'s value on the FAILED_PRECONDITION of a Workers call whose lease token is
/// not (or no longer) the job's: the worker abandons the job.
pub const REASON_LEASE_LOST: &str = "lease-lost";

/// Whether `status` is a lost lease ([`REASON_LEASE_LOST`]).
pub fn is_lease_lost(status: &tonic::Status) -> bool {
    status.code() == tonic::Code::FailedPrecondition
        && status
            .metadata()
            .get(REASON_KEY)
            .is_some_and(|v| v == REASON_LEASE_LOST)
}
