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

/// The range one `SystemConfig` field must lie in: what `validate` checks, and what the page
/// shows beside each input (it gets this table from the wasm crate, never its own copy).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FieldLimit {
    pub field: &'static str,
    pub min: f64,
    /// `None`: no upper bound.
    pub max: Option<f64>,
    /// The minimum itself is not allowed (a capacity or efficiency of 0).
    pub min_exclusive: bool,
    pub reason: &'static str,
    #[serde(skip)]
    get: fn(&SystemConfig) -> f64,
}

impl FieldLimit {
    const fn new(
        field: &'static str,
        min: f64,
        max: Option<f64>,
        min_exclusive: bool,
        reason: &'static str,
        get: fn(&SystemConfig) -> f64,
    ) -> Self {
        Self {
            field,
            min,
            max,
            min_exclusive,
            reason,
            get,
        }
    }

    fn check(&self, system: &SystemConfig) -> Result<(), ConfigError> {
        let value = (self.get)(system);
        let above = if self.min_exclusive {
            value > self.min
        } else {
            value >= self.min
        };
        let below = self.max.is_none_or(|max| value <= max);
        if value.is_finite() && above && below {
            Ok(())
        } else {
            Err(ConfigError {
                field: self.field,
                value,
                reason: self.reason,
            })
        }
    }
}

/// Every field's range; `soc_soft_max` must also be at least `soc_soft_min`.
pub const SYSTEM_LIMITS: [FieldLimit; 9] = [
    FieldLimit::new(
        "capacity_kwh",
        0.0,
        None,
        true,
        "must be a positive energy",
        |s| s.capacity_kwh,
    ),
    FieldLimit::new("battery_power_kw", 0.0, None, false, "must be >= 0", |s| {
        s.battery_power_kw
    }),
    FieldLimit::new("grid_max_kw", 0.0, None, false, "must be >= 0", |s| {
        s.grid_max_kw
    }),
    FieldLimit::new(
        "soc_initial",
        0.0,
        Some(1.0),
        false,
        "must be in [0, 1]",
        |s| s.soc_initial,
    ),
    FieldLimit::new(
        "eta_charge",
        0.0,
        Some(1.0),
        true,
        "must be in (0, 1]",
        |s| s.eta_charge,
    ),
    FieldLimit::new(
        "eta_discharge",
        0.0,
        Some(1.0),
        true,
        "must be in (0, 1]",
        |s| s.eta_discharge,
    ),
    FieldLimit::new(
        "soc_soft_min",
        0.0,
        Some(1.0),
        false,
        "must be in [0, 1]",
        |s| s.soc_soft_min,
    ),
    FieldLimit::new(
        "soc_soft_max",
        0.0,
        Some(1.0),
        false,
        "must be in [soc_soft_min, 1]",
        |s| s.soc_soft_max,
    ),
    FieldLimit::new(
        "soc_end_target",
        0.0,
        Some(1.0),
        false,
        "must be in [0, 1]",
        |s| s.soc_end_target,
    ),
];

impl SystemConfig {
    /// The fields where `self` differs from `other`, in `SYSTEM_LIMITS`' order: each field's
    /// name and the two values, `self`'s first.
    pub fn differences(&self, other: &SystemConfig) -> Vec<(&'static str, f64, f64)> {
        SYSTEM_LIMITS
            .iter()
            .map(|limit| (limit.field, (limit.get)(self), (limit.get)(other)))
            .filter(|(_, mine, theirs)| mine != theirs)
            .collect()
    }

