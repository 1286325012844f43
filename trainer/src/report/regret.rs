//! Where the calendar policy's dollars above the optimum go: the DP's regret of each of its
//! moves (`ValueFunctions::regrets_along`: what the move loses against the optimal move from
//! the state the policy is in) on SPEC §1b's validation days without noise. There the realised
//! day is the forecast, so the regrets add up to the policy's cost less the optimum's, and
//! each names the interval it was lost in. The validation days, not the test months: this
//! reading is for choosing what to try next, which only validation days may do.

use crate::evaluation::{EVALUATION_SEED_BASE, lay_tariffs};
use crate::{profiles, training};
use anyhow::{Context, Result};
use bess_core::calendar::Split;
use bess_core::observation::observe;
use bess_core::optimum::ValueFunctions;
use bess_core::policy::{LearnedPolicy, PolicySetting, SPLIT_ACTION, members_split};
use bess_core::solver::run_day;
use bess_core::{Distribution, Scenario, SystemConfig};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// The optimum's move from the state the policy is in, by kind.
const MOVE_KINDS: [&str; 4] = ["full discharge", "full charge", "idle", "part power"];

/// A state is on a ridge when idling there loses this much more than either full move, $.
const RIDGE_DOLLARS: f64 = 3.0;

/// One interval's loss, for the list of the dearest.
#[derive(Clone, Debug, Serialize)]
pub struct Loss {
    date: String,
    /// When the interval ends, `HH:MM` (AEMO's interval-end convention).
    ends: String,
    tariff: f64,
    soc: f64,
    /// kW, discharge > 0.
    optimum_kw: f64,
    policy_kw: f64,
    dollars: f64,
}

/// One region's validation days, read through the regrets.
#[derive(Clone, Debug, Serialize)]
pub struct RegretRegion {
    region: String,
    policy: String,
    days: usize,
    /// The policy's cost less the optimum's, $/day.
    above_per_day: f64,
    /// The regrets' sum, $/day: equal to `above_per_day` where the identity holds.
    regret_per_day: f64,
    /// Shares of the regret held by the dearest 1 % and 10 % of the intervals.
    dearest_shares: [f64; 2],
    /// $/day lost where the optimum's move is of each `MOVE_KINDS`.
    by_optimal_move: [f64; 4],
    /// The three dearest intervals.
    dearest: Vec<Loss>,
    /// The same days under negative price windows.
    negative_windows: RidgeReading,
}

/// The same validation days with a negative price window laid over each (the draw of `evaluate
/// --tariff-family negative`), no noise: how often the policy stands where a move's cost has
/// two minima, a full charge and a full discharge, and idle between them dearest (the battery's
/// losses are bought at a negative price either way). An ensemble's mean lands on that ridge
/// where its members take different sides (`EnsembleAction`).
#[derive(Clone, Debug, Serialize)]
pub struct RidgeReading {
    /// The policy's cost less the optimum's, $/day.
    above_per_day: f64,
    /// States a day where idle loses `RIDGE_DOLLARS` more than either full move.
    ridge_states_per_day: f64,
    /// What the policy's moves lost at them, $/day.
    lost_there_per_day: f64,
    /// Of those states, the share where the members were split (`policy::members_split`); none
    /// for one actor.
    members_split_share: Option<f64>,
}

/// Every region the policies folder has a calendar policy for (empty without the calendar).
pub fn regret_regions(
    data: &Path,
    policies: &Path,
    system: &SystemConfig,
) -> Result<Vec<RegretRegion>> {
    if !profiles::calendar_dir(data).is_dir() {
        return Ok(Vec::new());
    }
    let mut regions = Vec::new();
    for (region, _) in crate::aemo::REGIONS {
        let found =
            training::load_policy(policies, region, Distribution::None, PolicySetting::AnyDay)?;
        if let Some((mut policy, manifest)) = found {
            let name = format!("{}_{}", manifest.region, manifest.distribution);
            let negative_windows = ridge_reading(data, region, &mut policy, system)
                .with_context(|| format!("{name} on {region}'s negative windows"))?;
            regions.push(regret_region(
                data,
                region,
                policy,
                &name,
                system,
                negative_windows,
            )?);
        }
    }
    Ok(regions)
}

