//! The human node's shared state: one [`Seat`] per human run, the advisor's open query of the
//! step on show, and the pages watching each run. Zenoh callbacks and WebSocket tasks change it
//! under one lock and wake the driver, which answers queries as their seats decide.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::sync::{Notify, mpsc};
use zenoh::Wait;
use zenoh::query::Query;

use bpa_protocol::encode;
use bpa_protocol::messages::{HumanAnswer, HumanQuery, f32s_of};
use bpa_protocol::plan::{EnvKind, Plan};
use bpa_protocol::rejects::{Reason, Rejects};

use crate::seat::{Decision, Seat};

/// A page's outbox: JSON texts to send it.
pub type PageTx = mpsc::UnboundedSender<String>;

/// One human run on the node.
pub struct RunSlot {
    /// The run's index in the plan.
    pub index: u32,
    /// The run's name.
    pub name: String,
    /// Its pace, keys and pages.
    pub seat: Seat,
    /// The advisor's query about the step on show, while open.
    open: Option<(Query, HumanQuery)>,
    /// The step on show as the page draws it, for pages that open later.
    frame: Option<String>,
    /// Steps the person advised the oracle's own action on (their accuracy's numerator).
    pub agreed: u64,
    /// How the session ended, for pages that open before the node exits.
    ended: Option<String>,
    pages: Vec<(u64, PageTx)>,
}

impl RunSlot {
    /// The page's status line of this run.
    pub fn status_json(&self, env: EnvKind) -> serde_json::Value {
        let (episode, step) = self
            .seat
            .on_show()
            .map_or((None, None), |(e, s)| (Some(e), Some(s)));
        serde_json::json!({
            "type": "status",
            "run": self.name,
            "env": env.name(),
            "status": self.seat.status(),
            "mode": self.seat.mode(),
            "steps_per_second": self.seat.steps_per_second(),
            "answered": self.seat.answered,
            "advised": self.seat.advised,
            "episode": episode,
            "step": step,
        })
    }

    /// What the page shows when the session ends: whether every run finished (else the
    /// experiment stopped early, `reason` says why), the person's figures as the report counts
    /// them, and the results folder.
    pub fn end_json(
        &self,
        finished: bool,
        reason: &str,
        results: Option<&str>,
    ) -> serde_json::Value {
        serde_json::json!({
            "type": "end",
            "run": self.name,
            "finished": finished,
            "reason": reason,
            "answered": self.seat.answered,
            "advised": self.seat.advised,
            "agreed": self.agreed,
            "results": results,
        })
    }

    fn tell_pages(&mut self, text: &str) {
        self.pages
            .retain(|(_, tx)| tx.send(text.to_string()).is_ok());
    }
}

/// Everything the node's threads share, behind one lock.
pub struct Hub {
    /// The experiment's environment (how the page draws a state).
    pub env: EnvKind,
    /// The human runs, in plan order.
    pub runs: Vec<RunSlot>,
    /// Messages refused, by channel and reason.
    pub rejects: Rejects,
    next_page: u64,
}

/// The hub and the driver's wake-up call.
pub struct Shared {
    hub: Mutex<Hub>,
    /// Woken whenever a seat may answer (a key, a page opened or closed, a pace change).
    pub wake: Notify,
}

impl Shared {
    /// The hub of `plan`'s human runs, no page open.
    pub fn new(plan: &Plan) -> Arc<Self> {
        let runs = plan
            .human_runs()
            .map(|r| RunSlot {
                index: r.index,
                name: r.name.clone(),
                seat: Seat::new(&plan.config.human),
                open: None,
                frame: None,
                agreed: 0,
                ended: None,
                pages: Vec::new(),
            })
            .collect();
        Arc::new(Shared {
            hub: Mutex::new(Hub {
                env: plan.config.env.kind,
                runs,
                rejects: Rejects::default(),
                next_page: 0,
            }),
            wake: Notify::new(),
        })
    }

    /// The hub, even if a panicking holder poisoned the lock (its state stays usable).
    pub fn lock(&self) -> MutexGuard<'_, Hub> {
        self.hub.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// An advisor's query about a step of run `slot` (from the zenoh callback).
    pub fn on_query(&self, slot: usize, query: Query) {
        let now = Instant::now();
        let mut hub = self.lock();
        let key = query.key_expr().as_str().to_string();
        let decoded = match query.payload() {
            Some(p) => bpa_protocol::decode::<HumanQuery>(&p.to_bytes())
                .map_err(|e| (Reason::Decode(e.label()), e.to_string())),
            None => Err((Reason::Empty, "a query without a payload".to_string())),
        };
        let q = match decoded {
            Ok(q) if q.run == hub.runs[slot].index => q,
            Ok(q) => {
                let detail = format!("message says run {}", q.run);
                hub.rejects
                    .reject("human", &key, Reason::RunMismatch, &detail);
                return;
            }
            Err((reason, detail)) => {
                hub.rejects.reject("human", &key, reason, &detail);
                return;
            }
        };
        let run = &mut hub.runs[slot];
        if run.seat.query(q.shown.episode, q.shown.step, now) {
            let frame = frame_json(&q).to_string();
            run.tell_pages(&frame);
            run.frame = Some(frame);
        }
        run.open = Some((query, q));
        drop(hub);
        self.wake.notify_one();
    }

