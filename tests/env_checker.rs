//! Gymnasium's `env_checker`, ported: for every observation, action and reward mode, on every
//! shipped region and every distribution, the environment must be reproducible, bounded and
//! honest about time.

use bess_core::env::{
    ActionMode, EnvConfig, EnvError, Environment, ObsMode, RewardMode, observation_bounds,
};
use bess_core::{Distribution, NoiseModel};
use bess_tests::{REGIONS, profile};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn all_configs() -> Vec<EnvConfig> {
    let mut configs = Vec::new();
    for obs_mode in [ObsMode::Unc, ObsMode::Entropy, ObsMode::Forecast] {
        for action_mode in [ActionMode::Paper, ActionMode::Battery] {
            for reward_mode in [RewardMode::Paper, RewardMode::Linear, RewardMode::Savings] {
                // The optional features together (each adds numbers at the end): every mode
                // with none and with all, at no more runs.
                for extras in [false, true] {
                    configs.push(EnvConfig {
                        obs_mode,
                        action_mode,
                        reward_mode,
                        time_left: extras,
                        soc_room: extras,
                        end_room: extras,
                        ..EnvConfig::default()
                    });
                }
            }
        }
    }
    configs
}

/// Roll out a whole day with random actions from `action_seed`; returns (obs, reward, info) per step.
fn rollout(
    env: &mut Environment,
    seed: Option<u64>,
    action_seed: u64,
) -> Vec<(Vec<f64>, f64, String)> {
    let (obs, _) = env.reset(seed);
    let mut out = vec![(obs.as_slice().to_vec(), 0.0, String::new())];
    let mut rng = ChaCha8Rng::seed_from_u64(action_seed);
    loop {
        let action: Vec<f64> = (0..env.action_len())
            .map(|_| rng.random_range(-1.2..1.2))
            .collect();
        let step = env.step(&action).unwrap();
        out.push((
            step.obs.as_slice().to_vec(),
            step.reward,
            format!("{:?}", step.info),
        ));
        if step.terminated {
            return out;
        }
    }
}

#[test]
fn every_mode_is_deterministic_bounded_and_terminates() {
    for config in all_configs() {
        for region in REGIONS {
            for dist in Distribution::ALL {
                let noise = NoiseModel::new(dist, 0.1).unwrap();
                let mut env = Environment::new(config.clone(), profile(region), noise).unwrap();
                let label = format!(
                    "{region}/{dist:?}/{:?}/{:?}/{:?}/time left, SOC and end room {}",
                    config.obs_mode, config.action_mode, config.reward_mode, config.time_left
                );

                // Same seed, same actions: identical observations, rewards and info.
                let a = rollout(&mut env, Some(5), 1);
                let b = rollout(&mut env, Some(5), 1);
                assert_eq!(a, b, "{label}: same seed must replay exactly");
                assert_eq!(a.len(), 49, "{label}: 48 steps then terminated");

                // A new seed gives a new day (unless there is no noise).
                let day5 = env.scenario().realised.clone();
                env.reset(Some(6));
                assert_eq!(
                    day5 == env.scenario().realised,
                    dist == Distribution::None,
                    "{label}: seed 6 vs 5"
                );

                // reset(None) continues the stream: the next day differs from the last one.
                env.reset(Some(6));
                let day6 = env.scenario().realised.clone();
                env.reset(None);
                assert_eq!(
                    day6 == env.scenario().realised,
                    dist == Distribution::None,
                    "{label}: reset(None)"
                );

                let (low, high) = observation_bounds(&config);
                for (obs, reward, _) in &a {
                    assert_eq!(obs.len(), config.obs_len(), "{label}");
                    for (k, x) in obs.iter().enumerate() {
                        assert!(
                            x.is_finite() && *x >= low[k] && *x <= high[k],
                            "{label}: obs[{k}] = {x} outside [{}, {}]",
                            low[k],
                            high[k]
                        );
                    }
                    assert!(reward.is_finite(), "{label}: reward {reward}");
                }
            }
        }
    }
}

#[test]
fn first_step_is_not_truncated_and_stepping_past_the_end_is_an_error() {
    for config in all_configs() {
        let mut env = Environment::new(config, profile("SA"), NoiseModel::default()).unwrap();
        env.reset(Some(1));
        let zero = vec![0.0; env.action_len()];
        let first = env.step(&zero).unwrap();
        assert!(!first.truncated && !first.terminated);
        for _ in 1..48 {
            let step = env.step(&zero).unwrap();
            assert!(!step.truncated);
        }
        assert_eq!(env.step(&zero).unwrap_err(), EnvError::EpisodeOver);
    }
}

#[test]
fn entropy_observation_is_constant_within_a_day_and_zero_without_noise() {
    let config = EnvConfig {
        obs_mode: ObsMode::Entropy,
        ..EnvConfig::default()
    };
    let mut env = Environment::new(config.clone(), profile("VIC"), NoiseModel::default()).unwrap();
    let (obs, info) = env.reset(Some(3));
    assert_eq!(&obs.as_slice()[4..8], &info.entropy_bits);
    assert!(
        info.entropy_bits
            .iter()
            .all(|h| *h > 2.0 && *h <= 10f64.log2()),
        "{:?}",
        info.entropy_bits
    );
    for _ in 0..10 {
        let step = env.step(&[0.3]).unwrap();
        assert_eq!(&step.obs.as_slice()[4..8], &info.entropy_bits);
    }
    let mut quiet = Environment::new(
        config,
        profile("VIC"),
        NoiseModel::new(Distribution::None, 0.1).unwrap(),
    )
    .unwrap();
    assert_eq!(quiet.reset(Some(3)).1.entropy_bits, [0.0; 4]);
}

#[test]
fn every_safety_correction_is_reported_in_info() {
    // Paper action mode with random actions: the layer must fire, and info must say how.
    let config = EnvConfig {
        action_mode: ActionMode::Paper,
        ..EnvConfig::default()
    };
    let mut env = Environment::new(config, profile("NSW"), NoiseModel::default()).unwrap();
    env.reset(Some(9));
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (mut clipped, mut rescaled, mut repaired) = (0, 0, 0);
    for _ in 0..48 {
        let step = env
            .step(&[rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5)])
            .unwrap();
        let s = step.info.outcome.safety;
        assert_eq!(s.proposed_grid_kw, step.info.mapped_grid_kw);
        assert_eq!(s.proposed_battery_kw, step.info.mapped_battery_kw);
        let changed = (s.grid_kw, s.battery_kw) != (s.proposed_grid_kw, s.proposed_battery_kw);
        assert_eq!(changed, s.corrections.any(), "{s:?}");
        clipped += usize::from(s.corrections.clipped);
        rescaled += usize::from(s.corrections.rescale_kappa.is_some());
        repaired += usize::from(s.corrections.repaired);
    }
    assert!(
        clipped > 0 && rescaled > 0 && repaired > 0,
        "clip {clipped}, rescale {rescaled}, repair {repaired}"
    );
}
