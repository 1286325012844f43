//! Soft Actor-Critic (Haarnoja et al. 2018, with the learned temperature of the 2019 paper),
//! on candle, laid out like CleanRL's `sac_continuous_action.py` so each line can be read
//! against the algorithm. The environment is the core's `Environment`: nothing here simulates.
//!
//! Determinism: every random number (initial weights, warm-up actions, replay sampling, policy
//! noise) comes from one ChaCha8 stream seeded by `SacConfig::seed`, and candle runs on one
//! thread, so the same seed gives bit-identical weights on the same machine.

use crate::agent::{Agent, Losses};
use crate::nn::{self, Dense, Params, QNetwork, ReplayBuffer, Transition};
use crate::optim::{self, Adam};
use crate::priorities::Priorities;
use crate::sac_hand::HandUpdate;
use anyhow::{Context, Result, bail};
use bess_core::env::EnvConfig;
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, ACTOR_LOG_STD_LAYER, ACTOR_MEAN_LAYER, Algorithm};
use candle_core::{Device, Tensor, Var};
use candle_nn::Optimizer;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// Bounds of the actor's log standard deviation (CleanRL, SB3).
pub(crate) const LOG_STD_MIN: f64 = -5.0;
pub(crate) const LOG_STD_MAX: f64 = 2.0;
pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;

pub use bess_core::policy::SacConfig;

/// Refuse SAC settings the trainer cannot run, naming the setting.
fn validate(config: &SacConfig) -> Result<()> {
    let positive = [
        ("learning_rate", config.learning_rate),
        ("tau", config.tau),
        ("alpha", config.alpha),
    ];
    for (field, value) in positive {
        if !(value.is_finite() && value > 0.0) {
            bail!("SAC setting {field} = {value} must be a positive number");
        }
    }
    for (field, value) in [
        ("demo_weight", config.demo_weight),
        ("regret_weight", config.regret_weight),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            bail!("SAC setting {field} = {value} must be a number >= 0");
        }
    }
    if !(0.0..=1.0).contains(&config.regret_replay) {
        bail!(
            "SAC setting regret_replay = {} must be a share in [0, 1]",
            config.regret_replay
        );
    }
    if !(0.0..=1.0).contains(&config.day_replay) {
        bail!(
            "SAC setting day_replay = {} must be a share in [0, 1]",
            config.day_replay
        );
    }
    if !(0.0..=1.0).contains(&config.demo_nearest_optimal) {
        bail!(
            "SAC setting demo_nearest_optimal = {} must be a share in [0, 1]",
            config.demo_nearest_optimal
        );
    }
    if config.demo_nearest_optimal > 0.0
        && (config.demo_weight == 0.0 || config.regret_weight == 0.0)
    {
        bail!(
            "SAC setting demo_nearest_optimal needs demo_weight (its target) and regret_weight (the regret table it reads)"
        );
    }
    if config.regret_replay > 0.0 && config.regret_weight == 0.0 {
        bail!("SAC setting regret_replay needs regret_weight: the priority is that term's regret");
    }
    if !(0.0..=1.0).contains(&config.gamma) || config.tau > 1.0 {
        bail!(
            "SAC settings gamma = {} and tau = {} must lie in [0, 1]",
            config.gamma,
            config.tau
        );
    }
    if config.batch_size == 0 || config.buffer_size < config.batch_size {
        bail!(
            "SAC settings: batch_size {} must be in 1..=buffer_size {}",
            config.batch_size,
            config.buffer_size
        );
    }
    if config.hand_written_update && config.regret_replay > 0.0 {
        bail!("SAC setting regret_replay: the hand-written update does not run it");
    }
    if config.hidden.len() != ACTOR_HIDDEN_LAYERS.len() || config.hidden.contains(&0) {
        bail!(
            "SAC setting hidden = {:?}: the policy format has exactly two hidden layers",
            config.hidden
        );
    }
    Ok(())
}

/// How many regrets a transition keeps: the grid's when the regret term is on.
fn regret_grid_len(config: &SacConfig) -> usize {
    if config.regret_weight > 0.0 {
        nn::REGRET_ACTIONS
    } else {
        0
    }
}

/// Tanh-squashed Gaussian policy.
struct Actor {
    hidden: Vec<Dense>,
    mean: Dense,
    log_std: Dense,
}

