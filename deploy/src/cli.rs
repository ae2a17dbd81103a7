//! Command-line interface of `bpa`. Thin: parse, build options, call a library function.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use zenoh::Wait;

use bpa_protocol::keys::Role;
use bpa_protocol::shards::Shard;

use bpa_experiment::load_plan;
use bpa_launch::launcher::{RunOptions, peak_rss_mb, results_plan, run_experiment};
use bpa_launch::role_args::{ActorArgs, AdvisorArgs, HumanArgs, LearnerArgs, ZenohFlags};
use bpa_results::report::ProcessReport;

#[derive(Parser)]
#[command(
    name = "bpa",
    version,
    about = "Broad-persistent advising: distributed DQN actors, learner and advisor over zenoh",
    long_about = "Runs the experiments of 'A Broad-persistent Advising Approach for Deep Interactive \
Reinforcement Learning in Robotic Environments' (Nguyen, Cruz, Dazeley).\n\n\
`bpa run FILE.toml` starts everything on this machine, with fresh keys for the experiment. On \
several machines: `bpa keys init KEYS`, copy KEYS to every host, then `bpa run FILE.toml --secure KEYS \
--listen tls/0.0.0.0:7447 --local learner,advisor` on one and `bpa actor FILE.toml --index I --of N \
--secure KEYS --connect tls/HOST:7447` on the others."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Run an experiment: learner + actors as child processes, results under --out. A process
    /// that dies is restarted from the checkpoints (`[supervise] max_restarts`).
    Run(RunArgs),
    /// Go on with an experiment whose launcher died (or whose machine rebooted): every run
    /// resumes from its last checkpoint, its CSVs cut back to match.
    Resume(ResumeArgs),
    /// Run the learner of an experiment (started by `bpa run`, or by hand on another host).
    Learner(LearnerArgs),
    /// Run one actor process of an experiment (started by `bpa run`, or by hand).
    Actor(ActorArgs),
    /// Run the advisor service of an experiment: fits the clusters, answers advice queries.
    Advisor(AdvisorArgs),
    /// Serve the page where a person advises the human runs (`advisors = ["human"]`) in the
    /// simulated advisor's place (started by `bpa run`, or by hand).
    Human(HumanArgs),
    /// Rewrite summary.json, report.md and rewards.png of a results folder from its CSV files.
    Report {
        /// The experiment's results folder (holds plan.json and runs/).
        dir: PathBuf,
    },
    /// Measure speed: CartPole steps, transport into the learner's replay, DQN updates, advice
    /// round trips, navigation steps and the CNN.
    Bench(crate::bench::BenchArgs),
    /// The elbow method on a CSV of states: SSE for k = 1..K, the knee, optional plots.
    Elbow(crate::elbow::ElbowArgs),
    /// Run a policy (the oracle or a checkpoint) without learning: success rate, collisions,
    /// mean steps and reward.
    Eval(bpa_results::eval::EvalArgs),
    /// Draw one episode of a navigation policy as a PNG strip of the frames the agent sees.
    Render(bpa_results::eval::RenderArgs),
    /// Make the keys of an experiment that spans several hosts.
    #[command(subcommand)]
    Keys(KeysCommand),
    /// Connect once to HOST:PORT (the launcher's check that every node of a Slurm job reaches
    /// it).
    #[command(hide = true)]
    Reach {
        /// HOST:PORT
        addr: String,
    },
}

#[derive(Subcommand)]
pub enum KeysCommand {
    /// Write a security folder: a CA, a certificate and key per role (launcher, learner,
    /// advisor, actor, human, router), a password per role (usrpwd.txt), and zenohd.json5, a
    /// router config with the same keys and access rules. Give every process `--secure DIR`
    /// after copying the folder to its host (a stock router: `zenohd -c DIR/zenohd.json5`; its paths are absolute, so copy the folder to the same path).
    Init {
        /// The folder to create (refused when it already holds keys).
        dir: PathBuf,
        /// Where zenohd.json5 listens.
        #[arg(long, default_value = bpa_protocol::security::ROUTER_LISTEN)]
        router_listen: String,
    },
}

