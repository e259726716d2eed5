#!/usr/bin/env python3
"""The usual OpenCV front end over a stereo recording (directory form), as the baseline
that stereoservo's front end is compared with (tools/compare.sh).

Per frame pair: cv2.imdecode of both frames (timed as "decode"), then per image
cvtColor to HSV, inRange for red (two hue bands, wrapping through 0) and yellow, a 3x3
morphological opening of each mask, connectedComponentsWithStats (8-connectivity) and
the largest blob's centroid (timed together as "segment"). The thresholds are those of
stereoservo's default VisionConfig: red hue 340..18 deg, yellow 42..72 deg, S >= 0.35,
V >= 40 (OpenCV's 8-bit HSV has H in degrees / 2, S and V in 0..255).

Single thread (cv2.setNumThreads(1)); each time is the minimum over --repeat runs.
Output: JSON on stdout or to --out, the same schema as
`cargo bench --features bench-internals --bench frontend_vs_opencv -- --recording DIR`.

    pip install -r tools/requirements.txt
    python3 tools/opencv_baseline.py RECORDING_DIR [--repeat 5] [--out FILE] [--tuned]
"""

import argparse
import csv
import json
import os
import sys
import time

import cv2
import numpy as np

MIN_AREA_PX = 50
SAT_MIN = int(np.ceil(0.35 * 255))  # 90
VAL_MIN = 40
# Hue in OpenCV units (deg / 2), inclusive bounds.
RED_BANDS = [(170, 180), (0, 9)]  # 340..360 and 0..18 deg
YELLOW_BANDS = [(21, 36)]  # 42..72 deg
KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


# --tuned: bounds as numpy arrays (inRange is ~2x faster than with tuples) and the
# BBDT labelling algorithm (~3x faster with stats than the default in OpenCV 5.1).
TUNED = False


def bounds(lo, hi):
    lo, hi = (lo, SAT_MIN, VAL_MIN), (hi, 255, 255)
    if TUNED:
        return np.array(lo, np.uint8), np.array(hi, np.uint8)
    return lo, hi


def mask_of(hsv, bands):
    m = None
    for lo, hi in bands:
        b = cv2.inRange(hsv, *bounds(lo, hi))
        m = b if m is None else cv2.bitwise_or(m, b)
    return cv2.morphologyEx(m, cv2.MORPH_OPEN, KERNEL)


def largest_centroid(mask):
    if TUNED:
        n, _labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(
            mask, 8, cv2.CV_32S, cv2.CCL_BBDT
        )
    else:
        n, _labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    k = int(np.argmax(areas)) + 1
    if stats[k, cv2.CC_STAT_AREA] < MIN_AREA_PX:
        return None
    return [float(centroids[k][0]), float(centroids[k][1])]


def segment(bgr):
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    target = largest_centroid(mask_of(hsv, YELLOW_BANDS))
    end_effector = largest_centroid(mask_of(hsv, RED_BANDS))
    return target, end_effector


def min_ms(repeat, f):
    best, out = float("inf"), None
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        out = f()
        best = min(best, (time.perf_counter() - t0) * 1e3)
    return best, out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", help="recording directory (recording.json, frames.csv, left/, right/)")
    ap.add_argument("--repeat", type=int, default=5, help="runs per pair, the minimum is reported (default 5)")
    ap.add_argument("--out", help="write the JSON here instead of stdout")
    ap.add_argument("--tuned", action="store_true", help="numpy bounds for inRange and the BBDT labelling")
    args = ap.parse_args()
    global TUNED
    TUNED = args.tuned

    cv2.setNumThreads(1)
    rows = []
    with open(os.path.join(args.recording, "frames.csv"), newline="") as f:
        for row in csv.DictReader(f):
            rows.append(row)
    pairs = []
    for row in rows:
        try:
            raw = [
                np.fromfile(os.path.join(args.recording, row[side]), dtype=np.uint8) for side in ("left", "right")
            ]
        except OSError as e:
            print(f"frame {row['frame']}: {e}, skipped", file=sys.stderr)
            continue
        decode_ms, imgs = min_ms(args.repeat, lambda: [cv2.imdecode(b, cv2.IMREAD_COLOR) for b in raw])
        if any(i is None for i in imgs):
            print(f"frame {row['frame']}: undecodable image, skipped", file=sys.stderr)
            continue
        segment_ms, res = min_ms(args.repeat, lambda: [segment(i) for i in imgs])
        (tl, el), (tr, er) = res
        pairs.append(
            {
                "frame": int(row["frame"]),
                "decode_ms": decode_ms,
                "segment_ms": segment_ms,
                "centroids": {
                    "target_left": tl,
                    "end_effector_left": el,
                    "target_right": tr,
                    "end_effector_right": er,
                },
            }
        )
    doc = {
        "tool": "opencv",
        "opencv": cv2.__version__,
        "recording": args.recording,
        "repeat": args.repeat,
        "threads": cv2.getNumThreads(),
        "tuned": TUNED,
        "pairs": pairs,
    }
    text = json.dumps(doc, indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    else:
        print(text)


if __name__ == "__main__":
    main()
