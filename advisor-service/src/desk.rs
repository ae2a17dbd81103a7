//! The advisor's desk: what answering needs (the runs, their leases and checkpoints, the
//! person's relay, the PPR changes to publish, the counts), and the answering itself.
//!
//! Advice rounds are answered on zenoh's own thread, in the round queryable's callback
//! ([`serve_round`]): handing each round to the advisor's thread and the reply back cost two
//! wake-ups of a thread on a busy core per step of the experiment (docs/ARCHITECTURE.md,
//! "Advice"). The desk is therefore shared behind a lock; the advisor's thread takes it for
//! what is left (control, human runs, queries on one run's key) and publishes outside it.
//! A round at a checkpoint boundary writes that checkpoint first, on zenoh's thread too: the
//! round's reply waits for it either way.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use anyhow::{Result, bail};
use zenoh::Wait;
use zenoh::query::Query;

use bpa_protocol::checkpoint::ResumePoints;
use bpa_protocol::messages::{AdviceQuery, AdviceReply, AdviceRound, AdviceRoundReply};
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, decode, encode};

use crate::human_relay::{HumanRelay, Outcome, RelayError, publish_record};
use crate::ppr_outbox::PprQueue;
use crate::process::AdvisorReport;
use crate::service::AdvisorCore;

/// The desk as the advisor's thread and zenoh's callback share it.
pub type SharedDesk = Arc<Mutex<Desk>>;

/// The desk. A lock poisoned by a panic on another thread is taken all the same, so that the
/// advisor can still report and stop.
pub fn lock(desk: &SharedDesk) -> MutexGuard<'_, Desk> {
    desk.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Answers an advice round on zenoh's thread. What cannot go on (a checkpoint that cannot be
/// written) is kept for the advisor's thread, which stops on it; later rounds go unanswered.
pub fn serve_round(desk: &SharedDesk, query: Query) {
    let mut desk = lock(desk);
    if desk.failed.is_some() {
        return;
    }
    if let Err(e) = desk.on_round(query) {
        desk.failed = Some(e);
    }
}

/// The advisor's state while it serves: the runs, their leases and checkpoints, the person's
/// relay, the PPR changes to publish, and what it counted.
pub struct Desk {
    plan: Plan,
    session: zenoh::Session,
    keys: Keys,
    index_of: BTreeMap<String, u32>,
    leases: BTreeMap<u32, u32>,
    core: AdvisorCore,
    saving: Option<crate::saving::Saving>,
    relay: HumanRelay,
    /// PPR changes waiting to be published.
    pub ppr: PprQueue,
    /// Queries refused, by channel and reason.
    pub rejects: Rejects,
    /// The advisor's counts for its exit report.
    pub report: AdvisorReport,
    /// Why answering stopped, for the advisor's thread to stop on.
    pub failed: Option<anyhow::Error>,
}

impl Desk {
    /// The desk of `plan`'s advised runs.
    pub fn new(
        plan: &Plan,
        session: &zenoh::Session,
        keys: Keys,
        core: AdvisorCore,
        saving: Option<crate::saving::Saving>,
        resume: &ResumePoints,
    ) -> Desk {
        Desk {
            plan: plan.clone(),
            session: session.clone(),
            keys,
            index_of: plan
                .runs
                .iter()
                .map(|r| (r.name.clone(), r.index))
                .collect(),
            // Per run: the lease whose queries count (a roll-back moves it on).
            leases: plan
                .runs
                .iter()
                .map(|r| (r.index, resume.lease_of(&r.name)))
                .collect(),
            core,
            saving,
            relay: HumanRelay::default(),
            ppr: PprQueue::default(),
            rejects: Rejects::default(),
            report: AdvisorReport::default(),
            failed: None,
        }
    }

    /// The advisor's work (its runs, their tables).
    pub fn core(&self) -> &AdvisorCore {
        &self.core
    }

    /// Whether a person's answer is awaited (the advisor's thread then looks every millisecond).
    pub fn waits_on_a_person(&self) -> bool {
        self.relay.is_waiting()
    }

