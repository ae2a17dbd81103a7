//! An image network's convolution blocks (each a valid convolution, ReLU and a 2×2 max-pool) run
//! by our kernels ([`crate::conv_kernels`]), outside burn's graph. The observation needs no gradient, so
//! the whole stack can be: its output enters burn's graph as a leaf, burn differentiates the dense
//! layers, and [`ConvPass::gradients`] takes that leaf's gradient back through the stack to every
//! kernel and bias.

use crate::NetError;
use burn::module::ParamId;
use burn::nn::conv::Conv2d;
use burn::prelude::*;

use crate::conv_kernels::{self as kernels, ConvGeometry};
use crate::{conv_grad, conv_reuse};

/// One convolution block's geometry and parameters, read out of the module.
#[derive(Debug, Clone)]
pub struct ConvLayer {
    /// Its sizes.
    pub geometry: ConvGeometry,
    weight: Vec<f32>,
    bias: Vec<f32>,
    /// burn's id of the kernel parameter.
    pub weight_id: ParamId,
    /// The kernel's dimensions `[out, in, k, k]`.
    pub weight_dims: [usize; 4],
    /// burn's id of the bias parameter, if any.
    pub bias_id: Option<ParamId>,
}

/// The layers of `convs` for an observation of `obs_dim` values (a square image).
pub fn layers(convs: &[Conv2d], obs_dim: usize) -> Result<Vec<ConvLayer>, NetError> {
    let read = |t: Tensor<1>| {
        t.into_data()
            .try_into_vec::<f32>()
            .map_err(|e| NetError::Tensor(format!("reading a convolution's parameters: {e:?}")))
    };
    let mut out = Vec::with_capacity(convs.len());
    let mut side = 0;
    for (i, conv) in convs.iter().enumerate() {
        let dims @ [channels_out, channels_in, kernel, _] = conv.weight.dims();
        if i == 0 {
            side = ((obs_dim / channels_in) as f64).sqrt().round() as usize;
            if channels_in * side * side != obs_dim {
                return Err(NetError::Shape(format!(
                    "{obs_dim} values are not a {channels_in}-channel square image"
                )));
            }
        }
        if kernel > side {
            return Err(NetError::Shape(format!(
                "a {kernel}×{kernel} convolution does not fit a {side}×{side} map"
            )));
        }
        let geometry = ConvGeometry {
            in_channels: channels_in,
            out_channels: channels_out,
            kernel,
            side,
        };
        out.push(ConvLayer {
            geometry,
            weight: read(conv.weight.val().flatten(0, 3))?,
            bias: match &conv.bias {
                Some(b) => read(b.val())?,
                None => vec![0.0; channels_out],
            },
            weight_id: conv.weight.id,
            weight_dims: dims,
            bias_id: conv.bias.as_ref().map(|b| b.id),
        });
        side = kernels::pooled_side(&geometry);
    }
    Ok(out)
}

/// One block's gradients: its layer, the kernel's and the bias's.
pub type LayerGradients<'a> = (&'a ConvLayer, Vec<f32>, Vec<f32>);

/// What a forward pass through the stack leaves for its backward pass.
pub struct ConvPass {
    /// The last block's output, `[n, channels, side, side]`.
    pub values: Vec<f32>,
    /// Its dimensions.
    pub dims: [usize; 4],
    layers: Vec<ConvLayer>,
    /// The input of every block after the first (the first one's is the observation).
    inputs: Vec<Vec<f32>>,
    /// Per block: the pool's winners (see [`kernels::relu_pool`]).
    winners: Vec<Vec<u32>>,
}

/// Batches at least this large are computed against a reference image ([`conv_reuse`]): the
/// reference's pass costs one sample's, which a batch of frames that share a background repays.
const REUSE_FROM_BATCH: usize = 4;

/// Runs `states` (`n` observations) through `layers`.
pub fn forward(layers: Vec<ConvLayer>, states: &[f32], n: usize) -> ConvPass {
    let mut inputs = Vec::with_capacity(layers.len().saturating_sub(1));
    let mut winners = Vec::with_capacity(layers.len());
    let mut current: Option<Vec<f32>> = None;
    let mut reference = (n >= REUSE_FROM_BATCH && !states.is_empty())
        .then(|| conv_reuse::reference_of(states, n, states.len() / n));
    for layer in &layers {
        let x = current.as_deref().unwrap_or(states);
        let g = &layer.geometry;
        let (pooled, won) = match reference.take() {
            Some(r) => {
                let out = conv_reuse::forward_pool_reusing(g, x, &layer.weight, &layer.bias, &r);
                reference = Some(out.reference);
                (out.values, out.winners)
            }
            None => kernels::relu_pool(g, &kernels::forward(g, x, &layer.weight, &layer.bias)),
        };
        if let Some(previous) = current.take() {
            inputs.push(previous);
        }
        winners.push(won);
        current = Some(pooled);
    }
    let last = layers.last().map(|l| l.geometry);
    let (channels, side) = last.map_or((0, 0), |g| (g.out_channels, kernels::pooled_side(&g)));
    ConvPass {
        values: current.unwrap_or_default(),
        dims: [n, channels, side, side],
        layers,
        inputs,
        winners,
    }
}

