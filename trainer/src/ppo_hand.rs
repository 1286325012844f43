//! PPO's and A2C's update, and their acting, written out by hand on `dense.rs`'s networks:
//! `OnPolicy::gradient_step` term for term on plain f32 buffers instead of through candle's
//! autograd.
//!
//! Why: at PPO's minibatch of 64 and the acting batch of 8 (one row per environment) candle's
//! per-op cost, its graph and its allocations are most of a step (BENCHMARKS.md). As in
//! `sac_hand.rs`: the same minibatches and noise draws in the same order, the same losses, so
//! the weights agree with the autograd update's to rounding, not to the bit (the tests check
//! the gradients against candle's autograd). It is `OnPolicyConfig::hand_written_update`, off
//! by default; it has Adam only (`rms_prop` is refused by name).

use crate::dense::{Net, Slots, squared_error_gradient};
use crate::nn::Params;
use crate::optim::{self, SliceAdam};
use crate::ppo::{LN_2PI, Minibatch, OnPolicyConfig};
use anyhow::{Context, Result, bail};
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, ACTOR_MEAN_LAYER};
use candle_core::{Device, Tensor};

/// The policy-file name of the Gaussian's state-independent log standard deviation.
pub const LOG_STD: &str = "actor.log_std";

/// The mean network, the log std, the value network and their optimiser states.
pub struct OnPolicyHandUpdate {
    obs_len: usize,
    action_len: usize,
    actor: Net,
    log_std: Vec<f32>,
    critic: Net,
    /// The actor's, the log std's and the critic's: stepped together, as `OnPolicy`'s one
    /// optimiser over every tensor.
    adams: [SliceAdam; 3],
    /// PPO's `(1 − clip, 1 + clip)` of the probability ratio; `None` is A2C.
    clip_bounds: Option<(f32, f32)>,
    normalize_advantage: bool,
    ent_coef: f32,
    vf_coef: f32,
    max_grad_norm: f64,
    demo_weight: f32,
}

/// Losses and gradients of one minibatch, before clipping and the optimiser step.
pub(crate) struct Gradients {
    /// The policy loss with the imitation term, as `OnPolicy::gradient_step` reports it.
    pub pg_loss: f32,
    pub v_loss: f32,
    pub actor: Vec<f32>,
    pub log_std: Vec<f32>,
    pub critic: Vec<f32>,
}

/// `max(lhs, rhs)`'s gradient shares with candle's rule: a tie splits the gradient in half.
fn maximum_shares(lhs: f32, rhs: f32) -> (f32, f32) {
    let max = lhs.max(rhs);
    let (l, r) = (
        f32::from(u8::from(lhs == max)),
        f32::from(u8::from(rhs == max)),
    );
    (l / (r + 1.0), r / (l + 1.0))
}

/// `clamp(x, lo, hi)` (candle's `maximum(lo)` then `minimum(hi)`) and its derivative in `x`:
/// 1 inside, 0 outside, a half at either bound (the tie rule of both).
fn clamp_with_slope(x: f32, lo: f32, hi: f32) -> (f32, f32) {
    let raised = x.max(lo);
    let (through_max, _) = maximum_shares(x, lo);
    let (through_min, _) = maximum_shares(-raised, -hi);
    (raised.min(hi), through_max * through_min)
}

impl OnPolicyHandUpdate {
    /// The networks `params` holds now (a new `OnPolicy`'s, so the same initial weights),
    /// with fresh optimisers.
    pub fn new(
        params: &Params,
        config: &OnPolicyConfig,
        obs_len: usize,
        action_len: usize,
    ) -> Result<Self> {
        if config.rms_prop {
            bail!("on-policy setting rms_prop: the hand-written update has Adam only");
        }
        let h = &config.hidden;
        let actor = Net::new(&[obs_len, h[0], h[1], action_len]);
        let critic = Net::new(&[obs_len, h[0], h[1], 1]);
        let lr = config.learning_rate;
        let mut update = Self {
            obs_len,
            action_len,
            adams: [actor.params.len(), action_len, critic.params.len()]
                .map(|len| SliceAdam::plain(len, lr)),
            actor,
            log_std: vec![0.0; action_len],
            critic,
            clip_bounds: config
                .clip_range
                .map(|c| ((1.0 - c) as f32, (1.0 + c) as f32)),
            normalize_advantage: config.normalize_advantage,
            ent_coef: config.ent_coef as f32,
            vf_coef: config.vf_coef as f32,
            max_grad_norm: config.max_grad_norm,
            demo_weight: config.demo_weight as f32,
        };
        update.read_params(params)?;
        Ok(update)
    }

