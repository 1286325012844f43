//! Helpers shared by the cross-crate tests: the shipped profiles and an independent
//! dynamic program over a SOC grid, used to check the LP/MILP optimum.

use bess_core::optimum::UNSERVED_PRICE;
use bess_core::{Day, SystemConfig};
use std::path::{Path, PathBuf};

pub const REGIONS: [&str; 5] = ["NSW", "QLD", "SA", "TAS", "VIC"];

pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data")
}

/// A shipped district profile (`data/2023-06-13/<region>.csv`).
pub fn profile(region: &str) -> Day {
    let path = data_dir().join("2023-06-13").join(format!("{region}.csv"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    Day::from_csv_str(&text, &path.display().to_string()).unwrap()
}

/// The minimum true cost (plus unserved energy at `UNSERVED_PRICE`) over schedules whose SOC
/// stays on a grid of `steps + 1` points in [0, 1], with the same hard window and end target
/// as the optimum. One battery power per interval, so it never charges and discharges at once.
/// Days must have no PV surplus (`pv <= demand`), where curtailment never arises.
pub fn dp_optimum(system: &SystemConfig, day: &Day, steps: usize) -> f64 {
    assert!(
        day.demand_kw.iter().zip(&day.pv_kw).all(|(d, p)| p <= d),
        "dp_optimum handles days without PV surplus"
    );
    let e_cap = system.capacity_kwh;
    let level = |i: usize| i as f64 / steps as f64;
    let start = (system.soc_initial * steps as f64).round() as usize;
    assert!(
        (level(start) - system.soc_initial).abs() < 1e-12,
        "initial SOC must lie on the grid"
    );
    let mut cost = vec![f64::INFINITY; steps + 1];
    cost[start] = 0.0;
    let dt = day.dt_h;
    for t in 0..day.len() {
        let mut next = vec![f64::INFINITY; steps + 1];
        let last = t + 1 == day.len();
        for (j, slot) in next.iter_mut().enumerate() {
            let soc = level(j);
            let lo = if last {
                system.soc_soft_min.max(system.soc_end_target)
            } else {
                system.soc_soft_min
            };
            if soc < lo - 1e-12 || soc > system.soc_soft_max + 1e-12 {
                continue;
            }
            for (i, &c) in cost.iter().enumerate() {
                if !c.is_finite() {
                    continue;
                }
                let delta_kwh = (level(j) - level(i)) * e_cap;
                let battery_kw = if delta_kwh >= 0.0 {
                    -delta_kwh / (system.eta_charge * dt)
                } else {
                    -delta_kwh * system.eta_discharge / dt
                };
                if battery_kw.abs() > system.battery_power_kw + 1e-9 {
                    continue;
                }
                let grid_needed = day.required_kw(t) - battery_kw;
                if grid_needed < -1e-9 {
                    continue; // would export
                }
                let grid = grid_needed.clamp(0.0, system.grid_max_kw);
                let unserved = grid_needed - grid;
                let step = dt
                    * (grid * day.tariff[t]
                        + battery_kw.abs() * day.battery_cost[t]
                        + UNSERVED_PRICE * unserved);
                *slot = slot.min(c + step);
            }
        }
        cost = next;
    }
    cost.into_iter().fold(f64::INFINITY, f64::min)
}
