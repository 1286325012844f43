//! The forecast part of observation mode "forecast" (SPEC §3): what an operator knows at
//! interval `t` — the day-ahead forecast of the rest of the day — in a fixed-size encoding, so
//! one network reads a day of any tariff.
//!
//! Layout, appended to the "unc" observation:
//! - the share of the day left, `(T - t) / T`;
//! - the forecast tariff, then the forecast net demand (demand less PV), each in slots from
//!   the start of interval `t` on, cut as `ForecastSlots` says: by default 8 half-hours (the
//!   next 4 hours, where timing matters most), then 10 blocks of 2 hours (the next 20); or 48
//!   half-hours. Either way 24 hours, whatever the day's resolution. A slot holds the mean of
//!   the intervals starting in it, 0 past the day's end (the time left says where that is);
//! - four summaries of the rest of the day's tariff: its minimum, maximum and mean, and the
//!   share of the remaining intervals cheaper than the current one (the price rule's
//!   percentile, which the network would otherwise have to learn to compute);
//! - optionally (`EnvConfig::forecast_price_curve`) the rest of the day's price curve: the
//!   price of the cheapest and of the dearest 0.5, 1, 1.5, 2, 3, 4, 6, 8 and 12 hours still to
//!   come (`encode_price_curve` says why).
//!
//! Prices enter as `asinh(10 p)`: linear near zero like SPEC §3's `10 p`, logarithmic beyond,
//! so the market's cap (17.5 $/kWh, 5.9) and floor (−1, −3.0) stay in the range a network
//! trained mostly on 0–0.5 $/kWh handles. Net demand enters in MW, as the other powers.

use crate::observation::POWER_SCALE_KW;
use crate::scenario::{DAY_CSV_INTERVALS, Day};

/// The most intervals a day file holds (5-minute days).
const DAY_CSV_INTERVALS_MAX: usize = DAY_CSV_INTERVALS[DAY_CSV_INTERVALS.len() - 1];
use serde::{Deserialize, Serialize};

/// How the forecast part cuts the next 24 hours into slots.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ForecastSlots {
    /// 8 half-hours, then 10 blocks of 2 hours (18 slots): what the first calendar policies
    /// read. Beyond four hours a block's mean blurs the hour of a price spike.
    #[default]
    Blocks,
    /// 48 half-hours (48 slots): every interval of a half-hourly day on its own, so the
    /// network sees what the optimum it imitates sees, at 60 inputs more.
    HalfHours,
}

const HALF_HOUR: f64 = 0.5;
const BLOCK_HOURS: f64 = 2.0;

impl ForecastSlots {
    /// Half-hour slots first.
    const fn near_slots(self) -> usize {
        match self {
            ForecastSlots::Blocks => 8,
            ForecastSlots::HalfHours => 48,
        }
    }

    /// Two-hour blocks after them.
    const fn far_slots(self) -> usize {
        match self {
            ForecastSlots::Blocks => 10,
            ForecastSlots::HalfHours => 0,
        }
    }

    pub const fn slots(self) -> usize {
        self.near_slots() + self.far_slots()
    }

    /// Numbers the forecast part adds: time left, two series of slots, four summaries.
    pub const fn feature_len(self) -> usize {
        1 + 2 * self.slots() + 4
    }

    pub fn is_blocks(&self) -> bool {
        *self == ForecastSlots::Blocks
    }

    /// The slot of an interval starting `hours` after the start of interval `t`, if any.
    #[inline]
    fn slot_of(self, hours: f64) -> Option<usize> {
        let near_end = self.near_slots() as f64 * HALF_HOUR;
        // A small tolerance: interval starts are multiples of dt, up to round-off.
        let h = hours + 1e-9;
        if h < near_end {
            Some((h / HALF_HOUR) as usize)
        } else {
            let far = ((h - near_end) / BLOCK_HOURS) as usize;
            (far < self.far_slots()).then_some(self.near_slots() + far)
        }
    }

