//! `trainer evaluate`: every solver on held-out days of each region and distribution, scored by
//! the core's `Evaluation` (SPEC §5), and the table, JSON and CSV it is written as.

use crate::{profiles, training};
use anyhow::{Context, Result, bail};
use bess_core::evaluation::{Evaluation, ScoredDay, SolverSummary, Tally};
use bess_core::metrics::DayMetrics;
use bess_core::policy::{LateSpikeMembers, PolicySetting};
use bess_core::{Day, Distribution, NoiseModel, Scenario, SystemConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Held-out evaluation days use seeds from here on. Training uses no day seeds at all (SAC draws
/// its days from one ChaCha8 stream seeded by its training seed); validation days are seeds
/// `training::VALIDATION_SEED_BASE` on, fewer than 100,000 of them, so below this.
pub const EVALUATION_SEED_BASE: u64 = 1_000_000;

/// Seconds since the call, for the core's `clock` parameters (the core reads no clock).
pub fn clock() -> impl Fn() -> f64 {
    let start = Instant::now();
    move || start.elapsed().as_secs_f64()
}

/// One region and distribution over its days.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PairReport {
    pub region: String,
    pub distribution: String,
    pub envelope: f64,
    pub seeds: Vec<u64>,
    /// The forecast days scored (`evaluate --dates`); empty for one day's seeds.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub dates: Vec<String>,
    /// The generated tariff laid over the days (`evaluate --tariff-family`); none for the
    /// days' own tariffs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tariff_family: Option<String>,
    pub solvers: Vec<SolverSummary>,
    /// On how many of the days scored an ensemble's late-spike members acted instead of its
    /// day-to-day members; none when the policy has no late-spike members.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub late_spike: Option<LateSpikeDays>,
}

/// The days a policy's late-spike members acted on (`LateSpikeMembers`: their gate reads each
/// day's forecast, so every draw of a date counts alike).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LateSpikeDays {
    /// The gate, as the policy's manifest gives it (`ensemble_late_spike`).
    pub gate: LateSpikeMembers,
    /// The ensemble's actors, both groups.
    pub actors: usize,
    /// Days scored whose forecast opened it.
    pub days: usize,
}

/// The solvers one pair is scored by, and the gate of its policy's late-spike members when it
/// has them, so that its report can say on how many days they acted.
pub struct PairSolvers {
    pub evaluation: Evaluation,
    /// The gate and the ensemble's actor count.
    pub late_spike: Option<(LateSpikeMembers, usize)>,
}

impl PairSolvers {
    /// `evaluation`'s solvers, no late-spike gate among them.
    pub fn without_gate(evaluation: Evaluation) -> Self {
        Self {
            evaluation,
            late_spike: None,
        }
    }

    /// Of `days` scored days of the forecast `day`, how many the late-spike members act on:
    /// all of them when its forecast opens their gate, else (or without a gate) none.
    fn late_spike_share(&self, day: &Day, days: usize) -> usize {
        match self.late_spike {
            Some((gate, _)) if gate.opens(day) => days,
            _ => 0,
        }
    }

    fn late_spike_days(&self, days: usize) -> Option<LateSpikeDays> {
        let to_days = |(gate, actors)| LateSpikeDays { gate, actors, days };
        self.late_spike.map(to_days)
    }
}

impl PairReport {
    pub fn get(&self, solver: bess_core::Solver) -> Option<&SolverSummary> {
        self.solvers.iter().find(|s| s.solver == solver)
    }
}

/// What `evaluate --json` writes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvaluationFile {
    pub system: SystemConfig,
    pub reports: Vec<PairReport>,
}

