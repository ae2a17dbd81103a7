//! Probabilistic policy reuse: a run's cluster → action table. An entry starts at the reuse
//! probability `initial` when advice is stored and loses `decay` every step of the run, floored
//! at 0 (paper 4.4). Decay is applied lazily from the step an entry was stored, which equals
//! decaying every entry at every step.

use std::collections::BTreeMap;

/// One cluster's stored advice.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Entry {
    /// The advised action.
    pub action: usize,
    /// Step of the run at which the advice was stored.
    pub stored_at: u64,
}

/// A run's cluster → action table (probabilistic policy reuse).
#[derive(Debug, Clone, PartialEq)]
pub struct PprTable {
    initial: f64,
    decay: f64,
    entries: BTreeMap<usize, Entry>,
}

impl PprTable {
    /// An empty table: stored advice starts at `initial` and loses `decay` a step.
    pub fn new(initial: f64, decay: f64) -> Self {
        PprTable {
            initial,
            decay,
            entries: BTreeMap::new(),
        }
    }

    /// Stores advice for `cluster` at `step`, replacing what was there.
    pub fn store(&mut self, cluster: usize, action: usize, step: u64) {
        self.entries.insert(
            cluster,
            Entry {
                action,
                stored_at: step,
            },
        );
    }

    /// Every entry by cluster (a checkpoint's copy).
    pub fn entries(&self) -> Vec<(usize, Entry)> {
        self.entries.iter().map(|(&c, &e)| (c, e)).collect()
    }

    /// Replaces every entry with `entries` (a checkpoint's).
    pub fn restore(&mut self, entries: Vec<(usize, Entry)>) {
        self.entries = entries.into_iter().collect();
    }

    /// The entry of `cluster`, if any.
    pub fn entry(&self, cluster: usize) -> Option<&Entry> {
        self.entries.get(&cluster)
    }

    /// The reuse probability of an entry at `step`.
    pub fn probability(&self, entry: &Entry, step: u64) -> f64 {
        let age = step.saturating_sub(entry.stored_at) as f64;
        (self.initial - self.decay * age).max(0.0)
    }

    /// The stored action for `cluster` and its reuse probability at `step`, if any is left.
    pub fn lookup(&self, cluster: usize, step: u64) -> Option<(usize, f64)> {
        let entry = self.entries.get(&cluster)?;
        let p = self.probability(entry, step);
        (p > 0.0).then_some((entry.action, p))
    }

    /// Clusters with an entry.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no cluster has an entry.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_start_at_initial_and_decay_per_step_to_zero() {
        let mut t = PprTable::new(0.8, 0.05);
        assert_eq!(t.lookup(2, 0), None);
        t.store(2, 1, 10);
        assert_eq!(t.lookup(2, 10), Some((1, 0.8)));
        let (_, p) = t.lookup(2, 14).unwrap();
        assert!((p - 0.6).abs() < 1e-12);
        assert!(
            t.lookup(2, 25).is_some(),
            "0.8 - 15 · 0.05 = 0.05 is still left"
        );
        assert_eq!(t.lookup(2, 26), None, "16 steps later nothing is left");
        t.store(2, 0, 30);
        assert_eq!(
            t.lookup(2, 30),
            Some((0, 0.8)),
            "new advice replaces the old"
        );
        assert_eq!(t.lookup(5, 30), None);
    }
}
