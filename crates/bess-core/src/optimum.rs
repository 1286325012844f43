//! The perfect-foresight optimum of the true cost (SPEC §4.3), as an LP solved by microlp,
//! made a MILP only where the LP's answer is one the environment could not execute.
//!
//! Variables per interval `t`: grid `g`, charge `ch`, discharge `dis`, curtailed PV `cur`,
//! unserved demand `uns` (kW, all >= 0) and stored energy `e[t+1]` (kWh; kWh rather than SOC
//! keeps the coefficients within microlp's recommended range).
//! - balance: `g + dis - ch - cur + uns = demand~ - pv~`
//! - dynamics: `e[t+1] = e[t] + dt (eta_c ch - dis / eta_d)`
//! - soft SOC window and day's-end target as hard bounds on `e` (relaxed only where the
//!   initial SOC makes them unreachable, see `soc_bounds`)
//! - `cur <= max(0, pv~ - demand~)`; `uns` priced at `UNSERVED_PRICE`
//!
//! Executability: the environment has one battery power per interval and curtails PV only
//! when the grid is at zero and the battery charges at full power. Where the LP charges and
//! discharges at once (it can pay to waste energy at negative prices), a binary in that
//! interval forbids it; in an interval with a PV surplus, a binary makes curtailment imply `g = 0`
//! and `ch = P`. The schedule's replay cost then equals the objective (tested).

use crate::config::SystemConfig;
use crate::scenario::{Day, Scenario};
use crate::solver::{
    Controller, DecisionContext, PlanReport, Schedule, SetPoint, Solver, SolverError, SolverStatus,
};
use microlp::{ComparisonOp, OptimizationDirection, Problem, Variable};

/// Value of lost load, $/kWh (SPEC §4.3): keeps the LP feasible on any day.
pub const UNSERVED_PRICE: f64 = 10.0;
/// Below this (kW) a charge or discharge is solver round-off, not a decision.
const ACTIVE_KW: f64 = 1e-6;

/// The optimum's result: the schedule plus the LP's own view of the day.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimumSolution {
    pub schedule: Schedule,
    /// Stored energy at every interval boundary (kWh), `T + 1` values.
    pub energy_kwh: Vec<f64>,
    /// Unserved energy the LP chose (kWh); 0 on every feasible day.
    pub unserved_kwh: f64,
    /// True money (grid + wear), $: the objective without the unserved-energy price.
    pub cost: f64,
}

/// Per-boundary SOC bounds `(lo, hi)` for `t = 1..=T`: the soft window and the end target,
/// each relaxed to what is reachable from the initial SOC when it starts outside them.
pub fn soc_bounds(system: &SystemConfig, day: &Day) -> Vec<(f64, f64)> {
    let e = system.capacity_kwh;
    let (mut reach_lo, mut reach_hi) = (system.soc_initial, system.soc_initial);
    let mut bounds = Vec::with_capacity(day.len());
    for t in 0..day.len() {
        let dt = day.dt_h;
        // Fastest discharge is limited by what the district can absorb (no export);
        // fastest charge by the grid limit plus PV.
        let discharge = system.battery_power_kw.min(day.required_kw(t).max(0.0));
        let charge = system
            .battery_power_kw
            .min(system.grid_max_kw + day.pv_kw[t]);
        reach_lo = (reach_lo - dt * discharge / system.eta_discharge / e).max(0.0);
        reach_hi = (reach_hi + dt * system.eta_charge * charge / e).min(1.0);
        let mut lo = system.soc_soft_min.min(reach_hi);
        let hi = system.soc_soft_max.max(reach_lo);
        if t + 1 == day.len() {
            lo = lo.max(system.soc_end_target.min(reach_hi));
        }
        bounds.push((lo, hi.max(lo)));
    }
    bounds
}

struct Model {
    problem: Problem,
    grid: Vec<Variable>,
    charge: Vec<Variable>,
    discharge: Vec<Variable>,
    unserved: Vec<Variable>,
    energy: Vec<Variable>,
}

