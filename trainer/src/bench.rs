//! `trainer bench`: throughput and latency figures for BENCHMARKS.md. Ratios are only
//! meaningful between figures of one run (these machines are noisy).

use crate::adam::{self, AdamSettings};
use crate::sac::{self, SacConfig};
use crate::sac_hand;
use crate::{profiles, training};

use anyhow::Result;
use bess_core::env::{ActionMode, EnvConfig, Environment, ObsMode, RewardMode, SocGuard};
use bess_core::optimum;
use bess_core::{Day, Distribution, NoiseModel, SystemConfig};
use clap::Args;
use std::collections::BTreeMap;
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
    /// Days for the calendar section (`FROM..TO`, `YYYY-MM`, `train`, `validation`, `test`;
    /// default: the whole calendar).
    #[arg(long)]
    dates: Option<String>,
    /// Which parts to run (default: all), e.g. `--only optimum,calendar`.
    #[arg(long, value_enum, value_delimiter = ',')]
    only: Vec<Section>,
}

/// The parts of `bench`, each printing its own lines.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Section {
    Environment,
    Sac,
    /// The five learning algorithms side by side, each beside its compute ceiling.
    Algorithms,
    Adam,
    Optimum,
    Calendar,
    /// The hand-written updates' products through gemm and through matrixmultiply.
    Products,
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
        sac_ceiling(&args, &profile)?;
        sac_imitation(&args, &profile)?;
        candle_op_costs()?;
    }
    if wanted(Section::Algorithms) {
        algorithms(&args, &profile)?;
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
    if wanted(Section::Products) {
        products();
    }
    Ok(())
}

/// The products of the hand-written updates (batch 256, 8 and 70 inputs, 64 and 128 wide)
/// through each library: why `dense::matmul` sends a weight gradient
/// (a transposed left operand) to matrixmultiply and every other product to gemm.
fn products() {
    use crate::dense::{Form, Library, Shape, product_rate};
    // (m, k, n, transposed left operand)
    let shapes = [
        (256, 9, 64, false),
        (256, 64, 64, false),
        (256, 64, 1, false),
        (256, 128, 128, false),
        (64, 256, 9, true),
        (64, 256, 64, true),
        (64, 256, 71, true),
        (128, 256, 128, true),
    ];
    for (m, k, n, transposed) in shapes {
        let form = if transposed {
            Form::WeightGradient
        } else {
            Form::Layer
        };
        let shape = Shape { m, k, n, form };
        // In turn, the better of three each: a neighbour's burst only ever lowers a rate.
        let (mut gemm, mut mm) = (0.0f64, 0.0f64);
        for _ in 0..3 {
            gemm = gemm.max(product_rate(Library::Gemm, shape));
            mm = mm.max(product_rate(Library::Matrixmultiply, shape));
        }
        let form = if transposed {
            "weight gradient gᵀ·x"
        } else {
            "layer x·Wᵀ"
        };
        println!(
            "product ({m}×{k})·({k}×{n}), {form}: gemm {gemm:.1} GFLOP/s, matrixmultiply {mm:.1} GFLOP/s (in turn, the best of three each, one thread)"
        );
    }
}

