//! One interface for every solver: a `Controller` is asked for a set point each interval,
//! and `run_day` executes it through the environment's physics and safety layer.
//!
//! Planners (the optimum, Adam, the day-ahead schedule) compute a `Schedule` in `begin_day`
//! and replay it; online controllers (SAC, the price rule) decide from the current state.

use crate::config::SystemConfig;
use crate::physics::{IntervalOutcome, simulate_interval};
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Every solver the project compares (SPEC §4), named once. Serialised as the stable
/// kebab-case name that tables, files and the page use (`optimum`, `day-ahead`, ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Solver {
    /// The exact perfect-foresight minimum (SPEC §4.3): the reference every gap is taken against.
    Optimum,
    /// The optimum on the forecast, replayed on the realised day (SPEC §4.4).
    DayAhead,
    /// Receding horizon: the optimum on the forecast of the rest of the day from the measured
    /// SOC, re-solved every interval, its first set point executed (SPEC §4.5).
    Mpc,
    /// Percentile thresholds of the forecast tariff (SPEC §4.4).
    PriceRule,
    /// Battery idle.
    GridOnly,
    /// A trained Soft Actor-Critic policy acting online (SPEC §4.1).
    Sac,
    /// The paper's gradient-based reference on the realised day (SPEC §4.2).
    Adam,
    /// A user's own battery set points (the page's drawn schedule).
    User,
    /// The other learned policies of the algorithm comparison (`policy::Algorithm`).
    Ddpg,
    Td3,
    Ppo,
    A2c,
}

impl Solver {
    pub const ALL: [Solver; 12] = [
        Solver::Optimum,
        Solver::DayAhead,
        Solver::Mpc,
        Solver::PriceRule,
        Solver::GridOnly,
        Solver::Sac,
        Solver::Adam,
        Solver::User,
        Solver::Ddpg,
        Solver::Td3,
        Solver::Ppo,
        Solver::A2c,
    ];

    /// The row of a policy trained with `algorithm`.
    pub fn learned(algorithm: crate::policy::Algorithm) -> Self {
        use crate::policy::Algorithm;
        match algorithm {
            Algorithm::Sac => Solver::Sac,
            Algorithm::Ddpg => Solver::Ddpg,
            Algorithm::Td3 => Solver::Td3,
            Algorithm::Ppo => Solver::Ppo,
            Algorithm::A2c => Solver::A2c,
        }
    }

    /// The stable name (the serialised form).
    pub fn name(self) -> &'static str {
        match self {
            Solver::Optimum => "optimum",
            Solver::DayAhead => "day-ahead",
            Solver::Mpc => "mpc",
            Solver::PriceRule => "price-rule",
            Solver::GridOnly => "grid-only",
            Solver::Sac => "sac",
            Solver::Adam => "adam",
            Solver::User => "user",
            Solver::Ddpg => "ddpg",
            Solver::Td3 => "td3",
            Solver::Ppo => "ppo",
            Solver::A2c => "a2c",
        }
    }

    /// What a person reads in a legend or a table.
    pub fn label(self) -> &'static str {
        match self {
            Solver::Optimum => "optimum",
            Solver::DayAhead => "day-ahead schedule",
            Solver::Mpc => "MPC",
            Solver::PriceRule => "price rule",
            Solver::GridOnly => "grid only",
            Solver::Sac => "SAC",
            Solver::Adam => "Adam (paper)",
            Solver::User => "your schedule",
            Solver::Ddpg => "DDPG",
            Solver::Td3 => "TD3",
            Solver::Ppo => "PPO",
            Solver::A2c => "A2C",
        }
    }

    /// What the solver sees when it decides (SPEC §4): the information it is allowed.
    pub fn sees(self) -> &'static str {
        match self {
            Solver::Optimum | Solver::Adam => "the realised day (perfect foresight)",
            Solver::DayAhead | Solver::PriceRule => "the forecast day",
            Solver::Mpc => "the forecast of the rest of the day and the measured SOC",
            Solver::GridOnly => "nothing",
            Solver::Sac | Solver::Ddpg | Solver::Td3 | Solver::Ppo | Solver::A2c => {
                "the observation of SPEC §3, one interval at a time"
            }
            Solver::User => "what the user drew",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }
}

impl core::fmt::Display for Solver {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A set point for one interval, kW.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum SetPoint {
    /// Both powers, as the paper's action mode and the optimum give them.
    GridAndBattery { grid_kw: f64, battery_kw: f64 },
    /// Battery only; the grid is proposed as `R - p_b` (the battery action mode).
    Battery { battery_kw: f64 },
}

impl SetPoint {
    /// `(p_g, p_b)` as proposed to the safety layer for required power `R`.
    pub fn proposal(self, required_kw: f64) -> (f64, f64) {
        match self {
            SetPoint::GridAndBattery {
                grid_kw,
                battery_kw,
            } => (grid_kw, battery_kw),
            SetPoint::Battery { battery_kw } => (required_kw - battery_kw, battery_kw),
        }
    }
}

/// How a planner's run ended (cf. Clarabel's `SolverStatus`, argmin's `TerminationReason`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolverStatus {
    /// Proven optimal (LP or MILP).
    Optimal,
    /// Converged by its own stopping rule (iterative solvers).
    Converged,
    /// Stopped at an iteration or time limit with a usable schedule.
    IterationLimit,
    /// Online controller or rule: no optimisation ran.
    #[default]
    NotApplicable,
}

