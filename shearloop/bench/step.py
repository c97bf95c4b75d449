"""Performance measurements of the particle engine (``shearloop bench ...``).

Every figure here comes from timing ``Engine.step()`` calls one by one with
``time.perf_counter`` after a few untimed warm-up steps (numba compilation, or loading its on-disk
cache, happens there and is excluded). Derived figures:

* steps per unit strain  = 1 / (rate * median dt)
* est. wall s per strain = median step time * steps per unit strain

They are measured from the state the engine is in while being timed: right after the random
packing (plus an optional short preshear), which is *not* the sheared steady state. Contacts build
up with strain and the adaptive step shrinks, so steady-state runs need more steps per strain than
a freshly packed system; the estimates likely understate the steady-state cost. The LF_DEM
comparison therefore shears the system first and then measures real wall time over a strain window.
"""
from __future__ import annotations

import math
import os
import platform
import resource
import sys
import time
import tracemalloc
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

__all__ = [
    "EFFECT_CONFIGS",
    "LFDEM_REFERENCE_S_PER_STRAIN",
    "StepStats",
    "machine_lines",
    "StepTimer",
    "warm_up",
    "time_steps",
    "time_interleaved",
    "bench_step",
    "bench_effects",
    "lfdem_compare",
    "fit_exponent",
    "format_table",
    "step_table",
    "effects_table",
    "lfdem_table",
    "load_note",
    "plot_scaling",
]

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

Progress = Callable[[str], None]


# ---------------------------------------------------------------------------------------------
# machine
# ---------------------------------------------------------------------------------------------

def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine_lines() -> list[str]:
    """Lines describing the machine and the numeric stack (printed at the top of every bench)."""
    import numba

    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count() or 0
    threads = os.environ.get("NUMBA_NUM_THREADS", str(numba.config.NUMBA_NUM_THREADS))
    return [
        f"machine: {platform.platform()} ({platform.machine()}), {_cpu_model()}, "
        f"{os.cpu_count()} CPUs ({usable} usable by this process)",
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__} "
        f"(NUMBA_NUM_THREADS={threads}; the engine kernels are serial)",
    ]


