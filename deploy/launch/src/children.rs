//! The launcher's child processes: starting each role as this binary (`Spawner`, logs and exit
//! reports under `logs/`), the actors of the pool among them, noticing one that died
//! (`ChildDied`: a crash is restarted, an error exit is not; a crashed pool actor is started
//! again alone, `Respawns`), waiting for actors to finish, and stopping the rest.

use std::fs::File;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use bpa_protocol::keys::Role;
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::Rejects;
use bpa_protocol::session::SessionArgs;

use crate::launcher::{RunOptions, peak_rss_mb};
use crate::role_args::{ActorArgs, HumanArgs, RoleArgs, ZenohFlags, command_line};
use crate::shard_restarts::ShardSite;
use crate::slurm::{Allocation, Node, endpoint_on};
use bpa_results::report::ProcessReport;

/// The environment variable a launcher hands its human node the token in (not on the
/// command line, where other users of the machine could read it).
pub const TOKEN_ENV: &str = "BPA_HUMAN_TOKEN";

/// Set in the environment of every child a launcher starts: such a role leaves stopping to its
/// launcher and ignores SIGTERM (`bpa learner`, `actor`, `advisor` and `human` look for it).
pub const SUPERVISED_ENV: &str = "BPA_SUPERVISED";

/// How long a finished actor's last stats may take to arrive.
const STATS_GRACE: Duration = Duration::from_secs(10);
/// How long actors may take, after the last episode, for the learner to take in their last
/// transitions (they wait for it, up to 300 s, then exit and say so).
const ACTOR_FINISH_GRACE: Duration = Duration::from_secs(330);
/// The exit code of a Rust process that panicked.
const PANIC_EXIT_CODE: i32 = 101;
/// Exit codes above this are 128 + the signal that killed a process (a shell's, `srun`'s).
const SIGNAL_EXIT_BASE: i32 = 128;
/// How long children get to exit after `Stop`.
pub(crate) const EXIT_GRACE: Duration = Duration::from_secs(30);
/// How long they get after `Restart`. Less: what they hold is thrown away (every run rolls back
/// to its checkpoint, and checkpoints are written whole or not at all), and a process that was
/// still starting up, an advisor fitting its clusters, missed the word and would never stop.
pub(crate) const RESTART_GRACE: Duration = Duration::from_secs(3);

pub(crate) struct ChildProc {
    pub(crate) role: String,
    child: Child,
    log: PathBuf,
    report: PathBuf,
    /// Runs whose episodes this child produces (actors of a fixed assignment only).
    runs: Vec<u32>,
    /// An actor of the pool: it leases its runs, and one that crashed is started again alone.
    pub(crate) pool: bool,
    /// Crashed, and started again under another name.
    pub(crate) replaced: bool,
    pub(crate) exited: Option<(ExitStatus, Instant)>,
}

impl ChildProc {
    /// An actor (of the pool or of a fixed share): the launcher waits for it to finish.
    fn is_actor(&self) -> bool {
        self.pool || !self.runs.is_empty()
    }

    pub(crate) fn poll(&mut self) -> Result<Option<(ExitStatus, Instant)>> {
        if self.exited.is_none()
            && let Some(status) = self.child.try_wait()?
        {
            self.exited = Some((status, Instant::now()));
        }
        Ok(self.exited)
    }
}

