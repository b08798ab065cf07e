//! Entry points of the fuzz targets (the `fuzz/` crate, cargo-fuzz): each feeds untrusted
//! bytes through the decoders the server uses on them. Any input may be refused with an
//! error; a panic, a hang or a runaway allocation is a finding. The stable-toolchain test
//! below replays every file of `fuzz/corpus/<target>/` through its entry, so the corpus
//! (seeds and past findings) is checked by `cargo test` too.

use prost::Message;
use seeswitch_migrations::{Schema, CURRENT};
use seeswitch_proto::v1 as pb;

use seeswitch_domain::graph::{PartId, RecordingId, Sample, TaskId};

/// One fuzz target's entry: takes any bytes, must return.
pub type Entry = fn(&[u8]);

/// The fuzz targets, by name (`fuzz/fuzz_targets/<name>.rs`, `fuzz/corpus/<name>/`).
pub const TARGETS: &[(&str, Entry)] = &[
    ("recording_chunk", recording_chunk),
    ("execute_request", execute_request),
    ("stored_event", stored_event),
    ("npz", npz),
    ("frame", frame),
    ("trajectory", trajectory),
    ("request", request),
    ("bag_message", bag_message),
    ("client_certificate", client_certificate),
    ("wire_event", wire_event),
];

/// Decodes `bytes` as `T` the way every service does (`seeswitch_proto::codec`): it may
/// refuse them, but only as the sender's mistake, never INTERNAL.
fn decode_as<T: Message + Default>(bytes: &[u8]) {
    if let Err(status) = seeswitch_proto::codec::decode::<T>(bytes) {
        assert_eq!(status.code(), tonic::Code::InvalidArgument, "{status:?}");
    }
}

/// The request message of every RPC: the first byte picks which, the rest is the message.
pub fn request(bytes: &[u8]) {
    let Some((which, message)) = bytes.split_first() else {
        return;
    };
    let decoders: [fn(&[u8]); 25] = [
        decode_as::<pb::AddPrincipalRequest>,
        decode_as::<pb::AnomalyRequest>,
        decode_as::<pb::AnswerAnomalyRequest>,
        decode_as::<pb::BackupRequest>,
        decode_as::<pb::CreateTaskRequest>,
        decode_as::<pb::DiffGraphRequest>,
        decode_as::<pb::DismissAnomalyRequest>,
        decode_as::<pb::ExecuteRequest>,
        decode_as::<pb::GetGraphRequest>,
        decode_as::<pb::IssueTokenRequest>,
        decode_as::<pb::ListPrincipalsRequest>,
        decode_as::<pb::ListTasksRequest>,
        decode_as::<pb::RaiseAnomalyRequest>,
        decode_as::<pb::ReadAllRequest>,
        decode_as::<pb::ReadStreamRequest>,
        decode_as::<pb::RecordingChunk>,
        decode_as::<pb::RevokePrincipalRequest>,
        decode_as::<pb::RevokeTokenRequest>,
        decode_as::<pb::RoleRequest>,
        decode_as::<pb::SubscribeRequest>,
        decode_as::<pb::WatchAnomaliesRequest>,
        decode_as::<pb::AuditRequest>,
        decode_as::<pb::ReplayRequest>,
        decode_as::<pb::ListSessionsRequest>,
        decode_as::<pb::ExportRequest>,
    ];
    decoders[usize::from(*which) % decoders.len()](message);
}

/// A Teaching upload message, decoded and checked into domain values as `api::teaching`
/// does: ids, frame header, pose, sample.
pub fn recording_chunk(bytes: &[u8]) {
    let Ok(chunk) = pb::RecordingChunk::decode(bytes) else {
        return;
    };
    match chunk.chunk {
        Some(pb::recording_chunk::Chunk::Header(h)) => {
            let _ = TaskId::new(h.task);
            let _ = PartId::new(h.part);
            let _ = RecordingId::new(h.recording);
            let _ = crate::codec::modality_from_pb(h.modality);
        }
        Some(pb::recording_chunk::Chunk::Sample(s)) => {
            if seeswitch_switcher::frame::check_frame(&s.frame).is_err() {
                return;
            }
            if let Ok(pose) = crate::codec::pose_from_wire(s.position, s.orientation) {
                let sample = Sample {
                    t: s.t,
                    pose,
                    gripper: s.gripper,
                    frame: seeswitch_digest::Digest::of(&s.frame),
                };
                let _ = seeswitch_domain::graph::validate_samples(&[sample]);
            }
        }
        None => {}
    }
}

