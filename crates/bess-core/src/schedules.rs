//! The Adam reference's schedule file (`policies/adam/<REGION>_<dist>.json`): the paper's
//! Adam solved on a few seeded days of a pair, written by `trainer adam` and replayed by the
//! page. Defined once here, so the writer and every reader agree on it.

use crate::config::SystemConfig;
use crate::metrics::DayMetrics;
use crate::solver::Schedule;
use serde::{Deserialize, Serialize};

/// One pair's schedules. `S` is the solver's settings type: the trainer's `AdamSettings` where
/// it is known, any JSON (`serde_json::Value`) for a reader that only replays schedules.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamScheduleFile<S> {
    pub command: String,
    pub days: Vec<AdamDay>,
    pub distribution: String,
    pub envelope: f64,
    pub git_commit: String,
    pub region: String,
    pub settings: S,
    pub system: SystemConfig,
    pub trainer_version: String,
}

/// One seeded day: the schedule, its figures through the safety layer, and how long Adam ran.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamDay {
    pub epochs: u64,
    pub metrics: DayMetrics,
    pub schedule: Schedule,
    pub seed: u64,
}

impl<S> AdamScheduleFile<S> {
    /// The schedule of `seed`, if this file solved that day.
    pub fn day(&self, seed: u64) -> Option<&AdamDay> {
        self.days.iter().find(|d| d.seed == seed)
    }
}
