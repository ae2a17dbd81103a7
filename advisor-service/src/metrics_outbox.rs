//! The advisor's TensorBoard scalars of each run it serves (`advice/answers`,
//! `advice/ppr_entries`, `advice/ppr_live`): sent to the launcher, which writes them, every
//! [`METRICS_EVERY`] while a run's counts move, from the advisor's own thread (never inside an
//! answer). Only with `[results] tensorboard`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use bpa_protocol::keys::Channel;
use bpa_protocol::messages::AdvisorMetrics;
use bpa_protocol::plan::{AgentKind, Plan};
use bpa_protocol::{Keys, encode};

use crate::service::AdvisorCore;

/// How often a run's advisor scalars go out while they change.
pub const METRICS_EVERY: Duration = Duration::from_millis(250);

/// A publisher per advised run served here, and what each last sent.
pub struct MetricsOutbox {
    publishers: BTreeMap<u32, zenoh::pubsub::Publisher<'static>>,
    sent: BTreeMap<u32, AdvisorMetrics>,
    last: Instant,
}

impl MetricsOutbox {
    /// Publishers for the advised runs of `plan` that `serves` (none without `[results]
    /// tensorboard`).
    pub fn declare(
        session: &zenoh::Session,
        keys: &Keys,
        plan: &Plan,
        serves: impl Fn(u32) -> bool,
    ) -> Result<Self> {
        let mut publishers = BTreeMap::new();
        if plan.config.results.tensorboard {
            for run in plan
                .runs
                .iter()
                .filter(|r| r.agent != AgentKind::Baseline && serves(r.index))
            {
                let publisher = session
                    .declare_publisher(keys.run_channel(&run.name, Channel::AdvisorMetrics))
                    .congestion_control(CongestionControl::Block)
                    .wait()
                    .map_err(|e| {
                        anyhow!(
                            "declaring the advisor-scalars publisher of {}: {e}",
                            run.name
                        )
                    })?;
                publishers.insert(run.index, publisher);
            }
        }
        Ok(MetricsOutbox {
            publishers,
            sent: BTreeMap::new(),
            last: Instant::now(),
        })
    }

    /// Whether the interval has passed (at once for `Duration::ZERO`): then [`Self::changed`]
    /// is worth taking under the desk's lock.
    pub fn due(&self, every: Duration) -> bool {
        !self.publishers.is_empty() && self.last.elapsed() >= every
    }

    /// The runs' scalars that differ from what was last sent.
    pub fn changed(&mut self, core: &AdvisorCore) -> Vec<AdvisorMetrics> {
        self.last = Instant::now();
        core.runs()
            .filter(|(run, _)| self.publishers.contains_key(run))
            .map(|(run, advisor)| advisor.metrics(run))
            .filter(|m| self.sent.get(&m.run) != Some(m))
            .collect()
    }

    /// Publishes `metrics` (from [`Self::changed`]).
    pub fn publish(&mut self, metrics: Vec<AdvisorMetrics>) -> Result<()> {
        for m in metrics {
            let Some(publisher) = self.publishers.get(&m.run) else {
                continue;
            };
            let key = publisher.key_expr().as_str();
            publisher
                .put(encode(&m)?)
                .wait()
                .map_err(|e| anyhow!("publishing the advisor scalars on {key}: {e}"))?;
            self.sent.insert(m.run, m);
        }
        Ok(())
    }
}
