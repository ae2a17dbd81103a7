//! The shape of a Q-network: what an experiment's `[dqn]` and environment make of it.

use crate::NetError;
use bpa_protocol::env_facts::{NAV_ACTIONS, NAV_IMAGE_LEN};
use bpa_protocol::plan::{ExperimentConfig, Plan};

/// Input channels of an image network (RGB).
pub const IMAGE_CHANNELS: usize = 3;

/// The shape of a Q-network, enough to build one that a record loads into.
#[derive(Debug, Clone, PartialEq)]
pub struct NetShape {
    /// Values in one observation.
    pub obs_dim: usize,
    /// `[output channels, kernel side]` of each convolution; empty: an MLP on the observation.
    pub conv: Vec<[usize; 2]>,
    /// Widths of the hidden dense layers.
    pub hidden: Vec<usize>,
    /// Q-values out, one per action.
    pub actions: usize,
}

impl NetShape {
    /// An MLP.
    pub fn mlp(obs_dim: usize, hidden: Vec<usize>, actions: usize) -> Self {
        NetShape {
            obs_dim,
            conv: Vec::new(),
            hidden,
            actions,
        }
    }

    /// The paper's navigation network (4.2): conv 4@8×8, 8@4×4, 16@2×2 on a 3×64×64 image,
    /// dense 256, 3 actions; the same as `navigation-paper.toml`'s `[dqn]`.
    pub fn paper_cnn() -> Self {
        NetShape {
            obs_dim: NAV_IMAGE_LEN,
            conv: vec![[4, 8], [8, 4], [16, 2]],
            hidden: vec![256],
            actions: NAV_ACTIONS,
        }
    }

    /// Side of the square image an image network takes (`obs_dim = 3 × side²`).
    pub fn image_side(&self) -> usize {
        ((self.obs_dim / IMAGE_CHANNELS) as f64).sqrt().round() as usize
    }

    /// Checks that the convolutions fit the image; returns the flattened width they produce.
    pub fn conv_output(&self) -> Result<usize, NetError> {
        if self.conv.is_empty() {
            return Ok(self.obs_dim);
        }
        let mut side = self.image_side();
        if IMAGE_CHANNELS * side * side != self.obs_dim {
            return Err(NetError::Shape(format!(
                "convolutions need a square {IMAGE_CHANNELS}-channel image; obs_dim is {}",
                self.obs_dim
            )));
        }
        let mut channels = IMAGE_CHANNELS;
        for &[out, kernel] in &self.conv {
            if kernel == 0 || out == 0 || kernel > side {
                return Err(NetError::Shape(format!(
                    "a {kernel}×{kernel} convolution does not fit a {side}×{side} map"
                )));
            }
            // A valid convolution leaves side - kernel + 1; the 2×2 pool halves it, rounding down.
            #[allow(clippy::manual_div_ceil)]
            {
                side = (side - kernel + 1) / 2;
            }
            channels = out;
            if side == 0 {
                return Err(NetError::Shape(
                    "the convolutions and pools shrink the image to nothing".into(),
                ));
            }
        }
        Ok(channels * side * side)
    }
}

impl NetShape {
    /// The network an experiment trains: its environment's observation and actions, its
    /// `[dqn]` convolutions and hidden widths.
    pub fn of_plan(plan: &Plan) -> Self {
        NetShape::of_config(&plan.config)
    }

    /// The network an experiment config asks for.
    pub fn of_config(config: &ExperimentConfig) -> Self {
        NetShape {
            obs_dim: config.env.obs_dim(),
            conv: config.dqn.conv_layers.clone(),
            hidden: config.dqn.hidden.clone(),
            actions: config.env.num_actions(),
        }
    }
}
