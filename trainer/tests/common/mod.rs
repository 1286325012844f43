//! What more than one of the trainer's test files measures or trains on.
// Each test file that includes this module uses a part of it.
#![allow(dead_code)]

use bess_core::Day;
use bess_core::Scenario;
use bess_core::env::EnvConfig;
use bess_core::optimum::{self, ValueFunctions};
use bess_core::policy::PolicyNet;
use bess_core::{Distribution, NoiseModel};
use bess_trainer::agent::AgentConfig;
use bess_trainer::training::{TrainRequest, TrainingDays};
use std::path::Path;

/// The paper's NSW day as shipped (`data/2023-06-13/NSW.csv`).
pub fn nsw_day() -> Day {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/2023-06-13/NSW.csv");
    Day::from_csv_str(&std::fs::read_to_string(&path).unwrap(), "NSW.csv").unwrap()
}

/// Training on the NSW day with uniform noise (envelope 0.1), validated on the same day with
/// real tariffs; what the tests vary are the arguments.
pub fn nsw_request(
    env: EnvConfig,
    agent: AgentConfig,
    eval_every: u64,
    validation_days: u64,
    select_best_checkpoint: bool,
) -> TrainRequest<'static> {
    let noise = NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
    TrainRequest {
        region: "NSW",
        distribution: "uniform".into(),
        envelope: 0.1,
        days: TrainingDays::Profile {
            nominal: nsw_day(),
            noise,
        },
        validation_nominals: vec![nsw_day()],
        validation_noise: noise,
        env,
        agent,
        eval_every,
        validation_days,
        validation_tariff_families: false,
        select_best_checkpoint,
        select_on_pooled_gap: false,
        command: "test".into(),
        init: None,
    }
}

/// The mean squared distance of `net`'s action from the optimum's, along the optimal path of
/// the noise-free `day`: how closely a policy follows the imitation term's oracle.
pub fn distance_from_optimum(net: &PolicyNet, env: &EnvConfig, day: &Day) -> f64 {
    let values = ValueFunctions::new(&env.system, day).unwrap();
    let path = optimum::solve(&env.system, day).unwrap().energy_kwh;
    let scenario = Scenario::from_realised(day.clone());
    let mut total = 0.0;
    for (t, &energy) in path[..day.len()].iter().enumerate() {
        let soc = energy / env.system.capacity_kwh;
        let obs = bess_core::observation::observe(env, &scenario, t, soc);
        let target = env
            .battery_action(values.best_step(t, energy).battery_kw)
            .unwrap();
        total += (net.act(obs.as_slice())[0] - target).powi(2);
    }
    total / day.len() as f64
}
