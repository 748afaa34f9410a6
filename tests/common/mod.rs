//! Helpers shared by the integration tests: the project's Python and its scripts.

#![allow(dead_code)]

pub mod dds;
pub mod samples;

use std::path::PathBuf;
use std::process::Command;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The Python with the project's test requirements: `DENKF_PYTHON`, else `.venv/bin/python`.
/// The interop tests need it; `scripts/setup.sh` creates it.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("DENKF_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = root().join(".venv/bin/python");
    assert!(
        venv.exists(),
        "the interop tests need the project's Python environment: run scripts/setup.sh first \
         (or set DENKF_PYTHON to a Python with requirements.txt installed)"
    );
    venv
}

/// Runs `python tests/interop/SCRIPT args...`, panicking with its output unless it succeeds.
/// Returns its stdout.
pub fn run_python<I, A>(script: &str, args: I) -> String
where
    I: IntoIterator<Item = A>,
    A: AsRef<std::ffi::OsStr>,
{
    let mut cmd = Command::new(python());
    cmd.arg(root().join("tests/interop").join(script));
    cmd.args(args);
    let output = cmd.output().expect("starting python");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "{script} failed ({}):\n--- stdout\n{stdout}\n--- stderr\n{stderr}",
        output.status
    );
    stdout
}

/// Runs `cmd` to its end, panicking with its stderr unless it succeeds.
pub fn run_ok(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().expect("starting the command");
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The message package directory.
pub fn msgs_dir() -> PathBuf {
    root().join("msgs")
}

/// `tests/interop/SCRIPT` under ROS 2's own Python client: `.venv-ros/bin/python` (rclpy on
/// rmw_fastrtps_cpp from PyPI wheels) with `tensegrity_denkf_msgs` from `.ros/msgs/install`
/// (colcon's `setup.bash` sourced). `scripts/setup.sh --ros` creates both.
pub fn rclpy_script(script: &str) -> Command {
    let root = root();
    let python = root.join(".venv-ros/bin/python");
    let setup = root.join(".ros/msgs/install/setup.bash");
    assert!(
        python.exists() && setup.exists(),
        "the rclpy tests need ROS 2's Python client and the built message package: run \
         scripts/setup.sh --ros first (missing {})",
        if python.exists() {
            setup.display()
        } else {
            python.display()
        }
    );
    let mut cmd = Command::new("bash");
    cmd.arg("-c")
        .arg(r#"source "$1" && shift && exec "$@""#)
        .arg("rclpy")
        .arg(setup)
        .arg(python)
        .arg(root.join("tests/interop").join(script))
        .current_dir(&root);
    cmd
}
