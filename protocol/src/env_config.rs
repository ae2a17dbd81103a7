//! The `[env]` table: which environment, its step limit, and when its agent decides.

use serde::{Deserialize, Serialize};

pub use crate::env_facts::{NAV_IMAGE_SIDE, NAV_SENSOR_RANGE_M, NAV_SENSOR_VALUES};

/// The environment of an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnvKind {
    /// gymnasium's CartPole-v1.
    Cartpole,
    /// The domestic-robot navigation flat on rapier2d (paper 4.2).
    Navigation,
}

impl EnvKind {
    /// The name in experiment files, run names and the human page.
    pub fn name(self) -> &'static str {
        match self {
            EnvKind::Cartpole => "cartpole",
            EnvKind::Navigation => "navigation",
        }
    }
}

/// What a navigation agent observes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NavObservationConfig {
    /// The 64×64 RGB top-down image (paper 4.2; needs `dqn.conv_layers`).
    #[default]
    Image,
    /// The two distance sensors and the touch flag.
    Sensors,
}

fn default_layout() -> String {
    "rooms".into()
}

/// The `[env]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Which environment.
    pub kind: EnvKind,
    /// Episode step limit (truncation): 200 for CartPole-v0, 500 for v1.
    pub max_steps: u32,
    /// CartPole: pole angle at which the episode terminates, degrees (gymnasium: 12; paper
    /// text: 15).
    pub angle_threshold_deg: f64,
    /// Navigation: a layout shipped in `actors/envs/layouts/` by name, or a layout file.
    #[serde(default = "default_layout")]
    pub layout: String,
    /// Navigation: `image` or `sensors`.
    #[serde(default)]
    pub observation: NavObservationConfig,
    /// When the agent chooses an action: at every step, or (navigation) only near an obstacle.
    #[serde(default)]
    pub decide: DecideRule,
    /// `decide = "near-obstacle"`: the robot decides when either distance sensor reads nearer
    /// than this, metres; farther, it drives straight by itself.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle_distance_m: Option<f32>,
}

/// When the agent chooses an action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DecideRule {
    /// Every step is a decision: the agent acts, and each step is one transition.
    #[default]
    EveryStep,
    /// The authors' robot (`Code/controllers/Supervisor.py`, `has_obstacle`): while both
    /// distance sensors read farther than `env.obstacle_distance_m` the robot drives straight by
    /// itself; only near an obstacle does the agent act (and the advisor advise). A decision's
    /// transition runs to the next decision or the episode's end, with the rewards on the way
    /// summed. Navigation only.
    NearObstacle,
}

impl EnvConfig {
    /// gymnasium's CartPole-v1 (a 12° angle limit) with a step limit of `max_steps`: what
    /// `bpa eval` plays without a plan.
    pub fn cartpole(max_steps: u32) -> EnvConfig {
        EnvConfig {
            kind: EnvKind::Cartpole,
            max_steps,
            angle_threshold_deg: 12.0,
            layout: default_layout(),
            observation: NavObservationConfig::default(),
            decide: DecideRule::default(),
            obstacle_distance_m: None,
        }
    }

    /// The robot on `layout`, seeing images and deciding every step, with a step limit of
    /// `max_steps`: what `bpa eval` plays without a plan.
    pub fn navigation(layout: &str, max_steps: u32) -> EnvConfig {
        EnvConfig {
            kind: EnvKind::Navigation,
            layout: layout.to_string(),
            ..EnvConfig::cartpole(max_steps)
        }
    }

    /// One line for a report: the environment and its settings.
    pub fn describe(&self) -> String {
        match self.kind {
            EnvKind::Cartpole => format!(
                "cartpole with {} steps at most and a {}° angle limit",
                self.max_steps, self.angle_threshold_deg
            ),
            EnvKind::Navigation => format!(
                "navigation on layout `{}` with {} observations and {} steps at most",
                self.layout,
                match self.observation {
                    NavObservationConfig::Image => "64×64 image",
                    NavObservationConfig::Sensors => "sensor",
                },
                self.max_steps
            ),
        }
    }

    /// Values in one observation.
    pub fn obs_dim(&self) -> usize {
        match (self.kind, self.observation) {
            (EnvKind::Cartpole, _) => crate::env_facts::CARTPOLE_OBS_DIM,
            (EnvKind::Navigation, NavObservationConfig::Image) => {
                3 * NAV_IMAGE_SIDE * NAV_IMAGE_SIDE
            }
            (EnvKind::Navigation, NavObservationConfig::Sensors) => NAV_SENSOR_VALUES,
        }
    }

    /// Actions the agent chooses among.
    pub fn num_actions(&self) -> usize {
        self.kind.num_actions()
    }

    /// What an advisor is told of a state, value by value (the advice query's states).
    pub fn advisor_view_names(&self) -> &'static [&'static str] {
        self.kind.advisor_view_names()
    }

    /// The advisor-view values k-means clusters on when `advice.cluster_features` is empty.
    pub fn default_cluster_features(&self) -> Vec<usize> {
        self.kind.default_cluster_features()
    }

    /// Whether observations are images (bytes on the wire and in the replay).
    pub fn image_obs(&self) -> bool {
        self.kind == EnvKind::Navigation && self.observation == NavObservationConfig::Image
    }

    /// Checks what the types cannot: an error names the field.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let navigation = self.kind == EnvKind::Navigation;
        let near = self.decide == DecideRule::NearObstacle;
        let distance = self.obstacle_distance_m;
        let rules: [(bool, &'static str, String); 6] = [
            (
                !navigation || !self.layout.is_empty(),
                "env.layout",
                "name a layout (rooms, open, corridor, flat, mybot) or a layout file".into(),
            ),
            (
                self.max_steps > 0,
                "env.max_steps",
                "must be at least 1".into(),
            ),
            (
                self.angle_threshold_deg > 0.0 && self.angle_threshold_deg < 90.0,
                "env.angle_threshold_deg",
                "must lie in (0, 90) degrees".into(),
            ),
            (
                !near || navigation,
                "env.decide",
                format!(
                    "\"near-obstacle\" needs the robot's distance sensors (env.kind = \"navigation\"); \
                     {} decides at every step: use decide = \"every-step\"",
                    self.kind.name()
                ),
            ),
            (
                !near || distance.is_some_and(|d| d > 0.0 && d < NAV_SENSOR_RANGE_M),
                "env.obstacle_distance_m",
                format!(
                    "decide = \"near-obstacle\" needs a distance in (0, {NAV_SENSOR_RANGE_M}) metres \
                     (the sensors' range), got {}",
                    distance.map_or("none".into(), |d| d.to_string())
                ),
            ),
            (
                near || distance.is_none(),
                "env.obstacle_distance_m",
                "only means something with decide = \"near-obstacle\": remove it".into(),
            ),
        ];
        match rules.into_iter().find(|(ok, _, _)| !ok) {
            Some((_, field, message)) => Err((field, message)),
            None => Ok(()),
        }
    }
}
