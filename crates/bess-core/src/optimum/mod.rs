//! The perfect-foresight optimum of the true cost (SPEC §4.3): the physical limit every other
//! solver's cost is measured against.
//!
//! `solve` is an exact dynamic program over stored energy with piecewise-linear value
//! functions (`dp.rs`), over exactly the moves the environment executes (`moves.rs`): one
//! battery power per interval, no export, curtailment only of a surplus the battery cannot
//! take, unserved demand only beyond the grid and battery. Its schedule replayed through the
//! environment costs what it says (tested), on any tariff — the market floor all day included.
//! `milp` is the LP/MILP formulation of the same day, kept as the independent check.

mod dp;
pub mod milp;
mod moves;
pub mod pwl;

use crate::config::SystemConfig;
use crate::scenario::{Day, Scenario};
use crate::solver::{
    Controller, DayTrace, DecisionContext, PlanReport, Schedule, SetPoint, Solver, SolverError,
    SolverStatus,
};
pub use dp::Step;
use moves::Moves;

/// Value of lost load, $/kWh (SPEC §4.3): demand that neither the grid nor the battery can
/// serve is booked at this price, so the optimum keeps energy back for it.
pub const UNSERVED_PRICE: f64 = 10.0;

/// The optimum's result: the schedule plus its own view of the day.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimumSolution {
    pub schedule: Schedule,
    /// Stored energy at every interval boundary (kWh), `T + 1` values.
    pub energy_kwh: Vec<f64>,
    /// Unserved energy (kWh); 0 on every day the grid and battery can serve.
    pub unserved_kwh: f64,
    /// True money (grid + wear), $: the objective without the unserved-energy price.
    pub cost: f64,
}

/// The optimum's error with `message`.
fn failed(message: String) -> SolverError {
    SolverError::Failed {
        solver: Solver::Optimum,
        message,
    }
}

/// Both inputs valid, or the optimum's error naming the bad field.
fn check_inputs(system: &SystemConfig, day: &Day) -> Result<(), SolverError> {
    system.validate().map_err(|e| failed(e.to_string()))?;
    day.validate("optimum day")
        .map_err(|e| failed(e.to_string()))
}

/// The DP's value functions of one day: the least cost to the day's end from any stored
/// energy at any interval boundary, and so the optimal move from any state, not only along the
/// optimal path. `solve` walks it from the day's first state; `best_step` answers for any
/// other (a policy's imitation target, MPC-like feedback from a measured SOC).
pub struct ValueFunctions {
    system: SystemConfig,
    day: Day,
    moves: Vec<Moves>,
    /// `V_0 .. V_T`.
    values: Vec<pwl::Pwl>,
}

impl ValueFunctions {
    pub fn new(system: &SystemConfig, day: &Day) -> Result<Self, SolverError> {
        check_inputs(system, day)?;
        let moves: Vec<Moves> = (0..day.len()).map(|t| Moves::of(system, day, t)).collect();
        let bounds = dp::energy_bounds(system, day, &moves);
        let values = dp::value_functions(system, day, &moves, &bounds);
        Ok(Self {
            system: system.clone(),
            day: day.clone(),
            moves,
            values,
        })
    }

    /// The optimal move of interval `t` from `energy_kwh` stored. A state no schedule of this
    /// day reaches inside the soft window (outside `domain(t)`; at `t = 0` anything but the
    /// initial state) is answered from the nearest one that is: with noise, the realised day
    /// can reach states its forecast cannot.
    pub fn best_step(&self, t: usize, energy_kwh: f64) -> Step {
        let e = self.reachable(t, energy_kwh);
        dp::best_step(
            &self.system,
            &self.day,
            t,
            &self.moves[t],
            &self.values[t + 1],
            e,
        )
    }

    /// `Q_t(e, b)`, the cost to the day's end of moving at `battery_kw` (discharge > 0) from
    /// `energy_kwh` in interval `t` and optimally after, $; a power the interval does not allow
    /// is clipped to the nearest move it does, as the environment clips it. Never below
    /// `best_step(t, e).cost`, equal at its power: the difference is what a policy's move
    /// costs against the optimum's (the regret SAC's `regret_weight` term is trained on).
    /// The state is taken as `best_step` takes it.
    pub fn cost_to_go(&self, t: usize, energy_kwh: f64, battery_kw: f64) -> f64 {
        let e = self.reachable(t, energy_kwh);
        dp::cost_of_power(
            &self.system,
            &self.day,
            &self.moves[t],
            &self.values[t + 1],
            e,
            battery_kw,
        )
    }

