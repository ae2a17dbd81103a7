//! `bpa bench navigation`: the navigation domain's costs beside CartPole's, measured in the same
//! run: environment steps per second with and without rendering the 64×64 image; the paper's
//! CNN's inference on an episode's frames (as actors act, through the policy's frame cache, and
//! as a whole pass with its dense layers in burn); and its training step, on random images and on
//! the frames the grid stores, against the paper's CartPole MLP.

use std::time::Instant;

use anyhow::Result;
use serde_json::json;

use bpa_envs::cartpole::CartPole;
use bpa_envs::env::Environment;
use bpa_envs::navigation::{Layout, NavObservation, Navigation};
use bpa_learner::dqn::{Dqn, plain_config};
use bpa_learner::replay::{Obs, Replay};
use bpa_protocol::rng::Rng;
use bpa_qnet::{GreedyPolicy, NetShape, QNet, greedy_actions};

/// Steps per second of `env` under random actions (observing after every step), resets included.
fn steps_per_second(env: &mut dyn Environment, steps: u64) -> f64 {
    let mut rng = Rng::new(1);
    env.reset(&mut rng);
    let mut obs = vec![0f32; env.obs_dim()];
    let n = env.num_actions() as u64;
    let start = Instant::now();
    for _ in 0..steps {
        let out = env.step(rng.below(n) as usize);
        env.observe(&mut obs);
        if out.terminated || out.truncated {
            env.reset(&mut rng);
        }
    }
    std::hint::black_box(&obs);
    steps as f64 / start.elapsed().as_secs_f64()
}

/// Seconds per call of `f`, after a warm-up.
fn seconds_per(n: u32, mut f: impl FnMut()) -> f64 {
    for _ in 0..(n / 10).max(1) {
        f();
    }
    let start = Instant::now();
    for _ in 0..n {
        f();
    }
    start.elapsed().as_secs_f64() / f64::from(n)
}

/// What a benchmark's replay holds.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Observations {
    /// Uniform random values: no two observations share a pixel.
    Noise,
    /// The `flat` layout's frames under random actions, as the navigation grid stores them:
    /// one background, the robot in a different place in each.
    Frames,
}

/// A replay of 2 000 transitions of `shape`'s observations.
fn filled_replay(shape: &NetShape, image: bool, observations: Observations) -> Result<Replay> {
    const ROWS: usize = 2_000;
    let mut rng = Rng::new(3);
    let d = shape.obs_dim;
    let mut replay = Replay::with_frames(d, ROWS, image);
    let actions = shape.actions as u64;
    match observations {
        Observations::Noise => {
            for _ in 0..ROWS {
                let s: Vec<f32> = (0..d).map(|_| (rng.below(256) as f32) / 255.0).collect();
                let a = rng.below(actions) as u8;
                replay.push_obs(Obs::F32(&s), a, 0.0, Obs::F32(&s), false);
            }
        }
        Observations::Frames => {
            let layout = Layout::load("flat").map_err(anyhow::Error::msg)?;
            let mut env = Navigation::new(layout, NavObservation::Image, 300);
            env.reset(&mut rng);
            let (mut s, mut next) = (vec![0f32; d], vec![0f32; d]);
            env.observe(&mut s);
            for _ in 0..ROWS {
                let a = rng.below(actions) as u8;
                let out = env.step(a as usize);
                env.observe(&mut next);
                replay.push_obs(Obs::F32(&s), a, 0.0, Obs::F32(&next), out.terminated);
                if out.terminated || out.truncated {
                    env.reset(&mut rng);
                    env.observe(&mut next);
                }
                std::mem::swap(&mut s, &mut next);
            }
        }
    }
    Ok(replay)
}

/// `steps` consecutive frames of the `flat` layout under random actions.
fn episode_frames(obs_dim: usize, steps: usize) -> Result<Vec<Vec<f32>>> {
    let layout = Layout::load("flat").map_err(anyhow::Error::msg)?;
    let mut env = Navigation::new(layout, NavObservation::Image, 300);
    let mut rng = Rng::new(5);
    env.reset(&mut rng);
    let mut frames = Vec::with_capacity(steps);
    for _ in 0..steps {
        let mut frame = vec![0f32; obs_dim];
        env.observe(&mut frame);
        frames.push(frame);
        let out = env.step(rng.below(env.num_actions() as u64) as usize);
        if out.terminated || out.truncated {
            env.reset(&mut rng);
        }
    }
    Ok(frames)
}

