//! The Switcher's errors: each message says what went wrong and what to do.

use std::path::PathBuf;

/// Everything the Switcher can fail with.
#[derive(Debug, thiserror::Error)]
pub enum SwitcherError {
    /// A path the Switcher needs was given neither in its config nor in the environment.
    #[error("{var} is not set: run .ci/setup.sh (it fills .deps/) and let .cargo/config.toml point {var} at it, or set {var} yourself")]
    MissingVar {
        /// The environment variable.
        var: &'static str,
    },
    /// The ONNX Runtime library file does not exist.
    #[error("the ONNX Runtime library {path} (ORT_DYLIB_PATH) does not exist: run .ci/setup.sh")]
    MissingLibrary {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// The model file does not exist.
    #[error("the backbone model {path} (SEESWITCH_MODEL) does not exist: run .ci/setup.sh")]
    MissingModel {
        /// Where it was looked for.
        path: PathBuf,
    },
    /// ONNX Runtime was loaded from another file earlier in this process; it cannot be swapped.
    #[error("ONNX Runtime is already loaded from {loaded} in this process; {requested} cannot be loaded as well: use one ORT_DYLIB_PATH per process")]
    RuntimeAlreadyLoaded {
        /// The library in use.
        loaded: PathBuf,
        /// The one asked for now.
        requested: PathBuf,
    },
    /// ONNX Runtime itself failed (loading the library, the model, or running it).
    #[error("ONNX Runtime: {context}: {message}")]
    Ort {
        /// What was being done.
        context: String,
        /// ONNX Runtime's own message.
        message: String,
    },
    /// The model does not have the interface the Switcher reads.
    #[error("the model {path} is not the cut DINOv2 ViT-S/14 backbone ({why}); expected input [B,3,224,224] and exactly the outputs cls [B,384], patches [B,256,384], attn [B,6,256], local [B,256,384] (a cut made before the local output was added has only the first three): re-run .ci/setup.sh")]
    WrongModel {
        /// The model file.
        path: PathBuf,
        /// What differs.
        why: String,
    },
    /// A frame is not a decodable JPEG or PNG.
    #[error("frame is not a decodable JPEG or PNG: {0}")]
    Undecodable(String),
    /// A frame decodes to a size the Switcher refuses.
    #[error("frame is {width}×{height} pixels; accepted are 1 to {max} pixels a side")]
    BadSize {
        /// Decoded width.
        width: u32,
        /// Decoded height.
        height: u32,
        /// Largest accepted side.
        max: u32,
    },
    /// An input tensor's length does not match its batch size.
    #[error("an input tensor for {batch} images holds {len} values, expected {expected}")]
    BadTensor {
        /// Images in the batch.
        batch: usize,
        /// Values given.
        len: usize,
        /// Values expected.
        expected: usize,
    },
    /// A config value outside its range.
    #[error("invalid Switcher config: {0}")]
    Config(String),
    /// Training data the heads cannot learn from.
    #[error("cannot train: {0}")]
    TrainingData(String),
    /// Bytes that are not a serialised classifier.
    #[error("not a serialised Switcher classifier: {0}")]
    Corrupt(String),
    /// A token blob a `contrast` classifier names that could not be had or is not the one
    /// named.
    #[error("token blob {digest} of a contrast classifier: {reason}; the store that holds the classifier must hold its token blobs (`seeswitch store verify` lists what is missing)")]
    TokenBlob {
        /// The blob's digest, as the classifier names it.
        digest: seeswitch_digest::Digest,
        /// Why it could not be used.
        reason: String,
    },
    /// A query whose shapes do not match the embedding the classifier was trained in.
    #[error("query embedding does not match: {0}")]
    BadQuery(String),
    /// A quantised backbone whose decisions differ from the fp32 backbone's too often.
    #[error("{model}: its decisions agree with fp32 on {agreement:.3} of {queries} queries, below the {min:.3} required; keep the fp32 backbone")]
    Disagrees {
        /// The refused model.
        model: PathBuf,
        /// Share of identical decisions.
        agreement: f64,
        /// The share required.
        min: f64,
        /// Queries compared.
        queries: usize,
    },
    /// The embedding cache directory could not be read or written.
    #[error("embedding cache {path}: {source}")]
    Cache {
        /// The file or directory.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Shorthand for the Switcher's results.
pub type Result<T, E = SwitcherError> = std::result::Result<T, E>;

/// Wraps an ONNX Runtime error with what was being done (its error type is not `Send`).
pub(crate) fn ort_err<R>(
    context: impl Into<String>,
) -> impl FnOnce(ort::Error<R>) -> SwitcherError {
    let context = context.into();
    move |e| SwitcherError::Ort {
        context,
        message: e.to_string(),
    }
}
