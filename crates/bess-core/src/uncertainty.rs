//! Seeded multiplicative noise and the entropy feature (SPEC §2).

use rand::Rng;
use rand_distr::{Beta, Distribution as _, Exp, StandardNormal, Uniform};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The paper's 10 % envelope (Sections III-A and V-C).
pub const DEFAULT_ENVELOPE: f64 = 0.10;
/// Bins of the entropy histogram (paper eq. (15)).
pub const ENTROPY_BINS: usize = 10;
/// The paper's stated log-normal shift (a preset; the default centres the noise instead).
pub const PAPER_LOGNORMAL_SHIFT: f64 = 1.10;

/// The four uncertain variables, in the order noise is drawn and features are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Variable {
    Demand = 0,
    Pv = 1,
    Tariff = 2,
    BatteryCost = 3,
}

impl Variable {
    pub const ALL: [Variable; 4] = [
        Variable::Demand,
        Variable::Pv,
        Variable::Tariff,
        Variable::BatteryCost,
    ];

    /// Demand and PV are powers and never negative once realised; prices may be.
    pub fn non_negative(self) -> bool {
        matches!(self, Variable::Demand | Variable::Pv)
    }
}

/// Shape of `xi` in `x~ = x (1 + xi)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Distribution {
    /// No noise: the realised day is the nominal one.
    None,
    /// U(-s, s).
    #[default]
    Uniform,
    /// N(0, s), the paper's "Gauss".
    Normal,
    /// Exp(scale s) - s: zero mean, skewed up.
    Exponential,
    /// LN(0, s) - exp(s^2 / 2): zero mean.
    Lognormal,
    /// LN(0, s) - 1.10: the paper's stated shift, biased about -5 % at s = 0.1.
    LognormalPaper,
    /// (Beta(2, 2) - 0.5) * 2s: bounded by +-s.
    Beta,
}

