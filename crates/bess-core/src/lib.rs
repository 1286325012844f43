//! The battery-storage district model of `SPEC.md`: one day of AEMO prices and demand
//! (`scenario`), seeded uncertainty (`uncertainty`), the Gymnasium-style environment with its
//! physics safety layer (`env`, `safety`), every solver behind one interface (`solver`,
//! `optimum`, `baselines`) and the reported figures (`metrics`).
//!
//! Invariants: no I/O, no threads, no clocks (callers time things), no platform RNG; every
//! transcendental function goes through `libm` so native and wasm runs agree bit for bit.

pub mod action;
pub mod baselines;
pub mod calendar;
pub mod config;
pub mod env;
pub mod evaluation;
pub mod forecast;
pub mod metrics;
pub mod observation;
pub mod optimum;
pub mod physics;
pub mod policy;
pub mod reward;
pub mod safety;
pub mod scenario;
pub mod schedules;
pub mod solver;
pub mod tariffs;
pub mod uncertainty;

pub use config::SystemConfig;
pub use env::{ActionMode, EnvConfig, Environment, ObsMode, RewardMode};
pub use evaluation::{Evaluation, ScoredDay, SolverDay};
pub use scenario::{Day, Scenario};
pub use solver::{Controller, DayTrace, SetPoint, Solver, run_day};
pub use uncertainty::{Distribution, NoiseModel};
