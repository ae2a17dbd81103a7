//! The learner: burn Q-networks, replay buffers and DQN updates, one set per run, and the
//! learner process that feeds them from zenoh.
//!
//! Owns: model code ([`model`]: the MLP and the paper's CNN), the update ([`dqn`]), replay ([`replay`]), the per-run
//! training schedule ([`trainer`]) and the process loop ([`process`]). Model code has no
//! networking; only `process` talks to zenoh. Must not depend on environments or the launcher.

pub mod dqn;
pub mod model;
pub mod process;
pub mod replay;
pub mod trainer;
