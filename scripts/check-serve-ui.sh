#!/usr/bin/env bash
# The operator page of `step serve` in a real browser: starts `step serve --model sim
# --scenes DS` on a free loopback port (sim behind the latency model, so the stream can be
# watched), starts headless Chromium with a fresh profile, and drives the page over the
# DevTools protocol with scripts/check-serve-ui.mjs (Node's own WebSocket, no npm
# package): a hand-over through the UI, its streamed updates and the result on screen.
# Usage: scripts/check-serve-ui.sh STEP_BINARY DATASET_DIR [SCREENSHOT.png]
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
browser_pid=""
cleanup() {
  [ -n "$browser_pid" ] && kill "$browser_pid" 2>/dev/null || true
  [ -n "$server_pid" ] && kill "$server_pid" 2>/dev/null || true
  wait 2>/dev/null || true
  rm -rf "$work"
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

"$browser" --headless --no-sandbox --disable-gpu --disable-background-networking \
  --disable-component-update --disable-sync --no-first-run --disable-quic \
  --user-data-dir="$work/profile" --remote-debugging-address=127.0.0.1 \
  --remote-debugging-port=0 about:blank 2> "$work/browser.err" &
browser_pid=$!
for _ in $(seq 1 300); do
  ws=$(grep -o 'ws://127\.0\.0\.1:[0-9]*/' "$work/browser.err" | head -n 1 || true)
  [ -n "$ws" ] && break
  kill -0 "$browser_pid" 2>/dev/null || { cat "$work/browser.err" >&2; exit 1; }
  sleep 0.1
done
[ -n "$ws" ] || { echo "chromium did not open its DevTools port" >&2; exit 1; }
cdp_http=${ws/ws:/http:}
cdp_http=${cdp_http%/}

image=$(find "$ds/images" -name '2.png' | sort | head -n 1)
[ -n "$image" ] || { echo "no images in $ds" >&2; exit 2; }
# Node 22 has WebSocket built in; Node 20 behind a flag.
flag=""
node -e 'process.exit(typeof WebSocket === "function" ? 0 : 1)' || flag=--experimental-websocket
CDP_HTTP="$cdp_http" node $flag --no-warnings "$here/check-serve-ui.mjs" "$url/" "$image" $shot
