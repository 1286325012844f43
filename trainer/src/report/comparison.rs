//! The report's algorithm comparison (the paper's Fig. 9 question: was SAC the right pick?):
//! every policy of `policies/comparison/` (`trainer sweep`: five algorithms × five regions ×
//! three seeds on the paper's day) on the report's held-out days, against the optimum and the
//! price rule, with the learning curves against environment steps and against wall time.

use super::plots;
use crate::evaluation::{EVALUATION_SEED_BASE, PairReport, clock};
use crate::{profiles, sweep};
use anyhow::Result;
use bess_core::evaluation::score_against;
use bess_core::metrics::DayMetrics;
use bess_core::policy::Algorithm;
use bess_core::{Distribution, Evaluation, NoiseModel, Scenario, Solver, SystemConfig};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// One piece of the sweep on the held-out days (uniform noise).
#[derive(Clone, Debug, Serialize)]
pub struct ComparisonRow {
    pub algorithm: Algorithm,
    pub region: String,
    pub seed: u64,
    pub mean_gap_pct: f64,
    pub worst_gap_pct: f64,
    pub price_rule_gap_pct: f64,
    pub end_target_share: f64,
    pub mean_soc_violations: f64,
    pub validation_gap_pct: f64,
    pub wall_time_s: f64,
    pub steps_per_second: f64,
}

/// Every piece of the sweep's index scored on `days` held-out days of its region (uniform noise
/// at `envelope`), each day's optimum solved once for all pieces. `reports` gives the price
/// rule's gap on the same days. Empty when there is no sweep.
pub fn comparison_rows(
    data: &Path,
    date: &str,
    policies: &Path,
    days: u64,
    envelope: f64,
    reports: &[PairReport],
    system: &SystemConfig,
) -> Result<Vec<ComparisonRow>> {
    let dir = policies.join(sweep::COMPARISON_DIR);
    if !dir.join(sweep::INDEX_FILE).exists() {
        return Ok(Vec::new());
    }
    let index = sweep::read_index(&dir)?;
    let noise = NoiseModel::new(Distribution::Uniform, envelope)?;
    let timer = clock();
    let mut rows = Vec::new();
    let regions: Vec<String> = index.iter().map(|r| r.piece.region.clone()).collect();
    for region in regions.iter().collect::<std::collections::BTreeSet<_>>() {
        let nominal = profiles::load(data, date, region)?;
        let mut optimum = Evaluation::default();
        let scenarios: Vec<(Scenario, f64)> = (0..days)
            .map(|i| {
                let s = Scenario::sample(&nominal, &noise, EVALUATION_SEED_BASE + i);
                let best = optimum.score(&s, system, &timer)?.optimum_cost;
                Ok((s, best))
            })
            .collect::<Result<_>>()?;
        let rule = reports
            .iter()
            .find(|r| r.region == *region && r.distribution == Distribution::Uniform.name())
            .and_then(|r| r.get(Solver::PriceRule))
            .map_or(f64::NAN, |s| s.summary.mean.gap_pct);
        for entry in index.iter().filter(|r| r.piece.region == *region) {
            let (mut policy, _) = entry.load_policy(&dir)?;
            let metrics: Vec<DayMetrics> = scenarios
                .iter()
                .map(|(s, best)| Ok(score_against(&mut policy, s, system, *best, &timer)?.metrics))
                .collect::<Result<_>>()?;
            rows.push(row(entry, &metrics, rule));
        }
    }
    Ok(rows)
}

fn row(entry: &sweep::IndexRow, days: &[DayMetrics], rule: f64) -> ComparisonRow {
    let n = days.len().max(1) as f64;
    let mean = |f: &dyn Fn(&DayMetrics) -> f64| days.iter().map(f).sum::<f64>() / n;
    ComparisonRow {
        algorithm: entry.piece.algorithm,
        region: entry.piece.region.clone(),
        seed: entry.piece.seed,
        mean_gap_pct: mean(&|d| d.gap_pct),
        worst_gap_pct: days
            .iter()
            .map(|d| d.gap_pct)
            .fold(f64::NEG_INFINITY, f64::max),
        price_rule_gap_pct: rule,
        end_target_share: mean(&|d| f64::from(u8::from(d.meets_end_target))),
        mean_soc_violations: mean(&|d| d.soc_violations as f64),
        validation_gap_pct: entry.validation_gap_pct,
        wall_time_s: entry.wall_time_s,
        steps_per_second: entry.steps_per_second,
    }
}

