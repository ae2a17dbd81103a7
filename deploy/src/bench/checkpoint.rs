//! `bpa bench checkpoint`: what a run checkpoint costs. For the paper's CartPole learner (24-24
//! MLP, a full replay of 50 000 transitions) and the navigation learner (the paper's CNN, a full
//! replay of 10 000 64×64 images): its size, the time to encode it on the learner's thread and
//! to write it (fsync, rename) on the writer thread, each also as a number of the same network's
//! DQN updates (batch 32) measured in the same run, and the share of a 25-episode interval of
//! training (the default `[checkpoint] every_episodes`, at one update per step) that encoding
//! takes. The grid's wall time with and without checkpoints: `benches/checkpoint_overhead.sh`.

use std::time::Instant;

use anyhow::Result;
use serde_json::json;

use bpa_learner::dqn::plain_config;
use bpa_learner::trainer::RunTrainer;
use bpa_protocol::checkpoint::{self, CheckpointKind};
use bpa_protocol::messages::{FLAG_EPISODE_END, TransitionBatch, f32_blob};
use bpa_protocol::plan::DqnConfig;
use bpa_protocol::rng::Rng;
use bpa_qnet::NetShape;

use super::navigation::{Observations, update_seconds};

/// A trainer whose replay is full of `capacity` transitions in episodes of `episode_len` steps
/// (observations random; nothing trains).
fn full_trainer(
    shape: &NetShape,
    config: &DqnConfig,
    image: bool,
    episode_len: usize,
) -> Result<RunTrainer> {
    let mut t = RunTrainer::new(shape, config, 0, image, 1).map_err(anyhow::Error::msg)?;
    let mut rng = Rng::new(5);
    let d = shape.obs_dim;
    let mut pushed = 0;
    while pushed < config.replay_capacity {
        let n = episode_len.min(config.replay_capacity - pushed);
        let mut flags = vec![0u8; n];
        flags[n - 1] = FLAG_EPISODE_END;
        let (states, next_states) = if image {
            let frames: Vec<u8> = (0..(n + 1) * d).map(|_| rng.below(256) as u8).collect();
            (frames[..n * d].to_vec(), frames[d..].to_vec())
        } else {
            let v: Vec<f32> = (0..(n + 1) * d)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            (f32_blob(&v[..n * d]).to_vec(), f32_blob(&v[d..]).to_vec())
        };
        t.consume(&TransitionBatch {
            run: 0,
            actor: 0,
            obs_dim: d as u32,
            states: states.into(),
            actions: vec![0u8; n].into(),
            rewards: f32_blob(&vec![1.0; n]),
            next_states: next_states.into(),
            flags: flags.into(),
            spans: bpa_protocol::messages::u32_blob(&vec![1; n]),
            episodes_done: 0,
            lease: 0,
        })
        .map_err(anyhow::Error::msg)?;
        pushed += n;
    }
    Ok(t)
}

/// Size, encode and write times of one checkpoint (median of `reps`), against updates.
fn measure(
    label: &str,
    shape: &NetShape,
    config: &DqnConfig,
    image: bool,
    episode_len: usize,
    reps: usize,
    out: &mut serde_json::Map<String, serde_json::Value>,
) -> Result<()> {
    let trainer = full_trainer(shape, config, image, episode_len)?;
    let dir = std::env::temp_dir().join(format!("bpa-bench-ckpt-{}", std::process::id()));
    let mut encode = Vec::new();
    let mut write = Vec::new();
    let mut bytes = 0;
    for i in 0..reps {
        let start = Instant::now();
        let payload = trainer.checkpoint().map_err(anyhow::Error::msg)?;
        encode.push(start.elapsed().as_secs_f64());
        let path = dir.join(checkpoint::file_name(CheckpointKind::Learner, i as u64));
        let start = Instant::now();
        bytes = checkpoint::write(&path, CheckpointKind::Learner, i as u64, &payload)?;
        write.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        let (_, back) = checkpoint::read(&path, CheckpointKind::Learner)?;
        RunTrainer::restore(shape, config, image, &back).map_err(anyhow::Error::msg)?;
        if i == 0 {
            out.insert(
                format!("{label}_read_and_restore_ms"),
                json!(round(start.elapsed().as_secs_f64() * 1e3)),
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (encode, write) = (median(&mut encode), median(&mut write));
    let update = update_seconds(shape, image, Observations::Noise, 50)?;
    out.insert(format!("{label}_bytes"), json!(bytes));
    out.insert(format!("{label}_encode_ms"), json!(round(encode * 1e3)));
    out.insert(format!("{label}_write_fsync_ms"), json!(round(write * 1e3)));
    out.insert(format!("{label}_update_ms"), json!(round(update * 1e3)));
    out.insert(
        format!("{label}_encode_in_updates"),
        json!(round(encode / update)),
    );
    out.insert(
        format!("{label}_write_in_updates"),
        json!(round(write / update)),
    );
    // 25 episodes of `episode_len` steps, one update per step: the interval's training.
    let interval = 25.0 * episode_len as f64 * update;
    out.insert(
        format!("{label}_encode_share_of_25_episodes"),
        json!((encode / interval * 1e4).round() / 1e4),
    );
    Ok(())
}

fn round(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

pub fn bench_checkpoint() -> Result<serde_json::Value> {
    let mut out = serde_json::Map::new();
    let mlp = NetShape::mlp(4, vec![24, 24], 2);
    let config = DqnConfig {
        learning_starts: usize::MAX,
        ..plain_config(vec![24, 24], 32, 50_000)
    };
    // CartPole: the paper's replay, episodes of 100 steps.
    measure("cartpole", &mlp, &config, false, 100, 5, &mut out)?;
    let cnn = NetShape::paper_cnn();
    let mut config = DqnConfig {
        learning_starts: usize::MAX,
        ..plain_config(cnn.hidden.clone(), 32, 10_000)
    };
    config.conv_layers = cnn.conv.clone();
    // Navigation: the paper grid's replay of 10 000 images, episodes of 100 steps.
    measure("navigation", &cnn, &config, true, 100, 3, &mut out)?;
    Ok(serde_json::Value::Object(out))
}
