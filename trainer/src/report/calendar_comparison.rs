//! The algorithm comparison across the calendar: every policy of `policies/calendar/comparison/`
//! (`trainer sweep` with the calendar recipe's flags: five algorithms × three seeds, one policy
//! each for all five regions' train days) on SPEC §1b's test months, every region, uniform noise,
//! one draw a day (the draws of the calendar tables). Each run chose its checkpoint on the
//! validation days; the test months are scored here, for the report, and choose nothing.

use super::calendar::{self, CalendarRegion};
use super::comparison::{Panel, mean, spread};
use crate::evaluation::{EVALUATION_SEED_BASE, clock};
use crate::sweep;
use anyhow::{Context, Result};
use bess_core::evaluation::score_against;
use bess_core::metrics::DayMetrics;
use bess_core::policy::{Algorithm, LearnedPolicy, PolicyManifest};
use bess_core::uncertainty::DEFAULT_ENVELOPE;
use bess_core::{Distribution, Evaluation, NoiseModel, Scenario, Solver, SystemConfig};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Where the calendar sweep's `--out` points, under `policies/`.
pub const DIR: &str = "calendar";

/// One region's test days for one piece.
#[derive(Clone, Debug, Serialize)]
pub struct PieceRegion {
    pub region: String,
    pub days: usize,
    /// Mean of per-day gaps, %.
    pub mean_gap_pct: f64,
    /// The days' total cost over the optimum's, %.
    pub pooled_gap_pct: f64,
    pub worst_month_gap_pct: f64,
    /// Months whose mean gap is below the price rule's on the same days.
    pub months_below_rule: usize,
    pub months: usize,
    pub end_target_share: f64,
    pub mean_soc_violations: f64,
    pub worst_kwh_past_window: f64,
}

/// One piece of the calendar sweep: how it trained and chose, and its test months.
#[derive(Clone, Debug, Serialize)]
pub struct CalendarPiece {
    #[serde(flatten)]
    pub entry: sweep::IndexRow,
    /// The kept checkpoint's mean cost on the validation days, $/day.
    pub validation_cost: f64,
    pub regions: Vec<PieceRegion>,
}

/// A region's test days drawn once, with each day's optimum cost and month.
struct TestDays {
    region: String,
    days: Vec<(String, Scenario, f64)>,
    /// `YYYY-MM` -> the price rule's mean gap there, from the calendar tables.
    rule_by_month: BTreeMap<String, f64>,
}

fn test_days(data: &Path, region: &CalendarRegion, system: &SystemConfig) -> Result<TestDays> {
    let noise = NoiseModel::new(Distribution::Uniform, DEFAULT_ENVELOPE)?;
    let (mut optimum, timer) = (Evaluation::default(), clock());
    let days = calendar::test_days(data, region.name())?
        .into_iter()
        .map(|(date, nominal)| {
            let scenario = Scenario::sample(&nominal, &noise, EVALUATION_SEED_BASE);
            let best = optimum.score(&scenario, system, &timer)?.optimum_cost;
            Ok((bess_core::calendar::month_of(date), scenario, best))
        })
        .collect::<Result<_>>()?;
    Ok(TestDays {
        region: region.name().to_string(),
        days,
        rule_by_month: region.monthly_gaps(Solver::PriceRule),
    })
}

/// Every piece of the calendar sweep on every region's test days; empty without the sweep or
/// without the calendar.
pub fn calendar_pieces(
    data: &Path,
    policies: &Path,
    regions: &[CalendarRegion],
    system: &SystemConfig,
) -> Result<Vec<CalendarPiece>> {
    let dir = policies.join(DIR).join(sweep::COMPARISON_DIR);
    if regions.is_empty() || !dir.join(sweep::INDEX_FILE).exists() {
        return Ok(Vec::new());
    }
    let test: Vec<TestDays> = regions
        .iter()
        .map(|r| test_days(data, r, system))
        .collect::<Result<_>>()?;
    let mut pieces = Vec::new();
    for entry in sweep::read_index(&dir)? {
        let (mut policy, m) = entry.load_policy(&dir)?;
        let scored = test
            .iter()
            .map(|t| score_region(&mut policy, t, system))
            .collect::<Result<_>>()?;
        eprintln!(
            "report: {} seed {} across the calendar done",
            entry.piece.algorithm.label(),
            entry.piece.seed
        );
        pieces.push(piece(entry, &m, scored));
    }
    Ok(pieces)
}

