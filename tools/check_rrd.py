#!/usr/bin/env python3
"""Checks a stereoservo Rerun log (.rrd) with the Rerun Python SDK (rerun-sdk==0.36.3).

Usage: check_rrd.py RUN.rrd [--summary SUMMARY.json] [--recording-name NAME]

Checks, printing one line per failure and exiting 1 on any:
- the file holds exactly one recording store (application id `stereoservo`);
- each camera (`left`, `right`) has a `Transform3D` (translation) at `/rig/<side>` and a
  `Pinhole` (projection and resolution) at `/rig/<side>/image`, with the camera image
  (`EncodedImage` or `Image`) on that same entity and the centroids (`Points2D`) under it,
  and the two cameras are on either side of the rig's origin (X < 0 left, X > 0 right);
- with --summary: as many `/rig/command` arrows as frames with a command
  (`command_robot_mm` not null) in the stereo-summary/1 file of the same run;
- with --recording-name: the recording's name property is that name.

`rerun rrd verify` is run separately (tools/check_rrd.sh).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict

import pyarrow as pa
from rerun.experimental import RrdReader


def component_cells(path: str):
    """(entity, component) -> number of non-empty cells; plus the recording entries and
    the first translation logged per entity."""
    reader = RrdReader(path)
    recordings = reader.recordings()
    cells: dict[tuple[str, str], int] = defaultdict(int)
    translations: dict[str, list[float]] = {}
    properties: dict[str, object] = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        for field, column in zip(batch.schema, batch.columns):
            meta = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
            component = meta.get("rerun:component") or meta.get("rerun.component")
            if component is None or meta.get("rerun:kind", meta.get("rerun.kind")) not in (None, "data"):
                continue
            non_empty = sum(1 for v in column.to_pylist() if v)
            cells[(chunk.entity_path, component)] += non_empty
            if component == "Transform3D:translation" and chunk.entity_path not in translations:
                first = next((v for v in column.to_pylist() if v), None)
                if first:
                    translations[chunk.entity_path] = first[0]
            if chunk.entity_path.startswith("/__properties"):
                values = [v for v in column.to_pylist() if v]
                if values:
                    properties[component] = values[-1]
    return recordings, cells, translations, properties


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd")
    ap.add_argument("--summary")
    ap.add_argument("--recording-name")
    args = ap.parse_args()
    failures: list[str] = []

    recordings, cells, translations, properties = component_cells(args.rrd)
    if len(recordings) != 1:
        failures.append(f"expected one recording store, found {len(recordings)}")
    for r in recordings:
        if r.application_id != "stereoservo":
            failures.append(f"application id {r.application_id!r}, expected 'stereoservo'")

    def has(entity: str, component: str) -> int:
        return cells.get((entity, component), 0)

    for side, sign in (("left", -1.0), ("right", 1.0)):
        cam, image = f"/rig/{side}", f"/rig/{side}/image"
        if not has(cam, "Transform3D:translation"):
            failures.append(f"{cam}: no Transform3D translation")
        else:
            x = translations[cam][0]
            if not x * sign > 0:
                failures.append(f"{cam}: camera at X = {x} mm, expected {'<' if sign < 0 else '>'} 0")
        for component in ("Pinhole:image_from_camera", "Pinhole:resolution"):
            if not has(image, component):
                failures.append(f"{image}: no {component}")
        images = has(image, "EncodedImage:blob") + has(image, "Image:buffer")
        if not images:
            failures.append(f"{image}: no camera image under the pinhole")
        points = sum(has(f"{image}/markers/{m}", "Points2D:positions") for m in ("target", "end_effector"))
        if not points:
            failures.append(f"{image}/markers: no centroids under the pinhole")
        print(f"{side}: {has(cam, 'Transform3D:translation')} transforms at {cam}, "
              f"{has(image, 'Pinhole:image_from_camera')} pinholes, {images} images and {points} centroids under {image}")

    if args.summary:
        with open(args.summary, encoding="utf-8") as f:
            summary = json.load(f)
        commands = sum(1 for fr in summary["frames"] if fr.get("command_robot_mm") is not None)
        arrows = has("/rig/command", "Arrows3D:vectors")
        print(f"commands: {commands} in the summary, {arrows} arrows at /rig/command")
        if arrows != commands:
            failures.append(f"/rig/command: {arrows} arrows for {commands} frames with a command")

    if args.recording_name is not None:
        names = [v for k, v in properties.items() if k.endswith(":name")]
        flat = [n[0] if isinstance(n, list) else n for n in names]
        if args.recording_name not in flat:
            failures.append(f"recording name {flat!r}, expected {args.recording_name!r}")
        else:
            print(f"recording name: {args.recording_name!r}, id {recordings[0].recording_id}")

    for f in failures:
        print(f"FAIL {args.rrd}: {f}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
