//! The report's calendar sections: SPEC §1b's test months (January to April 2024), every
//! region, every solver, and SAC in both its kinds — the policy trained across the calendar
//! (what acts on any day but the paper's) and the paper's 13 June 2023 policy (what acted
//! everywhere before) — on the same days, so the gain is visible. Beside them the other four
//! noise distributions and the generated tariff families, and the battery's worth by month.
//! None of these days chose anything: checkpoints and recipes are chosen on validation days.

use super::plots;
use crate::evaluation::{self, EVALUATION_SEED_BASE, PairReport, PairSolvers, score_dates};
use crate::{profiles, training};
use anyhow::Result;
use bess_core::calendar::Split;
use bess_core::policy::PolicySetting;
use bess_core::tariffs::TariffFamily;
use bess_core::uncertainty::DEFAULT_ENVELOPE;
use bess_core::{Day, Distribution, Evaluation, NoiseModel, Solver, SystemConfig};
use jiff::civil::Date;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// One region over the calendar.
#[derive(Clone, Debug, Serialize)]
pub struct CalendarRegion {
    region: String,
    /// Uniform noise, per test month: the standard solvers and the calendar policy.
    test_months: BTreeMap<String, PairReport>,
    /// The same, all test days at once.
    test_days: PairReport,
    /// The paper's 13 June 2023 policy (`PolicySetting::PaperDay`) on the same days, per month;
    /// empty without one.
    paper_policy_months: BTreeMap<String, PairReport>,
    /// All test days under each of the other noise distributions.
    other_noise: Vec<PairReport>,
    /// All test days, uniform noise, with each generated tariff family laid over them.
    tariff_families: BTreeMap<String, PairReport>,
    /// All test days, uniform noise, with the policy of each `calendar-seeds/<folder>` (the
    /// shipped command at another `--seed`), by folder.
    seeds: BTreeMap<String, PairReport>,
    /// `YYYY-MM` -> (days, mean $/day the battery saves with perfect foresight).
    battery_worth: BTreeMap<String, (usize, f64)>,
}

impl CalendarRegion {
    pub fn name(&self) -> &str {
        &self.region
    }

    /// `solver`'s mean gap over all test days (uniform noise), NaN when it did not run.
    pub fn test_gap(&self, solver: Solver) -> f64 {
        gap(&self.test_days, solver)
    }

    /// `solver`'s pooled gap over all test days (uniform noise).
    pub fn test_pooled_gap(&self, solver: Solver) -> f64 {
        pooled_gap(&self.test_days, solver)
    }

    /// `YYYY-MM` -> `solver`'s mean gap in that test month (uniform noise).
    pub fn monthly_gaps(&self, solver: Solver) -> BTreeMap<String, f64> {
        self.test_months
            .iter()
            .map(|(month, report)| (month.clone(), gap(report, solver)))
            .collect()
    }
}

/// The region's test days that the data folder holds (a day the import left out is skipped;
/// a month that cannot be read is an error).
pub(super) fn test_days(data: &Path, region: &str) -> Result<Vec<(Date, Day)>> {
    let days = profiles::Days::new(data);
    let mut out = Vec::new();
    for date in Split::Test.days() {
        if let Some(day) = days.day_unless_left_out(region, &date.to_string())? {
            out.push((date, day));
        }
    }
    Ok(out)
}

/// Score `forecasts` with the standard solvers and the policy `setting` asks for (`standard`
/// false: the optimum and that policy alone), one draw a day from the held-out seeds.
fn score(
    policies: &Path,
    (region, distribution): (&str, Distribution),
    (setting, standard): (PolicySetting, bool),
    forecasts: &[(Date, Day)],
    system: &SystemConfig,
) -> Result<(PairReport, BTreeMap<String, PairReport>)> {
    let mut scored = PairSolvers::without_gate(Evaluation::default());
    if standard {
        scored =
            evaluation::pair_evaluation(policies, (region, distribution), setting, system, false)?;
    } else if let Some((policy, _)) =
        training::load_policy(policies, region, distribution, setting)?
    {
        scored.evaluation.push(Box::new(policy));
    }
    let noise = NoiseModel::new(distribution, DEFAULT_ENVELOPE)?;
    score_dates(
        &mut scored,
        (region, distribution),
        forecasts,
        &noise,
        (EVALUATION_SEED_BASE, 1),
        system,
        &mut |_, _, _| Ok(()),
    )
}

/// Every region over the calendar; empty when `data` has no calendar.
pub fn calendar_regions(
    data: &Path,
    policies: &Path,
    system: &SystemConfig,
) -> Result<Vec<CalendarRegion>> {
    if !profiles::calendar_dir(data).is_dir() {
        return Ok(Vec::new());
    }
    let mut regions = Vec::new();
    for (region, _) in crate::aemo::REGIONS {
        regions.push(calendar_region(data, policies, region, system)?);
        eprintln!("report: {region} over the calendar done");
    }
    Ok(regions)
}

