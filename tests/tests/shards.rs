//! The learner and the advisor split into shards by run (`--learner-shards N`,
//! `--advisor-shards M`: shard I serves the runs whose index is I modulo N) give every run the
//! episodes one learner and one advisor give it, on an advised CartPole grid and on the
//! navigation smoke grid; a bad shard is refused, naming what is wrong.

use bpa_tests as common;

use std::path::Path;

use common::*;

/// The run names of a results folder.
fn runs_of(results: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(results.join("runs"))
        .expect("the runs folder")
        .map(|e| {
            e.expect("an entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .collect();
    names.sort();
    names
}

fn same_episodes_with_one_and_two_shards(file: &Path, name: &str) {
    let (one, two) = (scratch(&format!("{name}-1")), scratch(&format!("{name}-2")));
    run_ok(file, &one, &["--no-progress"]);
    run_ok(
        file,
        &two,
        &[
            "--no-progress",
            "--learner-shards",
            "2",
            "--advisor-shards",
            "2",
        ],
    );
    let (one, two) = (one.join(name), two.join(name));
    let runs = runs_of(&one);
    assert!(runs.len() >= 2, "{runs:?}");
    assert_eq!(runs, runs_of(&two));
    for run in &runs {
        assert_eq!(
            episodes_without_wall(&one, run),
            episodes_without_wall(&two, run),
            "{run}: one learner and advisor, and two shards of each, differ"
        );
    }
    // Each shard reported its own runs only, and every run was taken in by one of them.
    let reports: Vec<serde_json::Value> = (0..2)
        .map(|i| {
            let path = two.join(format!("logs/learner-{i}.json"));
            let text = std::fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            serde_json::from_str(&text).expect("a learner report")
        })
        .collect();
    let mut served: Vec<String> = reports
        .iter()
        .flat_map(|r| {
            r["consumed"]
                .as_object()
                .expect("consumed")
                .keys()
                .cloned()
                .collect::<Vec<_>>()
        })
        .collect();
    served.sort();
    assert_eq!(served, runs, "every run served by exactly one shard");
    // Each advisor shard was asked about its own advised runs only.
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(two.join("plan.json")).expect("plan.json"))
            .expect("a plan");
    let advised: Vec<(u64, String)> = plan["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .filter(|r| r["agent"] != "baseline")
        .map(|r| {
            (
                r["index"].as_u64().expect("index"),
                r["name"].as_str().unwrap_or_default().to_string(),
            )
        })
        .collect();
    assert!(!advised.is_empty());
    for i in 0..2u64 {
        let path = two.join(format!("logs/advisor-{i}.json"));
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let report: serde_json::Value = serde_json::from_str(&text).expect("an advisor report");
        let mut asked: Vec<String> = report["asked"]
            .as_object()
            .expect("asked")
            .keys()
            .cloned()
            .collect();
        asked.sort();
        let mut own: Vec<String> = advised
            .iter()
            .filter(|(index, _)| index % 2 == i)
            .map(|(_, name)| name.clone())
            .collect();
        own.sort();
        assert_eq!(asked, own, "advisor shard {i} answers its own runs");
    }
}

#[test]
fn two_learner_and_advisor_shards_give_the_episodes_of_one_on_cartpole() {
    let out = scratch("shards-grid");
    let file = write_experiment(
        &out,
        "shards-cartpole",
        "preset = \"paper\"\nepisodes = 25\nwarmup_episodes = 0\nseeds = [0, 1]\n\
         [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n",
    );
    same_episodes_with_one_and_two_shards(&file, "shards-cartpole");
}

#[test]
fn two_learner_and_advisor_shards_give_the_episodes_of_one_on_navigation() {
    same_episodes_with_one_and_two_shards(&experiment("navigation-smoke.toml"), "navigation-smoke");
}

#[test]
fn a_bad_shard_is_refused_naming_what_is_wrong() {
    let out = scratch("shards-bad");
    let file = experiment("cartpole-baseline-smoke.toml");
    let run = |extra: &[&str]| run_failing(&file, &out, extra);
    // The smoke grid has 3 runs.
    let (code, err) = run(&["--learner-shards", "4"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("--learner-shards 4") && err.contains("3 runs"),
        "{err}"
    );
    let (code, err) = run(&["--learner-shards", "0"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--learner-shards 0"), "{err}");
    let (code, err) = run(&["--advisor-shards", "4"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("--advisor-shards 4") && err.contains("3 runs"),
        "{err}"
    );
    for (shard, says) in [
        ("2/2", "I must be below N"),
        ("1/3", "has 1 learner shard"),
        ("x", "I/N"),
    ] {
        let output = bpa()
            .args(["learner"])
            .arg(&file)
            .args(["--shard", shard])
            .output()
            .expect("starting bpa learner");
        let err = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "--shard {shard}: {err}");
        assert!(
            err.contains(&format!("--shard {shard}")) && err.contains(says),
            "{err}"
        );
    }
    let output = bpa()
        .args(["advisor"])
        .arg(&file)
        .args(["--shard", "1/2"])
        .output()
        .expect("starting bpa advisor");
    let err = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{err}");
    assert!(
        err.contains("--shard 1/2") && err.contains("has 1 advisor shard"),
        "{err}"
    );
}
