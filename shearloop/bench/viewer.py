"""``shearloop bench viewer``: resident memory of the web viewer over a long live session.

::

    shearloop bench viewer [--minutes M] [--scene SCENE] [--rtf R] [--memory-limit 256MiB]
                           [--every S] [--set KEY=VALUE ...]

Starts, on loopback Zenoh, a sim server (``--mode realtime --rtf R``, default scene
``extruder-surrogate`` at rtf 0.5: 100 ticks per second, 5x the compose default's sample rate),
the PID controller host and ``shearloop viewer --serve-web --memory-limit L`` on free ports, and
prints one table row every ``--every`` seconds: elapsed wall time, the viewer's resident memory
(VmRSS of ``/proc/<pid>/status``, MiB), its peak (VmHWM), and the samples published so far. The
last line gives the RSS growth over the second half of the run (MiB per minute): a bounded viewer
levels off near the Rerun server's memory limit plus the process's own ~150 MiB.

Exit status: 0 done, 2 bad input, 1 a child failed.
"""
from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

__all__ = ["register", "cmd_viewer", "rss_mib"]


def rss_mib(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of a process in MiB, from ``/proc/<pid>/status``."""
    vals = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(("VmRSS:", "VmHWM:")):
            k, v = line.split(":", 1)
            vals[k] = float(v.split()[0]) / 1024.0
    return vals.get("VmRSS", math.nan), vals.get("VmHWM", math.nan)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ticks(watch) -> int:
    with watch.cond:
        return len(watch.samples)


def cmd_viewer(args: argparse.Namespace) -> int:
    from protocols.zenoh_config import loopback_endpoint

    from shearloop.run import _Watch, _spawn, _stop
    from shearloop.viewer.live import _memory_limit

    try:
        if not (0 < args.minutes <= 24 * 60 and args.every > 0 and args.rtf > 0):
            raise ValueError("--minutes must be in (0, 1440], --every and --rtf > 0")
        _memory_limit(args.memory_limit)
    except (ValueError, argparse.ArgumentTypeError) as e:
        print(f"shearloop: error: bench viewer: {e}", file=sys.stderr)
        return 2
    session = f"bench-viewer-{uuid.uuid4().hex[:6]}"
    ep = loopback_endpoint()
    logdir = Path(tempfile.mkdtemp(prefix="shearloop-bench-viewer-"))
    py = sys.executable
    server = [py, "-m", "sim_server.command", "--scene", args.scene, "--session", session, "--mode", "realtime",
              "--rtf", str(args.rtf), "--listen", ep, "--duration", "1e9", "--quiet",
              *[a for s in args.overrides for a in ("--set", s)]]
    viewer = [py, "-m", "shearloop.viewer.live", "--session", session, "--connect", ep, "--serve-web",
              "--web-port", str(_free_port()), "--grpc-port", str(_free_port()), "--memory-limit", args.memory_limit,
              "--ready-line"]
    ctl = [py, "-m", "shearloop.cli", "controller", "--plugin", "pid", "--session", session, "--connect", ep, "--quiet"]
    procs: list[subprocess.Popen] = []
    watch = None
    stop = [False]
    old = {s: signal.signal(s, lambda *_: stop.__setitem__(0, True)) for s in (signal.SIGINT, signal.SIGTERM)}
    rows: list[tuple[float, float]] = []
    rc = 0
    try:
        procs.append(_spawn(server, logdir / "sim-server.log"))
        watch = _Watch(session, ep)
        deadline = time.monotonic() + 60
        while not watch.sim_alive():
            if time.monotonic() > deadline or procs[0].poll() is not None:
                raise RuntimeError("the sim server did not come up")
        procs.append(_spawn(viewer, logdir / "viewer.log"))
        while b"viewer ready" not in (logdir / "viewer.log").read_bytes():
            if time.monotonic() > deadline + 30 or procs[1].poll() is not None:
                raise RuntimeError("the viewer did not come up: "
                                   + (logdir / "viewer.log").read_text(errors="replace")[-300:])
            time.sleep(0.1)
        procs.append(_spawn(ctl, logdir / "controller.log"))
        vpid = procs[1].pid
        print(f"bench viewer: scene {args.scene}, realtime rtf {args.rtf:g}, viewer memory limit "
              f"{args.memory_limit}, {args.minutes:g} min (logs in {logdir})", flush=True)
        print(f"{'wall min':>8}  {'RSS MiB':>8}  {'peak MiB':>8}  {'samples':>8}", flush=True)
        t0 = time.monotonic()
        end = t0 + 60.0 * args.minutes
        next_row = t0
        while not stop[0]:
            now = time.monotonic()
            if now >= next_row:
                if any(p.poll() is not None for p in procs):
                    dead = next(p for p in procs if p.poll() is not None)
                    raise RuntimeError(f"a child exited ({dead.returncode}): {' '.join(dead.args[:4])}")
                rss, hwm = rss_mib(vpid)
                rows.append(((now - t0) / 60.0, rss))
                print(f"{(now - t0) / 60:8.2f}  {rss:8.1f}  {hwm:8.1f}  {_ticks(watch):8d}", flush=True)
                next_row += args.every
            if now >= end:
                break
            time.sleep(min(0.5, max(0.0, next_row - now)))
    except RuntimeError as e:
        print(f"shearloop: error: bench viewer: {e}", file=sys.stderr)
        rc = 1
    finally:
        _stop(list(reversed(procs)))
        if watch is not None:
            watch.close()
        for s, h in old.items():
            signal.signal(s, h)
    half = [r for r in rows if r[0] >= rows[-1][0] / 2] if rows else []
    if len(half) >= 2 and half[-1][0] > half[0][0]:
        slope = (half[-1][1] - half[0][1]) / (half[-1][0] - half[0][0])
        print(f"RSS growth over the second half: {slope:+.2f} MiB/min; peak RSS {max(r[1] for r in rows):.1f} MiB")
    return 130 if stop[0] and rc == 0 else rc


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``viewer`` to the subparsers of ``shearloop bench``."""
    p = subparsers.add_parser("viewer", help="web viewer resident memory over a long live session",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0, help="wall minutes to run (default 30)")
    p.add_argument("--scene", default="extruder-surrogate", help="scene (default extruder-surrogate)")
    p.add_argument("--rtf", type=float, default=0.5, help="real-time factor (default 0.5)")
    p.add_argument("--memory-limit", default="256MiB", help="the viewer's --memory-limit (default 256MiB)")
    p.add_argument("--every", type=float, default=60.0, metavar="S", help="seconds between rows (default 60)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="scene override for the server")
    p.set_defaults(func=cmd_viewer)
    return p
