//! The authors' robot protocol (`Code/controllers/Supervisor.py`): the agent decides only near an
//! obstacle. While both distance sensors read farther than the clearance, the robot drives
//! straight by itself; those steps are nobody's decision, so the actor never sees them: no
//! inference, no advice query, no PPR ageing, no stored transition.
//!
//! One call of [`Environment::step`] is one decision: the chosen action, then the straight
//! steps until a sensor reads an obstacle again or the episode ends. Its reward is the sum of
//! the rewards on the way (a goal reached while driving pays the decision that led there), and
//! the learner bootstraps once from where the next decision is taken, as their code does.
//!
//! The first step of an episode is always a decision (docs/METHOD.md §4): their robot drove
//! straight from the start before its first decision, with those steps' rewards in the
//! episode's sum but in no transition.

use bpa_protocol::plan::{DecideRule, EnvConfig};
use bpa_protocol::rng::Rng;

use crate::env::{Environment, StepOutcome};
use crate::navigation::{Navigation, STRAIGHT};

/// The clearance of `config`'s decision rule: `Some` under `decide = "near-obstacle"` (which
/// `EnvConfig::check` makes sure names one), `None` when every step is a decision. Every place
/// that builds a navigation environment from a config asks this.
pub fn clearance(config: &EnvConfig) -> Option<f32> {
    match config.decide {
        DecideRule::NearObstacle => config.obstacle_distance_m,
        DecideRule::EveryStep => None,
    }
}

/// The authors' robot protocol: one `step` is one decision, then straight steps while both sensors
/// read farther than the clearance.
pub struct NearObstacle {
    nav: Navigation,
    /// A sensor nearer than this, metres, asks for a decision.
    clear_m: f32,
}

impl NearObstacle {
    /// Wraps `nav`, deciding only where a sensor reads `clear_m` metres or less.
    pub fn new(nav: Navigation, clear_m: f32) -> Self {
        NearObstacle { nav, clear_m }
    }

    /// The navigation environment inside.
    pub fn navigation(&self) -> &Navigation {
        &self.nav
    }

    /// Whether the robot may drive on by itself: both sensors read farther than the clearance
    /// (the negation of their `has_obstacle`).
    pub fn clear(&self) -> bool {
        self.nav.sensors().iter().all(|&d| d > self.clear_m)
    }
}

impl Environment for NearObstacle {
    fn obs_dim(&self) -> usize {
        self.nav.obs_dim()
    }

    fn num_actions(&self) -> usize {
        self.nav.num_actions()
    }

    fn reset(&mut self, rng: &mut Rng) {
        self.nav.reset(rng);
    }

    fn observe(&self, out: &mut [f32]) {
        self.nav.observe(out);
    }

    fn image_obs(&self) -> bool {
        self.nav.image_obs()
    }

    fn advisor_view(&self, out: &mut Vec<f32>) {
        Environment::advisor_view(&self.nav, out);
    }

    fn shown(&self) -> (bool, Vec<u8>) {
        self.nav.shown()
    }

    fn step(&mut self, action: usize) -> StepOutcome {
        let mut outcome = self.nav.step(action);
        while !outcome.terminated && !outcome.truncated && self.clear() {
            let next = self.nav.step(STRAIGHT);
            outcome = StepOutcome {
                reward: outcome.reward + next.reward,
                terminated: next.terminated,
                truncated: next.truncated,
                steps: outcome.steps + next.steps,
            };
        }
        outcome
    }

    fn reached_limit(&self) -> bool {
        self.nav.reached_limit()
    }

    fn collisions(&self) -> u64 {
        Environment::collisions(&self.nav)
    }

    fn navigation(&self) -> Option<&Navigation> {
        Some(&self.nav)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::navigation::{Layout, NavObservation, TURN_LEFT};

    fn env(max_steps: u32, clear_m: f32) -> NearObstacle {
        let layout = Layout::load("flat").expect("the shipped flat layout");
        NearObstacle::new(
            Navigation::new(layout, NavObservation::Sensors, max_steps),
            clear_m,
        )
    }

    #[test]
    fn a_decision_drives_on_until_a_sensor_reads_an_obstacle_and_sums_the_rewards() {
        let mut e = env(300, 0.6);
        e.reset(&mut Rng::new(3));
        let mut steps = 0;
        let mut decisions = 0;
        loop {
            let before = e.navigation().steps();
            let out = e.step(STRAIGHT);
            decisions += 1;
            steps += out.steps;
            assert_eq!(e.navigation().steps() - before, out.steps);
            if out.terminated || out.truncated {
                break;
            }
            // The call returned at a decision: a sensor reads an obstacle.
            assert!(!e.clear(), "returned while both sensors read clear");
            // Straight steps pay 0 and a collision -100: the sum of a straight run is one
            // of those, whatever its length.
            assert!(out.reward == 0.0 || out.reward <= -100.0, "{}", out.reward);
        }
        assert_eq!(steps, e.navigation().steps());
        assert!(decisions < steps, "{decisions} decisions in {steps} steps");
    }

    #[test]
    fn a_turn_near_an_obstacle_is_one_step_and_costs_the_turn() {
        let mut e = env(300, 5.0 - 1e-3);
        e.reset(&mut Rng::new(0));
        // A clearance of nearly the sensors' range: every step is a decision.
        let out = e.step(TURN_LEFT);
        assert_eq!(out.steps, 1);
        assert!((out.reward - crate::navigation::TURN_REWARD).abs() < 1e-12);
    }

    #[test]
    fn the_step_limit_ends_a_straight_run() {
        let mut e = env(3, 0.01);
        e.reset(&mut Rng::new(1));
        let mut total = 0;
        let last = loop {
            let out = e.step(STRAIGHT);
            total += out.steps;
            if out.truncated || out.terminated {
                break out;
            }
        };
        assert!(
            last.truncated,
            "3 straight steps from the start do not reach the goal"
        );
        assert_eq!((total, e.navigation().steps()), (3, 3));
    }
}
