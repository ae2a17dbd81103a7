//! The `[dqn]` table of an experiment file: the Q-network, its optimiser, its replay and how it
//! trains, with the checks of each value that its type cannot make.

use serde::{Deserialize, Serialize};

/// Bounds on what a config may ask of the learner's memory, checked at load so that a typo
/// fails with the field's name instead of an allocation failure minutes into a run.
pub const MAX_REPLAY_CAPACITY: usize = 100_000_000;
/// The largest `dqn.batch_size` a config may ask for.
pub const MAX_BATCH_SIZE: usize = 65_536;

/// The TD loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Loss {
    /// Mean squared error (the authors').
    Mse,
    /// Huber (smooth L1).
    Huber,
}

/// The optimiser of the Q-network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OptimizerKind {
    /// burn's Adam (β₁ 0.9, β₂ 0.999).
    Adam,
    /// Keras 2.11–2.15's Nadam (`tf.keras.optimizers.Nadam`: β₁ 0.9, β₂ 0.999, momentum
    /// `0.9·(1 − ½·0.96^t)`, its product taken once per variable).
    Nadam,
    /// TensorFlow 2.0–2.10's Nadam (`optimizer_v2`, `tf.keras.optimizers.legacy.Nadam` since
    /// 2.11: momentum `0.9·(1 − ½·0.96^(0.004·t))`, its product taken once per step): the
    /// optimiser the authors' code ran.
    NadamLegacy,
}

/// How the Q-network's initial weights are drawn (from the run's seed, by our own generator).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Init {
    /// Keras's `Dense` / `Conv2D` default: glorot-uniform kernels, zero biases.
    #[default]
    GlorotUniform,
    /// torch's `nn.Linear` / `nn.Conv2d` default (`kaiming_uniform_(a=√5)` and its bias rule):
    /// weights and biases uniform in ±1/√fan_in (what Stable-Baselines3's networks start from).
    TorchDefault,
}

/// What `grad_clip_norm` bounds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GradClip {
    /// Each parameter's gradient on its own (burn's `GradientClipping::Norm`).
    #[default]
    PerTensor,
    /// The norm of all gradients together, every one scaled by the same factor (torch's
    /// `clip_grad_norm_`, which Stable-Baselines3 applies with `max_grad_norm`).
    GlobalNorm,
}

/// How one training event turns the replay into gradient steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UpdateRule {
    /// Ours: `updates_per_train` minibatches of `batch_size`, each drawn on its own (with
    /// replacement), each bootstrapped just before its step, the loss on the action taken.
    #[default]
    IndependentMinibatches,
    /// The authors' `trainNetwork` and Keras's `fit`: one sample of `fit_sample` distinct
    /// transitions, every target computed before the first step (the untaken actions' targets
    /// are the network's own outputs), then one epoch over it in shuffled slices of
    /// `batch_size`, the loss over every output.
    KerasFit,
}

/// How many transitions a `keras-fit` training event samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "FitSampleText", into = "FitSampleText")]
pub enum FitSample {
    /// This many (the authors' CartPole: 128; fewer while the replay holds fewer).
    Transitions(usize),
    /// `"episode-steps"`: as many as the episode that just ended had environment steps, at most
    /// the replay (the authors' robot: `updatePolicy(self.step)`).
    EpisodeSteps,
}

impl Default for FitSample {
    fn default() -> Self {
        FitSample::Transitions(0)
    }
}

impl FitSample {
    /// The sample for an episode of `episode_steps` environment steps, before the replay's
    /// bound.
    pub fn rows(self, episode_steps: u64) -> usize {
        match self {
            FitSample::Transitions(n) => n,
            FitSample::EpisodeSteps => usize::try_from(episode_steps).unwrap_or(usize::MAX),
        }
    }
}

/// `fit_sample` as a file writes it: a number or a rule's name.
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum FitSampleText {
    Transitions(usize),
    Rule(String),
}