impl Distribution {
    /// The five distributions of the paper (plus none and the preset are extra).
    pub const PAPER_FIVE: [Distribution; 5] = [
        Distribution::Uniform,
        Distribution::Normal,
        Distribution::Exponential,
        Distribution::Lognormal,
        Distribution::Beta,
    ];
    pub const ALL: [Distribution; 7] = [
        Distribution::None,
        Distribution::Uniform,
        Distribution::Normal,
        Distribution::Exponential,
        Distribution::Lognormal,
        Distribution::LognormalPaper,
        Distribution::Beta,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Distribution::None => "none",
            Distribution::Uniform => "uniform",
            Distribution::Normal => "normal",
            Distribution::Exponential => "exponential",
            Distribution::Lognormal => "lognormal",
            Distribution::LognormalPaper => "lognormal-paper",
            Distribution::Beta => "beta",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        let name = name.to_ascii_lowercase();
        let name = if name == "gauss" {
            "normal"
        } else {
            name.as_str()
        };
        Self::ALL.into_iter().find(|d| d.name() == name)
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum NoiseError {
    #[error("invalid envelope = {0}: must be a finite number in [0, 1]")]
    BadEnvelope(f64),
}

/// A distribution with its envelope `s` (the paper's 0.10), ready to draw from.
/// Serialised as its two parameters; deserialising validates them and rebuilds the sampler.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "NoiseSpec", into = "NoiseSpec")]
pub struct NoiseModel {
    distribution: Distribution,
    envelope: f64,
    sampler: Sampler,
}

/// The serialised form of a `NoiseModel`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSpec {
    pub distribution: Distribution,
    #[serde(default = "default_envelope")]
    pub envelope: f64,
}

fn default_envelope() -> f64 {
    DEFAULT_ENVELOPE
}

impl TryFrom<NoiseSpec> for NoiseModel {
    type Error = NoiseError;
    fn try_from(spec: NoiseSpec) -> Result<Self, NoiseError> {
        NoiseModel::new(spec.distribution, spec.envelope)
    }
}

impl From<NoiseModel> for NoiseSpec {
    fn from(model: NoiseModel) -> Self {
        NoiseSpec {
            distribution: model.distribution,
            envelope: model.envelope,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
enum Sampler {
    #[default]
    Zero,
    Uniform(Uniform<f64>),
    Normal {
        sigma: f64,
    },
    Exponential {
        exp: Exp<f64>,
        shift: f64,
    },
    Lognormal {
        sigma: f64,
        shift: f64,
    },
    Beta {
        beta: Beta<f64>,
        scale: f64,
    },
}

impl NoiseModel {
    pub fn new(distribution: Distribution, envelope: f64) -> Result<Self, NoiseError> {
        if !(envelope.is_finite() && (0.0..=1.0).contains(&envelope)) {
            return Err(NoiseError::BadEnvelope(envelope));
        }
        let s = envelope;
        let sampler = match distribution {
            _ if s == 0.0 => Sampler::Zero,
            Distribution::None => Sampler::Zero,
            Distribution::Uniform => {
                Sampler::Uniform(Uniform::new_inclusive(-s, s).expect("s > 0 is finite"))
            }
            Distribution::Normal => Sampler::Normal { sigma: s },
            Distribution::Exponential => Sampler::Exponential {
                exp: Exp::new(1.0 / s).expect("s > 0"),
                shift: s,
            },
            Distribution::Lognormal => Sampler::Lognormal {
                sigma: s,
                shift: libm::exp(s * s / 2.0),
            },
            Distribution::LognormalPaper => Sampler::Lognormal {
                sigma: s,
                shift: PAPER_LOGNORMAL_SHIFT,
            },
            Distribution::Beta => Sampler::Beta {
                beta: Beta::new(2.0, 2.0).expect("valid shape"),
                scale: 2.0 * s,
            },
        };
        Ok(Self {
            distribution,
            envelope,
            sampler,
        })
    }

    pub fn distribution(&self) -> Distribution {
        self.distribution
    }

    pub fn envelope(&self) -> f64 {
        self.envelope
    }

    /// One draw of `xi`.
    #[inline]
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        match self.sampler {
            Sampler::Zero => 0.0,
            Sampler::Uniform(u) => u.sample(rng),
            Sampler::Normal { sigma } => {
                let z: f64 = StandardNormal.sample(rng);
                sigma * z
            }
            Sampler::Exponential { exp, shift } => exp.sample(rng) - shift,
            // exp through libm, not the platform's libm, so native and wasm agree bit for bit.
            Sampler::Lognormal { sigma, shift } => {
                let z: f64 = StandardNormal.sample(rng);
                libm::exp(sigma * z) - shift
            }
            Sampler::Beta { beta, scale } => (beta.sample(rng) - 0.5) * scale,
        }
    }

    /// Mean and standard deviation of `xi`, in closed form (used by tests and the page).
    pub fn moments(&self) -> (f64, f64) {
        let s = self.envelope;
        match self.sampler {
            Sampler::Zero => (0.0, 0.0),
            Sampler::Uniform(_) => (0.0, s / 3f64.sqrt()),
            Sampler::Normal { .. } => (0.0, s),
            Sampler::Exponential { .. } => (0.0, s),
            Sampler::Lognormal { sigma, shift } => {
                let mean = libm::exp(sigma * sigma / 2.0);
                (
                    mean - shift,
                    ((libm::exp(sigma * sigma) - 1.0) * libm::exp(sigma * sigma)).sqrt(),
                )
            }
            // Beta(2, 2) has variance 1/20.
            Sampler::Beta { scale, .. } => (0.0, scale * (1.0f64 / 20.0).sqrt()),
        }
    }
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self::new(Distribution::default(), DEFAULT_ENVELOPE).expect("default envelope is valid")
    }
}

/// Shannon entropy (bits) of `samples` in `ENTROPY_BINS` equal-width bins spanning their
/// min..max (paper eq. (15)). A constant series (no noise) has entropy 0.
pub fn entropy_bits(samples: &[f64]) -> f64 {
    let (min, max) = samples
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    // A constant series (or one holding NaN) has no spread to bin.
    if samples.is_empty() || max.is_nan() || min.is_nan() || max <= min {
        return 0.0;
    }
    let width = (max - min) / ENTROPY_BINS as f64;
    let mut counts = [0usize; ENTROPY_BINS];
    for &x in samples {
        // The maximum falls in the last bin, as numpy.histogram does.
        let bin = (((x - min) / width) as usize).min(ENTROPY_BINS - 1);
        counts[bin] += 1;
    }
    let n = samples.len() as f64;
    -counts
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| c as f64 / n)
        .map(|p| p * libm::log2(p))
        .sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn samples_match_stated_moments() {
        const N: usize = 200_000;
        for distribution in Distribution::ALL {
            let noise = NoiseModel::new(distribution, DEFAULT_ENVELOPE).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(42);
            let draws: Vec<f64> = (0..N).map(|_| noise.draw(&mut rng)).collect();
            let mean = draws.iter().sum::<f64>() / N as f64;
            let sd =
                (draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (N - 1) as f64).sqrt();
            let (want_mean, want_sd) = noise.moments();
            // Standard error of the mean is sd / sqrt(N) ~ 2.2e-4; allow 5 of them.
            assert!(
                (mean - want_mean).abs() < 5.0 * want_sd.max(1e-12) / (N as f64).sqrt() + 1e-12,
                "{distribution:?}: mean {mean} vs {want_mean}"
            );
            assert!(
                (sd - want_sd).abs() < 0.01 * want_sd + 1e-12,
                "{distribution:?}: sd {sd} vs {want_sd}"
            );
        }
    }

