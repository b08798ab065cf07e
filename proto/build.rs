//! Compiles every `.proto` under `proto/seeswitch/v1/`, and the Foxglove schemas MCAP
//! export writes (`proto/foxglove/`), with a vendored protoc, so a fresh machine needs no
//! system protoc.
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY-free: build scripts are single-threaded; PROTOC is read by prost-build below.
    unsafe { std::env::set_var("PROTOC", protoc) };
    let dir = PathBuf::from("proto/seeswitch/v1");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "proto"))
        .collect();
    files.sort();
    println!("cargo:rerun-if-changed={}", dir.display());
    for f in &files {
        println!("cargo:rerun-if-changed={}", f.display());
    }
    // The descriptor set feeds server reflection (`grpcurl list` needs no .proto files).
    let descriptors = PathBuf::from(std::env::var("OUT_DIR")?).join("seeswitch_descriptor.bin");
    tonic_prost_build::configure()
        .file_descriptor_set_path(descriptors)
        .build_server(true)
        .build_client(true)
        // Malformed messages are INVALID_ARGUMENT, not prost's INTERNAL (src/codec.rs).
        .codec_path("crate::codec::CheckedCodec")
        .compile_protos(&files, &[PathBuf::from("proto")])?;
    // The Foxglove schemas, with their own descriptor set (google/protobuf/timestamp.proto
    // included): an MCAP file carries it as each foxglove.* channel's schema.
    let foxglove = PathBuf::from("proto/foxglove/foxglove.proto");
    println!("cargo:rerun-if-changed={}", foxglove.display());
    let include = protoc_bin_vendored::include_path()?;
    tonic_prost_build::configure()
        .file_descriptor_set_path(
            PathBuf::from(std::env::var("OUT_DIR")?).join("foxglove_descriptor.bin"),
        )
        .build_server(false)
        .build_client(false)
        .compile_protos(&[foxglove], &[PathBuf::from("proto"), include])?;
    Ok(())
}
