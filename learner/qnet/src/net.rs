//! The Q-networks. No networking here.

use crate::NetError;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{Initializer, Linear, LinearConfig, Relu};
use burn::optim::GradientsParams;
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;

use bpa_protocol::rng::Rng;

use crate::conv_stack::{self, ConvPass};
use crate::dense::first_max;
use crate::init::{glorot_param, torch_param};
use crate::shape::{IMAGE_CHANNELS, NetShape};
use bpa_protocol::dqn_config::Init;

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

impl QNet {
    /// A network of `shape` to load weights into (initial weights from seed 0).
    pub fn new(shape: &NetShape, device: &Device) -> Result<Self, NetError> {
        QNet::seeded(shape, device, 0)
    }

    /// Builds a network of `shape` whose initial weights depend on `seed` only, drawn from our
    /// own generator, never burn's global one: Keras's `Dense`/`Conv2D` defaults, glorot-uniform
    /// kernels and zero biases. Errors when the convolutions do not fit the observation.
    pub fn seeded(shape: &NetShape, device: &Device, seed: u64) -> Result<Self, NetError> {
        QNet::seeded_as(shape, device, seed, Init::GlorotUniform)
    }

    /// [`QNet::seeded`] with the initial weights of `init`: Keras's defaults, or torch's
    /// (weights and biases uniform in ±1/√fan_in, fan_in = inputs × receptive field).
    pub fn seeded_as(
        shape: &NetShape,
        device: &Device,
        seed: u64,
        init: Init,
    ) -> Result<Self, NetError> {
        let mut rng = Rng::new(seed);
        let mut convs = Vec::new();
        let mut channels = IMAGE_CHANNELS;
        for &[out, kernel] in &shape.conv {
            let mut conv = Conv2dConfig::new([channels, out], [kernel, kernel])
                .with_initializer(Initializer::Zeros)
                .init(device);
            // [out, in, k, k]; fans as Keras counts them: channels × receptive field.
            let field = kernel * kernel;
            let dims = [out, channels, kernel, kernel];
            match init {
                Init::GlorotUniform => {
                    conv.weight =
                        glorot_param(dims, channels * field, out * field, &mut rng, device);
                }
                Init::TorchDefault => {
                    conv.weight = torch_param(dims, channels * field, &mut rng, device);
                    conv.bias = Some(torch_param([out], channels * field, &mut rng, device));
                }
            }
            convs.push(conv);
            channels = out;
        }
        let mut widths = vec![shape.conv_output()?];
        widths.extend(&shape.hidden);
        widths.push(shape.actions);
        let mut layers = Vec::new();
        for w in widths.windows(2) {
            let mut layer = LinearConfig::new(w[0], w[1])
                .with_initializer(Initializer::Zeros)
                .init(device);
            // [inputs, units], as Keras stores a Dense kernel.
            match init {
                Init::GlorotUniform => {
                    layer.weight = glorot_param([w[0], w[1]], w[0], w[1], &mut rng, device);
                }
                Init::TorchDefault => {
                    layer.weight = torch_param([w[0], w[1]], w[0], &mut rng, device);
                    layer.bias = Some(torch_param([w[1]], w[0], &mut rng, device));
                }
            }
            layers.push(layer);
        }
        Ok(QNet {
            convs,
            pool: MaxPool2dConfig::new([2, 2]).init(),
            layers,
            activation: Relu::new(),
        })
    }

    /// `[batch, obs_dim] → [batch, actions]`, every layer in burn (the reference path: training
    /// and acting use [`QNet::forward_states`], whose convolutions are our own).
    pub fn forward(&self, states: Tensor<2>) -> Tensor<2> {
        if self.convs.is_empty() {
            return self.dense(states);
        }
        let [batch, dim] = states.dims();
        let side = ((dim / IMAGE_CHANNELS) as f64).sqrt().round() as usize;
        // Paper CNN: [b, 3, 64, 64]; conv 8×8 → [b, 4, 57, 57], pool → 28; conv 4×4 →
        // [b, 8, 25, 25], pool → 12; conv 2×2 → [b, 16, 11, 11], pool → [b, 16, 5, 5].
        let mut image: Tensor<4> = states.reshape([batch, IMAGE_CHANNELS, side, side]);
        for conv in &self.convs {
            image = self
                .pool
                .forward(self.activation.forward(conv.forward(image)));
        }
        self.forward_head(image)
    }