impl Actor {
    fn new(
        params: &mut Params,
        obs_len: usize,
        hidden: &[usize],
        action_len: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let layers = params.actor_hidden(obs_len, hidden, rng)?;
        let inputs = hidden[ACTOR_HIDDEN_LAYERS.len() - 1];
        let mean = params.linear(ACTOR_MEAN_LAYER, inputs, action_len, rng)?;
        let log_std = params.linear(ACTOR_LOG_STD_LAYER, inputs, action_len, rng)?;
        Ok(Self {
            hidden: layers,
            mean,
            log_std,
        })
    }

    /// `(mean, log_std)`, log_std squashed into [LOG_STD_MIN, LOG_STD_MAX] as CleanRL does.
    fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        let x = nn::forward_hidden(&self.hidden, obs)?;
        let mean = self.mean.forward(&x)?;
        let log_std = self.log_std.forward(&x)?.tanh()?;
        let log_std = log_std.affine(
            0.5 * (LOG_STD_MAX - LOG_STD_MIN),
            LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN),
        )?;
        Ok((mean, log_std))
    }

    /// Reparameterised sample `a = tanh(mean + std * eps)` and its log-probability with the
    /// tanh change-of-variables correction (SAC paper, Appendix C).
    fn sample(&self, obs: &Tensor, eps: &Tensor) -> Result<(Tensor, Tensor)> {
        let (mean, log_std) = self.forward(obs)?;
        Self::squashed_sample(&mean, &log_std, eps)
    }

    fn squashed_sample(mean: &Tensor, log_std: &Tensor, eps: &Tensor) -> Result<(Tensor, Tensor)> {
        let x = (mean + (log_std.exp()? * eps)?)?;
        let action = x.tanh()?;
        // log N(x; mean, std) = -eps^2 / 2 - log std - ln(2 pi) / 2, since (x - mean) / std = eps.
        let gaussian = ((eps.sqr()? * -0.5)? - log_std)?.affine(1.0, -0.5 * LN_2PI)?;
        let squash = action.sqr()?.affine(-1.0, 1.0 + 1e-6)?.log()?;
        let log_prob = (gaussian - squash)?.sum_keepdim(1)?;
        Ok((action, log_prob))
    }

    fn deterministic(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self.forward(obs)?.0.tanh()?)
    }
}

/// Floating-point operations of one `Sac::update`'s matrix products at this shape
/// (`update_products`, `2 m k n` each; the bias gradients' products with a row of ones and the
/// element-wise work, a few per cent more, are not counted).
///
/// 2 × 64 with 8 inputs at batch 256 is 38 MFLOP, the "about 39".
pub fn flop_per_update(obs_len: usize, hidden: &[usize], action_len: usize, batch: usize) -> f64 {
    update_products(obs_len, hidden, action_len, batch)
        .iter()
        .filter(|p| p.kind != ProductKind::BiasGradient)
        .map(Product::flop)
        .sum()
}

/// How one matrix product of the update reads its operands, as `kernels::Dense` and its
/// backward run them; gemm's speed depends on which operand is a transposed view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum ProductKind {
    /// `x · Wᵀ`: a layer's output, the weight (stored `(out, in)`) a transposed view.
    Forward,
    /// `g · W`, both contiguous: the gradient of a layer's input.
    InputGradient,
    /// `gᵀ · x`, the upstream gradient a transposed view: the gradient of a layer's weight.
    WeightGradient,
    /// `1ᵀ · g`, a row of ones: the gradient of a layer's bias (not in `flop_per_update`).
    BiasGradient,
}

/// One matrix product, `(rows × inner) · (inner × cols)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Product {
    pub kind: ProductKind,
    pub rows: usize,
    pub inner: usize,
    pub cols: usize,
}

impl Product {
    pub fn flop(&self) -> f64 {
        2.0 * (self.rows * self.inner * self.cols) as f64
    }
}

