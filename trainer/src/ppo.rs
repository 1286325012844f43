//! PPO (Schulman et al. 2017, "Proximal Policy Optimization Algorithms", the clipped
//! objective) and A2C (Mnih et al. 2016, synchronous), as Stable-Baselines3's
//! `OnPolicyAlgorithm` has them: a Gaussian actor with a state-independent log standard
//! deviation, a separate value network, rollouts of `num_steps` on `num_envs` environments
//! side by side, generalised advantage estimation (Schulman et al. 2016), and then PPO's
//! epochs of clipped minibatch steps or A2C's one step on the whole rollout. Laid out like
//! CleanRL's `ppo_continuous_action.py`.
//!
//! The Gaussian is not squashed: actions are clipped to [-1, 1] by the environment (and by
//! `PolicyNet` at inference), and the stored log-probability is of the unclipped draw.
//!
//! Determinism: one ChaCha8 stream seeded by `OnPolicyConfig::seed` draws the initial weights,
//! the action noise and the minibatch order.

use crate::agent::{Agent, Losses};
use crate::nn::{self, Dense, Params, Transition};
use crate::optim::{self, Adam, RmsProp};
use crate::ppo_hand::OnPolicyHandUpdate;
use anyhow::{Context, Result, bail};
use bess_core::env::EnvConfig;
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, ACTOR_MEAN_LAYER, Algorithm};
use candle_core::{Device, Tensor, Var};
use candle_nn::Optimizer;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// PPO's and A2C's settings: the paper's Table III where it applies (2 × 64, learning rate
/// 5e-4), SB3's defaults otherwise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OnPolicyConfig {
    pub total_timesteps: u64,
    pub learning_rate: f64,
    /// Environments stepped side by side, each drawing its own days.
    pub num_envs: usize,
    /// Steps per environment in one rollout.
    pub num_steps: usize,
    pub gamma: f64,
    /// GAE's lambda (A2C's 1 is the plain n-step return).
    pub gae_lambda: f64,
    /// PPO's clip range of the probability ratio; `None` is A2C's unclipped objective.
    pub clip_range: Option<f64>,
    /// Passes over each rollout (A2C: 1).
    pub update_epochs: usize,
    /// Minibatch size; 0 is the whole rollout (A2C).
    pub minibatch_size: usize,
    /// Normalise the advantages within each minibatch (PPO: yes; A2C: no).
    pub normalize_advantage: bool,
    pub ent_coef: f64,
    pub vf_coef: f64,
    pub max_grad_norm: f64,
    /// RMSprop (A2C, alpha 0.99, eps 1e-5) instead of Adam (PPO).
    pub rms_prop: bool,
    /// Initial log standard deviation of the Gaussian.
    pub log_std_init: f64,
    pub hidden: Vec<usize>,
    pub seed: u64,
    /// Weight of the imitation term added to the policy loss, as `SacConfig::demo_weight`:
    /// `W × mean((mean(s) − a*(s))²)`, `a*` the forecast day's optimal action at the state.
    /// 0 (the default, left out of the manifest) is the algorithm as published.
    #[serde(default, skip_serializing_if = "bess_core::policy::is_zero")]
    pub demo_weight: f64,
    /// Run the update and the acting written out by hand on plain buffers (`ppo_hand.rs`)
    /// instead of through candle: the same update, faster, its weights equal to the autograd
    /// update's to rounding, not to the bit. Adam only (not with `rms_prop`).
    #[serde(default, skip_serializing_if = "bess_core::policy::is_false")]
    pub hand_written_update: bool,
}

impl OnPolicyConfig {
    /// SB3's `PPO` defaults with 8 environments of 256 steps (its 2,048 steps per rollout).
    pub fn ppo() -> Self {
        Self {
            total_timesteps: 40_000,
            learning_rate: 5e-4,
            num_envs: 8,
            num_steps: 256,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_range: Some(0.2),
            update_epochs: 10,
            minibatch_size: 64,
            normalize_advantage: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            rms_prop: false,
            log_std_init: 0.0,
            hidden: vec![64, 64],
            seed: 1,
            demo_weight: 0.0,
            hand_written_update: false,
        }
    }

