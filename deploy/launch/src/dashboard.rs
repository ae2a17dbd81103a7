//! `bpa run --dashboard ADDR`: a live page of every run's progress and average-100 curve, every
//! process and its state, and the rejected-message counts. The page polls `GET /api/status`
//! (documented in docs/ARCHITECTURE.md), behind the same kind of token as the human page.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};

use anyhow::{Context, Result};
use axum::Router;
use axum::extract::{Query, State};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use serde::{Deserialize, Serialize};

use bpa_human::web::{bind, forbidden, token_ok, url};
use bpa_protocol::plan::Plan;

const PAGE: &str = include_str!("../assets/dashboard.html");
/// Points of a run's curve the endpoint returns at most (evenly thinned beyond).
pub const CURVE_POINTS: usize = 500;

/// One run on the dashboard.
#[derive(Debug, Clone, Serialize)]
pub struct RunRow {
    /// The run's name.
    pub run: String,
    /// Its agent kind.
    pub agent: String,
    /// Its advisor profile.
    pub advisor: String,
    /// Its seed.
    pub seed: u64,
    /// Recorded episodes it plays.
    pub episodes: u64,
    /// Recorded episodes it has played.
    pub episodes_done: u64,
    /// Average-100 reward after each recorded episode (thinned to [`CURVE_POINTS`]).
    pub average_100: Vec<f64>,
    /// Every episode in, or solved early.
    pub done: bool,
}

/// One child process on the dashboard.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessRow {
    /// Its name (`learner`, `actor-0`, …).
    pub role: String,
    /// `running`, `exited` (successfully), or `failed: <status>`.
    pub state: String,
}

/// What `GET /api/status` returns.
#[derive(Debug, Clone, Serialize)]
pub struct Board {
    /// The experiment's name.
    pub experiment: String,
    /// The average-100 reward that counts as solved.
    pub solved_at: f64,
    /// Seconds since the launcher started.
    pub wall_seconds: f64,
    /// Every run, in plan order.
    pub runs: Vec<RunRow>,
    /// Every child process started.
    pub processes: Vec<ProcessRow>,
    /// The launcher's rejected messages by `channel/reason` (each child reports its own at exit).
    pub rejected: BTreeMap<String, u64>,
}

/// The board the launcher keeps current, shared with the page's server.
#[derive(Clone)]
pub struct Shared {
    board: Arc<Mutex<Board>>,
    started: std::time::Instant,
}

impl Shared {
    /// A board of `plan`'s runs, none started.
    pub fn new(plan: &Plan) -> Self {
        let runs = plan
            .runs
            .iter()
            .map(|r| RunRow {
                run: r.name.clone(),
                agent: r.agent.name().to_string(),
                advisor: r.advisor.clone(),
                seed: r.seed,
                episodes: plan.config.episodes,
                episodes_done: 0,
                average_100: Vec::new(),
                done: false,
            })
            .collect();
        Shared {
            board: Arc::new(Mutex::new(Board {
                experiment: plan.config.name.clone(),
                solved_at: plan.config.solved_at,
                wall_seconds: 0.0,
                runs,
                processes: Vec::new(),
                rejected: BTreeMap::new(),
            })),
            started: std::time::Instant::now(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Board> {
        self.board.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A recorded episode of run `index` ended with this running average.
    pub fn episode(&self, index: usize, average_100: f64, done: bool) {
        let mut b = self.lock();
        if let Some(r) = b.runs.get_mut(index) {
            r.episodes_done += 1;
            r.average_100.push(average_100);
            r.done = done;
        }
    }

    /// Sets the state of the process `role`, adding it when new.
    pub fn process(&self, role: &str, state: String) {
        let mut b = self.lock();
        match b.processes.iter_mut().find(|p| p.role == role) {
            Some(p) => p.state = state,
            None => b.processes.push(ProcessRow {
                role: role.to_string(),
                state,
            }),
        }
    }

    /// Replaces the launcher's rejected-message counts.
    pub fn rejected(&self, counts: BTreeMap<String, u64>) {
        self.lock().rejected = counts;
    }

    /// The board as the endpoint returns it.
    pub fn snapshot(&self) -> Board {
        let mut b = self.lock().clone();
        b.wall_seconds = self.started.elapsed().as_secs_f64();
        for r in &mut b.runs {
            let n = r.average_100.len();
            if n > CURVE_POINTS {
                r.average_100 = (0..CURVE_POINTS)
                    .map(|i| r.average_100[i * (n - 1) / (CURVE_POINTS - 1)])
                    .collect();
            }
        }
        b
    }
}

#[derive(Deserialize)]
struct Params {
    token: Option<String>,
}

#[derive(Clone)]
struct App {
    shared: Shared,
    token: Arc<str>,
}

/// Serves the dashboard on its own thread until the process ends; returns its URL.
pub fn serve(shared: Shared, addr: SocketAddr, token: &str, allow_remote: bool) -> Result<String> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the dashboard's runtime")?;
    let listener = runtime.block_on(bind(addr, allow_remote, "the dashboard"))?;
    let bound = listener.local_addr()?;
    let app = Router::new()
        .route("/", get(page))
        .route("/api/status", get(status))
        .with_state(App {
            shared,
            token: token.into(),
        });
    std::thread::Builder::new()
        .name("dashboard".into())
        .spawn(move || {
            runtime.block_on(async move {
                if let Err(e) = axum::serve(listener, app).await {
                    tracing::error!("the dashboard's server stopped: {e}");
                }
            });
        })
        .context("starting the dashboard's thread")?;
    Ok(url(bound, token))
}

async fn page(State(app): State<App>, Query(p): Query<Params>) -> Response {
    if !token_ok(&app.token, p.token.as_deref()) {
        return forbidden();
    }
    Html(PAGE).into_response()
}

async fn status(State(app): State<App>, Query(p): Query<Params>) -> Response {
    if !token_ok(&app.token, p.token.as_deref()) {
        return forbidden();
    }
    axum::Json(app.shared.snapshot()).into_response()
}
