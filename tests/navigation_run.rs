//! `bpa run` of the navigation smoke experiment: image transitions from rapier2d actors into the
//! CNN learner, the planner advisor clustering on the distance sensors, every result file.

mod common;

use common::*;

fn rows(csv: &str) -> Vec<Vec<f64>> {
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').map(|f| f.parse().unwrap()).collect())
        .collect()
}

#[test]
fn the_navigation_smoke_experiment_runs_every_agent_kind_on_images() {
    let out = scratch("navigation");
    run_ok(
        &experiment("navigation-smoke.toml"),
        &out,
        &["--no-progress"],
    );
    let dir = out.join("navigation-smoke");
    let mut advised = (0.0, 0.0);
    let mut reuses = 0.0;
    for agent in [
        "baseline-none",
        "non-persistent-realistic",
        "persistent-realistic",
    ] {
        for seed in 0..2 {
            let run = format!("navigation-{agent}-s{seed}");
            let csv =
                std::fs::read_to_string(dir.join(format!("runs/{run}/episodes.csv"))).unwrap();
            let r = rows(&csv);
            assert_eq!(r.len(), 4, "{run}");
            for row in &r {
                let (reward, steps, interactions) = (row[1], row[2], row[3]);
                assert!((1.0..=60.0).contains(&steps), "{run}: {row:?}");
                // Turns cost 0.1, collisions 100, the goal pays 1000: nothing else.
                assert!(
                    reward >= -0.1 * steps - 100.0 * steps - 1e-6,
                    "{run}: {row:?}"
                );
                if agent.starts_with("baseline") {
                    assert_eq!(interactions, 0.0);
                } else {
                    advised = (advised.0 + interactions, advised.1 + steps);
                }
                if agent.starts_with("persistent") {
                    reuses += row[4];
                } else {
                    assert_eq!(row[4], 0.0, "{run} has nothing to reuse");
                }
            }
            let ckpt = std::fs::metadata(dir.join(format!("checkpoints/{run}.bpk"))).unwrap();
            assert!(
                ckpt.len() > 400_000,
                "the CNN's record: {} bytes",
                ckpt.len()
            );
        }
    }
    let share = advised.0 / advised.1;
    assert!(
        (0.35..0.60).contains(&share),
        "realistic advice on about 47 % of steps: {share}"
    );
    assert!(reuses > 0.0, "persistent runs reuse kept advice");

    let summary = summary(&dir);
    assert_eq!(summary["complete"], true);
    let steps = total_steps(&summary);
    for p in summary["processes"].as_array().unwrap() {
        assert_eq!(p["rejected"], serde_json::json!({}), "{p}");
        if p["role"] == "learner" {
            assert_eq!(p["transitions"].as_u64(), Some(steps));
        }
    }
    let header = std::fs::read_to_string(dir.join("advisor_states.csv")).unwrap();
    assert!(
        header.starts_with("left_sensor,right_sensor\n"),
        "clusters on the two sensors"
    );
    let elbow: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("elbow.json")).unwrap()).unwrap();
    assert!(
        (2..=6).contains(&elbow["knee"].as_u64().unwrap()),
        "{elbow}"
    );
    for png in ["rewards.png", "elbow.png", "clusters.png"] {
        assert_eq!(
            &std::fs::read(dir.join(png)).unwrap()[1..4],
            b"PNG",
            "{png}"
        );
    }
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains("navigation on layout `rooms` with 64×64 image observations"),
        "{report}"
    );
    // Each run's greedy count is what `bpa eval` of its final policy says.
    for run in summary["runs"].as_array().unwrap() {
        let name = run["run"].as_str().unwrap();
        let policy = dir.join(format!("checkpoints/{name}.bpk"));
        let out = bpa()
            .args(["eval", "--json", "--policy"])
            .arg(&policy)
            .output()
            .unwrap();
        assert!(out.status.success(), "bpa eval {name}");
        let eval: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(run["greedy_successes"], eval["successes"], "{name}: {eval}");
        assert!(run["greedy_successes"].as_u64().unwrap() <= 20, "{run}");
    }
    assert!(
        report.contains("greedy: goal reached, per seed (of 20)"),
        "{report}"
    );
}
