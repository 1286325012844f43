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
use std::path::PathBuf;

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

/// `(half-hour index 0..48, minutes after midnight)` of an interval-end timestamp within
/// `date`, or `None` when the interval does not belong to that day.
fn half_hour_of(end: DateTime, date: Date) -> Option<(usize, i64)> {
    let start_of_day = date.to_datetime(jiff::civil::Time::midnight());
    let minutes = end.duration_since(start_of_day).as_secs() / 60;
    if minutes <= 0 || minutes > 24 * 60 {
        return None;
    }
    let half_hour = ((minutes - 1) / 30) as usize;
    Some((half_hour, minutes))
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

/// 5-minute TOTALDEMAND (MW) and RRP ($/MWh) of one region and day, per dispatch interval.
#[derive(Debug, Default, Clone)]
pub struct PriceDemand {
    /// `(minutes after midnight of interval end) -> (TOTALDEMAND, RRP)`.
    pub rows: BTreeMap<i64, (f64, f64)>,
}

/// Read the rows of `region_id` on `date` from one price-and-demand CSV. Rows of other regions
/// or days are skipped (a monthly file holds a whole month); a bad row is an error.
pub fn read_price_and_demand(
    text: &str,
    file: &str,
    region_id: &str,
    date: Date,
    into: &mut PriceDemand,
    errors: &mut Vec<RowError>,
) {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(text.as_bytes());
    let err = |line: u64, message: String| RowError {
        file: file.to_string(),
        line,
        message,
    };
    let header: Vec<String> = match reader.headers() {
        Ok(h) => h.iter().map(|s| s.trim().to_ascii_uppercase()).collect(),
        Err(e) => return errors.push(err(1, format!("cannot read the header: {e}"))),
    };
    let column = |name: &str| header.iter().position(|h| h == name);
    let (Some(c_region), Some(c_time), Some(c_demand), Some(c_rrp)) = (
        column("REGION"),
        column("SETTLEMENTDATE"),
        column("TOTALDEMAND"),
        column("RRP"),
    ) else {
        return errors.push(err(
            1,
            format!(
                "header `{}` lacks REGION, SETTLEMENTDATE, TOTALDEMAND or RRP",
                header.join(",")
            ),
        ));
    };
    let width = header.len();
    for (index, record) in reader.records().enumerate() {
        let line = index as u64 + 2;
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                errors.push(err(line, e.to_string()));
                continue;
            }
        };
        if record.len() != width {
            errors.push(err(
                line,
                format!("has {} fields, the header has {width}", record.len()),
            ));
            continue;
        }
        if record[c_region].trim() != region_id {
            continue;
        }
        let Some(end) = parse_time(&record[c_time]) else {
            errors.push(err(
                line,
                format!(
                    "SETTLEMENTDATE `{}` is not YYYY/MM/DD HH:MM:SS",
                    &record[c_time]
                ),
            ));
            continue;
        };
        let Some((_, minutes)) = half_hour_of(end, date) else {
            continue;
        };
        if minutes % 5 != 0 {
            errors.push(err(
                line,
                format!(
                    "SETTLEMENTDATE `{}` is not on the 5-minute grid",
                    &record[c_time]
                ),
            ));
            continue;
        }
        let (Some(demand), Some(rrp)) = (
            parse_number(&record[c_demand]),
            parse_number(&record[c_rrp]),
        ) else {
            errors.push(err(
                line,
                format!(
                    "TOTALDEMAND `{}` or RRP `{}` is not a number",
                    &record[c_demand], &record[c_rrp]
                ),
            ));
            continue;
        };
        if into.rows.insert(minutes, (demand, rrp)).is_some() {
            errors.push(err(
                line,
                format!("duplicate interval {} for {region_id}", &record[c_time]),
            ));
        }
    }
}

