//! The learner and advisor shards the launcher starts (`[shards]`, `--learner-shards`,
//! `--advisor-shards`), and one that crashed started again alone: its runs roll back to their
//! checkpoints (the supervisor's `Rollback`, a new lease each: the learner and the advisor take
//! them back to the same boundary) while the other shards' runs play on. Its successor takes the
//! resume points of those runs from `resume-<role>-<I>.json`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Result;

use bpa_protocol::checkpoint::ResumePoints;
use bpa_protocol::keys::Role;
use bpa_protocol::persist_config::SuperviseConfig;
use bpa_protocol::plan::Plan;
use bpa_protocol::shards::Shard;

use crate::children::{ChildProc, Spawner, crashed, default_learner_workers};
use crate::launcher::RunOptions;
use crate::role_args::{AdvisorArgs, LearnerArgs, ServiceFlags};

/// The shard count of a sharded role.
pub(crate) fn shard_count(plan: &Plan, role: Role) -> u32 {
    match role {
        Role::Advisor => plan.config.shards.advisor,
        _ => plan.config.shards.learner,
    }
    .max(1)
}

/// Which shard of which role a child of this name is (a successor `learner-1-r2` is learner
/// shard 1), when that role is sharded.
fn shard_of_name(plan: &Plan, name: &str) -> Option<(Role, u32)> {
    [Role::Learner, Role::Advisor].into_iter().find_map(|role| {
        let rest = name.strip_prefix(role.name())?.strip_prefix('-')?;
        let index = rest.split("-r").next()?.parse::<u32>().ok()?;
        let count = shard_count(plan, role);
        (count > 1 && index < count).then_some((role, index))
    })
}

/// Where the resume points of `role` shard `index`'s successor are written.
pub(crate) fn shard_resume_file(out: &Path, role: Role, index: u32) -> PathBuf {
    out.join(format!("resume-{}-{index}.json", role.name()))
}

/// What starting a shard needs: the plan, the results folder, the options, the spawner.
pub(crate) struct ShardSite<'a> {
    pub(crate) plan: &'a Plan,
    pub(crate) out: &'a Path,
    pub(crate) options: &'a RunOptions,
    pub(crate) spawner: &'a Spawner,
}

impl ShardSite<'_> {
    /// Starts shard `index` of `role` as the process `name`, taking up the runs of `resume`
    /// when given.
    pub(crate) fn spawn(
        &self,
        role: Role,
        index: u32,
        name: &str,
        resume: Option<PathBuf>,
    ) -> Result<ChildProc> {
        match role {
            Role::Advisor => self.spawn_advisor(index, name, resume),
            _ => self.spawn_learner(index, name, resume),
        }
    }

    /// Every shard of `role`, under its plain name (`learner`, `advisor-1`).
    pub(crate) fn spawn_all(&self, role: Role, resume: Option<&Path>) -> Result<Vec<ChildProc>> {
        let count = shard_count(self.plan, role);
        (0..count)
            .map(|index| {
                let name = Shard { index, count }.process_name(role.name());
                self.spawn(role, index, &name, resume.map(Path::to_path_buf))
            })
            .collect()
    }

    /// A learner shard. The cores the learner would take are shared among the shards on this
    /// machine.
    fn spawn_learner(&self, index: u32, name: &str, resume: Option<PathBuf>) -> Result<ChildProc> {
        let (plan, options) = (self.plan, self.options);
        let count = shard_count(plan, Role::Learner);
        let workers = options
            .learner_workers
            .unwrap_or_else(|| (default_learner_workers(plan, options) / count).max(1));
        let args = LearnerArgs {
            role: self.spawner.role_args(name),
            checkpoints: Some(bpa_results::episodes::checkpoints_dir(self.out)),
            service: ServiceFlags {
                resume,
                // The launcher prunes the checkpoints (boundaries the learner and the advisor
                // share).
                no_prune: true,
                standalone: false,
            },
            workers: Some(workers),
            shard: (count > 1).then(|| Shard { index, count }.to_string()),
        };
        self.spawner.spawn(name, &args, Vec::new(), &[])
    }

    /// An advisor shard.
    fn spawn_advisor(&self, index: u32, name: &str, resume: Option<PathBuf>) -> Result<ChildProc> {
        let count = shard_count(self.plan, Role::Advisor);
        let args = AdvisorArgs {
            role: self.spawner.role_args(name),
            out: Some(self.out.to_path_buf()),
            service: ServiceFlags {
                resume,
                // The launcher prunes checkpoints when it runs the learner too.
                no_prune: self.options.spawn_learner,
                standalone: false,
            },
            shard: (count > 1).then(|| Shard { index, count }.to_string()),
        };
        self.spawner.spawn(name, &args, Vec::new(), &[])
    }
}

