//! One day of the district: the nominal profile and its realised, noisy twin (SPEC §1–§2).

use crate::uncertainty::{NoiseModel, Variable, entropy_bits};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Battery wear cost `C_b`, $/kWh of throughput (SPEC §1).
pub const BATTERY_COST_PER_KWH: f64 = 0.02;
/// The header of every day CSV: the shipped profiles, `trainer scenario` exports, user days.
pub const DAY_CSV_HEADER: [&str; 5] = ["interval", "demand_kw", "pv_kw", "tariff", "battery_cost"];
/// A day covers 24 hours; `dt = 24 / T`.
pub const HOURS_PER_DAY: f64 = 24.0;

/// Per-interval series of one day. All four series have the same length `T >= 1`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Day {
    /// Interval length `dt`, hours.
    pub dt_h: f64,
    /// Underlying district demand `P_d`, kW (>= 0).
    pub demand_kw: Vec<f64>,
    /// Rooftop PV `P_pv`, kW (>= 0).
    pub pv_kw: Vec<f64>,
    /// Grid price `C_g`, $/kWh (may be negative).
    pub tariff: Vec<f64>,
    /// Battery wear cost `C_b`, $/kWh of throughput.
    pub battery_cost: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum ScenarioError {
    #[error("{source_name}: the day has no intervals")]
    Empty { source_name: String },
    #[error("{source_name}: series {series} has {got} values, expected {expected}")]
    LengthMismatch {
        source_name: String,
        series: &'static str,
        got: usize,
        expected: usize,
    },
    #[error("{source_name}: interval length dt = {dt_h} h must be positive and finite")]
    BadInterval { source_name: String, dt_h: f64 },
    #[error("{source_name}, interval {interval}: {series} = {value} {reason}")]
    BadValue {
        source_name: String,
        interval: usize,
        series: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("{source_name}, line {line}: {message}")]
    Csv {
        source_name: String,
        line: u64,
        message: String,
    },
}

/// The interval counts a day CSV may have: a whole number of intervals per hour.
pub const DAY_CSV_INTERVALS: [usize; 4] = [24, 48, 96, 288];

impl Day {
    pub fn len(&self) -> usize {
        self.demand_kw.len()
    }

    pub fn is_empty(&self) -> bool {
        self.demand_kw.is_empty()
    }

    /// Build a day and check it, so every later stage may trust its numbers.
    pub fn new(
        dt_h: f64,
        demand_kw: Vec<f64>,
        pv_kw: Vec<f64>,
        tariff: Vec<f64>,
        battery_cost: Vec<f64>,
        source_name: &str,
    ) -> Result<Self, ScenarioError> {
        let day = Self {
            dt_h,
            demand_kw,
            pv_kw,
            tariff,
            battery_cost,
        };
        day.validate(source_name)?;
        Ok(day)
    }

    pub fn validate(&self, source_name: &str) -> Result<(), ScenarioError> {
        let name = || source_name.to_string();
        let t = self.len();
        if t == 0 {
            return Err(ScenarioError::Empty {
                source_name: name(),
            });
        }
        if !(self.dt_h.is_finite() && self.dt_h > 0.0) {
            return Err(ScenarioError::BadInterval {
                source_name: name(),
                dt_h: self.dt_h,
            });
        }
        for (series, values, non_negative) in self.series() {
            if values.len() != t {
                return Err(ScenarioError::LengthMismatch {
                    source_name: name(),
                    series,
                    got: values.len(),
                    expected: t,
                });
            }
            for (interval, &value) in values.iter().enumerate() {
                let reason = if !value.is_finite() {
                    "is not a finite number"
                } else if non_negative && value < 0.0 {
                    "must not be negative"
                } else {
                    continue;
                };
                return Err(ScenarioError::BadValue {
                    source_name: name(),
                    interval,
                    series,
                    value,
                    reason,
                });
            }
        }
        Ok(())
    }

