//! Where the Switcher's native files are: the ONNX Runtime library and the cut DINOv2
//! backbone. One rule for every command that loads them (`serve`, `demo`, `doctor`, `eval`,
//! `bench`), highest first: a command-line flag, the environment (`ORT_DYLIB_PATH`,
//! `SEESWITCH_MODEL`), the config file, then the `.deps/` of the checkout the binary was built
//! from (`build.rs`), which `.ci/setup.sh` fills.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use seeswitch_switcher::embed::{MODEL_VAR, ORT_DYLIB_VAR};
use seeswitch_switcher::{Embedder, EmbedderConfig};

/// The `.deps/` folder of the checkout this binary was built from.
pub const BUILT_DEPS: &str = env!("SEESWITCH_BUILT_DEPS");
/// The library `.ci/setup.sh` extracts, relative to `.deps/`.
const BUILT_LIBRARY: &str = "onnxruntime/libonnxruntime.so.1.32.0";
/// The backbone `.ci/setup.sh` cuts, relative to `.deps/`.
const BUILT_MODEL: &str = "models/dinov2_vits14.onnx";

/// Who named a path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// A command-line flag.
    Flag(&'static str),
    /// An environment variable.
    Env(&'static str),
    /// The config file.
    Config,
    /// The checkout the binary was built from.
    BuiltIn,
}

impl fmt::Display for Source {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Source::Flag(flag) => write!(f, "from {flag}"),
            Source::Env(var) => write!(f, "from ${var}"),
            Source::Config => write!(f, "from the config file's [switcher]"),
            Source::BuiltIn => write!(f, "the default of this build, {BUILT_DEPS}"),
        }
    }
}

/// A path and who named it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Located {
    /// The path.
    pub path: PathBuf,
    /// Where it came from.
    pub source: Source,
}

impl fmt::Display for Located {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} ({})", self.path.display(), self.source)
    }
}

/// Paths given explicitly, by flags or by the config file; `None` falls through.
#[derive(Clone, Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Named {
    /// The ONNX Runtime shared library.
    pub ort_library: Option<PathBuf>,
    /// The backbone model.
    pub model: Option<PathBuf>,
}

/// The two files, each with who named it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SwitcherFiles {
    /// The ONNX Runtime shared library.
    pub library: Located,
    /// The cut DINOv2 ViT-S/14 backbone.
    pub model: Located,
}

fn env_path(var: &str) -> Option<PathBuf> {
    std::env::var_os(var)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
}

fn pick(
    flag: (Option<PathBuf>, &'static str),
    var: &'static str,
    config: Option<PathBuf>,
    built: &str,
) -> Located {
    let (path, source) = if let Some(p) = flag.0 {
        (p, Source::Flag(flag.1))
    } else if let Some(p) = env_path(var) {
        (p, Source::Env(var))
    } else if let Some(p) = config {
        (p, Source::Config)
    } else {
        (Path::new(BUILT_DEPS).join(built), Source::BuiltIn)
    };
    Located { path, source }
}

impl SwitcherFiles {
    /// Resolves both files: `flags`, then the environment, then `config`, then the build's.
    pub fn resolve(flags: Named, config: Named) -> Self {
        SwitcherFiles {
            library: pick(
                (flags.ort_library, "--ort-library"),
                ORT_DYLIB_VAR,
                config.ort_library,
                BUILT_LIBRARY,
            ),
            model: pick(
                (flags.model, "--model"),
                MODEL_VAR,
                config.model,
                BUILT_MODEL,
            ),
        }
    }

    /// Resolved from the environment and the build alone (commands without flags for them).
    pub fn from_env() -> Self {
        Self::resolve(Named::default(), Named::default())
    }

    /// Loads the backbone with `threads` intra-op threads; a failure names both paths and
    /// where each came from.
    pub fn load(&self, threads: usize) -> anyhow::Result<Embedder> {
        Embedder::new(EmbedderConfig {
            library: self.library.path.clone(),
            model: self.model.path.clone(),
            intra_threads: threads.max(1),
        })
        .with_context(|| {
            format!(
                "loading the Switcher: ONNX Runtime {}, model {}; run .ci/setup.sh, or name \
                 the files with --ort-library/--model, ${ORT_DYLIB_VAR}/${MODEL_VAR} or the \
                 config file's [switcher] ort_library/model",
                self.library, self.model
            )
        })
    }
}

/// Intra-op threads for one forward pass when none is configured: the machine's cores.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flag_wins_over_the_config_and_the_build() {
        let files = SwitcherFiles::resolve(
            Named {
                ort_library: Some("/flag/lib.so".into()),
                model: None,
            },
            Named {
                ort_library: Some("/config/lib.so".into()),
                model: Some("/config/model.onnx".into()),
            },
        );
        assert_eq!(files.library.source, Source::Flag("--ort-library"));
        assert_eq!(files.library.path, Path::new("/flag/lib.so"));
        // The environment (set by cargo for tests) comes before the config file.
        match env_path(MODEL_VAR) {
            Some(p) => assert_eq!(files.model.path, p),
            None => assert_eq!(files.model.source, Source::Config),
        }
    }

    #[test]
    fn the_build_default_is_this_checkouts_setup_folder() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        assert_eq!(Path::new(BUILT_DEPS), root.join(".deps"));
        let built = pick((None, "--x"), "SEESWITCH_TEST_UNSET_VAR", None, BUILT_MODEL);
        assert_eq!(built.source, Source::BuiltIn);
        assert!(built.path.is_file(), "{built}: run .ci/setup.sh");
    }
}