const EPISODE_STEPS: &str = "episode-steps";

impl TryFrom<FitSampleText> for FitSample {
    type Error = String;
    fn try_from(text: FitSampleText) -> Result<Self, String> {
        match text {
            FitSampleText::Transitions(n) => Ok(FitSample::Transitions(n)),
            FitSampleText::Rule(r) if r == EPISODE_STEPS => Ok(FitSample::EpisodeSteps),
            FitSampleText::Rule(r) => Err(format!(
                "unknown fit_sample {r:?}: a number of transitions or \"{EPISODE_STEPS}\""
            )),
        }
    }
}

impl From<FitSample> for FitSampleText {
    fn from(f: FitSample) -> Self {
        match f {
            FitSample::Transitions(n) => FitSampleText::Transitions(n),
            FitSample::EpisodeSteps => FitSampleText::Rule(EPISODE_STEPS.into()),
        }
    }
}

/// The reward the learner stores (the episode's recorded reward is always the environment's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StoredReward {
    /// The environment's reward.
    Env,
    /// The authors' CartPole code: -1 on the step where the pole falls, +2 on reaching the step
    /// limit, the environment's reward otherwise. CartPole only (`validate` refuses it elsewhere).
    Paper,
}

/// The `[dqn]` table: network, optimiser, replay and update rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DqnConfig {
    /// `[output channels, kernel side]` of each convolution over an image observation (each
    /// followed by ReLU and a 2×2 max-pool); empty (the default): an MLP on the observation.
    #[serde(default)]
    pub conv_layers: Vec<[usize; 2]>,
    /// Hidden layer widths of the dense part of the Q-network (ReLU between layers).
    pub hidden: Vec<usize>,
    /// The optimiser's learning rate (at the start, with a decay).
    pub learning_rate: f64,
    /// The learning rate falls linearly from `learning_rate` to this over
    /// `learning_rate_decay_updates` updates, then stays; equal to `learning_rate`: constant.
    pub learning_rate_end: f64,
    /// Updates over which the learning rate goes to `learning_rate_end` (0: constant).
    pub learning_rate_decay_updates: u64,
    /// The discount factor γ.
    pub gamma: f64,
    /// The TD loss.
    pub loss: Loss,
    /// The optimiser.
    pub optimizer: OptimizerKind,
    /// The optimiser's ε (Adam: added to √v̂ after bias correction as burn does; Nadam: as
    /// Keras does).
    pub optimizer_epsilon: f64,
    /// Transitions the replay memory holds at most (the oldest go first).
    pub replay_capacity: usize,
    /// Transitions per minibatch.
    pub batch_size: usize,
    /// Transitions the replay must hold before the first update.
    pub learning_starts: usize,
    /// Train after every this many transitions; 0 = once at the end of each episode.
    pub train_every_steps: u64,
    /// Minibatch updates per training event.
    pub updates_per_train: u32,
    /// Update the target network after this many updates; 0 = at every episode end.
    pub target_update_every_updates: u64,
    /// Each target update sets `target ← τ·online + (1-τ)·target`: 1 copies (a hard update),
    /// small values average (Polyak, as in Lillicrap et al. 2016).
    pub target_tau: f64,
    /// Double DQN targets (online argmax, target value).
    pub double_dqn: bool,
    /// Clip gradients to this L2 norm before the optimiser's step; 0 = no clipping.
    pub grad_clip_norm: f64,
    /// Whether `grad_clip_norm` bounds each gradient or all of them together (default:
    /// `per-tensor`).
    #[serde(default)]
    pub grad_clip: GradClip,
    /// How the initial weights are drawn (default: `glorot-uniform`).
    #[serde(default)]
    pub init: Init,
    /// Which reward the replay stores: the environment's, or the authors' CartPole rewrite.
    pub stored_reward: StoredReward,
    /// How a training event makes its steps (default: `independent-minibatches`).
    #[serde(default)]
    pub update: UpdateRule,
    /// `keras-fit`: the transitions sampled, without replacement, for each training event
    /// (their steps: ⌈fit_sample / batch_size⌉): a number, or `"episode-steps"`. Unused by the
    /// other rule.
    #[serde(default)]
    pub fit_sample: FitSample,
}

