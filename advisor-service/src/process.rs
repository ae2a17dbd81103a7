//! The advisor process: fits the generalisation model, then answers the advice queries of
//! every advised run of the plan from a zenoh queryable.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::query::Query;

use bpa_protocol::inbox::{LauncherWatch, poll_rollbacks};
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::plan::{AgentKind, Plan, PprStores};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::shards::Shard;
use bpa_protocol::{Keys, encode};

use bpa_envs::expert::{expert_of, expert_visits};

use crate::desk::{Desk, SharedDesk, lock};
use crate::fit::{ClusterCount, fit_generalisation, project};
use crate::kmeans::Elbow;
use crate::metrics_outbox::{METRICS_EVERY, MetricsOutbox};
use crate::oracle::Oracle;
use crate::ppr::PprTable;
use crate::ppr_outbox::PprOutbox;
use crate::profile::Profile;
use crate::service::{AdvisorCore, RunAdvisor, Stored};

/// Seed of the oracle's state visits and of k-means (one model per experiment).
const FIT_SEED: u64 = 0;

/// What the advisor fitted, for the results folder.
pub struct Fitted {
    /// The k-means model.
    pub clusters: crate::kmeans::Clusters,
    /// The elbow curve, when k came from it.
    pub curve: Option<Elbow>,
    /// The oracle-visited states the model was fitted on, on its features (`n × dim`, flat).
    pub states: Vec<f64>,
    /// Names of those features.
    pub feature_names: Vec<String>,
}

/// The oracle the advisor of `plan` judges states with: the environment's expert, or a
/// checkpoint policy where the advisor's view is the observation. `bpa report` asks it about the
/// states of PPR reuses (the PPR accuracy), long after the runs.
pub fn oracle_of(plan: &Plan) -> Result<Oracle> {
    let a = &plan.config.advice;
    let env = &plan.config.env;
    if a.oracle == "expert" {
        return Ok(Oracle::Expert(expert_of(env)?));
    }
    if !env.kind.view_is_observation() {
        bail!(
            "advice.oracle: {kind}'s advisor sees another view than its agent observes, so its \
             oracle is its expert (`expert`), not a policy",
            kind = env.kind.name()
        );
    }
    let shape = bpa_qnet::NetShape::mlp(env.obs_dim(), a.oracle_hidden.clone(), env.num_actions());
    Oracle::from_checkpoint(std::path::Path::new(&a.oracle), &shape)
        .map_err(|e| anyhow!("advice.oracle: {e}"))
}

/// Builds the advisor for every advised run of `plan`: the fitted clusters and one
/// [`RunAdvisor`] per run. With `fitted`, a model saved by an earlier advisor of the experiment
/// (a restart), that model is taken instead of a new fit.
pub fn build(
    plan: &Plan,
    fitted: Option<crate::kmeans::Clusters>,
) -> Result<(AdvisorCore, Fitted)> {
    let c = &plan.config;
    let a = &c.advice;
    let view_names = c.env.advisor_view_names();
    let view_dim = view_names.len();
    let started = std::time::Instant::now();
    let oracle = oracle_of(plan)?;
    let views = expert_visits(
        expert_of(&c.env)?.as_ref(),
        &c.env,
        a.fit_states,
        a.fit_noise,
        FIT_SEED,
    )?;
    let visited = started.elapsed();
    let features = c.cluster_features();
    let states = project(&views, view_dim, &features);
    let count = if a.clusters > 0 {
        ClusterCount::Fixed(a.clusters as usize)
    } else {
        ClusterCount::Elbow {
            k_max: a.elbow_k_max as usize,
        }
    };
    let (clusters, curve) = match fitted {
        Some(c) if c.dim == features.len() => (c, None),
        Some(c) => bail!(
            "the saved cluster model has {} features, advice.cluster_features {}",
            c.dim,
            features.len()
        ),
        None => fit_generalisation(&states, features.len(), count, FIT_SEED)?,
    };
    tracing::info!(
        states = states.len() / features.len().max(1),
        k = clusters.k(),
        oracle_seconds = visited.as_secs_f64(),
        fit_seconds = (started.elapsed() - visited).as_secs_f64(),
        "k-means model ready"
    );
    let mut core = AdvisorCore::new(view_dim, c.env.num_actions(), clusters.clone(), oracle)
        .with_features(features.clone());
    // `[grid] clusters`: one more model per k, fitted on the same states with the same seed.
    for &k in &c.grid.clusters {
        let count = if k > 0 {
            ClusterCount::Fixed(k as usize)
        } else {
            ClusterCount::Elbow {
                k_max: a.elbow_k_max as usize,
            }
        };
        let (model, _) = fit_generalisation(&states, features.len(), count, FIT_SEED)?;
        core = core.with_model(k, model);
    }
    let stored = match a.ppr_stores {
        PprStores::Given => Stored::Given,
        PprStores::Oracle => Stored::Oracle,
    };
    for run in plan.runs.iter().filter(|r| r.agent != AgentKind::Baseline) {
        let profile =
            if run.is_human() {
                None
            } else {
                Some(Profile::named(&run.advisor).ok_or_else(|| {
                    anyhow!("run {}: unknown advisor `{}`", run.name, run.advisor)
                })?)
            };
        let ppr = run
            .agent
            .keeps_advice()
            .then(|| PprTable::new(a.ppr_initial, run.ppr_decay_of(a)));
        core.serve(
            run.index,
            RunAdvisor::new(profile, ppr, stored, run.seed).on_clusters(run.clusters),
        );
    }
    Ok((
        core,
        Fitted {
            clusters,
            curve,
            states,
            feature_names: features
                .iter()
                .map(|&f| view_names[f].to_string())
                .collect(),
        },
    ))
}

