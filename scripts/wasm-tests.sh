#!/usr/bin/env bash
# The wasm build of the simulator, in headless Chromium: parity with the native golden runs.
# wasm-pack's route (it uses the wasm-bindgen-cli on PATH, which setup.sh pins to Cargo.lock's
# version, and Debian's chromedriver; tests/wasm/webdriver.json adds Chromium's flags).
#
# Why a wall-clock bound and a second route: wasm-bindgen-test-runner's own timeout
# (WASM_BINDGEN_TEST_TIMEOUT) covers a test, not the driver's start or the browser's session;
# something in this step once hung a CI run here until its 90-minute limit, printing nothing
# (the filter below held the output: it is line-buffered now). Each attempt is bounded, and
# only an attempt that ran out of time is tried again, by the plain route without wasm-pack
# (cargo's runner for wasm32 is wasm-bindgen-test-runner, .cargo/config.toml): a test that
# fails, fails the run at once.
set -uo pipefail
cd "$(dirname "$0")/.."
export CHROMEDRIVER="${CHROMEDRIVER:-$(command -v chromedriver)}"
export WASM_BINDGEN_TEST_TIMEOUT="${WASM_BINDGEN_TEST_TIMEOUT:-120}"
bound="${WASM_TESTS_BOUND_SECONDS:-900}"
quiet() { grep --line-buffered -v -iE 'dbus|Fontconfig'; }

# Build the test binaries first, outside the bound: a cold build on 2 cores is minutes.
cargo test --release --target wasm32-unknown-unknown -p bess-wasm-tests --no-run --quiet ||
  { echo "[wasm-tests] the wasm test build failed"; exit 1; }

# Runs "$@" within the bound; returns its exit status (124 or 137: it ran out of time).
bounded() {
  timeout --kill-after=20 "$bound" "$@" 2>&1 | quiet
  return "${PIPESTATUS[0]}"
}

for route in wasm-pack cargo; do
  if [ "$route" = wasm-pack ]; then
    bounded wasm-pack test --headless --chrome tests/wasm --release
  else
    # webdriver.json is read from the working directory.
    (cd tests/wasm && bounded cargo test --release --target wasm32-unknown-unknown)
  fi
  status=$?
  [ "$status" -eq 0 ] && exit 0
  if [ "$status" -ne 124 ] && [ "$status" -ne 137 ]; then
    echo "[wasm-tests] failed ($route, exit $status)"
    exit "$status"
  fi
  echo "[wasm-tests] $route's run did not finish within ${bound}s (the browser or its driver hung)"
  pkill -f chromedriver || true
done
echo "[wasm-tests] no route finished within ${bound}s"
exit 1
