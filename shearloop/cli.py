"""``shearloop`` command line: list scenes, run a scene offline, benchmark the engine.

::

    shearloop scenes
    shearloop simulate SCENE [--set KEY=VALUE ...] [--strain S] [--out FILE.csv|FILE.parquet]
                             [--summary-json FILE] [--quiet]
    shearloop bench step [--n 250,500,1000,2000] [--phi 0.55] [--steps K] [--lfdem] [--plot FILE]
    shearloop bench effects [--n 500] [--phi 0.55] [--steps K]

Exit codes: 0 success, 2 a usage or input problem (bad scene, override, argument or output path;
one line ``shearloop: error: ...`` on stderr), 1 an unexpected internal error (set
``SHEARLOOP_TRACEBACK=1`` to see the traceback), 130 interrupted (Ctrl-C; what was computed so far
is written first).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence, TextIO

PROG = "shearloop"

__all__ = ["main", "build_parser", "run_scene"]


class UsageError(Exception):
    """A problem with the command line or its inputs: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _say_error(message: str, stream: TextIO | None = None) -> None:
    # multi-line messages (a scene with several problems) become one line: "...: 2 problems: a; b"
    parts = [part.strip() for part in str(message).splitlines() if part.strip()]
    text = (parts[0] + " " + "; ".join(parts[1:])) if len(parts) > 1 else (parts[0] if parts else "")
    print(f"{PROG}: error: {text}", file=stream or sys.stderr)


# ---------------------------------------------------------------------------------------------
# argument types
# ---------------------------------------------------------------------------------------------

def _int_list(text: str) -> list[int]:
    try:
        values = [int(p) for p in text.replace(" ", "").split(",") if p]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers such as 250,500, got {text!r}")
    if not values:
        raise argparse.ArgumentTypeError("expected at least one particle number")
    bad = [v for v in values if v < 2]
    if bad:
        raise argparse.ArgumentTypeError(f"particle numbers must be >= 2, got {bad[0]}")
    return values


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}")
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _nonneg_float(text: str) -> float:
    v = _float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def _positive_float(text: str) -> float:
    v = _float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


# ---------------------------------------------------------------------------------------------
# parser
# ---------------------------------------------------------------------------------------------

#: modules that add top-level commands / ``bench`` subcommands through ``register(subparsers)``;
#: each sets ``func(args) -> int`` as the command's handler
COMMAND_MODULES: list[str] = ["sim_server.service", "shearloop.run", "shearloop.controllers_cmd",
                              "shearloop.tune", "shearloop.fit_surrogate", "shearloop.sweep",
                              "shearloop.validation.command", "shearloop.configs", "shearloop.recording.recorder",
                              "shearloop.recording.replay", "shearloop.viewer.live", "shearloop.recording.sessions", "shearloop.viewer.screenshot"]
BENCH_MODULES: list[str] = ["shearloop.bench.solver", "shearloop.bench.viscosity", "shearloop.bench.latency",
                            "shearloop.bench.accuracy", "shearloop.bench.fuzz", "shearloop.bench.ledger",
                            "shearloop.bench.viewer", "shearloop.bench.lfdem"]


def _register(modules: list[str], subparsers) -> None:
    import importlib

    for name in modules:
        importlib.import_module(name).register(subparsers)


