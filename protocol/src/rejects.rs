//! Malformed input is counted, logged once per message, and dropped; it never ends a loop.

use std::collections::BTreeMap;

/// Why a message was rejected; its label names the count in reports (`channel/label`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// It did not decode; the codec's label (`bad-magic`, `wrong-version`, `truncated`, …).
    Decode(&'static str),
    /// Its run disagrees with the key it came on, or its answer with the question.
    RunMismatch,
    /// Its key names no run this process serves.
    UnknownRun,
    /// Weights that do not load into the run's network.
    BadRecord,
    /// A cluster model of the wrong shape.
    BadModel,
    /// Transitions whose shapes or values do not fit the run.
    BadShape,
    /// A value that decodes but is no number the receiver can use: a NaN or infinite reward,
    /// state or epsilon, a probability outside [0, 1].
    NonFinite,
    /// A query without a payload.
    Empty,
    /// A reply or update that could not be encoded.
    Encode,
    /// A query the advisor cannot answer.
    Refused,
    /// From an actor whose lease of the run ended (it died and the run was rolled back).
    StaleLease,
}

impl Reason {
    /// The reason's label in counts (`stale-lease`).
    pub fn label(self) -> &'static str {
        match self {
            Reason::Decode(label) => label,
            Reason::RunMismatch => "run-mismatch",
            Reason::UnknownRun => "unknown-run",
            Reason::BadRecord => "bad-record",
            Reason::BadModel => "bad-model",
            Reason::BadShape => "bad-shape",
            Reason::NonFinite => "non-finite",
            Reason::Empty => "empty",
            Reason::StaleLease => "stale-lease",
            Reason::Encode => "encode",
            Reason::Refused => "refused",
        }
    }
}

/// Counts of rejected messages by (channel, reason).
#[derive(Debug, Default, Clone)]
pub struct Rejects {
    counts: BTreeMap<(String, String), u64>,
}

impl Rejects {
    /// Records one rejected message on `channel` and logs it (one line per message).
    pub fn reject(
        &mut self,
        channel: &str,
        key: &str,
        reason: Reason,
        detail: &dyn std::fmt::Display,
    ) {
        let reason = reason.label();
        *self
            .counts
            .entry((channel.to_string(), reason.to_string()))
            .or_default() += 1;
        tracing::warn!(channel, key, reason, "rejected message: {detail}");
    }

    /// Adds `other`'s counts to these (another thread's, say).
    pub fn absorb(&mut self, other: Rejects) {
        for (key, n) in other.counts {
            *self.counts.entry(key).or_default() += n;
        }
    }

    /// Every rejected message counted.
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }

    /// `channel/reason -> count`, for reports.
    pub fn to_map(&self) -> BTreeMap<String, u64> {
        self.counts
            .iter()
            .map(|((c, r), n)| (format!("{c}/{r}"), *n))
            .collect()
    }
}
