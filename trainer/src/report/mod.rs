//! `trainer report`: `policies/REPORT.md`, `policies/report.json` and SVG plots — the SPEC §5
//! figures for every solver on held-out days, per region and distribution, beside the paper's.
//! `write` runs the evaluations, then each section of the report is one function with its
//! data and its rendering.

mod calendar;
mod calendar_comparison;
mod comparison;
mod plots;
mod regret;

use crate::adam::AdamReference;
use crate::evaluation::{self, EVALUATION_SEED_BASE, PairReport, clock, score_pair};
use crate::{profiles, training};
use anyhow::{Context, Result};
use bess_core::evaluation::{SolverSummary, score_against};
use bess_core::metrics::DayMetrics;
use bess_core::policy::PolicySetting;
use bess_core::policy::{LearnedPolicy, PolicyManifest};
use bess_core::solver::{DayTrace, Solver};
use bess_core::{Day, Distribution, Evaluation, NoiseModel, Scenario, SystemConfig};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// The paper's headline figures (SPEC §5): SAC and Adam cost per region, $.
pub const PAPER_COSTS: [(&str, f64, f64); 5] = [
    ("NSW", 367.93, 495.49),
    ("QLD", 320.25, 498.27),
    ("SA", 241.26, 216.21),
    ("TAS", 120.54, 111.15),
    ("VIC", 332.41, 397.99),
];

/// The paper's time figures (SPEC §5), s: Adam per region, SAC training per region.
pub const PAPER_ADAM_SECONDS: (f64, f64) = (2_336.0, 3_985.0);
pub const PAPER_SAC_TRAINING_SECONDS: (f64, f64) = (1_555.0, 2_001.0);
/// The paper's SAC end SOC range.
pub const PAPER_SAC_END_SOC: (f64, f64) = (0.45, 0.81);

/// The recipe section's explanation of the shipped recipe, beside the numbers it introduces.
const RECIPE_INTRO: &str = include_str!("recipe.md");

pub struct ReportSettings {
    pub days: u64,
    pub adam_days: u64,
    pub envelope: f64,
}

/// What every evaluating section reads: where the days and policies are, the held-out
/// settings, the battery and grid, and where the plots go.
struct Inputs<'a> {
    data: &'a Path,
    date: &'a str,
    policies: &'a Path,
    settings: &'a ReportSettings,
    system: SystemConfig,
    plot_dir: std::path::PathBuf,
}

/// How one shipped policy was trained, from its manifest.
struct TrainingRow {
    stem: String,
    command: String,
    seed: u64,
    /// What sets the policy's recipe apart (`recipe_label`).
    recipe: String,
    steps: u64,
    kept_step: u64,
    wall_time_s: f64,
    steps_per_second: f64,
    validation_gap_pct: f64,
}

fn training_rows(policies: &Path) -> Result<Vec<TrainingRow>> {
    let mut rows = Vec::new();
    for (region, _) in crate::aemo::REGIONS {
        for dist in Distribution::PAPER_FIVE {
            let Some((_, manifest)) =
                training::load_policy(policies, region, dist, PolicySetting::PaperDay)?
            else {
                continue;
            };
            let (t, e) = (&manifest.training, &manifest.evaluation);
            rows.push(TrainingRow {
                stem: training::policy_stem(region, dist),
                command: t.command.clone(),
                seed: t.seed,
                recipe: recipe_label(&manifest),
                steps: t.training_steps,
                kept_step: e.step,
                wall_time_s: t.wall_time_s,
                steps_per_second: t.steps_per_second,
                validation_gap_pct: e.mean_gap_pct,
            });
        }
    }
    Ok(rows)
}

