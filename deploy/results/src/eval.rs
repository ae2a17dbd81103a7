//! `bpa eval` and `bpa render`: run a policy (the oracle, or a learner checkpoint) without
//! learning, and report how it does or draw what it does.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use burn::prelude::Device;

use bpa_envs::env::{EnvError, Environment, make_env};
use bpa_envs::expert::{Expert, expert_of};
use bpa_envs::navigation::{Layout, Pose2};
use bpa_protocol::plan::{EnvConfig, Plan};
use bpa_protocol::rng::{Rng, SeedStream, derive_seed};
use bpa_qnet::{GreedyPolicy, NetShape, QNet};

use bpa_experiment::load_plan;

/// The environment `bpa eval` plays without a plan.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EnvChoice {
    /// gymnasium's CartPole-v1.
    Cartpole,
    /// The robot on a navigation layout (`--layout`).
    Navigation,
}

/// What to run and where.
#[derive(clap::Args, Clone)]
pub struct PolicyArgs {
    /// The environment (a checkpoint's own plan decides when --policy is a checkpoint).
    #[arg(long, value_enum, default_value = "cartpole")]
    pub env: EnvChoice,
    /// Navigation layout: a name shipped in actors/envs/layouts/ (rooms, open, corridor, flat,
    /// mybot) or a file [default: a checkpoint's own, else rooms].
    #[arg(long)]
    pub layout: Option<String>,
    /// `oracle` (the scripted CartPole expert or the navigation planner), or a checkpoint
    /// `results/<exp>/checkpoints/<run>.bpk` (its network comes from `results/<exp>/plan.json`).
    #[arg(long, default_value = "oracle")]
    pub policy: String,
    /// Step limit of an episode [default: a checkpoint's own `env.max_steps`, else 500].
    #[arg(long)]
    pub max_steps: Option<u32>,
    /// Seed of the episodes' starts.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// An experiment's `results/<exp>/plan.json`: play under its environment, layout, step
    /// limit and decision rule (`env.decide`), with the network of --run (or the oracle).
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// With --plan: the run whose final policy (`checkpoints/<run>.bpk` beside the plan) plays.
    #[arg(long, requires = "plan")]
    pub run: Option<String>,
}

/// Episodes `bpa eval` plays unless told otherwise (the report plays as many with each
/// navigation run's final policy).
pub const EVAL_EPISODES: u32 = 20;

/// `bpa eval`.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// What to run and where.
    #[command(flatten)]
    pub run: PolicyArgs,
    /// Episodes to run.
    #[arg(long, default_value_t = EVAL_EPISODES)]
    pub episodes: u32,
    /// Print {"success_rate", "collisions", "mean_steps", "mean_reward", …} instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `bpa render`.
#[derive(clap::Args)]
pub struct RenderArgs {
    /// What to run and where.
    #[command(flatten)]
    pub run: PolicyArgs,
    /// The PNG to write: a strip of frames of one episode, 4× enlarged, 8 to a row.
    #[arg(long, default_value = "episode.png")]
    pub out: PathBuf,
    /// Draw every Nth step (0: so that at most 48 frames are drawn).
    #[arg(long, default_value_t = 0)]
    pub every: u32,
}

enum Policy {
    /// The environment's expert.
    Oracle(Box<dyn Expert>),
    Network(GreedyPolicy),
}

/// Without --layout and --max-steps, the oracle runs on `rooms` for 500 steps.
const ORACLE_LAYOUT: &str = "rooms";
const ORACLE_MAX_STEPS: u32 = 500;

/// An environment error, named by the flag that chose what failed.
fn flag_error(e: EnvError) -> anyhow::Error {
    match e {
        EnvError::Layout(e) => anyhow!("--layout: {e}"),
        e => anyhow!("--env: {e}"),
    }
}

/// The environment of `config` and its expert.
fn env_and_expert(config: &EnvConfig) -> Result<(Box<dyn Environment>, Box<dyn Expert>)> {
    Ok((
        make_env(config).map_err(flag_error)?,
        expert_of(config).map_err(flag_error)?,
    ))
}

