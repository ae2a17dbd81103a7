//! `restarts.json`: the record of every restart of an experiment's processes, kept across
//! `bpa resume`. The launcher appends to it; the report reads it.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// The record of restarts, kept across `bpa resume` (read by the report).
pub fn restarts_file(out: &Path) -> PathBuf {
    out.join("restarts.json")
}

/// One restart of the experiment's processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Restart {
    /// Seconds since this launcher started.
    pub after_seconds: f64,
    /// What died (`learner`, `actor-1`, …), or `launcher` for `bpa resume`.
    pub process: String,
    /// Its exit status as the launcher saw it.
    pub status: String,
    /// The episode each run was taken up at (warm-up included).
    pub resumed_at: std::collections::BTreeMap<String, u64>,
    /// Episodes played again because they came after the checkpoint (recorded ones).
    pub episodes_replayed: u64,
}

/// Every restart recorded so far (none when the file is missing or unreadable).
pub fn read_restarts(out: &Path) -> Vec<Restart> {
    std::fs::read_to_string(restarts_file(out))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or_default()
}

/// Appends one restart to the record.
pub fn record_restart(out: &Path, restart: Restart) -> Result<()> {
    let mut all = read_restarts(out);
    all.push(restart);
    let path = restarts_file(out);
    std::fs::write(&path, serde_json::to_string_pretty(&all)?)
        .with_context(|| format!("writing {}", path.display()))
}
