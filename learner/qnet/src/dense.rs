//! A network's dense layers copied out of burn into plain arrays, for acting one state at a time.
//!
//! An actor asks its policy for one state's greedy action at every step. For the paper's
//! CartPole MLP (4-24-24-2, about 700 multiply-adds) burn's tensors cost far more than the
//! arithmetic: each layer allocates, dispatches and reads back a tensor. Here the same function
//! is one loop per layer over copied weights, refreshed whenever new weights load; an image
//! network's head (after our convolution kernels) goes the same way. Only the order of the
//! additions differs from burn's matrix product, so a Q-value can differ from burn's in its last
//! bits (the unit tests hold them within 1e-5 of each other).

use crate::NetError;
use burn::nn::Linear;
use burn::prelude::*;

use crate::net::QNet;

/// One dense layer: `out = x · weight + bias`, with `weight` stored `[inputs, units]` as burn's
/// `Linear` (and Keras's `Dense`) keep it.
#[derive(Debug, Clone)]
struct Layer {
    inputs: usize,
    units: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl Layer {
    fn of(linear: &Linear) -> Result<Self, NetError> {
        let [inputs, units] = linear.weight.dims();
        let weight = read(linear.weight.val().into_data())?;
        let bias = match &linear.bias {
            Some(b) => read(b.val().into_data())?,
            None => vec![0.0; units],
        };
        if weight.len() != inputs * units || bias.len() != units {
            return Err(NetError::Shape(format!(
                "a dense layer of {} weights and {} biases for {inputs} → {units}",
                weight.len(),
                bias.len()
            )));
        }
        Ok(Layer {
            inputs,
            units,
            weight,
            bias,
        })
    }

    /// `out = x · weight + bias`, then ReLU when `relu`.
    fn apply(&self, x: &[f32], out: &mut Vec<f32>, relu: bool) {
        out.clear();
        out.extend_from_slice(&self.bias);
        for (i, &xi) in x.iter().enumerate().take(self.inputs) {
            if xi == 0.0 {
                continue; // after a ReLU, many inputs are zero
            }
            let row = &self.weight[i * self.units..(i + 1) * self.units];
            for (o, &w) in out.iter_mut().zip(row) {
                *o += xi * w;
            }
        }
        if relu {
            for o in out.iter_mut() {
                *o = o.max(0.0);
            }
        }
    }
}

fn read(data: TensorData) -> Result<Vec<f32>, NetError> {
    data.try_into_vec::<f32>()
        .map_err(|e| NetError::Tensor(format!("reading a dense layer's weights: {e:?}")))
}

/// The dense layers of a [`QNet`] (ReLU between them, none after the last), as plain arrays.
#[derive(Debug, Clone)]
pub struct DenseLayers {
    layers: Vec<Layer>,
}

impl DenseLayers {
    /// A copy of `net`'s dense layers; copy again after the network's weights change.
    pub fn of(net: &QNet) -> Result<Self, NetError> {
        let layers = net
            .dense_layers()
            .iter()
            .map(Layer::of)
            .collect::<Result<Vec<_>, NetError>>()?;
        if layers.is_empty() {
            return Err(NetError::Shape("a network without dense layers".into()));
        }
        Ok(DenseLayers { layers })
    }

    /// The number of inputs the first layer takes.
    pub fn inputs(&self) -> usize {
        self.layers[0].inputs
    }

    /// The Q-values of one input of [`DenseLayers::inputs`] values; an error for another length.
    pub fn q_values(&self, x: &[f32]) -> Result<Vec<f32>, NetError> {
        if x.len() != self.inputs() {
            return Err(NetError::Shape(format!(
                "a state of {} values, not {}",
                x.len(),
                self.inputs()
            )));
        }
        let last = self.layers.len() - 1;
        let (mut a, mut b) = (Vec::new(), Vec::new());
        self.layers[0].apply(x, &mut a, last > 0);
        for (i, layer) in self.layers.iter().enumerate().skip(1) {
            layer.apply(&a, &mut b, i < last);
            std::mem::swap(&mut a, &mut b);
        }
        Ok(a)
    }

    /// The greedy action of one input: the first maximum wins, as numpy's argmax (and
    /// [`crate::greedy_actions`]).
    pub fn greedy(&self, x: &[f32]) -> Result<usize, NetError> {
        Ok(first_max(&self.q_values(x)?))
    }
}

/// The index of the first largest value (0 for an empty row).
pub fn first_max(row: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in row.iter().enumerate() {
        if *v > row[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shape::NetShape;

    #[test]
    fn the_copy_computes_what_burn_computes() {
        let device = Device::flex();
        let mut rng = bpa_protocol::rng::Rng::new(7);
        for (shape, seed) in [
            (NetShape::mlp(4, vec![24, 24], 2), 3),
            (NetShape::mlp(4, vec![128, 128], 2), 4),
            (NetShape::mlp(3, vec![], 5), 5),
        ] {
            let net = QNet::seeded(&shape, &device, seed).unwrap();
            let dense = DenseLayers::of(&net).unwrap();
            for _ in 0..200 {
                let x: Vec<f32> = (0..shape.obs_dim)
                    .map(|_| rng.uniform(-3.0, 3.0) as f32)
                    .collect();
                let want: Vec<f32> = net
                    .forward_states(&x, shape.obs_dim, &device)
                    .unwrap()
                    .into_data()
                    .try_into_vec::<f32>()
                    .unwrap();
                let got = dense.q_values(&x).unwrap();
                assert_eq!(got.len(), want.len());
                for (g, w) in got.iter().zip(&want) {
                    assert!(
                        (g - w).abs() <= 1e-5 * w.abs().max(1.0),
                        "{got:?} vs {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_state_of_the_wrong_length_is_refused() {
        let net = QNet::seeded(&NetShape::mlp(4, vec![8], 2), &Device::flex(), 1).unwrap();
        let dense = DenseLayers::of(&net).unwrap();
        assert!(dense.q_values(&[0.0; 3]).is_err());
        assert!(dense.greedy(&[0.0; 5]).is_err());
        assert!(dense.greedy(&[0.0; 4]).unwrap() < 2);
    }

    #[test]
    fn the_first_maximum_wins() {
        assert_eq!(first_max(&[1.0, 3.0, 3.0]), 1);
        assert_eq!(first_max(&[2.0]), 0);
        assert_eq!(first_max(&[]), 0);
    }
}
