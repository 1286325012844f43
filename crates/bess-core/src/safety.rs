//! The physics safety layer (SPEC §3, paper Section IV): clip → rescale → repair.
//!
//! Every set point, from any solver, passes through `SafetyLayer::apply` before it touches the
//! battery. Afterwards power balance holds exactly (to round-off):
//! `p_g + p_b + pv~ - curtailed = demand~ - unserved`, with `0 <= p_g <= grid_max`,
//! `|p_b| <= battery_power` and the SOC after the interval inside [0, 1].

use crate::config::SystemConfig;
use serde::{Deserialize, Serialize};

/// Below this |p_g + p_b| (kW) the paper's rescale `R / (p_g + p_b)` is not attempted.
pub const RESCALE_MIN_SUM_KW: f64 = 1e-6;
/// An imbalance this small (kW) is round-off of a balanced set point, not a correction; so is
/// a clip that moves a set point this little (a grid filled to its limit as `R - p_b` can land
/// 1e-12 kW above it).
pub const BALANCE_TOLERANCE_KW: f64 = 1e-9;

/// Which rule of the layer changed the set point (each may fire at most once per interval).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Corrections {
    /// Step 1: a bound or the SOC headroom clipped `p_g` or `p_b`.
    pub clipped: bool,
    /// Step 2: the paper's proportional rescale, with its factor `kappa`.
    pub rescale_kappa: Option<f64>,
    /// Step 3: the residual was moved onto the grid, then the battery.
    pub repaired: bool,
}

/// The last rule of the safety layer that changed an interval's set points, by name (what the
/// page and the CSV exports show per interval).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Correction {
    #[default]
    None,
    Clip,
    Rescale,
    Repair,
}

impl Corrections {
    pub fn any(&self) -> bool {
        self.clipped || self.rescale_kappa.is_some() || self.repaired
    }

    /// The last rule that fired: repair after rescale after clip (SPEC §3's order).
    pub fn last(&self) -> Correction {
        if self.repaired {
            Correction::Repair
        } else if self.rescale_kappa.is_some() {
            Correction::Rescale
        } else if self.clipped {
            Correction::Clip
        } else {
            Correction::None
        }
    }
}

/// What the layer did to one interval's set point: plain data for `info` and the page.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SafetyReport {
    /// `R = demand~ - pv~`, kW.
    pub required_kw: f64,
    /// The set point as proposed, kW.
    pub proposed_grid_kw: f64,
    pub proposed_battery_kw: f64,
    /// After step 1, kW.
    pub clipped_grid_kw: f64,
    pub clipped_battery_kw: f64,
    /// What was executed, kW.
    pub grid_kw: f64,
    pub battery_kw: f64,
    /// PV that could not be used (surplus neither the grid nor the battery could take), kW.
    pub curtailed_kw: f64,
    /// Demand that could not be served, kW.
    pub unserved_kw: f64,
    pub corrections: Corrections,
}

/// Stateless: the limits come from `SystemConfig`, the state from the caller.
#[derive(Clone, Copy, Debug)]
pub struct SafetyLayer<'a> {
    pub config: &'a SystemConfig,
}

impl<'a> SafetyLayer<'a> {
    pub fn new(config: &'a SystemConfig) -> Self {
        Self { config }
    }

