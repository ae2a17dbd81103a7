//! TensorBoard's own reader for the tests: a venv with `tensorboard` from PyPI, and every run's
//! scalars as `event_accumulator` reads them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::{profile_dir, repo_root};

/// The Python of a venv under the target folder with `tensorboard` from PyPI (the real reader),
/// made on first use. One that cannot be made fails the test, saying why.
pub fn tensorboard_python() -> PathBuf {
    let venv = profile_dir()
        .parent()
        .expect("the target folder")
        .join("tensorboard-venv");
    let python = venv.join("bin/python");
    let ready = |p: &Path| {
        Command::new(p)
            .args(["-c", "import tensorboard"])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !ready(&python) {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .output()
            .expect("running python3 -m venv");
        assert!(
            made.status.success(),
            "python3 -m venv {}: {made:?}",
            venv.display()
        );
        let pip = Command::new(venv.join("bin/pip"))
            .args(["install", "--quiet", "tensorboard==2.22.0"])
            .output()
            .expect("running pip");
        assert!(
            pip.status.success(),
            "installing tensorboard from PyPI into {}: {}",
            venv.display(),
            String::from_utf8_lossy(&pip.stderr)
        );
    }
    assert!(
        ready(&python),
        "{} cannot import tensorboard",
        python.display()
    );
    python
}

/// {run folder: {tag: [(step, value)]}} as TensorBoard reads `results`' `tensorboard/`: every
/// folder that holds event files, named by its path under `tensorboard/` (`<run>`,
/// `<run>/train`).
pub fn read_tensorboard(results: &Path) -> BTreeMap<String, BTreeMap<String, Vec<(i64, f64)>>> {
    let script = repo_root().join("tests/fixtures/tensorboard_scalars.py");
    let output = Command::new(tensorboard_python())
        .arg(script)
        .arg(results.join("tensorboard"))
        .output()
        .expect("running TensorBoard's reader");
    assert!(
        output.status.success(),
        "TensorBoard's reader failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("the reader's JSON")
}
