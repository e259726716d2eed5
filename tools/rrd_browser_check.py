#!/usr/bin/env python3
"""What a person sees of a stereoservo Rerun log in the Rerun web viewer, checked from the pixels.

Usage: rrd_browser_check.py LOG.rrd [LOG.rrd ...] [--out DIR] [--size WxH] [--chromium PATH]
       [--timeout S]

For each log: a screenshot in headless Chromium (tools/rrd-screenshot.py: the viewer of
`rerun --serve-web`, the time cursor at the end), kept in DIR (default: a temporary
directory) with, when there is one, a screenshot with the pointer on each error marker
(its text). Then, for the last frame with images (what the viewer shows at the end):

1. each camera image (left, right) is found in the screenshot (normalised
   cross-correlation of the grey levels over scales; it must match, NCC >= 0.8), and
   where no mark is (outside each mark's bounding box grown by 30 screen px, which holds
   its box, centroid and label) the screenshot has the image's own colours: the median
   of the largest channel difference <= 12 levels and 90 % of the pixels within 30;
2. the marks are visible: on the mark's pixels (its segmentation mask) the screenshot
   moves from the image's colour towards the mark's class colour (at least a fifth of
   the way, where that colour is far from the image's), or the mark's box and centroid
   (full class colour) show around it;
3. no error marker (Rerun's red "!" disc) anywhere in the window.

One line per check; exit 1 if any failed, 2 if a tool is missing or a page did not load.
Needs: pip install -r tools/requirements-interop.txt -r tools/requirements-browser.txt;
apt-get install chromium.
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("rrd_screenshot", HERE / "rrd-screenshot.py")
shot_tool = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(shot_tool)

# The marks' class colours in the log (src/logging/rrd_layout.rs: TRUTH_P_RGB, TRUTH_Q_RGB).
CLASS_RGB = {"target": (255, 220, 0), "end_effector": (255, 40, 40)}
# Their class ids in the masks (src/logging/rrd_sink.rs: TARGET_CLASS, END_EFFECTOR_CLASS).
CLASS_ID = {"target": 1, "end_effector": 2}

# 1. Where no mark is. The viewer draws the PNG's pixels (lossless) as a texture scaled
# to the panel; against the same image resampled here, the differences are resampling
# phase and filter (a fraction of the local gradient, a few levels on the smooth
# rendered backgrounds, more at edges): 12 levels (~5 % of the range) for the median and
# 30 for the 90th percentile leave room for that. A background class drawn at opacity a
# moves every pixel by a·|class − image|: at the former 0.5 and an auto colour tens of
# levels away, a shift of 30 levels and more on most pixels.
MEDIAN_MAX = 12
P90_MAX = 30
# Room around a mark's bounding box for its box outline, centroid and label (screen px).
MARK_MARGIN = 30
# 2. A mark's mask is drawn at MASK_ALPHA = 100/255 = 0.39 of the class colour; a fifth
# leaves room for the antialiased rim and the resampling of the small mask.
MARK_SHIFT_MIN = 0.2
# Pixels counted for the shift: those whose colour is at least this far from the class
# colour (the shift is not measurable on a ball of the class's own colour).
MARK_CONTRAST_MIN = 60
NCC_MIN = 0.8


def read_last_images(rrd: Path, at_frame: int | None = None) -> dict[str, dict]:
    """Per side, the last frame's camera image (RGB array) and its two marks' masks (bool
    arrays), from the log itself (or the last at or before `at_frame`)."""
    import pyarrow as pa  # noqa: F401 (rerun's reader returns pyarrow batches)
    from rerun.experimental import RrdReader

    latest: dict[tuple[str, str], tuple[int, object]] = {}
    for chunk in RrdReader(str(rrd)).stream():
        entity = chunk.entity_path
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "frame" not in names:
            continue
        frames = batch.column("frame").to_pylist()
        for field, column in zip(batch.schema, batch.columns):
            meta = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
            component = meta.get("rerun:component") or meta.get("rerun.component")
            if component not in ("EncodedImage:blob", "SegmentationImage:buffer", "SegmentationImage:format"):
                continue
            for f, v in zip(frames, column.to_pylist()):
                if at_frame is not None and f > at_frame:
                    continue
                if v and (latest.get((entity, component)) is None or f >= latest[(entity, component)][0]):
                    latest[(entity, component)] = (f, v[0])
    out = {}
    for side in ("left", "right"):
        base = f"/rig/{side}/image"
        blob = latest.get((base, "EncodedImage:blob"))
        if blob is None:
            raise SystemExit(f"rrd_browser_check: {rrd}: no encoded image at {base}")
        frame, data = blob
        rgb = np.asarray(Image.open(io.BytesIO(bytes(data))).convert("RGB"))
        masks = {}
        for mark, class_id in CLASS_ID.items():
            # One mask of both marks (class ids); logs before 2026-12-24 had one per mark.
            for path in (f"{base}/markers/mask", f"{base}/markers/{mark}/mask"):
                buf = latest.get((path, "SegmentationImage:buffer"))
                if buf is None or buf[0] != frame:
                    continue
                ids = np.frombuffer(bytes(buf[1]), dtype=np.uint8)
                if ids.size == rgb.shape[0] * rgb.shape[1]:
                    masks[mark] = ids.reshape(rgb.shape[:2]) == class_id
                break
        out[side] = {"frame": frame, "rgb": rgb, "masks": masks}
    return out


def _ncc_map(image: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Normalised cross-correlation of `template` at every valid offset of `image` (FFT)."""
    ih, iw = image.shape
    th, tw = template.shape
    t = template - template.mean()
    tnorm = np.sqrt((t * t).sum())
    if tnorm == 0 or th > ih or tw > iw:
        return np.full((1, 1), -1.0)
    shape = (ih + th, iw + tw)
    corr = np.fft.irfft2(np.fft.rfft2(image, shape) * np.conj(np.fft.rfft2(t, shape)), shape)
    corr = corr[: ih - th + 1, : iw - tw + 1]
    ii = np.pad(image, ((1, 0), (1, 0))).cumsum(0).cumsum(1)
    ii2 = np.pad(image * image, ((1, 0), (1, 0))).cumsum(0).cumsum(1)

    def window(a):
        return a[th:, tw:] - a[:-th, tw:] - a[th:, :-tw] + a[:-th, :-tw]

    n = th * tw
    s, s2 = window(ii), window(ii2)
    var = np.maximum(s2 - s * s / n, 1e-9)
    return corr / (np.sqrt(var) * tnorm)


