//! Trained policies: the file format and the inference-side forward pass.
//!
//! A policy is two files written by `trainer train-sac` or `trainer train`: `<name>.safetensors`
//! (candle's own format: the actor's tensors, named as candle-nn names them, f32) and
//! `<name>.json` (`PolicyManifest`: what the network expects, which algorithm made it and how).
//! This module reads them without candle, with nalgebra, so the browser can act with the same
//! weights. Every algorithm's actor has the same layers (`actor.fc1`, `actor.fc2`,
//! `actor.fc_mean`); what differs is how the output becomes an action (`Squash`): `tanh` for
//! SAC's squashed Gaussian and DDPG's and TD3's deterministic actors, a clip to [-1, 1] for
//! PPO's and A2C's unsquashed Gaussians.
//!
//! An ensemble (format 2, `trainer ensemble`) is several trainings' actors in one file: the
//! first under the plain names, each further one under its `EnsembleMember::tensor_prefix`;
//! it acts with the mean of their actions (`PolicyNet::act`).

use crate::action::ChargeReach;
use crate::config::SystemConfig;
use crate::env::EnvConfig;
use crate::observation::{ObsMode, observe};
use crate::scenario::{Day, Scenario};
use crate::solver::{Controller, DecisionContext, PlanReport, SetPoint, Solver, SolverError};
use nalgebra::{DMatrix, DVector};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use thiserror::Error;

/// Bumped whenever the tensor layout or the manifest's meaning changes.
pub const POLICY_FORMAT_VERSION: u32 = 1;
/// A manifest with an `ensemble` (further actors in the same file). Its own number, so that a
/// reader that knows only one actor refuses the file instead of acting with its first actor.
pub const ENSEMBLE_FORMAT_VERSION: u32 = 2;
pub const POLICY_FORMAT: &str = "bess-sac-policy";
/// The actor's layers, in order; each has `.weight` `[out, in]` and `.bias` `[out]`.
pub const ACTOR_HIDDEN_LAYERS: [&str; 2] = ["actor.fc1", "actor.fc2"];
/// The actor's output layer: the Gaussian's mean (SAC, PPO, A2C) or the deterministic action
/// before its squash (DDPG's and TD3's `fc_mu`).
pub const ACTOR_MEAN_LAYER: &str = "actor.fc_mean";
pub const ACTOR_LOG_STD_LAYER: &str = "actor.fc_logstd";

/// A manifest's `distribution` for a policy trained on several noise models at once.
pub const MIXED_NOISE: &str = "mixed";
/// A manifest's `region` for a policy trained on every region's days.
pub const ALL_REGIONS: &str = "ALL";

/// Which kind of policy a run asks for first.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicySetting {
    /// The paper's setting exactly: 13 June 2023, its AEMO tariff, the default battery and
    /// envelope. The policies trained on that one day (SPEC §4.1) act, as the paper's tables
    /// have them.
    PaperDay,
    /// Any other day, tariff or setting: a policy trained across the calendar acts first.
    AnyDay,
}

/// The policies (`<REGION>_<distribution>`) that may act for a region and distribution, in
/// the order they are preferred. On the paper's day: trained for exactly that pair, for the
/// region on mixed noise, for every region on that noise, for every region on mixed noise.
/// On any other day the policies trained across the calendar (mixed noise, a region's or all
/// regions') come before the paper's per-pair ones, which have seen one day only. Last, in
/// both, the region's uniform-noise policy, so SAC answers for every distribution, `none`
/// included; callers say when the policy acting was trained on another noise (`trained_for`).
pub fn policy_names_for(region: &str, distribution: &str, setting: PolicySetting) -> [String; 5] {
    let region = region.to_ascii_uppercase();
    let pair = format!("{region}_{distribution}");
    let fallback = format!("{region}_uniform");
    let [region_mixed, all_pair, all_mixed] = pooled_policy_names(&region, distribution);
    match setting {
        PolicySetting::PaperDay => [pair, region_mixed, all_pair, all_mixed, fallback],
        PolicySetting::AnyDay => [region_mixed, all_pair, all_mixed, pair, fallback],
    }
}

/// The names of the policies that pool noise or regions, in the order they are preferred:
/// the region's on mixed noise, every region's on that noise, every region's on mixed noise.
/// Across the calendar these are the ones trained for any day.
pub fn pooled_policy_names(region: &str, distribution: &str) -> [String; 3] {
    let region = region.to_ascii_uppercase();
    [
        format!("{region}_{MIXED_NOISE}"),
        format!("{ALL_REGIONS}_{distribution}"),
        format!("{ALL_REGIONS}_{MIXED_NOISE}"),
    ]
}

/// Whether the policy named `name` was trained on `distribution`'s noise (its own, or mixed).
pub fn trained_for(name: &str, distribution: &str) -> bool {
    name.rsplit_once('_')
        .is_some_and(|(_, noise)| noise == distribution || noise == MIXED_NOISE)
}

/// The learning algorithm a policy was trained with.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// Soft Actor-Critic (Haarnoja et al. 2018): every manifest before the comparison.
    #[default]
    Sac,
    /// Deep Deterministic Policy Gradient (Lillicrap et al. 2016).
    Ddpg,
    /// Twin Delayed DDPG (Fujimoto et al. 2018).
    Td3,
    /// Proximal Policy Optimization (Schulman et al. 2017).
    Ppo,
    /// Advantage Actor-Critic, synchronous (Mnih et al. 2016).
    A2c,
}

