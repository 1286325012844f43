//! Tariff variety: families of tariffs laid over a real day's forecast, so a policy trained
//! across the calendar has seen the kinds a teacher draws or a retailer offers, and the
//! evaluation can score each family on held-out days.
//!
//! Every family replaces or reshapes the forecast (nominal) tariff only; demand, PV and the
//! battery's wear cost stay the day's, and the noise of SPEC §2 is drawn on top as usual.

use crate::scenario::Day;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// One kind of tariff (`TariffFamily::ALL` in the order the report lists them).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TariffFamily {
    /// The day's AEMO tariff as it is.
    Real,
    /// One price all day, anywhere from slightly negative to dear.
    Flat,
    /// Off-peak and peak, the peak a window of 2–6 hours starting at a random hour.
    TwoLevel,
    /// Off-peak, shoulder and peak (retail time-of-use).
    ThreeLevel,
    /// The real tariff with a spike of 0.5–15 $/kWh for 0.5–3 hours at a random hour.
    Spike,
    /// The real tariff with 1–6 hours of negative prices (down to the market floor).
    Negative,
    /// The real tariff scaled by 0.3–3 and shifted by −0.1 to 0.2 $/kWh.
    Scaled,
}

impl TariffFamily {
    pub const ALL: [TariffFamily; 7] = [
        TariffFamily::Real,
        TariffFamily::Flat,
        TariffFamily::TwoLevel,
        TariffFamily::ThreeLevel,
        TariffFamily::Spike,
        TariffFamily::Negative,
        TariffFamily::Scaled,
    ];

    pub fn name(self) -> &'static str {
        match self {
            TariffFamily::Real => "real",
            TariffFamily::Flat => "flat",
            TariffFamily::TwoLevel => "two-level",
            TariffFamily::ThreeLevel => "three-level",
            TariffFamily::Spike => "spike",
            TariffFamily::Negative => "negative",
            TariffFamily::Scaled => "scaled",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// Lay a tariff of this family over `day`'s forecast, drawn from its own stream `seed`
    /// (how the evaluation and the training's validation days draw theirs).
    pub fn apply_seeded(self, day: &mut Day, seed: u64) {
        use rand::SeedableRng;
        self.apply(day, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
    }

    /// Lay a tariff of this family, drawn from `rng`, over `day`'s forecast.
    pub fn apply<R: Rng + ?Sized>(self, day: &mut Day, rng: &mut R) {
        let n = day.len();
        // A window of `hours` starting at a random interval, as the intervals it covers.
        let window = |rng: &mut R, min_h: f64, max_h: f64| {
            let len = window_len(rng, day, min_h, max_h);
            let start = rng.random_range(0..=n - len);
            start..start + len
        };
        match self {
            TariffFamily::Real => {}
            TariffFamily::Flat => day.tariff.fill(rng.random_range(-0.05..0.6)),
            TariffFamily::TwoLevel => {
                let off = rng.random_range(0.0..0.25);
                let peak = off + rng.random_range(0.05..0.6);
                let w = window(rng, 2.0, 6.0);
                day.tariff.fill(off);
                day.tariff[w].fill(peak);
            }
            TariffFamily::ThreeLevel => {
                let off = rng.random_range(0.0..0.2);
                let shoulder = off + rng.random_range(0.02..0.2);
                let peak = shoulder + rng.random_range(0.05..0.5);
                let wide = window(rng, 8.0, 16.0);
                let inner_len = (wide.len() / 3).max(1);
                let inner_start = rng.random_range(wide.start..=wide.end - inner_len);
                day.tariff.fill(off);
                day.tariff[wide].fill(shoulder);
                day.tariff[inner_start..inner_start + inner_len].fill(peak);
            }
            TariffFamily::Spike => {
                let height = rng.random_range(SPIKE_PRICES);
                let w = window(rng, SPIKE_HOURS.0, SPIKE_HOURS.1);
                day.tariff[w].fill(height);
            }
            TariffFamily::Negative => {
                let price = rng.random_range(-1.0..-0.01);
                let w = window(rng, 1.0, 6.0);
                day.tariff[w].fill(price);
            }
            TariffFamily::Scaled => {
                let (a, b) = (rng.random_range(0.3..3.0), rng.random_range(-0.1..0.2));
                day.tariff.iter_mut().for_each(|p| *p = a * *p + b);
            }
        }
    }
}

/// A spike lasts 0.5–3 hours, at 0.5–15 $/kWh.
const SPIKE_HOURS: (f64, f64) = (0.5, 3.0);
const SPIKE_PRICES: std::ops::Range<f64> = 0.5..15.0;

/// A window's length in intervals, `min_h..=max_h` hours drawn from `rng`, at least one.
fn window_len<R: Rng + ?Sized>(rng: &mut R, day: &Day, min_h: f64, max_h: f64) -> usize {
    let per_hour = 1.0 / day.dt_h;
    ((rng.random_range(min_h..=max_h) * per_hour).round() as usize).clamp(1, day.len())
}

/// A spike of the family's heights and lengths whose window ends with the day, where the end
/// target binds and no hour is left to recharge after it (a uniform start ends there on about
/// 1 in 45 spike days).
fn lay_spike_ending_at_midnight<R: Rng + ?Sized>(day: &mut Day, rng: &mut R) {
    let n = day.len();
    let height = rng.random_range(SPIKE_PRICES);
    let len = window_len(rng, day, SPIKE_HOURS.0, SPIKE_HOURS.1);
    day.tariff[n - len..].fill(height);
}

/// How often each family is drawn for a training day: `real_share` of days keep their AEMO
/// tariff, the rest go to the generated families in proportion to `generated_weights` (in the
/// order of `TariffFamily::ALL[1..]`; equal unless a recipe weighs one family up).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TariffVariety {
    pub real_share: f64,
    #[serde(default = "equal_weights")]
    pub generated_weights: [f64; GENERATED],
    /// The share of spike days whose spike ends at midnight (training only: the evaluation's
    /// families draw every spike with a uniform start). 0 draws nothing more from the stream.
    #[serde(default)]
    pub late_spike_share: f64,
}

/// The number of generated families (every family but `Real`).
pub const GENERATED: usize = TariffFamily::ALL.len() - 1;

const fn equal_weights() -> [f64; GENERATED] {
    [1.0; GENERATED]
}

impl TariffVariety {
    /// Only real tariffs.
    pub const NONE: TariffVariety = TariffVariety::with_real_share(1.0);

