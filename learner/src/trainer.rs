//! When one run trains: the schedule of DESIGN.md §1 applied transition by transition, so that
//! the replay holds exactly the transitions before each update whatever the batching on the wire.

use bpa_protocol::messages::{FLAG_EPISODE_END, FLAG_TERMINATED, TransitionBatch, f32s_of};
use bpa_protocol::plan::DqnConfig;
use bpa_protocol::rng::{Rng, derive_seed};

use crate::dqn::Dqn;
use crate::model::NetShape;
use crate::replay::Replay;

pub struct RunTrainer {
    config: DqnConfig,
    dqn: Dqn,
    replay: Replay,
    rng: Rng,
    transitions: u64,
    episodes: u64,
    last_loss: f32,
}

/// What one batch did.
#[derive(Debug, Default, PartialEq)]
pub struct Consumed {
    pub transitions: usize,
    pub episodes_ended: u64,
    pub updates: u64,
}

impl RunTrainer {
    pub fn new(shape: &NetShape, config: &DqnConfig, run_seed: u64) -> Self {
        RunTrainer {
            config: config.clone(),
            dqn: Dqn::new(shape, config, derive_seed(run_seed, "init", 0)),
            replay: Replay::new(shape.obs_dim, config.replay_capacity),
            rng: Rng::new(derive_seed(run_seed, "replay", 0)),
            transitions: 0,
            episodes: 0,
            last_loss: f32::NAN,
        }
    }

    pub fn dqn(&self) -> &Dqn {
        &self.dqn
    }

    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    pub fn last_loss(&self) -> f32 {
        self.last_loss
    }

    fn train(&mut self) -> u64 {
        if self.replay.len() < self.config.learning_starts {
            return 0;
        }
        for _ in 0..self.config.updates_per_train {
            self.last_loss = self.dqn.update(&self.replay, &mut self.rng);
        }
        u64::from(self.config.updates_per_train)
    }

    /// Adds a batch (whose shapes the caller checked) to the replay, training on the way.
    pub fn consume(&mut self, batch: &TransitionBatch) -> Result<Consumed, String> {
        let d = self.replay.obs_dim();
        if batch.obs_dim as usize != d {
            return Err(format!(
                "obs_dim {} but this run's network takes {d}",
                batch.obs_dim
            ));
        }
        let states = f32s_of(&batch.states).ok_or("states blob")?;
        let next_states = f32s_of(&batch.next_states).ok_or("next_states blob")?;
        let rewards = f32s_of(&batch.rewards).ok_or("rewards blob")?;
        let mut done = Consumed::default();
        for i in 0..batch.len() {
            let flags = batch.flags[i];
            self.replay.push(
                &states[i * d..(i + 1) * d],
                batch.actions[i],
                rewards[i],
                &next_states[i * d..(i + 1) * d],
                flags & FLAG_TERMINATED != 0,
            );
            self.transitions += 1;
            done.transitions += 1;
            let every = self.config.train_every_steps;
            if every > 0 && self.transitions % every == 0 {
                done.updates += self.train();
            }
            if flags & FLAG_EPISODE_END != 0 {
                self.episodes += 1;
                done.episodes_ended += 1;
                if every == 0 {
                    done.updates += self.train();
                }
                if self.config.target_update_every_updates == 0 {
                    self.dqn.sync_target();
                }
            }
        }
        Ok(done)
    }
}
