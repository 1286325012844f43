//! The native side of the simulator: AEMO import, evaluation, SAC training and benchmarks.
//! Everything that touches files or clocks lives here, never in `bess-core`.

pub mod adam;
pub mod aemo;
pub mod battery_value;
pub mod bench;
pub mod evaluation;
pub mod kernels;
pub mod optim;
pub mod profiles;
pub mod report;
pub mod sac;
pub mod training;
