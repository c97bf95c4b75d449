"""``shearloop validate --scale paper``: the paper set on Dask, point by point, resumable.

::

    shearloop validate --scale paper [--results DIR] [--points GROUPS] [--workers K] [--scheduler ADDR]
                       [--n N] [--strain S] [--seeds 1,2] [--finish-by HH:MM] [--probe] [--report-only]

* The points (:mod:`.points`) are queued most valuable first; those with a record in the store
  (:mod:`.store`, default ``docs/reproduction/``) are skipped, so rerunning the same command resumes.
* Each point runs as one Dask task (:func:`.checkpoint.execute_point`) on a ``LocalCluster`` of K
  single-threaded worker processes, or on the workers of ``--scheduler`` (which must see the
  results directory: the checkpoints live there). K points are in flight at a time; when one
  finishes its record is written atomically, its checkpoint removed, the table rewritten and the
  next point launched. ``--finish-by HH:MM`` (UTC): no point is launched after it, and a running
  point stops at its first block end after it, keeping its checkpoint.
* Before anything runs the expected duration is printed: the validate cost model
  (:func:`shearloop.validation.command.estimate_seconds`) times a calibration factor, the median of
  measured / modelled wall time over the records already in the store, or from ``--probe`` (a
  short timed steady-shear run at the point set's N and top phi), else 1 (said so).
* Progress: a tqdm bar in estimated seconds (rate and ETA), one line per finished point.
* Inside a point, the engine (it pickles whole, friction springs included) and the samples are
  checkpointed every 0.5 strain under ``DIR/checkpoints/`` (not committed): a killed or stopped
  point resumes from its last block (points are about 1 h at N = 500 on this machine class).
* At the end (and with ``--report-only``, which runs nothing) ``report.md`` and the figures are
  regenerated from ``DIR/runs.csv`` (:mod:`.paper_report`).
"""
from __future__ import annotations

import datetime as dt
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Sequence, TextIO

from shearloop.runner import RunSpec, execute

from .checkpoint import execute_point, progress_of, progress_path, progress_record

from .command import _fmt_duration, estimate_seconds
from .points import Point, point_cost
from .store import Store, code_commit, machine_text, record_for, write_table

__all__ = ["calibration_from_records", "calibration_from_progress", "cost_calibration", "probe_calibration",
           "run_points", "parse_finish_by"]


def calibration_from_records(records: Sequence[dict]) -> float | None:
    """Median measured / modelled wall time of finished points; None without records."""
    ratios = []
    for r in records:
        spec = RunSpec(scene=r["scene"], params=tuple(r["params"].items()), overrides=tuple(r["set"]),
                       strain=r["strain"], tag=r["tag"])
        est = estimate_seconds(spec, int(r["N"]))
        if est > 0 and math.isfinite(float(r.get("wall_s", math.nan))):
            ratios.append(float(r["wall_s"]) / est)
    return statistics.median(ratios) if ratios else None


def calibration_from_progress(store: Store, points: Sequence[Point]) -> float | None:
    """Measured / modelled wall time of the points in progress (their checkpoints' progress files)."""
    ratios = []
    for p in points:
        d = progress_record(store.checkpoint(p))
        if d is not None and float(d["strain_done"]) > 0 and float(d.get("wall_s", 0)) > 0:
            frac = float(d["strain_done"]) / float(d["strain_total"])
            ratios.append(float(d["wall_s"]) / (point_cost(p) * frac))
    return statistics.median(ratios) if ratios else None


def cost_calibration(store: Store, points: Sequence[Point]) -> tuple[float, str]:
    """The cost model's factor and where it comes from: the finished points, else the points in
    progress, else 1 (uncalibrated)."""
    cal = calibration_from_records(store.records())
    if cal is not None:
        return cal, "calibrated on the finished points"
    cal = calibration_from_progress(store, points)
    if cal is not None:
        return cal, "calibrated on the points in progress"
    return 1.0, "uncalibrated validate cost model"


