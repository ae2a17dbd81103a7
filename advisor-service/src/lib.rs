//! The advisor service (issue 3, in progress).
//!
//! Owns: the generalisation model ([`kmeans`]: k-means, the elbow curve and its knee) and
//! the oracles ([`oracle`]: the scripted CartPole expert), the simulated advisors
//! ([`profile`]), the per-run PPR table ([`ppr`]) and the per-query work ([`service`]).
//! Still to come: the trained-checkpoint oracle and the advisor process on zenoh.
//! Must not depend on the learner or the launcher.

pub mod kmeans;
pub mod oracle;
pub mod ppr;
pub mod profile;
pub mod service;
