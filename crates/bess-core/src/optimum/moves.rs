//! What the environment lets the battery do in one interval, as moves of the stored energy
//! `e` (kWh) and what each costs — the executable set the optimum searches (SPEC §3, §4.3).
//!
//! With required power `R = demand - pv`, the grid must take `R - p_b` within `[0, grid_max]`
//! (no export). Where that is possible the move is **balanced** and its cost is linear in the
//! energy moved on each side of zero: two pieces, `charge` and `discharge`. Where it is not,
//! the safety layer **forces** the battery to its limit: a PV surplus the battery cannot take
//! charges it at full power and the rest is curtailed; a demand beyond the grid limit
//! discharges it at full power and the rest is unserved. Nothing else is curtailed or unserved,
//! as in the environment.

use super::UNSERVED_PRICE;
use crate::config::SystemConfig;
use crate::scenario::Day;

/// A linear piece of an interval's cost: `base + slope * d` for an energy move `d` in
/// `[from, to]` kWh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Piece {
    pub base: f64,
    pub slope: f64,
    pub from: f64,
    pub to: f64,
}

/// The battery driven to its limit because no balanced move exists from `e` in `region`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Forced {
    /// Charging toward full (a PV surplus) or discharging toward empty (a deficit).
    pub charge: bool,
    /// The states `e` where this is the only move, kWh.
    pub region: (f64, f64),
    /// The energy one interval at full power moves, kWh.
    reach: f64,
    /// Demand the grid cannot serve, kW (0 when charging).
    deficit_kw: f64,
    capacity: f64,
    dt: f64,
    eta_charge: f64,
    eta_discharge: f64,
    tariff: f64,
    wear: f64,
    grid_max: f64,
}

impl Forced {
    /// The state after the interval.
    pub fn next(&self, e: f64) -> f64 {
        if self.charge {
            (e + self.reach).min(self.capacity)
        } else {
            (e - self.reach).max(0.0)
        }
    }

    /// The energy one interval at full power moves, kWh.
    pub fn reach(&self) -> f64 {
        self.reach
    }

    /// Where `next` changes slope (the battery reaches its hard limit within the interval).
    pub fn kink(&self) -> f64 {
        if self.charge {
            self.capacity - self.reach
        } else {
            self.reach
        }
    }

    /// Battery power (kW, discharge > 0) and grid import (kW).
    pub fn powers(&self, e: f64) -> (f64, f64) {
        let moved = self.next(e) - e;
        // `+ 0.0` makes an idle battery +0.0 (see `dp::battery_kw`).
        if self.charge {
            (-moved / (self.dt * self.eta_charge) + 0.0, 0.0)
        } else {
            (-moved * self.eta_discharge / self.dt + 0.0, self.grid_max)
        }
    }

    /// Demand the grid and the battery leave unserved, kW.
    pub fn unserved_kw(&self, e: f64) -> f64 {
        if self.charge {
            0.0
        } else {
            (self.deficit_kw - self.powers(e).0).max(0.0)
        }
    }

    /// Money plus unserved energy at `UNSERVED_PRICE`, $.
    pub fn cost(&self, e: f64) -> f64 {
        let (battery, grid) = self.powers(e);
        self.dt
            * (grid * self.tariff
                + battery.abs() * self.wear
                + UNSERVED_PRICE * self.unserved_kw(e))
    }
}

/// Every move of interval `t`.
#[derive(Clone, Debug, PartialEq)]
pub struct Moves {
    pub pieces: Vec<Piece>,
    pub forced: Option<Forced>,
}

impl Moves {
    pub fn of(system: &SystemConfig, day: &Day, t: usize) -> Self {
        let (dt, p) = (day.dt_h, system.battery_power_kw);
        let (eta_c, eta_d) = (system.eta_charge, system.eta_discharge);
        let (tariff, wear, required) = (day.tariff[t], day.battery_cost[t], day.required_kw(t));
        // Battery powers that leave the grid within [0, grid_max].
        let (b_min, b_max) = ((-p).max(required - system.grid_max_kw), p.min(required));
        let base = dt * tariff * required;
        let mut pieces = Vec::with_capacity(2);
        if b_min <= b_max {
            if b_max > 0.0 {
                pieces.push(Piece {
                    base,
                    slope: eta_d * (tariff - wear),
                    from: -dt * b_max / eta_d,
                    to: -dt * b_min.max(0.0) / eta_d,
                });
            }
            if b_min < 0.0 {
                pieces.push(Piece {
                    base,
                    slope: (tariff + wear) / eta_c,
                    from: -dt * eta_c * b_max.min(0.0),
                    to: -dt * eta_c * b_min,
                });
            }
            if pieces.is_empty() {
                // Both limits at zero (no battery power, or R exactly 0 with no grid): idle.
                pieces.push(Piece {
                    base,
                    slope: 0.0,
                    from: 0.0,
                    to: 0.0,
                });
            }
        }
        let e_cap = system.capacity_kwh;
        let forced = |charge: bool, region: (f64, f64), reach: f64, deficit_kw: f64| Forced {
            charge,
            region,
            reach,
            deficit_kw,
            capacity: e_cap,
            dt,
            eta_charge: eta_c,
            eta_discharge: eta_d,
            tariff,
            wear,
            grid_max: system.grid_max_kw,
        };
        let surplus = -required;
        let deficit = required - system.grid_max_kw;
        let forced = if surplus > 0.0 {
            // The battery must take the surplus; where it cannot, it charges at full power.
            let lo = if surplus > p {
                0.0
            } else {
                (e_cap - dt * eta_c * surplus).max(0.0)
            };
            Some(forced(true, (lo, e_cap), dt * eta_c * p, 0.0))
        } else if deficit > 0.0 {
            let hi = if deficit > p {
                e_cap
            } else {
                (dt * deficit / eta_d).min(e_cap)
            };
            Some(forced(false, (0.0, hi), dt * p / eta_d, deficit))
        } else {
            None
        };
        Self { pieces, forced }
    }

    /// Charging and discharging at once would pay here (the discharge piece's marginal value
    /// exceeds the charge piece's: deep negative prices), so the cost is not convex in `d`.
    pub fn is_nonconvex(&self) -> bool {
        match self.pieces[..] {
            [discharge, charge] => discharge.slope > charge.slope,
            _ => false,
        }
    }

    /// The forced move, if it is the one that applies at `e`. At the region's edge a balanced
    /// move reaches the same state at the same cost, so the edge belongs to both.
    pub fn forced_at(&self, e: f64) -> Option<&Forced> {
        self.forced
            .as_ref()
            .filter(|f| e >= f.region.0 - 1e-9 && e <= f.region.1 + 1e-9)
    }

    /// The least and greatest state reachable from `e` in `[0, capacity]`. Inside a forced
    /// region beside balanced moves, the clamp to the hard limit gives the forced state.
    pub fn next_range(&self, e: f64, capacity: f64) -> (f64, f64) {
        if self.pieces.is_empty() {
            let next = self.forced.as_ref().map_or(e, |f| f.next(e));
            return (next, next);
        }
        let from = self
            .pieces
            .iter()
            .map(|p| p.from)
            .fold(f64::INFINITY, f64::min);
        let to = self
            .pieces
            .iter()
            .map(|p| p.to)
            .fold(f64::NEG_INFINITY, f64::max);
        (
            (e + from).clamp(0.0, capacity),
            (e + to).clamp(0.0, capacity),
        )
    }
}
