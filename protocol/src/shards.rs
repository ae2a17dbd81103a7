//! How the learner's and the advisor's runs are divided among processes (`[shards]`,
//! `bpa learner --shard I/N`, `bpa advisor --shard I/M`): shard `I` of `N` serves the runs whose index is `I` modulo `N`,
//! the same on every host. Each shard declares its own liveliness token
//! (`alive/<role>/<I>`), so an actor waits for, and watches, the shards of its own runs only.

use serde::{Deserialize, Serialize};

fn one() -> u32 {
    1
}

/// The `[shards]` table: how many learner and advisor processes share the runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardsConfig {
    /// Learner processes (`bpa run --learner-shards N`); 1: one learner serves every run.
    #[serde(default = "one")]
    pub learner: u32,
    /// Advisor processes (`bpa run --advisor-shards M`); 1: one advisor serves every run.
    #[serde(default = "one")]
    pub advisor: u32,
}

impl Default for ShardsConfig {
    fn default() -> Self {
        ShardsConfig {
            learner: one(),
            advisor: one(),
        }
    }
}

impl ShardsConfig {
    /// At least one shard, and no more than there are runs (a shard with no run would serve
    /// nothing); an error names the field.
    pub fn check(&self, runs: usize) -> Result<(), (&'static str, String)> {
        for (field, count) in [
            ("shards.learner", self.learner),
            ("shards.advisor", self.advisor),
        ] {
            if count == 0 {
                return Err((field, "must be at least 1".into()));
            }
            if count as usize > runs.max(1) {
                return Err((
                    field,
                    format!(
                        "{count} shards for {runs} runs: a shard would serve no run (at most {runs})"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// One shard of a role's runs: `index` of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// Which shard, from 0.
    pub index: u32,
    /// Shards in all.
    pub count: u32,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

/// A `--shard` value that is not `I/N` with `I < N`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--shard {given}: {why}")]
pub struct ShardError {
    /// What was given.
    pub given: String,
    /// What is wrong with it.
    pub why: &'static str,
}

impl Shard {
    /// The shard of the run with index `run` among `count` shards.
    pub fn of_run(run: u32, count: u32) -> Shard {
        Shard {
            index: run % count.max(1),
            count: count.max(1),
        }
    }

    /// Whether this shard serves the run with index `run`.
    pub fn owns(&self, run: u32) -> bool {
        run % self.count.max(1) == self.index
    }

    /// The process name of this shard of `role` (`learner`, `advisor`): the role's own name
    /// when it is not sharded, else `<role>-<index>`.
    pub fn process_name(&self, role: &str) -> String {
        match self.count {
            0 | 1 => role.to_string(),
            _ => format!("{role}-{}", self.index),
        }
    }

    /// Parses `I/N` (shard `I` of `N`, from 0).
    pub fn parse(text: &str) -> Result<Shard, ShardError> {
        let bad = |why| ShardError {
            given: text.to_string(),
            why,
        };
        let (i, n) = text
            .split_once('/')
            .ok_or(bad("give I/N, shard I of N (from 0)"))?;
        let index: u32 = i.trim().parse().map_err(|_| bad("I is not a number"))?;
        let count: u32 = n.trim().parse().map_err(|_| bad("N is not a number"))?;
        if count == 0 {
            return Err(bad("N must be at least 1"));
        }
        if index >= count {
            return Err(bad("I must be below N (shards count from 0)"));
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_divide_the_runs_by_index_and_bad_values_are_named() {
        let two = [Shard::parse("0/2").unwrap(), Shard::parse("1/2").unwrap()];
        for run in 0..7 {
            let owners: Vec<u32> = two
                .iter()
                .filter(|s| s.owns(run))
                .map(|s| s.index)
                .collect();
            assert_eq!(owners, vec![run % 2], "run {run} has exactly one owner");
            assert_eq!(Shard::of_run(run, 2).index, run % 2);
        }
        assert_eq!(Shard::parse(" 1 / 3 ").unwrap().to_string(), "1/3");
        for bad in ["2/2", "3", "a/2", "0/0", "1/x"] {
            let e = Shard::parse(bad).unwrap_err().to_string();
            assert!(e.starts_with(&format!("--shard {bad}:")), "{e}");
        }
        let shards = |learner, advisor| ShardsConfig { learner, advisor };
        assert!(shards(0, 1).check(4).is_err());
        let e = shards(5, 1).check(4).unwrap_err();
        assert_eq!(e.0, "shards.learner");
        let e = shards(1, 0).check(4).unwrap_err();
        assert_eq!(e.0, "shards.advisor");
        let e = shards(2, 5).check(4).unwrap_err();
        assert_eq!(e.0, "shards.advisor");
        assert!(shards(4, 4).check(4).is_ok());
        assert_eq!(
            Shard { index: 1, count: 2 }.process_name("advisor"),
            "advisor-1"
        );
        assert_eq!(Shard::default().process_name("learner"), "learner");
    }
}
