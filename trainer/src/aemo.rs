//! Reading AEMO's own files into half-hourly district profiles (SPEC §1).
//!
//! Inputs: the aggregated price-and-demand CSVs (`PRICE_AND_DEMAND_YYYYMM_REGION.csv`, one per
//! region and month, or several joined) and the MMSDM `ROOFTOP_PV_ACTUAL` file. Parsing works on
//! text so tests can feed small fixtures; the command reads the files.
//!
//! Time: NEM time (UTC+10, no daylight saving), timestamps mark the END of an interval, so the
//! day D holds the intervals ending in (D 00:00, D+1 00:00].

use crate::profiles;
use anyhow::{Context, Result, bail};
use bess_core::scenario::{BATTERY_COST_PER_KWH, Day, HOURS_PER_DAY};
use jiff::civil::{Date, DateTime};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The district's peak underlying demand after scale-down, kW (SPEC §1).
pub const DISTRICT_PEAK_KW: f64 = 3_000.0;
/// Half-hours in a day, and 5-minute dispatch intervals per half-hour.
pub const HALF_HOURS: usize = 48;
const FIVE_MIN_PER_HALF_HOUR: usize = 6;
/// The rooftop PV estimate the SPEC uses (the other is SATELLITE; never add the two).
pub const PV_ESTIMATE_TYPE: &str = "MEASUREMENT";

/// The NEM regions, by the short name users type and AEMO's REGIONID.
pub const REGIONS: [(&str, &str); 5] = [
    ("NSW", "NSW1"),
    ("QLD", "QLD1"),
    ("SA", "SA1"),
    ("TAS", "TAS1"),
    ("VIC", "VIC1"),
];

pub fn region_id(short: &str) -> Option<&'static str> {
    let upper = short.to_ascii_uppercase();
    REGIONS
        .iter()
        .find(|(s, id)| *s == upper || *id == upper)
        .map(|(_, id)| *id)
}

/// A problem with one row, located by file and line.
#[derive(Debug, Clone, PartialEq)]
pub struct RowError {
    pub file: String,
    pub line: u64,
    pub message: String,
}

impl std::fmt::Display for RowError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}: {}", self.file, self.line, self.message)
    }
}

fn parse_time(text: &str) -> Option<DateTime> {
    let text = text.trim().trim_matches('"');
    DateTime::strptime("%Y/%m/%d %H:%M:%S", text).ok()
}

fn parse_number(text: &str) -> Option<f64> {
    text.trim()
        .trim_matches('"')
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
}

type Rows<T> = BTreeMap<(String, DateTime), (T, Origin)>;

/// Where a row came from, for errors and for telling a repeat across files from a duplicate.
#[derive(Debug, Clone, PartialEq)]
struct Origin {
    file: usize,
    line: u64,
}

/// Every row read from AEMO's files, by region and interval end: what the days are built from.
/// A monthly rooftop-PV file also holds the next month's first day, so the same row in two
/// files is one row; the same interval twice in one file, or with two values, is a conflict,
/// and no day holding it is built.
#[derive(Debug, Default)]
pub struct AemoRows {
    files: Vec<String>,
    /// `(REGIONID, interval end) -> (TOTALDEMAND MW, RRP $/MWh)`, 5-minute.
    price_demand: BTreeMap<(String, DateTime), ((f64, f64), Origin)>,
    /// `(REGIONID, interval end) -> POWER MW`, half-hourly, estimate type `MEASUREMENT`.
    pv: BTreeMap<(String, DateTime), (f64, Origin)>,
    /// Intervals that cannot be used, per table, with why and where: seen twice, or with a
    /// value that is empty or not a number (AEMO's files have empty POWER cells). A day
    /// holding one is left out.
    price_demand_problems: BTreeMap<(String, DateTime), String>,
    pv_problems: BTreeMap<(String, DateTime), String>,
    /// Rows that could not be read at all.
    pub errors: Vec<RowError>,
}

impl AemoRows {
    fn file_index(&mut self, file: &str) -> usize {
        self.files.push(file.to_string());
        self.files.len() - 1
    }

    fn error(&mut self, file: usize, line: u64, message: String) {
        self.errors.push(RowError {
            file: self.files[file].clone(),
            line,
            message,
        });
    }

    fn insert<T: PartialEq + Copy>(
        map: &mut BTreeMap<(String, DateTime), (T, Origin)>,
        problems: &mut BTreeMap<(String, DateTime), String>,
        files: &[String],
        key: (String, DateTime),
        value: T,
        origin: Origin,
    ) {
        match map.get(&key) {
            None => {
                map.insert(key, (value, origin));
            }
            // The overlap of consecutive monthly files: the same row again.
            Some((v, o)) if *v == value && o.file != origin.file => {}
            Some((_, o)) => {
                let what = if o.file == origin.file {
                    "duplicated"
                } else {
                    "given two values"
                };
                problems.insert(
                    key,
                    format!(
                        "{what} ({}:{} and {}:{})",
                        files[o.file], o.line, files[origin.file], origin.line
                    ),
                );
            }
        }
    }

