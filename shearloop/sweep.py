"""``shearloop sweep``: a parameter grid run in parallel on Dask distributed, into one tidy CSV.

::

    shearloop sweep SCENE --over KEY=V1,V2,... [--over KEY2=...] [--jobs J] [--scheduler ADDRESS]
                          [--out TABLE.csv] [--strain S] [--set KEY=VALUE ...] [--init FILE]

* The grid is the Cartesian product of the ``--over`` lists (dotted scene keys, values as in
  ``--set``). Every point is validated before anything runs (a bad key or value: exit 2).
* Runs go to Dask: by default a ``LocalCluster`` of J single-threaded worker *processes* (the engine
  is serial numba code holding the GIL, so threads would not help); ``--scheduler`` sends them to an
  existing scheduler instead (its workers need this package installed).
* One table row per finished run: the swept parameters (as given), ``scene``, ``set`` (the fixed
  overrides, ``;``-separated), ``strain``, ``tag``, ``init``, the measurements of
  :mod:`shearloop.runner` and ``wall_s`` (seconds in the worker for that run). Rows are appended and
  flushed as runs finish, so an interrupted sweep keeps everything finished.
* Restart: with an existing ``--out`` table the runs already in it (same scene, fixed overrides,
  strain, init and parameter *values*) are skipped; the header must match.
* Failures (an exception in the run, or a worker that died) are printed on stderr and written, with
  the traceback, to ``TABLE.failures.jsonl`` (rewritten by each sweep); they never enter the table,
  so a restart retries them. Exit status 1 when any run failed, 0 otherwise, 130 on Ctrl-C.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence, TextIO

from .args import positive_float, positive_int
from .runner import MEASUREMENT_COLUMNS, RunSpec, format_value

__all__ = ["parse_over", "build_grid", "table_columns", "SweepResult", "run_sweep", "register", "cmd_sweep",
           "failures_path_for", "read_table"]

PROG = "shearloop sweep"
FIXED_COLUMNS = ["scene", "set", "strain", "tag", "init"]
TAIL_COLUMNS = ["wall_s"]


class SweepError(ValueError):
    """A problem with the sweep's inputs (reported in one line, exit status 2)."""


# ---------------------------------------------------------------------------------------------
# grid
# ---------------------------------------------------------------------------------------------

def parse_over(text: str) -> tuple[str, list[str]]:
    """``"protocol.omega=0,1,10"`` -> ``("protocol.omega", ["0", "1", "10"])``."""
    if "=" not in text:
        raise SweepError(f"--over {text!r}: expected KEY=V1,V2,... e.g. protocol.omega=0,1,10")
    key, raw = text.split("=", 1)
    key = key.strip()
    values = [v.strip() for v in raw.split(",") if v.strip()]
    if not key or not values:
        raise SweepError(f"--over {text!r}: needs a key and at least one value")
    if len(set(values)) != len(values):
        raise SweepError(f"--over {text!r}: a value is listed twice")
    return key, values


def build_grid(scene: str, overs: Sequence[str], sets: Sequence[str] = (), strain: float | None = None,
               init: str | None = None, tag: str = "") -> list[RunSpec]:
    """Cartesian product of the ``--over`` lists as :class:`RunSpec` objects (first key slowest)."""
    axes = [parse_over(o) for o in overs]
    keys = [k for k, _ in axes]
    if len(set(keys)) != len(keys):
        raise SweepError(f"--over: key {next(k for k in keys if keys.count(k) > 1)!r} given twice")
    specs = []
    for combo in itertools.product(*[vals for _, vals in axes]):
        specs.append(RunSpec(scene=scene, params=tuple(zip(keys, combo)), overrides=tuple(sets),
                             strain=strain, tag=tag, init=init))
    return specs


def validate_specs(specs: Sequence[RunSpec]) -> None:
    """Load every point's scene (fast); the first bad point raises SweepError naming it."""
    from sim_server.scene import SceneError, load_scene

    for spec in specs:
        try:
            scene = load_scene(spec.scene, spec.all_overrides())
        except SceneError as exc:
            point = ", ".join(f"{k}={v}" for k, v in spec.params) or "(no swept parameter)"
            raise SweepError(f"grid point {point}: {exc}") from None
        if scene.protocol.name == "controlled":
            raise SweepError("protocol 'controlled' needs a controller at run time; it cannot be swept offline")


def table_columns(specs: Sequence[RunSpec]) -> list[str]:
    """Parameter columns (in order of first appearance), fixed columns, measurements, wall time."""
    params: list[str] = []
    for s in specs:
        for k, _ in s.params:
            if k not in params:
                params.append(k)
    return params + FIXED_COLUMNS + MEASUREMENT_COLUMNS + TAIL_COLUMNS