    /// SB3's `A2C` defaults (5 steps, lambda 1, one step on the whole rollout) on 8
    /// environments, with two changes: Adam instead of RMSprop, and advantages normalised in
    /// each rollout. With SB3's RMSprop and raw advantages A2C did not learn here: over 60,000
    /// steps on the paper's NSW day its mean drifted to "charge" and stayed, the validation
    /// gap flat at grid only's (`policies/EXPERIMENTS.md`, run A0; `rms_prop: true,
    /// normalize_advantage: false` restores SB3's).
    pub fn a2c() -> Self {
        Self {
            num_steps: 5,
            gae_lambda: 1.0,
            clip_range: None,
            update_epochs: 1,
            minibatch_size: 0,
            normalize_advantage: true,
            rms_prop: false,
            ..Self::ppo()
        }
    }

    pub fn algorithm(&self) -> Algorithm {
        if self.clip_range.is_some() {
            Algorithm::Ppo
        } else {
            Algorithm::A2c
        }
    }

    fn batch_size(&self) -> usize {
        self.num_envs * self.num_steps
    }

    fn validate(&self) -> Result<()> {
        let label = self.algorithm().label();
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            bail!("{label} setting learning_rate must be a positive number");
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            bail!("{label} settings gamma and gae_lambda must lie in [0, 1]");
        }
        if self.clip_range.is_some_and(|c| !(c > 0.0 && c < 1.0)) {
            bail!("{label} setting clip_range must lie in (0, 1)");
        }
        if self.num_envs == 0 || self.num_steps == 0 || self.update_epochs == 0 {
            bail!("{label} settings num_envs, num_steps and update_epochs must be at least 1");
        }
        if self.minibatch_size > self.batch_size() {
            bail!(
                "{label} setting minibatch_size {} exceeds the rollout ({} envs x {} steps)",
                self.minibatch_size,
                self.num_envs,
                self.num_steps
            );
        }
        if self.hidden.len() != ACTOR_HIDDEN_LAYERS.len() || self.hidden.contains(&0) {
            bail!("{label} setting hidden: the policy format has exactly two hidden layers");
        }
        if !(self.demo_weight.is_finite() && self.demo_weight >= 0.0) {
            bail!("{label} setting demo_weight must be a number >= 0");
        }
        Ok(())
    }
}

/// Generalised advantage estimation over a rollout laid out `[step][env]`: `dones[t][i]` says
/// the episode ended at step `t` (nothing is bootstrapped past it), `last_values[i]` is
/// `V(s_T)` of where each environment is after the rollout. Returns `(advantages, returns)`
/// with `returns = advantages + values`, the value network's regression target.
pub fn gae(
    rewards: &[Vec<f64>],
    values: &[Vec<f64>],
    dones: &[Vec<bool>],
    last_values: &[f64],
    gamma: f64,
    lambda: f64,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let steps = rewards.len();
    let mut advantages = vec![vec![0.0; last_values.len()]; steps];
    let mut running = vec![0.0; last_values.len()];
    for t in (0..steps).rev() {
        for i in 0..last_values.len() {
            let next_value = if t + 1 == steps {
                last_values[i]
            } else {
                values[t + 1][i]
            };
            let not_done = if dones[t][i] { 0.0 } else { 1.0 };
            let delta = rewards[t][i] + gamma * next_value * not_done - values[t][i];
            running[i] = delta + gamma * lambda * not_done * running[i];
            advantages[t][i] = running[i];
        }
    }
    let returns = advantages
        .iter()
        .zip(values)
        .map(|(a, v)| a.iter().zip(v).map(|(a, v)| a + v).collect())
        .collect();
    (advantages, returns)
}