/// Half-hourly rooftop PV (MW) of one region and day from an MMSDM `ROOFTOP_PV_ACTUAL` file,
/// estimate type `MEASUREMENT`. `C` lines are comments, the `I` line names the columns.
pub fn read_rooftop_pv(
    text: &str,
    file: &str,
    region_id: &str,
    date: Date,
    errors: &mut Vec<RowError>,
) -> BTreeMap<usize, f64> {
    let mut out = BTreeMap::new();
    let err = |line: u64, message: String| RowError {
        file: file.to_string(),
        line,
        message,
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes());
    let mut columns: Option<(usize, usize, usize, usize, usize)> = None;
    for (index, record) in reader.records().enumerate() {
        let line = index as u64 + 1;
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                errors.push(err(line, e.to_string()));
                continue;
            }
        };
        match record.get(0).map(str::trim) {
            Some("I") => {
                let names: Vec<String> = record
                    .iter()
                    .map(|s| s.trim().to_ascii_uppercase())
                    .collect();
                let find = |n: &str| names.iter().position(|h| h == n);
                match (
                    find("INTERVAL_DATETIME"),
                    find("REGIONID"),
                    find("POWER"),
                    find("TYPE"),
                ) {
                    (Some(t), Some(r), Some(p), Some(ty)) => {
                        columns = Some((t, r, p, ty, names.len()))
                    }
                    _ => errors.push(err(
                        line,
                        "I line lacks INTERVAL_DATETIME, REGIONID, POWER or TYPE".into(),
                    )),
                }
            }
            Some("D") => {
                let Some((c_time, c_region, c_power, c_type, width)) = columns else {
                    errors.push(err(
                        line,
                        "D line before any I line naming the columns".into(),
                    ));
                    continue;
                };
                if record.len() != width {
                    errors.push(err(
                        line,
                        format!("has {} fields, the I line has {width}", record.len()),
                    ));
                    continue;
                }
                if record[c_region].trim() != region_id || record[c_type].trim() != PV_ESTIMATE_TYPE
                {
                    continue;
                }
                let Some(end) = parse_time(&record[c_time]) else {
                    errors.push(err(
                        line,
                        format!(
                            "INTERVAL_DATETIME `{}` is not YYYY/MM/DD HH:MM:SS",
                            &record[c_time]
                        ),
                    ));
                    continue;
                };
                let Some((half_hour, minutes)) = half_hour_of(end, date) else {
                    continue;
                };
                if minutes % 30 != 0 {
                    errors.push(err(
                        line,
                        format!(
                            "INTERVAL_DATETIME `{}` is not on the half-hour grid",
                            &record[c_time]
                        ),
                    ));
                    continue;
                }
                let Some(power) = parse_number(&record[c_power]).filter(|p| *p >= 0.0) else {
                    errors.push(err(
                        line,
                        format!("POWER `{}` is not a non-negative number", &record[c_power]),
                    ));
                    continue;
                };
                if out.insert(half_hour, power).is_some() {
                    errors.push(err(
                        line,
                        format!("duplicate half-hour {} for {region_id}", &record[c_time]),
                    ));
                }
            }
            Some("C") | Some("") | None => {}
            Some(other) => errors.push(err(
                line,
                format!("unknown record type `{other}` (expected C, I or D)"),
            )),
        }
    }
    out
}

/// A region's district profile with the facts needed to trace it back to AEMO.
#[derive(Debug, Clone)]
pub struct DistrictProfile {
    pub region_id: &'static str,
    pub day: Day,
    /// kW of district per MW of region, chosen so the peak underlying demand is 3,000 kW.
    pub scale_kw_per_mw: f64,
    pub peak_underlying_mw: f64,
}

