//! The advisor process: fits the generalisation model, then answers the advice queries of
//! every advised run of the plan from a zenoh queryable.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::query::Query;

use bpa_protocol::inbox::{LauncherWatch, poll_rollbacks};
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::messages::{AdviceQuery, AdviceReply, AdviceRound, AdviceRoundReply};
use bpa_protocol::plan::{AgentKind, Plan, PprStores};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, decode, encode};

use bpa_envs::navigation::Layout;
use bpa_protocol::plan::EnvKind;

use crate::fit::{
    ClusterCount, cartpole_oracle_states, fit_generalisation, navigation_oracle_views, project,
};
use crate::human_relay::{HumanRelay, Outcome, publish_record};
use crate::kmeans::Elbow;
use crate::oracle::Oracle;
use crate::planner::Planner;
use crate::ppr::PprTable;
use crate::profile::Profile;
use crate::service::{AdvisorCore, RunAdvisor, Stored};

/// Seed of the oracle's state visits and of k-means (one model per experiment).
const FIT_SEED: u64 = 0;

/// What the advisor fitted, for the results folder.
pub struct Fitted {
    pub clusters: crate::kmeans::Clusters,
    /// The elbow curve, when k came from it.
    pub curve: Option<Elbow>,
    /// The oracle-visited states the model was fitted on, on its features (`n × dim`, flat).
    pub states: Vec<f64>,
    /// Names of those features.
    pub feature_names: Vec<String>,
}