    /// A page opened on run `slot`: it gets the step on show and the status.
    pub fn page_opened(&self, slot: usize, tx: PageTx) -> u64 {
        let mut hub = self.lock();
        let id = hub.next_page;
        hub.next_page += 1;
        let env = hub.env;
        let run = &mut hub.runs[slot];
        run.seat.page_opened();
        if let Some(f) = &run.frame {
            let _ = tx.send(f.clone());
        }
        run.pages.push((id, tx));
        let status = run.status_json(env).to_string();
        run.tell_pages(&status);
        if let Some(end) = run.ended.clone() {
            run.tell_pages(&end);
        }
        drop(hub);
        self.wake.notify_one();
        id
    }

    /// Page `id` of run slot `slot` closed.
    pub fn page_closed(&self, slot: usize, id: u64) {
        let mut hub = self.lock();
        let env = hub.env;
        let run = &mut hub.runs[slot];
        run.pages.retain(|(p, _)| *p != id);
        run.seat.page_closed();
        let status = run.status_json(env).to_string();
        run.tell_pages(&status);
        drop(hub);
        self.wake.notify_one();
    }

    /// Changes a page asks for: applied under the lock, then the status goes to every page.
    pub fn from_page(&self, slot: usize, change: impl FnOnce(&mut Seat, Instant)) {
        let mut hub = self.lock();
        let env = hub.env;
        let run = &mut hub.runs[slot];
        change(&mut run.seat, Instant::now());
        let status = run.status_json(env).to_string();
        run.tell_pages(&status);
        drop(hub);
        self.wake.notify_one();
    }

    /// The session is over: every page of every run is told how it ended
    /// ([`RunSlot::end_json`]), and so is any page that opens before the node exits.
    pub fn end(&self, finished: bool, reason: &str, results: Option<&str>) {
        let mut hub = self.lock();
        for run in &mut hub.runs {
            let end = run.end_json(finished, reason, results).to_string();
            run.tell_pages(&end);
            run.ended = Some(end);
        }
    }

    /// Answers what the seats decided (outside the lock: zenoh is never called under it);
    /// returns when to look again.
    pub fn drive(&self) -> Instant {
        let now = Instant::now();
        let mut replies = Vec::new();
        let mut hub = self.lock();
        let env = hub.env;
        let mut wake = now + Duration::from_secs(1);
        for run in &mut hub.runs {
            if run.open.is_some()
                && let Some(decision) = run.seat.decide(now)
                && let Some((query, q)) = run.open.take()
            {
                let (held, action, latency_ms) = match decision {
                    Decision::Hold => (true, None, None),
                    Decision::Answer { action, latency_ms } => (false, action, latency_ms),
                };
                run.agreed += u64::from(action.is_some_and(|a| a == q.oracle));
                let answer = HumanAnswer {
                    run: q.run,
                    episode: q.shown.episode,
                    step: q.shown.step,
                    held,
                    action,
                    latency_ms,
                };
                match encode(&answer) {
                    Ok(bytes) => replies.push((query, bytes)),
                    Err(e) => tracing::warn!("encoding an answer for {}: {e}", run.name),
                }
                if !held {
                    let status = run.status_json(env).to_string();
                    run.tell_pages(&status);
                }
            }
            if run.open.is_some()
                && let Some(t) = run.seat.next_wake()
            {
                wake = wake.min(t);
            }
        }
        drop(hub);
        for (query, bytes) in replies {
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).wait() {
                tracing::warn!("answering on {}: {e}", query.key_expr());
            }
        }
        wake
    }
}

/// The step as the page draws it.
fn frame_json(q: &HumanQuery) -> serde_json::Value {
    serde_json::json!({
        "type": "frame",
        "episode": q.shown.episode,
        "step": q.shown.step,
        "reward": q.shown.reward,
        "epsilon": q.shown.epsilon,
        "greedy": q.shown.greedy,
        "touching": q.shown.touching,
        "state": f32s_of(&q.state).unwrap_or_default(),
        "frame": base64(&q.shown.frame),
    })
}

/// Standard base64 with padding (the page decodes it with `atob`).
pub fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [
            chunk[0],
            *chunk.get(1).unwrap_or(&0),
            *chunk.get(2).unwrap_or(&0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for i in 0..4 {
            if i <= chunk.len() {
                out.push(ABC[(n >> (18 - 6 * i) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn base64_matches_the_standard_alphabet_and_padding() {
        assert_eq!(super::base64(b""), "");
        assert_eq!(super::base64(b"f"), "Zg==");
        assert_eq!(super::base64(b"fo"), "Zm8=");
        assert_eq!(super::base64(b"foo"), "Zm9v");
        assert_eq!(super::base64(&[255, 0, 128, 7]), "/wCABw==");
    }
}
