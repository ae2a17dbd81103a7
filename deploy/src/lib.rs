//! The `bpa` binary's library: experiment files, the launcher, results, report and plots,
//! benchmarks. `main.rs` only parses arguments and calls [`cli::main`]; tests call the same.
//!
//! Modules:
//! - [`experiment`]: experiment files merged over presets, strict parsing, field-naming errors.
//! - [`launcher`]: `bpa run`: child processes, supervision, progress, results as episodes end.
//! - [`results`]: `episodes.csv` and the per-run / per-configuration figures.
//! - [`report`]: `summary.json` and `report.md`.
//! - [`plot`]: `rewards.png`, `elbow.png`, `clusters.png`.
//! - [`reference`]: the authors' CartPole logs, summarised like ours.
//! - [`bench`]: `bpa bench`.
//! - [`elbow`]: `bpa elbow`.
//! - [`eval`]: `bpa eval` and `bpa render` (policies run without learning); [`strip`]: the
//!   rendered frames.
//! - [`cli`]: the subcommands.

pub mod bench;
pub mod bench_navigation;
pub mod cli;
pub mod elbow;
pub mod eval;
pub mod experiment;
pub mod launcher;
pub mod plot;
pub mod reference;
pub mod report;
pub mod results;
pub mod strip;
