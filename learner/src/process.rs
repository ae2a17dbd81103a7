//! The learner process: transitions in, weights out, for every run of the plan.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;

use bpa_protocol::checkpoint::{self, CheckpointKind, ResumePoints};
use bpa_protocol::inbox::{LauncherWatch, decode_sample, poll_rollbacks};
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::messages::{PolicyWeights, TransitionBatch};
use bpa_protocol::plan::{Plan, Schedule};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, encode};

use bpa_qnet::NetShape;

use crate::saver::Saver;
use crate::trainer::{Consumed, RunTrainer};

/// Async schedule: the most often one run's weights are published.
const ASYNC_PUBLISH_EVERY: Duration = Duration::from_millis(20);

/// After a stop: the longest the learner takes in late transitions, and the quiet that ends it.
const STOP_DRAIN_MAX: Duration = Duration::from_secs(2);
const STOP_DRAIN_QUIET: Duration = Duration::from_millis(100);

/// What the learner did, written at exit.
#[derive(Debug, Default, serde::Serialize)]
pub struct LearnerReport {
    pub transitions: u64,
    /// Per run: transitions taken into its replay.
    pub consumed: BTreeMap<String, u64>,
    /// Seconds from the first transition batch to the last.
    pub active_seconds: f64,
    pub updates: BTreeMap<String, u64>,
    pub rejected: BTreeMap<String, u64>,
    pub stop_reason: String,
    /// Run checkpoints written, their bytes and the seconds the writer spent on them.
    pub checkpoints: u64,
    pub checkpoint_bytes: u64,
    pub checkpoint_seconds: f64,
    /// Per run: the episode it was taken up at (restarts), when not 0.
    pub resumed_at: BTreeMap<String, u64>,
    /// Runs taken back to a checkpoint because their actor died (`Rollback`).
    pub rollbacks: u64,
}

pub struct LearnerOptions {
    /// Where to write run checkpoints (`<run>/learner-e<episode>.ckpt`, at the
    /// `[checkpoint]` boundaries) and `<run>.bpk` policies at exit.
    pub checkpoint_dir: Option<PathBuf>,
    /// Take each run up at its checkpoint of this episode.
    pub resume: ResumePoints,
    /// Delete all but the newest `[checkpoint] keep` of a run (false: the launcher prunes).
    pub prune: bool,
    /// Exit when the launcher's liveliness token disappears.
    pub follow_launcher: bool,
}

