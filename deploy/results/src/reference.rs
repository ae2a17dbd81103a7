//! The authors' own CartPole logs (`deploy/results/assets/authors-cartpole-logs`, embedded in the
//! binary): per configuration the interaction share, the mean reward over the 500 episodes, the
//! final average-100 and the first episode whose average-100 reaches 195, for the report to set
//! beside ours.

use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use bpa_advisor::profile::NAMED;
use bpa_protocol::plan::NO_ADVISOR;

use crate::episodes::{first_solved, mean_std, running_average};
use crate::seed_stats;

/// CartPole-v0's solved threshold, which the authors' table uses.
pub const AUTHORS_SOLVED_AT: f64 = 195.0;

macro_rules! log {
    ($name:literal) => {
        (
            $name,
            include_str!(concat!("../assets/authors-cartpole-logs/", $name)),
        )
    };
}

/// `(file name, contents)` of every log, compiled into the binary so that the report has them
/// wherever `bpa` was built or installed.
const EMBEDDED: &[(&str, &str)] = &[
    log!("rewardsIRL0_0.23658_0.47435_False.csv"),
    log!("rewardsIRL0_0.23658_0.47435_True.csv"),
    log!("rewardsIRL0_0.47316_0.9487_False.csv"),
    log!("rewardsIRL0_0.47316_0.9487_True.csv"),
    log!("rewardsIRL0_1_1_False.csv"),
    log!("rewardsIRL0_1_1_True.csv"),
    log!("rewardsIRL1_0.23658_0.47435_False.csv"),
    log!("rewardsIRL1_0.23658_0.47435_True.csv"),
    log!("rewardsIRL1_0.47316_0.9487_False.csv"),
    log!("rewardsIRL1_0.47316_0.9487_True.csv"),
    log!("rewardsIRL1_1_1_False.csv"),
    log!("rewardsIRL1_1_1_True.csv"),
    log!("rewardsIRL2_0.23658_0.47435_False.csv"),
    log!("rewardsIRL2_0.23658_0.47435_True.csv"),
    log!("rewardsIRL2_0.47316_0.9487_False.csv"),
    log!("rewardsIRL2_0.47316_0.9487_True.csv"),
    log!("rewardsIRL2_1_1_False.csv"),
    log!("rewardsIRL2_1_1_True.csv"),
    log!("rewardsIRL3_0.23658_0.47435_False.csv"),
    log!("rewardsIRL3_0.23658_0.47435_True.csv"),
    log!("rewardsIRL3_0.47316_0.9487_False.csv"),
    log!("rewardsIRL3_0.47316_0.9487_True.csv"),
    log!("rewardsIRL3_1_1_False.csv"),
    log!("rewardsIRL3_1_1_True.csv"),
    log!("rewardsIRL4_0.23658_0.47435_False.csv"),
    log!("rewardsIRL4_0.23658_0.47435_True.csv"),
    log!("rewardsIRL4_0.47316_0.9487_False.csv"),
    log!("rewardsIRL4_0.47316_0.9487_True.csv"),
    log!("rewardsIRL4_1_1_False.csv"),
    log!("rewardsIRL4_1_1_True.csv"),
    log!("rewardsRL0.csv"),
    log!("rewardsRL1.csv"),
];

/// Environment variable naming a folder of logs in the same format to use instead.
pub const REFERENCE_DIR_VAR: &str = "BPA_REFERENCE_DIR";

/// One configuration of the authors' logs, summarised like ours.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReferenceConfiguration {
    /// The agent kind.
    pub agent: String,
    /// The advisor profile.
    pub advisor: String,
    /// Logs found.
    pub runs: usize,
    /// Interactions over steps.
    pub interaction_share: f64,
    /// Mean reward per episode.
    pub mean_reward: f64,
    /// Mean final average-100.
    pub final_average_100: f64,
    /// Each log's first episode with the average-100 at the threshold.
    pub first_solved_episode: Vec<Option<usize>>,
    /// Episodes per log (the longest).
    pub episodes: usize,
    /// Runs that are not another log of an earlier one (`seed_stats::distinct_runs`).
    pub distinct_runs: usize,
    /// The most episodes in which two of its logs agree.
    pub most_equal_episodes: usize,
    /// Runs whose final average-100 lies more than `seed_stats::COLLAPSE_DROP` below their best.
    pub collapsed_runs: usize,
    /// Runs whose mean reward is under `seed_stats::NEVER_LEARNT_BELOW`.
    pub never_learnt_runs: usize,
}

/// The authors' table: from the folder `BPA_REFERENCE_DIR` names, else from the embedded logs.
pub fn authors_table() -> Result<Vec<ReferenceConfiguration>> {
    match std::env::var_os(REFERENCE_DIR_VAR) {
        Some(dir) => load_dir(Path::new(&dir)),
        None => summarise(
            EMBEDDED
                .iter()
                .map(|(name, text)| (name.to_string(), text.to_string())),
        ),
    }
}

/// `(agent, advisor)` of a log file name, e.g. `rewardsIRL3_0.47316_0.9487_True.csv`.
fn configuration_of(name: &str) -> Option<(String, String)> {
    let stem = name.strip_suffix(".csv")?;
    if stem.starts_with("rewardsRL") {
        return Some(("baseline".into(), NO_ADVISOR.into()));
    }
    let rest = stem.strip_prefix("rewardsIRL")?;
    let parts: Vec<&str> = rest.split('_').collect();
    let [_, frequency, _, ppr] = parts.as_slice() else {
        return None;
    };
    let frequency: f64 = frequency.parse().ok()?;
    let advisor = NAMED
        .iter()
        .find(|(_, p)| (p.frequency - frequency).abs() < 1e-6)?
        .0;
    let agent = if *ppr == "True" {
        "persistent"
    } else {
        "non-persistent"
    };
    Some((agent.into(), advisor.into()))
}

