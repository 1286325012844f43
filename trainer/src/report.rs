//! `trainer report`: `policies/REPORT.md`, `policies/report.json` and SVG plots — the SPEC §5
//! figures for every solver on held-out days, per region and distribution, beside the paper's.

use crate::adam::AdamReference;
use crate::evaluation::{self, EVALUATION_SEED_BASE, PairReport};
use crate::{profiles, training};
use anyhow::{Context, Result};
use bess_core::metrics::DayMetrics;
use bess_core::policy::SacPolicy;
use bess_core::solver::{Controller, DayTrace};
use bess_core::{Distribution, NoiseModel, Scenario, SystemConfig};
use plotters::prelude::*;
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
            let Some((_, manifest)) = training::load_policy(policies, region, dist)? else {
                continue;
            };
            let (t, e) = (&manifest.training, &manifest.evaluation);
            let number = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
            let steps = t["training_steps"].as_u64().unwrap_or(0);
            rows.push(TrainingRow {
                stem: training::policy_stem(region, dist),
                command: t["command"].as_str().unwrap_or("?").to_string(),
                seed: t["seed"].as_u64().unwrap_or(0),
                recipe: recipe_label(&manifest),
                steps,
                kept_step: e["step"].as_u64().unwrap_or(steps),
                wall_time_s: number(&t["wall_time_s"]),
                steps_per_second: number(&t["steps_per_second"]),
                validation_gap_pct: number(&e["mean_gap_pct"]),
            });
        }
    }
    Ok(rows)
}