def probe_calibration(point: Point, strain: float = 0.03, err: TextIO | None = None) -> float:
    """Measured / modelled seconds per strain of steady-shear runs like ``point`` (no preshear), in
    process: the difference of a ``strain`` and a ``2 strain`` run, so that the packing and the
    first call's numba compile (fixed costs the model has no term for) cancel."""
    over = [o for o in point.spec.overrides if not o.startswith("run.preshear=")] + ["run.preshear=0.0"]
    params = tuple((k, v) for k, v in point.spec.params if k in ("system.phi", "physics.contacts.mu"))
    specs = [RunSpec(scene="steady-shear", params=params, overrides=tuple(over), strain=s, tag="SS")
             for s in (strain, strain, 2 * strain)]  # the first one compiles
    walls = []
    for spec in specs:
        res = execute(spec)
        if not res.get("ok"):
            raise ValueError(f"probe failed: {res.get('error')}")
        walls.append(res["wall_s"])
    est = estimate_seconds(specs[2], point.n) - estimate_seconds(specs[1], point.n)
    if err is not None:
        print(f"  probe: SS N = {point.n}, {dict(params)}, {strain:g} more strain in {walls[2] - walls[1]:.1f} s "
              f"(model {est:.1f} s; packing and compile cancel)", file=err)
    return max(walls[2] - walls[1], 1e-9) / est


def parse_finish_by(text: str | None, now: float | None = None) -> float | None:
    """``HH:MM`` (UTC) as a POSIX time: that time today, or tomorrow if today's was more than 12 h
    ago (so a time a little in the past means "stop now"); None for None."""
    if not text:
        return None
    try:
        hh, mm = (int(x) for x in text.split(":"))
        if not (0 <= hh < 24 and 0 <= mm < 60):
            raise ValueError
    except ValueError:
        raise ValueError(f"--finish-by {text!r}: expected HH:MM (UTC)") from None
    now = time.time() if now is None else now
    today = dt.datetime.fromtimestamp(now, dt.timezone.utc)
    t = today.replace(hour=hh, minute=mm, second=0, microsecond=0)
    if t.timestamp() <= now - 12 * 3600:
        t += dt.timedelta(days=1)
    return t.timestamp()


def _handle(p: Point, fut, store: Store, out: dict, costs: dict, commit: str, machine: str, t0: float) -> str:
    """Record a finished task (record first, then drop its checkpoint); returns the log line."""
    try:
        res = fut.result()
    except Exception as exc:  # noqa: BLE001 - a lost worker is reported, the point stays missing
        res = {"ok": False, "error": f"{type(exc).__name__}: {exc}", "wall_s": math.nan}
    if res.get("ok"):
        store.write(record_for(p, res, commit, machine))
        store.checkpoint(p).unlink(missing_ok=True)
        progress_path(store.checkpoint(p)).unlink(missing_ok=True)
        write_table(store.records(), store.root / "runs.csv")
        out["done"] += 1
        m = res["measurements"]
        return (f"  done {p.pid}: eta_r {m.get('eta_r', math.nan):.4g} ± {m.get('eta_r_sem', math.nan):.2g}, "
                f"{res['wall_s']:.0f} s (estimated {costs[p.pid]:.0f} s; elapsed {time.perf_counter() - t0:.0f} s)")
    if res.get("stopped"):
        out["stopped"] += 1
        return (f"  stopped {p.pid} at --finish-by after {res['wall_s']:.0f} s: its checkpoint "
                f"{store.checkpoint(p)} resumes it next time")
    out["failed"] += 1
    return f"  FAILED {p.pid}: {res.get('error')} (it stays missing; rerun to retry)"


