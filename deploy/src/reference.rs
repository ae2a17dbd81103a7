//! The authors' own CartPole logs (`shared/reference/authors-cartpole-logs`): per
//! configuration the interaction share, the mean reward over the 500 episodes, the final
//! average-100 and the first episode whose average-100 reaches 195, for the report to set
//! beside ours.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use bpa_advisor::profile::NAMED;

use crate::results::{first_solved, mean_std, running_average};

/// CartPole-v0's solved threshold, which the authors' table uses.
pub const AUTHORS_SOLVED_AT: f64 = 195.0;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReferenceConfiguration {
    pub agent: String,
    pub advisor: String,
    pub runs: usize,
    pub interaction_share: f64,
    pub mean_reward: f64,
    pub final_average_100: f64,
    pub first_solved_episode: Vec<Option<usize>>,
}

/// Where the logs are: `BPA_REFERENCE_DIR`, else the `shared/` folder beside this checkout.
pub fn default_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("BPA_REFERENCE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../shared/reference/authors-cartpole-logs")
        });
    dir.is_dir().then_some(dir)
}

/// `(agent, advisor)` of a log file name, e.g. `rewardsIRL3_0.47316_0.9487_True.csv`.
fn configuration_of(name: &str) -> Option<(String, String)> {
    let stem = name.strip_suffix(".csv")?;
    if stem.starts_with("rewardsRL") {
        return Some(("baseline".into(), "none".into()));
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

/// Reads one log: `(rewards, feedback)` per episode.
fn read_log(path: &Path) -> Result<(Vec<f64>, Vec<f64>)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let (mut rewards, mut feedback) = (Vec::new(), Vec::new());
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| -> Result<f64> {
            f.get(i)
                .and_then(|v| v.parse().ok())
                .with_context(|| format!("{}:{}", path.display(), n + 1))
        };
        rewards.push(num(1)?);
        feedback.push(num(2)?);
    }
    Ok((rewards, feedback))
}

/// Summarises every configuration in `dir`, in the paper's order.
pub fn load(dir: &Path) -> Result<Vec<ReferenceConfiguration>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().to_string()))
        .collect();
    names.sort();
    let mut order = vec![("baseline".to_string(), "none".to_string())];
    for (advisor, _) in NAMED {
        for agent in ["non-persistent", "persistent"] {
            order.push((agent.to_string(), advisor.to_string()));
        }
    }
    let mut out = Vec::new();
    for (agent, advisor) in order {
        let files: Vec<&String> = names
            .iter()
            .filter(|n| configuration_of(n) == Some((agent.clone(), advisor.clone())))
            .collect();
        if files.is_empty() {
            continue;
        }
        let (mut means, mut finals, mut firsts, mut steps, mut advised) =
            (Vec::new(), Vec::new(), Vec::new(), 0.0, 0.0);
        for f in files {
            let (rewards, feedback) = read_log(&dir.join(f))?;
            let avg = running_average(&rewards);
            means.push(mean_std(&rewards).0);
            finals.push(avg.last().copied().unwrap_or(f64::NAN));
            firsts.push(first_solved(&avg, AUTHORS_SOLVED_AT));
            steps += rewards.iter().sum::<f64>();
            advised += feedback.iter().sum::<f64>();
        }
        out.push(ReferenceConfiguration {
            agent,
            advisor,
            runs: means.len(),
            interaction_share: if steps > 0.0 { advised / steps } else { 0.0 },
            mean_reward: mean_std(&means).0,
            final_average_100: mean_std(&finals).0,
            first_solved_episode: firsts,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_authors_logs_reproduce_their_readme_table() {
        let Some(dir) = default_dir() else {
            panic!("shared/reference/authors-cartpole-logs not found")
        };
        let table = load(&dir).unwrap();
        assert_eq!(table.len(), 7);
        let find = |agent: &str, advisor: &str| {
            table
                .iter()
                .find(|c| c.agent == agent && c.advisor == advisor)
                .unwrap()
        };
        let b = find("baseline", "none");
        assert_eq!((b.runs, b.interaction_share), (2, 0.0));
        assert!(
            (b.mean_reward - 159.3).abs() < 0.05 && (b.final_average_100 - 194.1).abs() < 0.05,
            "{b:?}"
        );
        assert_eq!(b.first_solved_episode, vec![None, None]);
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
}
