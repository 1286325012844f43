#!/usr/bin/env bash
# The wasm build of the simulator, in headless Chromium: parity with the native golden runs.
# wasm-pack's route (it uses the wasm-bindgen-cli on PATH, which setup.sh pins to Cargo.lock's
# version, and Debian's chromedriver; tests/wasm/webdriver.json adds Chromium's flags).
#
# Why a wall-clock bound and one retry: wasm-bindgen-test-runner's own timeout
# (WASM_BINDGEN_TEST_TIMEOUT) covers a test, not the driver's start or the browser's session;
# a chromedriver that never answers once hung a CI run here until its 90-minute limit. Each
# attempt is bounded, and only an attempt that ran out of time is tried again: a test that
# fails, fails the run at once.
set -uo pipefail
cd "$(dirname "$0")/.."
export CHROMEDRIVER="${CHROMEDRIVER:-$(command -v chromedriver)}"
export WASM_BINDGEN_TEST_TIMEOUT="${WASM_BINDGEN_TEST_TIMEOUT:-120}"

# Build the test binaries first, outside the bound: a cold build on 2 cores is minutes.
cargo test --release --target wasm32-unknown-unknown -p bess-wasm-tests --no-run --quiet ||
  { echo "[wasm-tests] the wasm test build failed"; exit 1; }

bound="${WASM_TESTS_BOUND_SECONDS:-900}"
for attempt in 1 2; do
  timeout --kill-after=20 "$bound" \
    wasm-pack test --headless --chrome tests/wasm --release 2>&1 | grep -v -iE 'dbus|Fontconfig'
  status="${PIPESTATUS[0]}"
  [ "$status" -eq 0 ] && exit 0
  if [ "$status" -ne 124 ] && [ "$status" -ne 137 ]; then
    echo "[wasm-tests] failed (exit $status)"
    exit "$status"
  fi
  echo "[wasm-tests] attempt $attempt did not finish within ${bound}s (browser or driver hung)"
  pkill -f chromedriver || true
done
echo "[wasm-tests] no attempt finished within ${bound}s"
exit 1
