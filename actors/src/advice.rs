//! The actor's side of advice: one advice round per step (a single query per advisor shard,
//! carrying every stream of the simulated advised runs of this process it serves, all under one
//! deadline; a human run's query goes on its own key beside them), and the PPR replicas of its persistent runs, fed by the advisor's
//! updates.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Result, anyhow};
use zenoh::Wait;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::Reply;
use zenoh::sample::Sample;

use bpa_protocol::human_config::HUMAN_HOLD_MS;
use bpa_protocol::inbox::decode_sample;
use bpa_protocol::keys::Channel;
use bpa_protocol::messages::{
    Advice, AdviceQuery, AdviceReply, AdviceRound, AdviceRoundReply, ClusterModel, PprReuse,
    PprUpdate, StepView, f32_blob,
};
use bpa_protocol::plan::{AgentKind, Plan};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::shards::Shard;
use bpa_protocol::{Keys, encode};

use crate::replica::{PprReplica, apply_to_run};

/// How long one request for the advisor's cluster model may take.
const MODEL_QUERY_TIMEOUT: Duration = Duration::from_millis(500);
/// How long a human run's query may take: the human node's longest hold, the advisor's relay
/// and a margin.
const HUMAN_QUERY_TIMEOUT: Duration = Duration::from_millis(HUMAN_HOLD_MS + 1000);

/// What came back for one wish.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Answer {
    /// Advice came back (with or without an action).
    Given(Advice),
    /// A human run whose person is away, paused or not due yet: do not step, ask again.
    Held,
    /// No valid reply before the deadline.
    Missing,
}

/// One stream's wish for advice on this step.
pub struct Want<'s> {
    /// The run's index in the plan.
    pub run: u32,
    /// The stream's actor index within its run (echoed back as the advice's `env`).
    pub actor: u32,
    /// The observation the agent acts on.
    pub obs: &'s [f32],
    /// Steps the stream has taken.
    pub step: u64,
    /// The episode the stream is in.
    pub episode: u64,
    /// The run's lease the stream plays under.
    pub lease: u32,
    /// Human runs: what the person is shown.
    pub shown: Option<StepView>,
}

/// Asks the advisor for one step of every advised stream of a process: one round for the simulated
/// runs, one query per human run.
pub struct AdviceClient<'a> {
    session: &'a zenoh::Session,
    keys: Keys,
    /// Advice key of each advised run of this process.
    advice_keys: BTreeMap<u32, String>,
    /// The human-advised runs among them.
    human_runs: BTreeSet<u32>,
    obs_dim: usize,
    /// Replies refused, by channel and reason.
    pub rejects: Rejects,
    /// Advised steps whose query got no valid reply before the deadline.
    pub missed: u64,
    /// One replica per persistent run of this process.
    replicas: BTreeMap<u32, PprReplica>,
    /// PPR updates, each with the run whose key it arrived on.
    ppr_rx: mpsc::Receiver<(u32, Sample)>,
    _ppr_subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    /// Outstanding requests for cluster models, by the k of a `[grid] clusters` axis (`None`:
    /// the experiment's own model).
    model_requests: BTreeMap<Option<u32>, FifoChannelHandler<Reply>>,
    /// The model each replica's run places states with.
    model_of: BTreeMap<u32, Option<u32>>,
    /// A querier of the advice-round queryable of each advisor shard that serves a simulated
    /// advised run of this process.
    rounds: BTreeMap<u32, zenoh::query::Querier<'a>>,
    /// Advisor shards, `[shards] advisor`.
    advisor_shards: u32,
    /// The reuse-first runs among them: their replicas keep what their own replies stored.
    reuse_first: BTreeSet<u32>,
    /// Probability of freshly stored advice.
    ppr_initial: f64,
}

