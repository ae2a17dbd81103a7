//! The actor process: hosts the environment streams of its assignment, keeps a copy of each
//! run's policy, publishes transitions and episode stats, and follows the weights.

use std::collections::BTreeSet;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use zenoh::Wait;
use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

use bpa_protocol::inbox::poll_control;
use bpa_protocol::keys::{Channel, Role};
use bpa_protocol::plan::{ActorAssignment, Plan};
use bpa_protocol::rejects::Rejects;
use bpa_protocol::shards::Shard;
use bpa_protocol::{Keys, encode};

use crate::advice::{AdviceClient, Answer, Want};
use crate::host::{Host, apply_weights, on_weights};
use crate::stream::StreamState;

mod peers;
use peers::{follow_control, follow_learner, wait_for_advisor, wait_for_learner};

/// Steps each stream runs before the loop looks at the network again.
const STEPS_PER_TURN: usize = 64;
/// Async: the longest transitions wait in an actor before they are sent.
const FLUSH_AFTER: Duration = Duration::from_millis(50);
/// How long an actor with advised runs waits for the advisor before it starts.
const ADVISOR_WAIT: Duration = Duration::from_secs(120);
/// How long an actor waits for the learner to appear.
const LEARNER_WAIT: Duration = Duration::from_secs(60);
/// How long a process with reuse-first runs waits for the advisor's cluster model (the
/// advisor serves it once its token is up, so it normally comes at once).
const MODEL_WAIT: Duration = Duration::from_secs(10);
/// How long an actor whose learner went away waits for the launcher's `Restart`.
const RESTART_WAIT: Duration = Duration::from_secs(30);
/// Async: a stream holds back while this many of its batches are not yet in the learner's
/// replay (back-pressure: actors never run further ahead of the learner than that).
const MAX_UNCONSUMED_BATCHES: u64 = 4;
/// How an actor says its streams are all played (the pool's actors then ask for more).
pub const EVERY_EPISODE_DONE: &str = "every episode done";
/// At the end: how long an actor waits for the learner to take in its last transitions.
const TAKEN_IN_WAIT: Duration = Duration::from_secs(300);

/// What an actor process says about itself at exit.
#[derive(Debug, Default, serde::Serialize)]
pub struct ActorReport {
    /// Recorded episodes played.
    pub episodes: u64,
    /// Transitions sent.
    pub transitions: u64,
    /// Rejected messages by `channel/reason`.
    pub rejected: std::collections::BTreeMap<String, u64>,
    /// Why it stopped.
    pub stop_reason: String,
    /// Advised steps that went without advice because no reply came before the deadline.
    pub advice_missed: u64,
    /// Per run: transitions sent to the learner.
    pub produced: std::collections::BTreeMap<String, u64>,
    /// Rounds in which async streams held back for the learner.
    pub held_for_learner: u64,
    /// The launcher restarts its processes (`Restart`): an actor of the pool asks again.
    pub restart: bool,
    /// Runs taken from this process by a roll-back.
    pub rolled_back: u64,
    /// Rounds played (each steps every running stream once).
    pub rounds: u64,
    /// Seconds the rounds spent waiting for the advisor's replies.
    pub advice_wait_seconds: f64,
}

/// What one round did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Round {
    /// No stream is running.
    Idle,
    Stepped,
    /// Every running stream waits: for its person, or for the learner to catch up.
    Held,
}

