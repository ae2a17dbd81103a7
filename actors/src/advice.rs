//! The actor's side of advice: one round of queries per step (one query per run, carrying every
//! stream of that run in this process, all in flight at once, under one deadline), and the PPR
//! replicas of its persistent runs, fed by the advisor's updates.

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Result, anyhow};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::Reply;
use zenoh::sample::Sample;

use bpa_protocol::inbox::decode_sample;
use bpa_protocol::keys::Channel;
use bpa_protocol::messages::{
    Advice, AdviceQuery, AdviceReply, ClusterModel, PprReuse, PprUpdate, f32_blob,
};
use bpa_protocol::plan::{AgentKind, Plan};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, encode};

use crate::replica::{PprReplica, apply_to_run};

/// How long one request for the advisor's cluster model may take.
const MODEL_QUERY_TIMEOUT: Duration = Duration::from_millis(500);

/// One stream's wish for advice on this step.
pub struct Want<'s> {
    pub run: u32,
    /// The stream's actor index within its run (echoed back as the advice's `env`).
    pub actor: u32,
    pub obs: &'s [f32],
    /// Steps the stream has taken.
    pub step: u64,
}

pub struct AdviceClient<'a> {
    session: &'a zenoh::Session,
    keys: Keys,
    /// Advice key of each advised run of this process.
    advice_keys: BTreeMap<u32, String>,
    deadline: Duration,
    obs_dim: usize,
    pub rejects: Rejects,
    /// Advised steps whose query got no valid reply before the deadline.
    pub missed: u64,
    /// One replica per persistent run of this process.
    replicas: BTreeMap<u32, PprReplica>,
    /// PPR updates, each with the run whose key it arrived on.
    ppr_rx: mpsc::Receiver<(u32, Sample)>,
    _ppr_subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    /// An outstanding request for the cluster model.
    model_request: Option<FifoChannelHandler<Reply>>,
}

impl<'a> AdviceClient<'a> {
    /// Advice for the advised runs among `run_ids`; subscribes to the persistent runs' tables.
    pub fn declare(
        session: &'a zenoh::Session,
        plan: &Plan,
        run_ids: &[u32],
        obs_dim: usize,
    ) -> Result<Self> {
        let keys = Keys::new(&plan.config.name).map_err(anyhow::Error::msg)?;
        let spec = |r: u32| &plan.runs[r as usize];
        let advice_keys = run_ids
            .iter()
            .filter(|&&r| spec(r).agent != AgentKind::Baseline)
            .map(|&r| (r, keys.run_channel(&spec(r).name, Channel::Advice)))
            .collect();
        let (tx, ppr_rx) = mpsc::channel();
        let mut replicas = BTreeMap::new();
        let mut subscribers = Vec::new();
        for &r in run_ids
            .iter()
            .filter(|&&r| spec(r).agent == AgentKind::Persistent)
        {
            replicas.insert(r, PprReplica::new(obs_dim, plan.config.advice.ppr_decay));
            let tx = tx.clone();
            // Each sample comes tagged with the run whose key it arrived on.
            let sub = session
                .declare_subscriber(keys.run_channel(&spec(r).name, Channel::Ppr))
                .callback(move |s| {
                    let _ = tx.send((r, s));
                })
                .wait()
                .map_err(|e| anyhow!("subscribing to PPR updates: {e}"))?;
            subscribers.push(sub);
        }
        Ok(AdviceClient {
            session,
            keys,
            advice_keys,
            deadline: Duration::from_millis(plan.config.advice.deadline_ms),
            obs_dim,
            rejects: Rejects::default(),
            missed: 0,
            replicas,
            ppr_rx,
            _ppr_subscribers: subscribers,
            model_request: None,
        })
    }

    pub fn advises_any(&self) -> bool {
        !self.advice_keys.is_empty()
    }