/// Serves every run of `plan` on `session` until a `Stop` control (or the launcher vanishes):
/// build each run's trainer, declare the channels, then take in transitions, train, and publish
/// weights; at the end, write the checkpoints.
pub fn run(
    plan: &Plan,
    session: &zenoh::Session,
    options: &LearnerOptions,
) -> Result<LearnerReport> {
    let keys = Keys::new(&plan.config.name).map_err(anyhow::Error::msg)?;
    let mut runs = Runs::new(plan, options)?;
    let mut saver = options.checkpoint_dir.as_ref().map(|dir| {
        let keep = options.prune.then_some(plan.config.checkpoint.keep);
        Saver::start(dir.clone(), keep)
    });
    let publishers = plan
        .runs
        .iter()
        .map(|r| {
            session
                .declare_publisher(keys.run_channel(&r.name, Channel::Weights))
                .congestion_control(CongestionControl::Block)
                .wait()
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("declaring weight publishers: {e}"))?;
    let transitions = session
        .declare_subscriber(keys.all_runs(Channel::Transitions))
        .with(FifoChannel::new(1024))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to transitions: {e}"))?;
    let control = session
        .declare_subscriber(keys.control())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to control: {e}"))?;
    let queries = session
        .declare_queryable(keys.all_runs(Channel::Weights))
        .with(FifoChannel::new(256))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the weights queryable: {e}"))?;
    let mut launcher = LauncherWatch::declare(session, &keys, options.follow_launcher)
        .map_err(|e| anyhow::anyhow!("watching the launcher: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Role::Learner))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the learner token: {e}"))?;
    tracing::info!(runs = plan.runs.len(), "learner ready");

    let mut rejects = Rejects::default();
    let mut report = LearnerReport::default();
    for (r, t) in plan.runs.iter().zip(&runs.trainers) {
        if t.episodes() > 0 {
            report.resumed_at.insert(r.name.clone(), t.episodes());
        }
    }
    let mut first_batch: Option<Instant> = None;
    // After a stop, transitions still in flight (an actor sends its last batch before its last
    // stats, on another key) are taken in until none comes for a while.
    let mut stopping: Option<Instant> = None;
    let mut rollbacks = Vec::new();
    loop {
        if stopping.is_none()
            && let Some(reason) = poll_rollbacks(&control, &mut rejects, &mut rollbacks)
        {
            report.stop_reason = reason;
            stopping = Some(Instant::now());
        }
        // The actor of a run died: the run goes back to its checkpoint, under a new lease.
        for (run, episode, lease) in rollbacks.drain(..) {
            let Some(i) = runs.roll_back(run, episode, lease, options)? else {
                rejects.reject(
                    "control",
                    "rollback",
                    Reason::UnknownRun,
                    &format!("run {run}"),
                );
                continue;
            };
            report.rollbacks += 1;
            if let Some(saver) = &mut saver {
                saver.forget_after(&plan.runs[i].name, episode);
            }
            let bytes = runs.weights_message(i)?;
            publishers[i]
                .put(bytes)
                .wait()
                .map_err(|e| anyhow::anyhow!("publishing weights of {}: {e}", plan.runs[i].name))?;
        }
        if stopping.is_some_and(|t| t.elapsed() > STOP_DRAIN_MAX) {
            break;
        }
        if let Some(reason) = launcher.gone() {
            report.stop_reason = reason;
            break;
        }
        while let Ok(Some(query)) = queries.try_recv() {
            runs.answer(&query, &keys, &mut rejects);
        }
        let wait = if stopping.is_some() {
            STOP_DRAIN_QUIET
        } else {
            Duration::from_millis(5)
        };
        let Ok(Some(sample)) = transitions.recv_timeout(wait) else {
            if stopping.is_some() {
                break;
            }
            if plan.config.schedule == Schedule::Async {
                for i in runs.stale() {
                    let bytes = runs.weights_message(i)?;
                    publishers[i].put(bytes).wait().map_err(|e| {
                        anyhow::anyhow!("publishing weights of {}: {e}", plan.runs[i].name)
                    })?;
                }
            }
            continue;
        };
        let Some((i, consumed)) = runs.take_in(&sample, &keys, &mut rejects) else {
            continue;
        };
        if let Some(saver) = &mut saver {
            // A checkpoint that cannot be written (a full disk) stops the learner, naming it.
            saver.failed()?;
            for (episode, payload) in runs.trainers[i].take_saved() {
                saver.save(&plan.runs[i].name, episode, payload);
            }
        }
        report.transitions += consumed.transitions as u64;
        let first = *first_batch.get_or_insert_with(Instant::now);
        report.active_seconds = first.elapsed().as_secs_f64();
        if runs.publish_due(i, &consumed, plan.config.schedule) {
            let bytes = runs.weights_message(i)?;
            publishers[i]
                .put(bytes)
                .wait()
                .map_err(|e| anyhow::anyhow!("publishing weights of {}: {e}", plan.runs[i].name))?;
        }
    }
    for (i, r) in plan.runs.iter().enumerate() {
        report.consumed.insert(r.name.clone(), runs.taken_in(i));
    }
    if let Some(saver) = saver {
        let written = saver.finish()?;
        report.checkpoints = written.files;
        report.checkpoint_bytes = written.bytes;
        report.checkpoint_seconds = written.seconds;
    }
    finish(plan, &runs.trainers, options, report, rejects)
}

/// Every run's trainer with what the learner tells actors about it.
struct Runs<'p> {
    plan: &'p Plan,
    trainers: Vec<RunTrainer>,
    /// The policy record and the number of updates it was taken at.
    records: Vec<(u64, Vec<u8>)>,
    /// The latest encoded weights message, which the queryable answers.
    latest: Vec<Vec<u8>>,
    /// When, and at how many updates and transitions taken in, weights were last published.
    last_publish: Vec<(Instant, u64, u64)>,
    index_of: BTreeMap<&'p str, usize>,
    bytes_per_value: usize,
    /// Per run: the lease whose transitions count (a roll-back moves it on).
    leases: Vec<u32>,
}

