//! An actor of the pool: joins an experiment without a fixed assignment, claims runs from the
//! launcher (a lease per run, which ends when this process's liveliness token goes), plays them
//! to their end, and asks again until every run is done.

use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use zenoh::Wait;

use bpa_protocol::inbox::{LauncherWatch, decode_sample, poll_end};
use bpa_protocol::messages::{LeaseGrant, LeaseRequest};
use bpa_protocol::plan::{ActorAssignment, Plan};
use bpa_protocol::rejects::Rejects;
use bpa_protocol::{Keys, encode};

use crate::process::ActorReport;

/// How long a joining actor looks for the launcher's lease queryable.
const LAUNCHER_WAIT: Duration = Duration::from_secs(60);
/// How often an actor with nothing to do asks again.
const ASK_AGAIN: Duration = Duration::from_millis(300);

/// An id for this process in the pool: `actor-p<pid>-<random>`, one key chunk.
pub fn actor_id() -> String {
    let mut bytes = [0u8; 4];
    let random = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| std::io::Read::read_exact(&mut f, &mut bytes))
        .map(|()| u32::from_le_bytes(bytes))
        .unwrap_or_else(|_| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.subsec_nanos())
        });
    format!("actor-p{}-{random:08x}", std::process::id())
}

/// Joins the pool as `id`, taking at most `max_runs` runs at a time, until every run is done
/// (or a `Stop`).
pub fn join(plan: &Plan, session: &zenoh::Session, id: &str, max_runs: u32) -> Result<ActorReport> {
    let keys = Keys::new(&plan.config.name)?;
    let token_key = keys.alive_actor(id)?;
    let _token = session
        .liveliness()
        .declare_token(token_key)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the actor's token: {e}"))?;
    let mut total = ActorReport::default();
    let mut rejects = Rejects::default();
    let mut last_answer = Instant::now();
    // Between runs (declared afresh each time, so nothing piles up while a run plays): the
    // experiment may be over, by a `Stop` or with its launcher gone.
    let mut idle = Idle::declare(session, &keys)?;
    loop {
        if let Some(reason) = idle.over(&mut rejects) {
            total.stop_reason = reason;
            break;
        }
        let Some(grant) = ask(session, &keys, id, max_runs, &mut rejects)? else {
            if last_answer.elapsed() > LAUNCHER_WAIT {
                bail!(
                    "no launcher of experiment `{}` answered a lease request within {LAUNCHER_WAIT:?}",
                    plan.config.name
                );
            }
            std::thread::sleep(ASK_AGAIN);
            continue;
        };
        last_answer = Instant::now();
        if grant.finished {
            total.stop_reason = "every run done".into();
            break;
        }
        if grant.runs.is_empty() {
            std::thread::sleep(ASK_AGAIN);
            continue;
        }
        let assignment = ActorAssignment {
            slots: grant
                .runs
                .iter()
                .flat_map(|g| (0..plan.config.actors.per_run).map(move |a| (g.run, a)))
                .collect(),
            leases: grant.runs.iter().map(|g| (g.run, g.lease)).collect(),
        };
        tracing::info!(runs = ?grant.runs, "leased");
        drop(idle);
        let r = crate::process::run(plan, &assignment, session)?;
        idle = Idle::declare(session, &keys)?;
        total.episodes += r.episodes;
        total.transitions += r.transitions;
        total.advice_missed += r.advice_missed;
        total.rolled_back += r.rolled_back;
        total.rounds += r.rounds;
        total.advice_wait_seconds += r.advice_wait_seconds;
        for (k, v) in r.produced {
            *total.produced.entry(k).or_default() += v;
        }
        for (k, v) in r.rejected {
            *total.rejected.entry(k).or_default() += v;
        }
        // Its runs are done (or were taken from it), or the launcher restarts: ask again.
        // A `Stop` ends the experiment for every process.
        let done = r
            .stop_reason
            .starts_with(crate::process::EVERY_EPISODE_DONE);
        total.stop_reason = r.stop_reason;
        if !(done || r.restart) {
            break;
        }
    }
    for (k, v) in rejects.to_map() {
        *total.rejected.entry(k).or_default() += v;
    }
    Ok(total)
}

/// What a pool actor listens to while it holds no run.
struct Idle {
    control: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    launcher: LauncherWatch,
}

impl Idle {
    fn declare(session: &zenoh::Session, keys: &Keys) -> Result<Self> {
        Ok(Idle {
            control: session
                .declare_subscriber(keys.control())
                .with(zenoh::handlers::FifoChannel::new(64))
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing to control: {e}"))?,
            launcher: LauncherWatch::declare(session, keys, true)
                .map_err(|e| anyhow::anyhow!("watching the launcher: {e}"))?,
        })
    }

    /// Why to stop: a `Stop` (a `Restart` is not one: ask again), or the launcher gone.
    fn over(&mut self, rejects: &mut Rejects) -> Option<String> {
        poll_end(&self.control, rejects)
            .filter(|(_, restart)| !restart)
            .map(|(reason, _)| reason)
            .or_else(|| self.launcher.gone())
    }
}

/// One lease request; `None` when no launcher answered.
fn ask(
    session: &zenoh::Session,
    keys: &Keys,
    id: &str,
    max_runs: u32,
    rejects: &mut Rejects,
) -> Result<Option<LeaseGrant>> {
    let request = encode(&LeaseRequest {
        actor: id.to_string(),
        max_runs,
    })?;
    let replies = session
        .get(keys.leases())
        .payload(request)
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(|e| anyhow::anyhow!("asking for leases: {e}"))?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result()
            && let Some(grant) = decode_sample::<LeaseGrant>(sample, "leases", rejects)
        {
            return Ok(Some(grant));
        }
    }
    Ok(None)
}
