//! Taking an experiment up again after a process (or the launcher) died: which checkpoint each
//! run resumes from, and cutting its CSVs back to match (the record of restarts is
//! [`bpa_results::restarts`]).
//!
//! A run resumes at the newest episode boundary E for which
//! - the learner's checkpoint reads back whole (format, checksum),
//! - the advisor's checkpoint of E does too (advised runs not finished at E),
//! - `episodes.csv` holds at least the recorded episodes the checkpoint has;
//!
//! newer files that fail are named and passed over; no boundary at all means E = 0 (afresh).
//! `episodes.csv` is then cut back to the checkpoint's recorded episodes and `advice.csv` to the
//! steps of episodes before E, so nothing is doubled once those episodes are played again.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use bpa_learner::trainer::actors_in_checkpoint;
use bpa_protocol::checkpoint::{self, CheckpointKind, ResumePoints};
use bpa_protocol::plan::{AgentKind, Plan};

use bpa_results::episodes::run_dir;

/// Where `bpa run` / `bpa resume` write the resume points they hand to restarted processes.
pub fn resume_file(out: &Path) -> PathBuf {
    out.join("resume.json")
}

/// Each run's resume point, how many recorded rows it keeps, and what was refused on the way.
#[derive(Debug, Default)]
pub struct TakeUp {
    /// The episode (and lease) each run resumes at.
    pub points: ResumePoints,
    /// Per run (plan order): recorded episodes kept in `episodes.csv`.
    pub keep_rows: Vec<u64>,
    /// Per run: rows `episodes.csv` held before the cut.
    pub had_rows: Vec<u64>,
    /// Checkpoints passed over, with why (each names its file).
    pub refused: Vec<String>,
}

impl TakeUp {
    /// Recorded episodes that will be played again.
    pub fn replayed(&self) -> u64 {
        self.had_rows
            .iter()
            .zip(&self.keep_rows)
            .map(|(h, k)| h.saturating_sub(*k))
            .sum()
    }
}

fn csv_rows(path: &Path) -> u64 {
    std::fs::read_to_string(path)
        .map(|t| t.lines().skip(1).take_while(|l| !l.is_empty()).count() as u64)
        .unwrap_or(0)
}

/// Chooses every run's resume point from the results folder `out`.
pub fn choose(plan: &Plan, out: &Path) -> TakeUp {
    let mut take = TakeUp::default();
    for i in 0..plan.runs.len() {
        let (episode, recorded, rows) = choose_run(plan, out, i, &mut take.refused);
        if episode > 0 {
            take.points.runs.insert(plan.runs[i].name.clone(), episode);
        }
        take.keep_rows.push(recorded);
        take.had_rows.push(rows);
    }
    take
}

/// Run `i`'s resume point: (episode, recorded episodes it keeps, rows its CSV held); what was
/// passed over is added to `refused`.
pub fn choose_run(plan: &Plan, out: &Path, i: usize, refused: &mut Vec<String>) -> (u64, u64, u64) {
    let root = bpa_results::episodes::checkpoints_dir(out);
    let total = plan.run_episodes_in_all();
    let warmup = plan.config.warmup_episodes;
    let run = &plan.runs[i];
    let rows = csv_rows(&run_dir(out, &run.name).join("episodes.csv"));
    let dir = checkpoint::run_folder(&root, &run.name);
    let advised = run.agent != AgentKind::Baseline;
    for e in checkpoint::episodes_in(&dir, CheckpointKind::Learner)
        .into_iter()
        .rev()
    {
        let path = dir.join(checkpoint::file_name(CheckpointKind::Learner, e));
        let recorded = match checkpoint::read(&path, CheckpointKind::Learner)
            .map_err(|err| err.to_string())
            .and_then(|(_, payload)| {
                actors_in_checkpoint(&payload).map_err(|m| format!("{}: {m}", path.display()))
            }) {
            Ok(actors) => actors
                .iter()
                .map(|a| a.episodes.saturating_sub(warmup))
                .sum::<u64>(),
            Err(why) => {
                refused.push(why);
                continue;
            }
        };
        if recorded > rows {
            continue;
        }
        if advised && e < total {
            let path = dir.join(checkpoint::file_name(CheckpointKind::Advisor, e));
            if let Err(err) = checkpoint::read(&path, CheckpointKind::Advisor) {
                refused.push(err.to_string());
                continue;
            }
        }
        return (e, recorded, rows);
    }
    (0, 0, rows)
}

