//! The page's view of the simulator: pick a shipped day, perturb it, run every solver through
//! the core's environment and safety layer, return figures and per-interval series.
//!
//! `simulate` is plain Rust (tested natively and in the browser against the same golden
//! files); the `#[wasm_bindgen]` exports only convert to and from JS values.

use bess_core::calendar::{self, Calendar, Split};
use bess_core::config::{FieldLimit, SYSTEM_LIMITS};
use bess_core::evaluation::{Evaluation, ScoredDay, SolverDay};
use bess_core::metrics::DayMetrics;
use bess_core::policy::{Algorithm, LearnedPolicy, PolicySetting};
use bess_core::safety::Correction;
use bess_core::scenario::ScenarioError;
use bess_core::schedules::AdamScheduleFile;
use bess_core::solver::{Schedule, ScheduleReplay, SetPoint, Solver};
use bess_core::{Day, Distribution, EnvConfig, NoiseModel, Scenario, SystemConfig};
use jiff::civil::Date;
use serde::{Deserialize, Serialize};
use thiserror::Error;
use wasm_bindgen::prelude::*;

/// The shipped profiles, compiled in so the page needs no second download.
pub const PROFILES: [(&str, &str); 5] = [
    ("NSW", include_str!("../../../data/2023-06-13/NSW.csv")),
    ("QLD", include_str!("../../../data/2023-06-13/QLD.csv")),
    ("SA", include_str!("../../../data/2023-06-13/SA.csv")),
    ("TAS", include_str!("../../../data/2023-06-13/TAS.csv")),
    ("VIC", include_str!("../../../data/2023-06-13/VIC.csv")),
];
pub const PROFILE_DATE: &str = "2023-06-13";

/// What the page asks for. The whole JS↔wasm contract is snake_case, like every file format
/// of the project; an unknown key (a typo, a camelCase name) is refused, never ignored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunOptions {
    pub region: String,
    /// The day, `YYYY-MM-DD` in the calendar (SPEC §1b); absent: the paper's day. A day other
    /// than the paper's needs its month loaded first (`Simulator.load_month`).
    #[serde(default)]
    pub date: Option<String>,
    /// Score the day the user uploaded (`Simulator.load_day_csv`) instead of an AEMO day; its
    /// forecast is the day itself, and noise is drawn on it as on any day.
    #[serde(default)]
    pub uploaded: bool,
    #[serde(default)]
    pub distribution: Distribution,
    #[serde(default = "default_envelope")]
    pub envelope: f64,
    #[serde(default)]
    pub seed: u64,
    /// Battery and grid; missing fields keep the SPEC's defaults.
    #[serde(default)]
    pub system: SystemConfig,
    /// Replaces the forecast tariff ($/kWh, one per interval) before noise is applied.
    #[serde(default)]
    pub tariff: Option<Vec<f64>>,
    /// The user's own battery set points (kW, discharge > 0), scored like every solver.
    #[serde(default)]
    pub user_battery_kw: Option<Vec<f64>>,
    /// Score the other algorithms' policies too (DDPG, TD3, PPO, A2C: `trainer sweep`'s): the
    /// paper-day comparison's in the paper's setting, the calendar comparison's anywhere else.
    #[serde(default)]
    pub other_algorithms: bool,
}

fn default_envelope() -> f64 {
    bess_core::uncertainty::DEFAULT_ENVELOPE
}

impl RunOptions {
    /// The AEMO tariff, the default battery and the SPEC envelope: the settings the shipped
    /// Adam schedules were solved for, so only then are they replayed.
    fn is_shipped_setting(&self) -> bool {
        self.on_paper_day()
            && self.tariff.is_none()
            && self.system == SystemConfig::default()
            && self.envelope == default_envelope()
    }
}

impl RunOptions {
    /// The day asked for. Whether its month is there is the calendar's to say (`nominal_day`):
    /// outside SPEC §1b's calendar only a month the page loaded (one added after it) serves.
    pub fn date(&self) -> Result<Date, RunError> {
        let Some(text) = &self.date else {
            return Ok(calendar::PAPER_DAY);
        };
        text.parse()
            .map_err(|_| RunError::Date(format!("`{text}` is not a date like 2023-06-13")))
    }

    fn on_paper_day(&self) -> bool {
        !self.uploaded && self.date().is_ok_and(|d| d == calendar::PAPER_DAY)
    }
}

