"""Helpers for the tests that run real Zenoh sessions on loopback (no mocks).

Every process gets explicit ``tcp/127.0.0.1:PORT`` endpoints on fresh free ports, multicast
scouting is off (``protocols.zenoh_config``), every wait has a timeout, and subprocesses are
killed by the caller in ``finally`` blocks (:func:`stop`).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import zenoh

from protocols import wire
from protocols.zenoh_config import loopback_endpoint, zenoh_config_json5

ROOT = Path(__file__).resolve().parent.parent
TINY = str(Path(__file__).resolve().parent / "tiny_controller.py")


def endpoint() -> str:
    return loopback_endpoint()


def _spawn(argv: list[str], log: Path) -> subprocess.Popen:
    f = open(log, "wb")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, env=env,
                         start_new_session=True)
    p._log = log  # type: ignore[attr-defined]
    f.close()
    return p


def start_server(tmp: Path, session: str, listen: str, *extra: str, scene: str = "extruder-surrogate",
                 name: str = "server") -> subprocess.Popen:
    argv = [sys.executable, "-m", "sim_server.command", "--scene", scene, "--session", session,
            "--listen", listen, *extra]
    return _spawn(argv, tmp / f"{name}.log")


def start_tiny(tmp: Path, session: str, connect: str, *extra: str, name: str = "tiny") -> subprocess.Popen:
    argv = [sys.executable, TINY, "--session", session, "--connect", connect, "--id", name, *extra]
    return _spawn(argv, tmp / f"{name}.log")


def start_controller(tmp: Path, session: str, connect: str, plugin: str = "pid", name: str = "ctl") -> subprocess.Popen:
    """The real controller host with ``plugin`` and its defaults, as `shearloop run` starts it."""
    argv = [sys.executable, "-m", "controller.command", "controller", "--plugin", plugin, "--session", session,
            "--connect", connect, "--id", name]
    return _spawn(argv, tmp / f"{name}.log")


def stop(*procs: subprocess.Popen | None, timeout: float = 10.0) -> None:
    """Terminate (SIGTERM, then SIGKILL after ``timeout``) each process that still runs."""
    for p in procs:
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        if p is None:
            continue
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def log_of(p: subprocess.Popen) -> str:
    try:
        return Path(p._log).read_text(errors="replace")[-4000:]  # type: ignore[attr-defined]
    except OSError:
        return ""


class Listener:
    """An in-test Zenoh peer that records a session's samples and events."""

    def __init__(self, session: str, connect: str):
        self.sid = session
        self.z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(connect=[connect])))
        self.samples: list[wire.StressSample] = []
        self.raw_samples: list[bytes] = []
        self.events: list[wire.Event] = []
        self.snapshots: list[wire.StateSnapshot] = []
        self._cond = threading.Condition()
        self._subs = [
            self.z.declare_subscriber(wire.stress_key(session), self._on_sample),
            self.z.declare_subscriber(wire.events_key(session), self._on_event),
            self.z.declare_subscriber(wire.snapshot_key(session), self._on_snapshot),
        ]

    def _on_sample(self, s) -> None:
        b = s.payload.to_bytes()
        msg = wire.decode(b, wire.StressSample)
        with self._cond:
            self.raw_samples.append(b)
            self.samples.append(msg)
            self._cond.notify_all()

    def _on_event(self, s) -> None:
        msg = wire.decode(s.payload.to_bytes(), wire.Event)
        with self._cond:
            self.events.append(msg)
            self._cond.notify_all()

    def _on_snapshot(self, s) -> None:
        msg = wire.decode(s.payload.to_bytes(), wire.StateSnapshot)
        with self._cond:
            self.snapshots.append(msg)
            self._cond.notify_all()

    def wait_for(self, pred: Callable[["Listener"], bool], timeout: float, what: str = "") -> None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not pred(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out after {timeout} s waiting for {what or pred}")
                self._cond.wait(min(left, 0.2))

    def kinds(self) -> list[str]:
        with self._cond:
            return [e.kind for e in self.events]

    def status(self, timeout: float = 5.0) -> wire.Status | None:
        for reply in self.z.get(wire.status_key(self.sid), timeout=timeout):
            if reply.ok is not None:
                return wire.decode(reply.ok.payload.to_bytes(), wire.Status)
        return None

    def wait_alive(self, timeout: float = 20.0) -> None:
        """Wait until the sim server's liveliness token is visible."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            replies = list(self.z.liveliness().get(wire.sim_alive_key(self.sid), timeout=1.0))
            if any(r.ok is not None for r in replies):
                return
            time.sleep(0.1)
        raise AssertionError("sim server liveliness token never appeared")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.z.close()
