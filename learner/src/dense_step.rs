//! A plain MLP's gradient step on plain arrays, outside burn's autodiff graph.
//!
//! For a network without convolutions, [`crate::dqn::Dqn`] keeps a copy of the online and target
//! networks' dense layers here ([`FlatMlp`]) and runs the update itself: the forward pass keeping
//! each layer's output, the loss's gradient, the backward pass, the optimiser's step on the
//! copied values. The values are written into burn's module when it is read ([`FlatMlp::write_into`],
//! same parameter ids, so checkpoints, published weights and the optimiser's moments are what
//! they were).
//!
//! It computes what burn computes, in the same order: every matrix product is the `gemm` call
//! burn's flex backend makes (a transposed operand as strides, not a copy) or, over a ReLU's
//! output, [`crate::relu_product`]'s, which forms the same sums; a bias is added after its product, a bias's gradient is a column sum in row order,
//! ReLU passes a gradient where its output is above zero, and the losses' gradients take burn's
//! arithmetic (`tests`: the same weights to the bit after a run of updates). What it leaves out
//! is burn's per-operation cost: on the Stable-Baselines3 settings (256-256, batch 64) the
//! graph, its tensors and their copies were about as much time as the products themselves
//! (`benches/RESULTS.md`).

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::prelude::*;

use bpa_protocol::plan::Loss;
use bpa_qnet::QNet;

use crate::adam::{FlatParam, with_values};
use crate::dqn_error::{DqnError, read_error};
use crate::{narrow_product, relu_product};

/// One dense layer: `out = x · weight + bias`, `weight` stored `[inputs × units]` as burn keeps it.
#[derive(Debug, Clone)]
struct FlatLayer {
    inputs: usize,
    units: usize,
    weight: Vec<f32>,
    bias: Vec<f32>,
    weight_id: ParamId,
    bias_id: Option<ParamId>,
}

/// The dense layers of an MLP [`QNet`] (ReLU between them, none after the last) as plain arrays.
#[derive(Debug, Clone)]
pub(crate) struct FlatMlp {
    layers: Vec<FlatLayer>,
}

/// A forward pass's layer outputs, kept for the backward pass (buffers reused between steps).
#[derive(Debug, Default)]
pub(crate) struct Pass {
    rows: usize,
    input: Vec<f32>,
    /// Each layer's output, after its ReLU (none after the last).
    outputs: Vec<Vec<f32>>,
    /// The backward pass's scratch: the gradient at the current layer's output and input.
    grad_out: Vec<f32>,
    grad_in: Vec<f32>,
    /// A transposed operand, and a product to transpose.
    transposed: Vec<f32>,
    product: Vec<f32>,
    /// A gradient's columns that are not all zero, and those columns side by side.
    live: Vec<usize>,
    compact: Vec<f32>,
    /// [`input_gradient`]'s buffers.
    over_live: OverLive,
}

/// The buffers of a layer's input gradient over the live units only: the live units of the
/// layer below, `dz`'s live columns side by side (transposed), the weights between the two
/// sets, and the gradient's live columns (transposed).
#[derive(Debug, Default)]
struct OverLive {
    inputs: Vec<usize>,
    dz_t: Vec<f32>,
    weights: Vec<f32>,
    dx_t: Vec<f32>,
}

