//! DDPG, TD3, PPO and A2C beside SAC: each learns on a deterministic day, each saved actor is
//! the inference side's forward pass, and the pieces that make each algorithm what it is (TD3's
//! target smoothing and delay, PPO's clipping, GAE) against values computed by hand.

use bess_core::baselines::GridOnly;
use bess_core::env::EnvConfig;
use bess_core::policy::{Algorithm, LearnedPolicy, PolicyManifest};
use bess_core::solver::run_day;
use bess_core::{Distribution, NoiseModel, Scenario};
use bess_trainer::agent::{Agent, AgentConfig};
use bess_trainer::nn::Transition;
use bess_trainer::ppo::{self, OnPolicyConfig};
use bess_trainer::td3::{self, Td3, Td3Config};
use bess_trainer::training;
use candle_core::{Device, Tensor, Var};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

mod common;

fn one_thread() {
    // SAFETY: tests in this file only read this variable; it is set before candle runs.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
}

/// `algorithm` with its defaults, `steps` long, seed 1.
fn config(algorithm: Algorithm, steps: u64) -> AgentConfig {
    match AgentConfig::defaults(algorithm) {
        AgentConfig::Sac(c) => AgentConfig::Sac(bess_trainer::sac::SacConfig {
            total_timesteps: steps,
            ..c
        }),
        AgentConfig::Td3(c) => AgentConfig::Td3(Td3Config {
            total_timesteps: steps,
            ..c
        }),
        AgentConfig::OnPolicy(c) => AgentConfig::OnPolicy(OnPolicyConfig {
            total_timesteps: steps,
            ..c
        }),
    }
}

// The paper's NSW day (`common::nsw_day`): the smoke tests train on it with uniform noise from a
// fixed seed and score one held-out realised day, so each run is deterministic. (A 24-hour toy
// day with two prices was tried first: within 10,000 steps DDPG and TD3 stayed idle there; and
// on the noise-free NSW day DDPG's seed 1 kept the SOC guard's "charge" policy for 20,000
// steps, where with noise it learns within 10,000.)

/// The environment of the shipped SAC recipe (and of the comparison): action headroom 1.2,
/// the SOC guard, no end-target margin.
fn recipe_env() -> EnvConfig {
    EnvConfig {
        action_headroom: 1.2,
        soc_guard: bess_core::env::SocGuard::WindowAndTarget,
        reward: bess_core::reward::RewardConfig {
            end_target_margin: 0.0,
            ..Default::default()
        },
        ..EnvConfig::default()
    }
}

/// Train on the NSW day (seeded), keeping the best checkpoint.
fn train_on_the_deterministic_day(agent: AgentConfig) -> training::TrainedPolicy {
    one_thread();
    let request = common::nsw_request(recipe_env(), agent, 1000, 1, true);
    training::train(request, &mut |_, _| {}).unwrap()
}

/// Train `algorithm` for `steps` on the NSW day and check that its deterministic policy
/// pays less than grid only there, ending at the target.
fn beats_grid_only(algorithm: Algorithm, steps: u64) {
    beats_grid_only_with(config(algorithm, steps));
}

fn beats_grid_only_with(agent: AgentConfig) {
    let algorithm = agent.algorithm();
    let env = recipe_env();
    let noise = NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
    let day = Scenario::sample(&common::nsw_day(), &noise, 1_000_000);
    let grid_only = run_day(&mut GridOnly, &day, &env.system)
        .unwrap()
        .total_cost();
    let trained = train_on_the_deterministic_day(agent);
    assert_eq!(trained.manifest.algorithm, algorithm);
    let net = trained.agent.policy_net().unwrap();
    let mut policy = LearnedPolicy::new(net, env.clone(), algorithm);
    let trace = run_day(&mut policy, &day, &env.system).unwrap();
    let (cost, end_soc) = (trace.total_cost(), trace.soc_end());
    assert!(
        cost < 0.99 * grid_only && end_soc >= 0.5 - 1e-9,
        "{algorithm:?}: {cost:.1} $ (end SOC {end_soc:.3}) against grid only's {grid_only:.1} $"
    );
}

#[test]
fn ddpg_beats_grid_only_after_a_short_training() {
    beats_grid_only(Algorithm::Ddpg, 10_000);
}

#[test]
fn td3_beats_grid_only_after_a_short_training() {
    beats_grid_only(Algorithm::Td3, 10_000);
}

