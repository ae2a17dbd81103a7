//! The contract between BPA processes.
//!
//! Owns: the wire types of every channel, their one codec (envelope with magic, protocol version
//! and message kind, then postcard), the key expressions (built here and nowhere else), the plan
//! the launcher hands to each process, seed derivation, and the zenoh session helper.
//! Must not depend on burn, environments or the launcher: every process links it.
//!
//! Modules:
//! - [`console`]: terminal lines that never panic on a closed pipe (`outln!`, `errln!`).
//! - [`codec`]: `encode` / `decode` with typed errors (version, kind, truncated, trailing, size).
//! - [`messages`]: the message types, by channel.
//! - [`keys`]: the key space `bpa/<experiment>/<run>/<channel>`.
//! - [`env_facts`]: observation sizes, action counts and advisor views of each environment.
//! - [`dqn_config`]: the `[dqn]` table (network, optimiser, replay, update rule) and its checks.
//! - [`experiment_tables`]: the `[epsilon]`, `[actors]`, `[advice]` and `[grid]` tables and their
//!   checks.
//! - [`file_error`]: a file that could not be made, read or written, named with what was being
//!   done.
//! - [`human_config`]: the `[human]` table (pace, mode, what happens when the page closes).
//! - [`checkpoint`]: checkpoint files (atomic write, format version, checksum, fallback, pruning).
//! - [`persist_config`]: the `[checkpoint]` and `[supervise]` tables.
//! - [`plan`]: the resolved experiment every process reads (runs, hyperparameters, placement).
//! - [`rng`]: the seedable generator (xoshiro256++ from `rand_xoshiro`) and the seed derivation for runs and actors.
//! - [`access`]: who may put, answer and announce what (zenoh's access control, generated).
//! - [`security`]: the security folder (CA, a certificate and a password per identity, router config).
//! - [`credentials`]: the `user:password` dictionary in it.
//! - [`shards`]: how the learner's runs are divided among processes (`[shards]`, `--shard I/N`).
//! - [`session`]: opening a zenoh session from the embedded default or from endpoints / a file.
//! - [`inbox`]: decoding received samples (rejects counted) and the shared `Stop` check.
//! - [`rejects`]: counting and logging malformed messages without ever ending a receive loop.

#![warn(missing_docs)]

pub mod access;
pub mod checkpoint;
pub mod codec;
pub mod console;
pub mod credentials;
pub mod dqn_config;
pub mod env_config;
pub mod env_facts;
pub mod experiment_tables;
pub mod file_error;
pub mod human_config;
pub mod inbox;
pub mod keys;
pub mod messages;
pub mod persist_config;
pub mod plan;
pub mod rejects;
pub mod rng;
pub mod security;
pub mod session;
pub mod shards;

pub use codec::{DecodeError, EncodeError, Message, MessageKind, PROTOCOL_VERSION, decode, encode};
pub use keys::Keys;
