//! The reward modes of SPEC §3: the paper's log cost, the linear cost, and the project's
//! savings reward; each split into its terms so logs and the page can show what drove it.

use crate::config::ConfigError;
use crate::env::EnvConfig;
use crate::observation::POWER_SCALE_KW;
use crate::physics::IntervalOutcome;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardMode {
    /// `-ln(C + 1e-3) - penalties` (paper eqs. (21)–(24)).
    Paper,
    /// `-cost / cost_scale - penalties`, day's-end term at the last interval only.
    Linear,
    /// As `Linear`, less the action-independent `dt R~ tariff~` (what the grid alone would
    /// charge for the interval): only what the battery changes is left. A term that no action
    /// can change leaves the optimal policy as it is, but removes the demand noise that
    /// otherwise dominates the reward's variance. The project's own addition (ARCHITECTURE.md).
    #[default]
    Savings,
}

/// Reward weights; `Default` holds SPEC §3's values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// `alpha_g`, `alpha_b`: cost weights on normalised powers (paper mode).
    pub alpha_grid: f64,
    pub alpha_battery: f64,
    /// `a_s`: soft-window penalty weight.
    pub weight_soc_window: f64,
    /// `a_l`: end-SOC penalty weight (paper mode: every step).
    pub weight_end_soc: f64,
    /// `a_p`: weight on the action's power imbalance (MW).
    pub weight_imbalance: f64,
    /// `eta`: SOC penalty slope.
    pub soc_penalty_slope: f64,
    /// Floor inside the paper's log, $.
    pub log_floor: f64,
    /// Linear mode: $ per unit of reward.
    pub cost_scale: f64,
    /// Linear mode: the day's-end shortfall is charged at this many times its buy-back value
    /// at the day's highest realised tariff (SPEC §3 asks for at least 2× the buy-back value).
    pub end_shortfall_multiple: f64,
    /// Linear and savings modes: the end term counts the shortfall below `soc_end_target +
    /// end_target_margin`. A learned policy lands near its target, not on it; without the
    /// margin SAC ended at 0.494–0.499 on every day, just short of the SPEC's 0.5.
    pub end_target_margin: f64,
    /// Linear and savings modes: the soft-window penalty counts SOC outside `[soc_soft_min +
    /// soc_window_margin, soc_soft_max - soc_window_margin]`. For the same reason as the end
    /// margin: a policy aiming at the window's edge crosses it slightly on some days (0.801 on
    /// a traced VIC day, 0.8077 at worst in SA), and the SPEC counts every such interval as a
    /// violation. Off (0) in the shipped policies: policies/EXPERIMENTS.md has the trade-off.
    pub soc_window_margin: f64,
    /// Linear and savings modes: divide the money terms by the day's scale, the forecast
    /// tariff's range over `REFERENCE_SPREAD` (at least `MIN_SPREAD`), so a spike day and a
    /// flat day weigh alike in the critic's regression. The scale is fixed at reset from the
    /// forecast, which the forecast observation shows, so each day's best policy is unchanged.
    /// Off in SPEC §3 and in the paper's-setting policies (absent from their manifests).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub per_day_scale: bool,
}

/// `per_day_scale`: the tariff range ($/kWh) that counts as scale 1, and the least range.
pub const REFERENCE_SPREAD: f64 = 0.25;
pub const MIN_SPREAD: f64 = 0.05;

/// The divisor of a day's money terms (1 unless `per_day_scale`).
pub fn day_scale(config: &RewardConfig, forecast_tariff: &[f64]) -> f64 {
    if !config.per_day_scale {
        return 1.0;
    }
    let hi = forecast_tariff
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    let lo = forecast_tariff
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    (hi - lo).max(MIN_SPREAD) / REFERENCE_SPREAD
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            alpha_grid: 100.0,
            alpha_battery: 100.0,
            weight_soc_window: 1.5,
            weight_end_soc: 1.5,
            weight_imbalance: 500.0,
            soc_penalty_slope: 10.0,
            log_floor: 1e-3,
            cost_scale: 100.0,
            end_shortfall_multiple: 2.0,
            end_target_margin: 0.01,
            soc_window_margin: 0.0,
            per_day_scale: false,
        }
    }
}

impl RewardConfig {
    /// Every weight must be a finite number >= 0, and the scales and the log floor > 0: a zero
    /// `cost_scale` would make every reward infinite, a negative weight would pay for a violation.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let fields = [
            ("reward.alpha_grid", self.alpha_grid, false),
            ("reward.alpha_battery", self.alpha_battery, false),
            ("reward.weight_soc_window", self.weight_soc_window, false),
            ("reward.weight_end_soc", self.weight_end_soc, false),
            ("reward.weight_imbalance", self.weight_imbalance, false),
            ("reward.soc_penalty_slope", self.soc_penalty_slope, false),
            ("reward.log_floor", self.log_floor, true),
            ("reward.cost_scale", self.cost_scale, true),
            (
                "reward.end_shortfall_multiple",
                self.end_shortfall_multiple,
                false,
            ),
            ("reward.end_target_margin", self.end_target_margin, false),
            ("reward.soc_window_margin", self.soc_window_margin, false),
        ];
        for (field, value, positive) in fields {
            let ok = value.is_finite() && if positive { value > 0.0 } else { value >= 0.0 };
            if !ok {
                return Err(ConfigError {
                    field,
                    value,
                    reason: if positive {
                        "must be a finite number > 0"
                    } else {
                        "must be a finite number >= 0"
                    },
                });
            }
        }
        // The margins are shares of the SOC range: past these bounds no battery's target or
        // window is left (a window margin above 0.5 inverts every window).
        for (field, value, max, reason) in [
            (
                "reward.end_target_margin",
                self.end_target_margin,
                1.0,
                "must be at most 1 (the end target plus it is an SOC)",
            ),
            (
                "reward.soc_window_margin",
                self.soc_window_margin,
                0.5,
                "must be at most 0.5 (it narrows the window from both sides)",
            ),
        ] {
            if value > max {
                return Err(ConfigError {
                    field,
                    value,
                    reason,
                });
            }
        }
        Ok(())
    }
}