/// Run `r`'s trainer: afresh, or taken up from its checkpoint at episode `at`.
fn build_trainer(
    plan: &Plan,
    r: &bpa_protocol::plan::RunSpec,
    at: u64,
    options: &LearnerOptions,
) -> Result<RunTrainer> {
    let shape = NetShape::of_plan(plan);
    let image = plan.config.env.image_obs();
    let per_run = plan.config.actors.per_run as usize;
    let trainer = match (&options.checkpoint_dir, at) {
        (_, 0) => RunTrainer::new(&shape, &plan.config.dqn, r.seed, image, per_run)
            .map_err(|e| anyhow::anyhow!("building the networks of {}: {e}", r.name))?,
        (Some(dir), at) => {
            let path = checkpoint::run_folder(dir, &r.name)
                .join(checkpoint::file_name(CheckpointKind::Learner, at));
            let (_, payload) = checkpoint::read(&path, CheckpointKind::Learner)?;
            let t = RunTrainer::restore(&shape, &plan.config.dqn, image, &payload)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            tracing::info!(run = %r.name, episode = at, "taken up from {}", path.display());
            t
        }
        (None, _) => anyhow::bail!("resuming {} needs --checkpoints", r.name),
    };
    Ok(match &options.checkpoint_dir {
        Some(_) => trainer.save_at(&plan.config.checkpoint, plan.run_episodes_in_all()),
        None => trainer,
    })
}

impl<'p> Runs<'p> {
    fn new(plan: &'p Plan, options: &LearnerOptions) -> Result<Self> {
        let image = plan.config.env.image_obs();
        let trainers = plan
            .runs
            .iter()
            .map(|r| build_trainer(plan, r, options.resume.episode_of(&r.name), options))
            .collect::<Result<Vec<_>>>()?;
        let mut records = Vec::with_capacity(trainers.len());
        for t in &trainers {
            records.push((
                t.dqn().updates(),
                t.dqn().policy_bytes().map_err(anyhow::Error::msg)?,
            ));
        }
        let mut runs = Runs {
            plan,
            last_publish: vec![(Instant::now(), 0, 0); trainers.len()],
            trainers,
            records,
            latest: Vec::new(),
            index_of: plan
                .runs
                .iter()
                .enumerate()
                .map(|(i, r)| (r.name.as_str(), i))
                .collect(),
            bytes_per_value: if image { 1 } else { 4 },
            leases: plan
                .runs
                .iter()
                .map(|r| options.resume.lease_of(&r.name))
                .collect(),
        };
        for i in 0..plan.runs.len() {
            runs.weights_message(i)?;
        }
        Ok(runs)
    }

    /// Takes run `run` back to its checkpoint at `episode` (0: afresh) under `lease`; its index,
    /// or `None` for a run that is not in the plan.
    fn roll_back(
        &mut self,
        run: u32,
        episode: u64,
        lease: u32,
        options: &LearnerOptions,
    ) -> Result<Option<usize>> {
        let Some(i) = self.plan.runs.iter().position(|r| r.index == run) else {
            return Ok(None);
        };
        self.trainers[i] = build_trainer(self.plan, &self.plan.runs[i], episode, options)?;
        self.leases[i] = lease;
        self.records[i] = (
            self.trainers[i].dqn().updates(),
            self.trainers[i]
                .dqn()
                .policy_bytes()
                .map_err(anyhow::Error::msg)?,
        );
        tracing::info!(run = %self.plan.runs[i].name, episode, lease, "rolled back: its actor died");
        Ok(Some(i))
    }

    /// Answers a weights query with the run's latest weights.
    fn answer(&self, query: &zenoh::query::Query, keys: &Keys, rejects: &mut Rejects) {
        let key = query.key_expr().as_str().to_string();
        match keys.run_of(&key).and_then(|r| self.index_of.get(r)) {
            Some(&i) => {
                if let Err(e) = query
                    .reply(query.key_expr().clone(), self.latest[i].clone())
                    .wait()
                {
                    tracing::warn!("replying to a weights query on {key}: {e}");
                }
            }
            None => rejects.reject("weights-query", &key, Reason::UnknownRun, &"no such run"),
        }
    }

