//! `trainer`: imports AEMO data, exports realised days, evaluates solvers, benchmarks.

use bess_trainer::{adam, aemo, bench, evaluation, profiles, training};

use anyhow::{Context, Result, bail};
use bess_core::env::{ActionMode, EnvConfig, ObsMode, RewardConfig, RewardMode, SocGuard};
use bess_core::forecast::ForecastSlots;
use bess_core::policy::PolicySetting;
use bess_core::policy::{Algorithm, EnsembleAction, LateSpikeMembers};
use bess_core::tariffs::{TariffFamily, TariffVariety};
use bess_core::{Day, Distribution, NoiseModel, Scenario, SystemConfig};
use bess_trainer::agent::AgentConfig;
use bess_trainer::sac::SacConfig;
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;

// candle allocates a fresh tensor for every op, and on SAC's 64-wide layers and Adam's 48-element
// vectors glibc's malloc/free was about a third of the run time (perf); mimalloc's thread-local
// free lists cut that. Allocation never touches the numbers: the trained weights and schedules
// are bit-identical either way.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "trainer",
    version,
    about = "Battery-storage scheduling simulator: data import, evaluation and training"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Build the half-hourly district profiles in data/ from AEMO's own CSV files.
    ImportAemo(ImportArgs),
    /// Draw one realised day and write it as CSV (interval,demand_kw,pv_kw,tariff,battery_cost).
    Scenario(ScenarioArgs),
    /// Score every solver on held-out days and print the SPEC §5 table.
    Evaluate(EvaluateArgs),
    /// Measure environment throughput and optimum solve times (figures for BENCHMARKS.md).
    Bench(bench::BenchArgs),
    /// Train policies (one per region and distribution) with SAC, or with DDPG, TD3, PPO or
    /// A2C (`--algo`), and write them to policies/.
    #[command(alias = "train")]
    TrainSac(TrainSacArgs),
    /// The algorithm comparison: every algorithm × region × distribution × seed, on one machine
    /// or split into shards (`--shard I/N`), then `--merge` checks every piece is there.
    Sweep(SweepArgs),
    /// Solve the paper's Adam reference on realised days and write the schedules.
    Adam(AdamArgs),
    /// Write policies/REPORT.md, report.json and plots: every solver on held-out days.
    Report(ReportArgs),
    /// Write data/battery_value.json: each calendar day's battery value (grid-only cost less
    /// the optimum's, no noise), for the page's year-at-a-glance view.
    BatteryValue(BatteryValueArgs),
    /// Write one policy that acts with the combined action (`--action`) of several trainings
    /// of one recipe (other seeds): the members' actors in one file, their records in its manifest.
    Ensemble(EnsembleArgs),
}

#[derive(Args)]
struct EnsembleArgs {
    /// A member's files, `<folder>/<name>` without `.json` / `.safetensors`, twice or more;
    /// the first is kept whole (critics too) and its record heads the manifest.
    #[arg(long = "member", required = true)]
    members: Vec<PathBuf>,
    /// Where to write `<out>.json` and `<out>.safetensors`.
    #[arg(long)]
    out: PathBuf,
    /// How the members' actions become one: `mean`, or `median-where-split` (their median
    /// where some would charge and others discharge, beyond `policy::SPLIT_ACTION` each way).
    #[arg(long, default_value = "mean", value_parser = ensemble_action)]
    action: EnsembleAction,
    /// A member that acts only on a day whose forecast holds a late spike (the gate below),
    /// instead of the `--member`s, which act on every other day; once or more. Same recipe.
    #[arg(long = "late-spike-member")]
    late_spike_members: Vec<PathBuf>,
    /// The gate: a forecast price in an interval starting in the day's last this many hours ...
    #[arg(long, default_value_t = LateSpikeMembers::LAST_HOURS)]
    late_spike_hours: f64,
    /// ... at least this many $/kWh above the day's median forecast price.
    #[arg(long, default_value_t = LateSpikeMembers::ABOVE_MEDIAN)]
    late_spike_above_median: f64,
    /// Write the ensemble without scoring it on its first member's validation days (no
    /// `ensemble_evaluation`): for members whose recorded command is not a `train-sac` one
    /// that can be read again (a `sweep`'s, say).
    #[arg(long)]
    unscored: bool,
}

fn ensemble_action(name: &str) -> Result<EnsembleAction, String> {
    EnsembleAction::from_name(name).ok_or_else(|| {
        let names: Vec<_> = EnsembleAction::ALL.iter().map(|a| a.name()).collect();
        format!("`{name}`: expected one of {}", names.join(", "))
    })
}

#[derive(Args)]
struct BatteryValueArgs {
    /// Data folder holding calendar/ (and where the file is written).
    #[arg(long, default_value_os_t = profiles::default_data_dir())]
    data: PathBuf,
}

#[derive(Args)]
struct ReportArgs {
    #[command(flatten)]
    day: DayArgs,
    /// Held-out days per region and distribution.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u64).range(1..))]
    days: u64,
    /// Of those, how many Adam also solves (uniform only; under a second each).
    #[arg(long, default_value_t = 10)]
    adam_days: u64,
    #[arg(long, default_value_os_t = profiles::default_policies_dir())]
    policies: PathBuf,
}

#[derive(Args)]
struct AdamArgs {
    #[command(flatten)]
    day: DayArgs,
    /// Region (NSW, QLD, SA, TAS, VIC) or all.
    #[arg(long, default_value = "NSW")]
    region: String,
    /// Distribution name, or all (the paper's five).
    #[arg(long, default_value = "uniform")]
    dist: String,
    /// Day seeds to solve, FIRST..LAST inclusive (the page's seed field).
    #[arg(long, default_value = "1..5")]
    seeds: String,
    /// Output folder for <REGION>_<dist>.json.
    #[arg(long, default_value_os_t = profiles::default_policies_dir().join("adam"))]
    out: PathBuf,
}