impl Algorithm {
    pub const ALL: [Algorithm; 5] = [
        Algorithm::Sac,
        Algorithm::Ddpg,
        Algorithm::Td3,
        Algorithm::Ppo,
        Algorithm::A2c,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Sac => "sac",
            Algorithm::Ddpg => "ddpg",
            Algorithm::Td3 => "td3",
            Algorithm::Ppo => "ppo",
            Algorithm::A2c => "a2c",
        }
    }

    /// As the papers and tables write it.
    pub fn label(self) -> &'static str {
        match self {
            Algorithm::Sac => "SAC",
            Algorithm::Ddpg => "DDPG",
            Algorithm::Td3 => "TD3",
            Algorithm::Ppo => "PPO",
            Algorithm::A2c => "A2C",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|a| a.name().eq_ignore_ascii_case(name))
    }

    /// How its actor's output becomes an action in [-1, 1].
    pub fn squash(self) -> &'static str {
        match self {
            Algorithm::Sac | Algorithm::Ddpg | Algorithm::Td3 => "tanh",
            Algorithm::Ppo | Algorithm::A2c => "clip",
        }
    }

    fn is_sac(&self) -> bool {
        *self == Algorithm::Sac
    }
}

/// How an ensemble's actors' actions (each squashed to [-1, 1]) become one action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnsembleAction {
    /// Their mean: every format-2 file before the field was written.
    #[default]
    Mean,
    /// Their mean, but where they are split (`SPLIT_ACTION`) their median. Where some members
    /// would charge and others discharge, the mean lands near idle, which in a deep negative
    /// window is the dearest move of all (EXPERIMENTS.md, "The members' middle action"); the
    /// median of an odd count is one member's own action, on the majority's side (of two
    /// members it is their mean, so this needs three or more to differ).
    MedianWhereSplit,
}

impl EnsembleAction {
    pub const ALL: [EnsembleAction; 2] = [EnsembleAction::Mean, EnsembleAction::MedianWhereSplit];

    /// As the manifest writes it.
    pub fn name(self) -> &'static str {
        match self {
            EnsembleAction::Mean => "mean",
            EnsembleAction::MedianWhereSplit => "median-where-split",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }

    fn is_mean(&self) -> bool {
        *self == EnsembleAction::Mean
    }

    /// One action component from the members' (`values`, reordered in place).
    fn combine(self, values: &mut [f64]) -> f64 {
        let n = values.len();
        let mean = values.iter().sum::<f64>() / n as f64;
        if self.is_mean() {
            return mean;
        }
        let split = members_split(values);
        values.sort_by(f64::total_cmp);
        match (split, n % 2) {
            (false, _) => mean,
            (true, 1) => values[n / 2],
            (true, _) => (values[n / 2 - 1] + values[n / 2]) / 2.0,
        }
    }
}

/// An ensemble's late-spike members and the gate that lets them act instead of the others
/// (EXPERIMENTS.md, "Late-spike members that act only on a late spike's day"). The members
/// trained for a spike at the day's end pay for it on the days without one, so they act only
/// on a day whose forecast holds one, and the day-to-day members on every other day. The gate
/// reads the day's forecast once, before the first interval, so one group acts the whole day,
/// including the hours it must charge ahead.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LateSpikeMembers {
    /// The first of them among the actors (0 is the file's first actor); the actors before it
    /// are the day-to-day members.
    pub first_actor: usize,
    /// The gate opens on a forecast price in an interval starting in the day's last
    /// `last_hours` hours, where the end target binds ...
    pub last_hours: f64,
    /// ... at least this many $/kWh above the day's median forecast price (so a flat day of any
    /// level, or a real tariff scaled up, keeps it shut).
    pub above_median: f64,
}

impl LateSpikeMembers {
    /// The gate of the shipped ensemble: the last two hours, 1 $/kWh above the median.
    pub const LAST_HOURS: f64 = 2.0;
    pub const ABOVE_MEDIAN: f64 = 1.0;

    /// Whether `day`'s forecast opens the gate.
    pub fn opens(&self, day: &Day) -> bool {
        let median = crate::baselines::percentile(&day.tariff, 0.5);
        let from_h = day.len() as f64 * day.dt_h - self.last_hours;
        day.tariff
            .iter()
            .enumerate()
            .any(|(i, &p)| i as f64 * day.dt_h >= from_h - 1e-9 && p >= median + self.above_median)
    }

    /// Its fields are in range for an ensemble of `actors`: both groups non-empty, a window
    /// within the day, a finite margin.
    fn check(&self, actors: usize) -> Result<(), String> {
        if !(1..actors).contains(&self.first_actor) {
            return Err(format!(
                "ensemble_late_spike.first_actor {} must leave at least one actor on each side (1..{actors})",
                self.first_actor
            ));
        }
        if !(self.last_hours > 0.0 && self.last_hours <= 24.0) {
            return Err(format!(
                "ensemble_late_spike.last_hours {} is not in (0, 24]",
                self.last_hours
            ));
        }
        if !(self.above_median.is_finite() && self.above_median >= 0.0) {
            return Err(format!(
                "ensemble_late_spike.above_median {} is not a finite price of 0 $/kWh or more",
                self.above_median
            ));
        }
        Ok(())
    }
}

/// Members are split when one asks more than this each way of idle (an action in [-1, 1]:
/// at the calendar policy's headroom of 1.2, 360 kW of a 1,000 kW battery).
pub const SPLIT_ACTION: f64 = 0.3;

/// Whether the members' actions (one component of each) are split: some ask more than
/// `SPLIT_ACTION` one way of idle, some the other.
pub fn members_split(values: &[f64]) -> bool {
    values.iter().any(|&v| v < -SPLIT_ACTION) && values.iter().any(|&v| v > SPLIT_ACTION)
}

/// Network shape as recorded in the manifest and the safetensors metadata.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetworkShape {
    pub obs_len: usize,
    pub hidden: Vec<usize>,
    pub action_len: usize,
    /// Hidden activation ("relu", the only one) and how the output layer becomes an action:
    /// "tanh" or "clip" (to [-1, 1]; `Algorithm::squash`).
    pub activation: String,
    pub squash: String,
}