/// A gradient for each parameter of a [`FlatMlp`], layer by layer.
#[derive(Debug, Default)]
pub(crate) struct Grads {
    layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl FlatMlp {
    /// A copy of `net`'s dense layers; `None` for a network with convolutions (its update stays
    /// in burn's graph with our convolution kernels beside it).
    pub(crate) fn of(net: &QNet) -> Result<Option<Self>, DqnError> {
        if net.has_convolutions() {
            return Ok(None);
        }
        let mut layers = Vec::new();
        for linear in net.dense_layers() {
            let [inputs, units] = linear.weight.dims();
            let weight: Vec<f32> = linear
                .weight
                .val()
                .into_data()
                .try_into_vec()
                .map_err(read_error("a dense layer's weights"))?;
            let bias: Vec<f32> = match &linear.bias {
                Some(b) => b
                    .val()
                    .into_data()
                    .try_into_vec()
                    .map_err(read_error("a dense layer's biases"))?,
                None => vec![0.0; units],
            };
            layers.push(FlatLayer {
                inputs,
                units,
                weight,
                bias,
                weight_id: linear.weight.id,
                bias_id: linear.bias.as_ref().map(|b| b.id),
            });
        }
        Ok((!layers.is_empty()).then_some(FlatMlp { layers }))
    }

    /// The number of outputs (actions).
    pub(crate) fn outputs(&self) -> usize {
        self.layers.last().map_or(0, |l| l.units)
    }

    /// The forward pass of `rows` states (`[rows × inputs]`, flat), every layer's output kept in
    /// `pass`; returns the Q-values `[rows × outputs]`.
    pub(crate) fn forward<'p>(&self, states: &[f32], rows: usize, pass: &'p mut Pass) -> &'p [f32] {
        pass.rows = rows;
        pass.input.clear();
        pass.input.extend_from_slice(states);
        pass.outputs.resize_with(self.layers.len(), Vec::new);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            let (before, after) = pass.outputs.split_at_mut(l);
            let x = if l == 0 { &pass.input } else { &before[l - 1] };
            let out = &mut after[0];
            sized(out, rows * layer.units);
            // out = x · W, then + bias, as burn's `Linear` takes them; after the first layer, x
            // is a ReLU's output.
            if l == 0 || !relu_product::sums_like_gemm(layer.inputs) {
                product(
                    Operand::rows(out, layer.units),
                    Operand::rows(x, layer.inputs),
                    Operand::rows(&layer.weight, layer.units),
                    (rows, layer.units, layer.inputs),
                );
            } else if narrow_product::takes(layer.units) {
                relu_product::transpose(x, rows, layer.inputs, &mut pass.transposed);
                narrow_product::product_of_transposed(
                    &pass.transposed,
                    &layer.weight,
                    out,
                    (rows, layer.inputs, layer.units),
                );
            } else {
                relu_product::product(x, &layer.weight, out, (rows, layer.inputs, layer.units));
            }
            for row in out.chunks_exact_mut(layer.units) {
                for (o, &b) in row.iter_mut().zip(&layer.bias) {
                    *o += b;
                }
            }
            if l < last {
                for o in out.iter_mut() {
                    *o = o.max(0.0);
                }
            }
        }
        &pass.outputs[last]
    }

    /// The Q-values of `rows` states (`[rows × outputs]`).
    pub(crate) fn q_values(&self, states: &[f32], rows: usize) -> Vec<f32> {
        let mut pass = Pass::default();
        self.forward(states, rows, &mut pass);
        pass.outputs.pop().unwrap_or_default()
    }

    /// The backward pass of `pass` from `dq`, the loss's gradient at the Q-values: every
    /// parameter's gradient into `grads`.
    pub(crate) fn backward(&self, pass: &mut Pass, dq: &[f32], grads: &mut Grads) {
        let rows = pass.rows;
        grads
            .layers
            .resize_with(self.layers.len(), Default::default);
        pass.grad_out.clear();
        pass.grad_out.extend_from_slice(dq);
        for (l, layer) in self.layers.iter().enumerate().rev() {
            let x = if l == 0 {
                &pass.input
            } else {
                &pass.outputs[l - 1]
            };
            let dz = &pass.grad_out;
            // After the first layer, how sparse dz is: its nonzero values, and its columns that
            // are not all zero (a ReLU unit that was off for every row gives a zero column; most
            // of them are off for good). Both products below choose their way by these.
            let nonzero_dz = if l == 0 {
                0
            } else {
                relu_product::live_columns(dz, rows, layer.units, &mut pass.live);
                dz.len() - relu_product::zeros(dz)
            };
            let (dw, db) = &mut grads.layers[l];
            // dW = xᵀ · dz: xᵀ is x read column-wise (after the first layer, a ReLU's output
            // transposed, its zeros skipped).
            sized(dw, layer.inputs * layer.units);
            if l == 0 || !relu_product::sums_like_gemm(rows) {
                product(
                    Operand::rows(dw, layer.units),
                    Operand::columns(x, layer.inputs),
                    Operand::rows(dz, layer.units),
                    (layer.inputs, layer.units, rows),
                );
            } else if narrow_product::takes(layer.units) {
                // A few columns (the last layer's): x is already xᵀ transposed.
                narrow_product::product_of_transposed(x, dz, dw, (layer.inputs, rows, layer.units));
            } else {
                // Three ways to the same sums, of which the one with fewest multiply-adds is
                // taken: dz's zeros skipped (dzᵀ · x), or x's over dz's live columns, or x's over
                // all of them.
                let nonzero_x = x.len() - relu_product::zeros(x);
                let width = pass.live.len().div_ceil(8) * 8;
                if nonzero_dz * layer.inputs < nonzero_x * width.min(layer.units) {
                    // dWᵀ = dzᵀ · x (the same terms in the same order, each product's factors
                    // swapped), then transposed back.
                    relu_product::transpose(dz, rows, layer.units, &mut pass.transposed);
                    sized(&mut pass.product, layer.units * layer.inputs);
                    relu_product::product(
                        &pass.transposed,
                        x,
                        &mut pass.product,
                        (layer.units, rows, layer.inputs),
                    );
                    relu_product::transpose_into(&pass.product, layer.units, layer.inputs, dw);
                } else if width < layer.units {
                    // dW's live columns = xᵀ · dz's live columns (padded with zero ones to a
                    // multiple of 8), the rest zero: the same terms, less the zero ones.
                    relu_product::gather_columns(
                        dz,
                        (rows, layer.units),
                        &pass.live,
                        width,
                        &mut pass.compact,
                    );
                    relu_product::transpose(x, rows, layer.inputs, &mut pass.transposed);
                    sized(&mut pass.product, layer.inputs * width);
                    relu_product::product(
                        &pass.transposed,
                        &pass.compact,
                        &mut pass.product,
                        (layer.inputs, rows, width),
                    );
                    relu_product::scatter_columns(
                        &pass.product,
                        (layer.inputs, width),
                        &pass.live,
                        layer.units,
                        dw,
                    );
                } else {
                    relu_product::transpose(x, rows, layer.inputs, &mut pass.transposed);
                    relu_product::product(
                        &pass.transposed,
                        dz,
                        dw,
                        (layer.inputs, rows, layer.units),
                    );
                }
            }
            // The bias's gradient: dz summed over the rows, in row order.
            db.clear();
            db.resize(layer.units, 0.0);
            for row in dz.chunks_exact(layer.units) {
                for (s, &g) in db.iter_mut().zip(row) {
                    *s += g;
                }
            }
            if l == 0 {
                break;
            }
            // dx = dz · Wᵀ (dz is zero wherever this layer's ReLU was, or for the last layer
            // at every action not taken), then through the previous layer's ReLU.
            let dx = &mut pass.grad_in;
            sized(dx, rows * layer.inputs);
            if relu_product::sums_like_gemm(layer.units) {
                input_gradient(
                    layer,
                    (dz, x, rows),
                    (nonzero_dz, &pass.live),
                    (&mut pass.transposed, &mut pass.over_live),
                    dx,
                );
            } else {
                product(
                    Operand::rows(dx, layer.inputs),
                    Operand::rows(dz, layer.units),
                    Operand::columns(&layer.weight, layer.units),
                    (rows, layer.inputs, layer.units),
                );
            }
            for (g, &out) in dx.iter_mut().zip(&pass.outputs[l - 1]) {
                if !(out.is_nan() || out > 0.0) {
                    *g = 0.0;
                }
            }
            std::mem::swap(&mut pass.grad_out, &mut pass.grad_in);
        }
    }

    /// Every parameter with its gradient, in burn's visiting order (each layer's weight, then
    /// its bias), for the optimiser.
    pub(crate) fn params_with<'a>(&'a mut self, grads: &'a Grads) -> Vec<FlatParam<'a>> {
        let mut params = Vec::with_capacity(2 * self.layers.len());
        for (layer, (dw, db)) in self.layers.iter_mut().zip(&grads.layers) {
            params.push(FlatParam {
                id: layer.weight_id,
                values: &mut layer.weight,
                grad: dw,
            });
            if let Some(id) = layer.bias_id {
                params.push(FlatParam {
                    id,
                    values: &mut layer.bias,
                    grad: db,
                });
            }
        }
        params
    }

    /// `net` with these values in its dense layers (matched by parameter id).
    pub(crate) fn write_into(&self, net: QNet) -> QNet {
        let mut values = HashMap::with_capacity(2 * self.layers.len());
        for layer in &self.layers {
            values.insert(layer.weight_id, layer.weight.clone());
            if let Some(id) = layer.bias_id {
                values.insert(id, layer.bias.clone());
            }
        }
        net.map(&mut WriteValues(values))
    }
}

