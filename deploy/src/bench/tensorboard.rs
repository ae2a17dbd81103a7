//! `bpa bench tensorboard`: what a run's TensorBoard events cost the launcher. The CartPole
//! paper grid's 35 runs × 500 episodes, each episode recorded the way the launcher records it:
//! its `episodes.csv` row (the baseline), then the same episode's scalars in its event file,
//! timed apart in one run, with their ratio and the share of the grid's wall time they take.

use std::time::{Duration, Instant};

use anyhow::Result;
use serde_json::json;

use bpa_protocol::messages::EpisodeStats;
use bpa_results::episodes::EpisodeLog;
use bpa_results::tensorboard::RunEvents;

/// The grid's runs and episodes (`cartpole-paper.toml`).
const RUNS: usize = 35;
const EPISODES: u64 = 500;

pub fn bench_tensorboard(grid_wall_seconds: f64) -> Result<serde_json::Value> {
    let dir = std::env::temp_dir().join(format!("bpa-bench-tensorboard-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let names: Vec<String> = (0..RUNS).map(|i| format!("run-{i}")).collect();
    let mut logs = names
        .iter()
        .map(|n| EpisodeLog::open(&dir, n, &[]))
        .collect::<Result<Vec<_>>>()?;
    let mut events = names
        .iter()
        .map(|n| RunEvents::open(&dir, n, 0, false))
        .collect::<Result<Vec<_>>>()?;
    let (mut csv, mut tb) = (Duration::ZERO, Duration::ZERO);
    for e in 0..EPISODES {
        for r in 0..RUNS {
            let s = EpisodeStats {
                run: r as u32,
                episode: e,
                recorded: true,
                reward: 10.0 + (e % 190) as f64,
                steps: 10 + (e % 190) as u32,
                decisions: 10 + (e % 190) as u32,
                interactions: (e % 7) as u32,
                reuses: (e % 5) as u32,
                succeeded: false,
                collisions: 0,
                epsilon: 1.0 / (1.0 + e as f64),
                actor: 0,
                wall_ms: 0,
                lease: 0,
                reused_views: Default::default(),
                reused_actions: Default::default(),
            };
            let t = Instant::now();
            logs[r].append(&s)?;
            csv += t.elapsed();
            let t = Instant::now();
            events[r].episode(e, &s, s.reward)?;
            tb += t.elapsed();
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let n = (RUNS as u64 * EPISODES) as f64;
    Ok(json!({
        "episodes": n,
        "csv_row_us": csv.as_secs_f64() * 1e6 / n,
        "tensorboard_event_us": tb.as_secs_f64() * 1e6 / n,
        "ratio_tensorboard_vs_csv": tb.as_secs_f64() / csv.as_secs_f64().max(1e-12),
        "tensorboard_seconds_for_the_grid": tb.as_secs_f64(),
        "grid_seconds": grid_wall_seconds,
        "share_of_the_grid": tb.as_secs_f64() / grid_wall_seconds,
    }))
}
