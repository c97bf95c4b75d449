"""One measured run: a scene (plus overrides) in, one flat row of measurements out.

This is the unit of work of ``shearloop sweep``, ``shearloop validate`` and ``shearloop bench
accuracy``. :func:`execute` never raises for a failing simulation: it returns ``{"ok": False,
"error": ..., "traceback": ...}`` so that a worker process reports the failure instead of dying.

Measurement conventions (definitions in :mod:`protocols.measurements`):

* The run is a preshear (steady shear, ``run.preshear`` strain units, not sampled) and then the
  protocol for ``run.strain`` strain units (``rate_ref * t``), sampled in windows of
  ``run.sample_every``.
* Averages use the protocol windows after the first ``discard`` fraction of the protocol time
  (default 0.5: the second half), with block-average error bars (``blocks="auto"`` of
  :func:`protocols.measurements.block_ratio`: the largest SEM over 4 to 10 blocks, which needs at
  least 8 averaged windows).
* ``eta_r`` = integral(sigma_xy dt) / integral(rate_xy dt) over those windows; ``eta_r_hydro`` and
  ``eta_r_contact`` are the lubrication and contact parts (``eta_r = 1 + hydro + contact``, the 1
  being the solvent). ``eta_r_primary*`` are the same over primary-shear steps only (the AO
  definition; equal to ``eta_r`` for SS and SO).
* ``W``, ``W_xy``, ``W_zy``: work per volume and unit primary strain (NaN without primary strain).
* ``contacts_per_particle``, ``sliding_fraction``: means of the window-end values.
* ``eta_r_windows``: the averaged windows' own sigma_xy / rate_xy (JSON list), so that two runs from
  the same start can be compared window by window (paired differences, ``bench accuracy``).
* ``G_0``, ``G_0.01``, ``G_0.1``: G(h) of the final configuration (NaN where the box is too small
  for the minimum image to be exact).
* Pure oscillation (protocol ``oscillation``): the protocol time is rounded to whole cycles; after
  every cycle the fraction of particles whose net displacement exceeds ``threshold * a_i``
  (default 1e-5) is recorded (``irreversibility_per_cycle``, a JSON list);
  ``irreversibility`` is the mean over the last three cycles (or fewer).
"""
from __future__ import annotations

import json
import math
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from protocols import measurements as M

__all__ = ["RunSpec", "MEASUREMENT_COLUMNS", "G_GAPS", "execute", "measure_rows", "measure_run", "format_value"]

#: Gaps at which G(h) of the final configuration is reported.
G_GAPS = (0.0, 0.01, 0.1)

MEASUREMENT_COLUMNS = [
    "eta_r", "eta_r_sem", "eta_r_hydro", "eta_r_hydro_sem", "eta_r_contact", "eta_r_contact_sem",
    "eta_r_primary", "eta_r_primary_sem", "eta_r_primary_hydro", "eta_r_primary_contact",
    "W", "W_sem", "W_xy", "W_xy_sem", "W_zy", "W_zy_sem",
    "pressure", "contacts_per_particle", "sliding_fraction",
    *[f"G_{h:g}" for h in G_GAPS],
    "irreversibility", "irreversibility_per_cycle", "displacement_median_per_cycle", "cycles",
    "max_overlap", "steps", "steps_per_strain", "solver_fallbacks", "n_particles",
    "strain_protocol", "preshear", "windows_averaged", "eta_r_windows",
]