    /// `(name, values, must be non-negative)`; the tariff alone may be negative.
    fn series(&self) -> [(&'static str, &[f64], bool); 4] {
        [
            ("demand_kw", &self.demand_kw, true),
            ("pv_kw", &self.pv_kw, true),
            ("tariff", &self.tariff, false),
            ("battery_cost", &self.battery_cost, true),
        ]
    }

    /// `R = demand - pv`, the power grid and battery must supply together (kW).
    #[inline]
    pub fn required_kw(&self, t: usize) -> f64 {
        self.demand_kw[t] - self.pv_kw[t]
    }

    /// Parse a day CSV (`interval,demand_kw,pv_kw,tariff,battery_cost`, one row per interval,
    /// covering 24 hours). `source_name` is used in errors (a file name, "upload", ...).
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Self, ScenarioError> {
        let csv_err = |line: u64, message: String| ScenarioError::Csv {
            source_name: source_name.to_string(),
            line,
            message,
        };
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let headers = reader
            .headers()
            .map_err(|e| csv_err(1, e.to_string()))?
            .clone();
        if headers.iter().ne(DAY_CSV_HEADER.iter().copied()) {
            return Err(csv_err(
                1,
                format!(
                    "header is `{}`, expected `{}`",
                    headers.iter().collect::<Vec<_>>().join(","),
                    DAY_CSV_HEADER.join(",")
                ),
            ));
        }
        let mut columns: [Vec<f64>; 4] = Default::default();
        for (row_index, record) in reader.records().enumerate() {
            let line = row_index as u64 + 2;
            let record = record.map_err(|e| csv_err(line, e.to_string()))?;
            if record.len() != DAY_CSV_HEADER.len() {
                return Err(csv_err(
                    line,
                    format!(
                        "has {} fields, expected {}",
                        record.len(),
                        DAY_CSV_HEADER.len()
                    ),
                ));
            }
            let interval: usize = record[0].parse().map_err(|_| {
                csv_err(
                    line,
                    format!("interval `{}` is not a whole number", &record[0]),
                )
            })?;
            if interval != row_index {
                return Err(csv_err(
                    line,
                    format!("interval {interval} out of order, expected {row_index}"),
                ));
            }
            for (column, values) in columns.iter_mut().enumerate() {
                let field = &record[column + 1];
                let value: f64 = field.parse().map_err(|_| {
                    csv_err(
                        line,
                        format!("{} `{field}` is not a number", DAY_CSV_HEADER[column + 1]),
                    )
                })?;
                if !value.is_finite() {
                    return Err(csv_err(
                        line,
                        format!(
                            "{} `{field}` is not a finite number",
                            DAY_CSV_HEADER[column + 1]
                        ),
                    ));
                }
                values.push(value);
            }
        }
        let [demand_kw, pv_kw, tariff, battery_cost] = columns;
        let intervals = demand_kw.len();
        if intervals == 0 {
            return Err(ScenarioError::Empty {
                source_name: source_name.to_string(),
            });
        }
        // A file cut short (or with a row too many) is not a day at an odd resolution.
        if !DAY_CSV_INTERVALS.contains(&intervals) {
            return Err(csv_err(
                intervals as u64 + 1,
                format!(
                    "the file ends after {intervals} intervals; a day is 24, 48, 96 or 288 (hourly, half-hourly, 15- or 5-minute)"
                ),
            ));
        }
        Day::new(
            HOURS_PER_DAY / intervals as f64,
            demand_kw,
            pv_kw,
            tariff,
            battery_cost,
            source_name,
        )
    }

    /// Write the day in the CSV format `from_csv_str` reads. Rust's shortest round-trip
    /// formatting keeps every value bit-exact through a write and a read.
    pub fn to_csv_string(&self) -> String {
        let mut out = DAY_CSV_HEADER.join(",");
        out.push('\n');
        for t in 0..self.len() {
            out.push_str(&format!(
                "{t},{},{},{},{}\n",
                self.demand_kw[t], self.pv_kw[t], self.tariff[t], self.battery_cost[t]
            ));
        }
        out
    }

    fn series_mut(&mut self, variable: Variable) -> &mut Vec<f64> {
        match variable {
            Variable::Demand => &mut self.demand_kw,
            Variable::Pv => &mut self.pv_kw,
            Variable::Tariff => &mut self.tariff,
            Variable::BatteryCost => &mut self.battery_cost,
        }
    }
}

/// A day as forecast (`nominal`) and as it happened (`realised`), with the noise that links them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    pub nominal: Day,
    pub realised: Day,
    /// `xi[v][t]`, the multiplicative noise per variable (order of `Variable::ALL`).
    pub xi: [Vec<f64>; 4],
    /// The entropy feature of SPEC §2 (bits), per variable; constant within the day.
    pub entropy_bits: [f64; 4],
    /// The seed the noise was drawn with, `None` for a day given as realised.
    pub seed: Option<u64>,
}