/// Every matrix product one `Sac::update` runs, at batch `batch`:
/// - the target: actor and both target critics forward on the next observations;
/// - the critics' loss: both forward, then backward for their weights and for the inputs of
///   every layer but the first;
/// - the actor's loss: actor and both critics forward, the critics backward for their inputs
///   only (their weights are frozen; the first layer's input holds the action), the actor
///   backward for its weights and its inner layers' inputs (its two heads, mean and log std,
///   are two products each way).
///
/// `flop_per_update` sums them; `bench` times them shape by shape, to see how much of a step
/// the products alone take.
pub fn update_products(
    obs_len: usize,
    hidden: &[usize],
    action_len: usize,
    batch: usize,
) -> Vec<Product> {
    let layers = |widths: Vec<usize>| -> Vec<(usize, usize)> {
        widths.windows(2).map(|w| (w[0], w[1])).collect()
    };
    let mut actor = layers(nn::widths(obs_len, hidden, action_len));
    actor.push(*actor.last().expect("a network has layers")); // the log-std head
    let critic = layers(nn::widths(obs_len + action_len, hidden, 1));
    let mut products = Vec::new();
    // `weights`: the backward computes the weights' and biases' gradients; `first_input`: and
    // the first layer's input gradient (every later layer's input gradient is always needed).
    let mut pass = |net: &[(usize, usize)], backward: Option<(bool, bool)>| {
        for (i, &(inputs, outputs)) in net.iter().enumerate() {
            let product = |kind, rows, inner, cols| Product {
                kind,
                rows,
                inner,
                cols,
            };
            products.push(product(ProductKind::Forward, batch, inputs, outputs));
            let Some((weights, first_input)) = backward else {
                continue;
            };
            if i > 0 || first_input {
                products.push(product(ProductKind::InputGradient, batch, outputs, inputs));
            }
            if weights {
                products.push(product(ProductKind::WeightGradient, outputs, batch, inputs));
                products.push(product(ProductKind::BiasGradient, 1, batch, outputs));
            }
        }
    };
    // The target: forward only.
    pass(&actor, None);
    pass(&critic, None);
    pass(&critic, None);
    // The critics' loss: their weights; their input is the replay buffer's.
    pass(&critic, Some((true, false)));
    pass(&critic, Some((true, false)));
    // The actor's loss: its weights; the frozen critics through to the action at their input.
    pass(&actor, Some((true, false)));
    pass(&critic, Some((false, true)));
    pass(&critic, Some((false, true)));
    products
}

/// Losses of one update, for the learning curve (CleanRL's metric names).
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct UpdateStats {
    pub qf1_loss: f32,
    pub qf2_loss: f32,
    pub actor_loss: f32,
    pub alpha: f32,
    pub alpha_loss: f32,
}

/// The agent: networks, targets, optimisers, buffer and its random stream.
pub struct Sac {
    pub config: SacConfig,
    pub env_config: EnvConfig,
    action_len: usize,
    params: Params,
    actor: Actor,
    qf1: QNetwork,
    qf2: QNetwork,
    qf1_target: QNetwork,
    qf2_target: QNetwork,
    log_alpha: Var,
    target_entropy: f64,
    q_optimizer: Adam,
    actor_optimizer: Adam,
    alpha_optimizer: Adam,
    /// `(target, critic)` variable pairs for the Polyak average.
    polyak_pairs: Vec<(Var, Var)>,
    buffer: ReplayBuffer,
    /// The buffer's rows weighed by the actor's regret there (`SacConfig::regret_replay`).
    priorities: Option<Priorities>,
    /// `SacConfig::hand_written_update`: the networks live here, `params` is written from
    /// them whenever someone reads it.
    hand: Option<HandUpdate>,
    rng: ChaCha8Rng,
}

