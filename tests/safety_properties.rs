//! Property tests of the safety layer (SPEC §3): whatever is proposed, the executed set point
//! balances power exactly, respects every bound, never exports, and is the paper's rescale
//! whenever that rescale is feasible. And the environment's SOC guard (`SocGuard`), which acts
//! before the layer, keeps the soft window and the end target whatever the agent does.

use bess_core::env::{EnvConfig, Environment, SocGuard};
use bess_core::safety::{BALANCE_TOLERANCE_KW, RESCALE_MIN_SUM_KW, SafetyLayer};
use bess_core::{Distribution, NoiseModel, Scenario, SystemConfig};
use bess_tests::{REGIONS, profile};
use proptest::prelude::*;

fn system() -> impl Strategy<Value = SystemConfig> {
    (
        1.0..40_000.0f64,
        0.0..3_000.0f64,
        0.0..8_000.0f64,
        0.7..=1.0f64,
        0.7..=1.0f64,
    )
        .prop_map(|(e, p, g, ec, ed)| SystemConfig {
            capacity_kwh: e,
            battery_power_kw: p,
            grid_max_kw: g,
            eta_charge: ec,
            eta_discharge: ed,
            ..SystemConfig::default()
        })
}

/// SOC in [0, 1] with the two hard limits themselves drawn often.
fn soc() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), Just(1.0), 0.0..=1.0f64]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn executed_set_point_is_physical(
        system in system(),
        soc in soc(),
        dt in prop_oneof![Just(0.5), 0.05..2.0f64],
        demand in 0.0..9_000.0f64,
        pv in 0.0..5_000.0f64,
        grid in -3_000.0..10_000.0f64,
        battery in -4_000.0..4_000.0f64,
    ) {
        let r = SafetyLayer::new(&system).apply(soc, dt, demand, pv, grid, battery);
        // Power balance: p_g + p_b + pv - curtailed = demand - unserved.
        let imbalance = r.grid_kw + r.battery_kw + pv - r.curtailed_kw - (demand - r.unserved_kw);
        prop_assert!(imbalance.abs() <= 1e-9, "imbalance {imbalance} kW: {r:?}");
        prop_assert!(r.grid_kw >= 0.0 && r.grid_kw <= system.grid_max_kw, "grid {r:?}");
        prop_assert!(r.battery_kw.abs() <= system.battery_power_kw, "battery {r:?}");
        prop_assert!(r.curtailed_kw >= 0.0 && r.curtailed_kw <= pv + 1e-9, "curtailed {r:?}");
        prop_assert!(r.unserved_kw >= 0.0 && r.unserved_kw <= demand + 1e-9, "unserved {r:?}");
        prop_assert!(r.curtailed_kw == 0.0 || r.unserved_kw == 0.0);
        // Hard SOC limits, from the unclamped SOC update.
        let after = system.next_soc(soc, r.battery_kw, dt);
        prop_assert!((-1e-12..=1.0 + 1e-12).contains(&after), "soc {soc} -> {after}: {r:?}");
        // Unserved demand only when grid and battery are both at their limits.
        if r.unserved_kw > 1e-9 {
            prop_assert!(r.grid_kw == system.grid_max_kw);
            prop_assert!(r.battery_kw == system.max_discharge_kw(soc, dt));
        }
        // Curtailment only when the grid is off and the battery charges as hard as it can.
        if r.curtailed_kw > 1e-9 {
            prop_assert!(r.grid_kw == 0.0);
            prop_assert!(r.battery_kw == -system.max_charge_kw(soc, dt));
        }
    }

    #[test]
    fn paper_rescale_is_applied_where_feasible(
        system in system(),
        soc in soc(),
        demand in 0.0..9_000.0f64,
        pv in 0.0..5_000.0f64,
        grid in 0.0..10_000.0f64,
        battery in -4_000.0..4_000.0f64,
    ) {
        let dt = 0.5;
        let r = SafetyLayer::new(&system).apply(soc, dt, demand, pv, grid, battery);
        let (g1, b1) = (r.clipped_grid_kw, r.clipped_battery_kw);
        // Step 1 is a plain clip.
        prop_assert_eq!(g1, grid.clamp(0.0, system.grid_max_kw));
        prop_assert_eq!(b1, battery.clamp(-system.max_charge_kw(soc, dt), system.max_discharge_kw(soc, dt)));
        let required = demand - pv;
        let sum = g1 + b1;
        if (required - sum).abs() > BALANCE_TOLERANCE_KW && sum.abs() > RESCALE_MIN_SUM_KW {
            let kappa = required / sum;
            let (g2, b2) = (kappa * g1, kappa * b1);
            let feasible = (0.0..=system.grid_max_kw).contains(&g2)
                && (-system.max_charge_kw(soc, dt)..=system.max_discharge_kw(soc, dt)).contains(&b2);
            if feasible {
                prop_assert_eq!(r.corrections.rescale_kappa, Some(kappa));
                prop_assert_eq!((r.grid_kw, r.battery_kw), (g2, b2));
            } else {
                prop_assert!(r.corrections.rescale_kappa.is_none());
                prop_assert!(r.corrections.repaired);
            }
        }
    }
}

fn guarded_config() -> EnvConfig {
    EnvConfig {
        action_headroom: 1.2,
        soc_guard: SocGuard::WindowAndTarget,
        ..EnvConfig::default()
    }
}

