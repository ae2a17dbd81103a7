//! Launching an experiment and keeping it alive (`bpa run`, `bpa resume`).
//!
//! - [`launcher`]: `bpa run` and `bpa resume`: the plan, its results folder, the options.
//! - [`supervisor`]: the launcher keeping the experiment alive, phase by phase: its session,
//!   the processes it starts, restarts, the experiment's end and its report; [`progress`]: each
//!   run's progress bar and `episodes.csv` as episodes come in.
//! - [`children`]: the child processes, one per role, as this same binary: starting them,
//!   noticing one that died, stopping them.
//! - [`shard_restarts`]: the learner shards, and one that crashed started again alone.
//! - [`slurm`]: `--slurm`: the job's nodes, and which node each role's `srun` step runs on;
//!   [`slurm_reach`]: every node reaches the launcher before a role starts.
//! - [`pool`]: the actor pool's run leases.
//! - [`resume`]: which checkpoint each run takes up again, and its CSVs cut back to match.
//! - [`role_args`]: the command line of each role a launcher starts, parsed and written by the
//!   same structs.
//! - [`dashboard`]: the live page of `--dashboard`.

#![warn(missing_docs)]

pub mod children;
pub mod dashboard;
pub mod launcher;
pub mod pool;
pub mod progress;
pub mod resume;
pub mod role_args;
pub mod shard_restarts;
pub mod slurm;
pub mod slurm_reach;
pub mod supervisor;