#[derive(Args)]
struct TrainSacArgs {
    #[command(flatten)]
    day: DayArgs,
    /// Learning algorithm: sac (the shipped policies), ddpg, td3, ppo or a2c. The flags below
    /// that only SAC has (--alpha, --linear-lr-decay) are refused for the others, and
    /// --demo-weight for DDPG and TD3.
    #[arg(long, default_value = "sac")]
    algo: String,
    /// Region (NSW, QLD, SA, TAS, VIC) or all.
    #[arg(long, default_value = "NSW")]
    region: String,
    /// Distribution name, all (the paper's five, one policy each), or mixed (one policy
    /// trained on all five and on noise-free days).
    #[arg(long, default_value = "uniform")]
    dist: String,
    /// Environment steps (warm-up included).
    #[arg(long, default_value_t = SacConfig::default().total_timesteps, value_parser = clap::value_parser!(u64).range(1..))]
    steps: u64,
    /// Seed of weights, warm-up, replay sampling, policy noise and training days.
    #[arg(long, default_value_t = SacConfig::default().seed)]
    seed: u64,
    /// Observation mode: unc (P_unc) or entropy.
    #[arg(long, value_enum, default_value_t = ObsArg::Unc)]
    obs_mode: ObsArg,
    /// Observation mode forecast: how the next 24 hours are cut into slots.
    #[arg(long, value_enum, default_value_t = ForecastSlotsArg::Blocks)]
    forecast_slots: ForecastSlotsArg,
    /// Observation mode forecast: add the rest of the day's price curve (the price of the
    /// cheapest and the dearest 0.5–12 hours still to come).
    #[arg(long)]
    forecast_price_curve: bool,
    /// Append the soft window's room, in hours of charging and of discharging at full power,
    /// to the observation (any mode): the switch at one interval from the top becomes steep
    /// in the inputs instead of a 2.4 % step of SOC.
    #[arg(long)]
    soc_room: bool,
    /// Append the hours of discharging at full power left above the SOC guard's floor (the
    /// end target less what charging after this interval can add), after the SOC room.
    #[arg(long)]
    end_room: bool,
    /// Action mode: battery (p_b only) or paper ([p_g, p_b]).
    #[arg(long, value_enum, default_value_t = ActionArg::Battery)]
    action_mode: ActionArg,
    /// Reward mode: savings (linear less the grid-only cost), linear, or paper.
    #[arg(long, value_enum, default_value_t = RewardArg::Savings)]
    reward_mode: RewardArg,
    /// Discount factor. SAC's usual 0.99 discounts the day's last prices and its end-SOC term
    /// by up to 38 % over 48 steps, although the true objective is the undiscounted day.
    #[arg(long, default_value_t = SacConfig::default().gamma)]
    gamma: f64,
    /// Weight `a_s` of the soft-window penalty (SPEC §3: 1.5).
    #[arg(long, default_value_t = RewardConfig::default().weight_soc_window)]
    soc_window_weight: f64,
    /// Linear and savings rewards: the end term counts the shortfall below 0.5 + this margin.
    #[arg(long, default_value_t = RewardConfig::default().end_target_margin)]
    end_target_margin: f64,
    /// Battery action headroom: the agent's a in [-1, 1] maps to a × this × the power limit,
    /// saturating at the limit (1 is SPEC §3's linear mapping; at most 2).
    #[arg(long, default_value_t = EnvConfig::default().action_headroom)]
    action_headroom: f64,
    /// Hold the battery set point inside the soft window and the end target's reach, in the
    /// action mapping before the safety layer (`SocGuard::WindowAndTarget`; off is SPEC §3).
    #[arg(long)]
    soc_guard: bool,
    /// Append the share of the day still to come, (T - t) / T, to the observation: SPEC §3's
    /// cyclic sin/cos put the day's first and last intervals side by side (off is SPEC §3).
    #[arg(long)]
    time_left: bool,
    /// Linear and savings rewards: the end shortfall costs this many times its buy-back value
    /// at the day's highest realised tariff (SPEC §3 asks for more than the energy is worth).
    #[arg(long, default_value_t = RewardConfig::default().end_shortfall_multiple)]
    end_shortfall_multiple: f64,
    /// Linear and savings rewards: the soft-window penalty counts SOC outside [0.2 + this,
    /// 0.8 - this].
    #[arg(long, default_value_t = RewardConfig::default().soc_window_margin)]
    soc_window_margin: f64,
    /// Linear and savings rewards: dollars per unit of reward.
    #[arg(long, default_value_t = RewardConfig::default().cost_scale)]
    cost_scale: f64,
    /// Linear and savings rewards: divide each day's money terms by its forecast tariff range
    /// over 0.25 $/kWh (`RewardConfig::per_day_scale`), so spike days do not swamp the critic.
    #[arg(long)]
    per_day_reward_scale: bool,
    /// Anneal the learning rate linearly to zero over the run.
    #[arg(long)]
    linear_lr_decay: bool,
    /// Widths of the two hidden layers of actor and critics (SPEC §4.1: 64,64).
    #[arg(long, value_delimiter = ',', default_values_t = SacConfig::default().hidden)]
    hidden: Vec<usize>,
    /// Weight of the imitation term in the actor's loss (SAC, PPO, A2C): the squared distance
    /// of the deterministic action (PPO, A2C: the Gaussian's mean) from the forecast day's
    /// optimal action at the state visited (0, the default, is the algorithm as published).
    #[arg(long, default_value_t = 0.0)]
    demo_weight: f64,
    /// Weight of the regret term in SAC's actor loss: what the deterministic action costs
    /// against the forecast day's optimal move from the state visited (the DP's
    /// `Q* - V*`, in the reward's units), AggreVaTe's cost-sensitive imitation (0: off).
    #[arg(long, default_value_t = 0.0)]
    regret_weight: f64,
    /// SAC: where the forecast day has several optimal moves, imitate the near-optimal one
    /// nearest the actor's action (the regret table's moves within this share of the row's
    /// range above its least, and the DP's own) instead of the DP's tie-break (0: off). Needs
    /// --demo-weight and --regret-weight.
    #[arg(long, default_value_t = 0.0)]
    demo_nearest_optimal: f64,
    /// Share of each of SAC's replay batches drawn in proportion to the square root of the
    /// regret term's regret at the row's state when last replayed (prioritised replay); the
    /// rest uniform (0: all uniform). Needs --regret-weight.
    #[arg(long, default_value_t = 0.0)]
    regret_replay: f64,
    /// Share of SAC's training episodes that start again one of the 256 days on which its
    /// moves made the largest gaps to the optimum, with fresh noise (prioritised level
    /// replay; 0: off).
    #[arg(long, default_value_t = 0.0)]
    day_replay: f64,
    /// The update (and PPO's and A2C's acting) written out by hand on plain buffers instead
    /// of through candle's autograd: the same update, faster; its weights equal the autograd
    /// update's to rounding, not to the bit. Not with --regret-replay (SAC).
    #[arg(long)]
    hand_written_update: bool,
    /// Initial entropy temperature (learned from there on).
    #[arg(long, default_value_t = SacConfig::default().alpha)]
    alpha: f64,
    /// SAC's learning rate (actor, critics and temperature; SPEC §4.1: 5e-4).
    #[arg(long, default_value_t = SacConfig::default().learning_rate)]
    learning_rate: f64,
    /// Start from a trained policy's weights, `<folder>/<name>` without `.json` (critics and
    /// temperature too: a one-actor file of the same algorithm, network and observation), not
    /// the seed's initial ones: a fine-tune. The replay buffer and the optimiser start empty.
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Polyak factor of the target critics.
    #[arg(long, default_value_t = SacConfig::default().tau)]
    tau: f64,
    /// Replay buffer capacity (SPEC §4.1: 10,000; across the calendar more days are worth
    /// remembering).
    #[arg(long, default_value_t = SacConfig::default().buffer_size)]
    buffer_size: usize,
    /// Evaluate on the validation days every this many steps.
    #[arg(long, default_value_t = 5_000, value_parser = clap::value_parser!(u64).range(1..))]
    eval_every: u64,
    /// Fixed validation days (seeds 900,000 on) scored during training.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..))]
    validation_days: u64,
    /// Ship the last checkpoint instead of the best one on the validation days.
    #[arg(long)]
    keep_last: bool,
    /// Output folder for <REGION>_<dist>.{safetensors,json,curve.csv}.
    #[arg(long, default_value_os_t = profiles::default_policies_dir())]
    out: PathBuf,
    /// Train across the calendar instead of on `--date`: every day of these dates
    /// (`FROM..TO`, `YYYY-MM`, or a split: `train`), one per episode.
    #[arg(long)]
    calendar: Option<String>,
    /// Choose the checkpoint by the pooled validation gap (the days' total cost over their
    /// optimum's) rather than the mean of per-day gaps, which cheap days dominate.
    #[arg(long)]
    select_on_pooled_gap: bool,
    /// With --calendar: the days checkpoints are chosen on (never test days).
    #[arg(long, default_value = "validation", requires = "calendar")]
    validation_dates: String,
    /// With --calendar: one policy on the days of every region of --region (named ALL when
    /// that is all five), instead of one per region.
    #[arg(long, requires = "calendar")]
    pool_regions: bool,
    /// With --calendar: the share of training days that keep their AEMO tariff; the rest get
    /// a generated one (flat, two- and three-level time of use, spike, negative, scaled).
    #[arg(long, default_value_t = 1.0, requires = "calendar")]
    real_tariff_share: f64,
    /// With --calendar: weigh a generated family up or down among the generated days, as
    /// FAMILY=WEIGHT (repeatable; every family weighs 1 unless named), e.g. `negative=3`.
    #[arg(long, value_name = "FAMILY=WEIGHT", requires = "calendar")]
    tariff_family_weight: Vec<String>,
    /// With --calendar: the share of the spike days whose spike ends at midnight, over a
    /// binding end target (0–1; by default none but the 1 in about 45 a uniform start gives).
    /// The evaluation's spike family keeps its uniform start.
    #[arg(long, default_value_t = 0.0, requires = "calendar")]
    late_spike_share: f64,
    /// With --calendar: lay the tariff families (real, flat, two- and three-level time of use,
    /// spike, negative, scaled) over the validation days in turn, so the checkpoint is kept on
    /// every family; `--validation-days 140` gives each family 20 days. With
    /// --select-on-pooled-gap the checkpoint's figure is the mean of the families' pooled gaps.
    #[arg(long, requires = "calendar")]
    validation_tariff_families: bool,
}

