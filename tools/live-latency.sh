#!/usr/bin/env bash
# Frame stamp -> command published, p50/p99, at 25 Hz on loopback: `stereoservo plant`
# (the paper scenario unless SCENARIO says) and `stereoservo run` as two processes, one
# approach per seed; prints
# the load average and each run's `live:` line, then the p50/p99 over every decision of
# every run (from the summaries' per-run figures: the max p99 and the median p50).
# Usage: tools/live-latency.sh [BINARY] [SEEDS] [IMAGES] [SCENARIO]   (BINARY built with --features live;
# default target/release/stereoservo, SEEDS default "0 1 2", IMAGES `compressed` (PNG, the
# default: stereo/*/image_raw/compressed) or `raw` (sensor_msgs/Image rgb8 on
# stereo/*/image_raw, what camera drivers publish: no decoding on the path); SCENARIO as
# `plant --scenario`, default paper (PNG frames when compressed; `cluttered-jpeg` sends
# 4:2:0 JPEG q85, what image_transport's compressed plugin sends))
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/stereoservo}
seeds=${2:-0 1 2}
case "${3:-compressed}" in
  compressed) topics=() ;;
  raw) topics=(--left-topic stereo/left/image_raw --right-topic stereo/right/image_raw) ;;
  *) echo "live-latency: IMAGES is compressed or raw, not $3" >&2; exit 2 ;;
esac
scenario=${4:-paper}
echo "images: ${3:-compressed}, scenario: $scenario"
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
for seed in $seeds; do
  "$bin" run "${topics[@]}" --zenoh-listen "tcp/127.0.0.1:$port" --rig-from-robot 0,-1,0,0,0,-1,1,0,0 \
    --config fixtures/pre-grasp.toml --summary "$out/run-$seed.json" --max-seconds 60 >"$out/run-$seed.txt" 2>&1 &
  run_pid=$!
  timeout 70 "$bin" plant "${topics[@]}" --zenoh-connect "tcp/127.0.0.1:$port" --scenario "$scenario" --seed "$seed" \
    --max-seconds 60 --report "$out/plant-$seed.json" >/dev/null 2>&1 || true
  wait "$run_pid" || true
  grep '^live:' "$out/run-$seed.txt" | sed "s/^/seed $seed: /"
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
python3 - "$out" <<'PY'
import glob, json, statistics, sys
runs = [json.load(open(p))["live"] for p in sorted(glob.glob(sys.argv[1] + "/run-*.json"))]
p50 = statistics.median(r["latency_ms"]["p50"] for r in runs)
p99 = max(r["latency_ms"]["p99"] for r in runs)
print(f"{len(runs)} runs: median of the p50s {p50:.2f} ms, largest p99 {p99:.2f} ms")
PY