impl<'a> AdviceClient<'a> {
    /// Advice for the advised runs among `run_ids`; subscribes to the persistent runs' tables.
    pub fn declare(
        session: &'a zenoh::Session,
        plan: &Plan,
        run_ids: &[u32],
        obs_dim: usize,
    ) -> Result<Self> {
        let keys = Keys::new(&plan.config.name)?;
        let spec = |r: u32| &plan.runs[r as usize];
        let advice_keys = run_ids
            .iter()
            .filter(|&&r| spec(r).agent != AgentKind::Baseline)
            .map(|&r| (r, keys.run_channel(&spec(r).name, Channel::Advice)))
            .collect();
        let human_runs = run_ids
            .iter()
            .copied()
            .filter(|&r| spec(r).agent != AgentKind::Baseline && spec(r).is_human())
            .collect();
        let deadline = Duration::from_millis(plan.config.advice.deadline_ms);
        let advisor_shards = plan.config.shards.advisor.max(1);
        let simulated: BTreeSet<u32> = run_ids
            .iter()
            .filter(|&&r| spec(r).agent != AgentKind::Baseline && !spec(r).is_human())
            .map(|&r| Shard::of_run(r, advisor_shards).index)
            .collect();
        let mut rounds = BTreeMap::new();
        for shard in simulated {
            let querier = session
                .declare_querier(keys.advice_round(shard))
                .timeout(deadline)
                .wait()
                .map_err(|e| anyhow!("declaring the advice-round querier of shard {shard}: {e}"))?;
            rounds.insert(shard, querier);
        }
        let (tx, ppr_rx) = mpsc::channel();
        let mut replicas = BTreeMap::new();
        let mut subscribers = Vec::new();
        let reuse_first = run_ids
            .iter()
            .copied()
            .filter(|&r| spec(r).agent == AgentKind::ReuseFirst)
            .collect();
        for &r in run_ids.iter().filter(|&&r| spec(r).agent.keeps_advice()) {
            replicas.insert(
                r,
                PprReplica::new(obs_dim, spec(r).ppr_decay_of(&plan.config.advice)),
            );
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
            human_runs,
            obs_dim,
            rejects: Rejects::default(),
            missed: 0,
            replicas,
            ppr_rx,
            _ppr_subscribers: subscribers,
            model_requests: BTreeMap::new(),
            model_of: run_ids.iter().map(|&r| (r, spec(r).clusters)).collect(),
            rounds,
            advisor_shards,
            reuse_first,
            ppr_initial: plan.config.advice.ppr_initial,
        })
    }

    /// Whether any run of the process takes advice.
    pub fn advises_any(&self) -> bool {
        !self.advice_keys.is_empty()
    }

    /// Whether any run of this process is advised by a person.
    pub fn has_human(&self) -> bool {
        !self.human_runs.is_empty()
    }

    /// Whether `run` is advised by a person.
    pub fn is_human(&self, run: u32) -> bool {
        self.human_runs.contains(&run)
    }

    /// Asks about every wish at once: the simulated runs' queries in one advice round, each
    /// human run's on its own key, all in flight together, each waited for until the deadline
    /// (a human run's: the human node's hold and a margin). Returns what came back for each
    /// wish, in order.
    pub fn ask_round(&mut self, wants: &[Want]) -> Vec<Answer> {
        let mut answers = vec![Answer::Missing; wants.len()];
        let mut by_run: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (i, w) in wants.iter().enumerate() {
            if self.advice_keys.contains_key(&w.run) {
                by_run.entry(w.run).or_default().push(i);
            }
        }
        // Each advisor shard's round: the queries of the runs it serves.
        let mut rounds: BTreeMap<u32, Vec<AdviceQuery>> = BTreeMap::new();
        let mut members_of = BTreeMap::new();
        let mut human_in_flight = Vec::new();
        for (run, members) in by_run {
            let query = self.query_of(run, &members, wants);
            if !self.human_runs.contains(&run) {
                let shard = Shard::of_run(run, self.advisor_shards).index;
                rounds.entry(shard).or_default().push(query);
                members_of.insert(run, members);
                continue;
            }
            let key = &self.advice_keys[&run];
            let Ok(payload) = encode(&query) else {
                continue;
            };
            let sent = self
                .session
                .get(key.as_str())
                .payload(payload)
                .timeout(HUMAN_QUERY_TIMEOUT)
                .wait();
            match sent {
                Ok(replies) => human_in_flight.push((run, members, replies)),
                Err(e) => tracing::warn!("asking for advice on {key}: {e}"),
            }
        }
        // Every shard's round is in flight before any reply is waited for.
        let mut rounds_in_flight = Vec::with_capacity(rounds.len());
        for (shard, queries) in rounds {
            let Some(querier) = self.rounds.get(&shard) else {
                continue;
            };
            let sent = encode(&AdviceRound { queries })
                .map_err(|e| anyhow!("{e}"))
                .and_then(|payload| {
                    querier
                        .get()
                        .payload(payload)
                        .wait()
                        .map_err(|e| anyhow!("{e}"))
                });
            match sent {
                Ok(replies) => rounds_in_flight.push((shard, replies)),
                Err(e) => tracing::warn!("asking advisor shard {shard} for an advice round: {e}"),
            }
        }
        for (shard, replies) in rounds_in_flight {
            let key = self.keys.advice_round(shard);
            while let Ok(reply) = replies.recv() {
                let Ok(sample) = reply.result() else { continue };
                let Some(r) =
                    decode_sample::<AdviceRoundReply>(sample, "advice", &mut self.rejects)
                else {
                    continue;
                };
                for reply in r.replies {
                    let run = reply.run;
                    match members_of.remove(&run) {
                        Some(members) => {
                            if !self.take_reply(&key, &members, wants, reply, &mut answers) {
                                members_of.insert(run, members);
                            }
                        }
                        None => self.rejects.reject(
                            "advice",
                            &key,
                            Reason::RunMismatch,
                            &format!("a reply for run {run}, which was not asked"),
                        ),
                    }
                }
                break;
            }
        }
        for members in members_of.values() {
            self.missed += members.len() as u64;
        }
        for (run, members, replies) in human_in_flight {
            let key = self.advice_keys[&run].clone();
            let mut answered = false;
            while let Ok(reply) = replies.recv() {
                let Ok(sample) = reply.result() else { continue };
                if answered {
                    continue;
                }
                match decode_sample::<AdviceReply>(sample, "advice", &mut self.rejects) {
                    Some(r) if r.run == run && r.held => {
                        for &i in &members {
                            answers[i] = Answer::Held;
                        }
                        answered = true;
                    }
                    Some(r) if r.run == run => {
                        answered = self.take_reply(&key, &members, wants, r, &mut answers);
                    }
                    Some(r) => self.rejects.reject(
                        "advice",
                        &key,
                        Reason::RunMismatch,
                        &format!("reply for run {} on the key of run {run}", r.run),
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

    /// The query of `run` for the wishes `members` (all of that run).
    fn query_of(&self, run: u32, members: &[usize], wants: &[Want]) -> AdviceQuery {
        let states: Vec<f32> = members
            .iter()
            .flat_map(|&i| wants[i].obs.iter().copied())
            .collect();
        let envs: Vec<u32> = members.iter().map(|&i| wants[i].actor).collect();
        AdviceQuery {
            run,
            actor: envs[0],
            envs,
            obs_dim: self.obs_dim as u32,
            states: f32_blob(&states),
            steps: members.iter().map(|&i| wants[i].step).collect(),
            episodes: members.iter().map(|&i| wants[i].episode).collect(),
            lease: wants[members[0]].lease,
            shown: wants[members[0]].shown.clone(),
        }
    }

    /// Takes a reply for the wishes `members` (one run's) if it answers each of them, in
    /// order; else counts it as rejected and returns false.
    fn take_reply(
        &mut self,
        key: &str,
        members: &[usize],
        wants: &[Want],
        reply: AdviceReply,
        answers: &mut [Answer],
    ) -> bool {
        let fits = !reply.held
            && reply.advice.len() == members.len()
            && reply
                .advice
                .iter()
                .zip(members)
                .all(|(a, &i)| a.env == wants[i].actor);
        if !fits {
            self.rejects.reject(
                "advice",
                key,
                Reason::RunMismatch,
                &format!(
                    "reply for run {} with {} answers to {} states",
                    reply.run,
                    reply.advice.len(),
                    members.len()
                ),
            );
            return false;
        }
        for (&i, a) in members.iter().zip(reply.advice) {
            answers[i] = Answer::Given(a);
        }
        true
    }

    /// What the replica of `run` keeps for `obs`, if the run is persistent and anything is left.
    pub fn kept(&self, run: u32, obs: &[f32]) -> Option<PprReuse> {
        self.replicas.get(&run)?.reuse_for(obs)
    }

    /// Advice `action` was given to `run`'s stream in a state of `cluster`: a reuse-first run
    /// keeps it as the advisor did (`ppr_stores = "given"`, validated by the plan).
    pub fn remember(&mut self, run: u32, cluster: u32, action: u8) {
        if self.reuse_first.contains(&run)
            && let Some(r) = self.replicas.get_mut(&run)
        {
            r.remember(cluster, action, self.ppr_initial);
        }
    }

    /// What a reuse-first stream of `run` in a state `obs` takes instead of asking, if its
    /// replica keeps an entry of probability `min` or more (always `None` for other runs).
    pub fn first_reuse(&self, run: u32, obs: &[f32], min: f64) -> Option<PprReuse> {
        if !self.reuse_first.contains(&run) {
            return None;
        }
        crate::replica::first_reuse(self.replicas.get(&run)?, obs, min)
    }

    /// The k of the model `run` places states with (`None`: the experiment's own).
    fn model_k(&self, run: u32) -> Option<u32> {
        self.model_of.get(&run).copied().flatten()
    }

    /// Whether any run of this process is a reuse-first run.
    pub fn has_reuse_first(&self) -> bool {
        !self.reuse_first.is_empty()
    }

    /// Waits up to `limit` for the advisor's cluster model (a reuse-first run places states
    /// with it before asking, so it must have it from its first step to be reproducible).
    pub fn wait_for_model(&mut self, limit: Duration) -> bool {
        let until = std::time::Instant::now() + limit;
        loop {
            self.poll_updates();
            if self.replicas.values().all(PprReplica::has_model) {
                return true;
            }
            if std::time::Instant::now() > until {
                return false;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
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
            if let Some(e) = update.first_bad_probability() {
                self.rejects.reject("ppr", &key, Reason::NonFinite, &e);
                continue;
            }
            // A reuse-first run keeps what its own replies stored, at the steps they came.
            if self.reuse_first.contains(&key_run) && update.run == key_run {
                continue;
            }
            if let Err(e) = apply_to_run(&mut self.replicas, key_run, &update) {
                self.rejects
                    .reject("ppr", &key, Reason::RunMismatch, &e.to_string());
            }
        }
        // The models still missing, each asked for until it comes.
        let missing: BTreeSet<Option<u32>> = self
            .replicas
            .iter()
            .filter(|(_, r)| !r.has_model())
            .map(|(&run, _)| self.model_k(run))
            .collect();
        for k in missing {
            if !self.take_model_replies(k) {
                continue; // its request is still in flight
            }
            let selector = match k {
                None => self.keys.clusters(),
                Some(k) => self.keys.clusters_with(k),
            };
            if let Ok(request) = self
                .session
                .get(selector)
                .timeout(MODEL_QUERY_TIMEOUT)
                .wait()
            {
                self.model_requests.insert(k, request);
            }
        }
    }

    /// Takes in what came for the model request of `k` (the experiment's model: `None`), handing
    /// each model to its replicas. True when there is no request in flight for `k` (none was
    /// made, or the last one is over); false while one still is.
    fn take_model_replies(&mut self, k: Option<u32>) -> bool {
        loop {
            let Some(request) = self.model_requests.get(&k) else {
                return true;
            };
            match request.try_recv() {
                Ok(Some(reply)) => {
                    let Ok(sample) = reply.result() else { continue };
                    if let Some(model) =
                        decode_sample::<ClusterModel>(sample, "clusters", &mut self.rejects)
                    {
                        self.hand_model(k, &model);
                    }
                }
                Ok(None) => return false,
                Err(_) => {
                    self.model_requests.remove(&k);
                    return true;
                }
            }
        }
    }

    /// Gives the model of `k` to every replica whose run is placed with it.
    fn hand_model(&mut self, k: Option<u32>, model: &ClusterModel) {
        let key = self.keys.clusters();
        for (run, replica) in &mut self.replicas {
            if self.model_of.get(run).copied().flatten() != k {
                continue; // another k's model
            }
            if let Err(e) = replica.set_model(model) {
                self.rejects
                    .reject("clusters", &key, Reason::BadModel, &e.to_string());
                break;
            }
        }
    }
}