/// A learner or advisor shard that crashed, to be restarted alone.
pub(crate) struct DeadShard {
    /// Which role.
    pub(crate) role: Role,
    /// The shard: its index and the role's count.
    pub(crate) shard: Shard,
    /// Its process's name.
    pub(crate) process: String,
    /// How it ended.
    pub(crate) status: String,
}

/// Shards that crashed and whose successors are due.
#[derive(Default)]
pub(crate) struct ShardRestarts {
    /// (role, shard, successor's name, resume points, when it starts).
    due: Vec<(Role, u32, String, PathBuf, Instant)>,
}

impl ShardRestarts {
    /// Learner and advisor shards that crashed while `restarts` is below `max_restarts` and that
    /// serve no run of `fixed` (a human run's actor is not of the pool: a shard of one restarts
    /// every process instead). Each is marked replaced and counted in `restarts`.
    pub(crate) fn notice(
        &mut self,
        plan: &Plan,
        children: &mut [ChildProc],
        fixed: &[bool],
        restarts: &mut u32,
        supervise: &SuperviseConfig,
    ) -> Result<Vec<DeadShard>> {
        let mut dead = Vec::new();
        for c in children.iter_mut().filter(|c| !c.pool && !c.replaced) {
            let Some((role, index)) = shard_of_name(plan, &c.role) else {
                continue;
            };
            let Some((status, _)) = c.poll()? else {
                continue;
            };
            let shard = Shard {
                index,
                count: shard_count(plan, role),
            };
            let serves_fixed = (0..fixed.len()).any(|i| fixed[i] && shard.owns(i as u32));
            if !crashed(status) || serves_fixed || *restarts >= supervise.max_restarts {
                continue;
            }
            *restarts += 1;
            c.replaced = true;
            dead.push(DeadShard {
                role,
                shard,
                process: c.role.clone(),
                status: status.to_string(),
            });
        }
        Ok(dead)
    }

    /// Schedules the successor of `dead` (restart number `restart`) after the back-off, taking
    /// up `points`; returns its name and the wait.
    pub(crate) fn schedule(
        &mut self,
        out: &Path,
        dead: &DeadShard,
        points: &ResumePoints,
        restart: u32,
        supervise: &SuperviseConfig,
    ) -> Result<(String, std::time::Duration)> {
        let path = shard_resume_file(out, dead.role, dead.shard.index);
        points.write(&path).map_err(anyhow::Error::msg)?;
        let slot = dead.process.split("-r").next().unwrap_or(&dead.process);
        let name = format!("{slot}-r{restart}");
        let wait = supervise.backoff(restart);
        self.due.push((
            dead.role,
            dead.shard.index,
            name.clone(),
            path,
            Instant::now() + wait,
        ));
        Ok((name, wait))
    }

    /// Starts the successors whose time has come; returns their names.
    pub(crate) fn start_due(
        &mut self,
        site: &ShardSite,
        children: &mut Vec<ChildProc>,
    ) -> Result<Vec<String>> {
        let now = Instant::now();
        let mut started = Vec::new();
        for (role, index, name, resume, _) in self.due.iter().filter(|d| d.4 <= now) {
            children.push(site.spawn(*role, *index, name, Some(resume.clone()))?);
            started.push(name.clone());
        }
        self.due.retain(|d| d.4 > now);
        Ok(started)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shard_and_its_successors_are_known_by_name() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/cartpole-paper.toml");
        let mut plan = bpa_experiment::load_plan(&path).unwrap();
        plan.config.shards.learner = 3;
        plan.config.shards.advisor = 2;
        let of = |name| shard_of_name(&plan, name);
        assert_eq!(of("learner-1"), Some((Role::Learner, 1)));
        assert_eq!(of("learner-1-r2"), Some((Role::Learner, 1)));
        assert_eq!(of("advisor-1-r3"), Some((Role::Advisor, 1)));
        assert_eq!(of("learner"), None);
        assert_eq!(of("learner-3"), None, "no such shard");
        assert_eq!(of("advisor-2"), None, "no such shard");
        assert_eq!(of("actor-0"), None);
        assert_eq!(of("actor-human-1"), None);
        plan.config.shards.advisor = 1;
        assert_eq!(shard_of_name(&plan, "advisor-0"), None, "not sharded");
        assert_eq!(
            shard_resume_file(Path::new("r"), Role::Advisor, 1),
            Path::new("r/resume-advisor-1.json")
        );
    }
}
