//! Replaying the training days a policy found dear (`SacConfig::day_replay`).
//!
//! Prioritised level replay (Jiang, Grefenstette and Rocktäschel, "Prioritized Level
//! Replay", ICML 2021) with the calendar's drawn days as the levels: each finished episode is
//! scored by the regret of the moves it made, priced on its forecast by the DP
//! (`Q*_t(e, b) − V*_t(e)`, summed over the day) over the day's optimum: the gap its moves
//! made, as SPEC §5 takes it (`OPTIMUM_FLOOR` says why floored). The [`KEPT_DAYS`] forecasts
//! of the largest gaps are kept, and a share of the resets starts one of them again, drawn uniformly, with a fresh
//! noise draw and the policy of that moment. Unlike a prioritised replay buffer, which replays
//! the same transitions, this gives the policy new experience on the kinds of day where its
//! mistakes cost money (EXPERIMENTS.md, "Where the dollars go"). A replayed day's score is
//! renewed by its new episode, so a day the policy has learned falls out when a dearer one
//! comes. Uniform among the kept days, not in proportion to the score: a day whose optimum
//! nets out near the floor would otherwise take every replay.

use anyhow::Result;
use bess_core::env::Environment;
use bess_core::observation::Observation;
use bess_core::scenario::Day;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How many forecasts are kept: about one in thirty of a 400,000-step training's 8,300 days.
pub const KEPT_DAYS: usize = 256;

/// A day's score is its regret over its optimum's size, as the gap is taken (SPEC §5), so
/// that the mean gap's days weigh as they do in it; but over at least this many $, or a day
/// whose optimum nets out near zero would be kept for a few cents.
const OPTIMUM_FLOOR: f64 = 100.0;

/// The replay generator's seed offset from the run's seed: a third stream, apart from the
/// agent's (`seed`) and the environments' (`agent::ENV_SEED_OFFSET`).
const REPLAY_SEED_OFFSET: u64 = 3 << 32;

struct KeptDay {
    /// The forecast with its drawn tariff, as the environment laid it out.
    forecast: Day,
    /// The regret of its latest episode over the day's optimum (`OPTIMUM_FLOOR` at least).
    regret: f64,
    /// Tells a kept day from the one that took its place while an environment replayed it.
    id: u64,
}

pub struct DayReplay {
    share: f64,
    rng: ChaCha8Rng,
    kept: Vec<KeptDay>,
    next_id: u64,
    /// Per environment, the id of the kept day it is replaying, if it is.
    replaying: Vec<Option<u64>>,
    /// Per environment, the regret of the day so far, $.
    day_regrets: Vec<f64>,
    /// Episodes started from a kept day.
    pub replays: u64,
}

impl DayReplay {
    /// Replay `share` of the resets of `envs` environments.
    pub fn new(share: f64, seed: u64, envs: usize) -> Self {
        Self {
            share,
            rng: ChaCha8Rng::seed_from_u64(seed.wrapping_add(REPLAY_SEED_OFFSET)),
            kept: Vec::with_capacity(KEPT_DAYS),
            next_id: 0,
            replaying: vec![None; envs],
            day_regrets: vec![0.0; envs],
            replays: 0,
        }
    }

    /// Environment `i` made a move that lost `regret` $ against the optimal one.
    pub fn record(&mut self, i: usize, regret: f64) {
        self.day_regrets[i] += regret;
    }

    /// Environment `i` finished its day, whose optimum is `optimum` $: score it, then start
    /// the next.
    pub fn next_day(
        &mut self,
        i: usize,
        optimum: f64,
        env: &mut Environment,
    ) -> Result<Observation> {
        let regret = std::mem::take(&mut self.day_regrets[i]);
        self.finish(i, regret, optimum, env);
        self.reset(i, env)
    }

    /// What the run's replay did, for its log.
    pub fn summary(&self, episodes: u64) -> String {
        let kept = self.kept_regrets();
        format!(
            "day replay: {} of {episodes} episodes started a kept day again; the {} kept days' gaps {:.1}–{:.1} %",
            self.replays,
            kept.len(),
            100.0 * kept.last().copied().unwrap_or(0.0),
            100.0 * kept.first().copied().unwrap_or(0.0),
        )
    }

