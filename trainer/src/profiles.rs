//! The shipped district profiles in `data/<date>/<REGION>.csv` and their manifest.

use anyhow::{Context, Result, bail};
use bess_core::Day;
use bess_core::calendar::{self, Calendar};
use jiff::civil::Date;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The paper's day, and the one shipped in `data/`.
pub const DEFAULT_DATE: &str = "2023-06-13";

/// `data/` of this checkout, so commands work from any working directory.
pub fn default_data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("data")
}

/// `policies/` of this checkout.
pub fn default_policies_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("policies")
}

/// The raw AEMO rows beside the checkout (`../shared/data/aemo/`), the importer's default input.
pub fn shared_aemo_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/aemo")
}

pub fn profile_path(data_dir: &Path, date: &str, region: &str) -> PathBuf {
    data_dir.join(date).join(format!("{region}.csv"))
}

/// One region's forecast day by date: `data/<date>/<REGION>.csv` where that folder exists (the
/// paper's day, or a day a user imported with `import-aemo --date`), otherwise the calendar's
/// region-month file. Errors name the file, or the calendar's range.
pub fn load(data_dir: &Path, date: &str, region: &str) -> Result<Day> {
    Days::new(data_dir).day(region, date)
}

/// Loads days by date, the calendar's months once each.
pub struct Days {
    data_dir: PathBuf,
    calendar: std::cell::RefCell<Calendar>,
}

impl Days {
    pub fn new(data_dir: &Path) -> Self {
        Self {
            data_dir: data_dir.to_path_buf(),
            calendar: Default::default(),
        }
    }

    pub fn day(&self, region: &str, date: &str) -> Result<Day> {
        let path = profile_path(&self.data_dir, date, region);
        if path.exists() {
            return load_day_csv(&path).with_context(|| format!("no usable {region} profile for {date}; rebuild with `trainer import-aemo --date {date}`"));
        }
        let parsed: Date = date
            .parse()
            .with_context(|| format!("date `{date}` is not a date like 2023-06-13"))?;
        let month = calendar::month_of(parsed);
        let mut loaded = self.calendar.borrow_mut();
        if !loaded.has_month(region, &month) {
            let path = calendar_dir(&self.data_dir)
                .join(region)
                .join(format!("{month}.csv"));
            if !path.exists() && !calendar::in_calendar(parsed) {
                bail!(
                    "{}, and {} is not there: import that month from AEMO's files with `trainer import-aemo --calendar --add --price-demand <PRICE_AND_DEMAND_{}{:02}_{}1.csv> --rooftop-pv <its ROOFTOP_PV_ACTUAL file>`",
                    calendar::CalendarError::OutsideCalendar(parsed),
                    path.display(),
                    parsed.year(),
                    parsed.month(),
                    region
                );
            }
            let text = std::fs::read_to_string(&path).with_context(|| {
                format!(
                    "cannot read {}; rebuild the calendar with `trainer import-aemo --calendar`",
                    path.display()
                )
            })?;
            loaded.add_month(region, &month, &text, &path.display().to_string())?;
        }
        Ok(loaded.day(region, parsed)?.clone())
    }

