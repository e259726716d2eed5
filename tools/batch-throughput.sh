#!/usr/bin/env bash
# Throughput of `stereoservo batch` with the release binary, as a user runs it (process
# start-up included): the three fixtures (paper, distortion, bad-input: 280 frames) listed
# COPIES times, run with --jobs 1 and --jobs 2 (batch default: one decode and one
# segmentation thread per recording) and as one `process` after another, interleaved
# round by round. Prints per setting the best wall time, its CPU time (user + sys) and the
# cores it kept busy (CPU / wall), then the ratios.
#
#   cargo build --release && tools/batch-throughput.sh [ROUNDS=3] [COPIES=3]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds="${1:-3}"; copies="${2:-3}"
bin="${STEREOSERVO_BIN:-${CARGO_TARGET_DIR:-target}/release/stereoservo}"
[ -x "$bin" ] || { echo "batch-throughput: no binary at $bin (cargo build --release)" >&2; exit 2; }
work="$(mktemp -d)"; trap 'rm -rf "$work"' EXIT
{ echo "name,recording,config"
  for k in $(seq 1 "$copies"); do for f in paper distortion bad-input; do
    echo "c$k-$f,$PWD/fixtures/$f,"; done; done; } > "$work/m.csv"
sequential() { tail -n +2 "$work/m.csv" | while IFS=, read -r n rec _; do
  "$bin" process "$rec" --summary "$work/seq-$n.json"; done; }
echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
for r in $(seq 1 "$rounds"); do
  /usr/bin/time -f "%e %U %S" -o "$work/t.txt" "$bin" batch "$work/m.csv" --out "$work/j1" --force --jobs 1 >/dev/null 2>&1
  echo "jobs1 $(cat "$work/t.txt")" >> "$work/times"
  /usr/bin/time -f "%e %U %S" -o "$work/t.txt" "$bin" batch "$work/m.csv" --out "$work/j2" --force --jobs 2 >/dev/null 2>&1
  echo "jobs2 $(cat "$work/t.txt")" >> "$work/times"
  export -f sequential; export bin work
  /usr/bin/time -f "%e %U %S" -o "$work/t.txt" bash -c sequential >/dev/null 2>&1
  echo "process $(cat "$work/t.txt")" >> "$work/times"
done
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
python3 - "$work/times" "$rounds" "$copies" <<'PY'
import sys
rows = [l.split() for l in open(sys.argv[1])]
best = {}
for name, wall, user, sys_ in rows:
    wall, cpu = float(wall), float(user) + float(sys_)
    if name not in best or wall < best[name][0]:
        best[name] = (wall, cpu)
print(f"{3 * int(sys.argv[3])} recordings, best of {sys.argv[2]} rounds")
for name in ("jobs1", "jobs2", "process"):
    w, c = best[name]
    print(f"{name:8s} wall {w:6.2f} s  cpu {c:6.2f} s  cores busy {c / w:4.2f}")
print(f"ratio jobs 2 / jobs 1:            {best['jobs1'][0] / best['jobs2'][0]:.2f}x")
print(f"ratio jobs 2 / process one by one: {best['process'][0] / best['jobs2'][0]:.2f}x")
PY
