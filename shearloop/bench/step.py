"""``shearloop bench step`` (cost per step against N, optionally against LF_DEM) and ``shearloop bench
effects`` (cost of each physical effect), on scene steady-shear.

::

    shearloop bench step [--n 250,500,1000,2000] [--threads 1,2] [--phi 0.55] [--steps K] [--lfdem] [--plot FILE]
    shearloop bench effects [--n 500] [--phi 0.55] [--steps K]

The timing itself (warm-up, interleaved step timers, the tables' cells) is :mod:`shearloop.bench.timing`.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
import tracemalloc
from dataclasses import dataclass
from typing import Callable, Sequence, TextIO

import numpy as np

from shearloop.args import (finite_float, int_list, nonneg_float, nonneg_int, nonneg_int_list, positive_float,
                            positive_int)

from .timing import (StepStats, StepTimer, cell, fit_exponent, format_table, load_note, machine_lines,
                     plot_scaling, rss_peak_mib, time_interleaved, warm_up)

__all__ = ["EFFECT_CONFIGS", "LFDEM_REFERENCE_S_PER_STRAIN", "bench_step", "bench_effects", "lfdem_compare",
           "step_table", "effects_table", "lfdem_table", "register"]

#: LF_DEM (C++) on one core of this machine class, N = 500, phi = 0.50, mu = 1, kn = 1e4, kt = 5e3
#: (source: /work/shared/MACHINE-NOTES.md): about 300-350 s per unit strain, 60-90 ms per step,
#: 6,000-12,000 adaptive steps per unit strain.
LFDEM_REFERENCE_S_PER_STRAIN = 335.0
LFDEM_REFERENCE_RANGE = (300.0, 350.0)
LFDEM_REFERENCE_MS_PER_STEP = (60.0, 90.0)
LFDEM_REFERENCE_STEPS_PER_STRAIN = (6000.0, 12000.0)

#: (label, overrides) of ``bench effects``: full physics, then one effect removed at a time.
EFFECT_CONFIGS: list[tuple[str, list[str]]] = [
    ("full physics", []),
    ("no lubrication", ["physics.lubrication=false"]),
    ("squeeze-only lubrication", ["physics.lubrication.model=squeeze"]),
    ("frictionless (mu=0)", ["physics.contacts.mu=0"]),
    ("no rotation", ["physics.rotation=false"]),
    ("no contacts", ["physics.contacts=false"]),
]


@dataclass
class MemoryReport:
    n: int
    build_peak_mib: float  # tracemalloc peak while packing + building the engine
    live_after_build_mib: float  # tracemalloc current after the build (engine state + packing)
    step_peak_mib: float  # tracemalloc peak during warm-up steps (includes the live state)
    rss_peak_mib: float  # ru_maxrss of the whole process at the end

    def lines(self) -> list[str]:
        return [
            f"memory, N = {self.n} (largest N):",
            "  tracemalloc (numpy arrays and Python objects only; numba-internal allocations are not seen):",
            f"    peak while packing + building the engine: {self.build_peak_mib:.1f} MiB; "
            f"live after the build: {self.live_after_build_mib:.1f} MiB; "
            f"peak during steps (live state included): {self.step_peak_mib:.1f} MiB",
            f"  resident set size peak (ru_maxrss, whole process over the whole bench, incl. Python, "
            f"numba/LLVM and all earlier runs): {self.rss_peak_mib:.0f} MiB",
        ]


@dataclass
class StepBench:
    stats: list[StepStats]
    exponent: float
    memory: MemoryReport | None
    interrupted: bool = False


def _scene(name: str, overrides: Sequence[str]):
    from sim_server.scene import load_scene

    return load_scene(name, list(overrides))


def _precompile(scene_name: str, overrides: Sequence[str], n: int = 40) -> None:
    """Step a tiny system twice so numba compiles (or loads its cache) outside every measurement."""
    from sim_server.simulation import build_engine

    engine = build_engine(_scene(scene_name, list(overrides) + [f"system.n={n}"]))
    for _ in range(2):
        engine.step()


def _finish(timers: Sequence[StepTimer]) -> list[StepStats]:
    return [t.stats() for t in timers if t.times]


def bench_step(ns: Sequence[int], phi: float = 0.55, steps: int = 30, warmup: int = 3,
               preshear: float = 0.0, rounds: int | None = None,
               on_block: Callable[[StepTimer, float], None] | None = None,
               scene_name: str = "steady-shear", threads: Sequence[int] = (0,),
               overrides: Sequence[str] = ()) -> StepBench:
    """Time ``steps`` steps of ``scene_name`` (with the scene ``overrides``) at each N and each
    ``run.threads`` of ``threads`` (interleaved in ``rounds`` blocks; one packing per N).

    tracemalloc is on while the largest N is packed, built and warmed up (not while timing).
    """
    from sim_server.simulation import build_engine

    base = [f"system.phi={phi!r}", *overrides]
    # validate every configuration before spending time on any
    scenes = [(n, t, _scene(scene_name, base + [f"system.n={n}", f"run.threads={t}"])) for n in ns for t in threads]
    timers: list[StepTimer] = []
    memory = None
    try:
        _precompile(scene_name, base)
        largest = max(ns)
        for n, nt, scene in scenes:
            traced = n == largest and memory is None
            if traced:
                tracemalloc.start()
            engine = build_engine(scene)
            t = StepTimer(engine, f"N={n} T={engine.threads}", phi, base + [f"system.n={n}", f"run.threads={nt}"])
            if traced:
                cur, peak = tracemalloc.get_traced_memory()
                tracemalloc.reset_peak()
            t.warmup_s = warm_up(engine, max(warmup, 2) if traced else warmup, preshear)
            if traced:
                _, step_peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
                memory = MemoryReport(n=n, build_peak_mib=peak / 2**20, live_after_build_mib=cur / 2**20,
                                      step_peak_mib=step_peak / 2**20, rss_peak_mib=math.nan)
            timers.append(t)
    except KeyboardInterrupt:
        if tracemalloc.is_tracing():
            tracemalloc.stop()
        return StepBench(stats=[], exponent=math.nan, memory=None, interrupted=True)
    complete = time_interleaved(timers, steps, rounds, on_block)
    if memory is not None:
        memory.rss_peak_mib = rss_peak_mib()
    results = _finish(timers)
    first = [s for s in results if s.threads == results[0].threads] if results else []
    exponent = fit_exponent([s.n for s in first], [s.median_s for s in first])
    return StepBench(stats=results, exponent=exponent, memory=memory, interrupted=not complete)


# ---------------------------------------------------------------------------------------------
# bench effects
# ---------------------------------------------------------------------------------------------

@dataclass
class EffectsBench:
    stats: list[StepStats]
    interrupted: bool = False


def bench_effects(n: int = 500, phi: float = 0.55, steps: int = 30, warmup: int = 3, preshear: float = 0.0,
                  rounds: int | None = None, on_block: Callable[[StepTimer, float], None] | None = None,
                  configs: Sequence[tuple[str, list[str]]] = EFFECT_CONFIGS,
                  overrides: Sequence[str] = ()) -> EffectsBench:
    """Full physics and each effect removed in turn (with the scene ``overrides``), from one shared
    packing, timed interleaved."""
    from sim_server.packing import random_packing
    from sim_server.simulation import build_engine

    base = [f"system.n={n}", f"system.phi={phi!r}", *overrides]
    scenes = [(label, ovr, _scene("steady-shear", base + ovr)) for label, ovr in configs]
    timers: list[StepTimer] = []
    try:
        sysc = scenes[0][2].system
        pk = random_packing(sysc.n, sysc.phi, sysc.size_ratio, sysc.mixture, sysc.seed)
        for label, ovr, scene in scenes:
            engine = build_engine(scene, pk.positions.copy(), pk.radii.copy(), pk.box.copy())
            t = StepTimer(engine, label, phi, ovr)
            t.warmup_s = warm_up(engine, warmup, preshear)
            timers.append(t)
    except KeyboardInterrupt:
        return EffectsBench(stats=[], interrupted=True)
    complete = time_interleaved(timers, steps, rounds, on_block)
    return EffectsBench(stats=_finish(timers), interrupted=not complete)


# ---------------------------------------------------------------------------------------------
# LF_DEM comparison
# ---------------------------------------------------------------------------------------------

@dataclass
class WindowRun:
    """Real wall time of a strain window after an untimed preshear."""

    integrator: str
    threads: int
    n: int
    preshear: float
    preshear_steps: int
    strain: float  # strain actually covered in the timed window
    steps: int
    wall_s: float
    cpu_s: float  # process CPU time over the window
    step_times: np.ndarray
    mean_cg: float
    max_overlap: float

    @property
    def wall_s_per_strain(self) -> float:
        return self.wall_s / self.strain

    @property
    def steps_per_strain(self) -> float:
        return self.steps / self.strain

    @property
    def cpu_s_per_strain(self) -> float:
        return self.cpu_s / self.strain

    @property
    def median_ms(self) -> float:
        return 1e3 * float(np.median(self.step_times))


@dataclass
class LfdemBench:
    runs: list[WindowRun]
    interrupted: bool = False


def lfdem_compare(integrators: Sequence[str] = ("euler", "midpoint"), preshear: float = 0.5,
                  strain: float = 0.2, warmup: int = 3,
                  on_progress: Callable[[str, float], None] | None = None,
                  on_config: Callable[[WindowRun], None] | None = None,
                  scene_name: str = "lfdem-reference", threads: Sequence[int] = (0,),
                  overrides: Sequence[str] = ()) -> LfdemBench:
    """Scene ``lfdem-reference`` per integrator: warm-up, untimed preshear, then a timed strain window.

    The window's wall time is measured around the whole stepping loop (engine steps only: no
    sampling, no output). Ctrl-C returns the integrators completed so far.
    """
    from sim_server.simulation import build_engine

    scenes = [(integ, _scene(scene_name, [*overrides, f"run.integrator={integ}", f"run.threads={nt}"]))
              for integ in integrators for nt in threads]
    out: list[WindowRun] = []
    clock = time.perf_counter
    try:
        for integ, scene in scenes:
            engine = build_engine(scene)
            for _ in range(warmup):
                engine.step()
            s0 = engine.strain_xy
            pre_steps = 0
            while engine.strain_xy < s0 + preshear:
                engine.step()
                pre_steps += 1
                if on_progress and pre_steps % 200 == 0:
                    on_progress(f"{integ} preshear", engine.strain_xy - s0)
            s1 = engine.strain_xy
            times: list[float] = []
            iters = 0
            overlap = 0.0
            w0, c0 = clock(), time.process_time()
            while engine.strain_xy < s1 + strain:
                a = clock()
                _, ev, _ = engine.step()
                times.append(clock() - a)
                iters += ev.iterations
                overlap = max(overlap, ev.max_overlap)
                if on_progress and len(times) % 200 == 0:
                    on_progress(f"{integ} timed", engine.strain_xy - s1)
            wall, cpu_s = clock() - w0, time.process_time() - c0
            run = WindowRun(integrator=integ, threads=engine.threads, n=engine.n, preshear=s1 - s0, preshear_steps=pre_steps,
                            strain=engine.strain_xy - s1, steps=len(times), wall_s=wall, cpu_s=cpu_s,
                            step_times=np.array(times), mean_cg=iters / max(len(times), 1),
                            max_overlap=overlap)
            out.append(run)
            if on_config:
                on_config(run)
    except KeyboardInterrupt:
        return LfdemBench(runs=out, interrupted=True)
    return LfdemBench(runs=out)


# ---------------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------------

def thread_ratios(stats: Sequence[StepStats]) -> list[str]:
    """Per N with several thread counts: the speed-up of the median step over the fewest threads."""
    lines = []
    for n in sorted({s.n for s in stats}):
        row = sorted((s for s in stats if s.n == n), key=lambda s: s.threads)
        if len(row) < 2:
            continue
        base = row[0]
        parts = [f"{s.threads} threads {base.median_s / s.median_s:.2f}x" for s in row[1:]]
        lines.append(f"N = {n}: median step at {base.threads} thread(s) {base.median_ms:.2f} ms; speed-up "
                     + ", ".join(parts) + " (wall-clock medians of this run)")
    return lines


def step_table(stats: Sequence[StepStats]) -> str:
    headers = ["N", "threads", "pairs listed", "median ms/step", "mean ms/step", "CPU ms/step", "ns/particle-step",
               "median dt", "steps/strain", "est. wall s/strain", "mean CG it"]
    rows = [[str(s.n), str(s.threads), str(s.pairs), cell(s.median_ms, ".2f"), cell(s.mean_ms, ".2f"),
             cell(s.median_cpu_ms, ".2f"),
             cell(s.ns_per_particle_step, ".0f"), cell(s.median_dt, ".3e"), cell(s.steps_per_strain, ".0f"),
             cell(s.wall_s_per_strain, ".1f"), cell(s.mean_cg, ".1f")] for s in stats]
    return format_table(headers, rows, left=0)


def effects_table(stats: Sequence[StepStats]) -> str:
    base = stats[0].median_s if stats else math.nan
    base_cpu = float(np.median(stats[0].cpu)) if stats else math.nan
    headers = ["configuration", "override", "pairs", "median ms/step", "ratio to full", "CPU ms/step",
               "CPU ratio", "median dt", "steps/strain", "est. wall s/strain", "mean CG it"]
    rows = [[s.label, " ".join(s.overrides) or "-", str(s.pairs), cell(s.median_ms, ".2f"),
             cell(s.median_s / base, ".3f"), cell(s.median_cpu_ms, ".2f"),
             cell(float(np.median(s.cpu)) / base_cpu if base_cpu > 0 else math.nan, ".3f"),
             cell(s.median_dt, ".3e"), cell(s.steps_per_strain, ".0f"),
             cell(s.wall_s_per_strain, ".1f"), cell(s.mean_cg, ".1f")] for s in stats]
    return format_table(headers, rows, left=2)


def lfdem_table(runs: Sequence[WindowRun]) -> str:
    ref = LFDEM_REFERENCE_S_PER_STRAIN
    headers = ["integrator", "threads", "timed strain", "steps", "wall s", "median ms/step", "steps/strain",
               "CPU s/strain", "wall s/strain", "LF_DEM s/strain", "ratio ours/LF_DEM", "speed-up",
               "CPU ratio"]
    rows = [[r.integrator, str(r.threads), cell(r.strain, ".3f"), str(r.steps), cell(r.wall_s, ".1f"), cell(r.median_ms, ".2f"),
             cell(r.steps_per_strain, ".0f"), cell(r.cpu_s_per_strain, ".1f"), cell(r.wall_s_per_strain, ".1f"),
             f"~{ref:.0f}",
             cell(r.wall_s_per_strain / ref, ".3f"), cell(ref / r.wall_s_per_strain, ".1f") + "x",
             cell(r.cpu_s_per_strain / ref, ".3f")] for r in runs]
    return format_table(headers, rows, left=1)


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

def register(subparsers) -> None:
    """Add ``step`` and ``effects`` to the ``bench`` subparsers."""
    bs = subparsers.add_parser("step", help="cost per step against N (scene steady-shear)",
                         description="Time individual engine steps of scene steady-shear at several N.")
    bs.add_argument("--n", type=int_list, default=[250, 500, 1000, 2000], metavar="N1,N2,...",
                    help="particle numbers (default 250,500,1000,2000)")
    bs.add_argument("--phi", type=finite_float, default=0.55, help="volume fraction (default 0.55)")
    bs.add_argument("--steps", type=positive_int, default=30, metavar="K",
                    help="timed steps per configuration (default 30)")
    bs.add_argument("--warmup", type=nonneg_int, default=3, metavar="W",
                    help="untimed warm-up steps per configuration (default 3)")
    bs.add_argument("--preshear", type=nonneg_float, default=0.0, metavar="S",
                    help="untimed shear strain before timing (default 0: time the freshly packed state)")
    bs.add_argument("--rounds", type=positive_int, default=None, metavar="R",
                    help="split the timed steps into R round-robin blocks over all N "
                         "(default: K, i.e. one step at a time)")
    bs.add_argument("--threads", type=nonneg_int_list, default=[0], metavar="T1,T2,...",
                    help="run.threads of each configuration, 0 = all cores (default 0); e.g. 1,2 times "
                         "every N at one and two threads (and the LF_DEM case with each)")
    bs.add_argument("--lfdem", action="store_true",
                    help="also run the LF_DEM comparison case (scene lfdem-reference), euler and midpoint")
    bs.add_argument("--lfdem-preshear", type=nonneg_float, default=0.5, metavar="S",
                    help="untimed strain before the LF_DEM timing window (default 0.5)")
    bs.add_argument("--lfdem-strain", type=positive_float, default=0.2, metavar="S",
                    help="strain of the timed LF_DEM window (default 0.2)")
    bs.add_argument("--plot", metavar="FILE.png", help="write a PNG of ms/step against N with the fitted exponent")
    bs.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="extra scene override for every configuration (the LF_DEM case included)")
    bs.set_defaults(func=cmd_bench_step)

    be = subparsers.add_parser("effects", help="cost of each physical effect (scene steady-shear)",
                         description="Time full physics, then each effect removed in turn.")
    be.add_argument("--n", type=positive_int, default=500, help="particle number (default 500)")
    be.add_argument("--phi", type=finite_float, default=0.55, help="volume fraction (default 0.55)")
    be.add_argument("--steps", type=positive_int, default=30, metavar="K",
                    help="timed steps per configuration (default 30)")
    be.add_argument("--warmup", type=nonneg_int, default=3, metavar="W",
                    help="untimed warm-up steps per configuration (default 3)")
    be.add_argument("--preshear", type=nonneg_float, default=0.0, metavar="S",
                    help="untimed shear strain before timing (default 0)")
    be.add_argument("--rounds", type=positive_int, default=None, metavar="R",
                    help="split the timed steps into R round-robin blocks over all configurations "
                         "(default: K, i.e. one step at a time)")
    be.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="extra scene override for every configuration")
    be.set_defaults(func=cmd_bench_effects)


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


def _overrides_note(args: argparse.Namespace) -> str:
    return f", with {' '.join(args.overrides)}" if args.overrides else ""


def _block_progress(bar):
    import numpy as np

    def on_block(timer, fraction: float) -> None:
        bar.set_postfix_str(f"{timer.label}: {1e3 * float(np.median(timer.times)):.2f} ms/step", refresh=False)
        bar.update(max(0.0, min(fraction, bar.total - bar.n)))  # float sums may overshoot

    return on_block


def cmd_bench_step(args: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    if args.plot:
        from shearloop.output import check_writable

        check_writable(args.plot, "--plot")
    ns = sorted(set(args.n))
    for line in machine_lines():
        print(line, file=out)
    print(f"\nbench step: scene steady-shear (full physics) at phi = {args.phi}{_overrides_note(args)}; "
          + _timing_note(args, "N"), file=out)
    bar = _bar(len(ns) * len(set(args.threads)) + (2 * len(set(args.threads)) if args.lfdem else 0), "bench step")
    threads = list(dict.fromkeys(args.threads))
    res = bench_step(ns, phi=args.phi, steps=args.steps, warmup=args.warmup, preshear=args.preshear,
                     rounds=args.rounds or args.steps, on_block=_block_progress(bar), threads=threads,
                     overrides=args.overrides)
    if res.interrupted or not args.lfdem:
        bar.close()
    if res.stats:
        print(step_table(res.stats), file=out)
        print(load_note(res.stats), file=out)
    if res.interrupted:
        print("shearloop: interrupted; the table holds the steps timed so far", file=sys.stderr)
        return 130
    for line in thread_ratios(res.stats):
        print(line, file=out)
    exp = res.exponent
    first = [s for s in res.stats if s.threads == res.stats[0].threads] if res.stats else []
    exp_cpu = fit_exponent([s.n for s in first], [s.median_cpu_ms for s in first])
    print(f"fitted scaling of median cost per step: ~ N^{exp:.2f} from wall time, ~ N^{exp_cpu:.2f} from CPU "
          f"time (log-log least squares over N = {', '.join(str(s.n) for s in first)}, "
          f"threads = {first[0].threads})"
          if math.isfinite(exp) else "fitted scaling exponent: n/a (needs at least two N)", file=out)
    print("steps/strain = 1/(rate * median dt) and est. wall s/strain = median step time * steps/strain, "
          "from the timed state; contacts build up under shear and the adaptive dt shrinks, so the "
          "sheared steady state likely needs more steps per strain than these (use --preshear, or see the "
          "LF_DEM section for a measured strain window).", file=out)
    if res.memory is not None:
        for line in res.memory.lines():
            print(line, file=out)
    if args.plot:
        plot_scaling(res.stats, exp, args.plot,
                           title=f"steady-shear, phi = {args.phi}: cost per step ~ N^{exp:.2f}")
        print(f"plot written: {args.plot}", file=out)
    if args.lfdem:
        try:
            return _lfdem_section(args, out, bar)
        finally:
            bar.close()
    return 0


def _lfdem_section(args: argparse.Namespace, out: TextIO, bar) -> int:
    print("\nLF_DEM comparison: scene lfdem-reference (N = 500, phi = 0.50, kn = 1e4, kt = 5e3, mu = 1, "
          "lubrication delta = 1e-3, cutoff 0.5, disp_max = 1e-3), from a fresh packing: "
          f"{args.warmup} warm-up steps and an untimed preshear of {args.lfdem_preshear}, then the wall "
          f"time of a strain window of {args.lfdem_strain} (engine steps only, no sampling or output)",
          file=out)

    def progress(what: str, s: float) -> None:
        bar.set_postfix_str(f"lfdem {what}: strain {s:.3f}")

    res = lfdem_compare(preshear=args.lfdem_preshear, strain=args.lfdem_strain, warmup=args.warmup,
                        threads=list(dict.fromkeys(args.threads)), on_progress=progress, overrides=args.overrides,
                        on_config=lambda run: bar.update(1))
    if res.runs:
        print(lfdem_table(res.runs), file=out)
    if res.interrupted:
        print("shearloop: interrupted during the LF_DEM comparison", file=sys.stderr)
        return 130
    lo, hi = LFDEM_REFERENCE_RANGE
    mlo, mhi = LFDEM_REFERENCE_MS_PER_STEP
    slo, shi = LFDEM_REFERENCE_STEPS_PER_STRAIN
    print(f"LF_DEM reference (C++, one core of this machine class; /work/shared/MACHINE-NOTES.md): about "
          f"{lo:.0f}-{hi:.0f} s per unit strain (~{LFDEM_REFERENCE_S_PER_STRAIN:.0f} used for the ratio), "
          f"{mlo:.0f}-{mhi:.0f} ms per step, {slo:.0f}-{shi:.0f} steps per unit strain in steady state. "
          "ratio ours/LF_DEM = our wall s/strain / LF_DEM's; CPU ratio uses our process CPU time instead "
          "(the fairer figure when other processes share the machine).", file=out)
    for r in res.runs:
        share = r.cpu_s / (r.wall_s * r.threads) if r.wall_s > 0 else math.nan
        busy = " (machine busy: wall time inflated)" if share < 0.9 else ""
        print(f"  {r.integrator}, {r.threads} thread(s): CPU share {share:.0%} of {r.threads} core(s){busy}, {r.median_ms:.2f} ms/step (LF_DEM {mlo:.0f}-{mhi:.0f}), "
              f"{r.steps_per_strain:.0f} steps/strain (LF_DEM {slo:.0f}-{shi:.0f}), "
              f"max overlap in window {r.max_overlap:.3g} a, mean CG it/step {r.mean_cg:.1f}", file=out)
    print(f"note: the timed window ends at strain {args.lfdem_preshear + args.lfdem_strain:g}; the steady state "
          "(strain of order 1 and more) has more contacts and may need smaller steps, so wall s/strain there "
          "can be higher.", file=out)
    return 0


def cmd_bench_effects(args: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    for line in machine_lines():
        print(line, file=out)
    print(f"\nbench effects: scene steady-shear at N = {args.n}, phi = {args.phi}{_overrides_note(args)}, one "
          "shared packing; " + _timing_note(args, "configuration"), file=out)
    bar = _bar(len(EFFECT_CONFIGS), "bench effects")
    res = bench_effects(n=args.n, phi=args.phi, steps=args.steps, warmup=args.warmup,
                              preshear=args.preshear, rounds=args.rounds or args.steps,
                              on_block=_block_progress(bar), overrides=args.overrides)
    bar.close()
    if res.stats:
        print(effects_table(res.stats), file=out)
        print(load_note(res.stats), file=out)
    if res.interrupted:
        print("shearloop: interrupted; the table holds the steps timed so far", file=sys.stderr)
        return 130
    print("ratio to full = median ms/step of the configuration / median ms/step of full physics, both "
          "measured in this run; steps/strain and est. wall s/strain as in 'bench step' (from the timed "
          "state, likely underestimates for the sheared steady state).", file=out)
    print("stokes drag cannot be removed: the engine requires it (it is the only resistance of an isolated "
          "particle), so it is present in every configuration.", file=out)
    return 0