/// What sets a policy's recipe apart: the action headroom, the SOC guard, the discount, the
/// reward's end-target margin, and the time-left, SOC-room and end-room features.
fn recipe_label(manifest: &PolicyManifest) -> String {
    let env = &manifest.env;
    let guard = match env.soc_guard {
        bess_core::env::SocGuard::Off => "off",
        bess_core::env::SocGuard::WindowAndTarget => "on",
    };
    format!(
        "headroom {}, guard {guard}, γ {}, end margin {}{}{}{}",
        env.action_headroom,
        manifest.training.setting("gamma").unwrap_or(f64::NAN),
        env.reward.end_target_margin,
        if env.time_left { ", time left" } else { "" },
        if env.soc_room { ", SOC room" } else { "" },
        if env.end_room { ", end room" } else { "" }
    )
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

fn held_out_seeds(settings: &ReportSettings) -> Vec<u64> {
    (0..settings.days)
        .map(|i| EVALUATION_SEED_BASE + i)
        .collect()
}

/// One pair: every solver on the held-out days; on the first `adam_days` of them Adam too,
/// beside the optimum and SAC of the same days, so its figures compare like for like. Also
/// the first day's traces, for the day plot.
fn evaluate_pair(
    pair: (&str, Distribution),
    nominal: &Day,
    policies: &Path,
    settings: &ReportSettings,
    adam_days: u64,
    system: &SystemConfig,
) -> Result<(PairReport, Option<PairReport>, Vec<DayTrace>)> {
    let noise = NoiseModel::new(pair.1, settings.envelope)?;
    let mut solvers =
        evaluation::pair_evaluation(policies, pair, PolicySetting::PaperDay, system, false)?;
    let seeds = held_out_seeds(settings);
    let mut adam_rows: BTreeMap<Solver, Vec<DayMetrics>> = BTreeMap::new();
    let mut first_day = Vec::new();
    let timer = clock();
    let report = score_pair(
        &mut solvers,
        pair,
        nominal,
        &noise,
        &seeds,
        system,
        &mut |i, scenario, scored| {
            if (i as u64) < adam_days {
                let adam = score_against(
                    &mut AdamReference::default(),
                    scenario,
                    system,
                    scored.optimum_cost,
                    &timer,
                )?;
                for run in [
                    Some(&adam),
                    scored.get(Solver::Optimum),
                    scored.get(Solver::Sac),
                ]
                .into_iter()
                .flatten()
                {
                    adam_rows
                        .entry(run.solver())
                        .or_default()
                        .push(run.metrics.clone());
                }
                if i == 0 {
                    first_day.push(adam.trace);
                }
            }
            if i == 0 {
                first_day.extend(scored.runs.iter().map(|r| r.trace.clone()));
            }
            Ok(())
        },
    )?;
    let adam = (adam_days > 0).then(|| PairReport {
        tariff_family: None,
        solvers: [Solver::Adam, Solver::Optimum, Solver::Sac]
            .into_iter()
            .filter_map(|s| adam_rows.get(&s).map(|days| SolverSummary::over(s, days)))
            .collect(),
        seeds: seeds[..adam_days as usize].to_vec(),
        ..report.clone()
    });
    Ok((report, adam, first_day))
}

/// What the held-out evaluation gives every section.
struct HeldOut {
    reports: Vec<PairReport>,
    adam_reports: Vec<PairReport>,
}

/// Every pair on the held-out days, and each region's day and learning-curve plots.
fn held_out(inputs: &Inputs<'_>) -> Result<HeldOut> {
    let Inputs {
        data,
        date,
        policies,
        settings,
        system,
        plot_dir,
        ..
    } = inputs;
    let (mut reports, mut adam_reports) = (Vec::new(), Vec::new());
    for (region, _) in crate::aemo::REGIONS {
        let nominal = profiles::load(data, date, region)?;
        for dist in Distribution::PAPER_FIVE {
            // Adam on the uniform pairs only: under a second a day, but 25 pairs add up.
            let adam_days = if dist == Distribution::Uniform {
                settings.adam_days
            } else {
                0
            };
            let (report, adam, first_day) = evaluate_pair(
                (region, dist),
                &nominal,
                policies,
                settings,
                adam_days,
                system,
            )?;
            if dist == Distribution::Uniform {
                plots::plot_day(
                    &plot_dir.join(format!("day_{region}.svg")),
                    &format!("{region}, uniform, seed {EVALUATION_SEED_BASE}"),
                    &first_day,
                )?;
            }
            eprintln!("report: {region}/{} done", dist.name());
            reports.push(report);
            adam_reports.extend(adam);
        }
        plot_learning_curves(region, policies, plot_dir)?;
    }
    Ok(HeldOut {
        reports,
        adam_reports,
    })
}

/// A region's shipped learning curves, one line per distribution: validation gap and return.
fn plot_learning_curves(region: &str, policies: &Path, plot_dir: &Path) -> Result<()> {
    let (mut gap, mut ret) = (Vec::new(), Vec::new());
    for dist in Distribution::PAPER_FIVE {
        let path = policies.join(format!("{}.curve.csv", training::policy_stem(region, dist)));
        if !path.exists() {
            continue;
        }
        let curve = training::read_curve(&path)?;
        let name = dist.name().to_string();
        gap.push((
            name.clone(),
            curve
                .iter()
                .map(|p| (p.step as f64, p.eval_gap_pct))
                .collect(),
        ));
        ret.push((
            name,
            curve
                .iter()
                .filter(|p| p.episodic_return.is_finite())
                .map(|p| (p.step as f64, p.episodic_return))
                .collect(),
        ));
    }
    if gap.is_empty() {
        return Ok(());
    }
    plots::plot_learning(
        &plot_dir.join(format!("learning_gap_{region}.svg")),
        &format!("{region}: validation gap to the optimum (%)"),
        &gap,
        "gap %",
    )?;
    plots::plot_learning(
        &plot_dir.join(format!("learning_return_{region}.svg")),
        &format!("{region}: episodic return (savings reward)"),
        &ret,
        "return",
    )
}

/// One policy alone on the report's held-out days, each against that day's optimum.
fn held_out_days(
    policy: &mut LearnedPolicy,
    nominal: &Day,
    dist: Distribution,
    settings: &ReportSettings,
    system: &SystemConfig,
) -> Result<Vec<DayMetrics>> {
    let noise = NoiseModel::new(dist, settings.envelope)?;
    let mut optimum = Evaluation::default();
    let timer = clock();
    held_out_seeds(settings)
        .into_iter()
        .map(|seed| {
            let scenario = Scenario::sample(nominal, &noise, seed);
            let best = optimum.score(&scenario, system, &timer)?.optimum_cost;
            Ok(score_against(policy, &scenario, system, best, &timer)?.metrics)
        })
        .collect()
}

/// A pair's policy trained like the shipped one but with one setting changed (another seed,
/// another action mapping), scored on the same held-out days as the shipped policy.
struct VariantRow {
    region: String,
    distribution: String,
    manifest: PolicyManifest,
    summary: SolverSummary,
}

/// Every policy under `policies/<group>/<folder>/`, so the report can say how much of a pair's
/// gap one setting explains.
fn variant_rows(inputs: &Inputs<'_>, group: &str) -> Result<Vec<VariantRow>> {
    let Inputs {
        data,
        date,
        policies,
        settings,
        system,
        ..
    } = inputs;
    let dir = policies.join(group);
    let mut folders: Vec<_> = match std::fs::read_dir(&dir) {
        Ok(entries) => entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect(),
        Err(_) => return Ok(Vec::new()),
    };
    folders.sort();
    let mut rows = Vec::new();
    for folder in folders {
        for (region, _) in crate::aemo::REGIONS {
            for dist in Distribution::PAPER_FIVE {
                let Some((mut policy, manifest)) =
                    training::load_policy(&folder, region, dist, PolicySetting::PaperDay)?
                else {
                    continue;
                };
                let nominal = profiles::load(data, date, region)?;
                let days = held_out_days(&mut policy, &nominal, dist, settings, system)?;
                let summary = SolverSummary::over(Solver::Sac, &days);
                rows.push(VariantRow {
                    region: region.to_string(),
                    distribution: dist.name().to_string(),
                    manifest,
                    summary,
                });
            }
        }
    }
    Ok(rows)
}

/// How a variants table names the setting that differs, for the shipped policy and the others.
struct VariantLabel {
    column: &'static str,
    shipped: fn(&TrainingRow) -> String,
    variant: fn(&PolicyManifest) -> String,
}

/// One variants section: `intro`, then per pair the shipped policy and its variants, each
/// beside the price rule, then one "NSW/uniform a–b % over n …" line per pair.
fn variant_section(
    md: &mut String,
    intro: &str,
    variants: &[VariantRow],
    reports: &[PairReport],
    trained: &[TrainingRow],
    label: &VariantLabel,
) {
    if variants.is_empty() {
        return;
    }
    let _ = writeln!(md, "{intro}\n");
    let _ = writeln!(
        md,
        "| region | distribution | {} | SAC gap % | worst gap % | price rule gap % | end ≥ 0.5 | mean end SOC | SOC viol. | worst kWh past window | throughput kWh |\n|---|---|---|---|---|---|---|---|---|---|---|",
        label.column
    );
    let mut pairs: Vec<(&str, &str)> = Vec::new();
    for r in variants {
        let pair = (r.region.as_str(), r.distribution.as_str());
        if !pairs.contains(&pair) {
            pairs.push(pair);
        }
    }
    let mut spreads = Vec::new();
    for (region, distribution) in pairs {
        let Some(pair) = reports
            .iter()
            .find(|r| r.region == region && r.distribution == distribution)
        else {
            continue;
        };
        let get = |s: Solver| pair.get(s);
        let rule = get(Solver::PriceRule).map_or(f64::NAN, |s| s.summary.mean.gap_pct);
        let stem = format!("{region}_{distribution}");
        let shipped = get(Solver::Sac).zip(trained.iter().find(|r| r.stem == stem));
        let shipped = shipped.map(|(s, row)| (format!("{} (shipped)", (label.shipped)(row)), s));
        let others = variants
            .iter()
            .filter(|r| r.region == region && r.distribution == distribution)
            .map(|r| ((label.variant)(&r.manifest), &r.summary));
        let rows: Vec<(String, &SolverSummary)> = shipped.into_iter().chain(others).collect();
        let (lo, hi) = range(rows.iter().map(|(_, s)| s.summary.mean.gap_pct));
        let beating = rows
            .iter()
            .filter(|(_, s)| s.summary.mean.gap_pct < rule)
            .count();
        spreads.push(format!(
            "{region}/{distribution} {lo:.2}–{hi:.2} % over {} policies ({beating} of them below the price rule's {rule:.2} %)",
            rows.len()
        ));
        for (name, s) in &rows {
            let _ = writeln!(
                md,
                "| {region} | {distribution} | {name} | {:.2} | {:.2} | {rule:.2} | {:.0} % | {:.3} | {:.2} | {:.0} | {:.0} |",
                s.summary.mean.gap_pct,
                s.summary.worst.gap_pct,
                100.0 * s.summary.share_meeting_end_target,
                s.summary.mean.soc_end,
                s.mean_soc_violations,
                s.summary.worst.window_excursion_kwh,
                s.summary.mean.throughput_kwh
            );
        }
    }
    let _ = writeln!(md, "\nMean gap: {}.\n", spreads.join("; "));
}

const HEADER: &str = "| solver | cost $ | worst $ | gap % | worst gap % | grid kWh | throughput kWh | SOC viol. | worst kWh past window | min SOC | end SOC | end ≥ 0.5 | unserved kWh | curtailed kWh | clip/resc/rep | ms |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|";

fn row(out: &mut String, name: &str, s: &SolverSummary) {
    let mut cells = evaluation::figure_cells(s);
    cells[0] = name.to_string();
    let _ = writeln!(out, "| {} |", cells.join(" | "));
}

/// The paper-claims table, a row per region; returns each region's SAC / Adam raw and adjusted
/// cost ratios and its SAC training time in Adam days.
fn paper_claims_table(
    md: &mut String,
    adam_reports: &[PairReport],
    reports: &[PairReport],
    trained: &[TrainingRow],
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mean = |r: &PairReport, s: Solver| r.get(s).map(|s| s.summary.mean.clone());
    let (mut raw, mut adjusted, mut days_per_training) = (Vec::new(), Vec::new(), Vec::new());
    for a in adam_reports {
        let (Some(adam), Some(sac)) = (mean(a, Solver::Adam), mean(a, Solver::Sac)) else {
            continue;
        };
        let paper = PAPER_COSTS
            .iter()
            .find(|p| p.0 == a.region)
            .map_or(f64::NAN, |p| p.1 / p.2);
        let training_s = trained
            .iter()
            .find(|r| r.stem == format!("{}_uniform", a.region))
            .map_or(f64::NAN, |r| r.wall_time_s);
        let soc = reports
            .iter()
            .find(|r| r.region == a.region && r.distribution == "uniform")
            .and_then(|r| r.get(Solver::Sac))
            .map_or((f64::NAN, f64::NAN), |s| {
                (s.summary.mean.soc_end, s.summary.worst.soc_end)
            });
        raw.push(sac.cost / adam.cost);
        adjusted.push(sac.adjusted_cost / adam.adjusted_cost);
        // Within a region: its SAC training against its own Adam days.
        days_per_training.push(training_s / adam.wall_time_s);
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.0} | {:.3} | {:.3}, {:.3} |",
            a.region,
            paper,
            sac.cost / adam.cost,
            sac.adjusted_cost / adam.adjusted_cost,
            adam.wall_time_s,
            training_s,
            1e3 * sac.wall_time_s,
            soc.0,
            soc.1
        );
    }
    (raw, adjusted, days_per_training)
}