/// The policy-gradient loss of a minibatch: PPO's clipped surrogate
/// `mean(max(-A r, -A clip(r, 1 - c, 1 + c)))` with `r = exp(logp - logp_old)`, or A2C's
/// `-mean(A logp)` when `clip` is `None`. Every argument is `(batch, 1)`.
pub fn policy_loss(
    new_log_prob: &Tensor,
    old_log_prob: &Tensor,
    advantages: &Tensor,
    clip: Option<f64>,
) -> Result<Tensor> {
    let Some(clip) = clip else {
        return Ok((advantages * new_log_prob)?.mean_all()?.neg()?);
    };
    let ratio = (new_log_prob - old_log_prob)?.exp()?;
    let unclipped = (advantages * &ratio)?.neg()?;
    let clipped = (advantages * ratio.clamp(1.0 - clip, 1.0 + clip)?)?.neg()?;
    Ok(unclipped.maximum(&clipped)?.mean_all()?)
}

/// Floating-point operations per environment step (`nn::MlpFlop`): acting (actor and value
/// network forward on one observation) and, over `update_epochs`, one training pass of both
/// networks per stored step.
pub fn flop_per_env_step(config: &OnPolicyConfig, obs_len: usize, action_len: usize) -> f64 {
    let h = &config.hidden;
    let actor = nn::MlpFlop::new(&nn::widths(obs_len, h, action_len), 1);
    let critic = nn::MlpFlop::new(&nn::widths(obs_len, h, 1), 1);
    let acting = actor.forward + critic.forward;
    acting + config.update_epochs as f64 * (actor.train() + critic.train())
}

enum OnPolicyOptimizer {
    Adam(Adam),
    RmsProp(RmsProp),
}

/// What one rollout holds: the rows the networks read, flat f32 in `step * num_envs + env`
/// order as they are collected (a `Vec` a row, cloned each step, was most of the acting's
/// allocations and copies, `perf record`); what GAE reads, `[step][env]`.
#[derive(Default)]
struct Rollout {
    obs: Vec<f32>,
    actions: Vec<f32>,
    /// The imitation targets (`demo_weight`); zeros when it is off.
    demo_actions: Vec<f32>,
    log_probs: Vec<Vec<f64>>,
    values: Vec<Vec<f64>>,
    rewards: Vec<Vec<f64>>,
    dones: Vec<Vec<bool>>,
}

impl Rollout {
    /// Append one step's observations as f32 rows; returns where they start.
    fn push_obs(&mut self, obs: &[Vec<f64>]) -> usize {
        let start = self.obs.len();
        self.obs.extend(obs.iter().flatten().map(|&x| x as f32));
        start
    }
}

/// The rollout as flat f32 rows in `step * num_envs + env` order, with its advantages and
/// returns, made once an update: the epochs' minibatches gather their rows from here. (From
/// the rollout's own `Vec` a row, scattered over the heap, the gather was 6 % of a
/// hand-written PPO step, `perf record`.)
struct RolloutRows {
    obs_len: usize,
    action_len: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    demo: Vec<f32>,
}

impl RolloutRows {
    /// The rollout's rows, taken from it (it is spent after an update).
    fn new(r: &mut Rollout, shape: (usize, usize), advantages: &[f64], returns: &[f64]) -> Self {
        let f32s = |values: &mut dyn Iterator<Item = &f64>| values.map(|&x| x as f32).collect();
        Self {
            obs_len: shape.0,
            action_len: shape.1,
            obs: std::mem::take(&mut r.obs),
            actions: std::mem::take(&mut r.actions),
            log_probs: f32s(&mut r.log_probs.iter().flatten()),
            advantages: f32s(&mut advantages.iter()),
            returns: f32s(&mut returns.iter()),
            demo: std::mem::take(&mut r.demo_actions),
        }
    }

    /// The rows `indices` (flat `step * num_envs + env`).
    fn minibatch(&self, indices: &[usize]) -> Minibatch {
        let gather = |values: &[f32], width: usize| {
            let mut rows = Vec::with_capacity(indices.len() * width);
            for &i in indices {
                rows.extend_from_slice(&values[i * width..(i + 1) * width]);
            }
            rows
        };
        Minibatch {
            obs: gather(&self.obs, self.obs_len),
            actions: gather(&self.actions, self.action_len),
            old_log_prob: gather(&self.log_probs, 1),
            advantages: gather(&self.advantages, 1),
            returns: gather(&self.returns, 1),
            demo: gather(&self.demo, self.action_len),
        }
    }
}

