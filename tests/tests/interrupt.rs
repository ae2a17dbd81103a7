//! Ctrl-C (SIGINT) on `bpa run`: every child is stopped in order, the report of what finished is
//! written, and the results folder is named; the exit code is the shell's 130.

use bpa_tests as common;

use std::process::Stdio;
use std::time::{Duration, Instant};

use common::*;

#[test]
fn ctrl_c_stops_every_process_and_writes_the_report_of_what_finished() {
    let out = scratch("interrupt");
    let file = write_experiment(
        &out,
        "interrupt",
        "preset = \"paper\"\nepisodes = 5000\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n",
    );
    let child = bpa()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .arg("--no-progress")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting bpa run");
    let dir = out.join("interrupt");
    let csv = dir.join("runs/cartpole-persistent-realistic-s0/episodes.csv");
    let until = Instant::now() + Duration::from_secs(120);
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 20 {
        assert!(Instant::now() < until, "no episodes");
        std::thread::sleep(Duration::from_millis(50));
    }
    let sent = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let stopped = Instant::now();
    let output = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(130), "{err}");
    assert!(
        stopped.elapsed() < Duration::from_secs(30),
        "children stopped promptly"
    );
    assert!(
        err.contains("interrupted (Ctrl-C or SIGTERM)") && err.contains(&dir.display().to_string()),
        "{err}"
    );
    assert!(!err.contains("was killed"), "{err}");
    let s = summary(&dir);
    assert_eq!(s["complete"], false);
    assert!(dir.join("report.md").exists());
    for role in ["learner", "advisor", "actor-0"] {
        let report = std::fs::read_to_string(dir.join(format!("logs/{role}.json")))
            .unwrap_or_else(|e| panic!("{role} wrote no report: {e}"));
        assert!(
            report.contains("interrupted (Ctrl-C or SIGTERM)"),
            "{role}: {report}"
        );
    }
}
