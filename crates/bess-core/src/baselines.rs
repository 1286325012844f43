//! What a user would try first (SPEC §4.4). All three see only the forecast (nominal) day and
//! the current state, like SAC.

use crate::config::SystemConfig;
use crate::optimum;
use crate::scenario::{Day, Scenario};
use crate::solver::{
    Controller, DecisionContext, PlanReport, SetPoint, Solver, SolverError, SolverStatus,
};

/// Battery idle; the grid carries the district.
pub struct GridOnly;

impl Controller for GridOnly {
    fn solver(&self) -> Solver {
        Solver::GridOnly
    }

    fn act(&mut self, _ctx: &DecisionContext<'_>) -> SetPoint {
        SetPoint::Battery { battery_kw: 0.0 }
    }
}

/// Percentiles of the forecast tariff that switch the price rule (SPEC §4.4).
pub const PRICE_RULE_CHARGE_PERCENTILE: f64 = 0.30;
pub const PRICE_RULE_DISCHARGE_PERCENTILE: f64 = 0.70;

/// Charge at full power when the forecast tariff is at or below the day's 30th percentile,
/// discharge above the 70th, idle between.
///
/// "Within limits" is read as a practitioner would: it charges no higher than the soft
/// ceiling and discharges no lower than a reserve that still lets it reach the day's-end target
/// by charging at full power in the cheap intervals still ahead (or the soft floor, if higher).
/// Without that reserve the rule would sell the end-of-day energy it is asked to keep.
#[derive(Default)]
pub struct PriceRule {
    charge_below: f64,
    discharge_above: f64,
    /// `reserve[t]`: lowest SOC the rule discharges to at interval `t`.
    reserve: Vec<f64>,
}

/// Linear-interpolated percentile (numpy's default method) of `values`, `q` in [0, 1].
pub fn percentile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let position = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (position.floor() as usize, position.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (position - lo as f64)
}

impl Controller for PriceRule {
    fn solver(&self) -> Solver {
        Solver::PriceRule
    }

    fn begin_day(
        &mut self,
        scenario: &Scenario,
        system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        let forecast = &scenario.nominal;
        self.charge_below = percentile(&forecast.tariff, PRICE_RULE_CHARGE_PERCENTILE);
        self.discharge_above = percentile(&forecast.tariff, PRICE_RULE_DISCHARGE_PERCENTILE);
        let step_soc =
            forecast.dt_h * system.eta_charge * system.battery_power_kw / system.capacity_kwh;
        let mut cheap_after = 0usize;
        self.reserve = vec![0.0; forecast.len()];
        for t in (0..forecast.len()).rev() {
            let needed = system.soc_end_target - cheap_after as f64 * step_soc;
            self.reserve[t] = needed.max(system.soc_soft_min);
            if forecast.tariff[t] <= self.charge_below {
                cheap_after += 1;
            }
        }
        Ok(PlanReport {
            status: SolverStatus::NotApplicable,
            ..PlanReport::default()
        })
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        let s = ctx.system;
        let dt = ctx.scenario.dt_h();
        let tariff = ctx.scenario.nominal.tariff[ctx.t];
        let battery_kw = if tariff <= self.charge_below {
            let room = (s.soc_soft_max - ctx.soc).max(0.0) * s.capacity_kwh / (s.eta_charge * dt);
            -room.min(s.battery_power_kw)
        } else if tariff > self.discharge_above {
            let spare =
                (ctx.soc - self.reserve[ctx.t]).max(0.0) * s.capacity_kwh * s.eta_discharge / dt;
            spare.min(s.battery_power_kw)
        } else {
            0.0
        };
        SetPoint::Battery { battery_kw }
    }
}

/// The day-ahead schedule a practitioner would run (EMHASS-style): the optimum solved once on
/// the forecast day, its battery set points replayed on the realised day.
#[derive(Default)]
pub struct DayAhead {
    battery_kw: Vec<f64>,
}

impl Controller for DayAhead {
    fn solver(&self) -> Solver {
        Solver::DayAhead
    }

    fn begin_day(
        &mut self,
        scenario: &Scenario,
        system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        let solution =
            optimum::solve(system, &scenario.nominal).map_err(|e| SolverError::Failed {
                solver: Solver::DayAhead,
                message: e.to_string(),
            })?;
        self.battery_kw = battery_set_points(&solution.schedule);
        Ok(solution.schedule.report)
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        SetPoint::Battery {
            battery_kw: self.battery_kw[ctx.t],
        }
    }
}

/// Model-predictive control (SPEC §4.5), what a practitioner runs when the SOC can be
/// measured: at every interval the optimum is solved on the forecast of the intervals left,
/// from the current realised SOC, and its first battery set point executed. Forecast-only,
/// like SAC. Should a re-solve fail, the last plan's set point for the interval is kept, as a
/// controller in the field would (the LP has unserved energy and reachable SOC bounds, so it
/// is always feasible; microlp has not failed on it).
#[derive(Default)]
pub struct Mpc {
    /// The last plan's battery set points and the interval it starts at.
    plan: Vec<f64>,
    planned_at: usize,
}

impl Mpc {
    /// The optimum on the rest of the forecast from `soc`: its battery set points.
    fn replan(ctx: &DecisionContext<'_>) -> Result<Vec<f64>, SolverError> {
        let forecast = &ctx.scenario.nominal;
        let t = ctx.t;
        let rest = Day {
            dt_h: forecast.dt_h,
            demand_kw: forecast.demand_kw[t..].to_vec(),
            pv_kw: forecast.pv_kw[t..].to_vec(),
            tariff: forecast.tariff[t..].to_vec(),
            battery_cost: forecast.battery_cost[t..].to_vec(),
        };
        let system = SystemConfig {
            soc_initial: ctx.soc,
            ..ctx.system.clone()
        };
        Ok(battery_set_points(
            &optimum::solve(&system, &rest)?.schedule,
        ))
    }
}

impl Controller for Mpc {
    fn solver(&self) -> Solver {
        Solver::Mpc
    }

    fn begin_day(
        &mut self,
        _scenario: &Scenario,
        _system: &SystemConfig,
    ) -> Result<PlanReport, SolverError> {
        self.plan.clear();
        self.planned_at = 0;
        Ok(PlanReport::default())
    }

    fn act(&mut self, ctx: &DecisionContext<'_>) -> SetPoint {
        if let Ok(plan) = Self::replan(ctx) {
            self.plan = plan;
            self.planned_at = ctx.t;
        }
        let battery_kw = ctx
            .t
            .checked_sub(self.planned_at)
            .and_then(|k| self.plan.get(k))
            .copied()
            .unwrap_or(0.0);
        SetPoint::Battery { battery_kw }
    }
}

/// The battery set points of a schedule, kW.
fn battery_set_points(schedule: &crate::solver::Schedule) -> Vec<f64> {
    schedule
        .set_points
        .iter()
        .map(|sp| match *sp {
            SetPoint::GridAndBattery { battery_kw, .. } | SetPoint::Battery { battery_kw } => {
                battery_kw
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_matches_numpy_linear() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.3), 2.2);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert_eq!(percentile(&v, 1.0), 5.0);
    }
}