/// The optimum on every day of `--dates` (default: the whole calendar; forecast days, five
/// regions): median, p99 and worst solve time, how many days had non-convex intervals, and
/// the slowest day.
fn calendar_optimum(args: &BenchArgs) -> Result<()> {
    let system = SystemConfig::default();
    let days = profiles::Days::new(&args.data);
    let dates = match &args.dates {
        Some(arg) => profiles::dates(arg)?,
        None => bess_core::calendar::days_between(
            bess_core::calendar::FIRST_DAY,
            bess_core::calendar::LAST_DAY,
        ),
    };
    let mut times = Vec::new();
    let (mut nonconvex, mut slowest) = (0, (0.0, String::new()));
    for (region, _) in crate::aemo::REGIONS {
        for date in &dates {
            let Some(day) = days.day_unless_left_out(region, &date.to_string())? else {
                continue; // left out at import
            };
            let (solution, seconds) = timed(|| optimum::solve(&system, &day))?;
            nonconvex += usize::from(solution.schedule.report.nonconvex_intervals > 0);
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
        "optimum (DP) on {} calendar region-days ({} to {}, forecast): median {:.2} ms, p99 {:.2} ms, worst {:.2} ms ({}); {nonconvex} days with non-convex intervals",
        times.len(),
        dates[0],
        dates[dates.len() - 1],
        percentile_ms(&mut times, 0.5),
        percentile_ms(&mut times, 0.99),
        1e3 * slowest.0,
        slowest.1
    );
    Ok(())
}

/// `f`'s result and its wall time, s.
fn timed<T>(f: impl FnOnce() -> Result<T, bess_core::solver::SolverError>) -> Result<(T, f64)> {
    let start = Instant::now();
    let out = f()?;
    Ok((out, start.elapsed().as_secs_f64()))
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
    match training::load_policy(
        &args.policies,
        "NSW",
        Distribution::Uniform,
        bess_core::policy::PolicySetting::PaperDay,
    )? {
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
    let sac = SacConfig::default();
    let start = Instant::now();
    let steps_per_second = sac_steps_per_second(args, profile, &EnvConfig::default())?;
    println!(
        "SAC training: {steps_per_second:.0} env steps/s, one gradient step each from step {} on, batch {} ({} steps, {:.1} s)",
        sac.learning_starts,
        sac.batch_size,
        args.sac_steps,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// f32 matrix products per second on one thread at `(rows × inner) · (inner × cols)`, candle's
/// `matmul` as SAC's layers run it (`kernels.rs` calls the same gemm).
fn matmul_rate(rows: usize, inner: usize, cols: usize) -> Result<f64> {
    use candle_core::{Device, Tensor};
    let x = Tensor::ones((rows, inner), candle_core::DType::F32, &Device::Cpu)?;
    let w = Tensor::ones((inner, cols), candle_core::DType::F32, &Device::Cpu)?;
    let flop = 2.0 * (rows * inner * cols) as f64;
    let calls = (2e9 / flop).ceil() as u32;
    Ok(flop / seconds_per_product(&x, &w, calls)?)
}

/// Seconds per call of `lhs.matmul(rhs)`, averaged over `calls` after one warm-up call.
fn seconds_per_product(
    lhs: &candle_core::Tensor,
    rhs: &candle_core::Tensor,
    calls: u32,
) -> Result<f64> {
    black_box(lhs.matmul(rhs)?);
    let start = Instant::now();
    for _ in 0..calls {
        black_box(lhs.matmul(rhs)?);
    }
    Ok(start.elapsed().as_secs_f64() / f64::from(calls))
}

/// SAC's compute ceiling beside its measured speed, for the paper's 8-input observation and
/// the forecast observation (49, and 70 with its price curve and the two rooms), at 2 × 64 and,
/// for the 70 inputs, at 2 × 128: FLOP per update (`sac::flop_per_update`) over the matmul rate
/// at the hidden layer's shape, measured here, is the most updates a second one core can do;
/// the measured env steps/s (one update each) as a share of it.
fn sac_ceiling(args: &BenchArgs, profile: &Day) -> Result<()> {
    let batch = SacConfig::default().batch_size;
    let mut rates = BTreeMap::new();
    for width in [64, 128] {
        let rate = matmul_rate(batch, width, width)?;
        let first = matmul_rate(batch, 70, width)?;
        println!(
            "f32 matmul, one thread: {:.1} GFLOP/s at ({batch}×{width})·({width}×{width}), {:.1} GFLOP/s at ({batch}×70)·(70×{width})",
            rate / 1e9,
            first / 1e9,
        );
        rates.insert(width, rate);
    }
    // The paper's 8 inputs, the forecast observation's 49, and the shipped calendar policy's 70
    // (the forecast with its price curve, the SOC room and the end room).
    for (obs_mode, calendar_extras, width) in [
        (ObsMode::Unc, false, 64),
        (ObsMode::Forecast, false, 64),
        (ObsMode::Forecast, true, 64),
        (ObsMode::Forecast, true, 128),
    ] {
        let env_config = EnvConfig {
            obs_mode,
            forecast_price_curve: calendar_extras,
            soc_room: calendar_extras,
            end_room: calendar_extras,
            ..EnvConfig::default()
        };
        let sac = SacConfig {
            hidden: vec![width, width],
            ..SacConfig::default()
        };
        let flop = sac::flop_per_update(env_config.obs_len(), &sac.hidden, 1, batch);
        let rate = rates[&width];
        let hidden = sac.hidden.clone();
        let (measured, hand) = autograd_and_hand(args, profile, &env_config, sac)?;
        let hand_flop = sac_hand::flop_per_update(env_config.obs_len(), &hidden, 1, batch);
        println!(
            "SAC ceiling, {} inputs, {hidden:?}, batch {batch}: {:.1} MFLOP per update, {:.0} updates/s at that rate; measured {measured:.0} updates/s (one an env step after the warm-up), {:.0} % of the ceiling; the hand-written update ({:.1} MFLOP, ceiling {:.0}) {hand:.0} updates/s, {:.0} % of its ceiling (medians of three runs each, in turn)",
            env_config.obs_len(),
            flop / 1e6,
            rate / flop,
            100.0 * measured * flop / rate,
            hand_flop / 1e6,
            rate / hand_flop,
            100.0 * hand * hand_flop / rate
        );
        products_alone(env_config.obs_len(), &hidden, batch, measured, flop / rate)?;
    }
    Ok(())
}

/// Gradient steps per second of `sac` through candle's autograd and through the hand-written
/// update: the env steps after the warm-up (`learning_starts`, no update) over the whole run's
/// time, so the warm-up's cheap steps do not flatter the figure (at 5,000 steps they would by
/// 10 %). The two in turn, three times, each figure the median (on these noisy machines one run
/// of each, back to back, can swap their order).
fn autograd_and_hand(
    args: &BenchArgs,
    profile: &Day,
    env_config: &EnvConfig,
    sac: SacConfig,
) -> Result<(f64, f64)> {
    let hand = SacConfig {
        hand_written_update: true,
        ..sac.clone()
    };
    let (mut autograd_runs, mut hand_runs) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        autograd_runs.push(sac_steps_per_second_with(
            args,
            profile,
            env_config,
            sac.clone(),
        )?);
        hand_runs.push(sac_steps_per_second_with(
            args,
            profile,
            env_config,
            hand.clone(),
        )?);
    }
    let updating =
        args.sac_steps.saturating_sub(sac.learning_starts) as f64 / args.sac_steps as f64;
    let median = |runs: &mut Vec<f64>| percentile_ms(runs, 0.5) / 1e3 * updating;
    Ok((median(&mut autograd_runs), median(&mut hand_runs)))
}

/// The update's matrix products alone (`sac::update_products`), each shape timed on its own
/// with its operands laid out as the update lays them: how much of a measured step they take,
/// and the share of the ceiling a step would reach if nothing else cost anything.
fn products_alone(
    obs_len: usize,
    hidden: &[usize],
    batch: usize,
    measured_steps_per_second: f64,
    ceiling_seconds: f64,
) -> Result<()> {
    let products = sac::update_products(obs_len, hidden, 1, batch);
    let mut seconds_of = BTreeMap::new();
    for product in &products {
        if !seconds_of.contains_key(product) {
            seconds_of.insert(*product, product_seconds(product)?);
        }
    }
    let seconds: f64 = products.iter().map(|p| seconds_of[p]).sum();
    let step = 1.0 / measured_steps_per_second;
    println!(
        "SAC's update as products alone, {obs_len} inputs, {hidden:?}: {} products ({} shapes) take {:.0} µs, {:.0} % of a measured step ({:.0} µs); a step of products alone would be {:.0} % of the ceiling",
        products.len(),
        seconds_of.len(),
        seconds * 1e6,
        100.0 * seconds / step,
        step * 1e6,
        100.0 * ceiling_seconds / seconds
    );
    Ok(())
}

/// Seconds per call of one product, candle's `matmul` on operands laid out as `kind` says.
fn product_seconds(product: &sac::Product) -> Result<f64> {
    use candle_core::{DType, Device, Tensor};
    use sac::ProductKind;
    let sac::Product {
        kind,
        rows,
        inner,
        cols,
    } = *product;
    let ones = |shape: (usize, usize)| Tensor::ones(shape, DType::F32, &Device::Cpu);
    let (lhs, rhs) = match kind {
        ProductKind::Forward => (ones((rows, inner))?, ones((cols, inner))?.t()?),
        ProductKind::InputGradient | ProductKind::BiasGradient => {
            (ones((rows, inner))?, ones((inner, cols))?)
        }
        ProductKind::WeightGradient => (ones((inner, rows))?.t()?, ones((inner, cols))?),
    };
    let calls = (5e7 / product.flop()).clamp(200.0, 100_000.0) as u32;
    seconds_per_product(&lhs, &rhs, calls)
}

/// What the imitation terms cost a step, in the calendar policy's environment (forecast
/// observation with its price curve, the two rooms, headroom 1.2, SOC guard): SAC alone, with the DP's action (`demo_weight`:
/// one DP a day, one lookup a step), and with its regret table as well (`regret_weight`:
/// `nn::REGRET_ACTIONS` Q lookups a step, a wider replay row, a few ops in the actor's loss).
fn sac_imitation(args: &BenchArgs, profile: &Day) -> Result<()> {
    let env_config = EnvConfig {
        obs_mode: ObsMode::Forecast,
        forecast_price_curve: true,
        soc_room: true,
        end_room: true,
        action_headroom: 1.2,
        soc_guard: SocGuard::WindowAndTarget,
        ..EnvConfig::default()
    };
    for (demo_weight, regret_weight) in [(0.0, 0.0), (1.0, 0.0), (1.0, 5.0)] {
        let sac = SacConfig {
            demo_weight,
            regret_weight,
            ..SacConfig::default()
        };
        let measured = sac_steps_per_second_with(args, profile, &env_config, sac)?;
        println!(
            "SAC with imitation, calendar environment ({} inputs), demo_weight {demo_weight}, regret_weight {regret_weight}: {measured:.0} env steps/s",
            env_config.obs_len()
        );
    }
    // The shipped recipe's update: 2 × 128, both imitation terms at its weights.
    let shipped = SacConfig {
        hidden: vec![128, 128],
        demo_weight: 1.0,
        regret_weight: 500.0,
        ..SacConfig::default()
    };
    let (autograd, hand) = autograd_and_hand(args, profile, &env_config, shipped)?;
    println!(
        "SAC with the shipped recipe's update ({} inputs, 2 × 128, demo_weight 1, regret_weight 500): autograd {autograd:.0} updates/s, hand-written {hand:.0} ({:.2} times; medians of three runs each, in turn)",
        env_config.obs_len(),
        hand / autograd
    );
    Ok(())
}

/// What a step spends beside the matrix products: the time of one candle op at SAC's hidden
/// layer shape (batch 256 × 64), each averaged over many calls. An update runs a few hundred
/// such ops (forward, candle's backward, which starts every gradient as a zeros tensor and adds
/// into it, and Adam), so microseconds here are what separates it from its FLOP ceiling.
fn candle_op_costs() -> Result<()> {
    use candle_core::{DType, Device, Tensor, Var};
    let dev = &Device::Cpu;
    let activations = Tensor::ones((256, 64), DType::F32, dev)?;
    let weight = Tensor::ones((64, 64), DType::F32, dev)?;
    let bias = Tensor::ones((1, 64), DType::F32, dev)?;
    let per_call = |calls: u32, op: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
        op()?;
        let start = Instant::now();
        for _ in 0..calls {
            op()?;
        }
        Ok(start.elapsed().as_secs_f64() * 1e6 / f64::from(calls))
    };
    let add = per_call(20_000, &mut || {
        black_box((&activations + &activations)?);
        Ok(())
    })?;
    let zeros = per_call(20_000, &mut || {
        black_box(activations.zeros_like()?);
        Ok(())
    })?;
    let dense = per_call(5_000, &mut || {
        black_box(crate::kernels::dense_relu(&activations, &weight, &bias)?);
        Ok(())
    })?;
    let var = Var::from_tensor(&activations)?;
    let graph = per_call(5_000, &mut || {
        let loss = (var.as_tensor() * 2.0)?.sum_all()?;
        black_box(loss.backward()?);
        Ok(())
    })?;
    println!(
        "candle ops at (256×64), one thread: add {add:.2} µs, zeros {zeros:.2} µs, fused dense+ReLU layer (·64×64) {dense:.2} µs, a two-op graph forward and backward (x·2, sum) {graph:.2} µs"
    );
    Ok(())
}

/// Every algorithm's training loop (its defaults, the paper's 8-input observation, no
/// validation days) beside its ceiling: FLOP per environment step (each module's
/// `flop_per_env_step`) over the f32 matmul rate measured here at its update's batch shape.
/// Each runs on both updates (candle's autograd, and the hand-written one): SAC, DDPG and
/// TD3 for `--sac-steps` steps, PPO and A2C, far cheaper a step, ten times as many.
///
/// Three runs of each, every run between two matmul measurements (the better one its
/// ceiling's rate: a neighbour's burst only ever lowers a measurement); the figures printed
/// are the medians of the three runs' steps/s, ceilings and ratios. On these shared machines
/// the matmul rate moves by a quarter within minutes, so a ratio is only honest when its two
/// terms were measured side by side.
fn algorithms(args: &BenchArgs, profile: &Day) -> Result<()> {
    use bess_core::policy::Algorithm;
    let env_config = EnvConfig::default();
    let make_env = uniform_noise_env(&env_config, profile)?;
    let runs = Algorithm::ALL
        .into_iter()
        .flat_map(|a| [false, true].map(move |hand| (a, hand)));
    let mut rates = BTreeMap::new();
    for (algorithm, hand_written_update) in runs {
        let (config, flop, batch) = bench_config(algorithm, hand_written_update, args, &env_config);
        let (mut measured, mut ceilings, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        let mut at_shapes = Vec::new();
        for _ in 0..3 {
            let before = matmul_rate(batch, 64, 64)?;
            let mut agent = config.build(env_config.clone())?;
            let start = Instant::now();
            let (trained, counts) = crate::dense::count_products(|| {
                crate::agent::train(
                    agent.as_mut(),
                    config.seed(),
                    &make_env,
                    config.total_timesteps(),
                    &mut |_, _| Ok((f64::NAN, f64::NAN, f64::NAN)),
                    &mut |_, _| {},
                )
            });
            trained?;
            let steps = config.total_timesteps() as f64 / start.elapsed().as_secs_f64();
            let ceiling = before.max(matmul_rate(batch, 64, 64)?) / flop;
            measured.push(steps);
            ceilings.push(ceiling);
            ratios.push(ceiling / steps);
            if hand_written_update {
                measure_rates(&counts, &mut rates);
                at_shapes.push((counts, steps));
            }
        }
        let env_steps = config.total_timesteps() as f64;
        let mut at_shapes: Vec<(f64, f64, f64)> = at_shapes
            .iter()
            .map(|(counts, steps)| {
                let (tallied, seconds) = products_at_their_rates(counts, env_steps, &rates);
                (tallied, 1.0 / seconds, 1.0 / seconds / steps)
            })
            .collect();
        let median = |runs: &mut Vec<f64>| percentile_ms(runs, 0.5) / 1e3;
        let update = if hand_written_update {
            " (hand-written update)"
        } else {
            ""
        };
        println!(
            "{}{update}: {:.0} env steps/s; {:.3} MFLOP per env step; ceiling {:.0} env steps/s at the f32 matmul rate of ({batch}×64)·(64×64); ceiling / measured {:.2} (medians of three runs; the ratios {})",
            algorithm.label(),
            median(&mut measured),
            flop / 1e6,
            median(&mut ceilings),
            median(&mut ratios),
            ratios
                .iter()
                .map(|r| format!("{r:.2}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        print_shape_ceiling(&mut at_shapes);
    }
    Ok(())
}

/// The hand-written runs' products (`dense::count_products`) at their own shapes' rates: the
/// FLOP they tallied, the ceiling and its ratio to the measured steps/s, medians of the runs.
fn print_shape_ceiling(runs: &mut [(f64, f64, f64)]) {
    if runs.is_empty() {
        return;
    }
    let median = |column: &mut dyn FnMut(&(f64, f64, f64)) -> f64| {
        let mut values: Vec<f64> = runs.iter().map(&mut *column).collect();
        percentile_ms(&mut values, 0.5) / 1e3
    };
    let ratios: Vec<String> = runs.iter().map(|r| format!("{:.2}", r.2)).collect();
    println!(
        "    its products as tallied: {:.3} MFLOP per env step; ceiling at each product's own shape (the better library's best rate there in this bench run, measured after each run) {:.0} env steps/s; ceiling / measured {:.2} (medians; the ratios {})",
        median(&mut |r| r.0) / 1e6,
        median(&mut |r| r.1),
        median(&mut |r| r.2),
        ratios.join(", ")
    );
}

/// Each shape's rate in GFLOP/s, the better of the two libraries, into `rates` if it beats
/// the best measured so far in this bench run (after every run, as the square product's rate
/// is: a neighbour's burst only ever lowers a rate, so the best is the one to judge by).
fn measure_rates(
    counts: &BTreeMap<crate::dense::Shape, u64>,
    rates: &mut BTreeMap<crate::dense::Shape, f64>,
) {
    use crate::dense::{Library, product_rate};
    for shape in counts.keys() {
        let rate =
            product_rate(Library::Gemm, *shape).max(product_rate(Library::Matrixmultiply, *shape));
        let best = rates.entry(*shape).or_insert(0.0);
        *best = best.max(rate);
    }
}

/// FLOP per env step of a run's products (`counts`, over `env_steps`) and the seconds per env
/// step they would take, each at its shape's rate in `rates` (GFLOP/s).
fn products_at_their_rates(
    counts: &BTreeMap<crate::dense::Shape, u64>,
    env_steps: f64,
    rates: &BTreeMap<crate::dense::Shape, f64>,
) -> (f64, f64) {
    let (mut flop, mut seconds) = (0.0, 0.0);
    for (shape, &count) in counts {
        let rate = rates[shape];
        flop += count as f64 * shape.flop();
        seconds += count as f64 * shape.flop() / (rate * 1e9);
    }
    (flop / env_steps, seconds / env_steps)
}

/// `algorithm`'s default settings for `algorithms`' runs, with its FLOP per env step and
/// the batch its update's products have.
fn bench_config(
    algorithm: bess_core::policy::Algorithm,
    hand_written_update: bool,
    args: &BenchArgs,
    env_config: &EnvConfig,
) -> (crate::agent::AgentConfig, f64, usize) {
    use crate::agent::AgentConfig;
    let (obs, act) = (env_config.obs_len(), env_config.action_mode.action_len());
    match AgentConfig::defaults(algorithm) {
        AgentConfig::Sac(c) => {
            let count = if hand_written_update {
                sac_hand::flop_per_update
            } else {
                sac::flop_per_update
            };
            let flop = count(obs, &c.hidden, act, c.batch_size);
            let batch = c.batch_size;
            let c = SacConfig {
                total_timesteps: args.sac_steps,
                hand_written_update,
                ..c
            };
            (AgentConfig::Sac(c), flop, batch)
        }
        AgentConfig::Td3(c) => {
            let count = if hand_written_update {
                crate::td3_hand::flop_per_env_step
            } else {
                crate::td3::flop_per_env_step
            };
            let flop = count(&c, obs, act);
            let batch = c.batch_size;
            let c = crate::td3::Td3Config {
                total_timesteps: args.sac_steps,
                hand_written_update,
                ..c
            };
            (AgentConfig::Td3(c), flop, batch)
        }
        AgentConfig::OnPolicy(c) => {
            let flop = crate::ppo::flop_per_env_step(&c, obs, act);
            let batch = if c.minibatch_size == 0 {
                c.num_envs * c.num_steps
            } else {
                c.minibatch_size
            };
            let c = crate::ppo::OnPolicyConfig {
                total_timesteps: 10 * args.sac_steps,
                hand_written_update,
                ..c
            };
            (AgentConfig::OnPolicy(c), flop, batch)
        }
    }
}

/// Fresh environments on `profile` with uniform noise (the training loops' `make_env`).
fn uniform_noise_env<'a>(
    env_config: &'a EnvConfig,
    profile: &'a Day,
) -> Result<impl Fn() -> Result<Environment> + 'a> {
    let noise = NoiseModel::new(Distribution::Uniform, 0.1)?;
    Ok(move || {
        Ok(Environment::new(
            env_config.clone(),
            profile.clone(),
            noise,
        )?)
    })
}

/// `train-sac`'s loop alone (no validation days) for `--sac-steps` steps: env steps per second.
fn sac_steps_per_second(args: &BenchArgs, profile: &Day, env_config: &EnvConfig) -> Result<f64> {
    sac_steps_per_second_with(args, profile, env_config, SacConfig::default())
}

/// `sac_steps_per_second` with `sac`'s settings (its step count replaced by `--sac-steps`).
fn sac_steps_per_second_with(
    args: &BenchArgs,
    profile: &Day,
    env_config: &EnvConfig,
    sac: SacConfig,
) -> Result<f64> {
    let sac = SacConfig {
        total_timesteps: args.sac_steps,
        ..sac
    };
    let make_env = uniform_noise_env(env_config, profile)?;
    let start = Instant::now();
    let mut agent = sac::Sac::new(sac, env_config.clone())?;
    let seed = agent.config.seed;
    crate::agent::train(
        &mut agent,
        seed,
        &make_env,
        args.sac_steps,
        &mut |_, _| Ok((f64::NAN, f64::NAN, f64::NAN)),
        &mut |_, _| {},
    )?;
    black_box(agent.parameter_count());
    Ok(args.sac_steps as f64 / start.elapsed().as_secs_f64())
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

/// The optimum's solve times (the DP beside the MILP it replaced, on seeded days and on the
/// market-floor stress cases), MPC's day, and a whole day scored through `Evaluation`.
fn optimum(args: &BenchArgs, profile: &Day) -> Result<()> {
    let system = SystemConfig::default();
    let noise = NoiseModel::new(Distribution::Uniform, 0.1)?;
    let seeded = |seed| bess_core::Scenario::sample(profile, &noise, seed).realised;
    let (mut dp_times, mut milp_times) = (Vec::new(), Vec::new());
    for seed in 0..args.solves {
        let day = seeded(seed);
        dp_times.push(timed(|| optimum::solve(&system, &day))?.1);
        milp_times.push(timed(|| optimum::milp::solve(&system, &day))?.1);
    }
    println!(
        "optimum, 48 intervals, {} seeded days: DP median {:.2} ms, p90 {:.2} ms; MILP (microlp, the independent check) median {:.2} ms, p90 {:.2} ms",
        args.solves,
        percentile_ms(&mut dp_times, 0.5),
        percentile_ms(&mut dp_times, 0.9),
        percentile_ms(&mut milp_times, 0.5),
        percentile_ms(&mut milp_times, 0.9)
    );

    // The market floor, where the cost is non-convex and the MILP branches: 8 hours (the old
    // bench case, which the MILP still solves), and the 12 hours and whole day, where
    // it gets no answer within minutes (so only the DP is timed there).
    for (hours, milp_too) in [(8, true), (12, false), (24, false)] {
        let (mut dp_times, mut milp_times) = (Vec::new(), Vec::new());
        for seed in 0..args.solves.min(50) {
            let mut day = seeded(seed);
            day.tariff[..2 * hours].fill(-1.0);
            dp_times.push(timed(|| optimum::solve(&system, &day))?.1);
            if milp_too && seed < 5 {
                milp_times.push(timed(|| optimum::milp::solve(&system, &day))?.1);
            }
        }
        let milp = if milp_times.is_empty() {
            String::new()
        } else {
            format!(
                "; MILP median {:.0} ms ({} days)",
                percentile_ms(&mut milp_times, 0.5),
                milp_times.len()
            )
        };
        println!(
            "optimum at the market floor (-1 $/kWh from 00:00 for {hours} h), {} days: DP median {:.2} ms, worst {:.2} ms{milp}",
            dp_times.len(),
            percentile_ms(&mut dp_times, 0.5),
            percentile_ms(&mut dp_times, 1.0),
        );
    }

    // MPC's day: one optimum per interval on the rest of the forecast.
    let mut mpc_times = Vec::new();
    for seed in 0..args.solves.min(50) {
        let scenario = bess_core::Scenario::sample(profile, &noise, seed);
        let mut mpc = bess_core::baselines::Mpc::default();
        let start = Instant::now();
        black_box(bess_core::run_day(&mut mpc, &scenario, &system)?);
        mpc_times.push(start.elapsed().as_secs_f64());
    }
    println!(
        "MPC, a day (48 re-plans), {} days: median {:.2} ms, p90 {:.2} ms",
        mpc_times.len(),
        percentile_ms(&mut mpc_times, 0.5),
        percentile_ms(&mut mpc_times, 0.9)
    );

    // Scoring a day, as `evaluate`, the report and the page do it: `Evaluation::standard`,
    // each solver planned and rolled out.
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
    Ok(())
}