def rss_peak_mib() -> float:
    """``ru_maxrss`` of this process in MiB (KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (2**20 if sys.platform == "darwin" else 2**10)


# ---------------------------------------------------------------------------------------------
# timing
# ---------------------------------------------------------------------------------------------

@dataclass
class StepStats:
    """Individually timed steps of one engine configuration."""

    label: str
    n: int
    phi: float
    pairs: int
    rate: float
    times: np.ndarray  # s per step (wall clock)
    cpu: np.ndarray  # s of process CPU time per step
    dts: np.ndarray  # time step (1/rate_ref)
    iters: np.ndarray  # CG iterations per step (0 without lubrication)
    warmup_s: float = 0.0
    overrides: list[str] = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.times.size)

    @property
    def median_s(self) -> float:
        return float(np.median(self.times))

    @property
    def median_ms(self) -> float:
        return 1e3 * self.median_s

    @property
    def median_cpu_ms(self) -> float:
        return 1e3 * float(np.median(self.cpu))

    @property
    def cpu_share(self) -> float:
        """Process CPU time / wall time over the timed steps (about 1 on an idle core)."""
        w = float(np.sum(self.times))
        return float(np.sum(self.cpu)) / w if w > 0 else math.nan

    @property
    def mean_ms(self) -> float:
        return 1e3 * float(np.mean(self.times))

    @property
    def ns_per_particle_step(self) -> float:
        return 1e9 * self.median_s / self.n

    @property
    def median_dt(self) -> float:
        return float(np.median(self.dts))

    @property
    def steps_per_strain(self) -> float:
        d = self.rate * self.median_dt
        return 1.0 / d if d > 0 else math.inf

    @property
    def wall_s_per_strain(self) -> float:
        return self.median_s * self.steps_per_strain

    @property
    def mean_cg(self) -> float:
        return float(np.mean(self.iters))


def _shear_to(engine, strain: float) -> int:
    """Step (untimed) until the accumulated strain_xy reaches ``strain``; returns the steps taken."""
    k = 0
    while engine.strain_xy < strain:
        engine.step()
        k += 1
    return k


def warm_up(engine, warmup: int = 3, preshear: float = 0.0) -> float:
    """Untimed steps (compilation, first pair list) and an optional preshear; returns seconds spent."""
    t0 = time.perf_counter()
    for _ in range(warmup):
        engine.step()
    if preshear > 0:
        _shear_to(engine, engine.strain_xy + preshear)
    return time.perf_counter() - t0


class StepTimer:
    """Times single ``engine.step()`` calls in blocks and turns them into :class:`StepStats`."""

    def __init__(self, engine, label: str, phi: float = math.nan, overrides: Sequence[str] = ()):
        self.engine = engine
        self.label = label
        self.phi = phi
        self.overrides = list(overrides)
        self.times: list[float] = []
        self.cpu: list[float] = []
        self.dts: list[float] = []
        self.iters: list[int] = []
        self.warmup_s = 0.0

    def run(self, k: int) -> None:
        engine, clock, cpu = self.engine, time.perf_counter, time.process_time
        for _ in range(k):
            c = cpu()
            a = clock()
            dt, ev, _ = engine.step()
            self.times.append(clock() - a)
            self.cpu.append(cpu() - c)
            self.dts.append(dt)
            self.iters.append(ev.iterations)

    def stats(self) -> StepStats:
        e = self.engine
        return StepStats(label=self.label, n=e.n, phi=self.phi, pairs=int(e.pairs.pi.size),
                         rate=float(e.rate_ref), times=np.array(self.times), cpu=np.array(self.cpu),
                         dts=np.array(self.dts),
                         iters=np.array(self.iters, dtype=float), warmup_s=self.warmup_s,
                         overrides=self.overrides)


def time_steps(engine, steps: int, warmup: int = 3, label: str = "", phi: float = math.nan,
               preshear: float = 0.0, overrides: Sequence[str] = ()) -> StepStats:
    """Warm up (untimed), optionally preshear, then time ``steps`` steps of one engine."""
    t = StepTimer(engine, label, phi, overrides)
    t.warmup_s = warm_up(engine, warmup, preshear)
    t.run(steps)
    return t.stats()


def time_interleaved(timers: Sequence[StepTimer], steps: int, rounds: int | None = None,
                     on_block: Callable[[StepTimer, float], None] | None = None) -> bool:
    """Time ``steps`` steps of every timer, split into ``rounds`` round-robin blocks (default: one step each).

    Interleaving spreads slow drifts of the machine (other processes, clock changes) over all
    configurations alike, so their ratios stay meaningful. ``on_block(timer, fraction)`` is called
    after each block with the fraction of that timer's steps it covered. Returns False if
    interrupted (Ctrl-C): the timers keep what they measured so far.
    """
    rounds = steps if rounds is None else max(1, min(rounds, steps))
    sizes = [steps // rounds + (1 if r < steps % rounds else 0) for r in range(rounds)]
    try:
        for k in sizes:
            for t in timers:
                t.run(k)
                if on_block:
                    on_block(t, k / steps)
    except KeyboardInterrupt:
        return False
    return True


def fit_exponent(ns: Sequence[float], cost: Sequence[float]) -> float:
    """Least-squares slope of log(cost) against log(N) (NaN with fewer than two distinct N)."""
    x = np.log(np.asarray(ns, dtype=float))
    y = np.log(np.asarray(cost, dtype=float))
    if x.size < 2 or np.ptp(x) == 0:
        return math.nan
    return float(np.polyfit(x, y, 1)[0])


# ---------------------------------------------------------------------------------------------
# bench step
# ---------------------------------------------------------------------------------------------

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
            f"  tracemalloc (numpy arrays and Python objects only; numba-internal allocations are not seen):",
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
               scene_name: str = "steady-shear") -> StepBench:
    """Time ``steps`` steps of ``scene_name`` at each N (interleaved in ``rounds`` blocks).

    tracemalloc is on while the largest N is packed, built and warmed up (not while timing).
    """
    from sim_server.simulation import build_engine

    base = [f"system.phi={phi!r}"]
    # validate every configuration before spending time on any
    scenes = [(n, _scene(scene_name, base + [f"system.n={n}"])) for n in ns]
    timers: list[StepTimer] = []
    memory = None
    try:
        _precompile(scene_name, base)
        largest = max(ns)
        for n, scene in scenes:
            traced = n == largest and memory is None
            if traced:
                tracemalloc.start()
            engine = build_engine(scene)
            t = StepTimer(engine, f"N={n}", phi, base + [f"system.n={n}"])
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
    exponent = fit_exponent([s.n for s in results], [s.median_s for s in results])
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
                  configs: Sequence[tuple[str, list[str]]] = EFFECT_CONFIGS) -> EffectsBench:
    """Full physics and each effect removed in turn, from one shared packing, timed interleaved."""
    from sim_server.packing import random_packing
    from sim_server.simulation import build_engine

    base = [f"system.n={n}", f"system.phi={phi!r}"]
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
                  scene_name: str = "lfdem-reference") -> LfdemBench:
    """Scene ``lfdem-reference`` per integrator: warm-up, untimed preshear, then a timed strain window.

    The window's wall time is measured around the whole stepping loop (engine steps only: no
    sampling, no output). Ctrl-C returns the integrators completed so far.
    """
    from sim_server.simulation import build_engine

    scenes = [(integ, _scene(scene_name, [f"run.integrator={integ}"])) for integ in integrators]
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
            run = WindowRun(integrator=integ, n=engine.n, preshear=s1 - s0, preshear_steps=pre_steps,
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
# formatting
# ---------------------------------------------------------------------------------------------

def format_table(headers: Sequence[str], rows: Sequence[Sequence[str]], left: int = 1) -> str:
    """Plain-text table; the first ``left`` columns are left-aligned, the rest right-aligned."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(c.ljust(w) if i < left else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))

    out = [line(headers), line(["-" * w for w in widths])]
    out += [line(r) for r in rows]
    return "\n".join(out)


