//! The actor process: hosts the environment streams of its assignment, keeps a copy of each
//! run's policy, publishes transitions and episode stats, and follows the weights.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use burn::prelude::Device;
use zenoh::Wait;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};

use bpa_protocol::inbox::{decode_sample, poll_stop};
use bpa_protocol::keys::{Channel, Role};
use bpa_qnet::{NetShape, QNet, greedy_actions};

use bpa_protocol::messages::PolicyWeights;
use bpa_protocol::plan::{ActorAssignment, Plan};
use bpa_protocol::rejects::{Reason, Rejects};
use bpa_protocol::{Keys, encode};

use crate::advice::{AdviceClient, Want};
use crate::stream::{Greedy, Stream, StreamState};

/// Steps each stream runs before the loop looks at the network again.
const STEPS_PER_TURN: usize = 64;
/// Async: the longest transitions wait in an actor before they are sent.
const FLUSH_AFTER: Duration = Duration::from_millis(50);
/// How long an actor with advised runs waits for the advisor before it starts.
const ADVISOR_WAIT: Duration = Duration::from_secs(120);
/// How long an actor waits for the learner to appear.
const LEARNER_WAIT: Duration = Duration::from_secs(60);

/// A run's policy as this process knows it.
struct RunPolicy {
    net: QNet,
    version: u64,
    device: Device,
    obs_dim: usize,
}

impl Greedy for RunPolicy {
    fn greedy(&mut self, obs: &[f32]) -> Result<usize, String> {
        greedy_actions(&self.net, obs, self.obs_dim, &self.device)?
            .first()
            .copied()
            .ok_or_else(|| "no action".to_string())
    }
}

#[derive(Debug, Default, serde::Serialize)]
pub struct ActorReport {
    pub episodes: u64,
    pub transitions: u64,
    pub rejected: std::collections::BTreeMap<String, u64>,
    pub stop_reason: String,
    /// Advised steps that went without advice because no reply came before the deadline.
    pub advice_missed: u64,
}

