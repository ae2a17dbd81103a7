//! The Q-network every process shares: the learner trains it, actors act with it, the advisor
//! consults a trained one as its oracle.
//!
//! Owns: [`shape`] (the network an experiment asks for, [`NetShape::of_plan`]), [`net`] (the burn
//! module, its forward pass, weights to and from bytes, greedy actions of a batch),
//! [`conv_stack`] (an image network's convolution blocks run by our own kernels,
//! [`conv_kernels`], outside burn's graph), [`init`] (glorot-uniform kernels and zero biases from
//! our seeded generator), [`dense`] (the dense layers copied into plain arrays, for acting one
//! state at a time) and [`policy`] (a network that acts: [`GreedyPolicy`]). Depends on burn,
//! rayon and the protocol only: no networking, no training.

#![warn(missing_docs)]

pub mod conv_kernels;
pub mod conv_stack;
pub mod dense;
pub mod init;
pub mod net;
pub mod policy;
pub mod shape;

pub use dense::DenseLayers;
pub use net::{QNet, greedy_actions};
pub use policy::GreedyPolicy;
pub use shape::{IMAGE_CHANNELS, NetShape};