    /// A pool actor died: run `run` goes back to its checkpoint at `episode`, under `lease`;
    /// nothing to do when that lease is already in force (its first query came first).
    pub fn roll_back(&mut self, run: u32, episode: u64, lease: u32) -> Result<()> {
        // A baseline run, or another advisor shard's.
        if !self.core.serves(run) {
            return Ok(());
        }
        if self.leases.get(&run).is_some_and(|&known| known >= lease) {
            return Ok(());
        }
        match &mut self.saving {
            Some(saving) => saving.roll_back(&mut self.core, &self.plan, run, episode)?,
            None if episode == 0 => {
                if let Some(spec) = self.plan.runs.iter().find(|r| r.index == run)
                    && let Some(advisor) = self.core.run_mut(run)
                {
                    let fresh = advisor.fresh_state(spec.seed);
                    advisor.restore(fresh)?;
                }
            }
            None => bail!("rolling run {run} back to episode {episode} needs --out"),
        }
        self.leases.insert(run, lease);
        self.report.rollbacks += 1;
        Ok(())
    }

    /// What people answered (or that they are away): replies to the held queries.
    pub fn poll_human(&mut self) -> Result<()> {
        for outcome in self.relay.poll(&mut self.core, &mut self.rejects) {
            match outcome {
                Outcome::Settled {
                    query,
                    reply,
                    record,
                } => {
                    self.report.human_answers += 1;
                    // The record first: it is on its way before the step it describes is taken.
                    publish_record(&self.session, &self.keys, &self.plan, &record)?;
                    send_reply(&query, &reply, &mut self.rejects);
                    if let Some(update) = self.core.take_ppr_update() {
                        self.ppr.add(update);
                    }
                }
                Outcome::Held { query, run } => {
                    let held = AdviceReply {
                        run,
                        advice: Vec::new(),
                        held: true,
                    };
                    send_reply(&query, &held, &mut self.rejects);
                }
            }
        }
        Ok(())
    }

    /// Whether `q` counts: of a run it serves, under the run's lease (else it is counted as
    /// rejected on `key`). A run at a checkpoint boundary is saved first.
    fn admit(&mut self, key: &str, q: &AdviceQuery) -> Result<bool> {
        let mut lease = self.leases.get(&q.run).copied().unwrap_or(0);
        if q.lease > lease {
            // The run's new actor asks before the launcher's roll-back reached this advisor (or
            // before it listened: it was still fitting its clusters): its first query is at the
            // episode where the run starts again.
            let episode = q.episodes.iter().copied().min().unwrap_or(0);
            self.roll_back(q.run, episode, q.lease)?;
            lease = q.lease;
        }
        if q.lease != lease {
            // From an actor that died; its run was rolled back and is played again.
            self.rejects.reject(
                "advice",
                key,
                Reason::StaleLease,
                &format!("lease {} of {lease}", q.lease),
            );
            return Ok(false);
        }
        if let Some(saving) = &mut self.saving {
            // A checkpoint that cannot be written (a full disk) stops the advisor, naming it.
            saving.before(&self.core, q)?;
            self.report.checkpoints = saving.written;
        }
        Ok(true)
    }

    /// A simulated run's answer (its PPR changes queued for publishing), or `None` when the
    /// query is refused (counted on `key`).
    fn answer(&mut self, key: &str, q: &AdviceQuery) -> Option<AdviceReply> {
        match self.core.answer(q) {
            Ok(reply) => {
                self.report.queries += 1;
                *self.report.asked.entry(q.run).or_default() += q.envs.len() as u64;
                if let Some(update) = self.core.take_ppr_update() {
                    self.ppr.add(update);
                }
                Some(reply)
            }
            Err(e) => {
                self.rejects
                    .reject("advice", key, Reason::Refused, &e.to_string());
                None
            }
        }
    }