impl Grads {
    /// The sum of every gradient's squares, each parameter's as [`crate::grad_clip::squared_sum`]
    /// takes it and the parameters added in burn's visiting order ([`crate::grad_clip`]'s
    /// arithmetic).
    pub(crate) fn squared_norm(&self) -> f64 {
        self.layers
            .iter()
            .flat_map(|(dw, db)| [dw, db])
            .map(|g| crate::grad_clip::squared_sum(g))
            .sum()
    }

    /// Multiplies every gradient by `scale`.
    pub(crate) fn scale(&mut self, scale: f32) {
        for (dw, db) in &mut self.layers {
            for g in dw.iter_mut().chain(db.iter_mut()) {
                *g *= scale;
            }
        }
    }
}

/// Replaces the values of the parameters it holds, keeping each one's id and flags.
struct WriteValues(HashMap<ParamId, Vec<f32>>);

impl ModuleMapper for WriteValues {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(values) = self.0.remove(&param.id) else {
            return param;
        };
        let (id, tensor, mapper) = param.consume();
        with_values(id, tensor, mapper, values)
    }
}

/// The gradient at a hidden layer's input before the ReLU below it, `dx = dz · Wᵀ` over
/// `rows`, given how many of `dz`'s values are nonzero and `live`, its columns that are not all
/// zero. Of the two ways to the same
/// sums, the one that should take less time is taken: over every column, skipping `dz`'s zeros,
/// on the transposed weight; or, with [`crate::dense_columns`], only between `dz`'s live columns
/// and the live units of the layer below (`x`'s columns not all zero: the others' gradient is
/// zeroed by their ReLU), every term, about twice as fast a multiply-add (its operand stays in
/// the first-level cache). Columns of `dx` outside the live units are zero.
fn input_gradient(
    layer: &FlatLayer,
    (dz, x, rows): (&[f32], &[f32], usize),
    (nonzero_dz, live): (usize, &[usize]),
    (transposed, over): (&mut Vec<f32>, &mut OverLive),
    dx: &mut [f32],
) {
    let (inputs, units) = (layer.inputs, layer.units);
    if rows == 0 {
        return;
    }
    relu_product::live_columns(x, rows, inputs, &mut over.inputs);
    if live.len() * over.inputs.len() * rows >= 2 * nonzero_dz * inputs {
        relu_product::transpose(&layer.weight, inputs, units, transposed);
        relu_product::product(dz, transposed, dx, (rows, units, inputs));
        return;
    }
    let (k, m) = (live.len(), over.inputs.len());
    // dz's live columns, transposed: [k × rows].
    relu_product::gather_columns(dz, (rows, units), live, k, transposed);
    relu_product::transpose(transposed, rows, k, &mut over.dz_t);
    // W between the live units below (rows of W) and dz's live columns: [m × k].
    over.weights.clear();
    for &i in &over.inputs {
        let row = &layer.weight[i * units..(i + 1) * units];
        over.weights.extend(live.iter().map(|&j| row[j]));
    }
    sized(&mut over.dx_t, m * rows);
    crate::dense_columns::product_into_transposed(
        &over.dz_t,
        &over.weights,
        &mut over.dx_t,
        (rows, k, m),
    );
    // Back to rows of the batch, each live unit's column in its place.
    relu_product::transpose(&over.dx_t, m, rows, transposed);
    relu_product::scatter_columns(transposed, (rows, m), &over.inputs, inputs, dx);
}