/// The oracle the advisor of `plan` judges states with: the scripted CartPole expert or a
/// checkpoint policy, the navigation planner. `bpa report` asks it about the states of PPR
/// reuses (the PPR accuracy), long after the runs.
pub fn oracle_of(plan: &Plan) -> Result<Oracle> {
    let c = &plan.config;
    match c.env.kind {
        EnvKind::Cartpole => cartpole_oracle(plan),
        EnvKind::Navigation => {
            if c.advice.oracle != "expert" {
                bail!("advice.oracle: navigation's oracle is the planner (`expert`)");
            }
            let layout = Layout::load(&c.env.layout).map_err(|e| anyhow!("env.layout: {e}"))?;
            Ok(Oracle::Planner(Planner::new(&layout)))
        }
    }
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
    let (views, oracle) = match c.env.kind {
        EnvKind::Cartpole => (
            cartpole_oracle_states(
                a.fit_states,
                a.fit_noise,
                c.env.angle_threshold_deg,
                c.env.max_steps,
                FIT_SEED,
            ),
            cartpole_oracle(plan)?,
        ),
        EnvKind::Navigation => {
            let layout = Layout::load(&c.env.layout).map_err(|e| anyhow!("env.layout: {e}"))?;
            let views = navigation_oracle_views(
                &layout,
                a.fit_states,
                a.fit_noise,
                c.env.max_steps,
                FIT_SEED,
            );
            if a.oracle != "expert" {
                bail!("advice.oracle: navigation's oracle is the planner (`expert`)");
            }
            (views, Oracle::Planner(Planner::new(&layout)))
        }
    };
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

/// The CartPole oracle the experiment names: the scripted expert or a checkpoint.
fn cartpole_oracle(plan: &Plan) -> Result<Oracle> {
    let a = &plan.config.advice;
    if a.oracle == "expert" {
        return Ok(Oracle::Expert);
    }
    let env = &plan.config.env;
    let shape = bpa_qnet::NetShape::mlp(env.obs_dim(), a.oracle_hidden.clone(), env.num_actions());
    Oracle::from_checkpoint(std::path::Path::new(&a.oracle), &shape)
        .map_err(|e| anyhow!("advice.oracle: {e}"))
}

#[derive(Debug, Default, serde::Serialize)]
pub struct AdvisorReport {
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
    pub rejected: BTreeMap<String, u64>,
    pub stop_reason: String,
}

/// A query that came in, by the queryable it came on.
enum Incoming {
    /// On one run's advice key: a human run's (or any run's, from an older actor).
    Run(Query),
    /// An advice round: every simulated advised run of one actor process.
    Round(Query),
}

/// How often the PPR changes of each persistent run are published, merged (actors' replicas
/// are a fallback for steps without a reply, so a few milliseconds' lag costs nothing).
const PPR_PUBLISH_EVERY: Duration = Duration::from_millis(20);

/// Answers advice queries until `Stop` (or the launcher goes away, with `follow_launcher`),
/// saving runs at their checkpoint boundaries with `saving`.
pub fn run(
    plan: &Plan,
    session: &zenoh::Session,
    core: AdvisorCore,
    follow_launcher: bool,
    saving: Option<crate::saving::Saving>,
    resume: &bpa_protocol::checkpoint::ResumePoints,
) -> Result<AdvisorReport> {
    let keys = Keys::new(&plan.config.name).map_err(anyhow::Error::msg)?;
    let (tx, incoming) = std::sync::mpsc::sync_channel(1024);
    let round_tx = tx.clone();
    let _queries = session
        .declare_queryable(keys.all_runs(Channel::Advice))
        .callback(move |q| {
            let _ = tx.send(Incoming::Run(q));
        })
        .wait()
        .map_err(|e| anyhow!("declaring the advice queryable: {e}"))?;
    let _rounds = session
        .declare_queryable(keys.advice_round())
        .callback(move |q| {
            let _ = round_tx.send(Incoming::Round(q));
        })
        .wait()
        .map_err(|e| anyhow!("declaring the advice-round queryable: {e}"))?;
    let cluster_queries = session
        .declare_queryable(keys.clusters())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow!("declaring the clusters queryable: {e}"))?;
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
    let control = session
        .declare_subscriber(keys.control())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow!("subscribing to control: {e}"))?;
    let mut launcher = LauncherWatch::declare(session, &keys, follow_launcher)
        .map_err(|e| anyhow!("watching the launcher: {e}"))?;
    let mut desk = Desk {
        plan,
        session,
        keys: keys.clone(),
        index_of: plan
            .runs
            .iter()
            .map(|r| (r.name.clone(), r.index))
            .collect(),
        // Per run: the lease whose queries count (a roll-back moves it on).
        leases: plan
            .runs
            .iter()
            .map(|r| (r.index, resume.lease_of(&r.name)))
            .collect(),
        core,
        saving,
        relay: HumanRelay::default(),
        ppr: crate::ppr_outbox::PprOutbox::declare(session, &keys, plan)?,
        rejects: Rejects::default(),
        report: AdvisorReport::default(),
    };
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Role::Advisor))
        .wait()
        .map_err(|e| anyhow!("declaring the advisor token: {e}"))?;
    tracing::info!("advisor ready");
    let mut rollbacks = Vec::new();
    loop {
        if let Some(reason) = poll_rollbacks(&control, &mut desk.rejects, &mut rollbacks) {
            desk.report.stop_reason = reason;
            break;
        }
        for (run, episode, lease) in rollbacks.drain(..) {
            desk.roll_back(run, episode, lease)?;
        }
        if let Some(reason) = launcher.gone() {
            desk.report.stop_reason = reason;
            break;
        }
        while let Ok(Some(q)) = cluster_queries.try_recv() {
            let k = q
                .parameters()
                .get(bpa_protocol::keys::CLUSTERS_K)
                .map(|v| v.parse::<u32>().ok());
            let Some(model) = k.map_or(cluster_models.get(&None), |k| {
                k.and_then(|k| cluster_models.get(&Some(k)))
            }) else {
                let key = q.key_expr().as_str().to_string();
                desk.rejects.reject(
                    "clusters",
                    &key,
                    Reason::Refused,
                    &format!("no model for `{}`", q.parameters()),
                );
                continue;
            };
            if let Err(e) = q.reply(q.key_expr().clone(), model.clone()).wait() {
                tracing::warn!("replying with the cluster model: {e}");
            }
        }
        desk.poll_human()?;
        desk.report.ppr_updates += desk.ppr.publish_due(PPR_PUBLISH_EVERY, &mut desk.rejects)?;
        // Waiting on a person: look at their answers every millisecond.
        let wait = Duration::from_millis(if desk.relay.is_waiting() { 1 } else { 5 });
        match incoming.recv_timeout(wait) {
            Ok(Incoming::Run(query)) => desk.on_run_query(query)?,
            Ok(Incoming::Round(query)) => desk.on_round(query)?,
            Err(_) => continue,
        }
    }
    desk.report.ppr_updates += desk.ppr.publish_due(Duration::ZERO, &mut desk.rejects)?;
    desk.report.rejected = desk.rejects.to_map();
    Ok(desk.report)
}

