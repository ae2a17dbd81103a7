//! A network that acts: greedy actions one state at a time, its dense layers as plain arrays.

use crate::NetError;
use std::sync::Mutex;

use crate::conv_stack::FrameCache;
use crate::dense::DenseLayers;
use crate::net::QNet;

/// A network to act with: an image network's convolutions by our kernels, through a cache of
/// the last state's ([`FrameCache`]), then the dense layers through a plain copy of them
/// ([`DenseLayers`]).
#[derive(Debug)]
pub struct GreedyPolicy {
    net: QNet,
    /// The dense layers as plain arrays, copied whenever the weights change.
    dense: DenseLayers,
    /// An image network's convolutions, made anew whenever the weights change.
    frames: Option<Mutex<FrameCache>>,
    obs_dim: usize,
}

impl Clone for GreedyPolicy {
    fn clone(&self) -> Self {
        GreedyPolicy {
            net: self.net.clone(),
            dense: self.dense.clone(),
            // a clone starts with no state seen: the same outputs, recomputed once
            frames: frame_cache(&self.net, self.obs_dim).ok().flatten(),
            obs_dim: self.obs_dim,
        }
    }
}

impl GreedyPolicy {
    /// Acts with `net` (on an inference device) on states of `obs_dim` values.
    pub fn new(net: QNet, obs_dim: usize) -> Result<Self, NetError> {
        Ok(GreedyPolicy {
            dense: DenseLayers::of(&net)?,
            frames: frame_cache(&net, obs_dim)?,
            net,
            obs_dim,
        })
    }

    /// Loads weights produced by [`QNet::to_bytes`]; on an error the policy is left as it was.
    pub fn load_bytes(&mut self, bytes: &[u8]) -> Result<(), NetError> {
        let net = self.net.clone().load_bytes(bytes)?;
        let dense = DenseLayers::of(&net)?;
        self.frames = frame_cache(&net, self.obs_dim)?;
        self.dense = dense;
        self.net = net;
        Ok(())
    }

    /// The greedy action of one state of `obs_dim` values (the first maximum wins).
    pub fn greedy(&self, obs: &[f32]) -> Result<usize, NetError> {
        if obs.len() != self.obs_dim {
            return Err(NetError::Shape(format!(
                "a state of {} values, not {}",
                obs.len(),
                self.obs_dim
            )));
        }
        match self.frames.as_ref().map(Mutex::lock) {
            Some(Ok(mut frames)) => self.dense.greedy(&frames.forward(obs)),
            // a cache left by a panic mid-pass may be half updated: a whole pass instead
            Some(Err(_)) => match self.net.conv_pass(obs, self.obs_dim)? {
                Some(pass) => self.dense.greedy(&pass.values),
                None => self.dense.greedy(obs),
            },
            None => self.dense.greedy(obs),
        }
    }
}

/// The cache of `net`'s convolutions, when it has any.
fn frame_cache(net: &QNet, obs_dim: usize) -> Result<Option<Mutex<FrameCache>>, NetError> {
    let layers = net.conv_layers(obs_dim)?;
    Ok(layers.map(|layers| Mutex::new(FrameCache::new(layers))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::greedy_actions;
    use crate::shape::NetShape;
    use burn::prelude::Device;

    #[test]
    fn an_mlp_policy_acts_as_burn_and_follows_new_weights() {
        let device = Device::flex();
        let shape = NetShape::mlp(4, vec![24, 24], 2);
        let a = QNet::seeded(&shape, &device, 1).unwrap();
        let b = QNet::seeded(&shape, &device, 2).unwrap();
        let mut policy = GreedyPolicy::new(a.clone(), 4).unwrap();
        let mut rng = bpa_protocol::rng::Rng::new(5);
        let states: Vec<[f32; 4]> = (0..300)
            .map(|_| std::array::from_fn(|_| rng.uniform(-2.0, 2.0) as f32))
            .collect();
        let burn_of = |net: &QNet| -> Vec<usize> {
            states
                .iter()
                .map(|s| greedy_actions(net, s, 4, &device).unwrap()[0])
                .collect()
        };
        let mine = |p: &GreedyPolicy| -> Vec<usize> {
            states.iter().map(|s| p.greedy(s).unwrap()).collect()
        };
        assert_eq!(mine(&policy), burn_of(&a));
        assert_ne!(
            burn_of(&a),
            burn_of(&b),
            "the two networks must act differently"
        );
        policy.load_bytes(&b.to_bytes().unwrap()).unwrap();
        assert_eq!(mine(&policy), burn_of(&b));
        assert!(policy.load_bytes(b"not a record").is_err());
        assert_eq!(
            mine(&policy),
            burn_of(&b),
            "a bad record leaves the policy as it was"
        );
        assert!(policy.greedy(&[0.0; 3]).is_err());
    }

    #[test]
    fn an_image_policy_acts_as_burn() {
        let device = Device::flex();
        let shape = NetShape {
            obs_dim: 3 * 16 * 16,
            conv: vec![[2, 3]],
            hidden: vec![8],
            actions: 3,
        };
        let net = QNet::seeded(&shape, &device, 4).unwrap();
        let policy = GreedyPolicy::new(net.clone(), shape.obs_dim).unwrap();
        let mut rng = bpa_protocol::rng::Rng::new(6);
        for _ in 0..40 {
            let s: Vec<f32> = (0..shape.obs_dim)
                .map(|_| rng.uniform(0.0, 1.0) as f32)
                .collect();
            let want = greedy_actions(&net, &s, shape.obs_dim, &device).unwrap()[0];
            assert_eq!(policy.greedy(&s).unwrap(), want);
        }
    }
}