    /// The hours a slot covers, as the manifest names it.
    fn slot_name(self, s: usize) -> String {
        if s < self.near_slots() {
            format!(
                "+{:.1}h..+{:.1}h",
                s as f64 * HALF_HOUR,
                (s + 1) as f64 * HALF_HOUR
            )
        } else {
            let start =
                self.near_slots() as f64 * HALF_HOUR + (s - self.near_slots()) as f64 * BLOCK_HOURS;
            format!("+{start:.0}h..+{:.0}h", start + BLOCK_HOURS)
        }
    }
}

/// The most slots any layout has, and the longest forecast part.
pub const MAX_SLOTS: usize = ForecastSlots::HalfHours.slots();
pub const FORECAST_MAX: usize = ForecastSlots::HalfHours.feature_len() + PRICE_CURVE_LEN;

/// The box of a price feature: twice the market's floor (−1 $/kWh) to twice its cap
/// (17.5), room for noise, as `observation_bounds` takes prices.
fn price_feature_bounds() -> (f64, f64) {
    (price_feature(-2.0), price_feature(35.0))
}

/// A price as the forecast part encodes it.
#[inline]
pub fn price_feature(price: f64) -> f64 {
    libm::asinh(10.0 * price)
}

/// Write the forecast part for interval `t` of the nominal `day` into `out`
/// (`layout.feature_len()` numbers). At `t = T` (after the last step) only the time left, 0, is set.
pub fn encode(day: &Day, t: usize, layout: ForecastSlots, out: &mut [f64]) {
    debug_assert_eq!(out.len(), layout.feature_len());
    out.fill(0.0);
    let len = day.len();
    out[0] = (len - t.min(len)) as f64 / len as f64;
    if t >= len {
        return;
    }
    let slots = layout.slots();
    let (tariff, net) = out[1..1 + 2 * slots].split_at_mut(slots);
    let mut counts = [0u32; MAX_SLOTS];
    let (mut lo, mut hi, mut sum, mut cheaper) = (f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize);
    let now = day.tariff[t];
    for i in t..len {
        let price = day.tariff[i];
        if let Some(s) = layout.slot_of((i - t) as f64 * day.dt_h) {
            tariff[s] += price_feature(price);
            net[s] += day.required_kw(i) / POWER_SCALE_KW;
            counts[s] += 1;
        }
        lo = lo.min(price);
        hi = hi.max(price);
        sum += price;
        cheaper += usize::from(price < now);
    }
    for (s, &n) in counts[..slots].iter().enumerate() {
        if n > 0 {
            tariff[s] /= f64::from(n);
            net[s] /= f64::from(n);
        }
    }
    let summary = &mut out[1 + 2 * slots..];
    summary[0] = price_feature(lo);
    summary[1] = price_feature(hi);
    summary[2] = price_feature(sum / (len - t) as f64);
    summary[3] = cheaper as f64 / (len - t) as f64;
}

/// The names of the `layout.feature_len()` numbers, for the policy manifest.
pub fn names(layout: ForecastSlots) -> Vec<String> {
    let mut names = vec!["time left (T - t) / T".to_string()];
    let slots = layout.slots();
    names.extend(
        (0..slots).map(|s| format!("forecast tariff {} [asinh(10 $/kWh)]", layout.slot_name(s))),
    );
    names.extend((0..slots).map(|s| format!("forecast net demand {} [MW]", layout.slot_name(s))));
    names.extend(
        [
            "rest-of-day tariff min [asinh(10 $/kWh)]",
            "rest-of-day tariff max [asinh(10 $/kWh)]",
            "rest-of-day tariff mean [asinh(10 $/kWh)]",
            "share of the rest of the day cheaper than now",
        ]
        .map(String::from),
    );
    names
}

/// Finite bounds of each number (the observation box).
pub fn bounds(layout: ForecastSlots) -> (Vec<f64>, Vec<f64>) {
    let (price_lo, price_hi) = price_feature_bounds();
    let slots = layout.slots();
    let mut low = vec![0.0];
    let mut high = vec![1.0];
    low.extend(std::iter::repeat_n(price_lo, slots));
    high.extend(std::iter::repeat_n(price_hi, slots));
    low.extend(std::iter::repeat_n(-100.0, slots));
    high.extend(std::iter::repeat_n(100.0, slots));
    low.extend([price_lo, price_lo, price_lo, 0.0]);
    high.extend([price_hi, price_hi, price_hi, 1.0]);
    (low, high)
}

