//! Chaos: SIGKILL to random children of `bpa run` at random times, from a seeded schedule, and
//! the experiment must still finish exactly as a run that was never interrupted (`wall_ms`
//! aside), with every kill in `restarts.json`. Each schedule kills at least 10 times over the
//! three roles: once in the first second, once just as a checkpoint file appears, the rest at
//! random gaps, each kill after the launcher has recorded the one before. A schedule on a grid
//! with two learner and two advisor shards kills one shard at a time (each restarted alone). A
//! failure prints the schedule's seed: `BPA_CHAOS_SEED=<seed> cargo test --release --test chaos`
//! replays it.

use bpa_tests as common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// Roles a schedule kills, each at least this often (10 kills in all).
const KILLS: [(&str, usize); 3] = [("advisor", 3), ("learner", 3), ("actor", 4)];
/// The seeds of the CartPole schedules, of the navigation one, and of the sharded one.
const CARTPOLE_SEEDS: [u64; 3] = [11, 23, 37];
const NAVIGATION_SEED: u64 = 5;
const SHARDED_SEED: u64 = 41;
/// The sharded schedule's experiment: two shards of the learner and of the advisor, so that a
/// kill of either role takes one shard of it (restarted alone).
const SHARDS: [&str; 4] = ["--learner-shards", "2", "--advisor-shards", "2"];

fn cartpole_body() -> String {
    "preset = \"paper\"\nepisodes = 500\nwarmup_episodes = 2\nseeds = [0, 1]\n\
     [grid]\nagents = [\"baseline\", \"persistent\"]\nadvisors = [\"realistic\"]\n\
     [advice]\ndeadline_ms = 5000\nfit_states = 5000\n\
     [actors]\nprocesses = 2\n\
     [checkpoint]\nevery_episodes = 10\n\
     [supervise]\nmax_restarts = 40\nbackoff_ms = 10\n"
        .to_string()
}

fn navigation_body() -> String {
    let smoke = std::fs::read_to_string(experiment("navigation-smoke.toml")).unwrap();
    let body: String = smoke
        .lines()
        .filter(|l| !l.starts_with("name ="))
        .map(|l| match l {
            l if l.starts_with("episodes =") => "episodes = 80\n".to_string(),
            l if l.starts_with("fit_states =") => format!("{l}\ndeadline_ms = 5000\n"),
            l => format!("{l}\n"),
        })
        .collect();
    format!(
        "{body}\n[actors]\nprocesses = 2\n[checkpoint]\nevery_episodes = 4\n\
         [supervise]\nmax_restarts = 40\nbackoff_ms = 10\n"
    )
}

/// A small generator of our own (splitmix64), so a schedule is the same on every machine.
struct Schedule(u64);

impl Schedule {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// The roles to kill, in a shuffled order.
    fn roles(&mut self) -> Vec<&'static str> {
        let mut roles: Vec<&str> = KILLS
            .iter()
            .flat_map(|&(r, n)| std::iter::repeat_n(r, n))
            .collect();
        for i in (1..roles.len()).rev() {
            roles.swap(i, (self.next() % (i as u64 + 1)) as usize);
        }
        roles
    }
}

fn restarts(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("restarts.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<serde_json::Value>>(&t).ok())
        .unwrap_or_default()
}

/// Every file under `dir`, recursively.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_dir() {
            out.extend(files_under(&path));
        } else {
            out.push(path);
        }
    }
    out
}

fn finished(child: &mut Child) -> bool {
    child.try_wait().ok().flatten().is_some()
}

/// What one schedule did.
struct Kills {
    roles: Vec<String>,
    /// Kills that found a checkpoint being written (its temporary file there).
    mid_write: usize,
}