/// Everything recorded beside the weights. `training` and `evaluation` are free-form JSON
/// written by the trainer (hyperparameters, command, seed, timings, figures).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyManifest {
    pub format: String,
    pub format_version: u32,
    /// Absent in SAC's files (every policy before the algorithm comparison was SAC's).
    #[serde(default, skip_serializing_if = "Algorithm::is_sac")]
    pub algorithm: Algorithm,
    pub region: String,
    pub distribution: String,
    pub envelope: f64,
    /// The MDP the policy was trained on (modes, system, reward weights).
    pub env: EnvConfig,
    pub network: NetworkShape,
    /// Observation component names, in order (SPEC §3), with their scaling.
    pub observation: Vec<String>,
    pub training: TrainingRecord,
    pub evaluation: ValidationRecord,
    /// Format 2: the actors after the first (whose record is `training` and `evaluation`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ensemble: Vec<EnsembleMember>,
    /// Format 2: how the actors' actions become one (absent: their mean).
    #[serde(default, skip_serializing_if = "EnsembleAction::is_mean")]
    pub ensemble_action: EnsembleAction,
    /// Format 2: the actors from `first_actor` on act only on a day whose forecast holds a late
    /// spike, the others on every other day (absent: every actor acts every day).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ensemble_late_spike: Option<LateSpikeMembers>,
    /// Format 2: the ensemble itself, acting as it acts, on the validation days its first
    /// member's checkpoint was chosen on (`evaluation` is that member's, not the ensemble's).
    /// Absent in ensembles written before `trainer ensemble` scored them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ensemble_evaluation: Option<EnsembleValidation>,
}

/// An ensemble scored on its first member's validation days (the same seeds, days, noise and
/// tariffs its training rebuilt), by `trainer ensemble`. Fields in alphabetical order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnsembleValidation {
    pub mean_cost: f64,
    pub mean_gap_pct: f64,
    /// The days' adjusted cost in total over the optimum's, less one (per tariff family, then
    /// their mean): the figure `--select-on-pooled-gap` chooses checkpoints by.
    pub pooled_gap_pct: f64,
    pub share_meeting_end_target: f64,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub tariff_families: bool,
    pub validation_days: u64,
}

/// One more actor of an ensemble: its tensors are the first actor's names with
/// `tensor_prefix` before them, in the same safetensors file; the rest says where it came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnsembleMember {
    /// The member's own files as `trainer ensemble` read them (`<folder>/<stem>`).
    pub policy: String,
    pub tensor_prefix: String,
    pub training: TrainingRecord,
    pub evaluation: ValidationRecord,
}

/// SAC hyperparameters; `Default` holds SPEC §4.1 (paper Table III) and the usual SAC defaults.
/// Names follow CleanRL / SB3.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacConfig {
    /// Environment steps in total (warm-up included).
    pub total_timesteps: u64,
    /// Adam step size of actor, critics and temperature (paper: 5e-4).
    pub learning_rate: f64,
    /// Anneal the step size linearly from `learning_rate` to zero over the run (SB3's linear
    /// schedule); false keeps it constant, as the SAC paper does.
    #[serde(default)]
    pub linear_lr_decay: bool,
    /// Replay buffer capacity (paper: 10,000).
    pub buffer_size: usize,
    /// Uniform-random steps before learning starts (paper: 500).
    pub learning_starts: u64,
    pub batch_size: usize,
    pub gamma: f64,
    /// Polyak factor of the target critics.
    pub tau: f64,
    /// Learn the entropy temperature (target entropy -dim(action)).
    pub autotune: bool,
    /// Initial (or fixed, without autotune) temperature.
    pub alpha: f64,
    /// Hidden layer widths (paper: 2 x 64).
    pub hidden: Vec<usize>,
    pub seed: u64,
    /// Weight of the imitation term in the actor's loss: the mean squared distance of the
    /// deterministic action from the optimal action of the forecast day at the state visited
    /// (`optimum::ValueFunctions`). 0, the SAC paper, leaves it out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub demo_weight: f64,
    /// Weight of the regret term in the actor's loss: what the deterministic action costs
    /// against the forecast day's optimal one from the state visited,
    /// `Q*_t(s, a) - V*_t(s)` (`ValueFunctions::cost_to_go`) in the reward's units
    /// ($ / `cost_scale`) — AggreVaTe's cost-sensitive imitation (Ross & Bagnell, 2014), which
    /// weighs each mistake by the money it loses where `demo_weight` weighs every one alike.
    /// 0 leaves it out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub regret_weight: f64,
    /// Where the forecast day has several optimal moves (at the top of a negative-price window
    /// a full charge and a full discharge cost the same, idle between them the most), the
    /// imitation target of `demo_weight` is the near-optimal move nearest the actor's own
    /// action rather than the one the DP's tie-break chose: the moves of the regret table
    /// whose regret lies within this share of the row's range above its least, and the DP's
    /// own. So the squared distance no longer pulls the actor onto the ridge between two answers
    /// (multiple-choice imitation, Guzman-Rivera et al. 2012). Needs `demo_weight` and
    /// `regret_weight` (the table); 0 leaves the DP's action as the target.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub demo_nearest_optimal: f64,
    /// Share of each replay batch drawn in proportion to the square root of the regret the
    /// deterministic action had at the row's state when the row was last in a batch (proportional
    /// prioritised replay, Schaul et al. 2016, with the imitation's regret as the priority);
    /// the rest is drawn uniformly. It puts the actor's updates where its mistakes cost money:
    /// on the validation days a hundredth of the intervals hold two fifths of the policy's
    /// dollars above the optimum (EXPERIMENTS.md). Needs `regret_weight`; 0 (uniform) leaves it out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub regret_replay: f64,
    /// Share of the training episodes that start again a day kept for its regret: the 256
    /// forecasts on which the policy's moves, priced by the DP, made the largest gaps
    /// (prioritised level replay, Jiang et al. 2021; `day_replay.rs` in the trainer), with
    /// fresh noise. 0 leaves it out.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub day_replay: f64,
    /// Run the update written out by hand on plain buffers (the trainer's `sac_hand.rs`)
    /// instead of through candle's autograd: the same update, faster, its weights equal to the
    /// autograd update's to rounding, not to the bit. Not with `regret_replay`.
    #[serde(default, skip_serializing_if = "is_false")]
    pub hand_written_update: bool,
}

