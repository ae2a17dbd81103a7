//! One run's DQN: online and target networks, optimiser, and the update, in the paper's order.
//! No networking here.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::nn::loss::{HuberLossConfig, MseLoss, Reduction};
use burn::optim::GradientsParams;
use burn::prelude::*;

use bpa_protocol::dqn_config::GradClip;
use bpa_protocol::plan::{DqnConfig, FitSample, Loss, OptimizerKind, UpdateRule};
use bpa_protocol::rng::Rng;

use crate::adam::{Adam, AdamState, FlatParam};
use crate::dense_step::{FlatMlp, Grads, Pass, loss_and_gradient};
pub use crate::dqn_error::DqnError;
use crate::dqn_error::read_error;
use crate::nadam::{Nadam, NadamKind, NadamState};
use crate::next_value_memo::NextValueMemo;
use crate::replay::{Minibatch, Replay};
use bpa_qnet::{NetError, NetShape, QNet};

/// The optimiser a run trains with.
enum Optimizer {
    Adam(Adam),
    Nadam(Nadam),
}

impl Optimizer {
    fn of(config: &DqnConfig) -> Self {
        // Global clipping happens before the optimiser's step (`grad_clip`), not inside it.
        let per_tensor = match config.grad_clip {
            GradClip::PerTensor => config.grad_clip_norm,
            GradClip::GlobalNorm => 0.0,
        };
        match config.optimizer {
            OptimizerKind::Adam => Optimizer::Adam(Adam::new(config.optimizer_epsilon, per_tensor)),
            OptimizerKind::Nadam | OptimizerKind::NadamLegacy => {
                let kind = if config.optimizer == OptimizerKind::Nadam {
                    NadamKind::Keras
                } else {
                    NadamKind::Legacy
                };
                Optimizer::Nadam(Nadam::new(kind, config.optimizer_epsilon, per_tensor))
            }
        }
    }

    fn state(&self) -> OptimizerState {
        match self {
            Optimizer::Adam(adam) => OptimizerState::AdamMoments(adam.state()),
            Optimizer::Nadam(nadam) if nadam.kind() == NadamKind::Legacy => {
                OptimizerState::LegacyNadam(nadam.state())
            }
            Optimizer::Nadam(nadam) => OptimizerState::Nadam(nadam.state()),
        }
    }

    fn restore(self, state: OptimizerState) -> Result<Self, DqnError> {
        match (self, state) {
            (Optimizer::Adam(mut adam), OptimizerState::AdamMoments(state)) => {
                adam.restore(state)?;
                Ok(Optimizer::Adam(adam))
            }
            (Optimizer::Adam(_), OptimizerState::BurnAdam(_)) => Err(DqnError::BurnAdamRecord),
            (Optimizer::Nadam(mut nadam), OptimizerState::Nadam(state))
                if nadam.kind() == NadamKind::Keras =>
            {
                nadam.restore(state)?;
                Ok(Optimizer::Nadam(nadam))
            }
            (Optimizer::Nadam(mut nadam), OptimizerState::LegacyNadam(state))
                if nadam.kind() == NadamKind::Legacy =>
            {
                nadam.restore(state)?;
                Ok(Optimizer::Nadam(nadam))
            }
            _ => Err(DqnError::OtherOptimizer),
        }
    }

    fn step(&mut self, lr: f64, net: QNet, grads: GradientsParams) -> QNet {
        match self {
            Optimizer::Adam(adam) => adam.step(lr, net, grads),
            Optimizer::Nadam(nadam) => nadam.step(lr, net, grads),
        }
    }

