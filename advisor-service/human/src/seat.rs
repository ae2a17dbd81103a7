//! One human run's seat at the page, without networking or clocks of its own: which step is on
//! show, which key is held, whether a page is open, and from those, when the step's query is
//! answered and with what. Every method takes the time, so the rules are tested to the
//! millisecond.

use std::time::{Duration, Instant};

use bpa_protocol::human_config::{
    HUMAN_HOLD_MS, HUMAN_PACE_RANGE, HumanConfig, HumanMode, OnLeave,
};

/// What the node does with the open query of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Answer the step: the key's action (`None`: no advice) and the person's latency.
    Answer {
        /// The action advised.
        action: Option<u8>,
        /// Frame shown to key pressed, ms.
        latency_ms: Option<u32>,
    },
    /// Nothing to say yet: the actor asks again about the same step.
    Hold,
}

/// Where the run stands, as the page shows it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Status {
    /// No page has been opened yet: the run does not step.
    Waiting,
    /// Stepping at its pace with a page open.
    Running,
    /// Paused from the page.
    Paused,
    /// The page closed and `on_leave = "pause"` holds the run.
    Left,
    /// The page closed and `on_leave = "continue"`: stepping without advice.
    Continuing,
}

#[derive(Debug, Clone, Copy)]
struct OnShow {
    episode: u64,
    step: u32,
    /// When the step was first shown (later queries about it keep this).
    shown_at: Instant,
    /// When the query now open arrived (`None`: none open).
    open_since: Option<Instant>,
}

/// One human run's seat: its mode and pace, the key held, the pages open, and when a step is
/// answered. No I/O.
#[derive(Debug, Clone)]
pub struct Seat {
    mode: HumanMode,
    on_leave: OnLeave,
    deadline: Duration,
    steps_per_second: f64,
    pages: usize,
    ever_opened: bool,
    paused: bool,
    /// The key held now and when it went down.
    held: Option<(u8, Instant)>,
    /// The last key pressed and when (a tap answers a turn even if released at once).
    pressed: Option<(u8, Instant)>,
    last_answer: Option<Instant>,
    on_show: Option<OnShow>,
    /// Steps answered, and of those, with advice.
    pub answered: u64,
    /// Steps answered with advice.
    pub advised: u64,
}

impl Seat {
    /// A seat under `config`, no page open yet.
    pub fn new(config: &HumanConfig) -> Self {
        Seat {
            mode: config.mode,
            on_leave: config.on_leave,
            deadline: Duration::from_millis(config.deadline_ms),
            steps_per_second: config.steps_per_second,
            pages: 0,
            ever_opened: false,
            paused: false,
            held: None,
            pressed: None,
            last_answer: None,
            on_show: None,
            answered: 0,
            advised: 0,
        }
    }

    /// Waiting, running, paused, left or continuing.
    pub fn status(&self) -> Status {
        match (self.pages, self.ever_opened, self.on_leave) {
            (0, false, _) => Status::Waiting,
            (0, true, OnLeave::Pause) => Status::Left,
            (0, true, OnLeave::Continue) => Status::Continuing,
            _ if self.paused => Status::Paused,
            _ => Status::Running,
        }
    }

    /// The pace of real-time mode.
    pub fn steps_per_second(&self) -> f64 {
        self.steps_per_second
    }

    /// Real time or turns.
    pub fn mode(&self) -> HumanMode {
        self.mode
    }

    /// The episode and step on show, if any.
    pub fn on_show(&self) -> Option<(u64, u32)> {
        self.on_show.map(|s| (s.episode, s.step))
    }

    /// A page of the run opened.
    pub fn page_opened(&mut self) {
        self.pages += 1;
        self.ever_opened = true;
    }

    /// A page of the run closed.
    pub fn page_closed(&mut self) {
        self.pages = self.pages.saturating_sub(1);
        if self.pages == 0 {
            self.held = None;
        }
    }