    #[test]
    fn bounded_distributions_stay_in_their_envelope() {
        for distribution in [Distribution::Uniform, Distribution::Beta] {
            let noise = NoiseModel::new(distribution, 0.1).unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            assert!(
                (0..50_000)
                    .map(|_| noise.draw(&mut rng))
                    .all(|x| (-0.1..=0.1).contains(&x))
            );
        }
        let noise = NoiseModel::new(Distribution::Exponential, 0.1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        assert!((0..50_000).map(|_| noise.draw(&mut rng)).all(|x| x >= -0.1));
    }

    #[test]
    fn paper_lognormal_preset_is_biased_as_stated() {
        let noise = NoiseModel::new(Distribution::LognormalPaper, 0.1).unwrap();
        let (mean, _) = noise.moments();
        assert!((mean - (libm::exp(0.005) - 1.10)).abs() < 1e-15);
    }

    #[test]
    fn entropy_of_known_histograms() {
        // One sample per bin: uniform over 10 bins is log2(10) exactly.
        let even: Vec<f64> = (0..10).map(|i| i as f64 + 0.5).collect();
        assert_eq!(entropy_bits(&even), libm::log2(10.0));
        // Two equal halves at the extremes: 1 bit.
        assert_eq!(entropy_bits(&[0.0, 0.0, 1.0, 1.0]), 1.0);
        assert_eq!(entropy_bits(&[0.3; 48]), 0.0);
        assert_eq!(entropy_bits(&[]), 0.0);
    }

    #[test]
    fn envelope_is_validated() {
        assert!(matches!(
            NoiseModel::new(Distribution::Normal, f64::NAN),
            Err(NoiseError::BadEnvelope(_))
        ));
        assert!(NoiseModel::new(Distribution::Normal, -0.1).is_err());
        assert!(NoiseModel::new(Distribution::Normal, 1.5).is_err());
        assert_eq!(Distribution::from_name("Gauss"), Some(Distribution::Normal));
        assert_eq!(
            Distribution::from_name("lognormal-paper"),
            Some(Distribution::LognormalPaper)
        );
    }
}