    fn step_flat(&mut self, lr: f64, params: &mut [FlatParam<'_>]) {
        match self {
            Optimizer::Adam(adam) => adam.step_flat(lr, params),
            Optimizer::Nadam(nadam) => nadam.step_flat(lr, params),
        }
    }
}

/// A plain DQN (Adam 1e-3, MSE, γ 0.99, one update per step, hard target every 100 updates)
/// for tests and benchmarks; experiments take theirs from a preset.
pub fn plain_config(hidden: Vec<usize>, batch_size: usize, replay_capacity: usize) -> DqnConfig {
    DqnConfig {
        conv_layers: Vec::new(),
        hidden,
        learning_rate: 1e-3,
        learning_rate_end: 1e-3,
        learning_rate_decay_updates: 1,
        gamma: 0.99,
        loss: Loss::Mse,
        optimizer: OptimizerKind::Adam,
        optimizer_epsilon: 1e-8,
        replay_capacity,
        batch_size,
        learning_starts: batch_size,
        train_every_steps: 1,
        updates_per_train: 1,
        target_update_every_updates: 100,
        double_dqn: false,
        grad_clip_norm: 0.0,
        grad_clip: bpa_protocol::dqn_config::GradClip::PerTensor,
        init: bpa_protocol::dqn_config::Init::GlorotUniform,
        target_tau: 1.0,
        stored_reward: bpa_protocol::plan::StoredReward::Env,
        update: UpdateRule::IndependentMinibatches,
        fit_sample: FitSample::Transitions(0),
    }
}

/// An optimiser's state in a checkpoint. The variants keep their order: postcard writes the index.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
enum OptimizerState {
    /// burn's Adam record (burnpack bytes), as checkpoints written before `adam.rs` hold it:
    /// read only to refuse it by name.
    BurnAdam(#[serde(with = "serde_bytes")] Vec<u8>),
    /// Keras 2.15's Nadam.
    Nadam(NadamState),
    AdamMoments(AdamState),
    /// TensorFlow 2.0–2.10's Nadam.
    LegacyNadam(NadamState),
}

/// What a gradient step fits the network's outputs to.
enum Targets {
    /// Per row, the value of the action taken: the loss on that output alone.
    TakenAction { actions: Vec<i64>, values: Vec<f32> },
    /// `[rows × actions]`: a target for every output, the loss over all of them (Keras's `fit`).
    EveryOutput(Vec<f32>),
}

/// Everything a [`Dqn`] needs to go on exactly where it was.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct DqnState {
    #[serde(with = "serde_bytes")]
    online: Vec<u8>,
    #[serde(with = "serde_bytes")]
    target: Vec<u8>,
    optimizer: OptimizerState,
    updates: u64,
}

/// One run's DQN: online and target networks, optimiser, and the update rule.
pub struct Dqn {
    config: DqnConfig,
    train_device: Device,
    infer_device: Device,
    /// Trained network, on the autodiff device. For an MLP only its parameters' ids and shapes
    /// count: the values are `online_mlp`'s (read it through [`Dqn::online`]).
    online: QNet,
    /// Frozen copy that gives the bootstrap values, on the inference device.
    target: QNet,
    /// For an MLP, the online and target networks' values as plain arrays: the update and the
    /// bootstrap run on these ([`crate::dense_step`]), and `online` is written from the first
    /// when it is read. `None` for an image network, whose update runs in burn's graph.
    online_mlp: Option<FlatMlp>,
    target_mlp: Option<FlatMlp>,
    /// The dense update's buffers, kept between steps: the update's pass, the bootstrap's
    /// passes of the target (and, for Double DQN, the online) network.
    pass: Pass,
    target_pass: Pass,
    double_pass: Pass,
    grads: Grads,
    /// Next values by replay slot within a training call ([`crate::next_value_memo`]), and the
    /// rows of a batch it does not hold yet with their next states.
    next_values: NextValueMemo,
    unknown_rows: Vec<usize>,
    unknown_states: Vec<f32>,
    optimizer: Optimizer,
    updates: u64,
    minibatch: Minibatch,
    /// The mean over the last update's batch of each state's largest Q-value (NaN before the
    /// first update), for `train/mean_max_q`.
    last_mean_max_q: f32,
}

impl Dqn {
    /// A fresh agent whose initial weights depend on `seed` only; an error when the network's
    /// convolutions do not fit its observation.
    pub fn new(shape: &NetShape, config: &DqnConfig, seed: u64) -> Result<Self, DqnError> {
        let infer_device = Device::flex();
        let train_device = infer_device.clone().autodiff();
        let online = QNet::seeded_as(shape, &train_device, seed, config.init)?;
        let target = online.valid();
        let optimizer = Optimizer::of(config);
        let online_mlp = FlatMlp::of(&online)?;
        Ok(Dqn {
            config: config.clone(),
            train_device,
            infer_device,
            online,
            target,
            target_mlp: online_mlp.clone(),
            online_mlp,
            pass: Pass::default(),
            target_pass: Pass::default(),
            double_pass: Pass::default(),
            grads: Grads::default(),
            next_values: NextValueMemo::default(),
            unknown_rows: Vec::new(),
            unknown_states: Vec::new(),
            optimizer,
            updates: 0,
            minibatch: Minibatch::default(),
            last_mean_max_q: f32::NAN,
        })
    }

    /// Gradient updates made.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The mean over the last update's batch of each state's largest Q-value (NaN before the
    /// first update).
    pub fn last_mean_max_q(&self) -> f32 {
        self.last_mean_max_q
    }

    /// Its whole state (both networks with their parameter ids, the optimiser, the update
    /// count), for a checkpoint.
    pub fn state(&self) -> Result<DqnState, DqnError> {
        Ok(DqnState {
            online: self.online().to_bytes()?,
            target: self.target.to_bytes()?,
            optimizer: self.optimizer.state(),
            updates: self.updates,
        })
    }