/// The advisor's state while it serves: the runs, their leases and checkpoints, the person's
/// relay, the PPR changes to publish, and what it counted.
struct Desk<'a> {
    plan: &'a Plan,
    session: &'a zenoh::Session,
    keys: Keys,
    index_of: BTreeMap<String, u32>,
    leases: BTreeMap<u32, u32>,
    core: AdvisorCore,
    saving: Option<crate::saving::Saving>,
    relay: HumanRelay,
    ppr: crate::ppr_outbox::PprOutbox,
    rejects: Rejects,
    report: AdvisorReport,
}

impl Desk<'_> {
    /// A pool actor died: run `run` goes back to its checkpoint at `episode`, under `lease`.
    fn roll_back(&mut self, run: u32, episode: u64, lease: u32) -> Result<()> {
        match &mut self.saving {
            Some(saving) => saving.roll_back(&mut self.core, self.plan, run, episode)?,
            None if episode == 0 => {
                if let Some(spec) = self.plan.runs.iter().find(|r| r.index == run)
                    && let Some(advisor) = self.core.run_mut(run)
                {
                    let fresh = advisor.fresh_state(spec.seed);
                    advisor.restore(fresh).map_err(anyhow::Error::msg)?;
                }
            }
            None => bail!("rolling run {run} back to episode {episode} needs --out"),
        }
        self.leases.insert(run, lease);
        self.report.rollbacks += 1;
        Ok(())
    }

    /// What people answered (or that they are away): replies to the held queries.
    fn poll_human(&mut self) -> Result<()> {
        for outcome in self.relay.poll(&mut self.core, &mut self.rejects) {
            match outcome {
                Outcome::Settled {
                    query,
                    reply,
                    record,
                } => {
                    self.report.human_answers += 1;
                    // The record first: it is on its way before the step it describes is taken.
                    publish_record(self.session, &self.keys, self.plan, &record)?;
                    send_reply(&query, &reply, &mut self.rejects);
                    if let Some(update) = self.core.take_ppr_update() {
                        self.ppr.add(update);
                    }
                }
                Outcome::Held { query, run } => {
                    let held = AdviceReply {
                        run,
                        advice: Vec::new(),
                        held: true,
                    };
                    send_reply(&query, &held, &mut self.rejects);
                }
            }
        }
        Ok(())
    }

    /// Whether `q` counts: of a run it serves, under the run's lease (else it is counted as
    /// rejected on `key`). A run at a checkpoint boundary is saved first.
    fn admit(&mut self, key: &str, q: &AdviceQuery) -> Result<bool> {
        let lease = self.leases.get(&q.run).copied().unwrap_or(0);
        if q.lease != lease {
            // From an actor that died; its run was rolled back and is played again.
            self.rejects.reject(
                "advice",
                key,
                Reason::StaleLease,
                &format!("lease {} of {lease}", q.lease),
            );
            return Ok(false);
        }
        if let Some(saving) = &mut self.saving {
            // A checkpoint that cannot be written (a full disk) stops the advisor, naming it.
            saving.before(&self.core, q)?;
            self.report.checkpoints = saving.written;
        }
        Ok(true)
    }

    /// A simulated run's answer (its PPR changes queued for publishing), or `None` when the
    /// query is refused (counted on `key`).
    fn answer(&mut self, key: &str, q: &AdviceQuery) -> Option<AdviceReply> {
        match self.core.answer(q) {
            Ok(reply) => {
                self.report.queries += 1;
                *self.report.asked.entry(q.run).or_default() += q.envs.len() as u64;
                if let Some(update) = self.core.take_ppr_update() {
                    self.ppr.add(update);
                }
                Some(reply)
            }
            Err(e) => {
                self.rejects.reject("advice", key, Reason::Refused, &e);
                None
            }
        }
    }

    /// A query on one run's key: a human run's goes to its person, a simulated run's is
    /// answered at once.
    fn on_run_query(&mut self, query: Query) -> Result<()> {
        let key = query.key_expr().as_str().to_string();
        let Some(q) = decode_query::<AdviceQuery>(&query, &key, &mut self.rejects) else {
            return Ok(());
        };
        if self.keys.run_of(&key).and_then(|r| self.index_of.get(r)) != Some(&q.run) {
            self.rejects.reject(
                "advice",
                &key,
                Reason::RunMismatch,
                &format!("message says run {}", q.run),
            );
            return Ok(());
        }
        if !self.admit(&key, &q)? {
            return Ok(());
        }
        if self.core.is_human(q.run) {
            let asked = self.core.judge(&q).and_then(|judged| {
                self.relay
                    .ask(self.session, &self.keys, self.plan, query, &q, judged)
            });
            match asked {
                Ok(()) => {
                    self.report.queries += 1;
                    *self.report.asked.entry(q.run).or_default() += q.envs.len() as u64;
                }
                Err(e) => self.rejects.reject("advice", &key, Reason::Refused, &e),
            }
            return Ok(());
        }
        if let Some(reply) = self.answer(&key, &q) {
            send_reply(&query, &reply, &mut self.rejects);
        }
        Ok(())
    }

    /// An advice round: every query answered in order, in one reply. A human run's query has
    /// no place in a round (its person may hold it): refused.
    fn on_round(&mut self, query: Query) -> Result<()> {
        let key = query.key_expr().as_str().to_string();
        let Some(round) = decode_query::<AdviceRound>(&query, &key, &mut self.rejects) else {
            return Ok(());
        };
        let mut replies = Vec::with_capacity(round.queries.len());
        for q in &round.queries {
            if self.core.is_human(q.run) {
                self.rejects.reject(
                    "advice",
                    &key,
                    Reason::Refused,
                    &format!("run {} is advised by a person: ask on its own key", q.run),
                );
                continue;
            }
            if self.admit(&key, q)?
                && let Some(reply) = self.answer(&key, q)
            {
                replies.push(reply);
            }
        }
        match encode(&AdviceRoundReply { replies }) {
            Ok(bytes) => {
                if let Err(e) = query.reply(query.key_expr().clone(), bytes).wait() {
                    tracing::warn!("replying on {key}: {e}");
                }
            }
            Err(e) => self.rejects.reject("advice", &key, Reason::Encode, &e),
        }
        Ok(())
    }
}

/// The message a query carries, or `None` (counted on `key`) when it has none or it does not
/// decode.
fn decode_query<M: bpa_protocol::Message>(
    query: &Query,
    key: &str,
    rejects: &mut Rejects,
) -> Option<M> {
    let Some(payload) = query.payload() else {
        rejects.reject("advice", key, Reason::Empty, &"a query without a payload");
        return None;
    };
    match decode::<M>(&payload.to_bytes()) {
        Ok(m) => Some(m),
        Err(e) => {
            rejects.reject("advice", key, Reason::Decode(e.label()), &e);
            None
        }
    }
}

/// Replies to an actor's query; a reply that cannot be encoded is counted.
fn send_reply(query: &Query, reply: &AdviceReply, rejects: &mut Rejects) {
    let key = query.key_expr().as_str();
    match encode(reply) {
        Ok(bytes) => {
            if let Err(e) = query.reply(query.key_expr().clone(), bytes).wait() {
                tracing::warn!("replying on {key}: {e}");
            }
        }
        Err(e) => rejects.reject("advice", key, Reason::Encode, &e),
    }
}
