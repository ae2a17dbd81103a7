//! The advisor service: what the advisor knows and how it answers.
//!
//! Owns: the generalisation model ([`kmeans`]: k-means, the elbow curve and its knee) and
//! fitting it on expert-visited states ([`fit`]); the oracles ([`oracle`]: the environment's
//! expert, from `bpa_envs::expert`, or a trained checkpoint); the
//! simulated advisors ([`profile`]); the per-run PPR table ([`ppr`]); the per-query work and the
//! PPR updates it publishes ([`service`]); the state answering needs, shared with zenoh's thread,
//! which answers advice rounds ([`desk`]); relaying human runs' queries to the human node
//! ([`human_relay`]). The advisor process ([`process`]) serves them over
//! zenoh. Uses the actors' environments and their experts without matching on which environment
//! it is; must not depend on the launcher.

#![warn(missing_docs)]

pub mod desk;
pub mod fit;
pub mod human_relay;
pub mod kmeans;
pub mod metrics_outbox;
pub mod oracle;
pub mod ppr;
pub mod ppr_outbox;
pub mod process;
pub mod profile;
pub mod saving;
pub mod service;