fn setup(args: &PolicyArgs) -> Result<(Box<dyn Environment>, Policy)> {
    if let Some(plan_path) = &args.plan {
        let plan: Plan = load_plan(plan_path)
            .with_context(|| format!("--plan: reading {}", plan_path.display()))?;
        let Some(run) = &args.run else {
            if args.policy == "oracle" {
                let (env, expert) = env_and_expert(&plan_env(&plan, args))?;
                return Ok((env, Policy::Oracle(expert)));
            }
            bail!("--plan: name the run whose policy plays with --run (or give --policy oracle)");
        };
        if !plan.runs.iter().any(|r| &r.name == run) {
            let names: Vec<&str> = plan.runs.iter().map(|r| r.name.as_str()).collect();
            bail!(
                "--run: {run} is not a run of {} (its runs: {})",
                plan_path.display(),
                names.join(", ")
            );
        }
        let dir = plan_path.parent().unwrap_or(Path::new("."));
        let checkpoint = crate::episodes::checkpoints_dir(dir).join(format!("{run}.bpk"));
        return network_setup(&plan, &checkpoint, args);
    }
    if args.policy == "oracle" {
        let max_steps = args.max_steps.unwrap_or(ORACLE_MAX_STEPS);
        let config = match args.env {
            EnvChoice::Cartpole => EnvConfig::cartpole(max_steps),
            EnvChoice::Navigation => {
                EnvConfig::navigation(args.layout.as_deref().unwrap_or(ORACLE_LAYOUT), max_steps)
            }
        };
        let (env, expert) = env_and_expert(&config)?;
        return Ok((env, Policy::Oracle(expert)));
    }
    let checkpoint = Path::new(&args.policy);
    let plan_path = checkpoint
        .parent()
        .and_then(Path::parent)
        .map(|d| d.join("plan.json"))
        .context("--policy: give `oracle` or a checkpoint inside a results folder")?;
    let plan: Plan = load_plan(&plan_path)
        .with_context(|| format!("--policy: the checkpoint's plan {}", plan_path.display()))?;
    network_setup(&plan, checkpoint, args)
}

/// The environment of `plan`, with the layout and step limit `args` may override.
fn plan_env(plan: &Plan, args: &PolicyArgs) -> EnvConfig {
    let mut config = plan.config.env.clone();
    // the layout the policy learnt on, unless another is asked for
    if let Some(layout) = &args.layout {
        config.layout = layout.clone();
    }
    config.max_steps = args.max_steps.unwrap_or(config.max_steps);
    config
}

/// The network saved at `checkpoint` playing in `plan`'s environment.
fn network_setup(
    plan: &Plan,
    checkpoint: &Path,
    args: &PolicyArgs,
) -> Result<(Box<dyn Environment>, Policy)> {
    let shape = NetShape::of_plan(plan);
    let bytes = std::fs::read(checkpoint)
        .with_context(|| format!("--policy: reading {}", checkpoint.display()))?;
    let device = Device::flex();
    let net = QNet::new(&shape, &device)
        .and_then(|net| net.load_bytes(&bytes))
        .map_err(|e| anyhow!("--policy {}: {e}", checkpoint.display()))?;
    let env = make_env(&plan_env(plan, args)).map_err(flag_error)?;
    let obs_dim = shape.obs_dim;
    Ok((
        env,
        Policy::Network(GreedyPolicy::new(net, obs_dim).map_err(anyhow::Error::msg)?),
    ))
}

impl Policy {
    fn act(&self, env: &dyn Environment, view: &mut Vec<f64>, obs: &mut Vec<f32>) -> Result<usize> {
        match self {
            Policy::Oracle(expert) => {
                env.expert_view(view);
                expert.action(view).map_err(|e| anyhow!("the oracle: {e}"))
            }
            Policy::Network(policy) => {
                obs.resize(env.obs_dim(), 0.0);
                env.observe(obs);
                policy.greedy(obs).map_err(|e| anyhow!("the policy: {e}"))
            }
        }
    }
}

/// What `bpa eval` measured.
#[derive(Debug, serde::Serialize)]
pub struct EvalReport {
    /// Episodes played.
    pub episodes: u32,
    /// Episodes that reached the goal (navigation) or the step limit (CartPole).
    pub successes: u32,
    /// Share of episodes that reached the goal (navigation) or the step limit (CartPole).
    pub success_rate: f64,
    /// Collisions over all episodes (navigation; 0 for CartPole).
    pub collisions: u64,
    /// Environment steps per episode.
    pub mean_steps: f64,
    /// Steps the policy chose the action of, per episode (fewer than the steps where the robot
    /// decides only near obstacles).
    pub mean_decisions: f64,
    /// Reward per episode.
    pub mean_reward: f64,
}