fn piece(entry: sweep::IndexRow, m: &PolicyManifest, regions: Vec<PieceRegion>) -> CalendarPiece {
    CalendarPiece {
        entry,
        validation_cost: m.evaluation.mean_cost,
        regions,
    }
}

fn score_region(
    policy: &mut LearnedPolicy,
    test: &TestDays,
    system: &SystemConfig,
) -> Result<PieceRegion> {
    let timer = clock();
    let mut by_month: BTreeMap<String, Vec<DayMetrics>> = BTreeMap::new();
    let mut optimum_total = 0.0;
    for (month, scenario, best) in &test.days {
        let day = score_against(policy, scenario, system, *best, &timer)?.metrics;
        by_month.entry(month.clone()).or_default().push(day);
        optimum_total += best;
    }
    Ok(summarise(
        &test.region,
        &by_month,
        optimum_total,
        &test.rule_by_month,
    ))
}

/// A region's figures from its days by month, the optimum's total cost over them, and the
/// price rule's mean gap by month.
fn summarise(
    region: &str,
    by_month: &BTreeMap<String, Vec<DayMetrics>>,
    optimum_total: f64,
    rule_by_month: &BTreeMap<String, f64>,
) -> PieceRegion {
    let all: Vec<&DayMetrics> = by_month.values().flatten().collect();
    let month_gaps: Vec<(&String, f64)> = by_month
        .iter()
        .map(|(m, days)| (m, mean(days.iter().map(|d| d.gap_pct))))
        .collect();
    let below = month_gaps
        .iter()
        .filter(|(m, g)| rule_by_month.get(*m).is_some_and(|rule| g < rule))
        .count();
    PieceRegion {
        region: region.to_string(),
        days: all.len(),
        mean_gap_pct: mean(all.iter().map(|d| d.gap_pct)),
        pooled_gap_pct: 100.0 * (all.iter().map(|d| d.cost).sum::<f64>() / optimum_total - 1.0),
        worst_month_gap_pct: spread(month_gaps.iter().map(|(_, g)| *g)).1,
        months_below_rule: below,
        months: month_gaps.len(),
        end_target_share: mean(all.iter().map(|d| f64::from(u8::from(d.meets_end_target)))),
        mean_soc_violations: mean(all.iter().map(|d| f64::from(d.soc_violations))),
        worst_kwh_past_window: spread(all.iter().map(|d| d.window_excursion_kwh)).1,
    }
}

/// The section: the command, a table per algorithm, one per region, the learning curves.
pub fn section(
    md: &mut String,
    pieces: &[CalendarPiece],
    regions: &[CalendarRegion],
    policies: &Path,
    plot_dir: &Path,
) -> Result<()> {
    if pieces.is_empty() {
        return Ok(());
    }
    let dir = policies.join(DIR).join(sweep::COMPARISON_DIR);
    let index = sweep::read_index(&dir)?;
    let _ = writeln!(
        md,
        "## The algorithm comparison across the calendar\n\n\
         The five algorithms as published (SAC without the imitation terms; the others with the settings of the paper's-setting comparison, \"The algorithm comparison: SAC, DDPG, TD3, PPO and A2C\" below), on the shipped calendar policy's days and environment: one policy each for the train days of all five regions (SPEC §1b), the forecast observation, mixed noise, real tariffs, each checkpoint chosen by its pooled cost on the 100 validation days. Then scored here, once, on every test day of every region (uniform noise, the draws of the calendar tables above). Made by\n\n`{}`\n\n(each manifest records the command line of the process that trained it, with its shard and a scratch folder as `--out`). **SAC + imitation** is the shipped calendar policy (`ALL_mixed`, the same budget with the optimum's actions and what each move loses against them as imitation terms), on the same days, for reference: it is not one of the five as published.\n",
        command(&dir, &index)?
    );
    algorithm_table(md, pieces, regions);
    region_table(md, pieces, regions);
    learning_plots(md, &index, &dir, plot_dir)
}

/// The sweep's command as recorded by its first piece, into `policies/calendar`.
fn command(dir: &Path, index: &[sweep::IndexRow]) -> Result<String> {
    let first = &index[0];
    let path = dir
        .join(&first.path)
        .join(format!("{}.json", first.piece.stem()));
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let manifest: PolicyManifest = serde_json::from_str(&text)?;
    Ok(super::comparison::sweep_command(
        &manifest.training.command,
        "policies/calendar",
    ))
}

