//! SAC's update written out by hand: forward, backward, Adam and the Polyak average on plain
//! f32 buffers (`dense.rs`'s networks).
//!
//! Why: at 2 × 64 and batch 256 candle's per-op cost and autograd's zeroed gradient tensors
//! are a quarter of a step or more (BENCHMARKS.md), and issue 14's speed goal needs most of it
//! gone. The update is `Sac::gradient_step`'s, term for term (CleanRL's
//! `sac_continuous_action.py`): the same batch rows and noise draws in the same order, the
//! same losses. Only the order of the float operations differs (a bias gradient is a loop, not
//! a product with ones; a derivative is written, not taken), so the weights agree with the
//! autograd update's to rounding, not to the bit: the tests check the gradients against
//! candle's autograd. It is `SacConfig::hand_written_update`, off by default: the shipped
//! policies were trained by the autograd update and retrain bit-identically with it.
//!
//! The imitation terms (`demo_weight`, `regret_weight`, `demo_nearest_optimal`) are here too, so
//! the shipped calendar recipe and its variants can run on it; `regret_replay` is not (`sac.rs`
//! refuses it with this update by name).

use crate::dense::{Net, Slots, concat, squared_error_gradient};
use crate::nn::{self, BatchValues, Params};
use crate::optim::{self, SliceAdam};
use crate::sac::{LN_2PI, LOG_STD_MAX, LOG_STD_MIN, SacConfig, UpdateStats};
use anyhow::{Context, Result, bail};
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, ACTOR_LOG_STD_LAYER, ACTOR_MEAN_LAYER};
use candle_core::{Device, Tensor};

/// Floating-point operations of one hand-written update's matrix products: `sac::flop_per_update`
/// less the critics' input gradients at the observation's columns in the actor's loss, which
/// autograd computes and nobody reads (`Net::backward`'s `first_input` is the action's columns
/// only): 1.4 % of the products at 8 inputs and 2 × 64, 7 % at 70.
pub fn flop_per_update(obs_len: usize, hidden: &[usize], action_len: usize, batch: usize) -> f64 {
    let skipped = 2.0 * (2 * batch * hidden[0] * obs_len) as f64;
    crate::sac::flop_per_update(obs_len, hidden, action_len, batch) - skipped
}

/// The tanh-squashed Gaussian's reparameterised sample (`sac::Actor::squashed_sample`) from
/// the actor's head (`[mean | raw log std]` a row), with what its backward reads.
struct Sample {
    action: Vec<f32>,
    /// One per row, summed over the action's components.
    log_prob: Vec<f32>,
    std: Vec<f32>,
    /// `tanh` of the raw log std, before it is scaled into [LOG_STD_MIN, LOG_STD_MAX].
    tanh_raw: Vec<f32>,
}

const LOG_STD_SCALE: f32 = (0.5 * (LOG_STD_MAX - LOG_STD_MIN)) as f32;
const LOG_STD_SHIFT: f32 = (LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN)) as f32;
/// `1 + 1e-6`, the squash correction's guard against `log 0`, as candle's affine rounds it.
const SQUASH_GUARD: f32 = (1.0 + 1e-6) as f32;

fn squashed_sample(head: &[f32], eps: &[f32], action_len: usize) -> Sample {
    let rows = eps.len() / action_len;
    let n = rows * action_len;
    let (mut action, mut std, mut tanh_raw) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    let mut log_prob = vec![0.0; rows];
    for r in 0..rows {
        let row = &head[r * 2 * action_len..(r + 1) * 2 * action_len];
        for j in 0..action_len {
            let k = r * action_len + j;
            tanh_raw[k] = row[action_len + j].tanh();
            let log_std = tanh_raw[k] * LOG_STD_SCALE + LOG_STD_SHIFT;
            std[k] = log_std.exp();
            action[k] = (row[j] + std[k] * eps[k]).tanh();
            let gaussian = (eps[k] * eps[k] * -0.5 - log_std) + (-0.5 * LN_2PI) as f32;
            let squash = (SQUASH_GUARD - action[k] * action[k]).ln();
            log_prob[r] += gaussian - squash;
        }
    }
    Sample {
        action,
        log_prob,
        std,
        tanh_raw,
    }
}

