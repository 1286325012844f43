//! The optimum (SPEC §4.3) against an independent dynamic program, against every baseline on
//! the shipped days, and against its own replay through the environment.

use bess_core::baselines::{DayAhead, GridOnly, PriceRule};
use bess_core::metrics::DayMetrics;
use bess_core::optimum::{self, Optimum, milp};
use bess_core::solver::{Controller, DecisionContext, run_day};
use bess_core::{Day, Distribution, NoiseModel, Scenario, SetPoint, Solver, SystemConfig};
use bess_tests::{REGIONS, calendar_days, dp_optimum, profile};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A small battery over a few one-hour intervals, so a fine SOC grid is cheap to search.
fn tiny_system(eta: f64) -> SystemConfig {
    SystemConfig {
        capacity_kwh: 100.0,
        battery_power_kw: 40.0,
        grid_max_kw: 200.0,
        eta_charge: eta,
        eta_discharge: eta,
        ..SystemConfig::default()
    }
}

/// `day` from interval `t` on, as a day of its own (one-hour intervals).
fn rest_of_day(day: &Day, t: usize) -> Day {
    let tail = |v: &[f64]| v[t..].to_vec();
    Day::new(
        1.0,
        tail(&day.demand_kw),
        tail(&day.pv_kw),
        tail(&day.tariff),
        tail(&day.battery_cost),
        "tail",
    )
    .unwrap()
}

/// `min_required_kw`: the least `demand - pv` of any interval.
fn random_tiny_day(
    rng: &mut ChaCha8Rng,
    len: usize,
    negative_prices: bool,
    min_required_kw: f64,
) -> Day {
    let demand: Vec<f64> = (0..len)
        .map(|_| rng.random_range(min_required_kw + 10.0..150.0))
        .collect();
    let pv = demand
        .iter()
        .map(|d| rng.random_range(0.0..*d - min_required_kw))
        .collect();
    let low = if negative_prices { -0.8 } else { 0.0 };
    let tariff = (0..len).map(|_| rng.random_range(low..0.5)).collect();
    let battery_cost = (0..len).map(|_| rng.random_range(0.0..0.05)).collect();
    Day::new(24.0 / len as f64, demand, pv, tariff, battery_cost, "tiny").unwrap()
}

/// A quarter-hourly tiny day whose every energy move is a whole kWh (powers in multiples of
/// 4 kW): surpluses beyond the battery's power, demand beyond grid plus battery, and tariffs from
/// below the market floor to above the unserved price. Forced moves only in the first half, so
/// the window and end target stay reachable.
fn random_extreme_day(rng: &mut ChaCha8Rng, len: usize) -> Day {
    let mut required = Vec::with_capacity(len);
    for t in 0..len {
        let kind = rng.random_range(0..if t < len / 2 { 5 } else { 3 });
        let r: i32 = match kind {
            0 => rng.random_range(-10..0),    // a surplus the battery can take
            1 | 2 => rng.random_range(0..50), // within the grid limit
            3 => rng.random_range(-20..-10),  // a surplus beyond its power: curtailment
            _ => rng.random_range(61..70),    // beyond grid and battery: unserved
        };
        required.push(4.0 * f64::from(r));
    }
    let demand: Vec<f64> = required.iter().map(|r| r.max(0.0) + 20.0).collect();
    let pv = demand.iter().zip(&required).map(|(d, r)| d - r).collect();
    let tariff = (0..len).map(|_| rng.random_range(-1.2..15.0)).collect();
    let battery_cost = (0..len).map(|_| rng.random_range(0.0..0.05)).collect();
    let mut day = Day::new(
        24.0 / len as f64,
        demand,
        pv,
        tariff,
        battery_cost,
        "extreme",
    )
    .unwrap();
    day.dt_h = 0.25;
    day
}

fn replay_cost(system: &SystemConfig, day: &Day) -> (f64, f64) {
    let scenario = Scenario::from_realised(day.clone());
    let trace = run_day(&mut Optimum::default(), &scenario, system).unwrap();
    (trace.total_cost(), trace.soc_end())
}

