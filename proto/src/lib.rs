//! The public API of See & Switch (`seeswitch.v1`) and the stored event schemas.
//!
//! Everything here is generated from `proto/seeswitch/v1/*.proto` by `build.rs`.

pub mod codec;

/// Package `seeswitch.v1`: services, request/response messages, event payloads and the
/// stored event envelope.
pub mod v1 {
    #![allow(missing_docs, clippy::all, clippy::pedantic)]
    tonic::include_proto!("seeswitch.v1");
}

/// Package `foxglove`: the Foxglove schemas MCAP export writes (`proto/foxglove/`).
pub mod foxglove {
    #![allow(missing_docs, clippy::all, clippy::pedantic)]
    tonic::include_proto!("foxglove");
}

/// The encoded `FileDescriptorSet` of the Foxglove schemas and the files they import: the
/// schema of every `foxglove.*` channel an MCAP export writes.
pub const FOXGLOVE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/foxglove_descriptor.bin"));

/// The encoded `FileDescriptorSet` of every `seeswitch.v1` file, served by gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/seeswitch_descriptor.bin"));