    /// A DQN that goes on from `state` exactly as the one that saved it would have.
    pub fn restore(
        shape: &NetShape,
        config: &DqnConfig,
        state: DqnState,
    ) -> Result<Self, DqnError> {
        let mut dqn = Dqn::new(shape, config, 0)?;
        dqn.online = dqn
            .online
            .clone()
            .load_bytes(&state.online)
            .map_err(|source| DqnError::Load {
                which: "online",
                source,
            })?;
        dqn.target = dqn
            .target
            .clone()
            .load_bytes(&state.target)
            .map_err(|source| DqnError::Load {
                which: "target",
                source,
            })?;
        dqn.optimizer = dqn.optimizer.restore(state.optimizer)?;
        dqn.updates = state.updates;
        dqn.online_mlp = FlatMlp::of(&dqn.online)?;
        dqn.target_mlp = FlatMlp::of(&dqn.target)?;
        Ok(dqn)
    }

    /// The learning rate of the next update (linear decay, then constant).
    pub fn learning_rate(&self) -> f64 {
        let c = &self.config;
        let frac = (self.updates as f64 / c.learning_rate_decay_updates as f64).min(1.0);
        c.learning_rate + (c.learning_rate_end - c.learning_rate) * frac
    }

    /// One training event under the run's `dqn.update` rule: its loss (the last step's for
    /// independent minibatches, the mean of the steps' for `keras-fit`, as Keras reports it) and
    /// the steps it made. `episode_steps`: the environment steps of the episode that just ended
    /// (`fit_sample = "episode-steps"` fits that many). An error when a tensor cannot be read
    /// back.
    pub fn train(
        &mut self,
        replay: &Replay,
        rng: &mut Rng,
        episode_steps: u64,
    ) -> Result<(f32, u64), DqnError> {
        match self.config.update {
            UpdateRule::IndependentMinibatches => {
                // The replay stays as it is for the whole call: a slot's next value holds until
                // the target changes (Double DQN's depends on the online network, which changes
                // at every step).
                if !self.config.double_dqn && self.target_mlp.is_some() {
                    self.next_values.start();
                }
                let mut loss = Ok(0.0);
                for _ in 0..self.config.updates_per_train {
                    loss = self.update(replay, rng);
                    if loss.is_err() {
                        break;
                    }
                }
                self.next_values.stop();
                Ok((loss?, u64::from(self.config.updates_per_train)))
            }
            UpdateRule::KerasFit => {
                let n = self.config.fit_sample.rows(episode_steps);
                self.keras_fit(replay, rng, n)
            }
        }
    }

    /// One gradient step on a minibatch drawn from `replay` (with replacement), bootstrapped
    /// just before it, the loss on the actions taken; returns the loss. An error when a tensor
    /// cannot be read back (the network is then left as it was).
    pub fn update(&mut self, replay: &Replay, rng: &mut Rng) -> Result<f32, DqnError> {
        let d = replay.obs_dim();
        let mut mb = std::mem::take(&mut self.minibatch);
        replay.sample(self.config.batch_size, rng, &mut mb);
        let step = self.bootstrap(&mb, d).and_then(|values| {
            let targets = Targets::TakenAction {
                actions: mb.actions.clone(),
                values,
            };
            self.gradient_step(&mb.states, d, targets)
        });
        self.minibatch = mb;
        step
    }

    /// The authors' `trainNetwork`, which is Keras's `fit` for one epoch: `rows` distinct
    /// transitions (fewer while the replay holds fewer), every target computed before
    /// the first step, then steps on slices of `dqn.batch_size` in an order the run's generator
    /// shuffles. Returns the mean of the steps' losses (what Keras reports) and their count.
    pub fn keras_fit(
        &mut self,
        replay: &Replay,
        rng: &mut Rng,
        rows: usize,
    ) -> Result<(f32, u64), DqnError> {
        let n = rows.min(replay.len());
        let mut sample = std::mem::take(&mut self.minibatch);
        replay.sample_distinct(n, rng, &mut sample);
        let mut order: Vec<usize> = (0..n).collect();
        // Fisher–Yates, as Keras shuffles the rows of its epoch.
        for i in (1..n).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let fit = self.fit_epoch(&sample, replay.obs_dim(), &order);
        self.minibatch = sample;
        fit
    }

