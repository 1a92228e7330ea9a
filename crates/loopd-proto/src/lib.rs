//! loopd's wire types (`loopd.v1`), generated from `proto/loopd/v1/*.proto`.
//!
//! Only the API adapters (`loopd::api::grpc`) and the client's link use these types; the rest of
//! loopd works with domain types.

#![allow(clippy::all, missing_docs)]

/// The `loopd.v1` package: messages, `loop_closure_client` and `loop_closure_server`.
pub mod v1 {
    tonic::include_proto!("loopd.v1");
}

/// Encoded `FileDescriptorSet` of the `loopd.v1` protos, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/loopd_descriptor.bin"));

pub mod connect;
