//! `bpa bench`: speed figures, each beside a baseline measured in the same run.
//!
//! - `cartpole`: environment steps per second (random actions, resets included); the script
//!   `benches/cartpole_vs_gymnasium.sh` sets it against gymnasium's CartPole-v1 on this machine.
//! - `transport`: transitions per second from 2 actor processes into the learner's replay over
//!   zenoh on loopback (a real `bpa run` of a random-action experiment), beside the rate of
//!   decoding and inserting the same batches in one process without zenoh.
//! - `learner`: DQN updates per second (batch 128) for the paper's 24-24 MLP and wider ones,
//!   Stable-Baselines3's update on RL-Zoo's settings against the same update in burn's graph,
//!   the `tuned` preset's own update (its network, batch, Double DQN and soft target), and
//!   single-state inference, each against the 24-24 update; inference as actors run it (the
//!   dense layers copied out of burn) also against the same network through burn's tensors.
//! - `checkpoint` ([`checkpoint`]): a run checkpoint's size, encode and write times against
//!   DQN updates, for CartPole and navigation replays.
//! - `navigation` ([`navigation`]): navigation steps with and without rendering, the paper's
//!   CNN's inference and training step, each against CartPole's figure of the same run.
//! - `floor` ([`floor`]): the compute floor of a finished experiment beside its wall time.

pub mod checkpoint;
pub mod floor;
pub mod navigation;
pub mod tensorboard;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;

use bpa_envs::cartpole::CartPole;
use bpa_envs::env::Environment;
use bpa_learner::dqn::Dqn;
use bpa_learner::replay::Replay;
use bpa_learner::trainer::RunTrainer;
use bpa_protocol::messages::{
    FLAG_EPISODE_END, FLAG_TERMINATED, TransitionBatch, f32_blob, u32_blob,
};
use bpa_protocol::plan::{DqnConfig, OptimizerKind};
use bpa_protocol::rng::Rng;
use bpa_protocol::{decode, encode};
use bpa_qnet::{GreedyPolicy, NetShape, QNet, greedy_actions};

#[derive(clap::Args)]
pub struct BenchArgs {
    /// cartpole, transport, learner, advice, navigation, checkpoint, tensorboard, all, or floor (the
    /// compute floor of a finished experiment beside its wall time; needs --results). A
    /// person's key-to-actor latency is `cargo bench -p bpa-tests --bench human_latency`.
    #[arg(default_value = "all")]
    pub what: String,
    /// `bench floor`: the results folder of a finished `bpa run`.
    #[arg(long)]
    pub results: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// CartPole steps to time.
    #[arg(long, default_value_t = 5_000_000)]
    pub steps: u64,
    /// Transitions per actor process in the transport benchmark.
    #[arg(long, default_value_t = 4_000_000)]
    pub transitions: u64,
    /// `bench tensorboard`: the grid wall time its cost is a share of (the CartPole paper
    /// grid's, measured on 2 cores).
    #[arg(long, default_value_t = 39.5)]
    pub grid_seconds: f64,
    /// Where the transport benchmark writes its (throw-away) results.
    #[arg(long, default_value = "target/bench-results")]
    pub out: PathBuf,
}