def build_parser() -> argparse.ArgumentParser:
    from .configs import add_init_option

    p = _Parser(prog=PROG, description="Particle simulation of dense frictional suspensions.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    sub.add_parser("scenes", help="list the built-in scenes", description="List the built-in scenes.")

    s = sub.add_parser("simulate", help="run a scene offline and write its samples",
                       description="Run a scene (preshear, then its protocol) and write one row per sample.")
    s.add_argument("scene", metavar="SCENE", help="built-in scene name (see 'shearloop scenes') or a .toml file")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set physics.contacts.mu=0.5 (repeatable)")
    s.add_argument("--strain", type=_positive_float, metavar="S",
                   help="protocol strain to run (overrides run.strain; preshear comes on top)")
    s.add_argument("--out", metavar="FILE", help="samples as FILE.csv (flushed row by row) or FILE.parquet "
                   "(needs pyarrow)")
    s.add_argument("--summary-json", metavar="FILE", help="write the run summary as JSON (NaN -> null)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    add_init_option(s)

    b = sub.add_parser("bench", help="benchmark the engine", description="Benchmark the engine.")
    bsub = b.add_subparsers(dest="bench", metavar="BENCH", parser_class=_Parser)

    bs = bsub.add_parser("step", help="cost per step against N (scene steady-shear)",
                         description="Time individual engine steps of scene steady-shear at several N.")
    bs.add_argument("--n", type=_int_list, default=[250, 500, 1000, 2000], metavar="N1,N2,...",
                    help="particle numbers (default 250,500,1000,2000)")
    bs.add_argument("--phi", type=_float, default=0.55, help="volume fraction (default 0.55)")
    bs.add_argument("--steps", type=_positive_int, default=30, metavar="K",
                    help="timed steps per configuration (default 30)")
    bs.add_argument("--warmup", type=_nonneg_int, default=3, metavar="W",
                    help="untimed warm-up steps per configuration (default 3)")
    bs.add_argument("--preshear", type=_nonneg_float, default=0.0, metavar="S",
                    help="untimed shear strain before timing (default 0: time the freshly packed state)")
    bs.add_argument("--rounds", type=_positive_int, default=None, metavar="R",
                    help="split the timed steps into R round-robin blocks over all N "
                         "(default: K, i.e. one step at a time)")
    bs.add_argument("--lfdem", action="store_true",
                    help="also run the LF_DEM comparison case (scene lfdem-reference), euler and midpoint")
    bs.add_argument("--lfdem-preshear", type=_nonneg_float, default=0.5, metavar="S",
                    help="untimed strain before the LF_DEM timing window (default 0.5)")
    bs.add_argument("--lfdem-strain", type=_positive_float, default=0.2, metavar="S",
                    help="strain of the timed LF_DEM window (default 0.2)")
    bs.add_argument("--plot", metavar="FILE.png", help="write a PNG of ms/step against N with the fitted exponent")

    be = bsub.add_parser("effects", help="cost of each physical effect (scene steady-shear)",
                         description="Time full physics, then each effect removed in turn.")
    be.add_argument("--n", type=_positive_int, default=500, help="particle number (default 500)")
    be.add_argument("--phi", type=_float, default=0.55, help="volume fraction (default 0.55)")
    be.add_argument("--steps", type=_positive_int, default=30, metavar="K",
                    help="timed steps per configuration (default 30)")
    be.add_argument("--warmup", type=_nonneg_int, default=3, metavar="W",
                    help="untimed warm-up steps per configuration (default 3)")
    be.add_argument("--preshear", type=_nonneg_float, default=0.0, metavar="S",
                    help="untimed shear strain before timing (default 0)")
    be.add_argument("--rounds", type=_positive_int, default=None, metavar="R",
                    help="split the timed steps into R round-robin blocks over all configurations "
                         "(default: K, i.e. one step at a time)")
    _register(BENCH_MODULES, bsub)
    _register(COMMAND_MODULES, sub)
    return p


# ---------------------------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------------------------

def cmd_scenes(args: argparse.Namespace, out: TextIO) -> int:
    from sim_server.scene import list_scenes

    items = list_scenes()
    width = max((len(n) for n, _ in items), default=5)
    print(f"{'scene'.ljust(width)}  description", file=out)
    print(f"{'-' * width}  {'-' * 11}", file=out)
    for name, desc in items:
        print(f"{name.ljust(width)}  {desc}", file=out)
    return 0


# ---------------------------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------------------------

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
                "solver": rc.solver, "samples": 0, "interrupted": True,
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
    phi = f"{s['phi']:.6g} (from {s['phi_source']})" if s.get("phi_source") else s["phi"]
    print(f"{head}: scene {s['scene']}, N = {s['n']}, phi = {phi}, "
          f"effects: {', '.join(s['effects']) or 'none'}; integrator {s['integrator']}, solver {s['solver']}",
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


def cmd_simulate(args: argparse.Namespace, out: TextIO) -> int:
    from sim_server.scene import load_scene
    from sim_server.simulation import COLUMNS

    from .output import check_writable, open_row_writer, write_summary_json

    overrides = list(args.overrides)
    if args.strain is not None:
        overrides.append(f"run.strain={args.strain!r}")
    scene = load_scene(args.scene, overrides)
    src = os.fspath(getattr(scene, "source", "") or "")
    if scene.stokes_drag is None and os.path.isfile(src) and not open(src, "rb").read(4096).strip():
        raise UsageError(f"scene file '{src}' is empty: the engine needs at least a [physics.stokes_drag] table")
    if scene.stokes_drag is None:
        raise UsageError(f"scene '{scene.name}': physics.stokes_drag: the engine requires Stokes drag "
                         "(the only resistance of an isolated particle); it cannot be switched off")
    if args.summary_json:
        check_writable(args.summary_json, "--summary-json")
    writer = open_row_writer(args.out, COLUMNS) if args.out else None

    bar = None
    if not args.quiet:
        from tqdm import tqdm

        total = scene.run.preshear + scene.run.strain
        bar = tqdm(total=total, unit="strain", desc=f"{scene.name} N={scene.system.n}", file=sys.stderr,
                   disable=None, dynamic_ncols=True,
                   bar_format="{l_bar}{bar}| {n:.3f}/{total:.3f} strain [{elapsed}<{remaining}{postfix}]")
    state = RunState()

    def progress(d: float) -> None:
        if bar is None:
            return
        bar.update(min(d, max(bar.total - bar.n, 0.0)))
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
        print(f"{PROG}: interrupted; keeping the {len(state.rows)} samples computed so far", file=sys.stderr)
    print_summary(summary, out, target=f"{args.out} ({writer.rows_written} rows)" if writer else None)
    if args.summary_json:
        write_summary_json(args.summary_json, summary)
        print(f"  summary written   {args.summary_json}", file=out)
    return 130 if interrupted else 0


# ---------------------------------------------------------------------------------------------
# bench
# ---------------------------------------------------------------------------------------------

def _bar(total: float, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="config", file=sys.stderr, disable=None, dynamic_ncols=True,
                bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} configs [{elapsed}<{remaining}{postfix}]")


def _timing_note(args: argparse.Namespace, what: str) -> str:
    pre = (f" and an untimed preshear of {args.preshear}" if args.preshear else " (freshly packed state)")
    rounds = args.steps if args.rounds is None else max(1, min(args.rounds, args.steps))
    order = (f"timed round-robin over all {what}s, one step at a time" if rounds == args.steps
             else f"timed round-robin over all {what}s in {rounds} rounds")
    return (f"{args.steps} timed steps per {what} after {args.warmup} warm-up steps{pre}; {order}; "
            "numba compilation excluded")


def _block_progress(bar):
    import numpy as np

    def on_block(timer, fraction: float) -> None:
        bar.set_postfix_str(f"{timer.label}: {1e3 * float(np.median(timer.times)):.2f} ms/step", refresh=False)
        bar.update(max(0.0, min(fraction, bar.total - bar.n)))  # float sums may overshoot

    return on_block


def cmd_bench_step(args: argparse.Namespace, out: TextIO) -> int:
    from .bench import step as bench

    if args.plot:
        from .output import check_writable

        check_writable(args.plot, "--plot")
    ns = sorted(set(args.n))
    for line in bench.machine_lines():
        print(line, file=out)
    print(f"\nbench step: scene steady-shear (full physics) at phi = {args.phi}; "
          + _timing_note(args, "N"), file=out)
    bar = _bar(len(ns) + (2 if args.lfdem else 0), "bench step")
    res = bench.bench_step(ns, phi=args.phi, steps=args.steps, warmup=args.warmup, preshear=args.preshear,
                           rounds=args.rounds or args.steps, on_block=_block_progress(bar))
    if res.interrupted or not args.lfdem:
        bar.close()
    if res.stats:
        print(bench.step_table(res.stats), file=out)
        print(bench.load_note(res.stats), file=out)
    if res.interrupted:
        print(f"{PROG}: interrupted; the table holds the steps timed so far", file=sys.stderr)
        return 130
    exp = res.exponent
    exp_cpu = bench.fit_exponent([s.n for s in res.stats], [s.median_cpu_ms for s in res.stats])
    print(f"fitted scaling of median cost per step: ~ N^{exp:.2f} from wall time, ~ N^{exp_cpu:.2f} from CPU "
          f"time (log-log least squares over N = {', '.join(str(s.n) for s in res.stats)})"
          if math.isfinite(exp) else "fitted scaling exponent: n/a (needs at least two N)", file=out)
    print("steps/strain = 1/(rate * median dt) and est. wall s/strain = median step time * steps/strain, "
          "from the timed state; contacts build up under shear and the adaptive dt shrinks, so the "
          "sheared steady state likely needs more steps per strain than these (use --preshear, or see the "
          "LF_DEM section for a measured strain window).", file=out)
    if res.memory is not None:
        for line in res.memory.lines():
            print(line, file=out)
    if args.plot:
        bench.plot_scaling(res.stats, exp, args.plot,
                           title=f"steady-shear, phi = {args.phi}: cost per step ~ N^{exp:.2f}")
        print(f"plot written: {args.plot}", file=out)
    if args.lfdem:
        try:
            return _lfdem_section(args, out, bar)
        finally:
            bar.close()
    return 0


def _lfdem_section(args: argparse.Namespace, out: TextIO, bar) -> int:
    from .bench import step as bench

    print("\nLF_DEM comparison: scene lfdem-reference (N = 500, phi = 0.50, kn = 1e4, kt = 5e3, mu = 1, "
          "lubrication delta = 1e-3, cutoff 0.5, disp_max = 1e-3), from a fresh packing: "
          f"{args.warmup} warm-up steps and an untimed preshear of {args.lfdem_preshear}, then the wall "
          f"time of a strain window of {args.lfdem_strain} (engine steps only, no sampling or output)",
          file=out)

    def progress(what: str, s: float) -> None:
        bar.set_postfix_str(f"lfdem {what}: strain {s:.3f}")

    res = bench.lfdem_compare(preshear=args.lfdem_preshear, strain=args.lfdem_strain, warmup=args.warmup,
                              on_progress=progress, on_config=lambda run: bar.update(1))
    if res.runs:
        print(bench.lfdem_table(res.runs), file=out)
    if res.interrupted:
        print(f"{PROG}: interrupted during the LF_DEM comparison", file=sys.stderr)
        return 130
    lo, hi = bench.LFDEM_REFERENCE_RANGE
    mlo, mhi = bench.LFDEM_REFERENCE_MS_PER_STEP
    slo, shi = bench.LFDEM_REFERENCE_STEPS_PER_STRAIN
    print(f"LF_DEM reference (C++, one core of this machine class; /work/shared/MACHINE-NOTES.md): about "
          f"{lo:.0f}-{hi:.0f} s per unit strain (~{bench.LFDEM_REFERENCE_S_PER_STRAIN:.0f} used for the ratio), "
          f"{mlo:.0f}-{mhi:.0f} ms per step, {slo:.0f}-{shi:.0f} steps per unit strain in steady state. "
          "ratio ours/LF_DEM = our wall s/strain / LF_DEM's; CPU ratio uses our process CPU time instead "
          "(the fairer figure when other processes share the machine).", file=out)
    for r in res.runs:
        share = r.cpu_s / r.wall_s if r.wall_s > 0 else math.nan
        busy = " (machine busy: wall time inflated)" if share < 0.9 else ""
        print(f"  {r.integrator}: CPU share {share:.0%}{busy}, {r.median_ms:.2f} ms/step (LF_DEM {mlo:.0f}-{mhi:.0f}), "
              f"{r.steps_per_strain:.0f} steps/strain (LF_DEM {slo:.0f}-{shi:.0f}), "
              f"max overlap in window {r.max_overlap:.3g} a, mean CG it/step {r.mean_cg:.1f}", file=out)
    print(f"note: the timed window ends at strain {args.lfdem_preshear + args.lfdem_strain:g}; the steady state "
          "(strain of order 1 and more) has more contacts and may need smaller steps, so wall s/strain there "
          "can be higher.", file=out)
    return 0


def cmd_bench_effects(args: argparse.Namespace, out: TextIO) -> int:
    from .bench import step as bench

    for line in bench.machine_lines():
        print(line, file=out)
    print(f"\nbench effects: scene steady-shear at N = {args.n}, phi = {args.phi}, one shared packing; "
          + _timing_note(args, "configuration"), file=out)
    bar = _bar(len(bench.EFFECT_CONFIGS), "bench effects")
    res = bench.bench_effects(n=args.n, phi=args.phi, steps=args.steps, warmup=args.warmup,
                              preshear=args.preshear, rounds=args.rounds or args.steps,
                              on_block=_block_progress(bar))
    bar.close()
    if res.stats:
        print(bench.effects_table(res.stats), file=out)
        print(bench.load_note(res.stats), file=out)
    if res.interrupted:
        print(f"{PROG}: interrupted; the table holds the steps timed so far", file=sys.stderr)
        return 130
    print("ratio to full = median ms/step of the configuration / median ms/step of full physics, both "
          "measured in this run; steps/strain and est. wall s/strain as in 'bench step' (from the timed "
          "state, likely underestimates for the sheared steady state).", file=out)
    print("stokes drag cannot be removed: the engine requires it (it is the only resistance of an isolated "
          "particle), so it is present in every configuration.", file=out)
    return 0


# ---------------------------------------------------------------------------------------------
# entry point
# ---------------------------------------------------------------------------------------------

def main(argv: Sequence[str] | None = None) -> int:
    out = sys.stdout
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(list(argv) if argv is not None else None)
        except SystemExit as exc:  # --help, --version
            return int(exc.code or 0) if not isinstance(exc.code, str) else 2
        if args.command is None:
            parser.print_help(sys.stderr)
            return 2
        if getattr(args, "func", None) is not None:
            return int(args.func(args) or 0)
        if args.command == "scenes":
            return cmd_scenes(args, out)
        if args.command == "simulate":
            return cmd_simulate(args, out)
        if args.command == "bench":
            if args.bench == "step":
                return cmd_bench_step(args, out)
            if args.bench == "effects":
                return cmd_bench_effects(args, out)
            raise UsageError("bench needs a benchmark, e.g. 'step' or 'effects' (see 'shearloop bench --help')")
        raise UsageError(f"unknown command {args.command!r}")  # pragma: no cover - argparse rejects it
    except UsageError as exc:
        _say_error(str(exc))
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # output piped into e.g. `head`: stop quietly
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except (ValueError, OSError, RuntimeError) as exc:
        # SceneError and OutputError are ValueErrors with user-facing messages; OSError covers
        # unreadable/unwritable files; RuntimeError: e.g. a packing that cannot reach phi.
        if os.environ.get("SHEARLOOP_TRACEBACK"):
            raise
        msg = str(exc) or type(exc).__name__
        if isinstance(exc, OSError) and exc.filename:
            msg = f"{exc.filename}: {exc.strerror or exc}"
        _say_error(msg)
        return 2
    except Exception as exc:  # noqa: BLE001 - last resort: one line, no traceback
        if os.environ.get("SHEARLOOP_TRACEBACK"):
            raise
        _say_error(f"internal error: {type(exc).__name__}: {exc} (set SHEARLOOP_TRACEBACK=1 for details)")
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