fn calendar_region(
    data: &Path,
    policies: &Path,
    region: &str,
    system: &SystemConfig,
) -> Result<CalendarRegion> {
    let forecasts = test_days(data, region)?;
    let uniform = (region, Distribution::Uniform);
    let any_day = (PolicySetting::AnyDay, true);
    let (test_days, test_months) = score(policies, uniform, any_day, &forecasts, system)?;
    let paper = (PolicySetting::PaperDay, false);
    let (_, mut paper_policy_months) = score(policies, uniform, paper, &forecasts, system)?;
    if paper_policy_months
        .values()
        .all(|r| r.get(Solver::Sac).is_none())
    {
        paper_policy_months.clear();
    }
    let mut other_noise = Vec::new();
    for dist in Distribution::PAPER_FIVE {
        if dist != Distribution::Uniform {
            let pair = (region, dist);
            other_noise.push(score(policies, pair, any_day, &forecasts, system)?.0);
        }
    }
    let mut tariff_families = BTreeMap::new();
    for family in TariffFamily::ALL
        .into_iter()
        .filter(|f| *f != TariffFamily::Real)
    {
        let mut laid = forecasts.clone();
        evaluation::lay_tariffs(&mut laid, family.name(), EVALUATION_SEED_BASE)?;
        let (report, _) = score(policies, uniform, any_day, &laid, system)?;
        tariff_families.insert(family.name().to_string(), report);
    }
    let mut seeds = BTreeMap::new();
    for folder in seed_folders(policies) {
        let only_sac = (PolicySetting::AnyDay, false);
        let (report, _) = score(&folder, uniform, only_sac, &forecasts, system)?;
        if report.get(Solver::Sac).is_some() {
            let name = folder.file_name().unwrap_or_default().to_string_lossy();
            seeds.insert(name.into_owned(), report);
        }
    }
    let battery_worth = crate::battery_value::monthly_means(
        &crate::battery_value::compute(data, &[region], "trainer report")?,
        region,
    );
    Ok(CalendarRegion {
        region: region.to_string(),
        test_months,
        test_days,
        paper_policy_months,
        other_noise,
        tariff_families,
        seeds,
        battery_worth,
    })
}

/// `policies/calendar-seeds/*/`, sorted.
fn seed_folders(policies: &Path) -> Vec<std::path::PathBuf> {
    let Ok(entries) = std::fs::read_dir(policies.join(SEEDS_DIR)) else {
        return Vec::new();
    };
    let mut folders: Vec<_> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    folders.sort();
    folders
}

/// Where the calendar policy's command at other seeds writes (`--out`): apart from
/// `policies/seeds/`, whose per-pair lookup on the paper's day would find it.
pub const SEEDS_DIR: &str = "calendar-seeds";

/// A solver's mean gap in `report`, NaN when it did not run.
fn gap(report: &PairReport, solver: Solver) -> f64 {
    report
        .get(solver)
        .map_or(f64::NAN, |s| s.summary.mean.gap_pct)
}

/// The days' total cost over the optimum's, % (the pooled gap: cheap days weigh little).
fn pooled_gap(report: &PairReport, solver: Solver) -> f64 {
    let cost = |s: Solver| report.get(s).map_or(f64::NAN, |s| s.summary.mean.cost);
    100.0 * (cost(solver) / cost(Solver::Optimum) - 1.0)
}

/// The calendar sections of the report.
pub fn calendar_section(
    md: &mut String,
    regions: &[CalendarRegion],
    policies: &Path,
    plot_dir: &Path,
) -> Result<()> {
    if regions.is_empty() {
        return Ok(());
    }
    training_table(md, policies)?;
    test_month_table(md, regions);
    region_summary_table(md, regions);
    goals_table(md, regions);
    dollar_gap_table(md, regions);
    other_noise_table(md, regions);
    tariff_family_table(md, regions);
    tariff_family_dollar_table(md, regions);
    seeds_table(md, regions);
    battery_worth_table(md, regions, plot_dir)
}

