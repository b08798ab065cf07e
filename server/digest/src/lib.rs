//! Content digests: the names of blobs (frames, trajectories) and of trained classifiers.

use std::fmt;
use std::str::FromStr;

/// A BLAKE3 digest of some bytes; the key of the content-addressed blob store.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Digest(pub [u8; 32]);

impl Digest {
    /// The digest of `bytes`.
    pub fn of(bytes: &[u8]) -> Self {
        Digest(*blake3::hash(bytes).as_bytes())
    }

    /// The raw 32 bytes.
    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// Parses 32 raw bytes (as carried in protobuf `bytes` fields).
    pub fn from_slice(bytes: &[u8]) -> Result<Self, DigestError> {
        let arr: [u8; 32] = bytes
            .try_into()
            .map_err(|_| DigestError::Length(bytes.len()))?;
        Ok(Digest(arr))
    }

    /// Lower-case hex, as printed in logs and by `store verify`.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

/// A digest that could not be parsed.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DigestError {
    /// Not 32 bytes long.
    #[error("a digest is 32 bytes, got {0}")]
    Length(usize),
    /// Not 64 hex characters.
    #[error("a digest is 64 hex characters: {0:?}")]
    Hex(String),
}

impl FromStr for Digest {
    type Err = DigestError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.len() != 64 || !s.is_ascii() {
            return Err(DigestError::Hex(s.to_string()));
        }
        let mut out = [0u8; 32];
        for (i, chunk) in s.as_bytes().chunks(2).enumerate() {
            let pair = std::str::from_utf8(chunk).map_err(|_| DigestError::Hex(s.to_string()))?;
            out[i] = u8::from_str_radix(pair, 16).map_err(|_| DigestError::Hex(s.to_string()))?;
        }
        Ok(Digest(out))
    }
}

impl fmt::Display for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_hex())
    }
}

impl fmt::Debug for Digest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Short form: enough to tell blobs apart in a log line.
        write!(f, "Digest({}…)", &self.to_hex()[..12])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trip() {
        let d = Digest::of(b"frame");
        assert_eq!(d.to_hex().parse::<Digest>().unwrap(), d);
        assert!("zz".parse::<Digest>().is_err());
        assert_eq!(Digest::from_slice(&[0; 3]), Err(DigestError::Length(3)));
    }
}
