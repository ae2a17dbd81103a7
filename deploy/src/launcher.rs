//! `bpa run`: expands an experiment into runs, starts the learner and the actors as child
//! processes (`children`), supervises them (when one dies, every process is stopped, each run rolls back to
//! its checkpoint and they start again, up to `[supervise] max_restarts`), shows progress, and
//! writes the results as episodes end. `bpa resume` takes a folder up again the same way.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;

use bpa_protocol::inbox::decode_sample;
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::messages::{AdviceRecord, Control, EpisodeStats};
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::session::{SessionArgs, free_loopback_port};
use bpa_protocol::{Keys, encode};

use crate::advice_log::AdviceLog;
use crate::children::{
    ChildDied, ChildProc, EXIT_GRACE, RESTART_GRACE, Spawner, check_children, process_reports,
    shut_down, start_services, wait_for_actors,
};
use crate::report::{Summary, write_all};
use crate::results::{AVERAGE_WINDOW, EpisodeLog};

/// How long the advice log may trail the last episode's stats.
const ADVICE_LOG_GRACE: Duration = Duration::from_secs(2);
/// How often the launcher deletes checkpoints no restart can need.
const PRUNE_EVERY: Duration = Duration::from_secs(2);
/// The folder of an experiment's results that keeps its keys (only its owner may enter).
pub const SECURITY_DIR: &str = "security";
/// `bpa run` was stopped with Ctrl-C (SIGINT): the children were stopped and the report of what
/// finished was written into `dir`.
#[derive(Debug)]
pub struct Interrupted {
    pub dir: PathBuf,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "interrupted (Ctrl-C): every process was stopped; what finished is in {} (report.md, summary.json); go on with: bpa resume {}",
            self.dir.display(),
            self.dir.display()
        )
    }
}

impl std::error::Error for Interrupted {}

/// Sets the flag on the first Ctrl-C (SIGINT), from a thread of its own.
fn watch_ctrl_c() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    let started = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map(|rt| {
            std::thread::spawn(move || {
                if rt.block_on(tokio::signal::ctrl_c()).is_ok() {
                    set.store(true, Ordering::SeqCst);
                }
            })
        });
    if let Err(e) = started {
        tracing::warn!("Ctrl-C will not stop the experiment cleanly: {e}");
    }
    flag
}

pub struct RunOptions {
    /// Results root; the experiment writes `<out>/<name>/`.
    pub out: PathBuf,
    /// Zenoh settings for the launcher (and, with `connect` filled in, for its children).
    pub session: SessionArgs,
    /// Start the learner here (else one is started by hand elsewhere).
    pub spawn_learner: bool,
    /// Start the actor processes here.
    pub spawn_actors: bool,
    /// Start the advisor here (when the experiment has advised runs).
    pub spawn_advisor: bool,
    /// Start the human node here (when the experiment has human runs).
    pub spawn_human: bool,
    /// Where the human node serves its page.
    pub human_http: std::net::SocketAddr,
    /// Serve the live dashboard here.
    pub dashboard: Option<std::net::SocketAddr>,
    /// Token of the human page and the dashboard.
    pub token: String,
    /// Let them listen on addresses other than loopback.
    pub allow_remote: bool,
    /// Override of `actors.processes`.
    pub actor_processes: Option<u32>,
    /// The learner's worker threads (`bpa learner --workers`; default: one per core).
    pub learner_workers: Option<u32>,
    /// Replace an existing results folder.
    pub overwrite: bool,
    /// Draw progress bars (else one line per finished run).
    pub progress: bool,
}

impl RunOptions {
    /// Every role on this machine, the embedded zenoh default, the pages on loopback with a
    /// fresh token, no progress bars.
    pub fn everything_here(out: &Path) -> Result<Self> {
        Ok(RunOptions {
            out: out.to_path_buf(),
            session: SessionArgs::default(),
            spawn_learner: true,
            spawn_actors: true,
            spawn_advisor: true,
            spawn_human: true,
            human_http: ([127, 0, 0, 1], 8080).into(),
            dashboard: None,
            token: bpa_human::web::new_token()?,
            allow_remote: false,
            actor_processes: None,
            learner_workers: None,
            overwrite: false,
            progress: false,
        })
    }
}

/// Peak resident memory of this process, from /proc (0 where unavailable).
pub fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

