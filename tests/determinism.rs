//! Sync runs are reproducible from their seeds, whatever the placement of runs on actors and on
//! the learner's workers.

mod common;

use common::*;

const RUNS: [&str; 3] = [
    "cartpole-baseline-none-s0",
    "cartpole-baseline-none-s1",
    "cartpole-baseline-none-s2",
];

#[test]
fn sync_runs_repeat_exactly_on_one_or_three_actor_processes_and_learner_workers() {
    let file = experiment("cartpole-baseline-smoke.toml");
    let (a, b, c) = (scratch("det-a"), scratch("det-b"), scratch("det-c"));
    run_ok(&file, &a, &["--no-progress", "--learner-workers", "1"]);
    run_ok(&file, &b, &["--no-progress"]);
    run_ok(
        &file,
        &c,
        &[
            "--no-progress",
            "--actor-processes",
            "3",
            "--learner-workers",
            "3",
        ],
    );
    let name = "cartpole-baseline-smoke";
    for run in RUNS {
        let first = episodes_without_wall(&a.join(name), run);
        assert_eq!(
            first,
            episodes_without_wall(&b.join(name), run),
            "{run}: 1 learner worker vs one per core differ"
        );
        assert_eq!(
            first,
            episodes_without_wall(&c.join(name), run),
            "{run}: 1 vs 3 actor processes and learner workers differ"
        );
    }
    // The seeds really differ (the comparison above is not vacuous).
    assert_ne!(
        episodes_without_wall(&a.join(name), RUNS[0]),
        episodes_without_wall(&a.join(name), RUNS[1])
    );
}

#[test]
fn navigation_runs_with_advice_repeat_exactly_on_one_or_two_actor_processes() {
    // rapier2d physics, the rendered image, the CNN and the advisor's answers, all from seeds.
    // A query answered after the deadline is a step without advice, so a busy machine could
    // change a run: the test gives the advisor all the time it needs.
    let (a, b) = (scratch("det-nav-a"), scratch("det-nav-b"));
    let text = std::fs::read_to_string(experiment("navigation-smoke.toml")).unwrap();
    let file = a.join("navigation-smoke.toml");
    std::fs::write(
        &file,
        text.replace("[advice]\n", "[advice]\ndeadline_ms = 20000\n"),
    )
    .unwrap();
    run_ok(&file, &a, &["--no-progress", "--actor-processes", "1"]);
    run_ok(&file, &b, &["--no-progress", "--actor-processes", "2"]);
    let name = "navigation-smoke";
    for run in [
        "navigation-baseline-none-s0",
        "navigation-non-persistent-realistic-s1",
        "navigation-persistent-realistic-s0",
    ] {
        assert_eq!(
            episodes_without_wall(&a.join(name), run),
            episodes_without_wall(&b.join(name), run),
            "{run}: 1 vs 2 actor processes differ"
        );
    }
    for dir in [&a, &b] {
        let summary: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(name).join("summary.json")).unwrap(),
        )
        .unwrap();
        for p in summary["processes"].as_array().unwrap() {
            assert_eq!(p["advice_missed"], 0, "every query answered: {p}");
        }
    }
}
