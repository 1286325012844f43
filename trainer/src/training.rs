//! `trainer train-sac` and `trainer train`: train one policy per region and distribution with
//! any of the five algorithms, scoring it during training on fixed validation days against the
//! optimum, and write it to `policies/`.

use crate::agent::{self, Agent, AgentConfig, CurvePoint};
use crate::evaluation;
use anyhow::{Context, Result, bail};
use bess_core::env::{DayPool, EnvConfig, Environment};
use bess_core::evaluation::{Evaluation, score_against};
use bess_core::metrics::DayMetrics;
use bess_core::policy::{
    LearnedPolicy, POLICY_FORMAT, POLICY_FORMAT_VERSION, PolicyManifest, PolicySetting,
    TrainingRecord, ValidationRecord, observation_names,
};
use bess_core::tariffs::TariffVariety;
use bess_core::{Day, Distribution, NoiseModel, Scenario};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Validation days (scored during training) use seeds from here: never training days (those
/// come from the training seed's own stream) and never the held-out evaluation seeds.
pub const VALIDATION_SEED_BASE: u64 = 900_000;

/// Fixed validation days with their optimum cost, for the evaluator.
pub struct Validation {
    pub scenarios: Vec<Scenario>,
    pub optimum_costs: Vec<f64>,
    /// How many tariff families the days cycle through (1: every day keeps its tariff).
    families: usize,
}

impl Validation {
    /// `days` days with seeds `VALIDATION_SEED_BASE + k`, their forecasts spread evenly over
    /// `nominals` (in order: seasons and regions alike), cycling when there are fewer. With
    /// `tariff_families`, day `k` carries a tariff of family `TariffFamily::ALL[k % 7]` drawn
    /// with the day's seed (family 0 is the real tariff), so a checkpoint is kept on every
    /// family a user may lay over a day, as recipes are chosen.
    pub fn new(
        nominals: &[Day],
        noise: &NoiseModel,
        days: u64,
        tariff_families: bool,
        env: &EnvConfig,
    ) -> Result<Self> {
        anyhow::ensure!(!nominals.is_empty(), "no validation days");
        use bess_core::tariffs::TariffFamily;
        let families = if tariff_families {
            TariffFamily::ALL.len()
        } else {
            1
        };
        let n = nominals.len();
        let scenarios: Vec<Scenario> = (0..days)
            .map(|k| {
                let k_usize = k as usize;
                let index = if (days as usize) < n {
                    k_usize * n / days as usize
                } else {
                    k_usize % n
                };
                let seed = VALIDATION_SEED_BASE + k;
                if families == 1 {
                    return Scenario::sample(&nominals[index], noise, seed);
                }
                let mut nominal = nominals[index].clone();
                TariffFamily::ALL[k_usize % families].apply_seeded(&mut nominal, seed);
                Scenario::sample(&nominal, noise, seed)
            })
            .collect();
        // Each day's optimum once; every checkpoint is then scored against it.
        let mut optimum = Evaluation::default();
        let optimum_costs = scenarios
            .iter()
            .map(|s| Ok(optimum.score(s, &env.system, &|| 0.0)?.optimum_cost))
            .collect::<Result<_>>()?;
        Ok(Self {
            scenarios,
            optimum_costs,
            families,
        })
    }

    /// Per-day figures of a controller on the validation days.
    pub fn score(&self, policy: &mut LearnedPolicy, env: &EnvConfig) -> Result<Vec<DayMetrics>> {
        self.scenarios
            .iter()
            .zip(&self.optimum_costs)
            .map(|(s, &best)| Ok(score_against(policy, s, &env.system, best, &|| 0.0)?.metrics))
            .collect()
    }

    /// `(mean cost, mean gap %, share meeting the end target)` of the agent's deterministic policy.
    pub fn evaluate(&self, agent: &dyn Agent) -> Result<(f64, f64, f64)> {
        self.figures(agent)
            .map(|f| (f.mean_cost, f.mean_gap_pct, f.end_target_share))
    }

    /// Every figure of the agent's deterministic policy on the validation days.
    pub fn figures(&self, agent: &dyn Agent) -> Result<ValidationFigures> {
        let env = agent.env_config();
        let mut policy = LearnedPolicy::new(agent.policy_net()?, env.clone(), agent.algorithm());
        self.policy_figures(&mut policy, env)
    }

    /// Every figure of a policy as it acts (an ensemble's combination included).
    pub fn policy_figures(
        &self,
        policy: &mut LearnedPolicy,
        env: &EnvConfig,
    ) -> Result<ValidationFigures> {
        let days = self.score(policy, env)?;
        let n = days.len().max(1) as f64;
        Ok(ValidationFigures {
            mean_cost: days.iter().map(|d| d.cost).sum::<f64>() / n,
            mean_gap_pct: days.iter().map(|d| d.gap_pct).sum::<f64>() / n,
            pooled_gap_pct: self.pooled_gap_pct(&days),
            end_target_share: days.iter().filter(|d| d.meets_end_target).count() as f64 / n,
        })
    }

    /// `family_pooled_gap_pct` of the days.
    fn pooled_gap_pct(&self, days: &[DayMetrics]) -> f64 {
        let adjusted: Vec<f64> = days.iter().map(|d| d.adjusted_cost).collect();
        family_pooled_gap_pct(&adjusted, &self.optimum_costs, self.families)
    }
}

/// The days' adjusted cost in total over their optimum's, less one, in %. With `families` > 1
/// day `k` belongs to family `k % families`: the figure per family, then their mean, so that
/// each family weighs the same (pooled over all days, the costliest family's dollars decide).
pub fn family_pooled_gap_pct(adjusted: &[f64], optimum: &[f64], families: usize) -> f64 {
    let family_gap = |family: usize| {
        let (mut total, mut best) = (0.0, 0.0);
        for (k, (a, o)) in adjusted.iter().zip(optimum).enumerate() {
            if k % families == family {
                total += a;
                best += o;
            }
        }
        100.0 * (total - best) / f64::abs(best).max(1e-9)
    };
    let present = families.min(adjusted.len()).max(1);
    (0..present).map(family_gap).sum::<f64>() / present as f64
}

/// A checkpoint on the validation days.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidationFigures {
    pub mean_cost: f64,
    /// The mean of per-day gaps (SPEC §5's figure).
    pub mean_gap_pct: f64,
    /// The days' adjusted cost in total over their optimum's, less one (with tariff families,
    /// the mean of that figure per family): on the calendar, where a cheap day's few dollars
    /// are many percent, the steadier yardstick.
    pub pooled_gap_pct: f64,
    pub end_target_share: f64,
}

