//! `bpa bench floor DIR`: the compute floor of a finished experiment beside its wall time. The
//! floor is the experiment's arithmetic done in one process on one core, with no message sent:
//! every recorded step's environment step and single-state inference, every advised step's
//! answer by the advisor (cluster, oracle, PPR), and every DQN update, each timed here on the
//! experiment's own environment, network and `[dqn]` settings, then multiplied by the counts in
//! its `summary.json`. `wall / floor` is what the processes, the messages and the waiting cost.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use serde_json::json;

use bpa_envs::env::make_env;
use bpa_learner::dqn::Dqn;
use bpa_learner::replay::{Obs, Replay};
use bpa_protocol::messages::{AdviceQuery, f32_blob};
use bpa_protocol::plan::{AgentKind, Plan};
use bpa_protocol::rng::Rng;
use bpa_qnet::{GreedyPolicy, NetShape, QNet};

/// Timed repetitions of each piece.
const STEPS: u32 = 20_000;
const ANSWERS: u32 = 20_000;
const UPDATES: u32 = 500;

/// Blocks each piece's calls are timed in; the floor takes the median block, so that a short
/// burst of another tenant's load on a shared machine moves it little. Slower drifts it cannot
/// remove: on the 2-core machine of docs/ARCHITECTURE.md the CartPole floor still moved between
/// 14.4 and 23.9 s within an hour; measure it beside the run it is set against.
const BLOCKS: u32 = 9;

/// Seconds per call of `f`: after a tenth as many calls of warm-up, `n` calls in [`BLOCKS`]
/// blocks, the median block's time per call.
fn seconds_per(n: u32, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..(n / 10).max(1) {
        f()?;
    }
    let per_block = (n / BLOCKS).max(1);
    let mut blocks = Vec::with_capacity(BLOCKS as usize);
    for _ in 0..BLOCKS {
        let start = Instant::now();
        for _ in 0..per_block {
            f()?;
        }
        blocks.push(start.elapsed().as_secs_f64() / f64::from(per_block));
    }
    blocks.sort_by(f64::total_cmp);
    Ok(blocks[blocks.len() / 2])
}

/// The experiment's counts: recorded steps, steps of advised runs, DQN updates, wall seconds.
fn counts(plan: &Plan, summary: &serde_json::Value) -> Result<(u64, u64, u64, f64)> {
    let transport = summary["transport"]
        .as_array()
        .ok_or_else(|| anyhow!("summary.json has no `transport` table"))?;
    let (mut steps, mut advised, mut updates) = (0, 0, 0);
    for t in transport {
        let produced = t["produced"].as_u64().unwrap_or(0);
        steps += produced;
        updates += t["updates"].as_u64().unwrap_or(0);
        let name = t["run"].as_str().unwrap_or_default();
        if plan
            .runs
            .iter()
            .any(|r| r.name == name && r.agent != AgentKind::Baseline)
        {
            advised += produced;
        }
    }
    let wall = summary["wall_seconds"]
        .as_f64()
        .ok_or_else(|| anyhow!("summary.json has no `wall_seconds`"))?;
    Ok((steps, advised, updates, wall))
}

/// One step: the environment's step and the policy's single-state inference; also the advisor
/// views it passes through, for the advisor's timing.
fn step_seconds(plan: &Plan, views: &mut Vec<Vec<f32>>) -> Result<f64> {
    let mut env = make_env(&plan.config.env).map_err(anyhow::Error::msg)?;
    let shape = NetShape::of_plan(plan);
    let device = burn::prelude::Device::flex();
    let net = QNet::new(&shape, &device).map_err(anyhow::Error::msg)?;
    let policy = GreedyPolicy::new(net, shape.obs_dim).map_err(anyhow::Error::msg)?;
    let mut rng = Rng::new(11);
    let mut obs = vec![0f32; env.obs_dim()];
    let mut view = Vec::new();
    env.reset(&mut rng);
    seconds_per(STEPS, || {
        env.observe(&mut obs);
        let greedy = policy.greedy(&obs).map_err(anyhow::Error::msg)?;
        // Explore as the paper's agents mostly do late on: greedy, with a random action now and
        // then so that episodes differ.
        let action = if rng.chance(0.1) {
            rng.below(env.num_actions() as u64) as usize
        } else {
            greedy
        };
        let out = env.step(action);
        if views.len() < 1_000 {
            env.advisor_view(&mut view);
            views.push(view.clone());
        }
        if out.terminated || out.truncated {
            env.reset(&mut rng);
        }
        Ok(())
    })
}

