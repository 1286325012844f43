//! TD3 (Fujimoto, van Hoof & Meger 2018, "Addressing Function Approximation Error in
//! Actor-Critic Methods") and DDPG (Lillicrap et al. 2016) as its special case, as
//! Stable-Baselines3 has them: DDPG is TD3 with one critic, the actor updated every step and
//! no target policy smoothing. Laid out like CleanRL's `td3_continuous_action.py`.
//!
//! Determinism: one ChaCha8 stream seeded by `Td3Config::seed` draws the initial weights, the
//! warm-up actions, the exploration and smoothing noise and the replay samples.

use crate::agent::{Agent, Losses};
use crate::nn::{self, Dense, Params, QNetwork, ReplayBuffer, Transition};
use crate::optim::{self, Adam};
use crate::td3_hand::Td3HandUpdate;
use anyhow::{Context, Result, bail};
use bess_core::env::EnvConfig;
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, ACTOR_MEAN_LAYER, Algorithm};
use candle_core::{Tensor, Var};
use candle_nn::Optimizer;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// TD3's and DDPG's settings: the paper's Table III where it applies (2 × 64, learning rate
/// 5e-4, buffer 10,000, learning starts 500), TD3's paper and SB3 otherwise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Td3Config {
    pub total_timesteps: u64,
    pub learning_rate: f64,
    pub buffer_size: usize,
    pub learning_starts: u64,
    pub batch_size: usize,
    pub gamma: f64,
    /// Polyak factor of the target networks.
    pub tau: f64,
    /// Two critics and the minimum of their targets (TD3), or one (DDPG).
    pub twin_critics: bool,
    /// The actor and the targets are updated every this many critic updates (TD3: 2).
    pub policy_delay: u64,
    /// Standard deviation of the Gaussian exploration noise on the action.
    pub exploration_noise: f64,
    /// Target policy smoothing: noise N(0, this) on the target action (TD3: 0.2; DDPG: none).
    pub target_policy_noise: f64,
    /// ... clipped to ± this.
    pub target_noise_clip: f64,
    pub hidden: Vec<usize>,
    pub seed: u64,
    /// Run the update written out by hand on plain buffers (`td3_hand.rs`) instead of through
    /// candle's autograd: the same update, faster, its weights equal to the autograd update's
    /// to rounding, not to the bit.
    #[serde(default, skip_serializing_if = "bess_core::policy::is_false")]
    pub hand_written_update: bool,
}

impl Td3Config {
    pub fn td3() -> Self {
        Self {
            total_timesteps: 40_000,
            learning_rate: 5e-4,
            buffer_size: 10_000,
            learning_starts: 500,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            twin_critics: true,
            policy_delay: 2,
            exploration_noise: 0.1,
            target_policy_noise: 0.2,
            target_noise_clip: 0.5,
            hidden: vec![64, 64],
            seed: 1,
            hand_written_update: false,
        }
    }

    /// SB3's `DDPG`: `TD3` with `policy_delay = 1`, `n_critics = 1`, `target_noise_clip = 0`.
    pub fn ddpg() -> Self {
        Self {
            twin_critics: false,
            policy_delay: 1,
            target_policy_noise: 0.0,
            target_noise_clip: 0.0,
            ..Self::td3()
        }
    }

    pub fn algorithm(&self) -> Algorithm {
        if self.twin_critics {
            Algorithm::Td3
        } else {
            Algorithm::Ddpg
        }
    }