/// Training days across the calendar (SPEC §1b): every day of `train_dates` of `regions`
/// (days the import left out are skipped) with `variety`'s tariffs and `noises`, and the
/// forecast days of `validation_dates` for checkpoint selection.
pub fn calendar_days(
    data: &Path,
    regions: &[&str],
    train_dates: &str,
    validation_dates: &str,
    variety: TariffVariety,
    noises: Vec<NoiseModel>,
) -> Result<(TrainingDays, Vec<Day>)> {
    let days = crate::profiles::Days::new(data);
    let load = |arg: &str| -> Result<Vec<Day>> {
        let mut out = Vec::new();
        for date in crate::profiles::dates(arg)? {
            for region in regions {
                if let Some(day) = days.day_unless_left_out(region, &date.to_string())? {
                    out.push(day);
                }
            }
        }
        anyhow::ensure!(
            !out.is_empty(),
            "no calendar days for `{arg}` in {}",
            data.display()
        );
        Ok(out)
    };
    let (train, validation) = (load(train_dates)?, load(validation_dates)?);
    let description = format!(
        "{} forecast days of {} ({}), one per episode with a {} tariff and one of {} noise models, drawn from ChaCha8 seeded with `seed + {}`",
        train.len(),
        regions.join(", "),
        train_dates,
        describe_variety(&variety),
        noises.len(),
        agent::ENV_SEED_OFFSET
    );
    let pool = DayPool {
        days: train,
        noises,
        variety,
    };
    Ok((TrainingDays::Calendar { pool, description }, validation))
}

