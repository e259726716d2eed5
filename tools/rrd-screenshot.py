#!/usr/bin/env python3
"""Screenshots of a Rerun log (.rrd) in the Rerun web viewer, in headless Chromium.

Usage: rrd-screenshot.py LOG.rrd -o SHOT.png [--size 1600x1000] [--hover X,Y ...]
       [--chromium PATH] [--timeout S]

Serves LOG.rrd over HTTP on 127.0.0.1 (a free port), starts the Rerun web viewer with
`rerun --serve-web --bind 127.0.0.1` (rerun-sdk==0.36.3, tools/requirements-interop.txt)
pointed at it, opens that viewer in Debian's `chromium` driven by playwright (PyPI; no
`playwright install`: the browser is `--chromium`, default `$CHROMIUM` or `chromium` on
PATH) with WebGL on SwiftShader (`--use-gl=angle --use-angle=swiftshader
--enable-unsafe-swiftshader`), waits until the whole file has been fetched and the page
has stopped changing (two screenshots in a row the same), and saves SHOT.png. With
--hover X,Y it then moves the mouse there and saves SHOT-hover-N.png (tooltips, such as
an error marker's text). Everything it starts is stopped at the end; every wait is
bounded by --timeout (default 300 s). Exit 0 on success, 2 when a tool is missing or the
page did not load in time (one line on stderr).

Also a module: `screenshot(rrd, out, ...)` (tools/rrd_browser_check.py uses it).
"""

from __future__ import annotations

import argparse
import base64
import functools
import hashlib
import http.server
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

CHROMIUM_FLAGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