/// Combine a region's 5-minute price/demand and half-hourly PV into the district profile:
/// 5-min → 30-min means, underlying demand = TOTALDEMAND + rooftop PV, one scale factor.
pub fn build_profile(
    region_id: &'static str,
    date: Date,
    price_demand: &PriceDemand,
    pv_mw: &BTreeMap<usize, f64>,
) -> Result<DistrictProfile> {
    let mut demand_mw = Vec::with_capacity(HALF_HOURS);
    let mut rrp = Vec::with_capacity(HALF_HOURS);
    let mut pv = Vec::with_capacity(HALF_HOURS);
    for half_hour in 0..HALF_HOURS {
        let mut sum = (0.0, 0.0);
        for k in 1..=FIVE_MIN_PER_HALF_HOUR {
            let minutes = (half_hour * 30 + k * 5) as i64;
            let Some(&(d, p)) = price_demand.rows.get(&minutes) else {
                bail!(
                    "{region_id} {date}: no price-and-demand row for the interval ending {:02}:{:02}",
                    minutes / 60 % 24,
                    minutes % 60
                );
            };
            sum.0 += d;
            sum.1 += p;
        }
        demand_mw.push(sum.0 / FIVE_MIN_PER_HALF_HOUR as f64);
        rrp.push(sum.1 / FIVE_MIN_PER_HALF_HOUR as f64);
        let Some(&p) = pv_mw.get(&half_hour) else {
            let minutes = (half_hour + 1) * 30;
            bail!(
                "{region_id} {date}: no rooftop PV ({PV_ESTIMATE_TYPE}) for the half-hour ending {:02}:{:02}",
                minutes / 60 % 24,
                minutes % 60
            );
        };
        pv.push(p);
    }
    let underlying: Vec<f64> = demand_mw.iter().zip(&pv).map(|(d, p)| d + p).collect();
    let peak = underlying.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if peak.is_nan() || peak <= 0.0 {
        bail!(
            "{region_id} {date}: peak underlying demand is {peak} MW; cannot scale to {DISTRICT_PEAK_KW} kW"
        );
    }
    let k = DISTRICT_PEAK_KW / peak;
    let day = Day::new(
        HOURS_PER_DAY / HALF_HOURS as f64,
        underlying.iter().map(|u| u * k).collect(),
        pv.iter().map(|p| p * k).collect(),
        rrp.iter().map(|r| r / 1000.0).collect(),
        vec![BATTERY_COST_PER_KWH; HALF_HOURS],
        region_id,
    )
    .with_context(|| format!("{region_id} {date}: derived profile is invalid"))?;
    Ok(DistrictProfile {
        region_id,
        day,
        scale_kw_per_mw: k,
        peak_underlying_mw: peak,
    })
}

pub fn parse_date(text: &str) -> Result<Date> {
    text.parse::<Date>()
        .with_context(|| format!("--date `{text}` is not a date like 2023-06-13"))
}

/// What `trainer import-aemo` was asked to build.
pub struct ImportRequest {
    pub price_demand: Vec<PathBuf>,
    pub rooftop_pv: PathBuf,
    pub date: String,
    pub regions: Vec<&'static str>,
    /// The `--region` argument as given, for the manifest's command.
    pub region_arg: String,
    pub out: PathBuf,
}

