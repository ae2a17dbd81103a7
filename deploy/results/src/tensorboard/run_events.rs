//! One run's TensorBoard scalars, as the launcher writes them (docs/ARCHITECTURE.md,
//! "TensorBoard event files"):
//!
//! - `tensorboard/<run>/`: per episode, at the episode's index, the `rollout/…` and `advice/…`
//!   tags of its stats; the advisor's `advice/…` counts at the last episode recorded when they
//!   came;
//! - `tensorboard/<run>/train/`: the learner's `train/…` tags, at its update count. They have a
//!   folder (a TensorBoard run) of their own because their steps are not episodes: a session
//!   START at an episode's index would purge them.
//!
//! A run taken up again (a resume, a roll-back) writes a START at the step it goes on from in
//! each folder: at its recorded episodes in the first, and in `train/` at the first update
//! count it reports, or at any count not above the last one written.

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};

use bpa_protocol::messages::{AdvisorMetrics, EpisodeStats, TrainMetrics};

use super::EventWriter;

/// Where the event files of `run` go: `<out>/tensorboard/<run>/`.
pub fn run_events_dir(out: &Path, run: &str) -> PathBuf {
    out.join("tensorboard").join(run)
}

/// Where the learner's scalars of `run` go: `<out>/tensorboard/<run>/train/`.
pub fn train_events_dir(out: &Path, run: &str) -> PathBuf {
    run_events_dir(out, run).join("train")
}

/// The tags, grouped as Stable-Baselines3 and CleanRL users know them.
pub mod tags {
    /// The episode's reward.
    pub const EP_REW: &str = "rollout/ep_rew";
    /// The average reward of the last 100 episodes (the paper's curve).
    pub const EP_REW_MEAN: &str = "rollout/ep_rew_mean";
    /// The episode's environment steps.
    pub const EP_LEN: &str = "rollout/ep_len";
    /// ε at the episode's end.
    pub const EXPLORATION_RATE: &str = "rollout/exploration_rate";
    /// Navigation: 1 when the episode reached the goal, else 0.
    pub const GOAL: &str = "rollout/goal_reached";
    /// Navigation: collisions in the episode.
    pub const COLLISIONS: &str = "rollout/collisions";
    /// Decisions on which advice was given.
    pub const INTERACTIONS: &str = "advice/interactions";
    /// Steps on which a PPR action was reused.
    pub const REUSES: &str = "advice/reuses";
    /// Interactions over decisions.
    pub const ADVISED_SHARE: &str = "advice/advised_share";
    /// The advisor: states of the run it answered.
    pub const ANSWERS: &str = "advice/answers";
    /// The advisor: clusters with an entry in the run's PPR table.
    pub const PPR_ENTRIES: &str = "advice/ppr_entries";
    /// The advisor: PPR entries whose reuse probability is above 0.
    pub const PPR_LIVE: &str = "advice/ppr_live";
    /// The learner: the last update's loss.
    pub const LOSS: &str = "train/loss";
    /// The learner: the mean largest Q-value of the last update's batch.
    pub const MEAN_MAX_Q: &str = "train/mean_max_q";
    /// The learner: its learning rate.
    pub const LEARNING_RATE: &str = "train/learning_rate";
}

/// The learner's folder of a run, opened at its first scalars.
struct TrainEvents {
    writer: EventWriter,
    /// The last update count written.
    last: Option<i64>,
}

/// One run's event files as the launcher records it.
pub struct RunEvents {
    train_dir: PathBuf,
    episodes: EventWriter,
    train: Option<TrainEvents>,
    /// Taken up again: the first learner scalars purge what older files hold from theirs on.
    resumed: bool,
    /// Navigation: goal and collisions per episode.
    navigation: bool,
    /// Episodes recorded, and those that were at the opening.
    recorded: u64,
    opened_at: u64,
    /// The step of the advisor's last scalars.
    advisor_at: Option<i64>,
}

/// The error of a write to `writer`'s file.
fn failed(writer: &EventWriter, what: &str, e: std::io::Error) -> anyhow::Error {
    anyhow!(
        "writing {what} to {} (the events before it are intact): {e}",
        writer.path().display()
    )
}

