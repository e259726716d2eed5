#!/usr/bin/env bash
# What a person sees of the project's Rerun logs in the Rerun web viewer, checked in a real
# browser (headless Chromium on SwiftShader): tools/rrd_browser_check.py on the log of a
# short rendered closed loop on hidden JPEG frames with clutter (`simulate --render
# --scenario cluttered-jpeg --max-steps 1 --seed 1 --rrd`, debug binary): the camera images
# keep their own colours where no mark is, the marks show, no error marker.
# Usage: tools/rrd-browser-check.sh [--install] [OUT_DIR]   (default: a temporary directory)
#   --install: first `apt-get update && apt-get install -y chromium` (when there is no chromium) and
#   `python3 -m pip install -r tools/requirements-browser.txt` (as CI runs it; root).
# Needs rerun-sdk==0.36.3 (tools/requirements-interop.txt). Screenshots stay in OUT_DIR.
# Exit: 0 all checks passed, 1 a check failed, 2 a tool is missing or a run failed.
set -uo pipefail
cd "$(dirname "$0")/.."

if [ "${1:-}" = "--install" ]; then
    shift
    if ! command -v chromium >/dev/null; then
        { apt-get update -qq && apt-get install -y -qq chromium >/dev/null; } \
            || { echo "rrd-browser-check: apt-get install chromium failed" >&2; exit 2; }
    fi
    python3 -m pip install --quiet -r tools/requirements-browser.txt || { echo "rrd-browser-check: pip install failed" >&2; exit 2; }
fi
for tool in cargo python3 rerun chromium; do
    command -v "$tool" >/dev/null || { echo "rrd-browser-check: $tool not found (see the header of $0)" >&2; exit 2; }
done

if [ $# -ge 1 ]; then
    out=$1
    mkdir -p "$out" || exit 2
else
    out=$(mktemp -d) || exit 2
    trap 'rm -rf "$out"' EXIT
fi
rm -f "$out"/cluttered-jpeg.rrd "$out"/cluttered-jpeg.json

# The debug binary, built as the test command builds it (nothing is rebuilt in CI).
if [ -n "${STEREOSERVO_BIN:-}" ]; then
    bin=$STEREOSERVO_BIN
else
    cargo test --quiet --all-features --no-run || { echo "rrd-browser-check: cargo build failed" >&2; exit 2; }
    bin="${CARGO_TARGET_DIR:-target}/debug/stereoservo"
fi
[ -x "$bin" ] || { echo "rrd-browser-check: no binary at $bin" >&2; exit 2; }

echo "+ $bin simulate --render --scenario cluttered-jpeg --max-steps 1 --seed 1 --rrd $out/cluttered-jpeg.rrd"
"$bin" simulate --render --scenario cluttered-jpeg --max-steps 1 --seed 1 \
    --rrd "$out/cluttered-jpeg.rrd" --summary "$out/cluttered-jpeg.json" >/dev/null \
    || { echo "rrd-browser-check: simulate failed" >&2; exit 2; }
python3 tools/rrd_browser_check.py "$out/cluttered-jpeg.rrd" --out "$out"