#[derive(Debug, Error)]
pub enum RunError {
    #[error("date: {0}")]
    Date(String),
    #[error("settings: {0}")]
    Settings(String),
    #[error("unknown region `{0}` (choose NSW, QLD, SA, TAS or VIC)")]
    UnknownRegion(String),
    #[error("battery/grid setting: {0}")]
    Config(#[from] bess_core::config::ConfigError),
    #[error("uncertainty: {0}")]
    Noise(#[from] bess_core::uncertainty::NoiseError),
    #[error("{0}")]
    Day(#[from] ScenarioError),
    #[error("{field}: expected {expected} values, got {got}")]
    Length {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{field}[{index}] = {value} is not a finite number")]
    NotFinite {
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error("{0}")]
    Solver(#[from] bess_core::solver::SolverError),
    #[error("policy: {0}")]
    Policy(String),
}

impl RunError {
    /// The `RunOptions` field at fault (`system.capacity_kwh`, `tariff`, ...), for the page to
    /// put its message beside the right input; `None` when no one field is.
    pub fn field(&self) -> Option<String> {
        match self {
            RunError::UnknownRegion(_) => Some("region".into()),
            RunError::Date(_) => Some("date".into()),
            RunError::Config(e) => Some(format!("system.{}", e.field)),
            RunError::Noise(_) => Some("envelope".into()),
            RunError::Length { field, .. } | RunError::NotFinite { field, .. } => {
                Some((*field).into())
            }
            RunError::Settings(_)
            | RunError::Day(_)
            | RunError::Solver(_)
            | RunError::Policy(_) => None,
        }
    }
}

/// Read `RunOptions` from JSON. serde-wasm-bindgen looks up only the fields a struct declares,
/// so it cannot see an unknown key: the options go through JSON, where `deny_unknown_fields`
/// holds and the error names the key.
pub fn parse_options(json: &str) -> Result<RunOptions, RunError> {
    serde_json::from_str(json).map_err(|e| RunError::Settings(e.to_string()))
}

/// Trained SAC policies, shipped Adam schedules and calendar months the page has loaded.
#[derive(Default)]
pub struct Policies {
    calendar: Calendar,
    /// The user's own day (the CLI's day CSV), and the name it came under.
    uploaded: Option<(String, Day)>,
    /// By name (`<REGION>_<distribution>`, `policy::policy_names_for`); another algorithm's
    /// under `<algorithm>/<REGION>_<distribution>`, so it never acts as SAC.
    loaded: Vec<(String, LearnedPolicy)>,
    adam: Vec<(String, Distribution, AdamScheduleFile<serde_json::Value>)>,
}

fn pair_distribution(name: &str, file: &str) -> Result<Distribution, RunError> {
    Distribution::from_name(name)
        .ok_or_else(|| RunError::Policy(format!("{file}: unknown distribution `{name}`")))
}

impl Policies {
    /// Load a policy from its manifest JSON and safetensors bytes (errors name `file`).
    pub fn load(
        &mut self,
        manifest_json: &str,
        weights: &[u8],
        file: &str,
    ) -> Result<(), RunError> {
        let (policy, manifest) = LearnedPolicy::load(manifest_json, weights, file)
            .map_err(|e| RunError::Policy(e.to_string()))?;
        if manifest.distribution != bess_core::policy::MIXED_NOISE {
            pair_distribution(&manifest.distribution, file)?;
        }
        let pair = format!(
            "{}_{}",
            manifest.region.to_ascii_uppercase(),
            manifest.distribution
        );
        let name = match manifest.algorithm {
            Algorithm::Sac => pair,
            other => format!("{}/{pair}", other.name()),
        };
        self.loaded.retain(|(n, _)| *n != name);
        self.loaded.push((name, policy));
        Ok(())
    }

    /// Take the user's day (the day CSV of `trainer scenario` and `evaluate --day`). A bad
    /// file is an error naming its line and field, and the day loaded before stays.
    pub fn load_day_csv(&mut self, text: &str, file: &str) -> Result<usize, RunError> {
        let day = Day::from_csv_str(text, file)?;
        let len = day.len();
        self.uploaded = Some((file.to_string(), day));
        Ok(len)
    }

    /// Load a region-month of the calendar (`calendar/<REGION>/<YYYY-MM>.csv`).
    pub fn load_month(
        &mut self,
        region: &str,
        month: &str,
        text: &str,
        file: &str,
    ) -> Result<usize, RunError> {
        let region = profile_name(region)?;
        self.calendar
            .add_month(region, month, text, file)
            .map_err(|e| RunError::Date(e.to_string()))
    }

    /// Load a pair's Adam schedules (`policies/adam/<REGION>_<dist>.json`).
    pub fn load_adam(&mut self, json: &str, file: &str) -> Result<(), RunError> {
        let schedules: AdamScheduleFile<serde_json::Value> =
            serde_json::from_str(json).map_err(|e| RunError::Policy(format!("{file}: {e}")))?;
        let distribution = pair_distribution(&schedules.distribution, file)?;
        let region = schedules.region.to_ascii_uppercase();
        self.adam
            .retain(|(r, d, _)| !(*r == region && *d == distribution));
        self.adam.push((region, distribution, schedules));
        Ok(())
    }

    /// The loaded policy that acts for the run (`policy::policy_names_for`), by name: the
    /// paper's in its exact setting, one trained across the calendar anywhere else.
    fn for_run(&self, options: &RunOptions) -> Option<(&str, &LearnedPolicy)> {
        let setting = if options.is_shipped_setting() {
            PolicySetting::PaperDay
        } else {
            PolicySetting::AnyDay
        };
        self.get(&options.region, options.distribution, setting)
    }

    /// The first loaded policy for the pair in `setting`'s order, by name.
    fn get(
        &self,
        region: &str,
        distribution: Distribution,
        setting: PolicySetting,
    ) -> Option<(&str, &LearnedPolicy)> {
        bess_core::policy::policy_names_for(region, distribution.name(), setting)
            .iter()
            .find_map(|name| self.loaded.iter().find(|(n, _)| n == name))
            .map(|(n, p)| (n.as_str(), p))
    }

    /// The other algorithms' policies for the run, in `Algorithm::ALL`'s order, as SAC's are
    /// found: in the paper's setting the comparison's policy for exactly the pair (trained on
    /// that day) first; then, and anywhere else only, the calendar comparison's (trained across
    /// the calendar, pooled as `policy::pooled_policy_names` names them). A paper-day policy
    /// never acts off its day.
    fn other_algorithms(&self, options: &RunOptions) -> Vec<&LearnedPolicy> {
        if !options.other_algorithms {
            return Vec::new();
        }
        let (region, distribution) = (&options.region, options.distribution.name());
        let mut names = Vec::new();
        if options.is_shipped_setting() {
            names.push(format!("{}_{distribution}", region.to_ascii_uppercase()));
        }
        names.extend(bess_core::policy::pooled_policy_names(region, distribution));
        Algorithm::ALL
            .into_iter()
            .filter(|a| *a != Algorithm::Sac)
            .filter_map(|a| {
                names.iter().find_map(|name| {
                    let name = format!("{}/{name}", a.name());
                    self.loaded.iter().find(|(n, _)| *n == name).map(|(_, p)| p)
                })
            })
            .collect()
    }

    /// The shipped Adam schedule for exactly the day `options` describes, if there is one.
    fn adam_schedule(&self, options: &RunOptions) -> Option<&Schedule> {
        if !options.is_shipped_setting() {
            return None;
        }
        let (_, _, file) = self.adam.iter().find(|(r, d, _)| {
            r.eq_ignore_ascii_case(&options.region) && *d == options.distribution
        })?;
        (file.envelope == options.envelope && file.system == options.system)
            .then(|| file.day(options.seed).map(|d| &d.schedule))
            .flatten()
    }
}

/// One solver's day, columnar for plotting (uPlot takes `[x, y1, ...]` arrays).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolverRun {
    pub solver: Solver,
    pub metrics: DayMetrics,
    pub grid_kw: Vec<f64>,
    pub battery_kw: Vec<f64>,
    /// Proposed before the safety layer, so the page can show what it corrected.
    pub proposed_battery_kw: Vec<f64>,
    /// SOC at each interval boundary (T + 1 values).
    pub soc: Vec<f64>,
    pub cumulative_cost: Vec<f64>,
    pub curtailed_kw: Vec<f64>,
    pub unserved_kw: Vec<f64>,
    /// Per interval: the last safety-layer rule that changed the set points.
    pub correction: Vec<Correction>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub region: String,
    pub date: String,
    /// Which part of SPEC §1b's split the day is in.
    pub split: Option<Split>,
    pub dt_h: f64,
    pub nominal: Day,
    pub realised: Day,
    pub entropy_bits: [f64; 4],
    pub solvers: Vec<SolverRun>,
    /// Where SAC ran outside what it was trained on, setting by setting: another battery or
    /// grid, envelope or noise, or (for a policy of the paper's setting, trained on 13 June
    /// 2023) another day. Empty inside its training.
    pub sac_outside_training: Vec<TrainingDeparture>,
    /// The policy SAC acted with (`<REGION>_<dist>`), if one is loaded for the pair.
    pub sac_policy: Option<String>,
    /// How many trainings' actors it combines (1, or an ensemble's members; 0 without one).
    pub sac_actors: usize,
    /// How an ensemble combines them (`EnsembleAction::name`: "mean", "median-where-split");
    /// absent for one actor.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sac_combine: Option<&'static str>,
    /// An ensemble's late-spike members (`policy::LateSpikeMembers`) and whether they act on
    /// this day; absent without them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sac_late_spike: Option<LateSpikeToday>,
}

/// What the page says of an ensemble's late-spike members on the day run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LateSpikeToday {
    /// How many of `sac_actors` they are (the rest are the day-to-day members).
    pub members: usize,
    /// The day's forecast opens their gate: they act, the others do not.
    pub acting: bool,
    /// The gate: a price in the day's last `last_hours` hours, `above_median` $/kWh or more
    /// above the day's median.
    pub last_hours: f64,
    pub above_median: f64,
}

/// The region's name as the shipped data spells it.
fn profile_name(region: &str) -> Result<&'static str, RunError> {
    PROFILES
        .iter()
        .find(|(name, _)| name.eq_ignore_ascii_case(region))
        .map(|(name, _)| *name)
        .ok_or_else(|| RunError::UnknownRegion(region.to_string()))
}

/// The paper's day of a region (compiled in).
pub fn profile(region: &str) -> Result<Day, RunError> {
    let name = profile_name(region)?;
    let text = PROFILES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .unwrap_or_default();
    Ok(Day::from_csv_str(
        text,
        &format!("data/{PROFILE_DATE}/{name}.csv"),
    )?)
}

fn check_series(field: &'static str, values: &[f64], expected: usize) -> Result<(), RunError> {
    if values.len() != expected {
        return Err(RunError::Length {
            field,
            expected,
            got: values.len(),
        });
    }
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((index, &value)) => Err(RunError::NotFinite {
            field,
            index,
            value,
        }),
        None => Ok(()),
    }
}

fn solver_run(run: &SolverDay) -> SolverRun {
    let intervals = &run.trace.intervals;
    let series =
        |f: fn(&bess_core::physics::IntervalOutcome) -> f64| intervals.iter().map(f).collect();
    let mut cumulative = 0.0;
    SolverRun {
        solver: run.solver(),
        metrics: run.metrics.clone(),
        grid_kw: series(|i| i.safety.grid_kw),
        battery_kw: series(|i| i.safety.battery_kw),
        proposed_battery_kw: series(|i| i.safety.proposed_battery_kw),
        soc: run.trace.soc_path(),
        cumulative_cost: intervals
            .iter()
            .map(|i| {
                cumulative += i.cost;
                cumulative
            })
            .collect(),
        curtailed_kw: series(|i| i.safety.curtailed_kw),
        unserved_kw: series(|i| i.safety.unserved_kw),
        correction: intervals
            .iter()
            .map(|i| i.safety.corrections.last())
            .collect(),
    }
}

/// The forecast day `options` describe: the region's day (the paper's, compiled in, or a
/// loaded calendar month's) with the page's tariff.
fn nominal_day(options: &RunOptions, policies: &Policies) -> Result<Day, RunError> {
    let date = options.date()?;
    let calendar = &policies.calendar;
    let mut nominal = if options.uploaded {
        let (_, day) = policies.uploaded.as_ref().ok_or_else(|| {
            RunError::Date("no day has been uploaded (Simulator.load_day_csv)".into())
        })?;
        day.clone()
    } else if date == calendar::PAPER_DAY {
        profile(&options.region)?
    } else {
        calendar
            .day(profile_name(&options.region)?, date)
            .map_err(|e| RunError::Date(e.to_string()))?
            .clone()
    };
    if let Some(tariff) = &options.tariff {
        check_series("tariff", tariff, nominal.len())?;
        nominal.tariff.clone_from(tariff);
    }
    Ok(nominal)
}

fn replay(solver: Solver, set_points: Vec<SetPoint>) -> Box<ScheduleReplay> {
    Box::new(ScheduleReplay {
        solver,
        schedule: Schedule {
            set_points,
            report: Default::default(),
        },
    })
}

/// Run every solver on the requested day. `clock` returns seconds (the page passes
/// `performance.now()`, tests a constant so results are reproducible).
/// One setting of a run outside what the acting policy was trained on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingDeparture {
    /// The setting, as `RunError::field` names it (`system.capacity_kwh`, `envelope`, `dist`,
    /// `date`).
    pub field: String,
    /// The run's value, and what the policy was trained on.
    pub value: String,
    pub trained: String,
}