/// The forecast part's whole shape, as `EnvConfig::forecast_layout` reads it off the
/// settings: the slots, and whether the price curve follows them. The observation, its box,
/// the manifest's names and the length all go through it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ForecastLayout {
    pub slots: ForecastSlots,
    pub price_curve: bool,
}

impl ForecastLayout {
    /// Numbers the forecast part adds to the "unc" observation.
    pub const fn feature_len(self) -> usize {
        self.slots.feature_len() + if self.price_curve { PRICE_CURVE_LEN } else { 0 }
    }

    /// Write the forecast part for interval `t` of the nominal `day` into `out`
    /// (`feature_len()` numbers).
    pub fn encode(self, day: &Day, t: usize, out: &mut [f64]) {
        let (slots, curve) = out.split_at_mut(self.slots.feature_len());
        encode(day, t, self.slots, slots);
        if self.price_curve {
            encode_price_curve(day, t, curve);
        }
    }

    /// The names of the `feature_len()` numbers, for the policy manifest.
    pub fn names(self) -> Vec<String> {
        let mut names = names(self.slots);
        if self.price_curve {
            names.extend(price_curve_names());
        }
        names
    }

    /// Finite bounds of each number (the observation box).
    pub fn bounds(self) -> (Vec<f64>, Vec<f64>) {
        let (mut low, mut high) = bounds(self.slots);
        if self.price_curve {
            let (lo, hi) = price_curve_bounds();
            low.extend(lo);
            high.extend(hi);
        }
        (low, high)
    }
}

/// The rest of the day's price curve (`EnvConfig::forecast_price_curve`): the price of the
/// cheapest `h` hours still to come, and of the dearest, at these durations. A battery with
/// room for `h` hours of charging at full power would, ignoring when they come, charge in the
/// `h` cheapest hours, so the price at that rank is what the energy it takes in now displaces —
/// the threshold of the price rule with the battery's state in it. The network gets it read off
/// instead of having to sort the slots itself: a window of negative prices that exactly fills
/// the battery's room shows as "the cheapest 3.5 hours are all below zero".
/// 12 hours at full power is more than the soft window's 12 MWh of the SPEC's battery.
pub const PRICE_CURVE_HOURS: [f64; 9] = [0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0];
/// Numbers the price curve adds: the cheap side, then the dear side.
pub const PRICE_CURVE_LEN: usize = 2 * PRICE_CURVE_HOURS.len();

/// Write the price curve of the rest of `day` from interval `t` into `out`
/// (`PRICE_CURVE_LEN` numbers, `price_feature`s). A duration past what is left of the day
/// takes the last price of its side; at `t = T` everything is 0.
fn encode_price_curve(day: &Day, t: usize, out: &mut [f64]) {
    debug_assert_eq!(out.len(), PRICE_CURVE_LEN);
    out.fill(0.0);
    if t >= day.len() {
        return;
    }
    // One small sort a step, of at most a day of intervals, on the stack for the day files'
    // resolutions (a longer day, built in code, falls back to the heap). Unstable is exact
    // here: values equal under `total_cmp` are the same bits.
    let tail = &day.tariff[t..];
    let mut stack = [0.0; DAY_CSV_INTERVALS_MAX];
    let mut heap = Vec::new();
    let rest: &mut [f64] = if tail.len() <= DAY_CSV_INTERVALS_MAX {
        &mut stack[..tail.len()]
    } else {
        heap.resize(tail.len(), 0.0);
        &mut heap
    };
    rest.copy_from_slice(tail);
    rest.sort_unstable_by(f64::total_cmp);
    let (cheap, dear) = out.split_at_mut(PRICE_CURVE_HOURS.len());
    for (k, &hours) in PRICE_CURVE_HOURS.iter().enumerate() {
        // The interval at cumulative duration `hours`, counted from either end.
        let rank = ((hours / day.dt_h - 1e-9).ceil() as usize).clamp(1, rest.len()) - 1;
        cheap[k] = price_feature(rest[rank]);
        dear[k] = price_feature(rest[rest.len() - 1 - rank]);
    }
}