    fn validate(&self) -> Result<()> {
        let label = self.algorithm().label();
        for (field, value) in [
            ("learning_rate", self.learning_rate),
            ("tau", self.tau),
            ("exploration_noise", self.exploration_noise + 1.0),
            ("target_policy_noise", self.target_policy_noise + 1.0),
            ("target_noise_clip", self.target_noise_clip + 1.0),
        ] {
            if !(value.is_finite() && value > 0.0) {
                bail!("{label} setting {field} must be a positive number (or 0 for the noises)");
            }
        }
        if !(0.0..=1.0).contains(&self.gamma) || self.tau > 1.0 || self.policy_delay == 0 {
            bail!("{label} settings: gamma and tau must lie in [0, 1], policy_delay >= 1");
        }
        if self.batch_size == 0 || self.buffer_size < self.batch_size {
            bail!("{label} settings: batch_size must be in 1..=buffer_size");
        }
        if self.hidden.len() != ACTOR_HIDDEN_LAYERS.len() || self.hidden.contains(&0) {
            bail!("{label} setting hidden: the policy format has exactly two hidden layers");
        }
        Ok(())
    }
}

/// Floating-point operations per environment step (one update each; `nn::MlpFlop`): the
/// target (target actor and target critics forward), every critic's loss, and every
/// `policy_delay`-th step the actor's loss through the first critic held fixed.
pub fn flop_per_env_step(config: &Td3Config, obs_len: usize, action_len: usize) -> f64 {
    let (h, batch) = (&config.hidden, config.batch_size);
    let actor = nn::MlpFlop::new(&nn::widths(obs_len, h, action_len), batch);
    let critic = nn::MlpFlop::new(&nn::widths(obs_len + action_len, h, 1), batch);
    let critics = if config.twin_critics { 2.0 } else { 1.0 };
    let target = actor.forward + critics * critic.forward;
    let actor_loss = actor.train() + critic.through();
    target + critics * critic.train() + actor_loss / config.policy_delay as f64
}

/// Target policy smoothing (TD3 §5.3): `clip(mu_targ(s') + clip(sigma eps, -c, c), -1, 1)`
/// for standard normal `eps`; with DDPG's sigma = c = 0, `mu_targ(s')` itself.
pub fn smoothed_target_action(mu: &Tensor, eps: &Tensor, config: &Td3Config) -> Result<Tensor> {
    let c = config.target_noise_clip;
    let noise = (eps * config.target_policy_noise)?.clamp(-c, c)?;
    Ok((mu + noise)?.clamp(-1.0, 1.0)?)
}

/// The deterministic actor `mu(s) = tanh(fc_mu(relu(fc2(relu(fc1(s))))))`.
struct Actor {
    hidden: Vec<Dense>,
    mu: Dense,
}

impl Actor {
    fn new(
        params: &mut Params,
        prefix: &str,
        obs_len: usize,
        config: &Td3Config,
        action_len: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let hidden = if prefix == "actor" {
            params.actor_hidden(obs_len, &config.hidden, rng)?
        } else {
            let h = &config.hidden;
            vec![
                params.linear(&format!("{prefix}.fc1"), obs_len, h[0], rng)?,
                params.linear(&format!("{prefix}.fc2"), h[0], h[1], rng)?,
            ]
        };
        let mean_layer = ACTOR_MEAN_LAYER.replacen("actor", prefix, 1);
        let mu = params.linear(&mean_layer, config.hidden[1], action_len, rng)?;
        Ok(Self { hidden, mu })
    }

    fn forward(&self, obs: &Tensor) -> Result<Tensor> {
        Ok(self
            .mu
            .forward(&nn::forward_hidden(&self.hidden, obs)?)?
            .tanh()?)
    }
}

/// The agent: actor, critics, their targets, optimisers, buffer and its random stream.
pub struct Td3 {
    pub config: Td3Config,
    env_config: EnvConfig,
    action_len: usize,
    params: Params,
    actor: Actor,
    actor_target: Actor,
    /// One critic for DDPG, two for TD3, and their targets.
    critics: Vec<QNetwork>,
    critic_targets: Vec<QNetwork>,
    q_optimizer: Adam,
    actor_optimizer: Adam,
    critic_pairs: Vec<(Var, Var)>,
    actor_pairs: Vec<(Var, Var)>,
    buffer: ReplayBuffer,
    /// `Td3Config::hand_written_update`: the networks live here, `params` is written from
    /// them whenever someone reads it.
    hand: Option<Td3HandUpdate>,
    rng: ChaCha8Rng,
    updates: u64,
}

