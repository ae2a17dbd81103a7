//! The resolved experiment: what the launcher hands to every process (as `plan.json`).
//!
//! The same structs are what an experiment file deserialises into (after its preset is merged
//! underneath it), so every field is documented once, here. The method's values live in the
//! preset files of `deploy/experiments/presets/`; the fields a preset may leave out carry a
//! `serde(default)` of our own beside their doc line (a table that is off unless asked for, the
//! `[checkpoint]` and `[supervise]` tables of `persist_config`, `reuse_first_min_probability`).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

pub use crate::dqn_config::{
    DqnConfig, FitSample, Loss, MAX_BATCH_SIZE, MAX_REPLAY_CAPACITY, OptimizerKind, StoredReward,
    UpdateRule,
};
pub use crate::env_config::{
    DecideRule, EnvConfig, EnvKind, NAV_IMAGE_SIDE, NAV_SENSOR_VALUES, NavObservationConfig,
};
pub use crate::experiment_tables::{
    ActorsConfig, AdviceConfig, EpsilonConfig, GridConfig, PprStores, WeightsEvery,
};
use crate::human_config::{HUMAN_ADVISOR, HumanConfig};
use crate::keys::check_chunk;
use crate::persist_config::{CheckpointConfig, SuperviseConfig};
use crate::session::SessionArgs;

/// When the learner trains relative to the actors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// The paper's order: an episode ends, the learner trains, the actor waits for those weights
    /// before its next episode. Reproducible from the seed.
    Sync,
    /// Actors never wait and act on the latest weights they have (Ape-X style).
    Async,
}

/// The agents the paper compares, and its future work.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AgentKind {
    /// No advice.
    Baseline,
    /// Advice used once, at the step it is given.
    NonPersistent,
    /// Advice kept in a PPR table and reused in similar states (BPA).
    Persistent,
    /// The paper's future work (section 6): a persistent agent that, before asking, takes the
    /// action its run's PPR table keeps for the state's cluster when the entry's probability is
    /// at least `advice.reuse_first_min_probability`, without a query.
    ReuseFirst,
}

impl AgentKind {
    /// The name in experiment files and run names.
    pub fn name(self) -> &'static str {
        match self {
            AgentKind::Baseline => "baseline",
            AgentKind::NonPersistent => "non-persistent",
            AgentKind::Persistent => "persistent",
            AgentKind::ReuseFirst => "reuse-first",
        }
    }

    /// Whether the run keeps advice in a PPR table (persistent and reuse-first agents).
    pub fn keeps_advice(self) -> bool {
        matches!(self, AgentKind::Persistent | AgentKind::ReuseFirst)
    }
}

/// An experiment file after its preset has been merged underneath it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Names the results folder and the key space `bpa/<name>/…`.
    pub name: String,
    /// Which preset file lies underneath (`paper` or `tuned`).
    pub preset: String,
    /// When the learner trains relative to the actors.
    pub schedule: Schedule,
    /// Recorded episodes per run.
    pub episodes: u64,
    /// Unrecorded episodes before them (the authors' code runs 5).
    pub warmup_episodes: u64,
    /// Seeds: each configuration runs once per seed.
    pub seeds: Vec<u64>,
    /// The average-100 reward that counts as solved in the report (195 for v0, 475 for v1).
    pub solved_at: f64,
    /// End a run as soon as its average over 100 episodes reaches `solved_at`.
    pub stop_when_solved: bool,
    /// End a run at the end of the episode in which its decisions (for CartPole, its
    /// environment steps) reach this many, as Stable-Baselines3's `learn(total_timesteps)`
    /// counts; 0 (the default): no budget, `episodes` alone bounds the run.
    #[serde(default)]
    pub step_budget: u64,
    /// The `[env]` table.
    pub env: EnvConfig,
    /// The `[grid]` table.
    pub grid: GridConfig,
    /// The `[dqn]` table.
    pub dqn: DqnConfig,
    /// The `[epsilon]` table.
    pub epsilon: EpsilonConfig,
    /// The `[actors]` table.
    pub actors: ActorsConfig,
    /// The `[advice]` table.
    pub advice: AdviceConfig,
    /// How a person advises the `human` runs (read only when the grid has some).
    #[serde(default)]
    pub human: HumanConfig,
    /// How often each run is saved (learner and advisor).
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    /// How `bpa run` restarts processes that died.
    #[serde(default)]
    pub supervise: SuperviseConfig,
    /// The `[zenoh]` table: every process's session settings (flags override them).
    #[serde(default)]
    pub zenoh: SessionArgs,
    /// `[shards]`: how many learner and advisor processes share the runs.
    #[serde(default)]
    pub shards: crate::shards::ShardsConfig,
    /// `[results]`: what the launcher writes besides the CSV files (TensorBoard event files).
    #[serde(default)]
    pub results: crate::persist_config::ResultsConfig,
}

