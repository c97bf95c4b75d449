"""``shearloop bench cost``: CPU seconds per unit strain of several settings, measured in turn.

::

    shearloop bench cost [--scene lfdem-reference] [--init FILE] [--from 1.5] [--to 3] [--slice 0.01]
                         [--case midpoint:1e-3 ...] [--against CPU_S] [--set KEY=VALUE ...] [--plot FILE.png]

The scene's engine (from ``--init`` or its packing, after the scene's preshear) is sheared to
strain ``--from`` once, with the scene's own settings and untimed. Each case
(``integrator:disp_max[:tol]``, as ``bench step-error`` names them) then starts from a copy of that
state, and the copies are stepped **in turn**, ``--slice`` strain each, up to ``--to``: every
case sees the same machine load at nearly the same moment, so their ratios hold even on a busy
machine (a benchmark run after another compares two different moments). The time is the
process's CPU time of the engine's steps (all of its ``run.threads``; one by default), and the
wall time of the same steps beside it.

Printed per case: steps per strain, CPU ms per step, CG iterations per step, CPU and wall seconds
per unit strain and the CPU time's ratio to the first case; with ``--against`` (e.g. LF_DEM's CPU seconds per strain
over the same window of the same configuration, measured beside this run on the other core) also
how many times fewer CPU seconds each case takes. Which cases are equally accurate is measured by
``bench step-error``.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import sys
import time
from dataclasses import dataclass
from typing import Sequence

from ..progress import advance, strain_bar
from .step_error import Case, parse_case

__all__ = ["CaseCost", "shear_to", "measure", "table", "register"]

PROG = "shearloop"
DEFAULT_CASES = ("midpoint:1e-3", "euler:1e-3")


@dataclass
class CaseCost:
    case: Case
    strain: float = 0.0
    cpu_s: float = 0.0
    wall_s: float = 0.0
    steps: int = 0
    iterations: int = 0

    def per_strain(self, value: float) -> float:
        """``value`` per unit strain of this case (nan before it took any: an interrupted first slice)."""
        return value / self.strain if self.strain > 0 else float("nan")

    @property
    def cpu_per_strain(self) -> float:
        return self.per_strain(self.cpu_s)


def _with_case(engine, case: Case):
    """A copy of ``engine`` that steps with ``case``'s integrator, disp_max and tolerance."""
    e = copy.deepcopy(engine)
    changes = {"integrator": case.integrator, "disp_max": case.disp_max}
    if case.tol is not None:
        changes["tol"] = case.tol
    e.settings = dataclasses.replace(e.settings, **changes)
    return e


def shear_to(engine, rate: float, strain: float, progress=None) -> None:
    """Step ``engine`` with its own settings to protocol strain ``strain`` (``rate x time``)."""
    while engine.time * rate < strain * (1 - 1e-14):
        t0 = engine.time
        engine.step(t_limit=strain / rate)
        if progress is not None:
            progress((engine.time - t0) * rate)


def measure(engine, rate: float, cases: Sequence[Case], start: float, stop: float, slice_: float,
            progress=None) -> list[CaseCost]:
    """Copies of ``engine`` (at protocol strain ``start``), one per case, stepped from ``start`` to
    ``stop`` in turn, ``slice_`` strain each; their costs (a KeyboardInterrupt stops it between
    slices, the costs so far kept)."""
    runs = [(_with_case(engine, c), CaseCost(c)) for c in cases]
    edge = start
    try:
        while edge < stop * (1 - 1e-14):
            edge = min(edge + slice_, stop)
            for e, cost in runs:
                s0, c0, w0 = e.time * rate, time.process_time(), time.perf_counter()
                while e.time * rate < edge * (1 - 1e-14):
                    _, ev, _ = e.step(t_limit=edge / rate)
                    cost.steps += 1
                    cost.iterations += ev.iterations
                cost.cpu_s += time.process_time() - c0
                cost.wall_s += time.perf_counter() - w0
                cost.strain += e.time * rate - s0
            if progress is not None:
                progress(len(runs) * slice_)
    except KeyboardInterrupt:
        print("interrupted: the costs so far follow", file=sys.stderr)
    return [cost for _, cost in runs]


