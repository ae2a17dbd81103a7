//! One learner worker: the runs it owns, trained on its own thread. The process loop
//! ([`crate::process`]) hands each run's transitions to the worker that owns the run, in the order
//! they arrived, so a run's numbers do not depend on how many workers there are; runs of other
//! workers train at the same time on other cores.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use zenoh::Wait;

use bpa_protocol::encode;
use bpa_protocol::inbox::decode_sample;
use bpa_protocol::messages::{
    PolicyWeights, TRAIN_METRICS_EVERY_UPDATES, TrainMetrics, TransitionBatch,
};
use bpa_protocol::plan::{Plan, Schedule, WeightsEvery};
use bpa_protocol::rejects::{Reason, Rejects};

use crate::process::{LearnerOptions, build_trainer};
use crate::saver::SaverHandle;
use crate::trainer::{Consumed, RunTrainer};

/// Async schedule: the most often one run's weights are published.
const ASYNC_PUBLISH_EVERY: Duration = Duration::from_millis(20);
/// How long a worker waits for work before it looks at its async runs.
const IDLE_WAIT: Duration = Duration::from_millis(5);

/// What the process loop hands a worker.
pub enum Work {
    /// A transitions sample of one of the worker's runs (its index in the plan).
    Batch(usize, zenoh::sample::Sample),
    /// The run goes back to its checkpoint at `episode` (0: afresh) under `lease`.
    Rollback {
        /// The run's index in the plan.
        run: usize,
        /// The checkpoint's episode boundary.
        episode: u64,
        /// The run's new lease.
        lease: u32,
    },
}

/// One run as its worker holds it.
pub struct RunState {
    /// The run's replay, DQN and schedule.
    pub trainer: RunTrainer,
    /// The policy record and the number of updates it was taken at.
    record: (u64, Vec<u8>),
    /// When, and at how many updates and transitions taken in, weights were last published.
    last_publish: (Instant, u64, u64),
    /// The lease whose transitions count (a roll-back moves it on).
    lease: u32,
}

impl RunState {
    /// A run held under `lease`, its policy record encoded.
    pub fn new(trainer: RunTrainer, lease: u32) -> Result<Self> {
        let record = (
            trainer.dqn().updates(),
            trainer.dqn().policy_bytes().map_err(anyhow::Error::msg)?,
        );
        Ok(RunState {
            trainer,
            record,
            last_publish: (Instant::now(), 0, 0),
            lease,
        })
    }

    /// Transitions taken into the run's replay.
    pub fn taken_in(&self) -> u64 {
        self.trainer.actors().iter().map(|a| a.transitions).sum()
    }
}

/// What a worker did, handed back when it stops.
pub struct WorkerReport {
    /// Its runs.
    pub runs: BTreeMap<usize, RunState>,
    /// Transitions taken in.
    pub transitions: u64,
    /// Messages refused, by channel and reason.
    pub rejects: Rejects,
}

/// A worker's runs and what it shares with the process loop.
pub struct Worker<'a> {
    /// The experiment.
    pub plan: &'a Plan,
    /// How the learner runs.
    pub options: &'a LearnerOptions,
    /// The worker's runs, by index.
    pub runs: BTreeMap<usize, RunState>,
    /// Every run's latest encoded weights message (the process loop answers queries from it).
    pub latest: &'a [Mutex<Vec<u8>>],
    /// The weights publisher of each run this learner serves, by index.
    pub publishers: &'a BTreeMap<usize, zenoh::pubsub::Publisher<'a>>,
    /// The training-scalars publisher of each run (`[results] tensorboard`; empty without).
    pub metrics: &'a BTreeMap<usize, zenoh::pubsub::Publisher<'a>>,
    /// The checkpoint writer, when checkpoints are written.
    pub saver: Option<SaverHandle>,
    /// Bytes per observation value (4: f32; 1: image bytes).
    pub bytes_per_value: usize,
}

