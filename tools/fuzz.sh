#!/usr/bin/env bash
# Runs the fuzz targets of tests/fuzz.rs for a given time (debug test profile, stable Rust).
#   tools/fuzz.sh TARGET SECONDS [SEED]
# TARGET: recording_dir, mcap, image, config, segmentation, ros2_bag, live, manifest, or all
# (each for SECONDS);
# or `pending` to replay tests/fuzz_corpus/pending/ (inputs whose fix is still to come).
# Prints the cases run, cases/s, how deep they got and failures per target; failing inputs
# are saved under tests/fuzz_corpus/<target>/<seed>-<case>[.bin]. Exits non-zero when a
# case failed. Built with --all-features (the `live` target needs feature `live`).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -lt 1 ] || { [ "$1" != pending ] && [ $# -lt 2 ]; }; then
    sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'
    exit 2
fi
export STEREOSERVO_FUZZ_TARGET="$1"
export STEREOSERVO_FUZZ_SECONDS="${2:-60}"
if [ $# -ge 3 ]; then
    export STEREOSERVO_FUZZ_SEED="$3"
fi
exec cargo test --all-features --test fuzz -- --ignored --exact fuzz_long --nocapture
