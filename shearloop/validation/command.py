"""``shearloop validate``: the paper's figures at reduced scale, checked statement by statement.

::

    shearloop validate [--quick] [--out DIR] [--jobs J] [--scheduler ADDRESS] [--n N]

Reproduces, at reduced scale, Ness, Mari & Cates (2018) Fig. 1C/D (eta_r against the reduced
frequency omega gamma0 / rate at several phi; SS against SO), 1E (lower friction), 1F (W / W_SS for
SO with its xy and zy parts), 2A (contact and hydrodynamic parts of eta_r), 2C (irreversibility
against cycles of pure oscillation at several phi) and 3A-C (AO: 3A eta_r against n; 3B the relative
viscosity drop of AO, n = 1 at the reference alpha, against steady shear as a function of phi; 3C
W / W_SS against alpha). All runs go through the sweep machinery (:mod:`shearloop.sweep`: Dask, one
tidy table ``DIR/runs.csv``, restartable: rerunning with the same ``--out`` skips finished runs);
each parameter set is run once, so Fig 3B's point at ``phi_ao`` is the Fig 3A/3C run and its steady
shear references are the Fig 1D runs. Then ``DIR/report.md`` is written with one PNG per figure and
a table that puts every statement of docs/physics.md#what-the-paper-found beside the measured value
and a verdict (:mod:`shearloop.validation.report`; the figures are in :mod:`shearloop.validation.figures`,
the verdicts in :mod:`shearloop.validation.statements`, table access in :mod:`shearloop.validation.data`).

The paper's own scale (``--scale paper``: N = 500, two packings per point, 5 strain, resumable point
by point into ``docs/reproduction/``) is :mod:`shearloop.validation.paper_command` and the modules it
names; it reuses this module's plans, cost model, statements and figures.

Scales (:data:`PLANS`): ``quick`` (N = 40, short strains, about 9 minutes on 2 cores; what CI
may run), the default full run (N = 150, strains of a few units; its expected duration is printed
before it starts) and ``tiny`` (N = 16, a smoke test for the unit tests only: ``--tiny`` is hidden,
or set ``SHEARLOOP_VALIDATE_TINY=1``).

Choices common to every scale (stated in the report): contact stiffness kn = 1e6, kt = kn / 2
(measured at phi = 0.56: kn = 1e5 lets overlaps reach 6-10 % of a, 1e6 keeps them at 1-4 %;
see :mod:`sim_server.hardness`);
lubrication delta = 1e-3, cutoff 0.5; gamma0 = Gamma = 0.01; preshear by steady shear; averages
over the second half of the protocol with block error bars. Pure-oscillation runs use the
midpoint integrator with disp_max = 3e-4: with Euler steps and disp_max = 1e-3 the integration
error of the net displacement over one cycle (measured: a few 1e-5 a) is above the paper's 1e-5 a
threshold, so even a dilute, truly reversible system would count as fully irreversible.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TextIO

from shearloop.runner import RunSpec, format_value

__all__ = ["Plan", "PLANS", "plan_specs", "estimate_seconds", "register", "cmd_validate", "run_validation"]

TINY_ENV = "SHEARLOOP_VALIDATE_TINY"


@dataclass(frozen=True)
class Plan:
    """What one validation scale runs (volume fractions, frequencies, strains, ...)."""

    name: str
    n: int
    kn: float = 1e6
    seed: int = 1
    preshear: float = 0.5
    sample_every: float = 0.01
    # SO / SS (Fig 1C, 1D, 1F, 2A)
    phis: tuple[float, ...] = (0.50, 0.54, 0.56)
    omegas: tuple[float, ...] = (0.0, 0.3, 1.0, 3.0, 10.0)
    strain_so: float = 0.5
    phi_2a: float = 0.54
    # lower friction (Fig 1E): SS and SO at omega_hi
    mus_low: tuple[float, ...] = (0.1,)
    phis_mu: tuple[float, ...] = (0.56,)
    # primary-direction oscillation (biaxial, omega = 0)
    omega_pris: tuple[float, ...] = (3.0,)
    phi_biaxial: float = 0.56
    # pure oscillation (Fig 2C)
    phis_osc: tuple[float, ...] = (0.50, 0.60)
    cycles: int = 15
    osc_omega: float = 1.0
    osc_disp_max: float = 3e-4
    # AO (Fig 3A-C): n and alpha at phi_ao (3A, 3C); n = 1, alpha = ao_alpha_ref against phi (3B)
    phi_ao: float = 0.56
    ao_ns: tuple[int, ...] = (1, 2)
    ao_alpha_ref: float = 0.8
    ao_alphas: tuple[float, ...] = (0.5, 0.8, 0.9)
    ao_alpha_ns: tuple[int, ...] = (1,)
    strain_ao: float = 0.3
    phis_ao_drop: tuple[float, ...] | None = None  # None: every SS phi (``phis``), whose SS runs exist anyway
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        lacking = [p for p in self.ao_drop_phis if p not in self.phis]
        if lacking:
            raise ValueError(f"Plan {self.name!r}: phis_ao_drop {lacking} have no steady-shear run "
                             f"(Fig 3B divides by eta_SS; phis = {self.phis})")

    @property
    def omega_hi(self) -> float:
        return max(self.omegas)

    @property
    def ao_drop_phis(self) -> tuple[float, ...]:
        """Volume fractions of the Fig 3B AO runs (n = 1, alpha = ``ao_alpha_ref``)."""
        return tuple(self.phis if self.phis_ao_drop is None else self.phis_ao_drop)


PLANS: dict[str, Plan] = {
    "quick": Plan(name="quick", n=40),
    "full": Plan(
        name="full", n=150, preshear=2.0, phis=(0.50, 0.54, 0.56, 0.57),
        omegas=(0.0, 0.3, 1.0, 3.0, 6.0, 10.0, 20.0), strain_so=4.0, mus_low=(0.1, 0.5),
        phis_mu=(0.54, 0.56), omega_pris=(1.0, 3.0, 10.0), phis_osc=(0.54, 0.56, 0.58, 0.59, 0.60),
        cycles=60, ao_ns=(1, 2, 5), ao_alphas=(0.5, 0.6, 0.7, 0.8, 0.9), ao_alpha_ns=(1, 2), strain_ao=2.0),
    "tiny": Plan(
        name="tiny", n=16, kn=1e4, preshear=0.02, sample_every=0.004, phis=(0.45, 0.5), omegas=(0.0, 1.0, 3.0),
        strain_so=0.04, phi_2a=0.45, phis_mu=(0.5,), phi_biaxial=0.5, phis_osc=(0.45, 0.5), cycles=2,
        osc_disp_max=1e-3, phi_ao=0.5, ao_ns=(1, 2), ao_alphas=(0.5, 0.8), strain_ao=0.02),
}


# ---------------------------------------------------------------------------------------------
# runs
# ---------------------------------------------------------------------------------------------

def plan_specs(plan: Plan) -> list[RunSpec]:
    """Every run of ``plan`` as a :class:`RunSpec` (tags: SS, SO, biaxial, osc, AO)."""
    kn = plan.kn
    common = (f"system.n={plan.n}", f"system.seed={plan.seed}", f"physics.contacts.kn={kn!r}",
              f"physics.contacts.kt={kn / 2!r}", f"run.preshear={plan.preshear!r}",
              f"run.sample_every={plan.sample_every!r}")
    specs: list[RunSpec] = []

    def add(tag: str, scene: str, params: list[tuple[str, float | int | str]], strain: float, extra=()):
        specs.append(RunSpec(scene=scene, params=tuple((k, format_value(v)) for k, v in params),
                             overrides=common + tuple(extra), strain=strain, tag=tag))

    so_points = {(phi, 1.0, om) for phi in plan.phis for om in plan.omegas}
    so_points |= {(phi, mu, om) for phi in plan.phis_mu for mu in plan.mus_low for om in (0.0, plan.omega_hi)}
    for phi, mu, om in sorted(so_points):
        if om == 0:
            add("SS", "steady-shear", [("system.phi", phi), ("physics.contacts.mu", mu)], plan.strain_so)
        else:
            add("SO", "so", [("system.phi", phi), ("physics.contacts.mu", mu), ("protocol.omega", om)],
                plan.strain_so)
    for opri in plan.omega_pris:
        add("biaxial", "biaxial", [("system.phi", plan.phi_biaxial), ("physics.contacts.mu", 1.0),
                                   ("protocol.omega", 0.0), ("protocol.omega_pri", opri)], plan.strain_so)
    period = 2 * math.pi * 0.01 / plan.osc_omega  # gamma0 = 0.01, rate = 1
    for phi in plan.phis_osc:
        add("osc", "random-organization", [("system.phi", phi), ("protocol.omega", plan.osc_omega)],
            plan.cycles * period,
            extra=("run.integrator=midpoint", f"run.disp_max={plan.osc_disp_max!r}", "run.tol=1e-08",
                   f"run.sample_every={period / 4!r}"))
    # a set: the Fig 3B point at phi_ao is the Fig 3A/3C run (n = 1, alpha_ref), not a second one
    ao_points = {(plan.phi_ao, n_, plan.ao_alpha_ref) for n_ in plan.ao_ns}
    ao_points |= {(plan.phi_ao, n_, a) for n_ in plan.ao_alpha_ns for a in plan.ao_alphas}
    ao_points |= {(phi, 1, plan.ao_alpha_ref) for phi in plan.ao_drop_phis}
    for phi, n_, alpha in sorted(ao_points):
        add("AO", "ao", [("system.phi", phi), ("protocol.n", n_), ("protocol.alpha", alpha)],
            plan.strain_ao, extra=("run.sample_every=0.01",))  # one AO cycle (Gamma = 0.01) per window
    return specs


def _params(spec: RunSpec) -> dict[str, float]:
    return {k: float(v) for k, v in spec.params}


#: Cost model calibration (this machine class, one worker, numba warm): seconds per engine step
#: ~ STEP_S0 + STEP_S1 * N; steady-shear steps per unit strain ~ SS_STEPS(phi) at kn = 1e6 (2.5x
#: the kn = 1e5 count: stiff contacts make the rearrangements faster). Refit from runs.csv
#: (wall_s, steps) when the engine or the plans' kn change; it orders the queue and sizes the
#: up-front estimate, nothing else.
STEP_S0, STEP_S1 = 3e-4, 2.5e-5


def _ss_steps(phi: float) -> float:
    return 2.5 * (2500.0 + 5500.0 * min(max((phi - 0.45) / 0.11, 0.0), 1.5))


def estimate_seconds(spec: RunSpec, n: int) -> float:
    """Rough single-worker wall time of one run (for ordering the queue and the up-front estimate)."""
    p = _params(spec)
    phi = p.get("system.phi", 0.55)
    over = dict(o.split("=", 1) for o in spec.overrides)
    per_step = STEP_S0 + STEP_S1 * n
    ss = _ss_steps(phi)
    pre = float(over.get("run.preshear", 0.5))
    strain = float(spec.strain or 0.0)
    if spec.tag == "SO":
        factor = 1.0 + 0.15 * p["protocol.omega"]
    elif spec.tag == "biaxial":
        factor = 1.0 + 0.15 * p["protocol.omega_pri"]
    elif spec.tag == "AO":
        factor = 0.18 * (2 * math.pi * p["protocol.n"] / p["protocol.alpha"] + 1.0 / (1.0 - p["protocol.alpha"]))
    elif spec.tag == "osc":
        dm = float(over.get("run.disp_max", 1e-3))
        return per_step * 2 * ss * (pre + 0.6 * strain) * (1e-3 / dm)  # midpoint: two solves per step
    else:
        factor = 1.0
    return per_step * ss * (pre + factor * strain)


# ---------------------------------------------------------------------------------------------
# orchestration
# ---------------------------------------------------------------------------------------------

def _fmt_duration(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    if s < 48 * 3600:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:.1f} days"


def run_validation(plan: Plan, out_dir: str | os.PathLike[str], jobs: int = 2, scheduler: str | None = None,
                   progress: bool = True, err: TextIO | None = None, out: TextIO | None = None,
                   command: str = "") -> int:
    """Run (or resume) every run of ``plan`` into ``out_dir/runs.csv`` and write the report."""
    from shearloop.sweep import read_table, run_sweep
    from .report import write_report

    err = err or sys.stderr
    out = out or sys.stdout
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    specs = plan_specs(plan)
    costs = [estimate_seconds(s, plan.n) for s in specs]
    workers = jobs if not scheduler else max(jobs, 1)
    longest = max(costs)
    est = max(sum(costs) / workers, longest) + 15.0
    print(f"shearloop validate: {plan.name} scale, N = {plan.n}, {len(specs)} runs; expected duration about "
          f"{_fmt_duration(est)} with {workers} worker{'s' if workers > 1 else ''} on an idle machine "
          f"(longest run {_fmt_duration(longest)}); tables and figures in {d}/", file=err)
    t0 = time.perf_counter()
    table = d / "runs.csv"
    done = [0]

    def log_line(spec: RunSpec, res: dict) -> None:
        # without a terminal the progress bar is off: one line per finished run keeps logs informative
        done[0] += 1
        params = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in spec.params)
        state = f"{res.get('wall_s', math.nan):.0f} s" if res.get("ok") else f"FAILED: {res.get('error')}"
        print(f"  [{done[0]}/{len(specs)}] {spec.tag} {params}: {state} "
              f"(elapsed {time.perf_counter() - t0:.0f} s)", file=err, flush=True)

    quiet_terminal = not (hasattr(err, "isatty") and err.isatty())
    res = run_sweep(specs, table, jobs=jobs, scheduler=scheduler, progress=progress, err=err,
                    desc=f"validate {plan.name}", priorities=costs,
                    on_result=log_line if (progress and quiet_terminal) else None)
    wall = time.perf_counter() - t0
    if res.interrupted:
        print("shearloop validate: interrupted; rerun the same command to continue (finished runs are kept)",
              file=err)
        return 130
    _, rows = read_table(table)
    report = write_report(d, plan, rows, failures=res.failures, wall_s=wall, skipped=res.skipped,
                          estimate_s=est, command=command)
    print(f"shearloop validate: report {report} ({len(rows)} runs in the table, {len(res.failures)} failed; "
          f"{wall:.0f} s)", file=out)
    return 1 if res.failures else 0


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

def register(subparsers) -> argparse.ArgumentParser:
    """Add ``validate`` to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "validate", help="reproduce the paper's figures at reduced scale and check its findings",
        description="Run the validation set (Fig 1C-F, 2A, 2C, 3A-C of Ness, Mari & Cates 2018 at reduced "
                    "scale) through Dask and write DIR/report.md with one PNG per figure and a table of "
                    "the paper's statements against the measured values. Rerunning with the same --out "
                    "resumes.")
    p.add_argument("--quick", action="store_true", help="small scale (N = 40, short strains; about 9 minutes "
                   "on 2 idle cores)")
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)  # unit-test smoke scale
    p.add_argument("--out", default="validation", metavar="DIR", help="output directory (default: validation)")
    p.add_argument("--jobs", "-j", type=int, default=max(1, min(2, os.cpu_count() or 1)), metavar="J",
                   help="worker processes of the local Dask cluster (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler instead of a local cluster")
    p.add_argument("--n", type=int, metavar="N", help="particle number (overrides the scale's)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    g = p.add_argument_group("paper scale (--scale paper; see shearloop.validation.paper)")
    g.add_argument("--scale", choices=("quick", "full", "paper"), help="quick (= --quick), full (the default) or "
                   "paper (N >= 500, 2 packings per point, 5 strain; point by point into --results)")
    g.add_argument("--results", default="docs/reproduction", metavar="DIR",
                   help="paper scale: results store, runs.csv, report.md and figures (default docs/reproduction)")
    g.add_argument("--points", metavar="GROUPS", help="paper scale: comma-separated point groups (decade, "
                   "fig1c-0.56, fig1d, finite-size, fig1c, fig3a, fig3b, other; default all, in that order)")
    g.add_argument("--workers", type=int, default=1, metavar="K", help="paper scale: points in flight "
                   "(local cluster workers; default 1)")
    g.add_argument("--seeds", default="1,2", metavar="S1,S2", help="paper scale: packing seeds (default 1,2)")
    g.add_argument("--strain", type=float, metavar="S", help="paper scale: protocol strain of every point "
                   "(default 5; for trying the machinery)")
    g.add_argument("--finish-by", metavar="HH:MM", help="paper scale: launch no point whose estimate ends after "
                   "this UTC time")
    g.add_argument("--probe", action="store_true", help="paper scale: calibrate the estimate with a short timed run")
    g.add_argument("--report-only", action="store_true", help="paper scale: run nothing; regenerate report.md "
                   "and the figures from DIR/runs.csv")
    p.set_defaults(func=cmd_validate)
    return p


def cmd_validate(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    err = err or sys.stderr
    if getattr(args, "scale", None) == "paper":
        from .paper_command import cmd_paper

        return cmd_paper(args, out=out, err=err)
    if getattr(args, "scale", None) == "quick":
        args.quick = True
    tiny = getattr(args, "tiny", False) or os.environ.get(TINY_ENV, "") not in ("", "0")
    plan = PLANS["tiny" if tiny else ("quick" if args.quick else "full")]
    if args.n is not None:
        if args.n < 2:
            print("shearloop: error: --n must be >= 2", file=err)
            return 2
        plan = replace(plan, n=args.n)
    if args.jobs < 1:
        print("shearloop: error: --jobs must be >= 1", file=err)
        return 2
    argv = ["shearloop validate"] + (["--quick"] if args.quick else []) + [f"--out {args.out}"]
    try:
        return run_validation(plan, args.out, jobs=args.jobs, scheduler=args.scheduler, progress=not args.quiet,
                              err=err, out=out, command=" ".join(argv))
    except (OSError, ValueError) as exc:
        print(f"shearloop: error: {exc}", file=err)
        return 2