fn move_kind(battery_kw: f64, power_kw: f64) -> usize {
    if battery_kw >= 0.99 * power_kw {
        0
    } else if battery_kw <= -0.99 * power_kw {
        1
    } else if battery_kw.abs() < 0.01 * power_kw {
        2
    } else {
        3
    }
}

fn ridge_reading(
    data: &Path,
    region: &str,
    policy: &mut LearnedPolicy,
    system: &SystemConfig,
) -> Result<RidgeReading> {
    let days = profiles::Days::new(data);
    let mut forecasts = Split::Validation
        .days()
        .into_iter()
        .map(|date| Ok((date, days.day(region, &date.to_string())?)))
        .collect::<Result<Vec<_>>>()?;
    lay_tariffs(&mut forecasts, "negative", EVALUATION_SEED_BASE)?;
    let full = system.battery_power_kw;
    let (mut above, mut ridges, mut lost, mut split) = (0.0, 0, 0.0, 0);
    for (date, day) in &forecasts {
        let values = ValueFunctions::new(system, day)?;
        let best = values.solve().cost;
        let scenario = Scenario::from_realised(day.clone());
        let trace = run_day(policy, &scenario, system).with_context(|| date.to_string())?;
        above += trace.total_cost() - best;
        for (interval, dollars) in trace.intervals.iter().zip(values.regrets_along(&trace)) {
            let (t, energy) = (interval.t, interval.soc_before * system.capacity_kwh);
            let dearer_full = values
                .regret(t, energy, full)
                .max(values.regret(t, energy, -full));
            if values.regret(t, energy, 0.0) < dearer_full + RIDGE_DOLLARS {
                continue;
            }
            ridges += 1;
            lost += dollars;
            let obs = observe(&policy.env, &scenario, t, interval.soc_before);
            let first: Vec<f64> = policy
                .net
                .member_actions(obs.as_slice(), policy.net.acting_members(day))
                .iter()
                .map(|a| a[0])
                .collect();
            split += usize::from(members_split(&first));
        }
    }
    let n = forecasts.len() as f64;
    Ok(RidgeReading {
        above_per_day: above / n,
        ridge_states_per_day: ridges as f64 / n,
        lost_there_per_day: lost / n,
        members_split_share: (policy.net.actor_count() > 1 && ridges > 0)
            .then(|| split as f64 / ridges as f64),
    })
}

fn regret_region(
    data: &Path,
    region: &str,
    mut policy: LearnedPolicy,
    name: &str,
    system: &SystemConfig,
    negative_windows: RidgeReading,
) -> Result<RegretRegion> {
    let days = profiles::Days::new(data);
    let (mut above, mut losses, mut by_move) = (0.0, Vec::new(), [0.0; 4]);
    let dates = Split::Validation.days();
    for date in &dates {
        let day = days.day(region, &date.to_string())?;
        let values = ValueFunctions::new(system, &day)?;
        let best = values.solve().cost;
        let scenario = Scenario::from_realised(day);
        let trace = run_day(&mut policy, &scenario, system)
            .with_context(|| format!("{name} on {region} {date}"))?;
        above += trace.total_cost() - best;
        for (interval, dollars) in trace.intervals.iter().zip(values.regrets_along(&trace)) {
            let energy = interval.soc_before * system.capacity_kwh;
            let optimum_kw = values.best_step(interval.t, energy).battery_kw;
            by_move[move_kind(optimum_kw, system.battery_power_kw)] += dollars;
            let minutes = (scenario.dt_h() * 60.0 * (interval.t + 1) as f64).round() as usize;
            losses.push(Loss {
                date: date.to_string(),
                ends: format!("{:02}:{:02}", minutes / 60, minutes % 60),
                tariff: interval.tariff,
                soc: interval.soc_before,
                optimum_kw,
                policy_kw: interval.safety.battery_kw,
                dollars,
            });
        }
    }
    losses.sort_by(|a, b| b.dollars.total_cmp(&a.dollars));
    let total: f64 = losses.iter().map(|l| l.dollars).sum();
    let share = |fraction: f64| {
        let count = (losses.len() as f64 * fraction).round() as usize;
        losses[..count].iter().map(|l| l.dollars).sum::<f64>() / total
    };
    let n = dates.len() as f64;
    Ok(RegretRegion {
        region: region.to_string(),
        policy: name.to_string(),
        days: dates.len(),
        above_per_day: above / n,
        regret_per_day: total / n,
        dearest_shares: [share(0.01), share(0.10)],
        by_optimal_move: by_move.map(|d| d / n),
        dearest: losses.into_iter().take(3).collect(),
        negative_windows,
    })
}