struct RunProgress {
    log: EpisodeLog,
    /// Human runs: `advice.csv`.
    advice: Option<AdviceLog>,
    /// The running average after the episode just recorded (for the dashboard).
    average: Option<f64>,
    rewards: Vec<f64>,
    bar: ProgressBar,
    done: bool,
}

/// Runs the experiment at `path` to its end and writes its results folder.
pub fn run_experiment(path: &Path, options: &RunOptions) -> Result<(PathBuf, Summary)> {
    let mut plan = crate::experiment::load_plan(path)?;
    if let Some(n) = options.actor_processes {
        if n == 0 {
            bail!("--actor-processes must be at least 1");
        }
        plan.config.actors.processes = n;
    }
    check_session(&options.session)?;
    let out = prepare_results(&plan, options)?;
    run_plan(&plan, out, options, None)
}

/// The zenoh settings judged before anything is written: secure unless `insecure`, with the
/// keys `run_plan` will make when none are given.
fn check_session(session: &SessionArgs) -> Result<()> {
    let mut probe = session.clone();
    if !probe.insecure && probe.secure.is_none() {
        probe.secure = Some(PathBuf::from(SECURITY_DIR));
    }
    probe
        .validate()
        .and_then(|()| probe.check_security())
        .map_err(|e| anyhow::anyhow!("zenoh config: {e}"))
}

/// `bpa resume DIR`: takes up the experiment whose results folder is `dir` (its launcher died,
/// or the machine rebooted) from its checkpoints and CSVs, and runs it to its end.
pub fn resume_experiment(dir: &Path, options: &RunOptions) -> Result<(PathBuf, Summary)> {
    let plan_path = dir.join("plan.json");
    if !plan_path.exists() {
        bail!(
            "{} is not a results folder of `bpa run` (it has no plan.json)",
            dir.display()
        );
    }
    let mut plan = crate::experiment::load_plan(&plan_path)?;
    if let Some(n) = options.actor_processes {
        if n == 0 {
            bail!("--actor-processes must be at least 1");
        }
        plan.config.actors.processes = n;
    }
    let take = crate::resume::choose(&plan, dir);
    for why in &take.refused {
        eprintln!("passed over: {why}");
    }
    crate::resume::roll_back(&plan, dir, &take, Default::default())?;
    crate::resume::record_restart(
        dir,
        crate::resume::Restart {
            after_seconds: 0.0,
            process: "launcher".into(),
            status: "bpa resume".into(),
            resumed_at: take.points.runs.clone(),
            episodes_replayed: take.replayed(),
        },
    )?;
    eprintln!(
        "resuming {}: {} of {} runs from a checkpoint, {} recorded episodes to play again",
        plan.config.name,
        take.points.runs.len(),
        plan.runs.len(),
        take.replayed()
    );
    run_plan(&plan, dir.to_path_buf(), options, Some(take))
}