#[derive(Args)]
struct SweepArgs {
    /// Every training flag of `train-sac` applies to every piece (steps, environment, days);
    /// SAC's own (--alpha, --linear-lr-decay, --regret-weight) to SAC's pieces only, --demo-weight to SAC's,
    /// PPO's and A2C's. --seed is
    /// replaced by --seeds; the pieces go to <--out>/comparison/<algorithm>/seed<k>/.
    #[command(flatten)]
    train: TrainSacArgs,
    /// Algorithms, comma-separated.
    #[arg(long, default_value = "sac,ddpg,td3,ppo,a2c")]
    algos: String,
    /// Seeds FIRST..LAST of every algorithm, region and distribution.
    #[arg(long, default_value = "1..3")]
    seeds: String,
    /// Run only shard I of N (I from 0): the pieces whose place in the plan is I modulo N.
    #[arg(long)]
    shard: Option<bess_trainer::sweep::Shard>,
    /// Skip pieces whose three files are already there (a preempted shard's rerun).
    #[arg(long)]
    resume: bool,
    /// Train nothing: check that every piece of the plan is there and write sweep.json.
    #[arg(long)]
    merge: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ObsArg {
    Unc,
    Entropy,
    /// "unc" plus the rest of the day's forecast and the time left (SPEC §3).
    Forecast,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ForecastSlotsArg {
    /// 8 half-hours, then 10 blocks of 2 hours.
    Blocks,
    /// 48 half-hours.
    HalfHours,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ActionArg {
    Battery,
    Paper,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum RewardArg {
    Savings,
    Linear,
    Paper,
}

#[derive(Args)]
struct ImportArgs {
    /// AEMO aggregated price-and-demand CSVs (PRICE_AND_DEMAND_YYYYMM_REGION.csv); several allowed.
    #[arg(long, num_args = 1..)]
    price_demand: Vec<PathBuf>,
    /// AEMO MMSDM ROOFTOP_PV_ACTUAL files (estimate type MEASUREMENT is used); several allowed:
    /// a day's last half-hour can sit in the next month's file.
    #[arg(long, num_args = 1..)]
    rooftop_pv: Vec<PathBuf>,
    /// The day to build, NEM time (intervals ending in (D 00:00, D+1 00:00]), into OUT/DATE/.
    /// Without files, the paper's day from ../shared/data/aemo/.
    #[arg(long, default_value = profiles::DEFAULT_DATE, conflicts_with = "calendar")]
    date: String,
    /// Build every day the files hold into OUT/calendar/<REGION>/<YYYY-MM>.csv (SPEC §1b).
    /// Without files, every month in ../shared/data/aemo/months/.
    #[arg(long)]
    calendar: bool,
    /// With --calendar: add the months the files hold (AEMO's months after April 2024, say) to
    /// the calendar already in OUT, replacing those months and keeping every other, instead of
    /// building it anew. Such days are outside SPEC §1b's split: nothing trains or chooses on them.
    #[arg(long, requires = "calendar", requires = "price_demand")]
    add: bool,
    /// Regions to build (NSW, QLD, SA, TAS, VIC, or all).
    #[arg(long, default_value = "all")]
    region: String,
    /// Output folder.
    #[arg(long, default_value_os_t = profiles::default_data_dir())]
    out: PathBuf,
}

impl ImportArgs {
    /// The files given, or the shared AEMO files for the day or the calendar.
    fn inputs(&self) -> Result<(Vec<PathBuf>, Vec<PathBuf>)> {
        if !self.price_demand.is_empty() || !self.rooftop_pv.is_empty() {
            return Ok((self.price_demand.clone(), self.rooftop_pv.clone()));
        }
        let shared = profiles::shared_aemo_dir();
        if !self.calendar {
            return Ok((
                vec![shared.join("price_and_demand_2023-06-13.csv")],
                vec![shared.join("rooftop_pv_2023-06-13.csv")],
            ));
        }
        let months = shared.join("months");
        let mut files: Vec<PathBuf> = std::fs::read_dir(&months)
            .with_context(|| format!("cannot list {}", months.display()))?
            .flatten()
            .map(|e| e.path())
            .collect();
        files.sort();
        let named = |prefix: &str| -> Vec<PathBuf> {
            files
                .iter()
                .filter(|p| {
                    p.file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with(prefix))
                })
                .cloned()
                .collect()
        };
        Ok((
            named("PRICE_AND_DEMAND_"),
            named("PUBLIC_DVD_ROOFTOP_PV_ACTUAL_"),
        ))
    }
}

/// Where the day comes from and how it is perturbed; shared by `scenario` and `evaluate`.
#[derive(Args, Clone)]
struct DayArgs {
    /// Data folder holding DATE/REGION.csv profiles.
    #[arg(long, default_value_os_t = profiles::default_data_dir())]
    data: PathBuf,
    /// Profile date.
    #[arg(long, default_value = profiles::DEFAULT_DATE)]
    date: String,
    /// Noise envelope s (the paper's 0.10).
    #[arg(long, default_value_t = bess_core::uncertainty::DEFAULT_ENVELOPE)]
    envelope: f64,
    /// Battery and grid parameters as JSON (fields of SystemConfig; missing ones keep the SPEC default).
    #[arg(long)]
    system: Option<PathBuf>,
    /// Replace the forecast tariff of one interval before noise, as INTERVAL=$/kWh (repeatable),
    /// like dragging a point on the page's tariff chart.
    #[arg(long = "set-tariff", value_name = "INTERVAL=PRICE")]
    set_tariff: Vec<String>,
}

impl DayArgs {
    /// The paper's policies act in the paper's setting exactly (its day, tariff, battery and
    /// envelope), as on the page; anything else asks for a policy trained across the calendar.
    fn policy_setting(&self) -> PolicySetting {
        let paper = self.date == profiles::DEFAULT_DATE
            && self.set_tariff.is_empty()
            && self.system.is_none()
            && self.envelope == bess_core::uncertainty::DEFAULT_ENVELOPE;
        if paper {
            PolicySetting::PaperDay
        } else {
            PolicySetting::AnyDay
        }
    }

    /// The region's profile on `--date` with the `--set-tariff` edits applied.
    fn profile(&self, region: &str) -> Result<Day> {
        self.with_tariff_edits(profiles::Days::new(&self.data).day(region, &self.date)?)
    }

    /// `day` with the `--set-tariff` edits applied.
    fn with_tariff_edits(&self, mut day: Day) -> Result<Day> {
        for edit in &self.set_tariff {
            let parsed = edit.split_once('=').and_then(|(t, p)| {
                Some((
                    t.trim().parse::<usize>().ok()?,
                    p.trim().parse::<f64>().ok()?,
                ))
            });
            let Some((t, price)) = parsed.filter(|(t, p)| *t < day.len() && p.is_finite()) else {
                bail!(
                    "--set-tariff `{edit}`: expected INTERVAL=PRICE with INTERVAL in 0..{} and a finite price",
                    day.len()
                );
            };
            day.tariff[t] = price;
        }
        Ok(day)
    }
}

#[derive(Args)]
struct ScenarioArgs {
    #[command(flatten)]
    day: DayArgs,
    /// Region: NSW, QLD, SA, TAS or VIC.
    #[arg(long)]
    region: String,
    /// Distribution: none, uniform, normal, exponential, lognormal, lognormal-paper, beta.
    #[arg(long, default_value = "uniform")]
    dist: String,
    #[arg(long)]
    seed: u64,
    /// Output CSV (stdout when absent).
    #[arg(long)]
    out: Option<PathBuf>,
}

#[derive(Args)]
struct EvaluateArgs {
    #[command(flatten)]
    day_args: DayArgs,
    /// Region (NSW, QLD, SA, TAS, VIC) or all.
    #[arg(long, default_value = "NSW")]
    region: String,
    /// Distribution name, or all (the paper's five).
    #[arg(long, default_value = "uniform")]
    dist: String,
    /// Held-out days per pair (seeds from --seed-base on).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..))]
    days: u64,
    /// With --dates: lay a tariff of this family over every day before noise (real, flat,
    /// two-level, three-level, spike, negative, scaled), drawn per date from --seed-base; or
    /// all: each family in turn, then a table of the mean gaps by family.
    #[arg(long)]
    tariff_family: Option<String>,
    /// First evaluation seed; training never uses seeds at or above the default.
    #[arg(long, default_value_t = evaluation::EVALUATION_SEED_BASE)]
    seed_base: u64,
    /// Score a realised day given as CSV instead (its forecast is the day itself); SAC acts
    /// with the policy of --region and --dist, as on the page.
    #[arg(long, conflicts_with_all = ["days", "dates"])]
    day: Option<PathBuf>,
    /// Score every day of a range instead of `--date`: FROM..TO, YYYY-MM, or a split of SPEC
    /// §1b (train, validation, test). Each day gets `--draws` noise draws (seeds from
    /// --seed-base on); the summary is per pair and per month.
    #[arg(long, conflicts_with = "days")]
    dates: Option<String>,
    /// With --dates: realised days drawn per date.
    #[arg(long, default_value_t = 1, requires = "dates", value_parser = clap::value_parser!(u64).range(1..))]
    draws: u64,
    /// Write the summaries as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write one CSV row per pair and solver here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// With --dates: write one CSV row per day, draw and solver here (its date, region,
    /// tariff family, seed and every figure), to find the day behind a mean or a worst figure
    #[arg(long)]
    days_csv: Option<PathBuf>,
    /// With --dates: write one CSV row per interval of every day, draw and solver here (the
    /// forecast and realised tariff, the net demand, the executed grid and battery power, the
    /// SOC after and the interval's cost), to read what each solver did on a day
    #[arg(long)]
    intervals_csv: Option<PathBuf>,
    /// Folder of trained policies; SAC is scored with the most specific one there:
    /// <REGION>_<dist>, <REGION>_mixed, ALL_<dist>, ALL_mixed, or last <REGION>_uniform.
    #[arg(long, default_value_os_t = profiles::default_policies_dir())]
    policies: PathBuf,
    /// Also run the paper's Adam reference (up to about a second per day).
    #[arg(long)]
    with_adam: bool,
}

/// Print to stdout; a closed pipe (`trainer evaluate | head`) ends the program quietly.
fn emit(text: &str) {
    use std::io::Write;
    if let Err(err) = writeln!(std::io::stdout().lock(), "{text}") {
        if err.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("error: cannot write to stdout: {err}");
        std::process::exit(1);
    }
}

fn main() -> ExitCode {
    // candle's CPU kernels read RAYON_NUM_THREADS; one thread keeps training bit-reproducible
    // (reductions split across threads change the rounding) and is what BENCHMARKS.md measures.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: set before any thread exists.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::ImportAemo(args) => import_aemo(args),
        Command::Scenario(args) => scenario(args),
        Command::Evaluate(args) => evaluate(args),
        Command::Bench(args) => bench::run(args),
        Command::Ensemble(args) => ensemble(args),
        Command::BatteryValue(args) => {
            let regions: Vec<&str> = bess_trainer::aemo::REGIONS.iter().map(|r| r.0).collect();
            let file = bess_trainer::battery_value::compute(
                &args.data,
                &regions,
                "trainer battery-value",
            )?;
            bess_trainer::battery_value::write(&args.data, &file)?;
            println!(
                "wrote {}",
                args.data.join(bess_trainer::battery_value::FILE).display()
            );
            Ok(())
        }
        Command::TrainSac(args) => train_sac(args),
        Command::Sweep(args) => sweep(args),
        Command::Adam(args) => adam_schedules(args),
        Command::Report(args) => {
            let command = format!(
                "trainer {}",
                std::env::args().skip(1).collect::<Vec<_>>().join(" ")
            );
            let settings = bess_trainer::report::ReportSettings {
                days: args.days,
                adam_days: args.adam_days,
                envelope: args.day.envelope,
            };
            bess_trainer::report::write(
                &args.day.data,
                &args.day.date,
                &args.policies,
                &settings,
                &command,
            )
        }
    }
}

fn regions(arg: &str) -> Result<Vec<&'static str>> {
    if arg.eq_ignore_ascii_case("all") {
        return Ok(aemo::REGIONS.iter().map(|(short, _)| *short).collect());
    }
    arg.split(',')
        .map(|r| {
            let id = aemo::region_id(r.trim()).with_context(|| {
                format!("--region `{r}` is not one of NSW, QLD, SA, TAS, VIC, all")
            })?;
            Ok(aemo::REGIONS
                .iter()
                .find(|(_, i)| *i == id)
                .expect("known id")
                .0)
        })
        .collect()
}

fn distributions(arg: &str) -> Result<Vec<Distribution>> {
    if arg.eq_ignore_ascii_case("all") {
        return Ok(Distribution::PAPER_FIVE.to_vec());
    }
    arg.split(',')
        .map(|d| {
            Distribution::from_name(d.trim()).with_context(|| {
                let names: Vec<_> = Distribution::ALL.iter().map(|d| d.name()).collect();
                format!("--dist `{d}` is not one of {}, all", names.join(", "))
            })
        })
        .collect()
}

fn system_config(path: &Option<PathBuf>) -> Result<SystemConfig> {
    let system = match path {
        None => SystemConfig::default(),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a valid system configuration", path.display()))?
        }
    };
    system.validate().context("system configuration")?;
    Ok(system)
}