/// Score `evaluation` on the days `seeds` draw from `nominal` and `noise`. `on_day` sees each
/// day as it is scored (the report keeps some traces; the CLI moves its progress bar).
pub fn score_pair(
    solvers: &mut PairSolvers,
    (region, distribution): (&str, Distribution),
    nominal: &Day,
    noise: &NoiseModel,
    seeds: &[u64],
    system: &SystemConfig,
    on_day: &mut dyn FnMut(usize, &Scenario, &ScoredDay) -> Result<()>,
) -> Result<PairReport> {
    let mut tally = Tally::default();
    let clock = clock();
    for (i, &seed) in seeds.iter().enumerate() {
        let scenario = Scenario::sample(nominal, noise, seed);
        let scored = solvers
            .evaluation
            .score(&scenario, system, &clock)
            .with_context(|| format!("{region}/{} seed {seed}", distribution.name()))?;
        on_day(i, &scenario, &scored)?;
        tally.add(&scored);
    }
    let opened = solvers.late_spike_share(nominal, seeds.len());
    Ok(PairReport {
        region: region.to_string(),
        distribution: distribution.name().to_string(),
        envelope: noise.envelope(),
        seeds: seeds.to_vec(),
        dates: Vec::new(),
        tariff_family: None,
        solvers: tally.summaries(),
        late_spike: solvers.late_spike_days(opened),
    })
}

/// Score `evaluation` on each forecast day of `forecasts`, `draws` realised days each (seeds
/// `seed_base..`): the whole range as one report (its `dates` named), and one per month.
/// `on_day` sees each day as it is scored, with its date.
pub fn score_dates(
    solvers: &mut PairSolvers,
    (region, distribution): (&str, Distribution),
    forecasts: &[(jiff::civil::Date, Day)],
    noise: &NoiseModel,
    (seed_base, draws): (u64, u64),
    system: &SystemConfig,
    on_day: &mut dyn FnMut(jiff::civil::Date, &Scenario, &ScoredDay) -> Result<()>,
) -> Result<(PairReport, BTreeMap<String, PairReport>)> {
    // Each tally with the days the late-spike gate opened on.
    let mut all = (Tally::default(), 0);
    let mut months: BTreeMap<String, (Tally, usize)> = BTreeMap::new();
    let clock = clock();
    let seeds: Vec<u64> = (0..draws).map(|k| seed_base + k).collect();
    for (date, nominal) in forecasts {
        let month = months
            .entry(bess_core::calendar::month_of(*date))
            .or_default();
        for &seed in &seeds {
            let scenario = Scenario::sample(nominal, noise, seed);
            let scored = solvers
                .evaluation
                .score(&scenario, system, &clock)
                .with_context(|| format!("{region}/{} {date} seed {seed}", distribution.name()))?;
            all.0.add(&scored);
            month.0.add(&scored);
            on_day(*date, &scenario, &scored)?;
        }
        let opened = solvers.late_spike_share(nominal, seeds.len());
        all.1 += opened;
        month.1 += opened;
    }
    let report = |dates: Vec<String>, (tally, opened): &(Tally, usize)| PairReport {
        region: region.to_string(),
        distribution: distribution.name().to_string(),
        envelope: noise.envelope(),
        seeds: seeds.clone(),
        dates,
        tariff_family: None,
        solvers: tally.summaries(),
        late_spike: solvers.late_spike_days(*opened),
    };
    let dates = |month: Option<&str>| -> Vec<String> {
        forecasts
            .iter()
            .map(|(d, _)| d.to_string())
            .filter(|d| month.is_none_or(|m| d.starts_with(m)))
            .collect()
    };
    let by_month = months
        .iter()
        .map(|(m, tally)| (m.clone(), report(dates(Some(m)), tally)))
        .collect();
    Ok((report(dates(None), &all), by_month))
}

/// Replace each day's forecast tariff by one of `family` (`TariffFamily::from_name`), drawn
/// from ChaCha8 seeded with `seed_base` plus the day's index in the calendar: the same date
/// gets the same tariff in every region and run.
pub fn lay_tariffs(
    forecasts: &mut [(jiff::civil::Date, Day)],
    family: &str,
    seed_base: u64,
) -> Result<()> {
    let names = || {
        bess_core::tariffs::TariffFamily::ALL
            .map(|f| f.name())
            .join(", ")
    };
    let family = bess_core::tariffs::TariffFamily::from_name(family)
        .with_context(|| format!("--tariff-family `{family}`: not one of {}", names()))?;
    for (date, day) in forecasts {
        // Days before the calendar (a month the user imported) count back from it.
        let index = (*date - bess_core::calendar::FIRST_DAY).get_days();
        family.apply_seeded(day, seed_base.wrapping_add_signed(i64::from(index)));
    }
    Ok(())
}