    /// Read one price-and-demand CSV: every region and interval it holds. Columns are found by
    /// the header's names.
    pub fn read_price_and_demand(&mut self, text: &str, file: &str) {
        let f = self.file_index(file);
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .flexible(true)
            .from_reader(text.as_bytes());
        let header: Vec<String> = match reader.headers() {
            Ok(h) => h.iter().map(|s| s.trim().to_ascii_uppercase()).collect(),
            Err(e) => return self.error(f, 1, format!("cannot read the header: {e}")),
        };
        let column = |name: &str| header.iter().position(|h| h == name);
        let (Some(c_region), Some(c_time), Some(c_demand), Some(c_rrp)) = (
            column("REGION"),
            column("SETTLEMENTDATE"),
            column("TOTALDEMAND"),
            column("RRP"),
        ) else {
            let message = format!(
                "header `{}` lacks REGION, SETTLEMENTDATE, TOTALDEMAND or RRP",
                header.join(",")
            );
            return self.error(f, 1, message);
        };
        let width = header.len();
        for (index, record) in reader.records().enumerate() {
            let line = index as u64 + 2;
            let record = match record {
                Ok(r) if r.len() == width => r,
                Ok(r) => {
                    let message = format!("has {} fields, the header has {width}", r.len());
                    self.error(f, line, message);
                    continue;
                }
                Err(e) => {
                    self.error(f, line, e.to_string());
                    continue;
                }
            };
            let time = &record[c_time];
            let Some(end) = parse_time(time).filter(|t| t.minute() % 5 == 0 && t.second() == 0)
            else {
                let message = format!(
                    "SETTLEMENTDATE `{time}` is not YYYY/MM/DD HH:MM:SS on the 5-minute grid"
                );
                self.error(f, line, message);
                continue;
            };
            let key = (record[c_region].trim().to_string(), end);
            let (Some(demand), Some(rrp)) = (
                parse_number(&record[c_demand]),
                parse_number(&record[c_rrp]),
            ) else {
                let message = format!(
                    "unusable: TOTALDEMAND `{}` or RRP `{}` is not a number ({file}:{line})",
                    &record[c_demand], &record[c_rrp]
                );
                self.price_demand_problems.insert(key, message);
                continue;
            };
            let origin = Origin { file: f, line };
            Self::insert(
                &mut self.price_demand,
                &mut self.price_demand_problems,
                &self.files,
                key,
                (demand, rrp),
                origin,
            );
        }
    }

    /// Read one MMSDM `ROOFTOP_PV_ACTUAL` file: `C` lines are comments, the `I` line names the
    /// columns (AEMO has changed their order), `D` lines are rows; only `MEASUREMENT` estimates
    /// are kept (the other, SATELLITE, must never be added to them).
    pub fn read_rooftop_pv(&mut self, text: &str, file: &str) {
        let f = self.file_index(file);
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .from_reader(text.as_bytes());
        let mut columns: Option<PvColumns> = None;
        for (index, record) in reader.records().enumerate() {
            let line = index as u64 + 1;
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    self.error(f, line, e.to_string());
                    continue;
                }
            };
            match record.get(0).map(str::trim) {
                Some("I") => match PvColumns::from_i_line(&record) {
                    Some(c) => columns = Some(c),
                    None => self.error(
                        f,
                        line,
                        "I line lacks INTERVAL_DATETIME, REGIONID, POWER or TYPE".into(),
                    ),
                },
                Some("D") => match columns.as_ref().map(|c| c.read(&record)) {
                    None => self.error(
                        f,
                        line,
                        "D line before any I line naming the columns".into(),
                    ),
                    Some(Err(PvRowError::Unreadable(message))) => self.error(f, line, message),
                    Some(Err(PvRowError::BadValue(key, message))) => {
                        self.pv_problems
                            .insert(key, format!("unusable: {message} ({file}:{line})"));
                    }
                    Some(Ok(None)) => {}
                    Some(Ok(Some((region, end, power)))) => Self::insert(
                        &mut self.pv,
                        &mut self.pv_problems,
                        &self.files,
                        (region, end),
                        power,
                        Origin { file: f, line },
                    ),
                },
                Some("C") | Some("") | None => {}
                Some(other) => self.error(
                    f,
                    line,
                    format!("unknown record type `{other}` (expected C, I or D)"),
                ),
            }
        }
    }

    /// The days (NEM time) that hold at least one row of `region_id`.
    pub fn dates(&self, region_id: &str) -> Vec<Date> {
        let mut dates: Vec<Date> = self
            .price_demand
            .keys()
            .filter(|(r, _)| r == region_id)
            .map(|(_, end)| day_of_interval_end(*end))
            .collect();
        dates.dedup();
        dates
    }

    /// The half-hourly series of `region_id` on `date`, or what is missing or in conflict.
    pub fn day_series(&self, region_id: &str, date: Date) -> Result<DaySeries, String> {
        let start = date.to_datetime(jiff::civil::Time::midnight());
        let mut series = DaySeries::default();
        for half_hour in 0..HALF_HOURS {
            let mut sum = (0.0, 0.0);
            for k in 1..=FIVE_MIN_PER_HALF_HOUR {
                let end = start + jiff::Span::new().minutes((half_hour * 30 + k * 5) as i64);
                let (d, p) = self.lookup(
                    (&self.price_demand, &self.price_demand_problems),
                    region_id,
                    end,
                    "price-and-demand",
                )?;
                sum = (sum.0 + d, sum.1 + p);
            }
            series.demand_mw.push(sum.0 / FIVE_MIN_PER_HALF_HOUR as f64);
            series.rrp.push(sum.1 / FIVE_MIN_PER_HALF_HOUR as f64);
            let end = start + jiff::Span::new().minutes(((half_hour + 1) * 30) as i64);
            series.pv_mw.push(self.lookup(
                (&self.pv, &self.pv_problems),
                region_id,
                end,
                "rooftop PV (MEASUREMENT)",
            )?);
        }
        Ok(series)
    }

    /// `table`: the rows and the problems of one AEMO table.
    fn lookup<T: Copy>(
        &self,
        (map, problems): (&Rows<T>, &BTreeMap<(String, DateTime), String>),
        region_id: &str,
        end: DateTime,
        what: &str,
    ) -> Result<T, String> {
        let key = (region_id.to_string(), end);
        let at = || end.strftime("%H:%M").to_string();
        if let Some(problem) = problems.get(&key) {
            return Err(format!("the {what} interval ending {} is {problem}", at()));
        }
        map.get(&key)
            .map(|(v, _)| *v)
            .ok_or_else(|| format!("no {what} row for the interval ending {}", at()))
    }
}

