#!/usr/bin/env bash
# Build the deployable site into dist/: exactly what is served, nothing else. Sources are in
# web/ (the page, its worker and styles; web/node_modules holds uPlot, pinned in
# web/package-lock.json); dist/ gets them with the wasm module (wasm-pack, `--target web`),
# uPlot, the trained policies and the calendar. wasm-opt is off (crates/bess-wasm/Cargo.toml
# says why). Copy dist/ to any static web server.
set -euo pipefail
cd "$(dirname "$0")/.."

rm -rf dist && mkdir -p dist/vendor dist/policies
wasm-pack --quiet build crates/bess-wasm --target web --release --no-typescript --no-pack --out-dir ../../dist/pkg
rm -f dist/pkg/.gitignore

cp web/index.html web/app.js web/worker.js web/style.css web/exercises.json dist/
if [ ! -f web/node_modules/uplot/dist/uPlot.iife.min.js ]; then
  npm ci --prefix web --no-audit --no-fund --silent
fi
cp web/node_modules/uplot/dist/uPlot.iife.min.js web/node_modules/uplot/dist/uPlot.min.css web/node_modules/uplot/LICENSE dist/vendor/
# The trained policies, fetched by the page for the chosen region and distribution.
# Each policy is <name>.json beside <name>.safetensors; index.json lists the names.
names=()
for weights in policies/*.safetensors; do
  [ -e "$weights" ] || continue
  name=$(basename "$weights" .safetensors)
  cp "$weights" "policies/$name.json" dist/policies/
  names+=("\"$name\"")
done
[ ${#names[@]} -gt 0 ] || echo "[build-web] no policies in policies/: the page runs without SAC"
(IFS=,; echo "[${names[*]}]") > dist/policies/index.json
# The Adam reference schedules, with index.json naming the pairs they exist for (the page
# asks for no other, so a pair without any is not a failed request).
if [ -d policies/adam ]; then
  cp -r policies/adam dist/policies/adam
  adam=()
  for schedule in policies/adam/*.json; do
    [ -e "$schedule" ] || continue
    adam+=("\"$(basename "$schedule" .json)\"")
  done
  (IFS=,; echo "[${adam[*]}]") > dist/policies/adam/index.json
fi
# The algorithm comparisons' seed-1 policies of DDPG, TD3, PPO and A2C (`trainer sweep`): the
# paper's day (policies/comparison, <algo>/<REGION>_<dist>) and the calendar
# (policies/calendar/comparison, <algo>/ALL_mixed); comparison/index.json lists them.
others=()
for weights in policies/comparison/*/seed1/*.safetensors policies/calendar/comparison/*/seed1/*.safetensors; do
  [ -e "$weights" ] || continue
  algo=$(basename "$(dirname "$(dirname "$weights")")")
  # SAC's own policies are the shipped ones above; the comparison's SAC would replace them.
  [ "$algo" = sac ] && continue
  name=$(basename "$weights" .safetensors)
  mkdir -p "dist/policies/comparison/$algo"
  cp "$weights" "${weights%.safetensors}.json" "dist/policies/comparison/$algo/"
  others+=("\"$algo/$name\"")
done
mkdir -p dist/policies/comparison
(IFS=,; echo "[${others[*]}]") > dist/policies/comparison/index.json
# The calendar, a region-month file at a time (the page fetches only the month it shows),
# and each day's battery value for the year-at-a-glance view.
cp -r data/calendar dist/calendar
cp data/battery_value.json dist/calendar/battery_value.json
echo "[build-web] dist/ is ready: $(du -sh dist | cut -f1), of which $(du -sh dist/pkg | cut -f1) wasm and glue"