/// Runs `plan` into the results folder `out` (prepared), restarting the processes from their
/// checkpoints when one dies (`[supervise]`); `take`: the experiment is being taken up again.
fn run_plan(
    plan: &Plan,
    out: PathBuf,
    options: &RunOptions,
    take: Option<crate::resume::TakeUp>,
) -> Result<(PathBuf, Summary)> {
    // Only the experiment's own processes may join, each only to its own traffic: unless told
    // otherwise, fresh keys for the experiment (a CA, a certificate and a password per role).
    let mut session_args = options.session.clone();
    if !session_args.insecure {
        let dir = session_args
            .secure
            .clone()
            .unwrap_or_else(|| out.join(SECURITY_DIR));
        session_args.secure =
            Some(bpa_protocol::security::ensure(&dir).map_err(anyhow::Error::msg)?);
    }
    // Our session: on loopback by default, on a free port the children connect to; a client
    // of a router listens nowhere, and its children join the same router.
    if session_args.listen.is_empty()
        && session_args.config_file.is_none()
        && !session_args.is_client()
    {
        let scheme = if session_args.secure.is_some() {
            bpa_protocol::security::SCHEME
        } else {
            "tcp"
        };
        session_args.listen = vec![format!("{scheme}/127.0.0.1:{}", free_loopback_port()?)];
    }
    // The launcher in router mode forwards the others' traffic: it joins as the router.
    let who = if session_args.mode.as_deref() == Some("router") {
        bpa_protocol::access::ROUTER
    } else {
        Role::Launcher.name()
    };
    let session_args = session_args.as_identity(who);
    let session = session_args.open()?;
    let keys = Keys::new(&plan.config.name).map_err(anyhow::Error::msg)?;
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
    let control = session
        .declare_publisher(keys.control())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the control publisher: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Role::Launcher))
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the launcher token: {e}"))?;

    let started = Instant::now();
    let interrupted = watch_ctrl_c();
    let board = crate::dashboard::Shared::new(plan);
    if let Some(addr) = options.dashboard {
        let url =
            crate::dashboard::serve(board.clone(), addr, &options.token, options.allow_remote)?;
        eprintln!("dashboard: {url}");
    }
    let spawner = Spawner::new(&out, &session_args)?;
    let mut resume = take.is_some().then(|| crate::resume::resume_file(&out));
    let multi = MultiProgress::with_draw_target(if options.progress {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    });
    let mut rejects = Rejects::default();
    let mut restarts = 0u32;
    // Human runs are played by actor processes of their own; the others go to the pool (the
    // launcher's own actors, and any that join).
    let fixed = crate::children::fixed_runs(plan, options);
    let mut pool = crate::pool::Pool::declare(&session, &keys, &fixed)?;
    let mut respawns = crate::children::Respawns::default();
    let mut children = crate::children::start_pool(plan, options, &spawner)?;
    let (result, runs) = loop {
        children.extend(start_services(
            plan,
            &out,
            options,
            &spawner,
            resume.as_deref(),
        )?);
        for c in &children {
            board.process(&c.role, "running".into());
        }
        let mut runs = run_progress(plan, &out, &multi)?;
        let result = supervise(
            plan,
            &keys,
            Inbound {
                stats: &stats,
                advice_log: &advice_log,
            },
            &control,
            &mut runs,
            &mut children,
            &mut rejects,
            &multi,
            options.progress,
            &board,
            &interrupted,
            options.spawn_learner.then_some(out.as_path()),
            Pooled {
                pool: &mut pool,
                out: &out,
                respawns: &mut respawns,
                spawner: &spawner,
                restarts: &mut restarts,
            },
        );
        // A crash (a signal, a panic) is restarted; an orderly error exit names its cause (a
        // full disk, a bad file) and would only fail again.
        let died = match &result {
            Err(e) => e.downcast_ref::<ChildDied>().filter(|d| d.crashed).cloned(),
            Ok(()) => None,
        };
        let Some(died) = died.filter(|_| restarts < plan.config.supervise.max_restarts) else {
            break (result, runs);
        };
        // A process died: stop the others, roll every run back to its checkpoint, start again.
        restarts += 1;
        // `Restart`: the launcher's processes stop, the pool's actors drop their runs and
        // claim again.
        let _ = control
            .put(encode(&Control::Restart {
                reason: format!("restarting: the {} process died", died.role),
            })?)
            .wait();
        pool.book.renew_all(&fixed);
        shut_down(children.iter_mut().filter(|c| !c.pool), RESTART_GRACE);
        children.retain(|c| c.pool);
        for r in &runs {
            r.bar.finish_and_clear();
        }
        drop(runs);
        // What the stopped processes still sent is dropped: the roll-back cuts it anyway.
        while let Ok(Some(_)) = stats.try_recv() {}
        while let Ok(Some(_)) = advice_log.try_recv() {}
        let take = crate::resume::choose(plan, &out);
        for why in &take.refused {
            eprintln!("passed over: {why}");
        }
        let leases = plan
            .runs
            .iter()
            .enumerate()
            .map(|(i, r)| (r.name.clone(), pool.book.lease(i)))
            .filter(|(_, l)| *l > 0)
            .collect();
        resume = Some(crate::resume::roll_back(plan, &out, &take, leases)?);
        crate::resume::record_restart(
            &out,
            crate::resume::Restart {
                after_seconds: started.elapsed().as_secs_f64(),
                process: died.role.clone(),
                status: died.status.clone(),
                resumed_at: take.points.runs.clone(),
                episodes_replayed: take.replayed(),
            },
        )?;
        let wait = plan.config.supervise.backoff(restarts);
        eprintln!(
            "the {} process died ({}); restart {restarts} of {} in {wait:?}: every run rolls back to its checkpoint ({} recorded episodes to play again)",
            died.role,
            died.status,
            plan.config.supervise.max_restarts,
            take.replayed()
        );
        std::thread::sleep(wait);
    };
    // Actors finish once the learner has taken in all they sent: wait for them before Stop
    // (the pool's actors ask once more, and hear that every run is done).
    let all_done = vec![true; plan.runs.len()];
    let result = result
        .and_then(|()| wait_for_actors(&mut children, || pool.answer(&all_done, &mut rejects)));
    let reason = match &result {
        Ok(()) => "every run finished".to_string(),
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
    shut_down(&mut children, EXIT_GRACE);
    for r in &runs {
        r.bar.finish_and_clear();
    }
    drop(pool);
    let _ = session.close().wait();
    if options.spawn_learner {
        crate::resume::prune_shared(plan, &out);
    }

    let processes = process_reports(&children, rejects, reason);
    let written = write_all(plan, &out, started.elapsed().as_secs_f64(), processes);
    match (result, written) {
        (Ok(()), written) => written.map(|summary| (out, summary)),
        // The first failure is the one to name; a report that could not be written after it
        // (a full disk) is said too.
        (Err(_), Ok(_)) if interrupted.load(Ordering::SeqCst) => {
            Err(Interrupted { dir: out }.into())
        }
        (Err(e), Err(w)) => Err(anyhow::anyhow!(
            "{e:#}\n(nor could the report be written after it: {w:#})"
        )),
        (Err(e), Ok(_)) => Err(e),
    }
}

