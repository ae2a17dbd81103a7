//! The `[checkpoint]` and `[supervise]` tables of an experiment file: how often the learner and
//! the advisor save each run, and how the launcher restarts a process that died.

use serde::{Deserialize, Serialize};

/// The `[checkpoint]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    /// A run is saved at every episode boundary that is a multiple of this (warm-up episodes
    /// included), and once more when its last episode is in. Both the learner and the advisor
    /// save at the same boundaries, so a run rolls back to one they share.
    pub every_episodes: u64,
    /// Checkpoints kept per run and process (older ones are deleted); a corrupt newest one falls
    /// back to the one before it.
    pub keep: usize,
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        CheckpointConfig {
            // Ours: at most 25 episodes replayed after a death; cost measured by
            // `bpa bench checkpoint` (docs/ARCHITECTURE.md, Persistence).
            every_episodes: 25,
            // Ours: the newest and one to fall back to.
            keep: 2,
        }
    }
}

/// The `[results]` table: what the launcher writes besides the CSV files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResultsConfig {
    /// TensorBoard event files of every run under `tensorboard/<run>/`, written as episodes
    /// end (`tensorboard --logdir results/`).
    pub tensorboard: bool,
}

impl Default for ResultsConfig {
    fn default() -> Self {
        // Ours: on; its cost on the CartPole paper grid is in benches/RESULTS.md.
        ResultsConfig { tensorboard: true }
    }
}

/// The `[supervise]` table: restarts after a crash.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuperviseConfig {
    /// How many times `bpa run` restarts the experiment's processes after one died (0: a death
    /// ends the experiment, as before).
    pub max_restarts: u32,
    /// Wait before the first restart, ms; it doubles with each further restart.
    pub backoff_ms: u64,
}

impl Default for SuperviseConfig {
    fn default() -> Self {
        SuperviseConfig {
            // Ours: a crash loop stops after three tries.
            max_restarts: 3,
            backoff_ms: 1000,
        }
    }
}

impl CheckpointConfig {
    /// The field at fault and why.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if self.every_episodes == 0 {
            return Err(("checkpoint.every_episodes", "must be at least 1".into()));
        }
        if self.keep == 0 {
            return Err(("checkpoint.keep", "must be at least 1".into()));
        }
        Ok(())
    }

    /// Whether a run saves itself when `episodes` of it are in (`total`: all of the run's).
    pub fn due(&self, episodes: u64, total: u64) -> bool {
        episodes > 0 && (episodes.is_multiple_of(self.every_episodes) || episodes == total)
    }
}

impl SuperviseConfig {
    /// Checks the values; the error names the field.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        if self.backoff_ms > 600_000 {
            return Err(("supervise.backoff_ms", "must be at most 600000 ms".into()));
        }
        Ok(())
    }

    /// The wait before restart number `n` (1, 2, …).
    pub fn backoff(&self, n: u32) -> std::time::Duration {
        let factor = 1u64 << n.saturating_sub(1).min(10);
        std::time::Duration::from_millis(self.backoff_ms.saturating_mul(factor))
    }
}
