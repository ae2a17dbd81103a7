//! The Q-network every process shares: the learner trains it, actors act with it, the advisor
//! consults a trained one as its oracle.
//!
//! Owns: [`shape`] (the network an experiment asks for, [`NetShape::of_plan`]), [`net`] (the burn
//! module, its forward pass, weights to and from bytes, greedy actions), [`first_conv`] (an image
//! network's first convolution, lowered by hand: forward and weight gradient) and [`init`]
//! (glorot-uniform kernels and zero biases from our seeded generator). Depends on burn, rayon and
//! the protocol only: no networking, no training.

pub mod first_conv;
pub mod init;
pub mod net;
pub mod shape;

pub use net::{QNet, greedy_action, greedy_actions};
pub use shape::{IMAGE_CHANNELS, NetShape};
