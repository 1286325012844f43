//! The MDP of SPEC §3 with Gymnasium's conventions: `reset(seed) -> (obs, info)`,
//! `step(action) -> Step { obs, reward, terminated, truncated, info }`.
//!
//! `simulate_interval` is the one physics step: the environment and every solver's rollout
//! (`solver::run_day`) call it, so no second copy of the dynamics exists.

use crate::config::{ConfigError, SystemConfig};
use crate::safety::{SafetyLayer, SafetyReport};
use crate::scenario::{Day, Scenario, ScenarioError};
use crate::uncertainty::NoiseModel;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Powers enter the observation in MW (kW / 1000), prices in $/kWh × 10 (SPEC §3).
pub const POWER_SCALE_KW: f64 = 1000.0;
pub const PRICE_SCALE: f64 = 10.0;
/// Observation length per mode: 8 with `P_unc`, 11 with the four entropies.
pub const OBS_LEN_UNC: usize = 8;
pub const OBS_LEN_ENTROPY: usize = 11;
/// The longest observation: the entropy mode's with the time-left feature.
pub const OBS_MAX: usize = OBS_LEN_ENTROPY + 1;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObsMode {
    /// `u = P_unc / 1000` (paper eq. (16)).
    #[default]
    Unc,
    /// `u` = the day's four entropies (paper eq. (17)).
    Entropy,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionMode {
    /// `[p_g, p_b]` from `[-1, 1]^2` (paper eq. (18)).
    Paper,
    /// `p_b` alone from `[-1, 1]`; the grid is proposed as `R - p_b`.
    #[default]
    Battery,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardMode {
    /// `-ln(C + 1e-3) - penalties` (paper eqs. (21)–(24)).
    Paper,
    /// `-cost / cost_scale - penalties`, day's-end term at the last interval only.
    Linear,
    /// As `Linear`, less the action-independent `dt R~ tariff~` (what the grid alone would
    /// charge for the interval): only what the battery changes is left. A term that no action
    /// can change leaves the optimal policy as it is, but removes the demand noise that
    /// otherwise dominates the reward's variance. The project's own addition (ARCHITECTURE.md).
    #[default]
    Savings,
}

impl ObsMode {
    pub fn obs_len(self) -> usize {
        match self {
            ObsMode::Unc => OBS_LEN_UNC,
            ObsMode::Entropy => OBS_LEN_ENTROPY,
        }
    }
}

impl ActionMode {
    pub fn action_len(self) -> usize {
        match self {
            ActionMode::Paper => 2,
            ActionMode::Battery => 1,
        }
    }
}

/// A limit on the agent's battery set point, applied in the action mapping, before the safety
/// layer (a "shield" in the sense of Alshiekh et al., "Safe Reinforcement Learning via
/// Shielding", AAAI 2018). The safety layer keeps SOC inside the hard limits whatever the
/// action; the guard is for the soft window and the day's-end target, which the SPEC leaves to
/// the solver.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SocGuard {
    /// SPEC §3 as written: the agent's battery power is only held to the power limit.
    #[default]
    Off,
    /// The battery set point is held to what keeps the SOC after the interval inside the soft
    /// window and no lower than what still reaches the day's-end target by charging at full
    /// power in every interval left, within the grid limit at the forecast demand
    /// (`SystemConfig::guarded_battery_range`). The same limits the price rule keeps
    /// (`baselines::PriceRule`), and the optimum's constraints. Like the agent, it knows only
    /// the forecast ahead: realised demand far above it can still leave a day short.
    WindowAndTarget,
}

/// Reward weights; `Default` holds SPEC §3's values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// `alpha_g`, `alpha_b`: cost weights on normalised powers (paper mode).
    pub alpha_grid: f64,
    pub alpha_battery: f64,
    /// `a_s`: soft-window penalty weight.
    pub weight_soc_window: f64,
    /// `a_l`: end-SOC penalty weight (paper mode: every step).
    pub weight_end_soc: f64,
    /// `a_p`: weight on the action's power imbalance (MW).
    pub weight_imbalance: f64,
    /// `eta`: SOC penalty slope.
    pub soc_penalty_slope: f64,
    /// Floor inside the paper's log, $.
    pub log_floor: f64,
    /// Linear mode: $ per unit of reward.
    pub cost_scale: f64,
    /// Linear mode: the day's-end shortfall is charged at this many times its buy-back value
    /// at the day's highest realised tariff (SPEC §3 asks for at least 2× the buy-back value).
    pub end_shortfall_multiple: f64,
    /// Linear and savings modes: the end term counts the shortfall below `soc_end_target +
    /// end_target_margin`. A learned policy lands near its target, not on it; without the
    /// margin SAC ended at 0.494–0.499 on every day, just short of the SPEC's 0.5.
    pub end_target_margin: f64,
    /// Linear and savings modes: the soft-window penalty counts SOC outside `[soc_soft_min +
    /// soc_window_margin, soc_soft_max - soc_window_margin]`. For the same reason as the end
    /// margin: a policy aiming at the window's edge crosses it slightly on some days (0.801 on
    /// a traced VIC day, 0.8077 at worst in SA), and the SPEC counts every such interval as a
    /// violation. Off (0) in the shipped policies: ARCHITECTURE.md has the trade-off.
    pub soc_window_margin: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            alpha_grid: 100.0,
            alpha_battery: 100.0,
            weight_soc_window: 1.5,
            weight_end_soc: 1.5,
            weight_imbalance: 500.0,
            soc_penalty_slope: 10.0,
            log_floor: 1e-3,
            cost_scale: 100.0,
            end_shortfall_multiple: 2.0,
            end_target_margin: 0.01,
            soc_window_margin: 0.0,
        }
    }
}