/// The advisor name of runs that take no advice (baseline agents).
pub const NO_ADVISOR: &str = "none";

/// One (environment, agent, advisor, seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// The run's index in the plan.
    pub index: u32,
    /// `<env>-<agent>-<advisor>-s<seed>`: folder name and key chunk.
    pub name: String,
    /// The agent kind.
    pub agent: AgentKind,
    /// The advisor profile (`none` for baseline agents).
    pub advisor: String,
    /// The run's seed.
    pub seed: u64,
    /// `[grid] clusters`: this run's k (0: the elbow's knee); `None`: `advice.clusters`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clusters: Option<u32>,
    /// `[grid] ppr_decay`: this run's decay; `None`: `advice.ppr_decay`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ppr_decay: Option<f64>,
}

/// Configuration of one run group (what `summary.json` aggregates over seeds).
impl RunSpec {
    /// Advised by a person through the human node.
    pub fn is_human(&self) -> bool {
        self.advisor == HUMAN_ADVISOR
    }

    /// `<env>-<agent>-<advisor>[-k<K>|-kelbow][-d<decay>]`: the run's name without its seed.
    pub fn configuration(&self, env: &str) -> String {
        let mut name = format!("{env}-{}-{}", self.agent.name(), self.advisor);
        match self.clusters {
            Some(0) => name.push_str("-kelbow"),
            Some(k) => name.push_str(&format!("-k{k}")),
            None => {}
        }
        if let Some(d) = self.ppr_decay {
            name.push_str(&format!("-d{d}"));
        }
        name
    }

    /// The run's k-means clusters (0: the elbow's knee).
    pub fn clusters_of(&self, advice: &AdviceConfig) -> u32 {
        self.clusters.unwrap_or(advice.clusters)
    }

    /// The run's PPR decay per step.
    pub fn ppr_decay_of(&self, advice: &AdviceConfig) -> f64 {
        self.ppr_decay.unwrap_or(advice.ppr_decay)
    }
}

/// A bad value: names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {message}")]
pub struct FieldError {
    /// The field, as the experiment file names it (`dqn.batch_size`).
    pub field: String,
    /// What is wrong with its value.
    pub message: String,
}

pub(crate) fn field_error(field: &str, message: impl Into<String>) -> FieldError {
    FieldError {
        field: field.to_string(),
        message: message.into(),
    }
}

pub(crate) fn check(ok: bool, field: &str, message: &str) -> Result<(), FieldError> {
    if ok {
        Ok(())
    } else {
        Err(field_error(field, message))
    }
}

/// The bound on all replays together (see [`crate::dqn_config::MAX_REPLAY_CAPACITY`]).
const GIB: u64 = 1 << 30;
/// The most memory the replays of all runs may take at their fullest.
pub const MAX_REPLAY_BYTES: u64 = 64 * GIB;
/// A replay slot's bookkeeping (action, reward, flags, state reference), bytes.
const REPLAY_SLOT_BYTES: u64 = 32;

impl ExperimentConfig {
    /// Transitions one run's streams produce at most: every episode, warm-up included, at the
    /// step limit.
    pub fn max_transitions_per_run(&self) -> u64 {
        let episodes = self.episodes + self.warmup_episodes * u64::from(self.actors.per_run);
        episodes.saturating_mul(u64::from(self.env.max_steps))
    }

    /// An upper bound of the memory the learner's replays take at their fullest: per run, the
    /// bookkeeping of every slot plus two observations of each transition it can hold.
    pub fn replay_bytes(&self) -> u64 {
        let value_bytes = if self.env.image_obs() { 1 } else { 4 };
        let obs_bytes = (self.env.obs_dim() * value_bytes) as u64;
        let capacity = self.dqn.replay_capacity as u64;
        let held = capacity.min(self.max_transitions_per_run());
        let per_run = capacity
            .saturating_mul(REPLAY_SLOT_BYTES)
            .saturating_add(held.saturating_mul(2 * obs_bytes));
        per_run.saturating_mul(self.expand_runs().len() as u64)
    }

