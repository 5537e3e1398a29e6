//! Compiles `vcp.proto` with protox (a pure-Rust protobuf compiler), so that `cargo build` is
//! the only build step: no system `protoc` is needed.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let descriptors = protox::compile(["vcp.proto"], ["."])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(descriptors)?;
    // compile_fds does not know file paths: name them for cargo ourselves.
    println!("cargo:rerun-if-changed=vcp.proto");
    println!("cargo:rerun-if-changed=build.rs");
    Ok(())
}