#[test]
fn lossless_optimum_equals_the_dynamic_program_exactly() {
    // Without losses, and with every interval able to absorb a full-power discharge, each SOC
    // the LP can end an interval at is a multiple of 1 kWh: the DP over 1 kWh steps is exact.
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let system = tiny_system(1.0);
    for case in 0..40 {
        let mut day = random_tiny_day(&mut rng, 6, case % 2 == 1, system.battery_power_kw);
        day.dt_h = 1.0;
        let lp = optimum::solve(&system, &day).unwrap();
        let dp = dp_optimum(&system, &day, 100);
        assert!(
            (lp.cost - dp).abs() < 1e-6,
            "case {case}: LP {} vs DP {dp}",
            lp.cost
        );
    }
}

#[test]
fn value_functions_answer_from_states_off_the_optimal_path() {
    // `ValueFunctions::best_step` from any (interval, stored energy) the day can reach: its
    // cost-to-go is the day's tail solved from that state by the grid DP, and walking it to the
    // day's end pays exactly that. This is the feedback law SAC's imitation term reads.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let system = tiny_system(1.0);
    for case in 0..10 {
        let mut day = random_tiny_day(&mut rng, 6, case % 2 == 1, system.battery_power_kw);
        day.dt_h = 1.0;
        let values = optimum::ValueFunctions::new(&system, &day).unwrap();
        for t0 in 1..=4 {
            let rest = rest_of_day(&day, t0);
            // Every state some schedule of the day reaches, on whole kWh (where the grid DP is
            // exact): the path from 80 % passes through few of them.
            let (lo, hi) = values.domain(t0);
            for k in 0..=4 {
                let energy = (lo + (hi - lo) * f64::from(k) / 4.0).round();
                let from_here = SystemConfig {
                    soc_initial: energy / system.capacity_kwh,
                    ..system.clone()
                };
                let grid = dp_optimum(&from_here, &rest, 100);
                let first = values.best_step(t0, energy);
                assert!(
                    (first.cost - grid).abs() < 1e-6,
                    "case {case}, t {t0}, {energy} kWh: V {} vs grid DP {grid}",
                    first.cost
                );
                let (mut e, mut paid) = (energy, 0.0);
                for t in t0..day.len() {
                    let step = values.best_step(t, e);
                    paid += day.dt_h * (step.grid_kw * day.tariff[t])
                        + day.dt_h * step.battery_kw.abs() * day.battery_cost[t];
                    e = step.energy_after;
                }
                assert!((paid - grid).abs() < 1e-6, "walked {paid} vs {grid}");
                assert!(e >= 50.0 - 1e-9, "the walk meets the end target: {e} kWh");
            }
        }
    }
}

#[test]
fn cost_to_go_is_the_move_then_the_optimal_tail() {
    // `ValueFunctions::cost_to_go(t, e, b)`: interval t's cost at battery power b, plus the
    // grid DP's optimum of the rest of the day from the state it leads to — for every power on
    // the 1 kWh grid whose next state some schedule reaches; never below `best_step`'s cost,
    // equal at its power; and a power beyond what the state allows costs the nearest allowed
    // move. This is the regret table SAC's `regret_weight` term learns from.
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let system = tiny_system(1.0);
    let p = system.battery_power_kw;
    for case in 0..6 {
        let mut day = random_tiny_day(&mut rng, 6, case % 2 == 1, p);
        day.dt_h = 1.0;
        let values = optimum::ValueFunctions::new(&system, &day).unwrap();
        for t0 in 1..=4 {
            let rest = rest_of_day(&day, t0 + 1);
            let (lo, hi) = values.domain(t0);
            let (next_lo, next_hi) = values.domain(t0 + 1);
            for k in 0..=3 {
                let energy = (lo + (hi - lo) * f64::from(k) / 3.0).round();
                let best = values.best_step(t0, energy);
                assert!((values.cost_to_go(t0, energy, best.battery_kw) - best.cost).abs() < 1e-6);
                let mut allowed = Vec::new();
                // Integer powers; efficiency 1 and one-hour intervals: e' = e - b.
                for b in (-p as i32)..=(p as i32) {
                    let (b, next) = (f64::from(b), energy - f64::from(b));
                    if next < next_lo - 1e-9 || next > next_hi + 1e-9 {
                        continue;
                    }
                    allowed.push(b);
                    let stage = day.required_kw(t0) - b;
                    let stage_cost = stage * day.tariff[t0] + b.abs() * day.battery_cost[t0];
                    let from_next = SystemConfig {
                        soc_initial: next / system.capacity_kwh,
                        ..system.clone()
                    };
                    let expected = stage_cost + dp_optimum(&from_next, &rest, 100);
                    let q = values.cost_to_go(t0, energy, b);
                    assert!(
                        (q - expected).abs() < 1e-6,
                        "case {case}, t {t0}, {energy} kWh, {b} kW: Q {q} vs {expected}"
                    );
                    assert!(q >= best.cost - 1e-6, "Q {q} below V {}", best.cost);
                }
                let (&most_charge, &most_discharge) =
                    (allowed.first().unwrap(), allowed.last().unwrap());
                let q = |b| values.cost_to_go(t0, energy, b);
                assert!(
                    (q(10.0 * p) - q(most_discharge)).abs() < 1e-9,
                    "clipped discharge"
                );
                assert!(
                    (q(-10.0 * p) - q(most_charge)).abs() < 1e-9,
                    "clipped charge"
                );
            }
        }
    }
}

