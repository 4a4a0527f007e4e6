#!/usr/bin/env bash
# Open a run's report.html in headless Chromium and check that it renders: the page
# loads, and its own load-time check finds every image (plots, storyboards) decoded and
# every storyboard readable: drawn at its natural width (in a scrolling box, never
# squeezed to the page) inside a link to the full-size image.
# Usage: scripts/check-report-html.sh RUN_DIR
set -euo pipefail
run=${1:?usage: $0 RUN_DIR}
html="$(cd "$run" && pwd)/report.html"
[ -f "$html" ] || { echo "no report.html in $run" >&2; exit 2; }
browser=$(command -v chromium || command -v chromium-browser || true)
[ -n "$browser" ] || { echo "chromium is not installed (apt-get install chromium)" >&2; exit 2; }
profile=$(mktemp -d)
trap 'rm -rf "$profile"' EXIT
dom=$("$browser" --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --user-data-dir="$profile" --virtual-time-budget=10000 --dump-dom "file://$html" 2>/dev/null)
status=$(printf '%s' "$dom" | grep -o 'data-images="[^"]*"' | head -n 1 || true)
boards=$(printf '%s' "$dom" | grep -o 'data-storyboards="[^"]*"' | head -n 1 || true)
case "$status" in
  'data-images="ok '*)
    n=${status#data-images=\"ok }; n=${n%\"}
    case "$boards" in
      'data-storyboards="ok '*)
        b=${boards#data-storyboards=\"ok }; b=${b%\"}
        if [ "$n" -gt 0 ]; then
          echo "report.html renders: $n images loaded, $b storyboards at full size and linked"
          exit 0
        fi ;;
      *) echo "report.html storyboards are not readable: ${boards:-no storyboard check ran}" >&2
         exit 1 ;;
    esac ;;
esac
echo "report.html did not render cleanly: ${status:-no load-time check ran}" >&2
exit 1
