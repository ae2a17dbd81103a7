//! CartPole with gymnasium CartPole-v1's equations (Euler, τ = 0.02), in f64.
//!
//! The order of floating-point operations follows gymnasium's `cartpole.py` so that states agree
//! to the last bit (see the test `cartpole_matches_gymnasium`).

use bpa_protocol::env_facts::{CARTPOLE_ACTIONS, CARTPOLE_OBS_DIM};
use bpa_protocol::rng::Rng;

use crate::env::{Environment, StepOutcome};

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_POLE + MASS_CART;
/// Half the pole's length.
const LENGTH: f64 = 0.5;
const POLE_MASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
const X_THRESHOLD: f64 = 2.4;
/// Reset draws every state variable uniformly from ±this.
const RESET_BOUND: f64 = 0.05;

/// gymnasium's CartPole-v1, in f64.
#[derive(Debug, Clone)]
pub struct CartPole {
    state: [f64; 4],
    theta_threshold: f64,
    max_steps: u32,
    steps: u32,
}

impl CartPole {
    /// `angle_threshold_deg`: 12 for gymnasium, 15 in the paper's text; `max_steps`: 200 (v0) or 500 (v1).
    pub fn new(angle_threshold_deg: f64, max_steps: u32) -> Self {
        CartPole {
            state: [0.0; 4],
            // gymnasium: 12 * 2 * math.pi / 360
            theta_threshold: angle_threshold_deg * 2.0 * std::f64::consts::PI / 360.0,
            max_steps,
            steps: 0,
        }
    }

    /// `[x, x_dot, theta, theta_dot]`
    pub fn state(&self) -> [f64; 4] {
        self.state
    }

    /// Puts the system in `state` with a fresh step count (for replaying recorded transitions).
    pub fn set_state(&mut self, state: [f64; 4]) {
        self.state = state;
        self.steps = 0;
    }

    /// One Euler step of the dynamics under `action` (0 pushes left, 1 right); returns
    /// whether the new state is past a threshold. Does not count steps.
    pub fn advance(&mut self, action: usize) -> bool {
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if action == 1 { FORCE_MAG } else { -FORCE_MAG };
        let costheta = theta.cos();
        let sintheta = theta.sin();
        let temp = (force + POLE_MASS_LENGTH * (theta_dot * theta_dot) * sintheta) / TOTAL_MASS;
        let thetaacc = (GRAVITY * sintheta - costheta * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * (costheta * costheta) / TOTAL_MASS));
        let xacc = temp - POLE_MASS_LENGTH * thetaacc * costheta / TOTAL_MASS;
        self.state = [
            x + TAU * x_dot,
            x_dot + TAU * xacc,
            theta + TAU * theta_dot,
            theta_dot + TAU * thetaacc,
        ];
        let [x, _, theta, _] = self.state;
        // gymnasium's comparisons as written (a NaN state does not terminate, as there).
        #[allow(clippy::manual_range_contains)]
        let out = x < -X_THRESHOLD
            || x > X_THRESHOLD
            || theta < -self.theta_threshold
            || theta > self.theta_threshold;
        out
    }
}

impl Environment for CartPole {
    fn obs_dim(&self) -> usize {
        CARTPOLE_OBS_DIM
    }

    fn num_actions(&self) -> usize {
        CARTPOLE_ACTIONS
    }

    fn reset(&mut self, rng: &mut Rng) {
        for v in &mut self.state {
            *v = rng.uniform(-RESET_BOUND, RESET_BOUND);
        }
        self.steps = 0;
    }

    fn observe(&self, out: &mut [f32]) {
        for (o, s) in out.iter_mut().zip(self.state) {
            *o = s as f32;
        }
    }

    fn step(&mut self, action: usize) -> StepOutcome {
        let terminated = self.advance(action);
        self.steps += 1;
        StepOutcome {
            reward: 1.0,
            terminated,
            truncated: !terminated && self.steps >= self.max_steps,
            steps: 1,
        }
    }

    fn reached_limit(&self) -> bool {
        self.steps >= self.max_steps
    }

    fn expert_view(&self, out: &mut Vec<f64>) {
        out.clear();
        out.extend_from_slice(&self.state);
    }

    fn succeeded(&self, last: &StepOutcome) -> bool {
        last.truncated
    }
}

/// Gains of the scripted expert on `[x, x_dot, theta, theta_dot]`: keep the pole up first, the
/// cart centred second (ours).
pub const CARTPOLE_GAINS: [f64; 4] = [0.1, 0.5, 10.0, 2.0];

/// The scripted expert's action in a CartPole state: a linear state feedback, bang-bang on the
/// sign of `K · s` (1 pushes right, 0 left). It balances CartPole-v1 for 500 steps.
pub fn cartpole_expert(state: &[f64]) -> usize {
    let u: f64 = CARTPOLE_GAINS.iter().zip(state).map(|(k, s)| k * s).sum();
    usize::from(u > 0.0)
}