/// Every setting of `options` outside the training of the policy `name` with environment
/// `env`: the battery and grid field by field, the envelope, the noise, and the day for a
/// policy of the paper's setting (one not reading the forecast: trained on 13 June 2023).
fn training_departures(
    name: &str,
    env: &EnvConfig,
    options: &RunOptions,
) -> Vec<TrainingDeparture> {
    let departure = |field: &str, value: String, trained: String| TrainingDeparture {
        field: field.to_string(),
        value,
        trained,
    };
    let mut departures: Vec<TrainingDeparture> = options
        .system
        .differences(&env.system)
        .into_iter()
        .map(|(field, run, trained)| {
            departure(
                &format!("system.{field}"),
                run.to_string(),
                trained.to_string(),
            )
        })
        .collect();
    if options.envelope != default_envelope() {
        let (run, trained) = (options.envelope, default_envelope());
        departures.push(departure("envelope", run.to_string(), trained.to_string()));
    }
    let noise = options.distribution.name();
    if !bess_core::policy::trained_for(name, noise) {
        let trained = name.rsplit_once('_').map_or(name, |(_, noise)| noise);
        departures.push(departure("dist", noise.to_string(), trained.to_string()));
    }
    let paper_day_policy = env.obs_mode != bess_core::ObsMode::Forecast;
    if paper_day_policy && !options.on_paper_day() {
        let day = match options.date() {
            Ok(date) if !options.uploaded => date.to_string(),
            _ => "your uploaded day".to_string(),
        };
        departures.push(departure("date", day, calendar::PAPER_DAY.to_string()));
    }
    departures
}

