//! One environment stream: an environment of one run, its generator, its ε-greedy choice, the
//! transitions waiting to be sent and the finished episodes. No networking here.

use std::time::Instant;

use bpa_protocol::messages::{
    Advice, EpisodeStats, FLAG_EPISODE_END, FLAG_TERMINATED, PprReuse, StepView, TransitionBatch,
    f32_blob, u32_blob,
};
use bpa_protocol::plan::{AgentKind, EpsilonConfig, Plan, StoredReward};
use bpa_protocol::rng::{Rng, SeedStream, derive_seed};

use crate::epsilon::epsilon;
use bpa_envs::env::{EnvError, Environment, make_env};
use bpa_qnet::NetError;

/// Where a stream stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamState {
    /// Stepping.
    Running,
    /// Sync schedule: waits for weights of at least this version (episodes the learner took in)
    /// that count at least `consumed` of this stream's transitions (`actors.weights_every`).
    Waiting {
        /// The least weights version.
        version: u64,
        /// The least count of this stream's transitions taken in.
        consumed: u64,
    },
    /// Every episode is done.
    Finished,
}

/// Transitions gathered since the last batch was sent; observations already in their wire
/// encoding (f32 little-endian, or one byte per value for images).
#[derive(Debug, Default)]
struct Pending {
    states: Vec<u8>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    next_states: Vec<u8>,
    flags: Vec<u8>,
    spans: Vec<u32>,
    episodes_done_at_start: u64,
}

/// One environment stream of one run: the environment, its ε and episode counters, and the
/// transitions not yet sent.
pub struct Stream {
    /// The run's index in the plan.
    pub run: u32,
    /// The stream's actor index within its run.
    pub actor: u32,
    agent: AgentKind,
    ep_interactions: u32,
    ep_reuses: u32,
    /// The advisor's view of each state of this episode whose action was reused, and the
    /// action (the stats carry them: `bpa report` judges them with the oracle).
    ep_reused_views: Vec<f32>,
    ep_reused_actions: Vec<u8>,
    env: Box<dyn Environment>,
    /// This stream's seed; episode e's generator is derived from it and e.
    seed: u64,
    rng: Rng,
    epsilon: EpsilonConfig,
    /// The run ends at the episode end where its decisions reach this (0: no budget).
    step_budget: u64,
    /// Decisions before which every action is uniformly random (ε = 1; `[epsilon]
    /// random_before_learning_starts`).
    random_until: u64,
    stored_reward: StoredReward,
    sync: bool,
    warmup: u64,
    total_episodes: u64,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    /// Images travel as bytes.
    image_obs: bool,
    /// What the advisor is told of the current state (advised streams only).
    view: Vec<f32>,
    pending: Pending,
    /// Stepping, waiting for weights, or finished.
    pub state: StreamState,
    /// Transitions sent to the learner so far.
    pub sent: u64,
    /// The run's lease this stream plays under (stamped on what it sends).
    pub lease: u32,
    /// The run was rolled back (its previous actor died, or a restart): nothing it sent counts.
    pub abandoned: bool,
    /// Episodes finished so far (the current episode's index).
    pub episodes_done: u64,
    /// Decisions taken so far (the transitions of the run's stream; the advice query's steps).
    total_steps: u64,
    /// Environment steps of the current episode.
    ep_steps: u32,
    ep_decisions: u32,
    ep_reward: f64,
    ep_epsilon: f64,
    ep_started: Instant,
}

/// A greedy policy to consult: returns the action for an observation, or why it has none.
pub trait Greedy {
    /// The greedy action for `obs`.
    fn greedy(&mut self, obs: &[f32]) -> Result<usize, NetError>;
}