    /// One `fit` epoch on `rows`, sliced in `order`: returns the mean loss and the steps made.
    fn fit_epoch(
        &mut self,
        rows: &Minibatch,
        d: usize,
        order: &[usize],
    ) -> Result<(f32, u64), DqnError> {
        let n = rows.actions.len();
        if n == 0 {
            return Ok((f32::NAN, 0));
        }
        let targets = self.fit_targets(rows, d)?;
        let a = targets.len() / n;
        // One step per slice of `batch_size` rows.
        let (mut loss_sum, mut steps) = (0.0f64, 0u64);
        let (mut states, mut slice_targets) = (Vec::new(), Vec::new());
        for slice in order.chunks(self.config.batch_size.max(1)) {
            states.clear();
            slice_targets.clear();
            for &r in slice {
                states.extend_from_slice(&rows.states[r * d..(r + 1) * d]);
                slice_targets.extend_from_slice(&targets[r * a..(r + 1) * a]);
            }
            let targets = Targets::EveryOutput(slice_targets.clone());
            loss_sum += f64::from(self.gradient_step(&states, d, targets)?);
            steps += 1;
        }
        Ok(((loss_sum / steps as f64) as f32, steps))
    }

    /// Every target of a `fit`, before its first step (`[rows × actions]`): the network's own
    /// outputs, the taken action's replaced by its bootstrapped value.
    fn fit_targets(&mut self, rows: &Minibatch, d: usize) -> Result<Vec<f32>, DqnError> {
        let taken = self.bootstrap(rows, d)?;
        let mut targets = self.q_values(&rows.states, d)?;
        let a = targets.len() / rows.actions.len().max(1);
        for (i, (&action, value)) in rows.actions.iter().zip(taken).enumerate() {
            targets[i * a + action as usize] = value;
        }
        Ok(targets)
    }

    /// `r + γ · (1 − terminated) · next value` of every row of `mb`, the next value from the
    /// target network: `max_a' Q_target(s', a')`, or with double DQN
    /// `Q_target(s', argmax_a' Q_online(s', a'))`.
    fn bootstrap(&mut self, mb: &Minibatch, d: usize) -> Result<Vec<f32>, DqnError> {
        let b = mb.actions.len();
        let next_value = match (&self.target_mlp, &self.online_mlp) {
            (Some(_), Some(_)) if self.next_values.active() && mb.slots.len() == b => {
                self.remembered_next_values(mb, d)
            }
            (Some(target), Some(online)) => {
                let a = target.outputs().max(1);
                let next_q = target.forward(&mb.next_states, b, &mut self.target_pass);
                let online_q: &[f32] = if self.config.double_dqn {
                    online.forward(&mb.next_states, b, &mut self.double_pass)
                } else {
                    &[]
                };
                next_q
                    .chunks_exact(a)
                    .enumerate()
                    .map(|(i, row)| {
                        if self.config.double_dqn {
                            row[bpa_qnet::dense::first_max(&online_q[i * a..(i + 1) * a])]
                        } else {
                            largest(row)
                        }
                    })
                    .collect()
            }
            _ => self.next_values_in_burn(mb, d)?,
        };
        let gamma = self.config.gamma as f32;
        Ok((0..b)
            .map(|i| mb.rewards[i] + gamma * mb.not_done[i] * next_value[i])
            .collect())
    }

    /// The next value of every row of `mb` (`max_a' Q_target(s', a')`, [`Dqn::bootstrap`])
    /// from the memo, computed for the slots it does not hold yet, which it then keeps.
    fn remembered_next_values(&mut self, mb: &Minibatch, d: usize) -> Vec<f32> {
        let b = mb.actions.len();
        let mut next_value = vec![0.0; b];
        self.unknown_rows.clear();
        self.unknown_states.clear();
        for (i, &slot) in mb.slots.iter().enumerate() {
            match self.next_values.get(slot) {
                Some(v) => next_value[i] = v,
                None => {
                    self.unknown_rows.push(i);
                    self.unknown_states
                        .extend_from_slice(&mb.next_states[i * d..(i + 1) * d]);
                }
            }
        }
        if let Some(target) = &self.target_mlp
            && !self.unknown_rows.is_empty()
        {
            let a = target.outputs().max(1);
            let next_q = target.forward(
                &self.unknown_states,
                self.unknown_rows.len(),
                &mut self.target_pass,
            );
            for (&i, row) in self.unknown_rows.iter().zip(next_q.chunks_exact(a)) {
                next_value[i] = largest(row);
                self.next_values.keep(mb.slots[i], next_value[i]);
            }
        }
        next_value
    }