/// `evaluate --tariff-family all`: SAC's, the price rule's and MPC's mean gap % by region and
/// tariff family, and each family's mean over the regions; the last column is the mean over
/// the families, the one figure to choose a recipe for every tariff by.
pub fn format_families(reports: &[PairReport]) -> String {
    use bess_core::Solver;
    let mut families: Vec<&str> = Vec::new();
    let mut rows: Vec<String> = Vec::new();
    for r in reports {
        let family = r.tariff_family.as_deref().unwrap_or("real");
        if !families.contains(&family) {
            families.push(family);
        }
        let row = format!("{} {}", r.region, r.distribution);
        if !rows.contains(&row) {
            rows.push(row);
        }
    }
    let gap = |r: &PairReport, s: Solver| r.get(s).map_or(f64::NAN, |s| s.summary.mean.gap_pct);
    let solvers = [Solver::Sac, Solver::PriceRule, Solver::Mpc];
    let mut out = format!(
        "mean gap % by tariff family, SAC / price rule / MPC\n{:<16}{}{:>22}\n",
        "",
        families
            .iter()
            .map(|f| format!("{f:>22}"))
            .collect::<String>(),
        "mean of families"
    );
    let cell = |g: [f64; 3]| format!("{:>22}", format!("{:.2} / {:.2} / {:.2}", g[0], g[1], g[2]));
    let mut line = |label: &str, picked: &dyn Fn(&PairReport) -> bool| {
        let mut total = [0.0; 3];
        let mut cells = String::new();
        for family in &families {
            let chosen: Vec<&PairReport> = reports
                .iter()
                .filter(|r| r.tariff_family.as_deref().unwrap_or("real") == *family && picked(r))
                .collect();
            let g = solvers
                .map(|s| chosen.iter().map(|r| gap(r, s)).sum::<f64>() / chosen.len() as f64);
            total = [0, 1, 2].map(|i| total[i] + g[i] / families.len() as f64);
            cells += &cell(g);
        }
        out += &format!("{label:<16}{cells}{}\n", cell(total));
    };
    for row in &rows {
        line(row, &|r: &PairReport| {
            format!("{} {}", r.region, r.distribution) == *row
        });
    }
    if rows.len() > 1 {
        line("all", &|_: &PairReport| true);
    }
    out
}

/// Per month: the optimum's cost a day and every other solver's mean gap, one row a month.
pub fn format_months(months: &BTreeMap<String, PairReport>) -> String {
    let Some(first) = months.values().next() else {
        return String::new();
    };
    let solvers: Vec<bess_core::Solver> = first.solvers.iter().map(|s| s.solver).collect();
    let mut out = format!(
        "{} / {} by month: days, optimum $/day, mean gap % of each solver\n{:<8} {:>4} {:>10}",
        first.region, first.distribution, "month", "days", "optimum $"
    );
    for s in &solvers[1..] {
        out.push_str(&format!(" {:>11}", s.name()));
    }
    out.push('\n');
    for (month, r) in months {
        let cost = r
            .get(bess_core::Solver::Optimum)
            .map_or(f64::NAN, |s| s.summary.mean.cost);
        out.push_str(&format!("{month:<8} {:>4} {cost:>10.2}", r.dates.len()));
        for s in &solvers[1..] {
            let gap = r.get(*s).map_or(f64::NAN, |s| s.summary.mean.gap_pct);
            out.push_str(&format!(" {gap:>11.3}"));
        }
        out.push('\n');
    }
    out
}

