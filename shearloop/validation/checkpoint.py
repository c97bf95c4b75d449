"""One paper-scale point run with a checkpoint after every block, so a killed point resumes.

:func:`execute_point` is :func:`shearloop.runner.execute` for a steady-shear-preshear-then-protocol
run, cut into chunks of ``chunk_strain`` (0.5 strain, the error bars' block): after each chunk the
whole engine (positions, per-pair friction springs, clocks, flow: it pickles, and a restored engine
continues bit for bit, tested) and the protocol's sample rows so far are written atomically to
``ckpt``; a later call with the same ``ckpt`` continues from there. The record's ``wall_s`` is the
sum over the sessions. The checkpoint is deleted when the point finishes (the caller writes the
record first). Pure oscillation and ``kn = "auto"`` runs go through :func:`~shearloop.runner.execute`
unchanged (their drivers keep state outside the engine).

The checkpoint is a pickle: it is only ever read back from this package's own results directory.
"""
from __future__ import annotations

import json
import math
import os
import pickle
import time
import traceback
from pathlib import Path

from shearloop.output import atomic_file
from shearloop.runner import RunSpec, execute, measure_run

__all__ = ["execute_point", "CHUNK_STRAIN", "progress_path", "progress_of", "progress_record"]

CHUNK_STRAIN = 0.5


def progress_path(ckpt: str | os.PathLike[str]) -> Path:
    """The small JSON beside a checkpoint: ``{"strain_done", "strain_total"}`` (read by the progress bar)."""
    ckpt = Path(ckpt)
    return ckpt.with_name(ckpt.stem + ".progress.json")


def progress_record(ckpt: str | os.PathLike[str]) -> dict | None:
    """A point's progress file (``strain_done``, ``strain_total``, ``phase``, ``wall_s``); None when none."""
    try:
        d = json.loads(progress_path(ckpt).read_text(encoding="utf-8"))
        float(d["strain_done"]), float(d["strain_total"])
        return d
    except (OSError, ValueError, KeyError, TypeError):
        return None


def progress_of(ckpt: str | os.PathLike[str]) -> float:
    """Fraction of a point's strain done according to its progress file (0 when none or unreadable)."""
    d = progress_record(ckpt)
    if d is None or float(d["strain_total"]) <= 0:
        return 0.0
    return min(max(float(d["strain_done"]) / float(d["strain_total"]), 0.0), 1.0)


def _save(path: Path, state: dict) -> None:
    with atomic_file(path, "wb") as fh:
        pickle.dump(state, fh, protocol=pickle.HIGHEST_PROTOCOL)


class Stopped(Exception):
    """The point was stopped between chunks (``stop_at`` passed or ``max_chunks`` done); its checkpoint is kept."""


def _advance(engine, duration: float, window: float, rows: list | None, save, chunk: float, budget,
             split: bool = False) -> None:
    """``duration`` time units in windows of ``window``, saving after every ``chunk`` time units;
    ``budget()`` is asked after each save whether to go on (else :class:`Stopped`); ``split``: the
    rows get LF_DEM's stress split, as :func:`~sim_server.simulation.simulate` gives them."""
    from sim_server.simulation import run_windows

    n_win = max(1, int(round(duration / window)))
    per_chunk = max(1, int(round(chunk / window)))
    done = 0
    while done < n_win:
        k = min(per_chunk, n_win - done)
        out = run_windows(engine, k * window, window, split=split)
        if rows is not None:
            rows.extend(out)
        done += k
        save(done * window)
        if done < n_win and not budget():
            raise Stopped


def execute_point(spec: RunSpec, ckpt: str | os.PathLike[str], chunk_strain: float = CHUNK_STRAIN,
                  stop_at: float | None = None, max_chunks: int | None = None) -> dict:
    """Run ``spec`` resumably (module docstring); returns :func:`~shearloop.runner.execute`'s dict.

    ``stop_at`` (POSIX time) or ``max_chunks`` (this call) end the call between two chunks with
    ``{"ok": False, "stopped": True, ...}``; the checkpoint keeps the work for the next call.
    """
    from protocols.flows import SteadyShear
    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine, preshear_window

    wall0 = time.perf_counter()
    ckpt = Path(ckpt)
    chunks = [0]

    def budget() -> bool:
        chunks[0] += 1
        return not ((stop_at is not None and time.time() >= stop_at)
                    or (max_chunks is not None and chunks[0] >= max_chunks))

    try:
        scene = load_scene(spec.scene, spec.all_overrides())
        auto = scene.contacts is not None and scene.contacts.auto
        if scene.protocol.name == "oscillation" or auto or spec.init:
            return execute(spec)
        rc = scene.run
        rate = float(scene.protocol.params["rate"])
        if ckpt.is_file():
            with open(ckpt, "rb") as fh:
                st = pickle.load(fh)
            if st.get("key") != spec.key():
                raise ValueError(f"checkpoint {ckpt} belongs to another run")
            st["sessions"] += 1
        else:
            engine = build_engine(scene)
            st = {"key": spec.key(), "engine": engine, "flow": engine.flow, "phase": "preshear", "done": 0.0,
                  "rows": [], "wall_prev": 0.0, "step0": engine.steps, "sessions": 1}
        engine = st["engine"]

        def save(done: float) -> None:
            st["done"] = done
            _save(ckpt, {**st, "wall_prev": st["wall_prev"] + time.perf_counter() - wall0})
            strain = done * rate + (rc.preshear if st["phase"] == "protocol" else 0.0)
            progress_path(ckpt).write_text(json.dumps({
                "strain_done": strain, "strain_total": rc.preshear + rc.strain, "phase": st["phase"],
                "wall_s": st["wall_prev"] + time.perf_counter() - wall0}), encoding="utf-8")

        chunk = chunk_strain / rate
        if st["phase"] == "preshear":
            if rc.preshear > 0:
                window = preshear_window(scene) / rate  # the windows of simulation.preshear, resumable
                engine.flow = SteadyShear(rate=rate)
                base = st["done"]
                if rc.preshear / rate - base > 1e-12:  # not if killed between the last preshear save and the next
                    _advance(engine, rc.preshear / rate - base, window, None, lambda d: save(base + d), chunk, budget)
                engine.flow = st["flow"]
                engine.time = 0.0
            st["phase"] = "protocol"
            save(0.0)
            if not budget():
                raise Stopped
        base = st["done"]
        if rc.strain / rate - base > 1e-12:
            _advance(engine, rc.strain / rate - base, rc.sample_every / rate, st["rows"], lambda d: save(base + d),
                     chunk, budget, split=rc.stress_split)
        meas = measure_run(spec, scene, engine, st["rows"], rc.strain, engine.steps - st["step0"])
        meas.update({"irreversibility": math.nan, "irreversibility_per_cycle": "",
                     "displacement_median_per_cycle": "", "cycles": 0})
        wall = st["wall_prev"] + time.perf_counter() - wall0
        return {"ok": True, "key": spec.key(), "measurements": meas, "wall_s": wall, "sessions": st["sessions"]}
    except Stopped:
        return {"ok": False, "stopped": True, "key": spec.key(), "error": "stopped between chunks (checkpoint kept)",
                "wall_s": time.perf_counter() - wall0}
    except Exception as exc:  # noqa: BLE001 - reported to the caller, never swallowed
        return {"ok": False, "key": spec.key(), "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "wall_s": time.perf_counter() - wall0}