/// How each policy that acts on calendar days was trained, from its manifest (each once).
fn training_table(md: &mut String, policies: &Path) -> Result<()> {
    let _ = writeln!(
        md,
        "## How the calendar policy was trained\n\nThe policies that act on any day but the paper's (`policy::policy_names_for` with `PolicySetting::AnyDay`), from their manifests. Each was chosen by its checkpoint's cost on SPEC §1b's validation days (`training_days` and `validation` below); `policies/EXPERIMENTS.md` has the runs that chose the recipe. An ensemble (`trainer ensemble`) has a row for each member: it acts with the mean of their actions, or, if its manifest's `ensemble_action` is `median-where-split`, with their median where they split between charging and discharging (`policy::EnsembleAction`); its own row is the ensemble acting so on its first member's validation days (`ensemble_evaluation`, scored by `trainer ensemble`). Late-spike members (the manifest's `ensemble_late_spike`, `policy::LateSpikeMembers`) act instead of the others, and only, on a day whose forecast holds a price at least `above_median` $/kWh above its median in its last `last_hours` hours. Each command is the one its manifest records, as it ran: its `--out` is the folder the run wrote into, from which the files were moved into `policies/` (README, \"What you can do\"); the wall times are of runs side by side, some beside CI runs.\n\n| policy | regions | steps | kept step | wall s | steps/s | validation $/day | validation mean gap % | command |\n|---|---|---|---|---|---|---|---|---|"
    );
    let mut seen: BTreeMap<String, Vec<&str>> = BTreeMap::new();
    let mut rows = Vec::new();
    for (region, _) in crate::aemo::REGIONS {
        let dist = Distribution::Uniform;
        let Some((_, m)) = training::load_policy(policies, region, dist, PolicySetting::AnyDay)?
        else {
            continue;
        };
        if m.env.obs_mode != bess_core::ObsMode::Forecast {
            continue;
        }
        let name = format!("{}_{}", m.region, m.distribution);
        if !seen.contains_key(&name) {
            rows.push((name.clone(), m));
        }
        seen.entry(name).or_default().push(region);
    }
    for (name, m) in rows {
        let members = std::iter::once((&m.training, &m.evaluation))
            .chain(m.ensemble.iter().map(|e| (&e.training, &e.evaluation)));
        for (k, (t, e)) in members.enumerate() {
            let late = m.ensemble_late_spike.is_some_and(|l| k >= l.first_actor);
            let label = if m.ensemble.is_empty() {
                name.clone()
            } else {
                let role = if late { ", late-spike member" } else { "" };
                format!("{name}, member {} (seed {}{role})", k + 1, t.seed)
            };
            training_row(md, &label, &seen[&name], t, e);
        }
        if let Some(e) = &m.ensemble_evaluation {
            let _ = writeln!(
                md,
                "| {name}, the ensemble ({}) | {} | | | | | {:.0} | {:.2} | `trainer ensemble` |",
                m.ensemble_action.name(),
                seen[&name].join(", "),
                e.mean_cost,
                e.mean_gap_pct
            );
        }
    }
    md.push('\n');
    Ok(())
}

fn training_row(
    md: &mut String,
    label: &str,
    regions: &[&str],
    t: &bess_core::policy::TrainingRecord,
    e: &bess_core::policy::ValidationRecord,
) {
    let _ = writeln!(
        md,
        "| {label} | {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.2} | `{}` |",
        regions.join(", "),
        t.training_steps,
        e.step,
        t.wall_time_s,
        t.steps_per_second,
        e.mean_cost,
        e.mean_gap_pct,
        t.command
    );
}

fn test_month_table(md: &mut String, regions: &[CalendarRegion]) {
    let _ = writeln!(
        md,
        "## The calendar: the test months (January–April 2024)\n\nEvery day of SPEC §1b's test months, each region, uniform noise (one draw a day, seed {EVALUATION_SEED_BASE}), every solver: the optimum's cost and each solver's mean gap to it, per month. **SAC** is the policy that acts on any day but the paper's (`PolicySetting::AnyDay`: trained across the calendar, see \"How the calendar policy was trained\"); **SAC, 13 June** is the paper's policy of the pair, trained on 13 June 2023 alone, on the same days. These days were never used to choose anything.\n\n| region | month | days | optimum $/day | SAC gap % | SAC, 13 June gap % | MPC gap % | day-ahead gap % | price rule gap % | grid-only gap % | SAC end ≥ 0.5 | SAC SOC viol. |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in regions {
        for (month, report) in &r.test_months {
            let paper = r.paper_policy_months.get(month);
            let sac = report.get(Solver::Sac);
            let _ = writeln!(
                md,
                "| {} | {month} | {} | {:.0} | {:.2} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} |",
                r.region,
                report.dates.len(),
                report
                    .get(Solver::Optimum)
                    .map_or(f64::NAN, |s| s.summary.mean.cost),
                gap(report, Solver::Sac),
                paper.map_or("–".into(), |p| format!("{:.2}", gap(p, Solver::Sac))),
                gap(report, Solver::Mpc),
                gap(report, Solver::DayAhead),
                gap(report, Solver::PriceRule),
                gap(report, Solver::GridOnly),
                sac.map_or("–".into(), |s| format!(
                    "{:.0} %",
                    100.0 * s.summary.share_meeting_end_target
                )),
                sac.map_or("–".into(), |s| format!("{:.2}", s.mean_soc_violations)),
            );
        }
    }
    md.push('\n');
}

fn region_summary_table(md: &mut String, regions: &[CalendarRegion]) {
    let _ = writeln!(
        md,
        "### Per region, all test days (uniform noise)\n\nThe mean of per-day gaps (cheap days weigh as much as dear ones), the worst month's mean, and the pooled gap (the days' total cost over the optimum's).\n\n| region | days | SAC gap % | SAC worst month % | SAC pooled % | SAC months below the price rule | price rule gap % | price rule pooled % | MPC gap % | day-ahead gap % |\n|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in regions {
        let t = &r.test_days;
        let (worst, below) = (worst_month(r), months_below_rule(r));
        let _ = writeln!(
            md,
            "| {} | {} | {:.2} | {worst:.2} | {:.2} | {below} of {} | {:.2} | {:.2} | {:.2} | {:.2} |",
            r.region,
            t.dates.len(),
            gap(t, Solver::Sac),
            pooled_gap(t, Solver::Sac),
            r.test_months.len(),
            gap(t, Solver::PriceRule),
            pooled_gap(t, Solver::PriceRule),
            gap(t, Solver::Mpc),
            gap(t, Solver::DayAhead),
        );
    }
    md.push('\n');
}

