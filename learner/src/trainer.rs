//! When one run trains: the schedule of docs/METHOD.md §1 applied transition by transition, so that
//! the replay holds exactly the transitions before each update whatever the batching on the wire.

use serde::{Deserialize, Serialize};

use bpa_protocol::messages::{
    BatchShapeError, FLAG_EPISODE_END, FLAG_TERMINATED, TransitionBatch, f32s_of, u32s_in,
};
use bpa_protocol::persist_config::CheckpointConfig;
use bpa_protocol::plan::DqnConfig;
use bpa_protocol::rng::{Rng, SeedStream, derive_seed};

use crate::dqn::{Dqn, DqnError, DqnState};
use crate::replay::{Obs, Replay, ReplayMismatch};
use bpa_qnet::NetShape;

/// One run's training schedule: replay, DQN, and what it took in from each actor.
pub struct RunTrainer {
    config: DqnConfig,
    actions: usize,
    dqn: Dqn,
    replay: Replay,
    image_obs: bool,
    rng: Rng,
    transitions: u64,
    episodes: u64,
    /// Per actor of the run: what was taken in from it.
    actors: Vec<ActorCount>,
    /// Per actor: environment steps of its episode under way (the transitions' spans since its
    /// last episode end; `fit_sample = "episode-steps"` reads it). Checkpoints fall at episode
    /// ends, where a one-actor run's count is 0, so it is not saved.
    episode_steps: Vec<u64>,
    last_loss: f32,
    /// When to save: the interval, and the run's episodes in all.
    saving: Option<(CheckpointConfig, u64)>,
    /// Checkpoints taken since the caller last asked: (episodes of the run, payload).
    saved: Vec<(u64, Vec<u8>)>,
}

/// What the learner has taken in from one actor of a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActorCount {
    /// Transitions taken in from the actor.
    pub transitions: u64,
    /// Episodes taken in from the actor.
    pub episodes: u64,
}

/// A run's trainer as a checkpoint holds it. `actors` comes first, so
/// [`actors_in_checkpoint`] reads it without decoding the rest.
#[derive(Serialize)]
struct CheckpointOut<'a> {
    actors: &'a [ActorCount],
    episodes: u64,
    transitions: u64,
    obs_dim: usize,
    actions: usize,
    image_obs: bool,
    rng: &'a Rng,
    last_loss: f32,
    dqn: DqnState,
    replay: &'a Replay,
}

/// [`CheckpointOut`] read back (the same fields in the same order).
#[derive(Deserialize)]
struct CheckpointIn {
    actors: Vec<ActorCount>,
    episodes: u64,
    transitions: u64,
    obs_dim: usize,
    actions: usize,
    image_obs: bool,
    rng: Rng,
    last_loss: f32,
    dqn: DqnState,
    replay: Replay,
}

/// The per-actor counts of a learner checkpoint's payload, without decoding the rest.
pub fn actors_in_checkpoint(payload: &[u8]) -> Result<Vec<ActorCount>, TrainerError> {
    postcard::take_from_bytes::<Vec<ActorCount>>(payload)
        .map(|(a, _)| a)
        .map_err(TrainerError::NotCheckpoint)
}

/// Why a run's trainer could not be built, saved, taken up again, or take a batch in.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    /// The DQN failed (a shape, a tensor, a saved network or optimiser).
    #[error(transparent)]
    Dqn(#[from] DqnError),
    /// A batch that does not fit this run.
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// Bytes that are not a learner checkpoint.
    #[error("not a learner checkpoint: {0}")]
    NotCheckpoint(postcard::Error),
    /// A checkpoint of a network of other sizes.
    #[error(
        "saved for {} observation values and {} actions, this run has {} and {}",
        saved.0, saved.1, run.0, run.1
    )]
    OtherShape {
        /// The checkpoint's (observation values, actions).
        saved: (usize, usize),
        /// This run's.
        run: (usize, usize),
    },
    /// A checkpoint whose replay does not fit this run.
    #[error("its replay: {0}")]
    Replay(#[from] ReplayMismatch),
    /// postcard could not write the checkpoint.
    #[error("encoding a checkpoint: {0}")]
    Encode(postcard::Error),
}

