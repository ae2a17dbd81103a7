//! The reuse-first agent (the paper's future work, section 6) against the persistent one, with
//! an advisor that always advises: every step of a persistent run is a question and an
//! interaction; a reuse-first run takes a kept entry of probability ≥ 0.5 without asking, so
//! each of its steps is either a question answered (an interaction) or a reuse, and the advisor
//! was asked exactly its interactions. Sync runs stay reproducible.

use bpa_tests as common;

use common::*;

const PERSISTENT: &str = "cartpole-persistent-optimistic-s0";
const REUSE_FIRST: &str = "cartpole-reuse-first-optimistic-s0";

/// Steps, interactions and reuses of a run, summed over its episodes.
fn totals(results: &std::path::Path, run: &str) -> (u64, u64, u64) {
    let text = episodes_without_wall(results, run);
    let mut t = (0, 0, 0);
    for line in text.lines().skip(1) {
        let f: Vec<u64> = line
            .split(',')
            .skip(2)
            .take(3)
            .map(|v| v.parse().unwrap())
            .collect();
        t = (t.0 + f[0], t.1 + f[1], t.2 + f[2]);
    }
    t
}

/// States the advisor was asked about in `run`.
fn asked(results: &std::path::Path, run: &str) -> u64 {
    let summary = summary(results);
    summary["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["role"] == "advisor")
        .expect("the advisor's report")["asked"][run]
        .as_u64()
        .unwrap_or(0)
}

#[test]
fn a_reuse_first_agent_asks_only_when_its_table_keeps_too_little() {
    let dir = scratch("reuse-first");
    let file = write_experiment(
        &dir,
        "reuse-first",
        "preset = \"paper\"\nepisodes = 30\nwarmup_episodes = 0\nseeds = [0]\n\
         [grid]\nagents = [\"persistent\", \"reuse-first\"]\nadvisors = [\"optimistic\"]\n\
         [advice]\nclusters = 3\nfit_states = 2000\ndeadline_ms = 20000\n\
         reuse_first_min_probability = 0.5\n",
    );
    let (a, b) = (dir.join("a"), dir.join("b"));
    run_ok(&file, &a, &["--no-progress"]);
    let results = a.join("reuse-first");

    let (steps, interactions, reuses) = totals(&results, PERSISTENT);
    assert_eq!(interactions, steps, "persistent: advice on every step");
    assert_eq!(reuses, 0);
    assert_eq!(asked(&results, PERSISTENT), steps, "asked on every step");

    let (steps, interactions, reuses) = totals(&results, REUSE_FIRST);
    assert!(reuses > 0, "kept advice was taken first");
    assert_eq!(interactions + reuses, steps, "each step asked or reused");
    assert_eq!(
        asked(&results, REUSE_FIRST),
        interactions,
        "no question on a reused step"
    );
    // With entries that never decayed it would ask once per cluster (3).
    assert!(interactions > 3, "asked again once entries decayed");
    // Every reuse is recorded with its state, and judged by the oracle in the report.
    let csv =
        std::fs::read_to_string(results.join("runs").join(REUSE_FIRST).join("reuses.csv")).unwrap();
    assert_eq!(csv.lines().count() as u64 - 1, reuses);
    assert!(
        csv.starts_with("episode,action,x,x_dot,theta,theta_dot\n"),
        "{csv:.80}"
    );
    let run = summary(&results)["runs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["run"] == REUSE_FIRST)
        .unwrap()
        .clone();
    let accuracy = run["ppr_accuracy"].as_f64().expect("an accuracy");
    assert!((0.0..=1.0).contains(&accuracy), "{accuracy}");

    // `bpa report` writes the future-work section again from the folder alone.
    for f in ["report.md", "questions.png", "accuracy.png", "summary.json"] {
        std::fs::remove_file(results.join(f)).unwrap();
    }
    let report = bpa().arg("report").arg(&results).output().unwrap();
    assert!(
        report.status.success(),
        "{}",
        String::from_utf8_lossy(&report.stderr)
    );
    let md = std::fs::read_to_string(results.join("report.md")).unwrap();
    assert!(md.contains("## The paper's future work"), "{md}");
    assert!(md.contains("fewer"), "the questions saved: {md}");
    for png in ["questions.png", "accuracy.png"] {
        assert!(
            std::fs::metadata(results.join(png)).unwrap().len() > 1000,
            "{png}"
        );
    }
    assert_eq!(
        summary(&results)["runs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["run"] == REUSE_FIRST)
            .unwrap()["ppr_accuracy"]
            .as_f64(),
        Some(accuracy),
        "the same accuracy from the folder alone"
    );

    run_ok(&file, &b, &["--no-progress"]);
    assert_eq!(
        episodes_without_wall(&results, REUSE_FIRST),
        episodes_without_wall(&b.join("reuse-first"), REUSE_FIRST),
        "a sync reuse-first run is reproducible"
    );
}
