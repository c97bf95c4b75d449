"""``shearloop sessions [--dir DIR]``: list the recorded sessions (``*.mcap``, default ``sessions/``).

One line per file: session, duration (wall seconds between the first and last message), simulated
strain, scene (from the ``started`` event), controller (telemetry ``controller`` / command
``source``), messages, size, and ``truncated`` for a file whose recorder did not finish it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from protocols import wire

from .recorder import RecordingError, iter_recording, Recording

__all__ = ["session_info", "register"]


def session_info(path: str | Path) -> dict[str, Any]:
    """Summary of one recording (raises RecordingError for a file that is not a readable MCAP)."""
    p = Path(path)
    st = Recording(p)
    info: dict[str, Any] = {"file": p.name, "session": None, "scene": None, "controller": None, "messages": 0,
                            "duration_s": 0.0, "strain": None, "size": p.stat().st_size}
    first = last = None
    for m in iter_recording(p, st):
        info["messages"] += 1
        first = m.log_time if first is None else first
        last = m.log_time
        if info["session"] is None:
            parts = m.key.split("/")
            info["session"] = parts[1] if len(parts) > 1 else None
        if m.type == "Event" and info["scene"] is None:
            try:
                obj = json.loads(m.payload)
                if obj.get("kind") == "started":
                    info["scene"] = obj.get("detail", {}).get("scene")
            except ValueError:
                pass
        elif m.type == "ControllerTelemetry" and info["controller"] is None:
            try:
                t = wire.decode(m.payload, wire.ControllerTelemetry)
                plugin = t.terms.get("plugin")
                info["controller"] = f"{t.controller} ({plugin})" if isinstance(plugin, str) and plugin != t.controller \
                    else t.controller
            except wire.WireError:
                pass
        elif m.type == "ActuatorCommand" and info.get("_source") is None:
            try:
                info["_source"] = json.loads(m.payload).get("source")
            except ValueError:
                pass
        elif m.type == "StressSample":
            try:
                info["strain"] = json.loads(m.payload).get("strain_xy")
            except ValueError:
                pass
    if info["controller"] is None:
        info["controller"] = info.get("_source")
    info.pop("_source", None)
    if first is not None:
        info["duration_s"] = (last - first) / 1e9
    info["complete"] = st.complete
    if info["session"] is None:
        info["session"] = st.metadata.get("shearloop", {}).get("session")
    return info


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def register(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser("sessions", help="list recorded sessions",
                              description="List the MCAP recordings in a folder with duration, scene, controller, size.")
    p.add_argument("--dir", default="sessions", metavar="DIR", help="folder of recordings (default sessions/)")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.set_defaults(func=_cli)
    return p


def _cli(args: argparse.Namespace) -> int:
    d = Path(args.dir)
    if not d.is_dir():
        print(f"shearloop: error: sessions: folder {str(d)!r} does not exist", file=sys.stderr)
        return 2
    files = sorted(d.glob("*.mcap"))
    if not files:
        print(f"no recordings in {d}/", file=sys.stderr)
        return 0
    rows = []
    for f in files:
        try:
            rows.append(session_info(f))
        except (RecordingError, OSError) as e:
            rows.append({"file": f.name, "error": str(e)})
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    hdr = ("FILE", "SESSION", "DURATION", "STRAIN", "SCENE", "CONTROLLER", "MESSAGES", "SIZE", "")
    table = [hdr]
    for r in rows:
        if "error" in r:
            table.append((r["file"], "-", "-", "-", "-", "-", "-", "-", "unreadable: " + r["error"]))
            continue
        table.append((r["file"], r["session"] or "-", f"{r['duration_s']:.1f} s",
                      "-" if r["strain"] is None else f"{r['strain']:.3g}", r["scene"] or "-",
                      r["controller"] or "-", str(r["messages"]), _size(r["size"]),
                      "" if r["complete"] else "truncated"))
    widths = [max(len(str(row[i])) for row in table) for i in range(len(hdr))]
    for row in table:
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths)).rstrip())
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="shearloop")
    register(ap.add_subparsers())
    a = ap.parse_args(["sessions", *(sys.argv[1:] if argv is None else argv)])
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
