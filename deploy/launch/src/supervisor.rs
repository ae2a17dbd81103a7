//! The launcher keeping one experiment alive, in four phases:
//!
//! 1. [`Supervisor::start`]: the launcher's zenoh session (the experiment's keys, a loopback
//!    port its children connect to), the subscriptions to stats and the advice log, the
//!    control publisher, the dashboard, the actor pool and its actors.
//! 2. [`Supervisor::run_to_end`]: the learner, the advisor and the human node are started, and
//!    `Supervisor::supervise` records every episode as it comes in until every run is done.
//!    A child that crashed restarts the experiment's processes (`Supervisor::restart_all`:
//!    every run rolls back to its checkpoint), up to `[supervise] max_restarts`; a pool actor
//!    that went away rolls back only the runs it held, and a crashed learner shard is started
//!    again alone with only its runs rolled back (`Supervisor::restart_shard`), and so is an
//!    advisor shard.
//! 3. [`Supervisor::finish`]: the actors finish, `Stop`, the children exit, the report is
//!    written.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use indicatif::{MultiProgress, ProgressDrawTarget};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;

use bpa_protocol::inbox::decode_sample;
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::messages::{AdviceRecord, Control, EpisodeStats};
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::session::SessionArgs;
use bpa_protocol::{Keys, encode};
use bpa_results::report::{Summary, write_all};

use crate::children::{
    ChildDied, ChildProc, EXIT_GRACE, Respawns, Spawner, check_children, fixed_runs,
    process_reports, shut_down, start_pool, start_services, wait_for_actors,
};
use crate::dashboard;
use crate::launcher::{Interrupted, RunOptions, SECURITY_DIR};
use crate::pool::Pool;
use crate::progress::{RunProgress, record, run_progress};
use crate::resume;

mod metrics;
mod roll_back;
use crate::shard_restarts::{ShardRestarts, ShardSite};

/// How long the advice log may trail the last episode's stats.
const ADVICE_LOG_GRACE: Duration = Duration::from_secs(2);
/// How often the launcher deletes checkpoints no restart can need.
const PRUNE_EVERY: Duration = Duration::from_secs(2);

type SampleSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// Everything the launcher holds while an experiment runs.
pub struct Supervisor<'p> {
    plan: &'p Plan,
    options: &'p RunOptions,
    /// The experiment's results folder.
    out: PathBuf,
    keys: Keys,
    session: zenoh::Session,
    stats: SampleSubscriber,
    /// A person's answers of the human runs.
    advice_log: SampleSubscriber,
    /// The learner's and the advisor's scalars (`[results] tensorboard`).
    metrics: Option<metrics::MetricsInbox>,
    control: zenoh::pubsub::Publisher<'static>,
    _alive: zenoh::liveliness::LivelinessToken,
    started: Instant,
    interrupted: Arc<AtomicBool>,
    board: dashboard::Shared,
    spawner: Spawner,
    /// The resume points handed to the next processes started (`--resume`), once there are any.
    resume: Option<PathBuf>,
    multi: MultiProgress,
    rejects: Rejects,
    /// Restarts of `[supervise]` so far: of every process, or of one crashed pool actor.
    restarts: u32,
    /// Runs played by actor processes of their own (human runs), never offered to the pool.
    fixed: Vec<bool>,
    pool: Pool,
    respawns: Respawns,
    shard_restarts: ShardRestarts,
    children: Vec<ChildProc>,
    runs: Vec<RunProgress>,
}

/// The launcher's zenoh settings: unless told otherwise, fresh keys for the experiment (a CA,
/// a certificate and a password per role), so that only its own processes may join, each only
/// to its own traffic; a loopback port the children connect to (a client of a router listens
/// nowhere, and its children join the same router); joined as the router in router mode.
fn launcher_session(out: &Path, options: &RunOptions) -> Result<SessionArgs> {
    let mut args = options.session.clone();
    if !args.insecure {
        let dir = args
            .secure
            .clone()
            .unwrap_or_else(|| out.join(SECURITY_DIR));
        args.secure = Some(bpa_protocol::security::ensure(&dir).map_err(anyhow::Error::msg)?);
    }
    if args.listen.is_empty() && args.config_file.is_none() && !args.is_client() {
        let scheme = if args.secure.is_some() {
            bpa_protocol::security::SCHEME
        } else {
            "tcp"
        };
        // In a Slurm job, on the address the job's other nodes reach this one at.
        let host = match &options.slurm {
            Some(allocation) => allocation.nodes[0].addr.clone(),
            None => "127.0.0.1".to_string(),
        };
        let port = free_port(&host)?;
        args.listen = vec![format!("{scheme}/{host}:{port}")];
    }
    let who = if args.mode.as_deref() == Some("router") {
        bpa_protocol::access::ROUTER
    } else {
        Role::Launcher.name()
    };
    Ok(args.as_identity(who))
}