/// SPEC §5's paper figures beside ours, with the verdict on its two headline claims.
fn paper_claims(
    md: &mut String,
    adam_reports: &[PairReport],
    reports: &[PairReport],
    trained: &[TrainingRow],
) {
    let mean = |r: &PairReport, s: Solver| r.get(s).map(|s| s.summary.mean.clone());
    let _ = writeln!(
        md,
        "## The paper's claims on our data\n\nThe paper's cost, time and end-SOC figures (SPEC §5) beside ours, as ratios because the scales differ. Adam and SAC on the same first held-out days of each region (uniform noise).\n\n| region | paper SAC / Adam cost | ours, raw cost | ours, adjusted cost | Adam s per day | SAC training s | SAC ms per day | SAC end SOC (mean, worst) |\n|---|---|---|---|---|---|---|---|"
    );
    let (raw, adjusted, days_per_training) = paper_claims_table(md, adam_reports, reports, trained);
    if raw.is_empty() {
        return;
    }
    let avg = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let cheaper = adjusted.iter().filter(|&&r| r < 1.0).count();
    let adam_s = range(
        adam_reports
            .iter()
            .filter_map(|a| mean(a, Solver::Adam))
            .map(|m| m.wall_time_s),
    );
    let sac_s = range(trained.iter().map(|r| r.wall_time_s));
    let ratio = range(days_per_training.into_iter());
    let soc_all = range(
        reports
            .iter()
            .filter_map(|r| r.get(Solver::Sac))
            .flat_map(|s| [s.summary.mean.soc_end, s.summary.worst.soc_end]),
    );
    let _ = writeln!(
        md,
        "\n- **\"SAC about 40 % cheaper than Adam\"**: the paper's own ratios average {:.2} (SAC dearer in SA and TAS). Ours average {:.2} on raw cost and {:.2} once an end-SOC shortfall is bought back; SAC is cheaper on adjusted cost in {cheaper} of {} regions. {}",
        avg(&PAPER_COSTS.iter().map(|p| p.1 / p.2).collect::<Vec<_>>()),
        avg(&raw),
        avg(&adjusted),
        adjusted.len(),
        if avg(&adjusted) <= 0.7 {
            "The claim holds here."
        } else {
            "The claim does not hold on our data: the SPEC's Adam is a weak reference where it empties the battery (its raw cost then looks low), and a strong one where it does not (SA)."
        }
    );
    let _ = writeln!(
        md,
        "- **\"SAC about 50 % faster than Adam\"**: the paper compares SAC's training ({:.0}–{:.0} s) with Adam's run ({:.0}–{:.0} s per region). Ours: SAC trains in {:.0}–{:.0} s per policy and then schedules a day in well under a millisecond; Adam takes {:.2}–{:.2} s per day, so one SAC training costs as much as {:.0}–{:.0} Adam days of the same region. Per day scheduled, SAC is the faster by orders of magnitude; per first day, Adam is. Both run thousands of times faster than the paper's.",
        PAPER_SAC_TRAINING_SECONDS.0,
        PAPER_SAC_TRAINING_SECONDS.1,
        PAPER_ADAM_SECONDS.0,
        PAPER_ADAM_SECONDS.1,
        sac_s.0,
        sac_s.1,
        adam_s.0,
        adam_s.1,
        ratio.0,
        ratio.1
    );
    let _ = writeln!(
        md,
        "- **End SOC**: the paper's SAC ends at {:.2}–{:.2}; ours ends at {:.3}–{:.3} (means and worst days over all pairs).\n",
        PAPER_SAC_END_SOC.0, PAPER_SAC_END_SOC.1, soc_all.0, soc_all.1
    );
}