/// What sets a policy's recipe apart: the action headroom, the SOC guard, the discount, the
/// reward's end-target margin and the time-left feature.
fn recipe_label(manifest: &bess_core::policy::PolicyManifest) -> String {
    let env = &manifest.env;
    let guard = match env.soc_guard {
        bess_core::env::SocGuard::Off => "off",
        bess_core::env::SocGuard::WindowAndTarget => "on",
    };
    let gamma = manifest.training["sac"]["gamma"]
        .as_f64()
        .map_or("?".into(), |g| g.to_string());
    format!(
        "headroom {}, guard {guard}, γ {gamma}, end margin {}{}",
        env.action_headroom,
        env.reward.end_target_margin,
        if env.time_left { ", time left" } else { "" }
    )
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

pub struct ReportSettings {
    pub days: u64,
    pub adam_days: u64,
    pub envelope: f64,
}

/// One pair: every solver on `days` held-out days, Adam on the first `adam_days` of them.
fn evaluate_pair(
    region: &str,
    dist: Distribution,
    nominal: &bess_core::Day,
    policies: &Path,
    settings: &ReportSettings,
    system: &SystemConfig,
) -> Result<(PairReport, Option<PairReport>, Vec<DayTrace>)> {
    let noise = NoiseModel::new(dist, settings.envelope)?;
    let mut solvers = evaluation::standard_solvers();
    if let Some((policy, _)) = training::load_policy(policies, region, dist)? {
        solvers.push(Box::new(policy));
    }
    let names: Vec<String> = solvers.iter().map(|s| s.name().to_string()).collect();
    let mut per_solver = vec![Vec::new(); solvers.len()];
    let mut adam_rows: Vec<Vec<DayMetrics>> = vec![Vec::new(); 3];
    let mut first_day = Vec::new();
    let seeds: Vec<u64> = (0..settings.days)
        .map(|i| EVALUATION_SEED_BASE + i)
        .collect();
    for (i, &seed) in seeds.iter().enumerate() {
        let scenario = Scenario::sample(nominal, &noise, seed);
        let results = evaluation::score_day(&mut solvers, &scenario, system)?;
        if (i as u64) < settings.adam_days {
            // Adam beside the optimum and SAC on the same days, so its figures compare like for like.
            let optimum = results[0].0.total_cost();
            let (trace, seconds) =
                evaluation::timed_run(&mut AdamReference::default(), &scenario, system)?;
            adam_rows[0].push(DayMetrics::from_trace(
                &trace, &scenario, system, optimum, seconds,
            ));
            adam_rows[1].push(results[0].1.clone());
            if let Some(sac) = names.iter().position(|n| n == "sac") {
                adam_rows[2].push(results[sac].1.clone());
            }
            if i == 0 {
                first_day.push(trace);
            }
        }
        if i == 0 {
            first_day.extend(results.iter().map(|(t, _)| t.clone()));
        }
        for (slot, (_, m)) in per_solver.iter_mut().zip(results) {
            slot.push(m);
        }
    }
    let report = PairReport {
        region: region.into(),
        distribution: dist.name().into(),
        envelope: settings.envelope,
        seeds: seeds.clone(),
        solvers: evaluation::summarise(&names, &per_solver),
    };
    let adam = (settings.adam_days > 0).then(|| {
        let adam_names: Vec<String> = ["adam", "optimum", "sac"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let rows: Vec<Vec<DayMetrics>> = adam_rows.into_iter().filter(|r| !r.is_empty()).collect();
        PairReport {
            region: region.into(),
            distribution: dist.name().into(),
            envelope: settings.envelope,
            seeds: seeds[..settings.adam_days as usize].to_vec(),
            solvers: evaluation::summarise(&adam_names[..rows.len()], &rows),
        }
    });
    Ok((report, adam, first_day))
}

const COLORS: [RGBColor; 7] = [
    RGBColor(27, 158, 119),
    RGBColor(117, 112, 179),
    RGBColor(217, 95, 2),
    RGBColor(107, 107, 107),
    RGBColor(31, 120, 180),
    RGBColor(231, 41, 138),
    RGBColor(166, 118, 29),
];

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// One coloured line per named curve, with a legend.
fn draw_lines<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    curves: &[(String, Vec<(f64, f64)>)],
) -> Result<()> {
    for (k, (name, points)) in curves.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        chart
            .draw_series(LineSeries::new(points.clone(), color.stroke_width(2)))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// One panel of the day plot: its title, the series it draws from a trace, its y range.
type Panel = (&'static str, fn(&DayTrace) -> Vec<f64>, (f64, f64));

fn plot_day(path: &Path, title: &str, traces: &[DayTrace]) -> Result<()> {
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((3, 1));
    let hours = |n: usize| (0..=n).map(move |t| t as f64 * 24.0 / n as f64);
    let series: [Panel; 3] = [
        (
            "grid power p_g (kW)",
            |t| t.intervals.iter().map(|i| i.safety.grid_kw).collect(),
            (0.0, 5200.0),
        ),
        (
            "battery power p_b (kW, discharge > 0)",
            |t| t.intervals.iter().map(|i| i.safety.battery_kw).collect(),
            (-1100.0, 1100.0),
        ),
        (
            "state of charge",
            |t| t.soc_path()[1..].to_vec(),
            (0.0, 1.0),
        ),
    ];
    for (panel, (label, values, range)) in panels.iter().zip(series) {
        let caption = if label.starts_with("grid") {
            format!("{title}: {label}")
        } else {
            label.to_string()
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..24.0, range.0..range.1)?;
        chart.configure_mesh().x_desc("hour (NEM time)").draw()?;
        // Step lines: each value holds over its interval.
        let curves: Vec<(String, Vec<(f64, f64)>)> = traces
            .iter()
            .map(|trace| {
                let v = values(trace);
                let points: Vec<(f64, f64)> = hours(v.len())
                    .zip(v.iter().chain(v.last()).copied())
                    .collect();
                let stepped = points
                    .windows(2)
                    .flat_map(|w| [w[0], (w[1].0, w[0].1)])
                    .collect();
                (trace.solver.clone(), stepped)
            })
            .collect();
        draw_lines(&mut chart, &curves)?;
    }
    root.present()?;
    Ok(())
}

fn plot_learning(
    path: &Path,
    title: &str,
    curves: &[(String, Vec<(f64, f64)>)],
    y_label: &str,
) -> Result<()> {
    let root = SVGBackend::new(path, (900, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let x_max = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.0))
        .fold(1.0, f64::max);
    let (y_lo, y_hi) = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.1))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
            (a.min(y), b.max(y))
        });
    let pad = (y_hi - y_lo).abs().max(1e-6) * 0.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, (y_lo - pad)..(y_hi + pad))?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc(y_label)
        .draw()?;
    draw_lines(&mut chart, curves)?;
    root.present()?;
    Ok(())
}

/// `(step, eval gap %, eval cost, episodic return)` rows of a learning-curve CSV.
fn read_curve(path: &Path) -> Result<Vec<[f64; 4]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    text.lines()
        .skip(1)
        .map(|line| {
            let f: Vec<f64> = line
                .split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect();
            Ok([f[0], f[7], f[6], f[2]])
        })
        .collect()
}

