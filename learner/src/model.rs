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

#[cfg(test)]
mod tests {
    use super::*;

    fn shape() -> NetShape {
        NetShape {
            obs_dim: 4,
            hidden: vec![8],
            actions: 2,
        }
    }

    #[test]
    fn weights_round_trip_through_bytes() {
        let device = Device::flex();
        let a = MlpQNet::new(&shape(), &device);
        let b = MlpQNet::new(&shape(), &device)
            .load_bytes(&a.to_bytes().unwrap())
            .unwrap();
        let s = [0.1f32, -0.2, 0.3, 0.05];
        let qa = a.forward(Tensor::<2>::from_data(
            TensorData::new(s.to_vec(), [1, 4]),
            &device,
        ));
        let qb = b.forward(Tensor::<2>::from_data(
            TensorData::new(s.to_vec(), [1, 4]),
            &device,
        ));
        assert_eq!(qa.into_data(), qb.into_data());
    }

    #[test]
    fn foreign_bytes_are_an_error_not_a_panic() {
        let device = Device::flex();
        let net = MlpQNet::new(&shape(), &device);
        assert!(net.clone().load_bytes(&[7u8; 64]).is_err());
        assert!(net.clone().load_bytes(&[]).is_err());
        let other = MlpQNet::new(
            &NetShape {
                obs_dim: 4,
                hidden: vec![16],
                actions: 2,
            },
            &device,
        );
        assert!(
            net.load_bytes(&other.to_bytes().unwrap()).is_err(),
            "a record of another shape must not load"
        );
    }
}
