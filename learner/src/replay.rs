//! Uniform experience replay: a ring of transitions, sampled with the run's own generator.
//!
//! Observations are stored once where a stream is contiguous: a transition whose state is the
//! previous slot's next state keeps only a reference to it, so an episode of n steps holds n + 1
//! frames, not 2n. Image observations are kept as bytes (a 64×64 RGB frame is 12 KB, not 48 KB),
//! and storage grows with use instead of being reserved for the whole capacity up front.

use serde::{Deserialize, Serialize};

use bpa_protocol::rng::Rng;

/// One sampled minibatch, flat: `states[i*obs_dim..]` is transition i.
#[derive(Debug, Default)]
pub struct Minibatch {
    /// `batch × obs_dim` states.
    pub states: Vec<f32>,
    /// The actions taken.
    pub actions: Vec<i64>,
    /// The stored rewards.
    pub rewards: Vec<f32>,
    /// `batch × obs_dim` next states.
    pub next_states: Vec<f32>,
    /// 1.0 where the next state bootstraps, 0.0 where the episode terminated.
    pub not_done: Vec<f32>,
    /// The replay slot each row came from (empty for rows that came from elsewhere).
    pub slots: Vec<usize>,
}

impl Minibatch {
    fn clear(&mut self) {
        self.states.clear();
        self.next_states.clear();
        self.actions.clear();
        self.rewards.clear();
        self.not_done.clear();
        self.slots.clear();
    }
}