/// An Execution stream message, decoded and checked as `api::execution` does.
pub fn execute_request(bytes: &[u8]) {
    let Ok(req) = pb::ExecuteRequest::decode(bytes) else {
        return;
    };
    match req.msg {
        Some(pb::execute_request::Msg::Open(o)) => {
            let _ = TaskId::new(o.task);
            if let Some(c) = &o.camera {
                let _ = crate::codec::session::camera_from_pb(c).check();
            }
        }
        Some(pb::execute_request::Msg::Observation(o)) => {
            let _ = crate::codec::pose_from_wire(o.position, o.orientation);
            let _ = seeswitch_switcher::frame::check_frame(&o.frame);
        }
        Some(pb::execute_request::Msg::Command(c)) => {
            let _ = pb::UserCommandKind::try_from(c.kind);
        }
        None => {}
    }
}

/// A stored payload through the upcasters and the decoder of its type: the first byte picks
/// the event type, the second the stored schema version, the rest is the payload.
pub fn stored_event(bytes: &[u8]) {
    let [ty, version, payload @ ..] = bytes else {
        return;
    };
    let (event_type, _) = CURRENT[*ty as usize % CURRENT.len()];
    let schema = Schema::seeswitch();
    let version = u32::from(*version % 4);
    if crate::principals::decode_stored(&schema, event_type, version, payload).is_err() {
        let _ = crate::codec::decode_stored(&schema, event_type, version, payload);
    }
}

/// A message body of the JetStream log, as a replica decodes what another server (or
/// anything with write access to the stream) published.
pub fn wire_event(bytes: &[u8]) {
    if let Ok(wire) = seeswitch_store::wire::decode_event("fuzz", bytes) {
        let again =
            seeswitch_store::wire::encode_event(&wire.stream, &wire.event, wire.recorded_at_us);
        let back =
            seeswitch_store::wire::decode_event("fuzz", &again).expect("what was encoded decodes");
        assert_eq!(back, wire);
    }
}

/// An `.npz` recording of the authors' format, under a small decompression budget.
pub fn npz(bytes: &[u8]) {
    let _ = crate::import::npz::decode_npz_limited(bytes, 16 << 20);
}

/// A frame: the header check every upload gets, then the Switcher's full decode and resize,
/// as each backbone input.
pub fn frame(bytes: &[u8]) {
    if seeswitch_switcher::frame::check_frame(bytes).is_ok() {
        for input in seeswitch_switcher::Input::ALL {
            let _ = seeswitch_switcher::embed::preprocess(bytes, input);
        }
    }
}

/// A client certificate (DER) a TLS connection presented: the principal it names, as the
/// gRPC server and the console read it. The handshake has checked its signature, but its
/// contents are the holder's.
pub fn client_certificate(bytes: &[u8]) {
    let _ = crate::principals::certificate_principal(bytes);
}

/// A message of an imported MCAP file (`seeswitch import mcap`): the first byte picks the
/// schema (ROS 2 CDR or Foxglove protobuf), the rest is the message, decoded as the importer
/// decodes each of its stream's messages (raw pixels encoded as PNG).
pub fn bag_message(bytes: &[u8]) {
    use crate::import::bag::messages::{self, GripperJoints, Schema};
    let Some((which, message)) = bytes.split_first() else {
        return;
    };
    let schemas = [
        Schema::RosCompressedImage,
        Schema::RosImage,
        Schema::RosPoseStamped,
        Schema::RosJointState,
        Schema::FoxgloveCompressedImage,
        Schema::FoxgloveRawImage,
        Schema::FoxglovePoseInFrame,
        Schema::FoxgloveJointStates,
    ];
    let schema = schemas[usize::from(*which) % schemas.len()];
    let _ = messages::stamp(schema, message);
    let _ = messages::frame(schema, message);
    let _ = messages::pose(schema, message);
    let _ = messages::gripper(schema, message, &GripperJoints::Auto);
}

