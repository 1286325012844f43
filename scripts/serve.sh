#!/usr/bin/env bash
# The main job: build the demo site into dist/ and serve it on http://127.0.0.1:${PORT:-8000}/.
set -euo pipefail
cd "$(dirname "$0")/.."
SKIP_BROWSER=1 bash scripts/setup.sh
bash scripts/build-web.sh
port="${PORT:-8000}"
echo "Serving the simulator at http://127.0.0.1:$port/ (Ctrl-C stops it)"
exec python3 -m http.server "$port" --bind 127.0.0.1 --directory dist
