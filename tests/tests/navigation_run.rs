//! `bpa run` of the navigation smoke experiment: image transitions from rapier2d actors into the
//! CNN learner, the planner advisor clustering on the distance sensors, every result file, under
//! the authors' robot protocol (decisions near obstacles only).

use bpa_tests as common;

use common::*;

fn rows(csv: &str) -> Vec<Vec<f64>> {
    csv.lines()
        .skip(1)
        .map(|l| l.split(',').map(|f| f.parse().unwrap()).collect())
        .collect()
}

/// TensorBoard's `rollout/goal_reached` and `rollout/collisions` of each episode account for
/// its reward in `episodes.csv`: +1000 at the goal, −100 a collision, the rest turns of −0.1.
fn check_goal_and_collisions(
    tags: &std::collections::BTreeMap<String, Vec<(i64, f64)>>,
    rows: &[Vec<f64>],
    run: &str,
) {
    let (goal, collisions) = (&tags["rollout/goal_reached"], &tags["rollout/collisions"]);
    assert_eq!(goal.len(), rows.len(), "{run}");
    assert_eq!(collisions.len(), rows.len(), "{run}");
    for ((g, c), row) in goal.iter().zip(collisions).zip(rows) {
        assert!(g.1 == 0.0 || g.1 == 1.0, "{run}: {g:?}");
        let turns = -(row[1] - 1000.0 * g.1 + 100.0 * c.1);
        assert!(
            (-1e-3..=0.1 * row[2] + 1e-3).contains(&turns),
            "{run} episode {}: reward {}, goal {}, {} collisions in {} steps",
            g.0,
            row[1],
            g.1,
            c.1,
            row[2]
        );
    }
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
    let events = read_tensorboard(&dir);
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
            let (mut steps_in_run, mut decisions_in_run) = (0.0, 0.0);
            for row in &r {
                let (reward, steps, interactions, decisions) = (row[1], row[2], row[3], row[7]);
                assert!((1.0..=60.0).contains(&steps), "{run}: {row:?}");
                assert!((1.0..=steps).contains(&decisions), "{run}: {row:?}");
                assert!(
                    interactions <= decisions,
                    "{run}: advice only at decisions: {row:?}"
                );
                steps_in_run += steps;
                decisions_in_run += decisions;
                // Turns cost 0.1, collisions 100, the goal pays 1000: nothing else.
                assert!(
                    reward >= -0.1 * steps - 100.0 * steps - 1e-6,
                    "{run}: {row:?}"
                );
                if agent.starts_with("baseline") {
                    assert_eq!(interactions, 0.0);
                } else {
                    advised = (advised.0 + interactions, advised.1 + decisions);
                }
                if agent.starts_with("persistent") {
                    reuses += row[4];
                } else {
                    assert_eq!(row[4], 0.0, "{run} has nothing to reuse");
                }
            }
            assert!(
                decisions_in_run < steps_in_run,
                "{run}: the robot drove straight by itself at times ({decisions_in_run} decisions in {steps_in_run} steps)"
            );
            check_goal_and_collisions(&events[&run], &r, &run);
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
        "realistic advice on about 47 % of decisions: {share}"
    );
    assert!(reuses > 0.0, "persistent runs reuse kept advice");

    let summary = summary(&dir);
    assert_eq!(summary["complete"], true);
    let decisions = total_decisions(&summary);
    assert!(decisions < total_steps(&summary));
    for p in summary["processes"].as_array().unwrap() {
        assert_eq!(p["rejected"], serde_json::json!({}), "{p}");
        if p["role"] == "learner" {
            assert_eq!(
                p["transitions"].as_u64(),
                Some(decisions),
                "one transition a decision"
            );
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
    let mut greedy_play = (0.0, 0.0);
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
        // The same from the plan and the run's name, under the plan's protocol.
        let by_plan = bpa()
            .args(["eval", "--json", "--plan"])
            .arg(dir.join("plan.json"))
            .args(["--run", name])
            .output()
            .unwrap();
        assert!(by_plan.status.success(), "bpa eval --plan --run {name}");
        let by_plan: serde_json::Value = serde_json::from_slice(&by_plan.stdout).unwrap();
        assert_eq!(by_plan, eval, "{name}");
        let (d, t) = (
            eval["mean_decisions"].as_f64().unwrap(),
            eval["mean_steps"].as_f64().unwrap(),
        );
        assert!(d <= t, "{name}: {eval}");
        greedy_play = (greedy_play.0 + d, greedy_play.1 + t);
        assert!(run["greedy_successes"].as_u64().unwrap() <= 20, "{run}");
    }
    assert!(
        greedy_play.0 < greedy_play.1,
        "greedy play decides near obstacles only: {greedy_play:?} (decisions, steps)"
    );
    assert!(
        report.contains("greedy: goal reached, per seed (of 20)")
            && report.contains("decisions per episode"),
        "{report}"
    );
}
