//! An experiment's results folder (docs/METHOD.md §6) and everything computed from it. All of
//! it reads the CSV files the runs append to, so a crashed experiment still reports.
//!
//! - [`episodes`]: `runs/<run>/episodes.csv`, the folder's layout, per-run and
//!   per-configuration figures.
//! - [`advice_log`]: a human run's `advice.csv` and the person measured as an advisor.
//! - [`restarts`]: `restarts.json`, the record of restarts.
//! - [`tensorboard`]: each run's TensorBoard event files (`tensorboard/<run>/`), as episodes end.
//! - [`report`]: `summary.json` and the report's files; [`markdown`]: `report.md`, section by
//!   section; [`future_work`]: its section on reuse-first
//!   agents and the number of clusters; [`reference`](mod@reference): the authors' CartPole logs, summarised
//!   like ours; [`seed_stats`]: collapsed and never-learnt runs, bootstrap intervals.
//! - [`label_layout`]: point labels placed apart, with leader lines where they had to move.
//! - [`plot`]: `rewards.png`, `elbow.png`, `clusters.png`; [`plot_points`]: `questions.png`,
//!   `accuracy.png`.
//! - [`eval`]: `bpa eval` and `bpa render` (policies run without learning); [`strip`]: the
//!   rendered frames.

#![warn(missing_docs)]

pub mod advice_log;
pub mod episodes;
pub mod eval;
pub mod future_work;
pub mod label_layout;
pub mod markdown;
pub mod plot;
pub mod plot_points;
pub mod reference;
pub mod report;
pub mod restarts;
pub mod seed_stats;
pub mod strip;
pub mod tensorboard;