/// Runs the streams of `assignment` to their last episode (or until a `Stop`).
pub fn run(
    plan: &Plan,
    assignment: &ActorAssignment,
    session: &zenoh::Session,
) -> Result<ActorReport> {
    let keys = Keys::new(&plan.config.name).map_err(anyhow::Error::msg)?;
    let shape = NetShape::of_plan(plan);
    let device = Device::flex();
    let mut streams: Vec<Stream> = assignment
        .slots
        .iter()
        .map(|&(run, actor)| Stream::new(plan, run, actor))
        .collect::<Result<_, String>>()
        .map_err(anyhow::Error::msg)?;
    let mut run_ids: Vec<u32> = assignment.slots.iter().map(|s| s.0).collect();
    run_ids.sort_unstable();
    run_ids.dedup();
    // policies[k] belongs to run_ids[k]
    let mut policies: Vec<RunPolicy> = run_ids
        .iter()
        .map(|_| {
            Ok(RunPolicy {
                net: QNet::new(&shape, &device)?,
                version: 0,
                device: device.clone(),
                obs_dim: shape.obs_dim,
            })
        })
        .collect::<Result<_, String>>()
        .map_err(anyhow::Error::msg)?;
    let slot_of = |run: u32| run_ids.binary_search(&run).ok();
    let served = Served {
        keys: &keys,
        plan,
        run_ids: &run_ids,
    };
    let mut have_weights = vec![false; run_ids.len()];

    // Weights of every served run arrive on one channel.
    let (tx, weights_rx) = mpsc::channel::<Sample>();
    let mut subscribers = Vec::new();
    for &run in &run_ids {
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
        .declare_subscriber(keys.alive(Role::Learner))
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
    let transition_pubs = streams
        .iter()
        .map(|s| publish(Channel::Transitions, s.run))
        .collect::<Result<Vec<_>>>()?;
    let stats_pubs = streams
        .iter()
        .map(|s| publish(Channel::Stats, s.run))
        .collect::<Result<Vec<_>>>()?;

    // Wait for the learner, then fetch each run's current weights from its queryable.
    let deadline = Instant::now() + LEARNER_WAIT;
    let mut learner_up = false;
    while !learner_up {
        if Instant::now() > deadline {
            bail!(
                "no learner for experiment `{}` appeared within {LEARNER_WAIT:?}",
                plan.config.name
            );
        }
        if let Ok(Some(s)) = learner.recv_timeout(Duration::from_millis(100)) {
            learner_up = s.kind() == SampleKind::Put;
        }
    }
    let mut rejects = Rejects::default();
    for (k, &run) in run_ids.iter().enumerate() {
        let key = keys.run_channel(&plan.runs[run as usize].name, Channel::Weights);
        while !have_weights[k] {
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
                    // Only weights that loaded count: a rejected record is counted and waited past.
                    if apply_weights(sample, run, &mut policies[k], &mut rejects).is_some() {
                        have_weights[k] = true;
                    }
                }
            }
            if !have_weights[k] {
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    for s in &mut streams {
        if let Some(k) = slot_of(s.run) {
            s.weights_arrived(policies[k].version);
        }
    }
    tracing::info!(streams = streams.len(), runs = run_ids.len(), "actor ready");

    // Advised runs: wait for the advisor (it fits its clusters first), then ask it every step.
    let view_dim = plan.config.env.advisor_view_names().len();
    let mut advisor = AdviceClient::declare(session, plan, &run_ids, view_dim)?;
    if advisor.advises_any() {
        let until = Instant::now() + ADVISOR_WAIT;
        let mut up = false;
        while !up && Instant::now() < until {
            let tokens = session
                .liveliness()
                .get(keys.alive(Role::Advisor))
                .timeout(Duration::from_millis(500))
                .wait()
                .map_err(|e| anyhow::anyhow!("looking for the advisor: {e}"))?;
            up = tokens.recv().is_ok_and(|r| r.result().is_ok());
            if !up {
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        if !up {
            tracing::warn!(
                "no advisor within {ADVISOR_WAIT:?}: advised runs go on without advice until one answers"
            );
        }
    }
    let mut report = ActorReport::default();
    let batch_size = plan.config.actors.batch_transitions;
    let sync = plan.config.schedule == bpa_protocol::plan::Schedule::Sync;
    let mut last_flush = vec![Instant::now(); streams.len()];
    loop {
        if let Some(reason) = poll_stop(&control, &mut rejects, |run| {
            for s in streams.iter_mut().filter(|s| s.run == run) {
                s.end();
            }
        }) {
            report.stop_reason = reason;
            break;
        }
        while let Ok(Some(s)) = learner.try_recv() {
            if s.kind() == SampleKind::Delete {
                bail!("the learner went away");
            }
        }
        while let Ok(sample) = weights_rx.try_recv() {
            on_weights(sample, &served, &mut policies, &mut rejects, &mut streams);
        }
        advisor.poll_updates();
        let mut stepped = false;
        for _ in 0..STEPS_PER_TURN {
            let running: Vec<usize> = (0..streams.len())
                .filter(|&i| streams[i].state == StreamState::Running)
                .collect();
            if running.is_empty() {
                break;
            }
            stepped = true;
            let asking: Vec<usize> = running
                .iter()
                .copied()
                .filter(|&i| streams[i].advice_wanted().is_some())
                .collect();
            let wants: Vec<Want> = asking
                .iter()
                .map(|&i| Want {
                    run: streams[i].run,
                    actor: streams[i].actor,
                    obs: streams[i].advisor_view(),
                    step: streams[i].total_steps(),
                })
                .collect();
            let answers = advisor.ask_round(&wants);
            let mut advice = vec![None; streams.len()];
            for (&i, a) in asking.iter().zip(answers) {
                advice[i] = a;
            }
            for i in running {
                let stream = &mut streams[i];
                let k = slot_of(stream.run).unwrap_or(0);
                let kept = match advice[i] {
                    None if stream.is_persistent() => {
                        advisor.kept(stream.run, stream.advisor_view())
                    }
                    _ => None,
                };
                if stream.is_persistent() {
                    advisor.tick(stream.run);
                }
                let ended = stream
                    .step(&mut policies[k], advice[i], kept)
                    .map_err(|e| anyhow::anyhow!("run {}: the policy: {e}", stream.run))?;
                // Sync: the learner trains on an episode as soon as it ends, so flush there.
                // Async: full batches, or whatever waited longer than FLUSH_AFTER, or the last
                // episode.
                let flush = stream.pending_len() >= batch_size
                    || (ended.is_some() && (sync || stream.state == StreamState::Finished))
                    || last_flush[i].elapsed() > FLUSH_AFTER;
                if flush {
                    last_flush[i] = Instant::now();
                    if let Some(batch) = stream.take_batch() {
                        report.transitions += batch.len() as u64;
                        transition_pubs[i]
                            .put(encode(&batch)?)
                            .wait()
                            .map_err(|e| anyhow::anyhow!("publishing transitions: {e}"))?;
                    }
                }
                if let Some(stats) = ended {
                    report.episodes += 1;
                    stats_pubs[i]
                        .put(encode(&stats)?)
                        .wait()
                        .map_err(|e| anyhow::anyhow!("publishing stats: {e}"))?;
                }
            }
        }
        if streams.iter().all(|s| s.state == StreamState::Finished) {
            report.stop_reason = "every episode done".into();
            break;
        }
        if !stepped && let Ok(sample) = weights_rx.recv_timeout(Duration::from_millis(20)) {
            on_weights(sample, &served, &mut policies, &mut rejects, &mut streams);
        }
    }
    drop(subscribers);
    report.rejected = rejects.to_map();
    report.advice_missed = advisor.missed;
    for (k, v) in advisor.rejects.to_map() {
        *report.rejected.entry(k).or_default() += v;
    }
    tracing::info!(episodes = report.episodes, rejected = rejects.total(), reason = %report.stop_reason, "actor stopping");
    Ok(report)
}

/// Which runs this process serves, to route incoming weights.
struct Served<'a> {
    keys: &'a Keys,
    plan: &'a Plan,
    run_ids: &'a [u32],
}

/// Routes one weights sample to its run's policy and wakes that run's waiting streams.
fn on_weights(
    sample: Sample,
    served: &Served,
    policies: &mut [RunPolicy],
    rejects: &mut Rejects,
    streams: &mut [Stream],
) {
    let key = sample.key_expr().as_str().to_string();
    let run = served
        .keys
        .run_of(&key)
        .and_then(|name| served.plan.runs.iter().find(|r| r.name == name));
    let Some(k) = run.and_then(|r| served.run_ids.binary_search(&r.index).ok()) else {
        rejects.reject(
            "weights",
            &key,
            Reason::UnknownRun,
            &"not a run of this actor",
        );
        return;
    };
    let run = served.run_ids[k];
    if let Some(version) = apply_weights(&sample, run, &mut policies[k], rejects) {
        for s in streams.iter_mut().filter(|s| s.run == run) {
            s.weights_arrived(version);
        }
    }
}

/// Loads weights from `sample` into `policy` if they are newer; returns their version.
fn apply_weights(
    sample: &Sample,
    run: u32,
    policy: &mut RunPolicy,
    rejects: &mut Rejects,
) -> Option<u64> {
    let key = sample.key_expr().as_str();
    let weights = decode_sample::<PolicyWeights>(sample, "weights", rejects)?;
    if weights.run != run {
        rejects.reject(
            "weights",
            key,
            Reason::RunMismatch,
            &format!("message says run {}", weights.run),
        );
        return None;
    }
    if weights.version < policy.version {
        return Some(policy.version);
    }
    match policy.net.clone().load_bytes(&weights.record) {
        Ok(net) => {
            policy.net = net;
            policy.version = weights.version;
            Some(weights.version)
        }
        Err(e) => {
            rejects.reject("weights", key, Reason::BadRecord, &e);
            None
        }
    }
}
