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

pub mod conv_grad;
pub mod conv_kernels;
pub mod conv_reuse;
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

/// Why a network could not be built, run, or loaded. The message says what did not fit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NetError {
    /// A shape that does not fit: a batch that is not whole states, an observation of another
    /// size, convolutions that do not fit the image, a network without dense layers.
    #[error("{0}")]
    Shape(String),
    /// Bytes that are not a weights record, or a record of another network.
    #[error("{0}")]
    Record(String),
    /// burn could not hand a tensor's values back.
    #[error("{0}")]
    Tensor(String),
}
