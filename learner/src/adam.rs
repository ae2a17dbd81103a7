//! Adam (Kingma & Ba 2015) with burn's defaults and burn's formula, each parameter stepped in
//! one pass over its values on the host:
//!
//! ```text
//! g ← g · min(1, c / ‖g‖₂)                  (per tensor, when clipping at c)
//! m ← β₁ m + (1 − β₁) g        v ← β₂ v + (1 − β₂) g²
//! θ ← θ − lr · m · (√(1 − β₂^t) / (1 − β₁^t)) / (√v + ε √(1 − β₂^t))
//! ```
//!
//! burn's own Adam (`burn::optim::AdamConfig`) computes the same, but as a dozen tensor
//! operations per parameter, each allocating its result: on the `tuned` preset's update that was
//! about a sixth of the time (`bpa bench learner`). The moments live in plain vectors, so a
//! checkpoint keeps them as they are.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;

/// Saved moments that cannot be taken up: a parameter whose first and second moments differ in
/// length (Adam's or Nadam's state in a checkpoint).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{optimizer} moments of parameter {id} differ in length")]
pub struct MomentsError {
    /// `Adam` or `Nadam`.
    pub optimizer: &'static str,
    /// The parameter's id.
    pub id: u64,
}

/// One parameter's values and gradient as plain arrays, for a step outside burn's modules
/// ([`crate::dense_step`]).
pub struct FlatParam<'a> {
    /// The parameter's id (its moments are kept under it).
    pub id: ParamId,
    /// Its values, stepped in place.
    pub values: &'a mut [f32],
    /// Its gradient.
    pub grad: &'a [f32],
}

/// burn's `AdamConfig` defaults.
pub const BETA_1: f32 = 0.9;
/// burn's `AdamConfig` default for β₂.
pub const BETA_2: f32 = 0.999;
/// A moment below this is taken as zero (`(1 − β₂) · TINY` is still a normal float32).
pub(crate) const TINY: f32 = 1e-30;
/// A gradient below this adds nothing to the second moment (its square would be below TINY).
pub(crate) const TINY_GRADIENT: f32 = 1e-15;
/// Added to a gradient's norm before clipping divides by it (burn's clipping does the same).
const NORM_EPSILON: f32 = f32::MIN_POSITIVE;

/// One parameter's moments and its step count.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamMoments {
    /// The parameter's id.
    pub id: u64,
    /// Steps taken.
    pub t: u64,
    /// First moments.
    pub m: Vec<f32>,
    /// Second moments.
    pub v: Vec<f32>,
}

/// What a checkpoint keeps of an [`Adam`]: every parameter's moments, by parameter id.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamState {
    /// Every parameter's moments.
    pub moments: Vec<AdamMoments>,
}

/// Adam, burn's formula, fused into one pass per parameter.
#[derive(Clone)]
pub struct Adam {
    epsilon: f32,
    /// Clip each gradient to this L2 norm first; 0: no clipping.
    clip_norm: f32,
    moments: HashMap<ParamId, AdamMoments>,
}

impl Adam {
    /// Adam with `epsilon`, clipping gradients to `clip_norm` (0: none).
    pub fn new(epsilon: f64, clip_norm: f64) -> Self {
        Adam {
            epsilon: epsilon as f32,
            clip_norm: clip_norm as f32,
            moments: HashMap::new(),
        }
    }

    /// Its state, for a checkpoint (sorted by parameter id, so equal optimisers write equal bytes).
    pub fn state(&self) -> AdamState {
        let mut moments: Vec<AdamMoments> = self.moments.values().cloned().collect();
        moments.sort_by_key(|m| m.id);
        AdamState { moments }
    }

    /// Takes up `state`; an error when a parameter's two moments differ in length.
    pub fn restore(&mut self, state: AdamState) -> Result<(), MomentsError> {
        let mut moments = HashMap::with_capacity(state.moments.len());
        for m in state.moments {
            if m.m.len() != m.v.len() {
                return Err(MomentsError {
                    optimizer: "Adam",
                    id: m.id,
                });
            }
            moments.insert(ParamId::from(m.id), m);
        }
        self.moments = moments;
        Ok(())
    }

