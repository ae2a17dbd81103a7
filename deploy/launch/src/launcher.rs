//! `bpa run`: expands an experiment into runs, starts the learner and the actors as child
//! processes (`children`), supervises them (when one dies, every process is stopped, each run rolls back to
//! its checkpoint and they start again, up to `[supervise] max_restarts`), shows progress, and
//! writes the results as episodes end. `bpa resume` takes a folder up again the same way.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use bpa_protocol::plan::Plan;
use bpa_protocol::session::SessionArgs;
use bpa_results::report::Summary;

use crate::supervisor::Supervisor;

/// The folder of an experiment's results that keeps its keys (only its owner may enter).
pub const SECURITY_DIR: &str = "security";
/// `bpa run` was stopped with Ctrl-C (SIGINT): the children were stopped and the report of what
/// finished was written into `dir`.
#[derive(Debug)]
pub struct Interrupted {
    /// The experiment's results folder.
    pub dir: PathBuf,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "interrupted (Ctrl-C or SIGTERM): every process was stopped; what finished is in {} (report.md, summary.json); go on with: bpa resume {} (in a Slurm job: submit it again with --resume)",
            self.dir.display(),
            self.dir.display()
        )
    }
}

impl std::error::Error for Interrupted {}

/// How `bpa run` and `bpa resume` start and show the experiment's processes.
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
    /// Override of `[shards] learner`.
    pub learner_shards: Option<u32>,
    /// Override of `[shards] advisor`.
    pub advisor_shards: Option<u32>,
    /// `--slurm`: the Slurm job whose nodes the roles run on, each an `srun` step.
    pub slurm: Option<crate::slurm::Allocation>,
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
            learner_shards: None,
            advisor_shards: None,
            slurm: None,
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

/// Runs the experiment `plan` (loaded once, by the caller) to its end and writes its results
/// folder.
pub fn run_experiment(mut plan: Plan, options: &RunOptions) -> Result<(PathBuf, Summary)> {
    apply_actor_processes(&mut plan, options)?;
    let shards = &mut plan.config.shards;
    for (flag, given, learner) in [
        ("--learner-shards", options.learner_shards, true),
        ("--advisor-shards", options.advisor_shards, false),
    ] {
        if let Some(n) = given {
            match learner {
                true => shards.learner = n,
                false => shards.advisor = n,
            }
            shards
                .check(plan.runs.len())
                .map_err(|(_, m)| anyhow::anyhow!("{flag} {n}: {m}"))?;
        }
    }
    check_session(&options.session)?;
    let out = prepare_results(&plan, options)?;
    run_plan(&plan, out, options, false)
}

/// `--actor-processes` over the plan's `actors.processes`; in a Slurm job, at least one actor
/// of the pool per node.
fn apply_actor_processes(plan: &mut Plan, options: &RunOptions) -> Result<()> {
    if let Some(n) = options.actor_processes {
        if n == 0 {
            bail!("--actor-processes must be at least 1");
        }
        plan.config.actors.processes = n;
    }
    if let Some(allocation) = &options.slurm {
        let actors = &mut plan.config.actors.processes;
        *actors = crate::slurm::pool_actors(*actors, allocation.nodes.len());
    }
    Ok(())
}

/// The plan of a results folder (its `plan.json`), for `bpa resume` and `bpa report`.
pub fn results_plan(dir: &Path) -> Result<Plan> {
    let plan_path = dir.join("plan.json");
    if !plan_path.exists() {
        bail!(
            "{} is not a results folder of `bpa run` (it has no plan.json)",
            dir.display()
        );
    }
    Ok(bpa_experiment::load_plan(&plan_path)?)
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
/// or the machine rebooted) from its checkpoints and CSVs, and runs it to its end. `plan`: the
/// folder's own ([`results_plan`]).
pub fn resume_experiment(
    dir: &Path,
    mut plan: Plan,
    options: &RunOptions,
) -> Result<(PathBuf, Summary)> {
    apply_actor_processes(&mut plan, options)?;
    let shards = plan.config.shards;
    for (flag, given, count) in [
        ("--learner-shards", options.learner_shards, shards.learner),
        ("--advisor-shards", options.advisor_shards, shards.advisor),
    ] {
        if let Some(n) = given
            && n != count
        {
            bail!("{flag} {n}: a resumed experiment keeps the shards it started with ({count})");
        }
    }
    let take = crate::resume::choose(&plan, dir);
    for why in &take.refused {
        bpa_protocol::errln!("passed over: {why}");
    }
    crate::resume::roll_back(&plan, dir, &take, Default::default())?;
    bpa_results::restarts::record_restart(
        dir,
        bpa_results::restarts::Restart {
            after_seconds: 0.0,
            process: "launcher".into(),
            status: "bpa resume".into(),
            resumed_at: take.points.runs.clone(),
            episodes_replayed: take.replayed(),
        },
    )?;
    bpa_protocol::errln!(
        "resuming {}: {} of {} runs from a checkpoint, {} recorded episodes to play again",
        plan.config.name,
        take.points.runs.len(),
        plan.runs.len(),
        take.replayed()
    );
    run_plan(&plan, dir.to_path_buf(), options, true)
}

/// Runs `plan` into the results folder `out` (prepared), restarting the processes from their
/// checkpoints when one dies (`[supervise]`); `resuming`: the experiment is being taken up
/// again.
fn run_plan(
    plan: &Plan,
    out: PathBuf,
    options: &RunOptions,
    resuming: bool,
) -> Result<(PathBuf, Summary)> {
    let mut supervisor = Supervisor::start(plan, out, options, resuming)?;
    let result = supervisor.run_to_end()?;
    supervisor.finish(result)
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
    if plan.config.results.tensorboard {
        // Before any process starts: a folder that cannot be made stops nothing half-way.
        let events = out.join("tensorboard");
        std::fs::create_dir_all(&events).with_context(|| {
            format!("creating {} (the TensorBoard event files; `[results] tensorboard = false` turns them off)", events.display())
        })?;
    }
    std::fs::write(out.join("plan.json"), serde_json::to_string_pretty(plan)?)
        .context("writing plan.json")?;
    std::fs::write(
        out.join("config.json"),
        serde_json::to_string_pretty(&plan.config)?,
    )
    .context("writing config.json")?;
    Ok(out)
}
