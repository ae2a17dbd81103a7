//! Uniform experience replay: a ring of flat arrays, sampled with the run's own generator.

use bpa_protocol::rng::Rng;

/// One sampled minibatch, flat: `states[i*obs_dim..]` is transition i.
#[derive(Debug, Default)]
pub struct Minibatch {
    pub states: Vec<f32>,
    pub actions: Vec<i64>,
    pub rewards: Vec<f32>,
    pub next_states: Vec<f32>,
    /// 1.0 where the next state bootstraps, 0.0 where the episode terminated.
    pub not_done: Vec<f32>,
}

#[derive(Debug)]
pub struct Replay {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    states: Vec<f32>,
    next_states: Vec<f32>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
}

impl Replay {
    pub fn new(obs_dim: usize, capacity: usize) -> Self {
        Replay {
            obs_dim,
            capacity,
            len: 0,
            next: 0,
            states: vec![0.0; capacity * obs_dim],
            next_states: vec![0.0; capacity * obs_dim],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![false; capacity],
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Appends one transition, overwriting the oldest when full.
    pub fn push(
        &mut self,
        state: &[f32],
        action: u8,
        reward: f32,
        next_state: &[f32],
        terminated: bool,
    ) {
        let d = self.obs_dim;
        let i = self.next;
        self.states[i * d..(i + 1) * d].copy_from_slice(state);
        self.next_states[i * d..(i + 1) * d].copy_from_slice(next_state);
        self.actions[i] = action;
        self.rewards[i] = reward;
        self.terminated[i] = terminated;
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// `batch` transitions drawn uniformly with replacement.
    pub fn sample(&self, batch: usize, rng: &mut Rng, out: &mut Minibatch) {
        let d = self.obs_dim;
        out.states.clear();
        out.next_states.clear();
        out.actions.clear();
        out.rewards.clear();
        out.not_done.clear();
        for _ in 0..batch {
            let i = rng.below(self.len as u64) as usize;
            out.states
                .extend_from_slice(&self.states[i * d..(i + 1) * d]);
            out.next_states
                .extend_from_slice(&self.next_states[i * d..(i + 1) * d]);
            out.actions.push(i64::from(self.actions[i]));
            out.rewards.push(self.rewards[i]);
            out.not_done
                .push(if self.terminated[i] { 0.0 } else { 1.0 });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_overwrites_the_oldest_and_samples_only_stored_transitions() {
        let mut r = Replay::new(2, 3);
        for k in 0..5u8 {
            let s = [f32::from(k), 0.0];
            r.push(&s, k, f32::from(k), &s, k == 4);
        }
        assert_eq!(r.len(), 3);
        let mut rng = Rng::new(1);
        let mut mb = Minibatch::default();
        r.sample(200, &mut rng, &mut mb);
        assert!(
            mb.actions.iter().all(|a| (2..=4).contains(a)),
            "{:?}",
            mb.actions
        );
        for (i, a) in mb.actions.iter().enumerate() {
            assert_eq!(mb.states[i * 2], *a as f32);
            assert_eq!(mb.not_done[i], if *a == 4 { 0.0 } else { 1.0 });
        }
    }
}