    /// One step of every parameter of `module` that has a gradient in `grads`.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, mut grads: GradientsParams) -> M {
        module.map(&mut AdamMapper {
            adam: self,
            grads: &mut grads,
            lr: lr as f32,
        })
    }
}

struct AdamMapper<'a> {
    adam: &'a mut Adam,
    grads: &'a mut GradientsParams,
    lr: f32,
}

/// Steps one parameter on the host: its values and its gradient (from `grads`) as f32 vectors,
/// handed to `step(id, values, gradient)`, then the parameter rebuilt from the stepped values
/// with its id, device and autodiff flags. A parameter without a gradient is left as it is, and
/// so is one whose values are not f32 (none of our networks has such a parameter).
pub(crate) fn step_on_host<const D: usize>(
    param: Param<Tensor<D>>,
    grads: &mut GradientsParams,
    step: impl FnOnce(ParamId, &mut [f32], &[f32]),
) -> Param<Tensor<D>> {
    let (id, tensor, mapper) = param.consume();
    let Some(grad) = grads.remove::<D>(id) else {
        return Param::from_mapped_value(id, tensor, mapper);
    };
    let (Ok(mut theta), Ok(g)) = (
        tensor.clone().inner().into_data().try_into_vec::<f32>(),
        grad.into_data().try_into_vec::<f32>(),
    ) else {
        return Param::from_mapped_value(id, tensor, mapper);
    };
    step(id, &mut theta, &g);
    with_values(id, tensor, mapper, theta)
}

/// The parameter `id` rebuilt from the values `theta` (its tensor's shape, device and autodiff
/// flags).
pub(crate) fn with_values<const D: usize>(
    id: ParamId,
    tensor: Tensor<D>,
    mapper: burn::module::ParamMapper<Tensor<D>>,
    theta: Vec<f32>,
) -> Param<Tensor<D>> {
    let require_grad = tensor.is_require_grad();
    let strategy = tensor.gradient_checkpointing_strategy();
    let mut updated =
        Tensor::<D>::from_data(TensorData::new(theta, tensor.shape()), &tensor.device());
    if let Some(strategy) = strategy {
        updated = updated.with_gradient_checkpointing_strategy(strategy);
    }
    if require_grad {
        updated = updated.require_grad();
    }
    Param::from_mapped_value(id, updated, mapper)
}

impl ModuleMapper for AdamMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (adam, lr) = (&mut *self.adam, self.lr);
        step_on_host(param, self.grads, |id, theta, g| {
            adam.step_one(id, lr, theta, g)
        })
    }
}

