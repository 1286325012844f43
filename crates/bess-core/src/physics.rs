//! The one physics step (SPEC §1 and §3): a proposed `(p_g, p_b)` passes the `SafetyLayer`,
//! the SOC moves and the interval's true cost is booked. The environment and every solver's
//! rollout (`solver::run_day`) call `simulate_interval`, so no second copy of the dynamics exists.

use crate::config::SystemConfig;
use crate::safety::{SafetyLayer, SafetyReport};
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};

/// One interval as it happened: realised inputs, the safety layer's work, SOC and true cost.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IntervalOutcome {
    pub t: usize,
    pub soc_before: f64,
    pub soc_after: f64,
    pub demand_kw: f64,
    pub pv_kw: f64,
    pub tariff: f64,
    pub battery_cost: f64,
    pub safety: SafetyReport,
    /// True money for the interval: `dt (p_g tariff~ + |p_b| battery_cost~)`, $.
    pub cost: f64,
}

/// The single physics step. `grid_kw`, `battery_kw` must be finite (callers check).
#[inline]
pub fn simulate_interval(
    system: &SystemConfig,
    scenario: &Scenario,
    t: usize,
    soc: f64,
    grid_kw: f64,
    battery_kw: f64,
) -> IntervalOutcome {
    let day = &scenario.realised;
    let dt = day.dt_h;
    let safety = SafetyLayer::new(system).apply(
        soc,
        dt,
        day.demand_kw[t],
        day.pv_kw[t],
        grid_kw,
        battery_kw,
    );
    // The clip in step 1 keeps SOC in [0, 1]; the clamp only removes round-off.
    let soc_after = system.next_soc(soc, safety.battery_kw, dt).clamp(0.0, 1.0);
    let cost =
        dt * (safety.grid_kw * day.tariff[t] + safety.battery_kw.abs() * day.battery_cost[t]);
    IntervalOutcome {
        t,
        soc_before: soc,
        soc_after,
        demand_kw: day.demand_kw[t],
        pv_kw: day.pv_kw[t],
        tariff: day.tariff[t],
        battery_cost: day.battery_cost[t],
        safety,
        cost,
    }
}
