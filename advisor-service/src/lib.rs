//! The advisor service (issue 3, in progress).
//!
//! Owns: the generalisation model ([`kmeans`]: k-means, the elbow curve and its knee) and
//! fitting it on oracle-visited states ([`fit`]), the oracles ([`oracle`]: the scripted CartPole expert), the simulated advisors
//! ([`profile`]), the per-run PPR table ([`ppr`]) and the per-query work ([`service`]).
//! The advisor process ([`process`]) serves them over zenoh. Still to come: the
//! trained-checkpoint oracle, and advised agents in the actors.
//! Uses the actors' environments to visit states; must not depend on the launcher.

pub mod fit;
pub mod kmeans;
pub mod oracle;
pub mod planner;
pub mod ppr;
pub mod process;
pub mod profile;
pub mod service;