impl RewardConfig {
    /// Every weight must be a finite number >= 0, and the scales and the log floor > 0: a zero
    /// `cost_scale` would make every reward infinite, a negative weight would pay for a violation.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let fields = [
            ("reward.alpha_grid", self.alpha_grid, false),
            ("reward.alpha_battery", self.alpha_battery, false),
            ("reward.weight_soc_window", self.weight_soc_window, false),
            ("reward.weight_end_soc", self.weight_end_soc, false),
            ("reward.weight_imbalance", self.weight_imbalance, false),
            ("reward.soc_penalty_slope", self.soc_penalty_slope, false),
            ("reward.log_floor", self.log_floor, true),
            ("reward.cost_scale", self.cost_scale, true),
            (
                "reward.end_shortfall_multiple",
                self.end_shortfall_multiple,
                false,
            ),
            ("reward.end_target_margin", self.end_target_margin, false),
            ("reward.soc_window_margin", self.soc_window_margin, false),
        ];
        for (field, value, positive) in fields {
            let ok = value.is_finite() && if positive { value > 0.0 } else { value >= 0.0 };
            if !ok {
                return Err(ConfigError {
                    field,
                    value,
                    reason: if positive {
                        "must be a finite number > 0"
                    } else {
                        "must be a finite number >= 0"
                    },
                });
            }
        }
        Ok(())
    }
}

/// Everything that defines the MDP apart from the day itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    pub system: SystemConfig,
    pub obs_mode: ObsMode,
    pub action_mode: ActionMode,
    pub reward_mode: RewardMode,
    pub reward: RewardConfig,
    /// The agent's battery action `a` in `[-1, 1]` maps to `a × action_headroom ×
    /// battery_power_kw`, saturating at the power limit. 1 is SPEC §3's linear mapping. Above 1,
    /// full power is reached before the tanh squash saturates: SAC's entropy term charges a
    /// saturated action for the tanh's vanishing Jacobian (about $3 an interval on VIC), which
    /// otherwise keeps the policy at 92–99 % of full power where the optimum runs flat out.
    pub action_headroom: f64,
    /// Whether the mapped battery set point is held inside the soft window and the end
    /// target's reach (`SocGuard`). Off is SPEC §3 as written.
    pub soc_guard: SocGuard,
    /// Append the share of the day still to come, `(T - t) / T`, to the observation. SPEC §3's
    /// time features are the cyclic `sin`/`cos` of the time of day, which put the day's first
    /// and last intervals side by side, although the episode ends at midnight: a policy
    /// cannot tell "the whole day ahead" from "the day is over" except by SOC and the prices.
    /// Pardo et al. (ICML 2018, "Time limits in reinforcement learning") add the remaining
    /// time for this. Off is SPEC §3 as written.
    pub time_left: bool,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            system: SystemConfig::default(),
            obs_mode: ObsMode::default(),
            action_mode: ActionMode::default(),
            reward_mode: RewardMode::default(),
            reward: RewardConfig::default(),
            action_headroom: 1.0,
            soc_guard: SocGuard::Off,
            time_left: false,
        }
    }
}

/// Largest `action_headroom` accepted: beyond it more than half of the agent's range would be
/// flat at full power, where the critic gives the actor no gradient.
pub const ACTION_HEADROOM_MAX: f64 = 2.0;

impl EnvConfig {
    /// Numbers in the observation: the mode's, and one more with `time_left`.
    pub fn obs_len(&self) -> usize {
        self.obs_mode.obs_len() + usize::from(self.time_left)
    }

