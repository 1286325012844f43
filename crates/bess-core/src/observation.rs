//! The observation of SPEC §3: the forecast of the current interval, the uncertainty feature
//! (`P_unc` or the day's entropies), SOC and the time of day; optionally the share of the day
//! left; in mode "forecast" also the rest of the day's forecast and, optionally, its price
//! curve (`forecast.rs`); optionally, last, the soft window's room in hours at full power
//! (`soc_room_hours`), and the room above the end target's reach (`end_room_hours`).

use crate::action::ChargeReach;
use crate::config::SystemConfig;
use crate::env::EnvConfig;
use crate::forecast::FORECAST_MAX;
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};

/// Powers enter the observation in MW (kW / 1000), prices in $/kWh × 10 (SPEC §3).
pub const POWER_SCALE_KW: f64 = 1000.0;
pub const PRICE_SCALE: f64 = 10.0;
/// Observation length per mode: 8 with `P_unc`, 11 with the four entropies.
pub const OBS_LEN_UNC: usize = 8;
pub const OBS_LEN_ENTROPY: usize = 11;
/// Numbers `EnvConfig::soc_room` appends: the room to charge, then to discharge.
pub const SOC_ROOM_LEN: usize = 2;
/// The room is capped at 12 hours, the price curve's longest duration (`forecast.rs`): beyond
/// it SOC itself says where the battery stands.
pub const SOC_ROOM_MAX_H: f64 = 12.0;
/// The longest observation: mode "forecast" with the finest cut of the forecast part, the
/// soft window's room and the end room (one number).
pub const OBS_MAX: usize = OBS_LEN_UNC + FORECAST_MAX + SOC_ROOM_LEN + 1;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObsMode {
    /// `u = P_unc / 1000` (paper eq. (16)).
    #[default]
    Unc,
    /// `u` = the day's four entropies (paper eq. (17)).
    Entropy,
    /// "unc" plus the rest of the day's forecast and the time left (SPEC §3, `forecast.rs`).
    Forecast,
}

/// A fixed-capacity observation vector (no allocation per step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    values: [f64; OBS_MAX],
    len: usize,
}

impl Observation {
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }
}

/// `(sin, cos)` of the time of day at interval `t` of `len`, through libm for portability.
#[inline]
pub fn time_features(t: usize, len: usize) -> (f64, f64) {
    let angle = 2.0 * core::f64::consts::PI * t as f64 / len as f64;
    (libm::sin(angle), libm::cos(angle))
}

/// The observation at interval `t` (SPEC §3, with `EnvConfig::time_left` one number more).
/// At `t = len` (after the last step) the exogenous part repeats the last interval's values;
/// only SOC and time move on.
pub fn observe(config: &EnvConfig, scenario: &Scenario, t: usize, soc: f64) -> Observation {
    let (sin, cos) = time_features(t, scenario.len());
    observe_with_time(config, scenario, t, soc, sin, cos)
}

#[inline]
pub(crate) fn observe_with_time(
    config: &EnvConfig,
    scenario: &Scenario,
    t: usize,
    soc: f64,
    sin: f64,
    cos: f64,
) -> Observation {
    let i = t.min(scenario.len() - 1);
    let day = &scenario.nominal;
    let mut values = [0.0; OBS_MAX];
    values[0] = day.pv_kw[i] / POWER_SCALE_KW;
    values[1] = day.demand_kw[i] / POWER_SCALE_KW;
    values[2] = day.tariff[i] * PRICE_SCALE;
    values[3] = day.battery_cost[i] * PRICE_SCALE;
    let mut len = match config.obs_mode {
        ObsMode::Unc | ObsMode::Forecast => {
            values[4] = scenario.p_unc_kw(i) / POWER_SCALE_KW;
            values[5] = soc;
            values[6] = sin;
            values[7] = cos;
            OBS_LEN_UNC
        }
        ObsMode::Entropy => {
            values[4..8].copy_from_slice(&scenario.entropy_bits);
            values[8] = soc;
            values[9] = sin;
            values[10] = cos;
            OBS_LEN_ENTROPY
        }
    };
    if config.obs_mode == ObsMode::Forecast {
        let layout = config.forecast_layout();
        layout.encode(day, t, &mut values[len..len + layout.feature_len()]);
        len += layout.feature_len();
    } else if config.time_left {
        values[len] = (scenario.len() - t.min(scenario.len())) as f64 / scenario.len() as f64;
        len += 1;
    }
    if config.soc_room {
        values[len..len + SOC_ROOM_LEN].copy_from_slice(&soc_room_hours(&config.system, soc));
        len += SOC_ROOM_LEN;
    }
    if config.end_room {
        let reach_after = ChargeReach::after_without_table(&config.system, day, i);
        values[len] = end_room_hours(&config.system, soc, reach_after);
        len += 1;
    }
    Observation { values, len }
}

