//! What the battery is worth on each calendar day: the grid-only cost less the optimum's
//! ($/day), on the day as AEMO gave it (no noise), with the SPEC's battery. The page's
//! year-at-a-glance view reads `data/battery_value.json`; the report's month table is the mean
//! of the same figures.

use crate::profiles::{self, Days};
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

/// The split name of a day before or after the calendar (a month `import-aemo --calendar
/// --add` added).
pub const OUTSIDE: &str = "outside";

/// Every day of the calendar for `regions`, the SPEC's battery, widened to the first and the
/// last month `data`'s calendar lists (added with `import-aemo --calendar --add`, before or after
/// it; a day of a month not imported there is `null`, its split `outside`).
pub fn compute(data: &Path, regions: &[&str], generated_by: &str) -> Result<BatteryValueFile> {
    let days = Days::new(data);
    let system = SystemConfig::default();
    let added = added_months(data, regions)?;
    let (mut first, mut last) = (calendar::FIRST_DAY, calendar::LAST_DAY);
    for (_, month) in &added {
        first = first.min(month_start(month)?);
        last = last.max(month_end(month)?);
    }
    let outside = (first, last) != (calendar::FIRST_DAY, calendar::LAST_DAY);
    let dates = calendar::days_between(first, last);
    let mut values = BTreeMap::new();
    for &region in regions {
        let mut row = Vec::with_capacity(dates.len());
        for date in &dates {
            let imported = calendar::in_calendar(*date)
                || added.contains(&(region.to_string(), calendar::month_of(*date)));
            // None: left out at import (data/calendar/calendar.json says why), or not imported.
            let day = match imported {
                true => days.day_unless_left_out(region, &date.to_string())?,
                false => None,
            };
            row.push(match day {
                Some(day) => Some((100.0 * of_day(day, &system)?).round() / 100.0),
                None => None,
            });
        }
        values.insert(region.to_string(), row);
    }
    let mut splits: Vec<String> = calendar::Split::ALL
        .iter()
        .map(|s| s.name().into())
        .collect();
    if outside {
        splits.push(OUTSIDE.into());
    }
    let split_of_day = dates
        .iter()
        .map(|&d| {
            let name = calendar::Split::of(d).map_or(OUTSIDE, calendar::Split::name);
            let index = splits.iter().position(|s| s == name).expect("listed");
            char::from(b'0' + index as u8)
        })
        .collect();
    Ok(BatteryValueFile {
        about: about(outside),
        generated_by: generated_by.into(),
        unit: "$/day".into(),
        first_day: first.to_string(),
        last_day: last.to_string(),
        splits,
        split_of_day,
        regions: values,
    })
}

/// The file's `about`, naming the `outside` split only when the file has such days.
fn about(outside: bool) -> String {
    let about = "grid-only cost less the optimum's on each calendar day as AEMO gave it (no noise), SPEC battery; null: a day the import left out";
    match outside {
        // The shipped file's text stays as it was.
        false => about.into(),
        true => format!(
            "{about}, or before or after the calendar a month not imported (split {OUTSIDE})"
        ),
    }
}

/// `(region, YYYY-MM)` of every month before or after the calendar that `data`'s calendar lists.
fn added_months(data: &Path, regions: &[&str]) -> Result<Vec<(String, String)>> {
    let manifest = profiles::read_calendar_manifest(data)?;
    let first = calendar::month_of(calendar::FIRST_DAY);
    let last = calendar::month_of(calendar::LAST_DAY);
    Ok(manifest
        .regions
        .iter()
        .filter(|r| regions.contains(&r.region.as_str()))
        .flat_map(|r| r.months.keys().map(|m| (r.region.clone(), m.clone())))
        .filter(|(_, month)| *month > last || *month < first)
        .collect())
}

/// The first day of `YYYY-MM` (a month of the calendar's manifest).
fn month_start(month: &str) -> Result<jiff::civil::Date> {
    format!("{month}-01").parse().with_context(|| {
        format!(
            "{}: month `{month}` is not YYYY-MM",
            profiles::CALENDAR_MANIFEST
        )
    })
}

