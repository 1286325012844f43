//! The paper's Adam reference (SPEC §4.2): how close it comes to the exact optimum on tiny
//! noise-free days, that every iterate stays within its bounds, and that a run repeats exactly.

use bess_core::baselines::GridOnly;
use bess_core::metrics::DayMetrics;
use bess_core::optimum::Optimum;
use bess_core::solver::{Controller, SetPoint, run_day};
use bess_core::{Day, Scenario, SystemConfig};
use bess_trainer::adam::{self, AdamReference, AdamSettings};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn one_thread() {
    // SAFETY: tests in this file only read this variable; it is set before candle runs.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
}

/// Eight one-hour intervals at the SPEC's battery (20 MWh, 1 MW, starting at 0.8). Flat out the
/// whole time it would end at 0.38, so the 0.5 target binds and the schedule must pick its hours.
fn tiny_day(tariff: Vec<f64>) -> Day {
    Day::new(
        1.0,
        vec![
            2_000.0, 1_800.0, 2_500.0, 3_000.0, 2_200.0, 2_000.0, 3_200.0, 2_800.0,
        ],
        vec![0.0, 300.0, 900.0, 600.0, 0.0, 0.0, 0.0, 0.0],
        tariff,
        vec![0.01; 8],
        "tiny",
    )
    .unwrap()
}

fn random_tariffs(rng: &mut ChaCha8Rng, low: f64) -> Vec<f64> {
    (0..8).map(|_| rng.random_range(low..0.40)).collect()
}

/// Adam's day and the optimum's, both executed by the environment.
fn adam_against_optimum(settings: &AdamSettings, day: &Day) -> (DayMetrics, f64) {
    let system = SystemConfig::default();
    let scenario = Scenario::from_realised(day.clone());
    let optimum = run_day(&mut Optimum::default(), &scenario, &system).unwrap();
    let adam = run_day(
        &mut AdamReference::new(settings.clone()),
        &scenario,
        &system,
    )
    .unwrap();
    let metrics = DayMetrics::from_trace(&adam, &scenario, &system, optimum.total_cost(), 0.0);
    (metrics, optimum.total_cost())
}

#[test]
fn on_the_true_objective_adam_comes_within_two_percent_of_the_optimum() {
    // With alpha pinned to 1 the loss is the true cost plus the SPEC's penalties, so what is
    // left is the penalty method's own error: the quadratic end-SOC term settles a little below
    // 0.5 (about 0.48–0.49 here), and buying that shortfall back costs about 1 %.
    one_thread();
    let settings = AdamSettings {
        alpha_max: 1.0,
        ..AdamSettings::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for case in 0..8 {
        let (metrics, _) =
            adam_against_optimum(&settings, &tiny_day(random_tariffs(&mut rng, 0.05)));
        assert!(
            metrics.gap_pct.abs() <= 2.0,
            "case {case}: gap {:.2} %",
            metrics.gap_pct
        );
        assert!(
            metrics.soc_end >= 0.47,
            "case {case}: end SOC {}",
            metrics.soc_end
        );
    }
}

#[test]
fn with_the_spec_weights_adam_sells_the_reserve_on_the_nsw_day() {
    // The finding the report states: alpha'_g maps the dearest interval to 1,000, which outweighs
    // lambda_endSOC, so the SPEC's Adam empties the battery on NSW's day. Its raw cost then
    // looks better than the optimum's, and only the adjusted cost shows the unmet target.
    one_thread();
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/2023-06-13/NSW.csv");
    let nsw = Day::from_csv_str(&std::fs::read_to_string(&path).unwrap(), "NSW.csv").unwrap();
    let (metrics, optimum_cost) = adam_against_optimum(&AdamSettings::default(), &nsw);
    assert!(metrics.soc_end < 0.3, "end SOC {}", metrics.soc_end);
    assert!(!metrics.meets_end_target);
    assert!(
        metrics.cost < optimum_cost,
        "{} vs {optimum_cost}",
        metrics.cost
    );
    assert!(metrics.gap_pct > 1.0, "gap {:.2} %", metrics.gap_pct);
}

#[test]
fn every_iterate_stays_in_bounds_and_a_run_repeats_bit_for_bit() {
    // Negative prices and a midday PV surplus pull p_g below 0, the battery past its limits and
    // alpha_g below 1: the projection has to hold all of them, at every epoch.
    one_thread();
    let system = SystemConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut day = tiny_day(random_tariffs(&mut rng, -0.5));
    day.pv_kw = vec![0.0, 1_500.0, 3_500.0, 4_000.0, 2_500.0, 0.0, 0.0, 0.0];
    let settings = AdamSettings::default();
    let first = adam::solve(&settings, &system, &day).unwrap();
    assert!(first.always_in_bounds);
    assert!(first.epochs >= settings.check_every);
    for point in &first.schedule.set_points {
        let SetPoint::GridAndBattery {
            grid_kw,
            battery_kw,
        } = *point
        else {
            panic!("Adam sets both powers, got {point:?}");
        };
        assert!((0.0..=system.grid_max_kw).contains(&grid_kw), "{grid_kw}");
        assert!(battery_kw.abs() <= system.battery_power_kw, "{battery_kw}");
    }
    // The loss falls from its first check to its last.
    let history = &first.loss_history;
    assert!(history.last() < history.first(), "{history:?}");

    let second = adam::solve(&settings, &system, &day).unwrap();
    assert_eq!(first.epochs, second.epochs);
    assert_eq!(first.loss_history, second.loss_history);
    assert_eq!(first.schedule.set_points, second.schedule.set_points);
}

#[test]
fn adam_is_scored_by_the_environment_like_every_solver() {
    // Its plan goes through the safety layer: on a day where the battery is worth using it
    // must beat leaving the battery idle.
    one_thread();
    let system = SystemConfig::default();
    let day = tiny_day(vec![0.05, 0.05, 0.30, 0.30, 0.05, 0.05, 0.35, 0.35]);
    let scenario = Scenario::from_realised(day);
    let settings = AdamSettings {
        alpha_max: 1.0,
        ..AdamSettings::default()
    };
    let mut adam = AdamReference::new(settings);
    let report = adam.begin_day(&scenario, &system).unwrap();
    assert!(report.iterations > 0);
    let adam = run_day(&mut adam, &scenario, &system).unwrap();
    let idle = run_day(&mut GridOnly, &scenario, &system).unwrap();
    assert!(
        adam.total_cost() < idle.total_cost(),
        "{} vs {}",
        adam.total_cost(),
        idle.total_cost()
    );
}