impl Td3 {
    pub fn new(config: Td3Config, env_config: EnvConfig) -> Result<Self> {
        config.validate()?;
        let obs_len = env_config.obs_len();
        let action_len = env_config.action_mode.action_len();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut params = Params::default();
        let q_in = obs_len + action_len;
        let actor = Actor::new(&mut params, "actor", obs_len, &config, action_len, &mut rng)?;
        let names: &[&str] = if config.twin_critics {
            &["qf1", "qf2"]
        } else {
            &["qf1"]
        };
        let mut critics = Vec::new();
        for name in names {
            critics.push(QNetwork::new(
                &mut params,
                name,
                q_in,
                &config.hidden,
                &mut rng,
            )?);
        }
        // Targets start as copies (`target_pairs` sets them).
        let actor_target = Actor::new(
            &mut params,
            "actor_target",
            obs_len,
            &config,
            action_len,
            &mut rng,
        )?;
        let mut critic_targets = Vec::new();
        for name in names {
            let target = format!("{name}_target");
            critic_targets.push(QNetwork::new(
                &mut params,
                &target,
                q_in,
                &config.hidden,
                &mut rng,
            )?);
        }
        let critic_pairs = params.target_pairs(names)?;
        let actor_pairs = params.target_pairs(&["actor"])?;
        let q_vars = names
            .iter()
            .flat_map(|n| params.with_prefix(&format!("{n}.")))
            .collect();
        let q_optimizer = Adam::plain(q_vars, config.learning_rate)?;
        let actor_optimizer = Adam::plain(params.with_prefix("actor."), config.learning_rate)?;
        let hand = config
            .hand_written_update
            .then(|| Td3HandUpdate::new(&params, &config, obs_len, action_len))
            .transpose()?;
        Ok(Self {
            hand,
            buffer: ReplayBuffer::new(config.buffer_size, obs_len, action_len, 0),
            config,
            env_config,
            action_len,
            params,
            actor,
            actor_target,
            critics,
            critic_targets,
            q_optimizer,
            actor_optimizer,
            critic_pairs,
            actor_pairs,
            rng,
            updates: 0,
        })
    }

    /// One critic step and, every `policy_delay`-th, an actor step and the Polyak updates.
    fn gradient_step(&mut self) -> Result<Losses> {
        if self.hand.is_some() {
            return self.hand_gradient_step();
        }
        let c = &self.config;
        let batch = self.buffer.sample(c.batch_size, &mut self.rng)?;
        let eps = nn::standard_normal(&mut self.rng, c.batch_size, self.action_len)?;
        let q_loss = self.critic_loss(&batch, &eps)?;
        self.q_optimizer.backward_step(&q_loss)?;
        self.updates += 1;

        // Delayed policy update: maximise Q_1(s, mu(s)), then move every target.
        let mut actor_loss = None;
        if self.updates.is_multiple_of(self.config.policy_delay) {
            let loss = self.actor_loss(&batch.obs)?;
            self.actor_optimizer.backward_step(&loss)?;
            for (target, source) in self.critic_pairs.iter().chain(&self.actor_pairs) {
                optim::polyak_update(target, source, self.config.tau)?;
            }
            actor_loss = Some(f64::from(loss.to_scalar::<f32>()?));
        }
        let critics = self.critics.len() as f64;
        Ok(Losses {
            critic: f64::from(q_loss.to_scalar::<f32>()?) / critics,
            actor: actor_loss,
            alpha: None,
        })
    }

