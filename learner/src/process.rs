//! The learner process: transitions in, weights out, for every run of the plan.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use zenoh::Wait;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::query::Query;
use zenoh::sample::Sample;

use bpa_protocol::Keys;
use bpa_protocol::checkpoint::{self, CheckpointKind, ResumePoints};
use bpa_protocol::inbox::{LauncherWatch, poll_rollbacks};
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::shards::Shard;

use bpa_qnet::NetShape;

use crate::saver::Saver;
use crate::trainer::RunTrainer;
use crate::worker::{RunState, Work, Worker, WorkerReport};

/// Transition samples and weight queries waiting for the process loop; a full queue holds
/// zenoh's callback (and the senders) back.
const TRANSITIONS_QUEUE: usize = 1024;
const QUERIES_QUEUE: usize = 256;

/// Work waiting for one learner worker; a full queue holds the process loop back.
const WORK_QUEUE: usize = 256;

/// After a stop: the longest the learner takes in late transitions, and the quiet that ends it.
const STOP_DRAIN_MAX: Duration = Duration::from_secs(2);
const STOP_DRAIN_QUIET: Duration = Duration::from_millis(100);

/// What the learner did, written at exit.
#[derive(Debug, Default, serde::Serialize)]
pub struct LearnerReport {
    /// Transitions taken in.
    pub transitions: u64,
    /// Per run: transitions taken into its replay.
    pub consumed: BTreeMap<String, u64>,
    /// Seconds from the first transition batch to the last.
    pub active_seconds: f64,
    /// Gradient updates per run.
    pub updates: BTreeMap<String, u64>,
    /// Rejected messages by `channel/reason`.
    pub rejected: BTreeMap<String, u64>,
    /// Why it stopped.
    pub stop_reason: String,
    /// Run checkpoints written, their bytes and the seconds the writer spent on them.
    pub checkpoints: u64,
    /// Bytes of run checkpoints written.
    pub checkpoint_bytes: u64,
    /// Seconds the writer spent on them.
    pub checkpoint_seconds: f64,
    /// Per run: the episode it was taken up at (restarts), when not 0.
    pub resumed_at: BTreeMap<String, u64>,
    /// Runs taken back to a checkpoint because their actor died (`Rollback`).
    pub rollbacks: u64,
}

/// How `bpa learner` runs.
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
    /// Worker threads that train runs (`None`: one per core); never more than the runs.
    pub workers: Option<usize>,
    /// The runs this process serves: shard `I/N` of the plan's (`--shard`; 0/1: every run).
    pub shard: Shard,
}

