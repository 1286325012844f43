//! The shipped district profiles in `data/<date>/<REGION>.csv` and their manifest.

use anyhow::{Context, Result};
use bess_core::Day;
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

/// Load one region's profile; errors name the file (and line, for a malformed one).
pub fn load(data_dir: &Path, date: &str, region: &str) -> Result<Day> {
    let path = profile_path(data_dir, date, region);
    load_day_csv(&path).with_context(|| format!("no usable {region} profile for {date}; rebuild with `trainer import-aemo --date {date}`"))
}

pub fn load_day_csv(path: &Path) -> Result<Day> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(Day::from_csv_str(&text, &path.display().to_string())?)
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