/// Why a stream could not be made or could not step.
#[derive(Debug, thiserror::Error)]
pub enum StreamError {
    /// The plan's environment could not be built.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The policy could not act on the observation.
    #[error(transparent)]
    Policy(#[from] NetError),
    /// A kept (PPR) action the environment does not have.
    #[error("kept action {0} is out of range")]
    KeptAction(usize),
}

impl Stream {
    /// Stream `actor` of run `run` of `plan`, before its first episode.
    pub fn new(plan: &Plan, run: u32, actor: u32) -> Result<Self, StreamError> {
        let spec = &plan.runs[run as usize];
        let env = make_env(&plan.config.env)?;
        let dim = env.obs_dim();
        let image_obs = env.image_obs();
        let mut stream = Stream {
            run,
            actor,
            agent: spec.agent,
            ep_interactions: 0,
            ep_reuses: 0,
            ep_reused_views: Vec::new(),
            ep_reused_actions: Vec::new(),
            env,
            seed: derive_seed(spec.seed, SeedStream::Actor, u64::from(actor)),
            rng: Rng::new(0),
            epsilon: plan.config.epsilon.clone(),
            step_budget: plan.config.step_budget,
            random_until: match plan.config.epsilon {
                EpsilonConfig::Linear {
                    random_before_learning_starts: true,
                    ..
                } => plan.config.dqn.learning_starts as u64,
                _ => 0,
            },
            stored_reward: plan.config.dqn.stored_reward,
            sync: plan.config.schedule == bpa_protocol::plan::Schedule::Sync,
            warmup: plan.config.warmup_episodes,
            total_episodes: plan.config.warmup_episodes + plan.recorded_episodes_of(actor),
            obs: vec![0.0; dim],
            next_obs: vec![0.0; dim],
            image_obs,
            view: Vec::new(),
            pending: Pending::default(),
            state: StreamState::Running,
            sent: 0,
            lease: 0,
            abandoned: false,
            episodes_done: 0,
            total_steps: 0,
            ep_steps: 0,
            ep_decisions: 0,
            ep_reward: 0.0,
            ep_epsilon: 0.0,
            ep_started: Instant::now(),
        };
        stream.state = if stream.sync {
            StreamState::Waiting {
                version: 0,
                consumed: 0,
            }
        } else {
            StreamState::Running
        };
        if stream.total_episodes == 0 {
            stream.state = StreamState::Finished;
        }
        stream.begin_episode();
        Ok(stream)
    }

    fn refresh_view(&mut self) {
        if self.agent != AgentKind::Baseline {
            self.env.advisor_view(&mut self.view);
        }
    }

    /// Values in one observation.
    pub fn obs_dim(&self) -> usize {
        self.obs.len()
    }

    fn begin_episode(&mut self) {
        // Each episode's randomness from the stream's seed and the episode's index alone, so a
        // stream taken up at episode e after a restart plays it as an uninterrupted one would.
        self.rng = Rng::new(derive_seed(
            self.seed,
            SeedStream::Episode,
            self.episodes_done,
        ));
        self.env.reset(&mut self.rng);
        self.env.observe(&mut self.obs);
        self.refresh_view();
        self.ep_steps = 0;
        self.ep_decisions = 0;
        self.ep_reward = 0.0;
        self.ep_interactions = 0;
        self.ep_reuses = 0;
        self.ep_reused_views.clear();
        self.ep_reused_actions.clear();
        self.ep_epsilon = self.epsilon_now();
        self.ep_started = Instant::now();
    }

    /// A restart: the learner has this stream's first `episodes` episodes (`steps` transitions)
    /// from before, so the stream starts at the next one. Only a stream that has not stepped.
    pub fn take_up(&mut self, episodes: u64, steps: u64) {
        if episodes == 0 || self.episodes_done != 0 || self.total_steps != 0 {
            return;
        }
        self.episodes_done = episodes.min(self.total_episodes);
        self.total_steps = steps;
        self.sent = steps;
        self.pending = Pending::default();
        if self.episodes_done >= self.total_episodes {
            self.state = StreamState::Finished;
            return;
        }
        if self.sync {
            self.state = StreamState::Waiting {
                version: self.episodes_done,
                consumed: 0,
            };
        }
        self.begin_episode();
    }

    /// Weights of `version` arrived for this stream's run, counting `consumed` of this stream's
    /// transitions: a waiting stream may go on.
    pub fn weights_arrived(&mut self, version: u64, consumed: u64) {
        if let StreamState::Waiting {
            version: need,
            consumed: need_consumed,
        } = self.state
            && version >= need
            && consumed >= need_consumed
        {
            self.state = StreamState::Running;
        }
    }

    /// Transitions sent to the learner so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// A sync stream that sent a batch mid-episode (`actors.weights_every = "batch"`) waits for
    /// the weights that took it in.
    pub fn wait_for_sent(&mut self) {
        if self.sync && self.state == StreamState::Running {
            self.state = StreamState::Waiting {
                version: self.episodes_done,
                consumed: self.sent,
            };
        }
    }

