//! Finding and loading ONNX Runtime's shared library.
//!
//! Looked for, in this order:
//! 1. `ORT_DYLIB_PATH`, the path of `libonnxruntime.so*` (as `ort` itself reads it);
//! 2. the project-local copy that `scripts/setup.sh` installs: `.local/onnxruntime/libonnxruntime.so`
//!    under `DENKF_HOME`, under a parent of the running executable, or under the source tree;
//! 3. the `onnxruntime` package of an installed Python (`python3 -c 'import onnxruntime'`).
//!
//! A library older than [`MIN_VERSION`] or missing altogether is an error that says how to
//! install the pinned wheel.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The oldest ONNX Runtime the crate's `ort` API level accepts.
pub const MIN_VERSION: (u32, u32) = (1, 24);
/// The PyPI requirement the project pins for the runtime.
pub const PINNED_WHEEL: &str = "onnxruntime==1.32.0";
/// Where the set-up step puts the library, relative to the project root.
pub const PROJECT_LOCAL_DIR: &str = ".local/onnxruntime";

/// Which rule found the library.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RuntimeSource {
    /// The `ORT_DYLIB_PATH` variable.
    Environment,
    /// The project-local copy installed by the set-up step.
    ProjectLocal,
    /// An installed Python `onnxruntime` package.
    PythonPackage,
}

/// A located runtime library.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RuntimeLocation {
    /// Path of the shared library.
    pub path: PathBuf,
    /// How it was found.
    pub source: RuntimeSource,
}

/// Why ONNX Runtime is not usable.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// Nothing found by any rule.
    #[error(
        "ONNX Runtime not found (looked at ORT_DYLIB_PATH, {PROJECT_LOCAL_DIR}/ and the Python package). \
         Install it with `scripts/setup.sh`, or `pip install {PINNED_WHEEL}` and set \
         ORT_DYLIB_PATH to its onnxruntime/capi/libonnxruntime.so.*"
    )]
    NotFound,
    /// `ORT_DYLIB_PATH` names a file that does not exist.
    #[error("ORT_DYLIB_PATH={0} does not exist. Point it at libonnxruntime.so.* from `pip install {PINNED_WHEEL}`")]
    EnvPathMissing(PathBuf),
    /// The library's version is below [`MIN_VERSION`].
    #[error(
        "ONNX Runtime at {path} is version {version}, older than the required {}.{}. \
         Install the pinned one: `scripts/setup.sh` or `pip install {PINNED_WHEEL}`",
        MIN_VERSION.0, MIN_VERSION.1
    )]
    TooOld { path: PathBuf, version: String },
    /// The library could not be loaded or initialised.
    #[error("ONNX Runtime at {path} could not be loaded: {reason}. Install the pinned one: `scripts/setup.sh` or `pip install {PINNED_WHEEL}`")]
    Load { path: PathBuf, reason: String },
}

/// Finds the runtime library by the documented rules, without loading it.
pub fn locate_runtime() -> Result<RuntimeLocation, RuntimeError> {
    if let Some(value) = std::env::var_os("ORT_DYLIB_PATH").filter(|v| !v.is_empty()) {
        let path = PathBuf::from(value);
        return if path.is_file() {
            Ok(RuntimeLocation {
                path,
                source: RuntimeSource::Environment,
            })
        } else {
            Err(RuntimeError::EnvPathMissing(path))
        };
    }
    for root in project_roots() {
        if let Some(path) = library_in(&root.join(PROJECT_LOCAL_DIR)) {
            return Ok(RuntimeLocation {
                path,
                source: RuntimeSource::ProjectLocal,
            });
        }
    }
    if let Some(path) = python_package_library() {
        return Ok(RuntimeLocation {
            path,
            source: RuntimeSource::PythonPackage,
        });
    }
    Err(RuntimeError::NotFound)
}

