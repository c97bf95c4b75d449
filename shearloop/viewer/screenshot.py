"""A headless Chromium driven through the DevTools protocol: screenshots of the web viewer.

::

    shearloop screenshot URL --out view.png [--wait S] [--size 1280x800] [--chromium PATH] [--colors N]
                         [--check-viewer]

Chromium's one-shot ``--screenshot`` flag captures the Rerun page before its wasm viewer has
drawn anything (only the loading logo). What works: start Chromium with ``--headless=new
--no-sandbox --remote-debugging-port=0`` (WebGL2 through SwiftShader, no GPU needed), read the
port it chose from ``DevToolsActivePort``, open a page target over the DevTools websocket,
``Page.navigate``, wait in real time, and ``Page.captureScreenshot`` -- repeatedly, until the
caller's ``ready(png_bytes)`` accepts the image or the timeout passes.

The websocket client is tornado's (already installed as a dependency of dask.distributed): a
maintained library instead of a hand-written websocket framing, and no new dependency. Every
DevTools call has a timeout; Chromium is killed (its whole process group) on exit.
"""
from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any, Callable

__all__ = ["find_chromium", "BrowserError", "capture", "viewer_drawn", "register"]

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


class BrowserError(RuntimeError):
    """Chromium is missing, did not start, or a DevTools call failed or timed out."""


def find_chromium(explicit: str | None = None) -> str | None:
    """Path of a Chromium binary (``explicit``, ``$CHROMIUM``, or the usual names on PATH)."""
    for name in ((explicit,) if explicit else (os.environ.get("CHROMIUM"), *CANDIDATES)):
        if name and (path := shutil.which(name)):
            return path
    return None


