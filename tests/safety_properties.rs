//! Property tests of the safety layer (SPEC §3): whatever is proposed, the executed set point
//! balances power exactly, respects every bound, never exports, and is the paper's rescale
//! whenever that rescale is feasible.

use bess_core::SystemConfig;
use bess_core::safety::{BALANCE_TOLERANCE_KW, RESCALE_MIN_SUM_KW, SafetyLayer};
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