/// Killed by a signal, or a panic, rather than an error it reported. An `srun` step killed by
/// a signal exits with 128 + the signal, as a shell reports it.
pub(crate) fn crashed(status: ExitStatus) -> bool {
    status.signal().is_some()
        || status
            .code()
            .is_some_and(|c| c == PANIC_EXIT_CODE || c > SIGNAL_EXIT_BASE)
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Starts roles as child processes of this binary, connected to the launcher's session.
pub(crate) struct Spawner {
    exe: PathBuf,
    plan_path: PathBuf,
    logs: PathBuf,
    /// The children's zenoh settings ([`SessionArgs::for_children`]).
    session: SessionArgs,
    /// `--slurm`: the job's nodes (each child an `srun` step on its node), and the learner
    /// shards (the layout of [`Allocation::node_of`]).
    slurm: Option<(Allocation, u32)>,
}

impl Spawner {
    pub(crate) fn new(
        out: &Path,
        session: &SessionArgs,
        plan: &Plan,
        slurm: Option<&Allocation>,
    ) -> Result<Self> {
        Ok(Spawner {
            exe: std::env::current_exe().context("locating the bpa binary")?,
            plan_path: out.join("plan.json"),
            logs: out.join("logs"),
            session: session.for_children(),
            slurm: slurm.map(|a| (a.clone(), plan.config.shards.learner)),
        })
    }

    /// The node of the Slurm job that child `role` runs on (`--slurm`).
    fn node_of(&self, role: &str) -> Option<&Node> {
        self.slurm
            .as_ref()
            .map(|(a, shards)| a.node_of(role, *shards))
    }

    /// The zenoh settings of child `role`: the launcher's for children; on another node of a
    /// Slurm job, listening on that node's address instead (on ports of its own).
    fn session_of(&self, role: &str) -> SessionArgs {
        let mut session = self.session.clone();
        if let Some(node) = self.node_of(role) {
            session.listen = session
                .listen
                .iter()
                .map(|l| endpoint_on(l, &node.addr))
                .collect();
        }
        session
    }

    /// Where the child `role` writes its exit report: `logs/<role>.json`.
    fn report_of(&self, role: &str) -> PathBuf {
        self.logs.join(format!("{role}.json"))
    }

    /// The arguments every child takes: the plan, its exit report (`logs/<role>.json`), the
    /// launcher's zenoh settings for children.
    pub(crate) fn role_args(&self, role: &str) -> RoleArgs {
        RoleArgs {
            plan: self.plan_path.clone(),
            report: Some(self.report_of(role)),
            zenoh: ZenohFlags::of(&self.session_of(role)),
        }
    }

    /// Starts `role` (the process's name: `learner`, `advisor`, `actor-3`; its first word is the
    /// subcommand) with `args`, its arguments as [`command_line`] writes them, and the
    /// environment variables `envs`. Its log goes to `logs/<role>.log`.
    pub(crate) fn spawn<T: clap::Args + serde::Serialize>(
        &self,
        role: &str,
        args: &T,
        runs: Vec<u32>,
        envs: &[(&str, &str)],
    ) -> Result<ChildProc> {
        let log = self.logs.join(format!("{role}.log"));
        let report = self.report_of(role);
        let mut cmd = match self.slurm.as_ref().zip(self.node_of(role)) {
            Some(((allocation, _), node)) => {
                bpa_protocol::errln!("{role}: an srun step on {} ({})", node.name, node.addr);
                let mut srun = Command::new("srun");
                srun.args(allocation.srun_args(node, role)).arg(&self.exe);
                srun
            }
            None => Command::new(&self.exe),
        };
        cmd.arg(role.split('-').next().unwrap_or(role))
            .args(command_line(args)?);
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(File::create(&log).with_context(|| format!("creating {}", log.display()))?)
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()),
            )
            .env(SUPERVISED_ENV, "1")
            .envs(envs.iter().copied())
            // Their own process group: a terminal's Ctrl-C reaches the launcher only, which
            // stops them in order (and a child whose launcher vanished exits by itself).
            .process_group(0)
            .spawn()
            .with_context(|| format!("starting the {role} process"))?;
        Ok(ChildProc {
            role: role.to_string(),
            child,
            log,
            report,
            runs,
            pool: false,
            replaced: false,
            exited: None,
        })
    }

    /// An actor of the pool named `role` (also its id), taking at most `max_runs` at once.
    fn spawn_pool_actor(&self, role: &str, max_runs: u32) -> Result<ChildProc> {
        let args = ActorArgs {
            role: self.role_args(role),
            index: None,
            of: None,
            max_runs,
            id: Some(role.to_string()),
        };
        let mut child = self.spawn(role, &args, Vec::new(), &[])?;
        child.pool = true;
        Ok(child)
    }
}