impl Sac {
    pub fn new(config: SacConfig, env_config: EnvConfig) -> Result<Self> {
        validate(&config)?;
        let obs_len = env_config.obs_len();
        let action_len = env_config.action_mode.action_len();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut params = Params::default();
        let (h, q_in) = (&config.hidden, obs_len + action_len);
        let actor = Actor::new(&mut params, obs_len, h, action_len, &mut rng)?;
        let qf1 = QNetwork::new(&mut params, "qf1", q_in, h, &mut rng)?;
        let qf2 = QNetwork::new(&mut params, "qf2", q_in, h, &mut rng)?;
        // Targets start as copies of the critics.
        let qf1_target = QNetwork::new(&mut params, "qf1_target", q_in, h, &mut rng)?;
        let qf2_target = QNetwork::new(&mut params, "qf2_target", q_in, h, &mut rng)?;
        let polyak_pairs = params.target_pairs(&["qf1", "qf2"])?;
        let log_alpha = Var::from_tensor(&Tensor::new(&[config.alpha.ln() as f32], &Device::Cpu)?)?;
        params.vars.insert("log_alpha".into(), log_alpha.clone());
        let lr = config.learning_rate;
        let q_vars = [params.with_prefix("qf1."), params.with_prefix("qf2.")].concat();
        let q_optimizer = Adam::plain(q_vars, lr)?;
        let actor_optimizer = Adam::plain(params.with_prefix("actor."), lr)?;
        let alpha_optimizer = Adam::plain(vec![log_alpha.clone()], lr)?;
        let buffer = ReplayBuffer::new(
            config.buffer_size,
            obs_len,
            action_len,
            regret_grid_len(&config),
        );
        let priorities = (config.regret_replay > 0.0).then(|| Priorities::new(config.buffer_size));
        let hand = config
            .hand_written_update
            .then(|| HandUpdate::new(&params, &config, obs_len, action_len))
            .transpose()?;
        Ok(Self {
            priorities,
            hand,
            target_entropy: -(action_len as f64),
            config,
            env_config,
            action_len,
            params,
            actor,
            qf1,
            qf2,
            qf1_target,
            qf2_target,
            log_alpha,
            q_optimizer,
            actor_optimizer,
            alpha_optimizer,
            polyak_pairs,
            buffer,
            rng,
        })
    }

    fn normal(&mut self, rows: usize) -> Result<Tensor> {
        nn::standard_normal(&mut self.rng, rows, self.action_len)
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.q_optimizer.set_learning_rate(lr);
        self.actor_optimizer.set_learning_rate(lr);
        self.alpha_optimizer.set_learning_rate(lr);
        if let Some(hand) = &mut self.hand {
            hand.set_learning_rate(lr);
        }
    }

    /// `gradient_step` by the hand-written update: the same rows and noise, drawn in the
    /// same order.
    fn hand_gradient_step(&mut self) -> Result<UpdateStats> {
        let rows = self.batch_rows();
        let batch = self.buffer.gather_values(&rows);
        let draws = self.config.batch_size * self.action_len;
        let eps_next = nn::standard_normal_values(&mut self.rng, draws);
        let eps_pi = nn::standard_normal_values(&mut self.rng, draws);
        let hand = self.hand.as_mut().context("no hand-written update")?;
        Ok(hand.gradient_step(&batch, &eps_next, &eps_pi))
    }

    /// The batch's rows: uniform, or with `regret_replay`'s share drawn by priority.
    fn batch_rows(&mut self) -> Vec<usize> {
        let batch = self.config.batch_size;
        let Some(priorities) = &self.priorities else {
            return self.buffer.uniform_rows(batch, &mut self.rng);
        };
        let by_priority = (self.config.regret_replay * batch as f64).round() as usize;
        let mut rows = self.buffer.uniform_rows(batch - by_priority, &mut self.rng);
        for _ in 0..by_priority {
            let row = priorities.draw(&mut self.rng);
            rows.push(row.unwrap_or_else(|| self.buffer.uniform_rows(1, &mut self.rng)[0]));
        }
        rows
    }

    /// Each row's new priority: the square root of the regret its state's deterministic
    /// action has now (PER's exponent 0.5 damps the few very dear states).
    fn reprioritise(&mut self, rows: &[usize], regrets: &Tensor) -> Result<()> {
        if let Some(priorities) = &mut self.priorities {
            for (&row, regret) in rows.iter().zip(regrets.flatten_all()?.to_vec1::<f32>()?) {
                priorities.set(row, f64::from(regret).max(0.0).sqrt());
            }
        }
        Ok(())
    }