    /// The advisor-view values the advisor clusters on.
    pub fn cluster_features(&self) -> Vec<usize> {
        if self.advice.cluster_features.is_empty() {
            self.env.default_cluster_features()
        } else {
            self.advice.cluster_features.clone()
        }
    }

    /// Whether a sync run's weights may change while one of its streams' batches takes its
    /// transitions from `before` to `after` mid-episode: with one stream a run, when the batch
    /// may have trained ([`DqnConfig::may_train`]); with several, always (a stream does not
    /// know the others' counts). The actor waits for new weights after such a batch, and the
    /// learner publishes them: both ask this.
    pub fn batch_may_change_weights(&self, before: u64, after: u64) -> bool {
        self.actors.per_run > 1 || self.dqn.may_train(before, after, false)
    }

    /// Checks every value a deserialiser cannot check by type.
    pub fn validate(&self) -> Result<(), FieldError> {
        let view = self.env.advisor_view_names();
        check(
            self.advice.cluster_features.iter().all(|&i| i < view.len()),
            "advice.cluster_features",
            &format!("indices into the advisor's view [{}]", view.join(", ")),
        )?;
        self.env.check().map_err(|(f, m)| field_error(f, &m))?;
        check(
            self.dqn.conv_layers.is_empty() || self.env.image_obs(),
            "dqn.conv_layers",
            "convolutions need image observations (env.kind = \"navigation\", observation = \"image\")",
        )?;
        check_chunk(&self.name).map_err(|m| field_error("name", m.to_string()))?;
        check(self.episodes > 0, "episodes", "must be at least 1")?;
        check(
            !self.seeds.is_empty(),
            "seeds",
            "must list at least one seed",
        )?;
        let mut seeds = self.seeds.clone();
        seeds.sort_unstable();
        seeds.dedup();
        check(
            seeds.len() == self.seeds.len(),
            "seeds",
            "must not repeat a seed",
        )?;
        self.grid.check(&self.advice)?;
        self.dqn.check().map_err(|(f, m)| field_error(f, &m))?;
        let replay_bytes = self.replay_bytes();
        check(
            replay_bytes <= MAX_REPLAY_BYTES,
            "dqn.replay_capacity",
            &format!(
                "the replays of the {} runs would take up to {:.1} GiB, over the {} GiB limit",
                self.expand_runs().len(),
                replay_bytes as f64 / GIB as f64,
                MAX_REPLAY_BYTES / GIB
            ),
        )?;
        self.epsilon.check()?;
        self.actors.check(self.schedule)?;
        check(
            self.step_budget == 0 || (self.warmup_episodes == 0 && self.actors.per_run == 1),
            "step_budget",
            "counts the decisions of a run's one stream, all recorded: it needs              warmup_episodes = 0 and actors.per_run = 1",
        )?;
        self.advice.check()?;
        check(
            !self.grid.agents.contains(&AgentKind::ReuseFirst)
                || self.advice.ppr_stores == PprStores::Given,
            "advice.ppr_stores",
            "reuse-first agents need \"given\": their actor keeps the advice it was given, and \
             with \"oracle\" it cannot know what the advisor stored",
        )?;
        let human = self.grid.advisors.iter().any(|a| a == HUMAN_ADVISOR)
            && self.grid.agents.iter().any(|a| *a != AgentKind::Baseline);
        if human {
            self.human.check().map_err(|(f, m)| field_error(f, &m))?;
            check(
                self.actors.per_run == 1,
                "actors.per_run",
                "human runs take one stream each (a person advises one environment): set 1",
            )?;
        }
        self.checkpoint
            .check()
            .map_err(|(f, m)| field_error(f, &m))?;
        self.supervise
            .check()
            .map_err(|(f, m)| field_error(f, &m))?;
        self.zenoh
            .validate()
            .map_err(|m| field_error("zenoh", m.to_string()))?;
        self.shards
            .check(self.expand_runs().len())
            .map_err(|(f, m)| field_error(f, &m))?;
        check(
            self.env.kind.has_paper_reward() || self.dqn.stored_reward == StoredReward::Env,
            "dqn.stored_reward",
            "\"paper\" is the authors' CartPole rewrite (-1 when the pole falls, +2 at the step \
             limit); navigation stores its own rewards: set \"env\"",
        )?;
        Ok(())
    }

