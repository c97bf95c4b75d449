"""The web viewer in a real browser: Debian's Chromium, headless, driven through the DevTools protocol.

A live session on the particle engine (``shearloop run --view web``, N = 24, 1.2 strain) serves the
web viewer; Chromium opens the page's full address, and the test screenshots it until the pixels
show the particles (coloured spheres in the 3D view) and drawn plots (lines across the time-series
column), or fails after 150 s. A blank page, the loading logo or the welcome screen do not pass
(``viewer_drawn`` is also checked against a viewer with no session). The last screenshot is kept
in ``test-artifacts/`` (``$SHEARLOOP_ARTIFACTS`` to change). Skipped, with the reason, where no
chromium is installed (``.ci/run`` installs it where apt-get can).
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from shearloop.viewer.screenshot import capture, find_chromium, viewer_drawn

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = Path(os.environ.get("SHEARLOOP_ARTIFACTS", ROOT / "test-artifacts"))

pytestmark = pytest.mark.skipif(find_chromium() is None, reason="no chromium installed (apt-get install chromium)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGINT)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def _serve(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, "wb") as f:
        return subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _wait_for(log: Path, text: str, p: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        assert p.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")[-2000:]
        time.sleep(0.2)


def test_live_web_viewer_draws_particles_and_plots_in_chromium(tmp_path):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    web, grpc = _free_port(), _free_port()
    url = f"http://localhost:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy"
    log = tmp_path / "run.log"
    run = _serve([sys.executable, "-m", "shearloop.run", "--set", "system.n=24", "--set", "run.preshear=0.1",
                  "--duration", "1.2", "--record-dir", "", "--view", "web", "--web-port", str(web),
                  "--grpc-port", str(grpc), "--view-linger", "300"], log)
    try:
        _wait_for(log, f"web viewer: {url}", run, 120)
        _wait_for(log, "serving at", run, 240)  # the run is done: every tick is in the viewer
        png, ok, shots = capture(url, timeout=150, every=5, ready=lambda b: viewer_drawn(b)[0])
        (ARTIFACTS / "web-viewer-live.png").write_bytes(png)
        assert ok, f"after {shots} screenshots: {viewer_drawn(png)[1]} (see {ARTIFACTS / 'web-viewer-live.png'})"
    finally:
        _stop(run)


def test_the_pixel_check_rejects_a_viewer_without_data(tmp_path):
    web, grpc = _free_port(), _free_port()
    log = tmp_path / "viewer.log"
    view = _serve([sys.executable, "-m", "shearloop.viewer.live", "--session", "nobody-here", "--serve-web",
                   "--web-port", str(web), "--grpc-port", str(grpc)], log)
    try:
        _wait_for(log, "web viewer:", view, 60)
        url = f"http://localhost:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy"
        png, ok, _ = capture(url, timeout=0, every=15)
        (ARTIFACTS / "web-viewer-empty.png").write_bytes(png)
        ok, stats = viewer_drawn(png)
        assert not ok and stats["particles"] < 0.02 and stats["plots"] < 0.5, stats
        assert len(png) > 10_000  # a real page was rendered, not an error stub
    finally:
        _stop(view)
