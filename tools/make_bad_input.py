#!/usr/bin/env python3
"""Make the bad-input fixture from a good directory recording (standard library only).

    python3 tools/make_bad_input.py fixtures/paper fixtures/bad-input

Copies the first 40 frames of SOURCE into DEST and breaks some of them, one kind of bad
input each, so that tests and users can see every skip reason:

  frame  3  left image truncated to half its bytes      -> unreadable image
  frame  5  right image file deleted                    -> missing file
  frame  7  robot reading cells emptied                 -> no robot reading
  frame  9  left path escapes the folder (../outside)   -> refused path
  frame 11  left image replaced by a plain grey image   -> marker not found
  frame 13  right image's header claims 100000x100000   -> refused before decoding

truth.json is copied with the frames that remain.
"""
import csv
import json
import shutil
import struct
import sys
import zlib
from pathlib import Path

FRAMES = 40


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def grey_png(width: int, height: int, level: int = 110) -> bytes:
    row = b"\x00" + bytes([level]) * (3 * width)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(row * height, 9)) + png_chunk(b"IEND", b"")


def huge_header_png() -> bytes:
    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + png_chunk(b"IEND", b"")


def main() -> int:
    if len(sys.argv) != 3:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    src, dst = Path(sys.argv[1]), Path(sys.argv[2])
    if dst.exists():
        shutil.rmtree(dst)
    (dst / "left").mkdir(parents=True)
    (dst / "right").mkdir(parents=True)
    meta = json.loads((src / "recording.json").read_text())
    (dst / "recording.json").write_text(json.dumps(meta, indent=2) + "\n")
    with open(src / "frames.csv", newline="") as f:
        rows = list(csv.DictReader(f))[:FRAMES]
    for row in rows:
        for side in ("left", "right"):
            shutil.copy(src / row[side], dst / row[side])
    by_frame = {int(r["frame"]): r for r in rows}
    left3 = dst / by_frame[3]["left"]
    data = left3.read_bytes()
    left3.write_bytes(data[: len(data) // 2])
    (dst / by_frame[5]["right"]).unlink()
    for k in ("robot_x_mm", "robot_y_mm", "robot_z_mm"):
        by_frame[7][k] = ""
    by_frame[9]["left"] = "../outside.png"
    (dst / by_frame[11]["left"]).write_bytes(grey_png(meta["image_width"], meta["image_height"]))
    (dst / by_frame[13]["right"]).write_bytes(huge_header_png())
    with open(dst / "frames.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    truth_path = src / "truth.json"
    if truth_path.exists():
        truth = json.loads(truth_path.read_text())
        truth["frames"] = [t for t in truth["frames"] if t["frame"] < FRAMES]
        (dst / "truth.json").write_text(json.dumps(truth) + "\n")
    print(f"{dst}: {len(rows)} frames, 6 of them broken on purpose")
    return 0


if __name__ == "__main__":
    sys.exit(main())
