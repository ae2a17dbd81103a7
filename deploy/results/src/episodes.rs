//! The results folder of docs/METHOD.md §6: `runs/<run>/episodes.csv` appended as episodes end,
//! and the per-configuration figures that `summary.json`, `report.md` and the plots share.
//! Everything here is computed from the CSV files, so a crashed experiment still reports.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use bpa_protocol::messages::EpisodeStats;
use bpa_protocol::plan::Plan;

use crate::eval::EVAL_EPISODES;

/// `steps` are environment steps; `decisions` the steps the agent chose (fewer under
/// `env.decide = "near-obstacle"`; files written before it have no such column, and every step
/// was a decision).
pub const EPISODES_HEADER: &str =
    "episode,reward,steps,interactions,reuses,epsilon,wall_ms,decisions";
/// The window of the running average the paper reports.
pub const AVERAGE_WINDOW: usize = 100;

/// The folder of run `run` under the results folder `out`.
pub fn run_dir(out: &Path, run: &str) -> PathBuf {
    out.join("runs").join(run)
}

/// Where an experiment's checkpoints and final policies (`<run>.bpk`) are written.
pub fn checkpoints_dir(out: &Path) -> PathBuf {
    out.join("checkpoints")
}

/// `runs/<run>/reuses.csv`: one row per PPR reuse, the episode's row in `episodes.csv`, the
/// action, and the advisor's view of the state (`bpa report` judges them with the oracle).
pub const REUSES: &str = "reuses.csv";

/// One run's `episodes.csv`, opened for appending; every row is written through at once. Its
/// `reuses.csv` is opened at the first reuse.
pub struct EpisodeLog {
    file: File,
    path: PathBuf,
    /// Rows written so far (those of an earlier launcher included).
    pub rows: u64,
    out: PathBuf,
    run: String,
    /// `episode,action,<view names>`.
    reuses_header: String,
    reuses: Option<File>,
}

/// Opens `runs/<run>/<name>` for appending: a new file gets its header line; an existing one
/// (an experiment taken up again, cut back to whole rows by `resume::roll_back`) is appended
/// to. Returns the file and the rows it already holds.
pub fn open_run_csv(out: &Path, run: &str, name: &str, header: &str) -> Result<(File, u64)> {
    let dir = run_dir(out, run);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join(name);
    if path.exists() {
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let rows = text.lines().count().saturating_sub(1) as u64;
        let file = OpenOptions::new()
            .append(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        return Ok((file, rows));
    }
    let mut file = OpenOptions::new()
        .create_new(true)
        .append(true)
        .open(&path)
        .with_context(|| format!("creating {}", path.display()))?;
    writeln!(file, "{header}").with_context(|| format!("writing {}", path.display()))?;
    Ok((file, 0))
}

impl EpisodeLog {
    /// Opens the run's log, new or (taken up again) as far as it goes; `view` names the values
    /// of the advisor's view of a state.
    pub fn open(out: &Path, run: &str, view: &[&str]) -> Result<Self> {
        let (file, rows) = open_run_csv(out, run, "episodes.csv", EPISODES_HEADER)?;
        Ok(EpisodeLog {
            file,
            path: run_dir(out, run).join("episodes.csv"),
            rows,
            out: out.to_path_buf(),
            run: run.to_string(),
            reuses_header: format!("episode,action,{}", view.join(",")),
            reuses: None,
        })
    }

    /// Appends the episode's reuses (checked by `EpisodeStats::reuse_shape_error`) as rows of
    /// episode `self.rows`.
    fn append_reuses(&mut self, s: &EpisodeStats) -> Result<()> {
        let views = bpa_protocol::messages::f32s_of(&s.reused_views).unwrap_or_default();
        let n = s.reused_actions.len();
        if n == 0 || !views.len().is_multiple_of(n) {
            return Ok(());
        }
        if self.reuses.is_none() {
            let (file, _) = open_run_csv(&self.out, &self.run, REUSES, &self.reuses_header)?;
            self.reuses = Some(file);
        }
        let dim = views.len() / n;
        let mut text = String::new();
        for (action, view) in s.reused_actions.iter().zip(views.chunks_exact(dim.max(1))) {
            let values: Vec<String> = view.iter().map(f32::to_string).collect();
            text.push_str(&format!("{},{action},{}\n", self.rows, values.join(",")));
        }
        if let Some(file) = &mut self.reuses {
            file.write_all(text.as_bytes()).with_context(|| {
                format!(
                    "appending to {}",
                    run_dir(&self.out, &self.run).join(REUSES).display()
                )
            })?;
        }
        Ok(())
    }

    /// Appends a recorded episode as row number `self.rows` (its reuses first).
    pub fn append(&mut self, s: &EpisodeStats) -> Result<()> {
        self.append_reuses(s)?;
        // One write per row, so a reader never sees half a line.
        let line = format!(
            "{},{},{},{},{},{},{},{}\n",
            self.rows,
            s.reward,
            s.steps,
            s.interactions,
            s.reuses,
            s.epsilon,
            s.wall_ms,
            s.decisions
        );
        self.file.write_all(line.as_bytes()).with_context(|| {
            format!(
                "appending episode {} to {} (the rows before it are intact)",
                self.rows,
                self.path.display()
            )
        })?;
        self.rows += 1;
        Ok(())
    }
}

/// A row read back from `episodes.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    /// The episode's reward.
    pub reward: f64,
    /// Environment steps.
    pub steps: u64,
    /// Steps the agent chose the action of.
    pub decisions: u64,
    /// Decisions on which advice was given.
    pub interactions: u64,
    /// Steps on which a PPR action was reused.
    pub reuses: u64,
}