/// Makes the results folder (refusing one with results unless `--overwrite`) and writes the
/// plan and config into it before the first episode.
fn prepare_results(plan: &Plan, options: &RunOptions) -> Result<PathBuf> {
    let out = options.out.join(&plan.config.name);
    if out.join("runs").exists() {
        if !options.overwrite {
            bail!(
                "{} already holds results; pass --overwrite to replace them, or --out elsewhere",
                out.display()
            );
        }
        std::fs::remove_dir_all(&out).with_context(|| format!("removing {}", out.display()))?;
    }
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("creating {}", logs.display()))?;
    std::fs::write(out.join("plan.json"), serde_json::to_string_pretty(plan)?)
        .context("writing plan.json")?;
    std::fs::write(
        out.join("config.json"),
        serde_json::to_string_pretty(&plan.config)?,
    )
    .context("writing config.json")?;
    Ok(out)
}

/// A progress bar and an episode log per run.
fn run_progress(plan: &Plan, out: &Path, multi: &MultiProgress) -> Result<Vec<RunProgress>> {
    plan.runs
        .iter()
        .map(|spec| run_progress_of(plan, out, spec, multi))
        .collect()
}

/// One run's bar and episode log; a log taken up again counts its rows (and their average).
fn run_progress_of(
    plan: &Plan,
    out: &Path,
    spec: &bpa_protocol::plan::RunSpec,
    multi: &MultiProgress,
) -> Result<RunProgress> {
    let style = ProgressStyle::with_template(
        "{prefix:<36} {bar:28.cyan/blue} {pos:>4}/{len} {msg} {elapsed}",
    )
    .unwrap_or_else(|_| ProgressStyle::default_bar());
    let bar = multi.add(ProgressBar::new(plan.config.episodes));
    bar.set_style(style);
    bar.set_prefix(spec.name.clone());
    let log = EpisodeLog::open(out, &spec.name, plan.config.env.advisor_view_names())?;
    let rewards: Vec<f64> = if log.rows > 0 {
        crate::results::read_episodes(
            &crate::results::run_dir(out, &spec.name).join("episodes.csv"),
        )?
        .iter()
        .map(|r| r.reward)
        .collect()
    } else {
        Vec::new()
    };
    bar.set_position(log.rows);
    let window = &rewards[rewards.len().saturating_sub(AVERAGE_WINDOW)..];
    let average = (!window.is_empty()).then(|| window.iter().sum::<f64>() / window.len() as f64);
    let solved = plan.config.stop_when_solved
        && rewards.len() >= AVERAGE_WINDOW
        && average.is_some_and(|a| a >= plan.config.solved_at);
    Ok(RunProgress {
        done: log.rows >= plan.config.episodes || solved,
        log,
        advice: if spec.is_human() {
            Some(AdviceLog::open(out, &spec.name)?)
        } else {
            None
        },
        rewards,
        average: None,
        bar,
    })
}

