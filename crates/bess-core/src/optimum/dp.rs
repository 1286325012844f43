//! The optimum as an exact dynamic program over stored energy (kWh).
//!
//! `V_t(e)` is the least cost from boundary `t` at energy `e` to the day's end. It is
//! piecewise linear: `V_T = 0` on the end bounds, and each step back takes, for every move
//! of the interval (`moves.rs`), the best next state — for a linear piece of cost this is a
//! sliding-window minimum of `V_{t+1}` plus a linear term — then the lower envelope of the
//! moves (`pwl.rs`). Nothing is convex by assumption, so negative prices, where charging and
//! discharging at once would pay and an LP needs binaries, cost nothing extra, and the schedule
//! is one the environment executes. The forward pass then picks, interval by interval, the
//! move that attains `V_t`: a piecewise-linear minimum lies at a piece's end or a breakpoint.

use super::moves::{Moves, Piece};
use super::pwl::{Pwl, X_TOLERANCE};
use crate::config::SystemConfig;
use crate::scenario::Day;

/// One interval of the optimal schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// kW, discharge > 0.
    pub battery_kw: f64,
    pub grid_kw: f64,
    /// Demand neither the grid nor the battery could serve, kW (only in a forced move).
    pub unserved_kw: f64,
    /// Stored energy after the interval, kWh.
    pub energy_after: f64,
    /// Money plus unserved energy at `UNSERVED_PRICE`, $.
    pub cost: f64,
}

/// Stored-energy bounds (kWh) at boundaries `1..=T`: the soft window, and at the day's end
/// also the target, each relaxed to the nearest state the executable moves can reach from the
/// previous boundary's bounds (so a start outside the window, or a surplus that forces the
/// battery to charge, is never infeasible).
pub fn energy_bounds(system: &SystemConfig, day: &Day, moves: &[Moves]) -> Vec<(f64, f64)> {
    let e_cap = system.capacity_kwh;
    let mut reach = (system.soc_initial * e_cap, system.soc_initial * e_cap);
    let mut bounds = Vec::with_capacity(day.len());
    for (t, m) in moves.iter().enumerate() {
        let next = (
            m.next_range(reach.0, e_cap).0,
            m.next_range(reach.1, e_cap).1,
        );
        let mut soft_min = system.soc_soft_min;
        if t + 1 == day.len() {
            soft_min = soft_min.max(system.soc_end_target);
        }
        let lo = (soft_min * e_cap).clamp(next.0, next.1);
        let hi = (system.soc_soft_max * e_cap).clamp(next.0, next.1).max(lo);
        bounds.push((lo, hi));
        reach = (lo, hi);
    }
    bounds
}

/// `V_0 .. V_T` (with `V_0` on the single initial state).
pub fn value_functions(
    system: &SystemConfig,
    day: &Day,
    moves: &[Moves],
    bounds: &[(f64, f64)],
) -> Vec<Pwl> {
    let t_len = day.len();
    let e0 = system.soc_initial * system.capacity_kwh;
    let (lo, hi) = bounds[t_len - 1];
    let mut values = vec![Pwl::constant(lo, hi, 0.0)];
    for t in (0..t_len).rev() {
        let next = values.last().unwrap();
        let mut parts: Vec<Pwl> = moves[t]
            .pieces
            .iter()
            .map(|p| next.window_min(p.slope, p.from, p.to).plus(p.base))
            .collect();
        if let Some(f) = &moves[t].forced {
            let (from, to) = next.domain();
            // States whose forced next state lies in V_{t+1}'s domain (next is monotone).
            let (mut lo, mut hi) = f.region;
            let k = f.reach();
            if f.charge {
                lo = lo.max(from - k);
                if to < system.capacity_kwh - X_TOLERANCE {
                    hi = hi.min(to - k);
                }
            } else {
                if from > X_TOLERANCE {
                    lo = lo.max(from + k);
                }
                hi = hi.min(to + k);
            }
            if lo <= hi + X_TOLERANCE {
                parts.push(next.compose(lo, hi.max(lo), &[f.kink()], |e| f.next(e), |e| f.cost(e)));
            }
        }
        let (lo, hi) = if t == 0 { (e0, e0) } else { bounds[t - 1] };
        let value = Pwl::lower_envelope(&parts)
            .restrict(lo, hi)
            .expect("the bounds are reachable by construction");
        values.push(value);
    }
    values.reverse();
    values
}