fn import_aemo(args: ImportArgs) -> Result<()> {
    let (price_demand, rooftop_pv) = args.inputs()?;
    let mut request = aemo::ImportRequest {
        price_demand,
        rooftop_pv,
        regions: regions(&args.region)?,
        command: format!(
            "trainer import-aemo --calendar{} --region {}",
            if args.add { " --add" } else { "" },
            args.region
        ),
        out: args.out,
    };
    if args.calendar {
        return aemo::import_calendar(&request, args.add, &mut |line| emit(&line));
    }
    request.command = format!(
        "trainer import-aemo --date {} --region {}",
        args.date, args.region
    );
    aemo::import_day(&request, &args.date, &mut |line| emit(&line))
}

fn noise(dist: Distribution, envelope: f64) -> Result<NoiseModel> {
    NoiseModel::new(dist, envelope).context("--envelope")
}

fn scenario(args: ScenarioArgs) -> Result<()> {
    let [region] = regions(&args.region)?[..] else {
        bail!("--region takes one region here")
    };
    let [dist] = distributions(&args.dist)?[..] else {
        bail!("--dist takes one distribution here")
    };
    let profile = args.day.profile(region)?;
    let realised = Scenario::sample(&profile, &noise(dist, args.day.envelope)?, args.seed).realised;
    let csv = realised.to_csv_string();
    match args.out {
        Some(path) => std::fs::write(&path, csv)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => print!("{csv}"),
    }
    Ok(())
}

