//! The paper's gradient-based reference (SPEC §4.2, the paper's Appendix, Algorithm 1): Adam on
//! candle's autograd over per-interval `p_g, p_b, alpha_g, alpha_b`, minimising the paper's
//! objective plus its penalties, with projection onto the bounds after every step. It sees the
//! realised day (perfect foresight). Its schedule is then executed by the environment like any
//! other solver's: what it costs is what the safety layer lets it do.

use crate::optim::Adam;
use anyhow::{Context, Result, bail};
use bess_core::evaluation::{Evaluation, score_against};
use bess_core::scenario::{Day, Scenario};
use bess_core::schedules::{AdamDay, AdamScheduleFile};
use bess_core::solver::{
    Controller, DecisionContext, PlanReport, Schedule, ScheduleReplay, SetPoint, Solver,
    SolverError, SolverStatus,
};
use bess_core::{Distribution, NoiseModel, SystemConfig};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::Optimizer;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Settings; `Default` holds SPEC §4.2. Units inside the loss: powers in MW, costs in $100.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamSettings {
    /// Initial step size.
    pub lr: f64,
    /// The step size is multiplied by this every `decay_every` epochs (SPEC: exponential decay 0.95).
    pub decay: f64,
    pub decay_every: u64,
    /// Stop when the loss changed by less than this between checks (absolute, loss units).
    pub tol: f64,
    pub check_every: u64,
    /// An iteration limit is a status, not an error.
    pub max_epochs: u64,
    pub lambda_soc: f64,
    pub lambda_balance: f64,
    pub lambda_alpha_g: f64,
    pub lambda_end_soc: f64,
    /// Bounds of the alphas, and of `alpha'_g` (the tariff mapped linearly onto them).
    pub alpha_min: f64,
    pub alpha_max: f64,
    pub power_scale_kw: f64,
    pub cost_scale: f64,
}

impl Default for AdamSettings {
    fn default() -> Self {
        Self {
            lr: 0.1,
            decay: 0.95,
            decay_every: 100,
            tol: 1e-5,
            check_every: 100,
            max_epochs: 20_000,
            lambda_soc: 10.0,
            lambda_balance: 10_000.0,
            lambda_alpha_g: 100.0,
            lambda_end_soc: 1_000.0,
            alpha_min: 1.0,
            alpha_max: 1_000.0,
            power_scale_kw: 1_000.0,
            cost_scale: 100.0,
        }
    }
}

impl AdamSettings {
    pub fn validate(&self) -> Result<()> {
        let fields = [
            ("lr", self.lr),
            ("decay", self.decay),
            ("tol", self.tol),
            ("lambda_soc", self.lambda_soc),
            ("lambda_balance", self.lambda_balance),
            ("lambda_alpha_g", self.lambda_alpha_g),
            ("lambda_end_soc", self.lambda_end_soc),
            ("alpha_min", self.alpha_min),
            ("power_scale_kw", self.power_scale_kw),
            ("cost_scale", self.cost_scale),
        ];
        for (field, value) in fields {
            if !(value.is_finite() && value >= 0.0) {
                bail!("Adam setting {field} = {value} must be a non-negative number");
            }
        }
        if !(self.alpha_max >= self.alpha_min
            && self.decay <= 1.0
            && self.check_every > 0
            && self.decay_every > 0)
        {
            bail!(
                "Adam settings: need alpha_min <= alpha_max, decay <= 1, check_every > 0, decay_every > 0"
            );
        }
        Ok(())
    }
}

/// The result: the schedule, its own loss history and whether every iterate stayed in bounds.
#[derive(Clone, Debug)]
pub struct AdamSolution {
    pub schedule: Schedule,
    /// Loss at each check (every `check_every` epochs).
    pub loss_history: Vec<f64>,
    pub epochs: u64,
    /// Checked after every projection: all variables within their bounds.
    pub always_in_bounds: bool,
}

fn vector(values: &[f64]) -> Result<Tensor> {
    Ok(Tensor::from_vec(
        values.iter().map(|&v| v as f32).collect::<Vec<_>>(),
        values.len(),
        &Device::Cpu,
    )?)
}

/// Clamp every variable onto its bounds, then read them back to check they are there.
fn project(var: &Var, lo_t: &Tensor, hi_t: &Tensor, lo: &[f64], hi: &[f64]) -> Result<bool> {
    var.set(&var.as_tensor().maximum(lo_t)?.minimum(hi_t)?)?;
    let values: Vec<f32> = var.as_tensor().to_vec1()?;
    Ok(values
        .iter()
        .zip(lo.iter().zip(hi))
        .all(|(&v, (&lo, &hi))| (lo as f32..=hi as f32).contains(&v)))
}

/// `alpha'_g`: the tariff mapped linearly onto `[alpha_min, alpha_max]` (SPEC §4.2).
fn alpha_g_target(s: &AdamSettings, tariff: &[f64]) -> Vec<f64> {
    let (c_lo, c_hi) = tariff
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &c| {
            (lo.min(c), hi.max(c))
        });
    tariff
        .iter()
        .map(|&c| {
            if c_hi > c_lo {
                s.alpha_min + (c - c_lo) / (c_hi - c_lo) * (s.alpha_max - s.alpha_min)
            } else {
                s.alpha_min
            }
        })
        .collect()
}