/// The standard solvers, the SAC policy that acts for the pair in `setting` where `policies`
/// has one (refused when it was trained for another battery or grid), and Adam when asked for.
pub fn pair_evaluation(
    policies: &Path,
    (region, distribution): (&str, Distribution),
    setting: PolicySetting,
    system: &SystemConfig,
    with_adam: bool,
) -> Result<PairSolvers> {
    let mut evaluation = Evaluation::standard();
    let mut late_spike = None;
    if let Some((policy, manifest)) =
        training::load_policy(policies, region, distribution, setting)?
    {
        if manifest.env.system != *system {
            bail!(
                "{region}/{}: the shipped policy was trained for another battery/grid configuration",
                distribution.name()
            );
        }
        late_spike = manifest
            .ensemble_late_spike
            .map(|gate| (gate, policy.net.actor_count()));
        evaluation.push(Box::new(policy));
    }
    if with_adam {
        evaluation.push(Box::new(crate::adam::AdamReference::default()));
    }
    Ok(PairSolvers {
        evaluation,
        late_spike,
    })
}

/// `evaluate --day FILE`: `solvers` on a realised day given as CSV (its forecast is the day
/// itself).
pub fn evaluate_day_file(
    path: &Path,
    solvers: &mut PairSolvers,
    system: &SystemConfig,
) -> Result<PairReport> {
    let day = profiles::load_day_csv(path)?;
    let scenario = Scenario::from_realised(day);
    let scored = solvers.evaluation.score(&scenario, system, &clock())?;
    let mut tally = Tally::default();
    tally.add(&scored);
    let opened = solvers.late_spike_share(&scenario.nominal, 1);
    Ok(PairReport {
        region: path.display().to_string(),
        distribution: "given".into(),
        envelope: 0.0,
        seeds: vec![],
        dates: Vec::new(),
        tariff_family: None,
        solvers: tally.summaries(),
        late_spike: solvers.late_spike_days(opened),
    })
}

