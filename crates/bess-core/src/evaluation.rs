//! Scoring a day (SPEC §5), the one place it is done: every solver runs on the same realised
//! day through `run_day`, and each is measured against the optimum of that day, which the
//! `Evaluation` holds by name as the reference. The CLI's `evaluate`, the report, the training
//! validation, `bench` and the page's `simulate` all go through here.
//!
//! The core reads no clock: callers pass `clock`, a function returning seconds (`Instant` in
//! the trainer, `performance.now()` in the browser, a constant in golden tests).

use crate::baselines::{DayAhead, GridOnly, Mpc, PriceRule};
use crate::config::SystemConfig;
use crate::metrics::{DayMetrics, Summary};
use crate::optimum::Optimum;
use crate::scenario::Scenario;
use crate::solver::{Controller, DayTrace, Solver, SolverError, run_day};
use serde::{Deserialize, Serialize};

/// One solver's day: what it did, and the SPEC §5 figures of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolverDay {
    pub trace: DayTrace,
    pub metrics: DayMetrics,
}

impl SolverDay {
    pub fn solver(&self) -> Solver {
        self.trace.solver
    }
}

/// Every solver of an `Evaluation` on one day, the optimum first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScoredDay {
    /// The optimum's true cost: the reference of every gap on this day, $.
    pub optimum_cost: f64,
    pub runs: Vec<SolverDay>,
}

impl ScoredDay {
    pub fn get(&self, solver: Solver) -> Option<&SolverDay> {
        self.runs.iter().find(|r| r.solver() == solver)
    }

    /// The reference run (always present: `Evaluation::score` runs it first).
    pub fn optimum(&self) -> &SolverDay {
        &self.runs[0]
    }
}

/// Run `controller` on `scenario` and score it against `optimum_cost`, timing plan and rollout
/// with `clock`. For a controller scored apart from an `Evaluation` on a day whose optimum is
/// already known (the training validation, the report's policy variants).
pub fn score_against(
    controller: &mut dyn Controller,
    scenario: &Scenario,
    system: &SystemConfig,
    optimum_cost: f64,
    clock: &dyn Fn() -> f64,
) -> Result<SolverDay, SolverError> {
    let start = clock();
    let trace = run_day(controller, scenario, system)?;
    let seconds = clock() - start;
    let metrics = DayMetrics::from_trace(&trace, scenario, system, optimum_cost, seconds);
    Ok(SolverDay { trace, metrics })
}

/// The optimum as the reference, and the solvers scored against it.
pub struct Evaluation {
    optimum: Optimum,
    solvers: Vec<Box<dyn Controller>>,
}

impl Default for Evaluation {
    /// The optimum alone.
    fn default() -> Self {
        Self {
            optimum: Optimum::default(),
            solvers: Vec::new(),
        }
    }
}

impl Evaluation {
    /// The optimum and the baselines every evaluation runs: day-ahead, MPC, price rule, grid
    /// only.
    pub fn standard() -> Self {
        let mut evaluation = Self::default();
        evaluation.push(Box::new(DayAhead::default()));
        evaluation.push(Box::new(Mpc::default()));
        evaluation.push(Box::new(PriceRule::default()));
        evaluation.push(Box::new(GridOnly));
        evaluation
    }

    /// Add a solver, scored after those already there.
    pub fn push(&mut self, controller: Box<dyn Controller>) {
        self.solvers.push(controller);
    }

    /// The solvers in the order `score` returns them, the optimum first.
    pub fn solvers(&self) -> Vec<Solver> {
        core::iter::once(Solver::Optimum)
            .chain(self.solvers.iter().map(|s| s.solver()))
            .collect()
    }

    /// Every solver on `scenario`: the optimum, then each solver against its cost.
    pub fn score(
        &mut self,
        scenario: &Scenario,
        system: &SystemConfig,
        clock: &dyn Fn() -> f64,
    ) -> Result<ScoredDay, SolverError> {
        let start = clock();
        let trace = run_day(&mut self.optimum, scenario, system)?;
        let seconds = clock() - start;
        let optimum_cost = trace.total_cost();
        let metrics = DayMetrics::from_trace(&trace, scenario, system, optimum_cost, seconds);
        let mut runs = Vec::with_capacity(1 + self.solvers.len());
        runs.push(SolverDay { trace, metrics });
        for solver in &mut self.solvers {
            runs.push(score_against(
                solver.as_mut(),
                scenario,
                system,
                optimum_cost,
                clock,
            )?);
        }
        Ok(ScoredDay { optimum_cost, runs })
    }
}

/// One solver's figures over many days: mean and worst (SPEC §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverSummary {
    pub solver: Solver,
    pub summary: Summary,
    /// Exact mean of soft-SOC violations a day (`summary.mean` rounds counts).
    pub mean_soc_violations: f64,
}

impl SolverSummary {
    pub fn over(solver: Solver, days: &[DayMetrics]) -> Self {
        Self {
            solver,
            summary: Summary::over(days),
            mean_soc_violations: Summary::mean_soc_violations(days),
        }
    }
}

/// Collects each solver's metrics over days scored by one `Evaluation`.
#[derive(Clone, Debug, Default)]
pub struct Tally {
    days: Vec<(Solver, Vec<DayMetrics>)>,
}

impl Tally {
    pub fn add(&mut self, day: &ScoredDay) {
        for run in &day.runs {
            match self.days.iter_mut().find(|(s, _)| *s == run.solver()) {
                Some((_, days)) => days.push(run.metrics.clone()),
                None => self.days.push((run.solver(), vec![run.metrics.clone()])),
            }
        }
    }

    /// Each solver's summary, in the order they were first scored.
    pub fn summaries(&self) -> Vec<SolverSummary> {
        self.days
            .iter()
            .map(|(solver, days)| SolverSummary::over(*solver, days))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Day;

    #[test]
    fn the_optimum_is_the_reference_and_no_solver_beats_it() {
        let day = Day::new(
            0.5,
            vec![2000.0; 6],
            vec![0.0, 0.0, 800.0, 800.0, 0.0, 0.0],
            vec![0.05, 0.04, 0.10, 0.12, 0.40, 0.35],
            vec![0.02; 6],
            "six",
        )
        .unwrap();
        let scenario = Scenario::from_realised(day);
        let system = SystemConfig::default();
        let mut evaluation = Evaluation::standard();
        assert_eq!(
            evaluation.solvers(),
            [
                Solver::Optimum,
                Solver::DayAhead,
                Solver::Mpc,
                Solver::PriceRule,
                Solver::GridOnly
            ]
        );
        let scored = evaluation.score(&scenario, &system, &|| 0.0).unwrap();
        assert_eq!(scored.optimum().solver(), Solver::Optimum);
        assert_eq!(scored.optimum().metrics.gap_pct, 0.0);
        assert_eq!(scored.optimum_cost, scored.optimum().trace.total_cost());
        for run in &scored.runs {
            assert!(run.metrics.adjusted_cost >= scored.optimum_cost - 1e-6);
        }
        let grid = scored.get(Solver::GridOnly).unwrap();
        assert!(grid.metrics.gap_pct > 0.0, "{:?}", grid.metrics);
        let mut tally = Tally::default();
        tally.add(&scored);
        tally.add(&scored);
        let summaries = tally.summaries();
        assert_eq!(summaries.len(), 5);
        assert_eq!(summaries[4].summary.days, 2);
        assert_eq!(summaries[4].summary.mean.cost, grid.metrics.cost);
    }
}