/// serde's `skip_serializing_if` for a setting that is off by default (here and in the
/// trainer's algorithm settings), so a manifest names only the settings that were used.
pub fn is_false(x: &bool) -> bool {
    !*x
}

/// As `is_false`, for a weight whose default 0 leaves its term out.
pub fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            total_timesteps: 40_000,
            learning_rate: 5e-4,
            linear_lr_decay: false,
            buffer_size: 10_000,
            learning_starts: 500,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            autotune: true,
            alpha: 1.0,
            hidden: vec![64, 64],
            seed: 1,
            demo_weight: 0.0,
            regret_weight: 0.0,
            demo_nearest_optimal: 0.0,
            regret_replay: 0.0,
            day_replay: 0.0,
            hand_written_update: false,
        }
    }
}

/// How a policy was trained: the command, seed and commit that made it, and what it cost.
/// Fields in alphabetical order, as the files have always had them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingRecord {
    pub command: String,
    pub git_commit: String,
    /// The SAC settings (SAC's policies), or
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        serialize_with = "sorted_keys"
    )]
    pub sac: Option<SacConfig>,
    /// the other algorithms' settings, by their CleanRL / SB3 names.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        serialize_with = "sorted_keys"
    )]
    pub settings: Option<serde_json::Value>,
    pub seed: u64,
    pub selected_step: u64,
    /// How the shipped checkpoint was chosen.
    pub selection: String,
    pub steps_per_second: f64,
    /// What candle's kernels ran on (1 unless `RAYON_NUM_THREADS` said otherwise).
    pub threads: usize,
    pub trainer_version: String,
    /// Where the training days came from.
    pub training_days: String,
    pub training_steps: u64,
    /// `FIRST..END` (end excluded) of the validation days' seeds.
    pub validation_seeds: String,
    pub wall_time_s: f64,
}

impl TrainingRecord {
    /// A numeric setting by its name, from `sac` or `settings`.
    pub fn setting(&self, name: &str) -> Option<f64> {
        let settings = match &self.sac {
            Some(sac) => serde_json::to_value(sac).ok()?,
            None => self.settings.clone()?,
        };
        settings.get(name)?.as_f64()
    }
}

/// The kept checkpoint on the validation days. Fields in alphabetical order, as in the files.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationRecord {
    pub held_out_seeds_from: u64,
    pub mean_cost: f64,
    pub mean_gap_pct: f64,
    pub share_meeting_end_target: f64,
    /// The environment step of the kept checkpoint.
    pub step: u64,
    /// Validation day `k` carried a tariff of family `TariffFamily::ALL[k % 7]` (real first).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub tariff_families: bool,
    pub validation_days: u64,
}

/// Serialise through a JSON value, whose map sorts keys: the manifests have always held the
/// SAC settings in alphabetical order, and re-training must write the same bytes.
fn sorted_keys<T: Serialize, S: serde::Serializer>(value: &T, s: S) -> Result<S::Ok, S::Error> {
    serde_json::to_value(value)
        .map_err(serde::ser::Error::custom)?
        .serialize(s)
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum PolicyError {
    #[error("{file}: not a policy manifest: {message}")]
    Manifest { file: String, message: String },
    #[error(
        "{file}: format `{format}` version {version}, this build reads `{POLICY_FORMAT}` version {POLICY_FORMAT_VERSION}"
    )]
    Version {
        file: String,
        format: String,
        version: u32,
    },
    #[error("{file}: not a safetensors file: {message}")]
    Safetensors { file: String, message: String },
    #[error("{file}: tensor `{name}` is missing")]
    MissingTensor { file: String, name: String },
    #[error("{file}: tensor `{name}` has shape {got:?}, expected {expected:?}")]
    Shape {
        file: String,
        name: String,
        got: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("{file}: tensor `{name}` is {dtype}, expected F32")]
    Dtype {
        file: String,
        name: String,
        dtype: String,
    },
    #[error("{file}: tensor `{name}` holds a non-finite value")]
    NotFinite { file: String, name: String },
    #[error("{file}: {message}")]
    Mismatch { file: String, message: String },
}

impl PolicyManifest {
    pub fn from_json(text: &str, file: &str) -> Result<Self, PolicyError> {
        let manifest: PolicyManifest =
            serde_json::from_str(text).map_err(|e| PolicyError::Manifest {
                file: file.into(),
                message: e.to_string(),
            })?;
        let one_actor = manifest.format_version == POLICY_FORMAT_VERSION;
        if manifest.format != POLICY_FORMAT
            || !(one_actor || manifest.format_version == ENSEMBLE_FORMAT_VERSION)
        {
            return Err(PolicyError::Version {
                file: file.into(),
                format: manifest.format,
                version: manifest.format_version,
            });
        }
        manifest.check_ensemble(file)?;
        manifest.env.validate().map_err(|e| PolicyError::Manifest {
            file: file.into(),
            message: format!("env: {e}"),
        })?;
        let obs_len = manifest.env.obs_len();
        let action_len = manifest.env.action_mode.action_len();
        let n = &manifest.network;
        if n.squash != manifest.algorithm.squash() {
            return Err(PolicyError::Mismatch {
                file: file.into(),
                message: format!(
                    "squash `{}` is not {}'s `{}`",
                    n.squash,
                    manifest.algorithm.label(),
                    manifest.algorithm.squash()
                ),
            });
        }
        if n.obs_len != obs_len
            || n.action_len != action_len
            || n.activation != "relu"
            || n.hidden.is_empty()
        {
            return Err(PolicyError::Mismatch {
                file: file.into(),
                message: format!(
                    "network {n:?} does not fit the {:?} observation ({obs_len}{}) and {:?} action ({action_len}) modes",
                    manifest.env.obs_mode,
                    if manifest.env.time_left {
                        ", time left included"
                    } else {
                        ""
                    },
                    manifest.env.action_mode
                ),
            });
        }
        // The layout is written out for the reader; it must be the one the env config builds.
        let layout = observation_names(&manifest.env);
        if manifest.observation != layout {
            return Err(PolicyError::Mismatch {
                file: file.into(),
                message: format!(
                    "observation {:?} is not the layout of the manifest's env, {layout:?}",
                    manifest.observation
                ),
            });
        }
        Ok(manifest)
    }

