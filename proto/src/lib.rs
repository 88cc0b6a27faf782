//! Generated `coalition.v1` protobuf types and tonic stubs; these types stop at the gRPC layer.

#![allow(clippy::all, missing_docs)] // generated code

/// The `coalition.v1` package.
pub mod v1 {
    tonic::include_proto!("coalition.v1");
}

/// Encoded `FileDescriptorSet` of every coalition proto, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/coalition_descriptor.bin"));