/// One observation to store.
#[derive(Debug, Clone, Copy)]
pub enum Obs<'a> {
    /// f32 values.
    F32(&'a [f32]),
    /// Image bytes, one per value.
    Bytes(&'a [u8]),
}

/// Observations, flat: f32 values, or bytes that stand for `byte / 255`.
#[derive(Debug, Serialize, Deserialize)]
enum Frames {
    F32(Vec<f32>),
    Bytes(#[serde(with = "serde_bytes")] Vec<u8>),
}

impl Frames {
    fn new(image: bool) -> Self {
        Frames::with_capacity(image, 0)
    }

    /// Frames with room for `values` values where the allocator grants it, reserved (not yet
    /// touched) so that the store does not copy itself each time it doubles.
    fn with_capacity(image: bool, values: usize) -> Self {
        // a refusal only means growing as it goes
        fn reserved<T>(values: usize) -> Vec<T> {
            let mut v = Vec::new();
            let _ = v.try_reserve_exact(values);
            v
        }
        if image {
            Frames::Bytes(reserved(values))
        } else {
            Frames::F32(reserved(values))
        }
    }

    /// Writes frame `i` (appending when `i` is the next new frame).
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

    fn get(&self, i: usize, d: usize) -> Obs<'_> {
        match self {
            Frames::F32(v) => Obs::F32(&v[i * d..(i + 1) * d]),
            Frames::Bytes(v) => Obs::Bytes(&v[i * d..(i + 1) * d]),
        }
    }

    /// Whether frame `i` holds exactly `obs`.
    fn holds(&self, i: usize, d: usize, obs: Obs) -> bool {
        match (self.get(i, d), obs) {
            (Obs::F32(a), Obs::F32(b)) => a == b,
            (Obs::Bytes(a), Obs::Bytes(b)) => a == b,
            (Obs::Bytes(a), Obs::F32(b)) => a
                .iter()
                .zip(b)
                .all(|(&x, &y)| x == (y * 255.0).round().clamp(0.0, 255.0) as u8),
            (Obs::F32(a), Obs::Bytes(b)) => {
                a.iter().zip(b).all(|(&x, &y)| x == f32::from(y) / 255.0)
            }
        }
    }

    fn copy_out(&self, i: usize, d: usize, out: &mut Vec<f32>) {
        match self.get(i, d) {
            Obs::F32(v) => out.extend_from_slice(v),
            Obs::Bytes(v) => out.extend(v.iter().map(|&b| f32::from(b) / 255.0)),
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

/// Where a slot's state lies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum StateRef {
    /// The next state of the slot before it.
    Previous,
    /// Its own frame in `own_states`.
    Own(usize),
}

/// Serialisable (a checkpoint carries it, each stored state once, as here; slots not yet
/// filled are left out).
#[derive(Debug)]
pub struct Replay {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    next_states: Frames,
    states: Vec<StateRef>,
    own_states: Frames,
    /// Frames of `own_states` no slot uses.
    free_own: Vec<usize>,
    own_count: usize,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
}

/// A replay as it is written: the per-slot vectors cut to the filled slots.
#[derive(Serialize)]
struct ReplayOut<'a> {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    next_states: &'a Frames,
    states: &'a [StateRef],
    own_states: &'a Frames,
    free_own: &'a [usize],
    own_count: usize,
    actions: &'a [u8],
    rewards: &'a [f32],
    terminated: &'a [bool],
}

/// [`ReplayOut`] read back.
#[derive(Deserialize)]
struct ReplayIn {
    obs_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    next_states: Frames,
    states: Vec<StateRef>,
    own_states: Frames,
    free_own: Vec<usize>,
    own_count: usize,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
}

impl Serialize for Replay {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let n = self.len.min(self.capacity);
        ReplayOut {
            obs_dim: self.obs_dim,
            capacity: self.capacity,
            len: self.len,
            next: self.next,
            next_states: &self.next_states,
            states: &self.states[..n],
            own_states: &self.own_states,
            free_own: &self.free_own,
            own_count: self.own_count,
            actions: &self.actions[..n],
            rewards: &self.rewards[..n],
            terminated: &self.terminated[..n],
        }
        .serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for Replay {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let r = ReplayIn::deserialize(deserializer)?;
        // No config allows more: refuse before allocating.
        if r.capacity > bpa_protocol::plan::MAX_REPLAY_CAPACITY {
            return Err(serde::de::Error::custom(format!(
                "a replay of {} slots",
                r.capacity
            )));
        }
        // Slots not yet filled come back as a fresh replay has them; `fits` checks the rest.
        let pad = |len: usize| r.capacity.saturating_sub(len);
        let mut states = r.states;
        let mut actions = r.actions;
        let mut rewards = r.rewards;
        let mut terminated = r.terminated;
        if [states.len(), actions.len(), rewards.len(), terminated.len()]
            .iter()
            .any(|&l| l != r.len.min(r.capacity))
        {
            return Err(serde::de::Error::custom(
                "a replay whose slot vectors differ from its length",
            ));
        }
        states.extend(std::iter::repeat_n(StateRef::Previous, pad(states.len())));
        actions.extend(std::iter::repeat_n(0, pad(actions.len())));
        rewards.extend(std::iter::repeat_n(0.0, pad(rewards.len())));
        terminated.extend(std::iter::repeat_n(false, pad(terminated.len())));
        Ok(Replay {
            obs_dim: r.obs_dim,
            capacity: r.capacity,
            len: r.len,
            next: r.next,
            next_states: r.next_states,
            states,
            own_states: r.own_states,
            free_own: r.free_own,
            own_count: r.own_count,
            actions,
            rewards,
            terminated,
        })
    }
}

/// Why a saved replay does not fit a run ([`Replay::fits`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplayMismatch {
    /// Another observation size, capacity or kind of frames: (values, slots, kind) each.
    #[error(
        "a replay of {} values x {} slots ({}), this run's is {} x {} ({})",
        saved.0, saved.1, saved.2, run.0, run.1, run.2
    )]
    Shape {
        /// The saved replay's.
        saved: (usize, usize, &'static str),
        /// This run's.
        run: (usize, usize, &'static str),
    },
    /// Parts whose lengths do not agree with each other.
    #[error("a replay whose parts do not agree")]
    Parts,
}

impl Replay {
    /// A replay of f32 observations.
    pub fn new(obs_dim: usize, capacity: usize) -> Self {
        Replay::with_frames(obs_dim, capacity, false)
    }

    /// `image`: observations are kept as bytes.
    pub fn with_frames(obs_dim: usize, capacity: usize, image: bool) -> Self {
        Replay {
            obs_dim,
            capacity,
            len: 0,
            next: 0,
            next_states: Frames::with_capacity(image, capacity.saturating_mul(obs_dim)),
            states: vec![StateRef::Previous; capacity],
            own_states: Frames::new(image),
            free_own: Vec::new(),
            own_count: 0,
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            terminated: vec![false; capacity],
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether this replay (say, one read from a checkpoint) is of `obs_dim`-value
    /// observations, `capacity` slots and the given kind of frames, with its parts in step.
    pub fn fits(&self, obs_dim: usize, capacity: usize, image: bool) -> Result<(), ReplayMismatch> {
        let kind_ok = matches!(
            (&self.next_states, image),
            (Frames::Bytes(_), true) | (Frames::F32(_), false)
        );
        let frames = |f: &Frames| match f {
            Frames::F32(v) => v.len(),
            Frames::Bytes(v) => v.len(),
        };
        let whole = self.states.len() == capacity
            && self.actions.len() == capacity
            && self.rewards.len() == capacity
            && self.terminated.len() == capacity
            && self.len <= capacity
            && self.next < capacity.max(1)
            && frames(&self.next_states) == self.len.min(capacity) * obs_dim
            && frames(&self.own_states) == self.own_count * obs_dim
            && self.states.iter().all(|r| match r {
                StateRef::Own(i) => *i < self.own_count,
                StateRef::Previous => true,
            })
            && self.free_own.iter().all(|&i| i < self.own_count);
        if self.obs_dim != obs_dim || self.capacity != capacity || !kind_ok {
            let kind = |image: bool| if image { "images" } else { "f32" };
            return Err(ReplayMismatch::Shape {
                saved: (
                    self.obs_dim,
                    self.capacity,
                    kind(matches!(self.next_states, Frames::Bytes(_))),
                ),
                run: (obs_dim, capacity, kind(image)),
            });
        }
        if !whole {
            return Err(ReplayMismatch::Parts);
        }
        Ok(())
    }

    /// Whether no transition is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Values in one observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Frames held for states that are not the previous slot's next state (episode starts).
    pub fn own_state_frames(&self) -> usize {
        self.own_count - self.free_own.len()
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

    fn own_frame(&mut self, obs: Obs) -> usize {
        let k = self.free_own.pop().unwrap_or_else(|| {
            self.own_count += 1;
            self.own_count - 1
        });
        self.own_states.put(k, self.obs_dim, obs);
        k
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
        let (d, cap, i) = (self.obs_dim, self.capacity, self.next);
        let full = self.len == cap;
        if full {
            // Slot i (the oldest) goes: free its own state, and give the slot after it, which
            // may point at slot i's next state, a frame of its own.
            if let StateRef::Own(k) = self.states[i] {
                self.free_own.push(k);
            }
            let after = (i + 1) % cap;
            if after != i && self.states[after] == StateRef::Previous {
                let k = match self.next_states.get(i, d) {
                    Obs::Bytes(b) => {
                        let b = b.to_vec();
                        self.own_frame(Obs::Bytes(&b))
                    }
                    Obs::F32(f) => {
                        let f = f.to_vec();
                        self.own_frame(Obs::F32(&f))
                    }
                };
                self.states[after] = StateRef::Own(k);
            }
        }
        let previous = (i + cap - 1) % cap;
        let shared = self.len > 0 && previous != i && self.next_states.holds(previous, d, state);
        self.states[i] = if shared {
            StateRef::Previous
        } else {
            StateRef::Own(self.own_frame(state))
        };
        self.next_states.put(i, d, next_state);
        self.actions[i] = action;
        self.rewards[i] = reward;
        self.terminated[i] = terminated;
        self.next = (i + 1) % cap;
        self.len = (self.len + 1).min(cap);
    }

    fn copy_state(&self, i: usize, out: &mut Vec<f32>) {
        match self.states[i] {
            StateRef::Previous => {
                let previous = (i + self.capacity - 1) % self.capacity;
                self.next_states.copy_out(previous, self.obs_dim, out);
            }
            StateRef::Own(k) => self.own_states.copy_out(k, self.obs_dim, out),
        }
    }

    /// `batch` transitions drawn uniformly with replacement.
    pub fn sample(&self, batch: usize, rng: &mut Rng, out: &mut Minibatch) {
        out.clear();
        for _ in 0..batch {
            let i = rng.below(self.len as u64) as usize;
            self.copy_row(i, out);
        }
    }

    /// `n` distinct transitions (all of them when the replay holds no more), uniformly, as
    /// Python's `random.sample` draws them: Floyd's algorithm, `n` draws of the generator. The
    /// rows come in the order they were chosen.
    pub fn sample_distinct(&self, n: usize, rng: &mut Rng, out: &mut Minibatch) {
        out.clear();
        let n = n.min(self.len);
        let mut chosen = std::collections::HashSet::with_capacity(n);
        for j in self.len - n..self.len {
            let t = rng.below(j as u64 + 1) as usize;
            let i = if chosen.insert(t) { t } else { j };
            chosen.insert(i);
            self.copy_row(i, out);
        }
    }

    fn copy_row(&self, i: usize, out: &mut Minibatch) {
        self.copy_state(i, &mut out.states);
        self.next_states
            .copy_out(i, self.obs_dim, &mut out.next_states);
        out.actions.push(i64::from(self.actions[i]));
        out.rewards.push(self.rewards[i]);
        out.not_done
            .push(if self.terminated[i] { 0.0 } else { 1.0 });
        out.slots.push(i);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_distinct_sample_never_repeats_a_transition_and_reaches_every_one() {
        let mut r = Replay::new(1, 200);
        for k in 0..150u8 {
            let s = [f32::from(k)];
            r.push(&s, 0, f32::from(k), &s, false);
        }
        let mut rng = Rng::new(3);
        let mut mb = Minibatch::default();
        let mut seen = [0u32; 150];
        for _ in 0..200 {
            r.sample_distinct(128, &mut rng, &mut mb);
            let mut rows: Vec<u32> = mb.rewards.iter().map(|&x| x as u32).collect();
            assert_eq!(rows.len(), 128);
            rows.sort_unstable();
            rows.dedup();
            assert_eq!(rows.len(), 128, "a transition twice in one sample");
            assert_eq!(mb.states.len(), 128, "one state per row");
            for &row in &rows {
                seen[row as usize] += 1;
            }
        }
        // Each transition is in a sample with probability 128/150: 170.7 of 200 on average.
        assert!(seen.iter().all(|&c| (140..=195).contains(&c)), "{seen:?}");
        r.sample_distinct(500, &mut rng, &mut mb);
        assert_eq!(mb.actions.len(), 150, "no more than the replay holds");
    }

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
        let Frames::Bytes(stored) = &r.next_states else {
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

    /// Pushes `steps` transitions of two interleaved streams (episodes of random length) and
    /// checks every sampled transition against what was pushed into its slot.
    #[test]
    fn shared_states_always_sample_what_was_pushed() {
        for (capacity, image) in [(1, false), (2, true), (7, false), (50, true)] {
            let mut r = Replay::with_frames(2, capacity, image);
            let mut rng = Rng::new(9);
            let mut truth: Vec<([f32; 2], [f32; 2])> = vec![([0.0; 2], [0.0; 2]); capacity];
            // Each stream's current observation; values are bytes over 255 so both encodings are exact.
            let mut obs = [[1.0 / 255.0, 0.0], [2.0 / 255.0, 1.0]];
            let mut counter = 3u32;
            for t in 0..400 {
                let s = (rng.below(4) == 0) as usize; // mostly stream 0: long contiguous runs
                let state = obs[s];
                let next = [(counter % 250) as f32 / 255.0, s as f32];
                counter += 1;
                let slot = t % capacity;
                r.push(&state, (t % 200) as u8, 0.0, &next, false);
                truth[slot] = (state, next);
                obs[s] = if rng.below(10) == 0 {
                    // A new episode: a state that follows nothing.
                    counter += 1;
                    [(counter % 250) as f32 / 255.0, 128.0 / 255.0]
                } else {
                    next
                };
                let mut mb = Minibatch::default();
                r.sample(8, &mut rng, &mut mb);
                for (j, a) in mb.actions.iter().enumerate() {
                    let slot = (0..capacity).find(|&k| r.actions[k] == *a as u8).unwrap();
                    assert_eq!(
                        &mb.states[j * 2..j * 2 + 2],
                        &truth[slot].0,
                        "t {t} cap {capacity}"
                    );
                    assert_eq!(&mb.next_states[j * 2..j * 2 + 2], &truth[slot].1);
                }
            }
        }
    }

    #[test]
    fn a_contiguous_episode_holds_one_frame_per_step_and_one_more() {
        let mut r = Replay::with_frames(1, 1000, true);
        for episode in 0..3 {
            let mut s = [0.0f32];
            for step in 1..=100 {
                let next = [f32::from((episode * 100 + step) as u8 % 250) / 255.0];
                r.push(&s, 0, 0.0, &next, step == 100);
                s = next;
            }
        }
        assert_eq!(r.len(), 300);
        assert_eq!(r.own_state_frames(), 3, "one own frame per episode start");
    }
}