    /// Environment `i` finished a day whose moves lost `regret` $ against the optimum's
    /// `optimum` $: renew its score if it was a replay, else keep it if it is among the dearest.
    pub fn finish(&mut self, i: usize, regret: f64, optimum: f64, env: &Environment) {
        let regret = regret / optimum.abs().max(OPTIMUM_FLOOR);
        if let Some(id) = self.replaying[i].take()
            && let Some(day) = self.kept.iter_mut().find(|d| d.id == id)
        {
            day.regret = regret;
            return;
        }
        let slot = if self.kept.len() < KEPT_DAYS {
            self.kept.len()
        } else {
            let (cheapest, day) = self
                .kept
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.regret.total_cmp(&b.1.regret))
                .expect("KEPT_DAYS > 0");
            if day.regret >= regret {
                return;
            }
            cheapest
        };
        let day = KeptDay {
            forecast: env.scenario().nominal.clone(),
            regret,
            id: self.next_id,
        };
        self.next_id += 1;
        if slot == self.kept.len() {
            self.kept.push(day);
        } else {
            self.kept[slot] = day;
        }
    }

    /// Start environment `i`'s next day: a kept one with probability `share`, else the pool's
    /// next draw.
    pub fn reset(&mut self, i: usize, env: &mut Environment) -> Result<Observation> {
        if !self.kept.is_empty() && self.rng.random::<f64>() < self.share {
            let day = &self.kept[self.rng.random_range(0..self.kept.len())];
            self.replaying[i] = Some(day.id);
            self.replays += 1;
            return Ok(env.reset_to_forecast(&day.forecast)?.0);
        }
        Ok(env.reset(None).0)
    }

    /// The kept days' scores, dearest first (for the run's log and the tests).
    pub fn kept_regrets(&self) -> Vec<f64> {
        let mut regrets: Vec<f64> = self.kept.iter().map(|d| d.regret).collect();
        regrets.sort_by(|a, b| b.total_cmp(a));
        regrets
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bess_core::env::{DayPool, EnvConfig, ObsMode};
    use bess_core::tariffs::TariffVariety;
    use bess_core::uncertainty::{Distribution, NoiseModel};

    fn pool_env() -> Environment {
        let day = |price: f64| {
            Day::new(
                0.5,
                vec![2000.0; 4],
                vec![500.0; 4],
                vec![price; 4],
                vec![0.02; 4],
                "test",
            )
            .unwrap()
        };
        let pool = DayPool {
            days: (1..=4).map(|k| day(0.1 * k as f64)).collect(),
            noises: vec![NoiseModel::new(Distribution::None, 0.1).unwrap()],
            variety: TariffVariety::NONE,
        };
        let config = EnvConfig {
            obs_mode: ObsMode::Forecast,
            ..EnvConfig::default()
        };
        Environment::from_pool(config, pool).unwrap()
    }

    #[test]
    fn keeps_the_dearest_days_and_replays_only_those() {
        let mut env = pool_env();
        env.reset(Some(7));
        let mut replay = DayReplay::new(1.0, 1, 1);
        // Nothing kept yet: the pool's own draw.
        replay.reset(0, &mut env).unwrap();
        assert_eq!(replay.replays, 0);
        // Score each day by its price: the dearer, the more regret.
        for _ in 0..8 * KEPT_DAYS {
            env.reset(None);
            let price = env.scenario().nominal.tariff[0];
            replay.finish(0, price, 1.0, &env);
        }
        let kept = replay.kept_regrets();
        assert_eq!(kept.len(), KEPT_DAYS);
        assert!(
            kept.iter()
                .all(|&r| (r - 0.4 / OPTIMUM_FLOOR).abs() < 1e-12),
            "only the dearest day's draws stay"
        );
        for _ in 0..20 {
            replay.reset(0, &mut env).unwrap();
            assert!((env.scenario().nominal.tariff[0] - 0.4).abs() < 1e-12);
            // A replay renews its own day's score rather than keeping a second copy.
            replay.finish(0, 0.0, 1.0, &env);
        }
        assert_eq!(replay.replays, 20);
        assert_eq!(replay.kept_regrets().len(), KEPT_DAYS);
        assert!(replay.kept_regrets().iter().filter(|&&r| r == 0.0).count() >= 1);
    }

    #[test]
    fn a_zero_share_never_replays() {
        let mut env = pool_env();
        env.reset(Some(7));
        let mut replay = DayReplay::new(0.0, 1, 1);
        for _ in 0..50 {
            replay.finish(0, 1.0, 1.0, &env);
            replay.reset(0, &mut env).unwrap();
        }
        assert_eq!(replay.replays, 0);
    }
}
