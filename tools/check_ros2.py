#!/usr/bin/env python3
"""Reads every MCAP file stereoservo writes with two independent ROS 2 readers.

The recordings (`convert` of a folder to .mcap, `simulate --render --record x.mcap`) and
the logs (`process ... --mcap log.mcap --summary s.json`, on a folder and on an MCAP
recording, and `simulate --render --mcap`) are each read with rosbags' `AnyReader` and with mcap-ros2-support's decoder;
every message of every channel is decoded by both. Then the files are checked against
the MCAP ros2 profile (schema `ros2msg`, messages `cdr`, `offered_qos_profiles` on every
channel), their stamps (the source's: t0 + t_s, never before the spec's fixed epoch),
frames (every frame id in the `/tf_static` tree), units (metres) and counts (against
the run's summary).

Usage:
    python3 tools/check_ros2.py                      # builds (debug) and makes the files
    python3 tools/check_ros2.py --bin target/debug/stereoservo --work out/interop
    python3 tools/check_ros2.py --log LOG.mcap SUMMARY.json T0_NS [--recording X.mcap]

Prints one line per check (PASS/FAIL) and exits 1 when any check fails, 2 on bad use.
Requirements: tools/requirements-interop.txt.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.metadata import parse_qos

EPOCH_NS = 1_700_000_000 * 10**9  # the spec's fixed t0 (recording-format.md)
ROOT = Path(__file__).resolve().parent.parent
FAILURES: list[str] = []


def check(name: str, ok: bool, detail: str = "") -> bool:
    print(f"{'PASS' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}", flush=True)
    if not ok:
        FAILURES.append(name)
    return ok


def stamp_ns(t) -> int:
    return int(t.sec) * 10**9 + int(t.nanosec)


def norm(v) -> float:
    return math.sqrt(v.x**2 + v.y**2 + v.z**2)


# ---------------------------------------------------------------------------------------
# Reading


def read_rosbags(path: Path) -> dict[str, list[tuple[int, object]]]:
    """(log time, message) per topic, decoded by rosbags."""
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([path]) as reader:
        for conn, log_time, raw in reader.messages():
            out.setdefault(conn.topic, []).append((log_time, reader.deserialize(raw, conn.msgtype)))
    return out


def read_mcap_ros2(path: Path):
    """Header, channels, and (log time, message) per topic, decoded by mcap-ros2-support."""
    out: dict[str, list[tuple[int, object]]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return header, summary, out


def read_both(label: str, path: Path):
    """Both readers on one file: the mcap-ros2 messages, or None when a reader failed."""
    try:
        rb = read_rosbags(path)
        n_rb = sum(len(v) for v in rb.values())
        check(f"{label}: rosbags AnyReader decodes every message", n_rb > 0, f"{n_rb} messages, {len(rb)} topics")
    except Exception as e:  # noqa: BLE001 - any failure of the reader is the finding
        check(f"{label}: rosbags AnyReader decodes every message", False, f"{type(e).__name__}: {e}")
        rb = None
    try:
        header, summary, mr = read_mcap_ros2(path)
        n_mr = sum(len(v) for v in mr.values())
        check(f"{label}: mcap-ros2-support decodes every message", n_mr > 0, f"{n_mr} messages, {len(mr)} topics")
    except Exception as e:  # noqa: BLE001
        check(f"{label}: mcap-ros2-support decodes every message", False, f"{type(e).__name__}: {e}")
        return None
    if rb is not None:
        same = {t: len(v) for t, v in rb.items()} == {t: len(v) for t, v in mr.items()}
        check(f"{label}: both readers see the same messages", same)
    return header, summary, mr


def check_profile(label: str, header, summary) -> None:
    check(f"{label}: profile ros2", header.profile == "ros2", repr(header.profile))
    bad = []
    for ch in summary.channels.values():
        schema = summary.schemas.get(ch.schema_id)
        if schema is None or schema.encoding != "ros2msg" or ch.message_encoding != "cdr":
            bad.append(f"{ch.topic}: {getattr(schema, 'encoding', None)}/{ch.message_encoding}")
            continue
        try:
            qos = parse_qos(ch.metadata["offered_qos_profiles"])
        except Exception as e:  # noqa: BLE001
            bad.append(f"{ch.topic}: offered_qos_profiles {type(e).__name__}: {e}")
            continue
        want = "TRANSIENT_LOCAL" if ch.topic == "/tf_static" else "VOLATILE"
        if len(qos) != 1 or qos[0].durability.name != want or qos[0].reliability.name != "RELIABLE":
            bad.append(f"{ch.topic}: QoS {qos}")
    check(f"{label}: every channel ros2msg/cdr with offered_qos_profiles", not bad, "; ".join(bad))


def check_headers(label: str, msgs, t_ok) -> None:
    """Every header stamp is its message's log time and passes `t_ok`."""
    bad = []
    for topic, items in msgs.items():
        for log_time, m in items:
            h = getattr(m, "header", None)
            if h is None:
                continue
            s = stamp_ns(h.stamp)
            if s != log_time or s < EPOCH_NS or not t_ok(s):
                bad.append(f"{topic} stamp {s} log {log_time}")
    check(f"{label}: header stamps = log times, from the source's t0 (not 1970)", not bad, "; ".join(bad[:3]))


