//! The `bpa` binary's library: experiment files, the launcher, results, report and plots,
//! benchmarks. `main.rs` only parses arguments and calls [`cli::main`]; tests call the same.
//!
//! Modules:
//! - [`experiment`]: experiment files merged over presets, strict parsing, field-naming errors.
//! - [`launcher`]: `bpa run`: child processes, supervision, progress, results as episodes end;
//!   [`dashboard`]: its live page (`--dashboard`).
//! - [`results`]: `episodes.csv` and the per-run / per-configuration figures.
//! - [`advice_log`]: a human run's `advice.csv` and the person measured as an advisor.
//! - [`report`]: `summary.json` and `report.md`.
//! - [`plot`]: `rewards.png`, `elbow.png`, `clusters.png`; [`plot_points`]: `questions.png`,
//!   `accuracy.png`.
//! - [`future_work`]: the report's section on reuse-first agents and the number of clusters.
//! - [`reference`]: the authors' CartPole logs, summarised like ours.
//! - [`seed_stats`]: collapsed and never-learnt runs, logs of one run twice, bootstrap intervals.
//! - [`bench`]: `bpa bench` ([`bench_human`]: key-to-actor latency through [`browser`], headless
//!   Chromium over WebDriver, which the browser tests use too).
//! - [`elbow`]: `bpa elbow`.
//! - [`eval`]: `bpa eval` and `bpa render` (policies run without learning); [`strip`]: the
//!   rendered frames.
//! - [`cli`]: the subcommands.

pub mod advice_log;
pub mod bench;
pub mod bench_checkpoint;
pub mod bench_floor;
pub mod bench_human;
pub mod bench_navigation;
pub mod browser;
pub mod children;
pub mod cli;
pub mod dashboard;
pub mod elbow;
pub mod eval;
pub mod experiment;
pub mod future_work;
pub mod launcher;
pub mod plot;
pub mod plot_points;
pub mod pool;
pub mod reference;
pub mod report;
pub mod results;
pub mod resume;
pub mod seed_stats;
pub mod strip;

#[cfg(test)]
mod crate_graph {
    /// The `bpa-*` crates a member's manifest depends on.
    fn bpa_dependencies(manifest: &str) -> Vec<String> {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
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
}
