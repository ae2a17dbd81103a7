//! Nothing lost when a process dies. Each test kills a real process of an advised CartPole
//! experiment (a persistent run and a baseline run, sync schedule) with SIGKILL once the
//! persistent run is past its first checkpoints; then `bpa run` (or `bpa resume`) must exit 0
//! with every episode of every run recorded once, and each `episodes.csv` equal, `wall_ms` aside,
//! to that of a run that was never interrupted.

use bpa_tests as common;

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use common::*;

const RUNS: [&str; 2] = [
    "cartpole-baseline-none-s0",
    "cartpole-persistent-realistic-s0",
];
const EPISODES: usize = 150;

/// One experiment at a time: the comparison needs every advice query answered in time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn body() -> String {
    format!(
        "preset = \"paper\"\nepisodes = {EPISODES}\nwarmup_episodes = 2\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n\
         [advice]\ndeadline_ms = 5000\n\
         [checkpoint]\nevery_episodes = 10\n\
         [supervise]\nmax_restarts = 2\nbackoff_ms = 100\n"
    )
}

/// The episodes of a run that was never interrupted, per run (computed once).
fn clean() -> &'static Vec<String> {
    static CLEAN: OnceLock<Vec<String>> = OnceLock::new();
    CLEAN.get_or_init(|| {
        let out = scratch("restarts-clean");
        let file = write_experiment(&out, "clean", &body());
        run_ok(&file, &out, &["--no-progress"]);
        RUNS.iter()
            .map(|r| episodes_without_wall(&out.join("clean"), r))
            .collect()
    })
}

fn start(out: &Path, name: &str) -> (PathBuf, Child) {
    start_with(out, name, &[])
}

/// `bpa run` with `extra` flags.
fn start_with(out: &Path, name: &str, extra: &[&str]) -> (PathBuf, Child) {
    let file = write_experiment(out, name, &body());
    let child = bpa()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(out)
        .arg("--no-progress")
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Its own process group, so that one test can kill the launcher's whole group.
        .process_group(0)
        .spawn()
        .expect("starting bpa run");
    (out.join(name), child)
}