/// Reward split into its terms, so training logs and the page can show what drove it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardTerms {
    /// `-ln(C + floor)` (paper) or `-cost / cost_scale` (linear).
    pub cost_term: f64,
    pub soc_window_penalty: f64,
    pub end_soc_penalty: f64,
    pub imbalance_penalty: f64,
    pub total: f64,
}

/// The reward of one step (SPEC §3) for `config`'s mode. `dt_h` is the day's interval length,
/// `tariff_max` its highest realised tariff (the linear modes price an end shortfall at it),
/// `imbalance_mw` the mapped action's power imbalance before any clipping (the paper's `P_bl`),
/// `terminated` whether this step ended the day (the linear modes' end term).
pub fn reward(
    config: &EnvConfig,
    dt_h: f64,
    (tariff_max, scale): (f64, f64),
    outcome: &IntervalOutcome,
    imbalance_mw: f64,
    terminated: bool,
) -> RewardTerms {
    let w = &config.reward;
    let system = &config.system;
    let soc = outcome.soc_after;
    let margin = match config.reward_mode {
        RewardMode::Paper => 0.0,
        RewardMode::Linear | RewardMode::Savings => w.soc_window_margin,
    };
    let window = w.soc_penalty_slope
        * ((system.soc_soft_min + margin - soc).max(0.0)
            + (soc - (system.soc_soft_max - margin)).max(0.0));
    let imbalance_penalty = w.weight_imbalance * imbalance_mw;
    let (cost_term, end_soc_penalty) = match config.reward_mode {
        RewardMode::Paper => {
            let dt = dt_h;
            let weighted = dt
                * (w.alpha_grid * outcome.safety.grid_kw / POWER_SCALE_KW * outcome.tariff
                    + w.alpha_battery * outcome.safety.battery_kw.abs() / POWER_SCALE_KW
                        * outcome.battery_cost);
            let end = w.soc_penalty_slope * (system.soc_end_target - soc).max(0.0);
            (
                -libm::log(weighted.max(0.0) + w.log_floor),
                w.weight_end_soc * end,
            )
        }
        RewardMode::Linear | RewardMode::Savings => {
            let end = if terminated {
                let price = tariff_max.max(0.0);
                let shortfall_kwh = (system.soc_end_target + w.end_target_margin - soc).max(0.0)
                    * system.capacity_kwh
                    / system.eta_charge;
                w.end_shortfall_multiple * shortfall_kwh * price / w.cost_scale
            } else {
                0.0
            };
            let baseline = match config.reward_mode {
                RewardMode::Savings => dt_h * outcome.safety.required_kw * outcome.tariff,
                _ => 0.0,
            };
            (
                -(outcome.cost - baseline) / w.cost_scale / scale,
                end / scale,
            )
        }
    };
    let soc_window_penalty = w.weight_soc_window * window;
    RewardTerms {
        cost_term,
        soc_window_penalty,
        end_soc_penalty,
        imbalance_penalty,
        total: cost_term - soc_window_penalty - end_soc_penalty - imbalance_penalty,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_margin_moves_the_penalty_inside_the_window_for_linear_rewards_only() {
        let soc_after = 0.797; // inside the SPEC window, inside its last 0.005
        let penalty = |mode: RewardMode, margin: f64| {
            let config = EnvConfig {
                reward_mode: mode,
                reward: RewardConfig {
                    soc_window_margin: margin,
                    ..Default::default()
                },
                ..EnvConfig::default()
            };
            let outcome = IntervalOutcome {
                soc_after,
                ..Default::default()
            };
            reward(&config, 0.5, (0.3, 1.0), &outcome, 0.0, false).soc_window_penalty
        };
        assert_eq!(penalty(RewardMode::Savings, 0.0), 0.0);
        let expected = 1.5 * 10.0 * (soc_after - 0.795);
        for mode in [RewardMode::Savings, RewardMode::Linear] {
            assert!((penalty(mode, 0.005) - expected).abs() < 1e-12);
        }
        assert_eq!(penalty(RewardMode::Paper, 0.005), 0.0);
    }

    #[test]
    fn the_per_day_scale_is_the_forecast_range_over_the_reference() {
        let on = RewardConfig {
            per_day_scale: true,
            ..RewardConfig::default()
        };
        assert_eq!(day_scale(&RewardConfig::default(), &[0.0, 5.0]), 1.0);
        assert_eq!(day_scale(&on, &[0.1, 0.6, 0.35]), 0.5 / REFERENCE_SPREAD);
        assert_eq!(day_scale(&on, &[0.2; 4]), MIN_SPREAD / REFERENCE_SPREAD);
    }
}