/// SAC's worst test month's mean gap (uniform noise).
fn worst_month(r: &CalendarRegion) -> f64 {
    r.test_months
        .values()
        .map(|m| gap(m, Solver::Sac))
        .fold(f64::NEG_INFINITY, f64::max)
}

/// How many test months SAC's mean gap is below the price rule's.
fn months_below_rule(r: &CalendarRegion) -> usize {
    r.test_months
        .values()
        .filter(|m| gap(m, Solver::Sac) < gap(m, Solver::PriceRule))
        .count()
}

/// The calendar's lines of the report's summary: the calendar policy on every test day beside
/// MPC, the price rule and the paper's 13 June policy, then issue 14's goals on those days.
pub fn summary(md: &mut String, regions: &[CalendarRegion]) {
    if regions.is_empty() {
        return;
    }
    let days: usize = regions.iter().map(|r| r.test_days.dates.len()).sum();
    let by_region = |gap: &dyn Fn(&CalendarRegion) -> f64| {
        let cells: Vec<String> = regions
            .iter()
            .map(|r| format!("{} {:.2}", r.region, gap(r)))
            .collect();
        cells.join(", ")
    };
    let _ = writeln!(
        md,
        "- **Any real day** (\"The calendar: the test months\"): the calendar policy, trained on SPEC §1b's train days and chosen on its validation days, on every day of the test months January–April 2024 ({days} region-days, uniform noise, never used to choose anything). Mean gap to the optimum, %: SAC {}; MPC {}; the price rule {}; the paper's 13 June 2023 policies on the same days {}.",
        by_region(&|r| r.test_gap(Solver::Sac)),
        by_region(&|r| r.test_gap(Solver::Mpc)),
        by_region(&|r| r.test_gap(Solver::PriceRule)),
        by_region(&paper_policy_gap),
    );
    let dollars: Vec<DollarFigures> = regions
        .iter()
        .map(|r| DollarFigures::of(&r.test_days))
        .collect();
    let span = |figure: &dyn Fn(&DollarFigures) -> f64| {
        let (lo, hi) = dollars
            .iter()
            .map(figure)
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                (lo.min(x), hi.max(x))
            });
        format!("{lo:.1}–{hi:.1}")
    };
    let _ = writeln!(
        md,
        "- **In dollars** (\"The test months in dollars\", the regions' means): SAC is {} $/day above the optimum, MPC {}, the price rule {}; SAC earns {} % of what the battery is worth with perfect foresight (grid-only cost less the optimum's), MPC {}.",
        span(&|d| d.above[0]),
        span(&|d| d.above[1]),
        span(&|d| d.above[2]),
        span(&|d| d.earned[0]),
        span(&|d| d.earned[1]),
    );
    let goals: Vec<Goal> = regions.iter().flat_map(goals).collect();
    let met = goals.iter().filter(|g| g.met).count();
    let _ = writeln!(
        md,
        "- **Issue 14's goals** on those days (\"Against issue 14's goals\": eight a region, two of them stretch goals): {met} of {} met. {}",
        goals.len(),
        goals_verdict(regions)
    );
}

/// The paper's 13 June policy's mean gap over every test day of `r` (its months weighed by
/// their days); NaN without one.
fn paper_policy_gap(r: &CalendarRegion) -> f64 {
    let (sum, days) = r
        .paper_policy_months
        .values()
        .fold((0.0, 0), |(sum, days), m| {
            (
                sum + gap(m, Solver::Sac) * m.dates.len() as f64,
                days + m.dates.len(),
            )
        });
    if days == 0 {
        f64::NAN
    } else {
        sum / days as f64
    }
}

/// One of issue 14's goals in one region: the figure it is about, and whether it is met.
struct Goal {
    name: &'static str,
    value: String,
    met: bool,
}

