//! The black-box tests' helpers: the `bpa` binary, scratch folders, experiment files,
//! results; [`browser`] drives headless Chromium, [`human`] a human node and its page.
//!
//! The tests themselves are `tests/*.rs` of this crate (cargo finds them), the human-latency
//! benchmark `benches/human_latency.rs`. They run the `bpa` binary that `cargo test
//! --workspace` builds beside them (`bpa-deploy` has a test of its own, so cargo builds it).

#![warn(missing_docs)]

pub mod browser;
pub mod human;
pub mod slurm_cluster;
pub mod tensorboard;
pub use tensorboard::{read_tensorboard, tensorboard_python};

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};

/// The folder of the build profile the running test was built in (`target/release`): a test
/// executable lies in its `deps/`.
pub(crate) fn profile_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let deps = exe.parent().expect("the test's folder");
    deps.parent().expect("the profile's folder").to_path_buf()
}

/// The `bpa` binary of the same build. Panics, saying how to build it, when it is not there.
pub fn bpa_path() -> PathBuf {
    let path = profile_dir().join("bpa");
    assert!(
        path.is_file(),
        "{} is missing: the tests run the bpa binary of the same build; run them with \
         `cargo test --release --workspace`, or `cargo build --release -p bpa-deploy` first",
        path.display()
    );
    path
}

/// A command that runs the `bpa` binary.
pub fn bpa() -> Command {
    Command::new(bpa_path())
}

/// The repository's root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// An experiment file of `deploy/experiments/`.
pub fn experiment(name: &str) -> PathBuf {
    repo_root().join("deploy/experiments").join(name)
}

/// A fresh scratch folder under the target directory (`target/tmp/`).
pub fn scratch(name: &str) -> PathBuf {
    let root = profile_dir()
        .parent()
        .expect("the target folder")
        .join("tmp");
    static SWEPT: std::sync::Once = std::sync::Once::new();
    SWEPT.call_once(|| sweep_scratch(&root));
    let dir = root.join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

/// Removes the scratch folders of test processes that have ended (`<name>-<pid>` with no such
/// process): a failed test's folder stays to be read until the next test run, and runs on one
/// machine do not pile up (a navigation chaos folder alone holds half a gigabyte).
fn sweep_scratch(root: &Path) {
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let pid = name
            .to_str()
            .and_then(|n| n.rsplit_once('-'))
            .and_then(|(_, pid)| pid.parse::<u32>().ok());
        if let Some(pid) = pid
            && pid != std::process::id()
            && !Path::new(&format!("/proc/{pid}")).exists()
        {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// Runs `bpa run FILE --out OUT EXTRA…` and returns its output; panics with stderr on failure.
pub fn run_ok(file: &Path, out: &Path, extra: &[&str]) -> Output {
    let output = bpa()
        .arg("run")
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("starting bpa");
    assert!(
        output.status.success(),
        "bpa run failed ({}):\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

/// `bpa run FILE --out OUT --no-progress EXTRA` that is expected to fail: its exit code and
/// its stderr.
pub fn run_failing(file: &Path, out: &Path, extra: &[&str]) -> (Option<i32>, String) {
    let output = bpa()
        .arg("run")
        .arg(file)
        .arg("--out")
        .arg(out)
        .arg("--no-progress")
        .args(extra)
        .output()
        .expect("starting bpa");
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// `episodes.csv` of a run without its `wall_ms` column.
pub fn episodes_without_wall(results: &Path, run: &str) -> String {
    let path = results.join("runs").join(run).join("episodes.csv");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // `wall_ms` is the 7th column (`EPISODES_HEADER`).
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|&(i, _)| i != 6)
                .map(|(_, f)| f)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Writes `dir/<name>.toml` with `name` and `body`.
pub fn write_experiment(dir: &Path, name: &str, body: &str) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, format!("name = \"{name}\"\n{body}")).expect("writing experiment");
    path
}

/// The `summary.json` of an experiment's results folder.
pub fn summary(results: &Path) -> serde_json::Value {
    let path = results.join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// Environment steps of every run of a summary.
/// Decisions over every run of a summary: the transitions the learner took in.
pub fn total_decisions(summary: &serde_json::Value) -> u64 {
    summary["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| r["decisions"].as_u64().expect("decisions"))
        .sum()
}

/// Environment steps of every run of a summary.
pub fn total_steps(summary: &serde_json::Value) -> u64 {
    summary["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| r["steps"].as_u64().expect("steps"))
        .sum()
}

/// The security folder `bpa run` made for the experiment whose results folder is `results`,
/// once it is complete (a process started by hand joins with `--secure` and it).
pub fn keys_of(results: &Path) -> PathBuf {
    let dir = results.join("security");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while !dir.join(bpa_protocol::security::ROUTER_CONFIG).exists() {
        assert!(
            std::time::Instant::now() < deadline,
            "no keys at {}",
            dir.display()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    dir
}

/// A free endpoint on loopback for a secure experiment (`tls/127.0.0.1:PORT`).
pub fn secure_endpoint() -> String {
    let port = bpa_protocol::session::free_loopback_port().expect("a free port");
    format!("{}/127.0.0.1:{port}", bpa_protocol::security::SCHEME)
}

/// A session of identity `who` that joins the experiment at `endpoint` with the keys in
/// `keys`: one of the experiment's own processes gone wrong, not an outsider.
pub fn participant(endpoint: &str, keys: &Path, who: &str) -> zenoh::Session {
    bpa_protocol::session::SessionArgs {
        connect: vec![endpoint.to_string()],
        secure: Some(keys.to_path_buf()),
        ..Default::default()
    }
    .as_identity(who)
    .open()
    .expect("a session with the experiment's keys")
}

/// Starts `bpa run FILE --out OUT --no-progress --listen ENDPOINT` in the background (its
/// output dropped), for a test that joins the experiment from outside.
pub fn spawn_run_listening(file: &Path, out: &Path, endpoint: &str, extra: &[&str]) -> Child {
    bpa()
        .arg("run")
        .arg(file)
        .arg("--out")
        .arg(out)
        .args(["--no-progress", "--listen", endpoint])
        .args(extra)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("starting bpa run")
}

/// Waits until `child` exits, at most `limit`, and asserts that it succeeded.
pub fn assert_finishes(child: &mut Child, limit: std::time::Duration) {
    let deadline = std::time::Instant::now() + limit;
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for bpa run") {
            break status;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "the experiment did not finish"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert!(status.success(), "the experiment failed: {status}");
}

/// Processes of `role` (`bpa <role> <dir>/plan.json …`) running for the experiment in `dir`:
/// each pid with its `--id` (a pool actor), else its process name (its `--report` file's stem,
/// `learner-1`), else the role.
pub fn processes_of(dir: &Path, role: &str) -> Vec<(u32, String)> {
    let plan = dir.join("plan.json").display().to_string();
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.get(1).map(String::as_str) == Some(role) && args.get(2) == Some(&plan) {
            // A pool actor's id; else the process's name, its report's (`logs/learner-1.json`).
            let flag = |name: &str| {
                args.iter()
                    .position(|a| a == name)
                    .and_then(|i| args.get(i + 1))
            };
            let id = flag("--id")
                .cloned()
                .or_else(|| {
                    flag("--report")
                        .and_then(|r| Path::new(r).file_stem())
                        .map(|s| s.to_string_lossy().into_owned())
                })
                .unwrap_or_else(|| role.to_string());
            found.push((pid, id));
        }
    }
    found
}