/// A trajectory blob as stored.
pub fn trajectory(bytes: &[u8]) {
    let _ = crate::codec::decode_trajectory(bytes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_domain::graph::{Pose, TaskEvent};

    /// Valid inputs for each target, from the real encoders: libFuzzer mutates from these.
    fn seeds() -> Vec<(&'static str, Vec<u8>)> {
        let png = seeswitch_switcher::frame::encode_png(16, 16, 1, &[7u8; 256]).unwrap();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
            .encode(&[90u8; 16 * 16 * 3], 16, 16, image::ExtendedColorType::Rgb8)
            .unwrap();
        let sample = pb::Sample {
            t: 0,
            position: vec![0.4, 0.0, 0.3],
            orientation: vec![1.0, 0.0, 0.0, 0.0],
            gripper: 0.0,
            frame: png.clone(),
        };
        let chunk = |c| pb::RecordingChunk { chunk: Some(c) }.encode_to_vec();
        let exec = |m| pb::ExecuteRequest { msg: Some(m) }.encode_to_vec();
        let header = pb::RecordingHeader {
            task: "peg".into(),
            recording: "d0".into(),
            part: "s0".into(),
            modality: 1,
            ..Default::default()
        };
        let event = |e: &TaskEvent| {
            let (t, payload) = crate::codec::encode(e);
            let i = CURRENT.iter().position(|(c, _)| *c == t).unwrap() as u8;
            let v = CURRENT[i as usize].1 as u8;
            [vec![i, v], payload].concat()
        };
        let traj = vec![Sample {
            t: 0,
            pose: Pose {
                position: [0.4, 0.0, 0.3],
                orientation: [1.0, 0.0, 0.0, 0.0],
            },
            gripper: 0.0,
            frame: seeswitch_digest::Digest::of(&png),
        }];
        let rec = crate::import::npz::Recording {
            traj: vec![[0.4, 0.0, 0.3]; 2],
            ori: vec![[1.0, 0.0, 0.0, 0.0]; 2],
            grip: vec![0.0, 1.0],
            frames: vec![
                crate::import::npz::GrayFrame {
                    width: 16,
                    height: 16,
                    pixels: vec![3; 256],
                };
                2
            ],
        };
        vec![
            (
                "recording_chunk",
                chunk(pb::recording_chunk::Chunk::Header(header)),
            ),
            (
                "recording_chunk",
                chunk(pb::recording_chunk::Chunk::Sample(sample.clone())),
            ),
            (
                "execute_request",
                exec(pb::execute_request::Msg::Open(pb::ExecuteOpen {
                    task: "peg".into(),
                    session: "s1".into(),
                    ..Default::default()
                })),
            ),
            (
                "execute_request",
                exec(pb::execute_request::Msg::Observation(pb::Observation {
                    seq: 0,
                    frame: png.clone(),
                    position: sample.position.clone(),
                    orientation: sample.orientation.clone(),
                    gripper: 0.0,
                })),
            ),
            (
                "stored_event",
                event(&TaskEvent::TaskCreated {
                    name: "peg pick".into(),
                    context_window: 10,
                }),
            ),
            ("stored_event", {
                let (t, payload) =
                    crate::principals::encode(&crate::principals::PrincipalEvent::Added {
                        name: "robot:a".into(),
                        roles: [crate::principals::Role::Robot].into(),
                    });
                let i = CURRENT.iter().position(|(c, _)| *c == t).unwrap() as u8;
                [vec![i, 1], payload].concat()
            }),
            (
                "npz",
                crate::import::npz::encode_npz(&rec, crate::import::npz::Compression::Deflated)
                    .unwrap(),
            ),
            ("frame", png.clone()),
            ("frame", jpeg),
            ("trajectory", crate::codec::encode_trajectory(&traj)),
            // `request`: selector byte 4 (CreateTaskRequest), 13 (ReadAllRequest), 2
            // (AnswerAnomalyRequest), then a length that runs past the end.
            ("request", {
                let create = pb::CreateTaskRequest {
                    task: "peg".into(),
                    name: "peg pick".into(),
                    command_id: "c1".into(),
                    ..Default::default()
                };
                [vec![4], create.encode_to_vec()].concat()
            }),
            ("request", {
                let read = pb::ReadAllRequest {
                    from_position: 3,
                    max: 10,
                };
                [vec![13], read.encode_to_vec()].concat()
            }),
            ("request", {
                let answer = pb::AnswerAnomalyRequest {
                    task: "peg".into(),
                    anomaly: "s1-a1".into(),
                    kind: pb::AnswerKind::Approve as i32,
                };
                [vec![2], answer.encode_to_vec()].concat()
            }),
            ("request", vec![4, 0x0a, 0x7f, b'p']),
            // `bag_message`: selector 0 (a ROS 2 CompressedImage with a PNG), 2 (PoseStamped),
            // 3 (JointState), 5 (a Foxglove RawImage).
            ("bag_message", {
                let mut w = crate::import::bag::cdr::testing::Writer::new();
                w.header(1, 2, "camera").string("png").bytes(&png);
                [vec![0], w.0].concat()
            }),
            ("bag_message", {
                let mut w = crate::import::bag::cdr::testing::Writer::new();
                w.header(1, 2, "base");
                for v in [0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0] {
                    w.f64(v);
                }
                [vec![2], w.0].concat()
            }),
            ("bag_message", {
                let mut w = crate::import::bag::cdr::testing::Writer::new();
                w.header(1, 2, "")
                    .u32(2)
                    .string("finger_1")
                    .string("finger_2");
                w.u32(2).f64(0.02).f64(0.02).u32(0).u32(0);
                [vec![3], w.0].concat()
            }),
            ("bag_message", {
                let raw = seeswitch_proto::foxglove::RawImage {
                    width: 16,
                    height: 16,
                    encoding: "mono8".into(),
                    step: 16,
                    data: vec![9; 256],
                    ..Default::default()
                };
                [vec![5], raw.encode_to_vec()].concat()
            }),
            // `client_certificate`: one naming `teacher:alice`, as `seeswitch cert client`
            // makes them.
            ("client_certificate", {
                let uri = crate::principals::certificate_uri("teacher:alice");
                let mut p = rcgen::CertificateParams::default();
                p.subject_alt_names = vec![rcgen::SanType::URI(uri.as_str().try_into().unwrap())];
                let key = rcgen::KeyPair::generate().unwrap();
                p.self_signed(&key).unwrap().der().to_vec()
            }),
            // `wire_event`: an event with a blob reference, as the JetStream store publishes it.
            ("wire_event", {
                let event = seeswitch_store::NewEvent {
                    id: "e1".into(),
                    event_type: "DemonstrationRecorded".into(),
                    schema_version: 2,
                    actor: "teacher:alice".into(),
                    correlation_id: "c1".into(),
                    payload: vec![8, 1],
                    blob_refs: vec![seeswitch_digest::Digest::of(b"frame")],
                };
                seeswitch_store::wire::encode_event("task-1", &event, 0)
            }),
        ]
    }

    /// Rewrites the seed files of `fuzz/corpus/` (run by hand when an encoder changes:
    /// `cargo test -p seeswitch-server write_seed_corpus -- --ignored`).
    #[test]
    #[ignore = "writes into the source tree; run by hand"]
    fn write_seed_corpus() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus");
        for (i, (name, bytes)) in seeds().into_iter().enumerate() {
            let dir = root.join(name);
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(dir.join(format!("seed-{i}")), bytes).unwrap();
        }
    }

    #[test]
    fn the_seeds_are_valid_inputs() {
        for (name, bytes) in seeds() {
            match name {
                "npz" => assert!(crate::import::npz::decode_npz(&bytes).is_ok()),
                "frame" => assert!(seeswitch_switcher::Input::ALL
                    .into_iter()
                    .all(|input| seeswitch_switcher::embed::preprocess(&bytes, input).is_ok())),
                "trajectory" => assert!(crate::codec::decode_trajectory(&bytes).is_ok()),
                "wire_event" => {
                    assert!(seeswitch_store::wire::decode_event("seed", &bytes).is_ok())
                }
                "client_certificate" => assert_eq!(
                    crate::principals::certificate_principal(&bytes).unwrap(),
                    Some("teacher:alice".into())
                ),
                "bag_message" => {
                    use crate::import::bag::messages::{self, GripperJoints, Schema};
                    let (which, message) = bytes.split_first().unwrap();
                    let ok = match which {
                        0 => messages::frame(Schema::RosCompressedImage, message).is_ok(),
                        2 => messages::pose(Schema::RosPoseStamped, message).is_ok(),
                        3 => {
                            messages::gripper(Schema::RosJointState, message, &GripperJoints::Auto)
                                .is_ok()
                        }
                        _ => messages::frame(Schema::FoxgloveRawImage, message).is_ok(),
                    };
                    assert!(ok, "seed {which}");
                }
                _ => {}
            }
        }
    }

    /// Replays `fuzz/corpus/<target>/*` through each entry (stable toolchain, no libFuzzer).
    #[test]
    fn every_corpus_file_is_handled_without_a_panic() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus");
        let mut replayed = 0;
        for (name, entry) in TARGETS {
            let dir = root.join(name);
            let files = std::fs::read_dir(&dir).unwrap_or_else(|e| {
                panic!("{}: {e} (every target has a seed corpus)", dir.display())
            });
            let mut n = 0;
            for f in files {
                let path = f.unwrap().path();
                entry(&std::fs::read(&path).unwrap());
                n += 1;
            }
            assert!(n > 0, "{} is empty", dir.display());
            replayed += n;
        }
        assert!(replayed >= TARGETS.len());
    }
}