/// Reads `episodes.csv`; the error names the file and line.
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeRow>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let parse = |i: usize| -> Result<f64> {
            f.get(i)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{}:{}: bad column {i}", path.display(), n + 1))
        };
        let steps = parse(2)? as u64;
        rows.push(EpisodeRow {
            reward: parse(1)?,
            steps,
            decisions: if f.len() > 7 { parse(7)? as u64 } else { steps },
            interactions: parse(3)? as u64,
            reuses: parse(4)? as u64,
        });
    }
    Ok(rows)
}

/// Average of the last `AVERAGE_WINDOW` rewards after each episode.
pub fn running_average(rewards: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(rewards.len());
    let mut sum = 0.0;
    for i in 0..rewards.len() {
        sum += rewards[i];
        if i >= AVERAGE_WINDOW {
            sum -= rewards[i - AVERAGE_WINDOW];
        }
        out.push(sum / (i + 1).min(AVERAGE_WINDOW) as f64);
    }
    out
}

/// First episode whose full 100-episode average reaches `threshold`.
pub fn first_solved(average_100: &[f64], threshold: f64) -> Option<usize> {
    average_100
        .iter()
        .enumerate()
        .skip(AVERAGE_WINDOW - 1)
        .find(|(_, a)| **a >= threshold)
        .map(|(i, _)| i)
}

/// Whether a run has all it will get: its episodes, solved with `stop_when_solved`, or its
/// `step_budget` spent.
pub fn run_complete(plan: &Plan, run: &RunSummary) -> bool {
    run.episodes as u64 >= plan.config.episodes
        || (plan.config.stop_when_solved && run.first_solved_episode.is_some())
        || (plan.config.step_budget > 0 && run.decisions >= plan.config.step_budget)
}