def locate(screen: np.ndarray, image: np.ndarray) -> tuple[float, int, int, float]:
    """(NCC, x, y, scale) of the best match of `image` (RGB) in `screen` (RGB): coarse on
    a half-size screen over scales 0.2 … 2, then at full size around the best scale."""
    grey = lambda a: a.astype(np.float64).mean(axis=2)  # noqa: E731
    screen_g = grey(screen)
    half = grey(np.asarray(Image.fromarray(screen).resize((screen.shape[1] // 2, screen.shape[0] // 2), Image.BOX)))
    h, w = image.shape[:2]
    pil = Image.fromarray(image)
    best = (-2.0, 0, 0, 1.0)
    for scale in np.arange(0.2, 2.0, 0.02):
        tw, th = int(round(w * scale / 2)), int(round(h * scale / 2))
        if tw < 8 or th < 8 or tw > half.shape[1] or th > half.shape[0]:
            continue
        m = _ncc_map(half, grey(np.asarray(pil.resize((tw, th), Image.BOX))))
        y, x = np.unravel_index(np.argmax(m), m.shape)
        if m[y, x] > best[0]:
            best = (float(m[y, x]), int(x) * 2, int(y) * 2, float(scale))
    coarse = best
    best = (-2.0, 0, 0, 1.0)
    for scale in np.arange(coarse[3] - 0.02, coarse[3] + 0.0201, 0.004):
        tw, th = int(round(w * scale)), int(round(h * scale))
        x0, y0 = max(0, coarse[1] - 8), max(0, coarse[2] - 8)
        region = screen_g[y0 : y0 + th + 16, x0 : x0 + tw + 16]
        m = _ncc_map(region, grey(np.asarray(pil.resize((tw, th), Image.BOX))))
        y, x = np.unravel_index(np.argmax(m), m.shape)
        if m[y, x] > best[0]:
            best = (float(m[y, x]), x0 + int(x), y0 + int(y), float(scale))
    return best


def check_side(name: str, screen: np.ndarray, side: dict) -> list[str]:
    """The failures of one camera panel (empty: all passed); prints one line per check."""
    failures = []
    rgb, masks = side["rgb"], side["masks"]
    ncc, x, y, scale = locate(screen, rgb)
    h, w = rgb.shape[:2]
    tw, th = int(round(w * scale)), int(round(h * scale))
    found = f"at ({x}, {y}), {tw}x{th} px (NCC {ncc:.2f})"
    if ncc < NCC_MIN or y + th > screen.shape[0] or x + tw > screen.shape[1]:
        failures.append(f"{name}: the camera image is not found in the window (best {found})")
        print(f"FAIL {failures[-1]}")
        return failures
    shown = screen[y : y + th, x : x + tw].astype(np.int16)
    expected = np.asarray(Image.fromarray(rgb).resize((tw, th), Image.BILINEAR)).astype(np.int16)
    diff = np.abs(shown - expected).max(axis=2)
    free = np.ones((th, tw), dtype=bool)
    for mask in masks.values():
        ys, xs = np.nonzero(mask)
        if len(xs) == 0:
            continue
        x0 = max(0, int(xs.min() * scale) - MARK_MARGIN)
        x1 = min(tw, int((xs.max() + 1) * scale) + MARK_MARGIN)
        y0 = max(0, int(ys.min() * scale) - MARK_MARGIN)
        y1 = min(th, int((ys.max() + 1) * scale) + MARK_MARGIN)
        free[y0:y1, x0:x1] = False
    d = diff[free]
    median, p90 = float(np.median(d)), float(np.percentile(d, 90))
    line = f"{name}: image {found}, where no mark is: median difference {median:.0f}, 90 % within {p90:.0f} levels"
    if median > MEDIAN_MAX or p90 > P90_MAX:
        failures.append(f"{line} (more than {MEDIAN_MAX} / {P90_MAX}: the image is tinted)")
        print(f"FAIL {failures[-1]}")
    else:
        print(f"ok   {line}")
    # 2. The marks.
    for mark, mask in masks.items():
        cls = np.array(CLASS_RGB[mark], dtype=np.float64)
        small = np.asarray(Image.fromarray(mask.astype(np.uint8) * 255).resize((tw, th), Image.BOX)) >= 255
        ys, xs = np.nonzero(mask)
        if len(xs) == 0:
            failures.append(f"{name} {mark}: no mask pixels in the log's last frame")
            print(f"FAIL {failures[-1]}")
            continue
        img = expected[small].astype(np.float64)
        got = shown[small].astype(np.float64)
        towards = cls - img
        far = np.linalg.norm(towards, axis=1) >= MARK_CONTRAST_MIN
        shift = None
        if far.sum() >= 10:
            t = towards[far]
            shift = float(np.median(((got[far] - img[far]) * t).sum(axis=1) / (t * t).sum(axis=1)))
        # The box and centroid in full class colour around the mark, beyond what the
        # image itself has of that colour there.
        x0, x1 = max(0, int(xs.min() * scale) - 6), min(tw, int((xs.max() + 1) * scale) + 6)
        y0, y1 = max(0, int(ys.min() * scale) - 6), min(th, int((ys.max() + 1) * scale) + 6)

        def class_coloured(a):
            return int((np.abs(a[y0:y1, x0:x1] - cls).max(axis=2) <= 25).sum())

        drawn = class_coloured(shown) - class_coloured(expected)
        shift_text = "n/a (the mark has the class colour)" if shift is None else f"{shift:.2f}"
        line = f"{name} {mark}: mask shift towards the class colour {shift_text}, {drawn} px of box/centroid drawn"
        if (shift is not None and shift >= MARK_SHIFT_MIN) or drawn >= 20:
            print(f"ok   {line}")
        else:
            failures.append(f"{line} (the mark is not visible)")
            print(f"FAIL {failures[-1]}")
    return failures


def check(rrd: Path, out_dir: Path, size, chromium, timeout) -> list[str]:
    out = out_dir / (rrd.stem + ".png")
    files = shot_tool.screenshot(rrd, out, size, [], chromium, timeout, hover_errors=True)
    screen = np.asarray(Image.open(out).convert("RGB"))
    sides = read_last_images(rrd)
    failures = []
    for side, data in sides.items():
        failures += check_side(f"{rrd.name} {side} camera (frame {data['frame']})", screen, data)
    errors = int(shot_tool.error_pixels(screen).sum())
    line = f"{rrd.name}: {errors} pixels of the error marker's colour"
    if errors >= shot_tool.ERROR_MIN_PIXELS:
        hovers = ", ".join(str(f) for f in files[1:]) or "none"
        failures.append(f"{line}: an error marker is shown (its text: {hovers})")
        print(f"FAIL {failures[-1]}")
    else:
        print(f"ok   {line}: no error marker")
    return failures


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path, nargs="+")
    ap.add_argument("--out", type=Path, default=None, help="where the screenshots go (default: a temporary directory)")
    ap.add_argument("--size", type=shot_tool.parse_size, default=(1280, 800))
    ap.add_argument("--chromium", default=None)
    ap.add_argument("--timeout", type=float, default=300.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = args.out or Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        failures = []
        for rrd in args.rrd:
            try:
                failures += check(rrd, out_dir, args.size, args.chromium, args.timeout)
            except shot_tool.ScreenshotError as e:
                print(f"rrd_browser_check: {e}", file=sys.stderr)
                return 2
    if failures:
        print(f"rrd_browser_check: {len(failures)} check(s) failed")
        return 1
    print("rrd_browser_check: all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
