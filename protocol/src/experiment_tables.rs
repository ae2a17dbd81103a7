//! The `[epsilon]`, `[actors]`, `[advice]` and `[grid]` tables of an experiment, each with the
//! checks a deserialiser cannot make by type. `ExperimentConfig::validate` calls them and makes
//! the checks that span tables.

use serde::{Deserialize, Serialize};

use crate::keys::check_chunk;
use crate::plan::{AgentKind, FieldError, NO_ADVISOR, Schedule, check, field_error};

/// The `[epsilon]` table: how ε falls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "schedule", rename_all = "kebab-case", deny_unknown_fields)]
pub enum EpsilonConfig {
    /// The authors' code, per episode `e`: `ε_e = max(min, min(start·decay^e, 1 - log10((e+1)·decay)))`.
    Paper {
        /// ε at the first episode.
        start: f64,
        /// The per-episode factor.
        decay: f64,
        /// The floor.
        min: f64,
    },
    /// The authors' robot (`Supervisor.py`): after each episode `ε ← ε·decay` while `ε > min`;
    /// no log10 cap (their `get_epsilon` is never called).
    EpisodeDecay {
        /// ε at the first episode.
        start: f64,
        /// The factor after each episode.
        decay: f64,
        /// The floor.
        min: f64,
    },
    /// Linear in environment steps from `start` to `end` over `steps`, then `end`.
    Linear {
        /// ε at step 0.
        start: f64,
        /// ε from `steps` on.
        end: f64,
        /// Environment steps from `start` to `end`.
        steps: u64,
        /// Uniformly random actions (ε = 1) until the stream has taken `dqn.learning_starts`
        /// decisions, as Stable-Baselines3 acts before `learning_starts`; the schedule still
        /// counts those steps (default: false).
        #[serde(default)]
        random_before_learning_starts: bool,
    },
}

/// The `[actors]` table: how many actor processes, streams per run, batches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorsConfig {
    /// Actors of the pool the launcher starts (each claims ⌈simulated runs / processes⌉ runs;
    /// more may join); `bpa actor --index/--of` deals runs round robin instead.
    pub processes: u32,
    /// Actors (environment streams) per run; more than 1 needs `schedule = "async"`.
    pub per_run: u32,
    /// Transitions per published batch (an episode end always flushes).
    pub batch_transitions: usize,
    /// Sync schedule: when a stream takes up new weights (default: at each episode start).
    /// Async streams take the newest weights as they come, whatever this says.
    #[serde(default)]
    pub weights_every: WeightsEvery,
}

/// When a sync stream waits for the weights that take in what it sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WeightsEvery {
    /// Before each episode, the weights after the learner took in the episodes before it (the
    /// paper's order: its agents train at episode ends).
    #[default]
    Episode,
    /// Also after each batch of `actors.batch_transitions` sent mid-episode, the weights after
    /// the learner took it in: a policy at most one batch old, for agents that train every few
    /// steps, and still the same run however the machine is loaded.
    Batch,
}

/// Which action a persistent run's PPR table stores when advice is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PprStores {
    /// The advice the agent got (the paper's text).
    Given,
    /// The oracle's action, even when the advice was wrong (the authors' code).
    Oracle,
}

/// Advice and persistence (docs/METHOD.md §1); used by non-baseline runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdviceConfig {
    /// `expert` (the scripted controller) or the path of a policy checkpoint (`.bpk`).
    pub oracle: String,
    /// Hidden widths of the checkpoint's network.
    pub oracle_hidden: Vec<usize>,
    /// An actor waits this long for an answer; past it the step goes on without advice.
    pub deadline_ms: u64,
    /// Reuse probability of freshly stored advice.
    pub ppr_initial: f64,
    /// Drop of every entry's reuse probability per step of the run.
    pub ppr_decay: f64,
    /// Which action a persistent run's table stores when advice is given.
    pub ppr_stores: PprStores,
    /// k-means clusters; 0 = the knee of the elbow curve for k = 1..=elbow_k_max.
    pub clusters: u32,
    /// The largest k the elbow method tries (with `clusters = 0`).
    pub elbow_k_max: u32,
    /// Indices into the advisor's view of a state that k-means clusters on (see
    /// `EnvConfig::advisor_view_names`); empty: the environment's default.
    #[serde(default)]
    pub cluster_features: Vec<usize>,
    /// States the oracle visits to fit the clusters.
    pub fit_states: usize,
    /// Probability of a random action while the oracle visits them.
    pub fit_noise: f64,
    /// Reuse-first agents: the least probability of a kept entry that is taken instead of
    /// asking. Ours (the paper leaves it open): 0.5, so that a fresh entry (0.8) is reused first
    /// for 7 steps at the paper's decay of 0.05 (ages 0 to 6).
    #[serde(default = "default_reuse_first_min_probability")]
    pub reuse_first_min_probability: f64,
}

fn default_reuse_first_min_probability() -> f64 {
    0.5
}