/// What the advisor says about itself at exit.
#[derive(Debug, Default, serde::Serialize)]
pub struct AdvisorReport {
    /// Queries answered.
    pub queries: u64,
    /// States asked about, per run index (every query of an admitted lease).
    pub asked: BTreeMap<u32, u64>,
    /// Human runs' steps a person answered (with advice or without).
    pub human_answers: u64,
    /// PPR updates published (each run's changes merged over `PPR_PUBLISH_EVERY`).
    pub ppr_updates: u64,
    /// Run checkpoints written.
    pub checkpoints: u64,
    /// Runs taken back to a checkpoint because their actor died.
    pub rollbacks: u64,
    /// Rejected messages by `channel/reason`.
    pub rejected: BTreeMap<String, u64>,
    /// Why it stopped.
    pub stop_reason: String,
}

/// How often the PPR changes of each persistent run are published, merged (actors' replicas
/// are a fallback for steps without a reply, so a few milliseconds' lag costs nothing).
const PPR_PUBLISH_EVERY: Duration = Duration::from_millis(20);

/// Answers advice queries until `Stop` (or the launcher goes away, with `follow_launcher`),
/// saving runs at their checkpoint boundaries with `saving`. Advice rounds are answered on
/// zenoh's thread (`crate::desk`); this thread takes queries on one run's key (human runs),
/// control, the cluster model's queries, and publishes the PPR changes.
pub fn run(
    plan: &Plan,
    session: &zenoh::Session,
    mut core: AdvisorCore,
    shard: Shard,
    follow_launcher: bool,
    saving: Option<crate::saving::Saving>,
    resume: &bpa_protocol::checkpoint::ResumePoints,
) -> Result<AdvisorReport> {
    core.keep_shard(shard);
    let keys = Keys::new(&plan.config.name)?;
    // The experiment's model, and one per k of a `[grid] clusters` axis (`?k=`).
    let mut cluster_models = BTreeMap::new();
    let own = core
        .cluster_model(None)
        .ok_or_else(|| anyhow!("the advisor has no cluster model"))?;
    cluster_models.insert(None, encode(&own)?);
    for &k in &plan.config.grid.clusters {
        if let Some(model) = core.cluster_model(Some(k)) {
            cluster_models.insert(Some(k), encode(&model)?);
        }
    }
    let ppr = PprOutbox::declare(session, &keys, plan, |run| core.serves(run))?;
    let mut metrics = MetricsOutbox::declare(session, &keys, plan, |run| core.serves(run))?;
    let desk: SharedDesk = Arc::new(Mutex::new(Desk::new(
        plan,
        session,
        keys.clone(),
        core,
        saving,
        resume,
    )));
    let (tx, incoming) = std::sync::mpsc::sync_channel(1024);
    // One queryable for every run's key (a human run's queries come there); a query about
    // another advisor shard's run is left to that shard (`Desk::on_run_query`).
    let _queries = session
        .declare_queryable(keys.all_runs(Channel::Advice))
        .callback(move |q| {
            let _ = tx.send(q);
        })
        .wait()
        .map_err(|e| anyhow!("declaring the advice queryable: {e}"))?;
    let round_desk = desk.clone();
    let rounds = session
        .declare_queryable(keys.advice_round(shard.index))
        .callback(move |q| crate::desk::serve_round(&round_desk, q))
        .wait()
        .map_err(|e| anyhow!("declaring the advice-round queryable: {e}"))?;
    // Every shard fits the same model (the fit is seeded); shard 0 serves it.
    let cluster_queries = match shard.index {
        0 => Some(
            session
                .declare_queryable(keys.clusters())
                .with(FifoChannel::new(64))
                .wait()
                .map_err(|e| anyhow!("declaring the clusters queryable: {e}"))?,
        ),
        _ => None,
    };
    let control = session
        .declare_subscriber(keys.control())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow!("subscribing to control: {e}"))?;
    let mut launcher = LauncherWatch::declare(session, &keys, follow_launcher)
        .map_err(|e| anyhow!("watching the launcher: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive_shard(Role::Advisor, shard.index))
        .wait()
        .map_err(|e| anyhow!("declaring the advisor token: {e}"))?;
    tracing::info!(shard = %shard, "advisor ready");
    // What this thread refused (cluster queries, control, PPR updates that did not encode).
    let mut rejects = Rejects::default();
    let mut rollbacks = Vec::new();
    let mut ppr_updates = 0;
    let stop_reason = loop {
        if let Some(reason) = poll_rollbacks(&control, &mut rejects, &mut rollbacks) {
            break reason;
        }
        let (due, wait, scalars) = {
            let mut desk = lock(&desk);
            if let Some(e) = desk.failed.take() {
                return Err(e);
            }
            for (run, episode, lease) in rollbacks.drain(..) {
                desk.roll_back(run, episode, lease)?;
            }
            desk.poll_human()?;
            // Waiting on a person: look at their answers every millisecond.
            let wait = Duration::from_millis(if desk.waits_on_a_person() { 1 } else { 5 });
            let scalars = match metrics.due(METRICS_EVERY) {
                true => metrics.changed(desk.core()),
                false => Vec::new(),
            };
            (desk.ppr.take_due(PPR_PUBLISH_EVERY), wait, scalars)
        };
        ppr_updates += ppr.publish(due, &mut rejects)?;
        metrics.publish(scalars)?;
        if let Some(reason) = launcher.gone() {
            break reason;
        }
        while let Some(Ok(Some(q))) = cluster_queries.as_ref().map(|c| c.try_recv()) {
            answer_clusters(&q, &cluster_models, &mut rejects);
        }
        match incoming.recv_timeout(wait) {
            Ok(query) => lock(&desk).on_run_query(query)?,
            Err(_) => continue,
        }
    };
    // No round is answered after this: what the desk queued is all there is.
    drop(rounds);
    let mut desk = lock(&desk);
    if let Some(e) = desk.failed.take() {
        return Err(e);
    }
    let due = desk.ppr.take_due(Duration::ZERO);
    ppr_updates += ppr.publish(due, &mut rejects)?;
    if metrics.due(Duration::ZERO) {
        let last = metrics.changed(desk.core());
        metrics.publish(last)?;
    }
    let mut report = std::mem::take(&mut desk.report);
    rejects.absorb(std::mem::take(&mut desk.rejects));
    report.ppr_updates += ppr_updates;
    report.rejected = rejects.to_map();
    report.stop_reason = stop_reason;
    Ok(report)
}

/// Answers a query for the cluster model (`?k=` names a `[grid] clusters` model).
fn answer_clusters(q: &Query, models: &BTreeMap<Option<u32>, Vec<u8>>, rejects: &mut Rejects) {
    let k = q
        .parameters()
        .get(bpa_protocol::keys::CLUSTERS_K)
        .map(|v| v.parse::<u32>().ok());
    let Some(model) = k.map_or(models.get(&None), |k| k.and_then(|k| models.get(&Some(k)))) else {
        let key = q.key_expr().as_str().to_string();
        rejects.reject(
            "clusters",
            &key,
            Reason::Refused,
            &format!("no model for `{}`", q.parameters()),
        );
        return;
    };
    if let Err(e) = q.reply(q.key_expr().clone(), model.clone()).wait() {
        tracing::warn!("replying with the cluster model: {e}");
    }
}