/// The loss's gradient at the actor's head from its gradients at the sample's action and at
/// its log-probability (the same `d_log_prob` for every row).
fn sample_backward(sample: &Sample, eps: &[f32], d_action: &[f32], d_log_prob: f32) -> Vec<f32> {
    let action_len = sample.action.len() / sample.log_prob.len();
    let mut d_head = vec![0.0; 2 * sample.action.len()];
    for (k, &a) in sample.action.iter().enumerate() {
        let (r, j) = (k / action_len, k % action_len);
        // log_prob has -log(1 - a² + 1e-6): its derivative in a is 2a / (1 - a² + 1e-6).
        let d_a = d_action[k] + d_log_prob * 2.0 * a / (SQUASH_GUARD - a * a);
        let d_x = d_a * (1.0 - a * a);
        // x = mean + exp(log_std) eps; log_prob also has -log_std.
        let d_log_std = d_x * eps[k] * sample.std[k] - d_log_prob;
        let t = sample.tanh_raw[k];
        d_head[r * 2 * action_len + j] = d_x;
        d_head[r * 2 * action_len + action_len + j] = d_log_std * LOG_STD_SCALE * (1.0 - t * t);
    }
    d_head
}

/// The twin critics' `min` with candle's gradient rule: a tie splits the gradient in half.
fn minimum_with_masks(q1: &[f32], q2: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let min: Vec<f32> = q1.iter().zip(q2).map(|(a, b)| a.min(*b)).collect();
    let share = |mine: &[f32], other: &[f32]| -> Vec<f32> {
        (0..min.len())
            .map(|i| {
                let own = f32::from(u8::from(mine[i] == min[i]));
                own / (f32::from(u8::from(other[i] == min[i])) + 1.0)
            })
            .collect()
    };
    (share(q1, q2), share(q2, q1), min)
}

/// `nn::interpolate_regret` at one action: the hat functions' weighted sum of the regret table
/// and its slope in the action.
fn interpolate_regret(action: f32, table: &[f32]) -> (f32, f32) {
    let spacing = 2.0 / (nn::REGRET_ACTIONS - 1) as f64;
    let fall = (-1.0 / spacing) as f32;
    let (mut value, mut slope) = (0.0, 0.0);
    for (k, &regret) in table.iter().enumerate() {
        let offset = action - nn::regret_action(k) as f32;
        let hat = offset.abs() * fall + 1.0;
        if hat > 0.0 {
            value += hat * regret;
            slope += fall * offset.signum() * regret;
        }
    }
    (value, slope)
}

/// The actor's slots: its hidden layers, then one head whose outputs are the mean's, then the
/// log std's (so its weight's rows and its bias are split in two).
fn actor_slots(net: &Net, action_len: usize) -> Slots {
    let mut slots = net.slots(&ACTOR_HIDDEN_LAYERS.map(String::from));
    let (w, b) = net.ranges(ACTOR_HIDDEN_LAYERS.len());
    let half = w.len() / 2;
    for (k, layer) in [ACTOR_MEAN_LAYER, ACTOR_LOG_STD_LAYER].iter().enumerate() {
        let w = w.start + k * half..w.start + (k + 1) * half;
        let b = b.start + k * action_len..b.start + (k + 1) * action_len;
        slots.push((format!("{layer}.weight"), w));
        slots.push((format!("{layer}.bias"), b));
    }
    slots
}

/// SAC's networks, temperature and optimiser states as plain buffers, and the update on them.
pub struct HandUpdate {
    obs_len: usize,
    action_len: usize,
    actor: Net,
    critics: [Net; 2],
    targets: [Net; 2],
    log_alpha: f32,
    actor_adam: SliceAdam,
    /// One per critic: stepped together, as `Sac`'s one optimiser over both.
    critic_adams: [SliceAdam; 2],
    alpha_adam: SliceAdam,
    gamma: f32,
    tau: f64,
    autotune: bool,
    target_entropy: f32,
    demo_weight: f32,
    regret_weight: f32,
    /// `SacConfig::demo_nearest_optimal`: 0 imitates the DP's own action.
    demo_nearest_optimal: f32,
}

