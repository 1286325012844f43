//! Soft Actor-Critic (Haarnoja et al. 2018, with the learned temperature of the 2019 paper),
//! on candle, laid out like CleanRL's `sac_continuous_action.py` so each line can be read
//! against the algorithm. The environment is the core's `Environment`: nothing here simulates.
//!
//! Determinism: every random number (initial weights, warm-up actions, replay sampling, policy
//! noise) comes from one ChaCha8 stream seeded by `SacConfig::seed`, and candle runs on one
//! thread, so the same seed gives bit-identical weights on the same machine.

use crate::kernels;
use crate::optim::{self, Adam};
use anyhow::{Context, Result, bail};
use bess_core::env::{EnvConfig, Environment, Step};
use bess_core::optimum::ValueFunctions;
use bess_core::policy::{
    ACTOR_HIDDEN_LAYERS, ACTOR_LOG_STD_LAYER, ACTOR_MEAN_LAYER, NetworkShape, POLICY_FORMAT,
    POLICY_FORMAT_VERSION, PolicyNet,
};
use candle_core::{Device, Tensor, Var};
use candle_nn::Optimizer;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Bounds of the actor's log standard deviation (CleanRL, SB3).
const LOG_STD_MIN: f64 = -5.0;
const LOG_STD_MAX: f64 = 2.0;
const LN_2PI: f64 = 1.837_877_066_409_345_5;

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
    if !(config.demo_weight.is_finite() && config.demo_weight >= 0.0) {
        bail!(
            "SAC setting demo_weight = {} must be a number >= 0",
            config.demo_weight
        );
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
    if config.hidden.len() != ACTOR_HIDDEN_LAYERS.len() || config.hidden.contains(&0) {
        bail!(
            "SAC setting hidden = {:?}: the policy format has exactly two hidden layers",
            config.hidden
        );
    }
    Ok(())
}

/// All trainable and target tensors by name: the file format (`<net>.<layer>.weight|bias`).
struct Params {
    vars: BTreeMap<String, Var>,
}

impl Params {
    /// A dense layer with PyTorch's default init, `U(-1/sqrt(in), 1/sqrt(in))`, from our RNG.
    fn linear(
        &mut self,
        name: &str,
        inputs: usize,
        outputs: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Dense> {
        let bound = 1.0 / (inputs as f32).sqrt();
        let mut draw =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-bound..bound)).collect() };
        let weight = Var::from_tensor(&Tensor::from_vec(
            draw(outputs * inputs),
            (outputs, inputs),
            &Device::Cpu,
        )?)?;
        let bias = Var::from_tensor(&Tensor::from_vec(draw(outputs), outputs, &Device::Cpu)?)?;
        let layer = Dense {
            weight: weight.as_tensor().clone(),
            bias: bias.as_tensor().reshape((1, outputs))?,
        };
        self.vars.insert(format!("{name}.weight"), weight);
        self.vars.insert(format!("{name}.bias"), bias);
        Ok(layer)
    }

    fn with_prefix(&self, prefix: &str) -> Vec<Var> {
        self.vars
            .iter()
            .filter(|(k, _)| k.starts_with(prefix))
            .map(|(_, v)| v.clone())
            .collect()
    }
}

/// A dense layer `x W^T + b` (PyTorch's layout), run by the fused `kernels::dense`.
struct Dense {
    weight: Tensor,
    /// `(1, outputs)`, a view of the stored bias.
    bias: Tensor,
}