/// A minibatch of the rollout as flat f32 rows: what both updates read.
pub struct Minibatch {
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub old_log_prob: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    pub demo: Vec<f32>,
}

/// The agent: actor (mean network and log std), value network, optimiser, rollout, stream.
pub struct OnPolicy {
    pub config: OnPolicyConfig,
    env_config: EnvConfig,
    action_len: usize,
    params: Params,
    actor_hidden: Vec<Dense>,
    actor_mean: Dense,
    log_std: Var,
    critic: [Dense; 3],
    optimizer: OnPolicyOptimizer,
    rollout: Rollout,
    /// `OnPolicyConfig::hand_written_update`: the networks live here, `params` is written
    /// from them whenever someone reads it.
    hand: Option<OnPolicyHandUpdate>,
    rng: ChaCha8Rng,
}

impl OnPolicy {
    pub fn new(config: OnPolicyConfig, env_config: EnvConfig) -> Result<Self> {
        config.validate()?;
        let obs_len = env_config.obs_len();
        let action_len = env_config.action_mode.action_len();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut params = Params::default();
        let h = &config.hidden;
        let actor_hidden = params.actor_hidden(obs_len, h, &mut rng)?;
        // A near-zero initial mean, as CleanRL's and SB3's small final-layer init give it.
        let actor_mean =
            params.linear_scaled(ACTOR_MEAN_LAYER, h[1], action_len, 0.01, &mut rng)?;
        let log_std = Var::from_tensor(&Tensor::full(
            config.log_std_init as f32,
            (1, action_len),
            &Device::Cpu,
        )?)?;
        params.vars.insert("actor.log_std".into(), log_std.clone());
        let critic = [
            params.linear("critic.fc1", obs_len, h[0], &mut rng)?,
            params.linear("critic.fc2", h[0], h[1], &mut rng)?,
            params.linear("critic.fc3", h[1], 1, &mut rng)?,
        ];
        let vars: Vec<Var> = params.vars.values().cloned().collect();
        let optimizer = if config.rms_prop {
            OnPolicyOptimizer::RmsProp(RmsProp::new(vars, config.learning_rate, 0.99, 1e-5)?)
        } else {
            OnPolicyOptimizer::Adam(Adam::plain(vars, config.learning_rate)?)
        };
        let hand = config
            .hand_written_update
            .then(|| OnPolicyHandUpdate::new(&params, &config, obs_len, action_len))
            .transpose()?;
        Ok(Self {
            hand,
            config,
            env_config,
            action_len,
            params,
            actor_hidden,
            actor_mean,
            log_std,
            critic,
            optimizer,
            rollout: Rollout::default(),
            rng,
        })
    }

    fn mean(&self, obs: &Tensor) -> Result<Tensor> {
        self.actor_mean
            .forward(&nn::forward_hidden(&self.actor_hidden, obs)?)
    }

    fn value(&self, obs: &Tensor) -> Result<Tensor> {
        let x = nn::forward_hidden(&self.critic[..2], obs)?;
        self.critic[2].forward(&x)
    }

    /// `log N(action; mean, exp(log_std))`, summed over the action's components: `(batch, 1)`.
    fn log_prob(&self, mean: &Tensor, action: &Tensor) -> Result<Tensor> {
        let log_std = self.log_std.as_tensor();
        let z = (action - mean)?.broadcast_div(&log_std.exp()?)?;
        let per_component = (z.sqr()? * -0.5)?.broadcast_sub(log_std)?;
        Ok(per_component.affine(1.0, -0.5 * LN_2PI)?.sum_keepdim(1)?)
    }

    /// The Gaussian's entropy, the same in every state: `sum(log_std) + n (1 + ln 2 pi) / 2`.
    fn entropy(&self) -> Result<Tensor> {
        let n = self.action_len as f64;
        Ok(self
            .log_std
            .as_tensor()
            .sum_all()?
            .affine(1.0, 0.5 * n * (1.0 + LN_2PI))?)
    }