/// Issue 14's goals for the calendar policy in `r`, in the goals table's column order: met or
/// missed as measured in this run, never written by hand.
fn goals(r: &CalendarRegion) -> [Goal; 8] {
    let t = &r.test_days;
    let sac = t.get(Solver::Sac);
    let end = sac.map_or(f64::NAN, |s| s.summary.share_meeting_end_target);
    let violations = sac.map_or(f64::NAN, |s| s.mean_soc_violations);
    let mean = gap(t, Solver::Sac);
    let failing: Vec<&str> = r
        .tariff_families
        .iter()
        .filter(|(_, f)| {
            !(gap(f, Solver::Sac) <= 3.0 && gap(f, Solver::Sac) < gap(f, Solver::PriceRule))
        })
        .map(|(family, _)| family.as_str())
        .collect();
    let (months, worst, below) = (r.test_months.len(), worst_month(r), months_below_rule(r));
    let behind = |solver| mean - gap(t, solver);
    let goal = |name, value, met| Goal { name, value, met };
    [
        goal("mean gap", format!("{mean:.2}"), mean <= 2.0),
        goal("worst month", format!("{worst:.2}"), worst <= 3.0),
        goal(
            "months below the rule",
            format!("{below} of {months}"),
            below == months,
        ),
        goal("end target", format!("{:.0} %", 100.0 * end), end == 1.0),
        goal(
            "soft-window violations",
            format!("{violations:.2}"),
            violations == 0.0,
        ),
        goal(
            "SAC − MPC",
            format!("{:.2}", behind(Solver::Mpc)),
            behind(Solver::Mpc) <= 1.0,
        ),
        goal(
            "SAC − day-ahead",
            format!("{:.2}", behind(Solver::DayAhead)),
            behind(Solver::DayAhead) <= 1.0,
        ),
        goal(
            "generated families",
            if failing.is_empty() {
                "all".to_string()
            } else {
                failing.join(", ")
            },
            failing.is_empty(),
        ),
    ]
}

/// Every goal some region misses, as "REGION goal figure".
fn missed_goals(regions: &[CalendarRegion]) -> Vec<String> {
    regions
        .iter()
        .flat_map(|r| {
            goals(r)
                .into_iter()
                .filter(|g| !g.met)
                .map(|g| format!("{} {} {}", r.region, g.name, g.value))
        })
        .collect()
}

/// "Every goal is met." or "Missed: ...".
fn goals_verdict(regions: &[CalendarRegion]) -> String {
    let missed = missed_goals(regions);
    if missed.is_empty() {
        "Every goal is met.".to_string()
    } else {
        format!("Missed: {}.", missed.join("; "))
    }
}

/// Issue 14's goals for the calendar policy, each beside the figure of the tables here that it
/// is about.
fn goals_table(md: &mut String, regions: &[CalendarRegion]) {
    let _ = writeln!(
        md,
        "### Against issue 14's goals (test months, uniform noise)\n\nEach cell is a figure of the tables above or below beside the goal it answers (the stretch goals: SAC's mean gap less MPC's or the day-ahead schedule's, in points; the generated tariffs: the families where SAC is above 3 % or not below the price rule). Read the dollar tables below before a missed worst month or family: a month's or a family's mean can be carried by one day whose optimum nets out near zero.\n\n| region | mean gap ≤ 2 % | worst month ≤ 3 % | below the price rule, months | end target met, days | soft-window violations a day | SAC − MPC ≤ 1 point (stretch) | SAC − day-ahead ≤ 1 point (stretch) | generated families ≤ 3 % and below the rule |\n|---|---|---|---|---|---|---|---|---|"
    );
    for r in regions {
        let row: Vec<String> = goals(r)
            .iter()
            .map(|g| format!("{} {}", g.value, if g.met { "met" } else { "**missed**" }))
            .collect();
        let _ = writeln!(md, "| {} | {} |", r.region, row.join(" | "));
    }
    let _ = writeln!(md, "\n{}\n", goals_verdict(regions));
}

/// The test months in dollars: what the mean of per-day gaps hides. The gap divides by the
/// optimum's cost, which on a sunny day with cheap or negative prices nets out near zero, so a
/// few dollars there weigh as much in the month's mean as hundreds on every other day.
fn dollar_gap_table(md: &mut String, regions: &[CalendarRegion]) {
    let _ = writeln!(
        md,
        "### The test months in dollars (uniform noise)\n\nThe gap is taken on `|optimum|` (SPEC §5), and some test days' optimum nets out near zero: rooftop PV sold at midday pays for the evening's imports, or prices go negative. On such a day a few dollars are hundreds of per cent, and that one day moves its month's mean by several points. So beside the mean gap: the worst day's gap, the mean without that one day, each solver's mean cost above the optimum in $/day (adjusted for the end target as the gap is), and the share of the battery's worth it earns (grid-only cost less the solver's, over grid-only less the optimum's, on the month's totals). These figures are diagnostics, not the goal: the goal's figure is the mean gap.\n\n| region | month | optimum $/day | SAC gap % | SAC worst day % | SAC gap % without that day | $/day above the optimum: SAC / MPC / price rule | battery's worth earned: SAC / MPC / price rule % |\n|---|---|---|---|---|---|---|---|"
    );
    for r in regions {
        for (month, report) in &r.test_months {
            let f = DollarFigures::of(report);
            let earned = f.earned.map(|x| format!("{x:.1}")).join(" / ");
            let _ = writeln!(md, "| {} | {month} | {} | {earned} |", r.region, f.cells());
        }
    }
    md.push('\n');
}