    /// `real_share` real days, the generated families alike.
    pub const fn with_real_share(real_share: f64) -> Self {
        TariffVariety {
            real_share,
            generated_weights: equal_weights(),
            late_spike_share: 0.0,
        }
    }

    /// Let `share` of the spike days end their spike at midnight.
    pub fn end_spikes_at_midnight(&mut self, share: f64) -> Result<(), String> {
        if !(0.0..=1.0).contains(&share) {
            return Err(format!(
                "the share of spikes ending at midnight must be within 0..=1, not {share}"
            ));
        }
        self.late_spike_share = share;
        Ok(())
    }

    /// Draw a family and lay a tariff of it over `day`, as a training day's reset does.
    pub fn lay<R: Rng + ?Sized>(&self, day: &mut Day, rng: &mut R) -> TariffFamily {
        let family = self.draw(rng);
        let late = family == TariffFamily::Spike
            && self.late_spike_share > 0.0
            && rng.random_range(0.0..1.0) < self.late_spike_share;
        if late {
            lay_spike_ending_at_midnight(day, rng);
        } else {
            family.apply(day, rng);
        }
        family
    }

    /// Give the generated `family` relative weight `weight` (1 for every family by default).
    pub fn weigh(&mut self, family: TariffFamily, weight: f64) -> Result<(), String> {
        let i = TariffFamily::ALL[1..]
            .iter()
            .position(|&f| f == family)
            .ok_or_else(|| format!("`{}` is not a generated family", family.name()))?;
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(format!(
                "the weight of `{}` must be ≥ 0, not {weight}",
                family.name()
            ));
        }
        let mut weights = self.generated_weights;
        weights[i] = weight;
        if weights.iter().sum::<f64>() <= 0.0 {
            return Err("the generated families' weights are all 0".to_string());
        }
        self.generated_weights = weights;
        Ok(())
    }

    /// Every generated family at weight 1, as before weights existed.
    pub fn has_equal_weights(&self) -> bool {
        self.generated_weights == equal_weights()
    }

    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> TariffFamily {
        if rng.random_range(0.0..1.0) < self.real_share {
            return TariffFamily::Real;
        }
        let generated = &TariffFamily::ALL[1..];
        if self.has_equal_weights() {
            // One integer draw, as before the weights existed: equal weights keep every
            // recorded training's stream, and so its weights, unchanged.
            return generated[rng.random_range(0..generated.len())];
        }
        let total: f64 = self.generated_weights.iter().sum();
        let mut u = rng.random_range(0.0..total);
        for (&family, &w) in generated.iter().zip(&self.generated_weights) {
            if u < w {
                return family;
            }
            u -= w;
        }
        // Round-off past the last positive weight: that family.
        let last = self.generated_weights.iter().rposition(|&w| w > 0.0);
        generated[last.unwrap_or(GENERATED - 1)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn day() -> Day {
        let tariff = (0..48).map(|i| 0.05 + i as f64 / 400.0).collect();
        Day::new(
            0.5,
            vec![2000.0; 48],
            vec![0.0; 48],
            tariff,
            vec![0.02; 48],
            "t",
        )
        .unwrap()
    }

    #[test]
    fn every_family_gives_a_valid_day_of_its_shape() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for family in TariffFamily::ALL {
            for _ in 0..50 {
                let mut d = day();
                family.apply(&mut d, &mut rng);
                d.validate("generated").unwrap();
                let distinct = {
                    let mut v: Vec<u64> = d.tariff.iter().map(|p| p.to_bits()).collect();
                    v.sort_unstable();
                    v.dedup();
                    v.len()
                };
                match family {
                    TariffFamily::Flat => assert_eq!(distinct, 1),
                    TariffFamily::TwoLevel => assert!(distinct <= 2),
                    TariffFamily::ThreeLevel => assert!(distinct <= 3),
                    TariffFamily::Spike => assert!(d.tariff.iter().any(|&p| p >= 0.5)),
                    TariffFamily::Negative => assert!(d.tariff.iter().any(|&p| p < 0.0)),
                    TariffFamily::Real => assert_eq!(d, day()),
                    TariffFamily::Scaled => assert_eq!(distinct, 48),
                }
                assert_eq!(
                    (d.demand_kw.clone(), d.battery_cost.clone()),
                    (day().demand_kw, day().battery_cost)
                );
            }
            assert_eq!(TariffFamily::from_name(family.name()), Some(family));
        }
    }

    #[test]
    fn the_variety_draws_real_days_at_its_share() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let variety = TariffVariety::with_real_share(0.4);
        let real = (0..10_000)
            .filter(|_| variety.draw(&mut rng) == TariffFamily::Real)
            .count();
        assert!((3700..4300).contains(&real), "{real}");
        assert!((0..100).all(|_| TariffVariety::NONE.draw(&mut rng) == TariffFamily::Real));
    }