    /// `day`, or `None` for a day the import left out (AEMO's files lacked or duplicated an
    /// interval: `calendar.json` says which). Callers over a range skip it; any other problem
    /// (a month not imported, a bad file) stays an error, so no day is dropped unsaid.
    pub fn day_unless_left_out(&self, region: &str, date: &str) -> Result<Option<Day>> {
        match self.day(region, date) {
            Ok(day) => Ok(Some(day)),
            Err(e)
                if matches!(
                    e.downcast_ref::<calendar::CalendarError>(),
                    Some(calendar::CalendarError::LeftOut { .. })
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }
}

/// The days `--dates` names: `FROM..TO` (inclusive), `YYYY-MM` (a month), or a split of SPEC
/// §1b (`train`, `validation`, `test`). A range may reach past the calendar (a month the user
/// imported with `import-aemo --calendar --add`); its days are then loaded as any other, and
/// a month that is not there is an error naming it.
pub fn dates(arg: &str) -> Result<Vec<Date>> {
    if let Some(split) = calendar::Split::from_name(arg.trim()) {
        return Ok(split.days());
    }
    let parse = |text: &str| -> Result<Date> {
        text.trim().parse().with_context(|| {
            format!("--dates `{arg}`: `{text}` is not a date like 2024-01-31; expected FROM..TO, YYYY-MM, train, validation or test")
        })
    };
    let (first, last) = match arg.split_once("..") {
        Some((a, b)) => (parse(a)?, parse(b)?),
        None => {
            let first = parse(&format!("{}-01", arg.trim()))?;
            (first, first.last_of_month())
        }
    };
    if first > last {
        bail!("--dates `{arg}`: {first} is after {last}");
    }
    Ok(calendar::days_between(first, last))
}

pub fn load_day_csv(path: &Path) -> Result<Day> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(Day::from_csv_str(&text, &path.display().to_string())?)
}

/// The provenance line every data manifest carries.
pub const SOURCE: &str = "Source: AEMO (aggregated price and demand data; MMSDM ROOFTOP_PV_ACTUAL)";
/// How a profile's rows map to clock time.
pub const TIME_CONVENTION: &str =
    "row i covers the half-hour ending at 00:30 + 30 i minutes, NEM time (UTC+10)";
/// The calendar's manifest, in `calendar_dir`.
pub const CALENDAR_MANIFEST: &str = "calendar.json";

pub fn manifest_path(data_dir: &Path, date: &str) -> PathBuf {
    data_dir.join(date).join("profiles.json")
}

pub fn read_manifest(data_dir: &Path, date: &str) -> Result<Manifest> {
    let path = manifest_path(data_dir, date);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a profile manifest", path.display()))
}

/// Where the calendar lives: `data/calendar/<REGION>/<YYYY-MM>.csv`.
pub fn calendar_dir(data_dir: &Path) -> PathBuf {
    data_dir.join("calendar")
}

/// `data_dir`'s `calendar/calendar.json`.
pub fn read_calendar_manifest(data_dir: &Path) -> Result<CalendarManifest> {
    let path = calendar_dir(data_dir).join(CALENDAR_MANIFEST);
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "cannot read {}; build a calendar with `trainer import-aemo --calendar`",
            path.display()
        )
    })?;
    serde_json::from_str(&text)
        .with_context(|| format!("{}: not a calendar manifest", path.display()))
}

/// What `data/calendar/calendar.json` records: how the calendar was built, each region's fixed
/// scale, its days per month, and the days left out with why.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalendarManifest {
    pub source: String,
    pub generated_by: String,
    /// The `import-aemo --calendar --add` commands that added months since.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub added_by: Vec<String>,
    pub trainer_version: String,
    pub time_convention: String,
    pub layout: String,
    pub inputs: Vec<String>,
    pub regions: Vec<CalendarRegion>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalendarRegion {
    pub region: String,
    pub region_id: String,
    /// kW of district per MW of region, fixed by 13 June 2023 (SPEC §1b).
    pub scale_kw_per_mw: f64,
    /// `YYYY-MM` -> days in that month's file.
    pub months: std::collections::BTreeMap<String, usize>,
    pub left_out: Vec<LeftOut>,
}

/// A day the import could not build, and why (the interval missing or in conflict).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeftOut {
    pub date: String,
    pub problem: String,
}

/// What `data/<date>/profiles.json` records for each region: enough to trace every number
/// back to AEMO's rows.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RegionManifest {
    pub region: String,
    pub region_id: String,
    pub file: String,
    pub scale_kw_per_mw: f64,
    pub peak_underlying_mw: f64,
    pub peak_underlying_kw: f64,
    pub tariff_min: f64,
    pub tariff_max: f64,
}

impl RegionManifest {
    pub fn of(region: &str, profile: &crate::aemo::DistrictProfile) -> Self {
        let day = &profile.day;
        Self {
            region: region.to_string(),
            region_id: profile.region_id.to_string(),
            file: format!("{region}.csv"),
            scale_kw_per_mw: profile.scale_kw_per_mw,
            peak_underlying_mw: profile.peak_underlying_mw,
            peak_underlying_kw: day
                .demand_kw
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max),
            tariff_min: day.tariff.iter().copied().fold(f64::INFINITY, f64::min),
            tariff_max: day.tariff.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    pub date: String,
    pub source: String,
    pub generated_by: String,
    pub trainer_version: String,
    pub interval_minutes: u32,
    pub time_convention: String,
    pub inputs: Vec<String>,
    pub regions: Vec<RegionManifest>,
}