fn evaluate(args: EvaluateArgs) -> Result<()> {
    let system = system_config(&args.day_args.system)?;
    if args.tariff_family.is_some() && args.dates.is_none() {
        bail!("--tariff-family needs --dates (it lays a tariff over calendar days)");
    }
    if (args.days_csv.is_some() || args.intervals_csv.is_some()) && args.dates.is_none() {
        bail!("--days-csv and --intervals-csv need --dates (their rows are named by date)");
    }
    let mut reports = Vec::new();
    if let Some(path) = &args.day {
        // SAC acts with the policy of the one pair --region and --dist name, as on the page.
        let [(region, dist)] = pairs(&args.region, &args.dist)?[..] else {
            bail!("--day takes one --region and one --dist: SAC acts with that pair's policy");
        };
        let mut solvers = evaluation::pair_evaluation(
            &args.policies,
            (region, dist),
            PolicySetting::AnyDay,
            &system,
            args.with_adam,
        )?;
        let report = evaluation::evaluate_day_file(path, &mut solvers, &system)?;
        emit(&evaluation::format_table(&report));
        reports.push(report);
    } else if let Some(range) = &args.dates {
        reports = evaluate_dates(&args, range, &system)?;
    } else {
        let pairs = pairs(&args.region, &args.dist)?;
        let bar = progress_bar(
            pairs.len() as u64 * args.days,
            "{prefix:>12} [{bar:30}] {pos}/{len} days, {per_sec}, eta {eta}",
        );
        let seeds: Vec<u64> = (0..args.days).map(|i| args.seed_base + i).collect();
        for (region, dist) in pairs {
            bar.set_prefix(format!("{region}/{}", dist.name()));
            let mut solvers = evaluation::pair_evaluation(
                &args.policies,
                (region, dist),
                args.day_args.policy_setting(),
                &system,
                args.with_adam,
            )?;
            let report = evaluation::score_pair(
                &mut solvers,
                (region, dist),
                &args.day_args.profile(region)?,
                &noise(dist, args.day_args.envelope)?,
                &seeds,
                &system,
                &mut |_, _, _| {
                    bar.inc(1);
                    Ok(())
                },
            )?;
            bar.suspend(|| emit(&evaluation::format_table(&report)));
            reports.push(report);
        }
        bar.finish_and_clear();
    }
    evaluation::write_outputs(&reports, &system, args.json.as_ref(), args.csv.as_ref())
}

/// `evaluate --dates`: every day of the range, each pair; a table per pair and one per month
/// (with `--tariff-family`, each day's tariff replaced by one of that family; with `all`, each
/// family in turn and a table of them at the end).
fn evaluate_dates(
    args: &EvaluateArgs,
    range: &str,
    system: &SystemConfig,
) -> Result<Vec<evaluation::PairReport>> {
    let dates = profiles::dates(range)?;
    let pairs = pairs(&args.region, &args.dist)?;
    let families: Vec<Option<&str>> = match args.tariff_family.as_deref() {
        Some("all") => TariffFamily::ALL.iter().map(|f| Some(f.name())).collect(),
        family => vec![family],
    };
    let days = profiles::Days::new(&args.day_args.data);
    let bar = progress_bar(
        (families.len() * pairs.len() * dates.len()) as u64 * args.draws,
        "{prefix:>12} [{bar:30}] {pos}/{len} days, {per_sec}, eta {eta}",
    );
    let mut reports = Vec::new();
    let (days_csv, intervals_csv) = (args.days_csv.as_ref(), args.intervals_csv.as_ref());
    let mut day_rows = evaluation::DayRows::new(days_csv.is_some(), intervals_csv.is_some());
    for &(region, dist) in &pairs {
        bar.set_prefix(format!("{region}/{}", dist.name()));
        let real = range_days(&args.day_args, &days, region, &dates)?;
        // Calendar days: the policies trained across the calendar act first. Loaded once a
        // pair; every family is scored by the same solvers.
        let mut solvers = evaluation::pair_evaluation(
            &args.policies,
            (region, dist),
            PolicySetting::AnyDay,
            system,
            args.with_adam,
        )?;
        for family in &families {
            let mut forecasts = real.clone();
            if let Some(family) = family {
                evaluation::lay_tariffs(&mut forecasts, family, args.seed_base)?;
            }
            let (mut report, months) = evaluation::score_dates(
                &mut solvers,
                (region, dist),
                &forecasts,
                &noise(dist, args.day_args.envelope)?,
                (args.seed_base, args.draws),
                system,
                &mut |date, scenario, scored| {
                    bar.inc(1);
                    let family = family.unwrap_or("real");
                    day_rows.add((date, region, dist.name(), family), scenario, scored);
                    Ok(())
                },
            )?;
            report.tariff_family = family.map(String::from);
            bar.suspend(|| {
                if let Some(family) = family {
                    emit(&format!("tariff family {family}\n"));
                }
                emit(&evaluation::format_table(&report));
                emit(&evaluation::format_months(&months));
            });
            reports.push(report);
        }
    }
    bar.finish_and_clear();
    day_rows.write(days_csv, intervals_csv)?;
    if families.len() > 1 {
        emit(&evaluation::format_families(&reports));
    }
    Ok(reports)
}