impl DqnConfig {
    /// Whether a run's network may change while its transitions count goes from `before` to
    /// `after` in one batch (`episode_ended`: the batch ends an episode): the learner trains
    /// after every `train_every_steps`-th transition once the replay holds `learning_starts`,
    /// or at an episode's end. A sync actor waits for the weights of a mid-episode batch only
    /// when this holds, and the learner publishes them only then: both ask this one function.
    pub fn may_train(&self, before: u64, after: u64, episode_ended: bool) -> bool {
        let holds = |t: u64| t.min(self.replay_capacity as u64) >= self.learning_starts as u64;
        match self.train_every_steps {
            0 => episode_ended && holds(after),
            every => {
                let last = after / every * every;
                last > before && holds(last)
            }
        }
    }

    /// The field at fault and why.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let keras = self.update == UpdateRule::KerasFit;
        let fixed = match self.fit_sample {
            FitSample::Transitions(n) => Some(n),
            FitSample::EpisodeSteps => None,
        };
        let rules: [(bool, &'static str, String); 20] = [
            (
                !self.hidden.is_empty() && self.hidden.iter().all(|&h| h > 0),
                "dqn.hidden",
                "must list positive layer widths".into(),
            ),
            (
                self.learning_rate > 0.0 && self.learning_rate.is_finite(),
                "dqn.learning_rate",
                "must be positive".into(),
            ),
            (
                (0.0..=1.0).contains(&self.gamma),
                "dqn.gamma",
                "must lie in [0, 1]".into(),
            ),
            (
                self.optimizer_epsilon > 0.0,
                "dqn.optimizer_epsilon",
                "must be positive".into(),
            ),
            (
                self.batch_size > 0,
                "dqn.batch_size",
                "must be at least 1".into(),
            ),
            (
                self.replay_capacity >= self.batch_size,
                "dqn.replay_capacity",
                "must hold at least one batch".into(),
            ),
            (
                self.learning_starts >= self.batch_size
                    || self.fit_sample == FitSample::EpisodeSteps,
                "dqn.learning_starts",
                "must be at least dqn.batch_size (only fit_sample = \"episode-steps\" fits on \
                 whatever the replay holds)"
                    .into(),
            ),
            (
                self.learning_starts >= 1,
                "dqn.learning_starts",
                "must be at least 1".into(),
            ),
            (
                self.learning_starts <= self.replay_capacity,
                "dqn.learning_starts",
                "must be at most dqn.replay_capacity (a replay never holds more)".into(),
            ),
            (
                self.replay_capacity <= MAX_REPLAY_CAPACITY,
                "dqn.replay_capacity",
                format!("must be at most {MAX_REPLAY_CAPACITY} transitions"),
            ),
            (
                self.batch_size <= MAX_BATCH_SIZE,
                "dqn.batch_size",
                format!("must be at most {MAX_BATCH_SIZE}"),
            ),
            (
                self.updates_per_train > 0,
                "dqn.updates_per_train",
                "must be at least 1".into(),
            ),
            (
                self.learning_rate_end > 0.0 && self.learning_rate_end <= self.learning_rate,
                "dqn.learning_rate_end",
                "must lie in (0, dqn.learning_rate]".into(),
            ),
            (
                self.learning_rate_decay_updates > 0,
                "dqn.learning_rate_decay_updates",
                "must be at least 1".into(),
            ),
            (
                self.target_tau > 0.0 && self.target_tau <= 1.0,
                "dqn.target_tau",
                "must lie in (0, 1]".into(),
            ),
            (
                self.grad_clip_norm >= 0.0,
                "dqn.grad_clip_norm",
                "must be 0 (off) or positive".into(),
            ),
            (
                !keras || fixed != Some(0),
                "dqn.fit_sample",
                "update = \"keras-fit\" samples this many transitions per training event: \
                 must be at least 1 (or \"episode-steps\")"
                    .into(),
            ),
            (
                !keras || fixed.is_none_or(|n| n <= self.replay_capacity),
                "dqn.fit_sample",
                format!(
                    "{} distinct transitions cannot come from a replay of dqn.replay_capacity = {}",
                    fixed.unwrap_or(0),
                    self.replay_capacity
                ),
            ),
            (
                !keras || fixed.is_none_or(|n| n <= self.learning_starts),
                "dqn.learning_starts",
                format!(
                    "update = \"keras-fit\" samples dqn.fit_sample = {} distinct transitions: \
                     training must wait for at least that many",
                    fixed.unwrap_or(0)
                ),
            ),
            (
                self.fit_sample != FitSample::EpisodeSteps || self.train_every_steps == 0,
                "dqn.fit_sample",
                "\"episode-steps\" sizes the fit at each episode's end: it needs \
                 dqn.train_every_steps = 0"
                    .into(),
            ),
        ];
        for (ok, field, message) in rules {
            if !ok {
                return Err((field, message));
            }
        }
        if self.update == UpdateRule::KerasFit && self.updates_per_train != 1 {
            return Err((
                "dqn.updates_per_train",
                format!(
                    "update = \"keras-fit\" makes one pass over its sample per training event \
                     (⌈dqn.fit_sample / dqn.batch_size⌉ steps): set 1, not {}",
                    self.updates_per_train
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(train_every_steps: u64, learning_starts: usize, replay_capacity: usize) -> DqnConfig {
        DqnConfig {
            conv_layers: Vec::new(),
            hidden: vec![8],
            learning_rate: 1e-3,
            learning_rate_end: 1e-3,
            learning_rate_decay_updates: 1,
            gamma: 0.99,
            loss: Loss::Huber,
            optimizer: OptimizerKind::Adam,
            optimizer_epsilon: 1e-8,
            replay_capacity,
            batch_size: 4,
            learning_starts,
            train_every_steps,
            updates_per_train: 1,
            target_update_every_updates: 1,
            target_tau: 1.0,
            double_dqn: false,
            grad_clip_norm: 0.0,
            grad_clip: GradClip::PerTensor,
            init: Init::GlorotUniform,
            stored_reward: StoredReward::Env,
            update: UpdateRule::IndependentMinibatches,
            fit_sample: FitSample::Transitions(0),
        }
    }

    #[test]
    fn a_batch_may_train_when_it_passes_a_training_step_of_a_full_enough_replay() {
        let c = config(256, 1000, 100_000);
        // One transition a batch: the 1024th is the first training step (4 × 256 ≥ 1000).
        assert!(!c.may_train(767, 768, false), "768 < learning_starts");
        assert!(!c.may_train(1000, 1001, false));
        assert!(c.may_train(1023, 1024, false));
        assert!(!c.may_train(1024, 1025, false));
        assert!(c.may_train(1279, 1280, false));
        // A batch of many that passes a multiple, or ends on one.
        assert!(c.may_train(1200, 1300, false));
        assert!(!c.may_train(1281, 1535, true), "no multiple of 256 inside");
        // A replay that can never hold learning_starts never trains (the check refuses such a
        // config, but the rule says so itself).
        assert!(!config(256, 1000, 500).may_train(1023, 1024, false));
        // Training at episode ends only: a mid-episode batch never trains.
        let at_ends = config(0, 100, 1000);
        assert!(!at_ends.may_train(200, 201, false));
        assert!(at_ends.may_train(200, 201, true));
        assert!(!at_ends.may_train(10, 50, true), "50 < learning_starts");
        // Every step: every batch past learning_starts.
        let every = config(1, 10, 1000);
        assert!(!every.may_train(8, 9, false));
        assert!(every.may_train(9, 10, false));
    }
}