    /// Version 1 holds one actor, version 2 more than one, each under its own prefix.
    fn check_ensemble(&self, file: &str) -> Result<(), PolicyError> {
        let mismatch = |message: String| PolicyError::Mismatch {
            file: file.into(),
            message,
        };
        let one_actor = self.format_version == POLICY_FORMAT_VERSION;
        if one_actor != self.ensemble.is_empty() {
            return Err(mismatch(format!(
                "format version {} with {} ensemble members: version {POLICY_FORMAT_VERSION} holds one actor, version {ENSEMBLE_FORMAT_VERSION} an ensemble",
                self.format_version,
                self.ensemble.len()
            )));
        }
        if one_actor && !self.ensemble_action.is_mean() {
            return Err(mismatch(format!(
                "ensemble_action {:?} in a one-actor file (format version {POLICY_FORMAT_VERSION})",
                self.ensemble_action
            )));
        }
        if one_actor && self.ensemble_evaluation.is_some() {
            return Err(mismatch(format!(
                "ensemble_evaluation in a one-actor file (format version {POLICY_FORMAT_VERSION}): its figures are `evaluation`"
            )));
        }
        if let Some(late) = &self.ensemble_late_spike {
            late.check(self.ensemble.len() + 1).map_err(mismatch)?;
        }
        let mut prefixes = vec![""];
        for member in &self.ensemble {
            let prefix = member.tensor_prefix.as_str();
            if prefix.is_empty() || prefixes.contains(&prefix) {
                return Err(mismatch(format!(
                    "ensemble member `{}`: tensor_prefix `{prefix}` is empty or repeated",
                    member.policy
                )));
            }
            prefixes.push(prefix);
        }
        Ok(())
    }

    /// Every actor's tensor-name prefix, the first actor's (`""`) first.
    pub fn tensor_prefixes(&self) -> Vec<&str> {
        std::iter::once("")
            .chain(self.ensemble.iter().map(|m| m.tensor_prefix.as_str()))
            .collect()
    }
}

/// One dense layer, `y = W x + b`, in f32 like the candle side.
#[derive(Clone, Debug, PartialEq)]
struct Dense {
    weight: DMatrix<f32>,
    bias: DVector<f32>,
}

/// One actor's deterministic forward pass: `tanh(mean(obs))`, or `mean(obs)` clipped to
/// [-1, 1] (`NetworkShape::squash`).
#[derive(Clone, Debug, PartialEq)]
struct Actor {
    hidden: Vec<Dense>,
    mean: Dense,
    clip: bool,
}

/// A policy's actors (one, or an ensemble's) and their mean action.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyNet {
    actors: Vec<Actor>,
    combine: EnsembleAction,
    late_spike: Option<LateSpikeMembers>,
}

fn dense(
    tensors: &SafeTensors<'_>,
    file: &str,
    name: &str,
    inputs: usize,
    outputs: usize,
) -> Result<Dense, PolicyError> {
    let read = |suffix: &str, shape: Vec<usize>| -> Result<Vec<f32>, PolicyError> {
        let full = format!("{name}.{suffix}");
        let view = tensors
            .tensor(&full)
            .map_err(|_| PolicyError::MissingTensor {
                file: file.into(),
                name: full.clone(),
            })?;
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(PolicyError::Dtype {
                file: file.into(),
                name: full,
                dtype: format!("{:?}", view.dtype()),
            });
        }
        if view.shape() != shape.as_slice() {
            return Err(PolicyError::Shape {
                file: file.into(),
                name: full,
                got: view.shape().to_vec(),
                expected: shape,
            });
        }
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if values.iter().any(|v| !v.is_finite()) {
            return Err(PolicyError::NotFinite {
                file: file.into(),
                name: full,
            });
        }
        Ok(values)
    };
    let weight = read("weight", vec![outputs, inputs])?;
    let bias = read("bias", vec![outputs])?;
    Ok(Dense {
        weight: DMatrix::from_row_slice(outputs, inputs, &weight),
        bias: DVector::from_vec(bias),
    })
}

impl PolicyNet {
    /// Read the actor from safetensors bytes and check every tensor against `shape`.
    pub fn from_safetensors(
        bytes: &[u8],
        shape: &NetworkShape,
        file: &str,
    ) -> Result<Self, PolicyError> {
        Self::ensemble_from_safetensors(bytes, shape, &[""], file)
    }

