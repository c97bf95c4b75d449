"""``shearloop bench step-error``: the time-step error of eta_r, measured where it can be seen.

::

    shearloop bench step-error [--scene lfdem-reference] [--init FILE] [--strain 1] [--block 0.1]
                               [--case euler:2e-3 ...] [--reference midpoint:2.5e-4] [--plot FILE.png]

Every case (``integrator:disp_max``, or ``integrator:disp_max:tol`` with the velocity solver's
tolerance ``run.tol`` of that case alone) and the reference start from the same state (``--init`` or
the scene's seeded packing; no preshear) and shear for ``--strain``. Over the first strain units
the trajectories are still correlated (the dynamics are deterministic and the cases differ only
by their step), so the difference of eta_r over each ``--block`` of strain against the
reference's is the step's own error, free of the run-to-run scatter that hides it in long runs
(``bench accuracy``, ``bench lfdem``: 3 % block errors over 6 strain units). Later the chaotic
dynamics amplify any difference and the blocks part for every setting alike; keep ``--strain``
short enough that the finest cases still agree.

Printed per case: steps and process CPU seconds per unit strain (the whole run: engine, sampling,
measurements), the relative error of each block against the reference, and its largest and rms
value; with friction also the largest difference of the block's mean sliding fraction (the
window-end values) from the reference's. ``--plot``: largest relative error against CPU seconds
per strain, one line per integrator.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..progress import advance, strain_bar

__all__ = ["Case", "CaseRun", "parse_case", "run_case", "relative_errors", "sliding_errors", "table", "register"]

PROG = "shearloop"
DEFAULT_CASES = ("euler:2e-3", "euler:1e-3", "euler:5e-4", "midpoint:2e-3", "midpoint:1e-3", "midpoint:5e-4")
DEFAULT_REFERENCE = "midpoint:2.5e-4"


@dataclass(frozen=True)
class Case:
    integrator: str
    disp_max: float
    tol: float | None = None  # run.tol of this case (None: the scene's)

    @property
    def setting(self) -> str:
        """The step and, when the case sets one, the tolerance: ``"0.001 tol 0.0001"``."""
        return f"{self.disp_max:g}" + ("" if self.tol is None else f" tol {self.tol:g}")

    @property
    def label(self) -> str:
        return f"{self.integrator} {self.setting}"

    @property
    def overrides(self) -> list[str]:
        """The scene overrides that make a run this case."""
        return [f"run.integrator={self.integrator}", f"run.disp_max={self.disp_max!r}",
                *([] if self.tol is None else [f"run.tol={self.tol!r}"])]


@dataclass
class CaseRun:
    case: Case
    blocks: list[float]  # eta_r per block of strain
    steps_per_strain: float
    cpu_per_strain: float
    sliding: list[float] = field(default_factory=list)  # mean sliding fraction per block (window ends)


def parse_case(text: str) -> Case:
    """``"midpoint:1e-3"`` or ``"midpoint:1e-3:1e-4"`` (with the solver tolerance) -> Case; raises
    ValueError naming the bad part."""
    integ, *numbers = (part.strip() for part in text.split(":"))
    if integ not in ("euler", "midpoint") or len(numbers) not in (1, 2):
        raise ValueError(f"case {text!r}: expected INTEGRATOR:DISP_MAX[:TOL] with INTEGRATOR euler or midpoint")
    values = []
    for name, value in zip(("disp_max", "tol"), numbers):
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"case {text!r}: {value!r} is not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"case {text!r}: {name} must be positive and finite")
        values.append(v)
    return Case(integ, *values)


def run_case(scene_name: str, init: str | None, case: Case, strain: float, block: float,
             overrides: Sequence[str] = (), progress: Callable[[float], None] | None = None) -> CaseRun:
    """Shear the start state for ``strain`` with this case's integrator and step; eta_r per block."""
    from sim_server.scene import load_scene
    from sim_server.simulation import simulate

    from ..configs import engine_for
    from .lfdem import blocks, split_blocks

    scene = load_scene(scene_name, [*overrides, "run.preshear=0", f"run.strain={strain!r}",
                                    f"run.sample_every={block / 10!r}", *case.overrides, "run.stress_split=false"])
    engine = engine_for(scene, init)
    c0 = time.process_time()
    res = simulate(scene, engine=engine, progress=progress)
    cpu = time.process_time() - c0
    done = res.rows[-1]["strain_xy"] if res.rows else 0.0
    return CaseRun(case=case, blocks=blocks(res.rows, 0.0, block), steps_per_strain=res.summary["steps"] / max(done, 1e-300),
                   cpu_per_strain=cpu / max(done, 1e-300),
                   sliding=split_blocks(res.rows, "sliding_fraction", 0.0, block, per_rate=False))


def relative_errors(run: CaseRun, reference: CaseRun) -> np.ndarray:
    """(eta_r - eta_r of the reference) / eta_r of the reference, block by block."""
    m = min(len(run.blocks), len(reference.blocks))
    ref = np.asarray(reference.blocks[:m])
    return (np.asarray(run.blocks[:m]) - ref) / ref


def sliding_errors(run: CaseRun, reference: CaseRun) -> np.ndarray:
    """Sliding fraction less the reference's, block by block (absolute; empty without friction)."""
    m = min(len(run.sliding), len(reference.sliding))
    return np.asarray(run.sliding[:m]) - np.asarray(reference.sliding[:m])


