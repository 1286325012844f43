//! The native side of the simulator: AEMO import, evaluation, training of the learned policies (SAC, DDPG, TD3, PPO, A2C) and benchmarks.
//! Everything that touches files or clocks lives here, never in `bess-core`.

pub mod adam;
pub mod aemo;
pub mod agent;
pub mod battery_value;
pub mod bench;
pub mod day_replay;
pub mod dense;
pub mod ensemble;
pub mod evaluation;
pub mod kernels;
pub mod nn;
pub mod optim;
pub mod ppo;
pub mod ppo_hand;
pub mod priorities;
pub mod profiles;
pub mod report;
pub mod sac;
pub mod sac_hand;
pub mod sweep;
pub mod td3;
pub mod td3_hand;
pub mod training;