/// Where the PV columns are, from the `I` line.
struct PvColumns {
    time: usize,
    region: usize,
    power: usize,
    kind: usize,
    width: usize,
}

impl PvColumns {
    fn from_i_line(record: &csv::StringRecord) -> Option<Self> {
        let names: Vec<String> = record
            .iter()
            .map(|s| s.trim().to_ascii_uppercase())
            .collect();
        let find = |n: &str| names.iter().position(|h| h == n);
        Some(Self {
            time: find("INTERVAL_DATETIME")?,
            region: find("REGIONID")?,
            power: find("POWER")?,
            kind: find("TYPE")?,
            width: names.len(),
        })
    }

    /// A `D` line: `None` for another estimate type, an error naming what is wrong.
    fn read(
        &self,
        record: &csv::StringRecord,
    ) -> Result<Option<(String, DateTime, f64)>, PvRowError> {
        if record.len() != self.width {
            return Err(PvRowError::Unreadable(format!(
                "has {} fields, the I line has {}",
                record.len(),
                self.width
            )));
        }
        if record[self.kind].trim() != PV_ESTIMATE_TYPE {
            return Ok(None);
        }
        let time = &record[self.time];
        let end = parse_time(time)
            .filter(|t| t.minute() % 30 == 0 && t.second() == 0)
            .ok_or_else(|| {
                PvRowError::Unreadable(format!(
                    "INTERVAL_DATETIME `{time}` is not YYYY/MM/DD HH:MM:SS on the half-hour grid"
                ))
            })?;
        let region = record[self.region].trim().to_string();
        match parse_number(&record[self.power]).filter(|p| *p >= 0.0) {
            Some(power) => Ok(Some((region, end, power))),
            None => Err(PvRowError::BadValue(
                (region, end),
                format!(
                    "POWER `{}` is not a non-negative number",
                    &record[self.power]
                ),
            )),
        }
    }
}

/// Why a `D` line was not read: the row itself, or only its value (then its interval is
/// known, and only the day holding it is left out).
enum PvRowError {
    Unreadable(String),
    BadValue((String, DateTime), String),
}

/// The NEM day an interval belongs to: the one its end falls in, `(D 00:00, D+1 00:00]`.
fn day_of_interval_end(end: DateTime) -> Date {
    let date = end.date();
    if end.time() == jiff::civil::Time::midnight() {
        date.yesterday().unwrap_or(date)
    } else {
        date
    }
}

/// A region's day as AEMO gives it, half-hourly: TOTALDEMAND and RRP averaged over the six
/// 5-minute intervals of each half-hour, and rooftop PV.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct DaySeries {
    pub demand_mw: Vec<f64>,
    pub rrp: Vec<f64>,
    pub pv_mw: Vec<f64>,
}

impl DaySeries {
    /// Peak underlying demand (TOTALDEMAND + rooftop PV), MW.
    pub fn peak_underlying_mw(&self) -> f64 {
        self.demand_mw
            .iter()
            .zip(&self.pv_mw)
            .map(|(d, p)| d + p)
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// The per-region scale of SPEC §1b, fixed at 13 June 2023: kW of district per MW of region,
/// so that day's peak underlying demand is 3,000 kW.
pub fn fixed_scale(paper_day: &DaySeries) -> Result<f64> {
    let peak = paper_day.peak_underlying_mw();
    if peak.is_nan() || peak <= 0.0 {
        bail!("peak underlying demand is {peak} MW; cannot scale to {DISTRICT_PEAK_KW} kW");
    }
    Ok(DISTRICT_PEAK_KW / peak)
}

/// A region's district profile with the facts needed to trace it back to AEMO.
#[derive(Debug, Clone)]
pub struct DistrictProfile {
    pub region_id: &'static str,
    pub day: Day,
    /// kW of district per MW of region (SPEC §1b: the region's 13 June 2023 factor).
    pub scale_kw_per_mw: f64,
    pub peak_underlying_mw: f64,
}

/// The district's day: underlying demand = TOTALDEMAND + rooftop PV, both scaled by `scale`
/// (kW per MW), tariff = RRP / 1000.
pub fn build_profile(
    region_id: &'static str,
    date: Date,
    series: &DaySeries,
    scale: f64,
) -> Result<DistrictProfile> {
    let underlying = series
        .demand_mw
        .iter()
        .zip(&series.pv_mw)
        .map(|(d, p)| d + p);
    let day = Day::new(
        HOURS_PER_DAY / HALF_HOURS as f64,
        underlying.map(|u| u * scale).collect(),
        series.pv_mw.iter().map(|p| p * scale).collect(),
        series.rrp.iter().map(|r| r / 1000.0).collect(),
        vec![BATTERY_COST_PER_KWH; HALF_HOURS],
        region_id,
    )
    .with_context(|| format!("{region_id} {date}: derived profile is invalid"))?;
    Ok(DistrictProfile {
        region_id,
        day,
        scale_kw_per_mw: scale,
        peak_underlying_mw: series.peak_underlying_mw(),
    })
}

pub fn parse_date(text: &str) -> Result<Date> {
    text.parse::<Date>()
        .with_context(|| format!("--date `{text}` is not a date like 2023-06-13"))
}

/// What `trainer import-aemo` was asked to build.
pub struct ImportRequest {
    pub price_demand: Vec<PathBuf>,
    pub rooftop_pv: Vec<PathBuf>,
    pub regions: Vec<&'static str>,
    /// The command as given, for the manifest.
    pub command: String,
    pub out: PathBuf,
}

/// Every input file read into one `AemoRows`. An unreadable file is an error; bad rows are
/// collected in `rows.errors`.
fn read_inputs(request: &ImportRequest) -> Result<AemoRows> {
    let mut rows = AemoRows::default();
    let read = |path: &PathBuf| {
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))
    };
    for path in &request.price_demand {
        rows.read_price_and_demand(&read(path)?, &file_name(path));
    }
    for path in &request.rooftop_pv {
        rows.read_rooftop_pv(&read(path)?, &file_name(path));
    }
    Ok(rows)
}