/// `region`'s days of a `--dates` range. A day the import left out (AEMO's files lacked or
/// duplicated an interval: `calendar.json` says which) is skipped, and said so, rather than
/// failing the range; any other problem (a month not imported, a bad file) is an error.
fn range_days(
    day_args: &DayArgs,
    days: &profiles::Days,
    region: &str,
    dates: &[jiff::civil::Date],
) -> Result<Vec<(jiff::civil::Date, Day)>> {
    let mut out = Vec::with_capacity(dates.len());
    for date in dates {
        match days.day_unless_left_out(region, &date.to_string())? {
            Some(day) => out.push((*date, day_args.with_tariff_edits(day)?)),
            None => {
                eprintln!("{region} {date}: left out at import (calendar.json says why): skipped")
            }
        }
    }
    anyhow::ensure!(
        !out.is_empty(),
        "{region}: none of the range's days is in the calendar's data"
    );
    Ok(out)
}

/// Every (region, distribution) pair of two `--region` and `--dist` arguments.
fn pairs(region: &str, dist: &str) -> Result<Vec<(&'static str, Distribution)>> {
    let dists = distributions(dist)?;
    Ok(regions(region)?
        .into_iter()
        .flat_map(|r| dists.iter().map(move |&d| (r, d)))
        .collect())
}

fn progress_bar(len: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(template)
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
}