# ---------------------------------------------------------------------------------------
# Recordings


def check_recording(label: str, path: Path, expected_ns: set[int] | None) -> set[int]:
    """A recording MCAP; returns its image stamps."""
    got = read_both(label, path)
    if got is None:
        return set()
    header, summary, msgs = got
    check_profile(label, header, summary)
    images = {t: v for t, v in msgs.items() if t.startswith("/stereo/")}
    stamps = {stamp_ns(m.header.stamp) for v in images.values() for _, m in v}
    if expected_ns is None:
        ok_t = lambda s: True  # noqa: E731
    else:
        ok_t = lambda s: s in expected_ns  # noqa: E731
    check_headers(label, msgs, ok_t)
    if expected_ns is not None:
        check(f"{label}: one image pair per t0 + t_s", stamps == expected_ns, f"{len(stamps)} vs {len(expected_ns)} stamps")
    robot = msgs.get("/robot/end_effector", [])
    far = [norm(m.point) for _, m in robot if not norm(m.point) < 5.0]
    check(f"{label}: robot positions in metres", bool(robot) and not far, f"{len(robot)} readings, max {max((norm(m.point) for _, m in robot), default=0):.3f} m")
    ids = {m.header.frame_id for v in msgs.values() for _, m in v}
    check(f"{label}: frame ids", ids == {"stereo_left", "stereo_right", "robot_base"}, str(sorted(ids)))
    return stamps


def folder_stamps(folder: Path) -> set[int]:
    meta = json.loads((folder / "recording.json").read_text())
    t0 = meta.get("t0_unix_ns", EPOCH_NS)
    with open(folder / "frames.csv", newline="") as f:
        return {t0 + round(float(r["t_s"]) * 1e9) for r in csv.DictReader(f)}


# ---------------------------------------------------------------------------------------
# Logs