/// The generated families in dollars, as `dollar_gap_table` gives the test months: a family's
/// mean gap can be carried by one day whose optimum nets out near zero (a negative window over
/// a sunny day) as well as a month's. And the days the late-spike members acted on.
fn tariff_family_dollar_table(md: &mut String, regions: &[CalendarRegion]) {
    let _ = writeln!(
        md,
        "The same days in dollars, as the test months' dollar table gives them (diagnostics beside the mean gap, not the goal), and the days the shipped ensemble's late-spike members acted on (their gate, `LateSpikeMembers`, reads each day's forecast; on the days' own tariffs they acted on {} of {} region-days).\n\n| region | family | optimum $/day | SAC gap % | SAC worst day % | SAC gap % without that day | $/day above the optimum: SAC / MPC / price rule | days the late-spike members acted |\n|---|---|---|---|---|---|---|---|",
        late_spike_cell(regions.iter().map(|r| &r.test_days)),
        regions
            .iter()
            .map(|r| r.test_days.dates.len())
            .sum::<usize>(),
    );
    for r in regions {
        for (family, report) in &r.tariff_families {
            let cells = DollarFigures::of(report).cells();
            let acted = late_spike_cell(std::iter::once(report));
            let days = report.dates.len();
            let _ = writeln!(
                md,
                "| {} | {family} | {cells} | {acted} of {days} |",
                r.region
            );
        }
    }
    md.push('\n');
}

/// The days `reports`' late-spike members acted on, summed; "none" for a policy without them.
fn late_spike_cell<'a>(reports: impl Iterator<Item = &'a PairReport>) -> String {
    let days: Option<usize> = reports.map(|r| r.late_spike.map(|l| l.days)).sum();
    days.map_or("none (no late-spike members)".into(), |d| d.to_string())
}

/// One report's figures in dollars: the optimum's cost a day, SAC's mean gap, its worst day's
/// and the mean without that day, and SAC's, MPC's and the price rule's cost above the optimum
/// a day and share of the battery's worth (adjusted for the end target as the gap is).
struct DollarFigures {
    optimum: f64,
    mean: f64,
    worst: f64,
    without_worst: f64,
    above: [f64; 3],
    earned: [f64; 3],
}

impl DollarFigures {
    fn of(report: &PairReport) -> Self {
        let summary = |s: Solver| report.get(s).map(|s| &s.summary);
        let adjusted = |s: Solver| summary(s).map_or(f64::NAN, |s| s.mean.adjusted_cost);
        let optimum = adjusted(Solver::Optimum);
        let grid = adjusted(Solver::GridOnly);
        let solvers = [Solver::Sac, Solver::Mpc, Solver::PriceRule];
        let (n, mean) = (report.dates.len() as f64, gap(report, Solver::Sac));
        let worst = summary(Solver::Sac).map_or(f64::NAN, |s| s.worst.gap_pct);
        Self {
            optimum,
            mean,
            worst,
            without_worst: (mean * n - worst) / (n - 1.0),
            above: solvers.map(|s| adjusted(s) - optimum),
            earned: solvers.map(|s| 100.0 * (grid - adjusted(s)) / (grid - optimum)),
        }
    }

    /// The cells both dollar tables share: optimum, mean gap, worst day, the mean without it,
    /// and the three solvers' $/day above the optimum.
    fn cells(&self) -> String {
        let above = self.above.map(|x| format!("{x:.1}")).join(" / ");
        format!(
            "{:.0} | {:.2} | {:.2} | {:.2} | {above}",
            self.optimum, self.mean, self.worst, self.without_worst
        )
    }
}

/// A region × variant table whose cells are three solvers' mean gaps, `a / b / c`, under a
/// heading and an intro; `variants` gives a region's `(column name, report)` pairs.
fn three_gap_table<'a>(
    md: &mut String,
    intro: &str,
    regions: &'a [CalendarRegion],
    variants: impl Fn(&'a CalendarRegion) -> Vec<(&'a str, &'a PairReport)>,
    solvers: [Solver; 3],
) {
    let columns: Vec<&str> = variants(&regions[0])
        .iter()
        .map(|(name, _)| *name)
        .collect();
    let _ = writeln!(
        md,
        "{intro}\n\n| region | {} |\n|---|{}",
        columns.join(" | "),
        "---|".repeat(columns.len())
    );
    for r in regions {
        let cells: Vec<String> = variants(r)
            .iter()
            .map(|(_, report)| {
                let [a, b, c] = solvers.map(|s| gap(report, s));
                format!("{a:.2} / {b:.2} / {c:.2}")
            })
            .collect();
        let _ = writeln!(md, "| {} | {} |", r.region, cells.join(" | "));
    }
    md.push('\n');
}

fn other_noise_table(md: &mut String, regions: &[CalendarRegion]) {
    three_gap_table(
        md,
        "### The other noise distributions (all test days)\n\nMean gap %, SAC / price rule / day-ahead; the same policy acts for every distribution when one is trained on mixed noise.",
        regions,
        |r| {
            r.other_noise
                .iter()
                .map(|n| (n.distribution.as_str(), n))
                .collect()
        },
        [Solver::Sac, Solver::PriceRule, Solver::DayAhead],
    );
}

