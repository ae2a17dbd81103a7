//! The message types, one section per channel (see `docs/ARCHITECTURE.md` for the key of each).
//!
//! Float arrays travel as little-endian byte blobs (`serde_bytes`), never element by element.
//! `run` is the index of the run in the [`crate::plan::Plan`]; receivers check it against the key.

use serde::{Deserialize, Serialize};
use serde_bytes::ByteBuf;

use crate::codec::{Message, MessageKind};

/// Packs `f32`s into a little-endian blob.
pub fn f32_blob(values: &[f32]) -> ByteBuf {
    let mut bytes = Vec::with_capacity(values.len() * 4);
    for v in values {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    ByteBuf::from(bytes)
}

/// Packs `u32` values little endian (a transition batch's spans).
pub fn u32_blob(values: &[u32]) -> ByteBuf {
    ByteBuf::from(
        values
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>(),
    )
}

/// The `u32` values of a little-endian blob (a trailing partial value is ignored).
pub fn u32s_in(blob: &[u8]) -> impl Iterator<Item = u32> + '_ {
    blob.chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

/// Unpacks a little-endian `f32` blob; `None` when its length is not a multiple of 4.
pub fn f32s_of(blob: &[u8]) -> Option<Vec<f32>> {
    if !blob.len().is_multiple_of(4) {
        return None;
    }
    Some(f32s_in(blob).collect())
}

/// The f32 values of a blob, read in place (a trailing partial value is ignored).
fn f32s_in(blob: &[u8]) -> impl Iterator<Item = f32> + '_ {
    blob.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

// ---- transitions: actor -> learner ------------------------------------------------------------

/// Bit 0 of a transition flag: the episode terminated (no bootstrapping from the next state).
pub const FLAG_TERMINATED: u8 = 1;
/// Bit 1: the episode ended here (terminated or truncated by the step limit).
pub const FLAG_EPISODE_END: u8 = 2;

/// Consecutive transitions of one environment stream of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransitionBatch {
    /// The run's index in the plan (`Plan::runs`).
    pub run: u32,
    /// Actor index within the run (several actors may feed one run).
    pub actor: u32,
    /// Values in one observation.
    pub obs_dim: u32,
    /// `len × obs_dim` values: f32 little endian, or for image observations (which the plan
    /// says) one byte per value, standing for `byte / 255`.
    pub states: ByteBuf,
    /// `len` actions, one byte each.
    pub actions: ByteBuf,
    /// `len` f32: the reward stored for learning (may differ from the environment's).
    pub rewards: ByteBuf,
    /// `len × obs_dim` values, as `states`: the state each transition led to.
    pub next_states: ByteBuf,
    /// `len` bytes of `FLAG_*` bits.
    pub flags: ByteBuf,
    /// `len` u32 little endian: the environment steps each transition spans (1, or more where
    /// the robot drove straight by itself up to the next decision, `env.decide`).
    pub spans: ByteBuf,
    /// Episodes this actor had finished before the first transition of the batch.
    pub episodes_done: u64,
    /// The run's lease the sending actor holds (see `LeaseGrant`); 0 for fixed assignments.
    pub lease: u32,
}

/// A transition batch whose blobs do not have the lengths it claims.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BatchShapeError {
    /// A blob of another length than its transitions need.
    #[error("{field} has {got} bytes, {want} expected for {transitions} transitions")]
    Length {
        /// The blob.
        field: &'static str,
        /// Its length in bytes.
        got: usize,
        /// The length its transitions need.
        want: usize,
        /// Transitions in the batch.
        transitions: usize,
    },
    /// Transitions with observations of no value.
    #[error("obs_dim is 0")]
    NoObservation,
}

