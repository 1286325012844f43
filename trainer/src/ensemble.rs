//! `trainer ensemble`: several trainings of one recipe (the same algorithm, environment and
//! network; other seeds) as one policy that acts with their actors' actions combined
//! (`EnsembleAction`: the mean, or the median where they are split; format 2, `bess_core::policy`).
//!
//! The first member's weights are kept whole, critics too, so the file still reads as that
//! training's checkpoint; every further member's actor tensors follow under `member<N>.`
//! (N from 2). The manifest is the first member's with each further member's training and
//! validation records beside it, and `trainer ensemble` adds the ensemble's own figures on the
//! first member's validation days (`ensemble_evaluation`). An ensemble has no one learning
//! curve: each member's stays beside its own files. Members trained for late spikes may follow
//! the others, acting only on a day whose forecast holds one (`build_gated`,
//! `ensemble_late_spike`).

use anyhow::{Context, Result, bail, ensure};
use bess_core::policy::{
    ENSEMBLE_FORMAT_VERSION, EnsembleAction, EnsembleMember, LateSpikeMembers, LearnedPolicy,
    POLICY_FORMAT_VERSION, PolicyManifest, PolicyNet,
};
use safetensors::SafeTensors;
use safetensors::tensor::TensorView;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The prefix of the actor's tensors in a policy file (`policy::ACTOR_HIDDEN_LAYERS` and the
/// output layers all start with it).
const ACTOR: &str = "actor.";

/// One member as read: its stem, manifest and weights.
struct Member {
    stem: PathBuf,
    manifest: PolicyManifest,
    weights: Vec<u8>,
}

/// An ensemble as built, before it is written: its manifest, its weights, and the policy they
/// load as (read back as every loader will).
pub struct Built {
    pub manifest: PolicyManifest,
    pub weights: Vec<u8>,
    pub policy: LearnedPolicy,
}

/// Members that act only on a late spike's day, and their gate (`policy::LateSpikeMembers`).
pub struct LateSpikeGroup {
    pub members: Vec<PathBuf>,
    pub last_hours: f64,
    pub above_median: f64,
}

/// Read `members` (stems: `<folder>/<name>`, without `.json`), check they are one recipe, and
/// build the ensemble acting with their actions combined by `action`.
pub fn build(members: &[PathBuf], action: EnsembleAction, name: &str) -> Result<Built> {
    build_gated(members, None, action, name)
}

/// As `build`, with `late`'s members after `members`, acting instead of them on a day its gate
/// opens on (each group's actions combined by `action`).
pub fn build_gated(
    members: &[PathBuf],
    late: Option<&LateSpikeGroup>,
    action: EnsembleAction,
    name: &str,
) -> Result<Built> {
    let everyday = members.len();
    let stems: Vec<&PathBuf> = members
        .iter()
        .chain(late.iter().flat_map(|g| &g.members))
        .collect();
    ensure!(
        stems.len() >= 2,
        "an ensemble needs at least two members, got {}",
        stems.len()
    );
    let members: Vec<Member> = stems.iter().map(|s| read(s)).collect::<Result<_>>()?;
    for member in &members[1..] {
        same_recipe(&members[0], member)?;
    }
    let mut manifest = manifest(&members, action);
    manifest.ensemble_late_spike = late.map(|g| LateSpikeMembers {
        first_actor: everyday,
        last_hours: g.last_hours,
        above_median: g.above_median,
    });
    let weights = weights(&members)?;
    let json = serde_json::to_string_pretty(&manifest)?;
    let (policy, _) = LearnedPolicy::load(&json, &weights, name)?;
    Ok(Built {
        manifest,
        weights,
        policy,
    })
}

/// Write `manifest` and `weights` as `<out>.json` and `<out>.safetensors`, after reading them
/// back as every loader will.
pub fn save(manifest: &PolicyManifest, weights: &[u8], out: &Path) -> Result<()> {
    let json = serde_json::to_string_pretty(manifest)? + "\n";
    LearnedPolicy::load(&json, weights, &out.display().to_string())?;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let path = |ext: &str| PathBuf::from(format!("{}.{ext}", out.display()));
    std::fs::write(path("json"), json)
        .with_context(|| format!("cannot write {}", path("json").display()))?;
    std::fs::write(path("safetensors"), weights)
        .with_context(|| format!("cannot write {}", path("safetensors").display()))?;
    Ok(())
}