/// Deletes every checkpoint of a run older than its `[checkpoint] keep`-th newest boundary that
/// the learner and (advised runs) the advisor both hold, so that a boundary they share is always
/// left to roll back to however far one of them ran ahead of the other (say, the learner while
/// a dead advisor's actors went on without advice). Failures are logged, never fatal.
pub fn prune_shared(plan: &Plan, out: &Path) {
    let root = bpa_results::episodes::checkpoints_dir(out);
    let total = plan.run_episodes_in_all();
    for run in &plan.runs {
        let dir = checkpoint::run_folder(&root, &run.name);
        let learner = checkpoint::episodes_in(&dir, CheckpointKind::Learner);
        let advisor = checkpoint::episodes_in(&dir, CheckpointKind::Advisor);
        let advised = run.agent != AgentKind::Baseline;
        let shared: Vec<u64> = learner
            .iter()
            .copied()
            .filter(|e| !advised || *e >= total || advisor.contains(e))
            .collect();
        let keep = plan.config.checkpoint.keep.max(1);
        let Some(&oldest_kept) = shared.iter().rev().nth(keep - 1) else {
            continue;
        };
        for (kind, episodes) in [
            (CheckpointKind::Learner, &learner),
            (CheckpointKind::Advisor, &advisor),
        ] {
            for &e in episodes.iter().filter(|&&e| e < oldest_kept) {
                let path = dir.join(checkpoint::file_name(kind, e));
                if let Err(err) = std::fs::remove_file(&path) {
                    tracing::warn!("pruning {}: {err}", path.display());
                }
            }
        }
    }
}

/// Keeps the header and the first `keep` rows of a CSV file (rows failing `keep_row` after
/// them are dropped too), rewriting it atomically.
fn cut_csv(path: &Path, keep: impl Fn(usize, &str) -> bool) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let mut out = String::with_capacity(text.len());
    for (i, line) in text.split_inclusive('\n').enumerate() {
        // Only whole lines: a row half-written when the process died goes.
        if !line.ends_with('\n') {
            break;
        }
        if i == 0 || keep(i - 1, line.trim_end()) {
            out.push_str(line);
        }
    }
    let tmp = path.with_extension("csv.tmp");
    let mut f =
        std::fs::File::create(&tmp).with_context(|| format!("writing {}", tmp.display()))?;
    f.write_all(out.as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))
}

/// Cuts every run's CSVs back to its resume point and writes `resume.json` (with `leases`,
/// the pool's lease of each run from now on).
pub fn roll_back(
    plan: &Plan,
    out: &Path,
    take: &TakeUp,
    leases: std::collections::BTreeMap<String, u32>,
) -> Result<PathBuf> {
    for (i, run) in plan.runs.iter().enumerate() {
        cut_run(
            plan,
            out,
            i,
            take.points.episode_of(&run.name),
            take.keep_rows[i],
        )?;
    }
    let path = resume_file(out);
    let mut points = take.points.clone();
    points.leases = leases;
    points.write(&path).map_err(anyhow::Error::msg)?;
    Ok(path)
}

/// Cuts run `i`'s `episodes.csv` to `keep` recorded rows and a human run's `advice.csv` to the
/// steps of episodes before `episode`.
pub fn cut_run(plan: &Plan, out: &Path, i: usize, episode: u64, keep: u64) -> Result<()> {
    let run = &plan.runs[i];
    let dir = run_dir(out, &run.name);
    let keep = keep as usize;
    cut_csv(&dir.join("episodes.csv"), |row, _| row < keep)?;
    // PPR reuses of the episodes kept (the first column is the episode's row).
    let reuses = dir.join(bpa_results::episodes::REUSES);
    if reuses.exists() {
        cut_csv(&reuses, |_, line| {
            line.split(',')
                .next()
                .and_then(|e| e.parse::<usize>().ok())
                .is_some_and(|e| e < keep)
        })?;
    }
    if run.is_human() {
        cut_csv(&dir.join("advice.csv"), |_, line| {
            line.split(',')
                .next()
                .and_then(|e| e.parse::<u64>().ok())
                .is_some_and(|e| e < episode)
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_csv_is_cut_to_whole_rows_before_the_resume_point() {
        let dir = std::env::temp_dir().join(format!("bpa-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("episodes.csv");
        std::fs::write(&path, "h\n0,1\n1,2\n2,3\n3,4").unwrap();
        cut_csv(&path, |row, _| row < 5).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "h\n0,1\n1,2\n2,3\n"
        );
        cut_csv(&path, |row, _| row < 2).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "h\n0,1\n1,2\n");
        assert_eq!(csv_rows(&path), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