/// Build the requested regions' profiles for the day from AEMO's files, and write them with
/// their manifest into `OUT/DATE/`. Nothing is written when any row is bad; `on_region` gets a
/// line per region written.
pub fn import(args: &ImportRequest, on_region: &mut dyn FnMut(String)) -> Result<()> {
    let date = parse_date(&args.date)?;
    let mut texts = Vec::new();
    for path in &args.price_demand {
        texts.push((
            path.display().to_string(),
            std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?,
        ));
    }
    let pv_name = args.rooftop_pv.display().to_string();
    let pv_text = std::fs::read_to_string(&args.rooftop_pv)
        .with_context(|| format!("cannot read {pv_name}"))?;
    let mut errors = Vec::new();
    let mut built = Vec::new();
    for &region in &args.regions {
        let id = region_id(region).expect("validated");
        let mut price_demand = PriceDemand::default();
        for (name, text) in &texts {
            read_price_and_demand(text, name, id, date, &mut price_demand, &mut errors);
        }
        let pv = read_rooftop_pv(&pv_text, &pv_name, id, date, &mut errors);
        if errors.is_empty() {
            built.push((region, build_profile(id, date, &price_demand, &pv)?));
        }
    }
    if !errors.is_empty() {
        for e in errors.iter().take(20) {
            eprintln!("{e}");
        }
        bail!(
            "{} bad row{} in the AEMO files; nothing was written",
            errors.len(),
            if errors.len() == 1 { "" } else { "s" }
        );
    }
    let folder = args.out.join(&args.date);
    std::fs::create_dir_all(&folder)
        .with_context(|| format!("cannot create {}", folder.display()))?;
    let mut manifest_regions = Vec::new();
    for (region, profile) in &built {
        let path = profiles::profile_path(&args.out, &args.date, region);
        std::fs::write(&path, profile.day.to_csv_string())
            .with_context(|| format!("cannot write {}", path.display()))?;
        let tariff = &profile.day.tariff;
        manifest_regions.push(profiles::RegionManifest {
            region: region.to_string(),
            region_id: profile.region_id.to_string(),
            file: format!("{region}.csv"),
            scale_kw_per_mw: profile.scale_kw_per_mw,
            peak_underlying_mw: profile.peak_underlying_mw,
            peak_underlying_kw: profile
                .day
                .demand_kw
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max),
            tariff_min: tariff.iter().copied().fold(f64::INFINITY, f64::min),
            tariff_max: tariff.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        });
        on_region(format!(
            "{region}: scale {:.6} kW/MW (regional peak {:.1} MW) -> {}",
            profile.scale_kw_per_mw,
            profile.peak_underlying_mw,
            path.display()
        ));
    }
    let file_name = |p: &PathBuf| {
        p.file_name().map_or_else(
            || p.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        )
    };
    let manifest = profiles::Manifest {
        date: args.date.clone(),
        source: "Source: AEMO (aggregated price and demand data; MMSDM ROOFTOP_PV_ACTUAL)".into(),
        generated_by: format!(
            "trainer import-aemo --date {} --region {}",
            args.date, args.region_arg
        ),
        trainer_version: env!("CARGO_PKG_VERSION").into(),
        interval_minutes: 30,
        time_convention:
            "row i covers the half-hour ending at 00:30 + 30 i minutes, NEM time (UTC+10)".into(),
        inputs: args
            .price_demand
            .iter()
            .map(file_name)
            .chain([file_name(&args.rooftop_pv)])
            .collect(),
        regions: manifest_regions,
    };
    let manifest_path = folder.join("profiles.json");
    std::fs::write(
        &manifest_path,
        serde_json::to_string_pretty(&manifest)? + "\n",
    )
    .with_context(|| format!("cannot write {}", manifest_path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn date() -> Date {
        parse_date("2023-06-13").unwrap()
    }

    /// A fixture in AEMO's price-and-demand format: the day's 288 rows for one region,
    /// demand 1000 + the half-hour index, RRP 50 + minutes/5, plus rows either side of the day.
    fn price_fixture(region: &str) -> String {
        let mut s = String::from("REGION,SETTLEMENTDATE,TOTALDEMAND,RRP,PERIODTYPE\n");
        s.push_str(&format!("{region},2023/06/13 00:00:00,9999,9999,TRADE\n"));
        for i in 1..=288 {
            let m = i * 5;
            let (day, hh, mm) = if m == 1440 {
                (14, 0, 0)
            } else {
                (13, m / 60, m % 60)
            };
            s.push_str(&format!(
                "{region},2023/06/{day} {hh:02}:{mm:02}:00,{},{},TRADE\n",
                1000 + (i - 1) / 6,
                50 + i
            ));
        }
        s.push_str(&format!("{region},2023/06/14 00:05:00,9999,9999,TRADE\n"));
        s
    }

    fn pv_fixture(region: &str) -> String {
        let mut s = String::from(
            "C,SETP.WORLD,DVD_ROOFTOP_PV_ACTUAL,AEMO,PUBLIC\nI,ROOFTOP,ACTUAL,2,INTERVAL_DATETIME,REGIONID,POWER,QI,TYPE,LASTCHANGED\n",
        );
        for h in 1..=48 {
            let m = h * 30;
            let (day, hh, mm) = if m == 1440 {
                (14, 0, 0)
            } else {
                (13, m / 60, m % 60)
            };
            s.push_str(&format!("D,ROOFTOP,ACTUAL,2,\"2023/06/{day} {hh:02}:{mm:02}:00\",{region},{},1,MEASUREMENT,\"x\"\n", h * 10));
            s.push_str(&format!("D,ROOFTOP,ACTUAL,2,\"2023/06/{day} {hh:02}:{mm:02}:00\",{region},77777,0.6,SATELLITE,\"x\"\n"));
        }
        s.push_str("C,\"END OF REPORT\",99\n");
        s
    }

    #[test]
    fn fixture_profile_averages_adds_pv_and_scales() {
        let mut errors = vec![];
        let mut pd = PriceDemand::default();
        read_price_and_demand(
            &price_fixture("SA1"),
            "p.csv",
            "SA1",
            date(),
            &mut pd,
            &mut errors,
        );
        let pv = read_rooftop_pv(&pv_fixture("SA1"), "pv.csv", "SA1", date(), &mut errors);
        assert!(errors.is_empty(), "{errors:?}");
        let profile = build_profile("SA1", date(), &pd, &pv).unwrap();
        // Half-hour h: demand 1000 + h, PV 10 (h + 1); peak underlying at h = 47: 1047 + 480.
        let k = 3000.0 / 1527.0;
        assert!((profile.scale_kw_per_mw - k).abs() < 1e-12);
        assert!((profile.day.demand_kw[0] - 1010.0 * k).abs() < 1e-9);
        assert!((profile.day.pv_kw[0] - 10.0 * k).abs() < 1e-9);
        // RRP of half-hour 0: mean of 51..=56 = 53.5 $/MWh.
        assert!((profile.day.tariff[0] - 0.0535).abs() < 1e-12);
        assert!((profile.day.demand_kw.iter().copied().fold(0.0, f64::max) - 3000.0).abs() < 1e-9);
        assert_eq!(profile.day.dt_h, 0.5);
    }

    #[test]
    fn bad_rows_name_file_and_line() {
        let text = price_fixture("NSW1").replacen(
            "NSW1,2023/06/13 00:10:00,1000,52,TRADE",
            "NSW1,2023/06/13 00:10:00,abc,52,TRADE",
            1,
        );
        let mut errors = vec![];
        read_price_and_demand(
            &text,
            "PRICE_AND_DEMAND_202306_NSW1.csv",
            "NSW1",
            date(),
            &mut PriceDemand::default(),
            &mut errors,
        );
        assert_eq!(errors.len(), 1);
        assert_eq!(errors[0].line, 4);
        assert!(
            errors[0]
                .to_string()
                .starts_with("PRICE_AND_DEMAND_202306_NSW1.csv:4:"),
            "{}",
            errors[0]
        );

        let truncated = price_fixture("NSW1").replacen(
            "NSW1,2023/06/13 00:15:00,1000,53,TRADE",
            "NSW1,2023/06/13 00:15:00",
            1,
        );
        let mut errors = vec![];
        read_price_and_demand(
            &truncated,
            "p.csv",
            "NSW1",
            date(),
            &mut PriceDemand::default(),
            &mut errors,
        );
        assert_eq!((errors.len(), errors[0].line), (1, 5), "{errors:?}");

        let pv =
            pv_fixture("NSW1").replacen(",NSW1,10,1,MEASUREMENT", ",NSW1,NaN,1,MEASUREMENT", 1);
        let mut errors = vec![];
        read_rooftop_pv(&pv, "pv.csv", "NSW1", date(), &mut errors);
        assert_eq!((errors.len(), errors[0].line), (1, 3), "{errors:?}");
    }

    #[test]
    fn missing_interval_region_or_date_is_an_error() {
        let mut errors = vec![];
        let mut pd = PriceDemand::default();
        let text =
            price_fixture("VIC1").replace("VIC1,2023/06/13 12:00:00,", "VIC1,2023/06/12 12:00:00,");
        read_price_and_demand(&text, "p.csv", "VIC1", date(), &mut pd, &mut errors);
        let pv = read_rooftop_pv(&pv_fixture("VIC1"), "pv.csv", "VIC1", date(), &mut errors);
        let err = build_profile("VIC1", date(), &pd, &pv)
            .unwrap_err()
            .to_string();
        assert!(err.contains("ending 12:00"), "{err}");

        // A region absent from the files.
        let mut pd = PriceDemand::default();
        read_price_and_demand(
            &price_fixture("VIC1"),
            "p.csv",
            "TAS1",
            date(),
            &mut pd,
            &mut errors,
        );
        assert!(build_profile("TAS1", date(), &pd, &pv).is_err());
        // A date absent from the files.
        let other = parse_date("2023-06-20").unwrap();
        let mut pd = PriceDemand::default();
        read_price_and_demand(
            &price_fixture("VIC1"),
            "p.csv",
            "VIC1",
            other,
            &mut pd,
            &mut errors,
        );
        assert!(
            build_profile("VIC1", other, &pd, &pv)
                .unwrap_err()
                .to_string()
                .contains("no price-and-demand row")
        );
        assert!(errors.is_empty());
    }

    #[test]
    fn duplicate_rows_are_refused() {
        let mut text = price_fixture("QLD1");
        text.push_str("QLD1,2023/06/13 00:05:00,1,1,TRADE\n");
        let mut errors = vec![];
        read_price_and_demand(
            &text,
            "p.csv",
            "QLD1",
            date(),
            &mut PriceDemand::default(),
            &mut errors,
        );
        assert!(errors[0].message.contains("duplicate"), "{errors:?}");
    }

    #[test]
    fn region_names_resolve() {
        assert_eq!(region_id("nsw"), Some("NSW1"));
        assert_eq!(region_id("TAS1"), Some("TAS1"));
        assert_eq!(region_id("WA"), None);
    }
}