/// One run's figures, from its CSVs.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The run's name.
    pub run: String,
    /// Its seed.
    pub seed: u64,
    /// Recorded episodes.
    pub episodes: usize,
    /// Mean reward per episode.
    pub mean_reward: f64,
    /// Average-100 after the last episode.
    pub final_average_100: f64,
    /// First episode (0-based) whose average-100 reached the experiment's `solved_at`.
    pub first_solved_episode: Option<usize>,
    /// Environment steps over all episodes.
    pub steps: u64,
    /// Steps the agent chose the action of (the advice share's denominator).
    pub decisions: u64,
    /// Decisions on which advice was given.
    pub interactions: u64,
    /// Steps on which a PPR action was reused.
    pub reuses: u64,
    /// The share of its PPR reuses whose action the oracle would have chosen in the same state
    /// (`reuses.csv`, judged afterwards); `None` without reuses.
    pub ppr_accuracy: Option<f64>,
    /// Navigation: of `EVAL_EPISODES` greedy episodes of the run's final policy (`bpa eval`'s
    /// starts, seed 0), how many reached the goal; `None` elsewhere or without its `.bpk`.
    pub greedy_successes: Option<u32>,
    /// Average-100 after each episode (for plots; not serialised).
    #[serde(skip)]
    pub average_100: Vec<f64>,
}

/// One configuration (environment, agent, advisor) over its seeds.
#[derive(Debug, Clone, Serialize)]
pub struct ConfigurationSummary {
    /// The configuration's name (a run's name without its seed).
    pub configuration: String,
    /// The environment.
    pub env: String,
    /// The agent kind.
    pub agent: String,
    /// The advisor profile.
    pub advisor: String,
    /// Its seeds.
    pub seeds: Vec<u64>,
    /// Runs that have all they will get.
    pub runs_complete: usize,
    /// Mean over the seeds of the final average-100.
    pub final_average_100_mean: f64,
    /// Its standard deviation.
    pub final_average_100_std: f64,
    /// Mean reward per episode over the seeds.
    pub mean_reward: f64,
    /// Each seed's first episode with the average-100 at `solved_at`.
    pub episodes_to_solve: Vec<Option<usize>>,
    /// Mean interactions per run.
    pub interactions_mean: f64,
    /// Interactions over decisions, all seeds together.
    pub interaction_share: f64,
    /// Mean reuses per run.
    pub reuses_mean: f64,
    /// Mean and spread over its seeds of the runs' PPR accuracy (runs that reused anything).
    pub ppr_accuracy_mean: Option<f64>,
    /// Standard deviation of the runs' PPR accuracy.
    pub ppr_accuracy_std: Option<f64>,
}

/// Mean and standard deviation (population); NaN for no values.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Run `index` of `plan`, summarised from its CSVs under `out`.
pub fn summarise_run(plan: &Plan, out: &Path, index: usize) -> Result<RunSummary> {
    let spec = &plan.runs[index];
    let rows = read_episodes(&run_dir(out, &spec.name).join("episodes.csv"))?;
    let rewards: Vec<f64> = rows.iter().map(|r| r.reward).collect();
    let average_100 = running_average(&rewards);
    Ok(RunSummary {
        run: spec.name.clone(),
        seed: spec.seed,
        episodes: rows.len(),
        mean_reward: mean_std(&rewards).0,
        final_average_100: average_100.last().copied().unwrap_or(f64::NAN),
        first_solved_episode: first_solved(&average_100, plan.config.solved_at),
        steps: rows.iter().map(|r| r.steps).sum(),
        decisions: rows.iter().map(|r| r.decisions).sum(),
        interactions: rows.iter().map(|r| r.interactions).sum(),
        reuses: rows.iter().map(|r| r.reuses).sum(),
        ppr_accuracy: ppr_accuracy(plan, &run_dir(out, &spec.name).join(REUSES))?,
        greedy_successes: greedy_successes(plan, out, &spec.name),
        average_100,
    })
}

/// How many of `EVAL_EPISODES` greedy episodes of a navigation run's final policy reach the
/// goal; `None` for CartPole, or when the run left no policy or one that does not load (that
/// is logged: the rest of the report is still written).
fn greedy_successes(plan: &Plan, out: &Path, run: &str) -> Option<u32> {
    let policy = checkpoints_dir(out).join(format!("{run}.bpk"));
    if !plan.config.env.kind.has_goal() || !policy.exists() {
        return None;
    }
    match crate::eval::evaluate(&policy, EVAL_EPISODES) {
        Ok(report) => Some(report.successes),
        Err(e) => {
            tracing::warn!("playing {} greedily: {e:#}", policy.display());
            None
        }
    }
}