/// The actor pool the launcher starts for `processes` actor processes: how many (no more than
/// there are simulated runs) and how many runs each plays at once. Human runs are not in it.
pub(crate) fn pool_size(plan: &Plan, processes: u32) -> (u32, u32) {
    let runs = plan.runs.iter().filter(|r| !r.is_human()).count() as u32;
    let n = processes.max(1).min(runs);
    (n, if n == 0 { 0 } else { runs.div_ceil(n) })
}

/// `fixed[i]`: run i is played by an actor process of a fixed share that this launcher starts
/// (a human run, paced by its person); the pool never offers it.
pub(crate) fn fixed_runs(plan: &Plan, options: &RunOptions) -> Vec<bool> {
    plan.runs
        .iter()
        .map(|r| options.spawn_actors && r.is_human())
        .collect()
}

/// The learner's workers when `--learner-workers` is not given. With an image network the
/// updates are the experiment's cost (a CNN update takes about 40 ms of a core, an MLP's 0.2 ms),
/// so the learner takes every core. With an MLP, sync runs go at the actors' pace, so it takes
/// the cores the launcher's other children leave (one per actor process, one per advisor shard),
/// at least 1. Measured on 2 cores (docs/ARCHITECTURE.md, *The learner's workers*).
pub(crate) fn default_learner_workers(plan: &Plan, options: &RunOptions) -> u32 {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as u32;
    if !plan.config.dqn.conv_layers.is_empty() {
        return cores;
    }
    let actors = if options.spawn_actors {
        pool_size(plan, plan.config.actors.processes).0 + plan.human_runs().count() as u32
    } else {
        0
    };
    let advised = plan
        .runs
        .iter()
        .any(|r| r.agent != bpa_protocol::plan::AgentKind::Baseline);
    let advisor = if options.spawn_advisor && advised {
        plan.config.shards.advisor.max(1)
    } else {
        0
    };
    cores.saturating_sub(actors + advisor).max(1)
}

/// The actors of the pool, `actor-0` … (`actors.processes` of them, at most one per run).
pub(crate) fn start_pool(
    plan: &Plan,
    options: &RunOptions,
    spawner: &Spawner,
) -> Result<Vec<ChildProc>> {
    if !options.spawn_actors {
        return Ok(Vec::new());
    }
    let (n, max_runs) = pool_size(plan, plan.config.actors.processes);
    (0..n)
        .map(|i| spawner.spawn_pool_actor(&format!("actor-{i}"), max_runs))
        .collect()
}

/// Pool actors that crashed, started again alone after the supervisor's backoff (a restart
/// of `[supervise]`); their runs roll back on their own when the dead one's token goes.
#[derive(Default)]
pub(crate) struct Respawns {
    /// The name to start, and when.
    due: Vec<(String, Instant)>,
}

impl Respawns {
    /// Notices pool actors that crashed while `restarts` is below `max_restarts`: each is
    /// marked replaced, its successor scheduled and its death recorded in `out`'s
    /// `restarts.json` (its runs' roll-backs are recorded as its token goes); returns a line per
    /// death.
    pub(crate) fn notice(
        &mut self,
        children: &mut [ChildProc],
        restarts: &mut u32,
        supervise: &bpa_protocol::persist_config::SuperviseConfig,
        out: &Path,
    ) -> Result<Vec<String>> {
        let mut lines = Vec::new();
        for c in children.iter_mut().filter(|c| c.pool && !c.replaced) {
            let Some((status, _)) = c.poll()? else {
                continue;
            };
            if !crashed(status) || *restarts >= supervise.max_restarts {
                continue;
            }
            *restarts += 1;
            c.replaced = true;
            let wait = supervise.backoff(*restarts);
            let slot = c.role.split("-r").next().unwrap_or(&c.role).to_string();
            let next = format!("{slot}-r{restarts}");
            lines.push(format!(
                "the {} process died ({status}); restart {restarts} of {}: {next} takes its place in {wait:?}, and its runs roll back to their checkpoints",
                c.role, supervise.max_restarts
            ));
            self.due.push((next, Instant::now() + wait));
            bpa_results::restarts::record_restart(
                out,
                bpa_results::restarts::Restart {
                    after_seconds: 0.0,
                    process: c.role.clone(),
                    status: status.to_string(),
                    resumed_at: Default::default(),
                    episodes_replayed: 0,
                },
            )?;
        }
        Ok(lines)
    }