    /// The system, the reward and the action mapping, each error naming its field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.system.validate()?;
        self.reward.validate()?;
        let h = self.action_headroom;
        if !(h.is_finite() && (1.0..=ACTION_HEADROOM_MAX).contains(&h)) {
            return Err(ConfigError {
                field: "action_headroom",
                value: h,
                reason: "must be a finite number in [1, 2]",
            });
        }
        Ok(())
    }

    /// The agent's `action` at interval `t` of `scenario`, from `soc`, as kW set points
    /// `(p_g, p_b)` for the safety layer: `map_action` with this config's headroom and guard.
    /// `reach` is `ChargeReach::new(&self.system, &scenario.nominal)`, built once a day. The
    /// environment's `step` and `SacPolicy` both call this, so training and inference map
    /// actions alike.
    #[inline]
    pub fn set_points(
        &self,
        scenario: &Scenario,
        reach: &ChargeReach,
        t: usize,
        soc: f64,
        action: &[f64],
    ) -> (f64, f64) {
        let system = &self.system;
        let battery_range = match self.soc_guard {
            SocGuard::Off => (-system.battery_power_kw, system.battery_power_kw),
            SocGuard::WindowAndTarget => {
                system.guarded_battery_range(soc, scenario.dt_h(), reach.after(t))
            }
        };
        map_action(
            self.action_mode,
            system,
            scenario.realised.required_kw(t),
            action,
            self.action_headroom,
            battery_range,
        )
    }
}

/// What the SOC guard needs to know of a day, worked out once: for every interval, the SOC
/// that charging at full power in the intervals after it can add, within the grid limit at the
/// forecast demand (`SystemConfig::charge_reach`). The forecast, because an online controller
/// does not know the realised demand ahead.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChargeReach {
    after: Vec<f64>,
}

impl ChargeReach {
    pub fn new(system: &SystemConfig, forecast: &Day) -> Self {
        let len = forecast.len();
        let mut after = vec![0.0; len];
        for t in (0..len.saturating_sub(1)).rev() {
            after[t] =
                system.charge_reach(forecast.dt_h, forecast.required_kw(t + 1)) + after[t + 1];
        }
        Self { after }
    }

    /// The SOC that full-power charging in the intervals after `t` can add.
    #[inline]
    pub fn after(&self, t: usize) -> f64 {
        self.after[t]
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnvError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("action has {got} numbers, the {mode:?} action mode takes {expected}")]
    ActionShape {
        mode: ActionMode,
        expected: usize,
        got: usize,
    },
    #[error("action[{index}] = {value} is not a finite number")]
    ActionNotFinite { index: usize, value: f64 },
    #[error("step() called after the day ended; call reset()")]
    EpisodeOver,
    #[error("step() called before reset()")]
    NotReset,
}

/// A fixed-capacity observation vector (no allocation per step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    values: [f64; OBS_MAX],
    len: usize,
}

impl Observation {
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len]
    }
}

/// One interval as it happened: realised inputs, the safety layer's work, SOC and true cost.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IntervalOutcome {
    pub t: usize,
    pub soc_before: f64,
    pub soc_after: f64,
    pub demand_kw: f64,
    pub pv_kw: f64,
    pub tariff: f64,
    pub battery_cost: f64,
    pub safety: SafetyReport,
    /// True money for the interval: `dt (p_g tariff~ + |p_b| battery_cost~)`, $.
    pub cost: f64,
}

/// The single physics step. `grid_kw`, `battery_kw` must be finite (callers check).
#[inline]
pub fn simulate_interval(
    system: &SystemConfig,
    scenario: &Scenario,
    t: usize,
    soc: f64,
    grid_kw: f64,
    battery_kw: f64,
) -> IntervalOutcome {
    let day = &scenario.realised;
    let dt = day.dt_h;
    let safety = SafetyLayer::new(system).apply(
        soc,
        dt,
        day.demand_kw[t],
        day.pv_kw[t],
        grid_kw,
        battery_kw,
    );
    // The clip in step 1 keeps SOC in [0, 1]; the clamp only removes round-off.
    let soc_after = system.next_soc(soc, safety.battery_kw, dt).clamp(0.0, 1.0);
    let cost =
        dt * (safety.grid_kw * day.tariff[t] + safety.battery_kw.abs() * day.battery_cost[t]);
    IntervalOutcome {
        t,
        soc_before: soc,
        soc_after,
        demand_kw: day.demand_kw[t],
        pv_kw: day.pv_kw[t],
        tariff: day.tariff[t],
        battery_cost: day.battery_cost[t],
        safety,
        cost,
    }
}

/// `(sin, cos)` of the time of day at interval `t` of `len`, through libm for portability.
#[inline]
pub fn time_features(t: usize, len: usize) -> (f64, f64) {
    let angle = 2.0 * core::f64::consts::PI * t as f64 / len as f64;
    (libm::sin(angle), libm::cos(angle))
}