#[derive(Args)]
pub struct RunArgs {
    /// Experiment file (TOML), e.g. deploy/experiments/cartpole-paper.toml.
    pub experiment: PathBuf,
    /// Results root: the experiment writes OUT/NAME/.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// Replace the experiment's existing results folder.
    #[arg(long)]
    pub overwrite: bool,
    /// Take the experiment up where it stopped when OUT/NAME already holds it (as `bpa resume
    /// OUT/NAME` does), else start it: what a Slurm job submitted again, or requeued, does.
    #[arg(long, conflicts_with = "overwrite")]
    pub resume: bool,
    #[command(flatten)]
    pub launch: LaunchFlags,
}

/// `bpa resume DIR`: the results folder of an experiment whose launcher died.
#[derive(Args)]
pub struct ResumeArgs {
    /// The experiment's results folder (holds plan.json, runs/ and checkpoints/).
    pub dir: PathBuf,
    #[command(flatten)]
    pub launch: LaunchFlags,
}

/// How `bpa run` and `bpa resume` start and show the processes.
#[derive(Args)]
pub struct LaunchFlags {
    /// Number of actor processes (overrides actors.processes).
    #[arg(long)]
    pub actor_processes: Option<u32>,
    /// Threads the learner trains runs on [default: every core for an image network; for an MLP,
    /// the cores the actor processes and the advisor started here leave, at least 1; never more
    /// than the runs].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub learner_workers: Option<u32>,
    /// Learner processes that share the runs, run index modulo N (overrides `[shards]
    /// learner`; `bpa resume` keeps the experiment's own).
    #[arg(long, value_name = "N")]
    pub learner_shards: Option<u32>,
    /// Advisor processes that share the runs, run index modulo M (overrides `[shards]
    /// advisor`; `bpa resume` keeps the experiment's own).
    #[arg(long, value_name = "M")]
    pub advisor_shards: Option<u32>,
    /// Which roles to start here (comma separated); the others are started by hand. `human`
    /// starts only when the grid has human runs.
    #[arg(long, default_value = "learner,actors,advisor,human", value_delimiter = ',', value_parser = ["learner", "actors", "advisor", "human"])]
    pub local: Vec<String>,
    /// Where the human node serves its page (runs with advisor `human`).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub human_http: std::net::SocketAddr,
    /// Serve a live dashboard of every run, process and rejected message here.
    #[arg(long)]
    pub dashboard: Option<std::net::SocketAddr>,
    /// The token of the human page and the dashboard (default: a fresh random one, printed
    /// in their URLs).
    #[arg(long)]
    pub token: Option<String>,
    /// Let the human page and the dashboard listen on addresses other than loopback.
    #[arg(long)]
    pub allow_remote: bool,
    /// No progress bars (one line per finished run instead).
    #[arg(long)]
    pub no_progress: bool,
    /// Run across the nodes of the Slurm job this runs in (deploy/slurm/bpa.sbatch): the
    /// launcher here, learner and advisor shards spread over the nodes and actors of the pool on
    /// every node, each an `srun` step; endpoints from `scontrol`. The results folder must be
    /// on a file system every node shares.
    #[arg(long)]
    pub slurm: bool,
    #[command(flatten)]
    pub zenoh: ZenohFlags,
}