impl Scenario {
    /// Draw the realised day from `nominal` with a portable generator (ChaCha8, seeded from
    /// `seed` by rand_core's documented PCG32 expansion), so a seed gives the same day on
    /// every platform. Draw order is fixed: variable by variable (demand, pv, tariff,
    /// battery cost), then interval by interval.
    pub fn sample(nominal: &Day, noise: &NoiseModel, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Self::sample_with(nominal, noise, &mut rng, Some(seed))
    }

    /// As `sample`, continuing an existing generator stream (Gymnasium's `reset(None)`).
    pub fn sample_with(
        nominal: &Day,
        noise: &NoiseModel,
        rng: &mut ChaCha8Rng,
        seed: Option<u64>,
    ) -> Self {
        let mut scenario = Self::from_realised(nominal.clone());
        scenario.resample_with(nominal, noise, rng, seed);
        scenario
    }

    /// Redraw this scenario in place from `nominal` (same draws as `sample_with`), reusing its
    /// buffers: the environment's reset allocates nothing.
    pub fn resample_with(
        &mut self,
        nominal: &Day,
        noise: &NoiseModel,
        rng: &mut ChaCha8Rng,
        seed: Option<u64>,
    ) {
        if self.nominal.len() != nominal.len() {
            *self = Self::from_realised(nominal.clone());
        }
        self.nominal.clone_from(nominal);
        self.realised.clone_from(nominal);
        for variable in Variable::ALL {
            let xi = &mut self.xi[variable as usize];
            for x in xi.iter_mut() {
                *x = noise.draw(rng);
            }
            let series = self.realised.series_mut(variable);
            for (value, x) in series.iter_mut().zip(xi.iter()) {
                *value *= 1.0 + x;
                // A draw below -100 % would mean negative PV or demand.
                if variable.non_negative() {
                    *value = value.max(0.0);
                }
            }
            self.entropy_bits[variable as usize] = entropy_bits(xi);
        }
        self.seed = seed;
    }

    /// A day known only as realised values (a user's CSV): forecast and realisation coincide.
    pub fn from_realised(day: Day) -> Self {
        let zeros = vec![0.0; day.len()];
        Self {
            nominal: day.clone(),
            realised: day,
            xi: [zeros.clone(), zeros.clone(), zeros.clone(), zeros],
            entropy_bits: [0.0; 4],
            seed: None,
        }
    }

    pub fn len(&self) -> usize {
        self.nominal.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nominal.is_empty()
    }

    pub fn dt_h(&self) -> f64 {
        self.nominal.dt_h
    }