#[test]
fn optimum_equals_the_physics_dp_on_curtailment_unserved_and_spike_days() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let system = SystemConfig {
        soc_initial: 0.5,
        ..tiny_system(1.0)
    };
    let (mut checked, mut shed, mut curtailed) = (0, 0, 0);
    for case in 0..60 {
        let day = random_extreme_day(&mut rng, 6);
        let solution = optimum::solve(&system, &day).unwrap();
        let (replayed, soc_end) = replay_cost(&system, &day);
        let unserved_cost = optimum::UNSERVED_PRICE * solution.unserved_kwh;
        assert!(
            (replayed - solution.cost).abs() < 1e-6,
            "case {case}: replay {replayed} vs objective {}",
            solution.cost
        );
        let dp = dp_optimum(&system, &day, 100);
        if dp.is_finite() {
            // Every state and forced move lies on the 1 kWh grid: the DP is exact here.
            checked += 1;
            shed += usize::from(solution.unserved_kwh > 0.0);
            curtailed +=
                usize::from((0..day.len()).any(|t| -day.required_kw(t) > system.battery_power_kw));
            assert!(
                (solution.cost + unserved_cost - dp).abs() < 1e-6,
                "case {case}: optimum {} + unserved {unserved_cost} vs DP {dp}",
                solution.cost
            );
            assert!(
                system.meets_end_target(soc_end),
                "case {case}: end SOC {soc_end}"
            );
        }
    }
    assert!(
        checked >= 40 && shed >= 5 && curtailed >= 5,
        "{checked} of 60 days had a feasible window, {shed} with unserved demand, {curtailed} with curtailment"
    );
}

#[test]
fn optimum_equals_the_milp_on_negative_price_days() {
    // Lossy, with PV surpluses the battery can take: the MILP needs binaries where charging
    // and discharging at once would pay, the DP is exact everywhere. From half full, so the
    // battery is never forced to its ceiling (where the MILP may curtail short of full
    // charge, which the environment cannot: see `milp`).
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let system = SystemConfig {
        soc_initial: 0.5,
        ..tiny_system(0.9)
    };
    let mut with_binaries = 0;
    for case in 0..40 {
        let mut day = random_tiny_day(&mut rng, 6, true, 0.0);
        day.dt_h = 1.0;
        for t in (case % 2..6).step_by(3) {
            day.pv_kw[t] = day.demand_kw[t] + rng.random_range(0.0..30.0);
        }
        let dp = optimum::solve(&system, &day).unwrap();
        let reference = milp::solve(&system, &day).unwrap();
        with_binaries += usize::from(reference.schedule.report.nonconvex_intervals > 0);
        assert!(
            (dp.cost - reference.cost).abs() < 1e-6,
            "case {case}: DP {} vs MILP {}",
            dp.cost,
            reference.cost
        );
    }
    assert!(with_binaries >= 10, "{with_binaries} days needed binaries");
}