def _g(x: float, fmt: str) -> str:
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def step_table(stats: Sequence[StepStats]) -> str:
    headers = ["N", "pairs listed", "median ms/step", "mean ms/step", "CPU ms/step", "ns/particle-step",
               "median dt", "steps/strain", "est. wall s/strain", "mean CG it"]
    rows = [[str(s.n), str(s.pairs), _g(s.median_ms, ".2f"), _g(s.mean_ms, ".2f"), _g(s.median_cpu_ms, ".2f"),
             _g(s.ns_per_particle_step, ".0f"), _g(s.median_dt, ".3e"), _g(s.steps_per_strain, ".0f"),
             _g(s.wall_s_per_strain, ".1f"), _g(s.mean_cg, ".1f")] for s in stats]
    return format_table(headers, rows, left=0)


def effects_table(stats: Sequence[StepStats]) -> str:
    base = stats[0].median_s if stats else math.nan
    base_cpu = float(np.median(stats[0].cpu)) if stats else math.nan
    headers = ["configuration", "override", "pairs", "median ms/step", "ratio to full", "CPU ms/step",
               "CPU ratio", "median dt", "steps/strain", "est. wall s/strain", "mean CG it"]
    rows = [[s.label, " ".join(s.overrides) or "-", str(s.pairs), _g(s.median_ms, ".2f"),
             _g(s.median_s / base, ".3f"), _g(s.median_cpu_ms, ".2f"),
             _g(float(np.median(s.cpu)) / base_cpu if base_cpu > 0 else math.nan, ".3f"),
             _g(s.median_dt, ".3e"), _g(s.steps_per_strain, ".0f"),
             _g(s.wall_s_per_strain, ".1f"), _g(s.mean_cg, ".1f")] for s in stats]
    return format_table(headers, rows, left=2)


def lfdem_table(runs: Sequence[WindowRun]) -> str:
    ref = LFDEM_REFERENCE_S_PER_STRAIN
    headers = ["integrator", "timed strain", "steps", "wall s", "median ms/step", "steps/strain",
               "CPU s/strain", "wall s/strain", "LF_DEM s/strain", "ratio ours/LF_DEM", "speed-up",
               "CPU ratio"]
    rows = [[r.integrator, _g(r.strain, ".3f"), str(r.steps), _g(r.wall_s, ".1f"), _g(r.median_ms, ".2f"),
             _g(r.steps_per_strain, ".0f"), _g(r.cpu_s_per_strain, ".1f"), _g(r.wall_s_per_strain, ".1f"),
             f"~{ref:.0f}",
             _g(r.wall_s_per_strain / ref, ".3f"), _g(ref / r.wall_s_per_strain, ".1f") + "x",
             _g(r.cpu_s_per_strain / ref, ".3f")] for r in runs]
    return format_table(headers, rows, left=1)


def load_note(stats: Sequence[StepStats]) -> str:
    """One line on how much of a core the timed steps got (other processes inflate wall times)."""
    if not stats:
        return ""
    wall = sum(float(np.sum(s.times)) for s in stats)
    cpu = sum(float(np.sum(s.cpu)) for s in stats)
    share = cpu / wall if wall > 0 else math.nan
    line = (f"CPU share while timing: {share:.0%} of one core (process CPU time / wall time; "
            f"CPU ms/step is the same steps in process CPU time)")
    if share < 0.9:
        line += ("; WARNING: the machine was busy (other processes competing for the cores), so the wall "
                 "times above are inflated; CPU ms/step is the better guide")
    return line


def plot_scaling(stats: Sequence[StepStats], exponent: float, path: str, title: str = "") -> None:
    """PNG of median ms/step against N (log-log) with the fitted power law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = np.array([s.n for s in stats], dtype=float)
    ms = np.array([s.median_ms for s in stats])
    fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=120)
    ax.loglog(ns, ms, "o", label="median ms/step")
    if math.isfinite(exponent):
        c = np.polyfit(np.log(ns), np.log(ms), 1)
        xs = np.geomspace(ns.min(), ns.max(), 50)
        ax.loglog(xs, np.exp(np.polyval(c, np.log(xs))), "-", label=f"fit: cost ~ N^{exponent:.2f}")
    ax.set_xlabel("N (particles)")
    ax.set_ylabel("ms per step (median)")
    ax.set_title(title or "engine cost per step")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