    /// Whether the network has convolutions (an image network) or is a plain MLP.
    pub fn has_convolutions(&self) -> bool {
        !self.convs.is_empty()
    }

    /// The dense layers, first to last (ReLU between them, none after the last).
    pub fn dense_layers(&self) -> &[Linear] {
        &self.layers
    }

    /// The dense layers from the convolutions' output (flattened: 400 values in the paper CNN).
    pub fn forward_head(&self, image: Tensor<4>) -> Tensor<2> {
        self.dense(image.flatten(1, 3))
    }

    /// The dense layers, ReLU between them.
    fn dense(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = self.activation.forward(x);
            }
        }
        x
    }

    /// Q-values of `states` (`[n × obs_dim]`, flat) on `device`: the same function as
    /// [`QNet::forward`], with the convolutions computed by our kernels ([`conv_stack`]).
    pub fn forward_states(
        &self,
        states: &[f32],
        obs_dim: usize,
        device: &Device,
    ) -> Result<Tensor<2>, NetError> {
        let n = whole_states(states, obs_dim)?;
        match self.conv_pass(states, obs_dim)? {
            Some(pass) => Ok(self.forward_head(Tensor::<4>::from_data(
                TensorData::new(pass.values, pass.dims),
                device,
            ))),
            None => Ok(self.dense(Tensor::<2>::from_data(
                TensorData::new(states.to_vec(), [n, obs_dim]),
                device,
            ))),
        }
    }

    /// The convolution blocks of an image network run on `states` by our kernels (`None`: an
    /// MLP); [`QNet::add_conv_grads`] takes a gradient back through it.
    pub fn conv_pass(&self, states: &[f32], obs_dim: usize) -> Result<Option<ConvPass>, NetError> {
        let n = whole_states(states, obs_dim)?;
        Ok(self
            .conv_layers(obs_dim)?
            .map(|layers| conv_stack::forward(layers, states, n)))
    }

    /// The convolution blocks read out of the module, for observations of `obs_dim` values;
    /// `None` for a network without any.
    pub fn conv_layers(
        &self,
        obs_dim: usize,
    ) -> Result<Option<Vec<conv_stack::ConvLayer>>, NetError> {
        if self.convs.is_empty() {
            return Ok(None);
        }
        conv_stack::layers(&self.convs, obs_dim).map(Some)
    }

    /// Registers every convolution's kernel and bias gradient in `grads`, from the `pass` over
    /// `states` and the gradient `dout` of its output (the convolutions are outside burn's graph).
    pub fn add_conv_grads(
        &self,
        pass: &ConvPass,
        states: &[f32],
        dout: &[f32],
        grads: &mut GradientsParams,
        device: &Device,
    ) -> Result<(), NetError> {
        for (layer, dw, db) in pass.gradients(states, dout)? {
            grads.register(
                layer.weight_id,
                Tensor::<4>::from_data(TensorData::new(dw, layer.weight_dims), device),
            );
            if let Some(id) = layer.bias_id {
                let channels = db.len();
                grads.register(
                    id,
                    Tensor::<1>::from_data(TensorData::new(db, [channels]), device),
                );
            }
        }
        Ok(())
    }

    /// The weights as bytes (burnpack), for the wire and for checkpoints.
    pub fn to_bytes(&self) -> Result<Vec<u8>, NetError> {
        let bytes = self
            .clone()
            .into_record()
            .into_bytes()
            .map_err(|e| NetError::Record(format!("{e:?}")))?;
        Ok(bytes.to_vec())
    }

    /// Loads weights produced by [`QNet::to_bytes`] into a network of the same shape.
    pub fn load_bytes(self, bytes: &[u8]) -> Result<Self, NetError> {
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
            .map_err(|e| NetError::Record(format!("not a weights record: {e:?}")))?;
        self.try_load_record(record)
            .map_err(|e| NetError::Record(format!("weights do not fit this network: {e:?}")))
    }
}

/// The number of `obs_dim`-value states in `states`, or why it is not whole.
fn whole_states(states: &[f32], obs_dim: usize) -> Result<usize, NetError> {
    if obs_dim == 0 || states.is_empty() || !states.len().is_multiple_of(obs_dim) {
        return Err(NetError::Shape(format!(
            "{} values are not a whole number of {obs_dim}-value states",
            states.len()
        )));
    }
    Ok(states.len() / obs_dim)
}

