#!/usr/bin/env bash
# Run every test: formatting, the core's wasm32 build, all native tests, and (when the wasm
# crate and page exist) the headless-Chromium tests. Installs what it needs first.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh

echo "[test] cargo fmt --check"
cargo fmt --all --check

if cargo clippy --version >/dev/null 2>&1; then
  echo "[test] cargo clippy, warnings as errors"
  cargo clippy --workspace --all-targets --quiet -- -D warnings
else
  echo "[test] cargo clippy is NOT installed: the lint check is SKIPPED"
fi

echo "[test] the core builds for wasm32-unknown-unknown"
cargo build -p bess-core --target wasm32-unknown-unknown --quiet

if [ -f ../shared/data/aemo/price_and_demand_2023-06-13.csv ]; then
  echo "[test] ../shared/data/aemo is present: the data/ rebuild check runs"
else
  echo "[test] ../shared/data/aemo is NOT present: the data/ rebuild check is SKIPPED"
fi

echo "[test] native tests"
cargo test --workspace --quiet

if [ -d crates/bess-wasm ]; then
  echo "[test] wasm-bindgen tests in headless Chromium"
  bash scripts/wasm-tests.sh
fi
if [ -f tests/e2e/page.test.mjs ]; then
  echo "[test] end-to-end page test in headless Chromium"
  bash scripts/build-web.sh
  cargo build --release --quiet -p bess-trainer
  # A per-test limit and a bound on the whole suite: a browser that never answers fails the run
  # with a message instead of holding it to CI's 90-minute limit (the suite takes ~2 minutes).
  timeout --kill-after=20 1200 node --test --test-timeout=300000 tests/e2e/ ||
    { status=$?; echo "[test] the page test failed or did not finish within 1200 s (exit $status)"; exit "$status"; }
fi
