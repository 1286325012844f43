#!/usr/bin/env bash
# The wasm build of the simulator, in headless Chromium: parity with the native golden runs.
set -euo pipefail
cd "$(dirname "$0")/../tests/wasm"
export CHROMEDRIVER="${CHROMEDRIVER:-$(command -v chromedriver)}"
export WASM_BINDGEN_TEST_TIMEOUT="${WASM_BINDGEN_TEST_TIMEOUT:-120}"
cargo test --target wasm32-unknown-unknown --release 2>&1 | grep -v -iE 'dbus|Fontconfig' 
