//! Compiles `proto/` to Rust with a pure-Rust protobuf compiler (no system `protoc`), writes the
//! file descriptor set for gRPC reflection, and rebuilds when the migrations change
//! (`sqlx::migrate!` embeds them).
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=migrations");
    println!("cargo:rerun-if-changed=proto");
    let fds = protox::compile(["swarmtopo/v1/swarmtopo.proto"], ["proto"])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("swarmtopo_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}