/// A policy of the reward-mode comparison, with the label its row and curve carry.
#[derive(Clone, Debug, Serialize)]
struct LabelledSummary {
    label: String,
    #[serde(flatten)]
    summary: SolverSummary,
}

/// Reward and action modes compared on NSW/uniform: the shipped NSW/uniform policy (savings
/// reward) and every run under `policies/ablation/`, on the held-out days, with their curves.
fn reward_modes(inputs: &Inputs<'_>) -> Result<Vec<LabelledSummary>> {
    let Inputs {
        data,
        date,
        policies,
        settings,
        system,
        plot_dir,
        ..
    } = inputs;
    let ablation_dir = policies.join("ablation");
    if !ablation_dir.is_dir() {
        return Ok(Vec::new());
    }
    let nominal = profiles::load(data, date, "NSW")?;
    let mut manifests = vec![policies.join("NSW_uniform.json")];
    let mut folders = vec![ablation_dir];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder)?.flatten() {
            let path = entry.path();
            if path.is_dir() {
                folders.push(path);
            } else if path.extension().is_some_and(|e| e == "json") {
                manifests.push(path);
            }
        }
    }
    let (mut rows, mut gap_curves, mut cost_curves) = (Vec::new(), Vec::new(), Vec::new());
    for path in manifests.into_iter().filter(|p| p.exists()) {
        let stem = path.with_extension("").display().to_string();
        let manifest = std::fs::read_to_string(&path)?;
        let weights = std::fs::read(path.with_extension("safetensors"))?;
        let (mut policy, m) = LearnedPolicy::load(&manifest, &weights, &stem)?;
        let label = format!(
            "{:?} reward, {:?} action",
            m.env.reward_mode, m.env.action_mode
        )
        .to_lowercase();
        let days = held_out_days(
            &mut policy,
            &nominal,
            Distribution::Uniform,
            settings,
            system,
        )?;
        let curve_path = path.with_extension("curve.csv");
        if curve_path.exists() {
            let curve = training::read_curve(&curve_path)?;
            let points = |f: fn(&crate::agent::CurvePoint) -> f64| -> Vec<(f64, f64)> {
                curve.iter().map(|p| (p.step as f64, f(p))).collect()
            };
            gap_curves.push((label.clone(), points(|p| p.eval_gap_pct)));
            cost_curves.push((label.clone(), points(|p| p.eval_cost)));
        }
        rows.push(LabelledSummary {
            label,
            summary: SolverSummary::over(Solver::Sac, &days),
        });
    }
    rows.sort_by(|a, b| a.label.cmp(&b.label));
    if !gap_curves.is_empty() {
        plots::plot_learning(
            &plot_dir.join("learning_gap_reward_modes.svg"),
            "NSW/uniform: validation gap by reward and action mode (%)",
            &gap_curves,
            "gap %",
        )?;
        plots::plot_learning(
            &plot_dir.join("learning_cost_reward_modes.svg"),
            "NSW/uniform: validation cost by reward and action mode ($)",
            &cost_curves,
            "cost $",
        )?;
    }
    Ok(rows)
}