impl TransitionBatch {
    /// Transitions in the batch.
    pub fn len(&self) -> usize {
        self.actions.len()
    }
    /// Whether the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
    /// Checks that every blob has the length the batch claims, with observations of
    /// `bytes_per_value` bytes a value (4: f32; 1: image bytes).
    pub fn check_shapes(&self, bytes_per_value: usize) -> Result<(), BatchShapeError> {
        let n = self.len();
        let d = self.obs_dim as usize;
        let checks = [
            ("states", self.states.len(), n * d * bytes_per_value),
            (
                "next_states",
                self.next_states.len(),
                n * d * bytes_per_value,
            ),
            ("rewards", self.rewards.len(), n * 4),
            ("flags", self.flags.len(), n),
            ("spans", self.spans.len(), n * 4),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(BatchShapeError::Length {
                    field: name,
                    got,
                    want,
                    transitions: n,
                });
            }
        }
        if d == 0 && n > 0 {
            return Err(BatchShapeError::NoObservation);
        }
        Ok(())
    }

    /// The first reward or (f32) state value that is NaN or infinite, described; `None` when
    /// every value is finite. Image bytes are always finite.
    pub fn first_non_finite(&self, bytes_per_value: usize) -> Option<String> {
        let mut blobs = vec![("rewards", &self.rewards)];
        if bytes_per_value == 4 {
            blobs.push(("states", &self.states));
            blobs.push(("next_states", &self.next_states));
        }
        blobs.into_iter().find_map(|(name, blob)| {
            f32s_in(blob)
                .enumerate()
                .find(|(_, v)| !v.is_finite())
                .map(|(i, v)| format!("{name}[{i}] is {v}"))
        })
    }
}

impl Message for TransitionBatch {
    const KIND: MessageKind = MessageKind::TransitionBatch;
}

// ---- weights: learner -> actors ---------------------------------------------------------------

/// The current policy of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyWeights {
    /// The run's index in the plan.
    pub run: u32,
    /// Episodes of the run the learner had consumed when it published these weights
    /// (`sync` actors wait for `version >= episodes they finished`).
    pub version: u64,
    /// Gradient updates made so far.
    pub updates: u64,
    /// Transitions taken into the run's replay from each of its actors (by actor index): an
    /// async actor holds back when it is too far ahead, a sync one taking weights after every
    /// batch waits for its batch to be counted, and each finishes only once all of its
    /// transitions are in.
    pub consumed: Vec<u64>,
    /// Episodes the learner has taken in from each actor of the run: a restarted actor takes
    /// its streams up at these.
    pub episodes: Vec<u64>,
    /// The run's lease these weights belong to (after a roll-back, a new actor takes only
    /// weights of its own lease).
    pub lease: u32,
    /// burn record bytes (burnpack) of the Q-network.
    pub record: ByteBuf,
}

impl Message for PolicyWeights {
    const KIND: MessageKind = MessageKind::PolicyWeights;
}

// ---- stats: actor -> launcher -----------------------------------------------------------------

/// One finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// The run's index in the plan.
    pub run: u32,
    /// The sending actor's index within the run.
    pub actor: u32,
    /// Index of the episode within this actor's stream, warm-up episodes included.
    pub episode: u64,
    /// False for the unrecorded warm-up episodes.
    pub recorded: bool,
    /// The environment's reward (for CartPole: the number of steps), not the stored reward.
    pub reward: f64,
    /// Environment steps.
    pub steps: u32,
    /// Steps the agent chose the action of (every step unless `env.decide` says otherwise):
    /// the transitions stored, the denominator of the advice share.
    pub decisions: u32,
    /// Decisions on which advice was given.
    pub interactions: u32,
    /// Steps on which a PPR action was reused.
    pub reuses: u32,
    /// The episode succeeded: navigation reached the goal, CartPole balanced to the step limit.
    pub succeeded: bool,
    /// Navigation: collisions in the episode (0 for CartPole).
    pub collisions: u32,
    /// ε at the episode's last step.
    pub epsilon: f64,
    /// Wall milliseconds the episode took in the actor (waiting for weights included).
    pub wall_ms: u64,
    /// The run's lease the sending actor holds.
    pub lease: u32,
    /// The advisor's view of each state whose action was a PPR reuse, in step order
    /// (`reuses × view values` f32): `bpa report` asks the oracle about them afterwards (the
    /// PPR accuracy), so that no actor ever consults it.
    pub reused_views: ByteBuf,
    /// The action reused in each of those states.
    pub reused_actions: ByteBuf,
}