/// `EnvConfig::soc_room`: the hours of charging at full power left below the soft window's top,
/// and of discharging left above its bottom, each in `[0, SOC_ROOM_MAX_H]`. SOC holds the same
/// information, but the decisions that cost most sit at one interval from an edge (in a window
/// of negative prices the optimum alternates a full discharge and a full charge at the top):
/// on SPEC §1's battery a half-hour at full power is 0.024 of SOC, and 0.5 here, so the switch
/// a small tanh network must make is twenty times less steep.
pub fn soc_room_hours(system: &SystemConfig, soc: f64) -> [f64; SOC_ROOM_LEN] {
    let charge_h = (system.soc_soft_max - soc) * system.capacity_kwh
        / (system.eta_charge * system.battery_power_kw);
    let discharge_h = discharge_hours_above(system, soc, system.soc_soft_min);
    [charge_h, discharge_h].map(|h| h.clamp(0.0, SOC_ROOM_MAX_H))
}

/// Hours of discharging at full power from `soc` down to `floor` (negative below it).
#[inline]
fn discharge_hours_above(system: &SystemConfig, soc: f64, floor: f64) -> f64 {
    (soc - floor) * system.capacity_kwh * system.eta_discharge / system.battery_power_kw
}

/// `EnvConfig::end_room`: the hours of discharging at full power left above the SOC guard's
/// floor (`SystemConfig::guard_floor`): the soft window's bottom early in the day, then the
/// end target less what charging at full power in the intervals after this one can add
/// (`reach_after`). In `[0, SOC_ROOM_MAX_H]`. It is where the evening's discharge has to stop
/// for the battery still to reach the target by midnight, in the steep unit of `soc_room_hours`.
pub fn end_room_hours(system: &SystemConfig, soc: f64, reach_after: f64) -> f64 {
    discharge_hours_above(system, soc, system.guard_floor(reach_after)).clamp(0.0, SOC_ROOM_MAX_H)
}

