"""Timing of engine steps and the tables of the benchmarks (``shearloop bench ...``).

Every figure here comes from timing ``Engine.step()`` calls one by one with
``time.perf_counter`` after a few untimed warm-up steps (numba compilation, or loading its on-disk
cache, happens there and is excluded). Derived figures:

* steps per unit strain  = 1 / (rate * median dt)
* est. wall s per strain = median step time * steps per unit strain

They are measured from the state the engine is in while being timed: right after the random
packing (plus an optional short preshear), which is *not* the sheared steady state. Contacts build
up with strain and the adaptive step shrinks, so steady-state runs need more steps per strain than
a freshly packed system; the estimates likely understate the steady-state cost. The LF_DEM
comparison (:mod:`shearloop.bench.step`) therefore shears the system first and then measures real
wall time over a strain window.
"""
from __future__ import annotations

import math
import os
import platform
import resource
import sys
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

__all__ = [
    "StepStats",
    "machine_lines",
    "StepTimer",
    "warm_up",
    "time_steps",
    "time_interleaved",
    "fit_exponent",
    "format_table",
    "cell",
    "rss_peak_mib",
    "load_note",
    "plot_scaling",
]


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


def _layer() -> str:
    """numba's threading layer (after a first parallel run; "not started yet" before)."""
    import numba

    try:
        return numba.threading_layer()
    except ValueError:
        return "not started yet"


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
        f"(NUMBA_NUM_THREADS={threads}, threading layer {_layer()}, "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}; the engine's threads: run.threads)",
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
    def threads(self) -> int:
        """The engine's numba threads (``run.threads`` resolved)."""
        return int(self.extra.get("threads", 1))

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
                         overrides=self.overrides, extra={"threads": int(getattr(e, "threads", 1))})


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


def cell(x: float, fmt: str) -> str:
    """``x`` formatted with ``fmt``; ``n/a`` for None, NaN or inf."""
    return "n/a" if x is None or not math.isfinite(x) else format(x, fmt)


def load_note(stats: Sequence[StepStats]) -> str:
    """One line on how much of a core the timed steps got (other processes inflate wall times)."""
    if not stats:
        return ""
    wall = sum(float(np.sum(s.times)) * s.threads for s in stats)
    cpu = sum(float(np.sum(s.cpu)) for s in stats)
    share = cpu / wall if wall > 0 else math.nan
    line = (f"CPU share while timing: {share:.0%} of the cores in use (process CPU time / (wall time x "
            f"threads); CPU ms/step is the same steps in process CPU time, all threads together)")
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
    ax.set_xticks(ns, [f"{n:g}" for n in ns])  # the measured N, not crowded minor-tick labels
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("N (particles)")
    ax.set_ylabel("ms per step (median)")
    ax.set_title(title or "engine cost per step")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