/// The observation at interval `t` (SPEC §3, with `EnvConfig::time_left` one number more).
/// At `t = len` (after the last step) the exogenous part repeats the last interval's values;
/// only SOC and time move on.
pub fn observe(config: &EnvConfig, scenario: &Scenario, t: usize, soc: f64) -> Observation {
    let (sin, cos) = time_features(t, scenario.len());
    observe_with_time(config, scenario, t, soc, sin, cos)
}

#[inline]
fn observe_with_time(
    config: &EnvConfig,
    scenario: &Scenario,
    t: usize,
    soc: f64,
    sin: f64,
    cos: f64,
) -> Observation {
    let i = t.min(scenario.len() - 1);
    let day = &scenario.nominal;
    let mut values = [0.0; OBS_MAX];
    values[0] = day.pv_kw[i] / POWER_SCALE_KW;
    values[1] = day.demand_kw[i] / POWER_SCALE_KW;
    values[2] = day.tariff[i] * PRICE_SCALE;
    values[3] = day.battery_cost[i] * PRICE_SCALE;
    let mut len = match config.obs_mode {
        ObsMode::Unc => {
            values[4] = scenario.p_unc_kw(i) / POWER_SCALE_KW;
            values[5] = soc;
            values[6] = sin;
            values[7] = cos;
            OBS_LEN_UNC
        }
        ObsMode::Entropy => {
            values[4..8].copy_from_slice(&scenario.entropy_bits);
            values[8] = soc;
            values[9] = sin;
            values[10] = cos;
            OBS_LEN_ENTROPY
        }
    };
    if config.time_left {
        values[len] = (scenario.len() - t.min(scenario.len())) as f64 / scenario.len() as f64;
        len += 1;
    }
    Observation { values, len }
}

/// Finite bounds of the observation box, per component. Prices span AEMO's floor
/// (-1,000 $/MWh) to its cap (17,500 $/MWh in 2024-25) with room for 100 % noise.
pub fn observation_bounds(config: &EnvConfig) -> (Vec<f64>, Vec<f64>) {
    let power_max = 100.0; // 100 MW: thirty times the district's peak.
    let (price_lo, price_hi) = (-2.0 * PRICE_SCALE, 35.0 * PRICE_SCALE);
    let mut low = vec![0.0, 0.0, price_lo, 0.0];
    let mut high = vec![power_max, power_max, price_hi, 10.0];
    match config.obs_mode {
        ObsMode::Unc => {
            low.push(-2.0 * power_max);
            high.push(2.0 * power_max);
        }
        ObsMode::Entropy => {
            let h_max = libm::log2(crate::uncertainty::ENTROPY_BINS as f64);
            low.extend([0.0; 4]);
            high.extend([h_max; 4]);
        }
    }
    low.extend([0.0, -1.0, -1.0]);
    high.extend([1.0, 1.0, 1.0]);
    if config.time_left {
        low.push(0.0);
        high.push(1.0);
    }
    (low, high)
}

/// The agent's action in `[-1, 1]^n` (clamped to it) as kW set points: `(p_g, p_b)`. The
/// battery's is scaled by `headroom` (`EnvConfig::action_headroom`), saturates at the power
/// limit, so `|a| >= 1 / headroom` is full power, and is then held to `battery_range` (kW,
/// `lo <= hi`: the power limit, or the `SocGuard`'s range). All of this happens before the
/// battery mode proposes `p_g = R - p_b`, so the pair still balances and the safety layer's
/// counts keep meaning what the physics made it do.
#[inline]
pub fn map_action(
    mode: ActionMode,
    system: &SystemConfig,
    required_kw: f64,
    action: &[f64],
    headroom: f64,
    battery_range: (f64, f64),
) -> (f64, f64) {
    let battery_kw = |a: f64| {
        ((a.clamp(-1.0, 1.0) * headroom).clamp(-1.0, 1.0) * system.battery_power_kw)
            .clamp(battery_range.0, battery_range.1)
    };
    match mode {
        ActionMode::Paper => {
            let grid = (action[0].clamp(-1.0, 1.0) + 1.0) / 2.0 * system.grid_max_kw;
            (grid, battery_kw(action[1]))
        }
        ActionMode::Battery => {
            let battery = battery_kw(action[0]);
            (required_kw - battery, battery)
        }
    }
}

/// Reward split into its terms, so training logs and the page can show what drove it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardTerms {
    /// `-ln(C + floor)` (paper) or `-cost / cost_scale` (linear).
    pub cost_term: f64,
    pub soc_window_penalty: f64,
    pub end_soc_penalty: f64,
    pub imbalance_penalty: f64,
    pub total: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    pub outcome: IntervalOutcome,
    /// The action as mapped to kW, before the safety layer.
    pub mapped_grid_kw: f64,
    pub mapped_battery_kw: f64,
    pub reward_terms: RewardTerms,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub obs: Observation,
    pub reward: f64,
    /// The day is over (time is in the observation, so this is a true terminal state).
    pub terminated: bool,
    /// Never set by this environment: days are not cut short.
    pub truncated: bool,
    pub info: StepInfo,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ResetInfo {
    pub seed: Option<u64>,
    pub entropy_bits: [f64; 4],
}