    /// The run list: agents × advisors × seeds (baseline agents take advisor `none` only).
    pub fn expand_runs(&self) -> Vec<RunSpec> {
        let mut runs = Vec::new();
        for &agent in &self.grid.agents {
            let advisors: Vec<String> = if agent == AgentKind::Baseline {
                vec![NO_ADVISOR.to_string()]
            } else {
                self.grid
                    .advisors
                    .iter()
                    .filter(|a| a.as_str() != NO_ADVISOR)
                    .cloned()
                    .collect()
            };
            let ks: Vec<Option<u32>> =
                if agent != AgentKind::Baseline && !self.grid.clusters.is_empty() {
                    self.grid.clusters.iter().map(|&k| Some(k)).collect()
                } else {
                    vec![None]
                };
            let decays: Vec<Option<f64>> =
                if agent.keeps_advice() && !self.grid.ppr_decay.is_empty() {
                    self.grid.ppr_decay.iter().map(|&d| Some(d)).collect()
                } else {
                    vec![None]
                };
            for advisor in advisors {
                for &clusters in &ks {
                    for &ppr_decay in &decays {
                        for &seed in &self.seeds {
                            let mut run = RunSpec {
                                index: runs.len() as u32,
                                name: String::new(),
                                agent,
                                advisor: advisor.clone(),
                                seed,
                                clusters,
                                ppr_decay,
                            };
                            run.name =
                                format!("{}-s{seed}", run.configuration(self.env.kind.name()));
                            runs.push(run);
                        }
                    }
                }
            }
        }
        runs
    }
}

/// Which runs and actor slots one actor process hosts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorAssignment {
    /// `(run index, actor index within the run)`.
    pub slots: Vec<(u32, u32)>,
    /// Runs held under a lease of the pool (`LeaseGrant`): run index → lease. Runs not named
    /// are held under lease 0 (a fixed assignment).
    #[serde(default)]
    pub leases: BTreeMap<u32, u32>,
}

impl ActorAssignment {
    /// The lease the assignment holds `run` under (0: none).
    pub fn lease_of(&self, run: u32) -> u32 {
        self.leases.get(&run).copied().unwrap_or(0)
    }
}

/// Everything every process needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The experiment, after its preset.
    pub config: ExperimentConfig,
    /// Its runs, in order.
    pub runs: Vec<RunSpec>,
}

impl Plan {
    /// Expands and checks `config` into the plan.
    pub fn new(config: ExperimentConfig) -> Result<Self, FieldError> {
        config.validate()?;
        let runs = config.expand_runs();
        Ok(Plan { config, runs })
    }

    /// Deals the actor slots of the simulated runs to `processes` actor processes, round robin;
    /// each human run then gets a process of its own, after those, so that its pace never slows
    /// another run.
    pub fn assignments(&self, processes: u32) -> Vec<ActorAssignment> {
        let n = processes.max(1) as usize;
        let mut out = vec![
            ActorAssignment {
                slots: Vec::new(),
                leases: BTreeMap::new(),
            };
            n
        ];
        let mut next = 0usize;
        for run in self.runs.iter().filter(|r| !r.is_human()) {
            for actor in 0..self.config.actors.per_run {
                out[next % n].slots.push((run.index, actor));
                next += 1;
            }
        }
        out.retain(|a| !a.slots.is_empty());
        for run in self.runs.iter().filter(|r| r.is_human()) {
            out.push(ActorAssignment {
                slots: (0..self.config.actors.per_run)
                    .map(|actor| (run.index, actor))
                    .collect(),
                leases: BTreeMap::new(),
            });
        }
        out
    }

    /// The runs a person advises.
    pub fn human_runs(&self) -> impl Iterator<Item = &RunSpec> {
        self.runs.iter().filter(|r| r.is_human())
    }

    /// Episodes one run plays in all: every stream's warm-up, then the recorded ones.
    pub fn run_episodes_in_all(&self) -> u64 {
        u64::from(self.config.actors.per_run) * self.config.warmup_episodes + self.config.episodes
    }

    /// Recorded episodes actor `actor` of a run contributes: the run's `episodes` split evenly
    /// over its `actors.per_run` streams. Each stream also runs `warmup_episodes` first.
    pub fn recorded_episodes_of(&self, actor: u32) -> u64 {
        let n = u64::from(self.config.actors.per_run);
        let e = self.config.episodes;
        e / n + u64::from(u64::from(actor) < e % n)
    }
}
