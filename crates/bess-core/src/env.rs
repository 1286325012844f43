//! The MDP of SPEC §3 with Gymnasium's conventions: `reset(seed) -> (obs, info)`,
//! `step(action) -> Step { obs, reward, terminated, truncated, info }`.
//!
//! The environment only sequences the parts, each in its own module: the physics step
//! (`physics::simulate_interval`), the action mapping (`action`), the observation
//! (`observation`) and the reward (`reward`). Solvers reach the physics directly, not through
//! this file.

pub use crate::action::{ACTION_HEADROOM_MAX, ActionMode, ChargeReach, SocGuard, map_action};
pub use crate::observation::{
    OBS_LEN_ENTROPY, OBS_LEN_UNC, OBS_MAX, ObsMode, Observation, POWER_SCALE_KW, PRICE_SCALE,
    SOC_ROOM_LEN, end_room_hours, observation_bounds, observe, soc_room_hours, time_features,
};
pub use crate::physics::{IntervalOutcome, simulate_interval};
pub use crate::reward::{RewardConfig, RewardMode, RewardTerms};

use crate::config::{ConfigError, SystemConfig};
use crate::forecast::{ForecastLayout, ForecastSlots};
use crate::observation::observe_with_time;
use crate::scenario::{Day, Scenario, ScenarioError};
use crate::tariffs::TariffVariety;
use crate::uncertainty::NoiseModel;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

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
    /// How observation mode "forecast" cuts the next 24 hours (`forecast::ForecastSlots`).
    /// Left out of a manifest at its default, so the policies trained before it read as they
    /// were written.
    #[serde(skip_serializing_if = "ForecastSlots::is_blocks")]
    pub forecast_slots: ForecastSlots,
    /// Observation mode "forecast" only: append the rest of the day's price curve
    /// (`forecast::encode_price_curve`). Left out of a manifest when off, as `forecast_slots`.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub forecast_price_curve: bool,
    /// Append the soft window's room, in hours at full power, to charge and to discharge
    /// (`observation::soc_room_hours`), in any observation mode. Left out of a manifest when
    /// off, as `forecast_slots`.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub soc_room: bool,
    /// Append the hours of discharging at full power left above the SOC guard's floor, the
    /// end target's reach (`observation::end_room_hours`), in any observation mode, after the
    /// SOC room. Left out of a manifest when off, as `forecast_slots`.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub end_room: bool,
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
            forecast_slots: ForecastSlots::Blocks,
            forecast_price_curve: false,
            soc_room: false,
            end_room: false,
        }
    }
}

impl EnvConfig {
    /// Numbers in the observation: the mode's, one more with `time_left` (which the
    /// forecast part holds already), the soft window's room and the end target's.
    pub fn obs_len(&self) -> usize {
        let mode_len = match self.obs_mode {
            ObsMode::Unc => OBS_LEN_UNC + usize::from(self.time_left),
            ObsMode::Entropy => OBS_LEN_ENTROPY + usize::from(self.time_left),
            ObsMode::Forecast => OBS_LEN_UNC + self.forecast_layout().feature_len(),
        };
        mode_len + if self.soc_room { SOC_ROOM_LEN } else { 0 } + usize::from(self.end_room)
    }

