//! Gradient clipping by the global norm (`dqn.grad_clip = "global-norm"`): torch's
//! `clip_grad_norm_`, which Stable-Baselines3 applies with `max_grad_norm`. The L2 norm of every
//! gradient of the network together is taken; when it is above `max_norm`, every gradient is
//! multiplied by `max_norm / (norm + 1e-6)`, so the step keeps its direction. Per-tensor
//! clipping (the default) scales each gradient by its own norm instead, inside the optimiser.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;

/// What torch adds to the norm before dividing by it.
const NORM_EPSILON: f64 = 1e-6;

/// Sums the squares of every gradient of the visited parameters.
struct SquaredNorm<'g> {
    grads: &'g GradientsParams,
    sum: f64,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.get::<D>(param.id)
            && let Ok(values) = g.into_data().try_into_vec::<f32>()
        {
            self.sum += squared_sum(&values);
        }
    }
}

/// Multiplies every gradient of the visited parameters by `scale`.
struct Scale<'g> {
    grads: &'g mut GradientsParams,
    scale: f32,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.grads.remove::<D>(param.id) {
            self.grads.register::<D>(param.id, g.mul_scalar(self.scale));
        }
    }
}

/// The sum of the squares of `values`, in f64: eight running sums (value i into sum i mod 8)
/// added in order at the end, so that the additions need not wait on each other. A tensor's
/// squares are added so; the tensors' sums then one after the other, in visiting order.
pub fn squared_sum(values: &[f32]) -> f64 {
    let mut sums = [0.0f64; 8];
    let chunks = values.chunks_exact(8);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (s, &v) in sums.iter_mut().zip(chunk) {
            let v = f64::from(v);
            *s += v * v;
        }
    }
    for (s, &v) in sums.iter_mut().zip(rest) {
        let v = f64::from(v);
        *s += v * v;
    }
    sums.iter().sum()
}

/// What every gradient is multiplied by when their global norm is `total` (clipping applies
/// only below 1).
pub fn coefficient(total: f64, max_norm: f64) -> f64 {
    max_norm / (total + NORM_EPSILON)
}

/// Clips the gradients of `module` in `grads` to a global L2 norm of `max_norm`; returns the
/// norm before clipping.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    let mut norm = SquaredNorm { grads, sum: 0.0 };
    module.visit(&mut norm);
    let total = norm.sum.sqrt();
    let coefficient = coefficient(total, max_norm);
    if coefficient < 1.0 {
        module.visit(&mut Scale {
            grads,
            scale: coefficient as f32,
        });
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use bpa_qnet::{NetShape, QNet};

    /// The gradients of a 2 → 2 → 1 network, set by hand: 9 values, in parameter order.
    fn grads_of(net: &QNet, values: [[f32; 4]; 4]) -> GradientsParams {
        struct Set<'a> {
            grads: GradientsParams,
            values: std::slice::Iter<'a, [f32; 4]>,
        }
        impl ModuleVisitor for Set<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let shape = param.val().shape();
                let n = shape.num_elements();
                let v = self.values.next().unwrap()[..n].to_vec();
                let t = Tensor::<D>::from_data(TensorData::new(v, shape), &param.val().device());
                self.grads.register::<D>(param.id, t);
            }
        }
        let mut set = Set {
            grads: GradientsParams::new(),
            values: values.iter(),
        };
        net.visit(&mut set);
        set.grads
    }

    fn read(net: &QNet, grads: &GradientsParams) -> Vec<Vec<f32>> {
        struct Read<'g>(&'g GradientsParams, Vec<Vec<f32>>);
        impl ModuleVisitor for Read<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let g = self.0.get::<D>(param.id).unwrap();
                self.1.push(g.into_data().try_into_vec().unwrap());
            }
        }
        let mut r = Read(grads, Vec::new());
        net.visit(&mut r);
        r.1
    }

    #[test]
    fn the_global_norm_scales_every_gradient_by_one_factor() {
        let net = QNet::seeded(&NetShape::mlp(2, vec![2], 1), &Device::flex(), 0).unwrap();
        // w0 [2×2], b0 [2], w1 [2×1], b1 [1], by hand: 2² · 4 = 16, 3² = 9, 1² + 1² = 2,
        // 6² = 36: the global norm is √63 = 7.94, so at 3 every value is multiplied by 0.378.
        let values = [
            [2.0, 2.0, -2.0, 2.0],
            [3.0, 0.0, 0.0, 0.0],
            [1.0, -1.0, 0.0, 0.0],
            [6.0, 0.0, 0.0, 0.0],
        ];
        let mut grads = grads_of(&net, values);
        let norm = clip_global_norm(&net, &mut grads, 3.0);
        assert!((norm - 63f64.sqrt()).abs() < 1e-9, "{norm}");
        let factor = (3.0 / (63f64.sqrt() + 1e-6)) as f32;
        let clipped = read(&net, &grads);
        for (got, want) in clipped.iter().zip(values) {
            for (g, w) in got.iter().zip(want) {
                assert!((g - w * factor).abs() < 1e-6, "{g} against {}", w * factor);
            }
        }
        // Together they now have the norm asked for (per tensor, at 3, only w0, of norm 4,
        // and b1, of norm 6, would have been cut, each by a factor of its own).
        let total: f32 = clipped.iter().flatten().map(|v| v * v).sum::<f32>().sqrt();
        assert!((total - 3.0).abs() < 1e-5, "{total}");
        // A norm below the bound changes nothing.
        let mut grads = grads_of(&net, values);
        assert!((clip_global_norm(&net, &mut grads, 10.0) - 63f64.sqrt()).abs() < 1e-9);
        let kept = read(&net, &grads);
        for (got, want) in kept.iter().zip(values) {
            assert_eq!(got[..], want[..got.len()]);
        }
    }
}
