//! The advisor's checkpoints: per advised run its PPR table, generator and step counter, saved
//! at the same episode boundaries as the learner's (`[checkpoint] every_episodes`), and the
//! k-means model once for the experiment. A run's state is saved before the first query of a
//! boundary episode is answered, so it holds exactly what the episodes before it left.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};

use bpa_protocol::checkpoint::{self, CheckpointKind, ResumePoints};
use bpa_protocol::messages::AdviceQuery;
use bpa_protocol::plan::{AgentKind, Plan};

use crate::kmeans::Clusters;
use crate::service::{AdvisorCore, RunAdvisorState};

/// The clusters' file in the experiment's `checkpoints/`.
pub fn clusters_path(root: &Path) -> PathBuf {
    root.join(checkpoint::file_name(CheckpointKind::Clusters, 0))
}

/// Writes the k-means model (once, after the fit).
pub fn save_clusters(root: &Path, clusters: &Clusters) -> Result<()> {
    let payload = postcard::to_allocvec(clusters)?;
    checkpoint::write(&clusters_path(root), CheckpointKind::Clusters, 0, &payload)?;
    Ok(())
}

/// The k-means model a previous advisor of this experiment fitted, if its file reads back.
pub fn load_clusters(root: &Path) -> Result<Clusters> {
    let (_, payload) = checkpoint::read(&clusters_path(root), CheckpointKind::Clusters)?;
    postcard::from_bytes(&payload).map_err(|e| {
        anyhow!(
            "{}: not a cluster model: {e}",
            clusters_path(root).display()
        )
    })
}

/// Takes each advised run of `resume` that `core` serves up at its checkpoint; a missing or corrupt one is an
/// error that names the file (the launcher chose the episode from files it read whole).
pub fn restore_runs(
    core: &mut AdvisorCore,
    plan: &Plan,
    root: &Path,
    resume: &ResumePoints,
) -> Result<()> {
    let total = plan.run_episodes_in_all();
    for run in plan.runs.iter().filter(|r| r.agent != AgentKind::Baseline) {
        if !core.serves(run.index) {
            continue; // another advisor shard's
        }
        let at = resume.episode_of(&run.name);
        if at == 0 || at >= total {
            continue;
        }
        restore_run(core, root, run, at)?;
    }
    Ok(())
}

/// Takes one advised run to its checkpoint at episode `at` (0: afresh).
fn restore_run(
    core: &mut AdvisorCore,
    root: &Path,
    run: &bpa_protocol::plan::RunSpec,
    at: u64,
) -> Result<()> {
    let advisor = core
        .run_mut(run.index)
        .ok_or_else(|| anyhow!("run {} is not advised here", run.name))?;
    if at == 0 {
        let fresh = advisor.fresh_state(run.seed);
        return advisor
            .restore(fresh)
            .map_err(|e| anyhow!("{}: {e}", run.name));
    }
    let path = checkpoint::run_folder(root, &run.name)
        .join(checkpoint::file_name(CheckpointKind::Advisor, at));
    let (_, payload) = checkpoint::read(&path, CheckpointKind::Advisor)?;
    let state: RunAdvisorState = postcard::from_bytes(&payload)
        .map_err(|e| anyhow!("{}: not an advisor checkpoint: {e}", path.display()))?;
    advisor
        .restore(state)
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    tracing::info!(run = %run.name, episode = at, "taken up from {}", path.display());
    Ok(())
}

/// Saves runs at episode boundaries as their queries cross them.
pub struct Saving {
    root: PathBuf,
    every: u64,
    /// Delete all but the newest this many of a run (`None`: the launcher prunes).
    keep: Option<usize>,
    names: BTreeMap<u32, String>,
    /// Per run: the last boundary saved (or taken up at).
    saved_through: BTreeMap<u32, u64>,
    /// Run checkpoints written.
    pub written: u64,
}

impl Saving {
    /// `prune`: delete old checkpoints itself (false when the launcher prunes).
    pub fn new(plan: &Plan, root: PathBuf, resume: &ResumePoints, prune: bool) -> Self {
        Saving {
            root,
            every: plan.config.checkpoint.every_episodes.max(1),
            keep: prune.then_some(plan.config.checkpoint.keep),
            names: plan
                .runs
                .iter()
                .map(|r| (r.index, r.name.clone()))
                .collect(),
            saved_through: plan
                .runs
                .iter()
                .map(|r| (r.index, resume.episode_of(&r.name)))
                .collect(),
            written: 0,
        }
    }

    /// The actor of `run` died: the run goes back to its checkpoint at `episode` (0: afresh)
    /// and saves again from there.
    pub fn roll_back(
        &mut self,
        core: &mut AdvisorCore,
        plan: &Plan,
        run: u32,
        episode: u64,
    ) -> Result<()> {
        let spec = plan
            .runs
            .iter()
            .find(|r| r.index == run)
            .ok_or_else(|| anyhow!("run {run} is not in the plan"))?;
        if core.run(run).is_none() {
            return Ok(());
        }
        restore_run(core, &self.root, spec, episode)?;
        self.saved_through.insert(run, episode);
        // What was saved after it belongs to episodes that are played again.
        let dir = checkpoint::run_folder(&self.root, &spec.name);
        for e in checkpoint::episodes_in(&dir, CheckpointKind::Advisor) {
            if e > episode {
                std::fs::remove_file(dir.join(checkpoint::file_name(CheckpointKind::Advisor, e)))?;
            }
        }
        Ok(())
    }

    /// Before `query` is answered: when its streams have all entered a boundary episode not yet
    /// saved, saves the run's state at that boundary.
    pub fn before(&mut self, core: &AdvisorCore, query: &AdviceQuery) -> Result<()> {
        let Some(&episode) = query.episodes.iter().min() else {
            return Ok(());
        };
        let boundary = episode / self.every * self.every;
        let (Some(through), Some(name), Some(run)) = (
            self.saved_through.get_mut(&query.run),
            self.names.get(&query.run),
            core.run(query.run),
        ) else {
            return Ok(());
        };
        if boundary == 0 || boundary <= *through {
            return Ok(());
        }
        let dir = checkpoint::run_folder(&self.root, name);
        let path = dir.join(checkpoint::file_name(CheckpointKind::Advisor, boundary));
        let payload = postcard::to_allocvec(&run.state())?;
        checkpoint::write(&path, CheckpointKind::Advisor, boundary, &payload)?;
        if let Some(keep) = self.keep {
            checkpoint::prune(&dir, CheckpointKind::Advisor, keep)?;
        }
        *through = boundary;
        self.written += 1;
        Ok(())
    }
}