/// Parses one log: `(rewards, feedback)` per episode.
fn parse_log(name: &str, text: &str) -> Result<(Vec<f64>, Vec<f64>)> {
    let (mut rewards, mut feedback) = (Vec::new(), Vec::new());
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| -> Result<f64> {
            f.get(i)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{name}:{}: not a number in column {i}", n + 1))
        };
        rewards.push(num(1)?);
        feedback.push(num(2)?);
    }
    Ok((rewards, feedback))
}

/// Reads every `.csv` log of a folder.
fn load_dir(dir: &Path) -> Result<Vec<ReferenceConfiguration>> {
    let mut logs = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        if name.ends_with(".csv") {
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            logs.push((name, text));
        }
    }
    summarise(logs.into_iter())
}

/// Summarises every configuration among `(file name, contents)` logs, in the paper's order.
fn summarise(logs: impl Iterator<Item = (String, String)>) -> Result<Vec<ReferenceConfiguration>> {
    let mut logs: Vec<(String, String)> = logs.collect();
    logs.sort();
    let mut order = vec![("baseline".to_string(), NO_ADVISOR.to_string())];
    for (advisor, _) in NAMED {
        for agent in ["non-persistent", "persistent"] {
            order.push((agent.to_string(), advisor.to_string()));
        }
    }
    let mut out = Vec::new();
    for (agent, advisor) in order {
        let files: Vec<&(String, String)> = logs
            .iter()
            .filter(|(n, _)| configuration_of(n) == Some((agent.clone(), advisor.clone())))
            .collect();
        if files.is_empty() {
            continue;
        }
        let (mut means, mut finals, mut firsts, mut steps, mut advised) =
            (Vec::new(), Vec::new(), Vec::new(), 0.0, 0.0);
        let (mut logs, mut collapsed_runs) = (Vec::new(), 0);
        for (name, text) in files {
            let (rewards, feedback) = parse_log(name, text)?;
            let avg = running_average(&rewards);
            collapsed_runs += usize::from(seed_stats::collapsed(&avg));
            finals.push(avg.last().copied().unwrap_or(f64::NAN));
            firsts.push(first_solved(&avg, AUTHORS_SOLVED_AT));
            steps += rewards.iter().sum::<f64>();
            advised += feedback.iter().sum::<f64>();
            means.push(mean_std(&rewards).0);
            logs.push(rewards);
        }
        let (distinct_runs, most_equal_episodes) = seed_stats::distinct_runs(&logs);
        out.push(ReferenceConfiguration {
            agent,
            advisor,
            runs: means.len(),
            interaction_share: if steps > 0.0 { advised / steps } else { 0.0 },
            mean_reward: mean_std(&means).0,
            final_average_100: mean_std(&finals).0,
            first_solved_episode: firsts,
            episodes: logs.iter().map(Vec::len).max().unwrap_or(0),
            distinct_runs,
            most_equal_episodes,
            collapsed_runs,
            never_learnt_runs: means
                .iter()
                .filter(|&&m| seed_stats::never_learnt(m))
                .count(),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_authors_logs_reproduce_their_readme_table() {
        // The embedded logs, whatever BPA_REFERENCE_DIR says.
        let table = summarise(
            EMBEDDED
                .iter()
                .map(|(name, text)| (name.to_string(), text.to_string())),
        )
        .unwrap();
        assert_eq!(EMBEDDED.len(), 32);
        assert_eq!(table.len(), 7);
        let find = |agent: &str, advisor: &str| {
            table
                .iter()
                .find(|c| c.agent == agent && c.advisor == advisor)
                .unwrap()
        };
        let b = find("baseline", NO_ADVISOR);
        assert_eq!((b.runs, b.interaction_share), (2, 0.0));
        assert!(
            (b.mean_reward - 159.3).abs() < 0.05 && (b.final_average_100 - 194.1).abs() < 0.05,
            "{b:?}"
        );
        assert_eq!(b.first_solved_episode, vec![None, None]);
        // rewardsRL0.csv and rewardsRL1.csv: one run, logged twice.
        assert_eq!((b.distinct_runs, b.most_equal_episodes), (1, 489), "{b:?}");
        assert!(
            table
                .iter()
                .all(|c| c.collapsed_runs == 0 && c.never_learnt_runs == 0)
        );
        assert_eq!(
            table.iter().map(|c| c.distinct_runs).sum::<usize>(),
            31,
            "only the baseline's logs repeat"
        );
        let o = find("persistent", "optimistic");
        assert!((o.interaction_share - 1.0).abs() < 1e-9);
        assert_eq!(o.first_solved_episode, vec![Some(99); 5]);
        let r = find("persistent", "realistic");
        assert!((100.0 * r.interaction_share - 47.10).abs() < 0.005, "{r:?}");
        assert!((r.mean_reward - 177.6).abs() < 0.05);
        let mut first = r.first_solved_episode.clone();
        first.sort();
        assert_eq!(
            first,
            vec![None, Some(183), Some(208), Some(235), Some(415)]
        );
        let p = find("non-persistent", "pessimistic");
        assert!((100.0 * p.interaction_share - 23.62).abs() < 0.005, "{p:?}");
    }

    #[test]
    fn a_log_with_a_bad_number_is_an_error_naming_the_file_and_line() {
        let logs = vec![(
            "rewardsRL0.csv".to_string(),
            ",Reward,Feedback\n0,12,0\n1,x,0\n".to_string(),
        )];
        let err = summarise(logs.into_iter()).unwrap_err().to_string();
        assert!(err.contains("rewardsRL0.csv:3"), "{err}");
    }
}