/// Update time of a DQN of `shape` on a replay of `observations`, batch 32.
pub fn update_seconds(
    shape: &NetShape,
    image: bool,
    observations: Observations,
    n: u32,
) -> Result<f64> {
    let replay = filled_replay(shape, image, observations)?;
    let mut rng = Rng::new(4);
    let mut config = plain_config(shape.hidden.clone(), 32, 2_000);
    config.conv_layers = shape.conv.clone();
    let mut dqn = Dqn::new(shape, &config, 1).map_err(anyhow::Error::msg)?;
    let mut failed = None;
    let seconds = seconds_per(n, || {
        if let Err(e) = dqn.update(&replay, &mut rng) {
            failed = Some(e);
        }
    });
    match failed {
        Some(e) => Err(anyhow::anyhow!("a training step: {e}")),
        None => Ok(seconds),
    }
}

pub fn bench_navigation(steps: u64) -> Result<serde_json::Value> {
    let layout = Layout::load("rooms").map_err(anyhow::Error::msg)?;
    let cartpole = steps_per_second(&mut CartPole::new(12.0, 500), steps * 20);
    let mut sensors = Navigation::new(layout.clone(), NavObservation::Sensors, 200);
    let nav_sensors = steps_per_second(&mut sensors, steps);
    let mut image = Navigation::new(layout, NavObservation::Image, 200);
    let nav_image = steps_per_second(&mut image, steps / 4);

    let device = burn::prelude::Device::flex();
    let mlp_shape = NetShape::mlp(4, vec![24, 24], 2);
    let mlp = QNet::new(&mlp_shape, &device).map_err(anyhow::Error::msg)?;
    let cnn_shape = NetShape::paper_cnn();
    let cnn = QNet::new(&cnn_shape, &device).map_err(anyhow::Error::msg)?;
    let state = [0.01f32, 0.02, 0.03, 0.04];
    // an episode's frames in order, as an actor sees them: the policy's cache recomputes only
    // what changed since the last one
    let frames = episode_frames(cnn_shape.obs_dim, 300)?;
    let mut next_frame = frames.iter().cycle();
    // As actors act (`GreedyPolicy`: the dense layers copied out of burn) ...
    let mlp_policy = GreedyPolicy::new(mlp, 4).map_err(anyhow::Error::msg)?;
    let cnn_policy =
        GreedyPolicy::new(cnn.clone(), cnn_shape.obs_dim).map_err(anyhow::Error::msg)?;
    let mlp_infer = seconds_per(50_000, || {
        let _ = std::hint::black_box(mlp_policy.greedy(std::hint::black_box(&state)));
    });
    let cnn_infer = seconds_per(300, || {
        let frame = next_frame.next().expect("a cycle of frames");
        let _ = std::hint::black_box(cnn_policy.greedy(frame));
    });
    // ... and, as the baseline, a whole pass of each frame with the dense layers in burn.
    let cnn_infer_burn = seconds_per(300, || {
        let frame = next_frame.next().expect("a cycle of frames");
        let _ = std::hint::black_box(greedy_actions(&cnn, frame, cnn_shape.obs_dim, &device));
    });
    let mlp_update = update_seconds(&mlp_shape, false, Observations::Noise, 500)?;
    let cnn_update = update_seconds(&cnn_shape, true, Observations::Noise, 30)?;
    let cnn_update_frames = update_seconds(&cnn_shape, true, Observations::Frames, 30)?;
    // Four significant figures.
    let ratio = |a: f64, b: f64| {
        let r = a / b;
        let scale = 10f64.powi(3 - r.abs().log10().floor() as i32);
        (r * scale).round() / scale
    };
    Ok(json!({
        "cartpole_steps_per_second": cartpole.round(),
        "navigation_steps_per_second_sensors": nav_sensors.round(),
        "navigation_steps_per_second_image": nav_image.round(),
        "ratio_navigation_sensors_vs_cartpole": ratio(nav_sensors, cartpole),
        "ratio_navigation_image_vs_cartpole": ratio(nav_image, cartpole),
        "ratio_navigation_image_vs_sensors": ratio(nav_image, nav_sensors),
        "inference_ms_mlp_24-24": (mlp_infer * 1e9).round() / 1e6,
        "inference_ms_cnn_paper": (cnn_infer * 1e6).round() / 1e3,
        "inference_ms_cnn_paper_whole_pass_dense_in_burn": (cnn_infer_burn * 1e6).round() / 1e3,
        "ratio_cnn_inference_whole_pass_vs_policy": ratio(cnn_infer_burn, cnn_infer),
        "ratio_cnn_vs_mlp_inference_time": ratio(cnn_infer, mlp_infer),
        "train_step_ms_mlp_24-24_batch_32": (mlp_update * 1e6).round() / 1e3,
        "train_step_ms_cnn_paper_batch_32": (cnn_update * 1e6).round() / 1e3,
        "train_step_ms_cnn_paper_batch_32_frames": (cnn_update_frames * 1e6).round() / 1e3,
        "ratio_cnn_train_step_frames_vs_noise": ratio(cnn_update_frames, cnn_update),
        "ratio_cnn_vs_mlp_train_step_time": ratio(cnn_update, mlp_update),
    }))
}