    /// Read one actor for each tensor-name prefix (`PolicyManifest::tensor_prefixes`).
    pub fn ensemble_from_safetensors(
        bytes: &[u8],
        shape: &NetworkShape,
        prefixes: &[&str],
        file: &str,
    ) -> Result<Self, PolicyError> {
        let tensors = SafeTensors::deserialize(bytes).map_err(|e| PolicyError::Safetensors {
            file: file.into(),
            message: e.to_string(),
        })?;
        let actors = prefixes
            .iter()
            .map(|prefix| Actor::read(&tensors, shape, prefix, file))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            actors,
            combine: EnsembleAction::Mean,
            late_spike: None,
        })
    }

    /// The same actors, their actions combined by `combine` (the manifest's `ensemble_action`).
    pub fn combining(self, combine: EnsembleAction) -> Self {
        Self { combine, ..self }
    }

    /// The same actors, `late_spike`'s acting only on a late spike's day (the manifest's
    /// `ensemble_late_spike`, checked against the actor count when the manifest was read).
    pub fn with_late_spike_members(self, late_spike: Option<LateSpikeMembers>) -> Self {
        Self { late_spike, ..self }
    }

    pub fn late_spike_members(&self) -> Option<LateSpikeMembers> {
        self.late_spike
    }

    /// The actors that act on the day of forecast `day`: all of them, or, in an ensemble with
    /// late-spike members, the group the day's gate chooses.
    pub fn acting_members(&self, day: &Day) -> Range<usize> {
        match self.late_spike {
            Some(late) if late.opens(day) => late.first_actor..self.actors.len(),
            _ => self.everyday_members(),
        }
    }

    pub fn obs_len(&self) -> usize {
        self.actors[0].hidden[0].weight.ncols()
    }

    pub fn action_len(&self) -> usize {
        self.actors[0].mean.weight.nrows()
    }

    /// How many actors act (1 but for an ensemble).
    pub fn actor_count(&self) -> usize {
        self.actors.len()
    }

    /// How an ensemble's actions are combined (`Mean` for one actor).
    pub fn combine(&self) -> EnsembleAction {
        self.combine
    }

    /// The deterministic action of each of `members` (`acting_members`) at `obs`, in order.
    pub fn member_actions(&self, obs: &[f64], members: Range<usize>) -> Vec<Vec<f64>> {
        self.actors[members].iter().map(|a| a.act(obs)).collect()
    }

    /// The day-to-day members: every actor but an ensemble's late-spike members.
    pub fn everyday_members(&self) -> Range<usize> {
        0..self
            .late_spike
            .map_or(self.actors.len(), |late| late.first_actor)
    }

    /// The deterministic action in [-1, 1]^n for an observation, by the day-to-day members
    /// (`act_members` with `acting_members` lets the day's forecast choose).
    pub fn act(&self, obs: &[f64]) -> Vec<f64> {
        self.act_members(obs, self.everyday_members())
    }

    /// The deterministic action in [-1, 1]^n of `members`: one actor's, or theirs combined
    /// component by component (`EnsembleAction`; each squashed first, so the result is an
    /// action each could take).
    pub fn act_members(&self, obs: &[f64], members: Range<usize>) -> Vec<f64> {
        if members.len() == 1 {
            return self.actors[members.start].act(obs);
        }
        let actions = self.member_actions(obs, members);
        let mut values = vec![0.0; actions.len()];
        (0..actions[0].len())
            .map(|k| {
                for (v, a) in values.iter_mut().zip(&actions) {
                    *v = a[k];
                }
                self.combine.combine(&mut values)
            })
            .collect()
    }
}

impl Actor {
    /// The actor whose tensors are named `prefix` + the layer names, checked against `shape`.
    fn read(
        tensors: &SafeTensors<'_>,
        shape: &NetworkShape,
        prefix: &str,
        file: &str,
    ) -> Result<Self, PolicyError> {
        if shape.hidden.len() != ACTOR_HIDDEN_LAYERS.len() {
            return Err(PolicyError::Mismatch {
                file: file.into(),
                message: format!("expected {} hidden layers", ACTOR_HIDDEN_LAYERS.len()),
            });
        }
        let mut inputs = shape.obs_len;
        let mut hidden = Vec::new();
        for (name, &width) in ACTOR_HIDDEN_LAYERS.iter().zip(&shape.hidden) {
            hidden.push(dense(
                tensors,
                file,
                &format!("{prefix}{name}"),
                inputs,
                width,
            )?);
            inputs = width;
        }
        let mean_layer = format!("{prefix}{ACTOR_MEAN_LAYER}");
        let mean = dense(tensors, file, &mean_layer, inputs, shape.action_len)?;
        let clip = match shape.squash.as_str() {
            "tanh" => false,
            "clip" => true,
            other => {
                return Err(PolicyError::Mismatch {
                    file: file.into(),
                    message: format!("squash `{other}`: expected `tanh` or `clip`"),
                });
            }
        };
        Ok(Self { hidden, mean, clip })
    }

    /// The deterministic action in [-1, 1]^n for an observation (f64 in, f32 inside).
    fn act(&self, obs: &[f64]) -> Vec<f64> {
        let mut x = DVector::from_iterator(obs.len(), obs.iter().map(|&v| v as f32));
        for layer in &self.hidden {
            x = (&layer.weight * &x + &layer.bias).map(|v| v.max(0.0));
        }
        let mean = &self.mean.weight * &x + &self.mean.bias;
        if self.clip {
            mean.iter()
                .map(|&m| f64::from(m.clamp(-1.0, 1.0)))
                .collect()
        } else {
            mean.iter().map(|&m| libm::tanhf(m) as f64).collect()
        }
    }
}

/// A trained policy acting online: it sees only the observation of SPEC §3 (and, in an
/// ensemble with late-spike members, their gate reads the day's forecast: `LateSpikeMembers`).
pub struct LearnedPolicy {
    pub net: PolicyNet,
    pub env: EnvConfig,
    /// Which row it is (`Solver::learned`).
    pub algorithm: Algorithm,
    day: PolicyDay,
}

/// What `begin_day` sets: the manifest's mapping on the day's system (the page may change it),
/// the day's `ChargeReach`, and the actors that act that day (`PolicyNet::acting_members`).
struct PolicyDay {
    mapping: EnvConfig,
    reach: ChargeReach,
    members: Range<usize>,
}

impl LearnedPolicy {
    /// The observation on the day's system, not the manifest's: the SOC and end rooms
    /// (`EnvConfig::soc_room`, `end_room`) count hours at the full power of the battery that acts.
    fn observe(&self, ctx: &DecisionContext<'_>) -> crate::env::Observation {
        observe(&self.day.mapping, ctx.scenario, ctx.t, ctx.soc)
    }

    pub fn new(net: PolicyNet, env: EnvConfig, algorithm: Algorithm) -> Self {
        // Until a day begins, the day-to-day members.
        let members = net.everyday_members();
        Self {
            net,
            day: PolicyDay {
                mapping: env.clone(),
                reach: ChargeReach::default(),
                members,
            },
            env,
            algorithm,
        }
    }

