//! Helpers of the Switcher's tests: the real backbone (shared: ONNX Runtime allows one
//! environment per process), synthetic frames, constructed embeddings.

use std::sync::OnceLock;

use super::synth::{board_scene, png, render};
use super::{Embedder, Embedding, DIM, HEADS, PATCHES};

/// The real backbone from ORT_DYLIB_PATH / SEESWITCH_MODEL. Fails the test (never skips it)
/// when they are missing, with the error that says to run .ci/setup.sh.
pub fn embedder() -> &'static Embedder {
    shared_embedder()
}

/// The same backbone, shareable (the retraining tests hand it to a `Trainer`).
pub fn shared_embedder() -> &'static std::sync::Arc<Embedder> {
    static E: OnceLock<std::sync::Arc<Embedder>> = OnceLock::new();
    E.get_or_init(|| {
        std::sync::Arc::new(
            Embedder::from_env(2)
                .unwrap_or_else(|e| panic!("the Switcher tests need the real backbone: {e}")),
        )
    })
}

/// A PNG frame of the synthetic board: scene `class` at timestep `t`, 320×240 like a
/// camera frame (so the resize runs), on the board's textured background.
pub fn frame(class: usize, t: f32) -> Vec<u8> {
    png(&render(320, 240, Some(77), &board_scene(5, class, t)))
}

/// Embeds frames through the real backbone.
pub fn embed(frames: &[Vec<u8>]) -> Vec<Embedding> {
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    embedder().embed(&refs, crate::Input::Colour).unwrap()
}

/// An embedding whose patch `k` is the unit vector along `dir(k)`, in the last layer's
/// tokens and in the `local` ones alike, and whose attention is `att(head, patch)`.
pub fn constructed(dir: impl Fn(usize) -> usize, att: impl Fn(usize, usize) -> f32) -> Embedding {
    let mut patches = vec![0f32; PATCHES * DIM];
    for k in 0..PATCHES {
        patches[k * DIM + dir(k)] = 1.0;
    }
    let mut attn = vec![0f32; HEADS * PATCHES];
    for h in 0..HEADS {
        for k in 0..PATCHES {
            attn[h * PATCHES + k] = att(h, k);
        }
    }
    Embedding {
        cls: vec![0.0; DIM],
        local: patches.clone(),
        patches,
        attn,
    }
}
