//! Oracles: what the advisor knows. The default is the environment's expert
//! (`bpa_envs::expert`: the CartPole state feedback, the navigation planner); the other choice
//! is a trained policy loaded from a learner checkpoint (the authors' teacher-agent setup).

use std::path::{Path, PathBuf};

use burn::prelude::Device;

use bpa_envs::expert::{Expert, ViewError};
use bpa_qnet::{GreedyPolicy, NetError, NetShape, QNet};

/// What the advisor consults for the right action.
pub enum Oracle {
    /// The environment's expert, on the advisor's view.
    Expert(Box<dyn Expert>),
    /// The greedy action of a trained Q-network.
    Policy(GreedyPolicy),
}

/// Why an oracle could not be loaded or could not judge a state.
#[derive(Debug, thiserror::Error)]
pub enum OracleError {
    /// The checkpoint file could not be read.
    #[error("{}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The checkpoint is not a network of the shape asked for.
    #[error("{}: {source}", path.display())]
    Load {
        /// The file.
        path: PathBuf,
        /// Why it does not load.
        source: NetError,
    },
    /// The expert cannot read the state.
    #[error(transparent)]
    View(#[from] ViewError),
    /// The policy cannot act on the state.
    #[error(transparent)]
    Policy(#[from] NetError),
}

impl Oracle {
    /// Loads a policy checkpoint (`checkpoints/<run>.bpk`) of a network with `shape`.
    pub fn from_checkpoint(path: &Path, shape: &NetShape) -> Result<Self, OracleError> {
        let bytes = std::fs::read(path).map_err(|source| OracleError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let load = |source| OracleError::Load {
            path: path.to_path_buf(),
            source,
        };
        let device = Device::flex();
        let net = QNet::new(shape, &device)
            .and_then(|net| net.load_bytes(&bytes))
            .map_err(load)?;
        GreedyPolicy::new(net, shape.obs_dim)
            .map(Oracle::Policy)
            .map_err(load)
    }

    /// The oracle's action in a state (the advisor's view of it); an error when the state does
    /// not fit the oracle.
    pub fn action(&self, state: &[f64]) -> Result<usize, OracleError> {
        match self {
            Oracle::Expert(expert) => Ok(expert.action(state)?),
            Oracle::Policy(policy) => {
                let s: Vec<f32> = state.iter().map(|&v| v as f32).collect();
                Ok(policy.greedy(&s)?)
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
            assert_eq!(oracle.action(&s).unwrap(), want);
        }
        assert!(
            oracle.action(&[0.1, 0.2]).is_err(),
            "a state of the wrong size"
        );
        assert!(
            Oracle::Expert(Box::new(bpa_envs::expert::CartPoleExpert))
                .action(&[0.0; 5])
                .is_err()
        );
        let wrong = NetShape::mlp(4, vec![16], 2);
        assert!(Oracle::from_checkpoint(&path, &wrong).is_err());
        let missing = Oracle::from_checkpoint(&dir.join("none.bpk"), &shape)
            .err()
            .unwrap()
            .to_string();
        assert!(missing.contains("none.bpk"), "{missing}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