/// The training days' tariffs in words, for the manifest's description of its days.
fn describe_variety(variety: &TariffVariety) -> String {
    if *variety == TariffVariety::NONE {
        return "real".to_string();
    }
    let mut out = format!("real (share {}) or generated", variety.real_share);
    let generated = &bess_core::tariffs::TariffFamily::ALL[1..];
    if !variety.has_equal_weights() {
        let weights: Vec<String> = generated
            .iter()
            .zip(&variety.generated_weights)
            .map(|(f, w)| format!("{} {w}", f.name()))
            .collect();
        out += &format!(" (family weights {})", weights.join(", "));
    }
    if variety.late_spike_share > 0.0 {
        out += &format!(
            " (share {} of the spikes ending at midnight)",
            variety.late_spike_share
        );
    }
    out
}

/// The commit this trainer was built from (`-dirty` when the tree differed), recorded by
/// `build.rs`; "unknown" outside a git checkout.
pub fn git_commit() -> String {
    env!("BESS_GIT_COMMIT").to_string()
}

pub fn policy_stem(region: &str, distribution: Distribution) -> String {
    format!("{region}_{}", distribution.name())
}

/// What one training run produced, ready to be written.
pub struct TrainedPolicy {
    pub agent: Box<dyn Agent>,
    pub curve: Vec<CurvePoint>,
    pub manifest: PolicyManifest,
}

/// Where a policy's training days come from.
pub enum TrainingDays {
    /// One forecast day (the paper's setting), noise from one distribution.
    Profile { nominal: Day, noise: NoiseModel },
    /// Days of the calendar: each episode one of the pool's, with a drawn tariff and noise.
    Calendar { pool: DayPool, description: String },
}

impl TrainingDays {
    fn environment(&self, env: &EnvConfig) -> Result<Environment> {
        Ok(match self {
            TrainingDays::Profile { nominal, noise } => {
                Environment::new(env.clone(), nominal.clone(), *noise)?
            }
            TrainingDays::Calendar { pool, .. } => {
                Environment::from_pool(env.clone(), pool.clone())?
            }
        })
    }

    fn describe(&self) -> String {
        match self {
            TrainingDays::Profile { .. } => format!(
                "drawn from ChaCha8 seeded with `seed + {}`, one per episode",
                agent::ENV_SEED_OFFSET
            ),
            TrainingDays::Calendar { description, .. } => description.clone(),
        }
    }
}

pub struct TrainRequest<'a> {
    pub region: &'a str,
    /// The distribution's name, or "mixed" for a pool of several.
    pub distribution: String,
    pub envelope: f64,
    pub days: TrainingDays,
    /// The forecast days validation draws from (one for the paper's setting), and its noise.
    pub validation_nominals: Vec<Day>,
    pub validation_noise: NoiseModel,
    pub env: EnvConfig,
    pub agent: AgentConfig,
    pub eval_every: u64,
    pub validation_days: u64,
    /// Lay the tariff families over the validation days in turn (`Validation::new`).
    pub validation_tariff_families: bool,
    /// Ship the checkpoint with the lowest validation gap among those meeting the end target
    /// on at least 95 % of validation days, rather than the last one.
    pub select_best_checkpoint: bool,
    /// Compare checkpoints by the pooled gap (`ValidationFigures::pooled_gap_pct`) instead of
    /// the mean of per-day gaps.
    pub select_on_pooled_gap: bool,
    pub command: String,
    /// Start from these weights (a policy file of the same algorithm, network and observation:
    /// `--init-from`) instead of the seed's initial ones, with the file's name for errors.
    pub init: Option<(Vec<u8>, String)>,
}

/// The end-target share a checkpoint needs on the validation days to be selectable.
pub const SELECTABLE_END_TARGET_SHARE: f64 = 0.95;

