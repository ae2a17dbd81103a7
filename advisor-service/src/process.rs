//! The advisor process: fits the generalisation model, then answers the advice queries of
//! every advised run of the plan from a zenoh queryable.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Result, anyhow, bail};
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;

use bpa_protocol::inbox::{LauncherWatch, poll_control};
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::messages::{AdviceQuery, AdviceReply, Control};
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
    let mut core = AdvisorCore::new(view_dim, c.env.num_actions(), clusters.clone(), oracle)
        .with_features(features.clone());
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
        let ppr =
            (run.agent == AgentKind::Persistent).then(|| PprTable::new(a.ppr_initial, a.ppr_decay));
        core.serve(run.index, RunAdvisor::new(profile, ppr, stored, run.seed));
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
    /// Human runs' steps a person answered (with advice or without).
    pub human_answers: u64,
    /// PPR updates published (one per answered query that stored advice).
    pub ppr_updates: u64,
    /// Run checkpoints written.
    pub checkpoints: u64,
    /// Runs taken back to a checkpoint because their actor died.
    pub rollbacks: u64,
    pub rejected: BTreeMap<String, u64>,
    pub stop_reason: String,
}

/// Answers advice queries until `Stop` (or the launcher goes away, with `follow_launcher`),
/// saving runs at their checkpoint boundaries with `saving`.
pub fn run(
    plan: &Plan,
    session: &zenoh::Session,
    mut core: AdvisorCore,
    follow_launcher: bool,
    mut saving: Option<crate::saving::Saving>,
    resume: &bpa_protocol::checkpoint::ResumePoints,
) -> Result<AdvisorReport> {
    let keys = Keys::new(&plan.config.name).map_err(anyhow::Error::msg)?;
    let queries = session
        .declare_queryable(keys.all_runs(Channel::Advice))
        .with(FifoChannel::new(1024))
        .wait()
        .map_err(|e| anyhow!("declaring the advice queryable: {e}"))?;
    let cluster_queries = session
        .declare_queryable(keys.clusters())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow!("declaring the clusters queryable: {e}"))?;
    let cluster_model = encode(&core.cluster_model())?;
    let control = session
        .declare_subscriber(keys.control())
        .with(FifoChannel::new(64))
        .wait()
        .map_err(|e| anyhow!("subscribing to control: {e}"))?;
    let mut launcher = LauncherWatch::declare(session, &keys, follow_launcher)
        .map_err(|e| anyhow!("watching the launcher: {e}"))?;
    let _alive = session
        .liveliness()
        .declare_token(keys.alive(Role::Advisor))
        .wait()
        .map_err(|e| anyhow!("declaring the advisor token: {e}"))?;
    tracing::info!("advisor ready");
    let index_of: BTreeMap<&str, u32> = plan
        .runs
        .iter()
        .map(|r| (r.name.as_str(), r.index))
        .collect();
    let mut rejects = Rejects::default();
    let mut report = AdvisorReport::default();
    let mut relay = HumanRelay::default();
    // Per run: the lease whose queries count (a roll-back moves it on).
    let mut leases: BTreeMap<u32, u32> = plan
        .runs
        .iter()
        .map(|r| (r.index, resume.lease_of(&r.name)))
        .collect();
    let mut rollbacks = Vec::new();
    loop {
        if let Some(reason) = poll_control(&control, &mut rejects, |c| {
            if let Control::Rollback {
                run,
                episode,
                lease,
            } = c
            {
                rollbacks.push((run, episode, lease));
            }
        }) {
            report.stop_reason = reason;
            break;
        }
        for (run, episode, lease) in rollbacks.drain(..) {
            match &mut saving {
                Some(saving) => saving.roll_back(&mut core, plan, run, episode)?,
                None if episode == 0 => {
                    if let Some(spec) = plan.runs.iter().find(|r| r.index == run)
                        && let Some(advisor) = core.run_mut(run)
                    {
                        let fresh = advisor.fresh_state(spec.seed);
                        advisor.restore(fresh).map_err(anyhow::Error::msg)?;
                    }
                }
                None => bail!("rolling run {run} back to episode {episode} needs --out"),
            }
            leases.insert(run, lease);
            report.rollbacks += 1;
        }
        if let Some(reason) = launcher.gone() {
            report.stop_reason = reason;
            break;
        }
        while let Ok(Some(q)) = cluster_queries.try_recv() {
            if let Err(e) = q.reply(q.key_expr().clone(), cluster_model.clone()).wait() {
                tracing::warn!("replying with the cluster model: {e}");
            }
        }
        for outcome in relay.poll(&mut core, &mut rejects) {
            match outcome {
                Outcome::Settled {
                    query,
                    reply,
                    record,
                } => {
                    report.human_answers += 1;
                    // The record first: it is on its way before the step it describes is taken.
                    publish_record(session, &keys, plan, &record)?;
                    send_reply(&query, &reply, &mut rejects);
                    publish_ppr(session, &keys, plan, &mut core, &mut report, &mut rejects)?;
                }
                Outcome::Held { query, run } => {
                    let held = AdviceReply {
                        run,
                        advice: Vec::new(),
                        held: true,
                    };
                    send_reply(&query, &held, &mut rejects);
                }
            }
        }
        // Waiting on a person: look at their answers every millisecond.
        let wait = Duration::from_millis(if relay.is_waiting() { 1 } else { 5 });
        let Ok(Some(query)) = queries.recv_timeout(wait) else {
            continue;
        };
        let key = query.key_expr().as_str().to_string();
        let Some(payload) = query.payload() else {
            rejects.reject("advice", &key, Reason::Empty, &"a query without a payload");
            continue;
        };
        let q = match decode::<AdviceQuery>(&payload.to_bytes()) {
            Ok(q) => q,
            Err(e) => {
                rejects.reject("advice", &key, Reason::Decode(e.label()), &e);
                continue;
            }
        };
        if keys.run_of(&key).and_then(|r| index_of.get(r)) != Some(&q.run) {
            rejects.reject(
                "advice",
                &key,
                Reason::RunMismatch,
                &format!("message says run {}", q.run),
            );
            continue;
        }
        let lease = leases.get(&q.run).copied().unwrap_or(0);
        if q.lease != lease {
            // From an actor that died; its run was rolled back and is played again.
            rejects.reject(
                "advice",
                &key,
                Reason::StaleLease,
                &format!("lease {} of {lease}", q.lease),
            );
            continue;
        }
        if let Some(saving) = &mut saving {
            // A checkpoint that cannot be written (a full disk) stops the advisor, naming it.
            saving.before(&core, &q)?;
            report.checkpoints = saving.written;
        }
        if core.is_human(q.run) {
            let asked = core
                .judge(&q)
                .and_then(|judged| relay.ask(session, &keys, plan, query, &q, judged));
            match asked {
                Ok(()) => report.queries += 1,
                Err(e) => rejects.reject("advice", &key, Reason::Refused, &e),
            }
            continue;
        }
        match core.answer(&q) {
            Ok(reply) => {
                report.queries += 1;
                send_reply(&query, &reply, &mut rejects);
                publish_ppr(session, &keys, plan, &mut core, &mut report, &mut rejects)?;
            }
            Err(e) => rejects.reject("advice", &key, Reason::Refused, &e),
        }
    }
    report.rejected = rejects.to_map();
    Ok(report)
}

/// Replies to an actor's query; a reply that cannot be encoded is counted.
fn send_reply(query: &zenoh::query::Query, reply: &AdviceReply, rejects: &mut Rejects) {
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

/// Publishes the PPR entries the last settled query stored, if any.
fn publish_ppr(
    session: &zenoh::Session,
    keys: &Keys,
    plan: &Plan,
    core: &mut AdvisorCore,
    report: &mut AdvisorReport,
    rejects: &mut Rejects,
) -> Result<()> {
    let Some(update) = core.take_ppr_update() else {
        return Ok(());
    };
    let ppr_key = keys.run_channel(&plan.runs[update.run as usize].name, Channel::Ppr);
    match encode(&update) {
        Ok(bytes) => {
            session
                .put(ppr_key, bytes)
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow!("publishing a PPR update: {e}"))?;
            report.ppr_updates += 1;
        }
        Err(e) => rejects.reject("ppr", &ppr_key, Reason::Encode, &e),
    }
    Ok(())
}
