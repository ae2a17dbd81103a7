//! The actors: environments, exploration and the actor process.
//!
//! Owns: the environments ([`cartpole`], [`navigation`] on rapier2d, behind [`env::Environment`]), the ε schedules
//! ([`epsilon`]), one environment stream with its action choice and pending transitions
//! ([`stream`]), the advice rounds and PPR replicas ([`advice`], [`replica`]), and the process loop that connects streams to zenoh ([`process`]).
//! Uses the learner's model definition for inference only; never trains.

pub mod advice;
pub mod cartpole;
pub mod env;
pub mod epsilon;
pub mod navigation;
pub mod process;
pub mod replica;
pub mod stream;