def check_log(label: str, path: Path, summary_path: Path, t0_ns: int, source_stamps: set[int] | None) -> None:
    got = read_both(label, path)
    if got is None:
        return
    header, mcap_summary, msgs = got
    summary = json.loads(summary_path.read_text())
    check_profile(label, header, mcap_summary)
    states = [(t, json.loads(m.data)) for t, m in msgs.get("/stereoservo/state", [])]
    check(f"{label}: one state per frame", len(states) == summary["frames_total"], f"{len(states)} vs {summary['frames_total']}")
    bad_t = [(s["frame"], t) for t, s in states if t != t0_ns + round(s["t_s"] * 1e9)]
    check(f"{label}: state stamps = t0 + t_s", not bad_t and bool(states), f"t0 {t0_ns}; {bad_t[:3]}")
    frame_at = {t: s["frame"] for t, s in states}
    frame_stamps = set(frame_at)
    check_headers(label, msgs, lambda s: s in frame_stamps)
    if source_stamps is not None:
        img = {stamp_ns(m.header.stamp) for _, m in msgs.get("/stereo/left/image_raw/compressed", [])}
        check(f"{label}: image stamps are the recording's own", bool(img) and img <= source_stamps, f"{len(img)} images")
    # Frames: every frame id in the /tf_static tree, rooted at robot_base.
    tf = msgs.get("/tf_static", [])
    parent = {}
    for _, m in tf:
        for tr in m.transforms:
            parent[tr.child_frame_id] = tr.header.frame_id
    first = min(frame_stamps) if frame_stamps else None
    check(f"{label}: /tf_static present, stamped with the first frame's time", bool(tf) and all(stamp_ns(tr.header.stamp) == first for _, m in tf for tr in m.transforms), f"{len(tf)} messages")
    ids = {m.header.frame_id for v in msgs.values() for _, m in v if hasattr(m, "header")}

    def rooted(f: str) -> bool:
        seen = set()
        while f in parent and f not in seen:
            seen.add(f)
            f = parent[f]
        return f == "robot_base"

    check(f"{label}: frame ids in the /tf_static tree", all(rooted(f) for f in ids), f"{sorted(ids)} in {parent}")
    # Units: metres.
    r_pq = [norm(m.point) for t, v in msgs.items() if t.startswith("/rig/") for _, m in v]
    cmd = [norm(m.vector) for _, m in msgs.get("/control/command", [])]
    tr = [norm(tr.transform.translation) for _, m in tf for tr in m.transforms]
    check(f"{label}: positions in metres", all(x < 5.0 for x in r_pq) and all(x <= 0.1 + 1e-9 for x in cmd) and all(x < 1.0 for x in tr),
          f"max r_pq {max(r_pq, default=0):.3f} m, command {max(cmd, default=0):.4f} m, tf {max(tr, default=0):.3f} m")
    if summary["calibration"]["p"]:
        p = summary["calibration"]["p"]
        last = {tr.child_frame_id: tr.transform.translation.x for _, m in tf for tr in m.transforms}
        b = last.get("stereo_right", 0.0) - last.get("stereo_left", 0.0)
        check(f"{label}: baseline in the tree = p7/p5", abs(b - p[6] / p[4] / 1000.0) <= 1e-3, f"{b:.4f} m vs {p[6] / p[4] / 1000.0:.4f} m")
        info = msgs.get("/stereo/right/camera_info", [])
        ok = bool(info) and all(list(m.p)[3] == 0.0 and list(m.r) == [1, 0, 0, 0, 1, 0, 0, 0, 1] for _, m in info)
        k1 = summary["calibration"].get("k1") or 0.0
        ok_d = bool(info) and list(info[-1][1].d)[:1] == [k1]
        check(f"{label}: CameraInfo unrectified (R = I, P = [K|0]), D from the estimate", ok and ok_d, f"{len(info)} messages, k1 {k1}")
    # Counts against the summary.
    frames = summary["frames"]
    ann = {t: len(v) for t, v in msgs.items() if t.endswith("/annotations")}
    detected = sum(1 for f in frames if f.get("target_px"))
    check(f"{label}: annotations per image = frames with markers", ann.get("/stereo/left/annotations", 0) == detected and ann.get("/stereo/right/annotations", 0) == detected,
          f"{ann} vs {detected}")
    circles = [len(m.circles) for t, v in msgs.items() if t.endswith("/annotations") for _, m in v]
    check(f"{label}: two circles per annotation", all(c == 2 for c in circles))
    images = len(msgs.get("/stereo/left/image_raw/compressed", []))
    check(f"{label}: images", summary["frames_used"] <= images <= summary["frames_total"], f"{images} of {summary['frames_total']} frames")
    check_drawn_marks(label, msgs, detected)
    per_frame: dict[int, int] = {}
    for t, _ in msgs.get("/control/command", []):
        per_frame[frame_at.get(t, -1)] = per_frame.get(frame_at.get(t, -1), 0) + 1
    want = {f["frame"]: 1 for f in frames if f.get("command_robot_mm")}
    check(f"{label}: one command per frame that issued one", per_frame == want, f"{sum(per_frame.values())} commands vs {len(want)}")
    text = [m.data for _, m in msgs.get("/stereoservo/summary", [])]
    check(f"{label}: summary line", len(text) == 1, text[0] if text else "missing")


# ---------------------------------------------------------------------------------------


