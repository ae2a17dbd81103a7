//! Sync runs are reproducible from their seeds, whatever the placement of runs on actors and on
//! the learner's workers.

use bpa_tests as common;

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

#[test]
fn runs_that_take_weights_after_every_batch_repeat_exactly_and_differ_from_episode_weights() {
    // `actors.weights_every = "batch"`: the policy changes mid-episode, after each batch the
    // learner took in; where it changes depends on counts only, not on the machine's pace.
    let (a, b, c) = (
        scratch("det-wb-a"),
        scratch("det-wb-b"),
        scratch("det-wb-c"),
    );
    let body = |every: &str| {
        format!(
            "preset = \"tuned\"\nepisodes = 60\nseeds = [0, 1]\nstop_when_solved = false\n\
             [dqn]\nlearning_starts = 200\n[actors]\nbatch_transitions = 8\nweights_every = \"{every}\"\n"
        )
    };
    let per_batch = write_experiment(&a, "wb", &body("batch"));
    let per_episode = write_experiment(&c, "wb", &body("episode"));
    run_ok(&per_batch, &a, &["--no-progress", "--learner-workers", "1"]);
    run_ok(
        &per_batch,
        &b,
        &[
            "--no-progress",
            "--actor-processes",
            "2",
            "--learner-workers",
            "2",
        ],
    );
    run_ok(&per_episode, &c, &["--no-progress"]);
    for run in ["cartpole-baseline-none-s0", "cartpole-baseline-none-s1"] {
        let first = episodes_without_wall(&a.join("wb"), run);
        assert_eq!(
            first,
            episodes_without_wall(&b.join("wb"), run),
            "{run}: 1 vs 2 actor processes and learner workers differ"
        );
        assert_ne!(
            first,
            episodes_without_wall(&c.join("wb"), run),
            "{run}: weights after every batch changed nothing"
        );
    }
}

#[test]
fn streams_that_skip_the_weights_no_training_changed_repeat_exactly() {
    // Stable-Baselines3's rhythm (cartpole-sb3-zoo.toml, smaller): one transition a batch, a
    // training call every 32. A stream waits only for the batches after which the learner may
    // have trained (`DqnConfig::may_train`), and acts on the weights it holds in between.
    let (a, b) = (scratch("det-skip-a"), scratch("det-skip-b"));
    let body = "preset = \"tuned\"\nepisodes = 1000\nseeds = [0, 1]\nstop_when_solved = false\n\
                step_budget = 3000\n\
                [dqn]\nhidden = [32, 32]\nlearning_starts = 200\ntrain_every_steps = 32\n\
                updates_per_train = 16\ntarget_update_every_updates = 16\ntarget_tau = 1.0\n\
                init = \"torch-default\"\ngrad_clip = \"global-norm\"\n\
                [epsilon]\nschedule = \"linear\"\nstart = 1.0\nend = 0.05\nsteps = 1500\n\
                random_before_learning_starts = true\n\
                [actors]\nbatch_transitions = 1\nweights_every = \"batch\"\n";
    let file = write_experiment(&a, "skip", body);
    run_ok(&file, &a, &["--no-progress", "--learner-workers", "1"]);
    run_ok(
        &file,
        &b,
        &[
            "--no-progress",
            "--actor-processes",
            "2",
            "--learner-workers",
            "2",
        ],
    );
    for run in ["cartpole-baseline-none-s0", "cartpole-baseline-none-s1"] {
        let first = episodes_without_wall(&a.join("skip"), run);
        assert_eq!(
            first,
            episodes_without_wall(&b.join("skip"), run),
            "{run}: 1 vs 2 actor processes and learner workers differ"
        );
        // The budget ends the run at the episode where it reaches 3 000 decisions.
        let decisions: Vec<u64> = first
            .lines()
            .skip(1)
            .map(|l| l.split(',').next_back().unwrap().parse().unwrap())
            .collect();
        let total: u64 = decisions.iter().sum();
        let before_last = total - decisions.last().unwrap();
        assert!(
            total >= 3000 && before_last < 3000,
            "{run}: {total} decisions, {before_last} before the last episode"
        );
    }
}
