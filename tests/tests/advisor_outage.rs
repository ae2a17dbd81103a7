//! Advisor outage: the advisor is killed in the middle of a run; the actors keep going without
//! advice (no hang, interactions stop), a persistent agent goes on reusing the advice its PPR
//! replica kept, and advice resumes when a new advisor starts.

use bpa_tests as common;

use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::*;

const RUN: &str = "cartpole-non-persistent-optimistic-s0";
const PERSISTENT: &str = "cartpole-persistent-optimistic-s0";

/// `(steps, interactions, reuses)` of each whole row.
fn rows(csv: &std::path::Path) -> Vec<(u64, u64, u64)> {
    let text = std::fs::read_to_string(csv).unwrap_or_default();
    // Only whole lines: the launcher may be writing the last one.
    let whole = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
    whole
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
                f[4].parse().unwrap(),
            )
        })
        .collect()
}

fn wait_rows(csv: &std::path::Path, n: usize) -> Vec<(u64, u64, u64)> {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let r = rows(csv);
        if r.len() >= n {
            return r;
        }
        assert!(Instant::now() < deadline, "stuck at {} episodes", r.len());
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn advisor(plan: &std::path::Path, endpoint: &str) -> Child {
    let results = plan.parent().expect("plan.json lies in the results folder");
    bpa()
        .arg("advisor")
        .arg(plan)
        .args(["--standalone", "--connect", endpoint])
        .arg("--secure")
        .arg(keys_of(results))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn actors_go_on_without_the_advisor_and_take_advice_again_from_a_new_one() {
    let dir = scratch("outage");
    // Optimistic advice on every step while the advisor is up; small fit for a quick start.
    // Constant ε = 0.5 and slow PPR decay, so that kept advice is still reused long after the
    // advisor is gone.
    let body = "preset = \"paper\"\nepisodes = 3000\nwarmup_episodes = 0\nseeds = [0]\n\
                [grid]\nagents = [\"non-persistent\", \"persistent\"]\nadvisors = [\"optimistic\"]\n\
                [epsilon]\nschedule = \"linear\"\nstart = 0.5\nend = 0.5\nsteps = 1\n\
                [advice]\nclusters = 3\nfit_states = 2000\nppr_decay = 0.00001\n";
    let file = write_experiment(&dir, "outage", body);
    let endpoint = secure_endpoint();
    let mut run = bpa()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&dir)
        .args([
            "--no-progress",
            "--local",
            "learner,actors",
            "--listen",
            &endpoint,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let plan = dir.join("outage/plan.json");
    let csv = dir.join("outage/runs").join(RUN).join("episodes.csv");
    let deadline = Instant::now() + Duration::from_secs(30);
    while !plan.exists() {
        assert!(Instant::now() < deadline, "no plan.json");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut first = advisor(&plan, &endpoint);
    let kept_csv = dir
        .join("outage/runs")
        .join(PERSISTENT)
        .join("episodes.csv");
    let before = wait_rows(&csv, 20);
    assert!(
        before.iter().all(|(steps, advised, _)| steps == advised),
        "optimistic: every step advised"
    );
    wait_rows(&kept_csv, 20);

    first.kill().unwrap();
    first.wait().unwrap();
    let killed_at = rows(&csv).len();
    let kept_killed_at = rows(&kept_csv).len();
    let during = wait_rows(&csv, killed_at + 30);
    let after_kill = &during[killed_at + 5..];
    assert!(
        after_kill.iter().all(|(_, advised, _)| *advised == 0),
        "no advice without an advisor: {after_kill:?}"
    );
    let kept = wait_rows(&kept_csv, kept_killed_at + 30);
    let kept_after_kill = &kept[kept_killed_at + 5..];
    assert!(
        kept_after_kill.iter().all(|(_, advised, _)| *advised == 0),
        "no advice for the persistent run either: {kept_after_kill:?}"
    );
    assert!(
        kept_after_kill.iter().map(|r| r.2).sum::<u64>() > 0,
        "the persistent run reuses the advice its replica kept: {kept_after_kill:?}"
    );
    assert!(
        after_kill.iter().all(|r| r.2 == 0),
        "a non-persistent run keeps nothing to reuse"
    );

    let mut second = advisor(&plan, &endpoint);
    let restarted_at = rows(&csv).len();
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let r = rows(&csv);
        if r[restarted_at..]
            .iter()
            .any(|(steps, advised, _)| *advised > 0 && steps == advised)
        {
            break;
        }
        assert!(Instant::now() < deadline, "advice did not resume");
        std::thread::sleep(Duration::from_millis(20));
    }
    second.kill().unwrap();
    second.wait().unwrap();
    let status = run.wait().unwrap();
    assert!(status.success(), "the experiment failed: {status}");
    assert_eq!(rows(&csv).len(), 3000);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("outage/summary.json")).unwrap())
            .unwrap();
    let missed: u64 = summary["processes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["advice_missed"].as_u64().unwrap_or(0))
        .sum();
    assert!(missed > 0, "the steps without an advisor are counted");
    let report = std::fs::read_to_string(dir.join("outage/report.md")).unwrap();
    assert!(
        report.contains("advised steps got no reply"),
        "the report says so"
    );
    assert_eq!(rows(&kept_csv).len(), 3000);
}