    /// Whether `run` takes advice, from an advisor shard other than this one when this one
    /// does not serve it.
    fn serves_elsewhere(&self, run: u32) -> bool {
        self.plan
            .runs
            .iter()
            .any(|r| r.index == run && r.agent != bpa_protocol::plan::AgentKind::Baseline)
    }

    /// A query on one run's key: a human run's goes to its person, a simulated run's is
    /// answered at once.
    pub fn on_run_query(&mut self, query: Query) -> Result<()> {
        let key = query.key_expr().as_str().to_string();
        let Some(q) = decode_query::<AdviceQuery>(&query, &key, &mut self.rejects) else {
            return Ok(());
        };
        // Another advisor shard's run (every shard hears every run's key): its shard answers.
        if self.keys.run_of(&key).and_then(|r| self.index_of.get(r)) == Some(&q.run)
            && !self.core.serves(q.run)
            && self.serves_elsewhere(q.run)
        {
            return Ok(());
        }
        if self.keys.run_of(&key).and_then(|r| self.index_of.get(r)) != Some(&q.run) {
            self.rejects.reject(
                "advice",
                &key,
                Reason::RunMismatch,
                &format!("message says run {}", q.run),
            );
            return Ok(());
        }
        if !self.admit(&key, &q)? {
            return Ok(());
        }
        if self.core.is_human(q.run) {
            let asked = self
                .core
                .judge(&q)
                .map_err(RelayError::from)
                .and_then(|judged| {
                    self.relay
                        .ask(&self.session, &self.keys, &self.plan, query, &q, judged)
                });
            match asked {
                Ok(()) => {
                    self.report.queries += 1;
                    *self.report.asked.entry(q.run).or_default() += q.envs.len() as u64;
                }
                Err(e) => self
                    .rejects
                    .reject("advice", &key, Reason::Refused, &e.to_string()),
            }
            return Ok(());
        }
        if let Some(reply) = self.answer(&key, &q) {
            send_reply(&query, &reply, &mut self.rejects);
        }
        Ok(())
    }

    /// An advice round: every query answered in order, in one reply. A human run's query has
    /// no place in a round (its person may hold it): refused.
    fn on_round(&mut self, query: Query) -> Result<()> {
        let key = query.key_expr().as_str().to_string();
        let Some(round) = decode_query::<AdviceRound>(&query, &key, &mut self.rejects) else {
            return Ok(());
        };
        let mut replies = Vec::with_capacity(round.queries.len());
        for q in &round.queries {
            if self.core.is_human(q.run) {
                self.rejects.reject(
                    "advice",
                    &key,
                    Reason::Refused,
                    &format!("run {} is advised by a person: ask on its own key", q.run),
                );
                continue;
            }
            if self.admit(&key, q)?
                && let Some(reply) = self.answer(&key, q)
            {
                replies.push(reply);
            }
        }
        send_reply(&query, &AdviceRoundReply { replies }, &mut self.rejects);
        Ok(())
    }
}

/// The message a query carries, or `None` (counted on `key`) when it has none or it does not
/// decode.
fn decode_query<M: bpa_protocol::Message>(
    query: &Query,
    key: &str,
    rejects: &mut Rejects,
) -> Option<M> {
    let Some(payload) = query.payload() else {
        rejects.reject("advice", key, Reason::Empty, &"a query without a payload");
        return None;
    };
    match decode::<M>(&payload.to_bytes()) {
        Ok(m) => Some(m),
        Err(e) => {
            rejects.reject("advice", key, Reason::Decode(e.label()), &e);
            None
        }
    }
}

/// Replies to an actor's query (one run's reply, or a round's); a reply that cannot be encoded
/// is counted.
fn send_reply<M: bpa_protocol::Message>(query: &Query, reply: &M, rejects: &mut Rejects) {
    let key = query.key_expr().as_str();
    match encode(reply) {
        Ok(bytes) => {
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).wait() {
                tracing::warn!("replying on {key}: {e}");
            }
        }
        Err(e) => rejects.reject("advice", key, Reason::Encode, &e),
    }
}