def _spec_row(spec: RunSpec) -> dict[str, str]:
    row = {k: v for k, v in spec.params}
    row.update({"scene": spec.scene, "set": ";".join(spec.overrides),
                "strain": "" if spec.strain is None else format_value(float(spec.strain)),
                "tag": spec.tag, "init": spec.init or ""})
    return row


def _spec_from_row(row: dict[str, str], param_cols: Sequence[str]) -> RunSpec:
    params = tuple((k, row[k]) for k in param_cols if row.get(k, "") != "")
    sets = tuple(s for s in row.get("set", "").split(";") if s)
    strain = float(row["strain"]) if row.get("strain", "") else None
    return RunSpec(scene=row["scene"], params=params, overrides=sets, strain=strain,
                   tag=row.get("tag", ""), init=row.get("init") or None)


def read_table(path: str | os.PathLike[str]) -> tuple[list[str], list[dict[str, str]]]:
    """Header and rows (as text) of a sweep table."""
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        rows = [r for r in reader if r]
        return list(reader.fieldnames or []), rows


def failures_path_for(out: str | os.PathLike[str] | None) -> Path:
    if out is None:
        return Path("sweep.failures.jsonl")
    p = Path(out)
    return p.with_name(p.stem + ".failures.jsonl")


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------

@dataclass
class SweepResult:
    columns: list[str]
    rows: list[dict] = field(default_factory=list)  # rows written by this sweep
    skipped: int = 0  # already in the table
    failures: list[dict] = field(default_factory=list)
    interrupted: bool = False
    wall_s: float = 0.0


class _Table:
    """The CSV, opened for appending (header written when new); every row is flushed."""

    def __init__(self, path: Path | None, columns: list[str]):
        self.path = path
        self.columns = columns
        self._fh = None
        self._w = None
        if path is None:
            return
        new = not path.exists() or path.stat().st_size == 0
        self._fh = open(path, "a", newline="", encoding="utf-8")
        self._w = csv.DictWriter(self._fh, fieldnames=columns, extrasaction="ignore")
        if new:
            self._w.writeheader()
            self._fh.flush()

    def write(self, row: dict) -> None:
        if self._w is not None:
            self._w.writerow({c: _cell(row.get(c, "")) for c in self.columns})
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None and not self._fh.closed:
            self._fh.close()


def _cell(v) -> str:
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    return format_value(v) if not isinstance(v, str) else v


def _open_client(jobs: int, scheduler: str | None):
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR, memory_limit=0,
                           env={"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
                                "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"})
    return Client(cluster), cluster


def run_sweep(specs: Sequence[RunSpec], out: str | os.PathLike[str] | None = None, jobs: int = 2,
              scheduler: str | None = None, progress: bool = True, err: TextIO | None = None,
              desc: str = "sweep", priorities: Sequence[float] | None = None,
              on_result: Callable[[RunSpec, dict], None] | None = None) -> SweepResult:
    """Run ``specs`` on Dask, appending one row per finished run to ``out`` (skipping finished runs).

    ``priorities`` (higher first, e.g. an estimated cost so the longest runs start first) orders
    the queue. Returns a :class:`SweepResult`; failures are reported on ``err`` and in the failures
    file next to ``out``. KeyboardInterrupt is caught: the result says ``interrupted``.
    """
    from .runner import execute

    err = err or sys.stderr
    wall0 = time.perf_counter()
    columns = table_columns(specs)
    path = Path(out) if out is not None else None
    done_keys: set[str] = set()
    if path is not None and path.exists() and path.stat().st_size > 0:
        header, old_rows = read_table(path)
        if header != columns:
            missing = [c for c in columns if c not in header]
            extra = [c for c in header if c not in columns]
            raise SweepError(f"--out '{path}': existing table has other columns (missing {missing or '-'}, "
                             f"extra {extra or '-'}); use another --out or the same --over keys")
        param_cols = columns[: columns.index("scene")]
        done_keys = {_spec_from_row(r, param_cols).key() for r in old_rows}
    todo = [(i, s) for i, s in enumerate(specs) if s.key() not in done_keys]
    result = SweepResult(columns=columns, skipped=len(specs) - len(todo))
    fpath = failures_path_for(out)
    table = _Table(path, columns)
    ffh = None
    bar = None
    client = cluster = None
    try:
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(specs), initial=result.skipped, desc=desc, unit="run", file=err,
                       dynamic_ncols=True, disable=None)
        if not todo:
            return result
        client, cluster = _open_client(jobs, scheduler)
        from dask.distributed import as_completed

        futures = {}
        if priorities is not None:
            # submit in priority order too: the scheduler hands the first submissions to idle workers
            # before later (higher-priority) ones arrive
            todo = sorted(todo, key=lambda item: -float(priorities[item[0]]))
        for i, spec in todo:
            prio = float(priorities[i]) if priorities is not None else 0.0
            fut = client.submit(execute, spec, pure=False, priority=prio, key=f"shearloop-run-{i}-{time.time_ns()}")
            futures[fut] = spec
        for fut in as_completed(futures):
            spec = futures[fut]
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker died (KilledWorker) or the task was lost
                res = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "traceback": "", "wall_s": math.nan}
            if res.get("ok"):
                row = {**_spec_row(spec), **res["measurements"], "wall_s": res["wall_s"]}
                table.write(row)
                result.rows.append(row)
            else:
                point = ", ".join(f"{k}={v}" for k, v in spec.params) or spec.scene
                msg = f"{PROG}: run failed ({point}): {res['error']}"
                (bar.write(msg, file=err) if bar is not None else print(msg, file=err))
                rec = {**_spec_row(spec), "error": res["error"], "traceback": res.get("traceback", ""),
                       "wall_s": res.get("wall_s")}
                result.failures.append(rec)
                if ffh is None:
                    ffh = open(fpath, "w", encoding="utf-8")
                ffh.write(json.dumps(rec, default=str) + "\n")
                ffh.flush()
            if on_result is not None:
                on_result(spec, res)
            if bar is not None:
                bar.update(1)
                if result.failures:
                    bar.set_postfix_str(f"{len(result.failures)} failed", refresh=False)
    except KeyboardInterrupt:
        result.interrupted = True
    finally:
        if bar is not None:
            bar.close()
        table.close()
        if ffh is not None:
            ffh.close()
        elif fpath.exists() and not result.interrupted and todo:
            fpath.unlink()  # an earlier sweep's failures, all retried now without failure
        if client is not None:
            try:
                client.close(timeout=10)
            except Exception:  # noqa: BLE001 - closing is best effort
                pass
        if cluster is not None:
            try:
                cluster.close(timeout=10)
            except Exception:  # noqa: BLE001
                pass
        result.wall_s = time.perf_counter() - wall0
    return result


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