    /// What an advice query of this step tells the advisor: `Some` for a running advised
    /// stream.
    pub fn advice_wanted(&self) -> Option<&[f32]> {
        (self.state == StreamState::Running && self.agent != AgentKind::Baseline)
            .then_some(self.view.as_slice())
    }

    /// Decisions this stream has taken (the advice query's `steps`; every step unless
    /// `env.decide` says otherwise).
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }

    /// What the advisor is told of the current state (empty for a baseline stream).
    pub fn advisor_view(&self) -> &[f32] {
        &self.view
    }

    /// What the person advising this stream is shown of the current step (human runs).
    pub fn step_view(&self, policy: &mut dyn Greedy) -> Result<StepView, StreamError> {
        let (touching, frame) = self.env.shown();
        Ok(StepView {
            episode: self.episodes_done,
            step: self.ep_steps,
            reward: self.ep_reward,
            epsilon: self.ep_epsilon as f32,
            greedy: policy.greedy(&self.obs)? as u8,
            touching,
            frame: frame.into(),
        })
    }

    /// Whether the run keeps advice (persistent and reuse-first agents).
    pub fn keeps_advice(&self) -> bool {
        self.agent.keeps_advice()
    }

    /// A reuse-first step: the kept `reuse` is taken without asking, and counts as a reuse.
    pub fn step_reusing(&mut self, reuse: PprReuse) -> Result<Option<EpisodeStats>, StreamError> {
        if self.state != StreamState::Running {
            return Ok(None);
        }
        let action = usize::from(reuse.action);
        if action >= self.env.num_actions() {
            return Err(StreamError::KeptAction(action));
        }
        self.refresh_epsilon();
        self.count_reuse(reuse.action);
        self.act(action)
    }

    /// One step in the order of docs/METHOD.md §1: advice (executed when given); otherwise with
    /// probability ε exploration (a persistent agent first reuses its run's PPR entry with the
    /// entry's probability), else the greedy action.
    ///
    /// `advice` is the advisor's reply for this step (`None`: none came); `kept` is what the
    /// actor's PPR replica holds for this state, reused only when no reply came.
    pub fn step(
        &mut self,
        policy: &mut dyn Greedy,
        advice: Option<Advice>,
        kept: Option<PprReuse>,
    ) -> Result<Option<EpisodeStats>, StreamError> {
        if self.state != StreamState::Running {
            return Ok(None);
        }
        self.refresh_epsilon();
        let advice = advice.filter(|_| self.agent != AgentKind::Baseline);
        let n = self.env.num_actions();
        let action = if let Some(a) = advice
            .and_then(|a| a.action)
            .filter(|&a| usize::from(a) < n)
        {
            self.ep_interactions += 1;
            usize::from(a)
        } else if self.rng.chance(self.ep_epsilon) {
            let reuse = match advice {
                Some(a) => a.reuse,
                None => kept,
            }
            .filter(|r| usize::from(r.action) < n);
            match reuse {
                Some(r)
                    if self.agent.keeps_advice() && self.rng.chance(f64::from(r.probability)) =>
                {
                    self.count_reuse(r.action);
                    usize::from(r.action)
                }
                _ => self.rng.below(n as u64) as usize,
            }
        } else {
            policy.greedy(&self.obs)?
        };
        self.act(action)
    }

    /// A linear ε schedule moves with every step (the paper's, with every episode).
    fn refresh_epsilon(&mut self) {
        if matches!(self.epsilon, EpsilonConfig::Linear { .. }) {
            self.ep_epsilon = self.epsilon_now();
        }
    }

    /// ε at this step: the schedule's, or 1 before `random_until` decisions.
    fn epsilon_now(&self) -> f64 {
        if self.total_steps < self.random_until {
            1.0
        } else {
            epsilon(&self.epsilon, self.episodes_done, self.total_steps)
        }
    }

    /// A reuse of `action` in the current state.
    fn count_reuse(&mut self, action: u8) {
        self.ep_reuses += 1;
        self.ep_reused_views.extend_from_slice(&self.view);
        self.ep_reused_actions.push(action);
    }