fn write_report(path: Option<&Path>, report: ProcessReport) -> Result<()> {
    if let Some(p) = path {
        std::fs::write(p, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

pub fn main(cli: Cli) -> Result<()> {
    let role = matches!(
        cli.command,
        Command::Learner(_) | Command::Actor(_) | Command::Advisor(_) | Command::Human(_)
    );
    if role && std::env::var_os(bpa_launch::children::SUPERVISED_ENV).is_some() {
        // A SIGTERM to every process of an experiment at once (scancel, a shutdown) reaches its
        // launcher too, which stops the roles in order, so that they keep what they hold and
        // report; a role whose launcher is gone stops by itself (it follows its token).
        // SAFETY: signal(2) with SIG_IGN installs no handler code; nothing else here changes
        // SIGTERM's disposition.
        unsafe { libc::signal(libc::SIGTERM, libc::SIG_IGN) };
    }
    match cli.command {
        Command::Run(a) => {
            let plan = load_plan(&a.experiment)?;
            let started = a.out.join(&plan.config.name);
            if a.resume && started.join("plan.json").exists() {
                let plan = results_plan(&started)?;
                let options = run_options(&a.launch, &plan)?;
                let (dir, summary) =
                    bpa_launch::launcher::resume_experiment(&started, plan, &options)?;
                print_results(&dir, &summary);
                return Ok(());
            }
            let mut options = run_options(&a.launch, &plan)?;
            options.out = a.out;
            options.overwrite = a.overwrite;
            let (dir, summary) = run_experiment(plan, &options)?;
            print_results(&dir, &summary);
            Ok(())
        }
        Command::Reach { addr } => {
            bpa_launch::slurm_reach::reach(&addr, bpa_launch::slurm_reach::REACH_TIMEOUT)
        }
        Command::Resume(a) => {
            let plan = results_plan(&a.dir)?;
            let options = run_options(&a.launch, &plan)?;
            let (dir, summary) = bpa_launch::launcher::resume_experiment(&a.dir, plan, &options)?;
            print_results(&dir, &summary);
            Ok(())
        }
        Command::Learner(a) => run_learner(a),
        Command::Actor(a) => run_actor(a),
        Command::Advisor(a) => run_advisor(a),
        Command::Human(a) => run_human(a),
        Command::Report { dir } => {
            let plan = results_plan(&dir)?;
            let summary = bpa_results::report::write_all(&plan, &dir, f64::NAN, Vec::new())?;
            bpa_protocol::outln!(
                "rewrote {} ({} runs)",
                dir.join("report.md").display(),
                summary.runs.len()
            );
            Ok(())
        }
        Command::Bench(args) => crate::bench::main(&args),
        Command::Elbow(args) => crate::elbow::main(&args),
        Command::Eval(args) => bpa_results::eval::eval_main(&args),
        Command::Render(args) => bpa_results::eval::render_main(&args),
        Command::Keys(KeysCommand::Init { dir, router_listen }) => keys_init(&dir, &router_listen),
    }
}

/// `bpa learner`: the learner process, its report at exit.
fn run_learner(a: LearnerArgs) -> Result<()> {
    let plan = load_plan(&a.role.plan)?;
    let shard = shard_of(a.shard.as_deref(), Role::Learner, &plan)?;
    let session = a.role.open_session(&plan, Role::Learner.name())?;
    let options = bpa_learner::process::LearnerOptions {
        checkpoint_dir: a.checkpoints,
        resume: read_resume(a.service.resume.as_deref())?,
        prune: !a.service.no_prune,
        follow_launcher: !a.service.standalone,
        workers: a.workers.map(|w| w as usize),
        shard,
    };
    let result = bpa_learner::process::run(&plan, &session, &options);
    let _ = session.close().wait();
    let r = result?;
    write_report(
        a.role.report.as_deref(),
        ProcessReport {
            role: shard.process_name(Role::Learner.name()),
            rejected: r.rejected,
            peak_rss_mb: peak_rss_mb(),
            stop_reason: r.stop_reason,
            transitions: r.transitions,
            active_seconds: r.active_seconds,
            consumed: r.consumed,
            updates: r.updates,
            checkpoints: r.checkpoints,
            checkpoint_bytes: r.checkpoint_bytes,
            checkpoint_seconds: r.checkpoint_seconds,
            resumed_at: r.resumed_at,
            ..Default::default()
        },
    )
}

/// `bpa actor`: one actor process (a fixed share with --index/--of, else a pool actor), its
/// report at exit.
fn run_actor(a: ActorArgs) -> Result<()> {
    let plan = load_plan(&a.role.plan)?;
    let session = a.role.open_session(&plan, bpa_protocol::access::ACTOR)?;
    let (role, result) = match (a.index, a.of) {
        (Some(index), Some(of)) => {
            let assignments = plan.assignments(of);
            let Some(assignment) = assignments.get(index) else {
                let _ = session.close().wait();
                bail!(
                    "--index {index} but only {} actor processes have work",
                    assignments.len()
                );
            };
            let r = bpa_actors::process::run(&plan, assignment, &session);
            (format!("actor-{index}"), r)
        }
        _ => {
            let id = a.id.clone().unwrap_or_else(bpa_actors::pool::actor_id);
            bpa_protocol::errln!("joining the actor pool of `{}` as {id}", plan.config.name);
            let r = bpa_actors::pool::join(&plan, &session, &id, a.max_runs);
            (id, r)
        }
    };
    let _ = session.close().wait();
    let r = result?;
    write_report(
        a.role.report.as_deref(),
        ProcessReport {
            role,
            rejected: r.rejected,
            peak_rss_mb: peak_rss_mb(),
            stop_reason: r.stop_reason,
            transitions: r.transitions,
            advice_missed: r.advice_missed,
            rounds: r.rounds,
            advice_wait_seconds: r.advice_wait_seconds,
            produced: r.produced,
            ..Default::default()
        },
    )
}

/// `bpa advisor`: the clusters (fitted, or the saved model of a restart), the checkpoints, the
/// advisor process, its report at exit.
fn run_advisor(a: AdvisorArgs) -> Result<()> {
    let plan = load_plan(&a.role.plan)?;
    let shard = shard_of(a.shard.as_deref(), Role::Advisor, &plan)?;
    let resume = read_resume(a.service.resume.as_deref())?;
    let root = a
        .out
        .as_ref()
        .map(|d| bpa_results::episodes::checkpoints_dir(d));
    // A restart takes the model its predecessor saved. One that died before saving it
    // (or while writing it) fits again: the fit is seeded, so the model is the same.
    let saved = match (&root, a.service.resume.is_some()) {
        (Some(root), true) => match bpa_advisor::saving::load_clusters(root) {
            Ok(clusters) => Some(clusters),
            Err(e) => {
                tracing::warn!("no saved cluster model to take up ({e:#}): fitting again");
                None
            }
        },
        _ => None,
    };
    let refit = saved.is_none();
    let (mut core, fitted) = bpa_advisor::process::build(&plan, saved)?;
    core.keep_shard(shard);
    let mut saving = None;
    if let (Some(dir), Some(root)) = (&a.out, &root) {
        // Every shard fits the same model (the fit is seeded); shard 0 writes it.
        if refit && shard.index == 0 {
            bpa_results::report::write_advisor_fit(dir, &fitted)?;
            bpa_advisor::saving::save_clusters(root, core.clusters())?;
        }
        bpa_advisor::saving::restore_runs(&mut core, &plan, root, &resume)?;
        saving = Some(bpa_advisor::saving::Saving::new(
            &plan,
            root.clone(),
            &resume,
            !a.service.no_prune,
        ));
    }
    let session = a.role.open_session(&plan, Role::Advisor.name())?;
    let result = bpa_advisor::process::run(
        &plan,
        &session,
        core,
        shard,
        !a.service.standalone,
        saving,
        &resume,
    );
    let _ = session.close().wait();
    let r = result?;
    write_report(
        a.role.report.as_deref(),
        ProcessReport {
            role: shard.process_name(Role::Advisor.name()),
            rejected: r.rejected,
            peak_rss_mb: peak_rss_mb(),
            stop_reason: r.stop_reason,
            transitions: r.queries,
            checkpoints: r.checkpoints,
            asked: r
                .asked
                .iter()
                .filter_map(|(&run, &n)| Some((plan.runs.get(run as usize)?.name.clone(), n)))
                .collect(),
            ..Default::default()
        },
    )
}

/// `bpa human`: the human node's page and the node, its report at exit.
fn run_human(a: HumanArgs) -> Result<()> {
    let plan = load_plan(&a.role.plan)?;
    let token = match a
        .token
        .or_else(|| std::env::var(bpa_launch::children::TOKEN_ENV).ok())
    {
        Some(t) => t,
        None => bpa_human::web::new_token()?,
    };
    let session = a.role.open_session(&plan, Role::Human.name())?;
    let options = bpa_human::node::NodeOptions {
        http: a.http,
        token,
        allow_remote: a.allow_remote,
        follow_launcher: !a.standalone,
        // A node that `bpa run` started reads the results folder's plan.json.
        results: (a.role.plan.file_name() == Some(std::ffi::OsStr::new("plan.json")))
            .then(|| a.role.plan.parent().map(std::path::Path::to_path_buf))
            .flatten(),
    };
    let result = bpa_human::node::run(&plan, &session, &options);
    let _ = session.close().wait();
    let r = result?;
    write_report(
        a.role.report.as_deref(),
        ProcessReport {
            role: "human".into(),
            rejected: r.rejected,
            peak_rss_mb: peak_rss_mb(),
            stop_reason: r.stop_reason,
            transitions: r.answered.values().map(|v| v.0).sum(),
            ..Default::default()
        },
    )
}

fn keys_init(dir: &Path, router_listen: &str) -> Result<()> {
    use bpa_protocol::security;
    if dir.join(security::CA).exists() {
        bail!(
            "{} already holds keys: remove it first, or use it as it is",
            dir.display()
        );
    }
    let dir = security::ensure(dir).map_err(anyhow::Error::msg)?;
    let config = security::router_config(&dir, router_listen).map_err(anyhow::Error::msg)?;
    let config = serde_json::to_string_pretty(&config)?;
    std::fs::write(dir.join(security::ROUTER_CONFIG), config)
        .with_context(|| format!("writing {}", dir.join(security::ROUTER_CONFIG).display()))?;
    bpa_protocol::outln!(
        "keys for every role in {d} (a CA, a certificate and a password each).\n\
         copy the folder to every host (scp -rp {d} HOST:{d}), then give each process \
         --secure {d} and tls/ endpoints; a stock router: zenohd -c {d}/{r}",
        d = dir.display(),
        r = security::ROUTER_CONFIG
    );
    Ok(())
}

/// The learner shard `--shard` names, checked against the experiment's `[shards] learner`.
fn shard_of(given: Option<&str>, role: Role, plan: &bpa_protocol::plan::Plan) -> Result<Shard> {
    let shards = &plan.config.shards;
    let count = match role {
        Role::Advisor => shards.advisor,
        _ => shards.learner,
    };
    let name = role.name();
    let shard = match given {
        Some(text) => Shard::parse(text)?,
        None if count == 1 => Shard::default(),
        None => bail!(
            "experiment `{}` has {count} {name} shards: give --shard I/{count}",
            plan.config.name
        ),
    };
    if shard.count != count {
        bail!(
            "--shard {shard}: experiment `{}` has {count} {name} shard(s) (`[shards] {name}`): give I/{count}",
            plan.config.name
        );
    }
    Ok(shard)
}

/// The resume points a restarted learner or advisor was handed (none: everything from zero).
fn read_resume(path: Option<&std::path::Path>) -> Result<bpa_protocol::checkpoint::ResumePoints> {
    path.map(bpa_protocol::checkpoint::ResumePoints::read)
        .transpose()
        .map_err(anyhow::Error::msg)
        .map(Option::unwrap_or_default)
}

fn run_options(a: &LaunchFlags, plan: &bpa_protocol::plan::Plan) -> Result<RunOptions> {
    Ok(RunOptions {
        out: PathBuf::from("results"),
        session: a.zenoh.over(&plan.config.zenoh),
        spawn_learner: a.local.iter().any(|r| r == "learner"),
        spawn_actors: a.local.iter().any(|r| r == "actors"),
        spawn_advisor: a.local.iter().any(|r| r == "advisor"),
        spawn_human: a.local.iter().any(|r| r == "human"),
        human_http: a.human_http,
        dashboard: a.dashboard,
        token: match &a.token {
            Some(t) => t.clone(),
            None => bpa_human::web::new_token()?,
        },
        allow_remote: a.allow_remote,
        actor_processes: a.actor_processes,
        learner_workers: a.learner_workers,
        learner_shards: a.learner_shards,
        advisor_shards: a.advisor_shards,
        slurm: match a.slurm {
            true => Some(bpa_launch::slurm::Allocation::from_env()?),
            false => None,
        },
        overwrite: false,
        progress: !a.no_progress && std::io::IsTerminal::is_terminal(&std::io::stderr()),
    })
}

fn print_results(dir: &Path, summary: &bpa_results::report::Summary) {
    bpa_protocol::outln!("results: {}", dir.display());
    for c in &summary.configurations {
        bpa_protocol::outln!(
            "  {:<36} final avg-100 {:>6.1} ± {:<5.1} mean reward {:>6.1}",
            c.configuration,
            c.final_average_100_mean,
            c.final_average_100_std,
            c.mean_reward
        );
    }
    bpa_protocol::outln!(
        "  wall time {:.1} s; report: {}",
        summary.wall_seconds,
        dir.join("report.md").display()
    );
}
