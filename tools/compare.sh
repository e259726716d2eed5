#!/usr/bin/env bash
# Our front end vs the usual OpenCV front end on the same recording, in one call.
#
#   tools/compare.sh [RECORDING_DIR] [--rounds N] [--repeat K] [--frames N] [--jpeg Q] [--keep DIR]
#
# Without RECORDING_DIR, a synthetic recording of the paper scenario (60 pairs, PNG, or
# JPEG with --jpeg Q) is rendered into a temporary directory first, with the renderer's
# ground-truth centroids. Then, alternating, N rounds (default 3) of
#   ours:   cargo bench --features bench-internals --bench frontend_vs_opencv -- --recording DIR --repeat K
#   OpenCV: python3 tools/opencv_baseline.py DIR --repeat K            (the ordinary loop)
#   OpenCV: python3 tools/opencv_baseline.py DIR --repeat K --tuned    (numpy inRange
#           bounds and the BBDT labelling: its fastest variant here)
# each timing decode and segmentation of every pair (minimum over K runs, default 5,
# single thread), and prints per-pair times (ms), the ratios ours/OpenCV for both OpenCV
# loops (min, median, max over pairs and rounds) and the centroid agreement (px; and
# against the ground truth when the recording was rendered here). Needs: cargo, python3
# with tools/requirements.txt installed. Uses CARGO_TARGET_DIR when set.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
rec="" rounds=3 repeat=5 frames=60 jpeg="" keep=""
while [[ $# -gt 0 ]]; do
  case "$1" in
    --rounds) rounds="$2"; shift 2 ;;
    --repeat) repeat="$2"; shift 2 ;;
    --frames) frames="$2"; shift 2 ;;
    --jpeg) jpeg="$2"; shift 2 ;;
    --keep) keep="$2"; shift 2 ;;
    --tuned) shift ;;  # both OpenCV loops always run (kept for old command lines)
    -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
    *) rec="$1"; shift ;;
  esac
done

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$root"
bench() { cargo bench --quiet --features bench-internals --bench frontend_vs_opencv -- "$@"; }

truth=""
if [[ -z "$rec" ]]; then
  rec="$work/recording"
  truth="$work/truth.json"
  args=(--make-recording "$rec" --frames "$frames" --truth "$truth")
  [[ -n "$jpeg" ]] && args+=(--jpeg "$jpeg")
  bench "${args[@]}" >&2
fi

for r in $(seq 1 "$rounds"); do
  echo "round $r/$rounds: ours" >&2
  bench --recording "$rec" --repeat "$repeat" --out "$work/ours_$r.json"
  echo "round $r/$rounds: OpenCV, ordinary loop" >&2
  python3 "$here/opencv_baseline.py" "$rec" --repeat "$repeat" --out "$work/opencv_$r.json"
  echo "round $r/$rounds: OpenCV, tuned loop" >&2
  python3 "$here/opencv_baseline.py" "$rec" --repeat "$repeat" --out "$work/tuned_$r.json" --tuned
done

python3 - "$work" "$rounds" "$truth" <<'PY'
import json, math, statistics, sys
work, rounds, truth_path = sys.argv[1], int(sys.argv[2]), sys.argv[3]
load = lambda p: json.load(open(p))
ours = [load(f"{work}/ours_{r}.json") for r in range(1, rounds + 1)]
cvs = {
    "OpenCV": [load(f"{work}/opencv_{r}.json") for r in range(1, rounds + 1)],
    "OpenCV tuned": [load(f"{work}/tuned_{r}.json") for r in range(1, rounds + 1)],
}
truth = {p["frame"]: p["centroids"] for p in load(truth_path)["pairs"]} if truth_path else None

def mmm(xs):
    xs = sorted(xs)
    return f"min {xs[0]:.3f}  median {statistics.median(xs):.3f}  max {xs[-1]:.3f}" if xs else "n/a"

print(f"recording: {ours[0]['recording']}  ({len(ours[0]['pairs'])} pairs, {rounds} rounds, "
      f"each time the min of {ours[0]['repeat']} runs; OpenCV {cvs['OpenCV'][0].get('opencv')}, 1 thread)")
print()
total = lambda p: p["decode_ms"] + p["segment_ms"]
for name, cv in cvs.items():
    print(f"per pair, ms            ours                                      {name}")
    for key in ("decode_ms", "segment_ms"):
        o = [p[key] for d in ours for p in d["pairs"]]
        c = [p[key] for d in cv for p in d["pairs"]]
        print(f"  {key[:-3]:<10}  {mmm(o):<40}  {mmm(c)}")
    o = [total(p) for d in ours for p in d["pairs"]]
    c = [total(p) for d in cv for p in d["pairs"]]
    print(f"  {'total':<10}  {mmm(o):<40}  {mmm(c)}")
    print()
    print(f"ratio ours / {name}, per pair and round")
    for key in ("decode_ms", "segment_ms", "total"):
        rs = []
        for do, dc in zip(ours, cv):
            co = {p["frame"]: p for p in dc["pairs"]}
            for p in do["pairs"]:
                q = co.get(p["frame"])
                if q is None:
                    continue
                rs.append(total(p) / total(q) if key == "total" else p[key] / q[key])
        print(f"  {key.replace('_ms', ''):<10}  {mmm(rs)}")
    print()

def dists(a, b):
    out, missing = [], 0
    for f, ca in a.items():
        cb = b.get(f)
        if cb is None:
            continue
        for k, va in ca.items():
            vb = cb.get(k)
            if va is None or vb is None:
                missing += 1
                continue
            out.append(math.hypot(va[0] - vb[0], va[1] - vb[1]))
    return out, missing

def cents(d):
    return {p["frame"]: p["centroids"] for p in d["pairs"]}

def report(name, a, b):
    ds, missing = dists(a, b)
    if ds:
        print(f"  {name:<22} median {statistics.median(ds):.3f}  max {max(ds):.3f}  "
              f"({len(ds)} centroids, {missing} missing on one side)")
    else:
        print(f"  {name:<22} n/a ({missing} missing)")

print("centroid agreement, px (round 1)")
for name, cv in cvs.items():
    report(f"ours vs {name}", cents(ours[0]), cents(cv[0]))
if truth:
    report("ours vs truth", cents(ours[0]), truth)
    for name, cv in cvs.items():
        report(f"{name} vs truth", cents(cv[0]), truth)
PY
if [[ -n "$keep" ]]; then
  mkdir -p "$keep" && cp "$work"/*.json "$keep"/ && echo "JSON kept in $keep" >&2
fi
