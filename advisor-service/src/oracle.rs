//! Oracles: what the advisor knows. The scripted CartPole expert is a linear state-feedback
//! controller (bang-bang on the sign of `K · s`), which balances CartPole-v1 for 500 steps;
//! the other choice is a trained policy loaded from a learner checkpoint (the authors'
//! teacher-agent setup).

use std::path::Path;

use burn::prelude::Device;

use bpa_qnet::{GreedyPolicy, NetShape, QNet};

/// Gains on `[x, x_dot, theta, theta_dot]`: keep the pole up first, the cart centred second.
pub const CARTPOLE_GAINS: [f64; 4] = [0.1, 0.5, 10.0, 2.0];

/// The scripted expert's action for a CartPole state: 1 pushes right, 0 left.
pub fn cartpole_expert(state: &[f64]) -> usize {
    let u: f64 = CARTPOLE_GAINS.iter().zip(state).map(|(k, s)| k * s).sum();
    usize::from(u > 0.0)
}

/// What the advisor consults for the right action.
pub enum Oracle {
    /// [`cartpole_expert`].
    Expert,
    /// The navigation planner, on the advisor's view `[x, y, heading, …]`.
    Planner(crate::planner::Planner),
    /// The greedy action of a trained Q-network.
    Policy(GreedyPolicy),
}

impl Oracle {
    /// Loads a policy checkpoint (`checkpoints/<run>.bpk`) of a network with `shape`.
    pub fn from_checkpoint(path: &Path, shape: &NetShape) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let device = Device::flex();
        let net = QNet::new(shape, &device)
            .and_then(|net| net.load_bytes(&bytes))
            .map_err(|e| format!("{}: {e}", path.display()))?;
        GreedyPolicy::new(net, shape.obs_dim)
            .map(Oracle::Policy)
            .map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The oracle's action in a state (the advisor's view of it); an error when the state does
    /// not fit the oracle.
    pub fn action(&self, state: &[f64]) -> Result<usize, String> {
        match self {
            Oracle::Expert => match state {
                [_, _, _, _] => Ok(cartpole_expert(state)),
                _ => Err(format!(
                    "the CartPole expert takes 4 values, not {}",
                    state.len()
                )),
            },
            Oracle::Planner(p) => match state {
                [x, y, heading, ..] => Ok(p.action(bpa_envs::navigation::Pose2 {
                    x: *x as f32,
                    y: *y as f32,
                    heading: *heading as f32,
                })),
                _ => Err(format!(
                    "the planner takes a pose, not {} values",
                    state.len()
                )),
            },
            Oracle::Policy(policy) => {
                let s: Vec<f32> = state.iter().map(|&v| v as f32).collect();
                policy.greedy(&s).map_err(String::from)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bpa_qnet::greedy_actions;
    use burn::module::Module;

    #[test]
    fn a_checkpoint_oracle_acts_as_its_network_and_bad_files_are_errors() {
        let device = Device::flex();
        let shape = NetShape::mlp(4, vec![8], 2);
        let net = QNet::seeded(&shape, &device, 3).unwrap();
        let dir = std::env::temp_dir().join(format!("bpa-oracle-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("teacher.bpk");
        net.clone().save_file(&path).unwrap();
        let oracle = Oracle::from_checkpoint(&path, &shape).unwrap();
        for k in 0..20 {
            let s = [k as f64 * 0.01, -0.02, (k as f64 - 10.0) * 0.01, 0.05];
            let want = greedy_actions(&net, &s.map(|v| v as f32), 4, &device).unwrap()[0];
            assert_eq!(oracle.action(&s), Ok(want));
        }
        assert!(
            oracle.action(&[0.1, 0.2]).is_err(),
            "a state of the wrong size"
        );
        assert!(Oracle::Expert.action(&[0.0; 5]).is_err());
        let wrong = NetShape::mlp(4, vec![16], 2);
        assert!(Oracle::from_checkpoint(&path, &wrong).is_err());
        let missing = Oracle::from_checkpoint(&dir.join("none.bpk"), &shape)
            .err()
            .unwrap();
        assert!(missing.contains("none.bpk"), "{missing}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