fn header_section(md: &mut String, command: &str) {
    let _ = writeln!(
        md,
        "# Evaluation report\n\nWritten by `{command}` (trainer {}, commit {}). Every figure below comes from that command on this checkout's `data/` and `policies/`; rerun it to reproduce. Costs are true dollars per day; `gap %` is against the optimum on the same day after buying back any end-SOC shortfall (SPEC §5).\n",
        env!("CARGO_PKG_VERSION"),
        training::git_commit()
    );
}

/// The report's first section: a few lines of what it found, each naming the section it comes
/// from, then the sections of `body` (what follows it) as links.
fn summary_section(md: &mut String, found: &Summary<'_>, body: &str) {
    let _ = writeln!(md, "## At a glance\n");
    calendar::summary(md, found.calendar);
    calendar_comparison::summary(md, found.calendar_comparison);
    let tally = BaselineTally::of(found.reports);
    if tally.pairs_with_sac > 0 {
        let (lo, hi) = range(
            found
                .reports
                .iter()
                .filter_map(|r| r.get(Solver::Sac))
                .map(|s| s.summary.mean.gap_pct),
        );
        let _ = writeln!(
            md,
            "- **The paper's day** (\"The paper's setting\"): the policies trained on 13 June 2023 alone, on held-out noise draws of that day, are {lo:.2}–{hi:.2} % above the optimum, below the price rule in {} of {} region × distribution pairs and within 1 point of the day-ahead schedule in {}.",
            tally.beats_rule, tally.pairs_with_sac, tally.within_one
        );
    }
    if !found.comparison.is_empty() {
        let _ = writeln!(
            md,
            "- **Was SAC the right pick?** In the paper's setting, ranked by the held-out gap: {}. {}",
            comparison::verdict(found.comparison),
            comparison::sac_standing(found.comparison)
        );
    }
    let _ = writeln!(md, "\nContents:\n");
    for (heading, anchor) in section_links(body) {
        let _ = writeln!(md, "- [{heading}](#{anchor})");
    }
    md.push('\n');
}

/// What the summary reads: the figures of the sections it sums up.
struct Summary<'a> {
    calendar: &'a [calendar::CalendarRegion],
    calendar_comparison: &'a [calendar_comparison::CalendarPiece],
    reports: &'a [PairReport],
    comparison: &'a [comparison::ComparisonRow],
}

/// Each `## ` heading of `md` outside code fences, with the anchor GitHub gives it: lower
/// case, letters, digits, `-` and `_` kept, spaces to `-`, and `-1`, `-2`, ... after a
/// repeat of an earlier heading of any level.
fn section_links(md: &str) -> Vec<(String, String)> {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut links = Vec::new();
    for line in outside_fences(md) {
        let Some(text) = line.strip_prefix('#').map(|l| l.trim_start_matches('#')) else {
            continue;
        };
        let Some(text) = text.strip_prefix(' ') else {
            continue;
        };
        let slug: String = text
            .trim()
            .to_lowercase()
            .chars()
            .filter_map(|c| match c {
                ' ' => Some('-'),
                c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
                _ => None,
            })
            .collect();
        let repeats = seen.entry(slug.clone()).or_default();
        let anchor = match *repeats {
            0 => slug,
            n => format!("{slug}-{n}"),
        };
        *repeats += 1;
        if line.starts_with("## ") {
            links.push((text.trim().to_string(), anchor));
        }
    }
    links
}

/// The lines of `md` that are not inside a fenced code block (where a `#` is no heading).
fn outside_fences(md: &str) -> impl Iterator<Item = &str> {
    let mut fenced = false;
    md.lines().filter(move |line| {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            return false;
        }
        !fenced
    })
}

