#!/usr/bin/env bash
# Makes the project's Rerun logs and checks them with the Rerun tools (rerun-sdk==0.36.3,
# tools/requirements-interop.txt: `pip install -r tools/requirements-interop.txt`):
#   1. `process fixtures/paper --rrd` (debug binary), with its summary;
#   2. `simulate --render --rrd` (a short rendered closed loop), with its summary;
# each then `rerun rrd verify`, and tools/check_rrd.py (both cameras as Pinhole under a
# Transform3D, the images and centroids under the pinholes, one arrow per command, the
# recording named after the recording).
# Usage: tools/check_rrd.sh [OUT_DIR]   (default: a temporary directory, removed at the end)
# Exit: 0 all checks passed, 1 a check failed, 2 a tool is missing or a run failed.
set -uo pipefail
cd "$(dirname "$0")/.."

for tool in cargo python3 rerun; do
    command -v "$tool" >/dev/null || { echo "check_rrd: $tool not found" >&2; exit 2; }
done
python3 -c 'import rerun, sys; sys.exit(rerun.__version__ != "0.36.3")' 2>/dev/null || {
    echo "check_rrd: the Python package rerun-sdk==0.36.3 is needed (tools/requirements-interop.txt)" >&2
    exit 2
}

if [ $# -ge 1 ]; then
    out=$1
    mkdir -p "$out" || exit 2
else
    out=$(mktemp -d) || exit 2
    trap 'rm -rf "$out"' EXIT
fi
rm -f "$out"/paper.rrd "$out"/paper.json "$out"/render.rrd "$out"/render.json

# The debug binary: the one given in STEREOSERVO_BIN, else built once as the test command
# builds it (`cargo test --all-features --no-run`: the same feature resolution, so nothing
# is rebuilt).
if [ -n "${STEREOSERVO_BIN:-}" ]; then
    bin=$STEREOSERVO_BIN
else
    cargo test --quiet --all-features --no-run || { echo "check_rrd: cargo build failed" >&2; exit 2; }
    bin="${CARGO_TARGET_DIR:-target}/debug/stereoservo"
fi
[ -x "$bin" ] || { echo "check_rrd: no binary at $bin" >&2; exit 2; }

run() {
    echo "+ $*"
    "$@" >/dev/null || { echo "check_rrd: failed: $*" >&2; exit 2; }
}
run "$bin" process fixtures/paper --rrd "$out/paper.rrd" --summary "$out/paper.json"
run "$bin" simulate --render --scenario paper --max-steps 4 --seed 1 \
    --rrd "$out/render.rrd" --summary "$out/render.json"

status=0
check() { # rrd summary recording-name
    echo "+ rerun rrd verify $1"
    rerun rrd verify "$1" || { echo "FAIL $1: rerun rrd verify" >&2; status=1; }
    echo "+ tools/check_rrd.py $1"
    python3 tools/check_rrd.py "$1" --summary "$2" --recording-name "$3" || status=1
}
check "$out/paper.rrd" "$out/paper.json" paper
check "$out/render.rrd" "$out/render.json" "simulate paper seed 1"

if [ $status -eq 0 ]; then echo "check_rrd: all checks passed"; fi
exit $status
