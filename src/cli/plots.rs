//! Plots of a replay, drawn by the project's Python (`scripts/plot_estimates.py`, matplotlib):
//! the plotting stays where the plotting libraries are, the command stays one command.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context};

/// The repository root: where `scripts/plot_estimates.py` is, found from the current
/// directory or the executable's (`target/release/denkf` lives two levels below it).
fn project_root() -> Option<PathBuf> {
    let from_exe = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent()?.parent()?.parent().map(Path::to_path_buf));
    std::env::current_dir()
        .ok()
        .into_iter()
        .chain(from_exe)
        .find(|d| d.join("scripts/plot_estimates.py").is_file())
}

/// The Python to run it with: `DENKF_PYTHON`, else the project's `.venv`.
fn python(root: &Path) -> PathBuf {
    std::env::var_os("DENKF_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".venv/bin/python"))
}

/// Writes `dir/estimate_trajectory.png`, `estimate_error.png` and `virtual_force.png` from
/// the estimates bag and the replayed bag (its ground truth and push windows).
pub fn plot_estimates(estimates: &Path, bag: &Path, dir: &Path) -> anyhow::Result<()> {
    let Some(root) = project_root() else {
        bail!("--plots: scripts/plot_estimates.py not found (run from the repository)");
    };
    let py = python(&root);
    if !py.exists() {
        bail!(
            "--plots: {} not found: run scripts/setup.sh (or set DENKF_PYTHON)",
            py.display()
        );
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let status = Command::new(&py)
        .arg(root.join("scripts/plot_estimates.py"))
        .arg(estimates)
        .arg(bag)
        .arg("--out")
        .arg(dir)
        .status()
        .with_context(|| format!("running {}", py.display()))?;
    if !status.success() {
        bail!("--plots: scripts/plot_estimates.py failed ({status})");
    }
    Ok(())
}