/// Step `env` through its day from `actions`; returns the SOC after every interval and
/// whether the safety layer corrected anything.
fn run(env: &mut Environment, actions: &[f64]) -> (Vec<f64>, bool) {
    let (mut socs, mut corrected) = (Vec::new(), false);
    for &a in actions {
        let step = env.step(&[a]).unwrap();
        socs.push(step.info.outcome.soc_after);
        corrected |= step.info.outcome.safety.corrections.any();
        if step.terminated {
            break;
        }
    }
    (socs, corrected)
}

/// One shipped region's day under `dist`, with the SOC guard on.
fn guarded_day(
    region: &str,
    dist: Distribution,
    day_seed: u64,
    actions: &[f64],
) -> (Vec<f64>, bool) {
    let noise = NoiseModel::new(dist, 0.1).unwrap();
    let mut env = Environment::new(guarded_config(), profile(region), noise).unwrap();
    env.reset(Some(day_seed));
    run(&mut env, actions)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    /// The guard's promise: whatever the agent does (random actions, biased to the extremes
    /// where the guard has work to do), no interval leaves the soft window and the day ends at
    /// the target, on the real days, with noise, as long as the safety layer did not have to
    /// cut the battery's power (`guard_fails_only_where_the_grid_limit_cuts_the_charge`).
    #[test]
    fn soc_guard_keeps_the_window_and_the_end_target(
        region in proptest::sample::select(REGIONS.to_vec()),
        dist in proptest::sample::select(Distribution::PAPER_FIVE.to_vec()),
        day_seed in 0..1_000u64,
        actions in proptest::collection::vec(prop_oneof![Just(-1.0), Just(1.0), -1.0..=1.0f64], 48),
    ) {
        let system = SystemConfig::default();
        let (socs, corrected) = guarded_day(region, dist, day_seed, &actions);
        prop_assert_eq!(socs.len(), 48);
        // Bounded noise never takes the grid to its limit on the shipped days.
        if matches!(dist, Distribution::Uniform | Distribution::Beta) {
            prop_assert!(!corrected);
        }
        if !corrected {
            for (t, &soc) in socs.iter().enumerate() {
                prop_assert!(!system.outside_soft_window(soc), "{region} t = {t}: soc {soc}");
            }
            prop_assert!(system.meets_end_target(socs[47]), "{region}: ends at {}", socs[47]);
        }
    }
}

#[test]
fn without_the_guard_the_same_actions_leave_the_window() {
    // Discharging flat out all day: the guard stops at 0.2 and then at the target's reach.
    let system = SystemConfig::default();
    let (guarded, corrected) = guarded_day("NSW", Distribution::Uniform, 7, &[1.0; 48]);
    assert!(
        !corrected,
        "the guard acts before the safety layer, which has nothing to do"
    );
    assert!(guarded.iter().all(|&s| !system.outside_soft_window(s)));
    assert!((guarded[47] - 0.5).abs() < 1e-9, "ends at {}", guarded[47]);
    let mut env = Environment::new(
        EnvConfig::default(),
        profile("NSW"),
        NoiseModel::new(Distribution::Uniform, 0.1).unwrap(),
    )
    .unwrap();
    env.reset(Some(7));
    let (unguarded, _) = run(&mut env, &[1.0; 48]);
    assert!(unguarded.iter().any(|&s| system.outside_soft_window(s)));
    assert!(!system.meets_end_target(unguarded[47]));
}

#[test]
fn guard_counts_the_grid_limit_of_the_forecast() {
    // A grid of 3,500 kW leaves the battery 500 kW to charge with at the forecast's 3,000 kW
    // peak: the floor rises to match, and a day of full discharge still ends at the target.
    let system = SystemConfig {
        grid_max_kw: 3_500.0,
        ..SystemConfig::default()
    };
    let config = EnvConfig {
        system: system.clone(),
        ..guarded_config()
    };
    let day = profile("NSW");
    let mut env = Environment::with_scenario(config, Scenario::from_realised(day)).unwrap();
    env.reset(None);
    let mut socs = Vec::new();
    for _ in 0..48 {
        let step = env.step(&[1.0]).unwrap();
        let (info, safety) = (&step.info, &step.info.outcome.safety);
        // The forced charge fills the grid to its limit, and the layer has nothing to correct
        // (what it clips there is round-off, which it does not count).
        assert!(!safety.corrections.any(), "{info:?}");
        assert!(
            (safety.grid_kw - info.mapped_grid_kw).abs() < 1e-9,
            "{info:?}"
        );
        assert_eq!(safety.battery_kw, info.mapped_battery_kw, "{info:?}");
        socs.push(step.info.outcome.soc_after);
    }
    assert!(socs.iter().all(|&s| !system.outside_soft_window(s)));
    assert!(system.meets_end_target(socs[47]), "ends at {}", socs[47]);
}

#[test]
fn guard_fails_only_where_the_grid_limit_cuts_the_charge() {
    // The realised evening is 50 % above the forecast: charging flat out at the end would need
    // more than the grid's 5,000 kW, the safety layer cuts the charge (and says so), and the
    // day ends short of the target. The guard knows only the forecast, like the agent.
    let system = SystemConfig::default();
    let forecast = profile("NSW");
    let mut realised = forecast.clone();
    for t in 36..48 {
        realised.demand_kw[t] = 4_600.0 + realised.pv_kw[t];
    }
    let scenario = Scenario {
        realised,
        ..Scenario::from_realised(forecast)
    };
    let mut env = Environment::with_scenario(guarded_config(), scenario).unwrap();
    env.reset(None);
    let (socs, corrected) = run(&mut env, &[1.0; 48]);
    assert!(corrected);
    assert!(socs.iter().all(|&s| !system.outside_soft_window(s)));
    assert!(!system.meets_end_target(socs[47]), "ends at {}", socs[47]);
}
