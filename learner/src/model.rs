//! The Q-networks. No networking here.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Linear, LinearConfig, Relu};
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;

/// Q-network: optional convolutions (each valid, then ReLU and a 2×2 max-pool) over a square
/// channel-first image, then an MLP `→ hidden… → actions` with ReLU between layers. The authors'
/// CartPole network is the MLP 4-24-24-2; their navigation network is conv 4@8×8, 8@4×4, 16@2×2
/// on 3×64×64, then dense 256 and 3 outputs (paper 4.2).
#[derive(Module, Debug)]
pub struct QNet {
    convs: Vec<Conv2d>,
    pool: MaxPool2d,
    layers: Vec<Linear>,
    activation: Relu,
}

/// Input channels of an image network (RGB).
pub const IMAGE_CHANNELS: usize = 3;

/// The shape of a Q-network, enough to build one that a record loads into.
#[derive(Debug, Clone, PartialEq)]
pub struct NetShape {
    pub obs_dim: usize,
    /// `[output channels, kernel side]` of each convolution; empty: an MLP on the observation.
    pub conv: Vec<[usize; 2]>,
    pub hidden: Vec<usize>,
    pub actions: usize,
}

impl NetShape {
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
            obs_dim: IMAGE_CHANNELS * 64 * 64,
            conv: vec![[4, 8], [8, 4], [16, 2]],
            hidden: vec![256],
            actions: 3,
        }
    }

    /// Side of the square image an image network takes (`obs_dim = 3 × side²`).
    pub fn image_side(&self) -> usize {
        ((self.obs_dim / IMAGE_CHANNELS) as f64).sqrt().round() as usize
    }

    /// Checks that the convolutions fit the image; returns the flattened width they produce.
    pub fn conv_output(&self) -> Result<usize, String> {
        if self.conv.is_empty() {
            return Ok(self.obs_dim);
        }
        let mut side = self.image_side();
        if IMAGE_CHANNELS * side * side != self.obs_dim {
            return Err(format!(
                "convolutions need a square {IMAGE_CHANNELS}-channel image; obs_dim is {}",
                self.obs_dim
            ));
        }
        let mut channels = IMAGE_CHANNELS;
        for &[out, kernel] in &self.conv {
            if kernel == 0 || out == 0 || kernel > side {
                return Err(format!(
                    "a {kernel}×{kernel} convolution does not fit a {side}×{side} map"
                ));
            }
            // A valid convolution leaves side - kernel + 1; the 2×2 pool halves it, rounding down.
            #[allow(clippy::manual_div_ceil)]
            {
                side = (side - kernel + 1) / 2;
            }
            channels = out;
            if side == 0 {
                return Err("the convolutions and pools shrink the image to nothing".into());
            }
        }
        Ok(channels * side * side)
    }
}

/// burn's initialisers draw from one global generator: building a network holds this lock, so
/// that a seeded build (`QNet::seeded`) is not interleaved with another thread's build.
static BUILD: std::sync::Mutex<()> = std::sync::Mutex::new(());

impl QNet {
    /// Builds a network of `shape` (which [`NetShape::conv_output`] must accept), with weights
    /// from burn's global generator.
    pub fn new(shape: &NetShape, device: &Device) -> Self {
        let _lock = BUILD
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        QNet::build(shape, device)
    }

    /// Builds a network whose initial weights depend on `seed` only.
    pub fn seeded(shape: &NetShape, device: &Device, seed: u64) -> Self {
        let _lock = BUILD
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        device.seed(seed);
        QNet::build(shape, device)
    }

    fn build(shape: &NetShape, device: &Device) -> Self {
        let mut convs = Vec::new();
        let mut channels = IMAGE_CHANNELS;
        for &[out, kernel] in &shape.conv {
            convs.push(Conv2dConfig::new([channels, out], [kernel, kernel]).init(device));
            channels = out;
        }
        let mut widths = vec![shape.conv_output().unwrap_or(shape.obs_dim)];
        widths.extend(&shape.hidden);
        widths.push(shape.actions);
        let layers = widths
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        QNet {
            convs,
            pool: MaxPool2dConfig::new([2, 2]).init(),
            layers,
            activation: Relu::new(),
        }
    }