    /// The actor's and the critic's slots (the log std is one tensor of its own).
    pub(crate) fn slots(&self) -> [Slots; 2] {
        let actor: Vec<String> = ACTOR_HIDDEN_LAYERS
            .iter()
            .chain([&ACTOR_MEAN_LAYER])
            .map(|l| l.to_string())
            .collect();
        let critic = ["fc1", "fc2", "fc3"].map(|l| format!("critic.{l}"));
        [self.actor.slots(&actor), self.critic.slots(&critic)]
    }

    /// Copy the weights and the log std from `params` (after a checkpoint is loaded).
    pub fn read_params(&mut self, params: &Params) -> Result<()> {
        let [actor, critic] = self.slots();
        self.actor.read(&actor, params)?;
        self.critic.read(&critic, params)?;
        let log_std = params
            .vars
            .get(LOG_STD)
            .context("no tensor actor.log_std")?;
        self.log_std = log_std.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        Ok(())
    }

    /// Write the weights and the log std into `params`' tensors (to save, check or act
    /// through candle).
    pub fn write_params(&self, params: &Params) -> Result<()> {
        let [actor, critic] = self.slots();
        self.actor.write(&actor, params)?;
        self.critic.write(&critic, params)?;
        let log_std = &params.vars[LOG_STD];
        log_std.set(&Tensor::from_slice(
            &self.log_std,
            log_std.shape(),
            &Device::Cpu,
        )?)?;
        Ok(())
    }

    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The Gaussian's mean at `obs` (row-major).
    pub fn mean(&self, obs: &[f32]) -> Vec<f32> {
        let rows = obs.len() / self.obs_len;
        self.actor.forward_output(obs, rows)
    }

    /// `V(s)` at `obs` (row-major), one a row.
    pub fn value(&self, obs: &[f32]) -> Vec<f32> {
        let rows = obs.len() / self.obs_len;
        self.critic.forward_output(obs, rows)
    }

    /// The standardised draws `z = (action − mean) / std` and `log N(action; mean, std)` a
    /// row, summed over the components (`OnPolicy::log_prob`'s order of operations).
    pub fn log_prob(&self, mean: &[f32], action: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = self.action_len;
        let mut z = vec![0.0; mean.len()];
        let mut log_prob = vec![0.0; mean.len() / n];
        for (k, (m, a)) in mean.iter().zip(action).enumerate() {
            let log_std = self.log_std[k % n];
            z[k] = (a - m) / log_std.exp();
            let per_component = (z[k] * z[k]) * -0.5 - log_std;
            log_prob[k / n] += per_component * 1.0 + (-0.5 * LN_2PI) as f32;
        }
        (z, log_prob)
    }

    /// `a = mean(s) + std eps` at `obs` with the standard normal draws `eps`, as
    /// `OnPolicy::explore`: the actions, their log-probabilities and `V(s)`.
    pub fn act(&self, obs: &[f32], eps: &[f32]) -> [Vec<f32>; 3] {
        let mean = self.mean(obs);
        let n = self.action_len;
        let action: Vec<f32> = (0..mean.len())
            .map(|k| mean[k] + eps[k] * self.log_std[k % n].exp())
            .collect();
        let (_, log_prob) = self.log_prob(&mean, &action);
        [action, log_prob, self.value(obs)]
    }

    /// The advantages centred and divided by their unbiased standard deviation (+ 1e-8), as
    /// torch's `std()`, when `normalize_advantage` and the minibatch has two rows or more.
    fn normalised(&self, advantages: &[f32]) -> Vec<f32> {
        let n = advantages.len();
        if !self.normalize_advantage || n < 2 {
            return advantages.to_vec();
        }
        let mean = advantages.iter().sum::<f32>() / n as f32;
        let centred: Vec<f32> = advantages.iter().map(|a| a - mean).collect();
        let std = (centred.iter().map(|c| c * c).sum::<f32>() / (n - 1) as f32).sqrt();
        centred.iter().map(|c| c / (std + 1e-8)).collect()
    }

