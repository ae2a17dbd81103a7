//! The bootstrap's next values, kept by replay slot for as long as they stay true: within one
//! training call (the replay cannot change under it) and until the target network changes.
//!
//! A call of many updates with a fixed target, such as Stable-Baselines3's 128 gradient steps
//! on a target copied as the call starts, draws the same slot again and again while the replay is
//! small: 128 batches of 64 from 1 256 transitions hold about 1 250 distinct ones. Each slot's
//! `max_a' Q_target(s', a')` is then computed once. The forward pass of a row does not depend on
//! the other rows of its batch (`dense_step`'s tests check it to the bit), so the run's numbers
//! are the same as without the memo.

/// Next values by replay slot, each valid in the generation it was kept in.
#[derive(Debug)]
pub(crate) struct NextValueMemo {
    values: Vec<f32>,
    kept_in: Vec<u32>,
    generation: u32,
    /// Whether the memo is in use: only inside a training call whose rule allows it.
    active: bool,
}

impl Default for NextValueMemo {
    fn default() -> Self {
        NextValueMemo {
            values: Vec::new(),
            kept_in: Vec::new(),
            // Slots never kept read as generation 0, which is never current.
            generation: 1,
            active: false,
        }
    }
}

impl NextValueMemo {
    /// Forgets every value and starts using the memo (at the start of a training call).
    pub(crate) fn start(&mut self) {
        self.forget();
        self.active = true;
    }

    /// Forgets every value and stops using the memo (at the end of a training call).
    pub(crate) fn stop(&mut self) {
        self.forget();
        self.active = false;
    }

    /// Whether the memo is in use.
    pub(crate) fn active(&self) -> bool {
        self.active
    }

    /// Forgets every value (the target network changed).
    pub(crate) fn forget(&mut self) {
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.kept_in.fill(0);
            self.generation = 1;
        }
    }

    /// The value kept for `slot` since the last [`NextValueMemo::forget`].
    pub(crate) fn get(&self, slot: usize) -> Option<f32> {
        (self.active && self.kept_in.get(slot) == Some(&self.generation)).then(|| self.values[slot])
    }

    /// Keeps `value` for `slot` (nothing while the memo is not in use).
    pub(crate) fn keep(&mut self, slot: usize, value: f32) {
        if !self.active {
            return;
        }
        if slot >= self.kept_in.len() {
            self.kept_in.resize(slot + 1, 0);
            self.values.resize(slot + 1, 0.0);
        }
        self.kept_in[slot] = self.generation;
        self.values[slot] = value;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::{Dqn, plain_config};
    use crate::replay::Replay;
    use bpa_protocol::plan::DqnConfig;
    use bpa_protocol::rng::Rng;
    use bpa_qnet::NetShape;

    #[test]
    fn a_training_call_with_the_memo_gives_the_bits_of_its_updates_made_one_by_one() {
        // Zero-skipping products (64 wide) and `gemm` alone (24 wide); a target copy in the
        // middle of each call, and slots overwritten between calls.
        for hidden in [vec![64, 64], vec![24, 24]] {
            let config = DqnConfig {
                updates_per_train: 40,
                target_update_every_updates: 25,
                ..plain_config(hidden.clone(), 32, 70)
            };
            let shape = NetShape::mlp(4, hidden.clone(), 2);
            let mut replay = Replay::new(4, 70);
            let mut env = Rng::new(11);
            let mut push = |replay: &mut Replay, n: usize| {
                for _ in 0..n {
                    let s: Vec<f32> = (0..4).map(|_| env.uniform(-1.0, 1.0) as f32).collect();
                    let next: Vec<f32> = s.iter().map(|v| v * 0.9 + 0.05).collect();
                    let action = u8::from(env.uniform(0.0, 1.0) < 0.5);
                    replay.push(&s, action, 1.0, &next, env.uniform(0.0, 1.0) < 0.1);
                }
            };
            push(&mut replay, 60);
            let (mut called, mut one_by_one) = (
                Dqn::new(&shape, &config, 3).unwrap(),
                Dqn::new(&shape, &config, 3).unwrap(),
            );
            let (mut rng_called, mut rng_one_by_one) = (Rng::new(9), Rng::new(9));
            for call in 0..4 {
                let (loss, steps) = called.train(&replay, &mut rng_called, 0).unwrap();
                let mut last = 0.0;
                for _ in 0..steps {
                    last = one_by_one.update(&replay, &mut rng_one_by_one).unwrap();
                }
                assert_eq!(
                    loss.to_bits(),
                    last.to_bits(),
                    "{hidden:?}, call {call}: the loss"
                );
                let probe: Vec<f32> = (0..64).map(|k| (k as f32 * 0.37).sin()).collect();
                assert_eq!(
                    called.q_values(&probe, 4).unwrap(),
                    one_by_one.q_values(&probe, 4).unwrap(),
                    "{hidden:?}, call {call}"
                );
                push(&mut replay, 30);
            }
        }
    }

    #[test]
    fn a_value_lasts_until_the_memo_forgets_and_only_while_it_is_in_use() {
        let mut memo = NextValueMemo::default();
        memo.keep(3, 1.5);
        assert_eq!(memo.get(3), None, "kept while not in use");
        memo.start();
        assert_eq!(memo.get(3), None);
        memo.keep(3, 1.5);
        memo.keep(7, -2.0);
        assert_eq!(
            (memo.get(3), memo.get(7), memo.get(5)),
            (Some(1.5), Some(-2.0), None)
        );
        memo.forget();
        assert_eq!((memo.get(3), memo.get(7)), (None, None));
        memo.keep(7, 4.0);
        memo.stop();
        assert_eq!(memo.get(7), None);
        // The generation's wrap-around forgets too.
        memo.start();
        memo.keep(1, 9.0);
        memo.generation = u32::MAX;
        memo.kept_in[1] = u32::MAX;
        memo.forget();
        assert_eq!(memo.get(1), None);
        assert!(memo.kept_in.iter().all(|&g| g != memo.generation));
    }
}