/// The names of the price curve's numbers, for the policy manifest.
fn price_curve_names() -> Vec<String> {
    let side = |which: &str| {
        PRICE_CURVE_HOURS.map(|h| format!("rest-of-day tariff, {which} {h} h [asinh(10 $/kWh)]"))
    };
    side("cheapest")
        .into_iter()
        .chain(side("dearest"))
        .collect()
}

/// Finite bounds of the price curve's numbers.
fn price_curve_bounds() -> (Vec<f64>, Vec<f64>) {
    let (lo, hi) = price_feature_bounds();
    (vec![lo; PRICE_CURVE_LEN], vec![hi; PRICE_CURVE_LEN])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    const BLOCKS: ForecastSlots = ForecastSlots::Blocks;
    const NEAR_SLOTS: usize = BLOCKS.near_slots();
    const SLOTS: usize = BLOCKS.slots();
    const FORECAST_LEN: usize = BLOCKS.feature_len();

    /// A day of `tariff`'s length over 24 hours: demand 2 MW, PV 0.5 MW.
    pub(crate) fn day(tariff: Vec<f64>) -> Day {
        let n = tariff.len();
        Day::new(
            24.0 / n as f64,
            vec![2000.0; n],
            vec![500.0; n],
            tariff,
            vec![0.02; n],
            "t",
        )
        .unwrap()
    }

    #[test]
    fn half_hour_slots_then_two_hour_blocks_cover_the_rest_of_the_day() {
        let tariff: Vec<f64> = (0..48).map(|i| i as f64 / 100.0).collect();
        let d = day(tariff.clone());
        let mut out = [0.0; FORECAST_LEN];
        encode(&d, 10, BLOCKS, &mut out);
        assert_eq!(out[0], 38.0 / 48.0);
        // Near slots: intervals 10..17 one by one.
        for k in 0..NEAR_SLOTS {
            assert!(
                (out[1 + k] - price_feature(tariff[10 + k])).abs() < 1e-12,
                "slot {k}"
            );
        }
        // First block: intervals 18..21, their mean feature.
        let block: f64 = (18..22).map(|i| price_feature(tariff[i])).sum::<f64>() / 4.0;
        assert!((out[1 + NEAR_SLOTS] - block).abs() < 1e-12);
        // Intervals 10..47 fill 8 half-hours and 8 blocks (38 = 8 + 30 -> 7 full blocks + 2).
        assert!(out[1 + NEAR_SLOTS + 7] != 0.0 && out[1 + NEAR_SLOTS + 8] == 0.0);
        // Net demand is 1.5 MW in every filled slot.
        assert_eq!(out[1 + SLOTS], 1.5);
        let summary = &out[1 + 2 * SLOTS..];
        assert_eq!(summary[0], price_feature(0.10));
        assert_eq!(summary[1], price_feature(0.47));
        assert_eq!(
            summary[3], 0.0,
            "the price rises all day: nothing later is cheaper"
        );
    }

    #[test]
    fn a_quarter_hourly_day_fills_the_same_hours() {
        let d48 = day(vec![0.1; 48]);
        let d96 = day(vec![0.1; 96]);
        let (mut a, mut b) = ([0.0; FORECAST_LEN], [0.0; FORECAST_LEN]);
        encode(&d48, 24, BLOCKS, &mut a);
        encode(&d96, 48, BLOCKS, &mut b);
        // Noon on either resolution sees the same rest of the day.
        for (k, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() < 1e-12, "number {k}: {x} vs {y}");
        }
    }

    #[test]
    fn after_the_last_interval_only_the_time_left_remains() {
        let d = day(vec![0.3; 48]);
        let mut out = [1.0; FORECAST_LEN];
        encode(&d, 48, BLOCKS, &mut out);
        assert!(out.iter().all(|&x| x == 0.0));
        assert_eq!(names(BLOCKS).len(), FORECAST_LEN);
        let (lo, hi) = bounds(BLOCKS);
        assert_eq!((lo.len(), hi.len()), (FORECAST_LEN, FORECAST_LEN));
    }

    #[test]
    fn half_hour_slots_hold_every_interval_of_a_half_hourly_day() {
        let layout = ForecastSlots::HalfHours;
        let tariff: Vec<f64> = (0..48).map(|i| i as f64 / 100.0).collect();
        let d = day(tariff.clone());
        let mut out = vec![0.0; layout.feature_len()];
        encode(&d, 10, layout, &mut out);
        assert_eq!(out.len(), 1 + 2 * 48 + 4);
        for k in 0..38 {
            assert!(
                (out[1 + k] - price_feature(tariff[10 + k])).abs() < 1e-12,
                "slot {k}"
            );
            assert_eq!(out[1 + 48 + k], 1.5, "net demand slot {k}");
        }
        // Past the day's end the slots are empty.
        assert!(out[1 + 38..1 + 48].iter().all(|&x| x == 0.0));
        // The summaries do not depend on the cut.
        let mut blocks = [0.0; FORECAST_LEN];
        encode(&d, 10, BLOCKS, &mut blocks);
        assert_eq!(out[1 + 96..], blocks[1 + 2 * SLOTS..]);
        assert_eq!(names(layout).len(), layout.feature_len());
        assert_eq!(
            names(layout)[1],
            "forecast tariff +0.0h..+0.5h [asinh(10 $/kWh)]"
        );
        let (lo, hi) = bounds(layout);
        assert_eq!(
            (lo.len(), hi.len()),
            (layout.feature_len(), layout.feature_len())
        );
    }

    #[test]
    fn the_price_curve_reads_the_rest_of_the_day_sorted_by_price() {
        // A day at 0.2 $/kWh with three hours at -0.5 from 10:00 and one at 3.0 at 18:00.
        let mut tariff = vec![0.2; 48];
        tariff[20..26].fill(-0.5);
        tariff[36..38].fill(3.0);
        let d = day(tariff);
        let mut out = [0.0; PRICE_CURVE_LEN];
        encode_price_curve(&d, 4, &mut out);
        let (cheap, dear) = out.split_at(PRICE_CURVE_HOURS.len());
        // Cheapest 0.5..3 h: the negative window; 4 h and beyond: the day's 0.2.
        assert_eq!(&cheap[..5], &[price_feature(-0.5); 5]);
        assert_eq!(&cheap[5..], &[price_feature(0.2); 4]);
        // Dearest 0.5 and 1 h: the spike; then 0.2.
        assert_eq!(&dear[..2], &[price_feature(3.0); 2]);
        assert_eq!(dear[2], price_feature(0.2));
        // After the window has passed, the cheapest hour is the 0.2 of the rest.
        encode_price_curve(&d, 26, &mut out);
        assert_eq!(out[0], price_feature(0.2));
        // 5.5 hours left: 6 h and beyond take each side's last price.
        encode_price_curve(&d, 37, &mut out);
        let (cheap, dear) = out.split_at(PRICE_CURVE_HOURS.len());
        assert_eq!(&cheap[..6], &[price_feature(0.2); 6]);
        assert_eq!(&cheap[6..], &[price_feature(3.0); 3]);
        assert_eq!(dear[0], price_feature(3.0));
        assert_eq!(&dear[6..], &[price_feature(0.2); 3]);
        encode_price_curve(&d, 48, &mut out);
        assert!(out.iter().all(|&x| x == 0.0));
        assert_eq!(price_curve_names().len(), PRICE_CURVE_LEN);
        assert_eq!(price_curve_bounds().0.len(), PRICE_CURVE_LEN);
    }

    #[test]
    fn the_price_curve_counts_hours_whatever_the_resolution() {
        let tariff48: Vec<f64> = (0..48).map(|i| (i % 7) as f64 / 10.0).collect();
        let tariff96: Vec<f64> = tariff48.iter().flat_map(|&p| [p, p]).collect();
        let (mut a, mut b) = ([0.0; PRICE_CURVE_LEN], [0.0; PRICE_CURVE_LEN]);
        encode_price_curve(&day(tariff48), 10, &mut a);
        encode_price_curve(&day(tariff96), 20, &mut b);
        assert_eq!(a, b);
    }
}