/// `buffer` with `len` values, for a product to overwrite: its old values are left (no zeroing).
fn sized(buffer: &mut Vec<f32>, len: usize) {
    buffer.resize(len, 0.0);
}

/// A matrix operand: its values and the strides of its rows and columns.
struct Operand<T> {
    values: T,
    row_stride: usize,
    column_stride: usize,
}

impl<T> Operand<T> {
    /// A row-major matrix of `columns` columns.
    fn rows(values: T, columns: usize) -> Self {
        Operand {
            values,
            row_stride: columns,
            column_stride: 1,
        }
    }

    /// The transpose of a row-major matrix of `columns` columns.
    fn columns(values: T, columns: usize) -> Self {
        Operand {
            values,
            row_stride: 1,
            column_stride: columns,
        }
    }
}

/// Whether an `m × n` operand fits in `len` values.
fn fits<T>(op: &Operand<T>, m: usize, n: usize, len: usize) -> bool {
    m == 0 || n == 0 || (m - 1) * op.row_stride + (n - 1) * op.column_stride < len
}

/// `dst[m × n] = lhs[m × k] · rhs[k × n]`, one single-threaded `gemm` call (burn's flex backend
/// makes the same call for these sizes).
fn product(
    dst: Operand<&mut Vec<f32>>,
    lhs: Operand<&Vec<f32>>,
    rhs: Operand<&Vec<f32>>,
    (m, n, k): (usize, usize, usize),
) {
    assert!(
        fits(&dst, m, n, dst.values.len())
            && fits(&lhs, m, k, lhs.values.len())
            && fits(&rhs, k, n, rhs.values.len()),
        "a matrix product's operands do not fit their shapes"
    );
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: each operand holds every index its strides reach (checked above), `dst` is a
    // buffer of its own (a `&mut`, so neither operand aliases it), and `read_dst = false` with
    // β = 1 writes dst = lhs · rhs.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.values.as_mut_ptr(),
            dst.column_stride as isize,
            dst.row_stride as isize,
            false,
            lhs.values.as_ptr(),
            lhs.column_stride as isize,
            lhs.row_stride as isize,
            rhs.values.as_ptr(),
            rhs.column_stride as isize,
            rhs.row_stride as isize,
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// The loss of `q` (`[rows × actions]`) against `targets` and its gradient at every Q-value, as
/// burn's `MseLoss` / `HuberLoss` (δ 1) with mean reduction compute them: on the taken action
/// only (`actions` given: one target per row) or on every output.
pub(crate) fn loss_and_gradient(
    loss: Loss,
    q: &[f32],
    outputs: usize,
    actions: Option<&[i64]>,
    targets: &[f32],
) -> (f32, Vec<f32>) {
    let mut dq = vec![0.0f32; q.len()];
    // The (prediction, target, where its gradient goes) pairs the loss is taken over.
    let pairs: Vec<(f32, f32, usize)> = match actions {
        Some(actions) => actions
            .iter()
            .zip(targets)
            .enumerate()
            .map(|(row, (&a, &y))| {
                let at = row * outputs + (a.max(0) as usize).min(outputs.saturating_sub(1));
                (q[at], y, at)
            })
            .collect(),
        None => q
            .iter()
            .zip(targets)
            .enumerate()
            .map(|(at, (&p, &y))| (p, y, at))
            .collect(),
    };
    // burn's mean: the gradient 1/n (rounded once to f32) at every element.
    let inv_n = (1.0f64 / pairs.len().max(1) as f64) as f32;
    let mut sum = 0.0f32;
    for &(p, y, at) in &pairs {
        match loss {
            Loss::Mse => {
                let diff = p - y;
                sum += diff * diff;
                dq[at] = inv_n * (2.0 * diff);
            }
            Loss::Huber => {
                let r = y - p;
                if r.abs() > 1.0 {
                    sum += r.clamp(-1.0, 1.0) * r - 0.5;
                    dq[at] = -(inv_n * r.clamp(-1.0, 1.0));
                } else {
                    sum += r * r * 0.5;
                    dq[at] = -(inv_n * r);
                }
            }
        }
    }
    (sum / pairs.len().max(1) as f32, dq)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::{Dqn, plain_config};
    use crate::replay::Replay;
    use bpa_protocol::dqn_config::{GradClip, Init};
    use bpa_protocol::plan::{DqnConfig, FitSample, OptimizerKind, UpdateRule};
    use bpa_protocol::rng::Rng;
    use bpa_qnet::NetShape;

    #[test]
    fn an_input_gradient_over_the_live_units_has_the_bits_of_the_whole_product() {
        use crate::relu_product::bits;
        let mut rng = Rng::new(13);
        let (rows, inputs, units) = (64, 96, 130);
        let layer = FlatLayer {
            inputs,
            units,
            weight: (0..inputs * units)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect(),
            bias: vec![0.0; units],
            weight_id: ParamId::new(),
            bias_id: None,
        };
        // The layer below's output with units off for the whole batch, and dz with zero columns.
        let x: Vec<f32> = (0..rows * inputs)
            .map(|k| {
                let v = rng.uniform(-1.0, 1.0).max(0.0) as f32;
                if (k % inputs) % 3 == 1 { 0.0 } else { v }
            })
            .collect();
        let mut dz: Vec<f32> = (0..rows * units)
            .map(|k| {
                let v = rng.uniform(-1.0, 1.0) as f32;
                if (k % units) % 3 == 0 || v < -0.6 {
                    0.0
                } else {
                    v
                }
            })
            .collect();
        let relu = |dx: &mut [f32]| {
            for (g, &out) in dx.iter_mut().zip(&x) {
                if !(out.is_nan() || out > 0.0) {
                    *g = 0.0;
                }
            }
        };
        for all_zero in [false, true] {
            if all_zero {
                dz.fill(0.0);
            }
            let mut transposed = Vec::new();
            relu_product::transpose(&layer.weight, inputs, units, &mut transposed);
            let mut want = vec![f32::NAN; rows * inputs];
            relu_product::product(&dz, &transposed, &mut want, (rows, units, inputs));
            relu(&mut want);
            let mut live = Vec::new();
            relu_product::live_columns(&dz, rows, units, &mut live);
            let nonzero_dz = dz.len() - relu_product::zeros(&dz);
            let (mut scratch, mut over) = (Vec::new(), OverLive::default());
            let mut got = vec![f32::NAN; rows * inputs];
            input_gradient(
                &layer,
                (&dz, &x, rows),
                (nonzero_dz, &live),
                (&mut scratch, &mut over),
                &mut got,
            );
            relu(&mut got);
            assert_eq!(bits(&got), bits(&want), "all zero: {all_zero}");
            // The live units' way was the one taken (the other leaves dx_t empty).
            assert_eq!(over.dx_t.is_empty(), all_zero);
        }
    }

    fn replay(rows: usize) -> Replay {
        let mut rng = Rng::new(11);
        let mut replay = Replay::new(4, rows);
        for _ in 0..rows {
            let s: Vec<f32> = (0..4).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
            let next: Vec<f32> = (0..4).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
            let reward = rng.uniform(-3.0, 3.0) as f32;
            replay.push(
                &s,
                (rng.next_u64() & 1) as u8,
                reward,
                &next,
                rng.chance(0.1),
            );
        }
        replay
    }

    /// The update rules, losses, optimisers and clippings our presets use.
    fn configs() -> Vec<(&'static str, Vec<usize>, DqnConfig)> {
        let base = |hidden: Vec<usize>, batch| DqnConfig {
            learning_rate: 5e-3,
            learning_rate_end: 1e-3,
            learning_rate_decay_updates: 200,
            ..plain_config(hidden, batch, 400)
        };
        vec![
            (
                "Stable-Baselines3's: Adam, Huber, global-norm clipping, torch's initialiser",
                vec![256, 128],
                DqnConfig {
                    loss: Loss::Huber,
                    optimizer_epsilon: 1e-8,
                    grad_clip: GradClip::GlobalNorm,
                    grad_clip_norm: 0.5,
                    init: Init::TorchDefault,
                    updates_per_train: 4,
                    target_update_every_updates: 8,
                    ..base(vec![256, 128], 64)
                },
            ),
            (
                "the paper's: legacy Nadam, MSE over every output, Keras's fit",
                vec![24, 24],
                DqnConfig {
                    optimizer: OptimizerKind::NadamLegacy,
                    optimizer_epsilon: 1e-7,
                    update: UpdateRule::KerasFit,
                    fit_sample: FitSample::Transitions(128),
                    ..base(vec![24, 24], 32)
                },
            ),
            (
                "the tuned preset's kind: Keras's Nadam, Double DQN, per-tensor clipping, soft target",
                vec![32, 16],
                DqnConfig {
                    optimizer: OptimizerKind::Nadam,
                    loss: Loss::Huber,
                    double_dqn: true,
                    grad_clip_norm: 0.3,
                    target_tau: 0.1,
                    target_update_every_updates: 1,
                    updates_per_train: 2,
                    ..base(vec![32, 16], 16)
                },
            ),
        ]
    }

    fn values(dqn: &Dqn) -> Vec<(Vec<f32>, Vec<f32>)> {
        FlatMlp::of(&dqn.online_net())
            .unwrap()
            .unwrap()
            .layers
            .into_iter()
            .map(|l| (l.weight, l.bias))
            .collect()
    }

    #[test]
    fn the_dense_update_gives_burns_weights_to_the_bit() {
        let replay = replay(400);
        for (name, hidden, config) in configs() {
            let shape = NetShape::mlp(4, hidden, 2);
            let mut ours = Dqn::new(&shape, &config, 5).unwrap();
            let mut burns = Dqn::new(&shape, &config, 5).unwrap().in_burn_only();
            assert_eq!(values(&ours), values(&burns), "{name}: the same start");
            let (mut r1, mut r2) = (Rng::new(9), Rng::new(9));
            for call in 0..40 {
                let (l1, s1) = ours.train(&replay, &mut r1, 100).unwrap();
                let (l2, s2) = burns.train(&replay, &mut r2, 100).unwrap();
                assert_eq!(s1, s2);
                assert!(
                    (l1 - l2).abs() <= 1e-5 * l2.abs().max(1.0),
                    "{name}, call {call}: loss {l1} against burn's {l2}"
                );
                assert_eq!(
                    ours.last_mean_max_q(),
                    burns.last_mean_max_q(),
                    "{name}, call {call}"
                );
            }
            assert!(ours.updates() >= 40);
            assert_eq!(values(&ours), values(&burns), "{name}: after the updates");
            let probe = [0.3f32, -0.2, 0.5, 1.0, -1.0, 0.1, 0.0, 2.0];
            assert_eq!(
                ours.q_values(&probe, 4).unwrap(),
                burns.q_values(&probe, 4).unwrap(),
                "{name}"
            );
        }
    }

    #[test]
    fn the_losses_and_their_gradients_are_burns() {
        // MSE on the taken action: (1/n)·2·(q − y) at the taken output, zero elsewhere.
        let q = [1.0f32, 2.0, -1.0, 0.5];
        let (loss, dq) = loss_and_gradient(Loss::Mse, &q, 2, Some(&[1, 0]), &[0.0, 1.0]);
        assert_eq!(loss, (4.0 + 4.0) / 2.0);
        assert_eq!(dq, vec![0.0, 2.0, -2.0, 0.0]);
        // Huber (δ 1) on every output: quadratic inside, linear outside.
        let (loss, dq) = loss_and_gradient(Loss::Huber, &q, 2, None, &[1.5, 0.0, -1.0, 3.0]);
        assert_eq!(loss, (0.125 + 1.5 + 0.0 + 2.0) / 4.0);
        assert_eq!(dq, vec![-0.125, 0.25, 0.0, -0.25]);
    }
}
