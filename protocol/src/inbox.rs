//! Receiving: decode a sample or count it as rejected, and the shared `Stop` check.

use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use crate::codec::{Message, decode};
use crate::messages::Control;
use crate::rejects::Rejects;

/// Decodes `sample` as an `M`; a bad one is counted and logged under `channel`, and gives `None`.
pub fn decode_sample<M: Message>(sample: &Sample, channel: &str, rejects: &mut Rejects) -> Option<M> {
    match decode::<M>(&sample.payload().to_bytes()) {
        Ok(m) => Some(m),
        Err(e) => {
            rejects.reject(channel, sample.key_expr().as_str(), e.label(), &e);
            None
        }
    }
}

/// Drains the control subscriber; returns the reason of a `Stop` if one arrived.
pub fn poll_stop(control: &Subscriber<FifoChannelHandler<Sample>>, rejects: &mut Rejects) -> Option<String> {
    while let Ok(Some(sample)) = control.try_recv() {
        if let Some(Control::Stop { reason }) = decode_sample::<Control>(&sample, "control", rejects) {
            return Some(reason);
        }
    }
    None
}
