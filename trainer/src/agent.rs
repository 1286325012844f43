//! One interface for the five learning algorithms, and the one training loop that drives them.
//!
//! An [`Agent`] acts while it learns (`explore`), is told what followed (`observe`), learns
//! when its algorithm says it is time (`update`: every step for the off-policy agents, at the
//! end of each rollout for the on-policy ones) and saves its tensors in the policy file's
//! layout. [`train`] steps `Agent::num_envs` environments side by side (Gymnasium's vector
//! environment, synchronous), scores the deterministic policy on the validation days every
//! `eval_every` steps and writes the learning curve. The environment is the core's: nothing
//! here simulates.

use crate::day_replay::DayReplay;
use crate::nn::{self, Params, Transition};
use crate::{ppo, sac, td3};
use anyhow::{Context, Result, bail};
use bess_core::env::{EnvConfig, Environment};
use bess_core::optimum::ValueFunctions;
use bess_core::policy::{Algorithm, NetworkShape, PolicyNet};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What one update reports, for the learning curve.
#[derive(Clone, Copy, Debug, Default)]
pub struct Losses {
    /// The critic's loss: the mean of the Q-networks' TD losses (SAC, DDPG, TD3) or the value
    /// loss (PPO, A2C).
    pub critic: f64,
    /// The actor's loss; `None` on an update that left the actor alone (TD3's delay).
    pub actor: Option<f64>,
    /// SAC's entropy temperature; the policy's mean standard deviation for PPO and A2C.
    pub alpha: Option<f64>,
}