/// Runs the streams of `assignment` to their last episode (or until a `Stop`), in four phases:
/// declare the channels, wait for the learner and take each run's first weights, wait for the
/// advisor (advised runs), then play.
pub fn run(
    plan: &Plan,
    assignment: &ActorAssignment,
    session: &zenoh::Session,
) -> Result<ActorReport> {
    let keys = Keys::new(&plan.config.name)?;
    let mut host = Host::new(plan, assignment)?;
    let channels = Channels::declare(session, &keys, plan, &host)?;
    let mut rejects = Rejects::default();
    // A learner that died is started again after the launcher's back-off, which doubles with
    // each restart: an actor started meanwhile waits that long too.
    let supervise = &plan.config.supervise;
    let wait = LEARNER_WAIT + supervise.backoff(supervise.max_restarts);
    let deadline = Instant::now() + wait;
    wait_for_learner(&channels, plan, deadline, wait)?;
    if !fetch_first_weights(session, &keys, plan, &mut host, &mut rejects, deadline)? {
        // The learner serves one of our runs under a newer lease: the launcher restarted the
        // experiment and renewed every lease while this actor was starting (it missed the
        // `Restart`). Its grant is void: a pool actor asks again.
        return Ok(ActorReport {
            stop_reason: "a run's lease was renewed before this actor started: asking again".into(),
            restart: true,
            rejected: rejects.to_map(),
            ..ActorReport::default()
        });
    }
    tracing::info!(
        streams = host.streams.len(),
        runs = host.run_ids.len(),
        "actor ready"
    );
    let view_dim = plan.config.env.advisor_view_names().len();
    let mut advisor = AdviceClient::declare(session, plan, &host.run_ids, view_dim)?;
    if advisor.advises_any() {
        wait_for_advisor(session, &keys, plan, &host.run_ids)?;
    }
    if advisor.has_reuse_first() && !advisor.wait_for_model(MODEL_WAIT) {
        tracing::warn!(
            "no cluster model within {MODEL_WAIT:?}: reuse-first runs ask on every step until \
             one comes"
        );
    }
    let mut report = play(
        plan,
        &keys,
        &mut host,
        &channels,
        &mut advisor,
        &mut rejects,
    )?;
    drop(channels);
    for st in &host.streams {
        *report
            .produced
            .entry(plan.runs[st.run as usize].name.clone())
            .or_default() += st.sent;
    }
    report.rejected = rejects.to_map();
    report.advice_missed = advisor.missed;
    for (k, v) in advisor.rejects.to_map() {
        *report.rejected.entry(k).or_default() += v;
    }
    tracing::info!(episodes = report.episodes, rejected = rejects.total(), reason = %report.stop_reason, "actor stopping");
    Ok(report)
}

/// Everything the actor subscribes to and publishes on.
struct Channels<'s> {
    /// Weights of every served run, on one channel.
    weights_rx: mpsc::Receiver<Sample>,
    _weight_subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    control: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    /// The tokens of every learner shard.
    learner: zenoh::pubsub::Subscriber<FifoChannelHandler<Sample>>,
    /// The learner shards that serve this process's runs: only theirs are waited for and watched.
    learner_shards: BTreeSet<u32>,
    keys: Keys,
    /// Per stream: its run's transitions and stats.
    transitions: Vec<zenoh::pubsub::Publisher<'s>>,
    stats: Vec<zenoh::pubsub::Publisher<'s>>,
}