#[test]
fn lossy_optimum_is_within_the_dynamic_programs_discretisation() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let system = tiny_system(0.95);
    let steps = 1000;
    for case in 0..30 {
        let mut day = random_tiny_day(&mut rng, 5, case % 2 == 0, 0.0);
        day.dt_h = 1.0;
        let lp = optimum::solve(&system, &day).unwrap();
        let dp = dp_optimum(&system, &day, steps);
        // The DP searches a subset of the LP's schedules, so it can only cost more; by at most
        // one grid step of energy per interval at the day's dearest price (plus wear).
        let grid_kwh = system.capacity_kwh / steps as f64;
        let price = day.tariff.iter().map(|p| p.abs()).fold(0.0, f64::max) + 0.05;
        let bound =
            day.len() as f64 * 2.0 * grid_kwh / (system.eta_charge * system.eta_discharge) * price;
        assert!(
            lp.cost <= dp + 1e-6,
            "case {case}: LP {} above DP {dp}",
            lp.cost
        );
        assert!(
            dp - lp.cost <= bound,
            "case {case}: DP {dp} exceeds LP {} by more than {bound}",
            lp.cost
        );
    }
}

#[test]
fn negative_prices_need_binaries_and_the_answer_stays_executable() {
    // At -0.8 $/kWh the LP profits from charging and discharging at once; one battery cannot.
    let system = tiny_system(0.9);
    let day = Day::new(
        1.0,
        vec![100.0; 4],
        vec![0.0; 4],
        vec![0.1, -0.8, -0.8, 0.3],
        vec![0.0; 4],
        "neg",
    )
    .unwrap();
    let solution = optimum::solve(&system, &day).unwrap();
    assert!(solution.schedule.report.nonconvex_intervals > 0);
    let dp = dp_optimum(&system, &day, 1000);
    assert!(
        solution.cost <= dp + 1e-6 && dp - solution.cost < 0.5,
        "MILP {} vs DP {dp}",
        solution.cost
    );
    let (replayed, _) = replay_cost(&system, &day);
    assert!(
        (replayed - solution.cost).abs() < 1e-6,
        "replay {replayed} vs objective {}",
        solution.cost
    );
}

#[test]
fn objective_equals_replayed_cost_including_pv_surplus_days() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for region in REGIONS {
        let system = SystemConfig::default();
        let base = profile(region);
        for case in 0..20 {
            let mut day = Scenario::sample(
                &base,
                &NoiseModel::new(Distribution::Normal, 0.1).unwrap(),
                case,
            )
            .realised;
            if case % 4 == 0 {
                // A sunny, cheap midday: PV above demand by up to 1.5 MW, sometimes at negative prices.
                for t in 20..30 {
                    day.pv_kw[t] = day.demand_kw[t] + rng.random_range(0.0..1500.0);
                    day.tariff[t] = rng.random_range(-0.3..0.05);
                }
            }
            let solution = optimum::solve(&system, &day).unwrap();
            let scenario = Scenario::from_realised(day.clone());
            let trace = run_day(&mut Optimum::default(), &scenario, &system).unwrap();
            let cost = trace.total_cost();
            assert!(
                (cost - solution.cost).abs() <= 1e-6 * solution.cost.abs().max(1.0),
                "{region} case {case}: replay {cost} vs objective {}",
                solution.cost
            );
            assert!(
                system.meets_end_target(trace.soc_end()),
                "{region} case {case}: end SOC {}",
                trace.soc_end()
            );
            for i in &trace.intervals {
                assert!(
                    !system.outside_soft_window(i.soc_after),
                    "{region} case {case}: SOC {} at t={}",
                    i.soc_after,
                    i.t
                );
                assert!(
                    (i.safety.grid_kw - i.safety.proposed_grid_kw).abs() < 1e-6,
                    "{region} case {case} t={}: {:?}",
                    i.t,
                    i.safety
                );
            }
        }
    }
}

#[test]
fn optimum_is_never_dearer_than_any_baseline_on_100_days_of_every_region() {
    let system = SystemConfig::default();
    let noise = NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
    for region in REGIONS {
        let base = profile(region);
        for seed in 0..100 {
            let scenario = Scenario::sample(&base, &noise, 1_000_000 + seed);
            let optimum = run_day(&mut Optimum::default(), &scenario, &system).unwrap();
            let best = optimum.total_cost();
            let baselines: [Box<dyn Controller>; 3] = [
                Box::new(DayAhead::default()),
                Box::new(PriceRule::default()),
                Box::new(GridOnly),
            ];
            for mut baseline in baselines {
                let trace = run_day(baseline.as_mut(), &scenario, &system).unwrap();
                let metrics = DayMetrics::from_trace(&trace, &scenario, &system, best, 0.0);
                assert!(
                    metrics.adjusted_cost >= best - 1e-6,
                    "{region} seed {seed}: {} {} < optimum {best}",
                    baseline.solver(),
                    metrics.adjusted_cost
                );
                assert!(metrics.gap_pct >= -1e-6);
            }
        }
    }
}