    /// What moving at `battery_kw` from `energy_kwh` in interval `t` loses against the
    /// optimal move, $: `Q_t(e, b) - V_t(e)`, at least 0 up to rounding.
    pub fn regret(&self, t: usize, energy_kwh: f64, battery_kw: f64) -> f64 {
        self.cost_to_go(t, energy_kwh, battery_kw) - self.best_step(t, energy_kwh).cost
    }

    /// Every interval's `regret` along a day as executed (`trace`, on the day these value
    /// functions solve), $. Where the path stays inside the DP's domains (a solver that keeps
    /// the soft window and can still reach the end target, as the SOC guard and the price
    /// rule do) they add up to the trace's cost less the optimum's: `V_0` of the start less
    /// the end's, interval by interval. So they say which decisions a solver's dollars above
    /// the optimum were lost in.
    pub fn regrets_along(&self, trace: &DayTrace) -> Vec<f64> {
        let capacity = self.system.capacity_kwh;
        trace
            .intervals
            .iter()
            .map(|i| self.regret(i.t, i.soc_before * capacity, i.safety.battery_kw))
            .collect()
    }

    /// The state of `domain(t)` nearest `energy_kwh`: where a state the forecast cannot
    /// reach is answered from.
    fn reachable(&self, t: usize, energy_kwh: f64) -> f64 {
        let (lo, hi) = self.values[t].domain();
        energy_kwh.clamp(lo, hi)
    }

    /// The stored energies `V_t` is defined on (kWh): the states schedules of this day reach at
    /// boundary `t` inside the soft window (and, at the end, the target).
    pub fn domain(&self, t: usize) -> (f64, f64) {
        self.values[t].domain()
    }

    /// Breakpoints of all the value functions: the DP's work.
    fn breakpoints(&self) -> u64 {
        self.values.iter().map(|v| v.len() as u64).sum()
    }
}

/// Solve the optimum for `day` (the realised day: perfect foresight).
pub fn solve(system: &SystemConfig, day: &Day) -> Result<OptimumSolution, SolverError> {
    Ok(ValueFunctions::new(system, day)?.solve())
}

impl ValueFunctions {
    /// The optimum of the day these value functions solve: the optimal moves walked from the
    /// day's first state (`solve`; a caller holding the value functions need not build them
    /// again).
    pub fn solve(&self) -> OptimumSolution {
        let (system, day) = (&self.system, &self.day);
        let dt = day.dt_h;
        let mut energy = system.soc_initial * system.capacity_kwh;
        let mut energy_kwh = vec![energy];
        let mut set_points = Vec::with_capacity(day.len());
        let (mut cost, mut unserved_kwh) = (0.0, 0.0);
        for t in 0..day.len() {
            let step = self.best_step(t, energy);
            let (g, b) = (step.grid_kw, step.battery_kw);
            set_points.push(SetPoint::GridAndBattery {
                grid_kw: g,
                battery_kw: b,
            });
            cost += dt * (g * day.tariff[t] + b.abs() * day.battery_cost[t]);
            unserved_kwh += dt * step.unserved_kw;
            energy = step.energy_after;
            energy_kwh.push(energy);
        }
        let report = PlanReport {
            status: SolverStatus::Optimal,
            objective: Some(cost),
            iterations: self.breakpoints(),
            nonconvex_intervals: self.moves.iter().filter(|m| m.is_nonconvex()).count(),
        };
        OptimumSolution {
            schedule: Schedule { set_points, report },
            energy_kwh,
            unserved_kwh,
            cost,
        }
    }
}

/// The optimum as a controller: solves the realised day, replays both powers.
#[derive(Default)]
pub struct Optimum {
    plan: Vec<SetPoint>,
}

impl Controller for Optimum {
    fn solver(&self) -> Solver {
        Solver::Optimum
    }

    fn begin_day(
        &mut self,
        scenario: &Scenario,
        system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        let solution = solve(system, &scenario.realised)?;
        self.plan = solution.schedule.set_points;
        Ok(solution.schedule.report)
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        self.plan[ctx.t]
    }
}