// One per environment, never in a collection: boxing the large variant would buy nothing.
#[allow(clippy::large_enum_variant)]
enum DaySource {
    /// A fresh day per reset, drawn from the profile and noise model.
    Sampled {
        nominal: Day,
        noise: NoiseModel,
        rng: ChaCha8Rng,
    },
    /// The same day on every reset (evaluation on a given realised day).
    Fixed,
}

pub struct Environment {
    config: EnvConfig,
    source: DaySource,
    scenario: Scenario,
    /// Of the forecast, which is the same on every reset (a sampled day keeps its profile).
    reach: ChargeReach,
    time: Vec<(f64, f64)>,
    /// Highest realised tariff of the day, for the linear reward's end term.
    tariff_max: f64,
    t: usize,
    soc: f64,
    started: bool,
}

impl Environment {
    /// An environment drawing a new day from `nominal` and `noise` at each reset.
    pub fn new(config: EnvConfig, nominal: Day, noise: NoiseModel) -> Result<Self, EnvError> {
        config.validate()?;
        nominal.validate("profile")?;
        let scenario = Scenario::sample(&nominal, &noise, 0);
        let rng = ChaCha8Rng::seed_from_u64(0);
        Ok(Self::build(
            config,
            DaySource::Sampled {
                nominal,
                noise,
                rng,
            },
            scenario,
        ))
    }

    /// An environment that replays `scenario` on every reset.
    pub fn with_scenario(config: EnvConfig, scenario: Scenario) -> Result<Self, EnvError> {
        config.validate()?;
        scenario.realised.validate("scenario")?;
        Ok(Self::build(config, DaySource::Fixed, scenario))
    }

    fn build(config: EnvConfig, source: DaySource, scenario: Scenario) -> Self {
        let len = scenario.len();
        let time = (0..=len).map(|t| time_features(t, len)).collect();
        let soc = config.system.soc_initial;
        let reach = ChargeReach::new(&config.system, &scenario.nominal);
        let mut env = Self {
            config,
            source,
            scenario,
            reach,
            time,
            tariff_max: 0.0,
            t: 0,
            soc,
            started: false,
        };
        env.tariff_max = env.realised_tariff_max();
        env
    }