    /// Starts the successors whose time has come.
    pub(crate) fn start_due(
        &mut self,
        plan: &Plan,
        children: &mut Vec<ChildProc>,
        spawner: &Spawner,
    ) -> Result<Vec<String>> {
        let now = Instant::now();
        let (_, max_runs) = pool_size(plan, plan.config.actors.processes);
        let mut started = Vec::new();
        for (role, _) in self.due.iter().filter(|(_, at)| *at <= now) {
            children.push(spawner.spawn_pool_actor(role, max_runs)?);
            started.push(role.clone());
        }
        self.due.retain(|(_, at)| *at > now);
        Ok(started)
    }
}

/// The learner, the advisor (when a run takes advice), the human node and the actor process of
/// each human run, as asked (the pool's actors outlive a restart: [`start_pool`]).
pub(crate) fn start_services(
    plan: &Plan,
    out: &Path,
    options: &RunOptions,
    spawner: &Spawner,
    resume: Option<&Path>,
) -> Result<Vec<ChildProc>> {
    let mut children = Vec::new();
    let advised = plan
        .runs
        .iter()
        .any(|r| r.agent != bpa_protocol::plan::AgentKind::Baseline);
    let site = ShardSite {
        plan,
        out,
        options,
        spawner,
    };
    if options.spawn_learner {
        children.extend(site.spawn_all(Role::Learner, resume)?);
    }
    if options.spawn_advisor && advised {
        children.extend(site.spawn_all(Role::Advisor, resume)?);
    }
    if options.spawn_human && plan.human_runs().next().is_some() {
        let args = HumanArgs {
            role: spawner.role_args("human"),
            http: options.human_http,
            // Handed over in the environment, not on the command line where other users of the
            // machine could read it.
            token: None,
            allow_remote: options.allow_remote,
            standalone: false,
        };
        let token = [(TOKEN_ENV, options.token.as_str())];
        children.push(spawner.spawn("human", &args, Vec::new(), &token)?);
        bpa_protocol::errln!(
            "advise the human runs at {}",
            bpa_human::web::url(options.human_http, &options.token)
        );
    }
    let assignments = plan.assignments(plan.config.actors.processes);
    let fixed = fixed_runs(plan, options);
    if options.spawn_actors {
        for (i, a) in assignments.iter().enumerate() {
            if !a.slots.iter().any(|s| fixed[s.0 as usize]) {
                continue;
            }
            let runs: Vec<u32> = a.slots.iter().map(|s| s.0).collect();
            let role = format!("actor-human-{}", runs[0]);
            let args = ActorArgs {
                role: spawner.role_args(&role),
                index: Some(i),
                of: Some(plan.config.actors.processes),
                max_runs: ActorArgs::DEFAULT_MAX_RUNS,
                id: None,
            };
            children.push(spawner.spawn(&role, &args, runs, &[])?);
        }
    }
    Ok(children)
}

/// The launcher's own report and each child's, as it wrote it at exit.
pub(crate) fn process_reports(
    children: &[ChildProc],
    rejects: Rejects,
    reason: String,
) -> Vec<ProcessReport> {
    let mut processes = vec![ProcessReport {
        role: "launcher".into(),
        rejected: rejects.to_map(),
        peak_rss_mb: peak_rss_mb(),
        stop_reason: reason,
        ..Default::default()
    }];
    for c in children {
        let report = std::fs::read_to_string(&c.report)
            .ok()
            .and_then(|t| serde_json::from_str::<ProcessReport>(&t).ok());
        processes.push(report.unwrap_or(ProcessReport {
            role: c.role.clone(),
            stop_reason: "no report".into(),
            ..Default::default()
        }));
    }
    processes
}

/// A child exited before the experiment was over (the supervisor may restart the processes).
#[derive(Debug, Clone)]
pub(crate) struct ChildDied {
    pub(crate) role: String,
    pub(crate) status: String,
    message: String,
    /// Killed by a signal, or a panic (exit code 101), rather than an error it reported.
    pub(crate) crashed: bool,
}

