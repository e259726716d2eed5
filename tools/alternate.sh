#!/usr/bin/env bash
# Two builds of stereoservo alternated on the same recordings, in one call: each round runs
# `process REC` with the old binary, then with the new one, and keeps the per-stage p50
# (ms) and the pairs/s that `process` prints; at the end, per recording and figure, the
# medians over the rounds and new/old.
#
#   tools/alternate.sh OLD_BINARY NEW_BINARY ROUNDS [RECORDING ...]   (default fixtures/paper)
#
# OLD_BINARY is a release build of the code before a change (a `git worktree` of it,
# `cargo build --release --all-features`), NEW_BINARY the one after. Needs python3.
set -euo pipefail
old="$1" new="$2" rounds="$3"
shift 3
recs=("$@")
[ ${#recs[@]} -gt 0 ] || recs=(fixtures/paper)
out="$(mktemp)" tmp="$(mktemp -d)"
trap 'rm -rf "$out" "$tmp"' EXIT
for rec in "${recs[@]}"; do
  for _ in $(seq 1 "$rounds"); do
    for which in old new; do
      bin="$old"; [ "$which" = new ] && bin="$new"
      "$bin" process "$rec" --summary "$tmp/s.json" 2>&1 | awk -v b="$which" -v r="$rec" '
        /^(decode|segment|control|sink) /{printf "%s %s %s %s\n", r, b, $1, $3}
        /pairs\/s/{printf "%s %s pairs_per_s %s\n", r, b, $6}' >> "$out"
    done
  done
done
python3 - "$out" <<'PY'
import collections, statistics, sys
d = collections.defaultdict(list)
for line in open(sys.argv[1]):
    r, b, k, v = line.split()
    d[(r, k, b)].append(float(v))
for (r, k, b) in sorted(d):
    if b != "old":
        continue
    o, n = statistics.median(d[(r, k, "old")]), statistics.median(d[(r, k, "new")])
    unit = "" if k == "pairs_per_s" else " ms p50"
    ratio = f"{n / o:.3f}" if o > 0 else "n/a (old 0)"
    print(f"{r} {k}: old {o:.3f}, new {n:.3f}{unit}, new/old {ratio} ({len(d[(r, k, b)])} rounds)")
PY
