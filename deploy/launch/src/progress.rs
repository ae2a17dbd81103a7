//! What the launcher shows and records of each run as its episodes come in: a progress bar,
//! `episodes.csv` (and a human run's `advice.csv`), its TensorBoard events, the running average,
//! and whether the run is done (all its episodes, or solved under `stop_when_solved`).

use std::path::Path;

use anyhow::Result;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use bpa_protocol::messages::EpisodeStats;
use bpa_protocol::plan::Plan;
use bpa_results::advice_log::AdviceLog;
use bpa_results::episodes::{AVERAGE_WINDOW, EpisodeLog};
use bpa_results::tensorboard::RunEvents;

/// One run, as the launcher follows it.
pub(crate) struct RunProgress {
    pub(crate) log: EpisodeLog,
    /// Human runs: `advice.csv`.
    pub(crate) advice: Option<AdviceLog>,
    /// The running average after the episode just recorded (for the dashboard).
    pub(crate) average: Option<f64>,
    pub(crate) rewards: Vec<f64>,
    /// Decisions of the recorded episodes (against `step_budget`).
    pub(crate) decisions: u64,
    pub(crate) bar: ProgressBar,
    pub(crate) done: bool,
    /// TensorBoard event files (`[results] tensorboard`).
    pub(crate) events: Option<RunEvents>,
}

/// A progress bar and an episode log per run.
pub(crate) fn run_progress(
    plan: &Plan,
    out: &Path,
    multi: &MultiProgress,
) -> Result<Vec<RunProgress>> {
    plan.runs
        .iter()
        .map(|spec| run_progress_of(plan, out, spec, multi))
        .collect()
}

/// One run's bar and episode log; a log taken up again counts its rows (and their average).
pub(crate) fn run_progress_of(
    plan: &Plan,
    out: &Path,
    spec: &bpa_protocol::plan::RunSpec,
    multi: &MultiProgress,
) -> Result<RunProgress> {
    let style = ProgressStyle::with_template(
        "{prefix:<36} {bar:28.cyan/blue} {pos:>4}/{len} {msg} {elapsed}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    let bar = multi.add(ProgressBar::new(plan.config.episodes));
    bar.set_style(style);
    bar.set_prefix(spec.name.clone());
    let log = EpisodeLog::open(out, &spec.name, plan.config.env.advisor_view_names())?;
    let recorded = if log.rows > 0 {
        bpa_results::episodes::read_episodes(
            &bpa_results::episodes::run_dir(out, &spec.name).join("episodes.csv"),
        )?
    } else {
        Vec::new()
    };
    let rewards: Vec<f64> = recorded.iter().map(|r| r.reward).collect();
    let decisions: u64 = recorded.iter().map(|r| r.decisions).sum();
    bar.set_position(log.rows);
    let window = &rewards[rewards.len().saturating_sub(AVERAGE_WINDOW)..];
    let average = (!window.is_empty()).then(|| window.iter().sum::<f64>() / window.len() as f64);
    let solved = plan.config.stop_when_solved
        && rewards.len() >= AVERAGE_WINDOW
        && average.is_some_and(|a| a >= plan.config.solved_at);
    let events = match plan.config.results.tensorboard {
        true => Some(RunEvents::open(
            out,
            &spec.name,
            log.rows,
            plan.config.env.kind == bpa_protocol::env_config::EnvKind::Navigation,
        )?),
        false => None,
    };
    Ok(RunProgress {
        events,
        done: log.rows >= plan.config.episodes || solved || budget_spent(plan, decisions),
        decisions,
        log,
        advice: if spec.is_human() {
            Some(AdviceLog::open(out, &spec.name)?)
        } else {
            None
        },
        rewards,
        average: None,
        bar,
    })
}

/// Whether a run of `decisions` recorded decisions has spent the plan's `step_budget` (its actor
/// ends it at the same episode: both count the same decisions).
fn budget_spent(plan: &Plan, decisions: u64) -> bool {
    plan.config.step_budget > 0 && decisions >= plan.config.step_budget
}

/// Appends a recorded episode; returns true when it solved the run (which then ends early).
pub(crate) fn record(
    plan: &Plan,
    run: &mut RunProgress,
    s: &EpisodeStats,
    multi: &MultiProgress,
    progress: bool,
) -> Result<bool> {
    if !s.recorded || run.done {
        return Ok(false);
    }
    let index = run.log.rows;
    run.log.append(s)?;
    run.rewards.push(s.reward);
    run.decisions += u64::from(s.decisions);
    let window = &run.rewards[run.rewards.len().saturating_sub(AVERAGE_WINDOW)..];
    let avg = window.iter().sum::<f64>() / window.len() as f64;
    if let Some(events) = &mut run.events {
        events.episode(index, s, avg)?;
    }
    run.average = Some(avg);
    run.bar.set_position(run.log.rows);
    run.bar.set_message(format!("avg100 {avg:>6.1}"));
    let solved = plan.config.stop_when_solved
        && run.rewards.len() >= AVERAGE_WINDOW
        && avg >= plan.config.solved_at;
    let spent = budget_spent(plan, run.decisions);
    if run.log.rows >= plan.config.episodes || solved || spent {
        run.done = true;
        let how = match (solved, spent) {
            (true, _) => "solved after",
            (false, true) => "step budget spent after",
            (false, false) => "done:",
        };
        let line = format!(
            "{} {how} {} episodes, average-100 {avg:.1}",
            run.bar.prefix(),
            run.log.rows
        );
        if progress {
            let _ = multi.println(line);
        } else {
            bpa_protocol::errln!("{line}");
        }
    }
    Ok(run.done && run.log.rows < plan.config.episodes)
}
