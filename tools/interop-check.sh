#!/usr/bin/env bash
# The check with independent readers (CI runs it after the tests): every MCAP the project
# writes read by rosbags and mcap-ros2-support, the logs imported by `rerun mcap convert`,
# every .rrd verified by the Rerun CLI and SDK of the same version, and a live Zenoh peer
# with no stereoservo code against `run` (tools/live_peer.py).
# Needs: pip install -r tools/requirements-interop.txt
# Exit: 0 all checks passed, else the first failing check's code.
set -euo pipefail
cd "$(dirname "$0")/.."
# The debug binary as the test command builds it (`cargo test --all-features`: its feature
# resolution takes in the dev-dependencies and the live feature, so after the tests nothing
# is rebuilt; a plain `cargo build` would rebuild part of rerun's tree).
cargo test --quiet --all-features --no-run
bin="${CARGO_TARGET_DIR:-target}/debug/stereoservo"
python3 tools/check_ros2.py --bin "$bin"
STEREOSERVO_BIN="$bin" tools/check_rrd.sh
# A live peer with no stereoservo code (eclipse-zenoh + rosbags' CDR): plays fixtures/paper
# into `run` over Zenoh on 127.0.0.1 and checks the commands against `process`'s.
work="$(mktemp -d)"; trap 'rm -rf "$work"' EXIT
python3 tools/live_peer.py --bin "$bin" --work "$work"
