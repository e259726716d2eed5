#!/usr/bin/env bash
# Regenerates the bundled recordings in fixtures/ with the project's own renderer.
#   bash tools/make-fixtures.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release
bin=target/release/stereoservo
rm -rf fixtures/paper fixtures/distortion fixtures/bad-input
"$bin" simulate --render --scenario paper --config fixtures/fixture.toml --record fixtures/paper
"$bin" simulate --render --scenario distortion --config fixtures/fixture.toml --record fixtures/distortion
python3 tools/make_bad_input.py fixtures/paper fixtures/bad-input
du -sh fixtures/*