fn algorithms(pieces: &[CalendarPiece]) -> Vec<Algorithm> {
    Algorithm::ALL
        .into_iter()
        .filter(|a| pieces.iter().any(|p| p.entry.piece.algorithm == *a))
        .collect()
}

/// Every region-seed of one algorithm.
fn region_seeds(pieces: &[CalendarPiece], a: Algorithm) -> Vec<&PieceRegion> {
    pieces
        .iter()
        .filter(|p| p.entry.piece.algorithm == a)
        .flat_map(|p| &p.regions)
        .collect()
}

fn algorithm_table(md: &mut String, pieces: &[CalendarPiece], regions: &[CalendarRegion]) {
    let _ = writeln!(
        md,
        "| algorithm | seeds | validation $/day (best–worst seed) | test gap % (mean of regions and seeds) | pooled % | worst region-month % | region-months below the rule | end ≥ 0.5 | SOC viol. | worst kWh past window | training s (mean) | steps/s (mean) |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for a in algorithms(pieces) {
        let mine: Vec<&CalendarPiece> = pieces
            .iter()
            .filter(|p| p.entry.piece.algorithm == a)
            .collect();
        let rs = region_seeds(pieces, a);
        let (lo, hi) = spread(mine.iter().map(|p| p.validation_cost));
        let below: usize = rs.iter().map(|r| r.months_below_rule).sum();
        let months: usize = rs.iter().map(|r| r.months).sum();
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} ({lo:.1}–{hi:.1}) | {:.2} | {:.2} | {:.2} | {below} of {months} | {:.0} % | {:.2} | {:.0} | {:.0} | {:.0} |",
            a.label(),
            mine.len(),
            mean(mine.iter().map(|p| p.validation_cost)),
            mean(rs.iter().map(|r| r.mean_gap_pct)),
            mean(rs.iter().map(|r| r.pooled_gap_pct)),
            spread(rs.iter().map(|r| r.worst_month_gap_pct)).1,
            100.0 * mean(rs.iter().map(|r| r.end_target_share)),
            mean(rs.iter().map(|r| r.mean_soc_violations)),
            spread(rs.iter().map(|r| r.worst_kwh_past_window)).1,
            mean(mine.iter().map(|p| p.entry.wall_time_s)),
            mean(mine.iter().map(|p| p.entry.steps_per_second)),
        );
    }
    let shipped = |f: &dyn Fn(&CalendarRegion) -> f64| mean(regions.iter().map(f));
    let _ = writeln!(
        md,
        "| SAC + imitation (shipped) | 1 | see \"How the calendar policy was trained\" | {:.2} | {:.2} | {:.2} | see the calendar tables | | | | | |\n",
        shipped(&|r| r.test_gap(Solver::Sac)),
        shipped(&|r| r.test_pooled_gap(Solver::Sac)),
        regions
            .iter()
            .flat_map(|r| r.monthly_gaps(Solver::Sac).into_values())
            .fold(f64::NAN, f64::max),
    );
    let _ = writeln!(
        md,
        "Ranked by validation $/day (what chose the checkpoints): {}. Ranked by the test months' mean gap %: {}.\n",
        ranked(pieces, &|m| mean(m.iter().map(|p| p.validation_cost)), ""),
        ranked(pieces, &test_gap, " %"),
    );
}

/// The mean gap over the test days of every region and seed of one algorithm's pieces.
fn test_gap(pieces: &[&CalendarPiece]) -> f64 {
    mean(
        pieces
            .iter()
            .flat_map(|p| &p.regions)
            .map(|r| r.mean_gap_pct),
    )
}

/// The algorithms lowest first by `key` of each one's pieces (`comparison::ranking`).
fn ranked(pieces: &[CalendarPiece], key: &dyn Fn(&[&CalendarPiece]) -> f64, unit: &str) -> String {
    let scores = algorithms(pieces)
        .into_iter()
        .map(|a| {
            let mine: Vec<&CalendarPiece> = pieces
                .iter()
                .filter(|p| p.entry.piece.algorithm == a)
                .collect();
            (a, key(&mine))
        })
        .collect();
    super::comparison::ranking(scores, unit)
}

/// The comparison's line of the report's summary.
pub fn summary(md: &mut String, pieces: &[CalendarPiece]) {
    if pieces.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "- **The five algorithms across the calendar** (\"The algorithm comparison across the calendar\", as published, without the shipped policy's imitation terms), ranked by the test months' mean gap: {}.",
        ranked(pieces, &test_gap, " %")
    );
}

