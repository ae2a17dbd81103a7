//! Initial weights from our own seeded generator (never burn's global one, which threads share):
//! Keras's glorot-uniform kernels with zero biases, or torch's default layers.

use burn::module::Param;
use burn::prelude::*;

use bpa_protocol::rng::Rng;

/// Glorot (Xavier) uniform, Keras's default kernel initialiser: `U(-l, l)` with
/// `l = sqrt(6 / (fan_in + fan_out))`, drawn in the tensor's row-major order.
pub fn glorot_uniform(n: usize, fan_in: usize, fan_out: usize, rng: &mut Rng) -> Vec<f32> {
    let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
    (0..n).map(|_| rng.uniform(-limit, limit) as f32).collect()
}

/// A parameter of `shape` drawn by [`glorot_uniform`].
pub fn glorot_param<const D: usize>(
    shape: [usize; D],
    fan_in: usize,
    fan_out: usize,
    rng: &mut Rng,
    device: &Device,
) -> Param<Tensor<D>> {
    let n = shape.iter().product();
    let values = glorot_uniform(n, fan_in, fan_out, rng);
    Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), device))
}

/// torch's default for `nn.Linear` and `nn.Conv2d` weights (`kaiming_uniform_(a=√5)`) and
/// biases alike: `U(-b, b)` with `b = 1/√fan_in`.
pub fn torch_uniform(n: usize, fan_in: usize, rng: &mut Rng) -> Vec<f32> {
    let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
    (0..n).map(|_| rng.uniform(-bound, bound) as f32).collect()
}

/// A parameter of `shape` drawn by [`torch_uniform`].
pub fn torch_param<const D: usize>(
    shape: [usize; D],
    fan_in: usize,
    rng: &mut Rng,
    device: &Device,
) -> Param<Tensor<D>> {
    let n = shape.iter().product();
    let values = torch_uniform(n, fan_in, rng);
    Param::from_tensor(Tensor::from_data(TensorData::new(values, shape), device))
}
