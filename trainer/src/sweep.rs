//! The algorithm comparison as a sweep: every algorithm × region × distribution × seed is one
//! piece, trained alone and written to its own folder, so the sweep runs on one machine or as
//! shards on many (a Slurm array, a Kubernetes Indexed Job: `scripts/cluster/`).
//!
//! The plan is a pure function of the command's arguments, so every shard computes the same
//! one without talking to the others; shard `I` of `N` (counting from 0) takes the pieces whose
//! position in the plan is `I` modulo `N`: disjoint, their union is the plan, and each shard
//! gets a mix of algorithms, so the shards take about as long. `merge` checks that every
//! piece's three files are there and are the piece they claim to be, then writes the index
//! the report reads.

use crate::training;
use anyhow::{Context, Result, bail};
use bess_core::policy::{Algorithm, LearnedPolicy, PolicyManifest};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The sweep's folder inside the policies folder.
pub const COMPARISON_DIR: &str = "comparison";
/// The index `merge` writes there.
pub const INDEX_FILE: &str = "sweep.json";

/// One training run of the sweep.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Piece {
    pub algorithm: Algorithm,
    pub region: String,
    pub distribution: String,
    pub seed: u64,
}

impl Piece {
    /// `<out>/<algorithm>/seed<k>`: the folder holding this piece's files, and only its own.
    pub fn dir(&self, out: &Path) -> PathBuf {
        out.join(self.algorithm.name())
            .join(format!("seed{}", self.seed))
    }

    /// The policy's file stem, as `train-sac` names it.
    pub fn stem(&self) -> String {
        format!("{}_{}", self.region, self.distribution)
    }

    fn files(&self, out: &Path) -> [PathBuf; 3] {
        let (dir, stem) = (self.dir(out), self.stem());
        ["json", "safetensors", "curve.csv"].map(|ext| dir.join(format!("{stem}.{ext}")))
    }

    /// Whether all three files exist (for `--resume`).
    pub fn is_written(&self, out: &Path) -> bool {
        self.files(out).iter().all(|f| f.exists())
    }
}

/// Every piece, algorithm by algorithm, then seed, then `(region, distribution)` in `runs`'
/// order.
pub fn plan(
    algorithms: &[Algorithm],
    runs: &[(String, String)],
    seeds: std::ops::RangeInclusive<u64>,
) -> Vec<Piece> {
    let mut pieces = Vec::new();
    for &algorithm in algorithms {
        for seed in seeds.clone() {
            for (region, distribution) in runs {
                pieces.push(Piece {
                    algorithm,
                    region: region.clone(),
                    distribution: distribution.clone(),
                    seed,
                });
            }
        }
    }
    pieces
}

/// `I/N`: shard `I` (from 0) of `N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> Result<Self> {
        let parsed = text
            .split_once('/')
            .and_then(|(i, n)| Some((i.trim().parse().ok()?, n.trim().parse().ok()?)));
        match parsed {
            Some((index, count)) if count > 0 && index < count => Ok(Shard { index, count }),
            _ => bail!("--shard `{text}`: expected I/N with 0 <= I < N, e.g. 0/4"),
        }
    }
}

/// The pieces of `plan` that belong to `shard`.
pub fn shard(plan: &[Piece], shard: Shard) -> Vec<Piece> {
    plan.iter()
        .enumerate()
        .filter(|(k, _)| k % shard.count == shard.index)
        .map(|(_, p)| p.clone())
        .collect()
}

/// One row of the index: a piece and what its manifest says of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IndexRow {
    #[serde(flatten)]
    pub piece: Piece,
    /// The folder of its files, relative to the sweep's.
    pub path: String,
    pub validation_gap_pct: f64,
    pub validation_end_target_share: f64,
    pub selected_step: u64,
    pub training_steps: u64,
    pub wall_time_s: f64,
    pub steps_per_second: f64,
}

impl IndexRow {
    /// Its files' common stem under the sweep's folder `dir`: `<stem>.json`, `.safetensors`,
    /// `.curve.csv`.
    pub fn stem(&self, dir: &Path) -> PathBuf {
        dir.join(&self.path).join(self.piece.stem())
    }

    /// Its policy, ready to act, and its manifest.
    pub fn load_policy(&self, dir: &Path) -> Result<(LearnedPolicy, PolicyManifest)> {
        let file = self.stem(dir).display().to_string();
        let manifest = std::fs::read_to_string(format!("{file}.json"))
            .with_context(|| format!("cannot read {file}.json"))?;
        let weights = std::fs::read(format!("{file}.safetensors"))
            .with_context(|| format!("cannot read {file}.safetensors"))?;
        Ok(LearnedPolicy::load(&manifest, &weights, &file)?)
    }

    /// Its learning curve.
    pub fn curve(&self, dir: &Path) -> Result<Vec<crate::agent::CurvePoint>> {
        let mut path = self.stem(dir).into_os_string();
        path.push(".curve.csv");
        training::read_curve(Path::new(&path))
    }
}