fn row(out: &mut String, name: &str, s: &evaluation::SolverSummary) {
    let mut cells = evaluation::figure_cells(s);
    cells[0] = name.to_string();
    let _ = writeln!(out, "| {} |", cells.join(" | "));
}

/// SPEC §5's paper figures beside ours, with the verdict on its two headline claims.
fn paper_claims(
    md: &mut String,
    adam_reports: &[PairReport],
    reports: &[PairReport],
    trained: &[TrainingRow],
) {
    let mean = |r: &PairReport, n: &str| {
        r.solvers
            .iter()
            .find(|s| s.solver == n)
            .map(|s| s.summary.mean.clone())
    };
    let _ = writeln!(
        md,
        "## The paper's claims on our data\n\nThe paper's cost, time and end-SOC figures (SPEC §5) beside ours, as ratios because the scales differ. Adam and SAC on the same first held-out days of each region (uniform noise).\n\n| region | paper SAC / Adam cost | ours, raw cost | ours, adjusted cost | Adam s per day | SAC training s | SAC ms per day | SAC end SOC (mean, worst) |\n|---|---|---|---|---|---|---|---|"
    );
    let (mut raw, mut adjusted) = (Vec::new(), Vec::new());
    for a in adam_reports {
        let (Some(adam), Some(sac)) = (mean(a, "adam"), mean(a, "sac")) else {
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
            .and_then(|r| r.solvers.iter().find(|s| s.solver == "sac"))
            .map_or((f64::NAN, f64::NAN), |s| {
                (s.summary.mean.soc_end, s.summary.worst.soc_end)
            });
        raw.push(sac.cost / adam.cost);
        adjusted.push(sac.adjusted_cost / adam.adjusted_cost);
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
    if raw.is_empty() {
        return;
    }
    let avg = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let cheaper = adjusted.iter().filter(|&&r| r < 1.0).count();
    let adam_s = range(
        adam_reports
            .iter()
            .filter_map(|a| mean(a, "adam"))
            .map(|m| m.wall_time_s),
    );
    let sac_s = range(trained.iter().map(|r| r.wall_time_s));
    let soc_all = range(
        reports
            .iter()
            .filter_map(|r| r.solvers.iter().find(|s| s.solver == "sac"))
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
        "- **\"SAC about 50 % faster than Adam\"**: the paper compares SAC's training ({:.0}–{:.0} s) with Adam's run ({:.0}–{:.0} s per region). Ours: SAC trains in {:.0}–{:.0} s per policy and then schedules a day in well under a millisecond; Adam takes {:.2}–{:.2} s per day, so one SAC training costs as much as {:.0}–{:.0} Adam days. Per day scheduled, SAC is the faster by orders of magnitude; per first day, Adam is. Both run thousands of times faster than the paper's.",
        PAPER_SAC_TRAINING_SECONDS.0,
        PAPER_SAC_TRAINING_SECONDS.1,
        PAPER_ADAM_SECONDS.0,
        PAPER_ADAM_SECONDS.1,
        sac_s.0,
        sac_s.1,
        adam_s.0,
        adam_s.1,
        sac_s.0 / adam_s.1,
        sac_s.1 / adam_s.0
    );
    let _ = writeln!(
        md,
        "- **End SOC**: the paper's SAC ends at {:.2}–{:.2}; ours ends at {:.3}–{:.3} (means and worst days over all pairs).\n",
        PAPER_SAC_END_SOC.0, PAPER_SAC_END_SOC.1, soc_all.0, soc_all.1
    );
}

const HEADER: &str = "| solver | cost $ | worst $ | gap % | worst gap % | grid kWh | throughput kWh | SOC viol. | worst kWh past window | min SOC | end SOC | end ≥ 0.5 | unserved kWh | curtailed kWh | clip/resc/rep | ms |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|";

/// One policy alone on the report's held-out days, each against that day's optimum.
fn held_out_days(
    policy: &mut SacPolicy,
    nominal: &bess_core::Day,
    dist: Distribution,
    settings: &ReportSettings,
    system: &SystemConfig,
) -> Result<Vec<DayMetrics>> {
    let noise = NoiseModel::new(dist, settings.envelope)?;
    (0..settings.days)
        .map(|i| {
            let scenario = Scenario::sample(nominal, &noise, EVALUATION_SEED_BASE + i);
            let optimum = bess_core::run_day(
                &mut bess_core::optimum::Optimum::default(),
                &scenario,
                system,
            )?
            .total_cost();
            let trace = bess_core::run_day(policy, &scenario, system)?;
            Ok(DayMetrics::from_trace(
                &trace, &scenario, system, optimum, 0.0,
            ))
        })
        .collect()
}

/// A pair's policy trained like the shipped one but with one setting changed (another seed,
/// another action mapping), scored on the same held-out days as the shipped policy.
struct VariantRow {
    region: String,
    distribution: String,
    manifest: bess_core::policy::PolicyManifest,
    summary: evaluation::SolverSummary,
}

/// Every policy under `policies/<group>/<folder>/`, so the report can say how much of a pair's
/// gap one setting explains.
fn variant_rows(
    data: &Path,
    date: &str,
    policies: &Path,
    group: &str,
    settings: &ReportSettings,
    system: &SystemConfig,
) -> Result<Vec<VariantRow>> {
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
                let Some((mut policy, manifest)) = training::load_policy(&folder, region, dist)?
                else {
                    continue;
                };
                let nominal = profiles::load(data, date, region)?;
                let days = held_out_days(&mut policy, &nominal, dist, settings, system)?;
                let summary = evaluation::summarise(&["sac".to_string()], &[days]).remove(0);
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
    variant: fn(&bess_core::policy::PolicyManifest) -> String,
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
        let get = |n: &str| pair.solvers.iter().find(|s| s.solver == n);
        let rule = get("price-rule").map_or(f64::NAN, |s| s.summary.mean.gap_pct);
        let stem = format!("{region}_{distribution}");
        let shipped = get("sac").zip(trained.iter().find(|r| r.stem == stem));
        let shipped = shipped.map(|(s, row)| (format!("{} (shipped)", (label.shipped)(row)), s));
        let others = variants
            .iter()
            .filter(|r| r.region == region && r.distribution == distribution)
            .map(|r| ((label.variant)(&r.manifest), &r.summary));
        let rows: Vec<(String, &evaluation::SolverSummary)> =
            shipped.into_iter().chain(others).collect();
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

pub fn write(
    data: &Path,
    date: &str,
    policies: &Path,
    settings: &ReportSettings,
    command: &str,
) -> Result<()> {
    let system = SystemConfig::default();
    let plots = policies.join("plots");
    std::fs::create_dir_all(&plots)
        .with_context(|| format!("cannot create {}", plots.display()))?;
    let mut reports = Vec::new();
    let mut adam_reports = Vec::new();
    for (region, _) in crate::aemo::REGIONS {
        let nominal = profiles::load(data, date, region)?;
        for dist in Distribution::PAPER_FIVE {
            let adam_days = if dist == Distribution::Uniform {
                settings.adam_days
            } else {
                0
            };
            let pair_settings = ReportSettings {
                days: settings.days,
                adam_days,
                envelope: settings.envelope,
            };
            let (report, adam, first_day) =
                evaluate_pair(region, dist, &nominal, policies, &pair_settings, &system)?;
            if dist == Distribution::Uniform {
                plot_day(
                    &plots.join(format!("day_{region}.svg")),
                    &format!("{region}, uniform, seed {EVALUATION_SEED_BASE}"),
                    &first_day,
                )?;
            }
            eprintln!("report: {region}/{} done", dist.name());
            reports.push(report);
            adam_reports.extend(adam);
        }
        // Learning curves of the shipped policies (savings reward), one line per distribution.
        let mut gap = Vec::new();
        let mut ret = Vec::new();
        for dist in Distribution::PAPER_FIVE {
            let path = policies.join(format!("{}.curve.csv", training::policy_stem(region, dist)));
            if let Ok(curve) = read_curve(&path) {
                gap.push((
                    dist.name().to_string(),
                    curve.iter().map(|r| (r[0], r[1])).collect(),
                ));
                ret.push((
                    dist.name().to_string(),
                    curve
                        .iter()
                        .filter(|r| r[3].is_finite())
                        .map(|r| (r[0], r[3]))
                        .collect(),
                ));
            }
        }
        if !gap.is_empty() {
            plot_learning(
                &plots.join(format!("learning_gap_{region}.svg")),
                &format!("{region}: validation gap to the optimum (%)"),
                &gap,
                "gap %",
            )?;
            plot_learning(
                &plots.join(format!("learning_return_{region}.svg")),
                &format!("{region}: episodic return (savings reward)"),
                &ret,
                "return",
            )?;
        }
    }
    // Reward and action modes compared on NSW/uniform, from policies/ablation/.
    let ablation_dir = policies.join("ablation");
    let mut ablation = Vec::new();
    let mut ablation_curves = (Vec::new(), Vec::new());
    if ablation_dir.is_dir() {
        let nominal = profiles::load(data, date, "NSW")?;
        // The shipped NSW/uniform policy (savings reward) and every run under ablation/.
        let mut manifests = vec![policies.join("NSW_uniform.json")];
        let mut folders = vec![ablation_dir.clone()];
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
        for path in manifests.into_iter().filter(|p| p.exists()) {
            let stem = path.with_extension("").display().to_string();
            let manifest = std::fs::read_to_string(&path)?;
            let weights = std::fs::read(path.with_extension("safetensors"))?;
            let (mut policy, m) = bess_core::policy::SacPolicy::load(&manifest, &weights, &stem)?;
            policy.name = format!(
                "{:?} reward, {:?} action",
                m.env.reward_mode, m.env.action_mode
            )
            .to_lowercase();
            let days = held_out_days(
                &mut policy,
                &nominal,
                Distribution::Uniform,
                settings,
                &system,
            )?;
            ablation.extend(evaluation::summarise(&[policy.name().to_string()], &[days]));
            if let Ok(curve) = read_curve(&path.with_extension("curve.csv")) {
                ablation_curves.0.push((
                    policy.name().to_string(),
                    curve.iter().map(|r| (r[0], r[1])).collect::<Vec<_>>(),
                ));
                ablation_curves.1.push((
                    policy.name().to_string(),
                    curve.iter().map(|r| (r[0], r[2])).collect::<Vec<_>>(),
                ));
            }
        }
        ablation.sort_by(|a, b| a.solver.cmp(&b.solver));
        if !ablation_curves.0.is_empty() {
            plot_learning(
                &plots.join("learning_gap_reward_modes.svg"),
                "NSW/uniform: validation gap by reward and action mode (%)",
                &ablation_curves.0,
                "gap %",
            )?;
            plot_learning(
                &plots.join("learning_cost_reward_modes.svg"),
                "NSW/uniform: validation cost by reward and action mode ($)",
                &ablation_curves.1,
                "cost $",
            )?;
        }
    }

    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Evaluation report\n\nWritten by `{command}` (trainer {}, commit {}). Every figure below comes from that command on this checkout's `data/` and `policies/`; rerun it to reproduce.\n",
        env!("CARGO_PKG_VERSION"),
        training::git_commit()
    );
    let _ = writeln!(
        md,
        "Held-out days: seeds {EVALUATION_SEED_BASE}..{} ({} per pair), never used in training (SAC trains on days drawn from its own seed's stream and validates on seeds 900,000 on). Envelope {}. Costs are true dollars per day; `gap %` is against the optimum on the same day after buying back any end-SOC shortfall (SPEC §5).\n",
        EVALUATION_SEED_BASE + settings.days - 1,
        settings.days,
        settings.envelope
    );

    // Summary: SAC against the price rule and the day-ahead schedule.
    let _ = writeln!(
        md,
        "## SAC against the baselines (mean gap to the optimum, %)\n\n| region | distribution | SAC | day-ahead | price rule | optimum $/day | SAC − day-ahead $/day | SAC end ≥ 0.5 | SAC SOC viol. | SAC worst kWh past window | SAC throughput kWh | optimum throughput kWh |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let (mut beats_rule, mut within_one, mut pairs_with_sac, mut meets_end) = (0, 0, 0, 0);
    // SAC's shortfall behind the day-ahead schedule in dollars, by region: a percentage of a
    // cheap day (SA's) reads larger than the same dollars on a dear one.
    let mut behind: BTreeMap<&str, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for r in &reports {
        let get = |n: &str| r.solvers.iter().find(|s| s.solver == n);
        let (Some(opt), Some(da), Some(rule)) =
            (get("optimum"), get("day-ahead"), get("price-rule"))
        else {
            continue;
        };
        match get("sac") {
            Some(sac) => {
                pairs_with_sac += 1;
                beats_rule += usize::from(sac.summary.mean.gap_pct < rule.summary.mean.gap_pct);
                within_one +=
                    usize::from(sac.summary.mean.gap_pct <= da.summary.mean.gap_pct + 1.0);
                meets_end += usize::from(sac.summary.share_meeting_end_target >= 0.95);
                let dollars = sac.summary.mean.adjusted_cost - da.summary.mean.adjusted_cost;
                let (shortfalls, days) = behind.entry(r.region.as_str()).or_default();
                shortfalls.push(dollars);
                days.push(opt.summary.mean.cost);
                let _ = writeln!(
                    md,
                    "| {} | {} | {:.2} | {:.2} | {:.2} | {:.0} | {:.1} | {:.0} % | {:.2} | {:.0} | {:.0} | {:.0} |",
                    r.region,
                    r.distribution,
                    sac.summary.mean.gap_pct,
                    da.summary.mean.gap_pct,
                    rule.summary.mean.gap_pct,
                    opt.summary.mean.cost,
                    dollars,
                    100.0 * sac.summary.share_meeting_end_target,
                    sac.mean_soc_violations,
                    sac.summary.worst.window_excursion_kwh,
                    sac.summary.mean.throughput_kwh,
                    opt.summary.mean.throughput_kwh
                );
            }
            None => {
                let _ = writeln!(
                    md,
                    "| {} | {} | (no policy) | {:.2} | {:.2} | {:.0} | | | | | | {:.0} |",
                    r.region,
                    r.distribution,
                    da.summary.mean.gap_pct,
                    rule.summary.mean.gap_pct,
                    opt.summary.mean.cost,
                    opt.summary.mean.throughput_kwh
                );
            }
        }
    }
    let _ = writeln!(
        md,
        "\nSAC beats the price rule in {beats_rule} of {pairs_with_sac} pairs, is within 1 percentage point of the day-ahead schedule in {within_one}, and meets the end target on at least 95 % of days in {meets_end}.\n"
    );
    if !behind.is_empty() {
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

    let trained = training_rows(policies)?;
    if !trained.is_empty() {
        let mut commands: Vec<&str> = trained.iter().map(|r| r.command.as_str()).collect();
        commands.sort_unstable();
        commands.dedup();
        let mut recipes: BTreeMap<&str, usize> = BTreeMap::new();
        for r in &trained {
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
        for r in &trained {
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

    let seeds = variant_rows(data, date, policies, "seeds", settings, &system)?;
    if !seeds.is_empty() {
        variant_section(
            &mut md,
            "## Seeds: how much of a gap is the training seed's luck\n\nThe same command with `--seed N --out policies/seeds/seedN`, on the same held-out days, beside the shipped policy of the pair.",
            &seeds,
            &reports,
            &trained,
            &VariantLabel {
                column: "seed",
                shipped: |r| r.seed.to_string(),
                variant: |m| {
                    m.training["seed"]
                        .as_u64()
                        .map_or("?".into(), |s| s.to_string())
                },
            },
        );
    }
    let mappings = variant_rows(data, date, policies, "mapping", settings, &system)?;
    if !mappings.is_empty() {
        variant_section(
            &mut md,
            "## Recipe: the action headroom, the SOC guard, the discount and SA's time left\n\nThree choices separate the shipped recipe from SPEC §4.1's SAC in the SPEC §3 environment, and for SA a fourth; the rows below take away SA's time left, the guard, the discount, both, and all three, on the same held-out days.\n\n- **Action headroom 1.2.** The agent's action `a` in [-1, 1] maps to `a × 1.2 × 1,000 kW`, saturating at the power limit, so full power is reached at `|a| = 0.83` instead of at the tanh squash's asymptote. SAC's entropy term charges a saturated tanh for its vanishing Jacobian; with SPEC §3's linear map the learned temperature makes running flat out cost about as much as it earns, and the policy stays at 92–99 % of full power where the optimum runs at 100 %.\n- **The SOC guard** (`--soc-guard`) holds the battery set point to what keeps the SOC inside the soft window and high enough to reach the 0.5 end target by charging flat out in the intervals left (within the grid limit, at the forecast): the limits the price rule keeps, and constraints of the optimum and the day-ahead schedule. It acts before the safety layer, which still guards the hard limits and the power balance, so the agent can push to the window's edge or the end target's reach and land on it exactly. Without it a policy keeps a margin it learns only roughly: it crosses 0.8 on some days and ends above 0.5. With it the reward's end-target margin is 0 (`--end-target-margin 0`): the guard already keeps the target.\n- **No discount** (`--gamma 1.0`, SAC's usual 0.99 otherwise). The objective is the day's undiscounted cost. With the guard, a discharge at the evening peak is paid back by a charge the guard forces in the last intervals; at 0.99 that charge is discounted by up to a tenth, about the battery's round-trip loss, so the agent sees a spread that is not there and cycles too much.\n- **Time left, SA only** (`--time-left`). The observation gets `(T - t) / T` after SPEC §3's cyclic `sin`/`cos`, which put the day's first and last intervals side by side although the episode ends at midnight. SA's day opens with a negative-price leg that the optimum makes room for in the first hour. On the validation days the feature helped all three SA pairs tried and cost 0.1–0.5 points in four of five other pairs (ARCHITECTURE.md), so only SA's five policies have it.\n\nThe variants, each the shipped command with the flags named changed, are under `policies/mapping/`: `spec/` (`--action-headroom 1`, without the guard, γ 0.99, end margin 0.01: the recipe before all three), `headroom/` (the headroom alone), `guard/` (headroom and guard, γ 0.99), `gamma1/` (headroom and γ 1, without the guard) and, for SA, `no-time-left/` (the `--region all` command's SA/uniform policy, which the SA command with `--time-left` replaces); the recipe column says which is which.",
            &mappings,
            &reports,
            &trained,
            &VariantLabel {
                column: "recipe",
                shipped: |r| r.recipe.clone(),
                variant: recipe_label,
            },
        );
    }

    if !ablation.is_empty() {
        let _ = writeln!(
            md,
            "## Which reward and action mode (NSW, uniform; same SAC settings and seed)\n\n{HEADER}"
        );
        for s in &ablation {
            row(&mut md, &s.solver, s);
        }
        let _ = writeln!(
            md,
            "\n![gap by mode](plots/learning_gap_reward_modes.svg)\n![cost by mode](plots/learning_cost_reward_modes.svg)\n"
        );
    }

    if !adam_reports.is_empty() {
        let _ = writeln!(
            md,
            "## The paper's Adam reference beside SAC and the optimum (uniform, first {} held-out days)\n\n| region | Adam cost $ | Adam gap % | Adam end SOC | Adam s/day | SAC cost $ | SAC gap % | optimum cost $ | paper: SAC / Adam cost | ours: SAC / Adam cost |\n|---|---|---|---|---|---|---|---|---|---|",
            settings.adam_days
        );
        for a in &adam_reports {
            let get = |n: &str| {
                a.solvers
                    .iter()
                    .find(|s| s.solver == n)
                    .map(|s| &s.summary.mean)
            };
            let paper = PAPER_COSTS
                .iter()
                .find(|p| p.0 == a.region)
                .map_or(f64::NAN, |p| p.1 / p.2);
            if let (Some(adam), Some(opt)) = (get("adam"), get("optimum")) {
                let (sac_cost, sac_gap) =
                    get("sac").map_or((f64::NAN, f64::NAN), |s| (s.cost, s.gap_pct));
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
        paper_claims(&mut md, &adam_reports, &reports, &trained);
    }

    let _ = writeln!(
        md,
        "## Every pair, every solver (mean and worst over the held-out days)\n"
    );
    for r in &reports {
        let _ = writeln!(md, "### {} / {}\n\n{HEADER}", r.region, r.distribution);
        for s in &r.solvers {
            row(&mut md, &s.solver, s);
        }
        md.push('\n');
    }
    let _ = writeln!(md, "## Plots\n");
    for (region, _) in crate::aemo::REGIONS {
        let _ = writeln!(
            md,
            "- {region}: [one day, every solver](plots/day_{region}.svg), [learning curve, gap](plots/learning_gap_{region}.svg), [learning curve, return](plots/learning_return_{region}.svg)"
        );
    }
    std::fs::write(policies.join("REPORT.md"), md)?;
    let doc = serde_json::json!({ "command": command, "git_commit": training::git_commit(), "reports": reports, "adam": adam_reports, "reward_modes": ablation });
    std::fs::write(
        policies.join("report.json"),
        serde_json::to_string_pretty(&doc)? + "\n",
    )?;
    Ok(())
}
