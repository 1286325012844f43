#!/usr/bin/env bash
# Install what a fresh machine lacks for building and testing, skipping what is present.
# Called by scripts/test.sh and scripts/serve.sh; safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

say() { printf '[setup] %s\n' "$*"; }

if rustup target list --installed | grep -qx wasm32-unknown-unknown; then
  say "wasm32-unknown-unknown target: present"
else
  say "adding the wasm32-unknown-unknown target"
  rustup target add wasm32-unknown-unknown
fi

# wasm-bindgen-cli must match the wasm-bindgen version Cargo.lock pins.
wb_version=$(awk '$0 == "name = \"wasm-bindgen\"" { getline; gsub(/[^0-9.]/, "", $0); print; exit }' Cargo.lock)
if [ -n "$wb_version" ]; then
  if wasm-bindgen --version 2>/dev/null | grep -qx "wasm-bindgen $wb_version"; then
    say "wasm-bindgen-cli $wb_version: present"
  else
    say "installing wasm-bindgen-cli $wb_version (about 7 minutes on 2 cores)"
    # With --locked it fails on this registry (its lock wants a webpki-roots version that is not served).
    cargo install wasm-bindgen-cli --version "$wb_version" --locked 2>/dev/null || cargo install wasm-bindgen-cli --version "$wb_version"
  fi
fi

# wasm-pack builds the page and runs the browser tests (it finds the wasm-bindgen-cli above).
if command -v wasm-pack >/dev/null; then
  say "wasm-pack: present ($(wasm-pack --version))"
else
  say "installing wasm-pack (about 4 minutes on 2 cores)"
  cargo install wasm-pack --locked
fi

if [ "${SKIP_BROWSER:-0}" != 1 ]; then
  if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
    say "chromium and chromedriver: present"
  else
    say "installing Debian's chromium and chromium-driver"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends chromium chromium-driver >/dev/null
  fi
  if [ -f tests/e2e/package-lock.json ]; then
    if [ -d tests/e2e/node_modules/playwright-core ]; then
      say "npm packages for the page test: present"
    else
      say "installing npm packages for the page test"
      npm ci --prefix tests/e2e --no-audit --no-fund
    fi
  fi
fi
