#!/usr/bin/env bash
# The operator page of `step serve` in a real browser: starts `step serve --model sim
# --scenes DS` on a free loopback port (sim behind the latency model, so the stream can be
# watched), and scripts/check-serve-ui.mjs starts headless Chromium with a fresh profile
# and drives the page over the DevTools protocol on the browser's debugging pipe (plain
# Node, no npm package): a hand-over through the UI, its streamed updates and the result
# on screen. The scenario served is the one the dataset's dataset.json names (the block
# world, Blocksworld, ...); with EXPECT_SCENARIO=NAME the page must name that one.
# Usage: [EXPECT_SCENARIO=NAME] scripts/check-serve-ui.sh STEP_BINARY DATASET_DIR [SCREENSHOT.png]
set -euo pipefail
step=${1:?usage: $0 STEP_BINARY DATASET_DIR [SCREENSHOT.png]}
ds=$(cd "${2:?usage: $0 STEP_BINARY DATASET_DIR [SCREENSHOT.png]}" && pwd)
shot=${3:-}
here=$(cd "$(dirname "$0")" && pwd)
browser=$(command -v chromium || command -v chromium-browser || true)
[ -n "$browser" ] || { echo "chromium is not installed (apt-get install chromium)" >&2; exit 2; }
command -v node >/dev/null || { echo "node is not installed (apt-get install nodejs)" >&2; exit 2; }
work=$(mktemp -d)
server_pid=""
cleanup() {
  [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null || true
  wait 2>/dev/null || true
  rm -rf "$work" 2>/dev/null || true  # a browser may still be closing its profile
}
trap cleanup EXIT

"$step" serve --model sim --scenes "$ds" --addr 127.0.0.1:0 --sim-latency 0.2 \
  > "$work/serve.out" 2> "$work/serve.err" &
server_pid=$!
for _ in $(seq 1 300); do
  url=$(grep -o 'http://127\.0\.0\.1:[0-9]*' "$work/serve.out" | head -n 1 || true)
  [ -n "$url" ] && break
  kill -0 "$server_pid" 2>/dev/null || { cat "$work/serve.err" >&2; exit 1; }
  sleep 0.1
done
[ -n "$url" ] || { echo "step serve did not start" >&2; exit 1; }

image=$(find "$ds/images" -name '2.png' | sort | head -n 1)
[ -n "$image" ] || { echo "no images in $ds" >&2; exit 2; }
mkdir "$work/profile"
CHROMIUM="$browser" PROFILE_DIR="$work/profile" node "$here/check-serve-ui.mjs" "$url/" "$image" $shot
