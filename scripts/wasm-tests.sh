#!/usr/bin/env bash
# The wasm build of the simulator, in headless Chromium: parity with the native golden runs.
# wasm-pack's route (it uses the wasm-bindgen-cli on PATH, which setup.sh pins to Cargo.lock's
# version, and Debian's chromedriver; tests/wasm/webdriver.json adds Chromium's flags).
set -euo pipefail
cd "$(dirname "$0")/.."
export CHROMEDRIVER="${CHROMEDRIVER:-$(command -v chromedriver)}"
export WASM_BINDGEN_TEST_TIMEOUT="${WASM_BINDGEN_TEST_TIMEOUT:-120}"
wasm-pack test --headless --chrome tests/wasm --release 2>&1 | grep -v -iE 'dbus|Fontconfig'