    #[test]
    fn a_weighted_family_is_drawn_at_its_share_and_a_zero_weight_never() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut variety = TariffVariety::with_real_share(0.0);
        variety.weigh(TariffFamily::Negative, 5.0).unwrap();
        variety.weigh(TariffFamily::Flat, 0.0).unwrap();
        // Weights 0, 1, 1, 1, 5, 1 of 9: negative 5/9 of draws, flat none.
        let draws: Vec<TariffFamily> = (0..9_000).map(|_| variety.draw(&mut rng)).collect();
        let count = |f| draws.iter().filter(|&&d| d == f).count();
        assert!((4700..5300).contains(&count(TariffFamily::Negative)));
        assert_eq!(count(TariffFamily::Flat), 0);
        assert!((800..1200).contains(&count(TariffFamily::Spike)));
        assert_eq!(count(TariffFamily::Real), 0);
    }

    #[test]
    fn equal_weights_draw_the_stream_the_recorded_trainings_drew() {
        // The recorded recipes (weights all 1) must draw what they drew before weights existed:
        // one uniform draw for the share, one integer draw for the family.
        let variety = TariffVariety::with_real_share(0.6);
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(6), ChaCha8Rng::seed_from_u64(6));
        for _ in 0..1000 {
            let old = if b.random_range(0.0..1.0) < 0.6 {
                TariffFamily::Real
            } else {
                TariffFamily::ALL[1..][b.random_range(0..GENERATED)]
            };
            assert_eq!(variety.draw(&mut a), old);
        }
    }

    #[test]
    fn a_late_spike_share_ends_that_share_of_spikes_at_midnight_and_0_changes_no_draw() {
        let mut only_spikes = TariffVariety::with_real_share(0.0);
        for f in &TariffFamily::ALL[1..] {
            only_spikes
                .weigh(*f, if *f == TariffFamily::Spike { 1.0 } else { 0.0 })
                .unwrap();
        }
        let ends_at_midnight = |variety: &TariffVariety, seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..2_000)
                .filter(|_| {
                    let mut d = day();
                    assert_eq!(variety.lay(&mut d, &mut rng), TariffFamily::Spike);
                    d.validate("late spike").unwrap();
                    d.tariff[47] != day().tariff[47]
                })
                .count()
        };
        let uniform = ends_at_midnight(&only_spikes, 7);
        assert!((10..90).contains(&uniform), "{uniform}");
        let mut late = only_spikes;
        late.end_spikes_at_midnight(0.5).unwrap();
        let count = ends_at_midnight(&late, 7);
        assert!((950..1_100).contains(&count), "{count}");
        late.end_spikes_at_midnight(1.0).unwrap();
        assert_eq!(ends_at_midnight(&late, 8), 2_000);
        assert!(
            late.end_spikes_at_midnight(1.5)
                .unwrap_err()
                .contains("0..=1")
        );

        // Share 0 lays what the family's own `apply` lays, from the same stream.
        let variety = TariffVariety::with_real_share(0.6);
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        for _ in 0..500 {
            let (mut da, mut db) = (day(), day());
            variety.lay(&mut da, &mut a);
            variety.draw(&mut b).apply(&mut db, &mut b);
            assert_eq!(da, db);
        }
    }

    #[test]
    fn bad_weights_are_refused_by_name() {
        let mut variety = TariffVariety::with_real_share(0.6);
        let err = variety.weigh(TariffFamily::Real, 2.0).unwrap_err();
        assert!(err.contains("`real` is not a generated family"), "{err}");
        let err = variety.weigh(TariffFamily::Spike, f64::NAN).unwrap_err();
        assert!(err.contains("`spike` must be ≥ 0"), "{err}");
        for f in &TariffFamily::ALL[1..GENERATED] {
            variety.weigh(*f, 0.0).unwrap();
        }
        let err = variety.weigh(TariffFamily::Scaled, 0.0).unwrap_err();
        assert!(err.contains("all 0"), "{err}");
        // A refused weight leaves the variety as it was.
        assert_eq!(variety.generated_weights, [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }
}
