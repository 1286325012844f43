//! The physical system: battery, grid connection and SOC limits (SPEC §1).

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Usable battery energy, kWh (SPEC §1, paper Table IV).
pub const CAPACITY_KWH: f64 = 20_000.0;
/// Battery power limit in either direction, kW (paper Table IV).
pub const BATTERY_POWER_KW: f64 = 1_000.0;
/// Grid import limit, kW; export is not allowed (paper Table IV).
pub const GRID_MAX_KW: f64 = 5_000.0;
/// Initial state of charge (paper Table IV).
pub const SOC_INITIAL: f64 = 0.8;
/// Charge and discharge efficiency (SPEC §1: the paper gives none; 1.0 reproduces it).
pub const EFFICIENCY: f64 = 0.95;
/// Soft SOC window: a step ending outside it is a "SOC violation" (SPEC §1).
pub const SOC_SOFT_MIN: f64 = 0.2;
pub const SOC_SOFT_MAX: f64 = 0.8;
/// Day's-end SOC target (SPEC §1).
pub const SOC_END_TARGET: f64 = 0.5;
/// Tolerance on SOC comparisons, so that a schedule resting exactly on a limit is not counted
/// as breaking it because of floating-point round-off in the SOC recursion.
pub const SOC_TOLERANCE: f64 = 1e-7;

/// Battery and grid parameters. `Default` is the only source of the SPEC's values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SystemConfig {
    /// Usable energy `E`, kWh. Must be > 0.
    pub capacity_kwh: f64,
    /// `|p_b|` limit, kW. Must be >= 0.
    pub battery_power_kw: f64,
    /// `p_g` limit (import only), kW. Must be >= 0.
    pub grid_max_kw: f64,
    /// SOC at the start of the day, in [0, 1].
    pub soc_initial: f64,
    /// Charge efficiency `eta_c`, in (0, 1].
    pub eta_charge: f64,
    /// Discharge efficiency `eta_d`, in (0, 1].
    pub eta_discharge: f64,
    /// Soft SOC window, `0 <= soc_soft_min <= soc_soft_max <= 1`.
    pub soc_soft_min: f64,
    pub soc_soft_max: f64,
    /// Day's-end target, in [0, 1].
    pub soc_end_target: f64,
}

impl Default for SystemConfig {
    fn default() -> Self {
        Self {
            capacity_kwh: CAPACITY_KWH,
            battery_power_kw: BATTERY_POWER_KW,
            grid_max_kw: GRID_MAX_KW,
            soc_initial: SOC_INITIAL,
            eta_charge: EFFICIENCY,
            eta_discharge: EFFICIENCY,
            soc_soft_min: SOC_SOFT_MIN,
            soc_soft_max: SOC_SOFT_MAX,
            soc_end_target: SOC_END_TARGET,
        }
    }
}

/// A configuration value out of its range; names the field, like Clarabel's `BadFieldValue`.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("invalid {field} = {value}: {reason}")]
pub struct ConfigError {
    pub field: &'static str,
    pub value: f64,
    pub reason: &'static str,
}