    /// Asks about every wish at once: one query per run, all in flight together, each waited
    /// for until the deadline. Returns the advice of each wish in order (`None`: no answer).
    pub fn ask_round(&mut self, wants: &[Want]) -> Vec<Option<Advice>> {
        let mut answers = vec![None; wants.len()];
        let mut by_run: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (i, w) in wants.iter().enumerate() {
            if self.advice_keys.contains_key(&w.run) {
                by_run.entry(w.run).or_default().push(i);
            }
        }
        let mut in_flight = Vec::with_capacity(by_run.len());
        for (run, members) in by_run {
            let key = &self.advice_keys[&run];
            let states: Vec<f32> = members
                .iter()
                .flat_map(|&i| wants[i].obs.iter().copied())
                .collect();
            let envs: Vec<u32> = members.iter().map(|&i| wants[i].actor).collect();
            let query = AdviceQuery {
                run,
                actor: envs[0],
                envs,
                obs_dim: self.obs_dim as u32,
                states: f32_blob(&states),
                steps: members.iter().map(|&i| wants[i].step).collect(),
            };
            let Ok(payload) = encode(&query) else {
                continue;
            };
            let sent = self
                .session
                .get(key.as_str())
                .payload(payload)
                .timeout(self.deadline)
                .wait();
            match sent {
                Ok(replies) => in_flight.push((run, members, query.envs, replies)),
                Err(e) => tracing::warn!("asking for advice on {key}: {e}"),
            }
        }
        for (run, members, envs, replies) in in_flight {
            let mut answered = false;
            while let Ok(reply) = replies.recv() {
                let Ok(sample) = reply.result() else { continue };
                if answered {
                    continue;
                }
                let key = &self.advice_keys[&run];
                match decode_sample::<AdviceReply>(sample, "advice", &mut self.rejects) {
                    Some(r)
                        if r.run == run
                            && r.advice.len() == envs.len()
                            && r.advice.iter().zip(&envs).all(|(a, e)| a.env == *e) =>
                    {
                        for (&i, a) in members.iter().zip(r.advice) {
                            answers[i] = Some(a);
                        }
                        answered = true;
                    }
                    Some(r) => self.rejects.reject(
                        "advice",
                        key,
                        Reason::RunMismatch,
                        &format!(
                            "reply for run {} with {} answers to {} states",
                            r.run,
                            r.advice.len(),
                            envs.len()
                        ),
                    ),
                    None => {}
                }
            }
            if !answered {
                self.missed += members.len() as u64;
            }
        }
        answers
    }

    /// What the replica of `run` keeps for `obs`, if the run is persistent and anything is left.
    pub fn kept(&self, run: u32, obs: &[f32]) -> Option<PprReuse> {
        self.replicas.get(&run)?.reuse_for(obs)
    }

    /// One step of `run` went by (its replica's entries decay).
    pub fn tick(&mut self, run: u32) {
        if let Some(r) = self.replicas.get_mut(&run) {
            r.tick();
        }
    }

    /// Entries the replica of `run` holds.
    pub fn replica_len(&self, run: u32) -> usize {
        self.replicas.get(&run).map_or(0, PprReplica::len)
    }

    /// Applies the PPR updates that arrived, and asks for the cluster model until one comes.
    pub fn poll_updates(&mut self) {
        while let Ok((key_run, sample)) = self.ppr_rx.try_recv() {
            let key = sample.key_expr().as_str().to_string();
            let Some(update) = decode_sample::<PprUpdate>(&sample, "ppr", &mut self.rejects) else {
                continue;
            };
            if let Err(e) = apply_to_run(&mut self.replicas, key_run, &update) {
                self.rejects.reject("ppr", &key, Reason::RunMismatch, &e);
            }
        }
        if self.replicas.values().all(PprReplica::has_model) {
            return;
        }
        if let Some(request) = &self.model_request {
            loop {
                match request.try_recv() {
                    Ok(Some(reply)) => {
                        let Ok(sample) = reply.result() else { continue };
                        let key = self.keys.clusters();
                        if let Some(model) =
                            decode_sample::<ClusterModel>(sample, "clusters", &mut self.rejects)
                        {
                            for replica in self.replicas.values_mut() {
                                if let Err(e) = replica.set_model(&model) {
                                    self.rejects.reject("clusters", &key, Reason::BadModel, &e);
                                    break;
                                }
                            }
                        }
                    }
                    Ok(None) => return,
                    Err(_) => break,
                }
            }
            self.model_request = None;
        }
        if self.replicas.values().any(|r| !r.has_model()) {
            self.model_request = self
                .session
                .get(self.keys.clusters())
                .timeout(MODEL_QUERY_TIMEOUT)
                .wait()
                .ok();
        }
    }
}