/// A free TCP port on `host` (an address or a name of this machine).
fn free_port(host: &str) -> Result<u16> {
    let listener = std::net::TcpListener::bind((host, 0))
        .map_err(|e| anyhow::anyhow!("finding a free port on {host}: {e}"))?;
    Ok(listener.local_addr()?.port())
}

/// Sets the flag on the first Ctrl-C (SIGINT) or SIGTERM (what `scancel` and a shutdown send),
/// from a thread of its own.
fn watch_ctrl_c() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    let started = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map(|rt| {
            std::thread::spawn(move || {
                let stopped = rt.block_on(async {
                    let Ok(mut term) =
                        tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    else {
                        return tokio::signal::ctrl_c().await.is_ok();
                    };
                    tokio::select! {
                        c = tokio::signal::ctrl_c() => c.is_ok(),
                        t = term.recv() => t.is_some(),
                    }
                });
                if stopped {
                    set.store(true, Ordering::SeqCst);
                }
            })
        });
    if let Err(e) = started {
        tracing::warn!("Ctrl-C will not stop the experiment cleanly: {e}");
    }
    flag
}

impl<'p> Supervisor<'p> {
    /// Phase 1: the session and what the launcher declares on it, the dashboard, the pool and
    /// its actors. `resuming`: the experiment is being taken up again (its `resume.json` is
    /// written).
    pub fn start(
        plan: &'p Plan,
        out: PathBuf,
        options: &'p RunOptions,
        resuming: bool,
    ) -> Result<Self> {
        let session_args = launcher_session(&out, options)?;
        let session = session_args.open()?;
        let keys = Keys::new(&plan.config.name)?;
        let stats = session
            .declare_subscriber(keys.all_runs(Channel::Stats))
            .with(FifoChannel::new(4096))
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to stats: {e}"))?;
        let advice_log = session
            .declare_subscriber(keys.all_runs(Channel::AdviceLog))
            .with(FifoChannel::new(4096))
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to the advice log: {e}"))?;
        let metrics =
            metrics::MetricsInbox::declare(&session, &keys, plan.config.results.tensorboard)?;
        let control = session
            .declare_publisher(keys.control())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the control publisher: {e}"))?;
        let alive = session
            .liveliness()
            .declare_token(keys.alive(Role::Launcher))
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the launcher token: {e}"))?;

        let started = Instant::now();
        let interrupted = watch_ctrl_c();
        let board = dashboard::Shared::new(plan);
        if let Some(addr) = options.dashboard {
            let url = dashboard::serve(board.clone(), addr, &options.token, options.allow_remote)?;
            bpa_protocol::errln!("dashboard: {url}");
        }
        let spawner = Spawner::new(&out, &session_args, plan, options.slurm.as_ref())?;
        if let Some(allocation) = &options.slurm {
            crate::slurm_reach::check(allocation, &session_args)?;
        }
        let resume = resuming.then(|| resume::resume_file(&out));
        let multi = MultiProgress::with_draw_target(if options.progress {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        });
        // Human runs are played by actor processes of their own; the others go to the pool
        // (the launcher's own actors, and any that join).
        let fixed = fixed_runs(plan, options);
        let pool = Pool::declare(&session, &keys, &fixed)?;
        let children = start_pool(plan, options, &spawner)?;
        Ok(Supervisor {
            plan,
            options,
            out,
            keys,
            session,
            stats,
            advice_log,
            metrics,
            control,
            _alive: alive,
            started,
            interrupted,
            board,
            spawner,
            resume,
            multi,
            rejects: Rejects::default(),
            restarts: 0,
            fixed,
            pool,
            respawns: Respawns::default(),
            shard_restarts: ShardRestarts::default(),
            children,
            runs: Vec::new(),
        })
    }

    /// Phase 2: runs the experiment until every run is done or it fails, restarting the
    /// processes after a crash. The outer error ends the launcher at once; the inner result is
    /// the experiment's, which [`Supervisor::finish`] reports.
    pub fn run_to_end(&mut self) -> Result<Result<()>> {
        loop {
            self.children.extend(start_services(
                self.plan,
                &self.out,
                self.options,
                &self.spawner,
                self.resume.as_deref(),
            )?);
            for c in &self.children {
                self.board.process(&c.role, "running".into());
            }
            self.runs = run_progress(self.plan, &self.out, &self.multi)?;
            let result = self.supervise();
            // A crash (a signal, a panic) is restarted; an orderly error exit names its cause (a
            // full disk, a bad file) and would only fail again.
            let died = match &result {
                Err(e) => e.downcast_ref::<ChildDied>().filter(|d| d.crashed).cloned(),
                Ok(()) => None,
            };
            match died.filter(|_| self.restarts < self.plan.config.supervise.max_restarts) {
                Some(died) => self.restart_all(&died)?,
                None => return Ok(result),
            }
        }
    }

