//! The actors: exploration and the actor process.
//!
//! Owns: the ε schedules ([`epsilon`]), one environment stream with its action choice and
//! pending transitions ([`stream`]), the streams and run policies a process hosts ([`host`]),
//! the advice rounds and PPR replicas ([`advice`],
//! [`replica`]), and the process loop that connects streams to zenoh ([`process`]). The
//! environments are `bpa-envs`', the network `bpa-qnet`'s (inference only; an actor never
//! trains). Depends on the protocol and those two; never on the learner or the advisor.

#![warn(missing_docs)]

pub mod advice;
pub mod epsilon;
pub mod host;
pub mod pool;
pub mod process;
pub mod replica;
pub mod stream;