/// `exclusive[t]`: interval `t` gets a binary that forbids charging and discharging at once.
fn build(system: &SystemConfig, day: &Day, exclusive: &[bool], strict_curtailment: bool) -> Model {
    let dt = day.dt_h;
    let e_cap = system.capacity_kwh;
    let p_max = system.battery_power_kw;
    let mut problem = Problem::new(OptimizationDirection::Minimize);
    let bounds = soc_bounds(system, day);
    let (mut grid, mut charge, mut discharge, mut unserved, mut energy) =
        (vec![], vec![], vec![], vec![], vec![]);
    for t in 0..day.len() {
        let required = day.required_kw(t);
        let surplus = (-required).max(0.0);
        let g = problem.add_var(dt * day.tariff[t], (0.0, system.grid_max_kw));
        let ch = problem.add_var(dt * day.battery_cost[t], (0.0, p_max));
        let dis = problem.add_var(dt * day.battery_cost[t], (0.0, p_max));
        let cur = problem.add_var(0.0, (0.0, surplus));
        let uns = problem.add_var(dt * UNSERVED_PRICE, (0.0, day.demand_kw[t]));
        let (lo, hi) = bounds[t];
        let e_next = problem.add_var(0.0, (lo * e_cap, hi * e_cap));
        problem.add_constraint(
            [(g, 1.0), (dis, 1.0), (ch, -1.0), (cur, -1.0), (uns, 1.0)],
            ComparisonOp::Eq,
            required,
        );
        // e[t+1] - e[t] - dt eta_c ch + dt / eta_d dis = 0, with e[0] a constant.
        let mut dynamics = vec![
            (e_next, 1.0),
            (ch, -dt * system.eta_charge),
            (dis, dt / system.eta_discharge),
        ];
        let rhs = match energy.last() {
            Some(&e_prev) => {
                dynamics.push((e_prev, -1.0));
                0.0
            }
            None => system.soc_initial * e_cap,
        };
        problem.add_constraint(dynamics.as_slice(), ComparisonOp::Eq, rhs);
        if exclusive[t] && p_max > 0.0 {
            // z = 1: may charge; z = 0: may discharge.
            let z = problem.add_binary_var(0.0);
            problem.add_constraint([(ch, 1.0), (z, -p_max)], ComparisonOp::Le, 0.0);
            problem.add_constraint([(dis, 1.0), (z, p_max)], ComparisonOp::Le, p_max);
        }
        if surplus > 0.0 {
            // y = 1: curtailing, so the grid is off and the battery charges at full power.
            let y = problem.add_binary_var(0.0);
            problem.add_constraint([(cur, 1.0), (y, -surplus)], ComparisonOp::Le, 0.0);
            problem.add_constraint(
                [(g, 1.0), (y, system.grid_max_kw)],
                ComparisonOp::Le,
                system.grid_max_kw,
            );
            if strict_curtailment {
                problem.add_constraint([(ch, 1.0), (y, -p_max)], ComparisonOp::Ge, 0.0);
            }
        }
        grid.push(g);
        charge.push(ch);
        discharge.push(dis);
        unserved.push(uns);
        energy.push(e_next);
    }
    Model {
        problem,
        grid,
        charge,
        discharge,
        unserved,
        energy,
    }
}

fn solve_model(model: &Model) -> Result<microlp::Solution, String> {
    let outcome = model.problem.solve().map_err(|e| e.to_string())?;
    outcome
        .into_solution()
        .map_err(|_| "stopped before a usable solution".to_string())
}

/// Solve the optimum for `day` (the realised day: perfect foresight).
pub fn solve(system: &SystemConfig, day: &Day) -> Result<OptimumSolution, SolverError> {
    let fail = |message: String| SolverError::Failed {
        solver: Solver::Optimum,
        message,
    };
    system.validate().map_err(|e| fail(e.to_string()))?;
    day.validate("optimum day")
        .map_err(|e| fail(e.to_string()))?;

    // Binaries go only where the LP charged and discharged at once; re-solve until it does so
    // nowhere. The set only grows, so this ends after at most T rounds (usually one or two).
    let mut exclusive = vec![false; day.len()];
    let mut strict_curtailment = true;
    let (model, solution) = loop {
        let model = build(system, day, &exclusive, strict_curtailment);
        match solve_model(&model) {
            Ok(solution) => {
                let mut added = false;
                for (t, exclusive) in exclusive.iter_mut().enumerate() {
                    let both = solution.var_value(model.charge[t]) > ACTIVE_KW
                        && solution.var_value(model.discharge[t]) > ACTIVE_KW;
                    if both && !*exclusive {
                        *exclusive = true;
                        added = true;
                    }
                }
                if added {
                    continue;
                }
                break (model, solution);
            }
            // Full-power charging while curtailing can clash with a tight SOC ceiling; drop that
            // requirement (the replay may then charge where the LP curtailed).
            Err(_)
                if strict_curtailment
                    && day.demand_kw.iter().zip(&day.pv_kw).any(|(d, p)| p > d) =>
            {
                strict_curtailment = false;
            }
            Err(message) => return Err(fail(message)),
        }
    };

    let dt = day.dt_h;
    let mut set_points = Vec::with_capacity(day.len());
    let mut energy_kwh = vec![system.soc_initial * system.capacity_kwh];
    let (mut cost, mut unserved_kwh) = (0.0, 0.0);
    for t in 0..day.len() {
        let g = solution.var_value(model.grid[t]);
        let battery = solution.var_value(model.discharge[t]) - solution.var_value(model.charge[t]);
        set_points.push(SetPoint::GridAndBattery {
            grid_kw: g,
            battery_kw: battery,
        });
        energy_kwh.push(solution.var_value(model.energy[t]));
        cost += dt * (g * day.tariff[t] + battery.abs() * day.battery_cost[t]);
        unserved_kwh += dt * solution.var_value(model.unserved[t]);
    }
    let report = PlanReport {
        status: match solution.status() {
            microlp::SolutionStatus::Optimal => SolverStatus::Optimal,
            microlp::SolutionStatus::Feasible => SolverStatus::IterationLimit,
        },
        objective: Some(cost),
        iterations: solution.stats().lp_iterations,
        used_integer_variables: model.problem.has_integer_vars(),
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
