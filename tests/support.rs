//! Helpers shared by the cross-crate tests: the shipped profiles and an independent
//! dynamic program over a SOC grid through the environment's physics, used to check the
//! optimum.

use bess_core::optimum::UNSERVED_PRICE;
use bess_core::physics::simulate_interval;
use bess_core::{Day, Scenario, SystemConfig};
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

/// Every shipped calendar day of `region` (`data/calendar/<region>/<YYYY-MM>.csv`), by date.
pub fn calendar_days(region: &str) -> Vec<(String, Day)> {
    let folder = data_dir().join("calendar").join(region);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
        .unwrap_or_else(|e| panic!("{}: {e}", folder.display()))
        .map(|entry| entry.unwrap().path())
        .filter(|path| path.extension().is_some_and(|x| x == "csv"))
        .collect();
    files.sort();
    files
        .iter()
        .flat_map(|path| {
            let text = std::fs::read_to_string(path).unwrap();
            bess_core::calendar::month_from_csv(&text, &path.display().to_string()).unwrap()
        })
        .map(|(date, day)| (date.to_string(), day))
        .collect()
}

/// The minimum true cost (plus unserved energy at `UNSERVED_PRICE`) over schedules whose SOC
/// stays on a grid of `steps + 1` points in [0, 1], with the soft window and end target as hard
/// constraints, found by trying every grid-to-grid move through the environment's own physics
/// (`simulate_interval`, so its safety layer decides what is curtailed, unserved or forced).
/// A move the layer forces off the grid is dropped, so the result is exact only where every
/// forced move lands on the grid (lossless tiny systems with whole-kWh powers), an upper bound
/// on the optimum otherwise.
pub fn dp_optimum(system: &SystemConfig, day: &Day, steps: usize) -> f64 {
    let level = |i: usize| i as f64 / steps as f64;
    let start = (system.soc_initial * steps as f64).round() as usize;
    assert!(
        (level(start) - system.soc_initial).abs() < 1e-12,
        "initial SOC must lie on the grid"
    );
    let scenario = Scenario::from_realised(day.clone());
    let mut cost = vec![f64::INFINITY; steps + 1];
    cost[start] = 0.0;
    for t in 0..day.len() {
        let mut next = vec![f64::INFINITY; steps + 1];
        let lo = if t + 1 == day.len() {
            system.soc_soft_min.max(system.soc_end_target)
        } else {
            system.soc_soft_min
        };
        for (i, &c) in cost.iter().enumerate() {
            if !c.is_finite() {
                continue;
            }
            for j in 0..=steps {
                let battery_kw = system.battery_kw_to_reach(level(i), level(j), day.dt_h);
                if battery_kw.abs() > system.battery_power_kw + 1e-9 {
                    continue;
                }
                let grid_kw = day.required_kw(t) - battery_kw;
                let out = simulate_interval(system, &scenario, t, level(i), grid_kw, battery_kw);
                let landed = (out.soc_after * steps as f64).round() as usize;
                if (out.soc_after - level(landed)).abs() > 1e-9
                    || out.soc_after < lo - 1e-12
                    || out.soc_after > system.soc_soft_max + 1e-12
                {
                    continue;
                }
                let step = out.cost + day.dt_h * UNSERVED_PRICE * out.safety.unserved_kw;
                next[landed] = next[landed].min(c + step);
            }
        }
        cost = next;
    }
    cost.into_iter().fold(f64::INFINITY, f64::min)
}
