//! What an actor process hosts: its environment streams and, per run, a copy of the policy,
//! kept current from the learner's weights (records that do not load are counted, never used).

use anyhow::Result;
use burn::prelude::Device;
use zenoh::sample::Sample;

use bpa_protocol::Keys;
use bpa_protocol::inbox::decode_sample;
use bpa_protocol::messages::PolicyWeights;
use bpa_protocol::plan::{ActorAssignment, Plan};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_qnet::{GreedyPolicy, NetError, NetShape, QNet};

use crate::stream::{Greedy, Stream};

/// A run's policy as this process knows it.
pub struct RunPolicy {
    policy: GreedyPolicy,
    /// The version of the weights loaded (episodes the learner had taken in).
    pub version: u64,
    /// Transitions the learner has taken in from each actor of the run, as it last said.
    pub consumed: Vec<u64>,
    /// Episodes the learner has taken in from each actor of the run.
    pub episodes: Vec<u64>,
    /// The lease this process holds the run under: weights of another lease are not its own.
    pub lease: u32,
}

impl RunPolicy {
    /// Transitions the learner has taken in from actor `actor` of the run, as it last said.
    pub fn consumed_of(&self, actor: u32) -> u64 {
        self.consumed.get(actor as usize).copied().unwrap_or(0)
    }
}

impl Greedy for RunPolicy {
    fn greedy(&mut self, obs: &[f32]) -> Result<usize, NetError> {
        self.policy.greedy(obs)
    }
}
/// The streams this process hosts and the policy of each run they belong to.
pub struct Host {
    /// The environment streams, in the order they step.
    pub streams: Vec<Stream>,
    /// The runs served, sorted; `policies[k]` belongs to `run_ids[k]`.
    pub run_ids: Vec<u32>,
    /// Each run's policy.
    pub policies: Vec<RunPolicy>,
}

impl Host {
    /// The streams and policies of `assignment` (no weights yet).
    pub fn new(plan: &Plan, assignment: &ActorAssignment) -> Result<Self> {
        let shape = NetShape::of_plan(plan);
        let device = Device::flex();
        let mut streams = assignment
            .slots
            .iter()
            .map(|&(run, actor)| Stream::new(plan, run, actor))
            .collect::<Result<Vec<_>, _>>()?;
        for s in &mut streams {
            s.lease = assignment.lease_of(s.run);
        }
        let mut run_ids: Vec<u32> = assignment.slots.iter().map(|s| s.0).collect();
        run_ids.sort_unstable();
        run_ids.dedup();
        let policies = run_ids
            .iter()
            .map(|&run| {
                Ok(RunPolicy {
                    lease: assignment.lease_of(run),
                    policy: GreedyPolicy::new(QNet::new(&shape, &device)?, shape.obs_dim)?,
                    version: 0,
                    consumed: vec![0; plan.config.actors.per_run as usize],
                    episodes: vec![0; plan.config.actors.per_run as usize],
                })
            })
            .collect::<Result<Vec<_>, NetError>>()?;
        Ok(Host {
            streams,
            run_ids,
            policies,
        })
    }

    /// Whether the learner has taken in every transition stream `i` sent.
    pub fn all_taken_in(&self, i: usize) -> bool {
        let s = &self.streams[i];
        s.abandoned
            || self
                .slot_of(s.run)
                .is_none_or(|k| self.policies[k].consumed_of(s.actor) >= s.sent)
    }

    /// Transitions stream `i` sent that the learner has not taken in yet.
    pub fn unconsumed(&self, i: usize) -> u64 {
        let s = &self.streams[i];
        let taken = self
            .slot_of(s.run)
            .map_or(0, |k| self.policies[k].consumed_of(s.actor));
        s.sent.saturating_sub(taken)
    }

    /// The index of `run` in `run_ids` and `policies`.
    pub fn slot_of(&self, run: u32) -> Option<usize> {
        self.run_ids.binary_search(&run).ok()
    }
}

/// Routes one weights sample to its run's policy and wakes that run's waiting streams.
pub fn on_weights(
    sample: Sample,
    keys: &Keys,
    plan: &Plan,
    host: &mut Host,
    rejects: &mut Rejects,
) {
    let key = sample.key_expr().as_str().to_string();
    let run = keys
        .run_of(&key)
        .and_then(|name| plan.runs.iter().find(|r| r.name == name));
    let Some(k) = run.and_then(|r| host.slot_of(r.index)) else {
        rejects.reject(
            "weights",
            &key,
            Reason::UnknownRun,
            &"not a run of this actor",
        );
        return;
    };
    let run = host.run_ids[k];
    if let Some(version) = apply_weights(&sample, run, &mut host.policies[k], rejects) {
        let policy = &host.policies[k];
        for s in host.streams.iter_mut().filter(|s| s.run == run) {
            s.weights_arrived(version, policy.consumed_of(s.actor));
        }
    }
}

/// Whether `sample` holds weights of the run under a newer lease than `policy`'s: the run was
/// rolled back or re-leased after this actor was granted it.
/// A message that does not decode is left to `apply_weights` to count and log.
pub fn superseded(sample: &Sample, policy: &RunPolicy) -> bool {
    bpa_protocol::codec::decode::<PolicyWeights>(&sample.payload().to_bytes())
        .is_ok_and(|w| w.lease > policy.lease)
}

/// Loads the weights in `sample` into run `run`'s `policy`, counting what is refused; the version
/// loaded, if any.
pub fn apply_weights(
    sample: &Sample,
    run: u32,
    policy: &mut RunPolicy,
    rejects: &mut Rejects,
) -> Option<u64> {
    let key = sample.key_expr().as_str();
    let weights = decode_sample::<PolicyWeights>(sample, "weights", rejects)?;
    if weights.run != run {
        rejects.reject(
            "weights",
            key,
            Reason::RunMismatch,
            &format!("message says run {}", weights.run),
        );
        return None;
    }
    if weights.lease != policy.lease {
        // Weights of the run before it was rolled back, or after it was taken from us.
        rejects.reject(
            "weights",
            key,
            Reason::StaleLease,
            &format!("lease {} of {}", weights.lease, policy.lease),
        );
        return None;
    }
    for (mine, &theirs) in policy.consumed.iter_mut().zip(&weights.consumed) {
        *mine = (*mine).max(theirs);
    }
    for (mine, &theirs) in policy.episodes.iter_mut().zip(&weights.episodes) {
        *mine = (*mine).max(theirs);
    }
    if weights.version < policy.version {
        return Some(policy.version);
    }
    match policy.policy.load_bytes(&weights.record) {
        Ok(()) => {
            policy.version = weights.version;
            Some(weights.version)
        }
        Err(e) => {
            rejects.reject("weights", key, Reason::BadRecord, &e);
            None
        }
    }
}
