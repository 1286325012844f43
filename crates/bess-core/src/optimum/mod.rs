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
    Controller, DecisionContext, PlanReport, Schedule, SetPoint, Solver, SolverError, SolverStatus,
};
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

/// Solve the optimum for `day` (the realised day: perfect foresight).
pub fn solve(system: &SystemConfig, day: &Day) -> Result<OptimumSolution, SolverError> {
    check_inputs(system, day)?;

    let moves: Vec<Moves> = (0..day.len()).map(|t| Moves::of(system, day, t)).collect();
    let bounds = dp::energy_bounds(system, day, &moves);
    let values = dp::value_functions(system, day, &moves, &bounds);

    let dt = day.dt_h;
    let mut energy = system.soc_initial * system.capacity_kwh;
    let mut energy_kwh = vec![energy];
    let mut set_points = Vec::with_capacity(day.len());
    let (mut cost, mut unserved_kwh) = (0.0, 0.0);
    for t in 0..day.len() {
        let step = dp::best_step(system, day, t, &moves[t], &values[t + 1], energy);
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
        // The DP's work: breakpoints of its value functions.
        iterations: values.iter().map(|v| v.len() as u64).sum(),
        nonconvex_intervals: moves.iter().filter(|m| m.is_nonconvex()).count(),
    };
    Ok(OptimumSolution {
        schedule: Schedule { set_points, report },
        energy_kwh,
        unserved_kwh,
        cost,
    })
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