def check_drawn_marks(label: str, msgs: dict, detected: int) -> None:
    """`/stereo/{side}/annotated/compressed`: one frame per annotation, each the raw frame of
    the same stamp with the marks drawn in, and nothing drawn away from them: every changed
    pixel lies within a few pixels of that frame's annotation circles (a sample of frames
    over the run; PNGs read with Pillow, which rerun-sdk brings)."""
    import numpy as np  # noqa: PLC0415
    from PIL import Image  # noqa: PLC0415

    def rgb(m) -> np.ndarray:
        return np.asarray(Image.open(io.BytesIO(bytes(m.data))).convert("RGB"))

    for side in ("left", "right"):
        drawn = {stamp_ns(m.header.stamp): m for _, m in msgs.get(f"/stereo/{side}/annotated/compressed", [])}
        raw = {stamp_ns(m.header.stamp): m for _, m in msgs.get(f"/stereo/{side}/image_raw/compressed", [])}
        ann = {stamp_ns(m.circles[0].timestamp): m for _, m in msgs.get(f"/stereo/{side}/annotations", []) if m.circles}
        check(f"{label}: {side} annotated frames = frames with markers", len(drawn) == detected and set(drawn) <= set(raw) and set(drawn) <= set(ann),
              f"{len(drawn)} vs {detected}")
        bad = []
        for ns in sorted(drawn)[:: max(1, len(drawn) // 8)]:
            if ns not in raw or ns not in ann:
                continue
            ys, xs = np.nonzero(np.any(rgb(drawn[ns]) != rgb(raw[ns]), axis=2))
            near = np.zeros(len(xs), dtype=bool)
            for c in ann[ns].circles:  # Foxglove's coordinates: pixel centres at +0.5
                near |= np.hypot(xs - (c.position.x - 0.5), ys - (c.position.y - 0.5)) <= c.diameter / 2 + 5.0
            if len(xs) == 0 or not near.all():
                bad.append(f"stamp {ns}: {len(xs)} changed pixels, {int((~near).sum())} away from the marks")
        check(f"{label}: {side} marks drawn at the annotation circles only", not bad, "; ".join(bad[:2]))


def check_rerun_import(label: str, log: Path, summary_path: Path, out: Path) -> None:
    """`rerun mcap convert` of a log (rerun-sdk 0.36.3): the images, the cameras and the tf
    tree come through as Rerun archetypes; the annotations as reflected messages, since
    that importer has no archetype for any 2-D annotation message (its ROS 2 parsers are
    images, CameraInfo, PointCloud2, PoseStamped, TFMessage, String, Log and sensor
    scalars), so the frames with the marks drawn in come as images of their own."""
    sys.path.insert(0, str(ROOT / "tools"))
    from check_rrd import component_cells  # noqa: PLC0415 (needs rerun-sdk only here)

    run(["rerun", "mcap", "convert", str(log), "-o", str(out)])
    _, cells, _, _ = component_cells(str(out))
    frames = json.loads(summary_path.read_text())["frames"]
    calibrated = sum(1 for f in frames if f.get("r_pq_rig_mm") is not None)
    with open(log, "rb") as f:
        logged: dict[str, int] = {}
        for _, channel, _ in make_reader(f).iter_messages():
            logged[channel.topic] = logged.get(channel.topic, 0) + 1
    for side in ("left", "right"):
        images = logged.get(f"/stereo/{side}/image_raw/compressed", 0)
        n = cells.get((f"/stereo/{side}/image_raw/compressed", "EncodedImage:blob"), 0)
        check(f"{label}: {side} images imported as EncodedImage", n == images, f"{n} of {images}")
        n = cells.get((f"/stereo/{side}/camera_info", "Pinhole:image_from_camera"), 0)
        check(f"{label}: {side} CameraInfo imported as Pinhole", n >= calibrated > 0, f"{n}, {calibrated} calibrated frames")
        n = cells.get((f"/stereo/{side}/annotations", "foxglove_msgs.msg.ImageAnnotations:message"), 0)
        check(f"{label}: {side} annotations imported (by reflection)", n == images, f"{n} of {images}")
        drawn = logged.get(f"/stereo/{side}/annotated/compressed", 0)
        n = cells.get((f"/stereo/{side}/annotated/compressed", "EncodedImage:blob"), 0)
        check(f"{label}: {side} frames with the marks drawn imported as EncodedImage", n == drawn > 0, f"{n} of {drawn}")
    n = cells.get(("/tf_static", "Transform3D:translation"), 0)
    check(f"{label}: /tf_static imported as Transform3D", n >= 3, f"{n} transforms")


def run(cmd: list[str]) -> None:
    print("+ " + " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)


def build_and_check(bin_path: Path, work: Path, steps: int) -> None:
    b = str(bin_path)
    w = lambda name: str(work / name)  # noqa: E731
    # Recordings.
    run([b, "convert", "fixtures/paper", w("paper.mcap")])
    check_recording("convert fixtures/paper", work / "paper.mcap", folder_stamps(ROOT / "fixtures/paper"))
    run([b, "simulate", "--render", "--max-steps", str(steps), "--record", w("sim.mcap"),
         "--mcap", w("sim-run-log.mcap"), "--summary", w("sim-run-summary.json")])
    sim_stamps = check_recording("simulate --record sim.mcap", work / "sim.mcap", None)
    check("simulate --record sim.mcap: starts at the fixed epoch", min(sim_stamps, default=0) == EPOCH_NS)
    # The closed loop's own log, stamped as its recording.
    check_log("simulate --render --mcap", work / "sim-run-log.mcap", work / "sim-run-summary.json", EPOCH_NS, sim_stamps)
    # A folder from an MCAP keeps the MCAP's t0.
    run([b, "convert", w("sim.mcap"), w("sim-folder")])
    meta = json.loads((work / "sim-folder/recording.json").read_text())
    check("convert sim.mcap to a folder: t0_unix_ns", meta.get("t0_unix_ns") == min(sim_stamps, default=None), str(meta.get("t0_unix_ns")))
    # Logs: on a folder, and on an MCAP recording.
    run([b, "process", "fixtures/paper", "--mcap", w("paper-log.mcap"), "--summary", w("paper-summary.json")])
    check_log("process fixtures/paper --mcap", work / "paper-log.mcap", work / "paper-summary.json", EPOCH_NS, None)
    check_rerun_import("rerun mcap convert paper-log.mcap", work / "paper-log.mcap", work / "paper-summary.json",
                       work / "paper-log-converted.rrd")
    # A distorted rig (k1 = -0.15, marks away from the centre): the CameraInfo's D carries
    # the estimated k1, on the bundled recording (README, "Lens distortion").
    run([b, "process", "fixtures/distortion", "--config", "fixtures/pre-grasp.toml",
         "--mcap", w("dist-log.mcap"), "--summary", w("dist-summary.json")])
    check_log("process fixtures/distortion --mcap", work / "dist-log.mcap", work / "dist-summary.json", EPOCH_NS, None)
    k1 = json.loads((work / "dist-summary.json").read_text())["calibration"].get("k1")
    check("fixtures/distortion: k1 estimated (so D is not zero)", bool(k1), str(k1))
    run([b, "process", w("sim.mcap"), "--mcap", w("sim-log.mcap"), "--summary", w("sim-summary.json")])
    check_log("process sim.mcap --mcap", work / "sim-log.mcap", work / "sim-summary.json", min(sim_stamps, default=EPOCH_NS), sim_stamps)
    check_rerun_import("rerun mcap convert sim-log.mcap", work / "sim-log.mcap", work / "sim-summary.json",
                       work / "sim-log-converted.rrd")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", type=Path, help="the stereoservo binary (default: built by cargo test --all-features --no-run, debug)")
    ap.add_argument("--work", type=Path, help="where to write the files (default: a temporary folder)")
    ap.add_argument("--steps", type=int, default=3, help="commands of the simulated run (default 3)")
    ap.add_argument("--log", nargs=3, metavar=("LOG", "SUMMARY", "T0_NS"), action="append", default=[],
                    help="check a given log with its summary and t0 instead of building")
    ap.add_argument("--recording", type=Path, action="append", default=[], help="check a given MCAP recording")
    args = ap.parse_args()
    if args.log or args.recording:
        for r in args.recording:
            check_recording(str(r), r, None)
        for log, summary, t0 in args.log:
            check_log(log, Path(log), Path(summary), int(t0), None)
    else:
        bin_path = args.bin
        if bin_path is None:
            run(["cargo", "test", "--all-features", "--no-run"])
            bin_path = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "debug/stereoservo"
        if args.work is not None:
            args.work.mkdir(parents=True, exist_ok=True)
            if any(args.work.iterdir()):
                print(f"error: {args.work} is not empty", file=sys.stderr)
                return 2
            build_and_check(bin_path.resolve(), args.work.resolve(), args.steps)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                build_and_check(bin_path.resolve(), Path(tmp), args.steps)
    print(f"{len(FAILURES)} check(s) failed" if FAILURES else "all checks passed")
    return 1 if FAILURES else 0


if __name__ == "__main__":
    sys.exit(main())