fn rows(dir: &Path, run: &str) -> usize {
    std::fs::read_to_string(dir.join("runs").join(run).join("episodes.csv"))
        .map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// Waits until the persistent run has recorded `n` episodes.
fn wait_for_rows(dir: &Path, n: usize) {
    wait_for_rows_of(dir, RUNS[1], n);
}

/// Waits until `run` has recorded `n` episodes.
fn wait_for_rows_of(dir: &Path, run: &str, n: usize) {
    let until = Instant::now() + Duration::from_secs(180);
    while rows(dir, run) < n {
        assert!(Instant::now() < until, "{run} did not reach {n} episodes");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Pids of the processes whose command line is `bpa <sub> <dir>/plan.json …`.
fn pids_of(dir: &Path, sub: &str) -> Vec<u32> {
    processes_of(dir, sub)
        .into_iter()
        .map(|(pid, _)| pid)
        .collect()
}

/// SIGKILL to process `pid`.
fn kill9(pid: u32) {
    // SAFETY: kill(2) with a pid this test found; it touches no memory of ours.
    let r = unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
    assert_eq!(r, 0, "kill -9 {pid}");
}

/// SIGKILL to every process of group `pgid` (which must not be 0 or 1: never our own).
fn kill9_group(pgid: u32) {
    assert!(pgid > 1);
    // SAFETY: killpg(2) on the launcher's own group (it was started with process_group(0)).
    let r = unsafe { libc::killpg(pgid as libc::pid_t, libc::SIGKILL) };
    assert_eq!(r, 0, "kill -9 -{pgid}");
}

fn kill_role(dir: &Path, sub: &str) {
    let pids = pids_of(dir, sub);
    assert!(!pids.is_empty(), "no {sub} process of {}", dir.display());
    kill9(pids[0]);
}

/// Every run has all its episodes, indexed 0.. once each, equal to the clean run's.
fn assert_complete_and_equal(dir: &Path) {
    for (run, clean) in RUNS.iter().zip(clean()) {
        let got = episodes_without_wall(dir, run);
        let indices: Vec<usize> = got
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        assert_eq!(indices, (0..EPISODES).collect::<Vec<_>>(), "{run}");
        assert_eq!(&got, clean, "{run}: episodes differ from a clean run's");
    }
    let reuses: u64 = clean()[1]
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(4).unwrap().parse::<u64>().unwrap())
        .sum();
    assert!(reuses > 0, "the persistent run reused advice");
}

fn finish_ok(child: Child) -> String {
    let output = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(
        output.status.success(),
        "bpa failed ({}):\n{err}",
        output.status
    );
    err
}

/// Kills `sub`'s process mid-run; the launcher restarts what died from the checkpoints.
fn killed_and_restarted(name: &str, sub: &str, role: &str) -> serde_json::Value {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    clean();
    let out = scratch(name);
    let (dir, child) = start(&out, name);
    wait_for_rows(&dir, 25);
    kill_role(&dir, sub);
    assert!(rows(&dir, RUNS[1]) < EPISODES, "killed before the end");
    let err = finish_ok(child);
    assert!(
        err.contains(&format!("the {role} process died")) && err.contains("restart 1 of 2"),
        "{err}"
    );
    assert_complete_and_equal(&dir);
    let s = summary(&dir);
    let restarts = s["restarts"].as_array().expect("restarts");
    assert!(
        restarts.iter().all(|r| r["process"] == role),
        "{restarts:?}"
    );
    // The persistent run rolled back to a checkpoint at a boundary of 10 episodes, not to 0.
    let at = restarts
        .iter()
        .find_map(|r| r["resumed_at"][RUNS[1]].as_u64())
        .unwrap_or(0);
    assert!(at >= 20 && at.is_multiple_of(10), "resumed at {at}");
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(report.contains("## Restarts"), "{report}");
    serde_json::json!({ "stderr": err, "restarts": restarts })
}

#[test]
fn a_killed_actor_is_started_again_and_only_its_runs_roll_back() {
    let got = killed_and_restarted("restart-actor", "actor", "actor-0");
    let err = got["stderr"].as_str().unwrap();
    // The learner and the advisor lived on: each run the actor held rolled back alone.
    assert!(err.contains("actor-0-r1 takes its place"), "{err}");
    assert!(!err.contains("every run rolls back"), "{err}");
    assert!(err.contains("rolls back to episode"), "{err}");
    let restarts = got["restarts"].as_array().unwrap();
    // Its death, then one entry per run it held.
    let died = restarts
        .iter()
        .filter(|r| r["status"].as_str().is_some_and(|s| s.contains("SIGKILL")))
        .count();
    assert_eq!(died, 1, "its death is recorded: {restarts:?}");
    assert!(
        (2..=RUNS.len() + 1).contains(&restarts.len()),
        "its death and one entry per run it held: {restarts:?}"
    );
}

/// Kills shard 1 of 2 of `role` (`learner`, `advisor`: it serves the run of index 1, the
/// persistent one) mid-run: only it restarts, only its run rolls back, and the experiment equals
/// a clean run.
fn killed_shard_restarts_alone(role: &str) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    clean();
    let name = format!("restart-{role}-shard");
    let out = scratch(&name);
    let flag = format!("--{role}-shards");
    let (dir, child) = start_with(&out, &name, &[flag.as_str(), "2"]);
    wait_for_rows(&dir, 25);
    let shard = processes_of(&dir, role)
        .into_iter()
        .map(|(pid, _)| pid)
        .find(|pid| {
            std::fs::read(format!("/proc/{pid}/cmdline"))
                .is_ok_and(|c| c.split(|&b| b == 0).any(|a| a == b"1/2"))
        })
        .unwrap_or_else(|| panic!("{role} shard 1/2"));
    kill9(shard);
    let err = finish_ok(child);
    assert!(
        err.contains(&format!("the {role}-1 process died"))
            && err.contains("restart 1 of 2")
            && err.contains(&format!("{role}-1-r1 takes its place")),
        "{err}"
    );
    assert!(
        !err.contains("every run rolls back"),
        "the other shard played on: {err}"
    );
    assert_complete_and_equal(&dir);
    // One restart, of that shard alone: only its run rolled back.
    let restarts = summary(&dir)["restarts"].clone();
    let entries = restarts.as_array().expect("restarts");
    assert_eq!(entries.len(), 1, "{restarts}");
    assert_eq!(entries[0]["process"], format!("{role}-1"), "{restarts}");
    let resumed: Vec<&String> = entries[0]["resumed_at"]
        .as_object()
        .expect("resumed_at")
        .keys()
        .collect();
    assert_eq!(
        resumed,
        [RUNS[1]],
        "only shard 1's run rolls back: {restarts}"
    );
    // The successor took the shard's runs up from their resume points.
    let log =
        std::fs::read_to_string(dir.join(format!("logs/{role}-1-r1.log"))).unwrap_or_default();
    assert!(dir.join(format!("resume-{role}-1.json")).exists() && !log.is_empty());
}

#[test]
fn a_killed_learner_shard_is_restarted_alone_and_every_run_equals_a_clean_run() {
    killed_shard_restarts_alone("learner");
}

#[test]
fn a_killed_advisor_shard_is_restarted_alone_and_every_run_equals_a_clean_run() {
    killed_shard_restarts_alone("advisor");
}

#[test]
fn a_killed_learner_is_restarted_from_its_checkpoints() {
    let got = killed_and_restarted("restart-learner", "learner", "learner");
    assert_eq!(got["restarts"].as_array().unwrap().len(), 1);
}

#[test]
fn a_killed_advisor_comes_back_with_its_ppr_tables() {
    let got = killed_and_restarted("restart-advisor", "advisor", "advisor");
    assert_eq!(got["restarts"].as_array().unwrap().len(), 1);
}

/// Kills the launcher's whole process group; its children exit once it is gone.
fn kill_launcher_group(dir: &Path, child: &mut Child) {
    kill9_group(child.id());
    let _ = child.wait();
    let until = Instant::now() + Duration::from_secs(60);
    while ["learner", "advisor", "actor"]
        .iter()
        .any(|s| !pids_of(dir, s).is_empty())
    {
        assert!(
            Instant::now() < until,
            "children outlived their launcher by a minute"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn resume(dir: &Path) -> String {
    let output = bpa()
        .arg("resume")
        .arg(dir)
        .arg("--no-progress")
        .output()
        .expect("starting bpa resume");
    let err = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(
        output.status.success(),
        "bpa resume failed ({}):\n{err}",
        output.status
    );
    err
}

#[test]
fn a_dead_launcher_is_taken_up_again_by_bpa_resume() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    clean();
    let out = scratch("resume-launcher");
    let (dir, mut child) = start(&out, "resume-launcher");
    wait_for_rows(&dir, 25);
    kill_launcher_group(&dir, &mut child);
    assert!(rows(&dir, RUNS[1]) < EPISODES, "killed before the end");
    let err = resume(&dir);
    assert!(err.contains("resuming resume-launcher"), "{err}");
    assert_complete_and_equal(&dir);
    let s = summary(&dir);
    assert_eq!(s["complete"], true);
    assert_eq!(s["restarts"][0]["process"], "launcher");
}

#[test]
fn corrupt_checkpoints_are_refused_by_name_and_the_one_before_is_used() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    clean();
    let out = scratch("resume-corrupt");
    let (dir, mut child) = start(&out, "resume-corrupt");
    wait_for_rows(&dir, 35);
    kill_launcher_group(&dir, &mut child);
    // The newest checkpoint of `kind` that resume can use: its recorded episodes (episode less
    // the 2 warm-up ones) are in `episodes.csv` (the children outlive their launcher by the
    // token grace, so newer ones exist that the CSV lacks).
    let newest = |run: &str, kind: &str| -> PathBuf {
        let folder = dir.join("checkpoints").join(run);
        let prefix = format!("{kind}-e");
        let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| {
                let name = p.file_name().unwrap().to_string_lossy().into_owned();
                let episode = name
                    .strip_prefix(&prefix)
                    .and_then(|n| n.strip_suffix(".ckpt"))
                    .and_then(|n| n.parse::<usize>().ok());
                episode.is_some_and(|e| e.saturating_sub(2) <= rows(&dir, run))
            })
            .collect();
        files.sort();
        assert!(
            files.len() >= 2,
            "two checkpoints kept in {}",
            folder.display()
        );
        files.pop().unwrap()
    };
    // A truncated learner checkpoint of one run, a flipped byte in the other's.
    let truncated = newest(RUNS[0], "learner");
    let bytes = std::fs::read(&truncated).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    // The advisor's checkpoint the learner's newest one would be paired with (or the one
    // before it, when the advisor had not reached that boundary yet).
    let learner_newest = newest(RUNS[1], "learner");
    let folder = dir.join("checkpoints").join(RUNS[1]);
    let mut advisor: Vec<PathBuf> = std::fs::read_dir(&folder)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            name.starts_with("advisor-e")
                && name.replace("advisor", "learner")
                    <= learner_newest
                        .file_name()
                        .unwrap()
                        .to_string_lossy()
                        .into_owned()
        })
        .collect();
    advisor.sort();
    let flipped = advisor.pop().expect("an advisor checkpoint");
    let mut bytes = std::fs::read(&flipped).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&flipped, bytes).unwrap();
    let err = resume(&dir);
    for (file, why) in [(&truncated, "truncated"), (&flipped, "checksum")] {
        let name = file.display().to_string();
        assert!(
            err.lines().any(|l| l.contains(&name) && l.contains(why)),
            "{name} refused ({why}):\n{err}"
        );
    }
    assert_complete_and_equal(&dir);
}

