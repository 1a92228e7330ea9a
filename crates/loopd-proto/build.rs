//! Compiles `proto/loopd/v1/*.proto` with protox (a pure-Rust protobuf compiler, so no `protoc` is
//! needed) and generates prost messages and tonic client and server code.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Read at run time, not with `env!`: cargo shares one build-script binary between checkouts
    // of the workspace that use the same target directory (its hash has the package's path
    // relative to the workspace), so a compile-time path would name whichever checkout built it.
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let files = [
        "loopd/v1/common.proto",
        "loopd/v1/sessions.proto",
        "loopd/v1/keyframes.proto",
        "loopd/v1/maps.proto",
        "loopd/v1/pipeline.proto",
        "loopd/v1/loop_closure.proto",
        "loopd/v1/admin.proto",
    ];
    for f in &files {
        println!("cargo:rerun-if-changed={}", root.join(f).display());
    }
    let fds = protox::compile(files, [&root])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("loopd_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}