impl HandUpdate {
    /// The networks `params` holds now (a new `Sac`'s, so the same initial weights), with
    /// fresh optimisers.
    pub fn new(
        params: &Params,
        config: &SacConfig,
        obs_len: usize,
        action_len: usize,
    ) -> Result<Self> {
        let h = &config.hidden;
        let actor = Net::new(&[obs_len, h[0], h[1], 2 * action_len]);
        let critic = Net::new(&[obs_len + action_len, h[0], h[1], 1]);
        let lr = config.learning_rate;
        if config.regret_weight > 0.0 && action_len != 1 {
            bail!(
                "SAC setting regret_weight: the regret table is for one action, not {action_len}"
            );
        }
        let mut update = Self {
            obs_len,
            action_len,
            actor_adam: SliceAdam::plain(actor.params.len(), lr),
            critic_adams: [0, 1].map(|_| SliceAdam::plain(critic.params.len(), lr)),
            alpha_adam: SliceAdam::plain(1, lr),
            actor,
            critics: [critic.clone(), critic.clone()],
            targets: [critic.clone(), critic],
            log_alpha: 0.0,
            gamma: config.gamma as f32,
            tau: config.tau,
            autotune: config.autotune,
            target_entropy: -(action_len as f32),
            demo_weight: config.demo_weight as f32,
            regret_weight: config.regret_weight as f32,
            demo_nearest_optimal: config.demo_nearest_optimal as f32,
        };
        update.read_params(params)?;
        Ok(update)
    }

    /// Every network's slots, in `nets`' order: the actor, the critics, their targets.
    pub(crate) fn slots(&self) -> [Slots; 5] {
        let critic = |net: &Net, prefix: &str| {
            net.slots(&["fc1", "fc2", "fc3"].map(|layer| format!("{prefix}.{layer}")))
        };
        [
            actor_slots(&self.actor, self.action_len),
            critic(&self.critics[0], "qf1"),
            critic(&self.critics[1], "qf2"),
            critic(&self.targets[0], "qf1_target"),
            critic(&self.targets[1], "qf2_target"),
        ]
    }

    fn nets(&self) -> [&Net; 5] {
        let ([c1, c2], [t1, t2]) = (&self.critics, &self.targets);
        [&self.actor, c1, c2, t1, t2]
    }

    fn nets_mut(&mut self) -> [&mut Net; 5] {
        let ([c1, c2], [t1, t2]) = (&mut self.critics, &mut self.targets);
        [&mut self.actor, c1, c2, t1, t2]
    }

    /// Copy the weights and the temperature from `params` (after a checkpoint is loaded).
    pub fn read_params(&mut self, params: &Params) -> Result<()> {
        let slots = self.slots();
        for (net, slots) in self.nets_mut().into_iter().zip(&slots) {
            net.read(slots, params)?;
        }
        let log_alpha = params
            .vars
            .get("log_alpha")
            .context("no tensor log_alpha")?;
        self.log_alpha = log_alpha.as_tensor().flatten_all()?.to_vec1::<f32>()?[0];
        Ok(())
    }

    /// Write the weights and the temperature into `params`' tensors (to save, check or act
    /// through candle).
    pub fn write_params(&self, params: &Params) -> Result<()> {
        for (net, slots) in self.nets().into_iter().zip(&self.slots()) {
            net.write(slots, params)?;
        }
        let log_alpha = &params.vars["log_alpha"];
        log_alpha.set(&Tensor::from_slice(
            &[self.log_alpha],
            log_alpha.shape(),
            &Device::Cpu,
        )?)?;
        Ok(())
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        for adam in [&mut self.actor_adam, &mut self.alpha_adam] {
            adam.set_learning_rate(lr);
        }
        for adam in &mut self.critic_adams {
            adam.set_learning_rate(lr);
        }
    }