    /// Records episodes as they come in until every run is done; answers the pool, rolls back
    /// the runs of a pool actor that went away, restarts a crashed pool actor, notices a child
    /// that died (its error ends the turn), and prunes checkpoints.
    fn supervise(&mut self) -> Result<()> {
        let mut last_check = Instant::now();
        let mut last_prune = Instant::now();
        while self.runs.iter().any(|r| !r.done) {
            if self.interrupted.load(Ordering::SeqCst) {
                bail!("interrupted (Ctrl-C or SIGTERM)");
            }
            while let Ok(Some(sample)) = self.advice_log.try_recv() {
                self.log_advice(&sample)?;
            }
            if let Ok(Some(sample)) = self.stats.recv_timeout(Duration::from_millis(50)) {
                self.take_stats(&sample)?;
            }
            self.take_metrics()?;
            let done: Vec<bool> = self.runs.iter().map(|r| r.done).collect();
            self.pool.answer(&done, &mut self.rejects);
            for id in self.pool.gone(&mut self.rejects) {
                for (i, lease) in self.pool.book.release(&id, &done) {
                    self.roll_back_run(i, lease, &id)?;
                }
            }
            // Every turn (a waitpid per child): a death is seen within one stats wait, before
            // the others get far past the last checkpoint. A crashed pool actor is started
            // again alone.
            for line in self.respawns.notice(
                &mut self.children,
                &mut self.restarts,
                &self.plan.config.supervise,
                &self.out,
            )? {
                bpa_protocol::errln!("{line}");
            }
            let (plan, supervise) = (self.plan, &self.plan.config.supervise);
            for dead in self.shard_restarts.notice(
                plan,
                &mut self.children,
                &self.fixed,
                &mut self.restarts,
                supervise,
            )? {
                self.restart_shard(&dead, &done)?;
            }
            let mut started = self
                .respawns
                .start_due(plan, &mut self.children, &self.spawner)?;
            let site = ShardSite {
                plan,
                out: &self.out,
                options: self.options,
                spawner: &self.spawner,
            };
            started.extend(self.shard_restarts.start_due(&site, &mut self.children)?);
            for role in started {
                self.board.process(&role, "running".into());
            }
            let checked = check_children(&mut self.children, &done);
            if checked.is_err() || last_check.elapsed() > Duration::from_millis(200) {
                self.show_processes();
                checked?;
            }
            if last_check.elapsed() > Duration::from_millis(200) {
                last_check = Instant::now();
                if self.options.spawn_learner && last_prune.elapsed() > PRUNE_EVERY {
                    last_prune = Instant::now();
                    resume::prune_shared(self.plan, &self.out);
                }
            }
        }
        // A person's last answers travel from the advisor, the last stats from an actor: give
        // the advice log a moment to catch up.
        let until = Instant::now() + ADVICE_LOG_GRACE;
        while Instant::now() < until {
            match self.advice_log.recv_timeout(Duration::from_millis(100)) {
                Ok(Some(sample)) => self.log_advice(&sample)?,
                _ => break,
            }
        }
        Ok(())
    }

    /// The dashboard's rejected messages and each exited child's state.
    fn show_processes(&self) {
        self.board.rejected(self.rejects.to_map());
        for c in &self.children {
            if let Some((status, _)) = c.exited {
                let state = if status.success() {
                    "exited".to_string()
                } else {
                    format!("failed: {status}")
                };
                self.board.process(&c.role, state);
            }
        }
    }

