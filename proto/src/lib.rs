//! # ati-proto — the daemon's gRPC contract
//!
//! Generated from `proto/ati/v1/ati.proto` (package `ati.v1`) and
//! `proto/inference/grpc_predict_v2.proto` (the Open Inference Protocol, package `inference`).
//! ati.v1 holds the Decision, Policy and Telemetry
//! services, their messages, and the encoded descriptor set for server reflection. Clients in other
//! languages generate their stubs from the same file (e.g. `python -m grpc_tools.protoc`).

/// The Open Inference Protocol (KServe v2) over gRPC: what L4 servers speak.
pub mod inference {
    tonic::include_proto!("inference");
}

/// The phone bridge (`proto/ati/bridge/v1/bridge.proto`): messages between atid and the camera
/// agent on a phone, length-delimited over an adb `localabstract:` stream.
pub mod bridge {
    pub mod v1 {
        tonic::include_proto!("ati.bridge.v1");
    }
}

/// The recording format (`proto/ati/record/v1/record.proto`): what `atid serve --record` writes
/// and `atid replay` plays.
pub mod record {
    pub mod v1 {
        tonic::include_proto!("ati.record.v1");
    }
}

pub mod v1 {
    tonic::include_proto!("ati.v1");

    /// The encoded `FileDescriptorSet` of ati.v1, for `tonic-reflection`.
    pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("ati_v1_descriptor");
}