impl Dense {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense(x, &self.weight, &self.bias)?)
    }

    fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense_relu(x, &self.weight, &self.bias)?)
    }

    /// The layer with its weights held fixed: gradients flow to `x` only.
    fn forward_frozen(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense(
            x,
            &self.weight.detach(),
            &self.bias.detach(),
        )?)
    }

    fn forward_relu_frozen(&self, x: &Tensor) -> Result<Tensor> {
        Ok(kernels::dense_relu(
            x,
            &self.weight.detach(),
            &self.bias.detach(),
        )?)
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
        let mut layers = Vec::new();
        let mut inputs = obs_len;
        for (name, &width) in ACTOR_HIDDEN_LAYERS.iter().zip(hidden) {
            layers.push(params.linear(name, inputs, width, rng)?);
            inputs = width;
        }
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
        let mut x = obs.clone();
        for layer in &self.hidden {
            x = layer.forward_relu(&x)?;
        }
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

/// Soft Q-network `Q(s, a)`.
struct SoftQ {
    layers: [Dense; 3],
}

impl SoftQ {
    fn new(
        params: &mut Params,
        prefix: &str,
        inputs: usize,
        hidden: &[usize],
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        Ok(Self {
            layers: [
                params.linear(&format!("{prefix}.fc1"), inputs, hidden[0], rng)?,
                params.linear(&format!("{prefix}.fc2"), hidden[0], hidden[1], rng)?,
                params.linear(&format!("{prefix}.fc3"), hidden[1], 1, rng)?,
            ],
        })
    }

    fn forward(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[obs, action], 1)?;
        let x = self.layers[0].forward_relu(&x)?;
        let x = self.layers[1].forward_relu(&x)?;
        self.layers[2].forward(&x)
    }

    /// `Q(s, a)` as a fixed function of `a`, for the actor's loss: the critics' weights are not
    /// the actor's to change, so their gradients need not be computed.
    fn forward_frozen(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[obs, action], 1)?;
        let x = self.layers[0].forward_relu_frozen(&x)?;
        let x = self.layers[1].forward_relu_frozen(&x)?;
        self.layers[2].forward_frozen(&x)
    }
}

/// Transitions as the agent saw them: the action is the agent's, before the safety layer.
struct ReplayBuffer {
    obs_len: usize,
    action_len: usize,
    capacity: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<f32>,
    /// The optimal action of the forecast day at `obs`'s state, for the imitation term
    /// (`SacConfig::demo_weight`); zeros when it is off.
    demo_actions: Vec<f32>,
    rewards: Vec<f32>,
    /// 1 where the next state is terminal (the day's end): no bootstrap past it.
    terminations: Vec<f32>,
    len: usize,
    cursor: usize,
}

impl ReplayBuffer {
    fn new(capacity: usize, obs_len: usize, action_len: usize) -> Self {
        Self {
            obs_len,
            action_len,
            capacity,
            obs: vec![0.0; capacity * obs_len],
            next_obs: vec![0.0; capacity * obs_len],
            actions: vec![0.0; capacity * action_len],
            demo_actions: vec![0.0; capacity * action_len],
            rewards: vec![0.0; capacity],
            terminations: vec![0.0; capacity],
            len: 0,
            cursor: 0,
        }
    }