/// Write `--json` and `--csv` outputs, where asked for.
pub fn write_outputs(
    reports: &[PairReport],
    system: &SystemConfig,
    json: Option<&PathBuf>,
    csv: Option<&PathBuf>,
) -> Result<()> {
    if let Some(path) = json {
        let file = EvaluationFile {
            system: system.clone(),
            reports: reports.to_vec(),
        };
        std::fs::write(path, serde_json::to_string_pretty(&file)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = csv {
        std::fs::write(path, csv_rows(reports))
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}

/// The SPEC §5 table for one pair, as plain text.
pub fn format_table(report: &PairReport) -> String {
    // The days the solvers scored (a `--day` file's report has no seeds, and one day).
    let days = report.solvers.first().map_or(0, |s| s.summary.days);
    let range = match (report.dates.first(), report.dates.last()) {
        (Some(first), Some(last)) => format!(" ({first} to {last}, {} a date)", report.seeds.len()),
        _ => String::new(),
    };
    let mut out = format!(
        "{} / {} (envelope {}), {days} day{}{range}\n",
        report.region,
        report.distribution,
        report.envelope,
        if days == 1 { "" } else { "s" }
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
    if let Some(late) = &report.late_spike {
        out.push_str(&late_spike_line(late, days));
    }
    out
}

/// Under the table of a policy with late-spike members: on how many of the `days` they acted.
fn late_spike_line(late: &LateSpikeDays, days: usize) -> String {
    let gate = late.gate;
    format!(
        "sac: its late-spike members (actors {} to {} of the ensemble) acted on {} of {days} day{}, those whose forecast holds a price at least {} $/kWh above the day's median in the last {} h; the day-to-day members on the rest\n",
        gate.first_actor + 1,
        late.actors,
        late.days,
        if days == 1 { "" } else { "s" },
        gate.above_median,
        gate.last_hours,
    )
}

/// The SPEC §5 figures of one solver as text cells, in the order of every table's columns:
/// solver, cost, worst cost, gap, worst gap, grid, throughput, violations, worst excursion
/// past the window (kWh), worst min SOC, end SOC, share meeting the target, unserved,
/// curtailed, interventions, wall time (ms).
pub fn figure_cells(s: &SolverSummary) -> [String; 16] {
    let (m, w) = (&s.summary.mean, &s.summary.worst);
    [
        s.solver.to_string(),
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

/// The figures of `DayMetrics` the CSV outputs carry, in their column order.
const CSV_FIGURES: [&str; 15] = [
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

/// `m`'s figures in `CSV_FIGURES`' order.
fn csv_figures(m: &DayMetrics) -> [f64; 15] {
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
}

/// CSV: one row per pair and solver, mean and worst of every figure.
pub fn csv_rows(reports: &[PairReport]) -> String {
    let mut out = String::from("region,distribution,envelope,days,solver,share_meeting_end_target");
    for f in CSV_FIGURES {
        out.push_str(&format!(",mean_{f},worst_{f}"));
    }
    out.push('\n');
    for r in reports {
        for s in &r.solvers {
            let mut mean = csv_figures(&s.summary.mean);
            mean[5] = s.mean_soc_violations;
            let worst = csv_figures(&s.summary.worst);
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

/// `evaluate --days-csv` and `--intervals-csv`: one row per day, draw and solver, and one per
/// interval of each, so the day behind a mean or a worst figure can be found by its date (the
/// summaries keep no dates) and read move by move.
pub struct DayRows {
    days: Option<String>,
    intervals: Option<String>,
}

impl DayRows {
    /// The columns naming a row's day, the same in both files.
    const KEY: &str = "date,region,distribution,tariff_family,seed,solver";

    /// Rows for the files asked for: per day (`days`), per interval (`intervals`).
    pub fn new(days: bool, intervals: bool) -> Self {
        let days = days.then(|| {
            let figures: String = CSV_FIGURES.iter().map(|f| format!(",{f}")).collect();
            format!("{},meets_end_target{figures}\n", Self::KEY)
        });
        let intervals = intervals.then(|| {
            format!(
                "{},t,forecast_tariff,tariff,required_kw,grid_kw,battery_kw,soc_after,cost\n",
                Self::KEY
            )
        });
        Self { days, intervals }
    }

    /// Every solver of `scored`, the day `scenario` of `date` in `(region, distribution)`
    /// under `family`'s tariff (`real`: the day's own).
    pub fn add(
        &mut self,
        (date, region, distribution, family): (jiff::civil::Date, &str, &str, &str),
        scenario: &Scenario,
        scored: &ScoredDay,
    ) {
        if self.days.is_none() && self.intervals.is_none() {
            return;
        }
        let seed = scenario.seed.map_or(String::new(), |s| s.to_string());
        for run in &scored.runs {
            let key = format!(
                "{date},{region},{distribution},{family},{seed},{}",
                run.solver()
            );
            if let Some(out) = self.days.as_mut() {
                let m = &run.metrics;
                out.push_str(&format!("{key},{}", m.meets_end_target));
                for v in csv_figures(m) {
                    out.push_str(&format!(",{v}"));
                }
                out.push('\n');
            }
            if let Some(out) = self.intervals.as_mut() {
                for i in &run.trace.intervals {
                    let safety = &i.safety;
                    out.push_str(&format!(
                        "{key},{},{},{},{},{},{},{},{}\n",
                        i.t,
                        scenario.nominal.tariff[i.t],
                        i.tariff,
                        safety.required_kw,
                        safety.grid_kw,
                        safety.battery_kw,
                        i.soc_after,
                        i.cost
                    ));
                }
            }
        }
    }

    /// Write the files asked for in `new` to these paths.
    pub fn write(&self, days: Option<&PathBuf>, intervals: Option<&PathBuf>) -> Result<()> {
        for (rows, path) in [(&self.days, days), (&self.intervals, intervals)] {
            if let (Some(rows), Some(path)) = (rows, path) {
                std::fs::write(path, rows)
                    .with_context(|| format!("cannot write {}", path.display()))?;
            }
        }
        Ok(())
    }
}
