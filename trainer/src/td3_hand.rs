//! TD3's and DDPG's update written out by hand on `dense.rs`'s networks: `Td3::gradient_step`,
//! term for term, on plain f32 buffers instead of through candle's autograd.
//!
//! As `sac_hand.rs` for SAC: the same batch rows and noise draws in the same order, the same
//! losses, so the weights agree with the autograd update's to rounding, not to the bit (the
//! tests check the gradients against candle's autograd). It is `Td3Config::hand_written_update`,
//! off by default.

use crate::agent::Losses;
use crate::dense::{Net, Slots, concat, squared_error_gradient};
use crate::nn::{BatchValues, Params};
use crate::optim::{self, SliceAdam};
use crate::td3::Td3Config;
use anyhow::Result;
use bess_core::policy::{ACTOR_HIDDEN_LAYERS, ACTOR_MEAN_LAYER};

/// Floating-point operations of one hand-written update's matrix products a step:
/// `td3::flop_per_env_step` less the first critic's input gradient at the observation's
/// columns in the actor's loss (`Net::backward`'s `first_input` is the action's columns only).
pub fn flop_per_env_step(config: &Td3Config, obs_len: usize, action_len: usize) -> f64 {
    let skipped = (2 * config.batch_size * config.hidden[0] * obs_len) as f64;
    crate::td3::flop_per_env_step(config, obs_len, action_len)
        - skipped / config.policy_delay as f64
}

/// The deterministic actor's and the critics' networks, their targets and optimiser states.
pub struct Td3HandUpdate {
    obs_len: usize,
    action_len: usize,
    actor: Net,
    actor_target: Net,
    /// One for DDPG, two for TD3; `critic_targets` alike.
    critics: Vec<Net>,
    critic_targets: Vec<Net>,
    actor_adam: SliceAdam,
    /// One per critic: stepped together, as `Td3`'s one optimiser over all of them.
    critic_adams: Vec<SliceAdam>,
    gamma: f32,
    tau: f64,
    target_policy_noise: f32,
    target_noise_clip: f32,
}

/// The actor's policy-file layer names under `prefix` (`actor` or `actor_target`).
fn actor_layers(prefix: &str) -> Vec<String> {
    ACTOR_HIDDEN_LAYERS
        .iter()
        .chain([&ACTOR_MEAN_LAYER])
        .map(|layer| layer.replacen("actor", prefix, 1))
        .collect()
}

fn critic_layers(prefix: &str) -> Vec<String> {
    ["fc1", "fc2", "fc3"]
        .iter()
        .map(|layer| format!("{prefix}.{layer}"))
        .collect()
}

/// `tanh` of every element: the actor's squash.
fn squash(mut head: Vec<f32>) -> Vec<f32> {
    for v in &mut head {
        *v = v.tanh();
    }
    head
}

impl Td3HandUpdate {
    /// The networks `params` holds now (a new `Td3`'s, so the same initial weights), with
    /// fresh optimisers.
    pub fn new(
        params: &Params,
        config: &Td3Config,
        obs_len: usize,
        action_len: usize,
    ) -> Result<Self> {
        let h = &config.hidden;
        let actor = Net::new(&[obs_len, h[0], h[1], action_len]);
        let critic = Net::new(&[obs_len + action_len, h[0], h[1], 1]);
        let critics = if config.twin_critics { 2 } else { 1 };
        let lr = config.learning_rate;
        let mut update = Self {
            obs_len,
            action_len,
            actor_adam: SliceAdam::plain(actor.params.len(), lr),
            critic_adams: (0..critics)
                .map(|_| SliceAdam::plain(critic.params.len(), lr))
                .collect(),
            actor_target: actor.clone(),
            actor,
            critics: vec![critic.clone(); critics],
            critic_targets: vec![critic; critics],
            gamma: config.gamma as f32,
            tau: config.tau,
            target_policy_noise: config.target_policy_noise as f32,
            target_noise_clip: config.target_noise_clip as f32,
        };
        update.read_params(params)?;
        Ok(update)
    }

