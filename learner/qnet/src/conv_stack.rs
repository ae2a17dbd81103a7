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

/// One convolution block's geometry and parameters, read out of the module.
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
    n: usize,
}

/// Runs `states` (`n` observations) through `layers`.
pub fn forward(layers: Vec<ConvLayer>, states: &[f32], n: usize) -> ConvPass {
    let mut inputs = Vec::with_capacity(layers.len().saturating_sub(1));
    let mut winners = Vec::with_capacity(layers.len());
    let mut current: Option<Vec<f32>> = None;
    for layer in &layers {
        let x = current.as_deref().unwrap_or(states);
        let y = kernels::forward(&layer.geometry, x, &layer.weight, &layer.bias);
        let (pooled, won) = kernels::relu_pool(&layer.geometry, &y);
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
        n,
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
            let dy = kernels::unpool(g, self.n, &dpooled, &self.winners[i]);
            let x = if i == 0 { states } else { &self.inputs[i - 1] };
            let (dw, db) = kernels::weight_grad(g, x, &dy);
            if i > 0 {
                dpooled = kernels::input_grad(g, &dy, &layer.weight);
            }
            grads.push((layer, dw, db));
        }
        Ok(grads)
    }
}