    /// Decodes, checks and trains on one transitions sample; a bad one is counted.
    fn take_in(
        &mut self,
        sample: &zenoh::sample::Sample,
        keys: &Keys,
        rejects: &mut Rejects,
    ) -> Option<(usize, Consumed)> {
        let key = sample.key_expr().as_str();
        let batch = decode_sample::<TransitionBatch>(sample, "transitions", rejects)?;
        let Some(&i) = keys.run_of(key).and_then(|r| self.index_of.get(r)) else {
            rejects.reject(
                "transitions",
                key,
                Reason::UnknownRun,
                &"no such run in this experiment",
            );
            return None;
        };
        if batch.run as usize != i {
            rejects.reject(
                "transitions",
                key,
                Reason::RunMismatch,
                &format!("message says run {}", batch.run),
            );
            return None;
        }
        if batch.lease != self.leases[i] {
            // In flight from an actor that died; its episodes are played again.
            rejects.reject(
                "transitions",
                key,
                Reason::StaleLease,
                &format!("lease {} of {}", batch.lease, self.leases[i]),
            );
            return None;
        }
        if let Err(e) = batch.check_shapes(self.bytes_per_value) {
            rejects.reject("transitions", key, Reason::BadShape, &e);
            return None;
        }
        match self.trainers[i].consume(&batch) {
            Ok(c) => Some((i, c)),
            Err(e) => {
                rejects.reject("transitions", key, Reason::BadShape, &e);
                None
            }
        }
    }

    /// Transitions taken into run `i`'s replay.
    fn taken_in(&self, i: usize) -> u64 {
        self.trainers[i]
            .actors()
            .iter()
            .map(|a| a.transitions)
            .sum()
    }

    /// Sync: weights go out at every episode end (the actor waits for that version). Async: when
    /// they or the counts of what was taken in changed, at most every ASYNC_PUBLISH_EVERY.
    fn publish_due(&self, i: usize, consumed: &Consumed, schedule: Schedule) -> bool {
        let updates = self.trainers[i].dqn().updates();
        let (when, published_updates, published_in) = self.last_publish[i];
        match schedule {
            Schedule::Sync => consumed.episodes_ended > 0,
            Schedule::Async => {
                (consumed.updates > 0
                    || published_updates != updates
                    || published_in != self.taken_in(i))
                    && when.elapsed() >= ASYNC_PUBLISH_EVERY
            }
        }
    }

    /// Async runs whose counts changed since their last weights, to publish once the
    /// transitions stop coming (so a held-back actor always hears how far the learner got).
    fn stale(&self) -> Vec<usize> {
        (0..self.trainers.len())
            .filter(|&i| {
                let (when, updates, taken) = self.last_publish[i];
                (updates != self.trainers[i].dqn().updates() || taken != self.taken_in(i))
                    && when.elapsed() >= ASYNC_PUBLISH_EVERY
            })
            .collect()
    }

    /// The run's current weights as a message (the record re-taken only when it trained since).
    fn weights_message(&mut self, i: usize) -> Result<Vec<u8>> {
        let t = &self.trainers[i];
        let updates = t.dqn().updates();
        if self.records[i].0 != updates {
            self.records[i] = (updates, t.dqn().policy_bytes().map_err(anyhow::Error::msg)?);
        }
        self.last_publish[i] = (Instant::now(), updates, self.taken_in(i));
        let message = encode(&PolicyWeights {
            run: self.plan.runs[i].index,
            version: t.episodes(),
            updates,
            consumed: t.actors().iter().map(|a| a.transitions).collect(),
            episodes: t.actors().iter().map(|a| a.episodes).collect(),
            lease: self.leases[i],
            record: self.records[i].1.clone().into(),
        })?;
        match self.latest.get_mut(i) {
            Some(latest) => *latest = message.clone(),
            None => self.latest.push(message.clone()),
        }
        Ok(message)
    }
}

fn finish(
    plan: &Plan,
    trainers: &[RunTrainer],
    options: &LearnerOptions,
    mut report: LearnerReport,
    rejects: Rejects,
) -> Result<LearnerReport> {
    for (run, t) in plan.runs.iter().zip(trainers) {
        report.updates.insert(run.name.clone(), t.dqn().updates());
        if let Some(dir) = &options.checkpoint_dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            t.dqn()
                .save_policy(&dir.join(format!("{}.bpk", run.name)))
                .map_err(anyhow::Error::msg)?;
        }
    }
    report.rejected = rejects.to_map();
    tracing::info!(transitions = report.transitions, rejected = rejects.total(), reason = %report.stop_reason, "learner stopping");
    Ok(report)
}