    /// The paper's lossless model (efficiencies 1.0).
    pub fn lossless() -> Self {
        Self {
            eta_charge: 1.0,
            eta_discharge: 1.0,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        for limit in &SYSTEM_LIMITS {
            limit.check(self)?;
        }
        if self.soc_soft_max < self.soc_soft_min {
            return Err(ConfigError {
                field: "soc_soft_max",
                value: self.soc_soft_max,
                reason: "must be in [soc_soft_min, 1]",
            });
        }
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

    /// Battery power (kW, discharge > 0) that moves `soc` to `soc_target` in one interval: the
    /// inverse of `next_soc`, before the power limit.
    #[inline]
    pub fn battery_kw_to_reach(&self, soc: f64, soc_target: f64, dt_h: f64) -> f64 {
        if soc_target <= soc {
            (soc - soc_target) * self.capacity_kwh * self.eta_discharge / dt_h
        } else {
            -(soc_target - soc) * self.capacity_kwh / (self.eta_charge * dt_h)
        }
    }

    /// SOC that one interval of charging at full power adds when the district needs
    /// `required_kw` from the grid: the battery's power limit, or less where the grid limit
    /// leaves less room (`grid_max_kw - required_kw`).
    #[inline]
    pub fn charge_reach(&self, dt_h: f64, required_kw: f64) -> f64 {
        let room = (self.grid_max_kw - required_kw).clamp(0.0, self.battery_power_kw);
        dt_h * self.eta_charge * room / self.capacity_kwh
    }

    /// Battery set points `(lo, hi)` in kW that keep the SOC after this interval inside the
    /// soft window and no lower than the day's-end target less `reach_after`, the SOC that
    /// charging at full power in the intervals after this one can add (`charge_reach`): from
    /// there the target is still reachable. Within the power limit; where the two cannot both
    /// hold (SOC below the reach floor, say, after a start outside the window) the end target
    /// wins, and the range forces a charge.
    pub fn guarded_battery_range(&self, soc: f64, dt_h: f64, reach_after: f64) -> (f64, f64) {
        let floor = self.guard_floor(reach_after);
        let p = self.battery_power_kw;
        let hi = self.battery_kw_to_reach(soc, floor, dt_h).clamp(-p, p);
        let lo = self
            .battery_kw_to_reach(soc, self.soc_soft_max, dt_h)
            .clamp(-p, p)
            .min(hi);
        (lo, hi)
    }

    /// The lowest SOC the guard lets an interval end at (`guarded_battery_range`): the soft
    /// window's bottom, or the end target less `reach_after` where that is higher.
    #[inline]
    pub fn guard_floor(&self, reach_after: f64) -> f64 {
        (self.soc_end_target - reach_after).max(self.soc_soft_min)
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
    /// Within `SOC_TOLERANCE` of the window counts as inside, as in `outside_soft_window`, so
    /// the size and the count of violations agree.
    pub fn window_excursion(&self, soc: f64) -> f64 {
        if !self.outside_soft_window(soc) {
            return 0.0;
        }
        (self.soc_soft_min - soc).max(soc - self.soc_soft_max)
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

    #[test]
    fn battery_kw_to_reach_inverts_next_soc() {
        let c = SystemConfig::default();
        for (soc, target) in [(0.8, 0.79), (0.3, 0.31), (0.5, 0.5), (0.21, 0.2)] {
            let p = c.battery_kw_to_reach(soc, target, 0.5);
            assert!(
                (c.next_soc(soc, p, 0.5) - target).abs() < 1e-15,
                "{soc} -> {target}"
            );
        }
    }

    #[test]
    fn guarded_range_ends_on_the_window_and_the_target_reach() {
        let c = SystemConfig::default();
        let dt = 0.5;
        // One interval at full charge adds 0.95 × 500 / 20,000 = 0.02375, unless the grid
        // limit (5,000 kW) leaves less room than the battery's 1,000 kW.
        let step = 0.02375;
        assert!((c.charge_reach(dt, 3_000.0) - step).abs() < 1e-15);
        assert!((c.charge_reach(dt, 4_500.0) - step / 2.0).abs() < 1e-15);
        assert_eq!(c.charge_reach(dt, 6_000.0), 0.0);
        assert!((c.charge_reach(dt, -500.0) - step).abs() < 1e-15);
        // Mid-window, early in the day: the power limit binds both ways.
        assert_eq!(
            c.guarded_battery_range(0.5, dt, 40.0 * step),
            (-1000.0, 1000.0)
        );
        // Near the ceiling: charging stops at 0.8 exactly.
        let (lo, hi) = c.guarded_battery_range(0.79, dt, 40.0 * step);
        assert!((c.next_soc(0.79, lo, dt) - 0.8).abs() < 1e-15);
        assert_eq!(hi, 1000.0);
        // Near the floor: discharging stops at 0.2.
        let (_, hi) = c.guarded_battery_range(0.205, dt, 40.0 * step);
        assert!((c.next_soc(0.205, hi, dt) - 0.2).abs() < 1e-15);
        // Three intervals before the end, the floor is 0.5 - 2 × 0.02375 after this one.
        let (_, hi) = c.guarded_battery_range(0.47, dt, 2.0 * step);
        assert!(hi < 1000.0);
        assert!((c.next_soc(0.47, hi, dt) - (0.5 - 2.0 * step)).abs() < 1e-12);
        // At the floor itself, the last intervals must charge flat out.
        let floor = 0.5 - 3.0 * step;
        assert_eq!(
            c.guarded_battery_range(floor, dt, 2.0 * step),
            (-1000.0, -1000.0)
        );
        // Last interval: no discharge below the target.
        let (_, hi) = c.guarded_battery_range(0.52, dt, 0.0);
        assert!((c.next_soc(0.52, hi, dt) - 0.5).abs() < 1e-15);
        // Above the window (a user's start at 0.95): it must discharge, as fast as it can.
        assert_eq!(
            c.guarded_battery_range(0.95, dt, 40.0 * step),
            (1000.0, 1000.0)
        );
        // Below the reach floor, the target wins and the range forces full charge.
        assert_eq!(c.guarded_battery_range(0.1, dt, step), (-1000.0, -1000.0));
    }
}