    /// The rollout's rows `indices` as tensors.
    fn minibatch(&self, rollout: &RolloutRows, indices: &[usize]) -> Result<[Tensor; 6]> {
        let m = rollout.minibatch(indices);
        let rows = indices.len();
        let (o, a) = (self.env_config.obs_len(), self.action_len);
        let tensor = |v: Vec<f32>, cols: usize| Tensor::from_vec(v, (rows, cols), &Device::Cpu);
        Ok([
            tensor(m.obs, o)?,
            tensor(m.actions, a)?,
            tensor(m.old_log_prob, 1)?,
            tensor(m.advantages, 1)?,
            tensor(m.returns, 1)?,
            tensor(m.demo, a)?,
        ])
    }

    /// One gradient step on a minibatch's `losses`: the gradients clipped to `max_grad_norm`
    /// in their global norm, then the optimiser.
    fn gradient_step(&mut self, batch: [Tensor; 6]) -> Result<(f64, f64)> {
        let [loss, pg_loss, v_loss] = self.losses(batch)?;
        let mut grads = loss.backward()?;
        let vars: Vec<Var> = self.params.vars.values().cloned().collect();
        optim::clip_grad_norm(&mut grads, &vars, self.config.max_grad_norm)?;
        match &mut self.optimizer {
            OnPolicyOptimizer::Adam(adam) => adam.step(&grads)?,
            OnPolicyOptimizer::RmsProp(rms) => rms.step(&grads)?,
        }
        Ok((
            f64::from(pg_loss.to_scalar::<f32>()?),
            f64::from(v_loss.to_scalar::<f32>()?),
        ))
    }

    /// The minibatch's loss `pg + vf_coef v_loss − ent_coef entropy`, the policy loss (with
    /// the imitation term) and the value loss.
    fn losses(&self, batch: [Tensor; 6]) -> Result<[Tensor; 3]> {
        let [obs, actions, old_log_prob, mut advantages, returns, demo] = batch;
        if self.config.normalize_advantage && advantages.dim(0)? > 1 {
            let mean = advantages.mean_all()?;
            let centred = advantages.broadcast_sub(&mean)?;
            let n = advantages.dim(0)? as f64;
            // The unbiased standard deviation, as torch's `std()`.
            let std = (centred.sqr()?.sum_all()? / (n - 1.0))?.sqrt()?;
            advantages = centred.broadcast_div(&(std + 1e-8)?)?;
        }
        let mean = self.mean(&obs)?;
        let new_log_prob = self.log_prob(&mean, &actions)?;
        let mut pg_loss = policy_loss(
            &new_log_prob,
            &old_log_prob,
            &advantages,
            self.config.clip_range,
        )?;
        if self.config.demo_weight > 0.0 {
            // The Gaussian's mean pulled toward the forecast day's optimal action, as SAC's
            // `demo_weight` pulls its deterministic action (TD3+BC's term, the DP as oracle).
            let imitation = (mean - demo)?.sqr()?.mean_all()?;
            pg_loss = (pg_loss + (imitation * self.config.demo_weight)?)?;
        }
        let v_loss = (self.value(&obs)? - returns)?.sqr()?.mean_all()?;
        let loss = ((&pg_loss + (&v_loss * self.config.vf_coef)?)?
            - (self.entropy()? * self.config.ent_coef)?)?;
        Ok([loss, pg_loss, v_loss])
    }

    /// `V(s)` at each of `obs`.
    fn values(&self, obs: &[Vec<f64>]) -> Result<Vec<f64>> {
        if let Some(hand) = &self.hand {
            let value = hand.value(&nn::flat(obs));
            return Ok(value.into_iter().map(f64::from).collect());
        }
        let value = self.value(&nn::batch(obs, self.env_config.obs_len())?)?;
        Ok(nn::rows(&value)?.into_iter().map(|r| r[0]).collect())
    }

