//! The Q-networks. No networking here.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig, Relu};
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;

/// MLP Q-network: `obs_dim → hidden… → actions`, ReLU between layers (the authors' CartPole
/// network is 4-24-24-2).
#[derive(Module, Debug)]
pub struct MlpQNet {
    layers: Vec<Linear>,
    activation: Relu,
}

/// The shape of a Q-network, enough to build one that a record loads into.
#[derive(Debug, Clone, PartialEq)]
pub struct NetShape {
    pub obs_dim: usize,
    pub hidden: Vec<usize>,
    pub actions: usize,
}

impl MlpQNet {
    pub fn new(shape: &NetShape, device: &Device) -> Self {
        let mut widths = vec![shape.obs_dim];
        widths.extend(&shape.hidden);
        widths.push(shape.actions);
        let layers = widths
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        MlpQNet {
            layers,
            activation: Relu::new(),
        }
    }

    /// `[batch, obs_dim] → [batch, actions]`
    pub fn forward(&self, states: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = states;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = self.activation.forward(x);
            }
        }
        x
    }

    /// The weights as bytes (burnpack), for the wire and for checkpoints.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let bytes = self
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| format!("{e:?}"))?;
        Ok(bytes.to_vec())
    }

    /// Loads weights produced by [`MlpQNet::to_bytes`] into a network of the same shape.
    pub fn load_bytes(self, bytes: &[u8]) -> Result<Self, String> {
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| format!("not a weights record: {e:?}"))?;
        self.try_load_record(record)
            .map_err(|e| format!("weights do not fit this network: {e:?}"))
    }
}

/// Greedy actions for a batch of states on an inference (non-autodiff) network.
pub fn greedy_actions(
    net: &MlpQNet,
    states: &[f32],
    obs_dim: usize,
    device: &Device,
) -> Vec<usize> {
    let n = states.len() / obs_dim;
    let input = Tensor::<2>::from_data(TensorData::new(states.to_vec(), [n, obs_dim]), device);
    let q = net.forward(input); // [n, actions]
    let values: Vec<f32> = q.into_data().try_into_vec().unwrap_or_default();
    let actions = values.len() / n.max(1);
    values
        .chunks(actions.max(1))
        .map(|row| {
            // First maximum, as numpy's argmax.
            let mut best = 0;
            for (i, v) in row.iter().enumerate() {
                if *v > row[best] {
                    best = i;
                }
            }
            best
        })
        .collect()
}