class ScreenshotError(Exception):
    """The viewer could not be started, or the page did not load in time."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _FileServer:
    """Serves one file (with CORS, for the viewer's origin) and notes when it was sent whole."""

    def __init__(self, path: Path):
        self.path = path
        self.name = urllib.parse.quote(path.name)
        self.sent_whole = threading.Event()
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 (http.server's name)
                if self.path.split("?")[0] != "/" + server.name:
                    self.send_error(404)
                    return
                data = server.path.read_bytes()
                self.send_response(200)
                self.send_header("Content-Type", "application/octet-stream")
                self.send_header("Content-Length", str(len(data)))
                self.send_header("Access-Control-Allow-Origin", "*")
                self.end_headers()
                self.wfile.write(data)
                server.sent_whole.set()

            def log_message(self, *args):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/{self.name}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


def _rerun_cmd() -> list[str]:
    exe = shutil.which("rerun")
    if exe is None:
        raise ScreenshotError("the `rerun` CLI is not on PATH (pip install -r tools/requirements-interop.txt)")
    return [exe]


def _wait_http(url: str, deadline: float, proc: subprocess.Popen) -> None:
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ScreenshotError(f"`rerun --serve-web` exited with status {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.3)
    raise ScreenshotError(f"the web viewer did not answer at {url} in time")


def screenshot(
    rrd: Path,
    out: Path,
    size: tuple[int, int] = (1600, 1000),
    hovers: list[tuple[float, float]] | None = None,
    chromium: str | None = None,
    timeout_s: float = 300.0,
    log=print,
    hover_errors: bool = False,
) -> list[Path]:
    """Saves the screenshot of `rrd` to `out` (and one per hover position); returns the
    files written. Raises ScreenshotError."""
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    chromium = chromium or os.environ.get("CHROMIUM") or shutil.which("chromium")
    if not chromium or not Path(chromium).exists():
        raise ScreenshotError("no chromium (apt-get install chromium, or --chromium PATH)")
    if not rrd.is_file():
        raise ScreenshotError(f"{rrd}: no such file")
    deadline = time.monotonic() + timeout_s
    written: list[Path] = []
    with _FileServer(rrd.resolve()) as files:
        web_port = free_port()
        grpc_port = free_port()
        cmd = _rerun_cmd() + [
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--web-viewer-port",
            str(web_port),
            "--port",
            str(grpc_port),
            files.url,
        ]
        # A session of its own, so that the viewer server (a child of the `rerun` wrapper)
        # is stopped with it.
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            viewer = f"http://127.0.0.1:{web_port}"
            _wait_http(viewer + "/", deadline, proc)
            page_url = viewer + "/?url=" + urllib.parse.quote(files.url, safe="")
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=chromium, headless=True, args=CHROMIUM_FLAGS)
                try:
                    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
                    panics: list[str] = []
                    page.on(
                        "console",
                        lambda m: panics.append(m.text) if m.type == "error" and "panicked" in m.text else None,
                    )
                    # Playwright's own screenshot waits for web fonts, which the busy
                    # canvas can hold up for minutes: the DevTools capture does not.
                    cdp = page.context.new_cdp_session(page)

                    def capture() -> bytes:
                        return base64.b64decode(cdp.send("Page.captureScreenshot", {"format": "png"})["data"])

                    t0 = time.monotonic()
                    page.goto(page_url, timeout=max(1.0, deadline - time.monotonic()) * 1000)
                    while not files.sent_whole.wait(timeout=0.5):
                        if time.monotonic() > deadline:
                            raise ScreenshotError(f"the viewer did not fetch {rrd} in time")
                    log(f"rrd-screenshot: {rrd} fetched after {time.monotonic() - t0:.1f} s")
                    # Loaded: the page stops changing once every chunk is ingested and
                    # the time cursor has followed to the end.
                    previous = None
                    seen_error = False
                    while True:
                        time.sleep(2.0)
                        shot = capture()
                        if hover_errors and not seen_error and error_badges(shot):
                            # An error marker while loading (it may go once all is in):
                            # its text, with the pointer on it.
                            seen_error = True
                            x, y = error_badges(shot)[0]
                            page.mouse.move(x, y)
                            time.sleep(1.0)
                            page.mouse.move(x + 1, y)
                            time.sleep(2.0)
                            loading_out = out.with_name(f"{out.stem}-error-while-loading{out.suffix}")
                            loading_out.write_bytes(capture())
                            written.append(loading_out)
                            log(f"rrd-screenshot: an error marker while loading: {loading_out}")
                            page.mouse.move(0, size[1] - 1)
                        if panics:
                            raise ScreenshotError(f"the viewer panicked: {panics[0][:300]}")
                        digest = hashlib.sha256(shot).digest()
                        if digest == previous:
                            break
                        previous = digest
                        if time.monotonic() > deadline:
                            out.write_bytes(shot)
                            raise ScreenshotError(f"the viewer did not settle on {rrd} in time (last view: {out})")
                    out.write_bytes(shot)
                    written.append(out)
                    log(f"rrd-screenshot: {out} after {time.monotonic() - t0:.1f} s")
                    hovers = list(hovers or [])
                    if hover_errors:
                        badges = error_badges(shot)
                        log(f"rrd-screenshot: {len(badges)} error marker(s) at {badges}")
                        hovers += badges
                    for i, (x, y) in enumerate(hovers):
                        page.mouse.move(x, y)
                        time.sleep(1.0)
                        # egui shows a tooltip once the pointer rests: a second small move.
                        page.mouse.move(x + 1, y)
                        time.sleep(2.0)
                        hover_out = out.with_name(f"{out.stem}-hover-{i}{out.suffix}")
                        hover_out.write_bytes(capture())
                        written.append(hover_out)
                        log(f"rrd-screenshot: {hover_out} (pointer at {x}, {y})")
                except PlaywrightError as e:
                    raise ScreenshotError(f"browser: {str(e).splitlines()[0]}") from e
                finally:
                    browser.close()
        finally:
            try:
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait(timeout=10)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
    return written


# The viewer's error marker (a filled circle with "!" in a view's title bar, or next to
# an entity in the blueprint tree): Rerun 0.36's error colour, sampled from a screenshot.
ERROR_RGB = (236, 0, 79)
# A marker is a ~12 px disc: ~110 pixels of that colour; fewer are antialiasing or noise.
ERROR_MIN_PIXELS = 40


def error_pixels(rgb) -> "numpy.ndarray":
    """Mask of the pixels of the error colour (each channel within 10 levels: the disc's
    antialiased rim is left out, its inside is exact) of an RGB array."""
    import numpy as np

    diff = np.abs(rgb.astype(np.int16) - np.array(ERROR_RGB, dtype=np.int16))
    return (diff <= 10).all(axis=2)


def error_badges(png: bytes) -> list[tuple[float, float]]:
    """Centres (x, y) of the error markers in a screenshot: clusters of the error colour of
    at least ERROR_MIN_PIXELS pixels (clustered on a 24 px grid)."""
    import io

    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    ys, xs = np.nonzero(error_pixels(rgb))
    cells: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for x, y in zip(xs.tolist(), ys.tolist()):
        cells.setdefault((x // 24, y // 24), []).append((x, y))
    centres = []
    for pts in cells.values():
        if len(pts) >= ERROR_MIN_PIXELS:
            centres.append((sum(p[0] for p in pts) / len(pts), sum(p[1] for p in pts) / len(pts)))
    return centres


def parse_size(text: str) -> tuple[int, int]:
    w, _, h = text.partition("x")
    return int(w), int(h)


def parse_point(text: str) -> tuple[float, float]:
    x, _, y = text.partition(",")
    return float(x), float(y)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("-o", "--out", type=Path, required=True)
    ap.add_argument("--size", type=parse_size, default=(1600, 1000), help="viewport WxH (default 1600x1000)")
    ap.add_argument("--hover", type=parse_point, action="append", default=[], help="X,Y: a screenshot with the pointer there")
    ap.add_argument("--hover-errors", action="store_true", help="also a screenshot with the pointer on each error marker")
    ap.add_argument("--chromium", default=None)
    ap.add_argument("--timeout", type=float, default=300.0)
    args = ap.parse_args()
    try:
        screenshot(
            args.rrd, args.out, args.size, args.hover, args.chromium, args.timeout, hover_errors=args.hover_errors
        )
    except ScreenshotError as e:
        print(f"rrd-screenshot: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        print(f"rrd-screenshot: {e.name} is missing (pip install -r tools/requirements-browser.txt)", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