    /// Load from the two files' contents; `file` names them in errors.
    pub fn load(
        manifest_json: &str,
        weights: &[u8],
        file: &str,
    ) -> Result<(Self, PolicyManifest), PolicyError> {
        let manifest = PolicyManifest::from_json(manifest_json, &format!("{file}.json"))?;
        let net = PolicyNet::ensemble_from_safetensors(
            weights,
            &manifest.network,
            &manifest.tensor_prefixes(),
            &format!("{file}.safetensors"),
        )?
        .combining(manifest.ensemble_action)
        .with_late_spike_members(manifest.ensemble_late_spike);
        let policy = Self::new(net, manifest.env.clone(), manifest.algorithm);
        Ok((policy, manifest))
    }
}

impl Controller for LearnedPolicy {
    fn solver(&self) -> Solver {
        Solver::learned(self.algorithm)
    }

    fn begin_day(
        &mut self,
        scenario: &Scenario,
        system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        let mapping = EnvConfig {
            system: system.clone(),
            ..self.env.clone()
        };
        self.day = PolicyDay {
            reach: ChargeReach::new(system, &scenario.nominal),
            members: self.net.acting_members(&scenario.nominal),
            mapping,
        };
        Ok(PlanReport::default())
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        let obs = self.observe(ctx);
        let action = self
            .net
            .act_members(obs.as_slice(), self.day.members.clone());
        let PolicyDay { mapping, reach, .. } = &self.day;
        let (grid_kw, battery_kw) =
            mapping.set_points(ctx.scenario, reach, ctx.t, ctx.soc, &action);
        SetPoint::GridAndBattery {
            grid_kw,
            battery_kw,
        }
    }
}