impl EpisodeStats {
    /// Why the reused states do not fit `reuses` and a view of `view_dim` values, if they do
    /// not.
    pub fn reuse_shape_error(&self, view_dim: usize) -> Option<String> {
        let Some(views) = f32s_of(&self.reused_views) else {
            return Some("reused_views is not f32s".into());
        };
        let n = self.reused_actions.len();
        if n != self.reuses as usize || views.len() != n * view_dim {
            return Some(format!(
                "{} reused actions and {} view values for {} reuses of {view_dim} values",
                n,
                views.len(),
                self.reuses
            ));
        }
        views
            .iter()
            .find(|v| !v.is_finite())
            .map(|v| format!("a reused state holds {v}"))
    }
}

impl Message for EpisodeStats {
    const KIND: MessageKind = MessageKind::EpisodeStats;
}

// ---- metrics: learner and advisor -> launcher (TensorBoard) ----------------------------------

/// How often a learner reports a run's training scalars: at every update count that is a
/// multiple of this (with `[results] tensorboard`).
pub const TRAIN_METRICS_EVERY_UPDATES: u64 = 10;

/// A run's training scalars, as the learner had them after `updates` gradient updates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainMetrics {
    /// The run's index in the plan.
    pub run: u32,
    /// Gradient updates made (the x axis of `train/…`).
    pub updates: u64,
    /// The loss of the last update (for `keras-fit`, the mean of its call's slices).
    pub loss: f32,
    /// The mean over the last update's batch of the largest Q-value of each state.
    pub mean_max_q: f32,
    /// The learning rate the next update takes.
    pub learning_rate: f64,
}

impl Message for TrainMetrics {
    const KIND: MessageKind = MessageKind::TrainMetrics;
}

/// A run's counts as its advisor has them (sent every few hundred milliseconds while they move).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdvisorMetrics {
    /// The run's index in the plan.
    pub run: u32,
    /// States of the run the advisor answered (the run's PPR clock).
    pub answers: u64,
    /// Persistent runs: clusters with an entry in the run's PPR table.
    pub ppr_entries: u32,
    /// Persistent runs: entries whose reuse probability is above 0 at the run's step.
    pub ppr_live: u32,
}

impl Message for AdvisorMetrics {
    const KIND: MessageKind = MessageKind::AdvisorMetrics;
}

// ---- control: launcher -> everyone ------------------------------------------------------------

/// The reason a `Stop` gives when the experiment ran to its end (any other reason: it stopped
/// early); the human page tells its person "finished" on this one only.
pub const EVERY_RUN_FINISHED: &str = "every run finished";

/// What the launcher tells every process of the experiment (on `control`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Control {
    /// Every run is finished (or the experiment is aborted): flush, save and exit.
    Stop {
        /// Why.
        reason: String,
    },
    /// One run is finished (solved early): its actors stop stepping it.
    EndRun {
        /// The run's index in the plan.
        run: u32,
    },
    /// The actor holding `run` died: the learner and the advisor take the run back to its
    /// checkpoint at `episode` (0: afresh), and from now on count only messages of `lease`.
    Rollback {
        /// The run's index in the plan.
        run: u32,
        /// The checkpoint's episode boundary.
        episode: u64,
        /// The run's new lease.
        lease: u32,
    },
    /// The launcher restarts its processes from the checkpoints: every process stops as on
    /// `Stop`, except the actors of the pool, which drop their runs and ask for leases again.
    Restart {
        /// Why.
        reason: String,
    },
}

impl Message for Control {
    const KIND: MessageKind = MessageKind::Control;
}

// ---- advice: actor <-> advisor service (query / reply) ----------------------------------------