/// One advised step's answer by the advisor, on the views of real states.
fn answer_seconds(plan: &Plan, views: &[Vec<f32>]) -> Result<f64> {
    let Some(run) = plan
        .runs
        .iter()
        .find(|r| r.agent != AgentKind::Baseline && !r.is_human())
    else {
        return Ok(0.0);
    };
    let (mut core, _) = bpa_advisor::process::build(plan, None)?;
    let queries: Vec<AdviceQuery> = views
        .iter()
        .map(|v| AdviceQuery {
            run: run.index,
            actor: 0,
            envs: vec![0],
            obs_dim: v.len() as u32,
            states: f32_blob(v),
            steps: vec![0],
            episodes: vec![0],
            lease: 0,
            shown: None,
        })
        .collect();
    let mut i = 0;
    seconds_per(ANSWERS, || {
        i = (i + 1) % queries.len();
        core.answer(&queries[i])
            .map(std::hint::black_box)
            .map(|_| ())
            .map_err(anyhow::Error::msg)
    })
}

/// One DQN update with the experiment's `[dqn]` settings, on a replay of random observations.
fn update_seconds(plan: &Plan) -> Result<f64> {
    let shape = NetShape::of_plan(plan);
    let image = plan.config.env.image_obs();
    let mut rng = Rng::new(3);
    let d = shape.obs_dim;
    let mut replay = Replay::with_frames(d, 2_000, image);
    for _ in 0..2_000 {
        let s: Vec<f32> = (0..d).map(|_| (rng.below(256) as f32) / 255.0).collect();
        let a = rng.below(shape.actions as u64) as u8;
        replay.push_obs(Obs::F32(&s), a, 0.0, Obs::F32(&s), rng.chance(0.05));
    }
    let mut dqn = Dqn::new(&shape, &plan.config.dqn, 1).map_err(anyhow::Error::msg)?;
    seconds_per(UPDATES, || {
        dqn.update(&replay, &mut rng)
            .map(|_| ())
            .map_err(anyhow::Error::msg)
    })
}

pub fn bench_floor(dir: &Path) -> Result<serde_json::Value> {
    let plan = bpa_experiment::load_plan(&dir.join("plan.json"))?;
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("reading {} (a finished `bpa run`)", path.display()))?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let (steps, advised, updates, wall) = counts(&plan, &summary)?;
    let mut views = Vec::new();
    let step = step_seconds(&plan, &mut views)?;
    let answer = answer_seconds(&plan, &views)?;
    let update = update_seconds(&plan)?;
    let parts = [
        steps as f64 * step,
        advised as f64 * answer,
        updates as f64 * update,
    ];
    let floor: f64 = parts.iter().sum();
    let round3 = |v: f64| (v * 1000.0).round() / 1000.0;
    Ok(json!({
        "experiment": plan.config.name,
        "steps": steps,
        "advised_steps": advised,
        "updates": updates,
        "us_per_step_env_and_inference": round3(step * 1e6),
        "us_per_advisor_answer": round3(answer * 1e6),
        "ms_per_update": round3(update * 1e3),
        "floor_seconds_steps": round3(parts[0]),
        "floor_seconds_advice": round3(parts[1]),
        "floor_seconds_updates": round3(parts[2]),
        "floor_seconds": round3(floor),
        "wall_seconds": round3(wall),
        "ratio_wall_vs_floor": round3(wall / floor.max(1e-9)),
    }))
}