pub fn simulate(
    options: &RunOptions,
    policies: &Policies,
    clock: &dyn Fn() -> f64,
) -> Result<RunResult, RunError> {
    options.system.validate()?;
    let noise = NoiseModel::new(options.distribution, options.envelope)?;
    let nominal = nominal_day(options, policies)?;
    let scenario = Scenario::sample(&nominal, &noise, options.seed);
    let mut evaluation = Evaluation::standard();
    let mut sac_outside_training = Vec::new();
    let mut sac_policy = None;
    let mut sac_actors = 0;
    let mut sac_combine = None;
    let mut sac_late_spike = None;
    if let Some((name, policy)) = policies.for_run(options) {
        sac_outside_training = training_departures(name, &policy.env, options);
        sac_policy = Some(name.to_string());
        sac_actors = policy.net.actor_count();
        sac_combine = (sac_actors > 1).then(|| policy.net.combine().name());
        sac_late_spike = policy.net.late_spike_members().map(|late| LateSpikeToday {
            members: sac_actors - late.first_actor,
            acting: late.opens(&scenario.nominal),
            last_hours: late.last_hours,
            above_median: late.above_median,
        });
        evaluation.push(Box::new(LearnedPolicy::new(
            policy.net.clone(),
            policy.env.clone(),
            policy.algorithm,
        )));
    }
    for other in policies.other_algorithms(options) {
        evaluation.push(Box::new(LearnedPolicy::new(
            other.net.clone(),
            other.env.clone(),
            other.algorithm,
        )));
    }
    if let Some(adam) = policies.adam_schedule(options) {
        evaluation.push(replay(Solver::Adam, adam.set_points.clone()));
    }
    if let Some(user) = &options.user_battery_kw {
        check_series("user_battery_kw", user, nominal.len())?;
        let set_points = user
            .iter()
            .map(|&battery_kw| SetPoint::Battery { battery_kw })
            .collect();
        evaluation.push(replay(Solver::User, set_points));
    }
    let scored: ScoredDay = evaluation.score(&scenario, &options.system, clock)?;
    let date = options.date()?;
    let uploaded = options
        .uploaded
        .then(|| policies.uploaded.as_ref().map(|(f, _)| f.clone()))
        .flatten();
    Ok(RunResult {
        region: options.region.to_ascii_uppercase(),
        date: uploaded.clone().unwrap_or_else(|| date.to_string()),
        split: if uploaded.is_some() {
            None
        } else {
            Split::of(date)
        },
        dt_h: scenario.dt_h(),
        entropy_bits: scenario.entropy_bits,
        nominal: scenario.nominal,
        realised: scenario.realised,
        solvers: scored.runs.iter().map(solver_run).collect(),
        sac_outside_training,
        sac_policy,
        sac_actors,
        sac_combine,
        sac_late_spike,
    })
}

