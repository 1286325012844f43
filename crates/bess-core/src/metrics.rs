//! The figures of SPEC §5, for one day and aggregated over many (mean and worst).

use crate::config::SystemConfig;
use crate::scenario::Scenario;
use crate::solver::DayTrace;
use serde::{Deserialize, Serialize};

/// One solver on one day.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DayMetrics {
    /// True money, $.
    pub cost: f64,
    /// Cost with an end-SOC shortfall bought back at the day's mean realised tariff, $.
    pub adjusted_cost: f64,
    /// `(adjusted - optimum) / |optimum|`, %.
    pub gap_pct: f64,
    pub grid_kwh: f64,
    pub throughput_kwh: f64,
    /// Intervals ending outside the soft SOC window.
    pub soc_violations: u32,
    /// The day's farthest SOC excursion past the soft window, as energy, kWh: how big the
    /// violations were (a count alone cannot tell 0.801 from 0.9).
    pub window_excursion_kwh: f64,
    pub soc_min: f64,
    pub soc_end: f64,
    pub meets_end_target: bool,
    pub unserved_kwh: f64,
    pub curtailed_kwh: f64,
    pub clip_interventions: u32,
    pub rescale_interventions: u32,
    pub repair_interventions: u32,
    /// Wall time to produce the schedule (plan and roll out), s; measured by the caller.
    pub wall_time_s: f64,
}

impl DayMetrics {
    /// `optimum_cost` is the optimum's cost on the same realised day (its adjusted cost equals
    /// its cost: it always meets the target).
    pub fn from_trace(
        trace: &DayTrace,
        scenario: &Scenario,
        system: &SystemConfig,
        optimum_cost: f64,
        wall_time_s: f64,
    ) -> Self {
        let dt = scenario.dt_h();
        let mut m = DayMetrics {
            soc_min: trace.soc_initial,
            wall_time_s,
            ..Default::default()
        };
        for i in &trace.intervals {
            m.cost += i.cost;
            m.grid_kwh += dt * i.safety.grid_kw;
            m.throughput_kwh += dt * i.safety.battery_kw.abs();
            m.unserved_kwh += dt * i.safety.unserved_kw;
            m.curtailed_kwh += dt * i.safety.curtailed_kw;
            m.soc_violations += u32::from(system.outside_soft_window(i.soc_after));
            m.window_excursion_kwh = m
                .window_excursion_kwh
                .max(system.window_excursion(i.soc_after) * system.capacity_kwh);
            m.soc_min = m.soc_min.min(i.soc_after);
            let c = i.safety.corrections;
            m.clip_interventions += u32::from(c.clipped);
            m.rescale_interventions += u32::from(c.rescale_kappa.is_some());
            m.repair_interventions += u32::from(c.repaired);
        }
        m.soc_end = trace.soc_end();
        m.meets_end_target = system.meets_end_target(m.soc_end);
        let shortfall = if m.meets_end_target {
            0.0
        } else {
            system.end_shortfall_kwh(m.soc_end)
        };
        let realised = &scenario.realised.tariff;
        let mean_tariff = realised.iter().sum::<f64>() / realised.len() as f64;
        m.adjusted_cost = m.cost + shortfall * mean_tariff;
        m.gap_pct = gap_pct(m.adjusted_cost, optimum_cost);
        m
    }
}

/// Gap to the optimum, %. A zero-cost optimum (possible at negative prices) has no relative
/// gap; the absolute difference in $ is reported instead, so nothing divides by zero.
pub fn gap_pct(adjusted_cost: f64, optimum_cost: f64) -> f64 {
    let diff = adjusted_cost - optimum_cost;
    if optimum_cost.abs() < 1e-9 {
        diff
    } else {
        100.0 * diff / optimum_cost.abs()
    }
}

/// Mean and worst of each figure over days. "Worst" is the max for costs, gaps, energies
/// lost and counts, the min for SOC figures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub days: usize,
    pub mean: DayMetrics,
    pub worst: DayMetrics,
    /// Share of days ending at or above the end target, in [0, 1].
    pub share_meeting_end_target: f64,
}