/// MPC (SPEC §4.5) is never cheaper than the optimum, never dearer than the battery left idle,
/// and with a perfect forecast it is the optimum: re-solving the same problem from where its
/// own plan led keeps to that plan.
#[test]
fn mpc_lies_between_the_optimum_and_grid_only() {
    let system = SystemConfig::default();
    for region in REGIONS {
        let nominal = profile(region);
        for (dist, seeds) in [(Distribution::None, 0..1), (Distribution::Uniform, 0..4)] {
            let noise = NoiseModel::new(dist, 0.1).unwrap();
            for seed in seeds {
                let scenario = Scenario::sample(&nominal, &noise, seed);
                let scored = bess_core::Evaluation::standard()
                    .score(&scenario, &system, &|| 0.0)
                    .unwrap();
                let cost = |s| scored.get(s).unwrap().metrics.adjusted_cost;
                let (mpc, best, idle) = (
                    cost(bess_core::Solver::Mpc),
                    cost(bess_core::Solver::Optimum),
                    cost(bess_core::Solver::GridOnly),
                );
                let at = format!("{region}/{} seed {seed}", dist.name());
                assert!(
                    mpc >= best - 1e-6,
                    "{at}: MPC {mpc} below the optimum {best}"
                );
                assert!(mpc <= idle + 1e-6, "{at}: MPC {mpc} above grid-only {idle}");
                if dist == Distribution::None {
                    assert!(
                        (mpc - best).abs() <= 1e-6 * best.abs().max(1.0),
                        "{at}: {mpc} vs {best}"
                    );
                }
            }
        }
    }
}

/// A schedule replayed as given.
struct Replay(Vec<SetPoint>);

impl Controller for Replay {
    fn solver(&self) -> Solver {
        Solver::User
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        self.0[ctx.t]
    }
}

/// On real days: equal to the MILP wherever the MILP's model is the environment's (every
/// tenth day; prices below `UNSERVED_PRICE`), and on price-spike days, where the MILP sheds
/// demand by choice and the environment serves it, below the MILP schedule's own replay.
#[test]
fn optimum_equals_the_milp_on_calendar_days_and_beats_it_on_spike_days() {
    let system = SystemConfig::default();
    let (mut compared, mut spikes) = (0, 0);
    for region in REGIONS {
        for (k, (date, day)) in calendar_days(region).into_iter().enumerate() {
            let spike = day.tariff.iter().any(|&p| p > optimum::UNSERVED_PRICE);
            if !spike && k % 10 != 0 {
                continue;
            }
            let dp = optimum::solve(&system, &day).unwrap();
            let reference = milp::solve(&system, &day).unwrap();
            let at = format!("{region} {date}");
            if spike {
                spikes += 1;
                let scenario = Scenario::from_realised(day.clone());
                let replay = run_day(
                    &mut Replay(reference.schedule.set_points),
                    &scenario,
                    &system,
                )
                .unwrap()
                .total_cost();
                assert!(
                    dp.cost <= replay + 1e-6,
                    "{at}: DP {} above the MILP's replay {replay}",
                    dp.cost
                );
                assert!(
                    dp.unserved_kwh < 1e-9,
                    "{at}: the DP shed {} kWh",
                    dp.unserved_kwh
                );
            } else {
                compared += 1;
                assert!(
                    (dp.cost - reference.cost).abs() <= 1e-6 * reference.cost.abs().max(1.0),
                    "{at}: DP {} vs MILP {}",
                    dp.cost,
                    reference.cost
                );
            }
            let (replayed, _) = replay_cost(&system, &day);
            assert!(
                (replayed - dp.cost).abs() <= 1e-6 * dp.cost.abs().max(1.0),
                "{at}: replay {replayed} vs {}",
                dp.cost
            );
        }
    }
    assert!(
        compared > 400 && spikes > 20,
        "{compared} days compared, {spikes} spike days"
    );
}