impl Worker<'_> {
    /// Takes work until the process loop hangs up; an error (a checkpoint that cannot be
    /// written, weights that cannot be published) stops the worker, and the process with it.
    pub fn serve(mut self, work: Receiver<Work>) -> Result<WorkerReport> {
        let mut rejects = Rejects::default();
        let mut transitions = 0u64;
        for i in self.runs.keys().copied().collect::<Vec<_>>() {
            self.refresh(i)?;
        }
        loop {
            match work.recv_timeout(IDLE_WAIT) {
                Ok(Work::Batch(i, sample)) => {
                    let Some(consumed) = self.take_in(i, &sample, &mut rejects)? else {
                        continue;
                    };
                    let saved = self.state(i)?.trainer.take_saved();
                    if let Some(saver) = &self.saver {
                        // A checkpoint that cannot be written (a full disk) stops the learner.
                        saver.failed()?;
                        for (episode, payload) in saved {
                            saver.save(&self.plan.runs[i].name, episode, payload);
                        }
                    }
                    transitions += consumed.transitions as u64;
                    self.report_training(i, &consumed)?;
                    if self.publish_due(i, &consumed)? {
                        self.publish(i)?;
                    }
                }
                Ok(Work::Rollback {
                    run,
                    episode,
                    lease,
                }) => self.roll_back(run, episode, lease)?,
                Err(RecvTimeoutError::Timeout) => {
                    if self.plan.config.schedule == Schedule::Async {
                        for i in self.stale() {
                            self.publish(i)?;
                        }
                    }
                }
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
        Ok(WorkerReport {
            runs: self.runs,
            transitions,
            rejects,
        })
    }

    /// Run `run` goes back to its checkpoint at `episode` under `lease`, unless that lease is
    /// already in force (its first batch came before the launcher's word, and rolled it back).
    fn roll_back(&mut self, run: usize, episode: u64, lease: u32) -> Result<()> {
        if self.runs.get(&run).is_some_and(|s| s.lease >= lease) {
            return Ok(());
        }
        let r = &self.plan.runs[run];
        let trainer = build_trainer(self.plan, r, episode, self.options)?;
        self.runs.insert(run, RunState::new(trainer, lease)?);
        if let Some(saver) = &self.saver {
            saver.forget_after(&r.name, episode);
        }
        tracing::info!(run = %r.name, episode, lease, "rolled back: its actor died");
        self.publish(run)
    }

    fn state(&mut self, i: usize) -> Result<&mut RunState> {
        self.runs
            .get_mut(&i)
            .ok_or_else(|| anyhow!("run {i} was handed to a worker that does not own it"))
    }

    /// Decodes, checks and trains on one transitions sample of run `i`; a bad one is counted.
    /// An error only when a roll-back it calls for cannot be made.
    fn take_in(
        &mut self,
        i: usize,
        sample: &zenoh::sample::Sample,
        rejects: &mut Rejects,
    ) -> Result<Option<Consumed>> {
        let key = sample.key_expr().as_str();
        let Some(batch) = decode_sample::<TransitionBatch>(sample, "transitions", rejects) else {
            return Ok(None);
        };
        if batch.run as usize != i {
            rejects.reject(
                "transitions",
                key,
                Reason::RunMismatch,
                &format!("message says run {}", batch.run),
            );
            return Ok(None);
        }
        if self.runs.get(&i).is_some_and(|s| batch.lease > s.lease) {
            // The run's new actor sends before the launcher's roll-back reached this worker (or
            // before the learner listened for it): its first batch starts where the run
            // starts again.
            self.roll_back(i, batch.episodes_done, batch.lease)?;
        }
        let bytes_per_value = self.bytes_per_value;
        let Some(state) = self.runs.get_mut(&i) else {
            return Ok(None);
        };
        if batch.lease != state.lease {
            // In flight from an actor that died; its episodes are played again.
            rejects.reject(
                "transitions",
                key,
                Reason::StaleLease,
                &format!("lease {} of {}", batch.lease, state.lease),
            );
            return Ok(None);
        }
        if let Err(e) = batch.check_shapes(bytes_per_value) {
            rejects.reject("transitions", key, Reason::BadShape, &e.to_string());
            return Ok(None);
        }
        if let Some(e) = batch.first_non_finite(bytes_per_value) {
            rejects.reject("transitions", key, Reason::NonFinite, &e);
            return Ok(None);
        }
        match state.trainer.consume(&batch) {
            Ok(c) => Ok(Some(c)),
            Err(e) => {
                rejects.reject("transitions", key, Reason::BadShape, &e.to_string());
                Ok(None)
            }
        }
    }

    /// Run `i`'s training scalars, when its updates passed a multiple of
    /// [`TRAIN_METRICS_EVERY_UPDATES`] in `consumed` (the launcher writes them for TensorBoard).
    fn report_training(&mut self, i: usize, consumed: &Consumed) -> Result<()> {
        let (Some(publisher), Some(state)) = (self.metrics.get(&i), self.runs.get(&i)) else {
            return Ok(());
        };
        let dqn = state.trainer.dqn();
        let after = dqn.updates();
        let before = after.saturating_sub(consumed.updates);
        if consumed.updates == 0
            || before / TRAIN_METRICS_EVERY_UPDATES == after / TRAIN_METRICS_EVERY_UPDATES
        {
            return Ok(());
        }
        let message = encode(&TrainMetrics {
            run: self.plan.runs[i].index,
            updates: after,
            loss: state.trainer.last_loss(),
            mean_max_q: dqn.last_mean_max_q(),
            learning_rate: dqn.learning_rate(),
        })?;
        publisher.put(message).wait().map_err(|e| {
            anyhow!(
                "publishing the training scalars of {}: {e}",
                self.plan.runs[i].name
            )
        })
    }

    /// Sync: weights go out at every episode end (the actor waits for that version), and with
    /// `actors.weights_every = "batch"` after every batch that may have trained
    /// (`ExperimentConfig::batch_may_change_weights`, which the actor asks too: it waits for no others; with several
    /// streams per run, after every batch). Async: when they or the counts of
    /// what was taken in changed, at most every ASYNC_PUBLISH_EVERY.
    fn publish_due(&mut self, i: usize, consumed: &Consumed) -> Result<bool> {
        let plan = self.plan;
        let (schedule, config) = (plan.config.schedule, &plan.config);
        let state = self.state(i)?;
        let updates = state.trainer.dqn().updates();
        let (when, published_updates, published_in) = state.last_publish;
        let after = state.taken_in();
        let before = after.saturating_sub(consumed.transitions as u64);
        Ok(match schedule {
            Schedule::Sync => {
                consumed.episodes_ended > 0
                    || (config.actors.weights_every == WeightsEvery::Batch
                        && consumed.transitions > 0
                        && config.batch_may_change_weights(before, after))
            }
            Schedule::Async => {
                (consumed.updates > 0
                    || published_updates != updates
                    || published_in != state.taken_in())
                    && when.elapsed() >= ASYNC_PUBLISH_EVERY
            }
        })
    }

    /// Async runs whose counts changed since their last weights, to publish while no
    /// transitions come (so a held-back actor always hears how far the learner got).
    fn stale(&self) -> Vec<usize> {
        self.runs
            .iter()
            .filter(|(_, s)| {
                let (when, updates, taken) = s.last_publish;
                (updates != s.trainer.dqn().updates() || taken != s.taken_in())
                    && when.elapsed() >= ASYNC_PUBLISH_EVERY
            })
            .map(|(&i, _)| i)
            .collect()
    }

    /// Run `i`'s current weights as a message (the record re-taken only when it trained since),
    /// kept as the answer to weight queries.
    fn refresh(&mut self, i: usize) -> Result<Vec<u8>> {
        let plan = self.plan;
        let state = self.state(i)?;
        let t = &state.trainer;
        let updates = t.dqn().updates();
        if state.record.0 != updates {
            state.record = (updates, t.dqn().policy_bytes().map_err(anyhow::Error::msg)?);
        }
        state.last_publish = (Instant::now(), updates, state.taken_in());
        let message = encode(&PolicyWeights {
            run: plan.runs[i].index,
            version: t.episodes(),
            updates,
            consumed: t.actors().iter().map(|a| a.transitions).collect(),
            episodes: t.actors().iter().map(|a| a.episodes).collect(),
            lease: state.lease,
            record: state.record.1.clone().into(),
        })?;
        if let Ok(mut latest) = self.latest[i].lock() {
            latest.clone_from(&message);
        }
        Ok(message)
    }

    /// Publishes run `i`'s current weights.
    fn publish(&mut self, i: usize) -> Result<()> {
        let message = self.refresh(i)?;
        self.publishers
            .get(&i)
            .ok_or_else(|| anyhow!("run {i} is not served by this learner"))?
            .put(message)
            .wait()
            .map_err(|e| anyhow!("publishing weights of {}: {e}", self.plan.runs[i].name))
    }
}