impl ConvPass {
    /// Every block's (layer, kernel gradient, bias gradient), from the gradient `dout` of the
    /// stack's output; `states` is the observation the pass ran on.
    pub fn gradients(
        &self,
        states: &[f32],
        dout: &[f32],
    ) -> Result<Vec<LayerGradients<'_>>, NetError> {
        if dout.len() != self.values.len() {
            return Err(NetError::Shape(format!(
                "{} gradient values for {} outputs of the convolutions",
                dout.len(),
                self.values.len()
            )));
        }
        let mut grads = Vec::with_capacity(self.layers.len());
        let mut dpooled = dout.to_vec();
        for (i, layer) in self.layers.iter().enumerate().rev() {
            let g = &layer.geometry;
            let x = if i == 0 { states } else { &self.inputs[i - 1] };
            let (dw, db) = conv_grad::weight_grad(g, x, &dpooled, &self.winners[i]);
            if i > 0 {
                dpooled = conv_grad::input_grad(g, &dpooled, &self.winners[i], &layer.weight);
            }
            grads.push((layer, dw, db));
        }
        Ok(grads)
    }
}

/// The stack for one state at a time, as an actor acts: each block keeps the last input it saw
/// and its output, and recomputes only the rows and blocks of columns that see a value the new
/// input does not share with the last one ([`conv_reuse::changed_part`]). Between two steps of
/// a navigation episode only the pixels around the robot change. Every output value is the one
/// a whole pass gives, to the bit; new weights need a new cache.
#[derive(Debug, Clone)]
pub struct FrameCache {
    layers: Vec<ConvLayer>,
    /// Per block: its kernels grouped for the forward kernel.
    grouped: Vec<Vec<f32>>,
    /// Per block: the last input (empty before the first state) and its convolution's output.
    last: Vec<(Vec<f32>, Vec<f32>)>,
    padded: Vec<f32>,
}

impl FrameCache {
    /// A cache for `layers` (no state seen yet).
    pub fn new(layers: Vec<ConvLayer>) -> Self {
        let grouped = layers
            .iter()
            .map(|l| kernels::group_weights(&l.geometry, &l.weight))
            .collect();
        let last = layers
            .iter()
            .map(|l| (Vec::new(), vec![0.0; l.geometry.output_len()]))
            .collect();
        FrameCache {
            layers,
            grouped,
            last,
            padded: Vec::new(),
        }
    }

    /// The stack's output for one state (`[channels, side, side]` of the last block, pooled).
    pub fn forward(&mut self, state: &[f32]) -> Vec<f32> {
        let mut current = state.to_vec();
        for ((layer, grouped), (input, output)) in
            self.layers.iter().zip(&self.grouped).zip(&mut self.last)
        {
            let g = &layer.geometry;
            let part = if input.len() == current.len() {
                conv_reuse::changed_part(g, &current, input)
            } else {
                Some(g.whole())
            };
            if let Some(part) = part {
                kernels::pad_sample(g, &current, &mut self.padded);
                kernels::forward_sample(g, &self.padded, grouped, &layer.bias, part, output);
                input.clone_from(&current);
            }
            current = kernels::relu_pool(g, output).0;
        }
        current
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::QNet;
    use crate::shape::NetShape;

    #[test]
    fn the_frame_cache_gives_a_whole_passs_bits_as_the_robot_moves() {
        let shape = NetShape::paper_cnn();
        let net = QNet::seeded(&shape, &Default::default(), 7).unwrap();
        let layers = || net.conv_layers(shape.obs_dim).unwrap().unwrap();
        let mut cache = FrameCache::new(layers());
        let side = 64;
        let background: Vec<f32> = (0..shape.obs_dim)
            .map(|i| ((i * 31) % 89) as f32 / 89.0)
            .collect();
        // a 6 × 6 "robot" walking right and down, then a frame that shares nothing, then the
        // background again
        let mut frames: Vec<Vec<f32>> = (0..12)
            .map(|t| {
                let mut f = background.clone();
                for c in 0..3 {
                    for r in 10 + 3 * t..16 + 3 * t {
                        for col in 5 + 4 * t..11 + 4 * t {
                            f[(c * side + r) * side + col] = 1.0 - c as f32 * 0.3;
                        }
                    }
                }
                f
            })
            .collect();
        frames.push(background.iter().map(|v| 1.0 - v).collect());
        frames.push(background.clone());
        frames.push(background.clone());
        for (t, frame) in frames.iter().enumerate() {
            let whole = forward(layers(), frame, 1).values;
            assert_eq!(cache.forward(frame), whole, "frame {t}");
        }
    }
}
