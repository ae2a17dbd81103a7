//! Malformed input is counted, logged once per message, and dropped; it never ends a loop.

use std::collections::BTreeMap;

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
        reason: &str,
        detail: &dyn std::fmt::Display,
    ) {
        *self
            .counts
            .entry((channel.to_string(), reason.to_string()))
            .or_default() += 1;
        tracing::warn!(channel, key, reason, "rejected message: {detail}");
    }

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