fn tariff_family_table(md: &mut String, regions: &[CalendarRegion]) {
    let intro = format!(
        "### Generated tariffs laid over the test days (uniform noise)\n\nEach test day's forecast tariff replaced by one of the family (`evaluate --dates test --tariff-family F`, drawn from seed {EVALUATION_SEED_BASE} plus the day's index). Mean gap %, SAC / price rule / MPC."
    );
    three_gap_table(
        md,
        &intro,
        regions,
        |r| {
            r.tariff_families
                .iter()
                .map(|(family, report)| (family.as_str(), report))
                .collect()
        },
        [Solver::Sac, Solver::PriceRule, Solver::Mpc],
    );
}

fn seeds_table(md: &mut String, regions: &[CalendarRegion]) {
    let folders: Vec<&String> = regions[0].seeds.keys().collect();
    if folders.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "### Training seeds\n\nThe shipped recipe's command with `--seed N --out policies/{SEEDS_DIR}/seedN`, each seed's policy alone, on the same test days (uniform noise), beside the shipped policy (the ensemble of these seeds when it is one, with its late-spike members where it has them): mean gap % (pooled gap %), and the spread of the mean gap over the seeds.\n\n| region | shipped | {} | spread, points |\n|---|---|{}---|",
        folders
            .iter()
            .map(|f| f.as_str())
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(folders.len())
    );
    for r in regions {
        let reports: Vec<&PairReport> = std::iter::once(&r.test_days)
            .chain(r.seeds.values())
            .collect();
        let gaps: Vec<f64> = reports.iter().map(|t| gap(t, Solver::Sac)).collect();
        let cells: Vec<String> = reports
            .iter()
            .zip(&gaps)
            .map(|(t, g)| format!("{g:.2} ({:.2})", pooled_gap(t, Solver::Sac)))
            .collect();
        // Over the seeds alone when there are two or more: the shipped one may be their ensemble.
        let seeds = if gaps.len() > 2 {
            &gaps[1..]
        } else {
            &gaps[..]
        };
        let spread = seeds.iter().copied().fold(f64::NEG_INFINITY, f64::max)
            - seeds.iter().copied().fold(f64::INFINITY, f64::min);
        let _ = writeln!(md, "| {} | {} | {spread:.2} |", r.region, cells.join(" | "));
    }
    md.push('\n');
}