impl Summary {
    pub fn over(days: &[DayMetrics]) -> Self {
        let n = days.len();
        if n == 0 {
            return Summary::default();
        }
        let mean_f = |f: fn(&DayMetrics) -> f64| days.iter().map(f).sum::<f64>() / n as f64;
        let max_f =
            |f: fn(&DayMetrics) -> f64| days.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        let min_f = |f: fn(&DayMetrics) -> f64| days.iter().map(f).fold(f64::INFINITY, f64::min);
        let max_u = |f: fn(&DayMetrics) -> u32| days.iter().map(f).max().unwrap_or(0);
        let share = days.iter().filter(|d| d.meets_end_target).count() as f64 / n as f64;
        let mean = DayMetrics {
            cost: mean_f(|d| d.cost),
            adjusted_cost: mean_f(|d| d.adjusted_cost),
            gap_pct: mean_f(|d| d.gap_pct),
            grid_kwh: mean_f(|d| d.grid_kwh),
            throughput_kwh: mean_f(|d| d.throughput_kwh),
            // Means of counts are rounded into the integer field; `mean_soc_violations` keeps the exact value.
            soc_violations: mean_f(|d| d.soc_violations as f64).round() as u32,
            window_excursion_kwh: mean_f(|d| d.window_excursion_kwh),
            soc_min: mean_f(|d| d.soc_min),
            soc_end: mean_f(|d| d.soc_end),
            meets_end_target: share == 1.0,
            unserved_kwh: mean_f(|d| d.unserved_kwh),
            curtailed_kwh: mean_f(|d| d.curtailed_kwh),
            clip_interventions: mean_f(|d| d.clip_interventions as f64).round() as u32,
            rescale_interventions: mean_f(|d| d.rescale_interventions as f64).round() as u32,
            repair_interventions: mean_f(|d| d.repair_interventions as f64).round() as u32,
            wall_time_s: mean_f(|d| d.wall_time_s),
        };
        let worst = DayMetrics {
            cost: max_f(|d| d.cost),
            adjusted_cost: max_f(|d| d.adjusted_cost),
            gap_pct: max_f(|d| d.gap_pct),
            grid_kwh: max_f(|d| d.grid_kwh),
            throughput_kwh: max_f(|d| d.throughput_kwh),
            soc_violations: max_u(|d| d.soc_violations),
            window_excursion_kwh: max_f(|d| d.window_excursion_kwh),
            soc_min: min_f(|d| d.soc_min),
            soc_end: min_f(|d| d.soc_end),
            meets_end_target: share == 1.0,
            unserved_kwh: max_f(|d| d.unserved_kwh),
            curtailed_kwh: max_f(|d| d.curtailed_kwh),
            clip_interventions: max_u(|d| d.clip_interventions),
            rescale_interventions: max_u(|d| d.rescale_interventions),
            repair_interventions: max_u(|d| d.repair_interventions),
            wall_time_s: max_f(|d| d.wall_time_s),
        };
        Summary {
            days: n,
            mean,
            worst,
            share_meeting_end_target: share,
        }
    }

    /// Exact mean number of soft-SOC violations a day (the `mean` row rounds it).
    pub fn mean_soc_violations(days: &[DayMetrics]) -> f64 {
        days.iter().map(|d| d.soc_violations as f64).sum::<f64>() / days.len().max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gap_is_relative_to_the_optimum_magnitude() {
        assert!((gap_pct(110.0, 100.0) - 10.0).abs() < 1e-12);
        assert!((gap_pct(-90.0, -100.0) - 10.0).abs() < 1e-12);
        assert_eq!(gap_pct(5.0, 0.0), 5.0);
    }

    #[test]
    fn summary_worst_takes_the_right_side() {
        let a = DayMetrics {
            cost: 1.0,
            soc_min: 0.3,
            soc_violations: 2,
            meets_end_target: true,
            ..Default::default()
        };
        let b = DayMetrics {
            cost: 3.0,
            soc_min: 0.2,
            soc_violations: 0,
            meets_end_target: false,
            ..Default::default()
        };
        let s = Summary::over(&[a, b]);
        assert_eq!(s.mean.cost, 2.0);
        assert_eq!(s.worst.cost, 3.0);
        assert_eq!(s.worst.soc_min, 0.2);
        assert_eq!(s.worst.soc_violations, 2);
        assert_eq!(s.share_meeting_end_target, 0.5);
    }

    #[test]
    fn violations_are_counted_and_sized_in_kwh() {
        let day = crate::scenario::Day::new(
            0.5,
            vec![2000.0; 4],
            vec![0.0; 4],
            vec![0.1; 4],
            vec![0.02; 4],
            "four",
        )
        .unwrap();
        let scenario = Scenario::from_realised(day);
        let system = SystemConfig::default();
        let intervals = [0.79, 0.801, 0.19, 0.5]
            .iter()
            .map(|&soc_after| crate::physics::IntervalOutcome {
                soc_after,
                ..Default::default()
            })
            .collect();
        let trace = DayTrace {
            solver: crate::solver::Solver::User,
            soc_initial: 0.8,
            intervals,
            plan: Default::default(),
        };
        let m = DayMetrics::from_trace(&trace, &scenario, &system, 1.0, 0.0);
        assert_eq!(m.soc_violations, 2);
        // The deeper of 0.001 above 0.8 and 0.01 below 0.2, of 20,000 kWh.
        assert!(
            (m.window_excursion_kwh - 200.0).abs() < 1e-6,
            "{}",
            m.window_excursion_kwh
        );
        assert_eq!(m.soc_min, 0.19);
    }
}
