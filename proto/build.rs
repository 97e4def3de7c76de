//! Generates ati.v1, the phone bridge (ati.bridge.v1) and the recording format (ati.record.v1), messages only, and the
//! Open Inference Protocol's `inference` package (server and client) and the descriptor set that server reflection
//! serves.
//! protoc comes from the vendored crate unless PROTOC is set.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=ati/v1/ati.proto");
    println!("cargo:rerun-if-changed=inference/grpc_predict_v2.proto");
    println!("cargo:rerun-if-changed=ati/bridge/v1/bridge.proto");
    println!("cargo:rerun-if-changed=ati/record/v1/record.proto");
    println!("cargo:rerun-if-env-changed=PROTOC");
    if std::env::var_os("PROTOC").is_none() {
        // SAFETY: build scripts are single-threaded at this point.
        unsafe { std::env::set_var("PROTOC", protoc_bin_vendored::protoc_bin_path()?) };
    }
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("ati_v1_descriptor.bin"))
        .compile_protos(&["ati/v1/ati.proto", "inference/grpc_predict_v2.proto"], &["."])?;
    // The phone bridge and the recording format have no services: messages only.
    tonic_prost_build::configure()
        .build_server(false)
        .build_client(false)
        .compile_protos(&["ati/bridge/v1/bridge.proto", "ati/record/v1/record.proto"], &["."])?;
    Ok(())
}