    /// The next value of every row of `mb` ([`Dqn::bootstrap`]) through burn's forward passes.
    fn next_values_in_burn(&self, mb: &Minibatch, d: usize) -> Result<Vec<f32>, DqnError> {
        let b = mb.actions.len();
        let next_q_target = self
            .target
            .forward_states(&mb.next_states, d, &self.infer_device)?; // [b, actions]
        let next_value = if self.config.double_dqn {
            let best = self
                .online
                .valid()
                .forward_states(&mb.next_states, d, &self.infer_device)?
                .argmax(1); // [b, 1]
            next_q_target.gather(1, best) // [b, 1]
        } else {
            next_q_target.max_dim(1) // [b, 1]
        };
        let next_value: Vec<f32> = next_value
            .into_data()
            .try_into_vec()
            .map_err(read_error("the bootstrap values"))?;
        if next_value.len() != b {
            return Err(DqnError::Bootstrap {
                got: next_value.len(),
                batch: b,
            });
        }
        Ok(next_value)
    }

    /// One optimiser step of the online network towards `targets` on `states` (`[b × d]`);
    /// returns the loss before it, and copies the target network when that is due.
    fn gradient_step(
        &mut self,
        states: &[f32],
        d: usize,
        targets: Targets,
    ) -> Result<f32, DqnError> {
        let b = states.len() / d.max(1);
        if let Some(mlp) = self.online_mlp.take() {
            return Ok(self.dense_step(mlp, states, b, targets));
        }
        // An image network's convolutions are ours, outside burn's graph: their output enters
        // as a leaf, and their gradients are taken back from that leaf's gradient below.
        let pass = self.online.conv_pass(states, d)?;
        let first = pass.as_ref().map(|p| {
            Tensor::<4>::from_data(
                TensorData::new(p.values.clone(), p.dims),
                &self.train_device,
            )
            .require_grad()
        });
        let q_all = match &first {
            Some(first) => self.online.forward_head(first.clone()),
            None => self.online.forward(Tensor::<2>::from_data(
                TensorData::new(states.to_vec(), [b, d]),
                &self.train_device,
            )),
        }; // [b, actions]
        let q_read: Vec<f32> = q_all
            .clone()
            .into_data()
            .try_into_vec()
            .map_err(read_error("the Q-values"))?;
        self.last_mean_max_q = mean_max(&q_read, q_all.dims()[1]);
        let (q, y) = match targets {
            Targets::TakenAction { actions, values } => {
                let actions = Tensor::<2, Int>::from_data(
                    TensorData::new(actions, [b, 1]),
                    &self.train_device,
                );
                let y = Tensor::<2>::from_data(TensorData::new(values, [b, 1]), &self.train_device);
                (q_all.gather(1, actions), y) // [b, 1] each
            }
            Targets::EveryOutput(values) => {
                let dims = q_all.dims();
                let y = Tensor::<2>::from_data(TensorData::new(values, dims), &self.train_device);
                (q_all, y) // [b, actions] each
            }
        };
        let loss = match self.config.loss {
            Loss::Mse => MseLoss::new().forward(q, y, Reduction::Mean),
            Loss::Huber => HuberLossConfig::new(1.0)
                .init()
                .forward(q, y, Reduction::Mean),
        };
        let loss_value = loss
            .clone()
            .into_data()
            .try_into_vec::<f32>()
            .map_err(read_error("the loss"))?
            .first()
            .copied()
            .ok_or(DqnError::EmptyLoss)?;

        // The optimiser step (Adam or Nadam).
        let mut gradients = loss.backward();
        let mut grads = GradientsParams::from_module(&mut gradients, &self.online);
        if let (Some(first), Some(pass)) = (&first, &pass) {
            let dout: Vec<f32> = first
                .grad(&gradients)
                .ok_or(DqnError::NoConvGradient)?
                .into_data()
                .try_into_vec()
                .map_err(read_error("the convolutions' gradient"))?;
            self.online
                .add_conv_grads(pass, states, &dout, &mut grads, &self.infer_device)?;
        }
        if self.config.grad_clip == GradClip::GlobalNorm && self.config.grad_clip_norm > 0.0 {
            crate::grad_clip::clip_global_norm(
                &self.online,
                &mut grads,
                self.config.grad_clip_norm,
            );
        }
        let online = self.online.clone();
        let lr = self.learning_rate();
        self.online = self.optimizer.step(lr, online, grads);
        self.count_update();
        Ok(loss_value)
    }

