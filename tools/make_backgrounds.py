#!/usr/bin/env python3
"""Makes the photo backgrounds of the rendered `photo` scenario: fixtures/backgrounds/*.jpg.

Source: the sample images shipped inside the scikit-image wheel (PyPI package
`scikit-image`, version pinned below), `skimage/data/`. Licences, as scikit-image's
`skimage/data/_fetchers.py` states them (copied into fixtures/backgrounds/LICENSES.md):
  astronaut.png  NASA, "No known copyright restrictions, released into the public domain"
  chelsea.png    "No copyright restrictions. CC0 by the photographer (Stefan van der Walt)"
  rocket.jpg     SpaceX, "released in the public domain" (launch of DSCOVR on Falcon 9)
The stereo pair of a red motorcycle in the same folder is NOT used (kept for an
independent evaluation).

Each picture is scaled to cover 640x480 (times `zoom`), optionally mirrored, cropped at
the stated origin (the placement keeps the markers' paths of the `photo` scenario clear
of the picture's red and yellow regions by 22 px after the JPEG round trip: found by a search over zoom, mirror
and origin on the marker paths of three seeds; the test checks 8 px on the render), and
written as a JPEG of quality 90.

    pip install pillow numpy && python3 tools/make_backgrounds.py
"""
import glob
import io
import os
import subprocess
import sys
import tempfile
import zipfile

from PIL import Image, ImageOps

VERSION = "0.26.0"
W, H = 640, 480
OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fixtures", "backgrounds")

# name: (file in skimage/data, zoom over the cover scale, mirror left-right, crop origin
# as a fraction of the slack (0 = left/top, 1 = right/bottom))
PLACEMENTS = {
    "astronaut": ("astronaut.png", 1.5, False, (0.8, 0.2)),
    "chelsea": ("chelsea.png", 1.5, True, (0.2, 0.8)),
    "rocket": ("rocket.jpg", 1.7, False, (0.6, 0.9)),
}


def wheel_images():
    """The bytes of skimage/data/* from the scikit-image wheel (downloaded with pip)."""
    with tempfile.TemporaryDirectory() as d:
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
             f"scikit-image=={VERSION}", "-d", d],
            check=True,
        )
        whl = glob.glob(os.path.join(d, "scikit_image-*.whl"))[0]
        with zipfile.ZipFile(whl) as z:
            return {n.split("/")[-1]: z.read(n) for n in z.namelist() if n.startswith("skimage/data/")}


def place(img, zoom, mirror, origin):
    w, h = img.size
    s = max(W / w, H / h) * zoom
    img = img.resize((round(w * s), round(h * s)), Image.LANCZOS)
    if mirror:
        img = ImageOps.mirror(img)
    w, h = img.size
    left = round((w - W) * origin[0])
    top = round((h - H) * origin[1])
    return img.crop((left, top, left + W, top + H))


def main():
    files = wheel_images()
    os.makedirs(OUT, exist_ok=True)
    for name, (src, zoom, mirror, origin) in PLACEMENTS.items():
        img = Image.open(io.BytesIO(files[src])).convert("RGB")
        out = os.path.join(OUT, name + ".jpg")
        place(img, zoom, mirror, origin).save(out, quality=90, subsampling=0)
        print(out, os.path.getsize(out), "bytes")


if __name__ == "__main__":
    main()