impl Adam {
    /// One step of each parameter in `params`, values stepped in place.
    pub fn step_flat(&mut self, lr: f64, params: &mut [FlatParam<'_>]) {
        for p in params {
            self.step_one(p.id, lr as f32, p.values, p.grad);
        }
    }

    /// One Adam step of parameter `id`'s values `theta` on its gradient `g`.
    fn step_one(&mut self, id: ParamId, lr: f32, theta: &mut [f32], g: &[f32]) {
        let adam = self;
        let state = adam.moments.entry(id).or_insert_with(|| AdamMoments {
            id: id.val(),
            t: 0,
            m: vec![0.0; g.len()],
            v: vec![0.0; g.len()],
        });
        if state.m.len() != g.len() {
            // A restored state of another shape: start this parameter's moments afresh.
            *state = AdamMoments {
                id: id.val(),
                t: 0,
                m: vec![0.0; g.len()],
                v: vec![0.0; g.len()],
            };
        }
        state.t += 1;
        let scale = clip_scale(g, adam.clip_norm);
        let t = state.t as i32;
        // burn's arrangement of the bias corrections, for the same rounding.
        let correct_2_sqrt = (1.0 - BETA_2.powi(t)).sqrt();
        let factor = correct_2_sqrt / (1.0 - BETA_1.powi(t));
        let eps = adam.epsilon * correct_2_sqrt;
        for (((w, &gi), m), v) in theta
            .iter_mut()
            .zip(g)
            .zip(state.m.iter_mut())
            .zip(state.v.iter_mut())
        {
            let gi = gi * scale;
            // Moments that have decayed below TINY are zero, and so is a squared gradient that
            // would be: float32 arithmetic on subnormal numbers takes the slow path on x86, and
            // once the moments of unused weights sank there, half a CartPole update went in this
            // loop. The effect on a step is below float32's resolution of the weights.
            let g2 = if gi.abs() < TINY_GRADIENT {
                0.0
            } else {
                gi * gi
            };
            let m_new = BETA_1 * *m + (1.0 - BETA_1) * gi;
            let v_new = BETA_2 * *v + (1.0 - BETA_2) * g2;
            *m = if m_new.abs() < TINY { 0.0 } else { m_new };
            *v = if v_new < TINY { 0.0 } else { v_new };
            *w -= lr * (*m * factor / (v.sqrt() + eps));
        }
    }
}

/// What a gradient is multiplied by to clip it to L2 norm `clip_norm` (burn's per-tensor
/// clipping); 1 without clipping.
pub(crate) fn clip_scale(g: &[f32], clip_norm: f32) -> f32 {
    if clip_norm > 0.0 {
        let norm = g.iter().map(|x| x * x).sum::<f32>().sqrt();
        (clip_norm / (norm + NORM_EPSILON)).min(1.0)
    } else {
        1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::grad_clipping::GradientClippingConfig;
    use burn::module::ModuleVisitor;
    use burn::nn::loss::{HuberLossConfig, Reduction};
    use burn::optim::AdamConfig;

    use bpa_qnet::{NetShape, QNet};

    struct Read(Vec<f32>);

    impl ModuleVisitor for Read {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0
                .extend(param.val().into_data().try_into_vec::<f32>().expect("f32"));
        }
    }

    fn weights(net: &QNet) -> Vec<f32> {
        let mut read = Read(Vec::new());
        net.visit(&mut read);
        read.0
    }

    /// Ours and burn's Adam take the same 30 steps (Huber loss, clipping that bites, a falling
    /// rate) from the same network: the weights agree to float32 rounding, step after step.
    #[test]
    fn fused_adam_follows_burns_adam() {
        let device = Device::flex().autodiff();
        let shape = NetShape::mlp(4, vec![16, 16], 2);
        let mut ours_net = QNet::seeded(&shape, &device, 7).unwrap();
        let mut burns_net = ours_net.clone();
        let mut ours = Adam::new(1e-8, 0.5);
        let mut burns = AdamConfig::new()
            .with_epsilon(1e-8)
            .with_grad_clipping(Some(GradientClippingConfig::Norm(0.5)))
            .init();
        let mut rng = bpa_protocol::rng::Rng::new(3);
        for step in 0..30 {
            let x: Vec<f32> = (0..32 * 4).map(|_| rng.uniform(-2.0, 2.0) as f32).collect();
            let y: Vec<f32> = (0..32 * 2).map(|_| rng.uniform(0.0, 30.0) as f32).collect();
            let lr = 1e-2 / f64::from(1 + step);
            let grads_of = |net: &QNet| {
                let x = Tensor::<2>::from_data(TensorData::new(x.clone(), [32, 4]), &device);
                let y = Tensor::<2>::from_data(TensorData::new(y.clone(), [32, 2]), &device);
                let loss =
                    HuberLossConfig::new(1.0)
                        .init()
                        .forward(net.forward(x), y, Reduction::Mean);
                GradientsParams::from_grads(loss.backward(), net)
            };
            let (g_ours, g_burns) = (grads_of(&ours_net), grads_of(&burns_net));
            ours_net = ours.step(lr, ours_net, g_ours);
            burns_net = burns.step(lr, burns_net, g_burns);
            for (a, b) in weights(&ours_net).iter().zip(weights(&burns_net)) {
                assert!(
                    (a - b).abs() <= 1e-5 * b.abs().max(1.0),
                    "step {step}: ours {a}, burn's {b}"
                );
            }
        }
        let state = ours.state();
        let mut back = Adam::new(1e-8, 0.5);
        back.restore(state.clone()).unwrap();
        assert_eq!(back.state(), state);
        assert_eq!(
            state.moments.len(),
            6,
            "three layers, a kernel and a bias each"
        );
        assert!(state.moments.iter().all(|m| m.t == 30));
    }
}
