//! The crate graph: the process crates sit side by side on the protocol, the libraries below
//! them depend on the protocol alone, and the launching and results crates under `deploy/`
//! stay apart from the binary and from each other's direction.

use std::path::Path;

/// The `bpa-*` crates a member's manifest depends on (dev-dependencies included).
fn bpa_dependencies(manifest: &str) -> Vec<String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(manifest);
    let text = std::fs::read_to_string(&path).unwrap();
    let table: toml::Table = text.parse().unwrap();
    ["dependencies", "dev-dependencies"]
        .iter()
        .filter_map(|section| table.get(*section).and_then(|d| d.as_table()))
        .flat_map(|deps| deps.keys().filter(|k| k.starts_with("bpa-")).cloned())
        .collect()
}

#[test]
fn actors_learner_and_advisor_sit_side_by_side() {
    let processes = ["bpa-actors", "bpa-learner", "bpa-advisor", "bpa-human"];
    for manifest in [
        "actors/Cargo.toml",
        "learner/Cargo.toml",
        "advisor-service/Cargo.toml",
        "advisor-service/human/Cargo.toml",
    ] {
        let deps = bpa_dependencies(manifest);
        assert!(
            deps.contains(&"bpa-protocol".to_string()),
            "{manifest}: {deps:?}"
        );
        for p in processes {
            assert!(!deps.contains(&p.to_string()), "{manifest} depends on {p}");
        }
    }
    for library in ["actors/envs/Cargo.toml", "learner/qnet/Cargo.toml"] {
        assert_eq!(bpa_dependencies(library), vec!["bpa-protocol"], "{library}");
    }
}

#[test]
fn launching_results_and_experiment_files_are_layers() {
    let deploy = [
        "bpa-deploy",
        "bpa-launch",
        "bpa-results",
        "bpa-experiment",
        "bpa-tests",
    ];
    // Below: the experiment files know no launching, no results and no process of their own.
    let experiment = bpa_dependencies("deploy/experiment/Cargo.toml");
    for d in deploy
        .iter()
        .chain(&["bpa-actors", "bpa-learner", "bpa-human"])
    {
        assert!(
            !experiment.contains(&d.to_string()),
            "bpa-experiment depends on {d}"
        );
    }
    // The results know nothing of launching (they read plan files through bpa-experiment).
    let results = bpa_dependencies("deploy/results/Cargo.toml");
    for d in [
        "bpa-deploy",
        "bpa-launch",
        "bpa-tests",
        "bpa-actors",
        "bpa-learner",
        "bpa-human",
    ] {
        assert!(
            !results.contains(&d.to_string()),
            "bpa-results depends on {d}"
        );
    }
    // Launching writes results, never the other way round; the binary sits on top.
    let launch = bpa_dependencies("deploy/launch/Cargo.toml");
    assert!(launch.contains(&"bpa-results".to_string()), "{launch:?}");
    for d in ["bpa-deploy", "bpa-tests"] {
        assert!(
            !launch.contains(&d.to_string()),
            "bpa-launch depends on {d}"
        );
    }
    // No library crate depends on the binary's package or on the tests.
    for manifest in [
        "protocol/Cargo.toml",
        "actors/Cargo.toml",
        "learner/Cargo.toml",
        "advisor-service/Cargo.toml",
        "advisor-service/human/Cargo.toml",
    ] {
        let deps = bpa_dependencies(manifest);
        for d in deploy {
            assert!(!deps.contains(&d.to_string()), "{manifest} depends on {d}");
        }
    }
}