/// `text` with every heading one level down (`## ` to `### `), code fences left alone.
fn demoted(text: &str) -> String {
    let mut fenced = false;
    let mut out = String::with_capacity(text.len() + 64);
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        }
        if !fenced && line.starts_with('#') {
            out.push('#');
        }
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// The paper's own experiment, under its own heading: the policies trained on 13 June 2023,
/// scored on held-out noise draws of that day, with the recipe's checks, Adam and the paper's
/// claims, and the algorithm comparison in the same setting.
fn paper_setting_section(
    md: &mut String,
    inputs: &Inputs<'_>,
    held_out: &HeldOut,
    ablation: &[LabelledSummary],
    comparison: &[comparison::ComparisonRow],
) -> Result<()> {
    let settings = inputs.settings;
    let trained = training_rows(inputs.policies)?;
    let seeds = variant_rows(inputs, "seeds")?;
    let mappings = variant_rows(inputs, "mapping")?;
    let mut paper = String::new();
    baselines_section(&mut paper, &held_out.reports);
    training_section(&mut paper, &trained);
    let reports = &held_out.reports;
    variant_section(
        &mut paper,
        SEEDS_INTRO,
        &seeds,
        reports,
        &trained,
        &SEED_VARIANTS,
    );
    let intro = RECIPE_INTRO.trim_end();
    variant_section(
        &mut paper,
        intro,
        &mappings,
        reports,
        &trained,
        &RECIPE_VARIANTS,
    );
    reward_modes_section(&mut paper, ablation);
    adam_section(&mut paper, held_out, &trained, settings);
    let (days, envelope) = (settings.days, settings.envelope);
    comparison::comparison_section(
        &mut paper,
        comparison,
        days,
        inputs.policies,
        &inputs.plot_dir,
    )?;
    comparison::entropy_section(&mut paper, inputs.data, inputs.date, "NSW", days, envelope)?;
    let _ = writeln!(
        md,
        "## The paper's setting: one day, 13 June 2023\n\nThe paper's own experiment: a policy for each region and noise distribution, trained on that region's 13 June 2023 alone (SPEC §4.1), scored on held-out noise draws of the same day: seeds {EVALUATION_SEED_BASE}..{} ({days} per pair), never used in training (SAC trains on days drawn from its own seed's stream and validates on seeds 900,000 on), envelope {envelope}. The page and `evaluate` act with these policies on that day, with its own tariff and the default battery (`PolicySetting::PaperDay`); on any other day, tariff or setting the calendar policy above acts. The paper's Tables V–VII are reproduced here; the test months above show what these policies do on other days (the column \"SAC, 13 June\").\n",
        EVALUATION_SEED_BASE + days - 1,
    );
    md.push_str(&demoted(&paper));
    md.push('\n');
    Ok(())
}

/// One row of the baselines table (`BaselineTally` counts the pairs apart).
fn baselines_row(md: &mut String, r: &PairReport) {
    let (Some(opt), Some(da), Some(rule)) = (
        r.get(Solver::Optimum),
        r.get(Solver::DayAhead),
        r.get(Solver::PriceRule),
    ) else {
        return;
    };
    let (o, d, p) = (&opt.summary.mean, &da.summary.mean, &rule.summary.mean);
    let Some(sac) = r.get(Solver::Sac) else {
        let _ = writeln!(
            md,
            "| {} | {} | (no policy) | {:.2} | {:.2} | {:.0} | | | | | | {:.0} |",
            r.region, r.distribution, d.gap_pct, p.gap_pct, o.cost, o.throughput_kwh
        );
        return;
    };
    let s = &sac.summary.mean;
    let _ = writeln!(
        md,
        "| {} | {} | {:.2} | {:.2} | {:.2} | {:.0} | {:.1} | {:.0} % | {:.2} | {:.0} | {:.0} | {:.0} |",
        r.region,
        r.distribution,
        s.gap_pct,
        d.gap_pct,
        p.gap_pct,
        o.cost,
        s.adjusted_cost - d.adjusted_cost,
        100.0 * sac.summary.share_meeting_end_target,
        sac.mean_soc_violations,
        sac.summary.worst.window_excursion_kwh,
        s.throughput_kwh,
        o.throughput_kwh
    );
}

#[derive(Default)]
struct BaselineTally {
    beats_rule: usize,
    within_one: usize,
    pairs_with_sac: usize,
    meets_end: usize,
    /// SAC's shortfall behind the day-ahead schedule in dollars, and the optimum's day, by
    /// region: a percentage of a cheap day (SA's) reads larger than the same dollars on a dear one.
    behind: BTreeMap<String, (Vec<f64>, Vec<f64>)>,
}

impl BaselineTally {
    fn of(reports: &[PairReport]) -> Self {
        let mut tally = Self::default();
        for r in reports {
            let (Some(opt), Some(da), Some(rule), Some(sac)) = (
                r.get(Solver::Optimum),
                r.get(Solver::DayAhead),
                r.get(Solver::PriceRule),
                r.get(Solver::Sac),
            ) else {
                continue;
            };
            let (s, d, p) = (&sac.summary.mean, &da.summary.mean, &rule.summary.mean);
            tally.pairs_with_sac += 1;
            tally.beats_rule += usize::from(s.gap_pct < p.gap_pct);
            tally.within_one += usize::from(s.gap_pct <= d.gap_pct + 1.0);
            tally.meets_end += usize::from(sac.summary.share_meeting_end_target >= 0.95);
            let (shortfalls, days) = tally.behind.entry(r.region.clone()).or_default();
            shortfalls.push(s.adjusted_cost - d.adjusted_cost);
            days.push(opt.summary.mean.cost);
        }
        tally
    }
}

