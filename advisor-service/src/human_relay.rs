//! The advisor's side of human runs: each advice query of a human run is put to the human node
//! (`bpa/<exp>/<run>/human`) and answered when the person's answer comes back; meanwhile the
//! advisor keeps answering every other run. A person's advice is settled, stored in the run's
//! PPR table and published exactly like simulated advice, and logged on `advice-log`.

use std::collections::BTreeMap;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{Result, anyhow};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Reply};

use bpa_protocol::human_config::HUMAN_HOLD_MS;
use bpa_protocol::inbox::decode_sample;
use bpa_protocol::keys::Channel;
use bpa_protocol::messages::{AdviceQuery, AdviceRecord, AdviceReply, HumanAnswer, HumanQuery};
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, encode};

use crate::service::{AdvisorCore, Judged};

/// How long the advisor waits for the human node: its longest hold and a margin.
const HUMAN_NODE_TIMEOUT: Duration = Duration::from_millis(HUMAN_HOLD_MS + 500);

/// An actor's query waiting for its person.
struct Waiting {
    query: Query,
    judged: Vec<Judged>,
    episode: u64,
    step: u32,
    replies: FifoChannelHandler<Reply>,
}

/// What became of a human run's query.
pub enum Outcome {
    /// The person advised (or let the step go without advice): reply, publish, log.
    Settled {
        /// The actor's query, answered now.
        query: Query,
        /// The reply to it.
        reply: AdviceReply,
        /// The row for the run's `advice.csv`.
        record: AdviceRecord,
    },
    /// Away, paused, not due, or no human node: the actor asks again.
    Held {
        /// The actor's query, held.
        query: Query,
        /// The run's index in the plan.
        run: u32,
    },
}

/// Human runs' queries waiting for the person's answer, one per run.
#[derive(Default)]
pub struct HumanRelay {
    waiting: BTreeMap<u32, Waiting>,
}

/// Why a human run's query could not be put to its person.
#[derive(Debug, thiserror::Error)]
pub enum RelayError {
    /// The query was refused before it reached the relay.
    #[error(transparent)]
    Query(#[from] crate::service::QueryError),
    /// A query without the step to show.
    #[error("a human run's query carries nothing to show its person")]
    NothingShown,
    /// A query of several states (a person is asked one at a time).
    #[error("a human run's query has {0} states, not 1")]
    States(usize),
    /// The question could not be encoded.
    #[error(transparent)]
    Encode(#[from] bpa_protocol::EncodeError),
    /// zenoh refused the question.
    #[error("asking the human node on {key}: {message}")]
    Ask {
        /// The human node's key.
        key: String,
        /// zenoh's reason.
        message: String,
    },
}

impl HumanRelay {
    /// Whether any query waits for an answer.
    pub fn is_waiting(&self) -> bool {
        !self.waiting.is_empty()
    }

    /// Puts one step of a human run to the human node. A newer query of the same run replaces
    /// the older one (its actor gave up on it). An error says why the query is refused.
    pub fn ask(
        &mut self,
        session: &zenoh::Session,
        keys: &Keys,
        plan: &Plan,
        query: Query,
        q: &AdviceQuery,
        judged: Vec<Judged>,
    ) -> Result<(), RelayError> {
        let shown = q.shown.clone().ok_or(RelayError::NothingShown)?;
        let [j] = judged[..] else {
            return Err(RelayError::States(judged.len()));
        };
        let ask = HumanQuery {
            run: q.run,
            state: q.states.clone(),
            oracle: j.oracle as u8,
            cluster: j.cluster as u32,
            shown: shown.clone(),
        };
        let payload = encode(&ask)?;
        let key = keys.run_channel(&plan.runs[q.run as usize].name, Channel::Human);
        let replies = session
            .get(&key)
            .payload(payload)
            .timeout(HUMAN_NODE_TIMEOUT)
            .wait()
            .map_err(|e| RelayError::Ask {
                key: key.clone(),
                message: e.to_string(),
            })?;
        self.waiting.insert(
            q.run,
            Waiting {
                query,
                judged,
                episode: shown.episode,
                step: shown.step,
                replies,
            },
        );
        Ok(())
    }

    /// The queries whose person answered, or whose human node held them or did not answer.
    pub fn poll(&mut self, core: &mut AdvisorCore, rejects: &mut Rejects) -> Vec<Outcome> {
        let mut done = Vec::new();
        for (&run, w) in &self.waiting {
            let answer = match w.replies.try_recv() {
                Ok(Some(reply)) => match reply.result() {
                    Ok(sample) => {
                        decode_sample::<HumanAnswer>(sample, "human", rejects).filter(|a| {
                            let fits = a.run == run && a.episode == w.episode && a.step == w.step;
                            if !fits {
                                rejects.reject(
                                    "human",
                                    sample.key_expr().as_str(),
                                    Reason::RunMismatch,
                                    &format!(
                                        "an answer for run {} episode {} step {}",
                                        a.run, a.episode, a.step
                                    ),
                                );
                            }
                            fits
                        })
                    }
                    Err(_) => None,
                },
                Ok(None) => continue,
                // No (more) replies: the human node held the step, or is not there.
                Err(_) => None,
            };
            done.push((run, answer));
        }
        let mut outcomes = Vec::new();
        for (run, answer) in done {
            let Some(w) = self.waiting.remove(&run) else {
                continue;
            };
            match answer {
                Some(a) if !a.held => {
                    let action = a.action.filter(|&x| usize::from(x) < core.actions());
                    let given = [action.map(usize::from)];
                    let reply = core.settle(run, &w.judged, &given);
                    let j = w.judged[0];
                    let record = AdviceRecord {
                        run,
                        episode: w.episode,
                        step: w.step,
                        wall_ms: SystemTime::now()
                            .duration_since(UNIX_EPOCH)
                            .map_or(0, |d| d.as_millis() as u64),
                        action,
                        oracle_action: j.oracle as u8,
                        cluster: j.cluster as u32,
                        latency_ms: a.latency_ms.filter(|_| action.is_some()),
                    };
                    outcomes.push(Outcome::Settled {
                        query: w.query,
                        reply,
                        record,
                    });
                }
                _ => outcomes.push(Outcome::Held {
                    query: w.query,
                    run,
                }),
            }
        }
        outcomes
    }
}

/// Publishes a person's advice for the launcher's `advice.csv`.
pub fn publish_record(
    session: &zenoh::Session,
    keys: &Keys,
    plan: &Plan,
    record: &AdviceRecord,
) -> Result<()> {
    let key = keys.run_channel(&plan.runs[record.run as usize].name, Channel::AdviceLog);
    session
        .put(&key, encode(record)?)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow!("publishing on {key}: {e}"))
}
