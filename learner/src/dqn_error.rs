//! Why a DQN could not be built, trained, saved or taken up again ([`crate::dqn::Dqn`]).

use bpa_qnet::NetError;

use crate::adam::MomentsError;

/// Why a DQN could not be built, trained, saved or taken up again.
#[derive(Debug, thiserror::Error)]
pub enum DqnError {
    /// The network refused a shape or a record.
    #[error(transparent)]
    Net(#[from] NetError),
    /// burn could not hand a tensor's values back.
    #[error("reading {what}: {message}")]
    Read {
        /// Which values.
        what: &'static str,
        /// burn's reason.
        message: String,
    },
    /// The target network gave another number of values than the batch has rows.
    #[error("{got} bootstrap values for a batch of {batch}")]
    Bootstrap {
        /// Values received.
        got: usize,
        /// Rows in the batch.
        batch: usize,
    },
    /// The loss tensor holds no value.
    #[error("an empty loss")]
    EmptyLoss,
    /// The image network's convolutions got no gradient.
    #[error("no gradient reached the convolutions' output")]
    NoConvGradient,
    /// A saved network that does not load into this run's.
    #[error("{which} network: {source}")]
    Load {
        /// `online` or `target`.
        which: &'static str,
        /// Why it does not load.
        source: NetError,
    },
    /// Saved optimiser moments that cannot be taken up.
    #[error(transparent)]
    Moments(#[from] MomentsError),
    /// A checkpoint written before Adam became our own.
    #[error(
        "the checkpoint keeps Adam's state as burn's record, from a bpa before Adam became our \
         own (learner/src/adam.rs): resume it with the bpa that wrote it"
    )]
    BurnAdamRecord,
    /// A checkpoint of another optimiser than this run's.
    #[error("the checkpoint's optimiser is not this run's dqn.optimizer")]
    OtherOptimizer,
    /// The policy file could not be written.
    #[error("{}: {message}", path.display())]
    Save {
        /// The file.
        path: std::path::PathBuf,
        /// burn's reason.
        message: String,
    },
}

/// A function that names `what` when burn cannot hand a tensor's values back, for `map_err`.
pub(crate) fn read_error<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> DqnError {
    move |e| DqnError::Read {
        what,
        message: format!("{e:?}"),
    }
}