/// Observation component names for the manifest (SPEC §3 scaling in brackets).
pub fn observation_names(env: &EnvConfig) -> Vec<String> {
    let mut names: Vec<String> = [
        "pv [MW]",
        "demand [MW]",
        "tariff [$/kWh x 10]",
        "battery_cost [$/kWh x 10]",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    match env.obs_mode {
        ObsMode::Unc | ObsMode::Forecast => names.push("p_unc [MW]".into()),
        ObsMode::Entropy => names.extend(
            [
                "entropy demand [bits]",
                "entropy pv [bits]",
                "entropy tariff [bits]",
                "entropy battery_cost [bits]",
            ]
            .map(String::from),
        ),
    }
    names.extend(["soc", "sin(2 pi t / T)", "cos(2 pi t / T)"].map(String::from));
    if env.obs_mode == ObsMode::Forecast {
        names.extend(env.forecast_layout().names());
    } else if env.time_left {
        names.push("time left (T - t) / T".into());
    }
    if env.soc_room {
        names.extend(
            [
                "room to charge to the soft top [h at full power]",
                "room to discharge to the soft bottom [h at full power]",
            ]
            .map(String::from),
        );
    }
    if env.end_room {
        names.push("room to discharge above the end target's reach [h at full power]".into());
    }
    names
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_members_act_with_their_median_and_agreeing_ones_with_their_mean() {
        let combine = |how: EnsembleAction, values: &[f64]| how.combine(&mut values.to_vec());
        let split = EnsembleAction::MedianWhereSplit;
        // Agreeing on a side, or within SPLIT_ACTION of idle: the mean, as `Mean` gives it.
        for values in [[0.9, 0.5, 0.7], [-0.2, 0.25, 0.9], [-0.9, -0.31, 0.3]] {
            let mean = values.iter().sum::<f64>() / 3.0;
            assert_eq!(combine(split, &values), mean);
            assert_eq!(combine(EnsembleAction::Mean, &values), mean);
        }
        // Split: the middle member's action, on the majority's side, not the mean near idle.
        assert_eq!(combine(split, &[0.95, -0.9, 0.8]), 0.8);
        assert_eq!(combine(split, &[-0.5, 0.4, -0.95]), -0.5);
        assert!((combine(EnsembleAction::Mean, &[0.95, -0.9, 0.8]) - 0.85 / 3.0).abs() < 1e-15);
        // An even count: the mean of the middle two.
        assert!((combine(split, &[-0.9, -0.4, 0.6, 1.0]) - 0.1).abs() < 1e-15);
        for how in EnsembleAction::ALL {
            assert_eq!(EnsembleAction::from_name(how.name()), Some(how));
        }
        assert_eq!(EnsembleAction::from_name("median"), None);
        assert!(members_split(&[0.31, -0.31]) && !members_split(&[0.3, -0.9, -0.5]));
    }

    #[test]
    fn the_most_specific_policy_comes_first() {
        assert_eq!(
            policy_names_for("sa", "none", PolicySetting::PaperDay),
            ["SA_none", "SA_mixed", "ALL_none", "ALL_mixed", "SA_uniform"].map(String::from)
        );
        assert_eq!(
            policy_names_for("sa", "beta", PolicySetting::AnyDay),
            ["SA_mixed", "ALL_beta", "ALL_mixed", "SA_beta", "SA_uniform"].map(String::from)
        );
        assert!(trained_for("SA_mixed", "none") && trained_for("ALL_beta", "beta"));
        assert!(!trained_for("SA_uniform", "none"));
    }

    #[test]
    fn a_learned_policy_reads_the_soc_room_of_the_battery_that_acts() {
        let env = EnvConfig {
            soc_room: true,
            ..EnvConfig::default()
        };
        let dense = |rows: usize, cols: usize| Dense {
            weight: DMatrix::zeros(rows, cols),
            bias: DVector::zeros(rows),
        };
        let net = PolicyNet {
            actors: vec![Actor {
                hidden: vec![dense(4, env.obs_len()), dense(4, 4)],
                mean: dense(1, 4),
                clip: false,
            }],
            combine: EnsembleAction::Mean,
            late_spike: None,
        };
        let mut policy = LearnedPolicy::new(net, env.clone(), Algorithm::Sac);
        let smaller = SystemConfig {
            capacity_kwh: 10_000.0,
            ..SystemConfig::default()
        };
        let scenario = Scenario::from_realised(crate::forecast::tests::day(vec![0.1; 48]));
        policy.begin_day(&scenario, &smaller).unwrap();
        let ctx = DecisionContext {
            t: 3,
            soc: 0.7,
            scenario: &scenario,
            system: &smaller,
        };
        let obs = policy.observe(&ctx);
        let room = &obs.as_slice()[env.obs_len() - crate::env::SOC_ROOM_LEN..];
        assert_eq!(room, crate::env::soc_room_hours(&smaller, 0.7));
        assert_ne!(room, crate::env::soc_room_hours(&env.system, 0.7));
    }

    /// A day of `n` intervals at 0.1 $/kWh, `price` from `from_h` hours on for `hours`.
    fn day_with_spike(n: usize, from_h: f64, hours: f64, price: f64) -> Day {
        let dt = 24.0 / n as f64;
        let tariff = (0..n)
            .map(|i| {
                let h = i as f64 * dt;
                if h >= from_h - 1e-9 && h < from_h + hours - 1e-9 {
                    price
                } else {
                    0.1
                }
            })
            .collect();
        crate::forecast::tests::day(tariff)
    }

    #[test]
    fn the_late_spike_gate_opens_on_a_dear_price_in_the_last_hours_only() {
        let gate = LateSpikeMembers {
            first_actor: 1,
            last_hours: LateSpikeMembers::LAST_HOURS,
            above_median: LateSpikeMembers::ABOVE_MEDIAN,
        };
        for n in [48, 288] {
            // A spike of 1.5 $/kWh reaching 22:00 or later opens it, at either resolution.
            assert!(gate.opens(&day_with_spike(n, 22.0, 2.0, 1.5)), "{n}");
            assert!(gate.opens(&day_with_spike(n, 20.5, 2.0, 1.5)), "{n}");
            assert!(gate.opens(&day_with_spike(n, 23.5, 0.5, 13.5)), "{n}");
            // One that ends at 22:00, or one less than 1 $/kWh above the median, does not.
            assert!(!gate.opens(&day_with_spike(n, 20.0, 2.0, 13.5)), "{n}");
            assert!(!gate.opens(&day_with_spike(n, 22.0, 2.0, 1.05)), "{n}");
        }
        // A flat day of any level, and a day dear all evening, keep it shut.
        assert!(!gate.opens(&crate::forecast::tests::day(vec![3.0; 48])));
        assert!(!gate.opens(&day_with_spike(48, 0.0, 24.0, 15.0)));
        assert!(!gate.opens(&day_with_spike(48, 8.0, 16.0, 2.0)));
    }

    #[test]
    fn an_ensemble_with_late_spike_members_acts_with_the_group_its_gate_chooses() {
        let env = EnvConfig::default();
        // Actors whose action is tanh of their output bias, whatever they observe.
        let actor = |bias: f32| Actor {
            hidden: vec![
                Dense {
                    weight: DMatrix::zeros(2, env.obs_len()),
                    bias: DVector::zeros(2),
                },
                Dense {
                    weight: DMatrix::zeros(2, 2),
                    bias: DVector::zeros(2),
                },
            ],
            mean: Dense {
                weight: DMatrix::zeros(1, 2),
                bias: DVector::from_element(1, bias),
            },
            clip: false,
        };
        let gate = LateSpikeMembers {
            first_actor: 2,
            last_hours: 2.0,
            above_median: 1.0,
        };
        let net = PolicyNet {
            actors: vec![actor(0.2), actor(0.4), actor(-0.6)],
            combine: EnsembleAction::Mean,
            late_spike: Some(gate),
        };
        let everyday = (libm::tanhf(0.2) as f64 + libm::tanhf(0.4) as f64) / 2.0;
        let late = libm::tanhf(-0.6) as f64;
        let spike = day_with_spike(48, 22.0, 2.0, 13.5);
        let quiet = day_with_spike(48, 18.0, 2.0, 13.5);
        assert_eq!(net.acting_members(&spike), 2..3);
        assert_eq!(net.acting_members(&quiet), 0..2);
        let obs = vec![0.0; env.obs_len()];
        assert_eq!(net.act(&obs), vec![everyday]);
        assert_eq!(
            net.act_members(&obs, net.acting_members(&spike)),
            vec![late]
        );
        // Online, `begin_day` reads the gate once and the chosen group acts every interval, as
        // the group alone would.
        let alone = |actors: Vec<Actor>| {
            let net = PolicyNet {
                actors,
                combine: EnsembleAction::Mean,
                late_spike: None,
            };
            LearnedPolicy::new(net, env.clone(), Algorithm::Sac)
        };
        let mut policy = LearnedPolicy::new(net, env.clone(), Algorithm::Sac);
        let days = [
            (spike, alone(vec![actor(-0.6)])),
            (quiet, alone(vec![actor(0.2), actor(0.4)])),
        ];
        for (day, mut group) in days {
            let scenario = Scenario::from_realised(day);
            policy.begin_day(&scenario, &env.system).unwrap();
            group.begin_day(&scenario, &env.system).unwrap();
            for t in [0, 30, 47] {
                let ctx = DecisionContext {
                    t,
                    soc: 0.5,
                    scenario: &scenario,
                    system: &env.system,
                };
                assert_eq!(policy.act(&ctx), group.act(&ctx), "t = {t}");
            }
        }
    }

    #[test]
    fn a_late_spike_gate_out_of_range_is_refused_by_field() {
        let gate = |first_actor, last_hours, above_median| LateSpikeMembers {
            first_actor,
            last_hours,
            above_median,
        };
        assert!(gate(1, 2.0, 1.0).check(3).is_ok());
        for (bad, field) in [
            (gate(0, 2.0, 1.0), "first_actor"),
            (gate(3, 2.0, 1.0), "first_actor"),
            (gate(1, 0.0, 1.0), "last_hours"),
            (gate(1, 25.0, 1.0), "last_hours"),
            (gate(1, 2.0, f64::NAN), "above_median"),
            (gate(1, 2.0, -0.1), "above_median"),
        ] {
            let message = bad.check(3).unwrap_err();
            assert!(message.contains(field), "{message}");
        }
    }
}