impl SystemConfig {
    /// The paper's lossless model (efficiencies 1.0).
    pub fn lossless() -> Self {
        Self {
            eta_charge: 1.0,
            eta_discharge: 1.0,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let check = |field, value: f64, ok: bool, reason| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(ConfigError {
                    field,
                    value,
                    reason,
                })
            }
        };
        check(
            "capacity_kwh",
            self.capacity_kwh,
            self.capacity_kwh > 0.0,
            "must be a positive energy",
        )?;
        check(
            "battery_power_kw",
            self.battery_power_kw,
            self.battery_power_kw >= 0.0,
            "must be >= 0",
        )?;
        check(
            "grid_max_kw",
            self.grid_max_kw,
            self.grid_max_kw >= 0.0,
            "must be >= 0",
        )?;
        check(
            "soc_initial",
            self.soc_initial,
            (0.0..=1.0).contains(&self.soc_initial),
            "must be in [0, 1]",
        )?;
        check(
            "eta_charge",
            self.eta_charge,
            self.eta_charge > 0.0 && self.eta_charge <= 1.0,
            "must be in (0, 1]",
        )?;
        check(
            "eta_discharge",
            self.eta_discharge,
            self.eta_discharge > 0.0 && self.eta_discharge <= 1.0,
            "must be in (0, 1]",
        )?;
        check(
            "soc_soft_min",
            self.soc_soft_min,
            (0.0..=1.0).contains(&self.soc_soft_min),
            "must be in [0, 1]",
        )?;
        check(
            "soc_soft_max",
            self.soc_soft_max,
            (self.soc_soft_min..=1.0).contains(&self.soc_soft_max),
            "must be in [soc_soft_min, 1]",
        )?;
        check(
            "soc_end_target",
            self.soc_end_target,
            (0.0..=1.0).contains(&self.soc_end_target),
            "must be in [0, 1]",
        )?;
        Ok(())
    }

    /// SOC after one interval at executed battery power `p_b_kw` (SPEC §1, with the paper's sign
    /// corrected: discharge lowers SOC and costs `1/eta_d` of stored energy per kWh delivered).
    #[inline]
    pub fn next_soc(&self, soc: f64, p_b_kw: f64, dt_h: f64) -> f64 {
        let p_dis = p_b_kw.max(0.0);
        let p_ch = (-p_b_kw).max(0.0);
        soc + dt_h * (self.eta_charge * p_ch - p_dis / self.eta_discharge) / self.capacity_kwh
    }

    /// Largest discharge (kW, >= 0) the hard SOC floor 0 allows this interval, within the power limit.
    #[inline]
    pub fn max_discharge_kw(&self, soc: f64, dt_h: f64) -> f64 {
        (soc.max(0.0) * self.capacity_kwh * self.eta_discharge / dt_h).min(self.battery_power_kw)
    }

    /// Largest charge (kW, >= 0) the hard SOC ceiling 1 allows this interval, within the power limit.
    #[inline]
    pub fn max_charge_kw(&self, soc: f64, dt_h: f64) -> f64 {
        ((1.0 - soc).max(0.0) * self.capacity_kwh / (self.eta_charge * dt_h))
            .min(self.battery_power_kw)
    }

    /// Energy (kWh bought from the grid) needed to lift `soc` to the end target:
    /// the shortfall's buy-back quantity of SPEC §5.
    pub fn end_shortfall_kwh(&self, soc_end: f64) -> f64 {
        (self.soc_end_target - soc_end).max(0.0) * self.capacity_kwh / self.eta_charge
    }

    pub fn outside_soft_window(&self, soc: f64) -> bool {
        soc < self.soc_soft_min - SOC_TOLERANCE || soc > self.soc_soft_max + SOC_TOLERANCE
    }

    /// How far `soc` lies outside the soft window (0 inside it), as a fraction of capacity.
    pub fn window_excursion(&self, soc: f64) -> f64 {
        (self.soc_soft_min - soc)
            .max(soc - self.soc_soft_max)
            .max(0.0)
    }

    pub fn meets_end_target(&self, soc_end: f64) -> bool {
        soc_end >= self.soc_end_target - SOC_TOLERANCE
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_zero_capacity_is_not() {
        SystemConfig::default().validate().unwrap();
        let err = SystemConfig {
            capacity_kwh: 0.0,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.field, "capacity_kwh");
        let err = SystemConfig {
            eta_charge: f64::NAN,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.field, "eta_charge");
        let err = SystemConfig {
            soc_soft_max: 0.1,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.field, "soc_soft_max");
    }

    #[test]
    fn soc_moves_the_right_way_with_losses() {
        let c = SystemConfig::default();
        // Discharging 1000 kW for 0.5 h takes 500/0.95 kWh out of 20,000.
        let after = c.next_soc(0.8, 1000.0, 0.5);
        assert!((after - (0.8 - 500.0 / 0.95 / 20_000.0)).abs() < 1e-15);
        // Charging stores only 95 % of what is drawn.
        let after = c.next_soc(0.5, -1000.0, 0.5);
        assert!((after - (0.5 + 0.95 * 500.0 / 20_000.0)).abs() < 1e-15);
    }
}
