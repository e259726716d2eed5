#!/usr/bin/env python3
"""A live peer written without any of stereoservo's code: it plays one recording into
`stereoservo run` over Zenoh and checks the commands that come back.

The peer uses only the Python `eclipse-zenoh` package and rosbags' CDR serialiser. It:
1. runs `stereoservo process REC --summary` for the expected commands;
2. opens a Zenoh peer session that listens on 127.0.0.1 (a free port, multicast scouting
   off) and starts `stereoservo run --zenoh-connect` against it;
3. once `run` subscribes to all three inputs, publishes the recording frame by frame
   (the robot pose as geometry_msgs/msg/PoseStamped in metres, then the left and right
   frames as sensor_msgs/msg/CompressedImage, all stamped with the same wall-clock time)
   and waits, bounded, for that frame's `stereoservo/status` before the next frame;
4. checks that every frame got a decision, that each increment
   (`stereoservo/command/increment`, metres) and target (`stereoservo/command/target`)
   agree with `process`'s `command_robot_mm`, that frames `process` skipped are holds, and
   that `run`'s own summary has the same per-frame commands and a final hold.

Usage:
    python3 tools/live_peer.py --bin target/debug/stereoservo [--recording fixtures/paper]
        [--work out/live-peer] [--timeout-s 20]

Prints one line per check (PASS/FAIL); exits 1 when any check fails, 2 on bad use.
Requirements: tools/requirements-interop.txt (eclipse-zenoh, rosbags, numpy).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types
ROOT = Path(__file__).resolve().parent.parent
FAILURES: list[str] = []

KEY_LEFT = "stereo/left/image_raw/compressed"
KEY_RIGHT = "stereo/right/image_raw/compressed"
KEY_ROBOT = "arm/tool_pose"
KEY_TARGET = "stereoservo/command/target"
KEY_INCREMENT = "stereoservo/command/increment"
KEY_STATUS = "stereoservo/status"

# CDR carries the robot position in metres as float64; mm → m → mm may move the last
# bits, and the controller is a smooth function of it: 1e-6 mm is far below anything
# physical and far above that rounding.
TOL_MM = 1e-6


def check(name: str, ok: bool, detail: str = "") -> bool:
    print(f"{'PASS' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}", flush=True)
    if not ok:
        FAILURES.append(name)
    return ok


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def header(ns: int, frame_id: str):
    t = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=t, frame_id=frame_id)


def stamp_of(h) -> int:
    return int(h.stamp.sec) * 10**9 + int(h.stamp.nanosec)


def pose_cdr(ns: int, xyz_mm) -> bytes:
    g = T
    pose = g["geometry_msgs/msg/Pose"](
        position=g["geometry_msgs/msg/Point"](x=xyz_mm[0] / 1000.0, y=xyz_mm[1] / 1000.0, z=xyz_mm[2] / 1000.0),
        orientation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    msg = g["geometry_msgs/msg/PoseStamped"](header=header(ns, "base"), pose=pose)
    return bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))


def image_cdr(ns: int, frame_id: str, path: Path) -> bytes:
    fmt = "png" if path.suffix.lower() == ".png" else "jpeg"
    data = np.frombuffer(path.read_bytes(), dtype=np.uint8)
    msg = T["sensor_msgs/msg/CompressedImage"](header=header(ns, frame_id), format=fmt, data=data)
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))


class Inbox:
    """What `run` publishes, keyed by header stamp."""

    def __init__(self) -> None:
        self.cv = threading.Condition()
        self.status: dict[int, dict] = {}
        self.increment: dict[int, tuple[float, float, float]] = {}
        self.target: dict[int, tuple[float, float, float]] = {}
        self.all_status: list[dict] = []
        self.errors: list[str] = []

    def on_status(self, sample) -> None:
        try:
            msg = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), "std_msgs/msg/String")
            st = json.loads(msg.data)
        except Exception as e:  # noqa: BLE001 - reported as a failed check
            with self.cv:
                self.errors.append(f"status: {e}")
            return
        with self.cv:
            self.all_status.append(st)
            if st.get("frame") is not None:
                self.status[int(st["stamp_ns"])] = st
            self.cv.notify_all()

    def on_vector(self, store: dict, typename: str, field: str):
        def cb(sample) -> None:
            try:
                msg = TS.deserialize_cdr(bytes(sample.payload.to_bytes()), typename)
                v = getattr(msg, field)
                with self.cv:
                    store[stamp_of(msg.header)] = (v.x, v.y, v.z)
            except Exception as e:  # noqa: BLE001
                with self.cv:
                    self.errors.append(f"{typename}: {e}")

        return cb

    def wait_status(self, ns: int, timeout_s: float) -> dict | None:
        deadline = time.monotonic() + timeout_s
        with self.cv:
            while ns not in self.status:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cv.wait(left)
            return self.status[ns]


def read_recording(rec: Path):
    meta = json.loads((rec / "recording.json").read_text())
    rows = []
    with open(rec / "frames.csv", newline="") as f:
        for row in csv.DictReader(f):
            rows.append(row)
    return meta, rows


def zenoh_config(port: int):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def wait_matching(pubs, timeout_s: float) -> bool:
    """Until `run` has a subscriber on every input (bounded)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if all(p.matching_status.matching for p in pubs):
                return True
        except AttributeError:
            # No matching API in this zenoh build: give the subscriptions time to arrive.
            time.sleep(min(3.0, timeout_s))
            return True
        time.sleep(0.05)
    return False


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin", default=str(ROOT / "target/debug/stereoservo"))
    ap.add_argument("--recording", default=str(ROOT / "fixtures/paper"))
    ap.add_argument("--work", default=str(ROOT / "out/live-peer"))
    ap.add_argument("--timeout-s", type=float, default=20.0, help="bound on every wait")
    args = ap.parse_args()
    binary, rec, work = Path(args.bin), Path(args.recording), Path(args.work)
    if not binary.is_file() or not (rec / "frames.csv").is_file():
        print(f"live_peer: need --bin (got {binary}) and a folder recording (got {rec})", file=sys.stderr)
        return 2
    work.mkdir(parents=True, exist_ok=True)
    meta, rows = read_recording(rec)

    expected_path = work / "process.json"
    subprocess.run([str(binary), "process", str(rec), "--summary", str(expected_path)],
                   check=True, stdout=subprocess.DEVNULL, timeout=300)
    expected = {f["frame"]: f for f in json.loads(expected_path.read_text())["frames"]}

    port = free_port()
    session = zenoh.open(zenoh_config(port))
    inbox = Inbox()
    subs = [
        session.declare_subscriber(KEY_STATUS, inbox.on_status),
        session.declare_subscriber(KEY_INCREMENT, inbox.on_vector(inbox.increment, "geometry_msgs/msg/Vector3Stamped", "vector")),
        session.declare_subscriber(KEY_TARGET, inbox.on_vector(inbox.target, "geometry_msgs/msg/PointStamped", "point")),
    ]
    pubs = [session.declare_publisher(k) for k in (KEY_ROBOT, KEY_LEFT, KEY_RIGHT)]

    rig = ",".join(repr(float(v)) for r in meta.get("rig_from_robot", [[1, 0, 0], [0, 1, 0], [0, 0, 1]]) for v in r)
    markers = meta.get("markers", {})
    run_summary = work / "run.json"
    cmd = [
        str(binary), "run",
        "--zenoh-connect", f"tcp/127.0.0.1:{port}",
        "--rig-from-robot", rig,
        "--target-colour", markers.get("target", "yellow"),
        "--end-effector-colour", markers.get("end_effector", "red"),
        "--fps", str(meta.get("fps", 25.0)),
        "--lost-after", "1",
        "--max-seconds", str(int(args.timeout_s * 2 + len(rows))),
        "--summary", str(run_summary),
    ]
    log = open(work / "run.log", "w")
    child = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    code = None
    try:
        check("run subscribes to the three inputs", wait_matching(pubs, args.timeout_s))
        sent: list[tuple[int, int]] = []
        for row in rows:
            frame = int(row["frame"])
            ns = time.time_ns()
            xyz = [float(row[f"robot_{a}_mm"]) for a in "xyz"]
            pubs[0].put(pose_cdr(ns, xyz))
            pubs[1].put(image_cdr(ns, "stereo_left", rec / row["left"]))
            pubs[2].put(image_cdr(ns, "stereo_right", rec / row["right"]))
            sent.append((frame, ns))
            if inbox.wait_status(ns, args.timeout_s) is None:
                check(f"a decision for frame {frame}", False, f"none within {args.timeout_s} s")
                break
        try:
            code = child.wait(timeout=args.timeout_s)
        except subprocess.TimeoutExpired:
            code = None
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)
        log.close()
        for s in subs:
            s.undeclare()
        session.close()

    check("run ends without arrival on a recording (exit 3)", code == 3, f"exit {code}; log {work / 'run.log'}")
    check("the peer decoded every message", not inbox.errors, "; ".join(inbox.errors[:3]))
    check("a decision for every frame", len(inbox.status) == len(rows), f"{len(inbox.status)} of {len(rows)}")

    bad = []
    for frame, ns in sent:
        exp = expected.get(frame, {}).get("command_robot_mm")
        st = inbox.status.get(ns)
        inc = inbox.increment.get(ns)
        if st is None or inc is None:
            bad.append(f"frame {frame}: no status or increment")
            continue
        if st.get("frame") != frame:
            bad.append(f"frame {frame}: status says frame {st.get('frame')}")
        inc_mm = [1000.0 * c for c in inc]
        if exp is None:
            if st.get("moving") or any(abs(c) > 0 for c in inc_mm):
                bad.append(f"frame {frame}: process skipped it, run moved {inc_mm}")
        else:
            if not all(math.isclose(a, b, abs_tol=TOL_MM) for a, b in zip(inc_mm, exp)):
                bad.append(f"frame {frame}: increment {inc_mm} mm, process {exp} mm")
            tgt = inbox.target.get(ns)
            row = rows[frame]
            pos = [float(row[f"robot_{a}_mm"]) for a in "xyz"]
            if tgt is None or not all(math.isclose(1000.0 * t, p + e, abs_tol=TOL_MM) for t, p, e in zip(tgt, pos, exp)):
                bad.append(f"frame {frame}: target {tgt} m, expected pose + increment")
    check("every increment and target equal process's command", not bad, "; ".join(bad[:3]) + (f" (+{len(bad) - 3})" if len(bad) > 3 else ""))

    if check("run wrote its summary", run_summary.is_file()):
        got = json.loads(run_summary.read_text())
        diff = [f["frame"] for f in got["frames"]
                if not _same_cmd(f.get("command_robot_mm"), expected.get(f["frame"], {}).get("command_robot_mm"))]
        check("run's summary has process's per-frame commands", not diff and len(got["frames"]) == len(rows),
              f"{len(got['frames'])} frames, differing: {diff[:5]}")
        check("the summary has a live object", isinstance(got.get("live"), dict), str(got.get("live"))[:120])
    last = inbox.all_status[-1] if inbox.all_status else {}
    check("the last status is a hold", last.get("mode") == "hold" and not last.get("moving"), str(last)[:160])

    print(f"live_peer: {len(FAILURES)} check(s) failed" if FAILURES else "live_peer: all checks passed")
    return 1 if FAILURES else 0


def _same_cmd(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return all(math.isclose(x, y, abs_tol=TOL_MM) for x, y in zip(a, b))


if __name__ == "__main__":
    sys.exit(main())