impl<'s> Channels<'s> {
    fn declare(session: &'s zenoh::Session, keys: &Keys, plan: &Plan, host: &Host) -> Result<Self> {
        let (tx, weights_rx) = mpsc::channel::<Sample>();
        let mut subscribers = Vec::new();
        for &run in &host.run_ids {
            let tx = tx.clone();
            let key = keys.run_channel(&plan.runs[run as usize].name, Channel::Weights);
            let sub = session
                .declare_subscriber(key)
                .callback(move |s| {
                    let _ = tx.send(s);
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("subscribing to weights: {e}"))?;
            subscribers.push(sub);
        }
        let control = session
            .declare_subscriber(keys.control())
            .with(FifoChannel::new(64))
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to control: {e}"))?;
        let learner = session
            .liveliness()
            .declare_subscriber(keys.alive_shards(Role::Learner))
            .history(true)
            .with(FifoChannel::new(16))
            .wait()
            .map_err(|e| anyhow::anyhow!("watching the learner: {e}"))?;
        let publish = |channel: Channel, run: u32| {
            session
                .declare_publisher(keys.run_channel(&plan.runs[run as usize].name, channel))
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring a publisher: {e}"))
        };
        let transitions = host
            .streams
            .iter()
            .map(|s| publish(Channel::Transitions, s.run))
            .collect::<Result<Vec<_>>>()?;
        let stats = host
            .streams
            .iter()
            .map(|s| publish(Channel::Stats, s.run))
            .collect::<Result<Vec<_>>>()?;
        let count = plan.config.shards.learner;
        let learner_shards = host
            .run_ids
            .iter()
            .map(|&run| Shard::of_run(run, count).index)
            .collect();
        Ok(Channels {
            weights_rx,
            _weight_subscribers: subscribers,
            control,
            learner,
            learner_shards,
            keys: keys.clone(),
            transitions,
            stats,
        })
    }
}

/// Fetches each run's current weights from the learner's queryable, asking again until a record
/// loads (a rejected one is counted), then starts the streams.
/// Loads each run's weights from the learner; `false` when the learner serves a run under a
/// newer lease than this actor holds (its grant is stale).
fn fetch_first_weights(
    session: &zenoh::Session,
    keys: &Keys,
    plan: &Plan,
    host: &mut Host,
    rejects: &mut Rejects,
    deadline: Instant,
) -> Result<bool> {
    for k in 0..host.run_ids.len() {
        let run = host.run_ids[k];
        let key = keys.run_channel(&plan.runs[run as usize].name, Channel::Weights);
        let mut loaded = false;
        while !loaded {
            if Instant::now() > deadline {
                bail!("the learner did not answer the weights query on {key}");
            }
            let replies = session
                .get(&key)
                .timeout(Duration::from_secs(2))
                .wait()
                .map_err(|e| anyhow::anyhow!("querying {key}: {e}"))?;
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result() {
                    if crate::host::superseded(sample, &host.policies[k]) {
                        return Ok(false);
                    }
                    // Only weights that loaded count: a rejected record is counted and waited past.
                    loaded |= apply_weights(sample, run, &mut host.policies[k], rejects).is_some();
                }
            }
            if !loaded {
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    for i in 0..host.streams.len() {
        if let Some(k) = host.slot_of(host.streams[i].run) {
            // After a restart the learner already holds this stream's first episodes.
            let actor = host.streams[i].actor as usize;
            let p = &host.policies[k];
            let (episodes, steps) = (
                p.episodes.get(actor).copied().unwrap_or(0),
                p.consumed_of(host.streams[i].actor),
            );
            if episodes > 0 {
                tracing::info!(
                    run = host.streams[i].run,
                    episodes,
                    "taking the stream up where the learner's checkpoint left it"
                );
            }
            let version = p.version;
            host.streams[i].take_up(episodes, steps);
            host.streams[i].weights_arrived(version, steps);
        }
    }
    Ok(true)
}

/// Plays every stream to its last episode or a `Stop`, following the weights and the PPR
/// updates between turns of `STEPS_PER_TURN` rounds.
fn play(
    plan: &Plan,
    keys: &Keys,
    host: &mut Host,
    channels: &Channels,
    advisor: &mut AdviceClient,
    rejects: &mut Rejects,
) -> Result<ActorReport> {
    let mut report = ActorReport::default();
    let mut last_flush = vec![Instant::now(); host.streams.len()];
    let mut gone = BTreeSet::new();
    loop {
        let mut restart = false;
        let stopped = poll_control(&channels.control, rejects, |c| {
            follow_control(host, c, &mut report.rolled_back, &mut restart)
        });
        if let Some(reason) = stopped {
            report.stop_reason = reason;
            report.restart = restart;
            return Ok(report);
        }
        if let Some(end) = follow_learner(
            plan,
            channels,
            host,
            &mut gone,
            rejects,
            &mut report.rolled_back,
        )? {
            (report.stop_reason, report.restart) = end;
            return Ok(report);
        }
        while let Ok(sample) = channels.weights_rx.try_recv() {
            on_weights(sample, keys, plan, host, rejects);
        }
        advisor.poll_updates();
        let mut stepped = false;
        // A human run's round can wait for its person: look at the network after every one.
        let turn = if advisor.has_human() {
            1
        } else {
            STEPS_PER_TURN
        };
        for _ in 0..turn {
            // Sync: a stream at an episode's end steps again as soon as its weights come,
            // not at the next turn.
            while let Ok(sample) = channels.weights_rx.try_recv() {
                on_weights(sample, keys, plan, host, rejects);
            }
            match round(plan, host, channels, advisor, &mut last_flush, &mut report)? {
                Round::Stepped => stepped = true,
                Round::Idle | Round::Held => break,
            }
        }
        if host
            .streams
            .iter()
            .all(|s| s.state == StreamState::Finished)
        {
            (report.stop_reason, report.restart) =
                wait_until_taken_in(plan, keys, host, channels, &mut gone, rejects, &mut report)?;
            return Ok(report);
        }
        if !stepped && let Ok(sample) = channels.weights_rx.recv_timeout(Duration::from_millis(20))
        {
            on_weights(sample, keys, plan, host, rejects);
        }
    }
}

/// Every episode is played: waits until the learner has taken in every transition this process
/// sent (its weights say how many), so that a run ends with nothing left in flight. Returns
/// the stop reason, and whether it is a `Restart`.
fn wait_until_taken_in(
    plan: &Plan,
    keys: &Keys,
    host: &mut Host,
    channels: &Channels,
    gone: &mut BTreeSet<u32>,
    rejects: &mut Rejects,
    report: &mut ActorReport,
) -> Result<(String, bool)> {
    let until = Instant::now() + TAKEN_IN_WAIT;
    while (0..host.streams.len()).any(|i| !host.all_taken_in(i)) {
        let mut restart = false;
        if let Some(reason) = poll_control(&channels.control, rejects, |c| {
            follow_control(host, c, &mut report.rolled_back, &mut restart)
        }) {
            return Ok((reason, restart));
        }
        if Instant::now() > until {
            let left: u64 = (0..host.streams.len()).map(|i| host.unconsumed(i)).sum();
            tracing::warn!(
                "the learner has not taken in {left} transitions after {TAKEN_IN_WAIT:?}"
            );
            return Ok((
                format!("{EVERY_EPISODE_DONE}; {left} transitions not taken in"),
                false,
            ));
        }
        if let Some(end) =
            follow_learner(plan, channels, host, gone, rejects, &mut report.rolled_back)?
        {
            return Ok(end);
        }
        if let Ok(sample) = channels.weights_rx.recv_timeout(Duration::from_millis(20)) {
            on_weights(sample, keys, plan, host, rejects);
        }
    }
    Ok((EVERY_EPISODE_DONE.into(), false))
}

/// One step of every running stream: one advice round for all of them, the steps, then the
/// transitions and stats that are due. An async stream too far ahead of the learner, and a human
/// run without its person's answer, sit the round out.
fn round(
    plan: &Plan,
    host: &mut Host,
    channels: &Channels,
    advisor: &mut AdviceClient,
    last_flush: &mut [Instant],
    report: &mut ActorReport,
) -> Result<Round> {
    let batch_size = plan.config.actors.batch_transitions;
    let sync = plan.config.schedule == bpa_protocol::plan::Schedule::Sync;
    let per_batch =
        sync && plan.config.actors.weights_every == bpa_protocol::plan::WeightsEvery::Batch;
    let mut running: Vec<usize> = (0..host.streams.len())
        .filter(|&i| host.streams[i].state == StreamState::Running)
        .collect();
    if running.is_empty() {
        return Ok(Round::Idle);
    }
    if !sync {
        let ahead = MAX_UNCONSUMED_BATCHES * batch_size as u64;
        running.retain(|&i| host.unconsumed(i) < ahead);
        if running.is_empty() {
            report.held_for_learner += 1;
            return Ok(Round::Held);
        }
    }
    // A reuse-first stream takes what its run's table keeps for the state, when the entry is
    // strong enough, instead of asking.
    let min = plan.config.advice.reuse_first_min_probability;
    let mut first = vec![None; host.streams.len()];
    for &i in &running {
        let s = &host.streams[i];
        if s.advice_wanted().is_some() {
            first[i] = advisor.first_reuse(s.run, s.advisor_view(), min);
        }
    }
    let asking: Vec<usize> = running
        .iter()
        .copied()
        .filter(|&i| first[i].is_none() && host.streams[i].advice_wanted().is_some())
        .collect();
    let mut wants = Vec::with_capacity(asking.len());
    for &i in &asking {
        let run = host.streams[i].run;
        let shown = if advisor.is_human(run) {
            let k = host.slot_of(run).unwrap_or(0);
            Some(
                host.streams[i]
                    .step_view(&mut host.policies[k])
                    .map_err(|e| anyhow::anyhow!("run {run}: the policy: {e}"))?,
            )
        } else {
            None
        };
        let s = &host.streams[i];
        wants.push(Want {
            run,
            actor: s.actor,
            obs: s.advisor_view(),
            step: s.total_steps(),
            episode: s.episodes_done,
            lease: s.lease,
            shown,
        });
    }
    let asked_at = Instant::now();
    let answers = advisor.ask_round(&wants);
    report.advice_wait_seconds += asked_at.elapsed().as_secs_f64();
    drop(wants);
    let mut advice = vec![None; host.streams.len()];
    let mut held = vec![false; host.streams.len()];
    for (&i, a) in asking.iter().zip(answers) {
        match a {
            Answer::Given(a) => advice[i] = Some(a),
            // A human run steps only on its person's answer (or its node's "no advice").
            Answer::Held | Answer::Missing => held[i] = advisor.is_human(host.streams[i].run),
        }
    }
    if running.iter().all(|&i| held[i]) {
        return Ok(Round::Held);
    }
    report.rounds += 1;
    for i in running {
        if held[i] {
            continue;
        }
        let k = host.slot_of(host.streams[i].run).unwrap_or(0);
        let stream = &mut host.streams[i];
        let kept = match advice[i] {
            None if stream.keeps_advice() => advisor.kept(stream.run, stream.advisor_view()),
            _ => None,
        };
        if let Some(a) = advice[i]
            && let Some(action) = a.action
        {
            advisor.remember(stream.run, a.cluster, action);
        }
        if stream.keeps_advice() {
            advisor.tick(stream.run);
        }
        let ended = match first[i] {
            Some(reuse) => stream.step_reusing(reuse),
            None => stream.step(&mut host.policies[k], advice[i], kept),
        }
        .map_err(|e| anyhow::anyhow!("run {}: the policy: {e}", stream.run))?;
        // Sync: the learner trains on an episode as soon as it ends, so flush there. Async:
        // full batches, or whatever waited longer than FLUSH_AFTER, or the last episode. Sync
        // streams that take weights after every batch flush on counts alone, so that where the
        // policy changes never depends on timing.
        let flush = stream.pending_len() >= batch_size
            || (ended.is_some() && (sync || stream.state == StreamState::Finished))
            || (!per_batch && last_flush[i].elapsed() > FLUSH_AFTER);
        if flush {
            last_flush[i] = Instant::now();
            if let Some(batch) = stream.take_batch() {
                report.transitions += batch.len() as u64;
                channels.transitions[i]
                    .put(encode(&batch)?)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("publishing transitions: {e}"))?;
                // Weights that no training changed are not waited for (nor published): the
                // stream goes on with the ones it has, which are the learner's.
                let after = stream.sent();
                if per_batch
                    && ended.is_none()
                    && plan
                        .config
                        .batch_may_change_weights(after - batch.len() as u64, after)
                {
                    stream.wait_for_sent();
                }
            }
        }
        if let Some(stats) = ended {
            report.episodes += 1;
            channels.stats[i]
                .put(encode(&stats)?)
                .wait()
                .map_err(|e| anyhow::anyhow!("publishing stats: {e}"))?;
        }
    }
    Ok(Round::Stepped)
}
