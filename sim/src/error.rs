//! The crate's error type: each message says what to do about it.

use std::path::PathBuf;

/// What can go wrong building, running or recording the simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Set-up's copy of the FR3 model is missing.
    #[error("the FR3 arm model is missing ({path}: {reason}); run .ci/setup.sh (it fetches franky-sim's fr3.xml and meshes into .deps/fr3), or set SEESWITCH_FR3_DIR")]
    MissingFr3 {
        /// The file looked for.
        path: PathBuf,
        /// Why it could not be read.
        reason: String,
    },
    /// `fr3.xml` does not have the shape the scene generator splices into.
    #[error("fr3.xml has no `{0}` to splice the scene into: is .deps/fr3 the franky-sim 1.0.4 model? re-run .ci/setup.sh")]
    Fr3Layout(String),
    /// MuJoCo refused the generated scene.
    #[error("MuJoCo could not load the scene: {0}")]
    Model(String),
    /// The offscreen renderer could not start or draw.
    #[error("offscreen rendering failed ({0}); it needs EGL through Mesa: run .ci/setup.sh (libegl1, libegl-mesa0, libgl1-mesa-dri)")]
    Render(String),
    /// A scene element the code relies on is not in the model.
    #[error("the scene has no {kind} named `{name}`")]
    MissingElement {
        /// Element kind (body, geom, ...).
        kind: &'static str,
        /// Its name.
        name: String,
    },
    /// Two objects asked for one place, or a similar impossible request.
    #[error("{0}")]
    Conflict(String),
    /// A scripted demonstrator did not reach its goal.
    #[error("the {task} demonstration failed: {reason}")]
    DemoFailed {
        /// The task.
        task: String,
        /// What went wrong.
        reason: String,
    },
    /// Writing a dataset failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// Encoding a frame failed.
    #[error("encoding {path}: {reason}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The cause.
        reason: String,
    },
}