/// Advice requests for several environments of one run, batched.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdviceQuery {
    /// The run's index in the plan.
    pub run: u32,
    /// The asking actor's index within the run.
    pub actor: u32,
    /// Environment index within the actor, one per state.
    pub envs: Vec<u32>,
    /// Values in one advisor view (`states` holds `envs.len()` of them).
    pub obs_dim: u32,
    /// `envs.len() × obs_dim` f32.
    pub states: ByteBuf,
    /// Steps each asking stream has taken (informational: the advisor counts the run's steps
    /// itself, and PPR decays by those).
    pub steps: Vec<u64>,
    /// The episode each asking stream is in (warm-up included): the advisor saves a run's
    /// table at the same episode boundaries as the learner.
    pub episodes: Vec<u64>,
    /// The run's lease the asking actor holds.
    pub lease: u32,
    /// Human runs: what the person is shown of the step (one stream per human run).
    pub shown: Option<StepView>,
}

/// What a person sees of one step of a human run besides the advisor's view of the state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepView {
    /// Episode index of the stream, warm-up episodes included.
    pub episode: u64,
    /// Steps taken in this episode.
    pub step: u32,
    /// Reward so far in this episode.
    pub reward: f64,
    /// ε at this step.
    pub epsilon: f32,
    /// The agent's own greedy action in this state.
    pub greedy: u8,
    /// Navigation: the robot touches a wall or a box.
    pub touching: bool,
    /// Navigation: the frame the agent sees, `64 × 64` RGB bytes row by row; empty otherwise.
    pub frame: ByteBuf,
}

impl Message for AdviceQuery {
    const KIND: MessageKind = MessageKind::AdviceQuery;
}

/// One step's advice for every simulated advised run an actor process hosts, in one query (one
/// message each way per step, however many runs the process hosts). Human runs, which may be
/// held, ask on their run's own key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdviceRound {
    /// One query per simulated advised run of the asking process.
    pub queries: Vec<AdviceQuery>,
}

impl Message for AdviceRound {
    const KIND: MessageKind = MessageKind::AdviceRound;
}

/// The advisor's answers to a round: a reply for each query it accepted (a refused one has
/// none, and its streams go without advice on that step).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdviceRoundReply {
    /// One reply per query the advisor accepted, in the queries' order.
    pub replies: Vec<AdviceReply>,
}

impl Message for AdviceRoundReply {
    const KIND: MessageKind = MessageKind::AdviceRoundReply;
}

/// What the advisor said for each environment of a query, in the same order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdviceReply {
    /// The run's index in the plan.
    pub run: u32,
    /// One entry per environment of the query, in its order.
    pub advice: Vec<Advice>,
    /// Human runs: the person is away, paused, or the step is not due yet; the actor does not
    /// step and asks again (`advice` is then empty).
    pub held: bool,
}

/// The advisor's word on one environment's state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Advice {
    /// The environment's index within the asking actor (as in `AdviceQuery::envs`).
    pub env: u32,
    /// `None`: the advisor was not available on this step.
    pub action: Option<u8>,
    /// The k-means cluster of the state (persistent agents store advice under it).
    pub cluster: u32,
    /// Persistent runs: the run's shared PPR entry for this cluster at this step, if any is left
    /// (the agent reuses it with its probability when it explores).
    pub reuse: Option<PprReuse>,
}

/// A PPR entry an exploring persistent agent may reuse.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PprReuse {
    /// The action the entry keeps.
    pub action: u8,
    /// The probability of reusing it, at the run's current step.
    pub probability: f32,
}

impl Message for AdviceReply {
    const KIND: MessageKind = MessageKind::AdviceReply;
}

// ---- human: advisor service <-> human node (query / reply) ------------------------------------

/// One step of a human run put to the person.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HumanQuery {
    /// The run's index in the plan.
    pub run: u32,
    /// The advisor's view of the state (f32 blob), as in the advice query.
    pub state: ByteBuf,
    /// What the page shows of the step.
    pub shown: StepView,
    /// The scripted oracle's action, which the page never shows (it measures the person).
    pub oracle: u8,
    /// The state's k-means cluster.
    pub cluster: u32,
}

impl Message for HumanQuery {
    const KIND: MessageKind = MessageKind::HumanQuery;
}