    /// The policy's actions at `obs` (row-major): sampled with the standard normal draws
    /// `eps`, as `Sac::explore`, or `tanh(mean)` without them.
    pub fn act(&self, obs: Vec<f32>, eps: Option<&[f32]>) -> Vec<f32> {
        let rows = obs.len() / self.obs_len;
        let head = self.actor.forward(&obs, rows).output;
        match eps {
            Some(eps) => squashed_sample(&head, eps, self.action_len).action,
            None => head
                .chunks_exact(2 * self.action_len)
                .flat_map(|row| row[..self.action_len].iter().map(|m| m.tanh()))
                .collect(),
        }
    }
}

/// Losses and gradients of one update's two halves, before any optimiser step.
pub(crate) struct CriticGradients {
    pub losses: [f32; 2],
    /// Laid out as each critic's `Net::params`.
    pub grads: [Vec<f32>; 2],
}

pub(crate) struct ActorGradient {
    pub loss: f32,
    /// Laid out as the actor's `Net::params`.
    pub grad: Vec<f32>,
    pub log_prob: Vec<f32>,
}

impl HandUpdate {
    /// The soft Bellman target `r + γ (1 − d) (min_i Q_targ_i(s', a') − α log π(a'|s'))`, `a'`
    /// drawn with the noise `eps`.
    pub(crate) fn target(&self, batch: &BatchValues, eps: &[f32], alpha: f32) -> Vec<f32> {
        let rows = batch.rewards.len();
        let head = self.actor.forward(&batch.next_obs, rows).output;
        let next = squashed_sample(&head, eps, self.action_len);
        let x = concat(&batch.next_obs, self.obs_len, &next.action, self.action_len);
        let q1 = self.targets[0].forward(&x, rows).output;
        let q2 = self.targets[1].forward(&x, rows).output;
        (0..rows)
            .map(|i| {
                let soft_value = q1[i].min(q2[i]) - alpha * next.log_prob[i];
                let not_done = 1.0 - batch.terminations[i];
                batch.rewards[i] + (not_done * soft_value) * self.gamma
            })
            .collect()
    }

    /// Each critic's mean squared TD error against `target`, and its gradient.
    pub(crate) fn critic_gradients(&self, batch: &BatchValues, target: &[f32]) -> CriticGradients {
        let x = concat(&batch.obs, self.obs_len, &batch.actions, self.action_len);
        let mut losses = [0.0; 2];
        let mut grads = [Vec::new(), Vec::new()];
        for (k, critic) in self.critics.iter().enumerate() {
            (losses[k], grads[k]) = squared_error_gradient(critic, &x, target);
        }
        CriticGradients { losses, grads }
    }

    /// The actor's loss `E[α log π(a|s) − min_i Q_i(s, a)]`, `a` reparameterised with the
    /// noise `eps`, and its gradient (the critics held fixed).
    pub(crate) fn actor_gradient(
        &self,
        batch: &BatchValues,
        eps: &[f32],
        alpha: f32,
    ) -> ActorGradient {
        let obs = &batch.obs;
        let rows = eps.len() / self.action_len;
        let trace = self.actor.forward(obs, rows);
        let pi = squashed_sample(&trace.output, eps, self.action_len);
        let x = concat(obs, self.obs_len, &pi.action, self.action_len);
        let q = self.critics.each_ref().map(|c| c.forward(&x, rows));
        let (share1, share2, min_q) = minimum_with_masks(&q[0].output, &q[1].output);
        let loss = (0..rows)
            .map(|i| alpha * pi.log_prob[i] - min_q[i])
            .sum::<f32>()
            / rows as f32;
        // Each row's gradient at min Q is -1 / rows, sent to the smaller critic.
        let actions = self.obs_len..self.obs_len + self.action_len;
        let mut d_action = vec![0.0; rows * self.action_len];
        for (k, share) in [share1, share2].into_iter().enumerate() {
            let d_q = share.iter().map(|s| -s / rows as f32).collect();
            let d_a = self.critics[k].backward(&q[k], d_q, None, Some(actions.clone()));
            for (d, g) in d_action.iter_mut().zip(d_a.expect("the action's columns")) {
                *d += g;
            }
        }
        let mut d_head = sample_backward(&pi, eps, &d_action, alpha / rows as f32);
        let loss = self.add_imitation_terms(loss, &trace.output, batch, &mut d_head);
        let mut grad = vec![0.0; self.actor.params.len()];
        self.actor.backward(&trace, d_head, Some(&mut grad), None);
        ActorGradient {
            loss,
            grad,
            log_prob: pi.log_prob,
        }
    }

