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
# The ROS 2 bags (rosbags' rosbag2 writer: pip install rosbags==0.11.*), from fixtures/paper.
python3 tools/make_ros2_bag.py --src fixtures/paper --out fixtures/ros2-bag --tf-out fixtures/ros2-bag-tf
du -sh fixtures/*
