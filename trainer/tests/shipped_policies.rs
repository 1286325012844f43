//! The shipped `policies/`: SAC must answer for every choice a user can make (issue 14: "the
//! page and CLI must find one for every choice"), with a policy that loads and acts on its
//! own observation layout, and the lookup must put the calendar policy on every day but the
//! paper's (and on the paper's day for a noise no paper's policy was trained on).

use bess_core::Distribution;
use bess_core::env::Environment;
use bess_core::policy::PolicySetting;
use bess_trainer::{aemo, profiles, training};

#[test]
fn every_region_distribution_and_day_finds_a_shipped_policy_that_acts() {
    let dir = profiles::default_policies_dir();
    let noise = bess_core::NoiseModel::new(Distribution::Uniform, 0.1).unwrap();
    for (region, _) in aemo::REGIONS {
        for distribution in Distribution::ALL {
            for setting in [PolicySetting::PaperDay, PolicySetting::AnyDay] {
                let found = training::load_policy(&dir, region, distribution, setting)
                    .unwrap_or_else(|e| panic!("{region} {distribution:?} {setting:?}: {e:#}"));
                let Some((policy, manifest)) = found else {
                    panic!("no shipped policy for {region}, {distribution:?}, {setting:?}");
                };
                // It acts on an observation of its own layout, inside the action range.
                let mut env =
                    Environment::new(manifest.env.clone(), paper_day(region), noise).unwrap();
                let (obs, _) = env.reset(Some(1));
                assert_eq!(
                    obs.as_slice().len(),
                    manifest.network.obs_len,
                    "{region} {distribution:?}"
                );
                let action = policy.net.act(obs.as_slice());
                assert!(
                    action.iter().all(|a| a.is_finite() && a.abs() <= 1.0),
                    "{region} {distribution:?} {setting:?}: {action:?}"
                );
                // Any day but the paper's: the calendar policy. The paper's day: the pair's own
                // policy where one was trained for it (the five distributions), else the
                // calendar policy, which has seen noise-free days (`none`).
                let name = format!("{}_{}", manifest.region, manifest.distribution);
                let pair = format!("{region}_{}", distribution.name());
                let paper_pair = dir.join(format!("{pair}.json")).exists();
                let expected = match setting {
                    PolicySetting::PaperDay if paper_pair => pair,
                    _ => "ALL_mixed".to_string(),
                };
                assert_eq!(name, expected, "{region} {distribution:?} {setting:?}");
                let forecast = manifest.env.obs_mode == bess_core::ObsMode::Forecast;
                assert_eq!(forecast, name == "ALL_mixed", "{name}: its observation");
            }
        }
    }
}

/// The region's paper day, a day every policy's environment takes.
fn paper_day(region: &str) -> bess_core::Day {
    profiles::Days::new(&profiles::default_data_dir())
        .day(region, "2023-06-13")
        .unwrap()
}

/// The shipped calendar policy's late-spike members (EXPERIMENTS.md, "Late-spike members that
/// act only on a late spike's day") act on no real validation day: on those days it is the
/// day-to-day ensemble its rule compared against, and a spike over the last two hours of any of
/// them opens the gate.
#[test]
fn the_shipped_late_spike_gate_opens_on_a_late_spike_and_on_no_real_validation_day() {
    let dir = profiles::default_policies_dir();
    let found = training::load_policy(&dir, "SA", Distribution::Uniform, PolicySetting::AnyDay);
    let (policy, manifest) = found.unwrap().expect("the calendar policy ships");
    let gate = manifest
        .ensemble_late_spike
        .expect("the shipped ensemble has late-spike members");
    assert_eq!(policy.net.actor_count() - gate.first_actor, 3);
    let days = profiles::Days::new(&profiles::default_data_dir());
    for (region, _) in aemo::REGIONS {
        for date in bess_core::calendar::Split::Validation.days() {
            let mut day = days.day(region, &date.to_string()).unwrap();
            assert_eq!(policy.net.acting_members(&day), 0..3, "{region} {date}");
            let n = day.len();
            day.tariff[n - 4..].fill(13.5);
            assert_eq!(policy.net.acting_members(&day), 3..6, "{region} {date}");
        }
    }
}