/// Finite bounds of the observation box, per component. Prices span AEMO's floor
/// (-1,000 $/MWh) to its cap (17,500 $/MWh in 2024-25) with room for 100 % noise.
pub fn observation_bounds(config: &EnvConfig) -> (Vec<f64>, Vec<f64>) {
    let power_max = 100.0; // 100 MW: thirty times the district's peak.
    let (price_lo, price_hi) = (-2.0 * PRICE_SCALE, 35.0 * PRICE_SCALE);
    let mut low = vec![0.0, 0.0, price_lo, 0.0];
    let mut high = vec![power_max, power_max, price_hi, 10.0];
    match config.obs_mode {
        ObsMode::Unc | ObsMode::Forecast => {
            low.push(-2.0 * power_max);
            high.push(2.0 * power_max);
        }
        ObsMode::Entropy => {
            let h_max = libm::log2(crate::uncertainty::ENTROPY_BINS as f64);
            low.extend([0.0; 4]);
            high.extend([h_max; 4]);
        }
    }
    low.extend([0.0, -1.0, -1.0]);
    high.extend([1.0, 1.0, 1.0]);
    if config.obs_mode == ObsMode::Forecast {
        let (lo, hi) = config.forecast_layout().bounds();
        low.extend(lo);
        high.extend(hi);
    } else if config.time_left {
        low.push(0.0);
        high.push(1.0);
    }
    if config.soc_room {
        low.extend([0.0; SOC_ROOM_LEN]);
        high.extend([SOC_ROOM_MAX_H; SOC_ROOM_LEN]);
    }
    if config.end_room {
        low.push(0.0);
        high.push(SOC_ROOM_MAX_H);
    }
    (low, high)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::forecast::{ForecastSlots, PRICE_CURVE_LEN};
    use crate::policy::observation_names;

    #[test]
    fn every_forecast_layout_fills_its_length_names_and_box() {
        let tariff: Vec<f64> = (0..48).map(|i| if i < 10 { -0.9 } else { 0.15 }).collect();
        let day = crate::forecast::tests::day(tariff);
        let scenario = Scenario::from_realised(day);
        for slots in [ForecastSlots::Blocks, ForecastSlots::HalfHours] {
            for price_curve in [false, true] {
                let config = EnvConfig {
                    obs_mode: ObsMode::Forecast,
                    forecast_slots: slots,
                    forecast_price_curve: price_curve,
                    ..EnvConfig::default()
                };
                let extra = if price_curve { PRICE_CURVE_LEN } else { 0 };
                assert_eq!(config.obs_len(), OBS_LEN_UNC + slots.feature_len() + extra);
                assert_eq!(observation_names(&config).len(), config.obs_len());
                let (lo, hi) = observation_bounds(&config);
                for t in 0..=48 {
                    let obs = observe(&config, &scenario, t, 0.5);
                    assert_eq!(obs.as_slice().len(), config.obs_len(), "t = {t}");
                    for (k, &x) in obs.as_slice().iter().enumerate() {
                        assert!(lo[k] <= x && x <= hi[k], "t = {t}, number {k} = {x}");
                    }
                }
                if price_curve {
                    // At 04:00 one negative hour is left: the cheapest 0.5 and 1 h, then 0.15.
                    let obs = observe(&config, &scenario, 8, 0.5);
                    let curve = &obs.as_slice()[config.obs_len() - PRICE_CURVE_LEN..];
                    assert_eq!(curve[0], crate::forecast::price_feature(-0.9));
                    assert_eq!(curve[1], crate::forecast::price_feature(-0.9));
                    assert_eq!(curve[2], crate::forecast::price_feature(0.15));
                }
            }
        }
    }

    #[test]
    fn the_soc_room_counts_hours_at_full_power_to_each_soft_edge() {
        let system = SystemConfig::default();
        // SPEC §1: 20 MWh, 1 MW, 0.95 each way, window [0.2, 0.8]. At the top no room to
        // charge, and 0.6 × 20,000 × 0.95 / 1,000 = 11.4 h of discharging.
        let [charge, discharge] = soc_room_hours(&system, 0.8);
        assert_eq!(charge, 0.0);
        assert!((discharge - 11.4).abs() < 1e-12);
        // Where a half-hour of charging at full power reaches the top (`next_soc` itself),
        // the room is 0.5 h.
        let below = 0.8 - 0.5 * 0.95 * 1_000.0 / 20_000.0;
        assert!((system.next_soc(below, -system.battery_power_kw, 0.5) - 0.8).abs() < 1e-12);
        let [charge, _] = soc_room_hours(&system, below);
        assert!((charge - 0.5).abs() < 1e-12, "{charge}");
        // Outside the window the room is 0 on that side and capped at 12 h on the other.
        assert_eq!(soc_room_hours(&system, 0.1)[1], 0.0);
        assert_eq!(soc_room_hours(&system, 0.0)[0], SOC_ROOM_MAX_H);
    }

    #[test]
    fn the_soc_room_comes_last_in_every_mode_with_its_names_and_box() {
        let day = crate::forecast::tests::day(vec![0.1; 48]);
        let scenario = Scenario::from_realised(day);
        for obs_mode in [ObsMode::Unc, ObsMode::Entropy, ObsMode::Forecast] {
            let without = EnvConfig {
                obs_mode,
                forecast_price_curve: obs_mode == ObsMode::Forecast,
                ..EnvConfig::default()
            };
            let with = EnvConfig {
                soc_room: true,
                ..without.clone()
            };
            assert_eq!(with.obs_len(), without.obs_len() + SOC_ROOM_LEN);
            let names = observation_names(&with);
            assert_eq!(names.len(), with.obs_len());
            assert!(names[with.obs_len() - 2].starts_with("room to charge"));
            let (lo, hi) = observation_bounds(&with);
            assert_eq!((lo.len(), hi.len()), (with.obs_len(), with.obs_len()));
            for soc in [0.0, 0.3, 0.79, 0.8, 1.0] {
                let a = observe(&without, &scenario, 5, soc);
                let b = observe(&with, &scenario, 5, soc);
                assert_eq!(&b.as_slice()[..without.obs_len()], a.as_slice());
                let room = &b.as_slice()[without.obs_len()..];
                assert_eq!(room, soc_room_hours(&with.system, soc));
                for (k, &x) in b.as_slice().iter().enumerate() {
                    assert!(lo[k] <= x && x <= hi[k], "{obs_mode:?}, number {k} = {x}");
                }
            }
        }
    }

    #[test]
    fn the_end_room_is_the_discharge_left_above_the_guards_floor() {
        let system = SystemConfig::default();
        // Demand 2 MW less PV 0.5 MW: the grid leaves the battery its full 1 MW, so each
        // half-hour after this one can add 0.02375 of SOC.
        let day = crate::forecast::tests::day(vec![0.1; 48]);
        let table = ChargeReach::new(&system, &day);
        for t in 0..48 {
            // The table and the sum without it agree to the bit.
            assert_eq!(
                ChargeReach::after_without_table(&system, &day, t),
                table.after(t)
            );
        }
        let step = 0.5 * 0.95 * 1_000.0 / 20_000.0;
        assert!((table.after(40) - 7.0 * step).abs() < 1e-12);
        // Early in the day the floor is the soft bottom: the SOC room's discharge side.
        assert_eq!(
            end_room_hours(&system, 0.6, table.after(0)),
            soc_room_hours(&system, 0.6)[1]
        );
        // At interval 40 the floor is 0.5 less seven half-hours of charging; at the last
        // interval it is the target itself, and below it there is no room.
        let floor = 0.5 - 7.0 * step;
        let expected = (0.6 - floor) * 20_000.0 * 0.95 / 1_000.0;
        assert!((end_room_hours(&system, 0.6, table.after(40)) - expected).abs() < 1e-9);
        assert!((end_room_hours(&system, 0.6, 0.0) - 0.1 * 19.0).abs() < 1e-9);
        assert_eq!(end_room_hours(&system, 0.45, 0.0), 0.0);

        let config = EnvConfig {
            obs_mode: ObsMode::Forecast,
            soc_room: true,
            end_room: true,
            ..EnvConfig::default()
        };
        let scenario = Scenario::from_realised(day);
        assert_eq!(observation_names(&config).len(), config.obs_len());
        assert_eq!(observation_bounds(&config).0.len(), config.obs_len());
        let obs = observe(&config, &scenario, 40, 0.6);
        assert_eq!(obs.as_slice().len(), config.obs_len());
        assert_eq!(
            obs.as_slice()[config.obs_len() - 1],
            end_room_hours(&system, 0.6, table.after(40))
        );
        // After the last step the floor is the end target.
        let last = observe(&config, &scenario, 48, 0.6);
        assert_eq!(
            last.as_slice()[config.obs_len() - 1],
            end_room_hours(&system, 0.6, 0.0)
        );
    }
}