/// What a controller reports about its day's preparation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanReport {
    pub status: SolverStatus,
    /// The solver's own objective ($ for the optimum), where it has one.
    pub objective: Option<f64>,
    pub iterations: u64,
    /// The optimum's intervals where charging and discharging at once would have paid (deep
    /// negative prices): an LP needs a binary for each; the DP handles them exactly.
    #[serde(default)]
    pub nonconvex_intervals: usize,
}

/// A planner's output: set points for every interval plus how it got them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    pub set_points: Vec<SetPoint>,
    pub report: PlanReport,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum SolverError {
    #[error("{solver}: {message}")]
    Failed { solver: Solver, message: String },
    #[error("{solver}: set point for interval {t} is not finite ({grid_kw}, {battery_kw})")]
    NotFinite {
        solver: Solver,
        t: usize,
        grid_kw: f64,
        battery_kw: f64,
    },
    #[error("{solver}: schedule has {got} intervals, the day has {expected}")]
    WrongLength {
        solver: Solver,
        got: usize,
        expected: usize,
    },
}

/// What a controller may look at when it decides interval `t`. Online controllers must use
/// only the nominal day and `scenario.p_unc_kw(t)`; planners declare what they used.
pub struct DecisionContext<'a> {
    pub t: usize,
    pub soc: f64,
    pub scenario: &'a Scenario,
    pub system: &'a SystemConfig,
}

pub trait Controller {
    /// Which solver this is (its name in tables, files and the page).
    fn solver(&self) -> Solver;

    /// Prepare for a day (planners solve here). Online controllers keep the default.
    fn begin_day(
        &mut self,
        scenario: &Scenario,
        system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        let _ = (scenario, system);
        Ok(PlanReport::default())
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint;
}

/// A day as executed: every interval's outcome, plus the plan report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DayTrace {
    pub solver: Solver,
    pub soc_initial: f64,
    pub intervals: Vec<IntervalOutcome>,
    pub plan: PlanReport,
}

impl DayTrace {
    pub fn total_cost(&self) -> f64 {
        self.intervals.iter().map(|i| i.cost).sum()
    }

    pub fn soc_end(&self) -> f64 {
        self.intervals
            .last()
            .map_or(self.soc_initial, |i| i.soc_after)
    }

    /// SOC at every interval boundary, `T + 1` values.
    pub fn soc_path(&self) -> Vec<f64> {
        core::iter::once(self.soc_initial)
            .chain(self.intervals.iter().map(|i| i.soc_after))
            .collect()
    }
}

/// Run `controller` through one day. Every set point passes the safety layer.
pub fn run_day(
    controller: &mut dyn Controller,
    scenario: &Scenario,
    system: &SystemConfig,
) -> Result<DayTrace, SolverError> {
    let plan = controller.begin_day(scenario, system)?;
    let mut soc = system.soc_initial;
    let mut intervals = Vec::with_capacity(scenario.len());
    for t in 0..scenario.len() {
        let set_point = controller.act(&DecisionContext {
            t,
            soc,
            scenario,
            system,
        });
        let (grid_kw, battery_kw) = set_point.proposal(scenario.realised.required_kw(t));
        if !(grid_kw.is_finite() && battery_kw.is_finite()) {
            return Err(SolverError::NotFinite {
                solver: controller.solver(),
                t,
                grid_kw,
                battery_kw,
            });
        }
        let outcome = simulate_interval(system, scenario, t, soc, grid_kw, battery_kw);
        soc = outcome.soc_after;
        intervals.push(outcome);
    }
    Ok(DayTrace {
        solver: controller.solver(),
        soc_initial: system.soc_initial,
        intervals,
        plan,
    })
}

/// Replays a fixed schedule (an Adam result, a user's set points, a shipped reference).
pub struct ScheduleReplay {
    /// Whose schedule it is (`Adam`, `User`, ...).
    pub solver: Solver,
    pub schedule: Schedule,
}

impl Controller for ScheduleReplay {
    fn solver(&self) -> Solver {
        self.solver
    }

    fn begin_day(
        &mut self,
        scenario: &Scenario,
        _system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        if self.schedule.set_points.len() != scenario.len() {
            return Err(SolverError::WrongLength {
                solver: self.solver,
                got: self.schedule.set_points.len(),
                expected: scenario.len(),
            });
        }
        Ok(self.schedule.report.clone())
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        self.schedule.set_points[ctx.t]
    }
}