/// Greedy actions for a batch of states (`[n × obs_dim]`, flat) on an inference (non-autodiff)
/// network; the first maximum wins, as numpy's argmax.
pub fn greedy_actions(
    net: &QNet,
    states: &[f32],
    obs_dim: usize,
    device: &Device,
) -> Result<Vec<usize>, NetError> {
    let n = whole_states(states, obs_dim)?;
    let q = net.forward_states(states, obs_dim, device)?; // [n, actions]
    let actions = q.dims()[1];
    let values: Vec<f32> = q
        .into_data()
        .try_into_vec()
        .map_err(|e| NetError::Tensor(format!("reading Q-values: {e:?}")))?;
    if actions == 0 || values.len() != n * actions {
        return Err(NetError::Shape(format!(
            "{} Q-values for {n} states",
            values.len()
        )));
    }
    Ok(values.chunks(actions).map(first_max).collect())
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
        let a = QNet::new(&shape(), &device).unwrap();
        let b = QNet::new(&shape(), &device)
            .unwrap()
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
        let net = QNet::new(&shape(), &device).unwrap();
        assert!(net.clone().load_bytes(&[7u8; 64]).is_err());
        assert!(net.clone().load_bytes(&[]).is_err());
        let other = QNet::new(&NetShape::mlp(4, vec![16], 2), &device).unwrap();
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
        let net = QNet::new(&shape, &device).unwrap();
        // 772 + 520 + 528 (convolutions) + 102 656 (dense 400→256) + 771 (256→3).
        assert_eq!(net.num_params(), 105_247);
        let states = Tensor::<2>::from_data(
            TensorData::new(vec![0.5f32; 2 * 3 * 64 * 64], [2, 3 * 64 * 64]),
            &device,
        );
        assert_eq!(net.forward(states).dims(), [2, 3]);
        let again = QNet::new(&shape, &device)
            .unwrap()
            .load_bytes(&net.to_bytes().unwrap())
            .unwrap();
        let obs = vec![0.25f32; 3 * 64 * 64];
        assert_eq!(
            greedy_actions(&net, &obs, shape.obs_dim, &device).unwrap(),
            greedy_actions(&again, &obs, shape.obs_dim, &device).unwrap()
        );
    }

    #[test]
    fn our_convolutions_give_burns_q_values_and_gradients() {
        let shape = NetShape::paper_cnn();
        let device = Device::flex().autodiff();
        let net = QNet::seeded(&shape, &device, 3).unwrap();
        let n = 3;
        let states: Vec<f32> = (0..n * shape.obs_dim)
            .map(|i| ((i * 7919) % 256) as f32 / 255.0)
            .collect();
        let close = |a: &[f32], b: &[f32], what: &str| {
            let scale = b.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() <= 1e-4 * scale, "{what}: {x} against {y}");
            }
        };
        // burn all the way
        let x =
            Tensor::<2>::from_data(TensorData::new(states.clone(), [n, shape.obs_dim]), &device);
        let q_burn = net.forward(x);
        let mut g_burn = q_burn.clone().sum().backward();
        let p_burn = GradientsParams::from_module(&mut g_burn, &net);
        // ours for the convolutions
        let pass = net.conv_pass(&states, shape.obs_dim).unwrap().unwrap();
        let first =
            Tensor::<4>::from_data(TensorData::new(pass.values.clone(), pass.dims), &device)
                .require_grad();
        let q_ours = net.forward_head(first.clone());
        let mut g_ours = q_ours.clone().sum().backward();
        let mut p_ours = GradientsParams::from_module(&mut g_ours, &net);
        let dout: Vec<f32> = first
            .grad(&g_ours)
            .unwrap()
            .into_data()
            .try_into_vec()
            .unwrap();
        net.add_conv_grads(&pass, &states, &dout, &mut p_ours, &device.clone().inner())
            .unwrap();
        let vec = |t: Tensor<2>| t.into_data().try_into_vec::<f32>().unwrap();
        close(&vec(q_ours), &vec(q_burn), "Q-values");
        for (i, conv) in net.convs.iter().enumerate() {
            let grad = |p: &GradientsParams| -> Vec<f32> {
                p.get::<4>(conv.weight.id)
                    .unwrap()
                    .into_data()
                    .try_into_vec()
                    .unwrap()
            };
            close(
                &grad(&p_ours),
                &grad(&p_burn),
                &format!("kernel gradient {i}"),
            );
            let bias = conv.bias.as_ref().unwrap().id;
            let bias_grad = |p: &GradientsParams| -> Vec<f32> {
                p.get::<1>(bias)
                    .unwrap()
                    .into_data()
                    .try_into_vec()
                    .unwrap()
            };
            close(
                &bias_grad(&p_ours),
                &bias_grad(&p_burn),
                &format!("bias gradient {i}"),
            );
        }
        let last = net.layers[1].weight.id;
        let dense = |p: &GradientsParams| -> Vec<f32> {
            p.get::<2>(last)
                .unwrap()
                .into_data()
                .try_into_vec()
                .unwrap()
        };
        close(
            &dense(&p_ours),
            &dense(&p_burn),
            "the last layer's gradient",
        );
    }

    #[test]
    fn a_seeded_network_is_the_same_on_eight_threads_at_once() {
        let shape = NetShape::mlp(4, vec![24, 24], 2);
        // The weights themselves (a record's bytes also carry parameter ids, which differ).
        struct Weights(Vec<Vec<f32>>);
        impl burn::module::ModuleVisitor for Weights {
            fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
                self.0.push(param.val().into_data().try_into_vec().unwrap());
            }
        }
        let weights = |seed: u64| {
            let mut w = Weights(Vec::new());
            QNet::seeded(&shape, &Device::flex(), seed)
                .unwrap()
                .visit(&mut w);
            w.0
        };
        let alone = weights(42);
        let together: Vec<Vec<Vec<f32>>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..8).map(|_| s.spawn(|| weights(42))).collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for w in together {
            assert!(w == alone, "a seeded build depends on nothing but its seed");
        }
        assert!(weights(43) != alone, "another seed gives other weights");
    }

    #[test]
    fn kernels_are_glorot_uniform_and_biases_zero() {
        let shape = NetShape::mlp(4, vec![24, 24], 2);
        let net = QNet::seeded(&shape, &Device::flex(), 7).unwrap();
        for (layer, (fan_in, fan_out)) in net.layers.iter().zip([(4, 24), (24, 24), (24, 2)]) {
            let limit = (6.0f32 / (fan_in + fan_out) as f32).sqrt();
            let w: Vec<f32> = layer.weight.val().into_data().try_into_vec().unwrap();
            assert_eq!(w.len(), fan_in * fan_out);
            assert!(w.iter().all(|v| v.abs() <= limit), "inside ±{limit}");
            let spread = w.iter().fold(0f32, |m, v| m.max(v.abs()));
            assert!(spread > 0.7 * limit, "fills the range: {spread} of {limit}");
            let b: Vec<f32> = layer
                .bias
                .as_ref()
                .unwrap()
                .val()
                .into_data()
                .try_into_vec()
                .unwrap();
            assert!(b.iter().all(|v| *v == 0.0));
        }
    }

    #[test]
    fn a_batch_that_is_not_whole_states_is_an_error() {
        let device = Device::flex();
        let net = QNet::new(&shape(), &device).unwrap();
        assert!(greedy_actions(&net, &[0.1, 0.2, 0.3], 4, &device).is_err());
        assert!(greedy_actions(&net, &[], 4, &device).is_err());
        assert_eq!(
            greedy_actions(&net, &[0.0; 8], 4, &device).unwrap().len(),
            2
        );
    }

    #[test]
    fn convolutions_that_do_not_fit_the_image_are_refused() {
        let mut shape = NetShape::paper_cnn();
        shape.obs_dim = 4;
        assert!(
            matches!(shape.conv_output(), Err(crate::NetError::Shape(m)) if m.contains("square"))
        );
        let mut shape = NetShape::paper_cnn();
        shape.conv = vec![[4, 70]];
        assert!(
            matches!(shape.conv_output(), Err(crate::NetError::Shape(m)) if m.contains("does not fit"))
        );
        assert!(QNet::new(&shape, &Device::flex()).is_err());
    }
}
