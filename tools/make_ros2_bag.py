#!/usr/bin/env python3
"""Writes the ROS 2 bag fixtures with rosbags' rosbag2 writer (rosbags 0.11), as
`ros2 bag record` would have recorded them: no stereo-recording metadata, topics and
types of the drivers' choosing, poses in metres, wall-clock stamps.

  python3 tools/make_ros2_bag.py                      # both fixtures, from fixtures/paper
  python3 tools/make_ros2_bag.py --frames 60 --out fixtures/ros2-bag --tf-out fixtures/ros2-bag-tf

fixtures/ros2-bag (one MCAP file): the first N frames of fixtures/paper, each image's PNG
bytes as a sensor_msgs/msg/CompressedImage on /cam/left/image_raw/compressed and
/cam/right/image_raw/compressed, a sensor_msgs/msg/CameraInfo per camera (not an image
topic: the auto-pick must pass over it), and the robot's end-effector as a
geometry_msgs/msg/PoseStamped on /arm/tool_pose in metres. The stamps are
T0 + t_s; the metres are chosen so that metres * 1000 gives back frames.csv's mm exactly
(f64), and t_s is a whole number of ns, so the bag holds the very frames of the folder.

fixtures/ros2-bag-tf (two MCAP files listed by one metadata.yaml): a few small synthetic
frames as raw sensor_msgs/msg/Image (rgb8 on the left, bgr8 on the right) on
/stereo_cam/left/image and /stereo_cam/right/image, the robot pose as the
base_link -> tool0 transform of /tf among others, and /tf_static; the bag is split in
the middle of a frame (its left image in the first file, its right image in the second).
Pixel (x, y) of frame k is (x * 8 + k, y * 8, 100 + k) in RGB; tool0 is at
(0.1 + 0.01 k, -0.2, 0.5 - 0.005 k) m. tests/ros2_bag.rs checks both against this.

Python is only the fixtures' tool: the program never needs it.
"""

import argparse
import csv
import json
import math
import shutil
import tempfile
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import numpy as np

# 2026-01-01T00:00:00Z: the bag's stamps are wall-clock time, as a driver's are.
T0_NS = 1_767_225_600 * 1_000_000_000

TS = get_typestore(Stores.ROS2_HUMBLE)
T = TS.types


def stamp(ns):
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns, frame_id):
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame_id)


def metres(mm):
    """The f64 m with m * 1000.0 == mm exactly (the reader's conversion), nearest mm / 1000."""
    m = mm / 1000.0
    for k in range(64):
        for cand in (m, math.nextafter(m, math.inf), math.nextafter(m, -math.inf)):
            if cand * 1000.0 == mm:
                return cand
        m = math.nextafter(m, math.inf if m * 1000.0 < mm else -math.inf)
    raise SystemExit(f"no f64 metres gives back {mm!r} mm")


def ns_of(t_s):
    ns = round(float(t_s) * 1e9)
    if ns / 1e9 != float(t_s):
        raise SystemExit(f"t_s {t_s} is not a whole number of ns")
    return ns


def camera_info(ns, frame_id, w, h):
    CI = T["sensor_msgs/msg/CameraInfo"]
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    z = np.zeros(9, dtype=np.float64)
    return CI(header=header(ns, frame_id), height=h, width=w, distortion_model="plumb_bob",
              d=np.zeros(5, dtype=np.float64), k=z, r=z, p=np.zeros(12, dtype=np.float64),
              binning_x=0, binning_y=0, roi=roi)


