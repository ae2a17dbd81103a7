//! Keras's two Nadams, each as it runs there: Adam with Nesterov momentum and Dozat's momentum
//! schedule. [`NadamKind::Legacy`] is TensorFlow 2.0–2.10's (`optimizer_v2`; since 2.11
//! `tf.keras.optimizers.legacy.Nadam`), the one the authors' 2021 code ran; [`NadamKind::Keras`]
//! is Keras 2.11–2.15's `tf.keras.optimizers.Nadam`.
//!
//! ```text
//! u_t   = β₁ (1 − ½ · 0.96^(c·t))                   (t = 1, 2, … the step; c: 0.004 legacy, 1 Keras)
//! m     ← β₁ m + (1 − β₁) g          v ← β₂ v + (1 − β₂) g²
//! m̂     = u_{t+1} m / (1 − Π·u_{t+1}) + (1 − u_t) g / (1 − Π)
//! v̂     = v / (1 − β₂^t)
//! θ     ← θ − lr · m̂ / (√v̂ + ε)
//! ```
//!
//! where Π is the running product of the schedule. The legacy Nadam multiplies Π by `u_t` once
//! per step, before any variable (Dozat's `u_1 ⋯ u_t`; `tests/fixtures/keras_legacy_nadam_mlp.json`).
//! Keras 2.15 keeps one Π for the whole model and, inside its compiled train function,
//! multiplies it by `u_t` once for *every variable* it updates (its cache of Π never hits there),
//! so the i-th variable of step t sees `Π = (u_1 ⋯ u_{t-1})^V · u_t^i` for a model of V
//! variables (`tests/fixtures/keras_nadam_mlp.json` pins it to 1e-7). We compute each as its
//! Keras does: the variables in the module's visiting order, which for `QNet` is Keras's order
//! (each layer's kernel, then its bias).
//!
//! With c = 1 the momentum is 0.89 from step 100 on; with the legacy c = 0.004 it is 0.45 at the
//! first step and 0.58 after 2 000.
//!
//! Each variable is stepped in one pass over its values, with the same f32 operations in the
//! same order as burn's tensor operations would take them; tiny moments are zero, as in
//! [`crate::adam`] (float32 subnormals take x86's slow path).

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::GradientsParams;
use burn::prelude::*;

use crate::adam::{FlatParam, MomentsError, TINY, TINY_GRADIENT, clip_scale, step_on_host};

/// Keras's defaults: `Nadam(learning_rate, beta_1=0.9, beta_2=0.999, epsilon=1e-7)`.
pub const BETA_1: f64 = 0.9;
/// Keras's default β₂.
pub const BETA_2: f64 = 0.999;
/// Base of the momentum schedule (Dozat 2016; Keras's `decay = 0.96`).
const SCHEDULE_BASE: f64 = 0.96;
/// The legacy Nadam's `schedule_decay` (its default, which the authors kept): the exponent of
/// [`SCHEDULE_BASE`] is `0.004·t`.
const LEGACY_SCHEDULE_DECAY: f64 = 0.004;

/// Which of Keras's Nadams (see the module's comment).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NadamKind {
    /// TensorFlow 2.0–2.10: exponent `0.004·t`, Π once per step.
    Legacy,
    /// Keras 2.11–2.15: exponent `t`, Π once per variable.
    Keras,
}

impl NadamKind {
    /// The exponent of the schedule's base at step `t`.
    fn exponent(self, t: f64) -> f64 {
        match self {
            NadamKind::Legacy => LEGACY_SCHEDULE_DECAY * t,
            NadamKind::Keras => t,
        }
    }
}

/// One variable's moments, flattened.
#[derive(Clone)]
struct Moments {
    m: Vec<f32>,
    v: Vec<f32>,
}

/// What a checkpoint keeps of a [`Nadam`]: moments as `(parameter id, m, v)`, by id.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NadamState {
    /// Steps taken.
    pub t: u64,
    /// The product of the momentum schedule so far.
    pub u_product: f64,
    /// Each parameter's id, first and second moments.
    pub moments: Vec<(u64, Vec<f32>, Vec<f32>)>,
}

/// Keras's Nadam (TensorFlow 2.10's, or Keras 2.15's), fused into one pass per parameter.
#[derive(Clone)]
pub struct Nadam {
    kind: NadamKind,
    epsilon: f64,
    /// Per-tensor L2-norm clipping of each gradient first, as burn's (0: none).
    clip_norm: f32,
    /// Steps taken.
    t: u64,
    /// The running product of the momentum schedule (Π above).
    u_product: f64,
    moments: HashMap<ParamId, Moments>,
}

impl Nadam {
    /// `clip_norm`: clip each gradient to this L2 norm first; 0: no clipping.
    pub fn new(kind: NadamKind, epsilon: f64, clip_norm: f64) -> Self {
        Nadam {
            kind,
            epsilon,
            clip_norm: clip_norm as f32,
            t: 0,
            u_product: 1.0,
            moments: HashMap::new(),
        }
    }