/// The `[grid]` table: the configurations an experiment runs, each over every seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Agent kinds.
    pub agents: Vec<AgentKind>,
    /// Advisor profiles; `none` for baseline agents (the advisor service arrives with issue 3).
    pub advisors: Vec<String>,
    /// k-means clusters of the advised runs, one run group per value (0: the elbow's knee);
    /// empty: `advice.clusters` alone, and run names without a `-k…` part.
    #[serde(default)]
    pub clusters: Vec<u32>,
    /// PPR decays of the runs that keep advice, one run group per value; empty:
    /// `advice.ppr_decay` alone, and run names without a `-d…` part.
    #[serde(default)]
    pub ppr_decay: Vec<f64>,
}

/// `value` must lie in [0, 1] (a probability, ε, a decay).
fn in_unit_interval(value: f64, field: &str) -> Result<(), FieldError> {
    check((0.0..=1.0).contains(&value), field, "must lie in [0, 1]")
}

impl EpsilonConfig {
    /// Checks the schedule's values.
    pub fn check(&self) -> Result<(), FieldError> {
        match *self {
            EpsilonConfig::Paper { start, decay, min }
            | EpsilonConfig::EpisodeDecay { start, decay, min } => {
                in_unit_interval(start, "epsilon.start")?;
                check(
                    decay > 0.0 && decay <= 1.0,
                    "epsilon.decay",
                    "must lie in (0, 1]",
                )?;
                check(
                    (0.0..=start).contains(&min),
                    "epsilon.min",
                    "must lie in [0, epsilon.start]",
                )?;
            }
            EpsilonConfig::Linear {
                start, end, steps, ..
            } => {
                in_unit_interval(start, "epsilon.start")?;
                in_unit_interval(end, "epsilon.end")?;
                check(steps > 0, "epsilon.steps", "must be at least 1")?;
            }
        }
        Ok(())
    }
}

impl ActorsConfig {
    /// `schedule`: several streams per run need the async one.
    pub fn check(&self, schedule: Schedule) -> Result<(), FieldError> {
        let a = self;
        check(a.processes > 0, "actors.processes", "must be at least 1")?;
        check(a.per_run > 0, "actors.per_run", "must be at least 1")?;
        check(
            a.per_run == 1 || schedule == Schedule::Async,
            "actors.per_run",
            "several actors per run need schedule = \"async\" (sync runs are one stream each)",
        )?;
        check(
            a.batch_transitions > 0,
            "actors.batch_transitions",
            "must be at least 1",
        )?;
        Ok(())
    }
}

impl AdviceConfig {
    /// Checks the values a deserialiser cannot check by type.
    pub fn check(&self) -> Result<(), FieldError> {
        let v = self;
        check(
            v.deadline_ms > 0,
            "advice.deadline_ms",
            "must be at least 1",
        )?;
        in_unit_interval(v.ppr_initial, "advice.ppr_initial")?;
        in_unit_interval(v.ppr_decay, "advice.ppr_decay")?;
        check(
            v.clusters > 0 || v.elbow_k_max > 0,
            "advice.elbow_k_max",
            "must be at least 1 when advice.clusters = 0",
        )?;
        check(
            v.fit_states >= 10 * v.clusters.max(v.elbow_k_max) as usize,
            "advice.fit_states",
            "must be at least 10 states per cluster",
        )?;
        in_unit_interval(v.fit_noise, "advice.fit_noise")?;
        check(
            v.reuse_first_min_probability > 0.0 && v.reuse_first_min_probability <= 1.0,
            "advice.reuse_first_min_probability",
            "must lie in (0, 1]",
        )?;
        Ok(())
    }
}

impl GridConfig {
    /// `advice`: the fit the grid's numbers of clusters need.
    pub fn check(&self, advice: &AdviceConfig) -> Result<(), FieldError> {
        check(
            !self.agents.is_empty(),
            "grid.agents",
            "must list at least one agent kind",
        )?;
        for advisor in &self.advisors {
            check_chunk(advisor).map_err(|m| field_error("grid.advisors", m.to_string()))?;
        }
        let advised = self.agents.iter().any(|a| *a != AgentKind::Baseline);
        check(
            !advised || self.advisors.iter().any(|a| a != NO_ADVISOR),
            "grid.advisors",
            "advised agents need at least one advisor other than `none` (baseline agents take none)",
        )?;
        for &d in &self.ppr_decay {
            check(
                (0.0..=1.0).contains(&d) && d.is_finite(),
                "grid.ppr_decay",
                "every decay must lie in [0, 1]",
            )?;
        }
        let v = advice;
        let most = self.clusters.iter().copied().max().unwrap_or(0);
        check(
            v.fit_states >= 10 * most as usize,
            "grid.clusters",
            "advice.fit_states must be at least 10 states per cluster of the largest k",
        )?;
        check(
            !self.clusters.contains(&0) || v.elbow_k_max > 0,
            "grid.clusters",
            "0 (the elbow's knee) needs advice.elbow_k_max of at least 1",
        )?;
        Ok(())
    }
}