    /// Both critics' mean squared TD errors against the soft Bellman target
    /// `r + gamma (1 - terminated) (min_i Q_targ_i(s', a') - alpha log pi(a'|s'))`, the next
    /// actions drawn with the noise `eps`. `transitions`: obs, actions, rewards, next obs,
    /// terminations.
    fn critic_losses(
        &self,
        transitions: (&Tensor, &Tensor, &Tensor, &Tensor, &Tensor),
        alpha: &Tensor,
        eps: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let (obs, actions, rewards, next_obs, terminations) = transitions;
        let (next_action, next_log_prob) = self.actor.sample(next_obs, eps)?;
        let min_q_next = self
            .qf1_target
            .forward(next_obs, &next_action)?
            .minimum(&self.qf2_target.forward(next_obs, &next_action)?)?;
        let soft_value = (min_q_next - alpha.broadcast_mul(&next_log_prob)?)?;
        let not_done = terminations.affine(-1.0, 1.0)?;
        let target = (rewards + (not_done * soft_value)?.affine(self.config.gamma, 0.0)?)?.detach();
        let qf1_loss = (self.qf1.forward(obs, actions)? - &target)?
            .sqr()?
            .mean_all()?;
        let qf2_loss = (self.qf2.forward(obs, actions)? - &target)?
            .sqr()?
            .mean_all()?;
        Ok((qf1_loss, qf2_loss))
    }

    /// The actor's loss `E[alpha log pi(a|s) - min_i Q_i(s, a)]`, `a` reparameterised with the
    /// noise `eps` (the critics held fixed), with the policy's mean and the log-probabilities.
    fn actor_loss(
        &self,
        obs: &Tensor,
        alpha: &Tensor,
        eps: &Tensor,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        let (mean, log_std) = self.actor.forward(obs)?;
        let (pi, log_prob) = Actor::squashed_sample(&mean, &log_std, eps)?;
        let min_q_pi = self
            .qf1
            .forward_frozen(obs, &pi)?
            .minimum(&self.qf2.forward_frozen(obs, &pi)?)?;
        let loss = (alpha.broadcast_mul(&log_prob)? - min_q_pi)?.mean_all()?;
        Ok((loss, mean, log_prob))
    }

    /// `actor_loss` with the imitation terms the settings ask for, and the regret term's regret
    /// of each row (for `regret_replay`). `demos`: the batch's optimal actions and regret tables.
    fn add_imitation_terms(
        &self,
        mut actor_loss: Tensor,
        mean: &Tensor,
        demos: (&Tensor, Option<&Tensor>),
    ) -> Result<(Tensor, Option<Tensor>)> {
        let (demo_actions, demo_regrets) = demos;
        // Imitation of the forecast day's optimum (off by default): the deterministic action
        // tanh(mean) pulled toward the DP's action at the same state, as in TD3+BC's
        // behaviour-cloning term (Fujimoto & Gu, 2021) with an oracle for the behaviour.
        // The deterministic action, only for the imitation terms (plain SAC does not need it).
        let imitates = self.config.demo_weight > 0.0 || demo_regrets.is_some();
        let deterministic = imitates.then(|| mean.tanh()).transpose()?;
        if let Some(action) = deterministic
            .as_ref()
            .filter(|_| self.config.demo_weight > 0.0)
        {
            let target = match demo_regrets.filter(|_| self.config.demo_nearest_optimal > 0.0) {
                Some(table) => nn::nearest_optimal_targets(
                    action,
                    demo_actions,
                    table,
                    self.config.demo_nearest_optimal,
                )?,
                None => demo_actions.clone(),
            };
            let imitation = (action - target)?.sqr()?.mean_all()?;
            actor_loss = (actor_loss + (imitation * self.config.demo_weight)?)?;
        }
        // The same oracle's price of each mistake (off by default): the regret of the
        // deterministic action, Q*(s, a) - V*(s), as AggreVaTe minimises it (Ross & Bagnell,
        // 2014), read off the table the demonstration stored.
        let mut regrets = None;
        if let (Some(action), Some(table)) = (&deterministic, demo_regrets) {
            let per_row = nn::interpolate_regret(action, table)?;
            let regret = per_row.mean_all()?;
            actor_loss = (actor_loss + (regret * self.config.regret_weight)?)?;
            regrets = Some(per_row);
        }
        Ok((actor_loss, regrets))
    }

