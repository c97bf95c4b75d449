"""End-to-end test of the container deployment (docker/compose.yaml) via docker/test.sh --short.

Marked ``docker``; it runs in the ordinary test suite wherever Docker Engine and compose work
(CI included: about 3-4 minutes with the base image and the wheels cached, plus about 1 minute
for the debootstrap base the first time) and is skipped, with the reason, where they do not.
Deselect it explicitly with ``-m "not docker"``.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEST_SH = REPO / "docker" / "test.sh"

pytestmark = pytest.mark.docker


def _docker_unavailable() -> str | None:
    if sys.platform != "linux":
        return "docker deployment test runs on Linux only"
    if shutil.which("docker") is None:
        return "docker CLI not found"
    try:
        r = subprocess.run(["docker", "info"], capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"docker info failed: {e}"
    if r.returncode != 0:
        return "docker daemon not reachable: " + r.stderr.decode(errors="replace").strip()[:200]
    compose_ok = subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0
    if not compose_ok and shutil.which("docker-compose") is None:
        return "neither 'docker compose' nor 'docker-compose' found"
    base = os.environ.get("BASE_IMAGE", "shearloop-base:bookworm")
    have_base = subprocess.run(["docker", "image", "inspect", base], capture_output=True).returncode == 0
    if not have_base and (os.geteuid() != 0 or shutil.which("debootstrap") is None and shutil.which("apt-get") is None):
        return f"base image {base} missing and cannot be built here (needs root and debootstrap)"
    return None


def test_compose_deployment_end_to_end() -> None:
    reason = _docker_unavailable()
    if reason:
        pytest.skip(reason)
    env = dict(os.environ, COMPOSE_PROJECT_NAME=f"shearloop-pytest-{os.getpid()}")
    proc = subprocess.Popen(["bash", str(TEST_SH), "--short"], cwd=REPO, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=900)
    except subprocess.TimeoutExpired:
        # SIGTERM, not SIGKILL: test.sh's EXIT trap then takes its compose project down (a killed
        # script left five containers running, and the engine's one took a core)
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
        pytest.fail("docker/test.sh --short ran past 900 s; its output:\n" + out[-6000:])
    assert proc.returncode == 0, "docker/test.sh --short failed:\n" + out[-6000:]
    assert "PASS" in out