/// The share of the reuses in `path` (a run's `reuses.csv`) whose action the experiment's
/// oracle takes in the recorded state; `None` when the run has none.
pub fn ppr_accuracy(plan: &Plan, path: &Path) -> Result<Option<f64>> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(None);
    };
    let oracle = bpa_advisor::process::oracle_of(plan)?;
    let (mut agree, mut total) = (0u64, 0u64);
    for (n, line) in text.lines().enumerate().skip(1) {
        let bad = || {
            anyhow::anyhow!(
                "{} line {}: not episode,action,view…",
                path.display(),
                n + 1
            )
        };
        let mut fields = line.split(',');
        fields.next().ok_or_else(bad)?;
        let action: usize = fields.next().and_then(|a| a.parse().ok()).ok_or_else(bad)?;
        let view: Vec<f64> = fields
            .map(|v| v.parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        let best = oracle
            .action(&view)
            .map_err(|e| anyhow::anyhow!("{} line {}: the oracle: {e}", path.display(), n + 1))?;
        agree += u64::from(best == action);
        total += 1;
    }
    Ok((total > 0).then(|| agree as f64 / total as f64))
}

/// Groups runs by configuration, in the plan's order.
pub fn summarise(plan: &Plan, runs: &[RunSummary]) -> Vec<ConfigurationSummary> {
    let env = plan.config.env.kind.name();
    let mut out: Vec<ConfigurationSummary> = Vec::new();
    for (spec, run) in plan.runs.iter().zip(runs) {
        let name = spec.configuration(env);
        if !out.iter().any(|c| c.configuration == name) {
            out.push(ConfigurationSummary {
                configuration: name.clone(),
                env: env.to_string(),
                agent: spec.agent.name().to_string(),
                advisor: spec.advisor.clone(),
                seeds: Vec::new(),
                runs_complete: 0,
                final_average_100_mean: 0.0,
                final_average_100_std: 0.0,
                mean_reward: 0.0,
                episodes_to_solve: Vec::new(),
                interactions_mean: 0.0,
                interaction_share: 0.0,
                reuses_mean: 0.0,
                ppr_accuracy_mean: None,
                ppr_accuracy_std: None,
            });
        }
        let c = out
            .iter_mut()
            .find(|c| c.configuration == name)
            .expect("just inserted");
        c.seeds.push(spec.seed);
        c.episodes_to_solve.push(run.first_solved_episode);
        if run_complete(plan, run) {
            c.runs_complete += 1;
        }
    }
    for c in &mut out {
        let members: Vec<&RunSummary> = plan
            .runs
            .iter()
            .zip(runs)
            .filter(|(s, _)| s.configuration(env) == c.configuration)
            .map(|(_, r)| r)
            .collect();
        let accuracy: Vec<f64> = members.iter().filter_map(|r| r.ppr_accuracy).collect();
        if !accuracy.is_empty() {
            let (m, s) = mean_std(&accuracy);
            (c.ppr_accuracy_mean, c.ppr_accuracy_std) = (Some(m), Some(s));
        }
        let finals: Vec<f64> = members.iter().map(|r| r.final_average_100).collect();
        (c.final_average_100_mean, c.final_average_100_std) = mean_std(&finals);
        c.mean_reward = mean_std(&members.iter().map(|r| r.mean_reward).collect::<Vec<_>>()).0;
        let interactions: Vec<f64> = members.iter().map(|r| r.interactions as f64).collect();
        c.interactions_mean = mean_std(&interactions).0;
        let decisions: u64 = members.iter().map(|r| r.decisions).sum();
        let advised: u64 = members.iter().map(|r| r.interactions).sum();
        c.interaction_share = if decisions > 0 {
            advised as f64 / decisions as f64
        } else {
            0.0
        };
        c.reuses_mean = mean_std(&members.iter().map(|r| r.reuses as f64).collect::<Vec<_>>()).0;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_policy_that_does_not_load_leaves_the_greedy_count_out_and_the_summary_whole() {
        let text = "name = \"t\"\npreset = \"paper\"\n[env]\nkind = \"navigation\"\n\
                    layout = \"flat\"\nmax_steps = 50\n[dqn]\nstored_reward = \"env\"\n";
        let config = bpa_experiment::parse_experiment(Path::new("t.toml"), text).unwrap();
        let plan = Plan::new(config).unwrap();
        let dir = std::env::temp_dir().join(format!("bpa-greedy-{}", std::process::id()));
        let run = &plan.runs[0].name;
        std::fs::create_dir_all(run_dir(&dir, run)).unwrap();
        std::fs::create_dir_all(checkpoints_dir(&dir)).unwrap();
        std::fs::write(
            run_dir(&dir, run).join("episodes.csv"),
            format!("{EPISODES_HEADER}\n0,-5,50,0,0,1,10\n"),
        )
        .unwrap();
        std::fs::write(dir.join("plan.json"), serde_json::to_string(&plan).unwrap()).unwrap();
        let summary = summarise_run(&plan, &dir, 0).unwrap();
        assert_eq!(summary.greedy_successes, None, "no policy yet");
        std::fs::write(checkpoints_dir(&dir).join(format!("{run}.bpk")), b"torn").unwrap();
        let summary = summarise_run(&plan, &dir, 0).unwrap();
        assert_eq!(summary.greedy_successes, None, "a torn policy");
        assert_eq!((summary.episodes, summary.steps), (1, 50));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn ppr_accuracy_is_the_share_of_reuses_the_oracle_agrees_with() {
        let config = bpa_experiment::parse_experiment(
            Path::new("t.toml"),
            "name = \"t\"\npreset = \"paper\"\n",
        )
        .unwrap();
        let plan = Plan::new(config).unwrap();
        let dir = std::env::temp_dir().join(format!("bpa-accuracy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(REUSES);
        assert_eq!(ppr_accuracy(&plan, &path).unwrap(), None, "no reuses");
        let oracle = bpa_advisor::process::oracle_of(&plan).unwrap();
        let states = [
            [0.0, 0.0, 0.1, 0.5],
            [0.0, 0.0, -0.1, -0.5],
            [0.1, 0.2, 0.0, 0.0],
        ];
        let mut text = "episode,action,x,x_dot,theta,theta_dot\n".to_string();
        for (i, s) in states.iter().enumerate() {
            let best = oracle.action(s).unwrap();
            // The first two agree with the oracle, the third does not.
            let action = if i < 2 { best } else { 1 - best };
            text.push_str(&format!(
                "{i},{action},{},{},{},{}\n",
                s[0], s[1], s[2], s[3]
            ));
        }
        std::fs::write(&path, &text).unwrap();
        let share = ppr_accuracy(&plan, &path).unwrap().unwrap();
        assert!((share - 2.0 / 3.0).abs() < 1e-12, "{share}");
        std::fs::write(&path, format!("{text}3,1,0.1\n")).unwrap();
        let e = ppr_accuracy(&plan, &path).unwrap_err().to_string();
        assert!(e.contains(REUSES) && e.contains("line 5"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn running_average_uses_the_last_hundred() {
        let rewards: Vec<f64> = (0..150).map(|i| if i < 50 { 0.0 } else { 1.0 }).collect();
        let avg = running_average(&rewards);
        assert_eq!(avg[0], 0.0);
        assert_eq!(avg[99], 0.5);
        assert_eq!(avg[149], 1.0);
        assert!((avg[59] - 10.0 / 60.0).abs() < 1e-12);
        // A partial window never counts as solved.
        assert_eq!(
            first_solved(&running_average(&[200.0; 150]), 195.0),
            Some(99)
        );
        assert_eq!(first_solved(&avg, 0.9), Some(139)); // (139 - 49) / 100
    }
}
