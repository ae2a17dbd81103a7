//! What an actor needs of an environment.

use bpa_protocol::plan::{EnvConfig, EnvKind, NavObservationConfig};
use bpa_protocol::rng::Rng;

use crate::cartpole::CartPole;
use crate::decide::{NearObstacle, clearance};
use crate::navigation::{Layout, LayoutError, NavObservation, Navigation};

/// What one `step` did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The reward (summed over the steps of a decision).
    pub reward: f64,
    /// A terminal state: no bootstrapping from the next state.
    pub terminated: bool,
    /// The step limit ended the episode.
    pub truncated: bool,
    /// Environment steps the call took: 1, or more where the environment drives by itself
    /// until the agent's next decision (`env.decide = "near-obstacle"`; `reward` is their sum).
    pub steps: u32,
}

/// An environment the actors step: CartPole, navigation, or navigation deciding near obstacles.
pub trait Environment: Send {
    /// Values in one observation.
    fn obs_dim(&self) -> usize;
    /// Actions the agent chooses among.
    fn num_actions(&self) -> usize;
    /// Starts an episode, drawing the initial state from `rng`.
    fn reset(&mut self, rng: &mut Rng);
    /// Writes the observation into `out` (`obs_dim` values).
    fn observe(&self, out: &mut [f32]);
    /// Image observations: every value is a byte over 255 and travels and is stored as one byte.
    fn image_obs(&self) -> bool {
        false
    }
    /// What an advisor is told of the state (its oracle and its clusters work on this): the
    /// observation itself unless the environment says otherwise.
    fn advisor_view(&self, out: &mut Vec<f32>) {
        out.resize(self.obs_dim(), 0.0);
        self.observe(out);
    }
    /// What a person advising this environment is shown besides the advisor's view: the touch
    /// flag, and the frame the agent sees as RGB bytes row by row (empty where the page draws
    /// the state itself, as for CartPole).
    fn shown(&self) -> (bool, Vec<u8>) {
        (false, Vec::new())
    }
    /// Plays `action`, and under a decision rule the steps up to the next decision.
    fn step(&mut self, action: usize) -> StepOutcome;
    /// Whether the episode has used its step limit.
    fn reached_limit(&self) -> bool;
    /// What the environment's expert ([`crate::expert`]) reads of the state: the advisor's view
    /// unless the environment keeps it more precisely (CartPole's state is f64).
    fn expert_view(&self, out: &mut Vec<f64>) {
        let mut view = Vec::new();
        self.advisor_view(&mut view);
        out.clear();
        out.extend(view.iter().map(|&v| f64::from(v)));
    }
    /// Whether the episode that `last` ended was a success: the goal reached (a terminal state)
    /// unless the environment says otherwise (CartPole: the pole held to the step limit).
    fn succeeded(&self, last: &StepOutcome) -> bool {
        last.terminated
    }
    /// Collisions in the episode so far (0 where nothing can collide).
    fn collisions(&self) -> u64 {
        0
    }
    /// The robot navigation underneath, for what draws its frames (`bpa render`).
    fn navigation(&self) -> Option<&Navigation> {
        None
    }
}

/// Checks that the environment `config` names can be built (its layout loads); the error
/// names the field.
pub fn check(config: &EnvConfig) -> Result<(), EnvError> {
    make_env(config).map(drop)
}

/// Why the environment an experiment names could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvError {
    /// `env.layout` does not load.
    #[error("env.layout: {0}")]
    Layout(#[from] LayoutError),
    /// An expert given states of another environment.
    #[error(transparent)]
    Expert(#[from] crate::expert::ViewError),
}

/// Builds the environment an experiment names (with its decision rule); an error names the bad
/// field.
pub fn make_env(config: &EnvConfig) -> Result<Box<dyn Environment>, EnvError> {
    Ok(match config.kind {
        EnvKind::Cartpole => Box::new(CartPole::new(config.angle_threshold_deg, config.max_steps)),
        EnvKind::Navigation => {
            let layout = Layout::load(&config.layout)?;
            let observation = match config.observation {
                NavObservationConfig::Image => NavObservation::Image,
                NavObservationConfig::Sensors => NavObservation::Sensors,
            };
            let nav = Navigation::new(layout, observation, config.max_steps);
            match clearance(config) {
                Some(clear_m) => Box::new(NearObstacle::new(nav, clear_m)),
                None => Box::new(nav),
            }
        }
    })
}