    /// Which Keras's Nadam.
    pub fn kind(&self) -> NadamKind {
        self.kind
    }

    /// Its state (step, schedule product, every variable's moments by parameter id), for a
    /// checkpoint.
    pub fn state(&self) -> NadamState {
        let mut moments: Vec<(u64, Vec<f32>, Vec<f32>)> = self
            .moments
            .iter()
            .map(|(id, m)| (id.val(), m.m.clone(), m.v.clone()))
            .collect();
        moments.sort_by_key(|m| m.0);
        NadamState {
            t: self.t,
            u_product: self.u_product,
            moments,
        }
    }

    /// Takes up `state`; an error when a parameter's two moments differ in length.
    pub fn restore(&mut self, state: NadamState) -> Result<(), MomentsError> {
        let mut moments = HashMap::with_capacity(state.moments.len());
        for (id, m, v) in state.moments {
            if m.len() != v.len() {
                return Err(MomentsError {
                    optimizer: "Nadam",
                    id,
                });
            }
            moments.insert(ParamId::from(id), Moments { m, v });
        }
        self.t = state.t;
        self.u_product = state.u_product;
        self.moments = moments;
        Ok(())
    }

    /// One step of every parameter of `module` that has a gradient in `grads`.
    pub fn step<M: Module>(&mut self, lr: f64, module: M, mut grads: GradientsParams) -> M {
        let schedule = self.next_schedule(lr);
        let mut mapper = NadamMapper {
            nadam: self,
            grads: &mut grads,
            schedule,
        };
        module.map(&mut mapper)
    }

    /// One step of each parameter in `params`, in that order (the module's visiting order, for
    /// Keras 2.15's Π), values stepped in place.
    pub fn step_flat(&mut self, lr: f64, params: &mut [FlatParam<'_>]) {
        let schedule = self.next_schedule(lr);
        for p in params {
            self.step_one(p.id, &schedule, p.values, p.grad);
        }
    }

    /// Counts a step and returns its schedule (the legacy Π multiplied once here).
    fn next_schedule(&mut self, lr: f64) -> Schedule {
        self.t += 1;
        let t = self.t as f64;
        let u_t = BETA_1 * (1.0 - 0.5 * SCHEDULE_BASE.powf(self.kind.exponent(t)));
        let u_next = BETA_1 * (1.0 - 0.5 * SCHEDULE_BASE.powf(self.kind.exponent(t + 1.0)));
        if self.kind == NadamKind::Legacy {
            self.u_product *= u_t;
        }
        Schedule {
            u_t,
            u_next,
            beta_2_power: BETA_2.powf(t),
            lr,
        }
    }
}

struct NadamMapper<'a> {
    nadam: &'a mut Nadam,
    grads: &'a mut GradientsParams,
    schedule: Schedule,
}

impl ModuleMapper for NadamMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (nadam, schedule) = (&mut *self.nadam, &self.schedule);
        step_on_host(param, self.grads, |id, theta, g| {
            nadam.step_one(id, schedule, theta, g)
        })
    }
}

/// This step's terms of the momentum schedule, and its learning rate.
struct Schedule {
    u_t: f64,
    u_next: f64,
    beta_2_power: f64,
    lr: f64,
}