    /// The policy loss (PPO's clipped surrogate or A2C's `−mean(A log π)`) and its gradient
    /// in each row's new log-probability.
    fn policy_loss(&self, new_log_prob: &[f32], batch: &Minibatch) -> (f32, Vec<f32>) {
        let advantages = self.normalised(&batch.advantages);
        let rows = new_log_prob.len() as f32;
        let Some((lo, hi)) = self.clip_bounds else {
            let loss = -(advantages
                .iter()
                .zip(new_log_prob)
                .map(|(a, l)| a * l)
                .sum::<f32>()
                / rows);
            return (loss, advantages.iter().map(|a| -a / rows).collect());
        };
        let (mut loss, mut d_log_prob) = (0.0, Vec::with_capacity(new_log_prob.len()));
        for (i, &a) in advantages.iter().enumerate() {
            let ratio = (new_log_prob[i] - batch.old_log_prob[i]).exp();
            let (clipped_ratio, slope) = clamp_with_slope(ratio, lo, hi);
            let (unclipped, clipped) = (-(a * ratio), -(a * clipped_ratio));
            loss += unclipped.max(clipped);
            let (to_unclipped, to_clipped) = maximum_shares(unclipped, clipped);
            let d_ratio = (to_unclipped * -a + to_clipped * -a * slope) / rows;
            d_log_prob.push(d_ratio * ratio);
        }
        (loss / rows, d_log_prob)
    }

    /// Losses and gradients of `OnPolicy::gradient_step`'s loss
    /// `pg + W_demo imitation + vf_coef v_loss − ent_coef entropy` on one minibatch.
    pub(crate) fn gradients(&self, batch: &Minibatch) -> Gradients {
        let (n, rows) = (self.action_len, batch.returns.len());
        let trace = self.actor.forward(&batch.obs, rows);
        let mean = &trace.output;
        let (z, new_log_prob) = self.log_prob(mean, &batch.actions);
        let (mut pg_loss, d_log_prob) = self.policy_loss(&new_log_prob, batch);
        let mut d_mean = vec![0.0; mean.len()];
        let mut d_log_std = vec![-self.ent_coef; n];
        let mut imitation = 0.0;
        for k in 0..mean.len() {
            let (d, j) = (d_log_prob[k / n], k % n);
            d_mean[k] = d * z[k] / self.log_std[j].exp();
            d_log_std[j] += d * (z[k] * z[k] - 1.0);
            if self.demo_weight > 0.0 {
                let error = mean[k] - batch.demo[k];
                imitation += error * error;
                d_mean[k] += self.demo_weight * 2.0 * error / mean.len() as f32;
            }
        }
        if self.demo_weight > 0.0 {
            pg_loss += imitation / mean.len() as f32 * self.demo_weight;
        }
        let mut actor = vec![0.0; self.actor.params.len()];
        self.actor.backward(&trace, d_mean, Some(&mut actor), None);
        let (v_loss, mut critic) = squared_error_gradient(&self.critic, &batch.obs, &batch.returns);
        for g in &mut critic {
            *g *= self.vf_coef;
        }
        Gradients {
            pg_loss,
            v_loss,
            actor,
            log_std: d_log_std,
            critic,
        }
    }

    /// One gradient step on a minibatch: the gradients, clipped to `max_grad_norm` in their
    /// global norm, then Adam. Returns the policy and value losses.
    pub fn gradient_step(&mut self, batch: &Minibatch) -> (f64, f64) {
        let Gradients {
            pg_loss,
            v_loss,
            mut actor,
            mut log_std,
            mut critic,
        } = self.gradients(batch);
        let mut grads = [&mut actor[..], &mut log_std[..], &mut critic[..]];
        optim::clip_slices_norm(&mut grads, self.max_grad_norm);
        let [adam_actor, adam_log_std, adam_critic] = &mut self.adams;
        adam_actor.step(&mut self.actor.params, &actor);
        adam_log_std.step(&mut self.log_std, &log_std);
        adam_critic.step(&mut self.critic.params, &critic);
        (f64::from(pg_loss), f64::from(v_loss))
    }
}