    /// Apply the three steps to a proposed `(p_g, p_b)` (kW, finite) for an interval of `dt_h`
    /// hours starting at `soc`, with realised `demand_kw` and `pv_kw`.
    #[inline]
    pub fn apply(
        &self,
        soc: f64,
        dt_h: f64,
        demand_kw: f64,
        pv_kw: f64,
        grid_kw: f64,
        battery_kw: f64,
    ) -> SafetyReport {
        let c = self.config;
        let required = demand_kw - pv_kw;
        let discharge_max = c.max_discharge_kw(soc, dt_h);
        let charge_max = c.max_charge_kw(soc, dt_h);

        // Step 1: clip to the power bounds and to what the hard SOC limits allow.
        let g1 = grid_kw.clamp(0.0, c.grid_max_kw);
        let b1 = battery_kw.clamp(-charge_max, discharge_max);
        // The clipped values are always executed; only a clip of more than round-off is one
        // the layer reports.
        let mut corrections = Corrections {
            clipped: (g1 - grid_kw).abs() > BALANCE_TOLERANCE_KW
                || (b1 - battery_kw).abs() > BALANCE_TOLERANCE_KW,
            ..Corrections::default()
        };
        let mut report = SafetyReport {
            required_kw: required,
            proposed_grid_kw: grid_kw,
            proposed_battery_kw: battery_kw,
            clipped_grid_kw: g1,
            clipped_battery_kw: b1,
            grid_kw: g1,
            battery_kw: b1,
            ..SafetyReport::default()
        };
        let sum = g1 + b1;
        if (required - sum).abs() <= BALANCE_TOLERANCE_KW {
            report.corrections = corrections;
            return report;
        }

        // Step 2: the paper's proportional rescale, kept only where it stays within step 1's bounds.
        if sum.abs() > RESCALE_MIN_SUM_KW {
            let kappa = required / sum;
            let (g2, b2) = (kappa * g1, kappa * b1);
            if (0.0..=c.grid_max_kw).contains(&g2) && (-charge_max..=discharge_max).contains(&b2) {
                corrections.rescale_kappa = Some(kappa);
                report.grid_kw = g2;
                report.battery_kw = b2;
                report.corrections = corrections;
                return report;
            }
        }

        // Step 3: residual onto the grid, then the battery; what is left is curtailed or unserved.
        corrections.repaired = true;
        let mut residual = required - sum;
        let g3 = (g1 + residual).clamp(0.0, c.grid_max_kw);
        residual -= g3 - g1;
        let b3 = (b1 + residual).clamp(-charge_max, discharge_max);
        residual -= b3 - b1;
        report.grid_kw = g3;
        report.battery_kw = b3;
        if residual > 0.0 {
            report.unserved_kw = residual;
        } else {
            report.curtailed_kw = -residual;
        }
        report.corrections = corrections;
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer_apply(soc: f64, demand: f64, pv: f64, g: f64, b: f64) -> SafetyReport {
        let c = SystemConfig::default();
        SafetyLayer::new(&c).apply(soc, 0.5, demand, pv, g, b)
    }

    #[test]
    fn balanced_in_bounds_set_point_passes_untouched() {
        let r = layer_apply(0.5, 2000.0, 500.0, 1000.0, 500.0);
        assert!(!r.corrections.any());
        assert_eq!((r.grid_kw, r.battery_kw), (1000.0, 500.0));
    }

    #[test]
    fn paper_rescale_applies_when_feasible() {
        // R = 1500, proposed sum 3000: kappa = 0.5.
        let r = layer_apply(0.5, 2000.0, 500.0, 2000.0, 1000.0);
        assert_eq!(r.corrections.rescale_kappa, Some(0.5));
        assert_eq!((r.grid_kw, r.battery_kw), (1000.0, 500.0));
    }

    #[test]
    fn pv_surplus_is_charged_then_curtailed_never_exported() {
        // R = -1500 with the battery idle: the paper's rule would need p_g < 0.
        let r = layer_apply(0.5, 500.0, 2000.0, 0.0, 0.0);
        assert!(r.corrections.repaired);
        assert_eq!(r.grid_kw, 0.0);
        assert_eq!(r.battery_kw, -1000.0);
        assert_eq!(r.curtailed_kw, 500.0);
    }

    #[test]
    fn empty_battery_cannot_discharge_and_shortfall_goes_to_grid() {
        let r = layer_apply(0.0, 3000.0, 0.0, 2000.0, 1000.0);
        assert!(r.corrections.clipped);
        assert_eq!(r.clipped_battery_kw, 0.0);
        assert_eq!(r.grid_kw, 3000.0);
        assert_eq!(r.unserved_kw, 0.0);
    }

    #[test]
    fn a_round_off_clip_is_executed_but_not_reported() {
        // R - p_b lands a hair above the grid limit: the limit is what runs, and it is no
        // correction. A real excess over the limit still is one.
        let hair = layer_apply(0.5, 6000.0, 0.0, 5000.0 + 1e-12, 1000.0);
        assert!(!hair.corrections.any(), "{hair:?}");
        assert_eq!(hair.grid_kw, 5000.0);
        let real = layer_apply(0.5, 6000.0, 0.0, 5000.0 + 1e-6, 1000.0);
        assert!(real.corrections.clipped);
        assert_eq!(real.grid_kw, 5000.0);
        let below = layer_apply(0.5, 6000.0, 0.0, 5000.0, 1000.0 + 1e-12);
        assert!(!below.corrections.any(), "{below:?}");
        assert_eq!(below.battery_kw, 1000.0);
    }

    #[test]
    fn demand_beyond_grid_and_battery_is_unserved() {
        let r = layer_apply(0.5, 7000.0, 0.0, 5000.0, 1000.0);
        assert!(r.corrections.repaired);
        assert_eq!(r.unserved_kw, 1000.0);
    }
}