fn file_name(p: &Path) -> String {
    p.file_name().map_or_else(
        || p.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

/// Each region's fixed scale (SPEC §1b): from 13 June 2023 when the inputs hold it, otherwise
/// from the first record of it: the paper's-day manifest in `out`, the calendar being added
/// to, the shipped paper's day (`data/2023-06-13/profiles.json`). So a month of AEMO's files
/// imports into any folder at the shipped calendar's scale.
fn scales(
    rows: &AemoRows,
    regions: &[&'static str],
    out: &Path,
    calendar: Option<&profiles::CalendarManifest>,
) -> Result<BTreeMap<&'static str, f64>> {
    let paper_day = bess_core::calendar::PAPER_DAY;
    let manifests = [out.to_path_buf(), profiles::default_data_dir()]
        .map(|dir| profiles::read_manifest(&dir, &paper_day.to_string()).ok());
    let recorded = |region: &str| {
        let in_day = |m: &Option<profiles::Manifest>| {
            let entry = m.as_ref()?.regions.iter().find(|r| r.region == region)?;
            Some(entry.scale_kw_per_mw)
        };
        let in_calendar = || {
            let entry = calendar?.regions.iter().find(|r| r.region == region)?;
            Some(entry.scale_kw_per_mw)
        };
        in_day(&manifests[0])
            .or_else(in_calendar)
            .or_else(|| in_day(&manifests[1]))
    };
    regions
        .iter()
        .map(|&region| {
            let id = region_id(region).expect("validated");
            let scale = match rows.day_series(id, paper_day) {
                Ok(series) => fixed_scale(&series).with_context(|| format!("{region} {paper_day}"))?,
                Err(missing) => recorded(region).with_context(|| format!(
                    "{region}: the scale is fixed by {paper_day} (SPEC §1b), which the inputs cannot give ({missing}) and neither {} nor {} records",
                    profiles::manifest_path(out, &paper_day.to_string()).display(),
                    profiles::manifest_path(&profiles::default_data_dir(), &paper_day.to_string()).display()
                ))?,
            };
            Ok((region, scale))
        })
        .collect()
}

/// A bad row stops the import before anything is written.
fn refuse_bad_rows(rows: &AemoRows) -> Result<()> {
    if rows.errors.is_empty() {
        return Ok(());
    }
    for e in rows.errors.iter().take(20) {
        eprintln!("{e}");
    }
    bail!(
        "{} bad row{} in the AEMO files; nothing was written",
        rows.errors.len(),
        if rows.errors.len() == 1 { "" } else { "s" }
    )
}

/// `import-aemo --date D`: one day of the requested regions into `OUT/D/` with its manifest.
/// Any bad row or missing interval stops it before anything is written.
pub fn import_day(
    request: &ImportRequest,
    date: &str,
    on_line: &mut dyn FnMut(String),
) -> Result<()> {
    let day = parse_date(date)?;
    let rows = read_inputs(request)?;
    refuse_bad_rows(&rows)?;
    let scales = scales(&rows, &request.regions, &request.out, None)?;
    let mut built = Vec::new();
    for &region in &request.regions {
        let id = region_id(region).expect("validated");
        let series = rows
            .day_series(id, day)
            .map_err(|problem| anyhow::anyhow!("{id} {day}: {problem}"))?;
        built.push((region, build_profile(id, day, &series, scales[region])?));
    }
    let folder = request.out.join(date);
    std::fs::create_dir_all(&folder)
        .with_context(|| format!("cannot create {}", folder.display()))?;
    let mut manifest_regions = Vec::new();
    for (region, profile) in &built {
        let path = profiles::profile_path(&request.out, date, region);
        std::fs::write(&path, profile.day.to_csv_string())
            .with_context(|| format!("cannot write {}", path.display()))?;
        manifest_regions.push(profiles::RegionManifest::of(region, profile));
        on_line(format!(
            "{region}: scale {:.6} kW/MW (regional peak {:.1} MW) -> {}",
            profile.scale_kw_per_mw,
            profile.peak_underlying_mw,
            path.display()
        ));
    }
    let manifest = profiles::Manifest {
        date: date.to_string(),
        source: profiles::SOURCE.into(),
        generated_by: request.command.clone(),
        trainer_version: env!("CARGO_PKG_VERSION").into(),
        interval_minutes: 30,
        time_convention: profiles::TIME_CONVENTION.into(),
        inputs: request
            .price_demand
            .iter()
            .chain(&request.rooftop_pv)
            .map(|p| file_name(p))
            .collect(),
        regions: manifest_regions,
    };
    let manifest_path = profiles::manifest_path(&request.out, date);
    std::fs::write(
        &manifest_path,
        serde_json::to_string_pretty(&manifest)? + "\n",
    )
    .with_context(|| format!("cannot write {}", manifest_path.display()))?;
    Ok(())
}

/// `import-aemo --calendar`: every day the files hold, every requested region, into
/// `OUT/calendar/<REGION>/<YYYY-MM>.csv` with `OUT/calendar/calendar.json`. A day with a
/// missing or conflicting interval is reported and left out; the rest imports. Rows that cannot
/// be read at all stop it. It is written beside the old calendar and then moved over it, so an
/// error leaves the old one whole; the same files give the same bytes.
///
/// With `add` (`--add`), the months the files hold are added to the calendar already in `OUT`
/// (a month there already is replaced whole; every other month stays), for AEMO's months past
/// the shipped calendar: their days are outside SPEC §1b's split, so nothing trains or chooses
/// on them, and `evaluate --dates` scores them like any other.
pub fn import_calendar(
    request: &ImportRequest,
    add: bool,
    on_line: &mut dyn FnMut(String),
) -> Result<()> {
    let rows = read_inputs(request)?;
    refuse_bad_rows(&rows)?;
    let target = profiles::calendar_dir(&request.out);
    let staging = request.out.join(".calendar.partial");
    if staging.exists() {
        std::fs::remove_dir_all(&staging)
            .with_context(|| format!("cannot remove {}", staging.display()))?;
    }
    let existing = add
        .then(|| calendar_to_add_to(&request.out, &staging))
        .transpose()?;
    let scales = scales(&rows, &request.regions, &request.out, existing.as_ref())?;
    let inputs = request
        .price_demand
        .iter()
        .chain(&request.rooftop_pv)
        .map(|p| file_name(p));
    let mut manifest = if let Some(mut manifest) = existing {
        manifest.added_by.push(request.command.clone());
        // A file given again (a month re-added) is listed once.
        for input in inputs {
            if !manifest.inputs.contains(&input) {
                manifest.inputs.push(input);
            }
        }
        manifest
    } else {
        profiles::CalendarManifest {
            source: profiles::SOURCE.into(),
            generated_by: request.command.clone(),
            added_by: Vec::new(),
            trainer_version: env!("CARGO_PKG_VERSION").into(),
            time_convention: profiles::TIME_CONVENTION.into(),
            layout: "<REGION>/<YYYY-MM>.csv: date,interval,demand_kw,pv_kw,tariff,battery_cost, 48 rows a day".into(),
            inputs: inputs.collect(),
            regions: Vec::new(),
        }
    };
    for &region in &request.regions {
        let imported = region_months(&rows, region, scales[region])?;
        let entry = manifest_region(&mut manifest, region, scales[region])?;
        write_region_months(&staging.join(region), &imported, entry)?;
        for left in &imported.left_out {
            on_line(format!(
                "{region} {}: left out: {}",
                left.date, left.problem
            ));
        }
        on_line(format!(
            "{region}: {} days in {} months, {} left out (scale {:.6} kW/MW, fixed by {})",
            imported.months.values().map(BTreeMap::len).sum::<usize>(),
            imported.months.len(),
            imported.left_out.len(),
            scales[region],
            bess_core::calendar::PAPER_DAY
        ));
    }
    let manifest_path = staging.join(profiles::CALENDAR_MANIFEST);
    std::fs::write(
        &manifest_path,
        serde_json::to_string_pretty(&manifest)? + "\n",
    )
    .with_context(|| format!("cannot write {}", manifest_path.display()))?;
    if target.exists() {
        std::fs::remove_dir_all(&target)
            .with_context(|| format!("cannot replace {}", target.display()))?;
    }
    std::fs::rename(&staging, &target)
        .with_context(|| format!("cannot move {} to {}", staging.display(), target.display()))?;
    Ok(())
}

/// One region's days from the files, by month, and the days left out with why.
struct RegionMonths {
    months: BTreeMap<String, BTreeMap<Date, Day>>,
    left_out: Vec<profiles::LeftOut>,
}

impl RegionMonths {
    /// Every month the files touch: a day built or left out in it.
    fn touched(&self) -> std::collections::BTreeSet<String> {
        let left = self.left_out.iter().filter_map(|l| l.date.parse().ok());
        let left = left.map(bess_core::calendar::month_of);
        self.months.keys().cloned().chain(left).collect()
    }
}

fn region_months(rows: &AemoRows, region: &'static str, scale: f64) -> Result<RegionMonths> {
    let id = region_id(region).expect("validated");
    let mut imported = RegionMonths {
        months: BTreeMap::new(),
        left_out: Vec::new(),
    };
    for date in rows.dates(id) {
        match rows.day_series(id, date) {
            Ok(series) => {
                let profile = build_profile(id, date, &series, scale)?;
                imported
                    .months
                    .entry(bess_core::calendar::month_of(date))
                    .or_default()
                    .insert(date, profile.day);
            }
            Err(problem) => imported.left_out.push(profiles::LeftOut {
                date: date.to_string(),
                problem,
            }),
        }
    }
    Ok(imported)
}

/// The calendar in `out`, copied into `staging`, and its manifest: what `--add` adds to.
fn calendar_to_add_to(out: &Path, staging: &Path) -> Result<profiles::CalendarManifest> {
    let manifest = profiles::read_calendar_manifest(out).context("--add")?;
    let target = profiles::calendar_dir(out);
    for region in &manifest.regions {
        let (from, to) = (target.join(&region.region), staging.join(&region.region));
        std::fs::create_dir_all(&to).with_context(|| format!("cannot create {}", to.display()))?;
        for month in region.months.keys() {
            let file = format!("{month}.csv");
            std::fs::copy(from.join(&file), to.join(&file))
                .with_context(|| format!("cannot copy {}", from.join(&file).display()))?;
        }
    }
    Ok(manifest)
}

/// `region`'s entry of the manifest (a new one if it has none), its scale checked against the
/// one the import fixed.
fn manifest_region<'m>(
    manifest: &'m mut profiles::CalendarManifest,
    region: &'static str,
    scale: f64,
) -> Result<&'m mut profiles::CalendarRegion> {
    let index = match manifest.regions.iter().position(|r| r.region == region) {
        Some(index) => index,
        None => {
            manifest.regions.push(profiles::CalendarRegion {
                region: region.to_string(),
                region_id: region_id(region).expect("validated").to_string(),
                scale_kw_per_mw: scale,
                months: BTreeMap::new(),
                left_out: Vec::new(),
            });
            manifest.regions.len() - 1
        }
    };
    let entry = &mut manifest.regions[index];
    anyhow::ensure!(
        entry.scale_kw_per_mw == scale,
        "{region}: the calendar's scale is {} kW/MW and these files' is {scale}: add to a calendar of the same 13 June 2023",
        entry.scale_kw_per_mw
    );
    Ok(entry)
}

