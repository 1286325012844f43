//! Scoring every solver on the same realised days (SPEC §5).

use anyhow::Result;
use bess_core::baselines::{DayAhead, GridOnly, PriceRule};
use bess_core::metrics::{DayMetrics, Summary};
use bess_core::optimum::Optimum;
use bess_core::solver::{Controller, DayTrace, run_day};
use bess_core::{Scenario, SystemConfig};
use serde::Serialize;
use std::time::Instant;

/// Held-out evaluation days use seeds from here on; training (SAC) draws seeds below it.
pub const EVALUATION_SEED_BASE: u64 = 1_000_000;

/// The solvers every evaluation runs, optimum first (the others' gaps are taken against it).
pub fn standard_solvers() -> Vec<Box<dyn Controller>> {
    vec![
        Box::new(Optimum::default()),
        Box::new(DayAhead::default()),
        Box::new(PriceRule::default()),
        Box::new(GridOnly),
    ]
}

/// One solver's day: its trace, and the time it took to plan and roll out.
pub fn timed_run(
    solver: &mut dyn Controller,
    scenario: &Scenario,
    system: &SystemConfig,
) -> Result<(DayTrace, f64)> {
    let start = Instant::now();
    let trace = run_day(solver, scenario, system)?;
    Ok((trace, start.elapsed().as_secs_f64()))
}

/// Run every solver on `scenario`; the first must be the optimum.
pub fn score_day(
    solvers: &mut [Box<dyn Controller>],
    scenario: &Scenario,
    system: &SystemConfig,
) -> Result<Vec<(DayTrace, DayMetrics)>> {
    let mut results = Vec::with_capacity(solvers.len());
    let mut optimum_cost = None;
    for solver in solvers.iter_mut() {
        let (trace, seconds) = timed_run(solver.as_mut(), scenario, system)?;
        let reference = *optimum_cost.get_or_insert(trace.total_cost());
        let metrics = DayMetrics::from_trace(&trace, scenario, system, reference, seconds);
        results.push((trace, metrics));
    }
    Ok(results)
}

#[derive(Debug, Clone, Serialize)]
pub struct SolverSummary {
    pub solver: String,
    pub summary: Summary,
    pub mean_soc_violations: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PairReport {
    pub region: String,
    pub distribution: String,
    pub envelope: f64,
    pub seeds: Vec<u64>,
    pub solvers: Vec<SolverSummary>,
}

pub fn summarise(names: &[String], per_solver: &[Vec<DayMetrics>]) -> Vec<SolverSummary> {
    names
        .iter()
        .zip(per_solver)
        .map(|(name, days)| SolverSummary {
            solver: name.clone(),
            summary: Summary::over(days),
            mean_soc_violations: Summary::mean_soc_violations(days),
        })
        .collect()
}

/// The SPEC §5 table for one pair, as plain text.
pub fn format_table(report: &PairReport) -> String {
    let mut out = format!(
        "{} / {} (envelope {}), {} day{}\n",
        report.region,
        report.distribution,
        report.envelope,
        report.seeds.len(),
        if report.seeds.len() == 1 { "" } else { "s" }
    );
    out.push_str(&format!(
        "{:<11} {:>10} {:>10} {:>8} {:>8} {:>9} {:>9} {:>6} {:>7} {:>6} {:>6} {:>6} {:>9} {:>9} {:>14} {:>9}\n",
        "solver", "cost $", "worst $", "gap %", "worst %", "grid kWh", "thru kWh", "viol", "pastkWh", "minSOC", "endSOC", "end≥.5",
        "unserved", "curtailed", "clip/resc/rep", "ms"
    ));
    const WIDTHS: [usize; 16] = [11, 10, 10, 8, 8, 9, 9, 6, 7, 6, 6, 6, 9, 9, 14, 9];
    for s in &report.solvers {
        let cells = figure_cells(s);
        let padded: Vec<String> = cells
            .iter()
            .zip(WIDTHS)
            .enumerate()
            .map(|(k, (c, w))| {
                if k == 0 {
                    format!("{c:<w$}")
                } else {
                    format!("{c:>w$}")
                }
            })
            .collect();
        out.push_str(&padded.join(" "));
        out.push('\n');
    }
    out
}

/// The SPEC §5 figures of one solver as text cells, in the order of every table's columns:
/// solver, cost, worst cost, gap, worst gap, grid, throughput, violations, worst excursion
/// past the window (kWh), worst min SOC, end SOC, share meeting the target, unserved,
/// curtailed, interventions, wall time (ms).
pub fn figure_cells(s: &SolverSummary) -> [String; 16] {
    let (m, w) = (&s.summary.mean, &s.summary.worst);
    [
        s.solver.clone(),
        format!("{:.2}", m.cost),
        format!("{:.2}", w.cost),
        format!("{:.3}", m.gap_pct),
        format!("{:.3}", w.gap_pct),
        format!("{:.0}", m.grid_kwh),
        format!("{:.0}", m.throughput_kwh),
        format!("{:.2}", s.mean_soc_violations),
        format!("{:.0}", w.window_excursion_kwh),
        format!("{:.3}", w.soc_min),
        format!("{:.3}", m.soc_end),
        format!("{:.0}%", 100.0 * s.summary.share_meeting_end_target),
        format!("{:.1}", m.unserved_kwh),
        format!("{:.1}", m.curtailed_kwh),
        format!(
            "{}/{}/{}",
            m.clip_interventions, m.rescale_interventions, m.repair_interventions
        ),
        format!("{:.3}", 1e3 * m.wall_time_s),
    ]
}

/// CSV: one row per pair and solver, mean and worst of every figure.
pub fn csv_rows(reports: &[PairReport]) -> String {
    let fields = [
        "cost",
        "adjusted_cost",
        "gap_pct",
        "grid_kwh",
        "throughput_kwh",
        "soc_violations",
        "window_excursion_kwh",
        "soc_min",
        "soc_end",
        "unserved_kwh",
        "curtailed_kwh",
        "clip_interventions",
        "rescale_interventions",
        "repair_interventions",
        "wall_time_s",
    ];
    let mut out = String::from("region,distribution,envelope,days,solver,share_meeting_end_target");
    for f in fields {
        out.push_str(&format!(",mean_{f},worst_{f}"));
    }
    out.push('\n');
    for r in reports {
        for s in &r.solvers {
            let row = |m: &DayMetrics| -> [f64; 15] {
                [
                    m.cost,
                    m.adjusted_cost,
                    m.gap_pct,
                    m.grid_kwh,
                    m.throughput_kwh,
                    m.soc_violations as f64,
                    m.window_excursion_kwh,
                    m.soc_min,
                    m.soc_end,
                    m.unserved_kwh,
                    m.curtailed_kwh,
                    m.clip_interventions as f64,
                    m.rescale_interventions as f64,
                    m.repair_interventions as f64,
                    m.wall_time_s,
                ]
            };
            let mut mean = row(&s.summary.mean);
            mean[5] = s.mean_soc_violations;
            let worst = row(&s.summary.worst);
            out.push_str(&format!(
                "{},{},{},{},{},{}",
                r.region,
                r.distribution,
                r.envelope,
                r.seeds.len(),
                s.solver,
                s.summary.share_meeting_end_target
            ));
            for (a, b) in mean.iter().zip(worst) {
                out.push_str(&format!(",{a},{b}"));
            }
            out.push('\n');
        }
    }
    out
}