/// Locates, version-checks and loads the runtime, and builds the process's ONNX environment.
pub fn init_runtime() -> Result<(RuntimeLocation, ort::environment::Environment), RuntimeError> {
    let location = locate_runtime()?;
    if let Some(version) = version_from_file_name(&location.path) {
        if parse_version(&version).is_some_and(|v| v < MIN_VERSION) {
            return Err(RuntimeError::TooOld {
                path: location.path,
                version,
            });
        }
    }
    let builder = ort::init_from(&location.path).map_err(|e| RuntimeError::Load {
        path: location.path.clone(),
        reason: e.to_string(),
    })?;
    let environment =
        builder
            .with_name("tensegrity-denkf")
            .build()
            .map_err(|e| RuntimeError::Load {
                path: location.path.clone(),
                reason: e.to_string(),
            })?;
    tracing::debug!(path = %location.path.display(), source = ?location.source, "ONNX Runtime loaded");
    Ok((location, environment))
}

/// Candidate project roots: `DENKF_HOME`, the running executable's ancestors, the source tree.
fn project_roots() -> Vec<PathBuf> {
    let mut roots = Vec::new();
    if let Some(home) = std::env::var_os("DENKF_HOME") {
        roots.push(PathBuf::from(home));
    }
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).take(4).map(Path::to_path_buf));
    }
    roots.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    roots
}

/// `libonnxruntime.so` or the newest `libonnxruntime.so.X.Y.Z` in `dir`.
fn library_in(dir: &Path) -> Option<PathBuf> {
    let plain = dir.join("libonnxruntime.so");
    if plain.is_file() {
        return Some(plain);
    }
    let mut versioned: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("libonnxruntime.so."))
        })
        .collect();
    versioned.sort();
    versioned.pop()
}

fn python_package_library() -> Option<PathBuf> {
    let python = std::env::var_os("DENKF_PYTHON").unwrap_or_else(|| "python3".into());
    let output = Command::new(python)
        .args([
            "-c",
            "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))",
        ])
        .output()
        .ok()?;
    if !output.status.success() {
        return None;
    }
    let dir = PathBuf::from(String::from_utf8_lossy(&output.stdout).trim());
    library_in(&dir.join("capi"))
}

/// `1.32.0` from `libonnxruntime.so.1.32.0` (also through a symlink).
fn version_from_file_name(path: &Path) -> Option<String> {
    let resolved = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    let name = resolved.file_name()?.to_str()?;
    name.strip_prefix("libonnxruntime.so.").map(str::to_string)
}

fn parse_version(text: &str) -> Option<(u32, u32)> {
    let mut parts = text.split('.');
    let major = parts.next()?.parse().ok()?;
    let minor = parts.next()?.parse().ok()?;
    Some((major, minor))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn version_parsing() {
        assert_eq!(parse_version("1.32.0"), Some((1, 32)));
        assert_eq!(parse_version("1.9"), Some((1, 9)));
        assert!(parse_version("x").is_none());
        assert!(parse_version("1.16.3").unwrap() < MIN_VERSION);
        assert_eq!(
            version_from_file_name(Path::new("/nowhere/libonnxruntime.so.1.32.0")).as_deref(),
            Some("1.32.0")
        );
    }

    #[test]
    fn library_in_prefers_plain_then_newest() {
        let dir = tempfile::tempdir().unwrap();
        assert!(library_in(dir.path()).is_none());
        std::fs::write(dir.path().join("libonnxruntime.so.1.24.0"), b"").unwrap();
        std::fs::write(dir.path().join("libonnxruntime.so.1.32.0"), b"").unwrap();
        assert!(library_in(dir.path())
            .unwrap()
            .ends_with("libonnxruntime.so.1.32.0"));
        std::fs::write(dir.path().join("libonnxruntime.so"), b"").unwrap();
        assert!(library_in(dir.path())
            .unwrap()
            .ends_with("libonnxruntime.so"));
    }
}