/// One solver as the page lists it.
#[derive(Clone, Debug, Serialize)]
pub struct SolverInfo {
    pub solver: Solver,
    pub label: &'static str,
    pub sees: &'static str,
}

/// What the page needs to know of the model, so `app.js` repeats none of Rust's numbers.
#[derive(Clone, Debug, Serialize)]
pub struct Catalog {
    pub solvers: Vec<SolverInfo>,
    pub regions: Vec<&'static str>,
    pub distributions: Vec<&'static str>,
    pub date: &'static str,
    /// The calendar's first and last day (SPEC §1b).
    pub first_day: String,
    pub last_day: String,
    /// Intervals of the shipped days.
    pub intervals: usize,
    pub dt_h: f64,
    pub default_envelope: f64,
    /// The SPEC's battery and grid.
    pub system: SystemConfig,
    /// The range of each `system` field.
    pub limits: Vec<FieldLimit>,
}

pub fn catalog() -> Result<Catalog, RunError> {
    let day = profile(PROFILES[0].0)?;
    Ok(Catalog {
        solvers: Solver::ALL
            .into_iter()
            .map(|solver| SolverInfo {
                solver,
                label: solver.label(),
                sees: solver.sees(),
            })
            .collect(),
        regions: PROFILES.iter().map(|(name, _)| *name).collect(),
        distributions: Distribution::ALL.iter().map(|d| d.name()).collect(),
        date: PROFILE_DATE,
        first_day: calendar::FIRST_DAY.to_string(),
        last_day: calendar::LAST_DAY.to_string(),
        intervals: day.len(),
        dt_h: day.dt_h,
        default_envelope: default_envelope(),
        system: SystemConfig::default(),
        limits: SYSTEM_LIMITS.to_vec(),
    })
}

/// The error the page gets: an `Error` whose `message` is the whole story and whose `field`
/// names the settings field at fault (absent when none is).
fn js_error(err: RunError) -> JsValue {
    let error = js_sys::Error::new(&err.to_string());
    if let Some(field) = err.field() {
        let _ = js_sys::Reflect::set(&error, &"field".into(), &field.into());
    }
    error.into()
}

fn to_js<T: Serialize>(value: &T) -> Result<JsValue, JsValue> {
    // Plain objects (not Maps) for the page; `null` for `None`.
    value
        .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(|e| js_error(RunError::Settings(e.to_string())))
}

/// `RunOptions` from a JS object (see `parse_options`).
fn options_from_js(options: &JsValue) -> Result<RunOptions, JsValue> {
    let json = js_sys::JSON::stringify(options)
        .map_err(|_| js_error(RunError::Settings("options are not a plain object".into())))?;
    parse_options(&String::from(json)).map_err(js_error)
}

fn now_seconds() -> f64 {
    // `performance` exists in windows and workers; Date.now() is the fallback.
    let performance =
        js_sys::Reflect::get(&js_sys::global(), &JsValue::from_str("performance")).ok();
    match performance.and_then(|p| {
        js_sys::Reflect::get(&p, &JsValue::from_str("now"))
            .ok()
            .map(|f| (p, f))
    }) {
        Some((p, now)) if now.is_function() => {
            let now: js_sys::Function = now.into();
            now.call0(&p)
                .ok()
                .and_then(|v| v.as_f64())
                .unwrap_or_else(js_sys::Date::now)
                / 1000.0
        }
        _ => js_sys::Date::now() / 1000.0,
    }
}

/// The simulator as the page sees it.
#[wasm_bindgen]
pub struct Simulator {
    policies: Policies,
}

#[wasm_bindgen]
impl Simulator {
    #[wasm_bindgen(constructor)]
    pub fn new() -> Simulator {
        console_error_panic_hook::set_once();
        Simulator {
            policies: Policies::default(),
        }
    }

    /// Load a trained SAC policy (`policies/<REGION>_<dist>.json` and `.safetensors`).
    pub fn load_policy(
        &mut self,
        manifest_json: &str,
        weights: &[u8],
        file: &str,
    ) -> Result<(), JsValue> {
        self.policies
            .load(manifest_json, weights, file)
            .map_err(js_error)
    }

    /// Take the user's own day (the day CSV format); returns its number of intervals. A bad
    /// file is an `Error` naming the line and field; the day loaded before stays.
    pub fn load_day_csv(&mut self, text: &str, file: &str) -> Result<usize, JsValue> {
        self.policies.load_day_csv(text, file).map_err(js_error)
    }

