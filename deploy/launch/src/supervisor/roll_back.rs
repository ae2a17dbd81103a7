//! The supervisor's roll-backs: every run after a crash (`restart_all`), the runs of a pool
//! actor that went away (`roll_back_run`), and those of a crashed shard that starts again alone
//! (`restart_shard`); each cuts the runs' CSVs back to their checkpoints and says `Rollback` or
//! `Restart` to every process.

use anyhow::Result;
use zenoh::Wait;

use bpa_protocol::encode;
use bpa_protocol::messages::Control;
use bpa_results::restarts::{Restart, record_restart};

use super::Supervisor;
use crate::children::{ChildDied, RESTART_GRACE, shut_down};
use crate::progress::run_progress_of;
use crate::resume;
use crate::shard_restarts::{DeadShard, ShardRestarts};

impl Supervisor<'_> {
    /// A process died: stop the others, roll every run back to its checkpoint, and wait the
    /// back-off before they start again.
    pub(super) fn restart_all(&mut self, died: &ChildDied) -> Result<()> {
        self.restarts += 1;
        // `Restart`: the launcher's processes stop, the pool's actors drop their runs and
        // claim again.
        let _ = self
            .control
            .put(encode(&Control::Restart {
                reason: format!("restarting: the {} process died", died.role),
            })?)
            .wait();
        self.pool.book.renew_all(&self.fixed);
        self.shard_restarts = ShardRestarts::default();
        shut_down(self.children.iter_mut().filter(|c| !c.pool), RESTART_GRACE);
        self.children.retain(|c| c.pool);
        let runs = std::mem::take(&mut self.runs);
        for r in &runs {
            r.bar.finish_and_clear();
        }
        drop(runs);
        // What the stopped processes still sent is dropped: the roll-back cuts it anyway.
        while let Ok(Some(_)) = self.stats.try_recv() {}
        while let Ok(Some(_)) = self.advice_log.try_recv() {}
        if let Some(metrics) = &self.metrics {
            metrics.discard();
        }
        let (plan, out) = (self.plan, &self.out);
        let take = resume::choose(plan, out);
        for why in &take.refused {
            bpa_protocol::errln!("passed over: {why}");
        }
        let leases = plan
            .runs
            .iter()
            .enumerate()
            .map(|(i, r)| (r.name.clone(), self.pool.book.lease(i)))
            .filter(|(_, l)| *l > 0)
            .collect();
        self.resume = Some(resume::roll_back(plan, out, &take, leases)?);
        record_restart(
            out,
            Restart {
                after_seconds: self.started.elapsed().as_secs_f64(),
                process: died.role.clone(),
                status: died.status.clone(),
                resumed_at: take.points.runs.clone(),
                episodes_replayed: take.replayed(),
            },
        )?;
        let wait = plan.config.supervise.backoff(self.restarts);
        bpa_protocol::errln!(
            "the {} process died ({}); restart {} of {} in {wait:?}: every run rolls back to its checkpoint ({} recorded episodes to play again)",
            died.role,
            died.status,
            self.restarts,
            plan.config.supervise.max_restarts,
            take.replayed()
        );
        std::thread::sleep(wait);
        Ok(())
    }

    /// Run `i` goes back to its checkpoint (its CSVs cut to match, its progress bar redrawn)
    /// under `lease`, and `Rollback` says so to every process. Returns the episode it resumes
    /// at and the recorded episodes to play again.
    fn rewind_run(&mut self, i: usize, lease: u32) -> Result<(u64, u64)> {
        let (plan, out) = (self.plan, &self.out);
        let mut refused = Vec::new();
        let (episode, keep, had) = resume::choose_run(plan, out, i, &mut refused);
        for why in &refused {
            bpa_protocol::errln!("passed over: {why}");
        }
        resume::cut_run(plan, out, i, episode, keep)?;
        self.runs[i].bar.finish_and_clear();
        self.runs[i] = run_progress_of(plan, out, &plan.runs[i], &self.multi)?;
        self.control
            .put(encode(&Control::Rollback {
                run: i as u32,
                episode,
                lease,
            })?)
            .wait()
            .map_err(|e| anyhow::anyhow!("publishing control: {e}"))?;
        Ok((episode, had.saturating_sub(keep)))
    }

    /// The pool actor `actor` that held run `i` went away: the run goes back to its checkpoint
    /// and to the next actor that asks, under `lease`.
    pub(super) fn roll_back_run(&mut self, i: usize, lease: u32, actor: &str) -> Result<()> {
        let (episode, replayed) = self.rewind_run(i, lease)?;
        let name = &self.plan.runs[i].name;
        record_restart(
            &self.out,
            Restart {
                after_seconds: self.started.elapsed().as_secs_f64(),
                process: actor.to_string(),
                status: "its liveliness token went".into(),
                resumed_at: [(name.clone(), episode)].into_iter().collect(),
                episodes_replayed: replayed,
            },
        )?;
        bpa_protocol::errln!(
            "the pool actor {actor} went away: {name} rolls back to episode {episode} ({replayed} recorded episodes to play again) for the next actor"
        );
        Ok(())
    }

    /// A learner or advisor shard crashed: its runs that are not done roll back to their
    /// checkpoints under new leases (their actors let them go, the other role takes them back to
    /// the same boundary, the pool hands them out again), the others' runs play on, and its
    /// successor is started after the back-off with the resume points of every run it serves.
    pub(super) fn restart_shard(&mut self, dead: &DeadShard, done: &[bool]) -> Result<()> {
        let plan = self.plan;
        let mut points = bpa_protocol::checkpoint::ResumePoints::default();
        let mut rolled = std::collections::BTreeMap::new();
        let mut replayed = 0;
        for (i, run) in plan.runs.iter().enumerate() {
            if !dead.shard.owns(run.index) {
                continue;
            }
            let episode = if done[i] {
                resume::choose_run(plan, &self.out, i, &mut Vec::new()).0
            } else {
                let lease = self.pool.book.renew(i);
                let (episode, again) = self.rewind_run(i, lease)?;
                rolled.insert(run.name.clone(), episode);
                replayed += again;
                episode
            };
            if episode > 0 {
                points.runs.insert(run.name.clone(), episode);
            }
            points
                .leases
                .insert(run.name.clone(), self.pool.book.lease(i));
        }
        let supervise = &plan.config.supervise;
        let (next, wait) =
            self.shard_restarts
                .schedule(&self.out, dead, &points, self.restarts, supervise)?;
        record_restart(
            &self.out,
            Restart {
                after_seconds: self.started.elapsed().as_secs_f64(),
                process: dead.process.clone(),
                status: dead.status.clone(),
                resumed_at: rolled.clone(),
                episodes_replayed: replayed,
            },
        )?;
        bpa_protocol::errln!(
            "the {} process died ({}); restart {} of {}: {next} takes its place in {wait:?}, and only its runs roll back to their checkpoints ({}; {replayed} recorded episodes to play again)",
            dead.process,
            dead.status,
            self.restarts,
            supervise.max_restarts,
            rolled
                .iter()
                .map(|(run, e)| format!("{run} to episode {e}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        Ok(())
    }
}