def write_compressed_bag(src: Path, out: Path, frames: int):
    meta = json.loads((src / "recording.json").read_text())
    w, h = meta["image_width"], meta["image_height"]
    rows = list(csv.DictReader((src / "frames.csv").open()))[:frames]
    if len(rows) < frames:
        raise SystemExit(f"{src} has only {len(rows)} frames")
    CImg = T["sensor_msgs/msg/CompressedImage"]
    PoseS = T["geometry_msgs/msg/PoseStamped"]
    Pose, Point, Quat = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as wr:
        conn = {}
        for side in ("left", "right"):
            conn[side] = wr.add_connection(f"/cam/{side}/image_raw/compressed", CImg.__msgtype__, typestore=TS)
            conn[side + "_info"] = wr.add_connection(f"/cam/{side}/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TS)
        conn["pose"] = wr.add_connection("/arm/tool_pose", PoseS.__msgtype__, typestore=TS)
        for row in rows:
            ns = T0_NS + ns_of(row["t_s"])
            for side in ("left", "right"):
                data = np.frombuffer((src / row[side]).read_bytes(), dtype=np.uint8)
                msg = CImg(header=header(ns, f"cam_{side}_optical"), format="png", data=data)
                wr.write(conn[side], ns, TS.serialize_cdr(msg, CImg.__msgtype__))
                info = camera_info(ns, f"cam_{side}_optical", w, h)
                wr.write(conn[side + "_info"], ns, TS.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
            cells = [row["robot_x_mm"], row["robot_y_mm"], row["robot_z_mm"]]
            if all(c.strip() for c in cells):
                x, y, z = (metres(float(c)) for c in cells)
                pose = Pose(position=Point(x=x, y=y, z=z), orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0))
                msg = PoseS(header=header(ns, "base_link"), pose=pose)
                wr.write(conn["pose"], ns, TS.serialize_cdr(msg, PoseS.__msgtype__))


TF_FRAMES = 6
TF_W, TF_H = 16, 12


def tf_pixels(k):
    """Frame k's RGB pixels, rows of (x * 8 + k, y * 8, 100 + k)."""
    y, x = np.mgrid[0:TF_H, 0:TF_W]
    rgb = np.stack([x * 8 + k, y * 8, np.full_like(x, 100 + k)], axis=-1)
    return rgb.astype(np.uint8)


def tf_msg(ns, parent, child, xyz):
    TS_ = T["geometry_msgs/msg/TransformStamped"]
    tr = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
        rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    return TS_(header=header(ns, parent), child_frame_id=child, transform=tr)


def write_tf_part(out: Path, frames_sides):
    """One bag of (frame, side) images, with the tf of each frame when its left is written."""
    Img = T["sensor_msgs/msg/Image"]
    TF = T["tf2_msgs/msg/TFMessage"]
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as wr:
        conn = {
            "left": wr.add_connection("/stereo_cam/left/image", Img.__msgtype__, typestore=TS),
            "right": wr.add_connection("/stereo_cam/right/image", Img.__msgtype__, typestore=TS),
            "tf": wr.add_connection("/tf", TF.__msgtype__, typestore=TS),
            "tf_static": wr.add_connection("/tf_static", TF.__msgtype__, typestore=TS),
        }
        for k, side in frames_sides:
            ns = T0_NS + k * 40_000_000
            rgb = tf_pixels(k)
            enc, px = ("rgb8", rgb) if side == "left" else ("bgr8", rgb[:, :, ::-1])
            data = np.ascontiguousarray(px).reshape(-1)
            msg = Img(header=header(ns, f"{side}_optical"), height=TF_H, width=TF_W, encoding=enc,
                      is_bigendian=0, step=TF_W * 3, data=data)
            wr.write(conn[side], ns, TS.serialize_cdr(msg, Img.__msgtype__))
            if side == "left":
                tool = (0.1 + 0.01 * k, -0.2, 0.5 - 0.005 * k)
                tfs = TF(transforms=[
                    tf_msg(ns, "world", "base_link", (1.0, 2.0, 0.0)),
                    tf_msg(ns, "base_link", "tool0", tool),
                    tf_msg(ns, "tool0", "gripper", (0.0, 0.0, 0.1)),
                ])
                wr.write(conn["tf"], ns, TS.serialize_cdr(tfs, TF.__msgtype__))
                if k == 0:
                    static = TF(transforms=[tf_msg(ns, "base_link", "camera_rig", (2.0, 0.0, 1.0))])
                    wr.write(conn["tf_static"], ns, TS.serialize_cdr(static, TF.__msgtype__))


def write_tf_bag(out: Path):
    items = [(k, side) for k in range(TF_FRAMES) for side in ("left", "right")]
    split = 2 * (TF_FRAMES // 2) + 1  # frame 3: its left in the first file, its right in the second
    with tempfile.TemporaryDirectory() as tmp:
        parts = []
        for i, chunk in enumerate((items[:split], items[split:])):
            part = Path(tmp) / f"part{i}"
            write_tf_part(part, chunk)
            parts.append(part)
        out.mkdir(parents=True)
        names = []
        for i, part in enumerate(parts):
            name = f"{out.name}_{i}.mcap"
            shutil.copy(part / f"part{i}.mcap", out / name)
            names.append(name)
        # The first part's metadata.yaml, listing both files (as a split bag's does).
        text = (parts[0] / "metadata.yaml").read_text()
        text = text.replace("  relative_file_paths:\n  - part0.mcap\n",
                            "  relative_file_paths:\n" + "".join(f"  - {n}\n" for n in names))
        text = text.replace("path: part0.mcap", f"path: {names[0]}")
        if names[1] not in text:
            raise SystemExit("metadata.yaml of rosbags changed: relative_file_paths not found")
        (out / "metadata.yaml").write_text(text)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--src", type=Path, default=Path("fixtures/paper"))
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--out", type=Path, default=Path("fixtures/ros2-bag"))
    ap.add_argument("--tf-out", type=Path, default=Path("fixtures/ros2-bag-tf"))
    a = ap.parse_args()
    for p in (a.out, a.tf_out):
        if p.exists():
            shutil.rmtree(p)
    write_compressed_bag(a.src, a.out, a.frames)
    write_tf_bag(a.tf_out)
    for p in (a.out, a.tf_out):
        size = sum(f.stat().st_size for f in p.iterdir())
        print(f"{p}: {size} bytes ({', '.join(sorted(f.name for f in p.iterdir()))})")


if __name__ == "__main__":
    main()