    /// Load a region-month of the calendar (`calendar/<REGION>/<YYYY-MM>.csv`); returns its
    /// number of days.
    pub fn load_month(
        &mut self,
        region: &str,
        month: &str,
        text: &str,
        file: &str,
    ) -> Result<usize, JsValue> {
        self.policies
            .load_month(region, month, text, file)
            .map_err(js_error)
    }

    /// Load a pair's shipped Adam schedules (`policies/adam/<REGION>_<dist>.json`); `run` then
    /// replays the one for its seed when the settings are the ones it was solved for.
    pub fn load_adam(&mut self, json: &str, file: &str) -> Result<(), JsValue> {
        self.policies.load_adam(json, file).map_err(js_error)
    }

    /// The solvers with their labels, regions, distributions, the day's length, the SPEC's
    /// battery and grid and each field's limits (`Catalog`).
    pub fn catalog(&self) -> Result<JsValue, JsValue> {
        to_js(&catalog().map_err(js_error)?)
    }

    /// The nominal (forecast) day of a region on `date` (`YYYY-MM-DD`; its month loaded, or
    /// the paper's day), before any tariff edit.
    pub fn day(&self, region: &str, date: &str) -> Result<JsValue, JsValue> {
        let options =
            parse_options(&serde_json::json!({ "region": region, "date": date }).to_string())
                .map_err(js_error)?;
        to_js(&nominal_day(&options, &self.policies).map_err(js_error)?)
    }

    /// The policy names that may act for a region and distribution, preferred first
    /// (`policy::policy_names_for`), as `{ paper_day, any_day }`: the page fetches the first it
    /// has of each, and every run picks by its own setting.
    pub fn policy_names(&self, region: &str, distribution: &str) -> Result<JsValue, JsValue> {
        let names = |setting| bess_core::policy::policy_names_for(region, distribution, setting);
        to_js(&serde_json::json!({
            "paper_day": names(PolicySetting::PaperDay),
            "any_day": names(PolicySetting::AnyDay),
        }))
    }

    /// The day the user uploaded (`load_day_csv`), before any tariff edit.
    pub fn uploaded_day(&self) -> Result<JsValue, JsValue> {
        let options = parse_options(r#"{"region": "NSW", "uploaded": true}"#).map_err(js_error)?;
        to_js(&nominal_day(&options, &self.policies).map_err(js_error)?)
    }

    /// Run every solver (and the user's schedule, if given) on the day `options` describes.
    /// Errors are `Error`s with a `field` naming the setting at fault.
    pub fn run(&self, options: JsValue) -> Result<JsValue, JsValue> {
        let options = options_from_js(&options)?;
        let result = simulate(&options, &self.policies, &now_seconds).map_err(js_error)?;
        to_js(&result)
    }

    /// Throughput and latency in this browser (figures for BENCHMARKS.md): environment steps/s
    /// over `env_steps` steps, and the median of `repeats` scored days (every solver, through
    /// `Evaluation`) and SAC rollouts (ms).
    pub fn bench(&self, region: &str, env_steps: u32, repeats: u32) -> Result<JsValue, JsValue> {
        use bess_core::env::{EnvConfig, Environment};
        let err = |e: &dyn std::fmt::Display| js_error(RunError::Settings(e.to_string()));
        let day = profile(region).map_err(js_error)?;
        let noise = NoiseModel::default();
        let mut env =
            Environment::new(EnvConfig::default(), day.clone(), noise).map_err(|e| err(&e))?;
        env.reset(Some(0));
        let mut a = 0.37_f64;
        let mut reward = 0.0;
        let start = now_seconds();
        for _ in 0..env_steps {
            a = if a > 0.9 { a - 1.8 } else { a + 0.113 };
            let step = env.step(&[a]).map_err(|e| err(&e))?;
            reward += step.reward;
            if step.terminated {
                env.reset(None);
            }
        }
        let env_seconds = now_seconds() - start;
        let median_ms = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN) * 1e3
        };
        let system = SystemConfig::default();
        let (mut optimum, mut sac) = (Vec::new(), Vec::new());
        let mut evaluation = Evaluation::default();
        if let Some((_, p)) =
            self.policies
                .get(region, Distribution::Uniform, PolicySetting::PaperDay)
        {
            evaluation.push(Box::new(LearnedPolicy::new(
                p.net.clone(),
                p.env.clone(),
                p.algorithm,
            )));
        }
        for seed in 0..repeats.max(1) {
            let scenario = Scenario::sample(&day, &noise, u64::from(seed));
            let scored = evaluation
                .score(&scenario, &system, &now_seconds)
                .map_err(|e| err(&e))?;
            optimum.push(scored.optimum().metrics.wall_time_s);
            sac.extend(scored.get(Solver::Sac).map(|r| r.metrics.wall_time_s));
        }
        let result = serde_json::json!({
            "env_steps_per_second": f64::from(env_steps) / env_seconds,
            "env_reward_checksum": reward,
            "optimum_median_ms": median_ms(optimum),
            "sac_rollout_median_ms": if sac.is_empty() { serde_json::Value::Null } else { median_ms(sac).into() },
            "repeats": repeats,
        });
        to_js(&result)
    }

    /// The optimum on every calendar day loaded (`load_month`), as AEMO gave it: how many,
    /// the median, p99 and worst solve time in this browser (ms) and the slowest day.
    pub fn bench_optimum_calendar(&self) -> Result<JsValue, JsValue> {
        let system = SystemConfig::default();
        let mut times = Vec::new();
        let mut worst = (0.0, String::new());
        for (region, date, day) in self.policies.calendar.days() {
            let start = now_seconds();
            bess_core::optimum::solve(&system, day)
                .map_err(|e| js_error(RunError::Settings(e.to_string())))?;
            let ms = 1e3 * (now_seconds() - start);
            if ms > worst.0 {
                worst = (ms, format!("{region} {date}"));
            }
            times.push(ms);
        }
        times.sort_by(f64::total_cmp);
        let at = |q: f64| {
            times
                .get(((times.len().max(1) - 1) as f64 * q).round() as usize)
                .copied()
        };
        to_js(&serde_json::json!({
            "days": times.len(),
            "median_ms": at(0.5),
            "p99_ms": at(0.99),
            "worst_ms": worst.0,
            "worst_day": worst.1,
        }))
    }

    /// The realised day as CSV (`interval,demand_kw,pv_kw,tariff,battery_cost`), for `trainer evaluate --day`.
    pub fn realised_csv(&self, options: JsValue) -> Result<String, JsValue> {
        let options = options_from_js(&options)?;
        let noise = NoiseModel::new(options.distribution, options.envelope)
            .map_err(|e| js_error(e.into()))?;
        let nominal = nominal_day(&options, &self.policies).map_err(js_error)?;
        Ok(Scenario::sample(&nominal, &noise, options.seed)
            .realised
            .to_csv_string())
    }
}