pub fn main(args: &BenchArgs) -> Result<()> {
    let mut report = serde_json::Map::new();
    if args.what == "floor" {
        let dir = args.results.as_deref().ok_or_else(|| {
            anyhow::anyhow!("bench floor needs --results DIR, the folder of a finished `bpa run`")
        })?;
        report.insert("floor".into(), floor::bench_floor(dir)?);
        print_report(&serde_json::Value::Object(report), args.json)?;
        return Ok(());
    }
    let all = args.what == "all";
    if !all
        && ![
            "cartpole",
            "transport",
            "learner",
            "advice",
            "navigation",
            "checkpoint",
            "tensorboard",
        ]
        .contains(&args.what.as_str())
    {
        anyhow::bail!(
            "unknown benchmark `{}`: cartpole, transport, learner, advice, navigation, checkpoint, tensorboard, all or floor",
            args.what
        );
    }
    if all || args.what == "advice" {
        report.insert("advice".into(), bench_advice()?);
    }
    if all || args.what == "cartpole" {
        report.insert("cartpole".into(), bench_cartpole(args.steps));
    }
    if all || args.what == "learner" {
        report.insert("learner".into(), bench_learner()?);
    }
    if all || args.what == "navigation" {
        report.insert(
            "navigation".into(),
            navigation::bench_navigation(args.steps / 100)?,
        );
    }
    if all || args.what == "checkpoint" {
        report.insert("checkpoint".into(), checkpoint::bench_checkpoint()?);
    }
    if all || args.what == "tensorboard" {
        report.insert(
            "tensorboard".into(),
            tensorboard::bench_tensorboard(args.grid_seconds)?,
        );
    }
    if all || args.what == "transport" {
        report.insert("transport".into(), bench_transport(args)?);
    }
    print_report(&serde_json::Value::Object(report), args.json)
}

fn print_report(value: &serde_json::Value, as_json: bool) -> Result<()> {
    if as_json {
        bpa_protocol::outln!("{}", serde_json::to_string_pretty(value)?);
    } else {
        print_text(value);
    }
    Ok(())
}

fn print_text(value: &serde_json::Value) {
    if let Some(map) = value.as_object() {
        for (section, figures) in map {
            bpa_protocol::outln!("{section}:");
            if let Some(f) = figures.as_object() {
                for (k, v) in f {
                    bpa_protocol::outln!("  {k:<44} {v}");
                }
            }
        }
    }
}

