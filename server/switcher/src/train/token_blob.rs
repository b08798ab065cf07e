//! One training example's patch tokens as a blob of their own, which a `contrast` classifier
//! names by digest instead of copying into its bytes.
//!
//! A frame that stays in a DS's training set (every frame, from one retraining to the next,
//! unless the graph drops it) then costs its tokens once in the store, not once per
//! retraining: the same tokens are the same bytes, so the same blob. The bytes are exact
//! (`f32`, little-endian), so a classifier loaded through its blobs decides bit for bit as
//! the one trained; the classifier's own bytes, and so its digest, hold the blobs' digests,
//! so the digest still names every value it decides on.
//!
//! Layout: [`MAGIC`], then `PATCHES·DIM` little-endian `f32`s.

use crate::error::{Result, SwitcherError};
use crate::{DIM, PATCHES};
use seeswitch_digest::Digest;

/// The first bytes of a token blob.
const MAGIC: &[u8; 8] = b"SSWTOK01";
/// A token blob's length: the magic and one set of patch tokens.
pub const TOKEN_BLOB_BYTES: usize = MAGIC.len() + 4 * PATCHES * DIM;

/// The blob of one example's `PATCHES·DIM` patch tokens.
pub(crate) fn encode(tokens: &[f32]) -> Vec<u8> {
    debug_assert_eq!(tokens.len(), PATCHES * DIM);
    let mut w = Vec::with_capacity(TOKEN_BLOB_BYTES);
    w.extend_from_slice(MAGIC);
    for x in tokens {
        w.extend_from_slice(&x.to_le_bytes());
    }
    w
}

/// The digest a classifier names `tokens` by: that of their blob, hashed as it would be
/// written, without building it.
pub(crate) fn digest(tokens: &[f32]) -> Digest {
    let mut hasher = blake3::Hasher::new();
    hasher.update(MAGIC);
    let mut chunk = Vec::with_capacity(4 * 4096);
    for part in tokens.chunks(4096) {
        chunk.clear();
        chunk.extend(part.iter().flat_map(|x| x.to_le_bytes()));
        hasher.update(&chunk);
    }
    Digest(*hasher.finalize().as_bytes())
}

/// The tokens of the blob `digest` names; refuses bytes that are not a token blob or are not
/// the ones named (whoever fetched them).
pub(crate) fn decode(digest: &Digest, bytes: &[u8]) -> Result<Vec<f32>> {
    let refuse = |why: &str| SwitcherError::TokenBlob {
        digest: *digest,
        reason: why.to_string(),
    };
    if Digest::of(bytes) != *digest {
        return Err(refuse(
            "its bytes do not hash to the digest the classifier names",
        ));
    }
    if bytes.len() != TOKEN_BLOB_BYTES || !bytes.starts_with(MAGIC) {
        return Err(refuse("not a token blob (SSWTOK01 and 256·384 f32s)"));
    }
    Ok(bytes[MAGIC.len()..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn switcher_token_blob_round_trips_exactly_and_refuses_another_blob() {
        let tokens: Vec<f32> = (0..PATCHES * DIM)
            .map(|i| (i as f32).sin() * 1e-3)
            .collect();
        let blob = encode(&tokens);
        let d = digest(&tokens);
        assert_eq!(Digest::of(&blob), d);
        let back = decode(&d, &blob).unwrap();
        assert!(back
            .iter()
            .zip(&tokens)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        // Bytes of another digest, or not a token blob, are refused with the digest named.
        let other = encode(&vec![0.0; PATCHES * DIM]);
        let err = decode(&d, &other).unwrap_err().to_string();
        assert!(err.contains(&d.to_hex()), "{err}");
        let short = b"SSWTOK01".to_vec();
        assert!(decode(&Digest::of(&short), &short).is_err());
    }
}