    /// Paused or resumed from a page.
    pub fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
    }

    /// Multiplies the pace by `factor`, within [`HUMAN_PACE_RANGE`].
    pub fn change_pace(&mut self, factor: f64) {
        if factor.is_finite() && factor > 0.0 {
            let (lo, hi) = HUMAN_PACE_RANGE;
            self.steps_per_second = (self.steps_per_second * factor).clamp(lo, hi);
        }
    }

    /// The key held now (`None`: none).
    pub fn key(&mut self, action: Option<u8>, now: Instant) {
        match action {
            Some(a) => {
                if self.held.map(|(h, _)| h) != Some(a) {
                    self.held = Some((a, now));
                }
                self.pressed = Some((a, now));
            }
            None => self.held = None,
        }
    }

    /// A query about `(episode, step)` arrived. Returns true when the step is new to the page
    /// (to be drawn); a repeated query about the step on show keeps its time on show.
    pub fn query(&mut self, episode: u64, step: u32, now: Instant) -> bool {
        match &mut self.on_show {
            Some(s) if s.episode == episode && s.step == step => {
                s.open_since = Some(now);
                false
            }
            _ => {
                self.on_show = Some(OnShow {
                    episode,
                    step,
                    shown_at: now,
                    open_since: Some(now),
                });
                true
            }
        }
    }

    fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.steps_per_second)
    }

    /// When the next step falls due at this pace.
    fn due(&self, shown_at: Instant) -> Instant {
        self.last_answer
            .map_or(shown_at, |t| t + self.period())
            .max(shown_at)
    }

    /// What to do with the open query now; `None`: keep it open (see [`Seat::next_wake`]).
    pub fn decide(&mut self, now: Instant) -> Option<Decision> {
        let show = self.on_show?;
        let open_since = show.open_since?;
        let hold_until = open_since + Duration::from_millis(HUMAN_HOLD_MS);
        let due = self.due(show.shown_at);
        let decision = match self.status() {
            Status::Waiting | Status::Left | Status::Paused => {
                (now >= hold_until).then_some(Decision::Hold)
            }
            Status::Continuing => (now >= due).then_some(Decision::Answer {
                action: None,
                latency_ms: None,
            }),
            Status::Running => match self.mode {
                HumanMode::Realtime => {
                    (now >= due).then(|| self.answer_with(self.held, show.shown_at))
                }
                HumanMode::Turns => {
                    // Each turn takes a press of its own: a key still held from the last turn
                    // does not answer this one.
                    let tapped = self.pressed.filter(|&(_, t)| t >= show.shown_at);
                    match tapped {
                        Some(k) if now >= due => Some(self.answer_with(Some(k), show.shown_at)),
                        _ if now >= show.shown_at + self.deadline => Some(Decision::Answer {
                            action: None,
                            latency_ms: None,
                        }),
                        _ => None,
                    }
                }
            },
        };
        let decision = decision.or((now >= hold_until).then_some(Decision::Hold));
        match decision {
            Some(Decision::Answer { action, .. }) => {
                self.last_answer = Some(now);
                self.on_show = None;
                self.answered += 1;
                self.advised += u64::from(action.is_some());
            }
            Some(Decision::Hold) => {
                if let Some(s) = &mut self.on_show {
                    s.open_since = None;
                }
            }
            None => {}
        }
        decision
    }

    fn answer_with(&self, key: Option<(u8, Instant)>, shown_at: Instant) -> Decision {
        Decision::Answer {
            action: key.map(|(a, _)| a),
            latency_ms: key
                .filter(|&(_, t)| t >= shown_at)
                .map(|(_, t)| (t - shown_at).as_millis().min(u128::from(u32::MAX)) as u32),
        }
    }

    /// The latest time at which [`Seat::decide`] must be called again for an open query (a key
    /// or a page event may decide it sooner).
    pub fn next_wake(&self) -> Option<Instant> {
        let show = self.on_show?;
        let open_since = show.open_since?;
        let mut wake = open_since + Duration::from_millis(HUMAN_HOLD_MS);
        if matches!(self.status(), Status::Running | Status::Continuing) {
            wake = wake.min(self.due(show.shown_at));
            if self.mode == HumanMode::Turns && self.status() == Status::Running {
                wake = wake.min(show.shown_at + self.deadline);
            }
        }
        Some(wake)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn seat(mode: HumanMode, on_leave: OnLeave) -> Seat {
        Seat::new(&HumanConfig {
            mode,
            steps_per_second: 10.0,
            deadline_ms: 1000,
            on_leave,
        })
    }

    #[test]
    fn without_a_page_every_query_is_held_and_nothing_is_answered() {
        let t0 = Instant::now();
        let mut s = seat(HumanMode::Realtime, OnLeave::Pause);
        assert!(s.query(0, 0, t0));
        assert_eq!(s.status(), Status::Waiting);
        assert_eq!(s.decide(t0 + ms(100)), None, "held until the hold runs out");
        assert_eq!(s.decide(t0 + ms(HUMAN_HOLD_MS)), Some(Decision::Hold));
        assert!(!s.query(0, 0, t0 + ms(300)), "the same step again");
        assert_eq!(s.decide(t0 + ms(600)), Some(Decision::Hold));
        assert_eq!(s.answered, 0);
    }

    #[test]
    fn realtime_answers_with_the_held_key_at_the_pace() {
        let t0 = Instant::now();
        let mut s = seat(HumanMode::Realtime, OnLeave::Pause);
        s.page_opened();
        s.query(0, 0, t0);
        assert_eq!(
            s.decide(t0),
            Some(Decision::Answer {
                action: None,
                latency_ms: None
            }),
            "the first step is due at once; no key, no advice"
        );
        s.query(0, 1, t0 + ms(5));
        s.key(Some(1), t0 + ms(40));
        assert_eq!(
            s.next_wake(),
            Some(t0 + ms(100)),
            "due one period after the last answer"
        );
        assert_eq!(s.decide(t0 + ms(60)), None);
        assert_eq!(
            s.decide(t0 + ms(100)),
            Some(Decision::Answer {
                action: Some(1),
                latency_ms: Some(35)
            })
        );
        // Still held: the next step gets it too, with no latency of its own.
        s.query(0, 2, t0 + ms(105));
        assert_eq!(
            s.decide(t0 + ms(200)),
            Some(Decision::Answer {
                action: Some(1),
                latency_ms: None
            })
        );
        s.key(None, t0 + ms(210));
        s.query(0, 3, t0 + ms(215));
        assert_eq!(
            s.decide(t0 + ms(300)),
            Some(Decision::Answer {
                action: None,
                latency_ms: None
            })
        );
        assert_eq!((s.answered, s.advised), (4, 2));
    }

    #[test]
    fn turns_wait_for_a_key_or_the_deadline() {
        let t0 = Instant::now();
        let mut s = seat(HumanMode::Turns, OnLeave::Pause);
        s.page_opened();
        s.query(0, 0, t0);
        assert_eq!(s.decide(t0 + ms(HUMAN_HOLD_MS)), Some(Decision::Hold));
        s.query(0, 0, t0 + ms(260));
        // A tap, released before the next look: it still answers the turn.
        s.key(Some(0), t0 + ms(400));
        s.key(None, t0 + ms(420));
        assert_eq!(
            s.decide(t0 + ms(421)),
            Some(Decision::Answer {
                action: Some(0),
                latency_ms: Some(400)
            }),
            "the latency counts from when the step was first shown"
        );
        s.query(0, 1, t0 + ms(430));
        for k in 0..3 {
            let at = t0 + ms(430 + 250 * k);
            s.query(0, 1, at);
            assert_eq!(s.decide(at + ms(HUMAN_HOLD_MS)), Some(Decision::Hold));
        }
        s.query(0, 1, t0 + ms(1420));
        assert_eq!(
            s.decide(t0 + ms(1430)),
            Some(Decision::Answer {
                action: None,
                latency_ms: None
            }),
            "1000 ms on show without a key"
        );
    }

    #[test]
    fn a_turn_takes_a_press_of_its_own() {
        let t0 = Instant::now();
        let mut s = seat(HumanMode::Turns, OnLeave::Pause);
        s.page_opened();
        s.query(0, 0, t0);
        s.key(Some(1), t0 + ms(50));
        assert!(matches!(
            s.decide(t0 + ms(50)),
            Some(Decision::Answer {
                action: Some(1),
                ..
            })
        ));
        s.query(0, 1, t0 + ms(60));
        assert_eq!(
            s.decide(t0 + ms(200)),
            None,
            "the key is still down, but not pressed again"
        );
        s.key(None, t0 + ms(210));
        s.key(Some(0), t0 + ms(220));
        assert_eq!(
            s.decide(t0 + ms(220)),
            Some(Decision::Answer {
                action: Some(0),
                latency_ms: Some(160)
            })
        );
    }

    #[test]
    fn leaving_pauses_or_continues_without_advice() {
        let t0 = Instant::now();
        let mut paused = seat(HumanMode::Realtime, OnLeave::Pause);
        let mut going = seat(HumanMode::Realtime, OnLeave::Continue);
        for s in [&mut paused, &mut going] {
            s.page_opened();
            s.key(Some(1), t0);
            s.query(0, 0, t0);
            assert!(matches!(
                s.decide(t0),
                Some(Decision::Answer {
                    action: Some(1),
                    ..
                })
            ));
            s.page_closed();
            s.query(0, 1, t0 + ms(10));
        }
        assert_eq!(paused.status(), Status::Left);
        assert_eq!(paused.decide(t0 + ms(300)), Some(Decision::Hold));
        assert_eq!(going.status(), Status::Continuing);
        assert_eq!(
            going.decide(t0 + ms(100)),
            Some(Decision::Answer {
                action: None,
                latency_ms: None
            }),
            "the key let go with the page; the pace goes on"
        );
        // Pause from the page holds; resume goes on.
        let mut s = seat(HumanMode::Realtime, OnLeave::Pause);
        s.page_opened();
        s.set_paused(true);
        s.query(0, 0, t0);
        assert_eq!(s.decide(t0 + ms(HUMAN_HOLD_MS)), Some(Decision::Hold));
        s.set_paused(false);
        s.query(0, 0, t0 + ms(300));
        assert!(matches!(
            s.decide(t0 + ms(300)),
            Some(Decision::Answer { .. })
        ));
    }

    #[test]
    fn the_pace_changes_within_its_range() {
        let mut s = seat(HumanMode::Realtime, OnLeave::Pause);
        s.change_pace(2.0);
        assert_eq!(s.steps_per_second(), 20.0);
        s.change_pace(1e9);
        assert_eq!(s.steps_per_second(), HUMAN_PACE_RANGE.1);
        s.change_pace(f64::NAN);
        assert_eq!(s.steps_per_second(), HUMAN_PACE_RANGE.1);
    }
}
