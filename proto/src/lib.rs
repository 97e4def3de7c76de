//! # ati-proto — the daemon's gRPC contract
//!
//! Generated from `proto/ati/v1/ati.proto` (package `ati.v1`): the Decision, Policy and Telemetry
//! services, their messages, and the encoded descriptor set for server reflection. Clients in other
//! languages generate their stubs from the same file (e.g. `python -m grpc_tools.protoc`).

pub mod v1 {
    tonic::include_proto!("ati.v1");

    /// The encoded `FileDescriptorSet` of ati.v1, for `tonic-reflection`.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("ati_v1_descriptor");
}
