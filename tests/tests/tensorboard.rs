//! Every run's TensorBoard event files, read back with TensorBoard's own reader
//! (`event_accumulator` of the `tensorboard` package from PyPI): each episode's reward, ε and
//! interactions equal `episodes.csv`, and a run rolled back by a killed learner shard shows each
//! episode once. `[results] tensorboard = false` writes none; a folder that cannot be written is
//! named at once.

use bpa_tests as common;

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use common::*;

const NAME: &str = "tensorboard-grid";
const PERSISTENT: &str = "cartpole-persistent-realistic-s0";

/// {run: {tag: [(step, value)]}} as TensorBoard reads the folder.
fn read_back(dir: &Path) -> BTreeMap<String, BTreeMap<String, Vec<(i64, f64)>>> {
    let script = repo_root().join("tests/fixtures/tensorboard_scalars.py");
    let output = std::process::Command::new(tensorboard_python())
        .arg(script)
        .arg(dir.join("tensorboard"))
        .output()
        .expect("running TensorBoard's reader");
    assert!(
        output.status.success(),
        "TensorBoard's reader failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("the reader's JSON")
}

fn csv_rows(dir: &Path, run: &str) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(dir.join("runs").join(run).join("episodes.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

#[test]
fn tensorboard_reads_every_episode_once_even_after_a_killed_learner_shard() {
    let out = scratch("tensorboard");
    let file = write_experiment(
        &out,
        NAME,
        "preset = \"paper\"\nepisodes = 150\nwarmup_episodes = 2\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n\
         [advice]\ndeadline_ms = 5000\n\
         [checkpoint]\nevery_episodes = 10\n\
         [supervise]\nmax_restarts = 2\nbackoff_ms = 100\n",
    );
    let child = bpa()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .args(["--no-progress", "--learner-shards", "2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .expect("starting bpa run");
    let dir = out.join(NAME);
    // Past two checkpoints of the persistent run, kill its learner shard (1 of 2).
    let until = Instant::now() + Duration::from_secs(180);
    while csv_rows_len(&dir) < 25 {
        assert!(Instant::now() < until, "the run did not get going");
        std::thread::sleep(Duration::from_millis(5));
    }
    let shard = processes_of(&dir, "learner")
        .into_iter()
        .map(|(pid, _)| pid)
        .find(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| c.split(|&b| b == 0).any(|a| a == b"1/2"))
        })
        .expect("learner shard 1/2");
    // SAFETY: kill(2) on the learner shard this test found.
    assert_eq!(
        unsafe { libc::kill(shard as libc::pid_t, libc::SIGKILL) },
        0
    );
    let output = child.wait_with_output().expect("bpa run");
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{err}");
    assert!(err.contains("the learner-1 process died"), "{err}");
    let restarts = summary(&dir)["restarts"].clone();
    assert!(restarts[0]["resumed_at"][PERSISTENT].is_u64(), "{restarts}");

    let events = read_back(&dir);
    assert_eq!(events.len(), 2, "a folder per run: {:?}", events.keys());
    for (run, tags) in &events {
        let rows = csv_rows(&dir, run);
        assert_eq!(rows.len(), 150, "{run}");
        // episode,reward,steps,interactions,reuses,epsilon,wall_ms,decisions
        for (tag, column) in [
            ("rollout/ep_rew", 1),
            ("rollout/ep_len", 2),
            ("advice/interactions", 3),
            ("advice/reuses", 4),
            ("rollout/exploration_rate", 5),
        ] {
            let points = tags
                .get(tag)
                .unwrap_or_else(|| panic!("{run}: no {tag} among {:?}", tags.keys()));
            let steps: Vec<i64> = points.iter().map(|p| p.0).collect();
            assert_eq!(
                steps,
                (0..150).collect::<Vec<i64>>(),
                "{run} {tag}: every episode once, in order"
            );
            for (p, row) in points.iter().zip(&rows) {
                assert_eq!(p.1, row[column] as f32 as f64, "{run} {tag} at {}", p.0);
            }
        }
        let mean = &tags["rollout/ep_rew_mean"];
        assert!(tags.contains_key("advice/advised_share"), "{run}");
        let last: Vec<f64> = rows[50..].iter().map(|r| r[1]).collect();
        let want = last.iter().sum::<f64>() / last.len() as f64;
        assert!(
            (mean[149].1 - want).abs() < 1e-3,
            "{run}: {} against {want}",
            mean[149].1
        );
    }
    // The rolled-back run has more than one event file: its events past the checkpoint were
    // written twice, and the reader kept the second.
    let files = std::fs::read_dir(dir.join("tensorboard").join(PERSISTENT))
        .unwrap()
        .count();
    assert!(files >= 2, "{files} event files");
}

fn csv_rows_len(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("runs").join(PERSISTENT).join("episodes.csv"))
        .map_or(0, |t| t.lines().count().saturating_sub(1))
}

#[test]
fn tensorboard_off_writes_none_and_an_unwritable_folder_is_named() {
    let out = scratch("tensorboard-off");
    let file = write_experiment(
        &out,
        "tb-off",
        "preset = \"paper\"\nepisodes = 5\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\"]\nadvisors = [\"none\"]\n\
         [results]\ntensorboard = false\n",
    );
    run_ok(&file, &out, &["--no-progress"]);
    assert!(out.join("tb-off/runs").exists());
    assert!(!out.join("tb-off/tensorboard").exists(), "no event files");

    // A file where the event folder goes: the run stops at once and names it.
    let file = write_experiment(
        &out,
        "tb-blocked",
        "preset = \"paper\"\nepisodes = 5\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\"]\nadvisors = [\"none\"]\n",
    );
    std::fs::create_dir_all(out.join("tb-blocked")).unwrap();
    std::fs::write(out.join("tb-blocked/tensorboard"), "not a folder").unwrap();
    let (code, err) = run_failing(&file, &out, &[]);
    assert_ne!(code, Some(0), "{err}");
    assert!(
        err.contains("creating")
            && err.contains("tb-blocked/tensorboard (the TensorBoard event files"),
        "{err}"
    );
}
