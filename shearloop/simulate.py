"""``shearloop scenes`` (list the built-in scenes) and ``shearloop simulate`` (run a scene offline).

::

    shearloop scenes
    shearloop simulate SCENE [--set KEY=VALUE ...] [--strain S] [--out FILE.csv|FILE.parquet]
                             [--summary-json FILE] [--init FILE] [--quiet]

``simulate`` packs the scene (or reads ``--init``), shears it by ``run.preshear``, then runs its
protocol through :func:`sim_server.simulation.simulate` and writes one row per sample. Ctrl-C
keeps what was computed: the rows so far and their summary (exit status 130).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, TextIO

from .args import positive_float
from .configs import add_init_option
from .progress import advance, strain_bar

__all__ = ["register", "cmd_scenes", "cmd_simulate", "RunState", "run_scene", "summarize_interrupted",
           "print_summary"]


def register(subparsers) -> None:
    """Add ``scenes`` and ``simulate`` to the command line's subparsers."""
    p = subparsers.add_parser("scenes", help="list the built-in scenes", description="List the built-in scenes.")
    p.set_defaults(func=cmd_scenes)

    s = subparsers.add_parser("simulate", help="run a scene offline and write its samples",
                       description="Run a scene (preshear, then its protocol) and write one row per sample.")
    s.add_argument("scene", metavar="SCENE", help="built-in scene name (see 'shearloop scenes') or a .toml file")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set physics.contacts.mu=0.5 (repeatable)")
    s.add_argument("--strain", type=positive_float, metavar="S",
                   help="protocol strain to run (overrides run.strain; preshear comes on top)")
    s.add_argument("--out", metavar="FILE", help="samples as FILE.csv (flushed row by row) or FILE.parquet "
                   "(needs pyarrow)")
    s.add_argument("--summary-json", metavar="FILE", help="write the run summary as JSON (NaN -> null)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    add_init_option(s)
    s.set_defaults(func=cmd_simulate)


def cmd_scenes(args: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    from sim_server.scene import list_scenes

    items = list_scenes()
    width = max((len(n) for n, _ in items), default=5)
    print(f"{'scene'.ljust(width)}  description", file=out)
    print(f"{'-' * width}  {'-' * 11}", file=out)
    for name, desc in items:
        print(f"{name.ljust(width)}  {desc}", file=out)
    return 0


@dataclass
class RunState:
    """What a run has computed so far (kept up to date, so an interruption can report it)."""

    engine: Any = None
    rows: list = field(default_factory=list)
    wall0: float = math.nan
    step0: int = 0


def run_scene(scene, strain: float | None = None, on_row: Callable[[dict], None] | None = None,
              progress: Callable[[float], None] | None = None, state: RunState | None = None,
              init: str | None = None) -> dict:
    """Run ``scene`` through :func:`sim_server.simulation.simulate`, keeping ``state`` up to date so
    that an interruption can still report what was computed. Returns the summary dict."""
    from sim_server.simulation import simulate

    from .configs import engine_for

    st = state if state is not None else RunState()
    st.engine = engine_for(scene, init)
    st.wall0 = time.perf_counter()
    st.step0 = st.engine.steps
    result = simulate(scene, strain, progress=progress, engine=st.engine, on_sample=on_row, rows=st.rows)
    return result.summary


def summarize_interrupted(scene, st: RunState, strain: float | None = None) -> dict:
    """Summary of an interrupted run: the rows in ``st``, with the keys of ``simulate()``'s summary."""
    from sim_server.simulation import summarize as summarize_run

    rc = scene.run
    engine = st.engine
    wall = time.perf_counter() - st.wall0 if math.isfinite(st.wall0) else 0.0
    rate = float(scene.protocol.params["rate"])
    if engine is None:
        return {"scene": scene.name, "n": scene.system.n, "phi": scene.system.phi, "strain": 0.0,
                "preshear": 0.0, "eta_r_mean": math.nan, "eta_r_sem": math.nan, "steps": 0, "wall_s": wall,
                "wall_s_per_strain": math.nan, "steps_per_strain": math.nan, "max_overlap": math.nan,
                "solver_fallbacks": 0, "effects": scene.effects(), "integrator": rc.integrator,
                "springs": rc.springs, "solver": rc.solver, "samples": 0, "interrupted": True,
                "strain_requested": rc.strain if strain is None else float(strain)}
    # during preshear the protocol clock has not started; after it, engine.time counts the protocol
    done = engine.time * rate if st.rows else 0.0
    pre = rc.preshear if st.rows else engine.strain_xy
    summary = summarize_run(scene, engine, st.rows, done, pre, wall, engine.steps - st.step0)
    if not st.rows:
        summary["max_overlap"] = math.nan
    summary["interrupted"] = True
    summary["strain_requested"] = rc.strain if strain is None else float(strain)
    return summary


def _fmt(x: Any, spec: str) -> str:
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return "n/a"
    return format(xf, spec) if math.isfinite(xf) else "n/a"


def print_summary(summary: dict, out: TextIO, target: str | None = None) -> None:
    s = summary
    head = "interrupted run" if s.get("interrupted") else "run"
    phi = f"{s['phi']:.6g}" + (f" (from {s['phi_source']})" if s.get("phi_source") else "")
    explicit = " with explicit springs" if s.get("springs") == "explicit" else ""
    print(f"{head}: scene {s['scene']}, N = {s['n']}, phi = {phi}, "
          f"effects: {', '.join(s['effects']) or 'none'}; integrator {s['integrator']}{explicit}, solver {s['solver']}",
          file=out)
    strain_txt = f"{_fmt(s['strain'], '.4g')}"
    if s.get("interrupted"):
        strain_txt += f" of {_fmt(s['strain_requested'], '.4g')} requested"
    print(f"  strain            {strain_txt} after preshear {_fmt(s['preshear'], '.4g')} "
          f"({s['samples']} samples)", file=out)
    n_half = s["samples"] - s["samples"] // 2
    sem = s["eta_r_sem"]
    sem_txt = (f"+/- {_fmt(sem, '.3g')} (block SEM, 5 blocks)" if sem is not None and math.isfinite(sem)
               else "+/- n/a (block SEM needs >= 10 samples in the second half)")
    print(f"  eta_r             {_fmt(s['eta_r_mean'], '.5g')} {sem_txt}, mean over the last {n_half} samples",
          file=out)
    print(f"  steps             {s['steps']} ({_fmt(s['steps_per_strain'], '.0f')} per unit strain, "
          f"preshear included)", file=out)
    print(f"  wall time         {_fmt(s['wall_s'], '.2f')} s ({_fmt(s['wall_s_per_strain'], '.3g')} s per unit "
          f"strain, preshear included, packing excluded)", file=out)
    print(f"  max overlap       {_fmt(s['max_overlap'], '.3g')} a (sampled windows)", file=out)
    if s.get("kn") is not None:
        how = "chosen in the preshear (kn = auto)" if s.get("kn_auto") else "fixed"
        print(f"  contacts          kn = {_fmt(s['kn'], '.3g')} ({how}); {_fmt(s.get('solver_passes_per_step'), '.2f')} "
              f"solves per step (stick/slip active set), {s.get('rejected_steps', 0)} steps redone shorter", file=out)
    e = s.get("energy")
    if e and e["power"] > 0:
        p = e["power"]
        print(f"  energy ledger     P = {_fmt(p, '.4g')} (power into the particles, per volume): lubrication "
              f"{e['diss_lub'] / p:.1%}, drag {e['diss_drag'] / p:.1%}, sliding {e['diss_sliding'] / p:.1%}, "
              f"implicit-spring damping {e['diss_numerical'] / p:.1%}, "
              + (f"contact dashpot {e['diss_dashpot'] / p:.1%}, " if e.get("diss_dashpot") else "")
              + f"spring energy {e['elastic_rate'] / p:+.1%}, "
              f"remainder {e['remainder'] / p:+.2%}", file=out)
    for key in ("stiffness_warning", "energy_warning"):
        if s.get(key):
            print(f"  WARNING           {s[key]}", file=out)
    if s.get("solver_fallbacks"):
        print(f"  solver fallbacks  {s['solver_fallbacks']} (CG did not converge; direct solve used)", file=out)
    if target:
        print(f"  samples written   {target}", file=out)


def cmd_simulate(args: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    from sim_server.scene import load_scene
    from sim_server.simulation import COLUMNS

    from .output import check_writable, open_row_writer, write_summary_json

    overrides = list(args.overrides)
    if args.strain is not None:
        overrides.append(f"run.strain={args.strain!r}")
    scene = load_scene(args.scene, overrides)
    if args.summary_json:
        check_writable(args.summary_json, "--summary-json")
    writer = open_row_writer(args.out, COLUMNS) if args.out else None

    bar = None
    if not args.quiet:
        bar = strain_bar(scene.run.preshear + scene.run.strain, f"{scene.name} N={scene.system.n}", rate=False)
    state = RunState()

    def progress(d: float) -> None:
        if bar is None:
            return
        advance(bar, d)
        elapsed = time.perf_counter() - state.wall0  # since the packing was built
        if bar.n > 0 and elapsed > 0:
            rate = bar.n / elapsed  # strain per second
            bar.set_postfix_str(f"{rate:.3g} strain/s = {1 / rate:.3g} s/strain", refresh=False)

    interrupted = False
    try:
        summary = run_scene(scene, on_row=writer.write if writer else None, progress=progress, state=state,
                            init=args.init)
    except KeyboardInterrupt:
        interrupted = True
        summary = summarize_interrupted(scene, state)
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    if args.init and state.engine is not None:  # the file's N and phi, not the scene's
        import numpy as np

        eng = state.engine
        summary["n"] = int(eng.n)
        summary["phi"] = float(4.0 / 3.0 * math.pi * np.sum(np.asarray(eng.radii) ** 3) / np.prod(eng.box))
        summary["phi_source"] = f"--init {args.init}"
    if interrupted:
        print(f"shearloop: interrupted; keeping the {len(state.rows)} samples computed so far", file=sys.stderr)
    print_summary(summary, out, target=f"{args.out} ({writer.rows_written} rows)" if writer else None)
    if args.summary_json:
        write_summary_json(args.summary_json, summary)
        print(f"  summary written   {args.summary_json}", file=out)
    return 130 if interrupted else 0
