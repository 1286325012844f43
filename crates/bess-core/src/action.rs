//! The action mapping of SPEC §3: the agent's `[-1, 1]^n` to kW set points, with the action
//! headroom and the optional `SocGuard`, before the safety layer. `EnvConfig::set_points` is the
//! one mapping: the environment's `step` (training) and `LearnedPolicy` (evaluation, the page) both
//! call it.

use crate::config::SystemConfig;
use crate::env::EnvConfig;
use crate::scenario::{Day, Scenario};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionMode {
    /// `[p_g, p_b]` from `[-1, 1]^2` (paper eq. (18)).
    Paper,
    /// `p_b` alone from `[-1, 1]`; the grid is proposed as `R - p_b`.
    #[default]
    Battery,
}

impl ActionMode {
    pub fn action_len(self) -> usize {
        match self {
            ActionMode::Paper => 2,
            ActionMode::Battery => 1,
        }
    }
}

/// A limit on the agent's battery set point, applied in the action mapping, before the safety
/// layer (a "shield" in the sense of Alshiekh et al., "Safe Reinforcement Learning via
/// Shielding", AAAI 2018). The safety layer keeps SOC inside the hard limits whatever the
/// action; the guard is for the soft window and the day's-end target, which the SPEC leaves to
/// the solver.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SocGuard {
    /// SPEC §3 as written: the agent's battery power is only held to the power limit.
    #[default]
    Off,
    /// The battery set point is held to what keeps the SOC after the interval inside the soft
    /// window and no lower than what still reaches the day's-end target by charging at full
    /// power in every interval left, within the grid limit at the forecast demand
    /// (`SystemConfig::guarded_battery_range`). The same limits the price rule keeps
    /// (`baselines::PriceRule`), and the optimum's constraints. Like the agent, it knows only
    /// the forecast ahead: realised demand far above it can still leave a day short.
    WindowAndTarget,
}

/// Largest `action_headroom` accepted: beyond it more than half of the agent's range would be
/// flat at full power, where the critic gives the actor no gradient.
pub const ACTION_HEADROOM_MAX: f64 = 2.0;

impl EnvConfig {
    /// The agent's `action` at interval `t` of `scenario`, from `soc`, as kW set points
    /// `(p_g, p_b)` for the safety layer: `map_action` with this config's headroom and guard.
    /// `reach` is `ChargeReach::new(&self.system, &scenario.nominal)`, built once a day. The
    /// environment's `step` and `LearnedPolicy` both call this, so training and inference map
    /// actions alike.
    #[inline]
    pub fn set_points(
        &self,
        scenario: &Scenario,
        reach: &ChargeReach,
        t: usize,
        soc: f64,
        action: &[f64],
    ) -> (f64, f64) {
        let system = &self.system;
        let battery_range = match self.soc_guard {
            SocGuard::Off => (-system.battery_power_kw, system.battery_power_kw),
            SocGuard::WindowAndTarget => {
                system.guarded_battery_range(soc, scenario.dt_h(), reach.after(t))
            }
        };
        map_action(
            self.action_mode,
            system,
            scenario.realised.required_kw(t),
            action,
            self.action_headroom,
            battery_range,
        )
    }
}

impl EnvConfig {
    /// The battery-mode action that asks for `battery_kw` (discharge > 0): `map_action`'s
    /// scaling undone, before the guard, so a target set point (an imitation label) is in the
    /// agent's units. `None` in the paper's action mode, whose grid action has no such target.
    pub fn battery_action(&self, battery_kw: f64) -> Option<f64> {
        match self.action_mode {
            ActionMode::Paper => None,
            ActionMode::Battery => Some(
                (battery_kw / (self.system.battery_power_kw * self.action_headroom))
                    .clamp(-1.0, 1.0),
            ),
        }
    }
}

/// What the SOC guard needs to know of a day, worked out once: for every interval, the SOC
/// that charging at full power in the intervals after it can add, within the grid limit at the
/// forecast demand (`SystemConfig::charge_reach`). The forecast, because an online controller
/// does not know the realised demand ahead.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChargeReach {
    after: Vec<f64>,
}

impl ChargeReach {
    pub fn new(system: &SystemConfig, forecast: &Day) -> Self {
        let len = forecast.len();
        let mut after = vec![0.0; len];
        for t in (0..len.saturating_sub(1)).rev() {
            after[t] = Self::interval(system, forecast, t + 1) + after[t + 1];
        }
        Self { after }
    }