def table(runs: Sequence[CaseRun], reference: CaseRun) -> str:
    """The printed table: cost and error per case, the reference last."""
    head = (f"{'case':<26} {'steps/strain':>12} {'CPU s/strain':>12} {'max |err|':>10} {'rms err':>9} "
            f"{'max |d slide|':>13}  relative error per block")
    lines = [head, "-" * len(head)]
    for r in sorted(runs, key=lambda r: (r.case.integrator, -r.case.disp_max, -(r.case.tol or 0.0))):
        e = relative_errors(r, reference)
        ds = sliding_errors(r, reference)
        lines.append(f"{r.case.label:<26} {r.steps_per_strain:>12.0f} {r.cpu_per_strain:>12.1f} "
                     f"{np.abs(e).max():>10.2e} {math.sqrt(float(np.mean(e**2))):>9.2e} "
                     f"{(f'{np.abs(ds).max():.2e}' if ds.size else '-'):>13}  "
                     + " ".join(f"{x:+.1e}" for x in e))
    lines.append(f"{reference.case.label + ' (ref)':<26} {reference.steps_per_strain:>12.0f} "
                 f"{reference.cpu_per_strain:>12.1f} {'-':>10} {'-':>9} {'-':>13}  eta_r per block: "
                 + " ".join(f"{x:.3f}" for x in reference.blocks))
    if reference.sliding:
        lines.append(f"{'':<26} {'':>12} {'':>12} {'':>10} {'':>9} {'':>13}  sliding fraction per block: "
                     + " ".join(f"{x:.4f}" for x in reference.sliding))
    return "\n".join(lines)


def plot(runs: Sequence[CaseRun], reference: CaseRun, path: str, title: str) -> None:
    """PNG: largest relative block error against CPU s per strain (log-log), one line per integrator."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.0), dpi=120)
    for integ, marker in (("euler", "o"), ("midpoint", "s")):
        rs = sorted((r for r in runs if r.case.integrator == integ), key=lambda r: r.cpu_per_strain)
        if not rs:
            continue
        err = [max(float(np.abs(relative_errors(r, reference)).max()), 1e-12) for r in rs]
        ax.loglog([r.cpu_per_strain for r in rs], err, marker + "-", label=integ)
        for r, e in zip(rs, err):
            ax.annotate(r.case.setting, (r.cpu_per_strain, e), textcoords="offset points", xytext=(4, 4),
                        fontsize=7)
    ax.set_xlabel("CPU s per unit strain")
    ax.set_ylabel(f"largest |relative error| of eta_r per block\n(against {reference.case.label})")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(title="integrator\n(labels: disp_max [tol])", fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from sim_server.scene import SceneError, load_scene

    try:
        cases = [parse_case(c) for c in (args.case or DEFAULT_CASES)]
        reference = parse_case(args.reference)
        if not (args.block > 0 and args.strain >= 2 * args.block):
            raise ValueError(f"need --block > 0 and --strain >= 2 blocks (got strain {args.strain}, block {args.block})")
        load_scene(args.scene, args.overrides)  # a bad scene or override fails here, before any run
        if args.init is not None and not os.path.isfile(args.init):
            raise ValueError(f"configuration {args.init!r}: not found")
    except (ValueError, SceneError) as exc:
        print(f"{PROG}: error: bench step-error: {exc}", file=sys.stderr)
        return 2
    start = args.init or "the scene's packing"
    print(f"bench step-error: scene {args.scene} from {start}, {args.strain:g} strain, blocks of {args.block:g}; "
          f"reference {reference.label}")
    all_cases = [reference] + [c for c in cases if c != reference]
    runs: list[CaseRun] = []
    try:
        with strain_bar(args.strain * len(all_cases), "step-error") as bar:
            for c in all_cases:
                bar.set_postfix_str(c.label)
                runs.append(run_case(args.scene, args.init, c, args.strain, args.block, args.overrides,
                                     lambda d: advance(bar, d)))
    except KeyboardInterrupt:
        print("interrupted: the cases completed so far follow", file=sys.stderr)
    except (OSError, ValueError) as exc:
        print(f"{PROG}: error: bench step-error: {exc}", file=sys.stderr)
        return 2
    if not runs:
        return 1
    ref, others = runs[0], runs[1:]
    print(table(others, ref))
    if args.plot and others:
        plot(others, ref, args.plot, f"{args.scene}: step error of eta_r over {args.strain:g} strain "
                                     f"(blocks of {args.block:g})")
        print(f"plot written: {args.plot}")
    return 0


def register(subparsers) -> None:
    from ..args import positive_float

    p = subparsers.add_parser("step-error", help="time-step error of eta_r on still-correlated trajectories, "
                                                 "per integrator and disp_max, against its cost",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="lfdem-reference", help="scene (default lfdem-reference)")
    p.add_argument("--init", metavar="FILE", help="start configuration (LF_DEM's .dat or shearloop's); "
                                                  "default: the scene's seeded packing")
    p.add_argument("--strain", type=positive_float, default=1.0, help="strain of every run (default 1)")
    p.add_argument("--block", type=positive_float, default=0.1, help="block length in strain (default 0.1)")
    p.add_argument("--case", action="append", metavar="INTEGRATOR:DISP_MAX[:TOL]",
                   help=f"a case (repeatable; default {', '.join(DEFAULT_CASES)})")
    p.add_argument("--reference", default=DEFAULT_REFERENCE, metavar="INTEGRATOR:DISP_MAX[:TOL]",
                   help=f"the reference case (default {DEFAULT_REFERENCE})")
    p.add_argument("--plot", metavar="FILE.png", help="write a PNG of error against cost")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every case (repeatable)")
    p.set_defaults(func=run)