/// How the shipped checkpoint is chosen, as the manifest says it.
fn selection_rule(request: &TrainRequest<'_>) -> &'static str {
    match (request.select_best_checkpoint, request.select_on_pooled_gap) {
        (true, false) => {
            "the checkpoint with the lowest mean validation gap among those meeting the end target on at least 95 % of validation days (the last one if none does)"
        }
        (true, true) => {
            "the checkpoint with the lowest pooled validation gap (total cost over the optimum's) among those meeting the end target on at least 95 % of validation days (the last one if none does)"
        }
        (false, _) => "the last checkpoint",
    }
}

/// Load the kept checkpoint's weights (`Some((step, weights))`) into `agent`, and say which
/// step and curve point the policy is: the kept one, or the last without one.
fn restore_checkpoint(
    agent: &mut dyn Agent,
    best: Option<(u64, Vec<u8>)>,
    curve: &[CurvePoint],
) -> Result<(u64, CurvePoint)> {
    let last = curve.last().cloned().unwrap_or_default();
    Ok(match best {
        Some((step, weights)) => {
            agent.load_safetensors(&weights, "best checkpoint")?;
            let point = curve.iter().find(|p| p.step == step).cloned();
            (step, point.unwrap_or(last))
        }
        None => (last.step, last),
    })
}

pub fn train(
    request: TrainRequest<'_>,
    on_progress: &mut dyn FnMut(u64, &CurvePoint),
) -> Result<TrainedPolicy> {
    let validation = Validation::new(
        &request.validation_nominals,
        &request.validation_noise,
        request.validation_days,
        request.validation_tariff_families,
        &request.env,
    )?;
    let start = std::time::Instant::now();
    // (validation gap, step, weights) of the best selectable checkpoint so far.
    let mut best: Option<(f64, u64, Vec<u8>)> = None;
    let mut agent = request.agent.build(request.env.clone())?;
    if let Some((weights, file)) = &request.init {
        agent.load_safetensors(weights, file)?;
    }
    if agent.day_replay() > 0.0 && matches!(request.days, TrainingDays::Profile { .. }) {
        bail!(
            "day_replay replays the calendar's drawn days: it needs --calendar, not one profile day"
        );
    }
    let curve = agent::train(
        agent.as_mut(),
        request.agent.seed(),
        &|| request.days.environment(&request.env),
        request.eval_every,
        &mut |agent, step| {
            let f = validation.figures(agent)?;
            let (gap, share) = if request.select_on_pooled_gap {
                (f.pooled_gap_pct, f.end_target_share)
            } else {
                (f.mean_gap_pct, f.end_target_share)
            };
            let better = best.as_ref().is_none_or(|(g, _, _)| gap < *g);
            if request.select_best_checkpoint && share >= SELECTABLE_END_TARGET_SHARE && better {
                best = Some((gap, step, agent.to_safetensors(BTreeMap::new())?));
            }
            Ok((f.mean_cost, f.mean_gap_pct, f.end_target_share))
        },
        on_progress,
    )?;
    let wall_time_s = start.elapsed().as_secs_f64();
    let last = curve.last().cloned().unwrap_or_default();
    let best = best.map(|(_, step, weights)| (step, weights));
    let (selected_step, selected) = restore_checkpoint(agent.as_mut(), best, &curve)?;
    let manifest = trained_manifest(
        &request,
        agent.as_ref(),
        (selected_step, &selected),
        &last,
        wall_time_s,
    );
    Ok(TrainedPolicy {
        agent,
        curve,
        manifest,
    })
}

/// The manifest of a finished training: the request, the agent's shape and settings, and the
/// kept checkpoint's (`selected_step`, its curve point `selected`) validation figures.
fn trained_manifest(
    request: &TrainRequest<'_>,
    agent: &dyn Agent,
    (selected_step, selected): (u64, &CurvePoint),
    last: &CurvePoint,
    wall_time_s: f64,
) -> PolicyManifest {
    let algorithm = request.agent.algorithm();
    let (sac, settings) = match &request.agent {
        AgentConfig::Sac(config) => (Some(config.clone()), None),
        _ => (None, Some(agent.settings())),
    };
    PolicyManifest {
        format: POLICY_FORMAT.into(),
        format_version: POLICY_FORMAT_VERSION,
        algorithm,
        region: request.region.into(),
        distribution: request.distribution.clone(),
        envelope: request.envelope,
        env: request.env.clone(),
        network: agent.network_shape(),
        observation: observation_names(&request.env),
        training: TrainingRecord {
            command: request.command.clone(),
            git_commit: git_commit(),
            sac,
            settings,
            seed: request.agent.seed(),
            selected_step,
            selection: selection_rule(request).into(),
            steps_per_second: last.step as f64 / wall_time_s,
            threads: candle_core::utils::get_num_threads(),
            trainer_version: env!("CARGO_PKG_VERSION").into(),
            training_days: request.days.describe(),
            // What was taken: vectorised agents step every environment at once, so up to
            // `num_envs - 1` past the total asked for.
            training_steps: last.step,
            validation_seeds: format!(
                "{}..{}",
                VALIDATION_SEED_BASE,
                VALIDATION_SEED_BASE + request.validation_days
            ),
            wall_time_s,
        },
        evaluation: ValidationRecord {
            held_out_seeds_from: evaluation::EVALUATION_SEED_BASE,
            mean_cost: selected.eval_cost,
            mean_gap_pct: selected.eval_gap_pct,
            share_meeting_end_target: selected.eval_end_target_share,
            step: selected_step,
            tariff_families: request.validation_tariff_families,
            validation_days: request.validation_days,
        },
        ensemble: Vec::new(),
        ensemble_action: Default::default(),
        ensemble_late_spike: None,
        ensemble_evaluation: None,
    }
}

/// The learning curve as CSV, one `CurvePoint` a row.
pub fn curve_csv(curve: &[CurvePoint]) -> Result<String> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    for point in curve {
        writer.serialize(point)?;
    }
    Ok(String::from_utf8(writer.into_inner()?)?)
}