/// SAC against the price rule and the day-ahead schedule, pair by pair.
fn baselines_section(md: &mut String, reports: &[PairReport]) {
    let _ = writeln!(
        md,
        "## SAC against the baselines (mean gap to the optimum, %)\n\n| region | distribution | SAC | day-ahead | price rule | optimum $/day | SAC − day-ahead $/day | SAC end ≥ 0.5 | SAC SOC viol. | SAC worst kWh past window | SAC throughput kWh | optimum throughput kWh |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in reports {
        baselines_row(md, r);
    }
    let BaselineTally {
        beats_rule,
        within_one,
        pairs_with_sac,
        meets_end,
        behind,
    } = BaselineTally::of(reports);
    let _ = writeln!(
        md,
        "\nSAC beats the price rule in {beats_rule} of {pairs_with_sac} pairs, is within 1 percentage point of the day-ahead schedule in {within_one}, and meets the end target on at least 95 % of days in {meets_end}.\n"
    );
    if behind.is_empty() {
        return;
    }
    let by_region: Vec<String> = behind
        .iter()
        .map(|(region, (shortfalls, days))| {
            let (lo, hi) = range(shortfalls.iter().copied());
            let (day_lo, day_hi) = range(days.iter().copied());
            format!("{region} ${lo:.0}–{hi:.0} (the optimum's day: ${day_lo:.0}–{day_hi:.0})")
        })
        .collect();
    let _ = writeln!(
        md,
        "In dollars (adjusted cost, mean per day), SAC is behind the day-ahead schedule by {}. One percentage point is a different sum in each region: it is a share of the optimum's day, which costs least in SA.\n",
        by_region.join(", ")
    );
}

/// The shipped policies' commands, recipes and training figures, from their manifests.
fn training_section(md: &mut String, trained: &[TrainingRow]) {
    if trained.is_empty() {
        return;
    }
    let mut commands: Vec<&str> = trained.iter().map(|r| r.command.as_str()).collect();
    commands.sort_unstable();
    commands.dedup();
    let mut recipes: BTreeMap<&str, usize> = BTreeMap::new();
    for r in trained {
        *recipes.entry(r.recipe.as_str()).or_default() += 1;
    }
    let recipes: Vec<String> = recipes
        .iter()
        .map(|(recipe, n)| format!("{recipe} for {n} of them"))
        .collect();
    let _ = writeln!(
        md,
        "## How the shipped SAC policies were trained\n\nSavings reward, battery action mode (recipe: {}; see \"Recipe\" below), `unc` observation, the SPEC §4.1 settings; the checkpoint kept is the one with the lowest gap on 20 validation days (seeds 900,000 on) among those meeting the end target on ≥ 95 % of them. Commands (from the manifests):\n",
        recipes.join("; ")
    );
    for c in &commands {
        let _ = writeln!(md, "- `{c}`");
    }
    let _ = writeln!(
        md,
        "\n| policy | seed | steps | kept step | wall s | steps/s | validation gap % |\n|---|---|---|---|---|---|---|"
    );
    for r in trained {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {:.1} | {:.0} | {:.2} |",
            r.stem,
            r.seed,
            r.steps,
            r.kept_step,
            r.wall_time_s,
            r.steps_per_second,
            r.validation_gap_pct
        );
    }
    md.push('\n');
}

/// The seed check: the shipped command with another `--seed`.
const SEED_VARIANTS: VariantLabel = VariantLabel {
    column: "seed",
    shipped: |r| r.seed.to_string(),
    variant: |m| m.training.seed.to_string(),
};
const SEEDS_INTRO: &str = "## Seeds: how much of a gap is the training seed's luck\n\nThe same command with `--seed N --out policies/seeds/seedN`, on the same held-out days, beside the shipped policy of the pair.";

/// The recipe check: the shipped command with parts of the recipe taken away.
const RECIPE_VARIANTS: VariantLabel = VariantLabel {
    column: "recipe",
    shipped: |r| r.recipe.clone(),
    variant: recipe_label,
};

fn reward_modes_section(md: &mut String, ablation: &[LabelledSummary]) {
    if ablation.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## Which reward and action mode (NSW, uniform; same SAC settings and seed)\n\n{HEADER}"
    );
    for s in ablation {
        row(md, &s.label, &s.summary);
    }
    let _ = writeln!(
        md,
        "\n![gap by mode](plots/learning_gap_reward_modes.svg)\n![cost by mode](plots/learning_cost_reward_modes.svg)\n"
    );
}

/// The paper's Adam beside SAC and the optimum on the same days, then the paper's claims.
fn adam_section(
    md: &mut String,
    held_out: &HeldOut,
    trained: &[TrainingRow],
    settings: &ReportSettings,
) {
    if held_out.adam_reports.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "## The paper's Adam reference beside SAC and the optimum (uniform, first {} held-out days)\n\n| region | Adam cost $ | Adam gap % | Adam end SOC | Adam s/day | SAC cost $ | SAC gap % | optimum cost $ | paper: SAC / Adam cost | ours: SAC / Adam cost |\n|---|---|---|---|---|---|---|---|---|---|",
        settings.adam_days
    );
    for a in &held_out.adam_reports {
        let get = |s: Solver| a.get(s).map(|s| &s.summary.mean);
        let paper = PAPER_COSTS
            .iter()
            .find(|p| p.0 == a.region)
            .map_or(f64::NAN, |p| p.1 / p.2);
        if let (Some(adam), Some(opt)) = (get(Solver::Adam), get(Solver::Optimum)) {
            let (sac_cost, sac_gap) =
                get(Solver::Sac).map_or((f64::NAN, f64::NAN), |s| (s.cost, s.gap_pct));
            let _ = writeln!(
                md,
                "| {} | {:.2} | {:.2} | {:.3} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
                a.region,
                adam.cost,
                adam.gap_pct,
                adam.soc_end,
                adam.wall_time_s,
                sac_cost,
                sac_gap,
                opt.cost,
                paper,
                sac_cost / adam.cost
            );
        }
    }
    let _ = writeln!(
        md,
        "\nRaw costs hide the end state: a schedule that empties the battery looks cheap. The gap column buys the shortfall back (SPEC §5).\n"
    );
    paper_claims(md, &held_out.adam_reports, &held_out.reports, trained);
}