    fn add(&mut self, obs: &[f64], action: &[f64], demo_action: &[f64], step: &Step) {
        let (reward, next_obs, terminated) = (step.reward, step.obs.as_slice(), step.terminated);
        let i = self.cursor;
        let (o, a) = (self.obs_len, self.action_len);
        for (dst, src) in self.obs[i * o..(i + 1) * o].iter_mut().zip(obs) {
            *dst = *src as f32;
        }
        for (dst, src) in self.next_obs[i * o..(i + 1) * o].iter_mut().zip(next_obs) {
            *dst = *src as f32;
        }
        for (dst, src) in self.actions[i * a..(i + 1) * a].iter_mut().zip(action) {
            *dst = *src as f32;
        }
        for (dst, src) in self.demo_actions[i * a..(i + 1) * a]
            .iter_mut()
            .zip(demo_action)
        {
            *dst = *src as f32;
        }
        self.rewards[i] = reward as f32;
        self.terminations[i] = f32::from(u8::from(terminated));
        self.cursor = (self.cursor + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// `(obs, actions, rewards, next_obs, terminations, demo_actions)` of `batch` transitions
    /// drawn uniformly.
    fn sample(&self, batch: usize, rng: &mut ChaCha8Rng) -> Result<[Tensor; 6]> {
        let (o, a) = (self.obs_len, self.action_len);
        let picks: Vec<usize> = (0..batch).map(|_| rng.random_range(0..self.len)).collect();
        let gather = |source: &[f32], width: usize| -> Vec<f32> {
            picks
                .iter()
                .flat_map(|&i| source[i * width..(i + 1) * width].iter().copied())
                .collect()
        };
        let dev = &Device::Cpu;
        Ok([
            Tensor::from_vec(gather(&self.obs, o), (batch, o), dev)?,
            Tensor::from_vec(gather(&self.actions, a), (batch, a), dev)?,
            Tensor::from_vec(gather(&self.rewards, 1), (batch, 1), dev)?,
            Tensor::from_vec(gather(&self.next_obs, o), (batch, o), dev)?,
            Tensor::from_vec(gather(&self.terminations, 1), (batch, 1), dev)?,
            Tensor::from_vec(gather(&self.demo_actions, a), (batch, a), dev)?,
        ])
    }
}

/// Floating-point operations of one `Sac::update`'s matrix products at this shape (the dense
/// layers; element-wise work is a few per cent more), counted as `2 m k n` per product:
/// - the target: actor and both target critics forward on the next observations;
/// - the critics' loss: both forward, then backward for their weights and for the inputs of
///   every layer but the first;
/// - the actor's loss: actor and both critics forward, the critics backward for their inputs
///   only (their weights are frozen; the first layer's input holds the action), the actor
///   backward for its weights and its inner layers' inputs.
///
/// 2 × 64 with 8 inputs at batch 256 is 38 MFLOP, the "about 39".
pub fn flop_per_update(obs_len: usize, hidden: &[usize], action_len: usize, batch: usize) -> f64 {
    let products = |widths: &[usize]| -> Vec<f64> {
        widths
            .windows(2)
            .map(|w| 2.0 * (batch * w[0] * w[1]) as f64)
            .collect()
    };
    let widths = |first: usize, last: usize| -> Vec<usize> {
        std::iter::once(first)
            .chain(hidden.iter().copied())
            .chain(std::iter::once(last))
            .collect()
    };
    // The actor's two heads (mean, log std) as one product of width 2 × action_len.
    let actor = products(&widths(obs_len, 2 * action_len));
    let critic = products(&widths(obs_len + action_len, 1));
    let forward = |layers: &[f64]| layers.iter().sum::<f64>();
    let inner = |layers: &[f64]| layers[1..].iter().sum::<f64>();
    let target = forward(&actor) + 2.0 * forward(&critic);
    let critic_loss = 2.0 * (2.0 * forward(&critic) + inner(&critic));
    let actor_loss = 2.0 * forward(&actor) + inner(&actor) + 2.0 * 2.0 * forward(&critic);
    target + critic_loss + actor_loss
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
    obs_len: usize,
    action_len: usize,
    params: Params,
    actor: Actor,
    qf1: SoftQ,
    qf2: SoftQ,
    qf1_target: SoftQ,
    qf2_target: SoftQ,
    log_alpha: Var,
    target_entropy: f64,
    q_optimizer: Adam,
    actor_optimizer: Adam,
    alpha_optimizer: Adam,
    /// `(target, critic)` variable pairs for the Polyak average.
    polyak_pairs: Vec<(Var, Var)>,
    buffer: ReplayBuffer,
    rng: ChaCha8Rng,
}

impl Sac {
    pub fn new(config: SacConfig, env_config: EnvConfig) -> Result<Self> {
        validate(&config)?;
        let obs_len = env_config.obs_len();
        let action_len = env_config.action_mode.action_len();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut params = Params {
            vars: BTreeMap::new(),
        };
        let h = &config.hidden;
        let actor = Actor::new(&mut params, obs_len, h, action_len, &mut rng)?;
        let qf1 = SoftQ::new(&mut params, "qf1", obs_len + action_len, h, &mut rng)?;
        let qf2 = SoftQ::new(&mut params, "qf2", obs_len + action_len, h, &mut rng)?;
        // Targets start as copies of the critics.
        let qf1_target = SoftQ::new(&mut params, "qf1_target", obs_len + action_len, h, &mut rng)?;
        let qf2_target = SoftQ::new(&mut params, "qf2_target", obs_len + action_len, h, &mut rng)?;
        let mut polyak_pairs = Vec::new();
        for net in ["qf1", "qf2"] {
            for (name, source) in params
                .vars
                .iter()
                .filter(|(k, _)| k.starts_with(&format!("{net}.")))
            {
                let target = &params.vars[&name.replacen(net, &format!("{net}_target"), 1)];
                target.set(source.as_tensor())?;
                polyak_pairs.push((target.clone(), source.clone()));
            }
        }
        let log_alpha = Var::from_tensor(&Tensor::new(&[config.alpha.ln() as f32], &Device::Cpu)?)?;
        params.vars.insert("log_alpha".into(), log_alpha.clone());
        let lr = config.learning_rate;
        let q_vars = [params.with_prefix("qf1."), params.with_prefix("qf2.")].concat();
        let q_optimizer = Adam::plain(q_vars, lr)?;
        let actor_optimizer = Adam::plain(params.with_prefix("actor."), lr)?;
        let alpha_optimizer = Adam::plain(vec![log_alpha.clone()], lr)?;
        let buffer = ReplayBuffer::new(config.buffer_size, obs_len, action_len);
        Ok(Self {
            target_entropy: -(action_len as f64),
            config,
            env_config,
            obs_len,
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
        let values: Vec<f32> = (0..rows * self.action_len)
            .map(|_| StandardNormal.sample(&mut self.rng))
            .collect();
        Ok(Tensor::from_vec(
            values,
            (rows, self.action_len),
            &Device::Cpu,
        )?)
    }

    fn obs_tensor(&self, obs: &[f64]) -> Result<Tensor> {
        Ok(Tensor::from_vec(
            obs.iter().map(|&x| x as f32).collect::<Vec<_>>(),
            (1, self.obs_len),
            &Device::Cpu,
        )?)
    }

    /// A stochastic action for exploration (after warm-up).
    pub fn explore(&mut self, obs: &[f64]) -> Result<Vec<f64>> {
        let eps = self.normal(1)?;
        let (action, _) = self.actor.sample(&self.obs_tensor(obs)?, &eps)?;
        Ok(action
            .flatten_all()?
            .to_vec1::<f32>()?
            .into_iter()
            .map(f64::from)
            .collect())
    }

    /// candle's deterministic action `tanh(mean)`, for checking the inference side against.
    pub fn deterministic_actions(&self, obs: &[Vec<f64>]) -> Result<Vec<Vec<f32>>> {
        let flat: Vec<f32> = obs.iter().flatten().map(|&x| x as f32).collect();
        let batch = Tensor::from_vec(flat, (obs.len(), self.obs_len), &Device::Cpu)?;
        Ok(self.actor.deterministic(&batch)?.to_vec2::<f32>()?)
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.q_optimizer.set_learning_rate(lr);
        self.actor_optimizer.set_learning_rate(lr);
        self.alpha_optimizer.set_learning_rate(lr);
    }

    /// One gradient step on critics, actor and temperature, then the Polyak update.
    fn update(&mut self) -> Result<UpdateStats> {
        let [obs, actions, rewards, next_obs, terminations, demo_actions] =
            self.buffer.sample(self.config.batch_size, &mut self.rng)?;
        let batch = self.config.batch_size;
        let alpha = self.log_alpha.as_tensor().exp()?.detach();

        // Soft Bellman target: r + gamma (1 - terminated) (min_i Q_targ_i(s', a') - alpha log pi(a'|s')).
        let eps = self.normal(batch)?;
        let (next_action, next_log_prob) = self.actor.sample(&next_obs, &eps)?;
        let min_q_next = self
            .qf1_target
            .forward(&next_obs, &next_action)?
            .minimum(&self.qf2_target.forward(&next_obs, &next_action)?)?;
        let soft_value = (min_q_next - alpha.broadcast_mul(&next_log_prob)?)?;
        let not_done = terminations.affine(-1.0, 1.0)?;
        let target = (rewards + (not_done * soft_value)?.affine(self.config.gamma, 0.0)?)?.detach();

        // Critic loss: mean squared TD error of both critics.
        let qf1_loss = (self.qf1.forward(&obs, &actions)? - &target)?
            .sqr()?
            .mean_all()?;
        let qf2_loss = (self.qf2.forward(&obs, &actions)? - &target)?
            .sqr()?
            .mean_all()?;
        self.q_optimizer.backward_step(&(&qf1_loss + &qf2_loss)?)?;

        // Actor loss: E[alpha log pi(a|s) - min_i Q_i(s, a)], a reparameterised.
        let eps = self.normal(batch)?;
        let (mean, log_std) = self.actor.forward(&obs)?;
        let (pi, log_prob) = Actor::squashed_sample(&mean, &log_std, &eps)?;
        let min_q_pi = self
            .qf1
            .forward_frozen(&obs, &pi)?
            .minimum(&self.qf2.forward_frozen(&obs, &pi)?)?;
        let mut actor_loss = (alpha.broadcast_mul(&log_prob)? - min_q_pi)?.mean_all()?;
        // Imitation of the forecast day's optimum (off by default): the deterministic action
        // tanh(mean) pulled toward the DP's action at the same state, as in TD3+BC's
        // behaviour-cloning term (Fujimoto & Gu, 2021) with an oracle for the behaviour.
        if self.config.demo_weight > 0.0 {
            let imitation = (mean.tanh()? - demo_actions)?.sqr()?.mean_all()?;
            actor_loss = (actor_loss + (imitation * self.config.demo_weight)?)?;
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

    /// Every tensor (actor, critics, targets, temperature) as safetensors, with `metadata`.
    pub fn to_safetensors(&self, metadata: BTreeMap<String, String>) -> Result<Vec<u8>> {
        let tensors: Vec<(String, Tensor)> = self
            .params
            .vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        let mut bytes: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, tensor) in &tensors {
            let values: Vec<f32> = tensor.flatten_all()?.to_vec1()?;
            bytes.push((
                name.clone(),
                tensor.dims().to_vec(),
                values.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ));
        }
        let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
            .iter()
            .map(|(name, shape, data)| {
                Ok((
                    name.clone(),
                    safetensors::tensor::TensorView::new(
                        safetensors::Dtype::F32,
                        shape.clone(),
                        data,
                    )?,
                ))
            })
            .collect::<Result<_, safetensors::SafeTensorError>>()?;
        let mut info: std::collections::HashMap<String, String> = metadata.into_iter().collect();
        info.insert("format".into(), POLICY_FORMAT.into());
        info.insert("format_version".into(), POLICY_FORMAT_VERSION.to_string());
        sorted_header(safetensors::tensor::serialize(views, Some(info))?)
    }

    /// Load every tensor back (bit-exact) from `to_safetensors` output.
    pub fn load_safetensors(&mut self, bytes: &[u8], file: &str) -> Result<()> {
        let tensors = safetensors::SafeTensors::deserialize(bytes)
            .with_context(|| format!("{file}: not a safetensors file"))?;
        for (name, var) in &self.params.vars {
            let view = tensors
                .tensor(name)
                .with_context(|| format!("{file}: tensor `{name}` is missing"))?;
            if view.shape() != var.dims() || view.dtype() != safetensors::Dtype::F32 {
                bail!(
                    "{file}: tensor `{name}` is {:?} {:?}, expected F32 {:?}",
                    view.dtype(),
                    view.shape(),
                    var.dims()
                );
            }
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            var.set(&Tensor::from_vec(values, view.shape(), &Device::Cpu)?)?;
        }
        Ok(())
    }

    pub fn network_shape(&self) -> NetworkShape {
        NetworkShape {
            obs_len: self.obs_len,
            hidden: self.config.hidden.clone(),
            action_len: self.action_len,
            activation: "relu".into(),
            squash: "tanh".into(),
        }
    }

    /// The inference-side network for the current weights (as the browser would load them).
    pub fn policy_net(&self) -> Result<PolicyNet> {
        let bytes = self.to_safetensors(BTreeMap::new())?;
        Ok(PolicyNet::from_safetensors(
            &bytes,
            &self.network_shape(),
            "in-memory policy",
        )?)
    }

    pub fn parameter_count(&self) -> usize {
        self.params.vars.values().map(|v| v.elem_count()).sum()
    }

    pub fn weights_equal(&self, other: &Sac) -> Result<bool> {
        for (name, var) in &self.params.vars {
            let a: Vec<f32> = var.as_tensor().flatten_all()?.to_vec1()?;
            let b: Vec<f32> = other.params.vars[name]
                .as_tensor()
                .flatten_all()?
                .to_vec1()?;
            if a.iter().zip(&b).any(|(x, y)| x.to_bits() != y.to_bits()) {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

/// What the training loop reports at each evaluation and at the end: one row of the
/// learning-curve file (`<stem>.curve.csv`), whose column names are CleanRL's metric names.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub step: u64,
    pub episodes: u64,
    /// Mean undiscounted return of the episodes since the last point.
    #[serde(rename = "charts/episodic_return")]
    pub episodic_return: f64,
    #[serde(rename = "losses/qf_loss")]
    pub qf_loss: f64,
    #[serde(rename = "losses/actor_loss")]
    pub actor_loss: f64,
    #[serde(rename = "losses/alpha")]
    pub alpha: f64,
    /// Deterministic policy on the validation days: mean true cost, mean gap (%), share meeting the end target.
    #[serde(rename = "eval/cost")]
    pub eval_cost: f64,
    #[serde(rename = "eval/gap_pct")]
    pub eval_gap_pct: f64,
    #[serde(rename = "eval/end_target_share")]
    pub eval_end_target_share: f64,
    #[serde(rename = "charts/SPS")]
    pub steps_per_second: f64,
}

/// A callback the loop calls every `eval_every` steps with the current agent.
pub type Evaluator<'a> = dyn FnMut(&Sac) -> Result<(f64, f64, f64)> + 'a;

/// The environment's generator is seeded with `seed + ENV_SEED_OFFSET`, the agent's with
/// `seed`: two streams, so the days drawn are not the agent's exploration noise re-read. The
/// offset keeps the days clear of the validation (900,000 on) and held-out (1,000,000 on) seeds.
pub const ENV_SEED_OFFSET: u64 = 1 << 32;

/// Train on the days `env` draws at each reset. `on_progress(step)` drives a progress bar.
pub fn train(
    config: SacConfig,
    mut env: Environment,
    eval_every: u64,
    evaluate: &mut Evaluator<'_>,
    on_progress: &mut dyn FnMut(u64, &CurvePoint),
) -> Result<(Sac, Vec<CurvePoint>)> {
    let mut agent = Sac::new(config.clone(), env.config().clone())?;
    let start = std::time::Instant::now();
    let mut curve = Vec::new();
    let (mut returns, mut episode_return, mut episodes) = (Vec::new(), 0.0, 0u64);
    let (mut qf_losses, mut actor_losses, mut alpha) = (Vec::new(), Vec::new(), config.alpha);
    let (first, _) = env.reset(Some(config.seed + ENV_SEED_OFFSET));
    let mut obs = first.as_slice().to_vec();
    let mut demo = Demonstrator::new(&config, &env)?;
    for global_step in 0..config.total_timesteps {
        // Uniform random actions until learning starts, then the stochastic policy.
        let action: Vec<f64> = if global_step < config.learning_starts {
            (0..agent.action_len)
                .map(|_| agent.rng.random_range(-1.0..=1.0))
                .collect()
        } else {
            agent.explore(&obs)?
        };
        let demo_action = demo.action(&env);
        let step = env.step(&action)?;
        // Store the agent's own action, before the safety layer changed anything.
        agent.buffer.add(&obs, &action, &demo_action, &step);
        episode_return += step.reward;
        obs = if step.terminated || step.truncated {
            returns.push(episode_return);
            episode_return = 0.0;
            episodes += 1;
            let obs = env.reset(None).0.as_slice().to_vec();
            demo.begin_day(&env)?;
            obs
        } else {
            step.obs.as_slice().to_vec()
        };
        if global_step >= config.learning_starts {
            if config.linear_lr_decay {
                let remaining = 1.0 - global_step as f64 / config.total_timesteps as f64;
                agent.set_learning_rate(config.learning_rate * remaining);
            }
            let stats = agent.update()?;
            qf_losses.push(f64::from(stats.qf1_loss + stats.qf2_loss) / 2.0);
            actor_losses.push(f64::from(stats.actor_loss));
            alpha = f64::from(stats.alpha);
        }
        let done = global_step + 1 == config.total_timesteps;
        if (global_step + 1) % eval_every == 0 || done {
            let (eval_cost, eval_gap_pct, eval_end_target_share) = evaluate(&agent)?;
            let mean = |v: &[f64]| {
                if v.is_empty() {
                    f64::NAN
                } else {
                    v.iter().sum::<f64>() / v.len() as f64
                }
            };
            let point = CurvePoint {
                step: global_step + 1,
                episodes,
                episodic_return: mean(&returns),
                qf_loss: mean(&qf_losses),
                actor_loss: mean(&actor_losses),
                alpha,
                eval_cost,
                eval_gap_pct,
                eval_end_target_share,
                steps_per_second: (global_step + 1) as f64 / start.elapsed().as_secs_f64(),
            };
            on_progress(global_step + 1, &point);
            curve.push(point);
            returns.clear();
            qf_losses.clear();
            actor_losses.clear();
        } else if global_step % 100 == 0 {
            on_progress(
                global_step + 1,
                curve.last().unwrap_or(&CurvePoint::default()),
            );
        }
    }
    Ok((agent, curve))
}

/// The imitation target of `SacConfig::demo_weight`: the optimal action of the forecast day
/// (the day the agent's observation describes) from the state the environment is in — the
/// DP's value functions read as a feedback law, which is what MPC executes. Nothing when the
/// weight is 0.
struct Demonstrator {
    enabled: bool,
    values: Option<ValueFunctions>,
    action_len: usize,
}

impl Demonstrator {
    fn new(config: &SacConfig, env: &Environment) -> Result<Self> {
        let enabled = config.demo_weight > 0.0;
        if enabled && env.config().battery_action(0.0).is_none() {
            bail!("SAC setting demo_weight needs the battery action mode");
        }
        let mut demo = Self {
            enabled,
            values: None,
            action_len: env.action_len(),
        };
        demo.begin_day(env)?;
        Ok(demo)
    }

    /// Solve the day `env` has just drawn.
    fn begin_day(&mut self, env: &Environment) -> Result<()> {
        if self.enabled {
            let system = &env.config().system;
            self.values = Some(
                ValueFunctions::new(system, &env.scenario().nominal)
                    .context("the imitation target's optimum")?,
            );
        }
        Ok(())
    }

    fn action(&self, env: &Environment) -> Vec<f64> {
        let Some(values) = &self.values else {
            return vec![0.0; self.action_len];
        };
        let config = env.config();
        let energy = env.soc() * config.system.capacity_kwh;
        let step = values.best_step(env.t(), energy);
        vec![config.battery_action(step.battery_kw).unwrap_or(0.0)]
    }
}

/// The safetensors crate writes the header's metadata from a `HashMap`, so two identical
/// trainings gave files whose header keys came in different orders. Rewrite the header with
/// its keys sorted (serde_json's maps are ordered by key), space-padded to a multiple of 8 bytes
/// as the crate pads it; tensor offsets count from the end of the header, so the data is
/// untouched. The same weights are then the same bytes, which `sha256sum` can check.
fn sorted_header(file: Vec<u8>) -> Result<Vec<u8>> {
    let len_bytes: [u8; 8] = file
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .context("safetensors output shorter than its header length")?;
    let len = usize::try_from(u64::from_le_bytes(len_bytes))?;
    let header = file
        .get(8..8 + len)
        .context("safetensors output shorter than its header")?;
    let header: serde_json::Value = serde_json::from_slice(header)?;
    let mut text = serde_json::to_vec(&header)?;
    text.resize(text.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + text.len() + file.len() - 8 - len);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&file[8 + len..]);
    Ok(out)
}
