//! `bpa run` of the smoke experiment writes every file of docs/METHOD.md §6.

use bpa_tests as common;

use common::*;

#[test]
fn smoke_experiment_writes_every_result_file() {
    let out = scratch("smoke");
    let output = run_ok(
        &experiment("cartpole-baseline-smoke.toml"),
        &out,
        &["--no-progress"],
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("cartpole-baseline-none"), "{stdout}");
    let dir = out.join("cartpole-baseline-smoke");
    for seed in 0..3 {
        let csv = std::fs::read_to_string(
            dir.join(format!("runs/cartpole-baseline-none-s{seed}/episodes.csv")),
        )
        .unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "episode,reward,steps,interactions,reuses,epsilon,wall_ms,decisions"
        );
        assert_eq!(lines.len(), 31, "30 episodes and a header");
        for (i, line) in lines[1..].iter().enumerate() {
            let f: Vec<&str> = line.split(',').collect();
            assert_eq!(f.len(), 8);
            assert_eq!(f[0], i.to_string());
            assert_eq!(f[1], f[2], "CartPole's reward is its step count");
            assert_eq!(f[2], f[7], "CartPole decides at every step");
            let steps: u32 = f[2].parse().unwrap();
            assert!((8..=200).contains(&steps), "{line}");
        }
    }
    let summary = summary(&dir);
    assert_eq!(summary["complete"], true);
    let steps = total_steps(&summary);
    let learner = summary["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["role"] == "learner")
        .unwrap();
    assert_eq!(
        learner["transitions"].as_u64(),
        Some(steps),
        "the learner took in every transition, the last episodes' too"
    );
    let configs = summary["configurations"].as_array().unwrap();
    assert_eq!(configs.len(), 1);
    assert_eq!(configs[0]["seeds"].as_array().unwrap().len(), 3);
    assert!(configs[0]["final_average_100_mean"].as_f64().unwrap() > 5.0);
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert!(
        report.contains("| cartpole-baseline-none | 3 |"),
        "{report}"
    );
    let png = std::fs::read(dir.join("rewards.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert!(png.len() > 10_000, "a real plot, not an empty image");
    assert!(dir.join("config.json").exists() && dir.join("plan.json").exists());
    assert!(
        dir.join("checkpoints/cartpole-baseline-none-s0.bpk")
            .exists()
    );
}

#[test]
fn an_existing_results_folder_is_not_overwritten_silently() {
    let out = scratch("no-overwrite");
    run_ok(
        &experiment("cartpole-baseline-smoke.toml"),
        &out,
        &["--no-progress"],
    );
    let again = bpa()
        .args(["run", "--no-progress", "--out"])
        .arg(&out)
        .arg(experiment("cartpole-baseline-smoke.toml"))
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--overwrite"));
}

#[test]
fn a_bad_experiment_file_names_the_file_and_the_field() {
    let dir = scratch("bad-config");
    let file = write_experiment(
        &dir,
        "bad",
        "preset = \"paper\"\n[dqn]\nlearning_rate = -1.0\n",
    );
    let output = bpa()
        .arg("run")
        .arg(&file)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(
        err.contains("bad.toml") && err.contains("dqn.learning_rate"),
        "{err}"
    );
}

#[test]
fn a_solved_run_ends_early_when_asked() {
    let dir = scratch("solved");
    // Any CartPole episode lasts more than 5 steps: each run is "solved" at its 100th episode.
    let body = "preset = \"paper\"\nepisodes = 400\nwarmup_episodes = 0\nseeds = [0, 1]\nsolved_at = 5.0\nstop_when_solved = true\n";
    let file = write_experiment(&dir, "solved", body);
    run_ok(&file, &dir, &["--no-progress"]);
    for seed in 0..2 {
        let csv = std::fs::read_to_string(dir.join(format!(
            "solved/runs/cartpole-baseline-none-s{seed}/episodes.csv"
        )))
        .unwrap();
        assert_eq!(csv.lines().count(), 101, "100 episodes and a header");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("solved/summary.json")).unwrap())
            .unwrap();
    assert_eq!(summary["complete"], true);
    assert_eq!(
        summary["configurations"][0]["episodes_to_solve"],
        serde_json::json!([99, 99])
    );
}

#[test]
fn an_advised_experiment_records_interactions_reuses_and_the_advisor_fit() {
    let dir = scratch("advised");
    let body = "preset = \"paper\"\nepisodes = 60\nwarmup_episodes = 0\nseeds = [0, 1]\n\
                [grid]\nagents = [\"baseline\", \"non-persistent\", \"persistent\"]\nadvisors = [\"realistic\"]\n\
                [advice]\nfit_states = 5000\n";
    let file = write_experiment(&dir, "advised", body);
    run_ok(&file, &dir, &["--no-progress", "--actor-processes", "2"]);
    let out = dir.join("advised");
    for f in [
        "elbow.json",
        "elbow.png",
        "clusters.png",
        "clusters.json",
        "rewards.png",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let config = |name: &str| {
        summary["configurations"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["configuration"] == name)
            .unwrap()
            .clone()
    };
    assert_eq!(config("cartpole-baseline-none")["interaction_share"], 0.0);
    for name in [
        "cartpole-non-persistent-realistic",
        "cartpole-persistent-realistic",
    ] {
        let share = config(name)["interaction_share"].as_f64().unwrap();
        assert!((share - 0.47316).abs() < 0.05, "{name}: {share}");
    }
    assert_eq!(
        config("cartpole-non-persistent-realistic")["reuses_mean"],
        0.0
    );
    assert!(
        config("cartpole-persistent-realistic")["reuses_mean"]
            .as_f64()
            .unwrap()
            > 0.0,
        "persistent runs reuse advice"
    );
}