/// The move at `e` that attains `V_t(e)`, given `V_{t+1}` (`next`).
pub fn best_step(
    system: &SystemConfig,
    day: &Day,
    t: usize,
    moves: &Moves,
    next: &Pwl,
    e: f64,
) -> Step {
    let (dt, required) = (day.dt_h, day.required_kw(t));
    let mut best: Option<Step> = None;
    let mut consider = |step: Step| {
        let better = match &best {
            None => true,
            // Ties go to the smaller battery power: no churn the cost does not ask for.
            Some(b) => {
                step.cost < b.cost - 1e-9 * (1.0 + b.cost.abs())
                    || (step.cost <= b.cost + 1e-9 * (1.0 + b.cost.abs())
                        && step.battery_kw.abs() < b.battery_kw.abs())
            }
        };
        if better {
            best = Some(step);
        }
    };
    for piece in &moves.pieces {
        for d in candidates(piece, next, e) {
            let Some(v) = next.eval(e + d) else { continue };
            let battery_kw = battery_kw(system, dt, d);
            consider(Step {
                battery_kw,
                grid_kw: (required - battery_kw).clamp(0.0, system.grid_max_kw) + 0.0,
                unserved_kw: 0.0,
                energy_after: e + d,
                cost: piece.base + piece.slope * d + v,
            });
        }
    }
    if let Some(f) = moves.forced_at(e)
        && let Some(v) = next.eval(f.next(e))
    {
        let (battery_kw, grid_kw) = f.powers(e);
        consider(Step {
            battery_kw,
            grid_kw,
            unserved_kw: f.unserved_kw(e),
            energy_after: f.next(e),
            cost: f.cost(e) + v,
        });
    }
    best.expect("V_t is finite at e, so some move attains it")
}

/// `Q_t(e, b)`: the cost of moving at `battery_kw` (discharge > 0) from `e` in interval `t`,
/// given `V_{t+1}` (`next`), and optimally after. A power no move of the interval allows is
/// clipped to the nearest energy move that is (the safety layer and the soft window clip it
/// in the environment); where the interval forces the battery, the forced move is what
/// happens whatever is asked. `best_step`'s cost is the least of these over `battery_kw`.
pub fn cost_of_power(
    system: &SystemConfig,
    day: &Day,
    moves: &Moves,
    next: &Pwl,
    e: f64,
    battery_kw: f64,
) -> f64 {
    let dt = day.dt_h;
    let asked = if battery_kw < 0.0 {
        -battery_kw * dt * system.eta_charge
    } else {
        -battery_kw * dt / system.eta_discharge
    };
    let (from, to) = next.domain();
    let balanced = moves
        .pieces
        .iter()
        .filter_map(|piece| {
            let (lo, hi) = (piece.from.max(from - e), piece.to.min(to - e));
            if lo > hi + X_TOLERANCE {
                return None;
            }
            let d = asked.clamp(lo, hi.max(lo));
            let v = next.eval(e + d)?;
            // (how far the move is from the one asked for, its cost)
            Some(((d - asked).abs(), piece.base + piece.slope * d + v))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let forced = moves
        .forced_at(e)
        .and_then(|f| Some(f.cost(e) + next.eval(f.next(e))?));
    match (balanced, forced) {
        (Some((_, cost)), None) => cost,
        (_, Some(cost)) => cost,
        (None, None) => unreachable!("V_t is finite at e, so some move reaches V_t+1's domain"),
    }
}

/// Energy moves worth trying on `piece` from `e`: its ends and every breakpoint of `next`
/// between them, within `next`'s domain.
fn candidates(piece: &Piece, next: &Pwl, e: f64) -> Vec<f64> {
    let (from, to) = next.domain();
    let (lo, hi) = (piece.from.max(from - e), piece.to.min(to - e));
    if lo > hi + X_TOLERANCE {
        return Vec::new();
    }
    let mut ds = vec![lo, hi.max(lo)];
    if lo < 0.0 && hi > 0.0 {
        ds.push(0.0);
    }
    ds.extend(
        next.points()
            .map(|(x, _)| x - e)
            .filter(|&d| d > lo && d < hi),
    );
    ds
}

/// Battery power (kW, discharge > 0) that moves the stored energy by `d` kWh. An idle
/// interval is +0.0 whatever the sign of `d`'s zero: wasm's and x86's min/max pick signed
/// zeros differently, and native and wasm runs must agree bit for bit.
fn battery_kw(system: &SystemConfig, dt: f64, d: f64) -> f64 {
    if d == 0.0 {
        0.0
    } else if d > 0.0 {
        -d / (dt * system.eta_charge)
    } else {
        -d * system.eta_discharge / dt
    }
}