/// The starting point and the bounds of `[p_g | p_b | alpha_g | alpha_b]` (MW, MW, -, -).
/// The four per-interval variables live in one vector: Adam is element-wise, so this is the
/// same algorithm, but one optimizer update and one projection per epoch instead of four
/// (candle's per-op overhead, not arithmetic, is what a 48-interval day costs). The start is
/// grid-only (battery idle), alphas at their targets.
fn start_and_bounds(
    s: &AdamSettings,
    required: &[f64],
    alpha_g_target: &[f64],
    p_g_max: f64,
    p_b_max: f64,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = required.len();
    let initial = required
        .iter()
        .map(|r| r.clamp(0.0, p_g_max))
        .chain(std::iter::repeat_n(0.0, n))
        .chain(alpha_g_target.iter().copied())
        .chain(std::iter::repeat_n(s.alpha_min, n))
        .collect();
    let lower = std::iter::repeat_n(0.0, n)
        .chain(std::iter::repeat_n(-p_b_max, n))
        .chain(std::iter::repeat_n(s.alpha_min, 2 * n))
        .collect();
    let upper = std::iter::repeat_n(p_g_max, n)
        .chain(std::iter::repeat_n(p_b_max, n))
        .chain(std::iter::repeat_n(s.alpha_max, 2 * n))
        .collect();
    (initial, lower, upper)
}

/// Run Algorithm 1 on a realised day.
pub fn solve(settings: &AdamSettings, system: &SystemConfig, day: &Day) -> Result<AdamSolution> {
    settings.validate()?;
    system.validate()?;
    day.validate("adam day")?;
    let s = settings;
    let n = day.len();
    let dt = day.dt_h;
    let scale = s.power_scale_kw;
    let (p_g_max, p_b_max) = (system.grid_max_kw / scale, system.battery_power_kw / scale);
    let required: Vec<f64> = (0..n).map(|t| day.required_kw(t) / scale).collect();
    let alpha_g_target = alpha_g_target(s, &day.tariff);
    let (initial, lower, upper) = start_and_bounds(s, &required, &alpha_g_target, p_g_max, p_b_max);
    let variables = Var::from_tensor(&vector(&initial)?)?;
    let (lower_t, upper_t) = (vector(&lower)?, vector(&upper)?);
    let tariff = vector(&day.tariff)?;
    let battery_cost = vector(&day.battery_cost)?;
    let required_t = vector(&required)?;
    let alpha_g_target_t = vector(&alpha_g_target)?;
    // SOC change per MW: charging stores eta_c, discharging draws 1 / eta_d.
    let soc_per_mw = dt * scale / system.capacity_kwh;
    // The running sum as a product with an upper-triangular matrix of ones: what candle's own
    // `cumsum` does, with the matrix built once rather than every epoch.
    let running_sum = Tensor::triu2(n, DType::F32, &Device::Cpu)?;
    let mut optimizer = Adam::plain(vec![variables.clone()], s.lr)?;

    let loss_of = || -> Result<Tensor> {
        let x = variables.as_tensor();
        let (g, b) = (x.narrow(0, 0, n)?, x.narrow(0, n, n)?);
        let (alpha_g, alpha_b) = (x.narrow(0, 2 * n, n)?, x.narrow(0, 3 * n, n)?);
        // Objective (1) with |p_b| in the battery term (the signed form would pay for charging).
        let cost = ((&alpha_g * &g)? * &tariff)? + ((alpha_b * b.abs()?)? * &battery_cost)?;
        let cost = (cost?.sum_all()? * (dt * scale / s.cost_scale))?;
        let charge = b.neg()?.relu()?;
        let discharge = b.relu()?;
        let delta = ((charge * (system.eta_charge * soc_per_mw))?
            - (discharge * (soc_per_mw / system.eta_discharge))?)?;
        let soc = (delta.unsqueeze(0)?.matmul(&running_sum)?.squeeze(0)? + system.soc_initial)?;
        let below = soc.affine(-1.0, system.soc_soft_min)?.relu()?.sqr()?;
        let above = soc.affine(1.0, -system.soc_soft_max)?.relu()?.sqr()?;
        let soc_penalty = ((below + above)?.sum_all()? * s.lambda_soc)?;
        let end = soc
            .narrow(0, n - 1, 1)?
            .affine(-1.0, system.soc_end_target)?
            .relu()?
            .sqr()?
            .sum_all()?;
        let balance = ((g + b)? - &required_t)?.sqr()?.sum_all()?;
        let alpha = (alpha_g - &alpha_g_target_t)?.sqr()?.sum_all()?;
        Ok((((cost + soc_penalty)? + (end * s.lambda_end_soc)?)?
            + ((balance * s.lambda_balance)? + (alpha * s.lambda_alpha_g)?)?)?)
    };

    let mut history = Vec::new();
    let mut always_in_bounds = true;
    let mut status = SolverStatus::IterationLimit;
    let mut epochs = 0;
    let mut last_check = f64::INFINITY;
    while epochs < s.max_epochs {
        let loss = loss_of()?;
        optimizer.backward_step(&loss)?;
        // Projection onto the bounds after each step.
        always_in_bounds &= project(&variables, &lower_t, &upper_t, &lower, &upper)?;
        epochs += 1;
        if epochs % s.decay_every == 0 {
            optimizer.set_learning_rate(s.lr * s.decay.powf((epochs / s.decay_every) as f64));
        }
        if epochs % s.check_every == 0 {
            let value = f64::from(loss_of()?.to_scalar::<f32>()?);
            history.push(value);
            if (last_check - value).abs() < s.tol {
                status = SolverStatus::Converged;
                break;
            }
            last_check = value;
        }
    }
    let report = PlanReport {
        status,
        objective: history.last().copied(),
        iterations: epochs,
        nonconvex_intervals: 0,
    };
    Ok(AdamSolution {
        schedule: Schedule {
            set_points: set_points(&variables, n, scale)?,
            report,
        },
        loss_history: history,
        epochs,
        always_in_bounds,
    })
}

