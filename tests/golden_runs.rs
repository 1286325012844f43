//! Writes (with `UPDATE_GOLDEN=1`) or checks the golden runs that the browser test compares
//! against: the native side of the native/wasm parity check.

use bess_wasm_tests::{CASES, first_difference, golden_json, golden_name};
use std::path::Path;

#[test]
fn native_runs_equal_golden_files() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("golden");
    let update = std::env::var_os("UPDATE_GOLDEN").is_some();
    for case in CASES {
        let path = dir.join(golden_name(case));
        let json = golden_json(case);
        if update {
            std::fs::write(&path, &json).unwrap();
            continue;
        }
        let golden = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("{}: {e}; run with UPDATE_GOLDEN=1", path.display()));
        if let Some(diff) = first_difference(&json, &golden) {
            panic!(
                "{} is stale at {diff}; if the change is intended, run with UPDATE_GOLDEN=1",
                path.display()
            );
        }
    }
}