class _DevTools:
    """One page target's websocket: ``call(method, params)`` with a timeout."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.next_id = 0

    async def call(self, method: str, params: dict | None = None, timeout: float = 60.0) -> dict:
        self.next_id += 1
        mid = self.next_id
        await self.ws.write_message(json.dumps({"id": mid, "method": method, "params": params or {}}))
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise BrowserError(f"DevTools {method}: no answer within {timeout:g} s")
            msg = await asyncio.wait_for(self.ws.read_message(), left)
            if msg is None:
                raise BrowserError(f"DevTools {method}: the browser closed the connection")
            data = json.loads(msg)
            if data.get("id") == mid:
                if "error" in data:
                    raise BrowserError(f"DevTools {method}: {data['error'].get('message', data['error'])}")
                return data.get("result", {})


def _start(chromium: str, profile: Path, size: tuple[int, int]) -> tuple[subprocess.Popen, int]:
    argv = [chromium, "--headless=new", "--no-sandbox", "--remote-debugging-port=0",
            f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}", "--no-first-run",
            "--no-default-browser-check", "--disable-dev-shm-usage", "--hide-scrollbars", "about:blank"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    port_file = profile / "DevToolsActivePort"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace").strip().splitlines()[-3:] if proc.stderr else []
            raise BrowserError(f"chromium exited ({proc.returncode}) at start: {' / '.join(err)}")
        if port_file.exists():
            lines = port_file.read_text().split()
            if lines and lines[0].isdigit():
                return proc, int(lines[0])
        time.sleep(0.1)
    _kill(proc)
    raise BrowserError("chromium did not open its DevTools port within 60 s")


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(10)


def _page_ws_url(port: int) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
        targets = json.loads(r.read())
    pages = [t for t in targets if t.get("type") == "page" and t.get("webSocketDebuggerUrl")]
    if not pages:
        raise BrowserError("chromium has no page target")
    return pages[0]["webSocketDebuggerUrl"]


async def _drive(ws_url: str, url: str, size: tuple[int, int], timeout: float, every: float,
                 ready: Callable[[bytes], bool]) -> tuple[bytes, bool, int]:
    from tornado.websocket import websocket_connect

    ws = await asyncio.wait_for(websocket_connect(ws_url, max_message_size=256 * 2**20), 20)
    try:
        dt = _DevTools(ws)
        await dt.call("Emulation.setDeviceMetricsOverride",
                      {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False})
        await dt.call("Page.enable")
        await dt.call("Page.navigate", {"url": url})
        deadline = time.monotonic() + timeout
        shots = 0
        png = b""
        while True:
            await asyncio.sleep(every)
            res = await dt.call("Page.captureScreenshot", {"format": "png"},
                                timeout=max(30.0, deadline - time.monotonic()))
            png = base64.b64decode(res["data"])
            shots += 1
            if ready(png):
                return png, True, shots
            if time.monotonic() >= deadline:
                return png, False, shots
    finally:
        ws.close()


def capture(url: str, *, timeout: float = 120.0, every: float = 5.0, size: tuple[int, int] = (1280, 800),
            ready: Callable[[bytes], bool] = lambda png: True, chromium: str | None = None) -> tuple[bytes, bool, int]:
    """Screenshot ``url`` every ``every`` s until ``ready(png)`` or ``timeout`` s; (png, ready, shots)."""
    exe = find_chromium(chromium)
    if exe is None:
        raise BrowserError("no chromium found (install Debian's 'chromium' or set $CHROMIUM)")
    with tempfile.TemporaryDirectory(prefix="shearloop-chromium-") as tmp:
        proc, port = _start(exe, Path(tmp), size)
        try:
            return asyncio.run(_drive(_page_ws_url(port), url, size, timeout, every, ready))
        except (OSError, asyncio.TimeoutError) as e:
            raise BrowserError(f"DevTools connection failed: {type(e).__name__}: {e}") from e
        finally:
            _kill(proc)


# ---------------------------------------------------------------------------------------------
# what a screenshot of the shearloop viewer shows
# ---------------------------------------------------------------------------------------------

def _saturated(rgb) -> "Any":
    import numpy as np

    a = rgb.astype(np.int16)
    return (a.max(axis=2) - a.min(axis=2)) > 60  # coloured (particles, plot lines), not UI grey


def viewer_drawn(png: bytes) -> tuple[bool, dict[str, float]]:
    """Check a screenshot of the shearloop viewer's layout (:func:`shearloop.viewer.live.blueprint`).

    The 3D view fills the left 3/5 of the page, the time series the right 2/5, under a ~40 px
    top bar. ``particles``: the fraction of coloured pixels in the 3D view (the spheres are
    coloured by contact count; an empty view is grey); ``plots``: the fraction of the plot
    column's pixel columns that hold a coloured pixel (drawn lines run across the plot; the
    legend alone covers a few columns). True when particles > 2 % and plots > 50 %.
    """
    import io

    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    h, w, _ = rgb.shape
    top = 40
    sat = _saturated(rgb[top:int(0.95 * h)])
    left = sat[:, : int(0.58 * w)]
    right = sat[:, int(0.62 * w):]
    stats = {"particles": float(left.mean()), "plots": float(right.any(axis=0).mean())}
    return stats["particles"] > 0.02 and stats["plots"] > 0.5, stats


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 1280x800, got {text!r}") from None
    if not (200 <= w <= 4096 and 200 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"size must be 200..4096 pixels each way, got {text!r}")
    return w, h


def _palette(png: bytes, colors: int) -> bytes:
    """The PNG re-encoded with an adaptive palette of ``colors`` colours (no dithering)."""
    import io

    from PIL import Image

    im = Image.open(io.BytesIO(png)).convert("RGB")
    buf = io.BytesIO()
    im.quantize(colors=colors, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE).save(
        buf, format="PNG", optimize=True)
    return buf.getvalue()


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``screenshot`` to an argparse subparsers object."""
    p = subparsers.add_parser("screenshot", help="screenshot a page (the web viewer) in headless Chromium",
                              description="Open URL in headless Chromium through the DevTools protocol, wait, "
                                          "save a PNG.")
    p.add_argument("url", help="page address, e.g. http://localhost:9090/?url=rerun+http://127.0.0.1:9876/proxy")
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--wait", type=float, default=30.0, metavar="S", help="seconds to wait before the capture")
    p.add_argument("--size", type=_size, default=(1280, 800), help="viewport WxH (default 1280x800)")
    p.add_argument("--chromium", metavar="PATH", help="browser binary (default: $CHROMIUM or chromium on PATH)")
    p.add_argument("--colors", type=int, default=0, metavar="N",
                   help="save with a palette of N colours (2..256, no dithering: a small PNG for docs/); 0: full colour")
    p.add_argument("--check-viewer", action="store_true",
                   help="capture every 5 s until the shearloop viewer shows particles and plots (at most "
                        "--wait s); exit 1 if it never does")
    p.set_defaults(func=_cli)
    return p


def _cli(args: argparse.Namespace) -> int:
    if not (args.wait >= 0 and args.wait < 3600):
        print("shearloop: error: screenshot: --wait must be 0..3600 s", file=sys.stderr)
        return 2
    if args.colors and not 2 <= args.colors <= 256:
        print("shearloop: error: screenshot: --colors must be 0 or 2..256", file=sys.stderr)
        return 2
    out = Path(args.out)
    if not out.resolve().parent.is_dir():
        print(f"shearloop: error: screenshot: output folder of {args.out!r} does not exist", file=sys.stderr)
        return 2
    try:
        if args.check_viewer:
            png, ok, shots = capture(args.url, timeout=args.wait, every=5.0, size=args.size,
                                     ready=lambda b: viewer_drawn(b)[0], chromium=args.chromium)
        else:
            png, ok, shots = capture(args.url, timeout=0.0, every=max(args.wait, 0.1), size=args.size,
                                     chromium=args.chromium)
    except BrowserError as e:
        print(f"shearloop: error: screenshot: {e}", file=sys.stderr)
        return 1
    if args.colors:
        png = _palette(png, args.colors)
    out.write_bytes(png)
    print(f"wrote {out} ({len(png) // 1024} KiB)")
    if args.check_viewer:
        stats = viewer_drawn(png)[1]
        print(f"viewer {'drawn' if ok else 'NOT drawn'} after {shots} captures: coloured 3D-view pixels "
              f"{100 * stats['particles']:.1f} %, plot columns with lines {100 * stats['plots']:.0f} %")
        return 0 if ok else 1
    return 0