/// The solved `[p_g | p_b | ...]` as kW set points.
fn set_points(variables: &Var, n: usize, scale: f64) -> Result<Vec<SetPoint>> {
    let x: Vec<f32> = variables.as_tensor().to_vec1()?;
    let (g, b) = (&x[..n], &x[n..2 * n]);
    Ok(g.iter()
        .zip(b)
        .map(|(&g, &b)| SetPoint::GridAndBattery {
            grid_kw: f64::from(g) * scale,
            battery_kw: f64::from(b) * scale,
        })
        .collect())
}

/// Adam as a controller: solves the realised day in `begin_day`, replays both powers.
#[derive(Default)]
pub struct AdamReference {
    pub settings: AdamSettings,
    plan: Vec<SetPoint>,
}

impl AdamReference {
    pub fn new(settings: AdamSettings) -> Self {
        Self {
            settings,
            plan: Vec::new(),
        }
    }
}

impl Controller for AdamReference {
    fn solver(&self) -> Solver {
        Solver::Adam
    }

    fn begin_day(
        &mut self,
        scenario: &Scenario,
        system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        let solution =
            solve(&self.settings, system, &scenario.realised).map_err(|e| SolverError::Failed {
                solver: Solver::Adam,
                message: format!("{e:#}"),
            })?;
        self.plan = solution.schedule.set_points;
        Ok(solution.schedule.report)
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        self.plan[ctx.t]
    }
}

/// `trainer adam`: the reference on days `seeds` of each pair, scored against the optimum
/// through the core's `Evaluation`, one `AdamScheduleFile` per pair in `out`. `on_day` gets a
/// line per day for the terminal.
pub fn write_schedules(
    pairs: &[(&str, Distribution, Day)],
    envelope: f64,
    seeds: std::ops::RangeInclusive<u64>,
    system: &SystemConfig,
    out: &Path,
    command: &str,
    on_day: &mut dyn FnMut(String),
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let settings = AdamSettings::default();
    for (region, dist, profile) in pairs {
        let noise = NoiseModel::new(*dist, envelope)?;
        let mut days = Vec::new();
        for seed in seeds.clone() {
            let scenario = Scenario::sample(profile, &noise, seed);
            let clock = crate::evaluation::clock();
            let start = clock();
            let solution = solve(&settings, system, &scenario.realised)?;
            let seconds = clock() - start;
            let mut replay = ScheduleReplay {
                solver: Solver::Adam,
                schedule: solution.schedule.clone(),
            };
            let optimum = Evaluation::default().score(&scenario, system, &|| 0.0)?;
            let mut run = score_against(
                &mut replay,
                &scenario,
                system,
                optimum.optimum_cost,
                &|| 0.0,
            )?;
            // The time to solve, not to replay the solved schedule.
            run.metrics.wall_time_s = seconds;
            on_day(format!(
                "{region}/{} seed {seed}: {} after {} epochs in {seconds:.2} s, cost {:.2} $ (gap {:.2} %), end SOC {:.3}",
                dist.name(),
                format!("{:?}", solution.schedule.report.status).to_lowercase(),
                solution.epochs,
                run.metrics.cost,
                run.metrics.gap_pct,
                run.metrics.soc_end
            ));
            days.push(AdamDay {
                epochs: solution.epochs,
                metrics: run.metrics,
                schedule: solution.schedule,
                seed,
            });
        }
        let file = AdamScheduleFile {
            command: command.to_string(),
            days,
            distribution: dist.name().into(),
            envelope,
            git_commit: crate::training::git_commit(),
            region: region.to_string(),
            settings: settings.clone(),
            system: system.clone(),
            trainer_version: env!("CARGO_PKG_VERSION").into(),
        };
        let path = out.join(format!(
            "{}.json",
            crate::training::policy_stem(region, *dist)
        ));
        // Through a JSON value, whose map sorts keys: the files have always been written so.
        let text = serde_json::to_string(&serde_json::to_value(&file)?)? + "\n";
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