    /// The shape of observation mode "forecast"'s forecast part.
    pub fn forecast_layout(&self) -> ForecastLayout {
        ForecastLayout {
            slots: self.forecast_slots,
            price_curve: self.forecast_price_curve,
        }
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
        if self.forecast_price_curve && self.obs_mode != ObsMode::Forecast {
            return Err(ConfigError {
                field: "forecast_price_curve",
                value: 1.0,
                reason: "the price curve is part of observation mode \"forecast\"",
            });
        }
        Ok(())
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
    #[error("a day pool needs at least one day and one noise model")]
    EmptyPool,
    #[error("only an environment drawing from a day pool can be reset to one of its forecasts")]
    NotAPool,
    #[error("a replayed forecast has {got} intervals, the pool's days {expected}")]
    ForecastLength { expected: usize, got: usize },
    #[error("pool day {index} has {len} intervals, the first has {first}: one length per pool")]
    MixedLengths {
        first: usize,
        index: usize,
        len: usize,
    },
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
    /// A fresh day per reset from a pool of forecast days (the calendar's), each with a
    /// tariff of a drawn family and one of several noise models.
    Pool {
        pool: DayPool,
        rng: ChaCha8Rng,
        /// The drawn day before noise, kept to avoid an allocation per reset.
        nominal: Day,
    },
    /// The same day on every reset (evaluation on a given realised day).
    Fixed,
}

/// Training days across the calendar: each reset draws one of `days` (forecast days, all of
/// one length), lays a tariff of a family drawn from `variety` over it, and samples one of
/// `noises` on top.
#[derive(Clone, Debug, PartialEq)]
pub struct DayPool {
    pub days: Vec<Day>,
    pub noises: Vec<NoiseModel>,
    pub variety: TariffVariety,
}

impl DayPool {
    /// Draw the next day's forecast into `nominal` and the noise model to sample it with.
    fn draw<'a>(&'a self, rng: &mut ChaCha8Rng, nominal: &mut Day) -> &'a NoiseModel {
        let day = &self.days[rng.random_range(0..self.days.len())];
        nominal.clone_from(day);
        self.variety.lay(nominal, rng);
        self.draw_noise(rng)
    }

    /// One of the noise models, drawn.
    fn draw_noise<'a>(&'a self, rng: &mut ChaCha8Rng) -> &'a NoiseModel {
        &self.noises[rng.random_range(0..self.noises.len())]
    }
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
    /// The reward's per-day divisor (`reward::day_scale`), fixed at reset.
    reward_scale: f64,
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

    /// An environment drawing each reset's day from `pool` (SPEC §1b's calendar).
    pub fn from_pool(config: EnvConfig, pool: DayPool) -> Result<Self, EnvError> {
        config.validate()?;
        let first = pool.days.first().ok_or(EnvError::EmptyPool)?;
        for (k, day) in pool.days.iter().enumerate() {
            day.validate(&format!("pool day {k}"))?;
            if day.len() != first.len() {
                return Err(EnvError::MixedLengths {
                    first: first.len(),
                    index: k,
                    len: day.len(),
                });
            }
        }
        if pool.noises.is_empty() {
            return Err(EnvError::EmptyPool);
        }
        let nominal = first.clone();
        let scenario = Scenario::sample(&nominal, &pool.noises[0], 0);
        let rng = ChaCha8Rng::seed_from_u64(0);
        Ok(Self::build(
            config,
            DaySource::Pool { pool, rng, nominal },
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
            reward_scale: 1.0,
            t: 0,
            soc,
            started: false,
        };
        env.tariff_max = env.realised_tariff_max();
        env.reward_scale =
            crate::reward::day_scale(&env.config.reward, &env.scenario.nominal.tariff);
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
        match &mut self.source {
            DaySource::Sampled {
                nominal,
                noise,
                rng,
            } => {
                if let Some(seed) = seed {
                    *rng = ChaCha8Rng::seed_from_u64(seed);
                }
                self.scenario.resample_with(nominal, noise, rng, seed);
            }
            DaySource::Pool { pool, rng, nominal } => {
                if let Some(seed) = seed {
                    *rng = ChaCha8Rng::seed_from_u64(seed);
                }
                let noise = pool.draw(rng, nominal);
                self.scenario.resample_with(nominal, noise, rng, seed);
                // The guard's reach and the time features follow the drawn forecast.
                self.reach = ChargeReach::new(&self.config.system, &self.scenario.nominal);
            }
            DaySource::Fixed => {}
        }
        self.start_day()
    }

    /// Start a day on `forecast` (a forecast this pool drew before, its tariff laid over it)
    /// with a fresh noise draw from one of the pool's noise models, from the running stream: a
    /// trainer's replay of a day its policy found dear. Only a pool environment has such days.
    pub fn reset_to_forecast(
        &mut self,
        forecast: &Day,
    ) -> Result<(Observation, ResetInfo), EnvError> {
        let DaySource::Pool { pool, rng, nominal } = &mut self.source else {
            return Err(EnvError::NotAPool);
        };
        if forecast.len() != nominal.len() {
            return Err(EnvError::ForecastLength {
                expected: nominal.len(),
                got: forecast.len(),
            });
        }
        forecast.validate("replayed forecast")?;
        nominal.clone_from(forecast);
        let noise = pool.draw_noise(rng);
        self.scenario.resample_with(nominal, noise, rng, None);
        self.reach = ChargeReach::new(&self.config.system, &self.scenario.nominal);
        Ok(self.start_day())
    }

    /// The part of a reset that follows the day's draw.
    fn start_day(&mut self) -> (Observation, ResetInfo) {
        self.tariff_max = self.realised_tariff_max();
        self.reward_scale =
            crate::reward::day_scale(&self.config.reward, &self.scenario.nominal.tariff);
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

    /// The battery set point (kW, discharge > 0) `action` would be mapped to now, before the
    /// physics: what `step` would ask the battery for. (An imitation target prices the
    /// actions the agent might take from here.)
    pub fn battery_set_point(&self, action: &[f64]) -> f64 {
        let t = self.t.min(self.scenario.len() - 1);
        self.config
            .set_points(&self.scenario, &self.reach, t, self.soc, action)
            .1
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
        let reward_terms = crate::reward::reward(
            &self.config,
            self.scenario.dt_h(),
            (self.tariff_max, self.reward_scale),
            &outcome,
            imbalance_mw,
            terminated,
        );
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
    fn a_pool_draws_its_days_by_seed_and_follows_each_forecast() {
        let mut dear = tiny_day();
        dear.tariff = vec![0.5; 4];
        let pool = DayPool {
            days: vec![tiny_day(), dear],
            noises: vec![NoiseModel::new(Distribution::None, 0.1).unwrap()],
            variety: TariffVariety::NONE,
        };
        let config = EnvConfig {
            obs_mode: ObsMode::Forecast,
            ..EnvConfig::default()
        };
        let mut env = Environment::from_pool(config.clone(), pool.clone()).unwrap();
        let mut tariffs = std::collections::BTreeSet::new();
        for seed in 0..20 {
            let (obs, _) = env.reset(Some(seed));
            let again = env.reset(Some(seed)).0;
            assert_eq!(obs, again, "seed {seed}: the same seed, the same day");
            // The observation is the drawn day's: its current tariff (x 10) and its forecast.
            assert_eq!(
                obs.as_slice()[2],
                env.scenario().nominal.tariff[0] * PRICE_SCALE
            );
            tariffs.insert(env.scenario().nominal.tariff[2].to_bits());
        }
        assert_eq!(tariffs.len(), 2, "both days were drawn");
        let empty = DayPool {
            days: vec![],
            ..pool
        };
        assert_eq!(
            Environment::from_pool(config, empty).err(),
            Some(EnvError::EmptyPool)
        );
    }

    #[test]
    fn a_pool_replays_a_forecast_it_is_given_and_refuses_a_wrong_one() {
        let mut dear = tiny_day();
        dear.tariff = vec![0.5, 0.4, 0.3, 0.2];
        let pool = DayPool {
            days: vec![tiny_day()],
            noises: vec![NoiseModel::new(Distribution::Uniform, 0.1).unwrap()],
            variety: TariffVariety::NONE,
        };
        let mut env = Environment::from_pool(EnvConfig::default(), pool).unwrap();
        env.reset(Some(3));
        env.step(&[1.0]).unwrap();
        let (obs, _) = env.reset_to_forecast(&dear).unwrap();
        assert_eq!(env.scenario().nominal.tariff, dear.tariff);
        assert_eq!(env.t(), 0);
        assert_eq!(env.soc(), env.config().system.soc_initial);
        assert_eq!(obs.as_slice()[2], dear.tariff[0] * PRICE_SCALE);
        // Fresh noise on the given forecast: the realised tariff moved off it.
        assert_ne!(env.scenario().realised.tariff, dear.tariff);
        let mut short = dear.clone();
        short.tariff.pop();
        short.pv_kw.pop();
        short.demand_kw.pop();
        short.battery_cost.pop();
        assert_eq!(
            env.reset_to_forecast(&short).err(),
            Some(EnvError::ForecastLength {
                expected: 4,
                got: 3
            })
        );
        let noise = NoiseModel::new(Distribution::None, 0.1).unwrap();
        let mut fixed = Environment::new(EnvConfig::default(), tiny_day(), noise).unwrap();
        assert_eq!(
            fixed.reset_to_forecast(&dear).err(),
            Some(EnvError::NotAPool)
        );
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
        let n = OBS_LEN_ENTROPY + 1;
        assert_eq!((low.len(), high.len(), entropy.obs_len()), (n, n, n));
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
    fn a_price_curve_outside_the_forecast_mode_is_rejected_by_name() {
        let config = EnvConfig {
            forecast_price_curve: true,
            ..EnvConfig::default()
        };
        assert_rejected_by_name(config, "forecast_price_curve");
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
            (
                RewardConfig {
                    end_target_margin: 1.5,
                    ..Default::default()
                },
                "reward.end_target_margin",
            ),
            (
                RewardConfig {
                    soc_window_margin: 0.6,
                    ..Default::default()
                },
                "reward.soc_window_margin",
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
