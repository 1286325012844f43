//! `trainer bench`: throughput and latency figures for BENCHMARKS.md. Ratios are only
//! meaningful between figures of one run (these machines are noisy).

use crate::adam::{self, AdamSettings};
use crate::sac::{self, SacConfig};
use crate::{profiles, training};

use anyhow::Result;
use bess_core::env::{ActionMode, EnvConfig, Environment, ObsMode, RewardMode};
use bess_core::optimum;
use bess_core::{Day, Distribution, NoiseModel, SystemConfig};
use clap::Args;
use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct BenchArgs {
    #[arg(long, default_value_os_t = profiles::default_data_dir())]
    data: PathBuf,
    #[arg(long, default_value = profiles::DEFAULT_DATE)]
    date: String,
    /// Folder of the shipped policies, whose NSW/uniform manifest gives the shipped recipe's
    /// environment.
    #[arg(long, default_value_os_t = profiles::default_policies_dir())]
    policies: PathBuf,
    /// Region whose profile is used.
    #[arg(long, default_value = "NSW")]
    region: String,
    /// Environment steps per mode.
    #[arg(long, default_value_t = 20_000_000)]
    env_steps: u64,
    /// Optimum solves (each a different seeded day).
    #[arg(long, default_value_t = 200)]
    solves: u64,
    /// SAC training steps (SPEC §4.1 settings, warm-up included) for the throughput figure.
    #[arg(long, default_value_t = 10_000)]
    sac_steps: u64,
    /// Adam reference days per region (uniform noise, seeds 1..=N), every region.
    #[arg(long, default_value_t = 5)]
    adam_days: u64,
    /// Which parts to run (default: all), e.g. `--only optimum,calendar`.
    #[arg(long, value_enum, value_delimiter = ',')]
    only: Vec<Section>,
}

/// The parts of `bench`, each printing its own lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Section {
    Environment,
    Sac,
    Adam,
    Optimum,
    Calendar,
}

fn percentile_ms(samples: &mut [f64], q: f64) -> f64 {
    samples.sort_by(f64::total_cmp);
    1e3 * samples[((samples.len() - 1) as f64 * q).round() as usize]
}

pub fn run(args: BenchArgs) -> Result<()> {
    let profile = profiles::load(&args.data, &args.date, &args.region)?;
    println!("bench: region {} {}, one thread", args.region, args.date);
    let wanted = |section| args.only.is_empty() || args.only.contains(&section);
    if wanted(Section::Environment) {
        environment(&args, &profile)?;
    }
    if wanted(Section::Sac) {
        sac_training(&args, &profile)?;
    }
    if wanted(Section::Adam) {
        adam_reference(&args)?;
    }
    if wanted(Section::Optimum) {
        optimum(&args, &profile)?;
    }
    if wanted(Section::Calendar) {
        calendar_optimum(&args)?;
    }
    Ok(())
}

/// The optimum on every day of the calendar (the forecast days, five regions): median, p99
/// and worst solve time, how many needed binaries, and the slowest day.
fn calendar_optimum(args: &BenchArgs) -> Result<()> {
    let system = SystemConfig::default();
    let days = profiles::Days::new(&args.data);
    let mut times = Vec::new();
    let (mut with_binaries, mut slowest) = (0, (0.0, String::new()));
    let dates = bess_core::calendar::days_between(
        bess_core::calendar::FIRST_DAY,
        bess_core::calendar::LAST_DAY,
    );
    for (region, _) in crate::aemo::REGIONS {
        for date in &dates {
            let Ok(day) = days.day(region, &date.to_string()) else {
                continue; // left out at import
            };
            let start = Instant::now();
            let solution = optimum::solve(&system, &day)?;
            let seconds = start.elapsed().as_secs_f64();
            with_binaries += usize::from(solution.schedule.report.nonconvex_intervals > 0);
            if seconds > slowest.0 {
                slowest = (seconds, format!("{region} {date}"));
            }
            times.push(seconds);
        }
    }
    if times.is_empty() {
        println!(
            "(no calendar in {}: the calendar figure is not measured)",
            args.data.display()
        );
        return Ok(());
    }
    println!(
        "optimum on every calendar day ({} region-days, forecast): median {:.2} ms, p99 {:.2} ms, worst {:.2} ms ({}), {with_binaries} needed binaries",
        times.len(),
        percentile_ms(&mut times, 0.5),
        percentile_ms(&mut times, 0.99),
        1e3 * slowest.0,
        slowest.1
    );
    Ok(())
}

