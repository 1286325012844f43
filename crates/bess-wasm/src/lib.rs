//! The page's view of the simulator: pick a shipped day, perturb it, run every solver through
//! the core's environment and safety layer, return figures and per-interval series.
//!
//! `simulate` is plain Rust (tested natively and in the browser against the same golden
//! files); the `#[wasm_bindgen]` exports only convert to and from JS values.

use bess_core::baselines::{DayAhead, GridOnly, PriceRule};
use bess_core::metrics::DayMetrics;
use bess_core::optimum::Optimum;
use bess_core::policy::SacPolicy;
use bess_core::scenario::ScenarioError;
use bess_core::solver::{Controller, DayTrace, Schedule, ScheduleReplay, SetPoint, run_day};
use bess_core::{Day, Distribution, NoiseModel, Scenario, SystemConfig};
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

/// What the page asks for. Field names are the JS object's keys.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "camelCase")]
pub struct RunOptions {
    pub region: String,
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
    /// A shipped Adam reference schedule for exactly this day (`policies/adam/`), replayed
    /// through the safety layer like the others: `[p_g, p_b]` per interval, kW.
    #[serde(default)]
    pub adam_set_points: Option<Vec<[f64; 2]>>,
}

fn default_envelope() -> f64 {
    bess_core::uncertainty::DEFAULT_ENVELOPE
}

#[derive(Debug, Error)]
pub enum RunError {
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

/// Trained SAC policies the page has loaded, by `(region, distribution)`.
#[derive(Default)]
pub struct Policies {
    loaded: Vec<(String, Distribution, SacPolicy)>,
}

impl Policies {
    /// Load a policy from its manifest JSON and safetensors bytes (errors name `file`).
    pub fn load(
        &mut self,
        manifest_json: &str,
        weights: &[u8],
        file: &str,
    ) -> Result<(), RunError> {
        let (policy, manifest) = SacPolicy::load(manifest_json, weights, file)
            .map_err(|e| RunError::Policy(e.to_string()))?;
        let distribution = Distribution::from_name(&manifest.distribution).ok_or_else(|| {
            RunError::Policy(format!(
                "{file}: unknown distribution `{}`",
                manifest.distribution
            ))
        })?;
        self.loaded
            .retain(|(r, d, _)| !(r.eq_ignore_ascii_case(&manifest.region) && *d == distribution));
        self.loaded
            .push((manifest.region.to_ascii_uppercase(), distribution, policy));
        Ok(())
    }

