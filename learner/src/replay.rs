//! Uniform experience replay: a ring of flat arrays, sampled with the run's own generator.
//! Image observations are kept as bytes (a 64×64 RGB frame is 12 KB, not 48 KB), and storage
//! grows with use instead of being reserved for the whole capacity up front.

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

/// Observations, flat: f32 values, or bytes that stand for `byte / 255`.
#[derive(Debug)]
enum Frames {
    F32(Vec<f32>),
    Bytes(Vec<u8>),
}

/// One observation to store.
#[derive(Debug, Clone, Copy)]
pub enum Obs<'a> {
    F32(&'a [f32]),
    Bytes(&'a [u8]),
}

impl Frames {
    /// Writes slot `i` (appending when `i` is the next new slot).
    fn put(&mut self, i: usize, d: usize, obs: Obs) {
        match (self, obs) {
            (Frames::F32(v), Obs::F32(o)) => put_slot(v, i, d, o),
            (Frames::Bytes(v), Obs::Bytes(o)) => put_slot(v, i, d, o),
            (Frames::F32(v), Obs::Bytes(o)) => {
                let f: Vec<f32> = o.iter().map(|&b| f32::from(b) / 255.0).collect();
                put_slot(v, i, d, &f);
            }
            (Frames::Bytes(v), Obs::F32(o)) => {
                let b: Vec<u8> = o
                    .iter()
                    .map(|&x| (x * 255.0).round().clamp(0.0, 255.0) as u8)
                    .collect();
                put_slot(v, i, d, &b);
            }
        }
    }

    fn copy_out(&self, i: usize, d: usize, out: &mut Vec<f32>) {
        match self {
            Frames::F32(v) => out.extend_from_slice(&v[i * d..(i + 1) * d]),
            Frames::Bytes(v) => {
                out.extend(v[i * d..(i + 1) * d].iter().map(|&b| f32::from(b) / 255.0))
            }
        }
    }
}

fn put_slot<T: Copy>(v: &mut Vec<T>, i: usize, d: usize, o: &[T]) {
    if v.len() == i * d {
        v.extend_from_slice(o);
    } else {
        v[i * d..(i + 1) * d].copy_from_slice(o);
    }
}

#[derive(Debug)]
pub struct Replay {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    states: Frames,
    next_states: Frames,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
}

impl Replay {
    /// A replay of f32 observations.
    pub fn new(obs_dim: usize, capacity: usize) -> Self {
        Replay::with_frames(obs_dim, capacity, false)
    }

    /// `image`: observations are kept as bytes.
    pub fn with_frames(obs_dim: usize, capacity: usize, image: bool) -> Self {
        let frames = || {
            if image {
                Frames::Bytes(Vec::new())
            } else {
                Frames::F32(Vec::new())
            }
        };
        Replay {
            obs_dim,
            capacity,
            len: 0,
            next: 0,
            states: frames(),
            next_states: frames(),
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
        self.push_obs(
            Obs::F32(state),
            action,
            reward,
            Obs::F32(next_state),
            terminated,
        );
    }

    /// [`Replay::push`] for observations in either encoding.
    pub fn push_obs(
        &mut self,
        state: Obs,
        action: u8,
        reward: f32,
        next_state: Obs,
        terminated: bool,
    ) {
        let d = self.obs_dim;
        let i = self.next;
        self.states.put(i, d, state);
        self.next_states.put(i, d, next_state);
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
            self.states.copy_out(i, d, &mut out.states);
            self.next_states.copy_out(i, d, &mut out.next_states);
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

    #[test]
    fn image_frames_are_kept_as_bytes_and_come_back_over_255() {
        let mut r = Replay::with_frames(3, 2, true);
        for k in 0..3u8 {
            let s = [k, 255, 0];
            r.push_obs(Obs::Bytes(&s), k, 0.0, Obs::Bytes(&s), false);
        }
        let Frames::Bytes(stored) = &r.states else {
            panic!("image frames stored as f32")
        };
        assert_eq!(stored.len(), 6, "storage grows to the capacity, no further");
        let mut mb = Minibatch::default();
        r.sample(50, &mut Rng::new(2), &mut mb);
        for (i, a) in mb.actions.iter().enumerate() {
            assert!((1..=2).contains(a));
            assert_eq!(&mb.states[i * 3..i * 3 + 3], &[*a as f32 / 255.0, 1.0, 0.0]);
        }
    }
}