    /// One gradient step on critics, actor and temperature, then the Polyak update.
    fn gradient_step(&mut self) -> Result<UpdateStats> {
        if self.hand.is_some() {
            return self.hand_gradient_step();
        }
        let rows = self.batch_rows();
        let nn::Batch {
            obs,
            actions,
            rewards,
            next_obs,
            terminations,
            demo_actions,
            demo_regrets,
        } = self.buffer.gather(&rows)?;
        let batch = self.config.batch_size;
        let alpha = self.log_alpha.as_tensor().exp()?.detach();

        let eps = self.normal(batch)?;
        let transitions = (&obs, &actions, &rewards, &next_obs, &terminations);
        let (qf1_loss, qf2_loss) = self.critic_losses(transitions, &alpha, &eps)?;
        self.q_optimizer.backward_step(&(&qf1_loss + &qf2_loss)?)?;

        let eps = self.normal(batch)?;
        let (actor_loss, mean, log_prob) = self.actor_loss(&obs, &alpha, &eps)?;
        let demos = (&demo_actions, demo_regrets.as_ref());
        let (actor_loss, regrets) = self.add_imitation_terms(actor_loss, &mean, demos)?;
        if let Some(regrets) = regrets {
            self.reprioritise(&rows, &regrets)?;
        }
        self.actor_optimizer.backward_step(&actor_loss)?;

        // Temperature loss: E[-alpha (log pi(a|s) + target_entropy)].
        let mut alpha_loss_value = 0.0;
        if self.config.autotune {
            let entropy_gap = log_prob.detach().affine(1.0, self.target_entropy)?;
            let alpha_loss = (self
                .log_alpha
                .as_tensor()
                .exp()?
                .broadcast_mul(&entropy_gap)?
                * -1.0)?
                .mean_all()?;
            self.alpha_optimizer.backward_step(&alpha_loss)?;
            alpha_loss_value = alpha_loss.to_scalar::<f32>()?;
        }

        // Polyak averaging of the target critics.
        let tau = self.config.tau;
        for (target, source) in &self.polyak_pairs {
            optim::polyak_update(target, source, tau)?;
        }
        Ok(UpdateStats {
            qf1_loss: qf1_loss.to_scalar()?,
            qf2_loss: qf2_loss.to_scalar()?,
            actor_loss: actor_loss.to_scalar()?,
            alpha: alpha.flatten_all()?.to_vec1::<f32>()?[0],
            alpha_loss: alpha_loss_value,
        })
    }

    /// With the hand-written update, its weights into `params`' tensors (what candle's actor,
    /// saving and checking read).
    fn write_hand_params(&self) -> Result<()> {
        match &self.hand {
            Some(hand) => hand.write_params(&self.params),
            None => Ok(()),
        }
    }

    pub fn parameter_count(&self) -> usize {
        self.params.parameter_count()
    }
}

impl Agent for Sac {
    fn algorithm(&self) -> Algorithm {
        Algorithm::Sac
    }

    fn env_config(&self) -> &EnvConfig {
        &self.env_config
    }

    fn settings(&self) -> serde_json::Value {
        serde_json::to_value(&self.config).unwrap_or_default()
    }

    fn total_timesteps(&self) -> u64 {
        self.config.total_timesteps
    }

    /// Uniform random actions until learning starts, then the stochastic policy.
    fn explore(&mut self, obs: &[Vec<f64>], step: u64) -> Result<Vec<Vec<f64>>> {
        if step < self.config.learning_starts {
            return Ok(nn::uniform_actions(
                &mut self.rng,
                obs.len(),
                self.action_len,
            ));
        }
        if let Some(hand) = &self.hand {
            let eps = nn::standard_normal_values(&mut self.rng, obs.len() * self.action_len);
            let flat = nn::flat(obs);
            let action = hand.act(flat, Some(&eps));
            return Ok(nn::rows_of(&action, self.action_len));
        }
        let eps = self.normal(obs.len())?;
        let obs = nn::batch(obs, self.env_config.obs_len())?;
        let (action, _) = self.actor.sample(&obs, &eps)?;
        nn::rows(&action)
    }