    /// The critic loss, the sum of each critic's mean squared TD error against the target
    /// `r + gamma (1 - d) min_i Q_targ_i(s', clip(mu_targ(s') + clip(sigma eps, -c, c)))`.
    fn critic_loss(&self, batch: &nn::Batch, eps: &Tensor) -> Result<Tensor> {
        let c = &self.config;
        let next_obs = &batch.next_obs;
        let next_actions = smoothed_target_action(&self.actor_target.forward(next_obs)?, eps, c)?;
        let mut next_q = self.critic_targets[0].forward(next_obs, &next_actions)?;
        for target in &self.critic_targets[1..] {
            next_q = next_q.minimum(&target.forward(next_obs, &next_actions)?)?;
        }
        let not_done = batch.terminations.affine(-1.0, 1.0)?;
        let target = (&batch.rewards + (not_done * next_q)?.affine(c.gamma, 0.0)?)?.detach();
        let mut q_loss = Tensor::zeros((), candle_core::DType::F32, next_obs.device())?;
        for critic in &self.critics {
            let td = (critic.forward(&batch.obs, &batch.actions)? - &target)?
                .sqr()?
                .mean_all()?;
            q_loss = (q_loss + td)?;
        }
        Ok(q_loss)
    }

    /// The actor's loss `-E[Q_1(s, mu(s))]`, the critic held fixed.
    fn actor_loss(&self, obs: &Tensor) -> Result<Tensor> {
        let q = self.critics[0].forward_frozen(obs, &self.actor.forward(obs)?)?;
        Ok((q.mean_all()? * -1.0)?)
    }

    /// `gradient_step` by the hand-written update: the same rows and noise, drawn in the
    /// same order.
    fn hand_gradient_step(&mut self) -> Result<Losses> {
        let c = &self.config;
        let rows = self.buffer.uniform_rows(c.batch_size, &mut self.rng);
        let batch = self.buffer.gather_values(&rows);
        let eps = nn::standard_normal_values(&mut self.rng, c.batch_size * self.action_len);
        self.updates += 1;
        let actor_turn = self.updates.is_multiple_of(c.policy_delay);
        let hand = self.hand.as_mut().context("no hand-written update")?;
        Ok(hand.gradient_step(&batch, &eps, actor_turn))
    }

    /// With the hand-written update, its weights into `params`' tensors (what candle's actor,
    /// saving and checking read).
    fn write_hand_params(&self) -> Result<()> {
        match &self.hand {
            Some(hand) => hand.write_params(&self.params),
            None => Ok(()),
        }
    }

    /// The number of actor updates so far (TD3's delay: one per `policy_delay` critic updates).
    pub fn critic_updates(&self) -> u64 {
        self.updates
    }
}