fn bench_cartpole(steps: u64) -> serde_json::Value {
    let mut env = CartPole::new(12.0, 500);
    let mut rng = Rng::new(1);
    env.reset(&mut rng);
    let mut obs = [0f32; 4];
    let mut episodes = 0u64;
    let start = Instant::now();
    for _ in 0..steps {
        let action = (rng.next_u64() & 1) as usize;
        let out = env.step(action);
        env.observe(&mut obs);
        if out.terminated || out.truncated {
            env.reset(&mut rng);
            episodes += 1;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    std::hint::black_box(obs);
    json!({ "steps": steps, "episodes": episodes, "seconds": secs, "steps_per_second": steps as f64 / secs })
}

fn dqn_config(hidden: Vec<usize>) -> DqnConfig {
    bpa_learner::dqn::plain_config(hidden, 128, 10_000)
}

/// DQN updates per second of a fresh agent on `replay`, after 50 updates of warm-up.
fn updates_per_second(
    shape: &NetShape,
    config: &DqnConfig,
    replay: &Replay,
    rng: &mut Rng,
    n: u32,
) -> Result<f64> {
    let dqn = Dqn::new(shape, config, 1).map_err(anyhow::Error::msg)?;
    rate_of(dqn, replay, rng, n)
}

/// Gradient steps per second of `dqn` after 50 training events to warm up.
fn rate_of(mut dqn: Dqn, replay: &Replay, rng: &mut Rng, n: u32) -> Result<f64> {
    for _ in 0..50 {
        dqn.train(replay, rng, 0).map_err(anyhow::Error::msg)?;
    }
    // Training events under the config's rule, counted in the gradient steps they make.
    let (start, mut steps) = (Instant::now(), 0u64);
    while steps < u64::from(n) {
        steps += dqn.train(replay, rng, 0).map_err(anyhow::Error::msg)?.1;
    }
    Ok(steps as f64 / start.elapsed().as_secs_f64())
}

fn bench_learner() -> Result<serde_json::Value> {
    let mut rng = Rng::new(3);
    let mut replay = Replay::new(4, 10_000);
    for _ in 0..10_000 {
        let s: Vec<f32> = (0..4).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        replay.push(&s, (rng.next_u64() & 1) as u8, 1.0, &s, rng.chance(0.05));
    }
    let mut out = serde_json::Map::new();
    let mut baseline = 0.0;
    for hidden in [vec![24, 24], vec![64, 64], vec![128, 128]] {
        let label = format!("{}-{}", hidden[0], hidden[1]);
        let shape = NetShape::mlp(4, hidden.clone(), 2);
        let rate = updates_per_second(&shape, &dqn_config(hidden), &replay, &mut rng, 1000)?;
        if baseline == 0.0 {
            baseline = rate;
        }
        out.insert(
            format!("updates_per_second_mlp_{label}_batch_128"),
            json!(rate.round()),
        );
        out.insert(
            format!("ratio_vs_mlp_24-24_{label}"),
            json!((rate / baseline * 1000.0).round() / 1000.0),
        );
    }
    // The `tuned` preset's own update (its network, batch, Double DQN, soft target, clipping),
    // the figure behind `cartpole-tuned.toml`'s time per step.
    let tuned = bpa_experiment::parse_experiment(
        std::path::Path::new("(the tuned preset)"),
        "name = \"bench\"\npreset = \"tuned\"\n",
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    let tuned_rate = updates_per_second(
        &NetShape::of_config(&tuned),
        &tuned.dqn,
        &replay,
        &mut rng,
        1000,
    )?;
    let tuned_label = format!(
        "tuned_preset_{}_batch_{}",
        tuned
            .dqn
            .hidden
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join("-"),
        tuned.dqn.batch_size
    );
    out.insert(
        format!("updates_per_second_{tuned_label}"),
        json!(tuned_rate.round()),
    );
    out.insert(
        format!("ratio_vs_mlp_24-24_{tuned_label}"),
        json!((tuned_rate / baseline * 1000.0).round() / 1000.0),
    );
    // Stable-Baselines3's update on RL-Zoo's settings (cartpole-sb3-zoo.toml: 256-256, batch 64,
    // Adam, Huber, global-norm clipping), on the MLP's plain copy against burn's graph.
    let zoo = DqnConfig {
        loss: bpa_protocol::plan::Loss::Huber,
        learning_rate: 2.3e-3,
        learning_rate_end: 2.3e-3,
        grad_clip: bpa_protocol::dqn_config::GradClip::GlobalNorm,
        grad_clip_norm: 10.0,
        init: bpa_protocol::dqn_config::Init::TorchDefault,
        target_update_every_updates: 128,
        ..bpa_learner::dqn::plain_config(vec![256, 256], 64, 10_000)
    };
    let zoo_shape = NetShape::mlp(4, vec![256, 256], 2);
    let mut zoo_rates = Vec::new();
    for in_burn in [true, false] {
        let dqn = Dqn::new(&zoo_shape, &zoo, 1).map_err(anyhow::Error::msg)?;
        let dqn = if in_burn { dqn.in_burn_only() } else { dqn };
        zoo_rates.push(rate_of(dqn, &replay, &mut rng, 1000)?);
    }
    out.insert(
        "updates_per_second_sb3_zoo_256-256_batch_64_burn_graph".into(),
        json!(zoo_rates[0].round()),
    );
    out.insert(
        "updates_per_second_sb3_zoo_256-256_batch_64".into(),
        json!(zoo_rates[1].round()),
    );
    out.insert(
        "ratio_sb3_zoo_update_vs_burn_graph".into(),
        json!((zoo_rates[1] / zoo_rates[0] * 1000.0).round() / 1000.0),
    );
    // The paper preset's update (batch 32, Nadam) against the same with Adam, both measured here.
    let shape = NetShape::mlp(4, vec![24, 24], 2);
    let mut per_optimizer = Vec::new();
    for optimizer in [OptimizerKind::Adam, OptimizerKind::Nadam] {
        let config = DqnConfig {
            optimizer,
            ..bpa_learner::dqn::plain_config(vec![24, 24], 32, 10_000)
        };
        per_optimizer.push(updates_per_second(
            &shape, &config, &replay, &mut rng, 2000,
        )?);
    }
    out.insert(
        "updates_per_second_mlp_24-24_batch_32_adam".into(),
        json!(per_optimizer[0].round()),
    );
    out.insert(
        "updates_per_second_mlp_24-24_batch_32_nadam".into(),
        json!(per_optimizer[1].round()),
    );
    out.insert(
        "ratio_nadam_vs_adam".into(),
        json!((per_optimizer[1] / per_optimizer[0] * 1000.0).round() / 1000.0),
    );
    // The paper preset's training call (the legacy Nadam, Keras's fit of 128 in slices of 32)
    // against what it ran before issue 27 (Keras 2.15's Nadam, four independent draws of 32),
    // in gradient steps per second.
    let before = DqnConfig {
        optimizer: OptimizerKind::Nadam,
        updates_per_train: 4,
        ..bpa_learner::dqn::plain_config(vec![24, 24], 32, 10_000)
    };
    let keras_fit = DqnConfig {
        optimizer: OptimizerKind::NadamLegacy,
        update: bpa_protocol::plan::UpdateRule::KerasFit,
        fit_sample: bpa_protocol::plan::FitSample::Transitions(128),
        updates_per_train: 1,
        ..before.clone()
    };
    let before_rate = updates_per_second(&shape, &before, &replay, &mut rng, 2000)?;
    let fit_rate = updates_per_second(&shape, &keras_fit, &replay, &mut rng, 2000)?;
    out.insert(
        "steps_per_second_paper_keras_fit_nadam_legacy".into(),
        json!(fit_rate.round()),
    );
    out.insert(
        "steps_per_second_independent_minibatches_nadam".into(),
        json!(before_rate.round()),
    );
    out.insert(
        "ratio_keras_fit_vs_independent_minibatches".into(),
        json!((fit_rate / before_rate * 1000.0).round() / 1000.0),
    );
    let device = burn::prelude::Device::flex();
    let net = QNet::new(&shape, &device).map_err(anyhow::Error::msg)?;
    let state = [0.01f32, 0.02, 0.03, 0.04];
    let n = 20_000;
    let start = Instant::now();
    for _ in 0..n {
        let _ = std::hint::black_box(greedy_actions(&net, &state, 4, &device));
    }
    let through_burn = n as f64 / start.elapsed().as_secs_f64();
    // What actors run: the dense layers copied out of burn (bpa_qnet::dense).
    let policy = GreedyPolicy::new(net, 4).map_err(anyhow::Error::msg)?;
    let n = 200_000;
    let start = Instant::now();
    for _ in 0..n {
        let _ = std::hint::black_box(policy.greedy(std::hint::black_box(&state)));
    }
    let inference = n as f64 / start.elapsed().as_secs_f64();
    out.insert(
        "single_state_inferences_per_second_mlp_24-24".into(),
        json!(inference.round()),
    );
    out.insert(
        "single_state_inferences_per_second_mlp_24-24_through_burn".into(),
        json!(through_burn.round()),
    );
    out.insert(
        "ratio_inference_copy_vs_burn_mlp_24-24".into(),
        json!((inference / through_burn * 10.0).round() / 10.0),
    );
    out.insert(
        "ratio_inference_vs_update_mlp_24-24".into(),
        json!((inference / baseline * 10.0).round() / 10.0),
    );
    Ok(serde_json::Value::Object(out))
}

/// Random-action CartPole batches as an actor would send them.
fn synthetic_batches(count: usize, len: usize) -> Vec<Vec<u8>> {
    let mut env = CartPole::new(12.0, 500);
    let mut rng = Rng::new(5);
    env.reset(&mut rng);
    let mut obs = [0f32; 4];
    (0..count)
        .map(|_| {
            let (mut s, mut a, mut r, mut n, mut f) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for _ in 0..len {
                env.observe(&mut obs);
                s.extend_from_slice(&obs);
                let action = (rng.next_u64() & 1) as u8;
                let out = env.step(action as usize);
                env.observe(&mut obs);
                n.extend_from_slice(&obs);
                a.push(action);
                r.push(1.0f32);
                let end = out.terminated || out.truncated;
                f.push(
                    if out.terminated { FLAG_TERMINATED } else { 0 }
                        | if end { FLAG_EPISODE_END } else { 0 },
                );
                if end {
                    env.reset(&mut rng);
                }
            }
            let batch = TransitionBatch {
                run: 0,
                actor: 0,
                obs_dim: 4,
                states: f32_blob(&s),
                actions: a.into(),
                rewards: f32_blob(&r),
                next_states: f32_blob(&n),
                spans: u32_blob(&vec![1; r.len()]),
                flags: f.into(),
                episodes_done: 0,
                lease: 0,
            };
            encode(&batch).unwrap_or_default()
        })
        .collect()
}

const TRANSPORT_BATCH: usize = 4096;

fn bench_transport(args: &BenchArgs) -> Result<serde_json::Value> {
    // Baseline: decode and insert in one process, no zenoh, no environment stepping.
    let batches = synthetic_batches(64, TRANSPORT_BATCH);
    let mut config = dqn_config(vec![24, 24]);
    config.replay_capacity = 1_000_000;
    config.learning_starts = usize::MAX;
    config.train_every_steps = 0;
    config.target_update_every_updates = 1;
    let shape = NetShape::mlp(4, vec![24, 24], 2);
    let mut trainer = RunTrainer::new(&shape, &config, 0, false, 1).map_err(anyhow::Error::msg)?;
    let rounds = 8;
    let start = Instant::now();
    for _ in 0..rounds {
        for bytes in &batches {
            let batch: TransitionBatch = decode(bytes)?;
            trainer.consume(&batch).map_err(anyhow::Error::msg)?;
        }
    }
    let in_process =
        (rounds * batches.len() * TRANSPORT_BATCH) as f64 / start.elapsed().as_secs_f64();

    // The real thing: `bpa run` of a random-action experiment, 2 actor processes, async.
    let file = args.out.join("bench-transport.toml");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // Random CartPole episodes last ~22 steps: episodes ≈ transitions / 22 per actor.
    let episodes = (args.transitions / 22).max(1) * 2;
    std::fs::write(
        &file,
        format!(
            "name = \"bench-transport\"\npreset = \"tuned\"\nschedule = \"async\"\nepisodes = {episodes}\nseeds = [0, 1]\n\
             [dqn]\nreplay_capacity = 10000000\nlearning_starts = 10000000\n\
             [epsilon]\nschedule = \"linear\"\nstart = 1.0\nend = 1.0\nsteps = 1\n\
             [actors]\nprocesses = 2\nbatch_transitions = {TRANSPORT_BATCH}\n"
        ),
    )?;
    let options = bpa_launch::launcher::RunOptions {
        overwrite: true,
        ..bpa_launch::launcher::RunOptions::everything_here(&args.out)?
    };
    let plan = bpa_experiment::load_plan(&file)?;
    let (_, summary) = bpa_launch::launcher::run_experiment(plan, &options)?;
    let learner = summary
        .processes
        .iter()
        .find(|p| p.role == "learner")
        .context("no learner report")?;
    let rate = learner.transitions as f64 / learner.active_seconds.max(1e-9);
    Ok(json!({
        "transitions": learner.transitions,
        "seconds_first_to_last_batch": learner.active_seconds,
        "transitions_per_second_2_actors_zenoh": rate.round(),
        "transitions_per_second_in_process_decode_insert": in_process.round(),
        "ratio_zenoh_vs_in_process": (rate / in_process * 1000.0).round() / 1000.0,
    }))
}

/// Advice round trips over zenoh on loopback (one state, and 32 states per query), beside the
/// advisor's own work per query in-process.
fn bench_advice() -> Result<serde_json::Value> {
    use bpa_protocol::keys::{Channel, Role};
    use bpa_protocol::messages::{AdviceQuery, AdviceReply, Control};
    use zenoh::Wait;

    let text = "name = \"bench-advice\"\npreset = \"paper\"\nseeds = [0]\n[grid]\nagents = [\"persistent\"]\nadvisors = [\"realistic\"]\n[advice]\nclusters = 3\nfit_states = 5000\n";
    let config = bpa_experiment::parse_experiment(std::path::Path::new("bench-advice.toml"), text)?;
    let plan = bpa_protocol::plan::Plan::new(config).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut rng = Rng::new(4);
    let query = |n: usize, rng: &mut Rng| AdviceQuery {
        run: 0,
        actor: 0,
        envs: (0..n as u32).collect(),
        obs_dim: 4,
        states: f32_blob(
            &(0..n * 4)
                .map(|_| rng.uniform(-0.1, 0.1) as f32)
                .collect::<Vec<_>>(),
        ),
        steps: vec![0; n],
        episodes: vec![0; n],
        shown: None,
        lease: 0,
    };
    // Baseline: the advisor's work without zenoh.
    let (mut core, _) = bpa_advisor::process::build(&plan, None)?;
    let n_local = 20_000;
    let queries: Vec<AdviceQuery> = (0..100).map(|_| query(1, &mut rng)).collect();
    let start = Instant::now();
    for i in 0..n_local {
        std::hint::black_box(
            core.answer(&queries[i % queries.len()])
                .map_err(anyhow::Error::msg)?,
        );
    }
    let local_rate = n_local as f64 / start.elapsed().as_secs_f64();

    let (core, _) = bpa_advisor::process::build(&plan, None)?;
    let (server, client) = bpa_protocol::session::loopback_pair()?;
    let thread_plan = plan.clone();
    let handle = std::thread::spawn(move || {
        let r = bpa_advisor::process::run(
            &thread_plan,
            &server,
            core,
            bpa_protocol::shards::Shard::default(),
            false,
            None,
            &Default::default(),
        );
        let _ = server.close().wait();
        r
    });
    let keys = bpa_protocol::Keys::new("bench-advice")?;
    let deadline = Instant::now() + std::time::Duration::from_secs(20);
    loop {
        let tokens = client
            .liveliness()
            .get(keys.alive_shard(Role::Advisor, 0))
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if tokens.recv().is_ok() {
            break;
        }
        anyhow::ensure!(Instant::now() < deadline, "the advisor did not come up");
    }
    let key = keys.run_channel(&plan.runs[0].name, Channel::Advice);
    let measure = |states: usize, n: usize, rng: &mut Rng| -> Result<(Vec<f64>, f64)> {
        let mut rtts = Vec::with_capacity(n);
        let start = Instant::now();
        for _ in 0..n {
            let payload = encode(&query(states, rng))?;
            let t = Instant::now();
            let replies = client
                .get(&key)
                .payload(payload)
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut got = false;
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    got = decode::<AdviceReply>(&sample.payload().to_bytes()).is_ok();
                }
            }
            anyhow::ensure!(got, "no advice came back");
            rtts.push(t.elapsed().as_secs_f64() * 1e6);
        }
        let secs = start.elapsed().as_secs_f64();
        rtts.sort_by(f64::total_cmp);
        Ok((rtts, n as f64 / secs))
    };
    let _ = measure(1, 200, &mut rng)?; // warm-up
    let (single, single_rate) = measure(1, 5_000, &mut rng)?;
    let (batched, batched_rate) = measure(32, 2_000, &mut rng)?;
    client
        .put(
            keys.control(),
            encode(&Control::Stop {
                reason: "bench over".into(),
            })?,
        )
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _ = handle.join();
    let _ = client.close().wait();
    let pct = |v: &[f64], p: f64| v[((v.len() as f64 - 1.0) * p) as usize];
    Ok(json!({
        "rtt_us_p50_1_state": pct(&single, 0.5).round(),
        "rtt_us_p99_1_state": pct(&single, 0.99).round(),
        "queries_per_second_1_state": single_rate.round(),
        "rtt_us_p50_32_states": pct(&batched, 0.5).round(),
        "rtt_us_p99_32_states": pct(&batched, 0.99).round(),
        "advised_states_per_second_32_per_query": (batched_rate * 32.0).round(),
        "ratio_states_per_second_batched_vs_single": ((batched_rate * 32.0 / single_rate) * 10.0).round() / 10.0,
        "in_process_answers_per_second_1_state": local_rate.round(),
        "ratio_zenoh_vs_in_process_1_state": (single_rate / local_rate * 1e5).round() / 1e5,
    }))
}