/// `build` then `save`, unscored (no `ensemble_evaluation`; `trainer ensemble` scores it).
/// Returns its manifest.
pub fn write(members: &[PathBuf], out: &Path, action: EnsembleAction) -> Result<PolicyManifest> {
    let built = build(members, action, &out.display().to_string())?;
    save(&built.manifest, &built.weights, out)?;
    Ok(built.manifest)
}

fn read(stem: &Path) -> Result<Member> {
    let json_path = PathBuf::from(format!("{}.json", stem.display()));
    let weights_path = PathBuf::from(format!("{}.safetensors", stem.display()));
    let text = std::fs::read_to_string(&json_path)
        .with_context(|| format!("cannot read {}", json_path.display()))?;
    let manifest = PolicyManifest::from_json(&text, &json_path.display().to_string())?;
    if manifest.format_version != POLICY_FORMAT_VERSION {
        bail!(
            "{}: already an ensemble (format version {}); list its members instead",
            json_path.display(),
            manifest.format_version
        );
    }
    let weights = std::fs::read(&weights_path)
        .with_context(|| format!("cannot read {}", weights_path.display()))?;
    PolicyNet::from_safetensors(
        &weights,
        &manifest.network,
        &weights_path.display().to_string(),
    )?;
    Ok(Member {
        stem: stem.to_path_buf(),
        manifest,
        weights,
    })
}

/// The members must act on the same observation, the same way: same algorithm, region,
/// noise, environment and network (the seeds and the training records may differ).
fn same_recipe(first: &Member, other: &Member) -> Result<()> {
    let (a, b) = (&first.manifest, &other.manifest);
    let differs = [
        ("algorithm", a.algorithm == b.algorithm),
        ("region", a.region == b.region),
        ("distribution", a.distribution == b.distribution),
        ("envelope", a.envelope == b.envelope),
        ("env", a.env == b.env),
        ("network", a.network == b.network),
        ("observation", a.observation == b.observation),
    ]
    .into_iter()
    .filter(|(_, same)| !same)
    .map(|(field, _)| field)
    .collect::<Vec<_>>();
    ensure!(
        differs.is_empty(),
        "{}.json: {} differ from {}.json's; an ensemble's members must be one recipe",
        other.stem.display(),
        differs.join(", "),
        first.stem.display()
    );
    Ok(())
}

fn prefix(index: usize) -> String {
    format!("member{}.", index + 1)
}

fn manifest(members: &[Member], action: EnsembleAction) -> PolicyManifest {
    let ensemble = members
        .iter()
        .enumerate()
        .skip(1)
        .map(|(i, m)| EnsembleMember {
            policy: m.stem.display().to_string(),
            tensor_prefix: prefix(i),
            training: m.manifest.training.clone(),
            evaluation: m.manifest.evaluation.clone(),
        })
        .collect();
    PolicyManifest {
        format_version: ENSEMBLE_FORMAT_VERSION,
        ensemble,
        ensemble_action: action,
        ensemble_evaluation: None,
        ..members[0].manifest.clone()
    }
}

/// The first member's tensors as they are, then every other member's actor under its prefix;
/// the first member's metadata with the format version and the member count.
fn weights(members: &[Member]) -> Result<Vec<u8>> {
    let files: Vec<SafeTensors<'_>> = members
        .iter()
        .map(|m| SafeTensors::deserialize(&m.weights))
        .collect::<Result<_, _>>()?;
    let mut views: Vec<(String, TensorView<'_>)> = Vec::new();
    for (i, file) in files.iter().enumerate() {
        for (name, view) in file.tensors() {
            if i == 0 {
                views.push((name, view));
            } else if name.starts_with(ACTOR) {
                views.push((format!("{}{name}", prefix(i)), view));
            }
        }
    }
    let (_, metadata) = SafeTensors::read_metadata(&members[0].weights)?;
    let mut info: HashMap<String, String> = metadata.metadata().clone().unwrap_or_default();
    info.insert("format_version".into(), ENSEMBLE_FORMAT_VERSION.to_string());
    info.insert("ensemble_members".into(), members.len().to_string());
    crate::nn::sorted_header(safetensors::tensor::serialize(views, Some(info))?)
}