/// A transition batch that does not fit the run it was sent to.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// Observations of another size than the run's network takes.
    #[error("obs_dim {got} but this run's network takes {want}")]
    ObsDim {
        /// The batch's.
        got: u32,
        /// The run's.
        want: usize,
    },
    /// A blob whose length is not whole f32 values.
    #[error("{0} blob")]
    Blob(&'static str),
    /// Blobs of other lengths than the batch claims.
    #[error(transparent)]
    Shape(#[from] BatchShapeError),
    /// An action the run does not have.
    #[error("action {action} but this run has {actions} actions")]
    Action {
        /// The batch's action.
        action: u8,
        /// The run's actions.
        actions: usize,
    },
    /// An actor the run does not have.
    #[error("actor {actor} but the run has {actors}")]
    Actor {
        /// The batch's actor.
        actor: u32,
        /// The run's actors.
        actors: usize,
    },
}

/// What one batch did.
#[derive(Debug, Default, PartialEq)]
pub struct Consumed {
    /// Transitions taken in.
    pub transitions: usize,
    /// Episodes that ended among them.
    pub episodes_ended: u64,
    /// Gradient updates they triggered.
    pub updates: u64,
}

impl RunTrainer {
    /// `image_obs`: observations arrive (and are kept) as one byte per value.
    /// `actors`: the run's actors (`actors.per_run`).
    pub fn new(
        shape: &NetShape,
        config: &DqnConfig,
        run_seed: u64,
        image_obs: bool,
        actors: usize,
    ) -> Result<Self, TrainerError> {
        Ok(RunTrainer {
            config: config.clone(),
            actions: shape.actions,
            dqn: Dqn::new(shape, config, derive_seed(run_seed, SeedStream::Init, 0))?,
            replay: Replay::with_frames(shape.obs_dim, config.replay_capacity, image_obs),
            rng: Rng::new(derive_seed(run_seed, SeedStream::Replay, 0)),
            image_obs,
            transitions: 0,
            episodes: 0,
            actors: vec![ActorCount::default(); actors.max(1)],
            episode_steps: vec![0; actors.max(1)],
            last_loss: f32::NAN,
            saving: None,
            saved: Vec::new(),
        })
    }

    /// Saves the run at the boundaries `config` names (`total`: the run's episodes in all).
    pub fn save_at(mut self, config: &CheckpointConfig, total: u64) -> Self {
        self.saving = Some((config.clone(), total));
        self
    }

    /// The trainer exactly as it was when it wrote `payload` (a learner checkpoint), for the
    /// same shape and configuration; an error says what does not fit.
    pub fn restore(
        shape: &NetShape,
        config: &DqnConfig,
        image_obs: bool,
        payload: &[u8],
    ) -> Result<Self, TrainerError> {
        let c: CheckpointIn = postcard::from_bytes(payload).map_err(TrainerError::NotCheckpoint)?;
        if (c.obs_dim, c.actions, c.image_obs) != (shape.obs_dim, shape.actions, image_obs) {
            return Err(TrainerError::OtherShape {
                saved: (c.obs_dim, c.actions),
                run: (shape.obs_dim, shape.actions),
            });
        }
        c.replay
            .fits(shape.obs_dim, config.replay_capacity, image_obs)?;
        Ok(RunTrainer {
            config: config.clone(),
            actions: shape.actions,
            dqn: Dqn::restore(shape, config, c.dqn)?,
            replay: c.replay,
            image_obs,
            rng: c.rng,
            transitions: c.transitions,
            episodes: c.episodes,
            episode_steps: vec![0; c.actors.len()],
            actors: c.actors,
            last_loss: c.last_loss,
            saving: None,
            saved: Vec::new(),
        })
    }

    /// The whole trainer as a checkpoint payload.
    pub fn checkpoint(&self) -> Result<Vec<u8>, TrainerError> {
        postcard::to_allocvec(&CheckpointOut {
            actors: &self.actors,
            episodes: self.episodes,
            transitions: self.transitions,
            obs_dim: self.replay.obs_dim(),
            actions: self.actions,
            image_obs: self.image_obs,
            rng: &self.rng,
            last_loss: self.last_loss,
            dqn: self.dqn.state()?,
            replay: &self.replay,
        })
        .map_err(TrainerError::Encode)
    }

    /// Checkpoints taken by [`RunTrainer::consume`] since the last call.
    pub fn take_saved(&mut self) -> Vec<(u64, Vec<u8>)> {
        std::mem::take(&mut self.saved)
    }

    /// What was taken in from each actor of the run.
    pub fn actors(&self) -> &[ActorCount] {
        &self.actors
    }

    /// The run's DQN.
    pub fn dqn(&self) -> &Dqn {
        &self.dqn
    }

    /// Episodes taken in.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Transitions in the replay.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// The loss of the last update.
    pub fn last_loss(&self) -> f32 {
        self.last_loss
    }

    fn train(&mut self, episode_steps: u64) -> Result<u64, DqnError> {
        if self.replay.len() < self.config.learning_starts {
            return Ok(0);
        }
        let (loss, steps) = self.dqn.train(&self.replay, &mut self.rng, episode_steps)?;
        self.last_loss = loss;
        Ok(steps)
    }

    /// Adds a batch (whose shapes the caller checked) to the replay, training on the way.
    pub fn consume(&mut self, batch: &TransitionBatch) -> Result<Consumed, TrainerError> {
        let d = self.replay.obs_dim();
        if batch.obs_dim as usize != d {
            return Err(BatchError::ObsDim {
                got: batch.obs_dim,
                want: d,
            }
            .into());
        }
        let rewards = f32s_of(&batch.rewards).ok_or(BatchError::Blob("rewards"))?;
        let (states, next_states) = if self.image_obs {
            (Vec::new(), Vec::new())
        } else {
            (
                f32s_of(&batch.states).ok_or(BatchError::Blob("states"))?,
                f32s_of(&batch.next_states).ok_or(BatchError::Blob("next_states"))?,
            )
        };
        batch
            .check_shapes(if self.image_obs { 1 } else { 4 })
            .map_err(BatchError::from)?;
        if let Some(a) = batch
            .actions
            .iter()
            .find(|&&a| usize::from(a) >= self.actions)
        {
            return Err(BatchError::Action {
                action: *a,
                actions: self.actions,
            }
            .into());
        }
        let Some(actor) = usize::try_from(batch.actor)
            .ok()
            .filter(|&a| a < self.actors.len())
        else {
            return Err(BatchError::Actor {
                actor: batch.actor,
                actors: self.actors.len(),
            }
            .into());
        };
        let spans: Vec<u32> = u32s_in(&batch.spans).collect();
        let mut done = Consumed::default();
        for i in 0..batch.len() {
            let flags = batch.flags[i];
            let (s, s2) = if self.image_obs {
                (
                    Obs::Bytes(&batch.states[i * d..(i + 1) * d]),
                    Obs::Bytes(&batch.next_states[i * d..(i + 1) * d]),
                )
            } else {
                (
                    Obs::F32(&states[i * d..(i + 1) * d]),
                    Obs::F32(&next_states[i * d..(i + 1) * d]),
                )
            };
            self.replay.push_obs(
                s,
                batch.actions[i],
                rewards[i],
                s2,
                flags & FLAG_TERMINATED != 0,
            );
            self.transitions += 1;
            self.actors[actor].transitions += 1;
            self.episode_steps[actor] += u64::from(spans[i]);
            done.transitions += 1;
            let every = self.config.train_every_steps;
            if every > 0 && self.transitions.is_multiple_of(every) {
                done.updates += self.train(0)?;
            }
            if flags & FLAG_EPISODE_END != 0 {
                self.episodes += 1;
                done.episodes_ended += 1;
                let episode_steps = std::mem::take(&mut self.episode_steps[actor]);
                if every == 0 {
                    done.updates += self.train(episode_steps)?;
                }
                if self.config.target_update_every_updates == 0 {
                    self.dqn.sync_target();
                }
                self.actors[actor].episodes += 1;
                if let Some((saving, total)) = &self.saving
                    && saving.due(self.episodes, *total)
                {
                    let payload = self.checkpoint()?;
                    self.saved.push((self.episodes, payload));
                }
            }
        }
        Ok(done)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bpa_protocol::messages::f32_blob;

    fn config(train_every_steps: u64) -> DqnConfig {
        DqnConfig {
            train_every_steps,
            updates_per_train: 2,
            target_update_every_updates: 0,
            ..crate::dqn::plain_config(vec![8], 4, 100)
        }
    }

    fn batch(n: usize, end_at: Option<usize>, action: u8) -> TransitionBatch {
        let mut flags = vec![0u8; n];
        if let Some(e) = end_at {
            flags[e] = FLAG_EPISODE_END;
        }
        TransitionBatch {
            run: 0,
            actor: 0,
            obs_dim: 4,
            states: f32_blob(&vec![0.1; n * 4]),
            actions: vec![action; n].into(),
            rewards: f32_blob(&vec![1.0; n]),
            next_states: f32_blob(&vec![0.2; n * 4]),
            flags: flags.into(),
            spans: bpa_protocol::messages::u32_blob(&vec![1; n]),
            episodes_done: 0,
            lease: 0,
        }
    }

    #[test]
    fn episode_steps_fit_as_many_rows_as_the_episode_had_environment_steps() {
        use bpa_protocol::plan::{FitSample, UpdateRule};
        let shape = NetShape::mlp(4, vec![8], 2);
        let config = DqnConfig {
            update: UpdateRule::KerasFit,
            fit_sample: FitSample::EpisodeSteps,
            updates_per_train: 1,
            learning_starts: 1,
            batch_size: 4,
            ..config(0)
        };
        let mut t = RunTrainer::new(&shape, &config, 1, false, 1).unwrap();
        // 3 decisions that span 40 steps: the fit takes min(40, replay 3) = 3 rows, one slice.
        let mut b = batch(3, Some(2), 1);
        b.spans = bpa_protocol::messages::u32_blob(&[30, 1, 9]);
        assert_eq!(t.consume(&b).unwrap().updates, 1);
        // 6 more decisions over 2 batches, spanning 10 steps: 10 of the 9 held → 9 rows, 3 slices.
        let mut b = batch(4, None, 0);
        b.spans = bpa_protocol::messages::u32_blob(&[2, 2, 2, 1]);
        assert_eq!(t.consume(&b).unwrap().updates, 0);
        let mut b = batch(2, Some(1), 0);
        b.spans = bpa_protocol::messages::u32_blob(&[2, 1]);
        assert_eq!(t.consume(&b).unwrap().updates, 3);
        // 2 decisions of 1 step each: 2 of the 11 held, one slice.
        let mut b = batch(2, Some(1), 1);
        b.spans = bpa_protocol::messages::u32_blob(&[1, 1]);
        assert_eq!(t.consume(&b).unwrap().updates, 1);
        // The spans must fit the batch.
        let mut b = batch(2, Some(1), 1);
        b.spans = bpa_protocol::messages::u32_blob(&[1]);
        assert!(t.consume(&b).unwrap_err().to_string().contains("spans"));
    }

    #[test]
    fn episode_schedule_trains_once_per_episode_end_after_learning_starts() {
        let shape = NetShape::mlp(4, vec![8], 2);
        let mut t = RunTrainer::new(&shape, &config(0), 1, false, 1).unwrap();
        // 3 transitions ending an episode: below learning_starts, no update.
        assert_eq!(
            t.consume(&batch(3, Some(2), 1)).unwrap(),
            Consumed {
                transitions: 3,
                episodes_ended: 1,
                updates: 0
            }
        );
        assert_eq!(t.consume(&batch(5, None, 0)).unwrap().updates, 0);
        assert_eq!(
            t.consume(&batch(2, Some(1), 0)).unwrap(),
            Consumed {
                transitions: 2,
                episodes_ended: 1,
                updates: 2
            }
        );
        assert_eq!(t.episodes(), 2);
    }

    #[test]
    fn step_schedule_trains_every_n_transitions_whatever_the_batching() {
        let shape = NetShape::mlp(4, vec![8], 2);
        let mut one = RunTrainer::new(&shape, &config(3), 1, false, 1).unwrap();
        let mut many = RunTrainer::new(&shape, &config(3), 1, false, 1).unwrap();
        let updates_one = one.consume(&batch(12, None, 1)).unwrap().updates;
        let updates_many: u64 = (0..4)
            .map(|_| many.consume(&batch(3, None, 1)).unwrap().updates)
            .sum();
        // Transitions 6, 9, 12 train (replay holds >= 4 from the 4th on): 3 events × 2 updates.
        assert_eq!((updates_one, updates_many), (6, 6));
        let probe = [0.1f32, 0.2, -0.1, 0.0];
        let q = one.dqn().q_values(&probe, 4).unwrap();
        assert_eq!(q, many.dqn().q_values(&probe, 4).unwrap());
        let fresh = RunTrainer::new(&shape, &config(3), 1, false, 1).unwrap();
        assert_ne!(
            q,
            fresh.dqn().q_values(&probe, 4).unwrap(),
            "the updates changed the network"
        );
    }

    #[test]
    fn out_of_range_actions_and_wrong_shapes_are_refused() {
        let shape = NetShape::mlp(4, vec![8], 2);
        let mut t = RunTrainer::new(&shape, &config(1), 1, false, 1).unwrap();
        assert!(t.consume(&batch(2, None, 5)).is_err());
        let mut b = batch(2, None, 0);
        b.obs_dim = 3;
        assert!(t.consume(&b).is_err());
        assert_eq!(t.replay_len(), 0);
    }

    fn varied(n: usize, k: usize, end: bool) -> TransitionBatch {
        let mut b = batch(n, end.then_some(n - 1), (k % 2) as u8);
        let states: Vec<f32> = (0..n * 4).map(|j| ((j + k) % 7) as f32 / 7.0).collect();
        b.states = f32_blob(&states);
        b
    }

    #[test]
    fn a_restored_trainer_goes_on_exactly_as_the_one_that_saved_it() {
        let shape = NetShape::mlp(4, vec![8], 2);
        for optimizer in [
            bpa_protocol::plan::OptimizerKind::Adam,
            bpa_protocol::plan::OptimizerKind::Nadam,
        ] {
            let config = DqnConfig {
                optimizer,
                target_update_every_updates: 3,
                ..config(1)
            };
            let saving = CheckpointConfig {
                every_episodes: 2,
                keep: 2,
            };
            let mut t = RunTrainer::new(&shape, &config, 5, false, 1)
                .unwrap()
                .save_at(&saving, 100);
            for k in 0..4 {
                t.consume(&varied(6, k, k % 2 == 1)).unwrap();
            }
            let saved = t.take_saved();
            assert_eq!(
                saved.iter().map(|s| s.0).collect::<Vec<_>>(),
                vec![2],
                "at episode 2 (4 is not reached: 2 episodes ended)"
            );
            let mut back =
                RunTrainer::restore(&shape, &config, false, &t.checkpoint().unwrap()).unwrap();
            assert_eq!(
                actors_in_checkpoint(&t.checkpoint().unwrap()).unwrap(),
                t.actors()
            );
            for k in 4..9 {
                let b = varied(5, k, k % 2 == 0);
                assert_eq!(t.consume(&b).unwrap(), back.consume(&b).unwrap());
            }
            let probe = [0.3f32, -0.2, 0.1, 0.5];
            assert_eq!(
                t.dqn().q_values(&probe, 4).unwrap(),
                back.dqn().q_values(&probe, 4).unwrap(),
                "{optimizer:?}: same networks after the same updates"
            );
            // (Not byte for byte: burn writes Adam's per-parameter state in hash-map order.)
            assert_eq!(t.actors(), back.actors());
            let fresh = RunTrainer::new(&shape, &config, 5, false, 1).unwrap();
            assert_ne!(
                fresh.dqn().q_values(&probe, 4).unwrap(),
                back.dqn().q_values(&probe, 4).unwrap()
            );
            let other = NetShape::mlp(4, vec![9], 2);
            assert!(RunTrainer::restore(&other, &config, false, &saved[0].1).is_err());
            assert!(RunTrainer::restore(&shape, &config, false, &saved[0].1[..40]).is_err());
        }
    }
}