/// The hand-written record of the recipe experiments (`policies/EXPERIMENTS.md`), verbatim,
/// one heading level down.
fn experiments_section(md: &mut String, policies: &Path) -> Result<()> {
    let path = policies.join("EXPERIMENTS.md");
    if !path.exists() {
        return Ok(());
    }
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    md.push_str(&demoted(&text));
    md.push('\n');
    Ok(())
}

fn every_pair_section(md: &mut String, reports: &[PairReport]) {
    let _ = writeln!(
        md,
        "## Every pair of the paper's setting, every solver (mean and worst over the held-out days)\n"
    );
    for r in reports {
        let _ = writeln!(md, "### {} / {}\n\n{HEADER}", r.region, r.distribution);
        for s in &r.solvers {
            row(md, s.solver.name(), s);
        }
        md.push('\n');
    }
}

fn plots_section(md: &mut String) {
    let _ = writeln!(md, "## Plots of the paper's setting\n");
    for (region, _) in crate::aemo::REGIONS {
        let _ = writeln!(
            md,
            "- {region}: [one day, every solver](plots/day_{region}.svg), [learning curve, gap](plots/learning_gap_{region}.svg), [learning curve, return](plots/learning_return_{region}.svg)"
        );
    }
}

/// What `report.json` holds.
#[derive(Serialize)]
struct ReportFile<'a> {
    adam: &'a [PairReport],
    calendar: &'a [calendar::CalendarRegion],
    calendar_comparison: &'a [calendar_comparison::CalendarPiece],
    calendar_regrets: &'a [regret::RegretRegion],
    command: &'a str,
    comparison: &'a [comparison::ComparisonRow],
    git_commit: String,
    reports: &'a [PairReport],
    reward_modes: &'a [LabelledSummary],
}

pub fn write(
    data: &Path,
    date: &str,
    policies: &Path,
    settings: &ReportSettings,
    command: &str,
) -> Result<()> {
    let inputs = Inputs {
        data,
        date,
        policies,
        settings,
        system: SystemConfig::default(),
        plot_dir: policies.join("plots"),
    };
    let plot_dir = &inputs.plot_dir;
    std::fs::create_dir_all(plot_dir)
        .with_context(|| format!("cannot create {}", plot_dir.display()))?;
    let held_out = held_out(&inputs)?;
    let ablation = reward_modes(&inputs)?;
    let calendar = calendar::calendar_regions(data, policies, &inputs.system)?;
    let calendar_regrets = regret::regret_regions(data, policies, &inputs.system)?;
    let calendar_comparison =
        calendar_comparison::calendar_pieces(data, policies, &calendar, &inputs.system)?;
    let comparison = comparison::comparison_rows(
        data,
        date,
        policies,
        settings.days,
        settings.envelope,
        &held_out.reports,
        &inputs.system,
    )?;

    let mut body = String::new();
    calendar::calendar_section(&mut body, &calendar, policies, plot_dir)?;
    regret::section(&mut body, &calendar_regrets);
    calendar_comparison::section(
        &mut body,
        &calendar_comparison,
        &calendar,
        policies,
        plot_dir,
    )?;
    paper_setting_section(&mut body, &inputs, &held_out, &ablation, &comparison)?;
    experiments_section(&mut body, policies)?;
    every_pair_section(&mut body, &held_out.reports);
    plots_section(&mut body);
    let mut md = String::new();
    header_section(&mut md, command);
    let found = Summary {
        calendar: &calendar,
        calendar_comparison: &calendar_comparison,
        reports: &held_out.reports,
        comparison: &comparison,
    };
    summary_section(&mut md, &found, &body);
    md.push_str(&body);
    std::fs::write(policies.join("REPORT.md"), md)?;
    let file = ReportFile {
        adam: &held_out.adam_reports,
        calendar: &calendar,
        calendar_comparison: &calendar_comparison,
        calendar_regrets: &calendar_regrets,
        command,
        comparison: &comparison,
        git_commit: training::git_commit(),
        reports: &held_out.reports,
        reward_modes: &ablation,
    };
    std::fs::write(
        policies.join("report.json"),
        serde_json::to_string_pretty(&file)? + "\n",
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_contents_link_each_top_section_by_github_s_anchor() {
        let body = "## The calendar: the test months (January–April 2024)\n\
                    ### Training seeds\n\
                    ```\n## not a heading\n```\n\
                    ## Training seeds\n\
                    ## SA's 2 × 128 policy\n";
        assert_eq!(
            section_links(body),
            [
                (
                    "The calendar: the test months (January–April 2024)",
                    "the-calendar-the-test-months-januaryapril-2024"
                ),
                ("Training seeds", "training-seeds-1"),
                ("SA's 2 × 128 policy", "sas-2--128-policy"),
            ]
            .map(|(h, a)| (h.to_string(), a.to_string()))
        );
    }

    #[test]
    fn a_section_moved_down_a_level_keeps_its_code_blocks() {
        let text = "## Seeds\ntext # not a heading\n```\n# a shell comment\n```\n### Runs\n";
        assert_eq!(
            demoted(text),
            "### Seeds\ntext # not a heading\n```\n# a shell comment\n```\n#### Runs\n"
        );
    }
}
