//! How an actor follows the shards that serve its runs: it waits for the learner and advisor
//! shards' tokens before it plays, and while it plays, it watches its learner shards' tokens and
//! follows the launcher's word when one goes (`Restart`, `Stop`, or a `Rollback` of that shard's
//! runs).

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use zenoh::Wait;
use zenoh::sample::{Sample, SampleKind};

use bpa_protocol::Keys;
use bpa_protocol::inbox::poll_control;
use bpa_protocol::keys::Role;
use bpa_protocol::messages::Control;
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::Rejects;
use bpa_protocol::shards::Shard;

use super::{ADVISOR_WAIT, Channels, RESTART_WAIT};
use crate::host::Host;

/// The learner shard whose token `s` is, when it serves this process's runs.
fn our_shard(channels: &Channels, s: &Sample) -> Option<u32> {
    channels
        .keys
        .shard_of_token(Role::Learner, s.key_expr().as_str())
        .filter(|i| channels.learner_shards.contains(i))
}

/// Waits until the token of every learner shard that serves this process's runs appears.
pub(super) fn wait_for_learner(
    channels: &Channels,
    plan: &Plan,
    deadline: Instant,
    wait: Duration,
) -> Result<()> {
    let mut seen = BTreeSet::new();
    while seen != channels.learner_shards {
        if Instant::now() > deadline {
            let missing: Vec<String> = channels
                .learner_shards
                .difference(&seen)
                .map(|i| format!("{i}/{}", plan.config.shards.learner))
                .collect();
            bail!(
                "no learner for experiment `{}` appeared within {wait:?} (learner shards not seen: {})",
                plan.config.name,
                missing.join(", ")
            );
        }
        if let Ok(Some(s)) = channels.learner.recv_timeout(Duration::from_millis(100))
            && let Some(i) = our_shard(channels, &s)
        {
            match s.kind() {
                SampleKind::Put => seen.insert(i),
                SampleKind::Delete => seen.remove(&i),
            };
        }
    }
    Ok(())
}

/// Waits for the tokens of the advisor shards that serve this process's advised runs (each
/// fits its clusters first); without them, advised runs go on without advice until one answers.
pub(super) fn wait_for_advisor(
    session: &zenoh::Session,
    keys: &Keys,
    plan: &Plan,
    runs: &[u32],
) -> Result<()> {
    let count = plan.config.shards.advisor.max(1);
    let wanted: BTreeSet<u32> = runs
        .iter()
        .filter(|&&r| plan.runs[r as usize].agent != bpa_protocol::plan::AgentKind::Baseline)
        .map(|&r| Shard::of_run(r, count).index)
        .collect();
    let until = Instant::now() + ADVISOR_WAIT;
    let mut seen = BTreeSet::new();
    while Instant::now() < until {
        let tokens = session
            .liveliness()
            .get(keys.alive_shards(Role::Advisor))
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| anyhow::anyhow!("looking for the advisor: {e}"))?;
        while let Ok(reply) = tokens.recv() {
            if let Ok(sample) = reply.result()
                && let Some(i) = keys.shard_of_token(Role::Advisor, sample.key_expr().as_str())
            {
                seen.insert(i);
            }
        }
        if wanted.is_subset(&seen) {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let missing: Vec<String> = wanted
        .difference(&seen)
        .map(|i| format!("{i}/{count}"))
        .collect();
    tracing::warn!(
        "no advisor within {ADVISOR_WAIT:?} (shards not seen: {}): advised runs go on without advice until one answers",
        missing.join(", ")
    );
    Ok(())
}

/// What a control message other than `Stop` does to the streams: `EndRun` ends a run solved
/// early; `Rollback` lets go of a run that another lease plays from its checkpoint (an actor of
/// the pool that died held it, or its learner shard was restarted), counted in `rolled_back`;
/// `Restart` sets `restart`.
pub(super) fn follow_control(
    host: &mut Host,
    c: Control,
    rolled_back: &mut u64,
    restart: &mut bool,
) {
    match c {
        Control::EndRun { run } => {
            for s in host.streams.iter_mut().filter(|s| s.run == run) {
                s.end();
            }
        }
        Control::Rollback { run, lease, .. } => {
            for s in host
                .streams
                .iter_mut()
                .filter(|s| s.run == run && s.lease != lease && !s.abandoned)
            {
                s.abandon();
                *rolled_back += 1;
            }
        }
        Control::Restart { .. } => *restart = true,
        Control::Stop { .. } => {}
    }
}

/// Takes in the learner shards' token changes: `gone` holds the shards of this process's runs
/// whose token went and has not come back.
fn learner_tokens(channels: &Channels, gone: &mut BTreeSet<u32>) {
    while let Ok(Some(s)) = channels.learner.try_recv() {
        if let Some(i) = our_shard(channels, &s) {
            match s.kind() {
                SampleKind::Delete => gone.insert(i),
                SampleKind::Put => gone.remove(&i),
            };
        }
    }
}

/// Whether a stream this process still plays needs a learner shard in `gone`.
fn needs_gone_shard(plan: &Plan, host: &Host, gone: &BTreeSet<u32>) -> bool {
    let count = plan.config.shards.learner;
    !gone.is_empty()
        && host
            .streams
            .iter()
            .any(|s| !s.abandoned && gone.contains(&Shard::of_run(s.run, count).index))
}

/// Follows the tokens of the learner shards that serve this process's runs. While one that a
/// stream needs is gone, it waits for what a supervising launcher does about it: `Restart` of
/// every process or `Stop` (returned: the reason, and whether it is a `Restart`), or the shard
/// restarted alone with its runs rolled back (`Rollback`: this process lets them go and plays
/// on). `None`: play goes on (the token came back, as when zenoh re-routes it while peers link
/// up, or no stream needs it any more). Neither within [`RESTART_WAIT`] is an error.
pub(super) fn follow_learner(
    plan: &Plan,
    channels: &Channels,
    host: &mut Host,
    gone: &mut BTreeSet<u32>,
    rejects: &mut Rejects,
    rolled_back: &mut u64,
) -> Result<Option<(String, bool)>> {
    learner_tokens(channels, gone);
    let until = Instant::now() + RESTART_WAIT;
    while needs_gone_shard(plan, host, gone) {
        if Instant::now() > until {
            let shards: Vec<String> = gone
                .iter()
                .map(|i| format!("{i}/{}", plan.config.shards.learner))
                .collect();
            bail!(
                "the learner went away (shards {}), and no launcher restarted it within {RESTART_WAIT:?}",
                shards.join(", ")
            );
        }
        let mut restart = false;
        if let Some(reason) = poll_control(&channels.control, rejects, |c| {
            follow_control(host, c, rolled_back, &mut restart)
        }) {
            return Ok(Some((reason, restart)));
        }
        std::thread::sleep(Duration::from_millis(20));
        learner_tokens(channels, gone);
    }
    Ok(None)
}
