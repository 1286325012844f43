//! The golden cases shared by the native writer (`tests/golden_runs.rs`) and the browser
//! check (`tests/wasm/parity.rs`): one region per distribution, fixed seeds.

use bess_core::Distribution;
use bess_wasm::{Policies, RunOptions, simulate};

/// `(region, distribution, seed, date)`: `None` is the paper's day.
pub type Case = (&'static str, Distribution, u64, Option<&'static str>);

pub const CASES: [Case; 6] = [
    ("NSW", Distribution::Uniform, 1_000_001, None),
    ("QLD", Distribution::Normal, 1_000_002, None),
    ("SA", Distribution::Exponential, 1_000_003, None),
    ("TAS", Distribution::Lognormal, 1_000_004, None),
    ("VIC", Distribution::Beta, 1_000_005, None),
    // A spring day of the calendar's test months, with negative midday prices in SA.
    ("SA", Distribution::Uniform, 1_000_006, Some("2024-03-17")),
];

/// The calendar month the date case needs, compiled in like the shipped profiles.
const SA_2024_03: &str = include_str!("../../data/calendar/SA/2024-03.csv");

pub fn golden_name((region, distribution, _, date): Case) -> String {
    match date {
        None => format!("run_{}_{}.json", region, distribution.name()),
        Some(date) => format!("run_{}_{}_{date}.json", region, distribution.name()),
    }
}

/// The run a golden file holds, as JSON text. The clock is fixed so wall times are 0.
pub fn golden_json((region, distribution, seed, date): Case) -> String {
    let mut options = RunOptions {
        region: region.into(),
        date: date.map(String::from),
        uploaded: false,
        distribution,
        envelope: 0.1,
        seed,
        system: Default::default(),
        tariff: None,
        user_battery_kw: None,
        other_algorithms: false,
    };
    // The paper's NSW case scores the other four algorithms' policies too, so every
    // algorithm's actor (PPO's and A2C's clipped mean included) is checked on both sides.
    options.other_algorithms = region == "NSW" && date.is_none();
    // One case also scores a user schedule, so that path is checked on both sides.
    if region == "SA" && date.is_none() {
        options.user_battery_kw = Some(
            (0..48)
                .map(|t| {
                    if t < 12 {
                        -800.0
                    } else if (34..44).contains(&t) {
                        900.0
                    } else {
                        0.0
                    }
                })
                .collect(),
        );
    }
    let result = simulate(&options, &shipped_policy(), &|| 0.0).expect("golden case runs");
    serde_json::to_string_pretty(&result).expect("serialisable") + "\n"
}

/// The shipped NSW/uniform SAC policy of the paper's day, and the calendar policy with its
/// 49-number forecast observation: the golden NSW run has the first's actions, every other
/// case the second's (`policy::policy_names_for`), so both networks are checked in wasm. And
/// the comparison's NSW/uniform DDPG, TD3, PPO and A2C policies (seed 1), which only the NSW
/// case asks for.
pub fn shipped_policy() -> Policies {
    let mut policies = Policies::default();
    policies
        .load(
            include_str!("../../policies/NSW_uniform.json"),
            include_bytes!("../../policies/NSW_uniform.safetensors"),
            "policies/NSW_uniform",
        )
        .expect("shipped policy loads");
    policies
        .load(
            include_str!("../../policies/ALL_mixed.json"),
            include_bytes!("../../policies/ALL_mixed.safetensors"),
            "policies/ALL_mixed",
        )
        .expect("shipped calendar policy loads");
    for (algorithm, manifest, weights) in [
        (
            "ddpg",
            include_str!("../../policies/comparison/ddpg/seed1/NSW_uniform.json"),
            &include_bytes!("../../policies/comparison/ddpg/seed1/NSW_uniform.safetensors")[..],
        ),
        (
            "td3",
            include_str!("../../policies/comparison/td3/seed1/NSW_uniform.json"),
            &include_bytes!("../../policies/comparison/td3/seed1/NSW_uniform.safetensors")[..],
        ),
        (
            "ppo",
            include_str!("../../policies/comparison/ppo/seed1/NSW_uniform.json"),
            &include_bytes!("../../policies/comparison/ppo/seed1/NSW_uniform.safetensors")[..],
        ),
        (
            "a2c",
            include_str!("../../policies/comparison/a2c/seed1/NSW_uniform.json"),
            &include_bytes!("../../policies/comparison/a2c/seed1/NSW_uniform.safetensors")[..],
        ),
    ] {
        let file = format!("policies/comparison/{algorithm}/seed1/NSW_uniform");
        policies
            .load(manifest, weights, &file)
            .expect("the comparison's policy loads");
    }
    policies
        .load_month("SA", "2024-03", SA_2024_03, "data/calendar/SA/2024-03.csv")
        .expect("shipped calendar month loads");
    policies
}

/// Where two texts first differ, for a readable failure.
pub fn first_difference(a: &str, b: &str) -> Option<String> {
    let at = a
        .bytes()
        .zip(b.bytes())
        .position(|(x, y)| x != y)
        .or((a.len() != b.len()).then_some(a.len().min(b.len())))?;
    let line = a[..at].matches('\n').count() + 1;
    let show = |s: &str| {
        s.get(at.saturating_sub(40)..(at + 40).min(s.len()))
            .unwrap_or("")
            .to_string()
    };
    Some(format!("line {line}: `{}` vs `{}`", show(a), show(b)))
}