/// The stress cases: the market floor (-1 $/kWh) for the first 24 intervals, and all
/// day, in every region. Exact and executable, and no dearer than the physics DP on a
/// 50 kWh grid (a subset of the schedules), which it must come close to.
#[test]
fn optimum_at_the_market_floor_is_executable_and_beats_a_grid_search() {
    let system = SystemConfig::default();
    for region in REGIONS {
        for floor_until in [24, 48] {
            let mut day = profile(region);
            day.tariff[..floor_until].fill(-1.0);
            let solution = optimum::solve(&system, &day).unwrap();
            assert!(solution.schedule.report.nonconvex_intervals >= floor_until);
            let (replayed, soc_end) = replay_cost(&system, &day);
            let at = format!("{region}, floor for {floor_until} intervals");
            assert!(
                (replayed - solution.cost).abs() < 1e-6 * solution.cost.abs(),
                "{at}: replay {replayed} vs {}",
                solution.cost
            );
            assert!(system.meets_end_target(soc_end), "{at}: end SOC {soc_end}");
            let grid = dp_optimum(&system, &day, 400);
            assert!(
                solution.cost <= grid + 1e-6 && grid - solution.cost < 0.01 * solution.cost.abs(),
                "{at}: optimum {} vs grid search {grid}",
                solution.cost
            );
        }
    }
}

/// The DP's regrets along a path (`ValueFunctions::regrets_along`) add up to that path's cost
/// less the optimum's, and none is negative: on noise-free calendar days the price rule (which
/// keeps the soft window and the end target's reach, as the SOC guard does) loses exactly the
/// sum of what its moves lose against the optimal move from where it stands, and the optimum's
/// own path loses nothing anywhere.
#[test]
fn regrets_along_a_path_add_up_to_its_dollars_above_the_optimum() {
    let system = SystemConfig::default();
    for region in REGIONS {
        for (date, day) in calendar_days(region).into_iter().step_by(20) {
            let values = optimum::ValueFunctions::new(&system, &day).unwrap();
            let scenario = Scenario::from_realised(day);
            let best = run_day(&mut Optimum::default(), &scenario, &system).unwrap();
            for r in values.regrets_along(&best) {
                assert!(
                    r.abs() < 1e-6,
                    "{region} {date}: the optimum's move lost {r} $"
                );
            }
            let rule = run_day(&mut PriceRule::default(), &scenario, &system).unwrap();
            let regrets = values.regrets_along(&rule);
            assert!(
                regrets.iter().all(|&r| r > -1e-6),
                "{region} {date}: {regrets:?}"
            );
            let above = rule.total_cost() - best.total_cost();
            let summed: f64 = regrets.iter().sum();
            assert!(
                (summed - above).abs() < 1e-6 * (1.0 + above.abs()),
                "{region} {date}: regrets sum to {summed} $, the rule is {above} $ above the optimum"
            );
        }
    }
}

/// Deep in a negative price window, one full-power interval below the soft window's top, a
/// move's cost has two minima: a full charge (to the top) and a full discharge are both
/// cheaper than idling, since the battery's losses are bought at a negative price either way.
/// This ridge is why an ensemble combines split members by their median, not their mean
/// (`policy::EnsembleAction`), and what the report's negative-window table counts.
#[test]
fn deep_in_a_negative_window_idle_is_dearer_than_either_full_move() {
    let system = SystemConfig::default();
    let mut day = profile("NSW");
    for t in 16..32 {
        day.tariff[t] = -0.9;
    }
    let values = optimum::ValueFunctions::new(&system, &day).unwrap();
    let p = system.battery_power_kw;
    let one_interval = p * day.dt_h * system.eta_charge;
    let energy = system.soc_soft_max * system.capacity_kwh - one_interval;
    let t = 22;
    let (idle, charge, discharge) = (
        values.regret(t, energy, 0.0),
        values.regret(t, energy, -p),
        values.regret(t, energy, p),
    );
    assert!(
        idle > charge.max(discharge) + 3.0,
        "regret idle {idle} $, full charge {charge}, full discharge {discharge}"
    );
}
