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
        let per_hour = 1.0 / day.dt_h;
        // A window of `hours` starting at a random interval, as the intervals it covers.
        let window = |rng: &mut R, min_h: f64, max_h: f64| {
            let len = ((rng.random_range(min_h..=max_h) * per_hour).round() as usize).clamp(1, n);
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
                let height = rng.random_range(0.5..15.0);
                let w = window(rng, 0.5, 3.0);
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

/// How often each family is drawn for a training day: `real_share` of days keep their AEMO
/// tariff, the rest spread evenly over the generated families.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TariffVariety {
    pub real_share: f64,
}

impl TariffVariety {
    /// Only real tariffs.
    pub const NONE: TariffVariety = TariffVariety { real_share: 1.0 };

    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> TariffFamily {
        if rng.random_range(0.0..1.0) < self.real_share {
            return TariffFamily::Real;
        }
        let generated = &TariffFamily::ALL[1..];
        generated[rng.random_range(0..generated.len())]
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
        let variety = TariffVariety { real_share: 0.4 };
        let real = (0..10_000)
            .filter(|_| variety.draw(&mut rng) == TariffFamily::Real)
            .count();
        assert!((3700..4300).contains(&real), "{real}");
        assert!((0..100).all(|_| TariffVariety::NONE.draw(&mut rng) == TariffFamily::Real));
    }
}