/// The last day of `YYYY-MM`.
fn month_end(month: &str) -> Result<jiff::civil::Date> {
    Ok(month_start(month)?.last_of_month())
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped SA calendar with `month` added, its days those of the shipped month `from`
    /// renamed as `days` gives them (`(was, is)`), in a temporary data folder.
    fn sa_with_added_month(dir: &Path, month: &str, from: &str, days: [(&str, &str); 2]) {
        let shipped = profiles::default_data_dir();
        let (from_dir, to) = (shipped.join("calendar/SA"), dir.join("calendar/SA"));
        std::fs::create_dir_all(&to).unwrap();
        for entry in std::fs::read_dir(&from_dir).unwrap() {
            let path = entry.unwrap().path();
            std::fs::copy(&path, to.join(path.file_name().unwrap())).unwrap();
        }
        let source = std::fs::read_to_string(from_dir.join(format!("{from}.csv"))).unwrap();
        let mut added = String::from("date,interval,demand_kw,pv_kw,tariff,battery_cost\n");
        for (was, is) in days {
            for line in source.lines().filter(|l| l.starts_with(was)) {
                added += &format!("{is}{}\n", &line[was.len()..]);
            }
        }
        std::fs::write(to.join(format!("{month}.csv")), added).unwrap();
        let path = shipped.join("calendar").join(profiles::CALENDAR_MANIFEST);
        let mut manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let regions = manifest["regions"].as_array_mut().unwrap();
        regions.retain(|r| r["region"] == "SA");
        regions[0]["months"][month] = 2.into();
        let path = dir.join("calendar").join(profiles::CALENDAR_MANIFEST);
        std::fs::write(path, manifest.to_string()).unwrap();
    }

    /// `file`'s value and split digit for `date`.
    fn at(file: &BatteryValueFile, date: &str) -> (Option<f64>, u8) {
        let first: jiff::civil::Date = file.first_day.parse().unwrap();
        let d: jiff::civil::Date = date.parse().unwrap();
        let i = calendar::days_between(first, d).len() - 1;
        (file.regions["SA"][i], file.split_of_day.as_bytes()[i])
    }

    #[test]
    fn a_month_added_after_the_calendar_is_covered_and_the_months_between_are_null() {
        let dir = std::env::temp_dir().join(format!("bess-battery-value-{}", std::process::id()));
        let april = [("2024-04-01", "2024-06-01"), ("2024-04-02", "2024-06-02")];
        sa_with_added_month(&dir, "2024-06", "2024-04", april);
        let file = compute(&dir, &["SA"], "test").unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(file.first_day, "2022-01-01");
        assert_eq!(file.last_day, "2024-06-30");
        assert_eq!(file.splits, ["train", "validation", "test", OUTSIDE]);
        let (april_1, test) = at(&file, "2024-04-01");
        assert_eq!(test, b'2');
        assert!(april_1.is_some());
        // The same day under another date is worth the same.
        assert_eq!(at(&file, "2024-06-01"), (april_1, b'3'));
        assert!(at(&file, "2024-06-02").0.is_some());
        for not_imported in ["2024-05-01", "2024-05-31", "2024-06-03", "2024-06-30"] {
            assert_eq!(at(&file, not_imported), (None, b'3'), "{not_imported}");
        }
        assert_eq!(file.split_of_day.len(), file.regions["SA"].len());
    }

    #[test]
    fn a_month_added_before_the_calendar_is_covered_from_its_first_day() {
        let dir = std::env::temp_dir().join(format!("bess-battery-before-{}", std::process::id()));
        let january = [("2022-01-01", "2021-12-01"), ("2022-01-02", "2021-12-02")];
        sa_with_added_month(&dir, "2021-12", "2022-01", january);
        let file = compute(&dir, &["SA"], "test").unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(file.first_day, "2021-12-01");
        assert_eq!(file.last_day, "2024-04-30");
        assert_eq!(file.splits, ["train", "validation", "test", OUTSIDE]);
        assert!(
            file.about.contains("before or after the calendar"),
            "{}",
            file.about
        );
        let (new_year, train) = at(&file, "2022-01-01");
        assert_eq!(train, b'0');
        assert!(new_year.is_some());
        assert_eq!(at(&file, "2021-12-01"), (new_year, b'3'));
        assert_eq!(at(&file, "2021-12-03"), (None, b'3'));
        assert_eq!(at(&file, "2021-12-31"), (None, b'3'));
        assert_eq!(file.split_of_day.len(), file.regions["SA"].len());
        // The months' means start with it.
        let months = monthly_means(&file, "SA");
        assert_eq!(months.keys().next().map(String::as_str), Some("2021-12"));
        assert_eq!(months["2021-12"].0, 2);
    }
}
