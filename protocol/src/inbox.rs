//! Receiving: decode a sample or count it as rejected, and the shared `Stop` check.

use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use crate::codec::{Message, decode};
use crate::messages::Control;
use crate::rejects::Rejects;

/// Decodes `sample` as an `M`; a bad one is counted and logged under `channel`, and gives `None`.
pub fn decode_sample<M: Message>(
    sample: &Sample,
    channel: &str,
    rejects: &mut Rejects,
) -> Option<M> {
    match decode::<M>(&sample.payload().to_bytes()) {
        Ok(m) => Some(m),
        Err(e) => {
            rejects.reject(channel, sample.key_expr().as_str(), e.label(), &e);
            None
        }
    }
}

/// Drains the control subscriber, handing `EndRun` run indices to `end_run`; returns the
/// reason of a `Stop` if one arrived.
pub fn poll_stop(
    control: &Subscriber<FifoChannelHandler<Sample>>,
    rejects: &mut Rejects,
    mut end_run: impl FnMut(u32),
) -> Option<String> {
    while let Ok(Some(sample)) = control.try_recv() {
        match decode_sample::<Control>(&sample, "control", rejects) {
            Some(Control::Stop { reason }) => return Some(reason),
            Some(Control::EndRun { run }) => end_run(run),
            None => {}
        }
    }
    None
}