/// `algorithm` on its hand-written update (`td3_hand.rs`, `ppo_hand.rs`), `steps` long, seed 1.
fn hand_written(algorithm: Algorithm, steps: u64) -> AgentConfig {
    match config(algorithm, steps) {
        AgentConfig::Td3(c) => AgentConfig::Td3(Td3Config {
            hand_written_update: true,
            ..c
        }),
        AgentConfig::OnPolicy(c) => AgentConfig::OnPolicy(OnPolicyConfig {
            hand_written_update: true,
            ..c
        }),
        AgentConfig::Sac(_) => unreachable!("SAC's is in tests/sac.rs"),
    }
}

#[test]
fn td3_and_ddpg_learn_on_the_hand_written_update_and_reproduce() {
    for algorithm in [Algorithm::Td3, Algorithm::Ddpg] {
        learns_and_reproduces_by_hand(algorithm, 10_000, 1_500);
    }
}

#[test]
fn ppo_and_a2c_learn_on_the_hand_written_update_and_reproduce() {
    learns_and_reproduces_by_hand(Algorithm::Ppo, 4_096, 4_096);
    learns_and_reproduces_by_hand(Algorithm::A2c, 20_000, 2_000);
}

/// Beats grid only after `steps` on the hand-written update; two runs of `short` steps have
/// the same weights, the manifest names the update, and the autograd update's run differs.
fn learns_and_reproduces_by_hand(algorithm: Algorithm, steps: u64, short: u64) {
    beats_grid_only_with(hand_written(algorithm, steps));
    let runs = [0, 1].map(|_| train_on_the_deterministic_day(hand_written(algorithm, short)));
    let settings = runs[0].manifest.training.settings.as_ref().unwrap();
    assert_eq!(
        settings["hand_written_update"], true,
        "the manifest names it"
    );
    let [first, again] = runs.each_ref().map(|r| r.agent.as_ref());
    assert!(first.weights_equal(again).unwrap());
    // Not the autograd update's weights (equal to rounding, not to the bit).
    let autograd = train_on_the_deterministic_day(config(algorithm, short));
    assert!(!autograd.agent.weights_equal(first).unwrap());
}

#[test]
fn ppo_beats_grid_only_after_a_short_training() {
    beats_grid_only(Algorithm::Ppo, 4_096);
}

#[test]
fn a2c_beats_grid_only_after_a_short_training() {
    beats_grid_only(Algorithm::A2c, 20_000);
}

fn random_observations(n: usize, len: usize, scale: f64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    (0..n)
        .map(|_| (0..len).map(|_| rng.random_range(-scale..scale)).collect())
        .collect()
}

#[test]
fn every_saved_actor_is_the_inference_forward_pass() {
    one_thread();
    let env = EnvConfig {
        obs_mode: bess_core::ObsMode::Forecast,
        ..EnvConfig::default()
    };
    for algorithm in Algorithm::ALL {
        let agent = config(algorithm, 1000).build(env.clone()).unwrap();
        // The file as written, read back through the manifest's network shape.
        let bytes = agent.to_safetensors(BTreeMap::new()).unwrap();
        let net =
            bess_core::policy::PolicyNet::from_safetensors(&bytes, &agent.network_shape(), "t")
                .unwrap();
        let mut clipped = 0;
        // Large observations too, so PPO's and A2C's means leave [-1, 1] and are clipped.
        for scale in [3.0, 3000.0] {
            let obs = random_observations(500, env.obs_len(), scale);
            let candle = agent.deterministic_actions(&obs).unwrap();
            for (o, c) in obs.iter().zip(&candle) {
                for (a, b) in net.act(o).iter().zip(c) {
                    assert!(
                        (a - f64::from(*b)).abs() <= 1e-5,
                        "{algorithm:?}: {a} vs {b}"
                    );
                    clipped += usize::from(a.abs() == 1.0);
                }
            }
        }
        if algorithm.squash() == "clip" {
            assert!(clipped > 0, "{algorithm:?}: the clip was never exercised");
        }
    }
}