    fn get(&self, region: &str, distribution: Distribution) -> Option<&SacPolicy> {
        self.loaded
            .iter()
            .find(|(r, d, _)| r.eq_ignore_ascii_case(region) && *d == distribution)
            .map(|(_, _, p)| p)
    }
}

/// One solver's day, columnar for plotting (uPlot takes `[x, y1, ...]` arrays).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct SolverRun {
    pub name: String,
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
    /// Per interval: 0 untouched, 1 clipped, 2 rescaled, 3 repaired (the last rule that fired).
    pub correction: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct RunResult {
    pub region: String,
    pub date: String,
    pub dt_h: f64,
    pub nominal: Day,
    pub realised: Day,
    pub entropy_bits: [f64; 4],
    pub solvers: Vec<SolverRun>,
    /// SAC ran with a battery or grid other than the one it was trained for.
    pub sac_outside_training: bool,
}

pub fn profile(region: &str) -> Result<Day, RunError> {
    let (name, text) = PROFILES
        .iter()
        .find(|(name, _)| name.eq_ignore_ascii_case(region))
        .ok_or_else(|| RunError::UnknownRegion(region.to_string()))?;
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

fn solver_run(trace: &DayTrace, metrics: DayMetrics) -> SolverRun {
    let mut cumulative = 0.0;
    SolverRun {
        name: trace.solver.clone(),
        metrics,
        grid_kw: trace.intervals.iter().map(|i| i.safety.grid_kw).collect(),
        battery_kw: trace
            .intervals
            .iter()
            .map(|i| i.safety.battery_kw)
            .collect(),
        proposed_battery_kw: trace
            .intervals
            .iter()
            .map(|i| i.safety.proposed_battery_kw)
            .collect(),
        soc: trace.soc_path(),
        cumulative_cost: trace
            .intervals
            .iter()
            .map(|i| {
                cumulative += i.cost;
                cumulative
            })
            .collect(),
        curtailed_kw: trace
            .intervals
            .iter()
            .map(|i| i.safety.curtailed_kw)
            .collect(),
        unserved_kw: trace
            .intervals
            .iter()
            .map(|i| i.safety.unserved_kw)
            .collect(),
        correction: trace
            .intervals
            .iter()
            .map(|i| {
                let c = i.safety.corrections;
                if c.repaired {
                    3
                } else if c.rescale_kappa.is_some() {
                    2
                } else {
                    u8::from(c.clipped)
                }
            })
            .collect(),
    }
}

/// Run every solver on the requested day. `clock` returns seconds (the page passes
/// `performance.now()`, tests a constant so results are reproducible).
pub fn simulate(
    options: &RunOptions,
    policies: &Policies,
    clock: &dyn Fn() -> f64,
) -> Result<RunResult, RunError> {
    options.system.validate()?;
    let noise = NoiseModel::new(options.distribution, options.envelope)?;
    let mut nominal = profile(&options.region)?;
    if let Some(tariff) = &options.tariff {
        check_series("tariff", tariff, nominal.len())?;
        nominal.tariff.clone_from(tariff);
    }
    let scenario = Scenario::sample(&nominal, &noise, options.seed);
    let mut solvers: Vec<Box<dyn Controller>> = vec![
        Box::new(Optimum::default()),
        Box::new(DayAhead::default()),
        Box::new(PriceRule::default()),
        Box::new(GridOnly),
    ];
    let mut sac_outside_training = false;
    if let Some(policy) = policies.get(&options.region, options.distribution) {
        sac_outside_training = policy.env.system != options.system
            || options.envelope != bess_core::uncertainty::DEFAULT_ENVELOPE;
        solvers.push(Box::new(SacPolicy::new(
            "sac",
            policy.net.clone(),
            policy.env.clone(),
        )));
    }
    if let Some(adam) = &options.adam_set_points {
        let flat: Vec<f64> = adam.iter().flatten().copied().collect();
        check_series("adamSetPoints", &flat, 2 * nominal.len())?;
        let set_points = adam
            .iter()
            .map(|&[grid_kw, battery_kw]| SetPoint::GridAndBattery {
                grid_kw,
                battery_kw,
            })
            .collect();
        solvers.push(Box::new(ScheduleReplay {
            name: "adam".into(),
            schedule: Schedule {
                set_points,
                report: Default::default(),
            },
        }));
    }
    if let Some(user) = &options.user_battery_kw {
        check_series("userBatteryKw", user, nominal.len())?;
        let set_points = user
            .iter()
            .map(|&battery_kw| SetPoint::Battery { battery_kw })
            .collect();
        solvers.push(Box::new(ScheduleReplay {
            name: "your schedule".into(),
            schedule: Schedule {
                set_points,
                report: Default::default(),
            },
        }));
    }
    let mut runs = Vec::with_capacity(solvers.len());
    let mut optimum_cost = None;
    for solver in solvers.iter_mut() {
        let start = clock();
        let trace = run_day(solver.as_mut(), &scenario, &options.system)?;
        let seconds = clock() - start;
        let reference = *optimum_cost.get_or_insert(trace.total_cost());
        let metrics =
            DayMetrics::from_trace(&trace, &scenario, &options.system, reference, seconds);
        runs.push(solver_run(&trace, metrics));
    }
    Ok(RunResult {
        region: options.region.to_ascii_uppercase(),
        date: PROFILE_DATE.into(),
        dt_h: scenario.dt_h(),
        entropy_bits: scenario.entropy_bits,
        nominal: scenario.nominal,
        realised: scenario.realised,
        solvers: runs,
        sac_outside_training,
    })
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
    ) -> Result<(), JsError> {
        self.policies
            .load(manifest_json, weights, file)
            .map_err(|e| JsError::new(&e.to_string()))
    }

    /// Region names with a shipped profile.
    pub fn regions(&self) -> Vec<String> {
        PROFILES.iter().map(|(name, _)| name.to_string()).collect()
    }

    /// Distribution names the page may pass.
    pub fn distributions(&self) -> Vec<String> {
        Distribution::ALL
            .iter()
            .map(|d| d.name().to_string())
            .collect()
    }

    /// The nominal (forecast) day of a region.
    pub fn profile(&self, region: &str) -> Result<JsValue, JsError> {
        let day = profile(region).map_err(|e| JsError::new(&e.to_string()))?;
        Ok(serde_wasm_bindgen::to_value(&day)?)
    }

    /// Run every solver (and the user's schedule, if given) on the day `options` describes.
    pub fn run(&self, options: JsValue) -> Result<JsValue, JsError> {
        let options: RunOptions = serde_wasm_bindgen::from_value(options)
            .map_err(|e| JsError::new(&format!("settings: {e}")))?;
        let result = simulate(&options, &self.policies, &now_seconds)
            .map_err(|e| JsError::new(&e.to_string()))?;
        Ok(serde_wasm_bindgen::to_value(&result)?)
    }

    /// Throughput and latency in this browser (figures for BENCHMARKS.md): environment steps/s
    /// over `env_steps` steps, and the median of `repeats` optimum solves and SAC rollouts (ms).
    pub fn bench(&self, region: &str, env_steps: u32, repeats: u32) -> Result<JsValue, JsError> {
        use bess_core::env::{EnvConfig, Environment};
        let err = |e: &dyn std::fmt::Display| JsError::new(&e.to_string());
        let day = profile(region).map_err(|e| err(&e))?;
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
        let mut optimum = Vec::new();
        let mut sac = Vec::new();
        let policy = self.policies.get(region, Distribution::Uniform);
        for seed in 0..repeats.max(1) {
            let scenario = Scenario::sample(&day, &noise, u64::from(seed));
            let t0 = now_seconds();
            run_day(&mut Optimum::default(), &scenario, &system).map_err(|e| err(&e))?;
            optimum.push(now_seconds() - t0);
            if let Some(p) = policy {
                let mut controller = SacPolicy::new("sac", p.net.clone(), p.env.clone());
                let t0 = now_seconds();
                run_day(&mut controller, &scenario, &system).map_err(|e| err(&e))?;
                sac.push(now_seconds() - t0);
            }
        }
        let result = serde_json::json!({
            "env_steps_per_second": f64::from(env_steps) / env_seconds,
            "env_reward_checksum": reward,
            "optimum_median_ms": median_ms(optimum),
            "sac_rollout_median_ms": if sac.is_empty() { serde_json::Value::Null } else { median_ms(sac).into() },
            "repeats": repeats,
        });
        Ok(serde_wasm_bindgen::to_value(&result)?)
    }

    /// The realised day as CSV (`interval,demand_kw,pv_kw,tariff,battery_cost`), for `trainer evaluate --day`.
    pub fn realised_csv(&self, options: JsValue) -> Result<String, JsError> {
        let options: RunOptions = serde_wasm_bindgen::from_value(options)
            .map_err(|e| JsError::new(&format!("settings: {e}")))?;
        let noise = NoiseModel::new(options.distribution, options.envelope)
            .map_err(|e| JsError::new(&e.to_string()))?;
        let mut nominal = profile(&options.region).map_err(|e| JsError::new(&e.to_string()))?;
        if let Some(tariff) = &options.tariff {
            check_series("tariff", tariff, nominal.len())
                .map_err(|e| JsError::new(&e.to_string()))?;
            nominal.tariff.clone_from(tariff);
        }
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
