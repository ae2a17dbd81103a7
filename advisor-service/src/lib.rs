//! The advisor service (issue 3, in progress).
//!
//! Owns: the generalisation model ([`kmeans`]: k-means, the elbow curve and its knee) and
//! the oracles ([`oracle`]: the scripted CartPole expert).
//! Still to come: advisor profiles, oracles, the per-run PPR tables, the advisor process.
//! Must not depend on the learner or the launcher.

pub mod kmeans;
pub mod oracle;