#[test]
fn a_manifest_names_its_algorithm_and_refuses_another_squash() {
    let trained = train_on_the_deterministic_day(config(Algorithm::Ppo, 2048));
    let json = serde_json::to_string(&trained.manifest).unwrap();
    assert!(json.contains("\"algorithm\":\"ppo\""));
    assert!(json.contains("\"squash\":\"clip\""));
    let back = PolicyManifest::from_json(&json, "ppo.json").unwrap();
    assert_eq!(back.algorithm, Algorithm::Ppo);
    let lying = json.replace("\"squash\":\"clip\"", "\"squash\":\"tanh\"");
    let e = PolicyManifest::from_json(&lying, "ppo.json")
        .unwrap_err()
        .to_string();
    assert!(e.contains("ppo.json") && e.contains("PPO's `clip`"), "{e}");
    // A SAC manifest does not carry the field: every file before the comparison reads as SAC.
    let sac = train_on_the_deterministic_day(config(Algorithm::Sac, 600));
    let sac_json = serde_json::to_string(&sac.manifest).unwrap();
    assert!(!sac_json.contains("\"algorithm\""));
    assert_eq!(
        PolicyManifest::from_json(&sac_json, "s").unwrap().algorithm,
        Algorithm::Sac
    );
}

fn tensor(values: &[f32]) -> Tensor {
    Tensor::from_vec(values.to_vec(), (values.len(), 1), &Device::Cpu).unwrap()
}

