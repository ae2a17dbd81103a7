//! A results folder on a full disk: the experiment stops at the first write that fails, names
//! that file, and keeps the rows written before it. Mounts a 120 KB tmpfs (the tests run as
//! root, as CI does; a mount that fails fails the test).

use bpa_tests as common;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use common::*;

struct Mounted(PathBuf);

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_full_disk_stops_the_run_at_the_first_failed_write_and_names_the_file() {
    let out = scratch("full-disk");
    let small = out.join("small");
    std::fs::create_dir_all(&small).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=120k", "tmpfs"])
        .arg(&small)
        .status()
        .expect("running mount");
    assert!(
        mounted.success(),
        "mounting a 120 KB tmpfs (needs root, as CI has)"
    );
    let _unmount = Mounted(small.clone());
    // No learning, so that episodes stay short and the rows come fast.
    let file = write_experiment(
        &out,
        "full-disk",
        "preset = \"paper\"\nepisodes = 5000\nwarmup_episodes = 0\nseeds = [0, 1, 2]\n\
         [grid]\nagents = [\"baseline\"]\nadvisors = [\"none\"]\n\
         [dqn]\nreplay_capacity = 1000000\nlearning_starts = 1000000\n\
         [checkpoint]\nevery_episodes = 1000000\n",
    );
    let started = Instant::now();
    let (code, err) = run_failing(&file, &small, &[]);
    assert_ne!(code, Some(0), "{err}");
    // The first write that fails is named: a row of episodes.csv, or the same episode in the
    // run's TensorBoard event file (`[results] tensorboard`, on by default).
    assert!(
        (err.contains("episodes.csv (the rows before it are intact)")
            || (err.contains("events.out.tfevents")
                && err.contains("(the events before it are intact)")))
            && err.contains("No space left on device"),
        "the first failed write is named: {err}"
    );
    assert!(
        !err.contains("was killed"),
        "children stop when told: {err}"
    );
    assert!(started.elapsed() < Duration::from_secs(120));
    // Every complete row before the failure reads back.
    let runs = small.join("full-disk/runs");
    let mut rows = 0;
    for entry in std::fs::read_dir(&runs).unwrap() {
        let csv = std::fs::read_to_string(entry.unwrap().path().join("episodes.csv")).unwrap();
        let columns = csv.lines().next().map_or(0, |h| h.split(',').count());
        assert_eq!(columns, 8, "the header: {csv}");
        for (n, line) in csv.lines().enumerate().skip(1) {
            if csv.ends_with('\n') || n + 1 < csv.lines().count() {
                assert_eq!(line.split(',').count(), columns, "row {n}: {line}");
                rows += 1;
            }
        }
    }
    assert!(
        rows > 100,
        "{rows} rows were written before the disk filled"
    );
}