/// Starts `bpa actor FILE --connect ENDPOINT --secure KEYS --max-runs 1`: an actor of the
/// pool.
fn pool_actor(file: &Path, endpoint: &str, keys: &Path, log: &Path) -> Child {
    bpa()
        .arg("actor")
        .arg(file)
        .arg("--connect")
        .arg(endpoint)
        .arg("--secure")
        .arg(keys)
        .arg("--max-runs")
        .arg("1")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .expect("starting bpa actor")
}

#[test]
fn actors_of_the_pool_join_late_and_take_over_a_dead_ones_run() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    clean();
    let out = scratch("actor-pool");
    let name = "actor-pool";
    let file = write_experiment(&out, name, &body());
    let endpoint = secure_endpoint();
    let launcher = bpa()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .arg("--local")
        .arg("learner,advisor")
        .arg("--listen")
        .arg(&endpoint)
        .arg("--no-progress")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting bpa run");
    let dir = out.join(name);
    // The first actor takes one run; a second joins later and takes the other.
    let keys = keys_of(&dir);
    let mut first = pool_actor(&file, &endpoint, &keys, &out.join("first.log"));
    let until = Instant::now() + Duration::from_secs(180);
    while rows(&dir, RUNS[0]) + rows(&dir, RUNS[1]) < 5 {
        assert!(Instant::now() < until, "the first actor played nothing");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (mine, other) = if rows(&dir, RUNS[0]) > 0 {
        (RUNS[0], RUNS[1])
    } else {
        (RUNS[1], RUNS[0])
    };
    assert_eq!(rows(&dir, other), 0, "one run each (--max-runs 1)");
    let mut second = pool_actor(&file, &endpoint, &keys, &out.join("second.log"));
    // Killed past its run's second checkpoint; the run goes to the second actor once that one
    // is done with its own.
    wait_for_rows_of(&dir, mine, 25);
    kill9(first.id());
    let _ = first.wait();
    assert!(rows(&dir, mine) < EPISODES, "killed before the end");
    let err = finish_ok(launcher);
    assert!(err.contains("the pool actor"), "{err}");
    let status = second.wait().unwrap();
    assert!(status.success(), "the second actor finished both runs");
    assert!(rows(&dir, other) == EPISODES);
    assert_complete_and_equal(&dir);
    let s = summary(&dir);
    let restarts = s["restarts"].as_array().expect("restarts");
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    assert!(
        restarts[0]["process"]
            .as_str()
            .unwrap()
            .starts_with("actor-p")
    );
    let at = restarts[0]["resumed_at"][mine].as_u64().unwrap();
    assert!(at >= 20 && at.is_multiple_of(10), "{mine} resumed at {at}");
}