/// Environment steps/s in the SPEC's two pairings of modes and the shipped recipe's.
fn environment(args: &BenchArgs, profile: &Day) -> Result<()> {
    // The SPEC's two pairings of modes, and the environment the shipped NSW/uniform policy was
    // trained in, as its manifest records it (savings reward, headroom, SOC guard; its guard
    // works out the forecast's charge reach once a day).
    let spec_modes = |action_mode, reward_mode| EnvConfig {
        action_mode,
        reward_mode,
        obs_mode: ObsMode::Unc,
        ..EnvConfig::default()
    };
    let mut configs = vec![
        (spec_modes(ActionMode::Battery, RewardMode::Linear), ""),
        (spec_modes(ActionMode::Paper, RewardMode::Paper), ""),
    ];
    match training::load_policy(&args.policies, "NSW", Distribution::Uniform)? {
        Some((_, manifest)) => configs.push((manifest.env, ", the shipped NSW/uniform recipe")),
        None => println!(
            "(no shipped NSW/uniform policy in {}: its environment is not measured)",
            args.policies.display()
        ),
    }
    for (config, label) in configs {
        let (action_mode, reward_mode) = (config.action_mode, config.reward_mode);
        let mut env = Environment::new(
            config,
            profile.clone(),
            NoiseModel::new(Distribution::Uniform, 0.1)?,
        )?;
        env.reset(Some(0));
        // A cheap deterministic action sequence that exercises clip, rescale and repair.
        let mut a = 0.37_f64;
        let mut reward_sum = 0.0;
        let start = Instant::now();
        for _ in 0..args.env_steps {
            a = if a > 0.9 { a - 1.8 } else { a + 0.113 };
            let action = [a, -a];
            let step = env.step(&action[..env.action_len()])?;
            reward_sum += step.reward;
            if step.terminated {
                env.reset(None);
            }
        }
        let seconds = start.elapsed().as_secs_f64();
        black_box(reward_sum);
        println!(
            "env {:?}/{:?}{label}: {:.2} M steps/s ({} steps incl. a reset every 48, {:.2} s)",
            action_mode,
            reward_mode,
            args.env_steps as f64 / seconds / 1e6,
            args.env_steps,
            seconds
        );
    }

    Ok(())
}

/// SAC training throughput: what `train-sac` does per step, without the validation days.
fn sac_training(args: &BenchArgs, profile: &Day) -> Result<()> {
    let sac = SacConfig {
        total_timesteps: args.sac_steps,
        ..SacConfig::default()
    };
    let start = Instant::now();
    let (agent, _) = sac::train(
        sac.clone(),
        EnvConfig::default(),
        profile.clone(),
        NoiseModel::new(Distribution::Uniform, 0.1)?,
        args.sac_steps,
        &mut |_| Ok((f64::NAN, f64::NAN, f64::NAN)),
        &mut |_, _| {},
    )?;
    let seconds = start.elapsed().as_secs_f64();
    black_box(agent.parameter_count());
    println!(
        "SAC training: {:.0} env steps/s, one gradient step each from step {} on, batch {} ({} steps, {:.1} s)",
        args.sac_steps as f64 / seconds,
        sac.learning_starts,
        sac.batch_size,
        args.sac_steps,
        seconds
    );

    Ok(())
}

/// The Adam reference: the whole of Algorithm 1 on one realised day, each region's seeds 1..=N
/// (the shipped Adam days are seeds 1..5).
fn adam_reference(args: &BenchArgs) -> Result<()> {
    let system = SystemConfig::default();
    let noise = NoiseModel::new(Distribution::Uniform, 0.1)?;
    let mut adam_times = Vec::new();
    for (region, _) in crate::aemo::REGIONS {
        let base = profiles::load(&args.data, &args.date, region)?;
        for seed in 1..=args.adam_days {
            let day = bess_core::Scenario::sample(&base, &noise, seed).realised;
            let start = Instant::now();
            let solution = adam::solve(&AdamSettings::default(), &system, &day)?;
            adam_times.push(start.elapsed().as_secs_f64());
            black_box(solution);
        }
    }
    if !adam_times.is_empty() {
        let over = adam_times.iter().filter(|&&s| s > 1.0).count();
        let n = adam_times.len();
        println!(
            "Adam reference, one 48-interval day, {n} days (5 regions, uniform): median {:.2} s, max {:.2} s, {over} over 1 s",
            percentile_ms(&mut adam_times, 0.5) / 1e3,
            percentile_ms(&mut adam_times, 1.0) / 1e3,
        );
    }

    Ok(())
}