impl std::fmt::Display for ChildDied {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ChildDied {}

/// `done[i]`: run i has all its episodes (a finished actor of done runs exits as it should; a
/// pool actor once every run is done).
pub(crate) fn check_children(children: &mut [ChildProc], done: &[bool]) -> Result<()> {
    for c in children.iter_mut().filter(|c| !c.replaced) {
        let Some((status, when)) = c.poll()? else {
            continue;
        };
        let runs_done = if c.pool {
            done.iter().all(|&d| d)
        } else {
            !c.runs.is_empty() && c.runs.iter().all(|&r| done[r as usize])
        };
        let fine =
            status.success() && (runs_done || (!c.runs.is_empty() && when.elapsed() < STATS_GRACE));
        if !fine {
            return Err(ChildDied {
                role: c.role.clone(),
                status: status.to_string(),
                crashed: crashed(status),
                message: format!(
                    "the {} process exited ({status}) before the experiment finished; last lines of {}:\n{}",
                    c.role,
                    c.log.display(),
                    tail(&c.log, 15)
                ),
            }
            .into());
        }
    }
    Ok(())
}

/// Waits until every actor child has exited on its own (its runs done and taken in by the
/// learner), calling `turn` between looks (the pool's last requests are answered there); one
/// that fails, or outstays [`ACTOR_FINISH_GRACE`], is an error.
pub(crate) fn wait_for_actors(children: &mut [ChildProc], mut turn: impl FnMut()) -> Result<()> {
    let until = Instant::now() + ACTOR_FINISH_GRACE;
    for c in children.iter_mut().filter(|c| c.is_actor() && !c.replaced) {
        while c.poll()?.is_none() {
            if Instant::now() > until {
                bail!(
                    "the {} process did not finish within {ACTOR_FINISH_GRACE:?} of its last episode; last lines of {}:\n{}",
                    c.role,
                    c.log.display(),
                    tail(&c.log, 15)
                );
            }
            turn();
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Some((status, _)) = c.exited
            && !status.success()
        {
            bail!(
                "the {} process exited ({status}); last lines of {}:\n{}",
                c.role,
                c.log.display(),
                tail(&c.log, 15)
            );
        }
    }
    Ok(())
}

/// Waits for each child to exit (they were sent `Stop` or `Restart`), killing the ones that
/// outstay `grace`.
pub(crate) fn shut_down<'a>(
    children: impl IntoIterator<Item = &'a mut ChildProc>,
    grace: Duration,
) {
    let deadline = Instant::now() + grace;
    for c in children {
        while c.exited.is_none() {
            match c.child.try_wait() {
                Ok(Some(status)) => c.exited = Some((status, Instant::now())),
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(20))
                }
                _ => {
                    let _ = c.child.kill();
                    let _ = c.child.wait();
                    bpa_protocol::errln!(
                        "the {} process did not stop within {grace:?} and was killed",
                        c.role
                    );
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(file: &str) -> Plan {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../experiments")
            .join(file);
        bpa_experiment::load_plan(&path).unwrap()
    }

    #[test]
    fn the_learner_takes_every_core_for_a_cnn_and_the_cores_left_for_an_mlp() {
        let cores = std::thread::available_parallelism().unwrap().get() as u32;
        let options = RunOptions::everything_here(Path::new("/nowhere")).unwrap();
        assert_eq!(
            default_learner_workers(&plan("navigation-smoke.toml"), &options),
            cores
        );
        // one actor process, no advisor (baseline runs only)
        let baseline = plan("cartpole-baseline-smoke.toml");
        assert_eq!(baseline.config.actors.processes, 1);
        assert_eq!(
            default_learner_workers(&baseline, &options),
            cores.saturating_sub(1).max(1)
        );
        // one actor process and the advisor
        let advised = plan("cartpole-paper.toml");
        assert_eq!(advised.config.actors.processes, 1);
        assert_eq!(
            default_learner_workers(&advised, &options),
            cores.saturating_sub(2).max(1)
        );
        let elsewhere = RunOptions {
            spawn_actors: false,
            spawn_advisor: false,
            ..RunOptions::everything_here(Path::new("/nowhere")).unwrap()
        };
        assert_eq!(default_learner_workers(&advised, &elsewhere), cores);
    }
}
