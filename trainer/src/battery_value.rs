//! What the battery is worth on each calendar day: the grid-only cost less the optimum's
//! ($/day), on the day as AEMO gave it (no noise), with the SPEC's battery. The page's
//! year-at-a-glance view reads `data/battery_value.json`; the report's month table is the mean
//! of the same figures.

use crate::profiles::Days;
use anyhow::{Context, Result};
use bess_core::calendar;
use bess_core::{Evaluation, Scenario, Solver, SystemConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// The file's name in the data folder.
pub const FILE: &str = "battery_value.json";

/// `data/battery_value.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BatteryValueFile {
    pub about: String,
    pub generated_by: String,
    pub unit: String,
    pub first_day: String,
    pub last_day: String,
    /// The split of SPEC §1b, and each day's by its index in `splits` (one digit a day from
    /// `first_day` on), so the page marks them without a copy of the rule.
    pub splits: Vec<String>,
    pub split_of_day: String,
    /// Per region, one value a day from `first_day` on, rounded to the cent; `null` for a day
    /// the import left out.
    pub regions: BTreeMap<String, Vec<Option<f64>>>,
}

/// Grid-only cost less the optimum's on `day`, $.
pub fn of_day(day: bess_core::Day, system: &SystemConfig) -> Result<f64> {
    let mut pair = Evaluation::default();
    pair.push(Box::new(bess_core::baselines::GridOnly));
    let scored = pair.score(&Scenario::from_realised(day), system, &|| 0.0)?;
    let grid_only = scored
        .get(Solver::GridOnly)
        .context("grid-only was scored")?;
    Ok(grid_only.metrics.cost - scored.optimum_cost)
}

/// Every day of the calendar for `regions`, the SPEC's battery.
pub fn compute(data: &Path, regions: &[&str], generated_by: &str) -> Result<BatteryValueFile> {
    let days = Days::new(data);
    let system = SystemConfig::default();
    let dates = calendar::days_between(calendar::FIRST_DAY, calendar::LAST_DAY);
    let mut values = BTreeMap::new();
    for &region in regions {
        let mut row = Vec::with_capacity(dates.len());
        for date in &dates {
            // None: left out at import (data/calendar/calendar.json says why).
            row.push(match days.day_unless_left_out(region, &date.to_string())? {
                Some(day) => Some((100.0 * of_day(day, &system)?).round() / 100.0),
                None => None,
            });
        }
        values.insert(region.to_string(), row);
    }
    let splits = calendar::Split::ALL;
    let split_of_day = dates
        .iter()
        .map(|&d| {
            let split = calendar::Split::of(d).expect("a calendar day");
            let index = splits.iter().position(|&s| s == split).expect("in ALL");
            char::from(b'0' + index as u8)
        })
        .collect();
    Ok(BatteryValueFile {
        about: "grid-only cost less the optimum's on each calendar day as AEMO gave it (no noise), SPEC battery; null: a day the import left out".into(),
        generated_by: generated_by.into(),
        unit: "$/day".into(),
        first_day: calendar::FIRST_DAY.to_string(),
        last_day: calendar::LAST_DAY.to_string(),
        splits: splits.iter().map(|s| s.name().to_string()).collect(),
        split_of_day,
        regions: values,
    })
}

/// Write `file` as `data/battery_value.json` (compact JSON: it is fetched by the page).
pub fn write(data: &Path, file: &BatteryValueFile) -> Result<()> {
    let path = data.join(FILE);
    let text = serde_json::to_string(file)? + "\n";
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// The mean value per month (`YYYY-MM` -> (days, $/day)) of one region's row.
pub fn monthly_means(file: &BatteryValueFile, region: &str) -> BTreeMap<String, (usize, f64)> {
    let mut months: BTreeMap<String, (usize, f64)> = BTreeMap::new();
    let (first, last) = (
        file.first_day.parse().expect("written by compute"),
        file.last_day.parse().expect("written by compute"),
    );
    let dates = calendar::days_between(first, last);
    for (date, value) in dates.iter().zip(&file.regions[region]) {
        if let Some(v) = value {
            let slot = months.entry(calendar::month_of(*date)).or_default();
            *slot = (slot.0 + 1, slot.1 + v);
        }
    }
    months
        .into_iter()
        .map(|(m, (n, sum))| (m, (n, sum / n as f64)))
        .collect()
}