    /// Every network's slots, in `nets`' order: the actor, its target, the critics, theirs.
    pub(crate) fn slots(&self) -> Vec<Slots> {
        let critics = |suffix: &'static str| {
            (1..=self.critics.len()).map(move |k| critic_layers(&format!("qf{k}{suffix}")))
        };
        let layers = [actor_layers("actor"), actor_layers("actor_target")]
            .into_iter()
            .chain(critics(""))
            .chain(critics("_target"));
        self.nets()
            .zip(layers)
            .map(|(net, layers)| net.slots(&layers))
            .collect()
    }

    fn nets(&self) -> impl Iterator<Item = &Net> {
        let actors = [&self.actor, &self.actor_target].into_iter();
        actors.chain(&self.critics).chain(&self.critic_targets)
    }

    fn nets_mut(&mut self) -> impl Iterator<Item = &mut Net> {
        let actors = [&mut self.actor, &mut self.actor_target].into_iter();
        actors
            .chain(&mut self.critics)
            .chain(&mut self.critic_targets)
    }

    /// Copy every network's weights from `params` (after a checkpoint is loaded).
    pub fn read_params(&mut self, params: &Params) -> Result<()> {
        let slots = self.slots();
        for (net, slots) in self.nets_mut().zip(&slots) {
            net.read(slots, params)?;
        }
        Ok(())
    }

    /// Write every network's weights into `params`' tensors (to save, check or act through
    /// candle).
    pub fn write_params(&self, params: &Params) -> Result<()> {
        for (net, slots) in self.nets().zip(&self.slots()) {
            net.write(slots, params)?;
        }
        Ok(())
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        self.actor_adam.set_learning_rate(lr);
        for adam in &mut self.critic_adams {
            adam.set_learning_rate(lr);
        }
    }

    /// The actor's `mu(s)` at `obs` (row-major), with `clip(mu(s) + sigma eps, -1, 1)` when
    /// given the exploration noise `(eps, sigma)`, as `Td3::explore`.
    pub fn act(&self, obs: Vec<f32>, noise: Option<(&[f32], f32)>) -> Vec<f32> {
        let rows = obs.len() / self.obs_len;
        let mut mu = squash(self.actor.forward(&obs, rows).output);
        if let Some((eps, sigma)) = noise {
            for (a, e) in mu.iter_mut().zip(eps) {
                *a = (*a + e * sigma).clamp(-1.0, 1.0);
            }
        }
        mu
    }

    /// The target `r + γ (1 − d) min_i Q_targ_i(s', clip(mu_targ(s') + clip(σ eps, −c, c)))`.
    pub(crate) fn target(&self, batch: &BatchValues, eps: &[f32]) -> Vec<f32> {
        let rows = batch.rewards.len();
        let mu = squash(self.actor_target.forward(&batch.next_obs, rows).output);
        let c = self.target_noise_clip;
        let next_actions: Vec<f32> = mu
            .iter()
            .zip(eps)
            .map(|(m, e)| (m + (e * self.target_policy_noise).clamp(-c, c)).clamp(-1.0, 1.0))
            .collect();
        let x = concat(
            &batch.next_obs,
            self.obs_len,
            &next_actions,
            self.action_len,
        );
        let mut next_q = self.critic_targets[0].forward(&x, rows).output;
        for target in &self.critic_targets[1..] {
            let q = target.forward(&x, rows).output;
            for (n, q) in next_q.iter_mut().zip(q) {
                *n = n.min(q);
            }
        }
        (0..rows)
            .map(|i| {
                let not_done = 1.0 - batch.terminations[i];
                batch.rewards[i] + (not_done * next_q[i]) * self.gamma
            })
            .collect()
    }

    /// Each critic's mean squared TD error against `target`, and its gradient.
    pub(crate) fn critic_gradients(
        &self,
        batch: &BatchValues,
        target: &[f32],
    ) -> Vec<(f32, Vec<f32>)> {
        let x = concat(&batch.obs, self.obs_len, &batch.actions, self.action_len);
        self.critics
            .iter()
            .map(|critic| squared_error_gradient(critic, &x, target))
            .collect()
    }

    /// The actor's loss `−E[Q_1(s, mu(s))]` (the critic held fixed) and its gradient.
    pub(crate) fn actor_gradient(&self, obs: &[f32]) -> (f32, Vec<f32>) {
        let rows = obs.len() / self.obs_len;
        let trace = self.actor.forward(obs, rows);
        let mu = squash(trace.output.clone());
        let x = concat(obs, self.obs_len, &mu, self.action_len);
        let q = self.critics[0].forward(&x, rows);
        let loss = -(q.output.iter().sum::<f32>() / rows as f32);
        let actions = self.obs_len..self.obs_len + self.action_len;
        let d_q = vec![-1.0 / rows as f32; rows];
        let d_mu = self.critics[0].backward(&q, d_q, None, Some(actions));
        let d_head = d_mu
            .expect("the action's columns")
            .iter()
            .zip(&mu)
            .map(|(d, a)| d * (1.0 - a * a))
            .collect();
        let mut grad = vec![0.0; self.actor.params.len()];
        self.actor.backward(&trace, d_head, Some(&mut grad), None);
        (loss, grad)
    }

    /// One critic step on `batch` with the smoothing noise `eps`; with `actor_turn` (every
    /// `policy_delay`-th), an actor step and the Polyak updates of every target.
    pub fn gradient_step(&mut self, batch: &BatchValues, eps: &[f32], actor_turn: bool) -> Losses {
        let target = self.target(batch, eps);
        let critics = self.critic_gradients(batch, &target);
        let mut critic_loss = 0.0f32;
        for (k, (loss, grad)) in critics.iter().enumerate() {
            self.critic_adams[k].step(&mut self.critics[k].params, grad);
            critic_loss += loss;
        }
        let mut actor_loss = None;
        if actor_turn {
            let (loss, grad) = self.actor_gradient(&batch.obs);
            self.actor_adam.step(&mut self.actor.params, &grad);
            for (target, critic) in self.critic_targets.iter_mut().zip(&self.critics) {
                optim::polyak(&mut target.params, &critic.params, self.tau);
            }
            optim::polyak(&mut self.actor_target.params, &self.actor.params, self.tau);
            actor_loss = Some(f64::from(loss));
        }
        Losses {
            critic: f64::from(critic_loss) / self.critics.len() as f64,
            actor: actor_loss,
            alpha: None,
        }
    }
}
