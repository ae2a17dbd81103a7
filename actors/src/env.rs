//! What an actor needs of an environment.

use bpa_protocol::plan::{EnvConfig, EnvKind};
use bpa_protocol::rng::Rng;

use crate::cartpole::CartPole;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub reward: f64,
    /// A terminal state: no bootstrapping from the next state.
    pub terminated: bool,
    /// The step limit ended the episode.
    pub truncated: bool,
}

pub trait Environment: Send {
    fn obs_dim(&self) -> usize;
    fn num_actions(&self) -> usize;
    /// Starts an episode, drawing the initial state from `rng`.
    fn reset(&mut self, rng: &mut Rng);
    /// Writes the observation into `out` (`obs_dim` values).
    fn observe(&self, out: &mut [f32]);
    fn step(&mut self, action: usize) -> StepOutcome;
    /// Whether the episode has used its step limit.
    fn reached_limit(&self) -> bool;
}

/// Builds the environment an experiment names.
pub fn make_env(config: &EnvConfig) -> Box<dyn Environment> {
    match config.kind {
        EnvKind::Cartpole => Box::new(CartPole::new(config.angle_threshold_deg, config.max_steps)),
    }
}