/// Write `imported`'s months into `dir`, replacing whatever `entry` held of every month the
/// files touch (its days and its left-out days), and record them in `entry`.
fn write_region_months(
    dir: &Path,
    imported: &RegionMonths,
    entry: &mut profiles::CalendarRegion,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for month in imported.touched() {
        if entry.months.remove(&month).is_some() {
            let old = dir.join(format!("{month}.csv"));
            std::fs::remove_file(&old)
                .with_context(|| format!("cannot remove {}", old.display()))?;
        }
        entry.left_out.retain(|l| !l.date.starts_with(&month));
    }
    for (month, days) in &imported.months {
        let path = dir.join(format!("{month}.csv"));
        std::fs::write(&path, bess_core::calendar::month_to_csv(days))
            .with_context(|| format!("cannot write {}", path.display()))?;
        entry.months.insert(month.clone(), days.len());
    }
    entry.left_out.extend(imported.left_out.iter().cloned());
    entry.left_out.sort_by(|a, b| a.date.cmp(&b.date));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn date(text: &str) -> Date {
        parse_date(text).unwrap()
    }

    /// `YYYY/MM/DD HH:MM:SS` of the interval ending `minutes` after midnight of 2023-06-`day`.
    fn stamp(day: i64, minutes: i64) -> String {
        let end = date("2023-06-01").to_datetime(jiff::civil::Time::midnight())
            + jiff::Span::new().days(day - 1).minutes(minutes);
        end.strftime("%Y/%m/%d %H:%M:%S").to_string()
    }

    /// AEMO's price-and-demand format for one region, the days `days` of June 2023: demand
    /// 1000 + the half-hour index, RRP 50 + the 5-minute index within the day.
    fn price_fixture(region: &str, days: std::ops::RangeInclusive<i64>) -> String {
        let mut s = String::from("REGION,SETTLEMENTDATE,TOTALDEMAND,RRP,PERIODTYPE\n");
        for day in days {
            for i in 1..=288 {
                let line = format!(
                    "{region},{},{},{},TRADE\n",
                    stamp(day, i * 5),
                    1000 + (i - 1) / 6,
                    50 + i
                );
                s.push_str(&line);
            }
        }
        s
    }

    /// The MMSDM rooftop PV format, columns in `order` (the I line's names), PV 10 (h + 1) MW.
    fn pv_fixture(region: &str, days: std::ops::RangeInclusive<i64>, order: &[&str]) -> String {
        let mut s = format!(
            "C,SETP.WORLD,DVD_ROOFTOP_PV_ACTUAL,AEMO,PUBLIC\nI,ROOFTOP,ACTUAL,2,{}\n",
            order.join(",")
        );
        for day in days {
            for h in 1..=48 {
                for (kind, power) in [
                    ("MEASUREMENT", (h * 10).to_string()),
                    ("SATELLITE", "77777".into()),
                ] {
                    let cells: Vec<String> = order
                        .iter()
                        .map(|c| match *c {
                            "INTERVAL_DATETIME" => format!("\"{}\"", stamp(day, h * 30)),
                            "REGIONID" => region.to_string(),
                            "POWER" => power.clone(),
                            "TYPE" => kind.to_string(),
                            _ => "1".to_string(),
                        })
                        .collect();
                    s.push_str(&format!("D,ROOFTOP,ACTUAL,2,{}\n", cells.join(",")));
                }
            }
        }
        s.push_str("C,\"END OF REPORT\",99\n");
        s
    }

    const ORDER_2023: [&str; 6] = [
        "INTERVAL_DATETIME",
        "REGIONID",
        "POWER",
        "QI",
        "TYPE",
        "LASTCHANGED",
    ];
    /// AEMO's archive files from August 2024 on.
    const ORDER_2024: [&str; 6] = [
        "INTERVAL_DATETIME",
        "REGIONID",
        "POWER",
        "LASTCHANGED",
        "TYPE",
        "QI",
    ];

    fn rows(price: &[&str], pv: &[&str]) -> AemoRows {
        let mut rows = AemoRows::default();
        for (i, text) in price.iter().enumerate() {
            rows.read_price_and_demand(text, &format!("p{i}.csv"));
        }
        for (i, text) in pv.iter().enumerate() {
            rows.read_rooftop_pv(text, &format!("pv{i}.csv"));
        }
        rows
    }

    #[test]
    fn fixture_profile_averages_adds_pv_and_keeps_the_fixed_scale() {
        let rows = rows(
            &[&price_fixture("SA1", 12..=14)],
            &[&pv_fixture("SA1", 12..=14, &ORDER_2023)],
        );
        assert!(rows.errors.is_empty(), "{:?}", rows.errors);
        let paper = rows.day_series("SA1", date("2023-06-13")).unwrap();
        let k = fixed_scale(&paper).unwrap();
        // Half-hour h: demand 1000 + h, PV 10 (h + 1); peak underlying at h = 47: 1047 + 480.
        assert!((k - 3000.0 / 1527.0).abs() < 1e-12);
        let profile = build_profile(
            "SA1",
            date("2023-06-14"),
            &rows.day_series("SA1", date("2023-06-14")).unwrap(),
            k,
        )
        .unwrap();
        assert!((profile.day.demand_kw[0] - 1010.0 * k).abs() < 1e-9);
        assert!((profile.day.pv_kw[0] - 10.0 * k).abs() < 1e-9);
        // RRP of half-hour 0: mean of 51..=56 = 53.5 $/MWh.
        assert!((profile.day.tariff[0] - 0.0535).abs() < 1e-12);
        assert_eq!(profile.day.dt_h, 0.5);
        assert_eq!(
            rows.dates("SA1"),
            [date("2023-06-12"), date("2023-06-13"), date("2023-06-14")]
        );
    }

    #[test]
    fn pv_columns_are_found_by_the_i_line_in_either_order() {
        let price = price_fixture("VIC1", 13..=13);
        let a = rows(&[&price], &[&pv_fixture("VIC1", 13..=13, &ORDER_2023)]);
        let b = rows(&[&price], &[&pv_fixture("VIC1", 13..=13, &ORDER_2024)]);
        assert!(
            a.errors.is_empty() && b.errors.is_empty(),
            "{:?} {:?}",
            a.errors,
            b.errors
        );
        let day = date("2023-06-13");
        assert_eq!(
            a.day_series("VIC1", day).unwrap(),
            b.day_series("VIC1", day).unwrap()
        );
        assert_eq!(a.day_series("VIC1", day).unwrap().pv_mw[47], 480.0);
    }

    #[test]
    fn a_day_missing_an_interval_is_named_and_the_others_stay() {
        // A partial month: the PV file ends before the last day's final half-hour.
        let pv = pv_fixture("NSW1", 12..=14, &ORDER_2023);
        let cut = &pv[..pv.find(&stamp(14, 47 * 30)).unwrap()];
        let cut = &cut[..cut.rfind('\n').unwrap() + 1];
        let rows = rows(&[&price_fixture("NSW1", 12..=14)], &[cut]);
        assert!(rows.errors.is_empty(), "{:?}", rows.errors);
        assert!(rows.day_series("NSW1", date("2023-06-13")).is_ok());
        let problem = rows.day_series("NSW1", date("2023-06-14")).unwrap_err();
        assert!(
            problem.contains("no rooftop PV (MEASUREMENT) row for the interval ending 23:30"),
            "{problem}"
        );
        // A price-and-demand row taken out.
        let price = price_fixture("NSW1", 13..=13).replace(
            &format!("NSW1,{},", stamp(13, 725)),
            "NSW1,1999/01/01 00:00:00,",
        );
        let rows = super::tests::rows(&[&price], &[&pv]);
        let problem = rows.day_series("NSW1", date("2023-06-13")).unwrap_err();
        assert!(
            problem.contains("no price-and-demand row for the interval ending 12:05"),
            "{problem}"
        );
        // A region absent from the files.
        assert!(rows.day_series("TAS1", date("2023-06-13")).is_err());
    }

    #[test]
    fn duplicates_leave_their_day_out_but_a_repeat_across_files_is_one_row() {
        let price = price_fixture("QLD1", 13..=14);
        let pv = pv_fixture("QLD1", 13..=14, &ORDER_2023);
        // The next month's file repeats a day, with the same values: one row.
        let repeat = pv_fixture("QLD1", 14..=14, &ORDER_2023);
        let rows1 = rows(&[&price], &[&pv, &repeat]);
        assert!(rows1.day_series("QLD1", date("2023-06-14")).is_ok());
        // Twice in one file.
        let doubled = format!("{price}QLD1,{},1,1,TRADE\n", stamp(13, 5));
        let problem = rows(&[&doubled], &[&pv])
            .day_series("QLD1", date("2023-06-13"))
            .unwrap_err();
        assert!(
            problem.contains("ending 00:05 is duplicated (p0.csv:2 and p0.csv:578)"),
            "{problem}"
        );
        // Two files, two values.
        let other = repeat.replace(",QLD1,480,", ",QLD1,481,");
        let rows2 = rows(&[&price], &[&pv, &other]);
        let problem = rows2.day_series("QLD1", date("2023-06-14")).unwrap_err();
        assert!(problem.contains("given two values (pv0.csv:"), "{problem}");
        assert!(rows2.day_series("QLD1", date("2023-06-13")).is_ok());
    }

    #[test]
    fn an_empty_value_leaves_its_day_out_and_a_broken_row_is_an_error() {
        let pv = pv_fixture("NSW1", 13..=13, &ORDER_2023).replacen(
            ",NSW1,10,1,MEASUREMENT",
            ",NSW1,,1,MEASUREMENT",
            1,
        );
        let rows1 = rows(&[&price_fixture("NSW1", 13..=13)], &[&pv]);
        assert!(rows1.errors.is_empty());
        let problem = rows1.day_series("NSW1", date("2023-06-13")).unwrap_err();
        assert!(
            problem.contains(
                "ending 00:30 is unusable: POWER `` is not a non-negative number (pv0.csv:3)"
            ),
            "{problem}"
        );
        let price = price_fixture("NSW1", 13..=13).replacen(&stamp(13, 10), "2023/06/13 00:10", 1);
        let rows2 = rows(&[&price], &[]);
        assert_eq!(rows2.errors.len(), 1);
        assert!(
            rows2.errors[0]
                .to_string()
                .starts_with("p0.csv:3: SETTLEMENTDATE `2023/06/13 00:10`"),
            "{}",
            rows2.errors[0]
        );
        let short = price_fixture("NSW1", 13..=13).replacen(
            &format!("{},1000,52,TRADE", stamp(13, 10)),
            &stamp(13, 10),
            1,
        );
        let rows3 = rows(&[&short], &[]);
        assert_eq!(
            (rows3.errors.len(), rows3.errors[0].line),
            (1, 3),
            "{:?}",
            rows3.errors
        );
    }

    #[test]
    fn region_names_resolve() {
        assert_eq!(region_id("nsw"), Some("NSW1"));
        assert_eq!(region_id("TAS1"), Some("TAS1"));
        assert_eq!(region_id("WA"), None);
    }

    /// `--add` puts a month after the calendar beside the months already there: the old
    /// months' files stay byte for byte, the new month's days are the files' at the calendar's
    /// scale, a day missing an interval is left out and named, and adding the month again
    /// replaces it whole.
    #[test]
    fn a_later_month_is_added_to_the_calendar() {
        let out = std::env::temp_dir().join(format!("bess-aemo-add-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).unwrap();
        let write = |name: &str, text: String| {
            let path = out.join(name);
            std::fs::write(&path, text).unwrap();
            path
        };
        let request = |price: PathBuf, pv: PathBuf| ImportRequest {
            price_demand: vec![price],
            rooftop_pv: vec![pv],
            regions: vec!["SA"],
            command: "test".into(),
            out: out.clone(),
        };
        let manifest = || -> profiles::CalendarManifest {
            let text = std::fs::read_to_string(out.join("calendar/calendar.json")).unwrap();
            serde_json::from_str(&text).unwrap()
        };
        // The calendar added to: 12 and 13 June 2023 (the paper's day fixes the scale).
        let base = request(
            write("p0.csv", price_fixture("SA1", 12..=13)),
            write("pv0.csv", pv_fixture("SA1", 12..=13, &ORDER_2023)),
        );
        let err = import_calendar(&base, true, &mut |_| {}).unwrap_err();
        assert!(format!("{err:#}").contains("calendar.json"), "{err:#}");
        import_calendar(&base, false, &mut |_| {}).unwrap();
        let june_2023 = std::fs::read(out.join("calendar/SA/2023-06.csv")).unwrap();

        // 1 to 3 June 2024, outside the calendar; 2 June lacks its PV interval ending 10:00.
        let later = 367..=369;
        let gap = format!("\"{}\"", stamp(368, 600));
        let pv: String = pv_fixture("SA1", later.clone(), &ORDER_2023)
            .lines()
            .filter(|l| !l.contains(&gap))
            .map(|l| format!("{l}\n"))
            .collect();
        let price = write("p1.csv", price_fixture("SA1", later.clone()));
        let mut lines = Vec::new();
        import_calendar(
            &request(price.clone(), write("pv1.csv", pv)),
            true,
            &mut |l| lines.push(l),
        )
        .unwrap();
        assert!(
            lines.iter().any(|l| l.starts_with(
                "SA 2024-06-02: left out: no rooftop PV (MEASUREMENT) row for the interval ending 10:00"
            )),
            "{lines:?}"
        );
        assert_eq!(
            std::fs::read(out.join("calendar/SA/2023-06.csv")).unwrap(),
            june_2023
        );
        let sa = manifest().regions[0].clone();
        let months = |pairs: &[(&str, usize)]| -> BTreeMap<String, usize> {
            pairs.iter().map(|(m, n)| (m.to_string(), *n)).collect()
        };
        assert_eq!(sa.months, months(&[("2023-06", 2), ("2024-06", 2)]));
        let left: Vec<&str> = sa.left_out.iter().map(|l| l.date.as_str()).collect();
        assert_eq!(left, ["2024-06-02"]);
        assert_eq!(manifest().added_by, ["test"]);
        let text = std::fs::read_to_string(out.join("calendar/SA/2024-06.csv")).unwrap();
        let month = bess_core::calendar::month_from_csv(&text, "SA/2024-06.csv").unwrap();
        let whole = rows(
            &[&price_fixture("SA1", later.clone())],
            &[&pv_fixture("SA1", later.clone(), &ORDER_2023)],
        );
        let june_3 = date("2024-06-03");
        let series = whole.day_series("SA1", june_3).unwrap();
        let expected = build_profile("SA1", june_3, &series, sa.scale_kw_per_mw).unwrap();
        assert_eq!(month[&june_3], expected.day);

        // The month again, its gap filled: replaced whole, nothing left out.
        let pv = write("pv2.csv", pv_fixture("SA1", later, &ORDER_2023));
        import_calendar(&request(price, pv), true, &mut |_| {}).unwrap();
        let sa = manifest().regions[0].clone();
        assert_eq!(sa.months, months(&[("2023-06", 2), ("2024-06", 3)]));
        assert!(sa.left_out.is_empty());
        assert_eq!(manifest().added_by.len(), 2);
        let inputs = manifest().inputs;
        let p1 = inputs.iter().filter(|name| *name == "p1.csv").count();
        assert_eq!(p1, 1, "{inputs:?}");
        assert!(inputs.contains(&"pv2.csv".to_string()), "{inputs:?}");
        std::fs::remove_dir_all(&out).unwrap();
    }
}
