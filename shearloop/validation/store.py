"""The results store of ``validate --scale paper``: one small JSON file per finished point.

``DIR/points/<pid>.json`` holds a point's spec, its measurements and its provenance (commit of the
code that ran it, scene and overrides, seed, N, strain, wall seconds, machine, UTC time). A file
is written atomically (temporary file in the same directory, then ``os.replace``), so a killed
run leaves either a whole record or none; a point with a record is never run again. ``DIR/runs.csv``
is the flat table of all records (one row per point; ``sessions``: how many invocations a
checkpointed point took), rewritten from the records after each point and by ``--report-only``;
the report reads that table.
"""
from __future__ import annotations

import csv
import json
import math
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Iterable

from shearloop.output import atomic_file
from shearloop.runner import MEASUREMENT_COLUMNS

from .points import Point

__all__ = ["PROVENANCE_COLUMNS", "Store", "code_commit", "machine_text", "record_for", "write_table", "read_rows"]

#: Columns every table row carries besides the parameters and measurements.
PROVENANCE_COLUMNS = ["pid", "tag", "group", "scene", "set", "seed", "N", "strain", "preshear", "discard", "blocks",
                      "wall_s", "sessions", "commit", "machine", "finished_utc"]
PARAM_COLUMNS = ["system.phi", "physics.contacts.mu", "protocol.omega", "protocol.omega_pri", "protocol.n",
                 "protocol.alpha"]


def code_commit() -> str:
    """``git describe``-like identity of the code: the HEAD commit, ``+dirty`` when engine or package files differ."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--", "sim_server", "protocols",
                                "shearloop/runner.py", "shearloop/validation"], capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+dirty" if dirty else "")


def machine_text() -> str:
    """Host, CPU model and core count (one line)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{platform.node()}; {cpu}; {os.cpu_count()} cores"


def record_for(point: Point, result: dict, commit: str, machine: str) -> dict:
    """The JSON record of a finished point (``result``: :func:`shearloop.runner.execute`'s dict)."""
    s = point.spec
    return {
        "pid": point.pid, "tag": s.tag, "group": point.group, "scene": s.scene, "params": dict(s.params),
        "set": list(s.overrides), "seed": point.seed, "N": point.n, "strain": s.strain,
        "discard": s.discard, "blocks": s.blocks, "wall_s": result["wall_s"], "sessions": result.get("sessions", 1),
        "commit": commit, "machine": machine,
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "measurements": result["measurements"],
    }


class Store:
    """Point records under ``root/points``; ``root/runs.csv`` is their table."""

    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root)
        self.dir = self.root / "points"

    def path(self, point: Point | str) -> Path:
        return self.dir / f"{point if isinstance(point, str) else point.pid}.json"

    def checkpoint(self, point: Point) -> Path:
        """Where a running point keeps its engine state (:mod:`.checkpoint`; never committed)."""
        return self.root / "checkpoints" / f"{point.pid}.pkl"

    def done(self, point: Point) -> bool:
        """A record exists (written whole: see :meth:`write`)."""
        return self.path(point).is_file()

    def write(self, record: dict) -> Path:
        """Write one record atomically; returns its path."""
        dest = self.path(record["pid"])
        with atomic_file(dest, "w", encoding="utf-8") as fh:
            json.dump(record, fh, indent=1, sort_keys=True, default=_json_default)
            fh.write("\n")
        return dest

    def records(self) -> list[dict]:
        """Every record (sorted by pid); unreadable files raise naming the file."""
        out = []
        for p in sorted(self.dir.glob("*.json")) if self.dir.is_dir() else []:
            if p.name.startswith(".tmp-"):  # a write cut short by a kill: not a record
                continue
            try:
                out.append(json.loads(p.read_text(encoding="utf-8")))
            except (OSError, ValueError) as exc:
                raise ValueError(f"results store: {p} is not a readable record ({exc})") from None
        return out


def _json_default(v):
    if hasattr(v, "item"):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _flat(rec: dict) -> dict:
    row = {k: rec.get(k, "") for k in PROVENANCE_COLUMNS if k not in ("set", "preshear")}
    row["set"] = ";".join(rec.get("set", []))
    row.update(rec.get("params", {}))
    meas = rec.get("measurements", {})
    row.update({k: meas.get(k, "") for k in MEASUREMENT_COLUMNS})
    row["preshear"] = meas.get("preshear", "")
    return row


def _text(v) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    return "" if v is None else str(v)


def write_table(records: Iterable[dict], path: str | os.PathLike[str]) -> Path:
    """The flat table of ``records`` (atomically, sorted by group, parameters, N, seed)."""
    path = Path(path)
    cols = PROVENANCE_COLUMNS + PARAM_COLUMNS + MEASUREMENT_COLUMNS
    rows = [_flat(r) for r in records]
    rows.sort(key=lambda r: (str(r.get("tag")), *[_num(r.get(k)) for k in PARAM_COLUMNS], _num(r.get("N")),
                             _num(r.get("seed"))))
    with atomic_file(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({c: _text(r.get(c, "")) for c in cols})
    return path


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.inf


def read_rows(path: str | os.PathLike[str]) -> list[dict]:
    """The rows of a runs table (text cells); missing provenance columns raise naming them."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = [r for r in reader if r]
        header = list(reader.fieldnames or [])
    lacking = [c for c in PROVENANCE_COLUMNS if c not in header]
    if lacking:
        raise ValueError(f"runs table {path}: missing provenance columns {lacking}")
    return rows