/// Serves every run of `plan` on `session` until a `Stop` control (or the launcher vanishes):
/// build each run's trainer, declare the channels, start the workers (one per core, each owning
/// some of the runs: [`crate::worker`]), then hand each run's transitions to its worker and answer
/// weight queries; at the end, write the checkpoints.
pub fn run(
    plan: &Plan,
    session: &zenoh::Session,
    options: &LearnerOptions,
) -> Result<LearnerReport> {
    let keys = Keys::new(&plan.config.name)?;
    let mut report = LearnerReport::default();
    // The runs of this shard, by their position in the plan.
    let served: Vec<usize> = (0..plan.runs.len())
        .filter(|&i| options.shard.owns(plan.runs[i].index))
        .collect();
    if served.is_empty() {
        anyhow::bail!(
            "learner shard {} serves no run of the {} in `{}`",
            options.shard,
            plan.runs.len(),
            plan.config.name
        );
    }
    let mut states = Vec::with_capacity(served.len());
    for &i in &served {
        let r = &plan.runs[i];
        let trainer = build_trainer(plan, r, options.resume.episode_of(&r.name), options)?;
        if trainer.episodes() > 0 {
            report.resumed_at.insert(r.name.clone(), trainer.episodes());
        }
        states.push((i, RunState::new(trainer, options.resume.lease_of(&r.name))?));
    }
    let saver = options.checkpoint_dir.as_ref().map(|dir| {
        let keep = options.prune.then_some(plan.config.checkpoint.keep);
        Saver::start(dir.clone(), keep)
    });
    let Served {
        publishers,
        metrics,
        transitions,
        queries,
        ..
    } = &Served::declare(session, &keys, plan, &served)?;
    let control = session
        .declare_subscriber(keys.control())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to control: {e}"))?;
    let mut launcher = LauncherWatch::declare(session, &keys, options.follow_launcher)
        .map_err(|e| anyhow::anyhow!("watching the launcher: {e}"))?;
    let index_of: BTreeMap<&str, usize> = plan
        .runs
        .iter()
        .enumerate()
        .map(|(i, r)| (r.name.as_str(), i))
        .collect();
    let latest: Vec<Mutex<Vec<u8>>> = plan.runs.iter().map(|_| Mutex::new(Vec::new())).collect();
    let workers = worker_count(options.workers, served.len());
    let mut by_worker: Vec<BTreeMap<usize, RunState>> =
        (0..workers).map(|_| BTreeMap::new()).collect();
    // The k-th run served goes to worker k mod `workers`.
    let mut worker_of = vec![None; plan.runs.len()];
    for (k, (i, state)) in states.into_iter().enumerate() {
        by_worker[k % workers].insert(i, state);
        worker_of[i] = Some(k % workers);
    }

    let _alive = session
        .liveliness()
        .declare_token(keys.alive_shard(Role::Learner, options.shard.index))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the learner token: {e}"))?;
    let mut rejects = Rejects::default();
    let outcome = std::thread::scope(|scope| -> Result<Vec<WorkerReport>> {
        let mut senders = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for (w, runs) in by_worker.into_iter().enumerate() {
            let (tx, rx) = mpsc::sync_channel::<Work>(WORK_QUEUE);
            let worker = Worker {
                plan,
                options,
                runs,
                latest: &latest,
                publishers,
                metrics,
                saver: saver.as_ref().map(Saver::handle),
                bytes_per_value: if plan.config.env.image_obs() { 1 } else { 4 },
            };
            senders.push(tx);
            // Each worker's parallel loops (our convolutions, flex's matrix products) run on a
            // pool of its own share of the cores: workers never queue on one shared pool, and
            // with one core each they run sequentially, with no idle thread spinning.
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads_per_worker(workers))
                .thread_name(move |t| format!("learner-{w}.{t}"))
                .build()
                .map_err(|e| anyhow::anyhow!("starting learner worker {w}'s threads: {e}"))?;
            handles.push(
                std::thread::Builder::new()
                    .name(format!("learner-{w}"))
                    .spawn_scoped(scope, move || pool.install(|| worker.serve(rx)))
                    .map_err(|e| anyhow::anyhow!("starting learner worker {w}: {e}"))?,
            );
        }
        tracing::info!(runs = served.len(), shard = %options.shard, workers, "learner ready");
        let fed = feed(
            Inbound {
                plan,
                keys: &keys,
                index_of: &index_of,
                worker_of: &worker_of,
                latest: &latest,
                transitions,
                control: &control,
                queries,
            },
            &senders,
            &handles,
            &mut launcher,
            &mut rejects,
            &mut report,
        );
        drop(senders);
        let mut worker_reports = Vec::with_capacity(workers);
        let mut first_error = fed.err();
        for handle in handles {
            match handle.join() {
                Ok(Ok(r)) => worker_reports.push(r),
                Ok(Err(e)) => {
                    first_error.get_or_insert(e);
                }
                Err(_) => {
                    first_error.get_or_insert(anyhow::anyhow!("a learner worker panicked"));
                }
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(worker_reports),
        }
    });
    let worker_reports = outcome?;
    let mut runs: BTreeMap<usize, RunState> = BTreeMap::new();
    for r in worker_reports {
        report.transitions += r.transitions;
        rejects.absorb(r.rejects);
        runs.extend(r.runs);
    }
    let trainers: Vec<(usize, RunTrainer)> =
        runs.into_iter().map(|(i, s)| (i, s.trainer)).collect();
    for (i, t) in &trainers {
        report.consumed.insert(
            plan.runs[*i].name.clone(),
            t.actors().iter().map(|a| a.transitions).sum(),
        );
    }
    if let Some(saver) = saver {
        let written = saver.finish()?;
        report.checkpoints = written.files;
        report.checkpoint_bytes = written.bytes;
        report.checkpoint_seconds = written.seconds;
    }
    finish(plan, &trainers, options, report, rejects)
}

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Learner workers: as asked, else one per core; never more than the runs.
fn worker_count(asked: Option<usize>, runs: usize) -> usize {
    asked.unwrap_or_else(cores).min(runs).max(1)
}