fn column(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn target_smoothing_is_clipped_noise_then_a_clipped_action() {
    let mu = tensor(&[0.9, -0.2, 0.0, -0.7]);
    let eps = tensor(&[3.0, -1.0, 10.0, -0.5]);
    // sigma eps = [0.6, -0.2, 2.0, -0.1], clipped to +-0.5: [0.5, -0.2, 0.5, -0.1];
    // mu + that = [1.4, -0.4, 0.5, -0.8], clipped to [-1, 1].
    let smoothed = td3::smoothed_target_action(&mu, &eps, &Td3Config::td3()).unwrap();
    let expected = [1.0, -0.4, 0.5, -0.8];
    for (a, b) in column(&smoothed).iter().zip(expected) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    // DDPG: no smoothing.
    let plain = td3::smoothed_target_action(&mu, &eps, &Td3Config::ddpg()).unwrap();
    assert_eq!(column(&plain), column(&mu));
}

fn weights(agent: &dyn Agent, name: &str) -> Vec<f32> {
    agent.params().vars[name]
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}

#[test]
fn td3_updates_actor_and_targets_every_second_critic_update() {
    for hand_written_update in [false, true] {
        delayed_updates(hand_written_update);
    }
}

fn delayed_updates(hand_written_update: bool) {
    one_thread();
    let env = EnvConfig::default();
    let config = Td3Config {
        batch_size: 8,
        learning_starts: 0,
        hand_written_update,
        ..Td3Config::td3()
    };
    let mut agent = Td3::new(config, env.clone()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let obs = random_observations(16, env.obs_len(), 1.0);
    for pair in obs.windows(2) {
        let action = [rng.random_range(-1.0..1.0)];
        agent
            .observe(&[Transition {
                obs: &pair[0],
                action: &action,
                demo_action: &[0.0],
                demo_regrets: &[],
                reward: rng.random_range(-1.0..1.0),
                next_obs: &pair[1],
                terminated: false,
            }])
            .unwrap();
    }
    let watched = [
        "actor.fc1.weight",
        "actor_target.fc1.weight",
        "qf1_target.fc1.weight",
        "qf2.fc1.weight",
    ];
    let snapshot = |agent: &Td3| watched.map(|name| weights(agent, name));
    let mut before = snapshot(&agent);
    for update in 1..=4u64 {
        let losses = agent.update(update, &obs).unwrap().unwrap();
        let after = snapshot(&agent);
        let changed = watched.map(|name| {
            let k = watched.iter().position(|w| *w == name).unwrap();
            before[k] != after[k]
        });
        let actor_turn = update % 2 == 0;
        assert!(changed[3], "update {update}: the critics learn every time");
        assert_eq!(changed[0], actor_turn, "update {update}: actor");
        assert_eq!(changed[1], actor_turn, "update {update}: actor target");
        assert_eq!(changed[2], actor_turn, "update {update}: critic target");
        assert_eq!(losses.actor.is_some(), actor_turn);
        before = after;
    }
}

#[test]
fn ppo_clips_the_ratio_where_the_papers_objective_says() {
    // Ratios e^0.5 and e^-0.5, each with advantage +1 and -1.
    let old = tensor(&[0.0, 0.0, 0.0, 0.0]);
    let new = Var::from_tensor(&tensor(&[0.5, -0.5, 0.5, -0.5])).unwrap();
    let adv = tensor(&[1.0, 1.0, -1.0, -1.0]);
    let loss = ppo::policy_loss(new.as_tensor(), &old, &adv, Some(0.2)).unwrap();
    let (up, down) = (0.5f32.exp(), (-0.5f32).exp());
    // max(-A r, -A clip(r, 0.8, 1.2)) row by row.
    let rows = [
        (-up).max(-1.2),   // A > 0, r > 1 + eps: clipped at 1.2
        (-down).max(-0.8), // A > 0, r < 1 - eps: unclipped (the pessimistic side)
        up.max(1.2),       // A < 0, r > 1 + eps: unclipped
        down.max(0.8),     // A < 0, r < 1 - eps: clipped at 0.8
    ];
    let expected = rows.iter().sum::<f32>() / 4.0;
    let got: f32 = loss.to_scalar().unwrap();
    assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
    // Where the clip binds, no gradient reaches the log-probability.
    let grads = loss.backward().unwrap();
    let g = column(grads.get(new.as_tensor()).unwrap());
    assert_eq!((g[0], g[3]), (0.0, 0.0));
    assert!(
        (g[1] - (-down / 4.0)).abs() < 1e-6 && (g[2] - up / 4.0).abs() < 1e-6,
        "{g:?}"
    );
    // A2C: -mean(A log pi).
    let a2c = ppo::policy_loss(new.as_tensor(), &old, &adv, None).unwrap();
    let a2c: f32 = a2c.to_scalar().unwrap();
    assert!((a2c - (-(0.5 - 0.5 - 0.5 + 0.5) / 4.0)).abs() < 1e-7);
}

#[test]
fn gae_matches_a_hand_computation() {
    // Two environments, three steps; the first ends its episode at step 1.
    let rewards = vec![vec![1.0, 0.5], vec![2.0, 0.0], vec![-1.0, 1.0]];
    let values = vec![vec![0.5, 0.2], vec![1.0, 0.1], vec![0.3, 0.4]];
    let dones = vec![vec![false, false], vec![true, false], vec![false, false]];
    let last = [0.7, 0.9];
    let (gamma, lambda) = (0.9, 0.8);
    let (adv, ret) = ppo::gae(&rewards, &values, &dones, &last, gamma, lambda);
    // Environment 0, backwards: t=2 bootstraps from 0.7; t=1 is terminal; t=0 from V(s_1).
    let d2 = -1.0 + 0.9 * 0.7 - 0.3;
    let d1 = 2.0 - 1.0;
    let d0 = 1.0 + 0.9 * 1.0 - 0.5;
    let a0 = [d0 + 0.72 * d1, d1, d2];
    // Environment 1: no episode end.
    let e2 = 1.0 + 0.9 * 0.9 - 0.4;
    let e1 = 0.0 + 0.9 * 0.4 - 0.1;
    let e0 = 0.5 + 0.9 * 0.1 - 0.2;
    let a1 = [e0 + 0.72 * (e1 + 0.72 * e2), e1 + 0.72 * e2, e2];
    for t in 0..3 {
        assert!((adv[t][0] - a0[t]).abs() < 1e-12, "env 0, t {t}");
        assert!((adv[t][1] - a1[t]).abs() < 1e-12, "env 1, t {t}");
        assert!((ret[t][0] - (a0[t] + values[t][0])).abs() < 1e-12);
    }
}

#[test]
fn imitation_pulls_ppos_mean_toward_the_forecast_days_optimum() {
    // With `demo_weight` PPO's policy loss carries the squared distance of the Gaussian's mean
    // from the DP's action at the same state, as SAC's does (`tests/sac.rs`). Measured along
    // the optimal path of the noise-free day, the mean trained with it must sit far closer to
    // the optimum's actions than the same seed's without it, after the same short run.
    let (env, day) = (recipe_env(), common::nsw_day());
    let distance = |demo_weight: f64| {
        let agent = AgentConfig::OnPolicy(OnPolicyConfig {
            total_timesteps: 4096,
            demo_weight,
            ..OnPolicyConfig::ppo()
        });
        let trained = train_on_the_deterministic_day(agent);
        common::distance_from_optimum(&trained.agent.policy_net().unwrap(), &env, &day)
    };
    let (plain, guided) = (distance(0.0), distance(5.0));
    assert!(
        guided < 0.5 * plain,
        "mean squared distance from the optimum's actions: {guided} with imitation, {plain} without"
    );
}