impl RunEvents {
    /// A new event file for `run`; `rows` episodes are recorded already (a resume or a
    /// roll-back): a session START at that step drops what older files hold from there on.
    /// `navigation`: the run's episodes have a goal and collisions.
    pub fn open(out: &Path, run: &str, rows: u64, navigation: bool) -> Result<RunEvents> {
        let dir = run_events_dir(out, run);
        let mut episodes = EventWriter::create(&dir).map_err(|e| {
            anyhow!(
                "creating a TensorBoard event file in {}: {e}",
                dir.display()
            )
        })?;
        if rows > 0 {
            episodes
                .restart_at(rows as i64)
                .map_err(|e| failed(&episodes, "a session start", e))?;
        }
        Ok(RunEvents {
            train_dir: train_events_dir(out, run),
            episodes,
            train: None,
            resumed: rows > 0,
            navigation,
            recorded: rows,
            opened_at: rows,
            advisor_at: None,
        })
    }

    /// Episode `index`'s scalars, written through.
    pub fn episode(&mut self, index: u64, s: &EpisodeStats, average: f64) -> Result<()> {
        let share = match s.decisions {
            0 => 0.0,
            d => s.interactions as f32 / d as f32,
        };
        let mut values = vec![
            (tags::EP_REW, s.reward as f32),
            (tags::EP_REW_MEAN, average as f32),
            (tags::EP_LEN, s.steps as f32),
            (tags::EXPLORATION_RATE, s.epsilon as f32),
            (tags::INTERACTIONS, s.interactions as f32),
            (tags::REUSES, s.reuses as f32),
            (tags::ADVISED_SHARE, share),
        ];
        if self.navigation {
            values.push((tags::GOAL, if s.succeeded { 1.0 } else { 0.0 }));
            values.push((tags::COLLISIONS, s.collisions as f32));
        }
        self.recorded = self.recorded.max(index + 1);
        self.episodes
            .scalars(index as i64, &values)
            .map_err(|e| failed(&self.episodes, &format!("episode {index}"), e))
    }

    /// The advisor's counts, at the last episode recorded (the first that came at that
    /// episode: they are sent every few hundred milliseconds, and an episode may take less).
    /// A run taken up again takes them from its first new episode on: until then they may
    /// still be the counts from before the advisor went back.
    pub fn advisor(&mut self, m: &AdvisorMetrics) -> Result<()> {
        let step = self.recorded.saturating_sub(1) as i64;
        if self.advisor_at.is_some_and(|at| at >= step)
            || (self.opened_at > 0 && self.recorded == self.opened_at)
        {
            return Ok(());
        }
        self.advisor_at = Some(step);
        let values = [
            (tags::ANSWERS, m.answers as f32),
            (tags::PPR_ENTRIES, m.ppr_entries as f32),
            (tags::PPR_LIVE, m.ppr_live as f32),
        ];
        self.episodes
            .scalars(step, &values)
            .map_err(|e| failed(&self.episodes, "the advisor's scalars", e))
    }

    /// The learner's scalars at its update count, in `train/`. A count not above the last one
    /// written (the learner went back to a checkpoint), or the first one of a run taken up
    /// again, starts a session there first.
    pub fn train(&mut self, m: &TrainMetrics) -> Result<()> {
        let step = i64::try_from(m.updates).unwrap_or(i64::MAX);
        if self.train.is_none() {
            let writer = EventWriter::create(&self.train_dir).map_err(|e| {
                anyhow!(
                    "creating a TensorBoard event file in {}: {e}",
                    self.train_dir.display()
                )
            })?;
            let last = (!self.resumed).then_some(-1);
            self.train = Some(TrainEvents { writer, last });
        }
        let Some(train) = &mut self.train else {
            return Ok(());
        };
        if train.last.is_none_or(|last| step <= last) {
            train
                .writer
                .restart_at(step)
                .map_err(|e| failed(&train.writer, "a session start", e))?;
        }
        train.last = Some(step);
        let values = [
            (tags::LOSS, m.loss),
            (tags::MEAN_MAX_Q, m.mean_max_q),
            (tags::LEARNING_RATE, m.learning_rate as f32),
        ];
        train
            .writer
            .scalars(step, &values)
            .map_err(|e| failed(&train.writer, &format!("update {step}'s scalars"), e))
    }
}
