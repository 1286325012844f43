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
use anyhow::{Result, bail};
use bess_core::env::EnvConfig;
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, ACTOR_MEAN_LAYER, Algorithm};
use candle_core::{Device, Tensor, Var};
use candle_nn::Optimizer;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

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
    #[serde(default, skip_serializing_if = "is_zero")]
    pub demo_weight: f64,
}

fn is_zero(w: &f64) -> bool {
    *w == 0.0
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

/// What one rollout holds, `[step][env]`.
#[derive(Default)]
struct Rollout {
    obs: Vec<Vec<Vec<f64>>>,
    actions: Vec<Vec<Vec<f64>>>,
    log_probs: Vec<Vec<f64>>,
    values: Vec<Vec<f64>>,
    rewards: Vec<Vec<f64>>,
    dones: Vec<Vec<bool>>,
    /// The imitation targets (`demo_weight`); zeros when it is off.
    demo_actions: Vec<Vec<Vec<f64>>>,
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
        Ok(Self {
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

    /// The rollout's rows `indices` (flat `step * num_envs + env`) as tensors.
    fn minibatch(&self, indices: &[usize], targets: &[Vec<f64>; 2]) -> Result<[Tensor; 6]> {
        let n = self.config.num_envs;
        let pick = |i: usize| (i / n, i % n);
        let rows = |get: &dyn Fn(usize, usize) -> Vec<f64>| -> Vec<Vec<f64>> {
            indices.iter().map(|&i| get(pick(i).0, pick(i).1)).collect()
        };
        let r = &self.rollout;
        let obs = rows(&|t, e| r.obs[t][e].clone());
        let actions = rows(&|t, e| r.actions[t][e].clone());
        let old_log_prob = rows(&|t, e| vec![r.log_probs[t][e]]);
        let [advantages, returns] = targets;
        let adv = rows(&|t, e| vec![advantages[t * n + e]]);
        let ret = rows(&|t, e| vec![returns[t * n + e]]);
        let demo = rows(&|t, e| r.demo_actions[t][e].clone());
        Ok([
            nn::batch(&obs, self.env_config.obs_len())?,
            nn::batch(&actions, self.action_len)?,
            nn::batch(&old_log_prob, 1)?,
            nn::batch(&adv, 1)?,
            nn::batch(&ret, 1)?,
            nn::batch(&demo, self.action_len)?,
        ])
    }

    /// One gradient step on a minibatch: policy loss, value loss, entropy bonus (and the
    /// imitation term when `demo_weight` is set).
    fn gradient_step(&mut self, batch: [Tensor; 6]) -> Result<(f64, f64)> {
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

    /// GAE on the full rollout, then the epochs of minibatch steps.
    fn learn(&mut self, obs: &[Vec<f64>]) -> Result<Losses> {
        let c = self.config.clone();
        let last = self.value(&nn::batch(obs, self.env_config.obs_len())?)?;
        let last: Vec<f64> = nn::rows(&last)?.into_iter().map(|r| r[0]).collect();
        let r = &self.rollout;
        let (advantages, returns) = gae(
            &r.rewards,
            &r.values,
            &r.dones,
            &last,
            c.gamma,
            c.gae_lambda,
        );
        let targets = [advantages.concat(), returns.concat()];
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
                let (p, l) = self.gradient_step(self.minibatch(chunk, &targets)?)?;
                (pg, v, steps) = (pg + p, v + l, steps + 1.0);
            }
        }
        self.rollout = Rollout::default();
        let std: Vec<f32> = self.log_std.as_tensor().exp()?.flatten_all()?.to_vec1()?;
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
        self.rollout.obs.push(obs.to_vec());
        let actions = nn::rows(&action)?;
        self.rollout.actions.push(actions.clone());
        Ok(actions)
    }

    fn observe(&mut self, transitions: &[Transition<'_>]) -> Result<()> {
        self.rollout
            .rewards
            .push(transitions.iter().map(|t| t.reward).collect());
        self.rollout
            .dones
            .push(transitions.iter().map(|t| t.terminated).collect());
        self.rollout
            .demo_actions
            .push(transitions.iter().map(|t| t.demo_action.to_vec()).collect());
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
        let batch = nn::batch(obs, self.env_config.obs_len())?;
        Ok(self.mean(&batch)?.clamp(-1.0, 1.0)?.to_vec2::<f32>()?)
    }

    fn params(&self) -> &Params {
        &self.params
    }

    fn hidden(&self) -> &[usize] {
        &self.config.hidden
    }

    fn wants_demonstrations(&self) -> bool {
        self.config.demo_weight > 0.0
    }
}