def register(subparsers) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "sweep", help="run a parameter grid in parallel (Dask) into one CSV table",
        description="Run SCENE over the Cartesian product of the --over lists on Dask distributed and "
                    "write one row per run (parameters, measurements, wall time). Runs already in --out "
                    "are skipped; failed runs are reported on stderr and in TABLE.failures.jsonl.")
    p.add_argument("scene", metavar="SCENE", help="built-in scene name or .toml file")
    p.add_argument("--over", action="append", default=[], metavar="KEY=V1,V2,...", required=True,
                   help="swept scene key and its values, e.g. --over protocol.omega=0,1,10 (repeatable: grid)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="fixed scene override for every run (repeatable)")
    p.add_argument("--strain", type=positive_float, metavar="S", help="protocol strain of every run (run.strain)")
    p.add_argument("--jobs", "-j", type=positive_int, default=max(1, min(2, os.cpu_count() or 1)), metavar="J",
                   help="worker processes of the local Dask cluster (default: 2, or 1 on one core)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of an existing Dask scheduler (e.g. tcp://host:8786) instead of a local cluster")
    p.add_argument("--out", metavar="TABLE.csv", help="the table (appended; finished runs are skipped on restart); "
                   "default: print the table to stdout at the end")
    p.add_argument("--init", metavar="FILE", help="start every run from this configuration file (see export-config)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    try:
        if args.out:
            from .output import check_writable

            check_writable(args.out, "--out")
        if args.init and not Path(args.init).is_file():
            raise SweepError(f"--init '{args.init}': not found")
        specs = build_grid(args.scene, args.over, args.overrides, args.strain, args.init)
        validate_specs(specs)
        print(f"{PROG}: {len(specs)} runs of scene {args.scene} on "
              f"{('scheduler ' + args.scheduler) if args.scheduler else f'a local Dask cluster of {args.jobs} workers'}",
              file=err)
        res = run_sweep(specs, args.out, jobs=args.jobs, scheduler=args.scheduler, progress=not args.quiet, err=err)
    except (SweepError, ValueError) as exc:
        print(f"shearloop: error: {exc}", file=err)
        return 2
    if args.out is None and res.rows:
        w = csv.DictWriter(out, fieldnames=res.columns, extrasaction="ignore")
        w.writeheader()
        for row in res.rows:
            w.writerow({c: _cell(row.get(c, "")) for c in res.columns})
    print(f"{PROG}: {len(res.rows)} runs finished, {res.skipped} already in the table, {len(res.failures)} failed "
          f"in {res.wall_s:.1f} s" + (f"; table {args.out}" if args.out else "")
          + (f"; failures in {failures_path_for(args.out)}" if res.failures else ""), file=err)
    if res.interrupted:
        print(f"{PROG}: interrupted; finished runs are in the table, rerun the same command to continue", file=err)
        return 130
    return 1 if res.failures else 0
