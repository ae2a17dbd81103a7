//! Each environment's expert: the scripted advisor that knows the right action (the CartPole
//! state feedback, the navigation planner), and the states it visits, with exploration noise,
//! for the advisor's k-means model. The advisor process, `bpa report` and `bpa eval` use an
//! expert through [`Expert`] and [`expert_of`] without knowing which environment it is for.

use bpa_protocol::plan::{EnvConfig, EnvKind};
use bpa_protocol::rng::{Rng, SeedStream, derive_seed};

use crate::cartpole::cartpole_expert;
use crate::env::{EnvError, make_env};
use crate::navigation::planner::Planner;
use crate::navigation::{Layout, Pose2};

/// An advisor view the expert cannot read: too few values.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the {expert} takes {wants}, not {got} values")]
pub struct ViewError {
    /// Which expert.
    pub expert: &'static str,
    /// What it takes.
    pub wants: &'static str,
    /// Values it was given.
    pub got: usize,
}

/// An environment's expert.
pub trait Expert: Send + Sync {
    /// Its action in a state, from what it reads of the state ([`crate::env::Environment::expert_view`],
    /// or an advice query's advisor view); an error when the view is too short.
    fn action(&self, view: &[f64]) -> Result<usize, ViewError>;
}

/// The CartPole expert ([`cartpole_expert`]) on `[x, x_dot, theta, theta_dot]`.
pub struct CartPoleExpert;

impl Expert for CartPoleExpert {
    fn action(&self, view: &[f64]) -> Result<usize, ViewError> {
        match view {
            [_, _, _, _] => Ok(cartpole_expert(view)),
            _ => Err(ViewError {
                expert: "CartPole expert",
                wants: "4 values",
                got: view.len(),
            }),
        }
    }
}

impl Expert for Planner {
    /// The view starts with the pose: x, y, heading.
    fn action(&self, view: &[f64]) -> Result<usize, ViewError> {
        match view {
            [x, y, heading, ..] => Ok(Planner::action(
                self,
                Pose2 {
                    x: *x as f32,
                    y: *y as f32,
                    heading: *heading as f32,
                },
            )),
            _ => Err(ViewError {
                expert: "planner",
                wants: "a pose",
                got: view.len(),
            }),
        }
    }
}

/// The expert of the environment `config` names (the planner knows `config`'s layout).
pub fn expert_of(config: &EnvConfig) -> Result<Box<dyn Expert>, EnvError> {
    Ok(match config.kind {
        EnvKind::Cartpole => Box::new(CartPoleExpert),
        EnvKind::Navigation => Box::new(Planner::new(&Layout::load(&config.layout)?)),
    })
}

/// `n` states visited by `expert` in the environment `config` names, which takes a uniformly
/// random action with probability `noise`; episodes restart when they end. Each state is what
/// the expert reads of it (`n × view`, flat: CartPole's f64 state, navigation's advisor view).
/// Under a decision rule only decisions are visited: the states an agent asks about.
pub fn expert_visits(
    expert: &dyn Expert,
    config: &EnvConfig,
    n: usize,
    noise: f64,
    seed: u64,
) -> Result<Vec<f64>, EnvError> {
    let mut env = make_env(config)?;
    let actions = env.num_actions();
    let mut rng = Rng::new(derive_seed(seed, SeedStream::OracleStates, 0));
    env.reset(&mut rng);
    let mut view = Vec::new();
    env.expert_view(&mut view);
    let dim = view.len();
    let mut views = Vec::with_capacity(n * dim);
    while views.len() < n * dim {
        env.expert_view(&mut view);
        views.extend_from_slice(&view);
        let action = if rng.chance(noise) {
            rng.below(actions as u64) as usize
        } else {
            expert.action(&view)?
        };
        let out = env.step(action);
        if out.terminated || out.truncated {
            env.reset(&mut rng);
        }
    }
    Ok(views)
}