impl Default for Simulator {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_are_refused_by_name_not_ignored() {
        for (json, key) in [
            (r#"{"region": "NSW", "system": {"eta_c": 0}}"#, "eta_c"),
            (
                r#"{"region": "NSW", "userBatteryKw": [0]}"#,
                "userBatteryKw",
            ),
            (r#"{"region": "NSW", "sed": 3}"#, "sed"),
        ] {
            let err = parse_options(json).unwrap_err().to_string();
            assert!(err.contains(&format!("unknown field `{key}`")), "{err}");
        }
        let options = parse_options(r#"{"region": "SA", "system": {"eta_charge": 0.9}}"#).unwrap();
        assert_eq!(options.system.eta_charge, 0.9);
        assert_eq!(
            options.system.eta_discharge,
            SystemConfig::default().eta_discharge
        );
    }

    #[test]
    fn a_run_outside_the_policy_s_training_names_each_setting_and_what_it_was_trained_on() {
        let run = r#"{"region": "SA", "date": "2024-02-14", "distribution": "none",
            "envelope": 0.2, "system": {"capacity_kwh": 40000, "eta_charge": 0.9}}"#;
        let options = parse_options(run).unwrap();
        let paper_policy = EnvConfig::default();
        assert_ne!(paper_policy.obs_mode, bess_core::ObsMode::Forecast);
        let named = |name, env: &EnvConfig, options: &RunOptions| -> Vec<[String; 3]> {
            training_departures(name, env, options)
                .into_iter()
                .map(|d| [d.field, d.value, d.trained])
                .collect()
        };
        let expected = [
            ["system.capacity_kwh", "40000", "20000"],
            ["system.eta_charge", "0.9", "0.95"],
            ["envelope", "0.2", "0.1"],
            ["dist", "none", "uniform"],
            ["date", "2024-02-14", "2023-06-13"],
        ]
        .map(|d| d.map(String::from));
        assert_eq!(named("SA_uniform", &paper_policy, &options), expected);
        // A policy trained across the calendar on mixed noise: any day, and `none` too.
        let calendar_policy = EnvConfig {
            obs_mode: bess_core::ObsMode::Forecast,
            ..EnvConfig::default()
        };
        assert_eq!(
            named("ALL_mixed", &calendar_policy, &options),
            expected[..3]
        );
        let inside = parse_options(r#"{"region": "SA", "date": "2024-02-14"}"#).unwrap();
        assert!(named("ALL_mixed", &calendar_policy, &inside).is_empty());
    }

    #[test]
    fn errors_name_the_settings_field_at_fault() {
        let mut options = parse_options(r#"{"region": "SA"}"#).unwrap();
        options.system.capacity_kwh = 0.0;
        let err = simulate(&options, &Policies::default(), &|| 0.0).unwrap_err();
        assert_eq!(err.field().as_deref(), Some("system.capacity_kwh"));
        options.system = SystemConfig::default();
        options.user_battery_kw = Some(vec![0.0; 47]);
        let err = simulate(&options, &Policies::default(), &|| 0.0).unwrap_err();
        assert_eq!(err.field().as_deref(), Some("user_battery_kw"));
        options.region = "WA".into();
        let err = simulate(&options, &Policies::default(), &|| 0.0).unwrap_err();
        assert_eq!(err.field().as_deref(), Some("region"));
    }

    #[test]
    fn an_uploaded_day_is_scored_and_a_bad_one_is_refused_by_line() {
        let mut policies = Policies::default();
        let mut options =
            parse_options(r#"{"region": "NSW", "uploaded": true, "distribution": "none"}"#)
                .unwrap();
        assert!(
            simulate(&options, &policies, &|| 0.0).is_err(),
            "nothing uploaded yet"
        );
        let day = profile("SA").unwrap().to_csv_string();
        assert_eq!(policies.load_day_csv(&day, "mine.csv").unwrap(), 48);
        let result = simulate(&options, &policies, &|| 0.0).unwrap();
        assert_eq!((result.date.as_str(), result.split), ("mine.csv", None));
        assert_eq!(result.nominal, profile("SA").unwrap());
        let cut: String = day.lines().take(30).map(|l| format!("{l}\n")).collect();
        let err = policies
            .load_day_csv(&cut, "cut.csv")
            .unwrap_err()
            .to_string();
        assert!(err.contains("cut.csv, line 30"), "{err}");
        let bad = day.replacen("\n5,", "\n5,x", 1);
        let err = policies
            .load_day_csv(&bad, "bad.csv")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bad.csv, line 7: demand_kw"), "{err}");
        // The good day stays.
        options.seed = 1;
        assert_eq!(
            simulate(&options, &policies, &|| 0.0).unwrap().date,
            "mine.csv"
        );
    }

    /// A day after the calendar is refused until its month is loaded (a month added with
    /// `import-aemo --calendar --add` before the page was built), then scored, outside the split.
    #[test]
    fn a_month_after_the_calendar_serves_once_loaded() {
        let mut policies = Policies::default();
        let options =
            parse_options(r#"{"region": "SA", "date": "2024-06-13", "distribution": "none"}"#)
                .unwrap();
        let err = simulate(&options, &policies, &|| 0.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("2024-06-13 is outside the calendar"), "{err}");
        let day = profile("SA").unwrap();
        let month = calendar::month_to_csv(&std::collections::BTreeMap::from([(
            jiff::civil::date(2024, 6, 13),
            day.clone(),
        )]));
        assert_eq!(
            policies
                .load_month("SA", "2024-06", &month, "calendar/SA/2024-06.csv")
                .unwrap(),
            1
        );
        let result = simulate(&options, &policies, &|| 0.0).unwrap();
        assert_eq!((result.date.as_str(), result.split), ("2024-06-13", None));
        assert_eq!(result.nominal, day);
    }

    #[test]
    fn the_catalog_lists_every_solver_and_the_spec_system() {
        let catalog = catalog().unwrap();
        assert_eq!(catalog.solvers.len(), Solver::ALL.len());
        assert_eq!(catalog.intervals, 48);
        assert_eq!(catalog.system, SystemConfig::default());
        let capacity = catalog
            .limits
            .iter()
            .find(|l| l.field == "capacity_kwh")
            .unwrap();
        assert!(capacity.min_exclusive && capacity.min == 0.0);
        let json = serde_json::to_value(&catalog).unwrap();
        assert_eq!(json["solvers"][1]["solver"], "day-ahead");
    }

    #[test]
    fn shipped_adam_schedules_replay_only_on_their_own_day() {
        let mut policies = Policies::default();
        policies
            .load_adam(
                include_str!("../../../policies/adam/NSW_uniform.json"),
                "adam/NSW_uniform.json",
            )
            .unwrap();
        let mut options =
            parse_options(r#"{"region": "NSW", "distribution": "uniform", "seed": 2}"#).unwrap();
        let solvers = |o: &RunOptions| -> Vec<Solver> {
            simulate(o, &policies, &|| 0.0)
                .unwrap()
                .solvers
                .iter()
                .map(|s| s.solver)
                .collect()
        };
        assert!(solvers(&options).contains(&Solver::Adam));
        options.seed = 77;
        assert!(!solvers(&options).contains(&Solver::Adam));
        options.seed = 2;
        options.system.capacity_kwh = 10_000.0;
        assert!(!solvers(&options).contains(&Solver::Adam));
    }

    #[test]
    fn other_algorithms_act_only_where_they_were_trained() {
        let mut policies = Policies::default();
        let load = |policies: &mut Policies, manifest: &str, weights: &[u8], file: &str| {
            policies.load(manifest, weights, file).unwrap();
        };
        load(
            &mut policies,
            include_str!("../../../policies/comparison/td3/seed1/NSW_uniform.json"),
            include_bytes!("../../../policies/comparison/td3/seed1/NSW_uniform.safetensors"),
            "comparison/td3/NSW_uniform",
        );
        load(
            &mut policies,
            include_str!("../../../policies/calendar/comparison/td3/seed1/ALL_mixed.json"),
            include_bytes!("../../../policies/calendar/comparison/td3/seed1/ALL_mixed.safetensors"),
            "calendar/comparison/td3/ALL_mixed",
        );
        let acting = |options: &RunOptions| -> Vec<bess_core::ObsMode> {
            policies
                .other_algorithms(options)
                .iter()
                .map(|p| p.env.obs_mode)
                .collect()
        };
        let mut options = parse_options(
            r#"{"region": "NSW", "distribution": "uniform", "other_algorithms": true}"#,
        )
        .unwrap();
        // The paper's setting: the policy trained on that day, for exactly its pair.
        assert_eq!(acting(&options), [bess_core::ObsMode::Unc]);
        // Its pair on another noise, or its day with another battery: the calendar's.
        options.distribution = Distribution::Beta;
        assert_eq!(acting(&options), [bess_core::ObsMode::Forecast]);
        options.distribution = Distribution::Uniform;
        options.system.capacity_kwh = 10_000.0;
        assert_eq!(acting(&options), [bess_core::ObsMode::Forecast]);
        options.other_algorithms = false;
        assert!(acting(&options).is_empty());
    }
}