    /// `loss` with the imitation terms (`Sac::add_imitation_terms`) at the deterministic action
    /// `tanh(mean)`, their gradient added into `d_head`'s mean columns.
    fn add_imitation_terms(
        &self,
        loss: f32,
        head: &[f32],
        batch: &BatchValues,
        d_head: &mut [f32],
    ) -> f32 {
        if self.demo_weight == 0.0 && self.regret_weight == 0.0 {
            return loss;
        }
        let (action_len, rows) = (self.action_len, batch.rewards.len());
        let (mut imitation, mut regret) = (0.0, 0.0);
        for k in 0..rows * action_len {
            let (r, j) = (k / action_len, k % action_len);
            let at = r * 2 * action_len + j;
            let action = head[at].tanh();
            let mut d_action = 0.0;
            // The regret table is there whenever regret_weight is (one action: `new` checks).
            let table = (self.regret_weight > 0.0)
                .then(|| &batch.demo_regrets[r * nn::REGRET_ACTIONS..(r + 1) * nn::REGRET_ACTIONS]);
            if self.demo_weight > 0.0 {
                let demo = batch.demo_actions[k];
                // `Sac::add_imitation_terms`'s target; it is detached, so no gradient of its own.
                let target = match table.filter(|_| self.demo_nearest_optimal > 0.0) {
                    Some(table) => {
                        nn::nearest_optimal(action, demo, table, self.demo_nearest_optimal)
                    }
                    None => demo,
                };
                let error = action - target;
                imitation += error * error;
                d_action += self.demo_weight * 2.0 * error / (rows * action_len) as f32;
            }
            if let Some(table) = table {
                let (value, slope) = interpolate_regret(action, table);
                regret += value;
                d_action += self.regret_weight * slope / rows as f32;
            }
            d_head[at] += d_action * (1.0 - action * action);
        }
        let mut loss = loss;
        if self.demo_weight > 0.0 {
            loss += imitation / (rows * action_len) as f32 * self.demo_weight;
        }
        if self.regret_weight > 0.0 {
            loss += regret / rows as f32 * self.regret_weight;
        }
        loss
    }

    /// One gradient step on critics, actor and temperature, then the Polyak update:
    /// `Sac::gradient_step`'s, with `eps_next` and `eps_pi` its two noise draws.
    pub fn gradient_step(
        &mut self,
        batch: &BatchValues,
        eps_next: &[f32],
        eps_pi: &[f32],
    ) -> UpdateStats {
        let alpha = self.log_alpha.exp();
        let target = self.target(batch, eps_next, alpha);
        let critics = self.critic_gradients(batch, &target);
        for (k, grad) in critics.grads.iter().enumerate() {
            self.critic_adams[k].step(&mut self.critics[k].params, grad);
        }
        let actor = self.actor_gradient(batch, eps_pi, alpha);
        self.actor_adam.step(&mut self.actor.params, &actor.grad);
        let mut alpha_loss = 0.0;
        if self.autotune {
            // E[-α (log π + target entropy)], whose gradient in log α is the loss itself.
            let rows = actor.log_prob.len() as f32;
            let gap = actor
                .log_prob
                .iter()
                .map(|l| l + self.target_entropy)
                .sum::<f32>()
                / rows;
            alpha_loss = -alpha * gap;
            self.alpha_adam
                .step(std::slice::from_mut(&mut self.log_alpha), &[alpha_loss]);
        }
        for (target, critic) in self.targets.iter_mut().zip(&self.critics) {
            optim::polyak(&mut target.params, &critic.params, self.tau);
        }
        UpdateStats {
            qf1_loss: critics.losses[0],
            qf2_loss: critics.losses[1],
            actor_loss: actor.loss,
            alpha,
            alpha_loss,
        }
    }
}
