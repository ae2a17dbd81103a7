//! The PPR changes the advisor has yet to publish: each persistent run's stored entries, merged
//! (a cluster stored twice keeps its newer entry, [`PprQueue`]) and published together every few
//! milliseconds on the run's `ppr` key, through a publisher declared once per run
//! ([`PprOutbox`]). Actors' replicas are a fallback for steps that get no reply, so the lag costs
//! nothing, and the advisor sends one message per run and interval instead of one per query.
//!
//! The queue lives with the answers (they fill it, on zenoh's thread); the publishers stay with
//! the advisor's own thread, which takes what is due and puts it outside the answers' lock, so a
//! put that waits for room never holds up an answer.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use bpa_protocol::keys::Channel;
use bpa_protocol::messages::PprUpdate;
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, encode};

/// The entries stored since the last publication, merged per run.
pub struct PprQueue {
    pending: BTreeMap<u32, PprUpdate>,
    last: Instant,
}

impl Default for PprQueue {
    fn default() -> Self {
        PprQueue {
            pending: BTreeMap::new(),
            last: Instant::now(),
        }
    }
}

impl PprQueue {
    /// Queues the entries one answer stored.
    pub fn add(&mut self, update: PprUpdate) {
        match self.pending.get_mut(&update.run) {
            None => {
                self.pending.insert(update.run, update);
            }
            Some(queued) => merge(queued, update),
        }
    }

    /// What is queued, once `every` has passed since the last time (at once for
    /// `Duration::ZERO`); nothing otherwise.
    pub fn take_due(&mut self, every: Duration) -> BTreeMap<u32, PprUpdate> {
        if self.pending.is_empty() || self.last.elapsed() < every {
            return BTreeMap::new();
        }
        self.last = Instant::now();
        std::mem::take(&mut self.pending)
    }
}

/// A publisher per persistent run.
pub struct PprOutbox {
    publishers: BTreeMap<u32, zenoh::pubsub::Publisher<'static>>,
}

impl PprOutbox {
    /// A publisher for each persistent run of `plan` that `serves`.
    pub fn declare(
        session: &zenoh::Session,
        keys: &Keys,
        plan: &Plan,
        serves: impl Fn(u32) -> bool,
    ) -> Result<Self> {
        let mut publishers = BTreeMap::new();
        for run in plan
            .runs
            .iter()
            .filter(|r| r.agent.keeps_advice() && serves(r.index))
        {
            let publisher = session
                .declare_publisher(keys.run_channel(&run.name, Channel::Ppr))
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow!("declaring the PPR publisher of {}: {e}", run.name))?;
            publishers.insert(run.index, publisher);
        }
        Ok(PprOutbox { publishers })
    }

    /// Publishes `updates` (from [`PprQueue::take_due`]); returns how many went out.
    pub fn publish(&self, updates: BTreeMap<u32, PprUpdate>, rejects: &mut Rejects) -> Result<u64> {
        let mut sent = 0;
        for (run, update) in updates {
            let Some(publisher) = self.publishers.get(&run) else {
                continue;
            };
            let key = publisher.key_expr().as_str();
            match encode(&update) {
                Ok(bytes) => {
                    publisher
                        .put(bytes)
                        .wait()
                        .map_err(|e| anyhow!("publishing a PPR update on {key}: {e}"))?;
                    sent += 1;
                }
                Err(e) => rejects.reject("ppr", key, Reason::Encode, &e),
            }
        }
        Ok(sent)
    }
}

/// `newer`'s entries over `queued`'s: a cluster keeps its newest entry.
fn merge(queued: &mut PprUpdate, newer: PprUpdate) {
    queued.step = newer.step;
    for e in newer.entries {
        match queued.entries.iter_mut().find(|q| q.cluster == e.cluster) {
            Some(q) => *q = e,
            None => queued.entries.push(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bpa_protocol::messages::PprEntry;

    fn entry(cluster: u32, action: u8, probability: f32) -> PprEntry {
        PprEntry {
            cluster,
            action,
            probability,
        }
    }

    #[test]
    fn a_cluster_stored_twice_keeps_its_newer_entry() {
        let mut queued = PprUpdate {
            run: 1,
            step: 5,
            entries: vec![entry(0, 1, 0.8), entry(2, 0, 0.8)],
        };
        merge(
            &mut queued,
            PprUpdate {
                run: 1,
                step: 9,
                entries: vec![entry(2, 1, 0.8), entry(3, 0, 0.8)],
            },
        );
        assert_eq!(queued.step, 9);
        assert_eq!(
            queued.entries,
            vec![entry(0, 1, 0.8), entry(2, 1, 0.8), entry(3, 0, 0.8)]
        );
    }
}
