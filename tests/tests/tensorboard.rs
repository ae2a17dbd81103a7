//! Every run's TensorBoard event files, read back with TensorBoard's own reader
//! (`event_accumulator` of the `tensorboard` package from PyPI): each episode's reward, ε and
//! interactions equal `episodes.csv`, the learner's and the advisor's scalars are there, and a
//! run rolled back by a killed learner shard shows each episode and each update count once. `[results] tensorboard = false` writes none; a folder that cannot be written is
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

    let events = read_tensorboard(&dir);
    let folders: Vec<&str> = events.keys().map(String::as_str).collect();
    let baseline = "cartpole-baseline-none-s0";
    let train = |run: &str| format!("{run}/train");
    assert_eq!(
        folders,
        [baseline, &train(baseline), PERSISTENT, &train(PERSISTENT)],
        "a folder per run and one for its learner"
    );
    for run in [baseline, PERSISTENT] {
        let tags = &events[run];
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
        assert!(
            !tags.contains_key("rollout/goal_reached"),
            "CartPole has no goal"
        );
        let last: Vec<f64> = rows[50..].iter().map(|r| r[1]).collect();
        let want = last.iter().sum::<f64>() / last.len() as f64;
        assert!(
            (mean[149].1 - want).abs() < 1e-3,
            "{run}: {} against {want}",
            mean[149].1
        );
    }
    for run in [baseline, PERSISTENT] {
        check_training(run, &events[&train(run)]);
    }
    check_advisor(&events[PERSISTENT]);
    assert!(
        !events[baseline].contains_key("advice/answers"),
        "nobody advises the baseline"
    );
    // The rolled-back run has more than one event file in each folder: its events past the
    // checkpoint were written twice, and the reader kept the second.
    for folder in [PERSISTENT.to_string(), train(PERSISTENT)] {
        let files = std::fs::read_dir(dir.join("tensorboard").join(&folder))
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().is_file())
            .count();
        assert!(files >= 2, "{folder}: {files} event files");
    }
}

/// The learner's scalars: every update count once and in order, one every
/// `TRAIN_METRICS_EVERY_UPDATES` (a fit of 4 updates crosses a multiple of 10 every 8 or 12),
/// at the preset's learning rate, finite losses and Q-values.
fn check_training(run: &str, tags: &BTreeMap<String, Vec<(i64, f64)>>) {
    let every = bpa_protocol::messages::TRAIN_METRICS_EVERY_UPDATES as i64;
    for tag in ["train/loss", "train/mean_max_q", "train/learning_rate"] {
        let points = tags
            .get(tag)
            .unwrap_or_else(|| panic!("{run}: no {tag} among {:?}", tags.keys()));
        assert!(points.len() >= 40, "{run} {tag}: {} points", points.len());
        assert!(
            points[0].0 <= 2 * every,
            "{run} {tag} starts at {}",
            points[0].0
        );
        for w in points.windows(2) {
            assert!(
                w[0].0 < w[1].0 && w[1].0 - w[0].0 <= 2 * every,
                "{run} {tag}: update {} then {}: each once, none missing",
                w[0].0,
                w[1].0
            );
        }
        assert!(points.iter().all(|p| p.1.is_finite()), "{run} {tag}");
    }
    // The paper preset's Nadam at 0.01, no decay.
    assert!(
        tags["train/learning_rate"]
            .iter()
            .all(|p| (p.1 - 0.01).abs() < 1e-9),
        "{run}"
    );
}

/// The advisor's counts of the persistent run: at increasing episodes, states answered never
/// fewer, a table no larger than its clusters, its live entries among them.
fn check_advisor(tags: &BTreeMap<String, Vec<(i64, f64)>>) {
    let answers = &tags["advice/answers"];
    let entries = &tags["advice/ppr_entries"];
    let live = &tags["advice/ppr_live"];
    assert!(answers.len() >= 10, "{} points", answers.len());
    for w in answers.windows(2) {
        assert!(w[0].0 < w[1].0 && w[0].1 <= w[1].1, "{answers:?}");
    }
    assert!(answers.last().unwrap().1 > 1000.0, "{answers:?}");
    for (e, l) in entries.iter().zip(live) {
        assert!(e.1 <= 8.0 && l.1 <= e.1, "entries {e:?}, live {l:?}");
    }
    assert!(entries.iter().any(|e| e.1 > 0.0), "advice was kept");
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