fn region_table(md: &mut String, pieces: &[CalendarPiece], regions: &[CalendarRegion]) {
    let algorithms = algorithms(pieces);
    let _ = write!(
        md,
        "Test-month gap % by region: mean of the seeds (best–worst seed), beside the price rule, MPC and the shipped SAC + imitation on the same days.\n\n| region | price rule | MPC | SAC + imitation |"
    );
    for a in &algorithms {
        let _ = write!(md, " {} |", a.label());
    }
    let _ = write!(
        md,
        "\n|---|---|---|---|{}\n",
        "---|".repeat(algorithms.len())
    );
    for r in regions {
        let _ = write!(
            md,
            "| {} | {:.2} | {:.2} | {:.2} |",
            r.name(),
            r.test_gap(Solver::PriceRule),
            r.test_gap(Solver::Mpc),
            r.test_gap(Solver::Sac)
        );
        for &a in &algorithms {
            let gaps: Vec<f64> = region_seeds(pieces, a)
                .into_iter()
                .filter(|p| p.region == r.name())
                .map(|p| p.mean_gap_pct)
                .collect();
            let (lo, hi) = spread(gaps.iter().copied());
            let _ = write!(md, " {:.2} ({lo:.2}–{hi:.2}) |", mean(gaps.into_iter()));
        }
        md.push('\n');
    }
    md.push('\n');
}

/// Validation $/day against environment steps and against each run's clock, the seeds' mean
/// over their range, for the five algorithms on one pair of plots.
fn learning_plots(
    md: &mut String,
    index: &[sweep::IndexRow],
    dir: &Path,
    plot_dir: &Path,
) -> Result<()> {
    let (mut by_step, mut by_time) = (Panel::default(), Panel::default());
    for a in Algorithm::ALL {
        let mut curves = Vec::new();
        for entry in index.iter().filter(|r| r.piece.algorithm == a) {
            curves.push(entry.curve(dir)?);
        }
        if curves.is_empty() {
            continue;
        }
        let cost = |p: &crate::agent::CurvePoint| p.eval_cost;
        by_step.add(a.label(), &curves, &|p| p.step as f64, &cost);
        by_time.add(
            a.label(),
            &curves,
            &|p| p.step as f64 / p.steps_per_second,
            &cost,
        );
    }
    let plot = |name: &str, panel: &Panel, x: &str| {
        super::plots::plot_bands(
            &plot_dir.join(format!("calendar_algorithms_{name}.svg")),
            &format!("across the calendar: validation cost ($/day) against {x}"),
            &panel.curves,
            &panel.bands,
            x,
            "$/day",
        )
    };
    plot("steps", &by_step, "environment steps")?;
    plot("time", &by_time, "seconds")?;
    let _ = writeln!(
        md,
        "Learning curves on the 100 validation days, the seeds' mean over the shaded range of their best and worst: [against environment steps](plots/calendar_algorithms_steps.svg), [against wall time](plots/calendar_algorithms_time.svg).\n\n![validation cost against steps](plots/calendar_algorithms_steps.svg)\n"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn day(cost: f64, gap_pct: f64, meets_end_target: bool) -> DayMetrics {
        DayMetrics {
            cost,
            gap_pct,
            meets_end_target,
            ..DayMetrics::default()
        }
    }

    #[test]
    fn a_region_is_summarised_by_day_by_month_and_pooled() {
        // January: two days at 10 % and 30 % (optimum 100 and 10); February: one at 2 %.
        let by_month = BTreeMap::from([
            (
                "2024-01".to_string(),
                vec![day(110.0, 10.0, true), day(13.0, 30.0, false)],
            ),
            ("2024-02".to_string(), vec![day(51.0, 2.0, true)]),
        ]);
        let rule = BTreeMap::from([("2024-01".to_string(), 15.0), ("2024-02".to_string(), 5.0)]);
        let r = summarise("SA", &by_month, 160.0, &rule);
        assert_eq!((r.days, r.months), (3, 2));
        assert!((r.mean_gap_pct - 14.0).abs() < 1e-12);
        // 174 against 160.
        assert!((r.pooled_gap_pct - 8.75).abs() < 1e-12);
        assert!((r.worst_month_gap_pct - 20.0).abs() < 1e-12);
        // January's 20 % is above the rule's 15 %, February's 2 % below its 5 %.
        assert_eq!(r.months_below_rule, 1);
        assert!((r.end_target_share - 2.0 / 3.0).abs() < 1e-12);
    }
}