fn battery_worth_table(md: &mut String, regions: &[CalendarRegion], plot_dir: &Path) -> Result<()> {
    let _ = writeln!(
        md,
        "### What the battery is worth, month by month\n\nGrid-only cost less the optimum's, $/day, on every day of the calendar as AEMO gave it (no noise): what perfect foresight makes of a 20 MWh / 1 MW battery in each season.\n\n![battery worth](plots/calendar_battery_worth.svg)\n\n| month | {} |\n|---|{}",
        regions
            .iter()
            .map(|r| r.region.as_str())
            .collect::<Vec<_>>()
            .join(" | "),
        "---|".repeat(regions.len())
    );
    for month in regions[0].battery_worth.keys() {
        let cells: Vec<String> = regions
            .iter()
            .map(|r| {
                r.battery_worth
                    .get(month)
                    .map_or("–".into(), |(_, w)| format!("{w:.0}"))
            })
            .collect();
        let _ = writeln!(md, "| {month} | {} |", cells.join(" | "));
    }
    md.push('\n');
    let curves: Vec<(String, Vec<(f64, f64)>)> = regions
        .iter()
        .map(|r| {
            let points = r
                .battery_worth
                .values()
                .enumerate()
                .map(|(i, (_, w))| (i as f64, *w))
                .collect();
            (r.region.clone(), points)
        })
        .collect();
    plots::plot_lines(
        &plot_dir.join("calendar_battery_worth.svg"),
        "What the battery saves with perfect foresight ($/day, month by month from January 2022)",
        &curves,
        "months since January 2022",
        "$ / day",
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use bess_core::evaluation::SolverSummary;
    use bess_core::metrics::{DayMetrics, Summary};

    /// A report of each solver's mean gap, every day meeting the end target, no violation.
    fn report(gaps: &[(Solver, f64)]) -> PairReport {
        let solvers = gaps
            .iter()
            .map(|&(solver, gap_pct)| SolverSummary {
                solver,
                summary: Summary {
                    days: 30,
                    mean: DayMetrics {
                        gap_pct,
                        ..Default::default()
                    },
                    worst: DayMetrics::default(),
                    share_meeting_end_target: 1.0,
                },
                mean_soc_violations: 0.0,
            })
            .collect();
        PairReport {
            region: "VIC".into(),
            distribution: "uniform".into(),
            envelope: 0.1,
            seeds: vec![],
            dates: vec![],
            tariff_family: None,
            solvers,
            late_spike: None,
        }
    }

    fn region(sac_months: [f64; 2], sac_negative: f64) -> CalendarRegion {
        use Solver::{DayAhead, Mpc, PriceRule, Sac};
        let month = |sac| report(&[(Sac, sac), (PriceRule, 30.0), (Mpc, 0.3), (DayAhead, 0.3)]);
        let family = |sac, rule| report(&[(Sac, sac), (PriceRule, rule), (Mpc, 1.0)]);
        CalendarRegion {
            region: "VIC".into(),
            test_months: BTreeMap::from([
                ("2024-01".into(), month(sac_months[0])),
                ("2024-02".into(), month(sac_months[1])),
            ]),
            test_days: month((sac_months[0] + sac_months[1]) / 2.0),
            paper_policy_months: BTreeMap::new(),
            other_noise: vec![],
            tariff_families: BTreeMap::from([
                ("flat".into(), family(1.0, 10.0)),
                ("negative".into(), family(sac_negative, 60.0)),
            ]),
            seeds: BTreeMap::new(),
            battery_worth: BTreeMap::new(),
        }
    }

    #[test]
    fn the_summary_weighs_the_paper_policy_s_months_by_their_days_and_counts_the_goals() {
        let mut r = region([3.5, 0.5], 5.8);
        let month = |gap: f64, days: usize| PairReport {
            dates: vec!["2024-01-01".into(); days],
            ..report(&[(Solver::Sac, gap)])
        };
        r.paper_policy_months = BTreeMap::from([
            ("2024-01".into(), month(10.0, 30)),
            ("2024-02".into(), month(40.0, 10)),
        ]);
        assert_eq!(paper_policy_gap(&r), 17.5);
        let mut md = String::new();
        summary(&mut md, &[r]);
        assert!(md.contains("the paper's 13 June 2023 policies on the same days VIC 17.50."));
        assert!(
            md.contains("two of them stretch goals): 4 of 8 met. Missed: VIC worst month 3.50;")
        );
    }

    #[test]
    fn the_goals_table_says_which_goals_the_figures_miss() {
        let mut md = String::new();
        goals_table(&mut md, &[region([3.5, 0.5], 5.8)]);
        let verdict = md.lines().rfind(|l| !l.is_empty()).unwrap();
        assert_eq!(
            verdict,
            "Missed: VIC worst month 3.50; VIC SAC − MPC 1.70; VIC SAC − day-ahead 1.70; VIC generated families negative."
        );
        assert!(
            md.contains("| VIC | 2.00 met | 3.50 **missed** | 2 of 2 met |"),
            "{md}"
        );
        let mut md = String::new();
        goals_table(&mut md, &[region([0.9, 0.7], 2.0)]);
        assert!(md.trim_end().ends_with("Every goal is met."), "{md}");
    }

    /// `report`'s days named (four of them), its solvers' mean adjusted costs set, SAC's worst
    /// day at `worst` %, and the late-spike members acting on `late_spike` days.
    fn in_dollars(
        mut report: PairReport,
        costs: &[(Solver, f64)],
        worst: f64,
        late_spike: usize,
    ) -> PairReport {
        report.dates = (1..=4).map(|d| format!("2024-01-0{d}")).collect();
        for s in &mut report.solvers {
            s.summary.mean.adjusted_cost =
                costs.iter().find(|c| c.0 == s.solver).map_or(0.0, |c| c.1);
            if s.solver == Solver::Sac {
                s.summary.worst.gap_pct = worst;
            }
        }
        let gate = bess_core::policy::LateSpikeMembers {
            first_actor: 3,
            last_hours: 2.0,
            above_median: 1.0,
        };
        report.late_spike = Some(crate::evaluation::LateSpikeDays {
            gate,
            actors: 6,
            days: late_spike,
        });
        report
    }

    #[test]
    fn the_families_in_dollars_give_the_mean_without_the_worst_day_and_the_late_spike_days() {
        use Solver::{GridOnly, Mpc, Optimum, PriceRule, Sac};
        let mut vic = region([0.9, 0.7], 5.0);
        let costs = [
            (Optimum, 100.0),
            (Sac, 130.0),
            (Mpc, 110.0),
            (PriceRule, 200.0),
            (GridOnly, 300.0),
        ];
        let negative = report(&[(Optimum, 0.0), (Sac, 5.0), (Mpc, 1.0), (PriceRule, 60.0)]);
        let negative = in_dollars(negative, &costs, 14.0, 1);
        vic.tariff_families = BTreeMap::from([("negative".into(), negative)]);
        vic.test_days = in_dollars(vic.test_days, &costs, 1.0, 0);
        let mut md = String::new();
        tariff_family_dollar_table(&mut md, &[vic]);
        // Four days at a mean of 5 % with one at 14 %: the other three average 2 %.
        let row = "| VIC | negative | 100 | 5.00 | 14.00 | 2.00 | 30.0 / 10.0 / 100.0 | 1 of 4 |";
        assert!(md.contains(row), "{md}");
        assert!(md.contains("they acted on 0 of 4 region-days"), "{md}");
    }
}
