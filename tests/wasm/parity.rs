//! Run in headless Chromium (`cargo test -p bess-wasm-tests --target wasm32-unknown-unknown`):
//! the wasm build must reproduce the native golden runs bit for bit — the realised day, every
//! solver's trajectory and figures, the optimum included.

use bess_wasm_tests::{CASES, first_difference, golden_json, golden_name};
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_browser);

const GOLDEN: [&str; 6] = [
    include_str!("../golden/run_NSW_uniform.json"),
    include_str!("../golden/run_QLD_normal.json"),
    include_str!("../golden/run_SA_exponential.json"),
    include_str!("../golden/run_TAS_lognormal.json"),
    include_str!("../golden/run_VIC_beta.json"),
    include_str!("../golden/run_SA_uniform_2024-03-17.json"),
];

#[wasm_bindgen_test]
fn wasm_runs_equal_native_golden_files() {
    for (case, golden) in CASES.into_iter().zip(GOLDEN) {
        let json = golden_json(case);
        if let Some(diff) = first_difference(&json, golden) {
            panic!(
                "{}: wasm differs from the native golden file at {diff}",
                golden_name(case)
            );
        }
    }
}

#[wasm_bindgen_test]
fn bad_settings_come_back_as_errors() {
    use bess_wasm::{RunOptions, simulate};
    let mut options = RunOptions {
        region: "SA".into(),
        date: None,
        uploaded: false,
        distribution: Default::default(),
        envelope: 0.1,
        seed: 1,
        system: Default::default(),
        tariff: None,
        user_battery_kw: None,
        other_algorithms: false,
    };
    options.system.capacity_kwh = 0.0;
    let err = simulate(&options, &Default::default(), &|| 0.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("capacity_kwh"), "{err}");
    options.system.capacity_kwh = 20_000.0;
    options.tariff = Some(vec![0.1; 47]);
    let err = simulate(&options, &Default::default(), &|| 0.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("expected 48"), "{err}");
}
