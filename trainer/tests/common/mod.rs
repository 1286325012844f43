//! What more than one of the trainer's test files measures.

use bess_core::Day;
use bess_core::Scenario;
use bess_core::env::EnvConfig;
use bess_core::optimum::{self, ValueFunctions};
use bess_core::policy::PolicyNet;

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