def format_value(v: Any) -> str:
    """A Python value as the text of a scene override (``key=TEXT``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


@dataclass(frozen=True)
class RunSpec:
    """What to run: a scene, fixed overrides, the swept parameters, and the protocol strain.

    ``params`` holds ``(dotted key, value text)`` pairs exactly as given (``--over``); ``overrides``
    the fixed ``key=value`` strings (``--set``); ``strain`` replaces ``run.strain`` when set;
    ``init`` is an optional configuration file to start from; ``tag`` labels the run in tables.
    """

    scene: str
    params: tuple[tuple[str, str], ...] = ()
    overrides: tuple[str, ...] = ()
    strain: float | None = None
    tag: str = ""
    init: str | None = None
    discard: float = 0.5
    threshold: float = M.IRREVERSIBILITY_THRESHOLD
    blocks: int | str = "auto"  # block count of the error bars (measure_rows); "auto": largest SEM over 4-10

    def all_overrides(self) -> list[str]:
        out = list(self.overrides) + [f"{k}={v}" for k, v in self.params]
        if self.strain is not None:
            out.append(f"run.strain={format_value(float(self.strain))}")
        return out

    def key(self) -> str:
        """Canonical identity (the parsed values, not their spelling): used to skip finished runs."""
        from sim_server.scene import parse_override

        def canon(text: str) -> Any:
            v = parse_override(text)[1] if "=" in text else text
            # 1 and 1.0 are the same point (the scene validates the type)
            return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v

        params = sorted((k, canon(f"{k}={v}")) for k, v in self.params)
        sets = sorted((".".join(k), canon(o)) for o in self.overrides for k in [parse_override(o)[0]])
        strain = None if self.strain is None else float(self.strain)
        return json.dumps([self.tag, self.scene, strain, self.init or "", sets, params], sort_keys=True,
                          default=str)


# ---------------------------------------------------------------------------------------------
# measurements from the sample rows of a run
# ---------------------------------------------------------------------------------------------

def _col(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r.get(key, math.nan) for r in rows], dtype=np.float64)


def measure_rows(rows: list[dict], discard: float = 0.5, blocks: int | str = "auto") -> dict[str, float]:
    """Rheology of a run from its protocol windows (see the module docstring)."""
    nan = math.nan
    out: dict[str, float] = {k: nan for k in (
        "eta_r", "eta_r_sem", "eta_r_hydro", "eta_r_hydro_sem", "eta_r_contact", "eta_r_contact_sem",
        "eta_r_primary", "eta_r_primary_sem", "eta_r_primary_hydro", "eta_r_primary_contact",
        "W", "W_sem", "W_xy", "W_xy_sem", "W_zy", "W_zy_sem", "pressure", "contacts_per_particle",
        "sliding_fraction")}
    out["eta_r_windows"] = ""
    if not rows:
        out["windows_averaged"] = 0
        return out
    t_end = _col(rows, "time")
    t0 = t_end[0] - rows[0]["duration"]
    keep = [r for r, te in zip(rows, t_end) if te - t0 > discard * (t_end[-1] - t0) + 1e-12]
    out["windows_averaged"] = len(keep)
    if not keep:
        return out
    dur = _col(keep, "duration")
    rxy = _col(keep, "rate_xy")
    dstrain = rxy * dur
    if np.abs(dstrain).sum() > 0:
        for name, key in (("eta_r", "sigma_xy"), ("eta_r_hydro", "sigma_xy_hydro"),
                          ("eta_r_contact", "sigma_xy_contact")):
            out[name], out[name + "_sem"] = M.block_ratio(_col(keep, key) * dur, dstrain, blocks)
        w = M.dissipation_per_strain(_col(keep, "power_xy"), _col(keep, "power_zy"), dur, dstrain, blocks)
        out.update(w)
    t_pri = _col(keep, "t_primary")
    s_pri = _col(keep, "strain_primary")
    if np.abs(s_pri).sum() > 0:
        ok = t_pri > 0
        num = np.where(ok, _col(keep, "sigma_xy_primary") * t_pri, 0.0)
        out["eta_r_primary"], out["eta_r_primary_sem"] = M.block_ratio(num, s_pri, blocks)
        for name, key in (("eta_r_primary_hydro", "sigma_xy_hydro_primary"),
                          ("eta_r_primary_contact", "sigma_xy_contact_primary")):
            out[name] = M.block_ratio(np.where(ok, _col(keep, key) * t_pri, 0.0), s_pri, blocks)[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        per = np.where(rxy != 0, _col(keep, "sigma_xy") / rxy, np.nan)
    out["eta_r_windows"] = json.dumps([float(f"{v:.6g}") if math.isfinite(v) else None for v in per])
    out["pressure"] = M.block_average(_col(keep, "pressure"), dur, blocks)[0]
    out["contacts_per_particle"] = float(np.mean(_col(keep, "contacts_per_particle")))
    out["sliding_fraction"] = float(np.mean(_col(keep, "sliding_fraction")))
    return out


def _g_of_h(engine) -> dict[str, float]:
    out = {}
    for h in G_GAPS:
        try:
            out[f"G_{h:g}"] = M.neighbour_count(engine.pos, engine.radii, engine.box, engine.shift, h)
        except ValueError:  # box too small for an exact minimum image at this gap
            out[f"G_{h:g}"] = math.nan
    return out


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------

def run_preshear(engine, scene) -> None:
    """The preshear of every run driver (:func:`sim_server.simulation.preshear`)."""
    from sim_server.simulation import preshear

    preshear(engine, scene)


def run_oscillation(engine, scene, threshold: float = M.IRREVERSIBILITY_THRESHOLD,
                    on_cycle: Callable[[int, float], None] | None = None
                    ) -> tuple[list[dict], list[float], list[float]]:
    """Pure oscillation cycle by cycle (after the preshear).

    Returns the sample rows, the irreversible fraction per cycle and the median net displacement
    per cycle (units of a).

    Windows are made to divide the period, so cycle ends are window ends (exact snapshot times).
    The affine displacement removed is the box's own strain change over the cycle (the engine's
    strains are time integrals of the rates, accurate to the step).
    """
    from sim_server.simulation import run_windows

    run_preshear(engine, scene)
    flow = engine.flow
    period = float(flow.period)
    rate = float(scene.protocol.params["rate"])
    if not math.isfinite(period):
        raise ValueError("pure oscillation with gamma0 = 0 or omega = 0 has no cycle")
    cycles = max(1, int(round(scene.run.strain / rate / period)))
    per_cycle = max(1, int(math.ceil(period / (scene.run.sample_every / rate) - 1e-9)))
    rows: list[dict] = []
    fractions: list[float] = []
    medians: list[float] = []
    for c in range(cycles):
        p0 = engine.pos.copy()
        s0 = (engine.strain_xy, engine.strain_zy)
        rows += run_windows(engine, period, period / per_cycle)
        disp = M.cycle_displacements(p0, engine.pos, engine.box, engine.shift,
                                     (engine.strain_xy - s0[0], engine.strain_zy - s0[1]))
        fractions.append(M.irreversible_fraction(disp, engine.radii, threshold))
        medians.append(float(np.median(np.sqrt(np.einsum("ij,ij->i", disp, disp)))))
        if on_cycle is not None:
            on_cycle(c, fractions[-1])
    return rows, fractions, medians


def execute(spec: RunSpec | dict) -> dict:
    """Run one spec and measure it; never raises for a failing run.

    Returns ``{"ok": True, "key": ..., "measurements": {...}, "wall_s": float}`` or
    ``{"ok": False, "key": ..., "error": "Type: message", "traceback": str, "wall_s": float}``.
    ``wall_s`` covers scene loading, packing, preshear, protocol and measurement.
    """
    if isinstance(spec, dict):
        spec = RunSpec(**spec)
    wall0 = time.perf_counter()
    try:
        meas = _execute(spec)
        return {"ok": True, "key": spec.key(), "measurements": meas, "wall_s": time.perf_counter() - wall0}
    except Exception as exc:  # noqa: BLE001 - reported to the sweep, never swallowed
        return {"ok": False, "key": spec.key(), "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "wall_s": time.perf_counter() - wall0}


def _execute(spec: RunSpec) -> dict:
    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine, simulate

    scene = load_scene(spec.scene, spec.all_overrides())
    if spec.init:
        from sim_server.config_io import engine_from_file

        engine = engine_from_file(scene, spec.init)
    else:
        engine = build_engine(scene)
    step0 = engine.steps
    rc = scene.run
    meas: dict[str, Any] = {"irreversibility": math.nan, "irreversibility_per_cycle": "",
                            "displacement_median_per_cycle": "", "cycles": 0}
    if scene.protocol.name == "oscillation":
        rows, fractions, medians = run_oscillation(engine, scene, spec.threshold)
        meas["irreversibility_per_cycle"] = json.dumps([round(f, 6) for f in fractions])
        meas["displacement_median_per_cycle"] = json.dumps([float(f"{m:.4g}") for m in medians])
        meas["irreversibility"] = float(np.mean(fractions[-3:]))
        meas["cycles"] = len(fractions)
        strain_run = engine.time * float(scene.protocol.params["rate"])
    else:
        rows = simulate(scene, engine=engine).rows
        strain_run = rc.strain
    meas.update(measure_run(spec, scene, engine, rows, strain_run, engine.steps - step0))
    return meas


def measure_run(spec: RunSpec, scene, engine, rows: list[dict], strain_run: float, steps: int) -> dict:
    """The measurements of a finished run (sample rows and final engine state; ``steps`` taken in all)."""
    rc = scene.run
    meas = measure_rows(rows, spec.discard, spec.blocks)
    meas.update(_g_of_h(engine))
    total = strain_run + rc.preshear
    meas.update({
        "max_overlap": max((r["max_overlap"] for r in rows), default=math.nan),
        "steps": steps, "steps_per_strain": steps / total if total > 0 else math.nan,
        "solver_fallbacks": engine.solver_failures, "n_particles": engine.n,
        "strain_protocol": strain_run, "preshear": rc.preshear,
    })
    return meas