/// The section: one table by region, one of the dearest intervals.
pub fn section(md: &mut String, regions: &[RegretRegion]) {
    if regions.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## Where the calendar policy's dollars go (validation days, no noise)\n\n\
         Every validation day of SPEC §1b, each region, its real tariff, no noise (so the \
         realised day is the forecast and the optimum is MPC's own answer), the calendar policy \
         acting. Each move's regret is what it loses against the optimal move from the state the \
         policy is in (`ValueFunctions::regrets_along`, the forecast day's `Q* − V*`); along a \
         path that keeps the soft window and the end target's reach they add up to the day's \
         cost less the optimum's (a test checks it), so the columns below split the policy's \
         dollars above the optimum by where they were lost. Validation days: this reading chooses \
         what to try next, which the test months may not.\n"
    );
    let _ = writeln!(
        md,
        "| region | policy | days | $/day above the optimum | sum of regrets, $/day | dearest 1 % of intervals hold | dearest 10 % hold | {} |\n\
         |---|---|---|---|---|---|---|---|---|---|---|",
        MOVE_KINDS
            .map(|kind| format!("$/day lost where the optimum's move is {kind}"))
            .join(" | ")
    );
    for r in regions {
        let m = r.by_optimal_move;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {:.2} | {:.2} | {:.0} % | {:.0} % | {:.2} | {:.2} | {:.2} | {:.2} |",
            r.region,
            r.policy,
            r.days,
            r.above_per_day,
            r.regret_per_day,
            100.0 * r.dearest_shares[0],
            100.0 * r.dearest_shares[1],
            m[0],
            m[1],
            m[2],
            m[3]
        );
    }
    let _ = writeln!(
        md,
        "\nEach region's three dearest intervals (SOC at the interval's start; powers in kW, \
         discharge > 0):\n\n\
         | region | date | interval ending | tariff $/kWh | SOC | optimum's move | policy's move | lost, $ |\n\
         |---|---|---|---|---|---|---|---|"
    );
    for r in regions {
        for l in &r.dearest {
            let _ = writeln!(
                md,
                "| {} | {} | {} | {:.3} | {:.3} | {:.0} | {:.0} | {:.2} |",
                r.region, l.date, l.ends, l.tariff, l.soc, l.optimum_kw, l.policy_kw, l.dollars
            );
        }
    }
    let _ = writeln!(
        md,
        "\nA move is at full power within 1 % of the battery's power limit, idle below 1 % of it.\n"
    );
    ridge_table(md, regions);
}

fn ridge_table(md: &mut String, regions: &[RegretRegion]) {
    let _ = writeln!(
        md,
        "The same days with a negative price window laid over each (`evaluate --tariff-family \
         negative`'s draw), no noise. Deep in such a window a move's cost can have two minima, a \
         full charge and a full discharge (the battery's losses are bought at a negative price \
         either way), and idle between them dearest: a ridge. Counted here: the states the policy \
         reached where idling loses at least {RIDGE_DOLLARS} $ more than either full move, \
         what its moves lost there, and, for an ensemble, how often its members were split \
         (one asking more than `SPLIT_ACTION` = {SPLIT_ACTION} each way of idle), where their \
         mean would land on the ridge (`EnsembleAction`).\n\n\
         | region | policy | $/day above the optimum | ridge states a day | $/day lost at them | members split at them |\n\
         |---|---|---|---|---|---|"
    );
    for r in regions {
        let w = &r.negative_windows;
        let split = w
            .members_split_share
            .map_or("—".into(), |s| format!("{:.0} %", 100.0 * s));
        let _ = writeln!(
            md,
            "| {} | {} | {:.2} | {:.2} | {:.2} | {split} |",
            r.region, r.policy, w.above_per_day, w.ridge_states_per_day, w.lost_there_per_day
        );
    }
    md.push('\n');
}