    /// [`Dqn::gradient_step`] for an MLP, on its plain copy ([`crate::dense_step`]): the same
    /// arithmetic, the values stepped in the copy. Returns the loss before it.
    fn dense_step(&mut self, mut mlp: FlatMlp, states: &[f32], b: usize, targets: Targets) -> f32 {
        let a = mlp.outputs();
        let q = mlp.forward(states, b, &mut self.pass);
        self.last_mean_max_q = mean_max(q, a);
        let (loss, dq) = match &targets {
            Targets::TakenAction { actions, values } => {
                loss_and_gradient(self.config.loss, q, a, Some(actions), values)
            }
            Targets::EveryOutput(values) => loss_and_gradient(self.config.loss, q, a, None, values),
        };
        mlp.backward(&mut self.pass, &dq, &mut self.grads);
        if self.config.grad_clip == GradClip::GlobalNorm && self.config.grad_clip_norm > 0.0 {
            let coefficient = crate::grad_clip::coefficient(
                self.grads.squared_norm().sqrt(),
                self.config.grad_clip_norm,
            );
            if coefficient < 1.0 {
                self.grads.scale(coefficient as f32);
            }
        }
        let lr = self.learning_rate();
        self.optimizer
            .step_flat(lr, &mut mlp.params_with(&self.grads));
        self.online_mlp = Some(mlp);
        self.count_update();
        loss
    }

    /// Counts an update, and copies the target network when that is due.
    fn count_update(&mut self) {
        self.updates += 1;
        if self.config.target_update_every_updates > 0
            && self
                .updates
                .is_multiple_of(self.config.target_update_every_updates)
        {
            self.sync_target();
        }
    }

    /// Q-values of the online network for a batch of states (`[n × obs_dim]`, flat).
    pub fn q_values(&self, states: &[f32], obs_dim: usize) -> Result<Vec<f32>, DqnError> {
        if let Some(mlp) = &self.online_mlp {
            return Ok(mlp.q_values(states, states.len() / obs_dim.max(1)));
        }
        self.online
            .valid()
            .forward_states(states, obs_dim, &self.infer_device)?
            .into_data()
            .try_into_vec()
            .map_err(read_error("Q-values"))
    }

    /// Moves the target network towards the online one by `target_tau` (1: a copy).
    pub fn sync_target(&mut self) {
        self.next_values.forget();
        let tau = self.config.target_tau as f32;
        if tau >= 1.0 {
            self.target = self.online().valid();
            self.target_mlp = self.online_mlp.clone();
            return;
        }
        let mut online = CollectParams(Vec::new());
        self.online().valid().visit(&mut online);
        let mut blend = BlendParams {
            online: online.0.into_iter(),
            tau,
        };
        self.target = self.target.clone().map(&mut blend);
        // A copy that cannot be read back leaves the bootstrap to burn's forward pass.
        if self.online_mlp.is_some() {
            self.target_mlp = FlatMlp::of(&self.target).ok().flatten();
        }
    }

    /// This DQN with its update in burn's graph even for an MLP: the reference the dense update
    /// ([`crate::dense_step`]) is tested and benchmarked against. The same results, slower.
    pub fn in_burn_only(mut self) -> Self {
        self.online_mlp = None;
        self.target_mlp = None;
        self
    }

    /// The online network as burn holds it.
    #[cfg(test)]
    pub(crate) fn online_net(&self) -> QNet {
        self.online().into_owned()
    }

    /// The online network: for an MLP, its plain copy's values written into burn's module (the
    /// copy is what the update steps).
    fn online(&self) -> std::borrow::Cow<'_, QNet> {
        match &self.online_mlp {
            Some(mlp) => std::borrow::Cow::Owned(mlp.write_into(self.online.clone())),
            None => std::borrow::Cow::Borrowed(&self.online),
        }
    }

    /// The policy (online network) weights as bytes.
    pub fn policy_bytes(&self) -> Result<Vec<u8>, NetError> {
        self.online().valid().to_bytes()
    }

    /// Writes the policy to a burnpack checkpoint file.
    pub fn save_policy(&self, path: &std::path::Path) -> Result<(), DqnError> {
        self.online()
            .valid()
            .save_file(path)
            .map_err(|e| DqnError::Save {
                path: path.to_path_buf(),
                message: format!("{e:?}"),
            })
    }
}

/// The float parameters of a module, in visiting order.
struct CollectParams(Vec<TensorData>);

impl ModuleVisitor for CollectParams {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.val().into_data());
    }
}

/// `target ← τ·online + (1-τ)·target`, parameter by parameter in the same order.
struct BlendParams {
    online: std::vec::IntoIter<TensorData>,
    tau: f32,
}

impl ModuleMapper for BlendParams {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some(online) = self.online.next() else {
            return param;
        };
        let tau = self.tau;
        param.map(|target| {
            let online = Tensor::<D>::from_data(online, &target.device());
            target.mul_scalar(1.0 - tau).add(online.mul_scalar(tau))
        })
    }
}

/// The largest of a row of Q-values (−∞ for none).
fn largest(row: &[f32]) -> f32 {
    row.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}