/// A learning algorithm on candle, as the training loop sees it.
pub trait Agent {
    fn algorithm(&self) -> Algorithm;
    /// The MDP it learns on (its observation layout and action mapping).
    fn env_config(&self) -> &EnvConfig;
    /// Environments stepped side by side: 1 for the off-policy agents.
    fn num_envs(&self) -> usize {
        1
    }
    /// Its settings as the manifest records them.
    fn settings(&self) -> serde_json::Value;
    /// Environment steps it trains for.
    fn total_timesteps(&self) -> u64;
    /// The action to take in each environment at `obs` while training. `step` is the number
    /// of environment steps taken before this one.
    fn explore(&mut self, obs: &[Vec<f64>], step: u64) -> Result<Vec<Vec<f64>>>;
    /// What followed each environment's action, in the order of `explore`'s.
    fn observe(&mut self, transitions: &[Transition<'_>]) -> Result<()>;
    /// Learn if it is time to. `step` as in `explore`; `obs` is where each environment is now
    /// (after any reset), for the on-policy agents' bootstrap.
    fn update(&mut self, step: u64, obs: &[Vec<f64>]) -> Result<Option<Losses>>;
    /// candle's deterministic action at each observation (the mean, squashed or clipped), for
    /// checking the inference side against.
    fn deterministic_actions(&self, obs: &[Vec<f64>]) -> Result<Vec<Vec<f32>>>;
    /// Every tensor it has (actor, critics, targets), named as the policy file names them.
    fn params(&self) -> &Params;
    fn hidden(&self) -> &[usize];
    /// Whether the imitation target of `SacConfig::demo_weight` should be computed.
    fn wants_demonstrations(&self) -> bool {
        false
    }
    /// How many regrets (`nn::REGRET_ACTIONS`, or 0) each transition should carry
    /// (`SacConfig::regret_weight`).
    fn regret_grid_len(&self) -> usize {
        0
    }
    /// Share of the episodes that replay a day kept for its regret (`SacConfig::day_replay`).
    fn day_replay(&self) -> f64 {
        0.0
    }

    fn network_shape(&self) -> NetworkShape {
        let env = self.env_config();
        NetworkShape {
            obs_len: env.obs_len(),
            hidden: self.hidden().to_vec(),
            action_len: env.action_mode.action_len(),
            activation: "relu".into(),
            squash: self.algorithm().squash().into(),
        }
    }

    fn to_safetensors(&self, metadata: BTreeMap<String, String>) -> Result<Vec<u8>> {
        self.params().to_safetensors(metadata)
    }

    fn load_safetensors(&mut self, bytes: &[u8], file: &str) -> Result<()> {
        self.params().load_safetensors(bytes, file)
    }

    /// Whether every tensor has the same bits as `other`'s.
    fn weights_equal(&self, other: &dyn Agent) -> Result<bool> {
        self.params().bits_equal(other.params())
    }

    /// The inference-side network for the current weights (as the browser would load them).
    fn policy_net(&self) -> Result<PolicyNet> {
        let bytes = self.to_safetensors(BTreeMap::new())?;
        Ok(PolicyNet::from_safetensors(
            &bytes,
            &self.network_shape(),
            "in-memory policy",
        )?)
    }
}

/// An algorithm and its settings: what `trainer train` is asked to run.
#[derive(Clone, Debug, PartialEq)]
pub enum AgentConfig {
    Sac(sac::SacConfig),
    /// DDPG and TD3 share one implementation, as in SB3: DDPG is TD3 with one critic, no
    /// delay and no target smoothing (`Td3Config::ddpg`).
    Td3(td3::Td3Config),
    /// PPO and A2C share one, as in SB3's `OnPolicyAlgorithm`: A2C is one epoch of the whole
    /// rollout with the unclipped objective (`OnPolicyConfig::a2c`).
    OnPolicy(ppo::OnPolicyConfig),
}

impl AgentConfig {
    /// `algorithm`'s defaults (paper Table III where it applies, SB3's otherwise).
    pub fn defaults(algorithm: Algorithm) -> Self {
        match algorithm {
            Algorithm::Sac => AgentConfig::Sac(sac::SacConfig::default()),
            Algorithm::Td3 => AgentConfig::Td3(td3::Td3Config::td3()),
            Algorithm::Ddpg => AgentConfig::Td3(td3::Td3Config::ddpg()),
            Algorithm::Ppo => AgentConfig::OnPolicy(ppo::OnPolicyConfig::ppo()),
            Algorithm::A2c => AgentConfig::OnPolicy(ppo::OnPolicyConfig::a2c()),
        }
    }

    pub fn algorithm(&self) -> Algorithm {
        match self {
            AgentConfig::Sac(_) => Algorithm::Sac,
            AgentConfig::Td3(c) => c.algorithm(),
            AgentConfig::OnPolicy(c) => c.algorithm(),
        }
    }

    pub fn seed(&self) -> u64 {
        match self {
            AgentConfig::Sac(c) => c.seed,
            AgentConfig::Td3(c) => c.seed,
            AgentConfig::OnPolicy(c) => c.seed,
        }
    }

    pub fn total_timesteps(&self) -> u64 {
        match self {
            AgentConfig::Sac(c) => c.total_timesteps,
            AgentConfig::Td3(c) => c.total_timesteps,
            AgentConfig::OnPolicy(c) => c.total_timesteps,
        }
    }

    pub fn build(&self, env: EnvConfig) -> Result<Box<dyn Agent>> {
        Ok(match self {
            AgentConfig::Sac(c) => Box::new(sac::Sac::new(c.clone(), env)?),
            AgentConfig::Td3(c) => Box::new(td3::Td3::new(c.clone(), env)?),
            AgentConfig::OnPolicy(c) => Box::new(ppo::OnPolicy::new(c.clone(), env)?),
        })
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
    /// `Losses::critic`, averaged since the last point.
    #[serde(rename = "losses/qf_loss")]
    pub qf_loss: f64,
    #[serde(rename = "losses/actor_loss")]
    pub actor_loss: f64,
    /// `Losses::alpha` at the last update.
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

/// A callback the loop calls every `eval_every` steps (and at the end) with the current agent
/// and the environment steps taken.
pub type Evaluator<'a> = dyn FnMut(&dyn Agent, u64) -> Result<(f64, f64, f64)> + 'a;

/// Environment `i`'s generator is seeded with `seed + ENV_SEED_OFFSET + i`, the agent's with
/// `seed`: two streams, so the days drawn are not the agent's exploration noise re-read. The
/// offset keeps the days clear of the validation (900,000 on) and held-out (1,000,000 on) seeds.
pub const ENV_SEED_OFFSET: u64 = 1 << 32;

/// Episode returns and losses since the last curve point.
#[derive(Default)]
struct Tally {
    returns: Vec<f64>,
    critic: Vec<f64>,
    actor: Vec<f64>,
    alpha: f64,
    episodes: u64,
}

impl Tally {
    fn add(&mut self, losses: Losses) {
        self.critic.push(losses.critic);
        self.actor.extend(losses.actor);
        if let Some(alpha) = losses.alpha {
            self.alpha = alpha;
        }
    }

    fn point(&mut self, step: u64, eval: (f64, f64, f64), seconds: f64) -> CurvePoint {
        let mean = |v: &[f64]| {
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let point = CurvePoint {
            step,
            episodes: self.episodes,
            episodic_return: mean(&self.returns),
            qf_loss: mean(&self.critic),
            actor_loss: mean(&self.actor),
            alpha: self.alpha,
            eval_cost: eval.0,
            eval_gap_pct: eval.1,
            eval_end_target_share: eval.2,
            steps_per_second: step as f64 / seconds,
        };
        self.returns.clear();
        self.critic.clear();
        self.actor.clear();
        point
    }
}

/// Train `agent` on the days `make_env()` draws at each reset, one environment per
/// `Agent::num_envs`. `on_progress(step, last point)` drives a progress bar.
pub fn train(
    agent: &mut dyn Agent,
    seed: u64,
    make_env: &dyn Fn() -> Result<Environment>,
    eval_every: u64,
    evaluate: &mut Evaluator<'_>,
    on_progress: &mut dyn FnMut(u64, &CurvePoint),
) -> Result<Vec<CurvePoint>> {
    let total = agent.total_timesteps();
    anyhow::ensure!(eval_every > 0, "eval_every must be at least 1 step");
    let (every, n) = (eval_every, agent.num_envs());
    let mut envs = (0..n).map(|_| make_env()).collect::<Result<Vec<_>>>()?;
    let mut obs: Vec<Vec<f64>> = envs
        .iter_mut()
        .enumerate()
        .map(|(i, env)| {
            let (first, _) = env.reset(Some(seed + ENV_SEED_OFFSET + i as u64));
            first.as_slice().to_vec()
        })
        .collect();
    // Replaying dear days needs each day's optimum to price the moves made on it.
    let mut replay =
        (agent.day_replay() > 0.0).then(|| DayReplay::new(agent.day_replay(), seed, n));
    let solves = agent.wants_demonstrations() || replay.is_some();
    let mut demos = envs
        .iter()
        .map(|env| Demonstrator::new(solves, agent.regret_grid_len(), env))
        .collect::<Result<Vec<_>>>()?;
    let (start, mut curve, mut tally) = (std::time::Instant::now(), Vec::new(), Tally::default());
    let mut episode_returns = vec![0.0; n];
    let mut demo_actions = vec![Vec::new(); n];
    let mut step = 0u64;
    while step < total {
        let actions = agent.explore(&obs, step)?;
        for ((target, d), e) in demo_actions.iter_mut().zip(&demos).zip(&envs) {
            d.action_into(e, target);
        }
        let demo_regrets: Vec<Vec<f64>> =
            demos.iter().zip(&envs).map(|(d, e)| d.regrets(e)).collect();
        if let Some(replay) = &mut replay {
            for i in 0..n {
                replay.record(i, demos[i].regret_of(&envs[i], &actions[i]));
            }
        }
        let mut outcomes = Vec::with_capacity(n);
        for (env, action) in envs.iter_mut().zip(&actions) {
            outcomes.push(env.step(action)?);
        }
        let transitions: Vec<Transition<'_>> = (0..n)
            .map(|i| Transition {
                obs: &obs[i],
                action: &actions[i],
                demo_action: &demo_actions[i],
                demo_regrets: &demo_regrets[i],
                reward: outcomes[i].reward,
                next_obs: outcomes[i].obs.as_slice(),
                terminated: outcomes[i].terminated,
            })
            .collect();
        agent.observe(&transitions)?;
        for i in 0..n {
            episode_returns[i] += outcomes[i].reward;
            let next = if outcomes[i].terminated || outcomes[i].truncated {
                tally.returns.push(std::mem::take(&mut episode_returns[i]));
                tally.episodes += 1;
                let first = match &mut replay {
                    Some(replay) => replay.next_day(i, demos[i].optimum, &mut envs[i])?,
                    None => envs[i].reset(None).0,
                };
                demos[i].begin_day(&envs[i])?;
                first
            } else {
                outcomes[i].obs
            };
            // In place: a new `Vec` an environment a step was most of this loop's allocations.
            obs[i].clear();
            obs[i].extend_from_slice(next.as_slice());
        }
        if let Some(losses) = agent.update(step, &obs)? {
            tally.add(losses);
        }
        let before = step;
        step += n as u64;
        if step / every > before / every || step >= total {
            let eval = evaluate(&*agent, step)?;
            let point = tally.point(step, eval, start.elapsed().as_secs_f64());
            on_progress(step, &point);
            curve.push(point);
        } else if step / 100 > before / 100 {
            on_progress(step, curve.last().unwrap_or(&CurvePoint::default()));
        }
    }
    if let Some(replay) = &replay {
        eprintln!("{}", replay.summary(tally.episodes));
    }
    Ok(curve)
}

/// The imitation target of `SacConfig::demo_weight`: the optimal action of the forecast day
/// (the day the agent's observation describes) from the state the environment is in — the
/// DP's value functions read as a feedback law, which is what MPC executes. Nothing when the
/// agent does not ask for it.
struct Demonstrator {
    values: Option<ValueFunctions>,
    enabled: bool,
    action_len: usize,
    /// Regrets tabulated a state (`nn::REGRET_ACTIONS` or 0).
    regret_len: usize,
    /// The forecast day's optimal cost from its first interval, $ (0 when not enabled).
    optimum: f64,
}

impl Demonstrator {
    fn new(enabled: bool, regret_len: usize, env: &Environment) -> Result<Self> {
        if enabled && env.config().battery_action(0.0).is_none() {
            bail!(
                "SAC settings demo_weight, regret_weight and day_replay need the battery action mode"
            );
        }
        let mut demo = Self {
            values: None,
            enabled,
            action_len: env.action_len(),
            regret_len,
            optimum: 0.0,
        };
        demo.begin_day(env)?;
        Ok(demo)
    }

    /// Solve the day `env` has just drawn.
    fn begin_day(&mut self, env: &Environment) -> Result<()> {
        if self.enabled {
            let system = &env.config().system;
            let values = ValueFunctions::new(system, &env.scenario().nominal)
                .context("the imitation target's optimum")?;
            self.optimum = Here::new(&values, env).best;
            self.values = Some(values);
        }
        Ok(())
    }

    /// The target into `action` (its buffer reused step after step).
    fn action_into(&self, env: &Environment, action: &mut Vec<f64>) {
        action.clear();
        let Some(values) = &self.values else {
            action.resize(self.action_len, 0.0);
            return;
        };
        let config = env.config();
        let energy = env.soc() * config.system.capacity_kwh;
        let step = values.best_step(env.t(), energy);
        action.push(config.battery_action(step.battery_kw).unwrap_or(0.0));
    }

    /// What each action of the `nn::REGRET_ACTIONS` grid costs against the optimal move, in
    /// the reward's units: the forecast day's `Q*_t(e, b) - V*_t(e)` of the battery power the
    /// environment would map it to from here (guard included), over `cost_scale`.
    fn regrets(&self, env: &Environment) -> Vec<f64> {
        let Some(values) = self.values.as_ref().filter(|_| self.regret_len > 0) else {
            return Vec::new();
        };
        let scale = env.config().reward.cost_scale;
        let here = Here::new(values, env);
        (0..self.regret_len)
            .map(|k| here.regret(values, env, &[nn::regret_action(k)]) / scale)
            .collect()
    }

    /// What `action` costs against the optimal move from here, $ (0 without the optimum).
    fn regret_of(&self, env: &Environment, action: &[f64]) -> f64 {
        self.values.as_ref().map_or(0.0, |values| {
            let energy = env.soc() * env.config().system.capacity_kwh;
            let battery_kw = env.battery_set_point(action);
            values.regret(env.t(), energy, battery_kw).max(0.0)
        })
    }
}

/// The state `env` is in, as the DP prices moves from it: `ValueFunctions::regret` with
/// `V*_t(e)` looked up once for a whole grid of moves.
struct Here {
    energy: f64,
    /// `V*_t(e)`: the optimal move's cost to go.
    best: f64,
}

impl Here {
    fn new(values: &ValueFunctions, env: &Environment) -> Self {
        let energy = env.soc() * env.config().system.capacity_kwh;
        let best = values.best_step(env.t(), energy).cost;
        Self { energy, best }
    }

    /// The forecast day's `Q*_t(e, b) - V*_t(e)`, $, of the battery power `action` maps to
    /// (guard included).
    fn regret(&self, values: &ValueFunctions, env: &Environment, action: &[f64]) -> f64 {
        let battery_kw = env.battery_set_point(action);
        (values.cost_to_go(env.t(), self.energy, battery_kw) - self.best).max(0.0)
    }
}
