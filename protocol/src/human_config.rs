//! The `[human]` table of an experiment file: how a person advises the runs whose advisor is
//! `human` (the human node, `bpa human`).

use serde::{Deserialize, Serialize};

/// The advisor name that makes a run human-advised (`advisors = ["human"]` in `[grid]`).
pub const HUMAN_ADVISOR: &str = "human";
/// The longest the human node holds one advice query before it answers "held" (the actor then
/// asks again about the same step), ms. Keeps every query far inside zenoh's timeouts however
/// slow the pace or long the pause.
pub const HUMAN_HOLD_MS: u64 = 250;
/// The slowest and the fastest pace the page may set, steps per second.
pub const HUMAN_PACE_RANGE: (f64, f64) = (0.25, 200.0);

/// When the person's answer is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum HumanMode {
    /// The run steps at `steps_per_second`; the key held when a step falls due is the advice.
    #[default]
    Realtime,
    /// Each step waits for a key pressed while it is on show (at most `deadline_ms`; none by
    /// then: no advice), and is not answered before its time at `steps_per_second`.
    Turns,
}

/// What a human run does when the person's page closes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum OnLeave {
    /// Hold the run until a page opens again.
    #[default]
    Pause,
    /// Go on at the same pace, without advice.
    Continue,
}

/// The `[human]` table: how a person advises the human runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HumanConfig {
    /// Real time at a pace, or a step per key.
    pub mode: HumanMode,
    /// Pace of human runs (the page changes it live); simulated runs are never slowed.
    pub steps_per_second: f64,
    /// `turns`: how long a step waits for a key, ms.
    pub deadline_ms: u64,
    /// What a run does when its page closes.
    pub on_leave: OnLeave,
}

impl Default for HumanConfig {
    fn default() -> Self {
        HumanConfig {
            mode: HumanMode::Realtime,
            // Issue 9: a pace a person can follow.
            steps_per_second: 10.0,
            deadline_ms: 3000,
            on_leave: OnLeave::Pause,
        }
    }
}

impl HumanConfig {
    /// The field at fault and why, for a value a deserialiser cannot check by type.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let (lo, hi) = HUMAN_PACE_RANGE;
        if !(lo..=hi).contains(&self.steps_per_second) {
            return Err((
                "human.steps_per_second",
                format!("must lie in [{lo}, {hi}]"),
            ));
        }
        if !(1..=600_000).contains(&self.deadline_ms) {
            return Err((
                "human.deadline_ms",
                "must lie in [1, 600000] ms".to_string(),
            ));
        }
        Ok(())
    }
}