impl TrainSacArgs {
    /// The training days' tariffs: `--real-tariff-share`, `--tariff-family-weight` and
    /// `--late-spike-share`.
    fn tariff_variety(&self) -> Result<TariffVariety> {
        let share = self.real_tariff_share;
        anyhow::ensure!(
            (0.0..=1.0).contains(&share),
            "--real-tariff-share must be within 0..=1, not {share}"
        );
        let mut variety = TariffVariety::with_real_share(share);
        for arg in &self.tariff_family_weight {
            let bad = |why: String| anyhow::anyhow!("--tariff-family-weight `{arg}`: {why}");
            let (name, weight) = arg
                .split_once('=')
                .ok_or_else(|| bad("expected FAMILY=WEIGHT".to_string()))?;
            let family = TariffFamily::from_name(name.trim()).ok_or_else(|| {
                bad(format!(
                    "unknown family `{name}` (one of {})",
                    TariffFamily::ALL[1..]
                        .iter()
                        .map(|f| f.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?;
            let weight: f64 = weight
                .trim()
                .parse()
                .map_err(|_| bad(format!("`{weight}` is not a number")))?;
            variety.weigh(family, weight).map_err(bad)?;
        }
        variety
            .end_spikes_at_midnight(self.late_spike_share)
            .map_err(|why| anyhow::anyhow!("--late-spike-share: {why}"))?;
        Ok(variety)
    }

    /// The environment the flags describe.
    fn env_config(&self) -> Result<EnvConfig> {
        Ok(EnvConfig {
            system: system_config(&self.day.system)?,
            obs_mode: match self.obs_mode {
                ObsArg::Unc => ObsMode::Unc,
                ObsArg::Entropy => ObsMode::Entropy,
                ObsArg::Forecast => ObsMode::Forecast,
            },
            action_mode: match self.action_mode {
                ActionArg::Battery => ActionMode::Battery,
                ActionArg::Paper => ActionMode::Paper,
            },
            reward_mode: match self.reward_mode {
                RewardArg::Savings => RewardMode::Savings,
                RewardArg::Linear => RewardMode::Linear,
                RewardArg::Paper => RewardMode::Paper,
            },
            reward: RewardConfig {
                end_target_margin: self.end_target_margin,
                end_shortfall_multiple: self.end_shortfall_multiple,
                soc_window_margin: self.soc_window_margin,
                weight_soc_window: self.soc_window_weight,
                cost_scale: self.cost_scale,
                per_day_scale: self.per_day_reward_scale,
                ..RewardConfig::default()
            },
            action_headroom: self.action_headroom,
            soc_guard: if self.soc_guard {
                SocGuard::WindowAndTarget
            } else {
                SocGuard::Off
            },
            time_left: self.time_left,
            forecast_slots: match self.forecast_slots {
                ForecastSlotsArg::Blocks => ForecastSlots::Blocks,
                ForecastSlotsArg::HalfHours => ForecastSlots::HalfHours,
            },
            forecast_price_curve: self.forecast_price_curve,
            soc_room: self.soc_room,
            end_room: self.end_room,
        })
    }

    fn sac_config(&self, seed: u64) -> SacConfig {
        SacConfig {
            total_timesteps: self.steps,
            seed,
            gamma: self.gamma,
            tau: self.tau,
            alpha: self.alpha,
            learning_rate: self.learning_rate,
            linear_lr_decay: self.linear_lr_decay,
            buffer_size: self.buffer_size,
            hidden: self.hidden.clone(),
            demo_weight: self.demo_weight,
            regret_weight: self.regret_weight,
            demo_nearest_optimal: self.demo_nearest_optimal,
            regret_replay: self.regret_replay,
            day_replay: self.day_replay,
            hand_written_update: self.hand_written_update,
            ..SacConfig::default()
        }
    }

    /// `algorithm`'s settings from the flags: steps, seed, gamma and widths for all, the
    /// buffer and tau for the off-policy ones, the rest its defaults (`AgentConfig::defaults`).
    /// SAC's own flags are refused for the others when `strict`, and left to SAC's runs in a
    /// sweep.
    fn agent_config(&self, algorithm: Algorithm, seed: u64, strict: bool) -> Result<AgentConfig> {
        // The imitation term exists for SAC and the on-policy two (each adds it to its policy
        // loss); the temperature and the learning-rate decay for SAC alone.
        let imitates = matches!(algorithm, Algorithm::Sac | Algorithm::Ppo | Algorithm::A2c);
        // (flag, whether it was given, whether this algorithm has the setting)
        let restricted = [
            ("--alpha", self.alpha != SacConfig::default().alpha, false),
            ("--demo-weight", self.demo_weight != 0.0, imitates),
            ("--regret-weight", self.regret_weight != 0.0, false),
            (
                "--demo-nearest-optimal",
                self.demo_nearest_optimal != 0.0,
                false,
            ),
            ("--regret-replay", self.regret_replay != 0.0, false),
            ("--day-replay", self.day_replay != 0.0, false),
            ("--linear-lr-decay", self.linear_lr_decay, false),
            (
                "--learning-rate",
                self.learning_rate != SacConfig::default().learning_rate,
                false,
            ),
        ];
        let refused = restricted.iter().find(|(_, given, has)| *given && !has);
        if let (true, Some((flag, ..))) = (strict && algorithm != Algorithm::Sac, refused) {
            bail!("{flag} is not a setting of {}", algorithm.label());
        }
        Ok(match AgentConfig::defaults(algorithm) {
            AgentConfig::Sac(_) => AgentConfig::Sac(self.sac_config(seed)),
            AgentConfig::Td3(c) => AgentConfig::Td3(bess_trainer::td3::Td3Config {
                total_timesteps: self.steps,
                seed,
                gamma: self.gamma,
                tau: self.tau,
                buffer_size: self.buffer_size,
                hidden: self.hidden.clone(),
                hand_written_update: self.hand_written_update,
                ..c
            }),
            AgentConfig::OnPolicy(c) => AgentConfig::OnPolicy(bess_trainer::ppo::OnPolicyConfig {
                total_timesteps: self.steps,
                seed,
                gamma: self.gamma,
                hidden: self.hidden.clone(),
                demo_weight: self.demo_weight,
                hand_written_update: self.hand_written_update,
                ..c
            }),
        })
    }
}

/// One policy to train: its name's region and distribution, the regions whose days it sees,
/// and the noise models it trains on (validation uses the first).
struct TrainingRun {
    region: &'static str,
    regions: Vec<&'static str>,
    distribution: String,
    noises: Vec<NoiseModel>,
}

/// The runs `--region`, `--dist` and `--pool-regions` ask for.
fn training_runs(args: &TrainSacArgs) -> Result<Vec<TrainingRun>> {
    let envelope = args.day.envelope;
    let noise_sets: Vec<(String, Vec<NoiseModel>)> = if args.dist == "mixed" {
        // Uniform first: validation scores the report's headline noise.
        let mut dists = vec![Distribution::Uniform, Distribution::None];
        dists.extend(
            Distribution::PAPER_FIVE
                .into_iter()
                .filter(|d| *d != Distribution::Uniform),
        );
        let noises = dists
            .into_iter()
            .map(|d| NoiseModel::new(d, envelope))
            .collect::<Result<_, _>>()?;
        vec![("mixed".into(), noises)]
    } else {
        distributions(&args.dist)?
            .into_iter()
            .map(|d| Ok((d.name().to_string(), vec![NoiseModel::new(d, envelope)?])))
            .collect::<Result<_>>()?
    };
    let regions = regions(&args.region)?;
    let groups: Vec<(&'static str, Vec<&'static str>)> = if args.pool_regions {
        let label = if regions.len() == bess_trainer::aemo::REGIONS.len() {
            "ALL"
        } else {
            regions[0]
        };
        vec![(label, regions)]
    } else {
        regions.into_iter().map(|r| (r, vec![r])).collect()
    };
    Ok(groups
        .into_iter()
        .flat_map(|(region, members)| {
            noise_sets.iter().map(move |(name, noises)| TrainingRun {
                region,
                regions: members.clone(),
                distribution: name.clone(),
                noises: noises.clone(),
            })
        })
        .collect())
}

fn algorithm(name: &str) -> Result<Algorithm> {
    Algorithm::from_name(name.trim())
        .with_context(|| format!("unknown algorithm `{name}`: expected sac, ddpg, td3, ppo or a2c"))
}

fn train_sac(args: TrainSacArgs) -> Result<()> {
    let algorithm = algorithm(&args.algo)?;
    let command = format!("trainer {}", command_line());
    for run in training_runs(&args)? {
        let agent = args.agent_config(algorithm, args.seed, true)?;
        train_run(&args, &run, agent, &args.out, &command)?;
    }
    Ok(())
}

/// Train one run with `agent` and write it into `out` as `<REGION>_<dist>`.
fn train_run(
    args: &TrainSacArgs,
    run: &TrainingRun,
    agent: AgentConfig,
    out: &std::path::Path,
    command: &str,
) -> Result<()> {
    let label = format!(
        "{} {}/{}",
        agent.algorithm().label(),
        run.region,
        run.distribution
    );
    let bar = progress_bar(
        args.steps,
        "{prefix:>20} [{bar:30}] {pos}/{len} steps, {per_sec}, eta {eta} {msg}",
    );
    bar.set_prefix(label.clone());
    let (days, validation_nominals) = run_days(args, run)?;
    let env = args.env_config()?;
    let init = match &args.init_from {
        Some(stem) => Some(init_weights(stem, &agent, &env)?),
        None => None,
    };
    let request = training::TrainRequest {
        region: run.region,
        distribution: run.distribution.clone(),
        envelope: args.day.envelope,
        days,
        validation_nominals,
        validation_noise: run.noises[0],
        env,
        agent,
        eval_every: args.eval_every,
        validation_days: args.validation_days,
        validation_tariff_families: args.validation_tariff_families,
        select_best_checkpoint: !args.keep_last,
        select_on_pooled_gap: args.select_on_pooled_gap,
        command: command.to_string(),
        init,
    };
    let trained = training::train(request, &mut |step, point| {
        bar.set_position(step);
        if point.step > 0 {
            bar.set_message(format!(
                "val gap {:.2} %, end≥0.5 {:.0} %",
                point.eval_gap_pct,
                100.0 * point.eval_end_target_share
            ));
        }
    })?;
    bar.finish_and_clear();
    let stem = format!("{}_{}", run.region, run.distribution);
    let path = training::write(&trained, out, &stem)?;
    emit(&format!(
        "{label}: {} -> {}",
        trained.summary(),
        path.display()
    ));
    Ok(())
}

/// The weights of `--init-from`'s policy, once its manifest says they fit a run of `agent` on
/// `env` (the same algorithm, network and observation), with the file's name for errors.
fn init_weights(
    stem: &std::path::Path,
    agent: &AgentConfig,
    env: &EnvConfig,
) -> Result<(Vec<u8>, String)> {
    use bess_core::policy::{POLICY_FORMAT_VERSION, PolicyManifest, observation_names};
    let json = format!("{}.json", stem.display());
    let text = std::fs::read_to_string(&json)
        .with_context(|| format!("--init-from: cannot read {json}"))?;
    let manifest = PolicyManifest::from_json(&text, &json)?;
    let hidden = match agent {
        AgentConfig::Sac(c) => c.hidden.clone(),
        _ => bail!("--init-from: only SAC starts from a trained policy"),
    };
    let fits = [
        (
            "format_version",
            manifest.format_version == POLICY_FORMAT_VERSION,
        ),
        ("algorithm", manifest.algorithm == agent.algorithm()),
        ("network.hidden", manifest.network.hidden == hidden),
        (
            "observation",
            manifest.observation == observation_names(env),
        ),
    ];
    let differs: Vec<&str> = fits.iter().filter(|(_, ok)| !ok).map(|(f, _)| *f).collect();
    if !differs.is_empty() {
        bail!(
            "--init-from {json}: its {} differ from this run's",
            differs.join(", ")
        );
    }
    let file = format!("{}.safetensors", stem.display());
    let weights =
        std::fs::read(&file).with_context(|| format!("--init-from: cannot read {file}"))?;
    Ok((weights, file))
}

/// A run's training days and its validation days' forecasts (their noise is the run's first).
fn run_days(args: &TrainSacArgs, run: &TrainingRun) -> Result<(training::TrainingDays, Vec<Day>)> {
    Ok(match &args.calendar {
        None => {
            let nominal = args.day.profile(run.region)?;
            let days = training::TrainingDays::Profile {
                nominal: nominal.clone(),
                noise: run.noises[0],
            };
            (days, vec![nominal])
        }
        Some(dates) => training::calendar_days(
            &args.day.data,
            &run.regions,
            dates,
            &args.validation_dates,
            args.tariff_variety()?,
            run.noises.clone(),
        )?,
    })
}

/// The validation days a policy's checkpoint was chosen on, rebuilt from the command its
/// manifest records (`trainer train-sac ...`) as that training built them.
fn recorded_validation(
    manifest: &bess_core::policy::PolicyManifest,
    file: &str,
) -> Result<training::Validation> {
    let command = &manifest.training.command;
    let unreadable = || format!("{file}: its training command cannot be read again: `{command}`");
    let cli = Cli::try_parse_from(command.split_whitespace()).with_context(unreadable)?;
    let Command::TrainSac(args) = cli.command else {
        bail!("{}: not a training command", unreadable());
    };
    let run = training_runs(&args)?
        .into_iter()
        .find(|r| r.region == manifest.region && r.distribution == manifest.distribution)
        .with_context(|| {
            format!(
                "{}: it trains no {}_{}",
                unreadable(),
                manifest.region,
                manifest.distribution
            )
        })?;
    let (_, nominals) = run_days(&args, &run)?;
    training::Validation::new(
        &nominals,
        &run.noises[0],
        args.validation_days,
        args.validation_tariff_families,
        &manifest.env,
    )
}

/// `trainer ensemble`: build it, score it as it acts on its first member's validation days,
/// and write it with those figures.
fn ensemble(args: EnsembleArgs) -> Result<()> {
    use bess_trainer::ensemble;
    let name = args.out.display().to_string();
    let late = (!args.late_spike_members.is_empty()).then(|| ensemble::LateSpikeGroup {
        members: args.late_spike_members.clone(),
        last_hours: args.late_spike_hours,
        above_median: args.late_spike_above_median,
    });
    let mut built = ensemble::build_gated(&args.members, late.as_ref(), args.action, &name)?;
    if args.unscored {
        ensemble::save(&built.manifest, &built.weights, &args.out)?;
        println!(
            "{name}.json / .safetensors: unscored ({} members)",
            built.manifest.ensemble.len() + 1
        );
        return Ok(());
    }
    let first = format!("{}.json", args.members[0].display());
    let validation = recorded_validation(&built.manifest, &first)
        .context("to write the ensemble without its own figures, add --unscored")?;
    let env = built.manifest.env.clone();
    let f = validation.policy_figures(&mut built.policy, &env)?;
    let days = &built.manifest.evaluation;
    built.manifest.ensemble_evaluation = Some(bess_core::policy::EnsembleValidation {
        mean_cost: f.mean_cost,
        mean_gap_pct: f.mean_gap_pct,
        pooled_gap_pct: f.pooled_gap_pct,
        share_meeting_end_target: f.end_target_share,
        tariff_families: days.tariff_families,
        validation_days: days.validation_days,
    });
    ensemble::save(&built.manifest, &built.weights, &args.out)?;
    let m = &built.manifest;
    println!(
        "{name}.json / .safetensors: {} members, seeds {}, acting with their {}{}; on the first member's {} validation days {:.2} $/day, mean gap {:.3} %, pooled {:.3} % (the first member alone: {:.2} $/day, {:.3} %)",
        m.ensemble.len() + 1,
        std::iter::once(m.training.seed)
            .chain(m.ensemble.iter().map(|e| e.training.seed))
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        args.action.name(),
        m.ensemble_late_spike.map_or(String::new(), |late| format!(
            " (members {}–{} only on a day with a price at least {} $/kWh above its median in its last {} hours)",
            late.first_actor + 1,
            m.ensemble.len() + 1,
            late.above_median,
            late.last_hours
        )),
        days.validation_days,
        f.mean_cost,
        f.mean_gap_pct,
        f.pooled_gap_pct,
        days.mean_cost,
        days.mean_gap_pct
    );
    Ok(())
}

fn sweep(args: SweepArgs) -> Result<()> {
    use bess_trainer::sweep;
    let algorithms = args
        .algos
        .split(',')
        .map(algorithm)
        .collect::<Result<Vec<_>>>()?;
    let runs = training_runs(&args.train)?;
    let names: Vec<(String, String)> = runs
        .iter()
        .map(|r| (r.region.to_string(), r.distribution.clone()))
        .collect();
    let plan = sweep::plan(&algorithms, &names, parse_seeds(&args.seeds)?);
    let out = args.train.out.join(sweep::COMPARISON_DIR);
    if args.merge {
        let rows = sweep::merge(&out, &plan)?;
        emit(&format!(
            "{} pieces complete -> {}",
            rows.len(),
            out.join(sweep::INDEX_FILE).display()
        ));
        return Ok(());
    }
    let mine = match args.shard {
        Some(shard) => sweep::shard(&plan, shard),
        None => plan,
    };
    let command = format!("trainer {}", command_line());
    for piece in mine {
        if args.resume && piece.is_written(&out) {
            continue;
        }
        let run = runs
            .iter()
            .find(|r| r.region == piece.region && r.distribution == piece.distribution)
            .context("a piece of the plan has no run")?;
        let agent = args
            .train
            .agent_config(piece.algorithm, piece.seed, false)?;
        train_run(&args.train, run, agent, &piece.dir(&out), &command)?;
    }
    Ok(())
}

fn parse_seeds(text: &str) -> Result<std::ops::RangeInclusive<u64>> {
    let parsed = text
        .split_once("..")
        .and_then(|(a, b)| Some((a.trim().parse().ok()?, b.trim().parse().ok()?)));
    match parsed {
        Some((first, last)) if first <= last => Ok(first..=last),
        _ => bail!("--seeds `{text}`: expected FIRST..LAST, e.g. 1..5"),
    }
}

fn adam_schedules(args: AdamArgs) -> Result<()> {
    let system = system_config(&args.day.system)?;
    let pairs = pairs(&args.region, &args.dist)?
        .into_iter()
        .map(|(region, dist)| Ok((region, dist, args.day.profile(region)?)))
        .collect::<Result<Vec<_>>>()?;
    adam::write_schedules(
        &pairs,
        args.day.envelope,
        parse_seeds(&args.seeds)?,
        &system,
        &args.out,
        &format!("trainer {}", command_line()),
        &mut |line| emit(&line),
    )
}

/// The arguments this run was started with, for the files it writes.
fn command_line() -> String {
    std::env::args().skip(1).collect::<Vec<_>>().join(" ")
}
