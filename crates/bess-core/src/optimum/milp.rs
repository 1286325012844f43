//! The optimum as an LP solved by microlp, made a MILP only where the LP's answer is one the
//! environment could not execute: the independent solve the exact DP (`dp.rs`) is checked
//! against in tests and timed against in `bench`. Exponential at worst (the market floor for
//! hours needs a binary an interval), which is why `optimum::solve` is the DP.
//!
//! Variables per interval `t`: grid `g`, charge `ch`, discharge `dis`, curtailed PV `cur`,
//! unserved demand `uns` (kW, all >= 0) and stored energy `e[t+1]` (kWh; kWh rather than SOC
//! keeps the coefficients within microlp's recommended range).
//! - balance: `g + dis - ch - cur + uns = demand~ - pv~`
//! - dynamics: `e[t+1] = e[t] + dt (eta_c ch - dis / eta_d)`
//! - the DP's `energy_bounds` on `e` (the soft window and day's-end target, relaxed only to
//!   what is reachable)
//! - `cur <= max(0, pv~ - demand~)`; `uns` priced at `UNSERVED_PRICE`
//!
//! Executability: the environment has one battery power per interval and curtails PV only
//! when the grid is at zero and the battery charges at full power. Where the LP charges and
//! discharges at once (it can pay to waste energy at negative prices), a binary in that
//! interval forbids it; in an interval with a PV surplus, a binary makes curtailment imply `g = 0`
//! and `ch = P`. Two things the environment does not allow stay open to this model, so it
//! equals the DP only on days without them: unserved demand by choice (it pays above
//! `UNSERVED_PRICE`), and curtailing short of full charge where the SOC ceiling binds.

use super::moves::Moves;
use super::{OptimumSolution, UNSERVED_PRICE, dp};
use crate::config::SystemConfig;
use crate::scenario::Day;
use crate::solver::{PlanReport, Schedule, SetPoint, SolverError, SolverStatus};
use microlp::{ComparisonOp, OptimizationDirection, Problem, Variable};

/// Below this (kW) a charge or discharge is solver round-off, not a decision.
const ACTIVE_KW: f64 = 1e-6;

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
    let moves: Vec<Moves> = (0..day.len()).map(|t| Moves::of(system, day, t)).collect();
    let bounds = dp::energy_bounds(system, day, &moves);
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
        let e_next = problem.add_var(0.0, bounds[t]);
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

/// The MILP optimum of `day` (the realised day: perfect foresight).
pub fn solve(system: &SystemConfig, day: &Day) -> Result<OptimumSolution, SolverError> {
    super::check_inputs(system, day)?;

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
            Err(message) => return Err(super::failed(message)),
        }
    };

    let exclusive_count = exclusive.iter().filter(|&&x| x).count();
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
        nonconvex_intervals: exclusive_count,
    };
    Ok(OptimumSolution {
        schedule: Schedule { set_points, report },
        energy_kwh,
        unserved_kwh,
        cost,
    })
}