type SampleSubscriber =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The actor pool, the results folder its roll-backs cut, and the pool actors of this
/// launcher that crashed and are started again (restarts of `[supervise]`, counted in
/// `restarts`).
struct Pooled<'a> {
    pool: &'a mut crate::pool::Pool,
    out: &'a Path,
    respawns: &'a mut crate::children::Respawns,
    spawner: &'a crate::children::Spawner,
    restarts: &'a mut u32,
}

/// What the launcher receives: episode stats, and the advice log of human runs.
struct Inbound<'a> {
    stats: &'a SampleSubscriber,
    advice_log: &'a SampleSubscriber,
}

#[allow(clippy::too_many_arguments)]
fn supervise(
    plan: &Plan,
    keys: &Keys,
    inbound: Inbound,
    control: &zenoh::pubsub::Publisher<'_>,
    runs: &mut [RunProgress],
    children: &mut Vec<ChildProc>,
    rejects: &mut Rejects,
    multi: &MultiProgress,
    progress: bool,
    board: &crate::dashboard::Shared,
    interrupted: &AtomicBool,
    prune: Option<&Path>,
    pooled: Pooled,
) -> Result<()> {
    let Pooled {
        pool,
        out,
        respawns,
        spawner,
        restarts,
    } = pooled;
    let mut last_check = Instant::now();
    let mut last_prune = Instant::now();
    while runs.iter().any(|r| !r.done) {
        if interrupted.load(Ordering::SeqCst) {
            bail!("interrupted (Ctrl-C)");
        }
        while let Ok(Some(sample)) = inbound.advice_log.try_recv() {
            log_advice(plan, keys, &sample, runs, rejects)?;
        }
        if let Ok(Some(sample)) = inbound.stats.recv_timeout(Duration::from_millis(50)) {
            let key = sample.key_expr().as_str();
            let view_dim = plan.config.env.advisor_view_names().len();
            if let Some(s) = decode_sample::<EpisodeStats>(&sample, "stats", rejects) {
                let by_key = keys
                    .run_of(key)
                    .and_then(|name| plan.runs.iter().position(|r| r.name == name));
                let bad_reuses = s.reuse_shape_error(view_dim);
                match by_key {
                    _ if !(s.reward.is_finite() && s.epsilon.is_finite()) => rejects.reject(
                        "stats",
                        key,
                        Reason::NonFinite,
                        &format!("reward {}, epsilon {}", s.reward, s.epsilon),
                    ),
                    _ if let Some(e) = &bad_reuses => {
                        rejects.reject("stats", key, Reason::BadShape, e)
                    }
                    Some(i) if i == s.run as usize && s.lease != pool.book.lease(i) => rejects
                        .reject(
                            "stats",
                            key,
                            Reason::StaleLease,
                            &format!("lease {} of {}", s.lease, pool.book.lease(i)),
                        ),
                    Some(i) if i == s.run as usize => {
                        let ended = record(plan, &mut runs[i], &s, multi, progress)?;
                        if let Some(avg) = runs[i].average {
                            board.episode(i, avg, runs[i].done);
                        }
                        runs[i].average = None;
                        if ended {
                            control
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
            }
        }
        let done: Vec<bool> = runs.iter().map(|r| r.done).collect();
        pool.answer(&done, rejects);
        for id in pool.gone(rejects) {
            for (i, lease) in pool.book.release(&id, &done) {
                roll_back_run(plan, out, i, lease, &id, runs, control, multi)?;
            }
        }
        // Every turn (a waitpid per child): a death is seen within one stats wait, before the
        // others get far past the last checkpoint. A crashed pool actor is started again alone.
        for line in respawns.notice(children, restarts, &plan.config.supervise, out)? {
            eprintln!("{line}");
        }
        for role in respawns.start_due(plan, children, spawner)? {
            board.process(&role, "running".into());
        }
        let checked = check_children(children, &done);
        if checked.is_err() || last_check.elapsed() > Duration::from_millis(200) {
            board.rejected(rejects.to_map());
            for c in children.iter() {
                if let Some((status, _)) = c.exited {
                    let state = if status.success() {
                        "exited".to_string()
                    } else {
                        format!("failed: {status}")
                    };
                    board.process(&c.role, state);
                }
            }
            checked?;
        }
        if last_check.elapsed() > Duration::from_millis(200) {
            last_check = Instant::now();
            if let Some(out) = prune
                && last_prune.elapsed() > PRUNE_EVERY
            {
                last_prune = Instant::now();
                crate::resume::prune_shared(plan, out);
            }
        }
    }
    // A person's last answers travel from the advisor, the last stats from an actor: give the
    // advice log a moment to catch up.
    let until = Instant::now() + ADVICE_LOG_GRACE;
    while Instant::now() < until {
        match inbound.advice_log.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(sample)) => log_advice(plan, keys, &sample, runs, rejects)?,
            _ => break,
        }
    }
    Ok(())
}

/// The pool actor `actor` that held run `i` went away: the run goes back to its checkpoint (its
/// CSVs cut to match) and to the next actor that asks, under `lease`.
#[allow(clippy::too_many_arguments)]
fn roll_back_run(
    plan: &Plan,
    out: &Path,
    i: usize,
    lease: u32,
    actor: &str,
    runs: &mut [RunProgress],
    control: &zenoh::pubsub::Publisher<'_>,
    multi: &MultiProgress,
) -> Result<()> {
    let mut refused = Vec::new();
    let (episode, keep, had) = crate::resume::choose_run(plan, out, i, &mut refused);
    for why in &refused {
        eprintln!("passed over: {why}");
    }
    crate::resume::cut_run(plan, out, i, episode, keep)?;
    runs[i].bar.finish_and_clear();
    runs[i] = run_progress_of(plan, out, &plan.runs[i], multi)?;
    control
        .put(encode(&Control::Rollback {
            run: i as u32,
            episode,
            lease,
        })?)
        .wait()
        .map_err(|e| anyhow::anyhow!("publishing control: {e}"))?;
    let name = &plan.runs[i].name;
    crate::resume::record_restart(
        out,
        crate::resume::Restart {
            after_seconds: 0.0,
            process: actor.to_string(),
            status: "its liveliness token went".into(),
            resumed_at: [(name.clone(), episode)].into_iter().collect(),
            episodes_replayed: had.saturating_sub(keep),
        },
    )?;
    eprintln!(
        "the pool actor {actor} went away: {name} rolls back to episode {episode} ({} recorded episodes to play again) for the next actor",
        had.saturating_sub(keep)
    );
    Ok(())
}

/// Appends a person's answer to its run's `advice.csv`.
fn log_advice(
    plan: &Plan,
    keys: &Keys,
    sample: &zenoh::sample::Sample,
    runs: &mut [RunProgress],
    rejects: &mut Rejects,
) -> Result<()> {
    let key = sample.key_expr().as_str();
    let Some(r) = decode_sample::<AdviceRecord>(sample, "advice-log", rejects) else {
        return Ok(());
    };
    let by_key = keys
        .run_of(key)
        .and_then(|name| plan.runs.iter().position(|s| s.name == name));
    match (by_key, runs.get_mut(r.run as usize)) {
        (Some(i), Some(run)) if i == r.run as usize && run.advice.is_some() => {
            if let Some(log) = &mut run.advice {
                log.append(&r)?;
            }
        }
        _ => rejects.reject(
            "advice-log",
            key,
            Reason::RunMismatch,
            &format!("message says run {}, not a human run of this key", r.run),
        ),
    }
    Ok(())
}

/// Appends a recorded episode; returns true when it solved the run (which then ends early).
fn record(
    plan: &Plan,
    run: &mut RunProgress,
    s: &EpisodeStats,
    multi: &MultiProgress,
    progress: bool,
) -> Result<bool> {
    if !s.recorded || run.done {
        return Ok(false);
    }
    run.log.append(s)?;
    run.rewards.push(s.reward);
    let window = &run.rewards[run.rewards.len().saturating_sub(AVERAGE_WINDOW)..];
    let avg = window.iter().sum::<f64>() / window.len() as f64;
    run.average = Some(avg);
    run.bar.set_position(run.log.rows);
    run.bar.set_message(format!("avg100 {avg:>6.1}"));
    let solved = plan.config.stop_when_solved
        && run.rewards.len() >= AVERAGE_WINDOW
        && avg >= plan.config.solved_at;
    if run.log.rows >= plan.config.episodes || solved {
        run.done = true;
        let how = if solved { "solved after" } else { "done:" };
        let line = format!(
            "{} {how} {} episodes, average-100 {avg:.1}",
            run.bar.prefix(),
            run.log.rows
        );
        if progress {
            let _ = multi.println(line);
        } else {
            eprintln!("{line}");
        }
    }
    Ok(run.done && run.log.rows < plan.config.episodes)
}