    /// Plays `action`: the environment steps, the transition is kept, and at an episode's end
    /// its stats come back.
    fn act(&mut self, action: usize) -> Result<Option<EpisodeStats>, StreamError> {
        let outcome = self.env.step(action);
        self.env.observe(&mut self.next_obs);
        self.total_steps += 1;
        self.ep_steps += outcome.steps;
        self.ep_decisions += 1;
        self.ep_reward += outcome.reward;
        let ended = outcome.terminated || outcome.truncated;
        let (stored, terminal) = match self.stored_reward {
            StoredReward::Env => (outcome.reward, outcome.terminated),
            // Authors' code: -1 when the pole falls, +2 at the step limit; both end the target.
            StoredReward::Paper if outcome.terminated => (-1.0, true),
            StoredReward::Paper if outcome.truncated => (2.0, true),
            StoredReward::Paper => (outcome.reward, false),
        };
        let p = &mut self.pending;
        if p.actions.is_empty() {
            p.episodes_done_at_start = self.episodes_done;
        }
        push_obs(&mut p.states, &self.obs, self.image_obs);
        p.actions.push(action as u8);
        p.rewards.push(stored as f32);
        push_obs(&mut p.next_states, &self.next_obs, self.image_obs);
        p.flags.push(
            if terminal { FLAG_TERMINATED } else { 0 } | if ended { FLAG_EPISODE_END } else { 0 },
        );
        p.spans.push(outcome.steps);
        std::mem::swap(&mut self.obs, &mut self.next_obs);
        if !ended {
            self.refresh_view();
            return Ok(None);
        }
        let stats = EpisodeStats {
            run: self.run,
            actor: self.actor,
            episode: self.episodes_done,
            recorded: self.episodes_done >= self.warmup,
            reward: self.ep_reward,
            steps: self.ep_steps,
            decisions: self.ep_decisions,
            interactions: self.ep_interactions,
            reuses: self.ep_reuses,
            succeeded: self.env.succeeded(&outcome),
            collisions: u32::try_from(self.env.collisions()).unwrap_or(u32::MAX),
            epsilon: self.ep_epsilon,
            wall_ms: self.ep_started.elapsed().as_millis() as u64,
            lease: self.lease,
            reused_views: f32_blob(&self.ep_reused_views),
            reused_actions: self.ep_reused_actions.clone().into(),
        };
        self.episodes_done += 1;
        let spent = self.step_budget > 0 && self.total_steps >= self.step_budget;
        self.state = if self.episodes_done >= self.total_episodes || spent {
            StreamState::Finished
        } else if self.sync {
            StreamState::Waiting {
                version: self.episodes_done,
                consumed: 0,
            }
        } else {
            StreamState::Running
        };
        if self.state != StreamState::Finished {
            self.begin_episode();
        }
        Ok(Some(stats))
    }

    /// The run was taken from this actor (rolled back): stop, and wait for nothing it sent.
    pub fn abandon(&mut self) {
        self.end();
        self.abandoned = true;
    }

    /// The run is over (solved early): stop stepping, drop what was not sent.
    pub fn end(&mut self) {
        self.state = StreamState::Finished;
        self.pending = Pending::default();
    }

    /// Transitions waiting to be sent.
    pub fn pending_len(&self) -> usize {
        self.pending.actions.len()
    }

    /// Takes the pending transitions as a batch (None when there are none).
    pub fn take_batch(&mut self) -> Option<TransitionBatch> {
        if self.pending.actions.is_empty() {
            return None;
        }
        let p = std::mem::take(&mut self.pending);
        self.sent += p.actions.len() as u64;
        Some(TransitionBatch {
            run: self.run,
            actor: self.actor,
            obs_dim: self.obs.len() as u32,
            states: p.states.into(),
            actions: p.actions.into(),
            rewards: f32_blob(&p.rewards),
            next_states: p.next_states.into(),
            flags: p.flags.into(),
            spans: u32_blob(&p.spans),
            episodes_done: p.episodes_done_at_start,
            lease: self.lease,
        })
    }
}

/// Appends an observation in its wire encoding: one byte per value for images (values are
/// bytes over 255, so this is exact), f32 little-endian otherwise.
fn push_obs(out: &mut Vec<u8>, obs: &[f32], image: bool) {
    if image {
        out.extend(
            obs.iter()
                .map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8),
        );
    } else {
        for v in obs {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
}