/// Plays the schedule `seed` against the experiment in `dir` started as `child`.
fn play(seed: u64, dir: &Path, child: &mut Child) -> Kills {
    let mut schedule = Schedule(seed);
    let roles = schedule.roles();
    let started = Instant::now();
    let mut kills = Kills {
        roles: Vec::new(),
        mid_write: 0,
    };
    for (k, role) in roles.iter().enumerate() {
        // Each kill after the launcher recorded the one before.
        let recorded = kills.roles.len();
        let until = Instant::now() + Duration::from_secs(30);
        while restarts(dir).len() < recorded && !finished(child) {
            assert!(
                Instant::now() < until,
                "seed {seed}: kill {recorded} never reached restarts.json"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        match k {
            // The first second: processes still starting, nothing saved yet.
            0 => std::thread::sleep(Duration::from_secs_f64(schedule.uniform(0.2, 0.9))),
            // The moment a checkpoint file appears (or its temporary file).
            3 => {
                let root = dir.join("checkpoints");
                let before = files_under(&root).len();
                let until = Instant::now() + Duration::from_secs(20);
                while files_under(&root).len() == before && Instant::now() < until {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            _ => std::thread::sleep(Duration::from_secs_f64(schedule.uniform(0.2, 1.0))),
        }
        // The process to kill: the first of the role that is up (a restart may be under way).
        let until = Instant::now() + Duration::from_secs(30);
        let target = loop {
            if finished(child) {
                break None;
            }
            let mut up = processes_of(dir, role);
            if !up.is_empty() {
                let pick = (schedule.next() % up.len() as u64) as usize;
                break Some(up.swap_remove(pick));
            }
            assert!(Instant::now() < until, "seed {seed}: no {role} came up");
            std::thread::sleep(Duration::from_millis(10));
        };
        let Some((pid, id)) = target else {
            break;
        };
        let writing = files_under(&dir.join("checkpoints"))
            .iter()
            .any(|p| p.to_string_lossy().ends_with(".tmp"));
        // SAFETY: kill(2) on a child of the experiment this test started; no memory touched.
        if unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) } == 0 {
            kills.mid_write += usize::from(writing);
            kills.roles.push(id);
            eprintln!(
                "seed {seed}: kill {} at {:.2} s: {role} {pid}{}",
                kills.roles.len(),
                started.elapsed().as_secs_f64(),
                if writing {
                    " (a checkpoint was being written)"
                } else {
                    ""
                }
            );
        }
    }
    kills
}

/// One experiment at a time: the comparison needs every advice query answered in time.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs `body` once cleanly and once under each schedule (with `flags` to `bpa run`); every
/// run's episodes must equal the clean run's, and `restarts.json` must name every kill.
fn chaos(name: &str, body: &str, seeds: &[u64], flags: &[&str]) {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let out = scratch(&format!("chaos-{name}"));
    let clean_file = write_experiment(&out, &format!("{name}-clean"), body);
    run_ok(&clean_file, &out, &["--no-progress"]);
    let clean_dir = out.join(format!("{name}-clean"));
    let runs: Vec<String> = summary(&clean_dir)["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["run"].as_str().unwrap().to_string())
        .collect();
    let seeds: Vec<u64> = match std::env::var("BPA_CHAOS_SEED") {
        Ok(s) => vec![s.parse().expect("BPA_CHAOS_SEED: a number")],
        Err(_) => seeds.to_vec(),
    };
    for seed in seeds {
        eprintln!("chaos {name}: schedule seed {seed}");
        let exp = format!("{name}-chaos-{seed}");
        let file = write_experiment(&out, &exp, body);
        let dir = out.join(&exp);
        let mut child = bpa()
            .arg("run")
            .arg(&file)
            .arg("--out")
            .arg(&out)
            .arg("--no-progress")
            .args(flags)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let started = Instant::now();
        let until = Instant::now() + Duration::from_secs(20);
        while !dir.join("plan.json").exists() {
            assert!(Instant::now() < until, "seed {seed}: no plan.json");
            std::thread::sleep(Duration::from_millis(5));
        }
        let kills = play(seed, &dir, &mut child);
        let output = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&output.stderr);
        assert!(
            output.status.success(),
            "seed {seed}: bpa run failed ({}) after {} kills:\n{err}",
            output.status,
            kills.roles.len()
        );
        assert!(
            kills.roles.len() >= 10,
            "seed {seed}: only {} kills landed before the experiment ended",
            kills.roles.len()
        );
        for run in &runs {
            assert_eq!(
                episodes_without_wall(&dir, run),
                episodes_without_wall(&clean_dir, run),
                "seed {seed}: {run} differs from the clean run"
            );
        }
        let restarts = restarts(&dir);
        for id in &kills.roles {
            let named = |r: &&serde_json::Value| r["process"].as_str() == Some(id.as_str());
            assert!(
                restarts.iter().any(|r| named(&r)),
                "seed {seed}: the kill of {id} is not in restarts.json: {restarts:?}"
            );
        }
        let per_role = |role: &str| kills.roles.iter().filter(|r| r.starts_with(role)).count();
        eprintln!(
            "chaos {name}: seed {seed}: {} kills (advisor {}, learner {}, actor {}; {} during a \
             checkpoint write), {} restarts recorded, {:.1} s",
            kills.roles.len(),
            per_role("advisor"),
            per_role("learner"),
            per_role("actor"),
            kills.mid_write,
            restarts.len(),
            started.elapsed().as_secs_f64()
        );
    }
}

#[test]
fn cartpole_grids_killed_at_random_finish_as_clean_runs() {
    chaos("cartpole", &cartpole_body(), &CARTPOLE_SEEDS, &[]);
}

#[test]
fn a_sharded_cartpole_grid_killed_at_random_finishes_as_a_clean_run() {
    chaos("sharded", &cartpole_body(), &[SHARDED_SEED], &SHARDS);
}

#[test]
fn a_navigation_grid_killed_at_random_finishes_as_a_clean_run() {
    chaos("navigation", &navigation_body(), &[NAVIGATION_SEED], &[]);
}