pub(super) fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n.max(1) as f64
}

pub(super) fn spread(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

/// The comparison's section: the command, a table per algorithm, one per region, the plots.
pub fn comparison_section(
    md: &mut String,
    rows: &[ComparisonRow],
    days: u64,
    policies: &Path,
    plot_dir: &Path,
) -> Result<()> {
    if rows.is_empty() {
        return Ok(());
    }
    let dir = policies.join(sweep::COMPARISON_DIR);
    let index = sweep::read_index(&dir)?;
    let first = &index[0];
    let manifest = std::fs::read_to_string(
        dir.join(&first.path)
            .join(format!("{}.json", first.piece.stem())),
    )?;
    let recorded = serde_json::from_str::<serde_json::Value>(&manifest)?["training"]["command"]
        .as_str()
        .unwrap_or("")
        .to_string();
    let command = sweep_command(&recorded, "policies");
    let algorithms: Vec<Algorithm> = Algorithm::ALL
        .into_iter()
        .filter(|a| rows.iter().any(|r| r.algorithm == *a))
        .collect();
    let _ = writeln!(
        md,
        "## The algorithm comparison: SAC, DDPG, TD3, PPO and A2C (the paper's Fig. 9)\n\n\
         Every algorithm in the paper's setting — one day per region (13 June 2023), uniform noise, the shipped SAC recipe's environment (action headroom 1.2, the SOC guard, no end margin, γ = 1) — for 60,000 environment steps, three seeds each, the checkpoint chosen on the 20 validation days; then scored here on the {} held-out days of the tables above. Settings: the paper's Table III where it applies (2 × 64, learning rate 5e-4, buffer 10,000, learning starts 500), Stable-Baselines3's defaults otherwise, each written into its manifest; SAC alone keeps its recipe's linear learning-rate decay. A2C deviates from SB3 in two settings (Adam, normalised advantages): with SB3's own it did not learn at all (`policies/EXPERIMENTS.md`, run A0). What favours SAC: the environment's settings were chosen for SAC on its validation days (`policies/EXPERIMENTS.md`), and the others were not tuned at all beyond A2C's two settings; what favours the others: nothing here was tuned on the held-out days, and PPO and A2C see eight days at once. Made by\n\n`{command}`\n\nas `--shard 0/2` and `--shard 1/2` side by side on this machine's two cores (each manifest records its shard's command line), then the same with `--merge`; the training times are with the two shards side by side, and A2C's pieces were retrained alone after its settings changed (run A0). `scripts/cluster/` runs the same sweep as a Slurm array or a Kubernetes Indexed Job.\n",
        days
    );
    let _ = writeln!(
        md,
        "| algorithm | held-out gap % (mean of 15) | per region and seed, best–worst % | below the rule (of 15) | end ≥ 0.5 | SOC viol. | training s (mean) | steps/s (mean) |\n|---|---|---|---|---|---|---|---|"
    );
    for &a in &algorithms {
        let mine: Vec<&ComparisonRow> = rows.iter().filter(|r| r.algorithm == a).collect();
        let (lo, hi) = spread(mine.iter().map(|r| r.mean_gap_pct));
        let below = mine
            .iter()
            .filter(|r| r.mean_gap_pct < r.price_rule_gap_pct)
            .count();
        let _ = writeln!(
            md,
            "| {} | {:.2} | {lo:.2}–{hi:.2} | {below} | {:.0} % | {:.2} | {:.1} | {:.0} |",
            a.label(),
            mean(mine.iter().map(|r| r.mean_gap_pct)),
            100.0 * mean(mine.iter().map(|r| r.end_target_share)),
            mean(mine.iter().map(|r| r.mean_soc_violations)),
            mean(mine.iter().map(|r| r.wall_time_s)),
            mean(mine.iter().map(|r| r.steps_per_second)),
        );
    }
    let _ = writeln!(
        md,
        "\nRanked by the mean held-out gap: {}. {}\n",
        verdict(rows),
        sac_standing(rows)
    );
    region_table(md, rows, &algorithms);
    learning_plots(md, &index, &dir, plot_dir)?;
    Ok(())
}

/// Region by algorithm: the mean over seeds and the seeds' spread, with the rule beside.
fn region_table(md: &mut String, rows: &[ComparisonRow], algorithms: &[Algorithm]) {
    let _ = write!(
        md,
        "\nHeld-out gap % by region: mean of the three seeds (best–worst seed).\n\n| region | price rule |"
    );
    for a in algorithms {
        let _ = write!(md, " {} |", a.label());
    }
    let _ = write!(md, "\n|---|---|{}\n", "---|".repeat(algorithms.len()));
    let regions: std::collections::BTreeSet<&str> =
        rows.iter().map(|r| r.region.as_str()).collect();
    for region in regions {
        let here: Vec<&ComparisonRow> = rows.iter().filter(|r| r.region == region).collect();
        let _ = write!(md, "| {region} | {:.2} |", here[0].price_rule_gap_pct);
        for &a in algorithms {
            let seeds: Vec<f64> = here
                .iter()
                .filter(|r| r.algorithm == a)
                .map(|r| r.mean_gap_pct)
                .collect();
            let (lo, hi) = spread(seeds.iter().copied());
            let _ = write!(
                md,
                " {:.2} ({lo:.2}–{hi:.2}) |",
                mean(seeds.iter().copied())
            );
        }
        md.push('\n');
    }
}

/// One algorithm's curves (its seeds) at point `k`: the mean, best and worst of `f`.
fn across_seeds(
    curves: &[Vec<crate::agent::CurvePoint>],
    k: usize,
    f: &dyn Fn(&crate::agent::CurvePoint) -> f64,
) -> (f64, f64, f64) {
    let values: Vec<f64> = curves.iter().filter_map(|c| c.get(k)).map(f).collect();
    let (lo, hi) = spread(values.iter().copied());
    (mean(values.into_iter()), lo, hi)
}

/// A plot's curves and, under each, the seeds' range.
#[derive(Default)]
pub(super) struct Panel {
    pub(super) curves: Vec<(String, Vec<(f64, f64)>)>,
    pub(super) bands: Vec<plots::Band>,
}

impl Panel {
    /// Add `label`'s mean curve of `y` against `x`, over the seeds' range of `y`.
    pub(super) fn add(
        &mut self,
        label: &str,
        curves: &[Vec<crate::agent::CurvePoint>],
        x: &dyn Fn(&crate::agent::CurvePoint) -> f64,
        y: &dyn Fn(&crate::agent::CurvePoint) -> f64,
    ) {
        let (mut line, mut band) = (Vec::new(), Vec::new());
        for k in 0..curves[0].len() {
            let (xm, ..) = across_seeds(curves, k, x);
            let (ym, lo, hi) = across_seeds(curves, k, y);
            if ym.is_finite() {
                line.push((xm, ym));
                band.push((xm, lo, hi));
            }
        }
        self.curves.push((label.to_string(), line));
        self.bands.push(band);
    }
}

/// Per region: each algorithm's validation gap against environment steps and against wall
/// time, and its training episodes' return: the mean of its seeds over their range.
fn learning_plots(
    md: &mut String,
    index: &[sweep::IndexRow],
    dir: &Path,
    plot_dir: &Path,
) -> Result<()> {
    let regions: std::collections::BTreeSet<&str> =
        index.iter().map(|r| r.piece.region.as_str()).collect();
    let _ = writeln!(
        md,
        "\nLearning curves, the mean of the three seeds over the shaded range of their best and worst: the validation gap against environment steps and against each run's own clock, and the training episodes' return (the savings reward: what the battery saved against grid only, less the penalties, scaled):\n"
    );
    for region in regions {
        let (mut by_step, mut by_time, mut returns) =
            (Panel::default(), Panel::default(), Panel::default());
        for a in Algorithm::ALL {
            let mut curves = Vec::new();
            for entry in index
                .iter()
                .filter(|r| r.piece.region == region && r.piece.algorithm == a)
            {
                curves.push(entry.curve(dir)?);
            }
            if curves.is_empty() {
                continue;
            }
            let steps = |p: &crate::agent::CurvePoint| p.step as f64;
            let seconds = |p: &crate::agent::CurvePoint| p.step as f64 / p.steps_per_second;
            let gap = |p: &crate::agent::CurvePoint| p.eval_gap_pct;
            by_step.add(a.label(), &curves, &steps, &gap);
            by_time.add(a.label(), &curves, &seconds, &gap);
            returns.add(a.label(), &curves, &steps, &|p| p.episodic_return);
        }
        let plot = |name: &str, title: &str, panel: &Panel, x: &str, y: &str| {
            plots::plot_bands(
                &plot_dir.join(format!("algorithms_{name}_{region}.svg")),
                &format!("{region}: {title}"),
                &panel.curves,
                &panel.bands,
                x,
                y,
            )
        };
        plot(
            "steps",
            "validation gap (%) against environment steps",
            &by_step,
            "environment steps",
            "gap %",
        )?;
        plot(
            "time",
            "validation gap (%) against wall time",
            &by_time,
            "seconds",
            "gap %",
        )?;
        plot(
            "return",
            "training episodes' return against environment steps",
            &returns,
            "environment steps",
            "return",
        )?;
        let _ = writeln!(
            md,
            "- {region}: gap [against steps](plots/algorithms_steps_{region}.svg), [against wall time](plots/algorithms_time_{region}.svg); [training episodes' return](plots/algorithms_return_{region}.svg)"
        );
    }
    md.push('\n');
    Ok(())
}

/// A recorded shard's command as the sweep's own: without `--shard I/N` and `--resume` (which
/// change who trains a piece, not what it is), into `out`.
pub(super) fn sweep_command(recorded: &str, out_dir: &str) -> String {
    let mut words = recorded.split_whitespace();
    let mut out = Vec::new();
    while let Some(word) = words.next() {
        match word {
            "--shard" => {
                words.next();
            }
            "--resume" => {}
            "--out" => {
                words.next();
                out.extend(["--out", out_dir]);
            }
            _ => out.push(word),
        }
    }
    out.join(" ")
}

/// SAC's place among the five, and against the best other, from the figures.
pub(super) fn sac_standing(rows: &[ComparisonRow]) -> String {
    let gap = |a: Algorithm| {
        mean(
            rows.iter()
                .filter(|r| r.algorithm == a)
                .map(|r| r.mean_gap_pct),
        )
    };
    let sac = gap(Algorithm::Sac);
    let best_other = Algorithm::ALL
        .into_iter()
        .filter(|a| *a != Algorithm::Sac && rows.iter().any(|r| r.algorithm == *a))
        .min_by(|a, b| gap(*a).total_cmp(&gap(*b)));
    let Some(other) = best_other else {
        return String::new();
    };
    let wins = rows
        .iter()
        .filter(|r| r.algorithm == Algorithm::Sac)
        .filter(|s| {
            rows.iter()
                .find(|o| o.algorithm == other && o.region == s.region && o.seed == s.seed)
                .is_some_and(|o| s.mean_gap_pct < o.mean_gap_pct)
        })
        .count();
    let pick = if sac < gap(other) {
        "The paper's pick holds in its own setting"
    } else {
        "The paper's pick does not hold in its own setting"
    };
    format!(
        "{pick}: SAC against the best of the others, {}, {sac:.2} % against {:.2} %, lower in {wins} of 15 region-seeds.",
        other.label(),
        gap(other)
    )
}

/// What the table says of the paper's choice, from the figures themselves.
pub fn verdict(rows: &[ComparisonRow]) -> String {
    let mut by_algorithm: BTreeMap<Algorithm, f64> = BTreeMap::new();
    for a in Algorithm::ALL {
        let gaps: Vec<f64> = rows
            .iter()
            .filter(|r| r.algorithm == a)
            .map(|r| r.mean_gap_pct)
            .collect();
        if !gaps.is_empty() {
            by_algorithm.insert(a, mean(gaps.into_iter()));
        }
    }
    ranking(by_algorithm.into_iter().collect(), " %")
}

/// `scores` lowest first, as "A 1.00 % < B 2.00 %" (with `unit` " %").
pub(super) fn ranking(mut scores: Vec<(Algorithm, f64)>, unit: &str) -> String {
    scores.sort_by(|a, b| a.1.total_cmp(&b.1));
    scores
        .iter()
        .map(|(a, v)| format!("{} {v:.2}{unit}", a.label()))
        .collect::<Vec<_>>()
        .join(" < ")
}

/// The paper's Fig. 10 beside ours: the entropy feature (SPEC §2: ten equal-width bins between
/// the day's own min and max of its 48 noise draws, bits) per distribution and variable, the
/// mean over `days` held-out days of `region`'s profile.
pub fn entropy_section(
    md: &mut String,
    data: &Path,
    date: &str,
    region: &str,
    days: u64,
    envelope: f64,
) -> Result<()> {
    let nominal = profiles::load(data, date, region)?;
    let _ = writeln!(
        md,
        "### The entropy feature per distribution (the paper's Fig. 10)\n\n\
         Mean over {days} held-out days of {region} (bits; the paper's eq. (15)). The paper's figure gives PV 0.78 under the exponential noise up to 1.18 under the log-normal.\n\n\
         | distribution | demand | PV | tariff | battery cost |\n|---|---|---|---|---|"
    );
    let mut pv = BTreeMap::new();
    for dist in Distribution::PAPER_FIVE {
        let noise = NoiseModel::new(dist, envelope)?;
        let mut sums = [0.0; 4];
        for i in 0..days {
            let s = Scenario::sample(&nominal, &noise, EVALUATION_SEED_BASE + i);
            for (sum, h) in sums.iter_mut().zip(s.entropy_bits) {
                *sum += h;
            }
        }
        let mean = sums.map(|h| h / days.max(1) as f64);
        pv.insert(dist.name(), mean[1]);
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} |",
            dist.name(),
            mean[0],
            mean[1],
            mean[2],
            mean[3]
        );
    }
    let (exp, log) = (pv["exponential"], pv["lognormal"]);
    let order = if exp < log {
        "as in the paper's"
    } else {
        "unlike the paper's"
    };
    let _ = writeln!(
        md,
        "\nWhere they agree: the exponential noise, the most skewed, has the lowest entropy and the log-normal (σ 0.1, nearly symmetric) sits near the normal, so PV's exponential entropy is below its log-normal one, {order} ({exp:.2} against {log:.2} bits). Where they differ, and why: ours are two to three times the paper's and alike across the four variables. Each variable's 48 draws are independent and identically distributed and the ten bins span the day's own range, so the feature measures the shape of the noise distribution, the same for every variable, and is bounded by log2(10) = 3.32 bits; PV is no exception because its noise is drawn for every interval, night included. The paper's values differ between variables and lie far below that bound, so it binned something else — most likely the realised values rather than the draws (PV's night zeros would crowd one bin and lower PV's entropy most), or it used fixed bins or another logarithm; its text does not say. SPEC §2 defines the feature on the draws, as here.\n"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::sweep_command;

    #[test]
    fn a_shards_command_reads_as_the_sweeps_own() {
        let recorded = "trainer sweep --region all --seeds 1..3 --out /tmp/x --shard 1/2 --resume --steps 60000";
        assert_eq!(
            sweep_command(recorded, "policies/calendar"),
            "trainer sweep --region all --seeds 1..3 --out policies/calendar --steps 60000"
        );
    }
}