    /// One episode's stats: checked (finite, shapes, the run its key names, the run's lease),
    /// recorded, and the run ended when it solved the task early.
    fn take_stats(&mut self, sample: &zenoh::sample::Sample) -> Result<()> {
        let plan = self.plan;
        let key = sample.key_expr().as_str();
        let view_dim = plan.config.env.advisor_view_names().len();
        let Some(s) = decode_sample::<EpisodeStats>(sample, "stats", &mut self.rejects) else {
            return Ok(());
        };
        let by_key = self
            .keys
            .run_of(key)
            .and_then(|name| plan.runs.iter().position(|r| r.name == name));
        let bad_reuses = s.reuse_shape_error(view_dim);
        let rejects = &mut self.rejects;
        match by_key {
            _ if !(s.reward.is_finite() && s.epsilon.is_finite()) => rejects.reject(
                "stats",
                key,
                Reason::NonFinite,
                &format!("reward {}, epsilon {}", s.reward, s.epsilon),
            ),
            _ if let Some(e) = &bad_reuses => rejects.reject("stats", key, Reason::BadShape, e),
            Some(i) if i == s.run as usize && s.lease != self.pool.book.lease(i) => rejects.reject(
                "stats",
                key,
                Reason::StaleLease,
                &format!("lease {} of {}", s.lease, self.pool.book.lease(i)),
            ),
            Some(i) if i == s.run as usize => {
                let run = &mut self.runs[i];
                let ended = record(plan, run, &s, &self.multi, self.options.progress)?;
                if let Some(avg) = run.average {
                    self.board.episode(i, avg, run.done);
                }
                run.average = None;
                if ended {
                    self.control
                        .put(encode(&Control::EndRun { run: s.run })?)
                        .wait()
                        .map_err(|e| anyhow::anyhow!("publishing control: {e}"))?;
                }
            }
            _ => rejects.reject(
                "stats",
                key,
                Reason::RunMismatch,
                &format!("message says run {}", s.run),
            ),
        }
        Ok(())
    }

    /// Appends a person's answer to its run's `advice.csv`.
    fn log_advice(&mut self, sample: &zenoh::sample::Sample) -> Result<()> {
        let key = sample.key_expr().as_str();
        let Some(r) = decode_sample::<AdviceRecord>(sample, "advice-log", &mut self.rejects) else {
            return Ok(());
        };
        let by_key = self
            .keys
            .run_of(key)
            .and_then(|name| self.plan.runs.iter().position(|s| s.name == name));
        match (by_key, self.runs.get_mut(r.run as usize)) {
            (Some(i), Some(run)) if i == r.run as usize && run.advice.is_some() => {
                if let Some(log) = &mut run.advice {
                    log.append(&r)?;
                }
            }
            _ => self.rejects.reject(
                "advice-log",
                key,
                Reason::RunMismatch,
                &format!("message says run {}, not a human run of this key", r.run),
            ),
        }
        Ok(())
    }

    /// Phase 3: the actors finish once the learner has taken in all they sent (the pool's ask
    /// once more, and hear that every run is done); then `Stop`, the children exit, and the
    /// report is written. `result` is the experiment's, from [`Supervisor::run_to_end`].
    pub fn finish(self, result: Result<()>) -> Result<(PathBuf, Summary)> {
        let Supervisor {
            plan,
            options,
            out,
            session,
            stats,
            advice_log,
            metrics,
            control,
            started,
            interrupted,
            keys,
            mut rejects,
            mut pool,
            mut children,
            mut runs,
            ..
        } = self;
        let all_done = vec![true; plan.runs.len()];
        let mut result = result
            .and_then(|()| wait_for_actors(&mut children, || pool.answer(&all_done, &mut rejects)));
        // The learner published the last fits' scalars before the weights the actors waited for.
        if let (Ok(()), Some(inbox)) = (&result, &metrics) {
            result = inbox.write(&keys, plan, &mut runs, &mut rejects);
        }
        let reason = match &result {
            Ok(()) => bpa_protocol::messages::EVERY_RUN_FINISHED.to_string(),
            Err(e) => format!("aborted: {e}"),
        };
        let _ = control
            .put(encode(&Control::Stop {
                reason: reason.clone(),
            })?)
            .wait();
        // Nothing more is read: children never block on a launcher that no longer drains.
        drop(stats);
        drop(advice_log);
        drop(metrics);
        shut_down(&mut children, EXIT_GRACE);
        for r in &runs {
            r.bar.finish_and_clear();
        }
        drop(pool);
        let _ = session.close().wait();
        if options.spawn_learner {
            resume::prune_shared(plan, &out);
        }

        let processes = process_reports(&children, rejects, reason);
        let written = write_all(plan, &out, started.elapsed().as_secs_f64(), processes);
        match (result, written) {
            (Ok(()), written) => written.map(|summary| (out, summary)),
            // The first failure is the one to name; a report that could not be written after
            // it (a full disk) is said too.
            (Err(_), Ok(_)) if interrupted.load(Ordering::SeqCst) => {
                Err(Interrupted { dir: out }.into())
            }
            (Err(e), Err(w)) => Err(anyhow::anyhow!(
                "{e:#}\n(nor could the report be written after it: {w:#})"
            )),
            (Err(e), Ok(_)) => Err(e),
        }
    }
}