    fn observe(&mut self, transitions: &[Transition<'_>]) -> Result<()> {
        for t in transitions {
            let row = self.buffer.add(t);
            if let Some(priorities) = &mut self.priorities {
                // Unknown until the row is first in a batch: drawn as often as a typical row.
                priorities.set(row, priorities.mean());
            }
        }
        Ok(())
    }

    /// One gradient step per environment step once learning has started.
    fn update(&mut self, step: u64, _obs: &[Vec<f64>]) -> Result<Option<Losses>> {
        if step < self.config.learning_starts {
            return Ok(None);
        }
        if self.config.linear_lr_decay {
            let remaining = 1.0 - step as f64 / self.config.total_timesteps as f64;
            self.set_learning_rate(self.config.learning_rate * remaining);
        }
        let stats = self.gradient_step()?;
        Ok(Some(Losses {
            critic: f64::from(stats.qf1_loss + stats.qf2_loss) / 2.0,
            actor: Some(f64::from(stats.actor_loss)),
            alpha: Some(f64::from(stats.alpha)),
        }))
    }

    /// candle's deterministic action `tanh(mean)`, for checking the inference side against.
    fn deterministic_actions(&self, obs: &[Vec<f64>]) -> Result<Vec<Vec<f32>>> {
        self.write_hand_params()?;
        let batch = nn::batch(obs, self.env_config.obs_len())?;
        Ok(self.actor.deterministic(&batch)?.to_vec2::<f32>()?)
    }

    fn params(&self) -> &Params {
        self.write_hand_params()
            .expect("the hand-written update's buffers have the tensors' shapes");
        &self.params
    }

    fn load_safetensors(&mut self, bytes: &[u8], file: &str) -> Result<()> {
        self.params.load_safetensors(bytes, file)?;
        match &mut self.hand {
            Some(hand) => hand.read_params(&self.params),
            None => Ok(()),
        }
    }

    fn hidden(&self) -> &[usize] {
        &self.config.hidden
    }

    fn wants_demonstrations(&self) -> bool {
        self.config.demo_weight > 0.0 || self.config.regret_weight > 0.0
    }

    fn day_replay(&self) -> f64 {
        self.config.day_replay
    }

    fn regret_grid_len(&self) -> usize {
        regret_grid_len(&self.config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dense::testing::{
        self, assert_acts_alike, assert_weights_close, close, fill, values,
    };

    /// A SAC agent at 8 inputs, 2 × 64, whose buffer holds 400 random transitions (a tenth of
    /// them terminal), the critics moved off their targets so the two differ; with
    /// `imitation: Some(share)`, the shipped recipe's imitation weights and random
    /// demonstrations, with `share` as `demo_nearest_optimal` (0: the DP's own action).
    fn filled(hand_written_update: bool, imitation: Option<f64>) -> Sac {
        let weight = |w: f64| if imitation.is_some() { w } else { 0.0 };
        let config = SacConfig {
            hand_written_update,
            demo_weight: weight(1.0),
            regret_weight: weight(500.0),
            demo_nearest_optimal: imitation.unwrap_or(0.0),
            ..SacConfig::default()
        };
        let mut sac = Sac::new(config, EnvConfig::default()).unwrap();
        let (obs_len, regret_len) = (sac.env_config.obs_len(), regret_grid_len(&sac.config));
        fill(&mut sac.buffer, obs_len, regret_len);
        for var in sac.params.with_prefix("qf1.") {
            let moved = (var.as_tensor() * 1.1).unwrap();
            var.set(&moved).unwrap();
        }
        if let Some(hand) = &mut sac.hand {
            hand.read_params(&sac.params).unwrap();
        }
        sac
    }

    /// Net `k`'s (0 the actor, 1 and 2 the critics) hand-written gradient `grad` against
    /// candle's.
    fn assert_gradients_agree(
        sac: &Sac,
        k: usize,
        grad: &[f32],
        grads: &candle_core::backprop::GradStore,
    ) {
        let slots = &sac.hand.as_ref().unwrap().slots()[k];
        testing::assert_gradients_agree(slots, grad, &sac.params, grads);
    }

    #[test]
    fn hand_written_gradients_equal_candles_autograd() {
        // No imitation; the shipped recipe's; the same with the nearest-optimal target (a
        // share of 0.2 so that the random regret tables' bands hold several grid actions).
        for imitation in [None, Some(0.0), Some(0.2)] {
            assert_both_halves_agree(&mut filled(true, imitation));
        }
    }

    /// The critics' and the actor's losses and gradients of one batch, hand-written against
    /// candle's autograd of `critic_losses`, `actor_loss` and `add_imitation_terms`.
    fn assert_both_halves_agree(sac: &mut Sac) {
        let rows = sac.buffer.uniform_rows(256, &mut sac.rng);
        let batch = sac.buffer.gather(&rows).unwrap();
        let batch_values = sac.buffer.gather_values(&rows);
        let eps_values = [0, 1].map(|_| nn::standard_normal_values(&mut sac.rng, 256));
        let eps = eps_values
            .each_ref()
            .map(|e| Tensor::from_slice(e, (256, 1), &Device::Cpu).unwrap());
        let alpha = sac.log_alpha.as_tensor().exp().unwrap().detach();
        let alpha_value = values(&alpha)[0];
        let hand = sac.hand.as_ref().unwrap();

        let b = &batch;
        let transitions = (&b.obs, &b.actions, &b.rewards, &b.next_obs, &b.terminations);
        let (qf1_loss, qf2_loss) = sac.critic_losses(transitions, &alpha, &eps[0]).unwrap();
        let grads = (&qf1_loss + &qf2_loss).unwrap().backward().unwrap();
        let target = hand.target(&batch_values, &eps_values[0], alpha_value);
        let critics = hand.critic_gradients(&batch_values, &target);
        for (k, loss) in [(0, &qf1_loss), (1, &qf2_loss)] {
            let candle = loss.to_scalar::<f32>().unwrap();
            assert!(close(critics.losses[k], candle, 1e-5), "critic {k}");
            assert_gradients_agree(sac, k + 1, &critics.grads[k], &grads);
        }

        let (actor_loss, mean, log_prob) = sac.actor_loss(&b.obs, &alpha, &eps[1]).unwrap();
        let demos = (&b.demo_actions, b.demo_regrets.as_ref());
        let (actor_loss, _) = sac.add_imitation_terms(actor_loss, &mean, demos).unwrap();
        let grads = actor_loss.backward().unwrap();
        let actor = hand.actor_gradient(&batch_values, &eps_values[1], alpha_value);
        let candle = actor_loss.to_scalar::<f32>().unwrap();
        assert!(
            close(actor.loss, candle, 1e-5),
            "actor {} vs {candle}",
            actor.loss
        );
        for (a, b) in actor.log_prob.iter().zip(values(&log_prob)) {
            assert!(close(*a, b, 1e-5), "log prob {a} vs {b}");
        }
        assert_gradients_agree(sac, 0, &actor.grad, &grads);
    }

    #[test]
    fn hand_written_steps_follow_the_autograd_steps() {
        // Ten whole updates from the same state, rows and noise (the imitation terms on): the
        // losses agree to rounding and the weights stay within Adam's rounding of each other.
        let (mut hand, mut autograd) = (filled(true, Some(0.0)), filled(false, Some(0.0)));
        for _ in 0..10 {
            let (a, b) = (
                hand.gradient_step().unwrap(),
                autograd.gradient_step().unwrap(),
            );
            let pairs = [
                (a.qf1_loss, b.qf1_loss),
                (a.qf2_loss, b.qf2_loss),
                (a.actor_loss, b.actor_loss),
                (a.alpha, b.alpha),
            ];
            for (x, y) in pairs {
                assert!(close(x, y, 1e-4), "{a:?} vs {b:?}");
            }
        }
        let lr = hand.config.learning_rate;
        assert_weights_close(hand.params(), autograd.params(), lr);
        let update = hand.hand.as_ref().unwrap();
        assert_acts_alike(&hand, |obs| update.act(obs, None));
    }

    #[test]
    fn the_hand_written_step_takes_the_products_its_flop_count_says() {
        // What `bench`'s ceiling at each product's shape counts: a step's products, tallied as
        // `dense::matmul` takes them, against the count `sac_hand::flop_per_update` writes out.
        let mut sac = filled(true, None);
        let (_, counts) = crate::dense::count_products(|| sac.gradient_step().unwrap());
        let tallied: f64 = counts.iter().map(|(s, &n)| n as f64 * s.flop()).sum();
        let (obs_len, hidden) = (sac.env_config.obs_len(), &sac.config.hidden);
        let counted = crate::sac_hand::flop_per_update(obs_len, hidden, 1, sac.config.batch_size);
        assert_eq!(tallied, counted, "{counts:?}");
    }

    #[test]
    fn the_hand_written_update_refuses_regret_replay_by_name() {
        let config = SacConfig {
            hand_written_update: true,
            regret_weight: 1.0,
            regret_replay: 0.5,
            ..SacConfig::default()
        };
        let error = Sac::new(config, EnvConfig::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            error.contains("regret_replay") && error.contains("hand-written"),
            "{error}"
        );
    }
}