    /// `after(t)` of the day without the table: summed in the table's order (from the day's
    /// end), so the two agree to the bit. For the observation (`EnvConfig::end_room`), which
    /// has no table at hand; at most a day of intervals a step.
    pub fn after_without_table(system: &SystemConfig, forecast: &Day, t: usize) -> f64 {
        (t + 1..forecast.len())
            .rev()
            .fold(0.0, |after, k| Self::interval(system, forecast, k) + after)
    }

    /// The SOC full-power charging adds in interval `k` at the forecast demand.
    #[inline]
    fn interval(system: &SystemConfig, forecast: &Day, k: usize) -> f64 {
        system.charge_reach(forecast.dt_h, forecast.required_kw(k))
    }

    /// The SOC that full-power charging in the intervals after `t` can add.
    #[inline]
    pub fn after(&self, t: usize) -> f64 {
        self.after[t]
    }
}

/// The agent's action in `[-1, 1]^n` (clamped to it) as kW set points: `(p_g, p_b)`. The
/// battery's is scaled by `headroom` (`EnvConfig::action_headroom`), saturates at the power
/// limit, so `|a| >= 1 / headroom` is full power, and is then held to `battery_range` (kW,
/// `lo <= hi`: the power limit, or the `SocGuard`'s range). All of this happens before the
/// battery mode proposes `p_g = R - p_b`, so the pair still balances and the safety layer's
/// counts keep meaning what the physics made it do.
#[inline]
pub fn map_action(
    mode: ActionMode,
    system: &SystemConfig,
    required_kw: f64,
    action: &[f64],
    headroom: f64,
    battery_range: (f64, f64),
) -> (f64, f64) {
    let battery_kw = |a: f64| {
        ((a.clamp(-1.0, 1.0) * headroom).clamp(-1.0, 1.0) * system.battery_power_kw)
            .clamp(battery_range.0, battery_range.1)
    };
    match mode {
        ActionMode::Paper => {
            let grid = (action[0].clamp(-1.0, 1.0) + 1.0) / 2.0 * system.grid_max_kw;
            (grid, battery_kw(action[1]))
        }
        ActionMode::Battery => {
            let battery = battery_kw(action[0]);
            (required_kw - battery, battery)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn headroom_reaches_full_power_early_and_saturates_there() {
        let system = SystemConfig::default();
        let required = 1800.0;
        for (a, headroom, expected_kw) in [
            (0.5, 1.0, 500.0),
            (1.0, 1.0, 1000.0),
            (0.5, 1.25, 625.0),
            (0.8, 1.25, 1000.0),
            (1.0, 1.25, 1000.0),
            (-0.9, 1.25, -1000.0),
            (-0.4, 1.25, -500.0),
            (3.0, 1.25, 1000.0),
        ] {
            for mode in [ActionMode::Battery, ActionMode::Paper] {
                let action = match mode {
                    ActionMode::Battery => vec![a],
                    ActionMode::Paper => vec![0.0, a],
                };
                let full_range = (-system.battery_power_kw, system.battery_power_kw);
                let (grid, battery) =
                    map_action(mode, &system, required, &action, headroom, full_range);
                assert!(
                    (battery - expected_kw).abs() < 1e-9,
                    "{mode:?} a = {a}, headroom {headroom}: {battery} kW"
                );
                if mode == ActionMode::Battery {
                    // The proposal still balances, so the safety layer has nothing to repair.
                    assert!((grid + battery - required).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn battery_action_is_the_mapping_undone() {
        let config = EnvConfig {
            action_headroom: 1.2,
            ..EnvConfig::default()
        };
        let full_range = (-1000.0, 1000.0);
        for kw in [-1000.0, -640.0, 0.0, 250.0, 999.0] {
            let a = config.battery_action(kw).unwrap();
            let (_, battery) = map_action(
                ActionMode::Battery,
                &config.system,
                1800.0,
                &[a],
                1.2,
                full_range,
            );
            assert!(
                (battery - kw).abs() < 1e-9,
                "{kw} kW -> a = {a} -> {battery} kW"
            );
        }
        let paper = EnvConfig {
            action_mode: ActionMode::Paper,
            ..EnvConfig::default()
        };
        assert_eq!(paper.battery_action(500.0), None);
    }
}
