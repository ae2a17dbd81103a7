//! The learner: replay buffers and DQN updates, one set per run, and the learner process that
//! feeds them from zenoh.
//!
//! Owns: the update ([`dqn`], its errors in [`dqn_error`]; an MLP's update on plain arrays outside burn's graph in `dense_step`, its ReLU-sparse products in `relu_product`, its products into a few columns in `narrow_product`, its input gradients over the live units in `dense_columns`, the bootstrap's next values kept within a training call in `next_value_memo`) with its optimisers (Adam with burn's formula in [`adam`], Keras's two Nadams in [`nadam`], both one pass per parameter; clipping by the global norm in
//! [`grad_clip`]),
//! replay ([`replay`]), the per-run training schedule ([`trainer`]), the workers that train the
//! runs on every core ([`worker`]) and the process loop ([`process`]) that feeds them and
//! answers weight queries (`weights_query`); runs are checkpointed through [`saver`] (a writer
//! thread). The network itself is `bpa-qnet`'s. Only `process`, with `weights_query`'s replies
//! and the workers' publishers it hands out, talks to zenoh. Depends on
//! the protocol and `bpa-qnet`; never on the environments, the actors, the advisor or the
//! launcher.

#![warn(missing_docs)]

pub mod adam;
mod dense_columns;
mod dense_step;
pub mod dqn;
pub mod dqn_error;
pub mod grad_clip;
#[cfg(test)]
mod keras_fixture;
pub mod nadam;
mod narrow_product;
mod next_value_memo;
pub mod process;
mod relu_product;
pub mod replay;
pub mod saver;
pub mod trainer;
mod weights_query;
pub mod worker;