impl Nadam {
    /// One Nadam step of parameter `id`'s values `theta` on its gradient `g`.
    fn step_one(&mut self, id: ParamId, s: &Schedule, theta: &mut [f32], g: &[f32]) {
        // Keras 2.15 multiplies its one Π by u_t for every variable (see the module's comment);
        // the legacy Nadam did so once, in `step`.
        if self.kind == NadamKind::Keras {
            self.u_product *= s.u_t;
        }
        let (u_t, u_next, pi) = (s.u_t, s.u_next, self.u_product);
        // The coefficients in f64, each rounded once to f32, as burn's scalar operations did.
        let (b1, c1) = (BETA_1 as f32, (1.0 - BETA_1) as f32);
        let (b2, c2) = (BETA_2 as f32, (1.0 - BETA_2) as f32);
        let m_coef = (u_next / (1.0 - pi * u_next)) as f32;
        let g_coef = ((1.0 - u_t) / (1.0 - pi)) as f32;
        let v_correction = (1.0 - s.beta_2_power) as f32;
        let (eps, lr) = (self.epsilon as f32, s.lr as f32);
        let scale = clip_scale(g, self.clip_norm);
        let fresh = || Moments {
            m: vec![0.0; g.len()],
            v: vec![0.0; g.len()],
        };
        let moments = self.moments.entry(id).or_insert_with(fresh);
        if moments.m.len() != g.len() {
            *moments = fresh();
        }
        for (((w, &gi), m), v) in theta
            .iter_mut()
            .zip(g)
            .zip(moments.m.iter_mut())
            .zip(moments.v.iter_mut())
        {
            let gi = gi * scale;
            // Tiny moments are zero, as in `adam.rs` (subnormals take x86's slow path).
            let g2 = if gi.abs() < TINY_GRADIENT {
                0.0
            } else {
                gi * gi
            };
            let m_new = *m * b1 + gi * c1;
            let v_new = *v * b2 + g2 * c2;
            *m = if m_new.abs() < TINY { 0.0 } else { m_new };
            *v = if v_new < TINY { 0.0 } else { v_new };
            let m_hat = *m * m_coef + gi * g_coef;
            let v_hat = *v / v_correction;
            *w -= m_hat / (v_hat.sqrt() + eps) * lr;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::loss::{MseLoss, Reduction};
    use serde::Deserialize;

    use crate::keras_fixture::{self, Layer, tensor_of};
    use bpa_qnet::{NetShape, QNet};

    /// `tests/fixtures/keras_nadam_mlp.json` and `keras_legacy_nadam_mlp.json` (see
    /// `tests/fixtures/README.md`).
    #[derive(Deserialize)]
    struct Fixture {
        initial: Vec<Layer>,
        steps: Vec<Step>,
    }

    #[derive(Deserialize)]
    struct Step {
        x: Vec<Vec<f32>>,
        y: Vec<Vec<f32>>,
        loss_before_step: f32,
        after: Vec<Layer>,
    }

    const LEARNING_RATE: f64 = 0.01;
    const EPSILON: f64 = 1e-7;

    /// Trains the fixture's network on its batches with our `kind` of Nadam and compares the loss
    /// before every step and every weight after it.
    fn matches_step_by_step(kind: NadamKind, env: &str, default: &str) {
        let (path, fixture): (_, Fixture) = keras_fixture::read(env, default);
        assert!(!fixture.steps.is_empty(), "{}: no steps", path.display());
        let device = Device::flex().autodiff();
        let mut net = keras_fixture::network(&fixture.initial, &device);
        let mut nadam = Nadam::new(kind, EPSILON, 0.0);
        for (k, step) in fixture.steps.iter().enumerate() {
            let x = tensor_of(&step.x, &device);
            let y = tensor_of(&step.y, &device);
            let loss = MseLoss::new().forward(net.forward(x), y, Reduction::Mean);
            let loss_value: f32 = loss.clone().into_data().try_into_vec::<f32>().unwrap()[0];
            assert!(
                (loss_value - step.loss_before_step).abs() <= 1e-5 * step.loss_before_step.abs(),
                "step {k}: loss {loss_value}, Keras {}",
                step.loss_before_step
            );
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = nadam.step(LEARNING_RATE, net, grads);
            keras_fixture::assert_matches(&net, &step.after, &format!("step {k}"));
        }
    }

    #[test]
    fn nadam_matches_keras_step_by_step() {
        matches_step_by_step(
            NadamKind::Keras,
            "BPA_NADAM_FIXTURE",
            "keras_nadam_mlp.json",
        );
    }

    #[test]
    fn legacy_nadam_matches_tensorflow_2_10_step_by_step() {
        matches_step_by_step(
            NadamKind::Legacy,
            "BPA_LEGACY_NADAM_FIXTURE",
            "keras_legacy_nadam_mlp.json",
        );
    }

    #[test]
    fn a_clipped_step_moves_no_further_than_an_unclipped_one() {
        let device = Device::flex().autodiff();
        let shape = NetShape::mlp(4, vec![8], 2);
        let x = Tensor::<2>::from_data(TensorData::new(vec![5.0f32; 16], [4, 4]), &device);
        let y = Tensor::<2>::from_data(TensorData::new(vec![100.0f32; 8], [4, 2]), &device);
        let start = QNet::seeded(&shape, &device, 1).unwrap();
        let moved = |clip: f64| {
            let net = start.clone();
            let loss = MseLoss::new().forward(net.forward(x.clone()), y.clone(), Reduction::Mean);
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            let after = Nadam::new(NadamKind::Keras, EPSILON, clip).step(0.01, net, grads);
            keras_fixture::weights(&after)
                .concat()
                .iter()
                .zip(keras_fixture::weights(&start).concat())
                .map(|(p, q)| (p - q).abs())
                .sum::<f32>()
        };
        // Adam-like steps are scale-free until the gradient nears ε: clipped to 1e-9, √v̂ falls
        // below ε = 1e-7 and the step shrinks about a hundredfold.
        let (free, clipped) = (moved(0.0), moved(1e-9));
        assert!(
            free > 0.0 && clipped > 0.0 && clipped < 0.1 * free,
            "{clipped} vs {free}"
        );
    }
}
