//! Receiving: decode a sample or count it as rejected, and the shared `Stop` check.

use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use crate::codec::{Message, decode};
use crate::keys::Role;
use crate::messages::Control;
use crate::rejects::{Reason, Rejects};

/// Decodes `sample` as an `M`; a bad one is counted and logged under `channel`, and gives `None`.
pub fn decode_sample<M: Message>(
    sample: &Sample,
    channel: &str,
    rejects: &mut Rejects,
) -> Option<M> {
    match decode::<M>(&sample.payload().to_bytes()) {
        Ok(m) => Some(m),
        Err(e) => {
            rejects.reject(
                channel,
                sample.key_expr().as_str(),
                Reason::Decode(e.label()),
                &e,
            );
            None
        }
    }
}

/// Drains the control subscriber for the end of what a process was doing, dropping the rest:
/// the reason of a `Stop` or a `Restart`, and whether it is a `Restart`.
pub fn poll_end(
    control: &Subscriber<FifoChannelHandler<Sample>>,
    rejects: &mut Rejects,
) -> Option<(String, bool)> {
    let mut restart = false;
    let reason = poll_control(control, rejects, |c| {
        restart |= matches!(c, Control::Restart { .. });
    })?;
    Some((reason, restart))
}

/// Drains the control subscriber, handing every message but `Stop` (`EndRun`, `Rollback`,
/// `Restart`) to `other`; returns the reason of a `Stop` or a `Restart` if one arrived (what
/// came after it stays queued).
pub fn poll_control(
    control: &Subscriber<FifoChannelHandler<Sample>>,
    rejects: &mut Rejects,
    mut other: impl FnMut(Control),
) -> Option<String> {
    while let Ok(Some(sample)) = control.try_recv() {
        match decode_sample::<Control>(&sample, "control", rejects) {
            Some(Control::Stop { reason }) => return Some(reason),
            Some(Control::Restart { reason }) => {
                other(Control::Restart {
                    reason: reason.clone(),
                });
                return Some(reason);
            }
            Some(c) => other(c),
            None => {}
        }
    }
    None
}

/// Drains the control subscriber like [`poll_control`], appending each `Rollback` to
/// `rollbacks` as (run, episode, lease) and dropping the other messages but `Stop` and
/// `Restart`, whose reason it returns.
pub fn poll_rollbacks(
    control: &Subscriber<FifoChannelHandler<Sample>>,
    rejects: &mut Rejects,
    rollbacks: &mut Vec<(u32, u64, u32)>,
) -> Option<String> {
    poll_control(control, rejects, |c| {
        if let Control::Rollback {
            run,
            episode,
            lease,
        } = c
        {
            rollbacks.push((run, episode, lease));
        }
    })
}

/// How long a process that follows the launcher waits for it to appear.
pub const LAUNCHER_WAIT: std::time::Duration = std::time::Duration::from_secs(30);

/// How long a liveliness token must stay gone before its process counts as gone: in peer mode
/// zenoh may drop a token and declare it again while peers link up to each other.
pub const TOKEN_GRACE: std::time::Duration = std::time::Duration::from_secs(2);

/// Follows the launcher's liveliness token: a process started by `bpa run` ends with it.
pub struct LauncherWatch {
    token: Subscriber<FifoChannelHandler<Sample>>,
    follow: bool,
    seen: bool,
    started: std::time::Instant,
    /// When the token went, while it has not come back.
    lost_since: Option<std::time::Instant>,
}

impl LauncherWatch {
    /// With `follow = false` (a process started by hand) the watch never says stop.
    pub fn declare(
        session: &zenoh::Session,
        keys: &crate::Keys,
        follow: bool,
    ) -> zenoh::Result<Self> {
        use zenoh::Wait;
        let token = session
            .liveliness()
            .declare_subscriber(keys.alive(Role::Launcher))
            .history(true)
            .with(zenoh::handlers::FifoChannel::new(16))
            .wait()?;
        Ok(LauncherWatch {
            token,
            follow,
            seen: false,
            started: std::time::Instant::now(),
            lost_since: None,
        })
    }

    /// Why to stop, if the launcher went away (its token gone for [`TOKEN_GRACE`]) or never
    /// appeared within [`LAUNCHER_WAIT`].
    pub fn gone(&mut self) -> Option<String> {
        while let Ok(Some(sample)) = self.token.try_recv() {
            match sample.kind() {
                zenoh::sample::SampleKind::Put => {
                    self.seen = true;
                    self.lost_since = None;
                }
                zenoh::sample::SampleKind::Delete => {
                    self.lost_since.get_or_insert_with(std::time::Instant::now);
                }
            }
        }
        if !self.follow {
            return None;
        }
        if self.lost_since.is_some_and(|t| t.elapsed() > TOKEN_GRACE) {
            return Some("the launcher went away".into());
        }
        (!self.seen && self.started.elapsed() > LAUNCHER_WAIT)
            .then(|| format!("no launcher appeared within {LAUNCHER_WAIT:?}"))
    }
}
