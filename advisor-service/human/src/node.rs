//! The human node process (`bpa human`): serves the page, answers the advisor's queries about
//! human runs as their seats decide, and stops with the experiment.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;

use bpa_protocol::Keys;
use bpa_protocol::inbox::{LauncherWatch, poll_end};
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::plan::Plan;
use bpa_protocol::rejects::Rejects;

use crate::hub::Shared;

/// How long the node waits, once the session ended, for its pages to be sent the end.
const PAGES_HEAR_THE_END: Duration = Duration::from_millis(300);

/// How `bpa human` serves its page.
pub struct NodeOptions {
    /// Where the page listens.
    pub http: SocketAddr,
    /// The page's token (in its URL).
    pub token: String,
    /// Serve on an address other than loopback.
    pub allow_remote: bool,
    /// End when the launcher goes away (a node started by `bpa run`).
    pub follow_launcher: bool,
    /// The experiment's results folder, which the page names when the session ends.
    pub results: Option<std::path::PathBuf>,
}

/// What the human node says about itself at exit.
#[derive(Debug, Default, serde::Serialize)]
pub struct HumanReport {
    /// Per human run: steps answered and, of those, with advice.
    pub answered: BTreeMap<String, (u64, u64)>,
    /// Rejected messages by `channel/reason`.
    pub rejected: BTreeMap<String, u64>,
    /// Why it stopped.
    pub stop_reason: String,
}

/// Runs the node until `Stop` (or the launcher goes away).
pub fn run(plan: &Plan, session: &zenoh::Session, options: &NodeOptions) -> Result<HumanReport> {
    if plan.human_runs().next().is_none() {
        bail!(
            "experiment `{}` has no human runs: add \"human\" to grid.advisors",
            plan.config.name
        );
    }
    let keys = Keys::new(&plan.config.name)?;
    let shared = Shared::new(plan);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let listener = runtime.block_on(crate::web::bind(
        options.http,
        options.allow_remote,
        "the human page",
    ))?;
    let bound = listener.local_addr()?;
    let app = crate::page::router(shared.clone(), &options.token);
    runtime.spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            tracing::error!("the human page's server stopped: {e}");
        }
    });
    let driver = shared.clone();
    runtime.spawn(async move {
        loop {
            let wake = driver.drive();
            tokio::select! {
                () = driver.wake.notified() => {}
                () = tokio::time::sleep_until(wake.into()) => {}
            }
        }
    });
    let mut queryables = Vec::new();
    for (slot, run) in plan.human_runs().enumerate() {
        let s = shared.clone();
        let key = keys.run_channel(&run.name, Channel::Human);
        let q = session
            .declare_queryable(&key)
            .callback(move |query| s.on_query(slot, query))
            .wait()
            .map_err(|e| anyhow!("declaring {key}: {e}"))?;
        queryables.push(q);
    }
    let control = session
        .declare_subscriber(keys.control())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow!("subscribing to control: {e}"))?;
    let mut launcher = LauncherWatch::declare(session, &keys, options.follow_launcher)
        .map_err(|e| anyhow!("watching the launcher: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Role::Human))
        .wait()
        .map_err(|e| anyhow!("declaring the human node's token: {e}"))?;
    let url = crate::web::url(bound, &options.token);
    tracing::info!("human node ready: {url}");
    bpa_protocol::errln!("advise the human runs at {url}");
    let mut rejects = Rejects::default();
    let stop_reason = loop {
        if let Some((reason, _)) = poll_end(&control, &mut rejects) {
            break reason;
        }
        if let Some(reason) = launcher.gone() {
            break reason;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    drop(queryables);
    // The pages hear how the session ended before the sockets close with the server.
    let results = options.results.as_ref().map(|p| p.display().to_string());
    shared.end(
        stop_reason == bpa_protocol::messages::EVERY_RUN_FINISHED,
        &stop_reason,
        results.as_deref(),
    );
    std::thread::sleep(PAGES_HEAR_THE_END);
    runtime.shutdown_timeout(Duration::from_millis(500));
    let hub = shared.lock();
    let mut rejected = rejects.to_map();
    for (k, v) in hub.rejects.to_map() {
        *rejected.entry(k).or_default() += v;
    }
    Ok(HumanReport {
        answered: hub
            .runs
            .iter()
            .map(|r| (r.name.clone(), (r.seat.answered, r.seat.advised)))
            .collect(),
        rejected,
        stop_reason,
    })
}
