//! Oracles: what the advisor knows. The scripted CartPole expert is a linear state-feedback
//! controller (bang-bang on the sign of `K · s`), which balances CartPole-v1 for 500 steps.

/// Gains on `[x, x_dot, theta, theta_dot]`: keep the pole up first, the cart centred second.
pub const CARTPOLE_GAINS: [f64; 4] = [0.1, 0.5, 10.0, 2.0];

/// The scripted expert's action for a CartPole state: 1 pushes right, 0 left.
pub fn cartpole_expert(state: &[f64]) -> usize {
    let u: f64 = CARTPOLE_GAINS.iter().zip(state).map(|(k, s)| k * s).sum();
    usize::from(u > 0.0)
}