impl Agent for Td3 {
    fn algorithm(&self) -> Algorithm {
        self.config.algorithm()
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

    /// Uniform random actions until learning starts, then `clip(mu(s) + N(0, sigma))`.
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
            let sigma = self.config.exploration_noise as f32;
            let action = hand.act(flat, Some((&eps, sigma)));
            return Ok(nn::rows_of(&action, self.action_len));
        }
        let eps = nn::standard_normal(&mut self.rng, obs.len(), self.action_len)?;
        let mu = self
            .actor
            .forward(&nn::batch(obs, self.env_config.obs_len())?)?;
        let noisy = (mu + (eps * self.config.exploration_noise)?)?.clamp(-1.0, 1.0)?;
        nn::rows(&noisy)
    }

    fn observe(&mut self, transitions: &[Transition<'_>]) -> Result<()> {
        for t in transitions {
            self.buffer.add(t);
        }
        Ok(())
    }

    fn update(&mut self, step: u64, _obs: &[Vec<f64>]) -> Result<Option<Losses>> {
        if step < self.config.learning_starts {
            return Ok(None);
        }
        self.gradient_step().map(Some)
    }

    /// candle's deterministic action `mu(s)`, for checking the inference side against.
    fn deterministic_actions(&self, obs: &[Vec<f64>]) -> Result<Vec<Vec<f32>>> {
        self.write_hand_params()?;
        let batch = nn::batch(obs, self.env_config.obs_len())?;
        Ok(self.actor.forward(&batch)?.to_vec2::<f32>()?)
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dense::testing::{
        assert_acts_alike, assert_gradients_agree, assert_weights_close, close, fill,
    };

    /// TD3 (`twin`) or DDPG at 8 inputs, 2 × 64, whose buffer holds 400 random transitions,
    /// the critics and the actor moved off their targets so the two differ. TD3's smoothing
    /// noise is 1 instead of 0.2, so that its clip at 0.5 bites on three rows in five.
    fn filled(twin: bool, hand_written_update: bool) -> Td3 {
        let config = if twin {
            Td3Config {
                target_policy_noise: 1.0,
                ..Td3Config::td3()
            }
        } else {
            Td3Config::ddpg()
        };
        let config = Td3Config {
            hand_written_update,
            ..config
        };
        let mut td3 = Td3::new(config, EnvConfig::default()).unwrap();
        fill(&mut td3.buffer, td3.env_config.obs_len(), 0);
        for var in td3
            .params
            .with_prefix("qf1.")
            .iter()
            .chain(&td3.params.with_prefix("actor."))
        {
            var.set(&(var.as_tensor() * 1.1).unwrap()).unwrap();
        }
        if let Some(hand) = &mut td3.hand {
            hand.read_params(&td3.params).unwrap();
        }
        td3
    }

    #[test]
    fn hand_written_gradients_equal_candles_autograd() {
        for twin in [true, false] {
            let mut td3 = filled(twin, true);
            let rows = td3.buffer.uniform_rows(256, &mut td3.rng);
            let batch = td3.buffer.gather(&rows).unwrap();
            let batch_values = td3.buffer.gather_values(&rows);
            let eps_values = nn::standard_normal_values(&mut td3.rng, 256);
            let eps = Tensor::from_slice(&eps_values, (256, 1), &candle_core::Device::Cpu).unwrap();
            let hand = td3.hand.as_ref().unwrap();
            let slots = hand.slots();

            let q_loss = td3.critic_loss(&batch, &eps).unwrap();
            let grads = q_loss.backward().unwrap();
            let target = hand.target(&batch_values, &eps_values);
            let critics = hand.critic_gradients(&batch_values, &target);
            let sum: f32 = critics.iter().map(|(loss, _)| loss).sum();
            let candle = q_loss.to_scalar::<f32>().unwrap();
            assert!(close(sum, candle, 1e-5), "critic loss {sum} vs {candle}");
            for (k, (_, grad)) in critics.iter().enumerate() {
                assert_gradients_agree(&slots[2 + k], grad, &td3.params, &grads);
            }

            let actor_loss = td3.actor_loss(&batch.obs).unwrap();
            let grads = actor_loss.backward().unwrap();
            let (loss, grad) = hand.actor_gradient(&batch_values.obs);
            let candle = actor_loss.to_scalar::<f32>().unwrap();
            assert!(close(loss, candle, 1e-5), "actor loss {loss} vs {candle}");
            assert_gradients_agree(&slots[0], &grad, &td3.params, &grads);
        }
    }

    #[test]
    fn hand_written_steps_follow_the_autograd_steps() {
        // Ten whole updates (five of the actor's for TD3) from the same state, rows and noise:
        // the losses agree to rounding, the weights stay within Adam's rounding of each other
        // (as in `sac.rs`'s test), and both act alike.
        for twin in [true, false] {
            let (mut hand, mut autograd) = (filled(twin, true), filled(twin, false));
            for _ in 0..10 {
                let (a, b) = (
                    hand.gradient_step().unwrap(),
                    autograd.gradient_step().unwrap(),
                );
                assert!(
                    close(a.critic as f32, b.critic as f32, 1e-4),
                    "{a:?} vs {b:?}"
                );
                assert_eq!(a.actor.is_some(), b.actor.is_some());
                if let (Some(x), Some(y)) = (a.actor, b.actor) {
                    assert!(close(x as f32, y as f32, 1e-4), "{a:?} vs {b:?}");
                }
            }
            let lr = hand.config.learning_rate;
            assert_weights_close(hand.params(), autograd.params(), lr);
            let update = hand.hand.as_ref().unwrap();
            assert_acts_alike(&hand, |obs| update.act(obs, None));
        }
    }
}