    /// `P_unc = (demand~ - demand) - (pv~ - pv)`, the net forecast error (kW).
    #[inline]
    pub fn p_unc_kw(&self, t: usize) -> f64 {
        (self.realised.demand_kw[t] - self.nominal.demand_kw[t])
            - (self.realised.pv_kw[t] - self.nominal.pv_kw[t])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::uncertainty::Distribution;

    fn flat_day(t: usize) -> Day {
        Day::new(
            24.0 / t as f64,
            vec![1000.0; t],
            vec![200.0; t],
            vec![0.1; t],
            vec![0.02; t],
            "test",
        )
        .unwrap()
    }

    #[test]
    fn csv_round_trip_is_bit_exact() {
        let noise = NoiseModel::new(Distribution::Normal, 0.1).unwrap();
        let day = Scenario::sample(&flat_day(48), &noise, 3).realised;
        let back = Day::from_csv_str(&day.to_csv_string(), "rt").unwrap();
        assert_eq!(day, back);
        assert_eq!(back.dt_h, 0.5);
    }

    #[test]
    fn a_day_csv_must_be_a_whole_day_of_counted_intervals() {
        let good = flat_day(48).to_csv_string();
        let cut: String = good.lines().take(30).map(|l| format!("{l}\n")).collect();
        let err = Day::from_csv_str(&cut, "d.csv").unwrap_err().to_string();
        assert!(
            err.contains("d.csv, line 30: the file ends after 29 intervals"),
            "{err}"
        );
        let short: String = good.lines().take(48).map(|l| format!("{l}\n")).collect();
        assert!(Day::from_csv_str(&short, "d").is_err());
        let jump = good.replacen("\n9,", "\n99,", 1);
        let err = Day::from_csv_str(&jump, "d").unwrap_err().to_string();
        assert!(
            err.contains("interval 99 out of order, expected 9"),
            "{err}"
        );
        for n in DAY_CSV_INTERVALS {
            assert_eq!(
                Day::from_csv_str(&flat_day(n).to_csv_string(), "d")
                    .unwrap()
                    .len(),
                n
            );
        }
    }

    #[test]
    fn csv_errors_name_the_line() {
        let good = flat_day(24).to_csv_string();
        let bad = good.replacen("1,1000,200", "1,abc,200", 1);
        let err = Day::from_csv_str(&bad, "day.csv").unwrap_err();
        assert!(matches!(err, ScenarioError::Csv { line: 3, .. }), "{err}");
        assert!(err.to_string().contains("day.csv, line 3"), "{err}");

        let err = Day::from_csv_str(&good.replacen("1,1000,200", "1,NaN,200", 1), "d").unwrap_err();
        assert!(err.to_string().contains("not a finite number"), "{err}");

        let err = Day::from_csv_str(&good.replacen("1,1000,200", "1,-5,200", 1), "d").unwrap_err();
        assert!(
            matches!(
                err,
                ScenarioError::BadValue {
                    interval: 1,
                    series: "demand_kw",
                    ..
                }
            ),
            "{err}"
        );

        let err = Day::from_csv_str("interval,demand_kw\n0,1\n", "d").unwrap_err();
        assert!(matches!(err, ScenarioError::Csv { line: 1, .. }), "{err}");

        let truncated = "interval,demand_kw,pv_kw,tariff,battery_cost\n0,1,2,3\n";
        assert!(matches!(
            Day::from_csv_str(truncated, "d").unwrap_err(),
            ScenarioError::Csv { line: 2, .. }
        ));

        let empty = "interval,demand_kw,pv_kw,tariff,battery_cost\n";
        assert!(matches!(
            Day::from_csv_str(empty, "d").unwrap_err(),
            ScenarioError::Empty { .. }
        ));

        let skipped = good.replace("\n1,", "\n2,");
        assert!(
            Day::from_csv_str(&skipped, "d")
                .unwrap_err()
                .to_string()
                .contains("out of order")
        );
    }

    #[test]
    fn same_seed_same_day_new_seed_new_day() {
        let noise = NoiseModel::new(Distribution::Beta, 0.1).unwrap();
        let a = Scenario::sample(&flat_day(48), &noise, 11);
        let b = Scenario::sample(&flat_day(48), &noise, 11);
        let c = Scenario::sample(&flat_day(48), &noise, 12);
        assert_eq!(a, b);
        assert_ne!(a.realised, c.realised);
    }

    #[test]
    fn p_unc_is_the_net_forecast_error() {
        let noise = NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
        let s = Scenario::sample(&flat_day(4), &noise, 1);
        for t in 0..4 {
            let expected = 1000.0 * s.xi[0][t] - 200.0 * s.xi[1][t];
            assert!((s.p_unc_kw(t) - expected).abs() < 1e-9);
        }
    }
}
