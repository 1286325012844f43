#!/usr/bin/env bash
# Build the static page: the wasm module (wasm-pack, `--target web`) into web/pkg/ and uPlot
# (pinned in web/package-lock.json) into web/vendor/. The result, web/, is plain static files
# for any web server. wasm-opt is off (crates/bess-wasm/Cargo.toml says why).
set -euo pipefail
cd "$(dirname "$0")/.."

wasm-pack --quiet build crates/bess-wasm --target web --release --no-typescript --no-pack --out-dir ../../web/pkg

if [ ! -f web/node_modules/uplot/dist/uPlot.iife.min.js ]; then
  npm ci --prefix web --no-audit --no-fund --silent
fi
# The trained policies, fetched by the page for the chosen region and distribution.
rm -rf web/policies && mkdir -p web/policies
cp policies/*.json policies/*.safetensors web/policies/ 2>/dev/null || echo "[build-web] no policies in policies/: the page runs without SAC"
if [ -d policies/adam ]; then cp -r policies/adam web/policies/adam; fi
# The calendar, a region-month file at a time (the page fetches only the month it shows).
rm -rf web/calendar && cp -r data/calendar web/calendar
mkdir -p web/vendor
cp web/node_modules/uplot/dist/uPlot.iife.min.js web/node_modules/uplot/dist/uPlot.min.css web/node_modules/uplot/LICENSE web/vendor/
echo "[build-web] web/ is ready: $(du -sh web/pkg | cut -f1) of wasm and glue in web/pkg"