    /// `[batch, obs_dim] → [batch, actions]`
    pub fn forward(&self, states: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = states;
        if !self.convs.is_empty() {
            let [batch, dim] = x.dims();
            let side = ((dim / IMAGE_CHANNELS) as f64).sqrt().round() as usize;
            // [batch, 3, 64, 64] for the paper's network
            let mut image: Tensor<4> = x.reshape([batch, IMAGE_CHANNELS, side, side]);
            // conv 8×8 → [b, 4, 57, 57], pool → 28; conv 4×4 → [b, 8, 25, 25], pool → 12;
            // conv 2×2 → [b, 16, 11, 11], pool → [b, 16, 5, 5]
            for conv in &self.convs {
                image = self
                    .pool
                    .forward(self.activation.forward(conv.forward(image)));
            }
            x = image.flatten(1, 3); // [batch, 400]
        }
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

    /// Loads weights produced by [`QNet::to_bytes`] into a network of the same shape.
    pub fn load_bytes(self, bytes: &[u8]) -> Result<Self, String> {
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| format!("not a weights record: {e:?}"))?;
        self.try_load_record(record)
            .map_err(|e| format!("weights do not fit this network: {e:?}"))
    }
}

/// Greedy actions for a batch of states on an inference (non-autodiff) network.
pub fn greedy_actions(net: &QNet, states: &[f32], obs_dim: usize, device: &Device) -> Vec<usize> {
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
        NetShape::mlp(4, vec![8], 2)
    }

    #[test]
    fn weights_round_trip_through_bytes() {
        let device = Device::flex();
        let a = QNet::new(&shape(), &device);
        let b = QNet::new(&shape(), &device)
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
        let net = QNet::new(&shape(), &device);
        assert!(net.clone().load_bytes(&[7u8; 64]).is_err());
        assert!(net.clone().load_bytes(&[]).is_err());
        let other = QNet::new(&NetShape::mlp(4, vec![16], 2), &device);
        assert!(
            net.load_bytes(&other.to_bytes().unwrap()).is_err(),
            "a record of another shape must not load"
        );
    }

    #[test]
    fn the_papers_cnn_flattens_to_400_and_has_105k_parameters() {
        let shape = NetShape::paper_cnn();
        assert_eq!(shape.conv_output(), Ok(16 * 5 * 5));
        let device = Device::flex();
        let net = QNet::new(&shape, &device);
        // 772 + 520 + 528 (convolutions) + 102 656 (dense 400→256) + 771 (256→3).
        assert_eq!(net.num_params(), 105_247);
        let states = Tensor::<2>::from_data(
            TensorData::new(vec![0.5f32; 2 * 3 * 64 * 64], [2, 3 * 64 * 64]),
            &device,
        );
        assert_eq!(net.forward(states).dims(), [2, 3]);
        let again = QNet::new(&shape, &device)
            .load_bytes(&net.to_bytes().unwrap())
            .unwrap();
        let obs = vec![0.25f32; 3 * 64 * 64];
        assert_eq!(
            greedy_actions(&net, &obs, shape.obs_dim, &device),
            greedy_actions(&again, &obs, shape.obs_dim, &device)
        );
    }

    #[test]
    fn convolutions_that_do_not_fit_the_image_are_refused() {
        let mut shape = NetShape::paper_cnn();
        shape.obs_dim = 4;
        assert!(shape.conv_output().unwrap_err().contains("square"));
        let mut shape = NetShape::paper_cnn();
        shape.conv = vec![[4, 70]];
        assert!(shape.conv_output().unwrap_err().contains("does not fit"));
    }
}
