//! How a recording's blobs are stored, whichever way it arrives — a teacher's upload, a
//! robot's rollout, the importer: each frame once, then the trajectory (its samples, which
//! name their frames by digest). The command that records it references the trajectory
//! first, then each distinct frame by digest order; a retried command references the same.

use seeswitch_digest::Digest;
use seeswitch_domain::graph::{Modality, Recording, RecordingId, Sample};
use seeswitch_store::{BlobStore, StoreError};

use crate::codec::{self, CodecError};

/// Why a stored recording's samples could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The log names a trajectory the store lacks.
    #[error("trajectory blob {0} is missing from the store: run `seeswitch store verify`")]
    Missing(Digest),
    /// The trajectory does not decode.
    #[error(transparent)]
    Codec(#[from] CodecError),
}

/// The samples of the stored trajectory `trajectory` (a recording's).
pub fn read_samples(blobs: &dyn BlobStore, trajectory: &Digest) -> Result<Vec<Sample>, ReadError> {
    let bytes = blobs
        .get_blob(trajectory)?
        .ok_or(ReadError::Missing(*trajectory))?;
    Ok(codec::decode_trajectory(&bytes)?)
}

/// A recording whose blobs are stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredRecording {
    /// The recording, naming its trajectory blob.
    pub recording: Recording,
    /// What the command recording it references: the trajectory, then each distinct frame.
    pub blob_refs: Vec<Digest>,
    /// Whether the trajectory was not in the store before (frames are counted, where a
    /// caller needs it, by [`store_frame`]).
    pub trajectory_new: bool,
}

/// Stores `frames` (each one not yet stored) and the trajectory of `samples`, whose frames
/// are among `frames` or stored before, as recording `id` taught by `modality`.
pub fn store_recording<'a>(
    blobs: &dyn BlobStore,
    id: RecordingId,
    modality: Modality,
    samples: &[Sample],
    frames: impl IntoIterator<Item = &'a [u8]>,
) -> Result<StoredRecording, StoreError> {
    // The store skips a blob it holds: no lookup of ours on a teacher's or a robot's path.
    for bytes in frames {
        blobs.put_blob(bytes)?;
    }
    let (trajectory, trajectory_new) = store_frame(blobs, &codec::encode_trajectory(samples))?;
    let mut frames: Vec<Digest> = samples.iter().map(|s| s.frame).collect();
    frames.sort_unstable();
    frames.dedup();
    let mut blob_refs = Vec::with_capacity(frames.len() + 1);
    blob_refs.push(trajectory);
    blob_refs.extend(frames);
    let recording = Recording {
        id,
        trajectory,
        len: samples.len() as u32,
        modality,
    };
    Ok(StoredRecording {
        recording,
        blob_refs,
        trajectory_new,
    })
}

/// Stores one blob of a recording (a frame, as it is encoded) unless the store holds it: its
/// digest, and whether it was new. For a caller that streams frames rather than hold them,
/// before [`store_recording`] with no frames.
pub fn store_frame(blobs: &dyn BlobStore, bytes: &[u8]) -> Result<(Digest, bool), StoreError> {
    let digest = Digest::of(bytes);
    if blobs.has_blob(&digest)? {
        return Ok((digest, false));
    }
    blobs.put_blob(bytes)?;
    Ok((digest, true))
}

#[cfg(test)]
mod tests {
    use super::*;
    use seeswitch_domain::graph::Pose;
    use seeswitch_store::MemoryStore;

    fn sample(t: u32, frame: &[u8]) -> Sample {
        Sample {
            t,
            pose: Pose {
                position: [0.4, 0.0, 0.3],
                orientation: [0.0, 1.0, 0.0, 0.0],
            },
            gripper: 0.0,
            frame: Digest::of(frame),
        }
    }

    #[test]
    fn a_recording_references_its_trajectory_then_each_distinct_frame_once() {
        let store = MemoryStore::default();
        let (a, b) = (b"frame a".as_slice(), b"frame b".as_slice());
        let samples = [sample(0, b), sample(1, a), sample(2, b)];
        let id = || RecordingId::new("d0").unwrap();
        let stored =
            store_recording(&store, id(), Modality::Joystick, &samples, [b, a, b]).unwrap();
        assert!(stored.trajectory_new);
        assert!(store.has_blob(&Digest::of(a)).unwrap() && store.has_blob(&Digest::of(b)).unwrap());
        let mut frames = [Digest::of(a), Digest::of(b)];
        frames.sort_unstable();
        assert_eq!(stored.blob_refs[1..], frames[..]);
        assert_eq!(stored.blob_refs[0], stored.recording.trajectory);
        assert_eq!(stored.recording.len, 3);
        let bytes = store
            .get_blob(&stored.recording.trajectory)
            .unwrap()
            .unwrap();
        assert_eq!(bytes, codec::encode_trajectory(&samples));
        // Again, frames already stored (a rollout's): nothing new, the same references.
        let again = store_recording(&store, id(), Modality::Joystick, &samples, []).unwrap();
        assert_eq!(
            (again.trajectory_new, &again.blob_refs),
            (false, &stored.blob_refs)
        );
    }
}