/// The mean over rows of `actions` values of each row's largest.
fn mean_max(q: &[f32], actions: usize) -> f32 {
    let rows = q.len() / actions.max(1);
    if rows == 0 {
        return f32::NAN;
    }
    let sum: f64 = q
        .chunks_exact(actions)
        .map(|row| f64::from(largest(row)))
        .sum();
    (sum / rows as f64) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keras_fixture::{self, Layer};

    fn config(target_tau: f64) -> DqnConfig {
        DqnConfig {
            learning_rate: 1e-2,
            learning_rate_end: 1e-2,
            gamma: 0.9,
            target_update_every_updates: 1_000_000,
            target_tau,
            ..plain_config(vec![8], 8, 16)
        }
    }

    fn target_q(dqn: &Dqn, probe: &[f32]) -> Vec<f32> {
        let input =
            Tensor::<2>::from_data(TensorData::new(probe.to_vec(), [1, 4]), &dqn.infer_device);
        dqn.target
            .forward(input)
            .into_data()
            .try_into_vec()
            .unwrap()
    }

    #[test]
    fn soft_target_updates_approach_the_online_network_and_hard_ones_copy_it() {
        let shape = NetShape::mlp(4, vec![8], 2);
        let mut replay = Replay::new(4, 16);
        let mut rng = Rng::new(2);
        for k in 0..16 {
            let s = [k as f32 / 16.0, 0.5, -0.5, 0.1];
            replay.push(&s, (k % 2) as u8, 1.0, &s, false);
        }
        let probe = [0.2f32, 0.1, -0.3, 0.4];
        let distance = |d: &Dqn| -> f32 {
            d.q_values(&probe, 4)
                .unwrap()
                .iter()
                .zip(target_q(d, &probe))
                .map(|(a, b)| (a - b).abs())
                .sum()
        };
        let mut soft = Dqn::new(&shape, &config(0.5), 1).unwrap();
        for _ in 0..20 {
            soft.update(&replay, &mut rng).unwrap();
        }
        let before = distance(&soft);
        assert!(
            before > 1e-4,
            "training moved the online network away from the target"
        );
        soft.sync_target();
        let halfway = distance(&soft);
        assert!(halfway < before && halfway > 0.0, "{before} -> {halfway}");
        for _ in 0..30 {
            soft.sync_target();
        }
        assert!(distance(&soft) < 1e-4);
        let mut hard = Dqn::new(&shape, &config(1.0), 1).unwrap();
        for _ in 0..20 {
            hard.update(&replay, &mut rng).unwrap();
        }
        hard.sync_target();
        assert_eq!(hard.q_values(&probe, 4).unwrap(), target_q(&hard, &probe));
    }

    /// `tests/fixtures/keras_fit_dqn.json` (see `tests/fixtures/README.md`).
    #[derive(serde::Deserialize)]
    struct FitFixture {
        gamma: f64,
        initial: Vec<Layer>,
        calls: Vec<FitCall>,
    }

    #[derive(serde::Deserialize)]
    struct FitCall {
        states: Vec<Vec<f32>>,
        actions: Vec<i64>,
        rewards: Vec<f32>,
        next_states: Vec<Vec<f32>>,
        terminal: Vec<bool>,
        targets: Vec<Vec<f32>>,
        loss: f32,
        after: Vec<Layer>,
    }

    /// The authors' `trainNetwork` call by call: our targets, the mean loss of the epoch and every
    /// weight after it against Keras's, with the rows in order (the fixture's `shuffle=False`)
    /// and the legacy Nadam carrying its state from call to call.
    #[test]
    fn keras_fit_matches_the_authors_train_network_call_by_call() {
        let (path, fixture): (_, FitFixture) =
            keras_fixture::read("BPA_KERAS_FIT_FIXTURE", "keras_fit_dqn.json");
        assert!(!fixture.calls.is_empty(), "{}: no calls", path.display());
        let d = fixture.calls[0].states[0].len();
        let config = DqnConfig {
            learning_rate: 0.01,
            learning_rate_end: 0.01,
            gamma: fixture.gamma,
            optimizer: OptimizerKind::NadamLegacy,
            optimizer_epsilon: 1e-7,
            batch_size: 32,
            update: UpdateRule::KerasFit,
            fit_sample: FitSample::Transitions(fixture.calls[0].actions.len()),
            target_update_every_updates: 0,
            ..plain_config(vec![24, 24], 32, 50_000)
        };
        let shape = NetShape::mlp(
            d,
            config.hidden.clone(),
            fixture.initial.last().unwrap().bias.len(),
        );
        let mut dqn = Dqn::new(&shape, &config, 0).unwrap();
        dqn.online = keras_fixture::network(&fixture.initial, &dqn.train_device);
        dqn.online_mlp = FlatMlp::of(&dqn.online).unwrap();
        for (k, call) in fixture.calls.iter().enumerate() {
            // The authors' update_target() at the episode's end, before the call.
            dqn.sync_target();
            let rows = Minibatch {
                states: call.states.concat(),
                actions: call.actions.clone(),
                rewards: call.rewards.clone(),
                next_states: call.next_states.concat(),
                not_done: call
                    .terminal
                    .iter()
                    .map(|&t| if t { 0.0 } else { 1.0 })
                    .collect(),
                slots: Vec::new(),
            };
            let targets = dqn.fit_targets(&rows, d).unwrap();
            for (j, (ours, keras)) in targets.iter().zip(call.targets.concat()).enumerate() {
                assert!(
                    (ours - keras).abs()
                        <= keras_fixture::RELATIVE * keras.abs() + keras_fixture::ABSOLUTE,
                    "call {k}, target {j}: {ours} against Keras's {keras}"
                );
            }
            let order: Vec<usize> = (0..rows.actions.len()).collect();
            let (loss, steps) = dqn.fit_epoch(&rows, d, &order).unwrap();
            assert_eq!(steps, 4, "128 rows in slices of 32");
            assert!(
                (loss - call.loss).abs() <= 1e-5 * call.loss.abs(),
                "call {k}: loss {loss}, Keras {}",
                call.loss
            );
            keras_fixture::assert_matches(&dqn.online_net(), &call.after, &format!("call {k}"));
        }
    }

    /// `train/mean_max_q`: the batch's largest Q-values as the network had them before the
    /// step, averaged (NaN before any update).
    #[test]
    fn the_mean_max_q_is_that_of_the_updated_batch_before_its_step() {
        let shape = NetShape::mlp(4, vec![8], 3);
        let config = DqnConfig {
            update: UpdateRule::KerasFit,
            fit_sample: FitSample::Transitions(16),
            ..plain_config(vec![8], 16, 64)
        };
        let mut dqn = Dqn::new(&shape, &config, 7).unwrap();
        assert!(dqn.last_mean_max_q().is_nan());
        let rows = Minibatch {
            states: (0..64).map(|k| (k as f32 * 0.37).sin()).collect(),
            actions: (0..16).map(|k| k % 3).collect(),
            rewards: vec![1.0; 16],
            next_states: (0..64).map(|k| (k as f32 * 0.11).cos()).collect(),
            not_done: vec![1.0; 16],
            slots: Vec::new(),
        };
        let q = dqn.q_values(&rows.states, 4).unwrap();
        let want: f32 = q
            .chunks(3)
            .map(|r| r.iter().copied().fold(f32::MIN, f32::max))
            .sum::<f32>()
            / 16.0;
        let order: Vec<usize> = (0..16).collect();
        dqn.fit_epoch(&rows, 4, &order).unwrap();
        let got = dqn.last_mean_max_q();
        assert!(
            (got - want).abs() <= 1e-5 * want.abs().max(1.0),
            "{got} against {want}"
        );
        // The step moved the network: the next batch's figure is its own.
        assert_ne!(dqn.q_values(&rows.states, 4).unwrap(), q);
        assert!((mean_max(&[1.0, -2.0, 0.5, 3.0], 2) - 2.0).abs() < 1e-6);
        assert!(mean_max(&[], 2).is_nan());
    }

    #[test]
    fn keras_fit_takes_distinct_rows_in_shuffled_slices_from_the_seed() {
        let shape = NetShape::mlp(4, vec![8], 2);
        let config = DqnConfig {
            update: UpdateRule::KerasFit,
            fit_sample: FitSample::Transitions(20),
            ..plain_config(vec![8], 8, 64)
        };
        let mut replay = Replay::new(4, 64);
        for k in 0..40 {
            let s = [k as f32 / 40.0, 0.5, -0.5, 0.1];
            replay.push(&s, (k % 2) as u8, 1.0, &s, k % 7 == 0);
        }
        let run = |seed: u64| {
            let mut dqn = Dqn::new(&shape, &config, 1).unwrap();
            let (loss, steps) = dqn.train(&replay, &mut Rng::new(seed), 0).unwrap();
            (
                loss,
                steps,
                dqn.q_values(&[0.3, 0.5, -0.5, 0.1], 4).unwrap(),
            )
        };
        let (loss, steps, weights) = run(5);
        assert_eq!(steps, 3, "20 rows in slices of 8, 8 and 4");
        assert!(loss.is_finite() && loss > 0.0);
        assert_eq!(
            run(5),
            (loss, steps, weights.clone()),
            "the same seed, the same fit"
        );
        assert_ne!(
            run(6).2,
            weights,
            "another seed samples and shuffles otherwise"
        );
    }
}