def run_points(points: Sequence[Point], results: str | Path, workers: int = 1, scheduler: str | None = None,
               calibration: float | None = None, finish_by: float | None = None, progress: bool = True,
               err: TextIO | None = None, poll_s: float = 15.0, poll_line_s: float = 600.0) -> dict:
    """Run the points without a record in ``results``; returns counts (done, skipped, failed, not_launched)."""
    err = err or sys.stderr
    store = Store(results)
    todo = [p for p in points if not store.done(p)]
    out = {"done": 0, "skipped": len(points) - len(todo), "failed": 0, "stopped": 0, "not_launched": 0, "wall_s": 0.0}
    cal, cal_note = cost_calibration(store, points) if calibration is None else (calibration, "calibrated by --probe")
    costs = {p.pid: point_cost(p, cal) for p in todo}
    total = sum(costs.values())
    print(f"shearloop validate: paper scale, {len(points)} points selected, {out['skipped']} already in "
          f"{store.dir}, {len(todo)} to run; expected about {_fmt_duration(total / max(workers, 1))} with "
          f"{workers} worker{'s' if workers > 1 else ''} ({cal_note}, factor {cal:.2f} on the validate cost model; "
          f"largest point {_fmt_duration(max(costs.values(), default=0.0))})", file=err, flush=True)
    if not todo:
        return out
    from dask.distributed import wait

    from shearloop.sweep import _open_client

    commit, machine = code_commit(), machine_text()
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(total), desc="paper points", unit="est-s", file=err, dynamic_ncols=True,
                   disable=None)
    client, cluster = _open_client(workers, scheduler)
    queue = list(todo)
    flying: dict = {}
    finished_cost = [0.0]
    last_line = [time.perf_counter()]

    def launch() -> None:
        while queue and len(flying) < max(workers, 1):
            if finish_by is not None and time.time() >= finish_by:
                out["not_launched"] += len(queue)
                queue.clear()
                break
            p = queue.pop(0)
            fut = client.submit(execute_point, p.spec, str(store.checkpoint(p).resolve()), stop_at=finish_by, pure=False,
                                key=f"shearloop-point-{p.pid}-{time.time_ns()}")
            flying[fut] = p

    def show_progress() -> None:
        """Bar (or, without a terminal, a line every 10 minutes) from the points' progress files."""
        parts = [(p, progress_of(store.checkpoint(p))) for p in flying.values()]
        done_est = finished_cost[0] + sum(costs[p.pid] * f for p, f in parts)
        if bar is not None:
            bar.n = round(done_est)
            bar.refresh()
        if (bar is None or bar.disable) and time.perf_counter() - last_line[0] > poll_line_s:
            last_line[0] = time.perf_counter()
            el = time.perf_counter() - t0
            now = ", ".join(f"{p.pid} {100 * f:.0f} %" for p, f in parts)
            rate = done_est / el if el > 0 else 0.0
            eta = (total - done_est) / rate if rate > 0 else math.inf
            print(f"  progress: {now}; {done_est:.0f} of {total:.0f} estimated s in {el:.0f} s, ETA "
                  f"{_fmt_duration(eta) if math.isfinite(eta) else '?'}", file=err, flush=True)

    try:
        launch()
        while flying:
            try:
                ready, _ = wait(list(flying), timeout=poll_s, return_when="FIRST_COMPLETED")
            except TimeoutError:  # dask's wait raises instead of returning an empty set
                ready = set()
            if not ready:
                show_progress()
                continue
            for fut in ready:
                p = flying.pop(fut)
                line = _handle(p, fut, store, out, costs, commit, machine, t0)
                (bar.write(line, file=err) if bar is not None else print(line, file=err, flush=True))
                finished_cost[0] += costs[p.pid]
            if bar is not None:
                bar.set_postfix_str(f"{out['done']}/{len(todo)} points", refresh=False)
            show_progress()
            launch()
    except KeyboardInterrupt:
        out["interrupted"] = True
    finally:
        if bar is not None:
            bar.close()
        for closer in (client, cluster):
            if closer is not None:
                try:
                    closer.close(timeout=10)
                except Exception:  # noqa: BLE001 - closing is best effort
                    pass
        out["wall_s"] = time.perf_counter() - t0
    if out["not_launched"]:
        print(f"shearloop validate: {out['not_launched']} points not launched (--finish-by passed); rerun to "
              "continue", file=err)
    return out