def table(costs: Sequence[CaseCost], against: float | None = None) -> str:
    """The printed table, ratios against the first case (and ``against`` CPU s per strain)."""
    head = (f"{'case':<26} {'steps/strain':>12} {'CPU ms/step':>11} {'CG it/step':>10} {'CPU s/strain':>12} "
            f"{'wall s/strain':>13} {'x first':>7}" + (f" {'fewer than ' + format(against, 'g'):>16}" if against else ""))
    lines = [head, "-" * len(head)]
    first = costs[0].cpu_per_strain
    for c in costs:
        per_step = c.cpu_s / max(c.steps, 1)
        lines.append(f"{c.case.label:<26} {c.per_strain(c.steps):>12.0f} {1e3 * per_step:>11.2f} "
                     f"{c.iterations / max(c.steps, 1):>10.1f} {c.cpu_per_strain:>12.1f} "
                     f"{c.per_strain(c.wall_s):>13.1f} {c.cpu_per_strain / first:>7.3f}" + (f" {against / c.cpu_per_strain:>15.1f}x" if against else ""))
    return "\n".join(lines)


def plot(costs: Sequence[CaseCost], path: str, title: str, against: float | None) -> None:
    """PNG: CPU s per unit strain per case (bars), ``against`` as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.6), dpi=120)
    labels = [c.case.label for c in costs]
    ax.barh(labels, [c.cpu_per_strain for c in costs], color="tab:blue")
    if against:
        ax.axvline(against / 10, color="tab:red", ls="--", lw=1, label=f"10x fewer than {against:g}")
        ax.legend(fontsize=8)
    ax.set_xlabel("CPU s per unit strain")
    ax.set_title(title, fontsize=9)
    ax.invert_yaxis()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from sim_server.scene import SceneError, load_scene
    from sim_server.simulation import preshear

    from ..configs import engine_for

    try:
        cases = [parse_case(c) for c in (args.case or DEFAULT_CASES)]
        if not (0 <= args.start < args.stop and 0 < args.slice <= args.stop - args.start):
            raise ValueError(f"need 0 <= --from < --to and 0 < --slice <= --to - --from "
                             f"(got {args.start}, {args.stop}, {args.slice})")
        if args.against is not None and not args.against > 0:
            raise ValueError(f"--against must be positive CPU seconds per strain, got {args.against}")
        scene = load_scene(args.scene, args.overrides)
        if args.init is not None and not os.path.isfile(args.init):
            raise ValueError(f"configuration {args.init!r}: not found")
        engine = engine_for(scene, args.init)
    except (ValueError, SceneError, OSError) as exc:
        print(f"{PROG}: error: bench cost: {exc}", file=sys.stderr)
        return 2
    rate = float(scene.protocol.params["rate"])
    print(f"bench cost: scene {args.scene} from {args.init or 'its packing'}, cases stepped in turn over strain "
          f"{args.start:g}-{args.stop:g} ({args.slice:g} each); the way to {args.start:g} untimed")
    preshear(engine, scene)
    with strain_bar(args.start + len(cases) * (args.stop - args.start), "cost") as bar:
        shear_to(engine, rate, args.start, lambda d: advance(bar, d))
        costs = measure(engine, rate, cases, args.start, args.stop, args.slice, lambda d: advance(bar, d))
    if not any(c.strain > 0 for c in costs):
        return 1
    print(table(costs, args.against))
    if args.plot:
        plot(costs, args.plot, f"{args.scene}: CPU s per strain over {args.start:g}-{args.stop:g}, in turn",
             args.against)
        print(f"plot written: {args.plot}")
    return 0


def register(subparsers) -> None:
    from ..args import nonneg_float, positive_float

    p = subparsers.add_parser("cost", help="CPU s per unit strain of several integrators / steps / tolerances, "
                                           "stepped in turn from one state",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="lfdem-reference", help="scene (default lfdem-reference)")
    p.add_argument("--init", metavar="FILE", help="start configuration (LF_DEM's .dat or shearloop's)")
    p.add_argument("--from", dest="start", type=nonneg_float, default=1.5,
                   help="strain where the timing starts (default 1.5)")
    p.add_argument("--to", dest="stop", type=positive_float, default=3.0, help="strain where it ends (default 3)")
    p.add_argument("--slice", type=positive_float, default=0.01, help="strain each case takes in turn (default 0.01)")
    p.add_argument("--case", action="append", metavar="INTEGRATOR:DISP_MAX[:TOL]",
                   help=f"a case (repeatable; default {', '.join(DEFAULT_CASES)}); the first is the ratios' base")
    p.add_argument("--against", type=float, metavar="CPU_S",
                   help="another code's CPU s per unit strain over the same window (e.g. LF_DEM's), for ratios")
    p.add_argument("--plot", metavar="FILE.png", help="write a PNG of the costs")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override (repeatable)")
    p.set_defaults(func=run)