/// Runs `episodes` episodes; `frame` sees the environment after every step.
fn run_episodes(
    args: &PolicyArgs,
    episodes: u32,
    mut frame: impl FnMut(u32, &dyn Environment),
) -> Result<EvalReport> {
    let (mut env, policy) = setup(args)?;
    let mut rng = Rng::new(derive_seed(args.seed, SeedStream::Eval, 0));
    let (mut view, mut obs) = (Vec::new(), Vec::new());
    let (mut successes, mut collisions, mut steps, mut reward) = (0u32, 0u64, 0u64, 0.0);
    let mut decisions = 0u64;
    for _ in 0..episodes {
        env.reset(&mut rng);
        let mut t = 0;
        frame(t, env.as_ref());
        loop {
            let action = policy.act(env.as_ref(), &mut view, &mut obs)?;
            let out = env.step(action);
            t += out.steps;
            decisions += 1;
            reward += out.reward;
            frame(t, env.as_ref());
            if out.terminated || out.truncated {
                successes += u32::from(env.succeeded(&out));
                break;
            }
        }
        steps += u64::from(t);
        collisions += env.collisions();
    }
    let n = f64::from(episodes.max(1));
    Ok(EvalReport {
        episodes,
        successes,
        success_rate: f64::from(successes) / n,
        collisions,
        mean_steps: steps as f64 / n,
        mean_decisions: decisions as f64 / n,
        mean_reward: reward / n,
    })
}

/// Plays `episodes` greedy episodes of the policy `checkpoint` (a `<run>.bpk` in a results
/// folder) from `bpa eval`'s starts (seed 0), in the environment it learnt in and under its
/// experiment's decision rule.
pub fn evaluate(checkpoint: &Path, episodes: u32) -> Result<EvalReport> {
    let args = PolicyArgs {
        env: EnvChoice::Navigation,
        layout: None,
        policy: checkpoint.display().to_string(),
        max_steps: None,
        seed: 0,
        plan: None,
        run: None,
    };
    run_episodes(&args, episodes, |_, _| {})
}

/// `bpa eval`: plays the policy and prints the figures.
pub fn eval_main(args: &EvalArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes: must be at least 1");
    }
    let report = run_episodes(&args.run, args.episodes, |_, _| {})?;
    if args.json {
        bpa_protocol::outln!("{}", serde_json::to_string(&report)?);
    } else {
        bpa_protocol::outln!(
            "{} episodes: success rate {:.1} %, {} collisions, mean steps {:.1} ({:.1} decisions), \
             mean reward {:.2}",
            report.episodes,
            100.0 * report.success_rate,
            report.collisions,
            report.mean_steps,
            report.mean_decisions,
            report.mean_reward
        );
    }
    Ok(())
}

/// `bpa render`: plays one episode and writes its frames as a PNG strip.
pub fn render_main(args: &RenderArgs) -> Result<()> {
    if args.run.env != EnvChoice::Navigation && args.run.policy == "oracle" {
        bail!("--env: `bpa render` draws the navigation domain (give --env navigation)");
    }
    let mut poses: Vec<(u32, Pose2, Layout)> = Vec::new();
    let report = run_episodes(&args.run, 1, |t, env| {
        if let Some(n) = env.navigation() {
            poses.push((t, n.pose(), n.layout().clone()));
        }
    })?;
    if poses.is_empty() {
        bail!("--policy: the checkpoint's plan is not a navigation experiment");
    }
    let every = if args.every > 0 {
        args.every as usize
    } else {
        poses.len().div_ceil(48).max(1)
    };
    let mut frames: Vec<&(u32, Pose2, Layout)> = poses.iter().step_by(every).collect();
    if let Some(last) = poses.last()
        && frames.last().map(|f| f.0) != Some(last.0)
    {
        frames.push(last);
    }
    crate::strip::plot_frames(&args.out, &frames)?;
    bpa_protocol::outln!(
        "{}: {} frames of an episode of {} steps (reward {:.1}, {})",
        args.out.display(),
        frames.len(),
        report.mean_steps,
        report.mean_reward,
        if report.success_rate > 0.0 {
            "goal reached"
        } else {
            "goal not reached"
        }
    );
    Ok(())
}