    /// The Gaussian's standard deviations, one per action component.
    fn stds(&self) -> Result<Vec<f32>> {
        Ok(match &self.hand {
            Some(hand) => hand.log_std().iter().map(|l| l.exp()).collect(),
            None => self.log_std.as_tensor().exp()?.flatten_all()?.to_vec1()?,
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

    /// `explore` by the hand-written networks: the same noise draw, the same rollout rows.
    fn hand_explore(&mut self, obs: &[Vec<f64>]) -> Result<Vec<Vec<f64>>> {
        let eps = nn::standard_normal_values(&mut self.rng, obs.len() * self.action_len);
        let hand = self.hand.as_ref().context("no hand-written update")?;
        let r = &mut self.rollout;
        let start = r.push_obs(obs);
        let [action, log_prob, value] = hand.act(&r.obs[start..], &eps);
        r.log_probs
            .push(log_prob.into_iter().map(f64::from).collect());
        r.values.push(value.into_iter().map(f64::from).collect());
        r.actions.extend_from_slice(&action);
        Ok(nn::rows_of(&action, self.action_len))
    }

    /// GAE on the full rollout, then the epochs of minibatch steps.
    fn learn(&mut self, obs: &[Vec<f64>]) -> Result<Losses> {
        let c = self.config.clone();
        let last = self.values(obs)?;
        let r = &mut self.rollout;
        let (advantages, returns) = gae(
            &r.rewards,
            &r.values,
            &r.dones,
            &last,
            c.gamma,
            c.gae_lambda,
        );
        let shape = (self.env_config.obs_len(), self.action_len);
        let rollout = RolloutRows::new(r, shape, &advantages.concat(), &returns.concat());
        let size = if c.minibatch_size == 0 {
            c.batch_size()
        } else {
            c.minibatch_size
        };
        let mut order: Vec<usize> = (0..c.batch_size()).collect();
        let (mut pg, mut v, mut steps) = (0.0, 0.0, 0.0);
        for _ in 0..c.update_epochs {
            order.shuffle(&mut self.rng);
            for chunk in order.chunks(size) {
                let (p, l) = match &self.hand {
                    Some(_) => {
                        let batch = rollout.minibatch(chunk);
                        let hand = self.hand.as_mut().context("no hand-written update")?;
                        hand.gradient_step(&batch)
                    }
                    None => self.gradient_step(self.minibatch(&rollout, chunk)?)?,
                };
                (pg, v, steps) = (pg + p, v + l, steps + 1.0);
            }
        }
        self.rollout = Rollout::default();
        let std = self.stds()?;
        Ok(Losses {
            critic: v / steps,
            actor: Some(pg / steps),
            alpha: Some(f64::from(std.iter().sum::<f32>()) / std.len() as f64),
        })
    }
}

impl Agent for OnPolicy {
    fn algorithm(&self) -> Algorithm {
        self.config.algorithm()
    }

    fn env_config(&self) -> &EnvConfig {
        &self.env_config
    }

    fn num_envs(&self) -> usize {
        self.config.num_envs
    }

    fn settings(&self) -> serde_json::Value {
        serde_json::to_value(&self.config).unwrap_or_default()
    }

    fn total_timesteps(&self) -> u64 {
        self.config.total_timesteps
    }

    /// `a = mean(s) + std eps`, remembering `log pi(a|s)` and `V(s)` for the update.
    fn explore(&mut self, obs: &[Vec<f64>], _step: u64) -> Result<Vec<Vec<f64>>> {
        if self.hand.is_some() {
            return self.hand_explore(obs);
        }
        let batch = nn::batch(obs, self.env_config.obs_len())?;
        let mean = self.mean(&batch)?;
        let eps = nn::standard_normal(&mut self.rng, obs.len(), self.action_len)?;
        let std = self.log_std.as_tensor().exp()?;
        let action = (&mean + eps.broadcast_mul(&std)?)?;
        let log_prob = self.log_prob(&mean, &action)?;
        let value = self.value(&batch)?;
        let column = |t: &Tensor| -> Result<Vec<f64>> {
            Ok(nn::rows(t)?.into_iter().map(|r| r[0]).collect())
        };
        self.rollout.log_probs.push(column(&log_prob)?);
        self.rollout.values.push(column(&value)?);
        self.rollout.push_obs(obs);
        let actions = nn::rows(&action)?;
        let flat = actions.iter().flatten().map(|&a| a as f32);
        self.rollout.actions.extend(flat);
        Ok(actions)
    }

    fn observe(&mut self, transitions: &[Transition<'_>]) -> Result<()> {
        self.rollout
            .rewards
            .push(transitions.iter().map(|t| t.reward).collect());
        self.rollout
            .dones
            .push(transitions.iter().map(|t| t.terminated).collect());
        let demo = transitions.iter().flat_map(|t| t.demo_action);
        self.rollout.demo_actions.extend(demo.map(|&a| a as f32));
        Ok(())
    }

    /// Learn once the rollout is full.
    fn update(&mut self, _step: u64, obs: &[Vec<f64>]) -> Result<Option<Losses>> {
        if self.rollout.rewards.len() < self.config.num_steps {
            return Ok(None);
        }
        self.learn(obs).map(Some)
    }

    /// candle's deterministic action: the mean clipped to [-1, 1].
    fn deterministic_actions(&self, obs: &[Vec<f64>]) -> Result<Vec<Vec<f32>>> {
        self.write_hand_params()?;
        let batch = nn::batch(obs, self.env_config.obs_len())?;
        Ok(self.mean(&batch)?.clamp(-1.0, 1.0)?.to_vec2::<f32>()?)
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
        self.config.demo_weight > 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dense::testing::{assert_gradients_agree, assert_weights_close, close, values};
    use rand::RngExt;

    /// An agent at 8 inputs, 2 × 64, its log std moved off zero, and a random minibatch of 64
    /// whose old log-probabilities put a third or more of the ratios outside PPO's clip range.
    fn agent_and_batch(config: OnPolicyConfig) -> (OnPolicy, Minibatch) {
        let config = OnPolicyConfig {
            hand_written_update: true,
            ..config
        };
        let mut agent = OnPolicy::new(config, EnvConfig::default()).unwrap();
        agent
            .log_std
            .set(&Tensor::new(&[[-0.3f32]], &Device::Cpu).unwrap())
            .unwrap();
        let hand = agent.hand.as_mut().unwrap();
        hand.read_params(&agent.params).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut draw = |n: usize, scale: f32| -> Vec<f32> {
            (0..n)
                .map(|_| rng.random_range(-1.0..1.0) * scale)
                .collect()
        };
        let obs = draw(64 * 8, 1.0);
        let actions = draw(64, 1.5);
        let mean = hand.mean(&obs);
        let (_, log_prob) = hand.log_prob(&mean, &actions);
        let shift = draw(64, 0.6);
        let batch = Minibatch {
            old_log_prob: log_prob.iter().zip(&shift).map(|(l, s)| l + s).collect(),
            advantages: draw(64, 2.0),
            returns: draw(64, 3.0),
            demo: draw(64, 1.0),
            obs,
            actions,
        };
        (agent, batch)
    }

    fn tensors(batch: &Minibatch) -> [Tensor; 6] {
        let t = |v: &[f32], cols: usize| Tensor::from_slice(v, (64, cols), &Device::Cpu).unwrap();
        [
            t(&batch.obs, 8),
            t(&batch.actions, 1),
            t(&batch.old_log_prob, 1),
            t(&batch.advantages, 1),
            t(&batch.returns, 1),
            t(&batch.demo, 1),
        ]
    }

    #[test]
    fn hand_written_gradients_equal_candles_autograd() {
        let with_terms = |c: OnPolicyConfig| OnPolicyConfig {
            demo_weight: 0.7,
            ent_coef: 0.01,
            ..c
        };
        let configs = [
            OnPolicyConfig::ppo(),
            with_terms(OnPolicyConfig::ppo()),
            OnPolicyConfig::a2c(),
            OnPolicyConfig {
                normalize_advantage: false,
                ..with_terms(OnPolicyConfig::a2c())
            },
        ];
        for config in configs {
            let (agent, batch) = agent_and_batch(config);
            let [loss, pg_loss, v_loss] = agent.losses(tensors(&batch)).unwrap();
            let grads = loss.backward().unwrap();
            let hand = agent.hand.as_ref().unwrap();
            let ours = hand.gradients(&batch);
            for (a, b) in [(ours.pg_loss, &pg_loss), (ours.v_loss, &v_loss)] {
                let b = b.to_scalar::<f32>().unwrap();
                assert!(close(a, b, 1e-5), "loss {a} vs {b}");
            }
            let [actor, critic] = hand.slots();
            assert_gradients_agree(&actor, &ours.actor, &agent.params, &grads);
            assert_gradients_agree(&critic, &ours.critic, &agent.params, &grads);
            let log_std = values(grads.get(&agent.log_std).unwrap());
            assert!(
                close(ours.log_std[0], log_std[0], 1e-5),
                "{:?} vs {log_std:?}",
                ours.log_std
            );
        }
    }

    #[test]
    fn hand_written_steps_and_acting_follow_candles() {
        // Ten whole steps (clipping and Adam included) on the same minibatch: the losses agree
        // to rounding and the weights stay within Adam's rounding of each other; then both
        // act alike from the same random stream.
        // A max_grad_norm below the batch's gradient norm, so that the clipping acts.
        let config = OnPolicyConfig {
            max_grad_norm: 0.05,
            ..OnPolicyConfig::ppo()
        };
        let (mut candle, batch) = agent_and_batch(config);
        let mut g = candle.hand.as_ref().unwrap().gradients(&batch);
        let norm =
            optim::clip_slices_norm(&mut [&mut g.actor, &mut g.log_std, &mut g.critic], 0.05);
        assert!(norm > 0.1, "gradient norm {norm}");
        let mut hand = OnPolicy::new(candle.config.clone(), EnvConfig::default()).unwrap();
        candle.hand = None;
        hand.load_safetensors(&candle.to_safetensors(Default::default()).unwrap(), "test")
            .unwrap();
        for _ in 0..10 {
            let a = candle.gradient_step(tensors(&batch)).unwrap();
            let b = hand.hand.as_mut().unwrap().gradient_step(&batch);
            assert!(
                close(a.0 as f32, b.0 as f32, 1e-4) && close(a.1 as f32, b.1 as f32, 1e-4),
                "{a:?} vs {b:?}"
            );
        }
        let lr = candle.config.learning_rate as f32;
        assert_weights_close(hand.params(), candle.params(), f64::from(lr));
        let obs: Vec<Vec<f64>> = (0..8).map(|i| vec![f64::from(i) / 8.0 - 0.5; 8]).collect();
        let actions = [&mut candle, &mut hand].map(|agent| {
            agent.rng = ChaCha8Rng::seed_from_u64(9);
            let actions = agent.explore(&obs, 0).unwrap();
            let r = &agent.rollout;
            (actions, r.log_probs[0].clone(), r.values[0].clone())
        });
        let (theirs, ours) = (&actions[0], &actions[1]);
        let pairs = theirs.0.iter().flatten().zip(ours.0.iter().flatten());
        let pairs = pairs
            .chain(theirs.1.iter().zip(&ours.1))
            .chain(theirs.2.iter().zip(&ours.2));
        for (a, b) in pairs {
            assert!(
                (a - b).abs() <= 1e-3 * lr as f64 + 1e-6,
                "candle {a} vs hand {b}"
            );
        }
    }

    #[test]
    fn the_hand_written_update_refuses_rms_prop_by_name() {
        let config = OnPolicyConfig {
            hand_written_update: true,
            rms_prop: true,
            ..OnPolicyConfig::a2c()
        };
        let error = OnPolicy::new(config, EnvConfig::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            error.contains("rms_prop") && error.contains("hand-written"),
            "{error}"
        );
    }
}
