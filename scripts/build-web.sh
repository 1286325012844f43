#!/usr/bin/env bash
# Build the static page: the wasm module (cargo + wasm-bindgen, no wasm-pack needed) into
# web/pkg/ and uPlot (pinned in web/package-lock.json) into web/vendor/. The result, web/,
# is plain static files for any web server.
set -euo pipefail
cd "$(dirname "$0")/.."

cargo build -p bess-wasm --release --target wasm32-unknown-unknown --quiet
wasm-bindgen --target web --no-typescript --out-dir web/pkg target/wasm32-unknown-unknown/release/bess_wasm.wasm

if [ ! -f web/node_modules/uplot/dist/uPlot.iife.min.js ]; then
  npm ci --prefix web --no-audit --no-fund --silent
fi
# The trained policies, fetched by the page for the chosen region and distribution.
rm -rf web/policies && mkdir -p web/policies
cp policies/*.json policies/*.safetensors web/policies/ 2>/dev/null || echo "[build-web] no policies in policies/: the page runs without SAC"
if [ -d policies/adam ]; then cp -r policies/adam web/policies/adam; fi
mkdir -p web/vendor
cp web/node_modules/uplot/dist/uPlot.iife.min.js web/node_modules/uplot/dist/uPlot.min.css web/node_modules/uplot/LICENSE web/vendor/
echo "[build-web] web/ is ready: $(du -sh web/pkg | cut -f1) of wasm and glue in web/pkg"