/// Read a learning-curve file back.
pub fn read_curve(path: &Path) -> Result<Vec<CurvePoint>> {
    let mut reader =
        csv::Reader::from_path(path).with_context(|| format!("cannot read {}", path.display()))?;
    reader
        .deserialize()
        .enumerate()
        .map(|(i, row)| row.with_context(|| format!("{}: row {}", path.display(), i + 2)))
        .collect()
}

/// Write `<stem>.safetensors`, `<stem>.json` and `<stem>.curve.csv` into `dir`.
pub fn write(trained: &TrainedPolicy, dir: &Path, stem: &str) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let m = &trained.manifest;
    let metadata = BTreeMap::from([
        ("region".to_string(), m.region.clone()),
        ("distribution".to_string(), m.distribution.clone()),
        ("obs_mode".to_string(), format!("{:?}", m.env.obs_mode)),
        (
            "action_mode".to_string(),
            format!("{:?}", m.env.action_mode),
        ),
        ("hidden".to_string(), format!("{:?}", m.network.hidden)),
    ]);
    let weights = dir.join(format!("{stem}.safetensors"));
    std::fs::write(&weights, trained.agent.to_safetensors(metadata)?)
        .with_context(|| format!("cannot write {}", weights.display()))?;
    let manifest = dir.join(format!("{stem}.json"));
    std::fs::write(&manifest, serde_json::to_string_pretty(m)? + "\n")
        .with_context(|| format!("cannot write {}", manifest.display()))?;
    let curve = dir.join(format!("{stem}.curve.csv"));
    std::fs::write(&curve, curve_csv(&trained.curve)?)
        .with_context(|| format!("cannot write {}", curve.display()))?;
    Ok(weights)
}

impl TrainedPolicy {
    /// One line for the terminal: steps, time, and the kept checkpoint's validation figures.
    pub fn summary(&self) -> String {
        let (t, e) = (&self.manifest.training, &self.manifest.evaluation);
        format!(
            "{} steps in {:.1} s ({:.0} steps/s); step {} kept: validation gap {:.2} %, end target met on {:.0} %",
            t.training_steps,
            t.wall_time_s,
            t.steps_per_second,
            e.step,
            e.mean_gap_pct,
            100.0 * e.share_meeting_end_target
        )
    }
}

/// Load the policy that acts for a region and distribution in `setting`: the first one `dir`
/// has in `policy::policy_names_for`'s order; `None` when there is none.
pub fn load_policy(
    dir: &Path,
    region: &str,
    distribution: Distribution,
    setting: PolicySetting,
) -> Result<Option<(LearnedPolicy, PolicyManifest)>> {
    let names = bess_core::policy::policy_names_for(region, distribution.name(), setting);
    let Some(stem) = names
        .iter()
        .find(|n| dir.join(format!("{n}.json")).exists())
    else {
        return Ok(None);
    };
    let manifest_path = dir.join(format!("{stem}.json"));
    let manifest = std::fs::read_to_string(&manifest_path)
        .with_context(|| format!("cannot read {}", manifest_path.display()))?;
    let weights_path = dir.join(format!("{stem}.safetensors"));
    let weights = std::fs::read(&weights_path)
        .with_context(|| format!("cannot read {}", weights_path.display()))?;
    let file = dir.join(stem).display().to_string();
    Ok(Some(LearnedPolicy::load(&manifest, &weights, &file)?))
}