/// The person's answer to a [`HumanQuery`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HumanAnswer {
    /// The run's index in the plan.
    pub run: u32,
    /// The episode the answer is about (warm-up included).
    pub episode: u64,
    /// The step of that episode it is about.
    pub step: u32,
    /// No answer yet (away, paused, or not due): the actor asks again.
    pub held: bool,
    /// The key's action; `None`: no key held, no advice.
    pub action: Option<u8>,
    /// From the frame shown to the key that answered, ms; `None` without a key, or when the
    /// key was already down before the frame was shown.
    pub latency_ms: Option<u32>,
}

impl Message for HumanAnswer {
    const KIND: MessageKind = MessageKind::HumanAnswer;
}

// ---- advice-log: advisor service -> launcher --------------------------------------------------

/// One step a person was asked about: a row of `runs/<run>/advice.csv`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdviceRecord {
    /// The run's index in the plan.
    pub run: u32,
    /// The episode of the step (warm-up included).
    pub episode: u64,
    /// The step within the episode.
    pub step: u32,
    /// When the answer came, ms since the Unix epoch.
    pub wall_ms: u64,
    /// The person's advice; `None`: no advice on this step.
    pub action: Option<u8>,
    /// The oracle's action in the same state (the person's accuracy is measured against it).
    pub oracle_action: u8,
    /// The state's k-means cluster.
    pub cluster: u32,
    /// Frame shown to key pressed, ms; `None` without a key.
    pub latency_ms: Option<u32>,
}

impl Message for AdviceRecord {
    const KIND: MessageKind = MessageKind::AdviceRecord;
}

// ---- ppr: advisor service -> actors -----------------------------------------------------------

/// Changes to a run's shared cluster → action table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PprUpdate {
    /// The run's index in the plan.
    pub run: u32,
    /// The run's step counter the probabilities refer to.
    pub step: u64,
    /// The entries stored since the last update (a cluster's newest only).
    pub entries: Vec<PprEntry>,
}

/// One cluster's entry of a PPR table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PprEntry {
    /// The k-means cluster.
    pub cluster: u32,
    /// The action kept for it.
    pub action: u8,
    /// Reuse probability at `step`.
    pub probability: f32,
}

impl PprUpdate {
    /// The first entry whose probability is not a number in [0, 1], described.
    pub fn first_bad_probability(&self) -> Option<String> {
        self.entries
            .iter()
            .find(|e| !(0.0..=1.0).contains(&e.probability))
            .map(|e| {
                format!(
                    "cluster {}: probability {} is not in [0, 1]",
                    e.cluster, e.probability
                )
            })
    }
}

impl Message for PprUpdate {
    const KIND: MessageKind = MessageKind::PprUpdate;
}

/// The advisor's k-means model, so that an actor can place a state in its cluster itself (and
/// reuse its PPR replica) when no advice reply comes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClusterModel {
    /// Values in the advisor's view of a state (what advice queries carry).
    pub obs_dim: u32,
    /// The values of the view k-means works on, by index.
    pub features: Vec<u32>,
    /// `k × features.len()` f32, row by row; cluster `i` is row `i`.
    pub centroids: ByteBuf,
}

impl Message for ClusterModel {
    const KIND: MessageKind = MessageKind::ClusterModel;
}

// ---- leases: actor <-> launcher (query / reply) -------------------------------------------------

/// An actor without a fixed assignment asks the launcher for runs to play.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeaseRequest {
    /// The actor's id: the last chunk of its liveliness token `alive/actor/<id>`; a lease ends
    /// when that token goes.
    pub actor: String,
    /// The most runs it wants at once.
    pub max_runs: u32,
}

impl Message for LeaseRequest {
    const KIND: MessageKind = MessageKind::LeaseRequest;
}

/// One run granted to an actor, with every stream of the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LeasedRun {
    /// The run's index in the plan.
    pub run: u32,
    /// The lease the actor holds it under (its messages carry it).
    pub lease: u32,
}

/// The launcher's answer to a `LeaseRequest`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeaseGrant {
    /// The runs granted.
    pub runs: Vec<LeasedRun>,
    /// Every run is finished: nothing will be left to claim, ever (the actor exits). With no
    /// runs and not finished, the others hold the rest: ask again later (a holder may die).
    pub finished: bool,
}

impl Message for LeaseGrant {
    const KIND: MessageKind = MessageKind::LeaseGrant;
}