    fn realised_tariff_max(&self) -> f64 {
        self.scenario
            .realised
            .tariff
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn soc(&self) -> f64 {
        self.soc
    }

    pub fn t(&self) -> usize {
        self.t
    }

    pub fn obs_len(&self) -> usize {
        self.config.obs_len()
    }

    pub fn action_len(&self) -> usize {
        self.config.action_mode.action_len()
    }

    /// Start a day. `Some(seed)` reseeds the generator (same seed, same day); `None` draws
    /// the next day from the running stream. A fixed-scenario environment replays its day.
    pub fn reset(&mut self, seed: Option<u64>) -> (Observation, ResetInfo) {
        if let DaySource::Sampled {
            nominal,
            noise,
            rng,
        } = &mut self.source
        {
            if let Some(seed) = seed {
                *rng = ChaCha8Rng::seed_from_u64(seed);
            }
            self.scenario.resample_with(nominal, noise, rng, seed);
            self.tariff_max = self.realised_tariff_max();
        }
        self.t = 0;
        self.soc = self.config.system.soc_initial;
        self.started = true;
        let info = ResetInfo {
            seed: self.scenario.seed,
            entropy_bits: self.scenario.entropy_bits,
        };
        (self.current_observation(), info)
    }

    fn current_observation(&self) -> Observation {
        let (sin, cos) = self.time[self.t];
        observe_with_time(&self.config, &self.scenario, self.t, self.soc, sin, cos)
    }

    pub fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        if !self.started {
            return Err(EnvError::NotReset);
        }
        if self.t >= self.scenario.len() {
            return Err(EnvError::EpisodeOver);
        }
        let mode = self.config.action_mode;
        if action.len() != mode.action_len() {
            return Err(EnvError::ActionShape {
                mode,
                expected: mode.action_len(),
                got: action.len(),
            });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::ActionNotFinite { index, value });
        }
        let system = &self.config.system;
        let required = self.scenario.realised.required_kw(self.t);
        let (grid, battery) =
            self.config
                .set_points(&self.scenario, &self.reach, self.t, self.soc, action);
        let outcome = simulate_interval(system, &self.scenario, self.t, self.soc, grid, battery);
        self.t += 1;
        self.soc = outcome.soc_after;
        let terminated = self.t == self.scenario.len();
        let imbalance_mw = (required - (grid + battery)).abs() / POWER_SCALE_KW;
        let reward_terms = self.reward(&outcome, imbalance_mw, terminated);
        Ok(Step {
            obs: self.current_observation(),
            reward: reward_terms.total,
            terminated,
            truncated: false,
            info: StepInfo {
                outcome,
                mapped_grid_kw: grid,
                mapped_battery_kw: battery,
                reward_terms,
            },
        })
    }

    fn reward(
        &self,
        outcome: &IntervalOutcome,
        imbalance_mw: f64,
        terminated: bool,
    ) -> RewardTerms {
        let w = &self.config.reward;
        let system = &self.config.system;
        let soc = outcome.soc_after;
        let margin = match self.config.reward_mode {
            RewardMode::Paper => 0.0,
            RewardMode::Linear | RewardMode::Savings => w.soc_window_margin,
        };
        let window = w.soc_penalty_slope
            * ((system.soc_soft_min + margin - soc).max(0.0)
                + (soc - (system.soc_soft_max - margin)).max(0.0));
        let imbalance_penalty = w.weight_imbalance * imbalance_mw;
        let (cost_term, end_soc_penalty) = match self.config.reward_mode {
            RewardMode::Paper => {
                let dt = self.scenario.dt_h();
                let weighted = dt
                    * (w.alpha_grid * outcome.safety.grid_kw / POWER_SCALE_KW * outcome.tariff
                        + w.alpha_battery * outcome.safety.battery_kw.abs() / POWER_SCALE_KW
                            * outcome.battery_cost);
                let end = w.soc_penalty_slope * (system.soc_end_target - soc).max(0.0);
                (
                    -libm::log(weighted.max(0.0) + w.log_floor),
                    w.weight_end_soc * end,
                )
            }
            RewardMode::Linear | RewardMode::Savings => {
                let end = if terminated {
                    let price = self.tariff_max.max(0.0);
                    let shortfall_kwh = (system.soc_end_target + w.end_target_margin - soc)
                        .max(0.0)
                        * system.capacity_kwh
                        / system.eta_charge;
                    w.end_shortfall_multiple * shortfall_kwh * price / w.cost_scale
                } else {
                    0.0
                };
                let baseline = match self.config.reward_mode {
                    RewardMode::Savings => {
                        self.scenario.dt_h() * outcome.safety.required_kw * outcome.tariff
                    }
                    _ => 0.0,
                };
                (-(outcome.cost - baseline) / w.cost_scale, end)
            }
        };
        let soc_window_penalty = w.weight_soc_window * window;
        RewardTerms {
            cost_term,
            soc_window_penalty,
            end_soc_penalty,
            imbalance_penalty,
            total: cost_term - soc_window_penalty - end_soc_penalty - imbalance_penalty,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty::Distribution;

    fn tiny_day() -> Day {
        // Four half-hours: cheap, cheap, dear, dear.
        Day::new(
            0.5,
            vec![2000.0; 4],
            vec![500.0; 4],
            vec![0.05, 0.05, 0.30, 0.30],
            vec![0.02; 4],
            "tiny",
        )
        .unwrap()
    }

    #[test]
    fn hand_computed_soc_and_cost_lossless_noise_free() {
        let config = EnvConfig {
            system: SystemConfig::lossless(),
            ..EnvConfig::default()
        };
        let noise = NoiseModel::new(Distribution::None, 0.1).unwrap();
        let mut env = Environment::new(config, tiny_day(), noise).unwrap();
        env.reset(Some(1));
        // Battery mode: charge 1000, charge 500, discharge 1000, discharge 500 (kW).
        let actions = [-1.0, -0.5, 1.0, 0.5];
        let mut soc = 0.8;
        let mut total = 0.0;
        for (t, a) in actions.into_iter().enumerate() {
            let step = env.step(&[a]).unwrap();
            let pb = a * 1000.0;
            soc += -pb * 0.5 / 20_000.0;
            let pg = 1500.0 - pb;
            let cost = 0.5 * (pg * tiny_day().tariff[t] + pb.abs() * 0.02);
            assert!((step.info.outcome.soc_after - soc).abs() < 1e-12);
            assert!((step.info.outcome.cost - cost).abs() < 1e-9);
            assert!(!step.info.outcome.safety.corrections.any());
            total += step.info.outcome.cost;
            assert_eq!(step.terminated, t == 3);
        }
        // 0.5*(2500*0.05 + 1000*0.02) + 0.5*(2000*0.05 + 500*0.02) + 0.5*(500*0.3 + 1000*0.02) + 0.5*(1000*0.3 + 500*0.02)
        assert!((total - (72.5 + 55.0 + 85.0 + 155.0)).abs() < 1e-9);
        assert!((soc - 0.8).abs() < 1e-12);
        assert_eq!(env.step(&[0.0]).unwrap_err(), EnvError::EpisodeOver);
    }

    #[test]
    fn time_left_counts_the_day_down_and_the_rest_of_the_observation_is_spec() {
        let noise = NoiseModel::new(Distribution::None, 0.1).unwrap();
        let spec = EnvConfig::default();
        let timed = EnvConfig {
            time_left: true,
            ..EnvConfig::default()
        };
        assert_eq!(
            (spec.obs_len(), timed.obs_len()),
            (OBS_LEN_UNC, OBS_LEN_UNC + 1)
        );
        let mut a = Environment::new(spec, tiny_day(), noise).unwrap();
        let mut b = Environment::new(timed, tiny_day(), noise).unwrap();
        let (oa, _) = a.reset(Some(3));
        let (ob, _) = b.reset(Some(3));
        assert_eq!(ob.as_slice(), [oa.as_slice(), &[1.0]].concat());
        // The cyclic features at t = 0 and at the terminal t = T are the same; time left is not.
        let mut last = (oa, ob);
        for t in 1..=4 {
            let (sa, sb) = (a.step(&[0.3]).unwrap(), b.step(&[0.3]).unwrap());
            assert_eq!(sb.obs.as_slice()[..OBS_LEN_UNC], *sa.obs.as_slice());
            assert_eq!(sb.obs.as_slice()[OBS_LEN_UNC], (4 - t) as f64 / 4.0);
            last = (sa.obs, sb.obs);
        }
        for k in 6..8 {
            assert!((last.0.as_slice()[k] - oa.as_slice()[k]).abs() < 1e-12);
        }
        assert_eq!(last.1.as_slice()[OBS_LEN_UNC], 0.0);
        let entropy = EnvConfig {
            obs_mode: ObsMode::Entropy,
            time_left: true,
            ..EnvConfig::default()
        };
        let (low, high) = observation_bounds(&entropy);
        assert_eq!(
            (low.len(), high.len(), entropy.obs_len()),
            (OBS_MAX, OBS_MAX, OBS_MAX)
        );
    }

    #[test]
    fn bad_actions_are_errors_not_panics() {
        let mut env =
            Environment::new(EnvConfig::default(), tiny_day(), NoiseModel::default()).unwrap();
        assert_eq!(env.step(&[0.0]).unwrap_err(), EnvError::NotReset);
        env.reset(Some(0));
        assert!(matches!(
            env.step(&[f64::NAN]),
            Err(EnvError::ActionNotFinite { index: 0, .. })
        ));
        assert!(matches!(
            env.step(&[0.0, 0.0]),
            Err(EnvError::ActionShape {
                expected: 1,
                got: 2,
                ..
            })
        ));
        assert_eq!(env.t(), 0, "a rejected action must not advance time");
    }

    /// Both constructors refuse `config`, and the error names `field`.
    fn assert_rejected_by_name(config: EnvConfig, field: &str) {
        let err = Environment::new(config.clone(), tiny_day(), NoiseModel::default())
            .err()
            .unwrap();
        assert!(err.to_string().contains(field), "{err}");
        let scenario = Scenario::from_realised(tiny_day());
        assert!(Environment::with_scenario(config, scenario).is_err());
    }

    #[test]
    fn out_of_range_reward_settings_are_rejected_by_name() {
        for (reward, field) in [
            (
                RewardConfig {
                    cost_scale: 0.0,
                    ..Default::default()
                },
                "reward.cost_scale",
            ),
            (
                RewardConfig {
                    weight_soc_window: -1.5,
                    ..Default::default()
                },
                "reward.weight_soc_window",
            ),
            (
                RewardConfig {
                    end_target_margin: f64::NAN,
                    ..Default::default()
                },
                "reward.end_target_margin",
            ),
        ] {
            let config = EnvConfig {
                reward,
                ..Default::default()
            };
            assert_rejected_by_name(config, field);
        }
    }

    #[test]
    fn headroom_reaches_full_power_early_and_saturates_there() {
        let system = SystemConfig::default();
        let required = 1800.0;
        for (a, headroom, expected_kw) in [
            (0.5, 1.0, 500.0),
            (1.0, 1.0, 1000.0),
            (0.5, 1.25, 625.0),
            (0.8, 1.25, 1000.0),
            (1.0, 1.25, 1000.0),
            (-0.9, 1.25, -1000.0),
            (-0.4, 1.25, -500.0),
            (3.0, 1.25, 1000.0),
        ] {
            for mode in [ActionMode::Battery, ActionMode::Paper] {
                let action = match mode {
                    ActionMode::Battery => vec![a],
                    ActionMode::Paper => vec![0.0, a],
                };
                let full_range = (-system.battery_power_kw, system.battery_power_kw);
                let (grid, battery) =
                    map_action(mode, &system, required, &action, headroom, full_range);
                assert!(
                    (battery - expected_kw).abs() < 1e-9,
                    "{mode:?} a = {a}, headroom {headroom}: {battery} kW"
                );
                if mode == ActionMode::Battery {
                    // The proposal still balances, so the safety layer has nothing to repair.
                    assert!((grid + battery - required).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn headroom_runs_through_the_environment_without_safety_interventions() {
        let config = EnvConfig {
            action_headroom: 1.25,
            ..EnvConfig::default()
        };
        let noise = NoiseModel::new(Distribution::None, 0.1).unwrap();
        let mut env = Environment::new(config, tiny_day(), noise).unwrap();
        env.reset(Some(1));
        let step = env.step(&[0.9]).unwrap();
        let safety = &step.info.outcome.safety;
        assert_eq!(safety.battery_kw, 1000.0);
        assert!(!safety.corrections.any(), "{safety:?}");
    }

    #[test]
    fn out_of_range_headroom_is_rejected_by_name() {
        for headroom in [0.9, 2.5, f64::NAN, f64::INFINITY] {
            let config = EnvConfig {
                action_headroom: headroom,
                ..Default::default()
            };
            assert_rejected_by_name(config, "action_headroom");
        }
    }

    #[test]
    fn window_margin_moves_the_penalty_inside_the_window_for_linear_rewards_only() {
        let soc_after = 0.797; // inside the SPEC window, inside its last 0.005
        let penalty = |mode: RewardMode, margin: f64| {
            let config = EnvConfig {
                reward_mode: mode,
                reward: RewardConfig {
                    soc_window_margin: margin,
                    ..Default::default()
                },
                ..EnvConfig::default()
            };
            let env =
                Environment::with_scenario(config, Scenario::from_realised(tiny_day())).unwrap();
            let outcome = IntervalOutcome {
                soc_after,
                ..Default::default()
            };
            env.reward(&outcome, 0.0, false).soc_window_penalty
        };
        assert_eq!(penalty(RewardMode::Savings, 0.0), 0.0);
        let expected = 1.5 * 10.0 * (soc_after - 0.795);
        for mode in [RewardMode::Savings, RewardMode::Linear] {
            assert!((penalty(mode, 0.005) - expected).abs() < 1e-12);
        }
        assert_eq!(penalty(RewardMode::Paper, 0.005), 0.0);
    }

    #[test]
    fn zero_capacity_is_rejected() {
        let config = EnvConfig {
            system: SystemConfig {
                capacity_kwh: 0.0,
                ..Default::default()
            },
            ..Default::default()
        };
        assert_rejected_by_name(config, "capacity_kwh");
    }

    #[test]
    fn savings_reward_is_linear_less_an_action_independent_term() {
        let noise = NoiseModel::new(Distribution::Normal, 0.1).unwrap();
        let make = |reward_mode| {
            Environment::new(
                EnvConfig {
                    reward_mode,
                    ..EnvConfig::default()
                },
                tiny_day(),
                noise,
            )
            .unwrap()
        };
        let (mut linear, mut savings) = (make(RewardMode::Linear), make(RewardMode::Savings));
        for action in [-1.0, -0.3, 0.0, 0.8] {
            linear.reset(Some(4));
            savings.reset(Some(4));
            let (a, b) = (
                linear.step(&[action]).unwrap(),
                savings.step(&[action]).unwrap(),
            );
            let day = &savings.scenario().realised;
            let offset = 0.5 * (day.demand_kw[0] - day.pv_kw[0]) * day.tariff[0] / 100.0;
            assert!(
                (b.reward - (a.reward + offset)).abs() < 1e-12,
                "action {action}"
            );
            assert_eq!(a.info.outcome, b.info.outcome);
        }
    }

    #[test]
    fn paper_imbalance_is_measured_before_clipping() {
        let config = EnvConfig {
            action_mode: ActionMode::Paper,
            reward_mode: RewardMode::Paper,
            ..Default::default()
        };
        let mut env = Environment::new(
            config,
            tiny_day(),
            NoiseModel::new(Distribution::None, 0.0).unwrap(),
        )
        .unwrap();
        env.reset(Some(0));
        // p_g = 0, p_b = -1000: a charge order with R = 1500 leaves |1500 - (-1000)| = 2.5 MW.
        let step = env.step(&[-1.0, -1.0]).unwrap();
        assert!((step.info.reward_terms.imbalance_penalty - 500.0 * 2.5).abs() < 1e-9);
    }
}
