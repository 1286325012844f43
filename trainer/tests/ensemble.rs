//! `trainer ensemble`: several trainings as one policy acting with their mean action (or their
//! median where they are split), their records in its manifest, and the refusals a user meets
//! by name.

use bess_core::env::EnvConfig;
use bess_core::policy::{
    EnsembleAction, LearnedPolicy, PolicyError, PolicyManifest, PolicyNet, SPLIT_ACTION,
};
use bess_trainer::agent::AgentConfig;
use bess_trainer::ensemble;
use bess_trainer::sac::SacConfig;
use bess_trainer::training;
use std::path::{Path, PathBuf};

mod common;

/// A short SAC training (its actor still the seed's initial one: fewer steps than the warm-up)
/// written as `<dir>/NSW_uniform`; its stem.
fn member(dir: &Path, seed: u64, hidden: usize) -> PathBuf {
    let agent = AgentConfig::Sac(SacConfig {
        total_timesteps: 96,
        seed,
        hidden: vec![hidden, hidden],
        ..SacConfig::default()
    });
    let request = common::nsw_request(EnvConfig::default(), agent, 96, 1, false);
    let trained = training::train(request, &mut |_, _| {}).unwrap();
    let folder = dir.join(format!("seed{seed}"));
    training::write(&trained, &folder, "NSW_uniform").unwrap();
    folder.join("NSW_uniform")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("bess-ensemble-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn load(stem: &Path) -> (LearnedPolicy, PolicyManifest) {
    let json = std::fs::read_to_string(stem.with_extension("json")).unwrap();
    let weights = std::fs::read(stem.with_extension("safetensors")).unwrap();
    LearnedPolicy::load(&json, &weights, "test").unwrap()
}

#[test]
fn an_ensemble_acts_with_its_members_mean_action_and_records_them() {
    let dir = scratch("mean");
    let stems: Vec<PathBuf> = (1..=3).map(|seed| member(&dir, seed, 16)).collect();
    let out = dir.join("ALL").join("NSW_uniform");
    ensemble::write(&stems, &out, EnsembleAction::Mean).unwrap();
    let (ensemble, manifest) = load(&out);
    let members: Vec<PolicyNet> = stems.iter().map(|s| load(s).0.net).collect();
    assert_eq!(ensemble.net.actor_count(), 3);
    assert_eq!(manifest.format_version, 2);
    let seeds: Vec<u64> = manifest.ensemble.iter().map(|m| m.training.seed).collect();
    assert_eq!((manifest.training.seed, seeds), (1, vec![2, 3]));
    assert_eq!(manifest.ensemble[1].policy, stems[2].display().to_string());
    let mut differ = false;
    for k in 0..50 {
        let obs: Vec<f64> = (0..ensemble.net.obs_len())
            .map(|i| ((k * 7 + i * 3) % 11) as f64 / 5.0 - 1.0)
            .collect();
        let actions: Vec<f64> = members.iter().map(|m| m.act(&obs)[0]).collect();
        let mean = (actions[0] + actions[1] + actions[2]) / 3.0;
        assert_eq!(ensemble.net.act(&obs), vec![mean]);
        differ |= actions[0] != actions[1];
    }
    assert!(
        differ,
        "the seeds' actors should differ, or the test shows nothing"
    );
    // The first member's file is kept whole: its actor alone reads as before.
    let weights = std::fs::read(out.with_extension("safetensors")).unwrap();
    let first = PolicyNet::from_safetensors(&weights, &manifest.network, "t").unwrap();
    assert_eq!(first, members[0]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_ensemble_written_to_act_with_the_median_where_split_says_so_and_does() {
    let dir = scratch("split");
    let stems: Vec<PathBuf> = (1..=3).map(|seed| member(&dir, seed, 16)).collect();
    let out = dir.join("ALL").join("NSW_uniform");
    ensemble::write(&stems, &out, EnsembleAction::MedianWhereSplit).unwrap();
    let json = std::fs::read_to_string(out.with_extension("json")).unwrap();
    assert!(json.contains(r#""ensemble_action": "median-where-split""#));
    let (ensemble, manifest) = load(&out);
    assert_eq!(manifest.ensemble_action, EnsembleAction::MedianWhereSplit);
    // A misspelt way is refused, naming the file and the ways there are.
    let weights = std::fs::read(out.with_extension("safetensors")).unwrap();
    let misspelt = json.replace("median-where-split", "median");
    match LearnedPolicy::load(&misspelt, &weights, "ALL/NSW_uniform") {
        Err(PolicyError::Manifest { file, message }) => {
            assert_eq!(file, "ALL/NSW_uniform.json");
            assert!(message.contains("median-where-split"), "{message}");
        }
        other => panic!("expected a manifest error, got {:?}", other.map(|_| ())),
    }
    let members: Vec<PolicyNet> = stems.iter().map(|s| load(s).0.net).collect();
    let (mut split, mut agreed) = (0, 0);
    for k in 0..400 {
        let obs: Vec<f64> = (0..ensemble.net.obs_len())
            .map(|i| ((k * 7 + i * 3) % 23) as f64 / 4.0 - 2.75)
            .collect();
        let mut actions: Vec<f64> = members.iter().map(|m| m.act(&obs)[0]).collect();
        let mean = actions.iter().sum::<f64>() / 3.0;
        actions.sort_by(f64::total_cmp);
        let expected = if actions[0] < -SPLIT_ACTION && actions[2] > SPLIT_ACTION {
            split += 1;
            actions[1]
        } else {
            agreed += 1;
            mean
        };
        assert_eq!(ensemble.net.act(&obs), vec![expected]);
    }
    assert!(
        split > 0 && agreed > 0,
        "{split} split, {agreed} agreed: the test shows nothing"
    );
    // A one-actor file cannot name a way to combine actors.
    let one = std::fs::read_to_string(stems[0].with_extension("json")).unwrap();
    let mut one: PolicyManifest = serde_json::from_str(&one).unwrap();
    one.ensemble_action = EnsembleAction::MedianWhereSplit;
    let weights = std::fs::read(stems[0].with_extension("safetensors")).unwrap();
    let err = LearnedPolicy::load(&serde_json::to_string(&one).unwrap(), &weights, "p");
    assert!(
        matches!(err, Err(PolicyError::Mismatch { message, .. }) if message.contains("ensemble_action"))
    );
    // Nor an ensemble's own figures: a one-actor file's are its `evaluation`.
    one.ensemble_action = EnsembleAction::Mean;
    one.ensemble_evaluation = Some(Default::default());
    let err = LearnedPolicy::load(&serde_json::to_string(&one).unwrap(), &weights, "p");
    assert!(
        matches!(err, Err(PolicyError::Mismatch { message, .. }) if message.contains("ensemble_evaluation"))
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn members_of_another_recipe_or_an_ensemble_are_refused_by_name() {
    let dir = scratch("refuse");
    let (a, b) = (member(&dir, 1, 16), member(&dir, 2, 8));
    let err = ensemble::write(
        &[a.clone(), b.clone()],
        &dir.join("out"),
        EnsembleAction::Mean,
    )
    .unwrap_err();
    let message = format!("{err:#}");
    assert!(
        message.contains("seed2/NSW_uniform.json") && message.contains("network"),
        "{message}"
    );
    let err = ensemble::write(
        std::slice::from_ref(&a),
        &dir.join("out"),
        EnsembleAction::Mean,
    )
    .unwrap_err();
    assert!(format!("{err:#}").contains("at least two members"));
    let c = member(&dir, 3, 16);
    let out = dir.join("ens").join("NSW_uniform");
    ensemble::write(&[a.clone(), c.clone()], &out, EnsembleAction::Mean).unwrap();
    let err =
        ensemble::write(&[out.clone(), c], &dir.join("out"), EnsembleAction::Mean).unwrap_err();
    assert!(
        format!("{err:#}").contains("already an ensemble"),
        "{err:#}"
    );
    assert!(
        !dir.join("out.json").exists(),
        "nothing written on a refusal"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_manifest_whose_version_or_tensors_do_not_fit_its_ensemble_is_an_error() {
    let dir = scratch("format");
    let stems = [member(&dir, 1, 16), member(&dir, 2, 16)];
    let out = dir.join("ens");
    ensemble::write(&stems, &out, EnsembleAction::Mean).unwrap();
    let json = std::fs::read_to_string(out.with_extension("json")).unwrap();
    let weights = std::fs::read(out.with_extension("safetensors")).unwrap();
    let manifest: PolicyManifest = serde_json::from_str(&json).unwrap();
    let load = |m: &PolicyManifest, w: &[u8]| {
        LearnedPolicy::load(&serde_json::to_string(m).unwrap(), w, "p").map(|_| ())
    };
    let one_actor = PolicyManifest {
        format_version: 1,
        ..manifest.clone()
    };
    assert!(
        matches!(load(&one_actor, &weights), Err(PolicyError::Mismatch { message, .. }) if message.contains("version 1 holds one actor"))
    );
    let mut no_members = manifest.clone();
    no_members.ensemble.clear();
    assert!(matches!(
        load(&no_members, &weights),
        Err(PolicyError::Mismatch { .. })
    ));
    let mut repeated = manifest.clone();
    repeated.ensemble[0].tensor_prefix = String::new();
    assert!(
        matches!(load(&repeated, &weights), Err(PolicyError::Mismatch { message, .. }) if message.contains("tensor_prefix"))
    );
    // A member's tensors missing: the first member's file alone under the ensemble's manifest.
    let single = std::fs::read(stems[0].with_extension("safetensors")).unwrap();
    assert_eq!(
        load(&manifest, &single),
        Err(PolicyError::MissingTensor {
            file: "p.safetensors".into(),
            name: "member2.actor.fc1.weight".into()
        })
    );
    let newer = PolicyManifest {
        format_version: 3,
        ..manifest
    };
    assert!(matches!(
        load(&newer, &weights),
        Err(PolicyError::Version { version: 3, .. })
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn late_spike_members_follow_the_others_in_the_file_and_act_only_when_their_gate_opens() {
    let dir = scratch("late");
    let everyday: Vec<PathBuf> = (1..=2).map(|seed| member(&dir, seed, 16)).collect();
    let late = ensemble::LateSpikeGroup {
        members: vec![member(&dir, 3, 16)],
        last_hours: 2.0,
        above_median: 1.0,
    };
    let out = dir.join("gated").join("NSW_uniform");
    let built =
        ensemble::build_gated(&everyday, Some(&late), EnsembleAction::Mean, "gated").unwrap();
    ensemble::save(&built.manifest, &built.weights, &out).unwrap();
    let (policy, manifest) = load(&out);
    let gate = manifest.ensemble_late_spike.expect("the gate is written");
    assert_eq!(
        (gate.first_actor, gate.last_hours, gate.above_median),
        (2, 2.0, 1.0)
    );
    assert_eq!(
        manifest.ensemble[1].policy,
        late.members[0].display().to_string()
    );
    // A day of the NSW profile, and the same day with 13.5 $/kWh over its last two hours.
    let quiet = common::nsw_day();
    let mut spike = quiet.clone();
    let n = spike.len();
    spike.tariff[n - 4..].fill(13.5);
    assert_eq!(policy.net.acting_members(&quiet), 0..2);
    assert_eq!(policy.net.acting_members(&spike), 2..3);
    // On the spike's day the ensemble acts as the late-spike member alone.
    let alone = load(&late.members[0]).0.net;
    let obs: Vec<f64> = (0..policy.net.obs_len()).map(|i| 0.1 * i as f64).collect();
    let members = policy.net.acting_members(&spike);
    assert_eq!(policy.net.act_members(&obs, members), alone.act(&obs));
    // A gate outside its range is refused by field, and nothing is written.
    let bad = ensemble::LateSpikeGroup {
        last_hours: 0.0,
        ..late
    };
    let err = ensemble::build_gated(&everyday, Some(&bad), EnsembleAction::Mean, "bad")
        .err()
        .expect("refused");
    assert!(
        format!("{err:#}").contains("ensemble_late_spike.last_hours"),
        "{err:#}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