/// Check that every piece of `plan` is in `out` (its three files, its manifest naming the same
/// algorithm, region, distribution and seed), then write `out/sweep.json`. Lists every missing
/// or mismatched piece when any is.
pub fn merge(out: &Path, plan: &[Piece]) -> Result<Vec<IndexRow>> {
    let mut rows = Vec::new();
    let mut problems = Vec::new();
    for piece in plan {
        match index_row(out, piece) {
            Ok(row) => rows.push(row),
            Err(e) => problems.push(format!("{e:#}")),
        }
    }
    if !problems.is_empty() {
        bail!(
            "the sweep in {} is incomplete: {} of {} pieces missing or wrong:\n  {}",
            out.display(),
            problems.len(),
            plan.len(),
            problems.join("\n  ")
        );
    }
    let index = out.join(INDEX_FILE);
    std::fs::write(&index, serde_json::to_string_pretty(&rows)? + "\n")
        .with_context(|| format!("cannot write {}", index.display()))?;
    Ok(rows)
}

fn index_row(out: &Path, piece: &Piece) -> Result<IndexRow> {
    let [manifest_path, weights, curve] = piece.files(out);
    for file in [&manifest_path, &weights, &curve] {
        if !file.exists() {
            bail!("{} is missing", file.display());
        }
    }
    let file = manifest_path.display().to_string();
    let text =
        std::fs::read_to_string(&manifest_path).with_context(|| format!("cannot read {file}"))?;
    let m = PolicyManifest::from_json(&text, &file)?;
    let claimed = (
        m.algorithm,
        m.region.as_str(),
        m.distribution.as_str(),
        m.training.seed,
    );
    let wanted = (
        piece.algorithm,
        piece.region.as_str(),
        piece.distribution.as_str(),
        piece.seed,
    );
    if claimed != wanted {
        bail!("{file} holds {claimed:?}, the plan has {wanted:?} there");
    }
    let points = training::read_curve(&curve)?;
    if points.last().map(|p| p.step) != Some(m.training.training_steps) {
        bail!(
            "{}: the curve does not reach the manifest's {} steps",
            curve.display(),
            m.training.training_steps
        );
    }
    Ok(IndexRow {
        path: piece.dir(Path::new("")).display().to_string(),
        piece: piece.clone(),
        validation_gap_pct: m.evaluation.mean_gap_pct,
        validation_end_target_share: m.evaluation.share_meeting_end_target,
        selected_step: m.training.selected_step,
        training_steps: m.training.training_steps,
        wall_time_s: m.training.wall_time_s,
        steps_per_second: m.training.steps_per_second,
    })
}

/// The index `merge` wrote.
pub fn read_index(out: &Path) -> Result<Vec<IndexRow>> {
    let path = out.join(INDEX_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not a sweep index", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example_plan() -> Vec<Piece> {
        let runs: Vec<(String, String)> = ["NSW", "QLD", "SA"]
            .iter()
            .map(|r| (r.to_string(), "uniform".to_string()))
            .collect();
        plan(&Algorithm::ALL, &runs, 1..=3)
    }

    #[test]
    fn shards_partition_the_plan() {
        let plan = example_plan();
        assert_eq!(plan.len(), 5 * 3 * 3);
        for count in [1, 2, 4, 7, 45, 50] {
            let mut seen: Vec<Piece> = Vec::new();
            for index in 0..count {
                let part = shard(&plan, Shard { index, count });
                // Disjoint: nothing a shard takes was taken before.
                assert!(part.iter().all(|p| !seen.contains(p)), "{index}/{count}");
                // Balanced: no shard has more than one piece over another.
                assert!(
                    part.len() == plan.len() / count || part.len() == plan.len().div_ceil(count)
                );
                seen.extend(part);
            }
            seen.sort_by_key(|p| (p.algorithm, p.seed, p.region.clone()));
            let mut all = plan.clone();
            all.sort_by_key(|p| (p.algorithm, p.seed, p.region.clone()));
            assert_eq!(seen, all, "the union of {count} shards is the plan");
        }
    }

    #[test]
    fn a_shard_is_parsed_or_refused_by_name() {
        assert_eq!(
            "2/4".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 4 }
        );
        for bad in ["4/4", "1", "a/b", "0/0", "-1/3"] {
            let e = bad.parse::<Shard>().unwrap_err().to_string();
            assert!(e.contains("--shard") && e.contains(bad), "{e}");
        }
    }

    #[test]
    fn merge_names_every_missing_piece() {
        let dir = std::env::temp_dir().join(format!("bess-sweep-{}", std::process::id()));
        let plan = example_plan();
        let e = merge(&dir, &plan[..2]).unwrap_err().to_string();
        assert!(e.contains("2 of 2 pieces"), "{e}");
        assert!(e.contains("sac/seed1/NSW_uniform.json is missing"), "{e}");
        assert!(e.contains("sac/seed1/QLD_uniform.json is missing"), "{e}");
    }
}
