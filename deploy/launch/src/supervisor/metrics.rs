//! The learner's and the advisor's TensorBoard scalars (`[results] tensorboard`): the launcher
//! subscribes to every run's `train-metrics` and `advisor-metrics` and writes them into the
//! run's event files beside its episodes (`bpa_results::tensorboard::RunEvents`).

use anyhow::{Result, anyhow};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;

use bpa_protocol::inbox::decode_sample;
use bpa_protocol::keys::Channel;
use bpa_protocol::messages::{AdvisorMetrics, TrainMetrics};
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_results::tensorboard::RunEvents;

use super::{SampleSubscriber, Supervisor};
use crate::progress::RunProgress;

/// The two subscriptions.
pub(super) struct MetricsInbox {
    train: SampleSubscriber,
    advisor: SampleSubscriber,
}

impl MetricsInbox {
    /// Subscribed, when the experiment writes event files.
    pub(super) fn declare(
        session: &zenoh::Session,
        keys: &bpa_protocol::Keys,
        tensorboard: bool,
    ) -> Result<Option<MetricsInbox>> {
        if !tensorboard {
            return Ok(None);
        }
        let subscribe = |channel: Channel| {
            session
                .declare_subscriber(keys.all_runs(channel))
                .with(FifoChannel::new(4096))
                .wait()
                .map_err(|e| anyhow!("subscribing to {}: {e}", channel.name()))
        };
        Ok(Some(MetricsInbox {
            train: subscribe(Channel::TrainMetrics)?,
            advisor: subscribe(Channel::AdvisorMetrics)?,
        }))
    }

    /// Drops what came (the processes that sent it were stopped, and their runs roll back).
    pub(super) fn discard(&self) {
        while let Ok(Some(_)) = self.train.try_recv() {}
        while let Ok(Some(_)) = self.advisor.try_recv() {}
    }
}

impl MetricsInbox {
    /// Writes every scalar that came since the last call into its run's event files; one whose
    /// key and body name different runs is counted as rejected.
    pub(super) fn write(
        &self,
        keys: &bpa_protocol::Keys,
        plan: &Plan,
        runs: &mut [RunProgress],
        rejects: &mut Rejects,
    ) -> Result<()> {
        while let Ok(Some(sample)) = self.train.try_recv() {
            let Some(m) = decode_sample::<TrainMetrics>(&sample, "train-metrics", rejects) else {
                continue;
            };
            if let Some(events) =
                events_of(keys, plan, runs, rejects, &sample, m.run, "train-metrics")
            {
                events.train(&m)?;
            }
        }
        while let Ok(Some(sample)) = self.advisor.try_recv() {
            let Some(m) = decode_sample::<AdvisorMetrics>(&sample, "advisor-metrics", rejects)
            else {
                continue;
            };
            if let Some(events) =
                events_of(keys, plan, runs, rejects, &sample, m.run, "advisor-metrics")
            {
                events.advisor(&m)?;
            }
        }
        Ok(())
    }
}

/// The event files of the run that both `sample`'s key and its body (`run`) name.
fn events_of<'r>(
    keys: &bpa_protocol::Keys,
    plan: &Plan,
    runs: &'r mut [RunProgress],
    rejects: &mut Rejects,
    sample: &zenoh::sample::Sample,
    run: u32,
    channel: &str,
) -> Option<&'r mut RunEvents> {
    let key = sample.key_expr().as_str();
    let by_key = keys
        .run_of(key)
        .and_then(|name| plan.runs.iter().position(|r| r.name == name));
    if by_key != Some(run as usize) {
        rejects.reject(
            channel,
            key,
            Reason::RunMismatch,
            &format!("message says run {run}"),
        );
        return None;
    }
    runs.get_mut(run as usize)?.events.as_mut()
}

impl Supervisor<'_> {
    /// Writes the scalars that came since the last turn.
    pub(super) fn take_metrics(&mut self) -> Result<()> {
        match &self.metrics {
            Some(inbox) => inbox.write(&self.keys, self.plan, &mut self.runs, &mut self.rejects),
            None => Ok(()),
        }
    }
}