/// The optimum's solve times (LP, the MILP stress case), how often binaries are needed, and
/// a whole day scored through `Evaluation`.
fn optimum(args: &BenchArgs, profile: &Day) -> Result<()> {
    let system = SystemConfig::default();
    let noise = NoiseModel::new(Distribution::Uniform, 0.1)?;
    let mut times = Vec::new();
    for seed in 0..args.solves {
        let day = bess_core::Scenario::sample(profile, &noise, seed).realised;
        let start = Instant::now();
        let solution = optimum::solve(&system, &day)?;
        times.push(start.elapsed().as_secs_f64());
        black_box(solution);
    }
    println!(
        "optimum LP, 48 intervals, {} days: median {:.2} ms, p90 {:.2} ms",
        args.solves,
        percentile_ms(&mut times, 0.5),
        percentile_ms(&mut times, 0.9)
    );

    // Scoring a day, as `evaluate`, the report and the page do it: `Evaluation::standard`
    // (optimum, day-ahead, price rule, grid only), each planned and rolled out.
    let mut evaluation = bess_core::Evaluation::standard();
    let mut day_times = Vec::new();
    for seed in 0..args.solves.min(100) {
        let scenario = bess_core::Scenario::sample(profile, &noise, seed);
        let start = Instant::now();
        black_box(evaluation.score(&scenario, &system, &|| 0.0)?);
        day_times.push(start.elapsed().as_secs_f64());
    }
    println!(
        "score a day (Evaluation::standard: optimum, day-ahead, MPC, price rule, grid only), {} days: median {:.2} ms, p90 {:.2} ms",
        day_times.len(),
        percentile_ms(&mut day_times, 0.5),
        percentile_ms(&mut day_times, 0.9)
    );

    // How often do the shipped days need binaries at all? (All regions, the paper's five noises.)
    let (mut days, mut with_binaries) = (0, 0);
    for (region, _) in crate::aemo::REGIONS {
        let base = profiles::load(&args.data, &args.date, region)?;
        for dist in Distribution::PAPER_FIVE {
            let noise = NoiseModel::new(dist, 0.1)?;
            for seed in 0..20 {
                let day = bess_core::Scenario::sample(&base, &noise, seed).realised;
                days += 1;
                with_binaries += usize::from(
                    optimum::solve(&system, &day)?
                        .schedule
                        .report
                        .nonconvex_intervals
                        > 0,
                );
            }
        }
    }
    println!(
        "optimum on shipped days: {with_binaries} of {days} (5 regions x 5 distributions x 20 seeds) needed binaries"
    );

    // The MILP case: the day opens at deep negative prices with the battery at its soft ceiling,
    // so the LP would charge and discharge at once to import more; binaries forbid it.
    let mut milp_times = Vec::new();
    let mut binaries_used = 0;
    for seed in 0..args.solves.min(50) {
        let mut day = bess_core::Scenario::sample(profile, &noise, seed).realised;
        negative_night(&mut day);
        let start = Instant::now();
        let solution = optimum::solve(&system, &day)?;
        milp_times.push(start.elapsed().as_secs_f64());
        binaries_used += usize::from(solution.schedule.report.nonconvex_intervals > 0);
    }
    println!(
        "optimum MILP case (tariff -1 $/kWh 00:00-08:00), {} days, {} needed binaries: median {:.2} ms, p90 {:.2} ms",
        milp_times.len(),
        binaries_used,
        percentile_ms(&mut milp_times, 0.5),
        percentile_ms(&mut milp_times, 0.9)
    );
    Ok(())
}

/// Set the tariff to -1 $/kWh from 00:00 to 08:00, while the battery starts full.
pub fn negative_night(day: &mut Day) {
    for t in 0..16 {
        day.tariff[t] = -1.0;
    }
}
