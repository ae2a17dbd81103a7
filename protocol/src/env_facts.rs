//! Facts of each environment that every process needs (observation sizes, action counts, what
//! an advisor sees), in one place: the environments (`bpa-envs`), the learner's network shape
//! and the advisor read them from here.

use crate::env_config::EnvKind;

/// CartPole's observation: x, ẋ, θ, θ̇ (gymnasium's CartPole).
pub const CARTPOLE_OBS_DIM: usize = 4;
/// CartPole's actions: push left, push right.
pub const CARTPOLE_ACTIONS: usize = 2;
/// Side of the navigation image, pixels (paper 4.2: 64×64 RGB).
pub const NAV_IMAGE_SIDE: usize = 64;
/// Values in one navigation image: 3 channels × 64 × 64, channel-first.
pub const NAV_IMAGE_LEN: usize = 3 * NAV_IMAGE_SIDE * NAV_IMAGE_SIDE;
/// The navigation sensor vector: left distance, right distance, touch.
pub const NAV_SENSOR_VALUES: usize = 3;
/// Range of the navigation robot's distance sensors, metres (ours): a sensor that sees nothing
/// nearer reads this.
pub const NAV_SENSOR_RANGE_M: f32 = 5.0;
/// Navigation actions: straight, turn left, turn right (paper 4.2).
pub const NAV_ACTIONS: usize = 3;

/// What a report compares an environment's runs with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PaperComparison {
    /// The authors' own CartPole logs (the repository's `Code/agent/` runs).
    AuthorsLogs,
    /// The paper's robot interaction table (section 5.2).
    NavigationTable,
}

impl EnvKind {
    /// Actions the agent chooses among.
    pub fn num_actions(self) -> usize {
        match self {
            EnvKind::Cartpole => CARTPOLE_ACTIONS,
            EnvKind::Navigation => NAV_ACTIONS,
        }
    }

    /// What an advisor is told of a state, value by value (the advice query's states).
    pub fn advisor_view_names(self) -> &'static [&'static str] {
        match self {
            EnvKind::Cartpole => &["x", "x_dot", "theta", "theta_dot"],
            EnvKind::Navigation => &["x", "y", "heading", "left_sensor", "right_sensor"],
        }
    }

    /// Whether the advisor's view of a state is the agent's observation (CartPole), so that a
    /// trained policy can be the oracle (`advice.oracle` a checkpoint). Navigation's advisor
    /// sees the pose and the sensors, its agent an image: its oracle is the planner.
    pub fn view_is_observation(self) -> bool {
        match self {
            EnvKind::Cartpole => true,
            EnvKind::Navigation => false,
        }
    }

    /// Whether an episode can reach a goal, so that the report plays each run's final policy
    /// greedily and counts the goals reached (navigation). CartPole's episodes only end.
    pub fn has_goal(self) -> bool {
        match self {
            EnvKind::Cartpole => false,
            EnvKind::Navigation => true,
        }
    }

    /// Whether `dqn.stored_reward = "paper"` (the authors' rewrite: -1 when the pole falls, +2
    /// at the step limit) applies: CartPole's only.
    pub fn has_paper_reward(self) -> bool {
        self == EnvKind::Cartpole
    }

    /// What the report sets this environment's runs beside (`None`: an environment the paper
    /// did not run).
    pub fn paper_comparison(self) -> Option<PaperComparison> {
        match self {
            EnvKind::Cartpole => Some(PaperComparison::AuthorsLogs),
            EnvKind::Navigation => Some(PaperComparison::NavigationTable),
        }
    }

    /// The advisor-view values k-means clusters on by default: the whole CartPole state; the two
    /// distance sensors for navigation (paper Fig. 5.4).
    pub fn default_cluster_features(self) -> Vec<usize> {
        match self {
            EnvKind::Cartpole => vec![0, 1, 2, 3],
            EnvKind::Navigation => vec![3, 4],
        }
    }
}