/// The threads of each worker's pool: the cores shared out, at least one.
fn threads_per_worker(workers: usize) -> usize {
    (cores() / workers.max(1)).max(1)
}

/// What a learner shard declares for the runs it serves, one of each per run: a weights
/// publisher, and a transitions subscriber and a weights queryable that feed one queue each. A
/// shard hears only its own runs' traffic.
struct Served<'s> {
    /// Each served run's weights publisher, by its position in the plan.
    publishers: BTreeMap<usize, zenoh::pubsub::Publisher<'s>>,
    /// Each served run's training-scalars publisher (`[results] tensorboard`; empty without).
    metrics: BTreeMap<usize, zenoh::pubsub::Publisher<'s>>,
    transitions: Receiver<Sample>,
    queries: Receiver<Query>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _queryables: Vec<zenoh::query::Queryable<()>>,
}

impl<'s> Served<'s> {
    /// Declares everything for the runs at positions `served` of `plan`.
    fn declare(
        session: &'s zenoh::Session,
        keys: &Keys,
        plan: &Plan,
        served: &[usize],
    ) -> Result<Self> {
        let (transitions_tx, transitions) = mpsc::sync_channel::<Sample>(TRANSITIONS_QUEUE);
        let (queries_tx, queries) = mpsc::sync_channel::<Query>(QUERIES_QUEUE);
        let mut out = Served {
            publishers: BTreeMap::new(),
            metrics: BTreeMap::new(),
            transitions,
            queries,
            _subscribers: Vec::with_capacity(served.len()),
            _queryables: Vec::with_capacity(served.len()),
        };
        for &i in served {
            let name = &plan.runs[i].name;
            let weights = keys.run_channel(name, Channel::Weights);
            let publisher = session
                .declare_publisher(weights.clone())
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring the weights publisher of {name}: {e}"))?;
            out.publishers.insert(i, publisher);
            if plan.config.results.tensorboard {
                let metrics = session
                    .declare_publisher(keys.run_channel(name, Channel::TrainMetrics))
                    .congestion_control(CongestionControl::Block)
                    .wait()
                    .map_err(|e| {
                        anyhow::anyhow!("declaring the training-scalars publisher of {name}: {e}")
                    })?;
                out.metrics.insert(i, metrics);
            }
            let tx = transitions_tx.clone();
            let subscriber = session
                .declare_subscriber(keys.run_channel(name, Channel::Transitions))
                .callback(move |s| {
                    // A closed queue: the learner is stopping, and nothing more is taken in.
                    let _ = tx.send(s);
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing to the transitions of {name}: {e}"))?;
            out._subscribers.push(subscriber);
            let tx = queries_tx.clone();
            let queryable = session
                .declare_queryable(weights)
                .callback(move |q| {
                    let _ = tx.send(q);
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring the weights queryable of {name}: {e}"))?;
            out._queryables.push(queryable);
        }
        Ok(out)
    }
}

/// What the process loop reads from zenoh.
struct Inbound<'a> {
    plan: &'a Plan,
    keys: &'a Keys,
    index_of: &'a BTreeMap<&'a str, usize>,
    /// The worker of each run served, by position in the plan (`None`: another shard's).
    worker_of: &'a [Option<usize>],
    latest: &'a [Mutex<Vec<u8>>],
    transitions: &'a Receiver<Sample>,
    control: &'a zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    queries: &'a Receiver<Query>,
}

/// The process loop: controls, weight queries, and each transitions sample to the worker of its
/// run, until a stop (and the drain after it), the launcher's departure or a worker's error.
fn feed(
    inbound: Inbound<'_>,
    workers: &[SyncSender<Work>],
    handles: &[std::thread::ScopedJoinHandle<'_, Result<WorkerReport>>],
    launcher: &mut LauncherWatch,
    rejects: &mut Rejects,
    report: &mut LearnerReport,
) -> Result<()> {
    let Inbound {
        plan,
        keys,
        index_of,
        worker_of,
        latest,
        transitions,
        control,
        queries,
    } = inbound;
    // Only runs served here reach `hand` (their keys are the only ones subscribed to).
    let hand = |i: usize, work: Work| match worker_of.get(i).copied().flatten() {
        // A worker that hung up stopped on an error, which its join reports.
        Some(w) => workers[w].send(work).is_ok(),
        None => true,
    };
    let mut first_batch: Option<Instant> = None;
    // After a stop, transitions still in flight (an actor sends its last batch before its last
    // stats, on another key) are taken in until none comes for a while.
    let mut stopping: Option<Instant> = None;
    let mut rollbacks = Vec::new();
    loop {
        if handles.iter().any(|h| h.is_finished()) {
            return Ok(());
        }
        if stopping.is_none()
            && let Some(reason) = poll_rollbacks(control, rejects, &mut rollbacks)
        {
            report.stop_reason = reason;
            stopping = Some(Instant::now());
        }
        // The actor of a run died: the run goes back to its checkpoint, under a new lease.
        for (run, episode, lease) in rollbacks.drain(..) {
            let Some(i) = plan.runs.iter().position(|r| r.index == run) else {
                rejects.reject(
                    "control",
                    "rollback",
                    Reason::UnknownRun,
                    &format!("run {run}"),
                );
                continue;
            };
            if worker_of[i].is_none() {
                continue; // another shard's run
            }
            report.rollbacks += 1;
            if !hand(
                i,
                Work::Rollback {
                    run: i,
                    episode,
                    lease,
                },
            ) {
                return Ok(());
            }
        }
        if stopping.is_some_and(|t| t.elapsed() > STOP_DRAIN_MAX) {
            return Ok(());
        }
        if let Some(reason) = launcher.gone() {
            report.stop_reason = reason;
            return Ok(());
        }
        while let Ok(query) = queries.try_recv() {
            crate::weights_query::answer(&query, keys, index_of, latest, rejects);
        }
        let wait = if stopping.is_some() {
            STOP_DRAIN_QUIET
        } else {
            Duration::from_millis(5)
        };
        let Ok(sample) = transitions.recv_timeout(wait) else {
            if stopping.is_some() {
                return Ok(());
            }
            continue;
        };
        let key = sample.key_expr().as_str();
        let Some(&i) = keys.run_of(key).and_then(|r| index_of.get(r)) else {
            rejects.reject(
                "transitions",
                key,
                Reason::UnknownRun,
                &"no such run in this experiment",
            );
            continue;
        };
        let first = *first_batch.get_or_insert_with(Instant::now);
        report.active_seconds = first.elapsed().as_secs_f64();
        if !hand(i, Work::Batch(i, sample)) {
            return Ok(());
        }
    }
}

/// Run `r`'s trainer: afresh, or taken up from its checkpoint at episode `at`.
pub(crate) fn build_trainer(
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

fn finish(
    plan: &Plan,
    trainers: &[(usize, RunTrainer)],
    options: &LearnerOptions,
    mut report: LearnerReport,
    rejects: Rejects,
) -> Result<LearnerReport> {
    for (i, t) in trainers {
        let run = &plan.runs[*i];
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
