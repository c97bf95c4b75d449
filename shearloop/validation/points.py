"""The paper-scale point set of ``shearloop validate --scale paper``: what runs, in which order.

A *point* is one run: a :class:`~shearloop.runner.RunSpec` of the paper plan (:data:`PAPER`) at
one packing seed. The report combines the seeds of a parameter set (:mod:`.paper_report`).

Protocol of every point (the issue's minimum for an independent reproduction): N = 500 (the
finite-size set adds 250 and 1000), 2 strain units of steady-shear preshear from a fresh packing,
then 5 strain units of the protocol (AO: 5 primary strain units, i.e. 500 cycles at Gamma = 0.01);
the averages discard the first fifth of the protocol (1 strain unit, the transient after the
switch from steady shear) and the error bar of each run comes from blocks of 0.5 strain
(:func:`block_count`: 8 blocks over the 4 averaged units). Seeds 1 and 2 give two independent
packings per parameter set.

Priority (most valuable first, as the issue asks): the decade of SO reduction at phi = 0.56 (SS and
SO at the highest frequency), then the rest of Fig 1C at 0.56, then Fig 1D (SS and high-frequency SO
at every phi), the finite-size set, the rest of Fig 1C, AO at 0.56 (Fig 3A/3C), AO against phi
(Fig 3B), and last the points of the other panels (1E, 1F's biaxial check, 2C). Within a group,
seed 1 of every point runs before seed 2, so the first pass covers the group once.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from typing import Sequence

from shearloop.runner import RunSpec

from .command import Plan, estimate_seconds, plan_specs

__all__ = ["PAPER", "SEEDS", "FINITE_SIZE_NS", "FINITE_SIZE_PHI", "GROUPS", "Point", "block_count", "paper_points",
           "select_points", "point_cost"]

#: The paper plan: the grids of Fig 1C/1D (phi 0.50-0.56, omega gamma0/rate 0.3-20), 3A-C (AO at 0.56:
#: n = 1, 2, 5; alpha 0.5-0.9; Fig 3B at every phi), and single points for 1E, biaxial and 2C.
PAPER = Plan(
    name="paper", n=500, preshear=2.0, phis=(0.50, 0.52, 0.54, 0.55, 0.56),
    omegas=(0.0, 0.3, 1.0, 3.0, 6.0, 10.0, 20.0), strain_so=5.0, phi_2a=0.54, mus_low=(0.1,), phis_mu=(0.56,),
    omega_pris=(3.0,), phi_biaxial=0.56, phis_osc=(0.56, 0.60), cycles=60, phi_ao=0.56, ao_ns=(1, 2, 5),
    ao_alphas=(0.5, 0.6, 0.7, 0.8, 0.9), ao_alpha_ns=(1,), strain_ao=5.0,
    notes=("2 packings per point", "blocks of 0.5 strain"))
SEEDS = (1, 2)
FINITE_SIZE_NS = (250, 500, 1000)
FINITE_SIZE_PHI = 0.55
DISCARD = 0.2  # of the protocol: 1 of 5 strain units
BLOCK_STRAIN = 0.5

#: Point groups in priority order (``--points`` takes these names).
GROUPS = ("decade", "fig1c-0.56", "fig1d", "finite-size", "fig1c", "fig3a", "fig3b", "other")


def block_count(strain: float, discard: float = DISCARD, block_strain: float = BLOCK_STRAIN) -> int:
    """Blocks of at least ``block_strain`` in the averaged part of a protocol of ``strain`` units (>= 2)."""
    return max(2, int(math.floor(strain * (1.0 - discard) / block_strain + 1e-9)))


@dataclass(frozen=True)
class Point:
    """One run of the paper set: the spec, its seed, N, its group and its place in the queue."""

    spec: RunSpec
    seed: int
    n: int
    group: str
    rank: tuple

    @property
    def pid(self) -> str:
        """File-name-safe identity: readable parameters plus a hash of the full spec (overrides, strain, blocks)."""
        par = "_".join(f"{k.split('.')[-1]}{v}" for k, v in self.spec.params)
        h = hashlib.sha1((self.spec.key() + f"|{self.spec.discard!r}|{self.spec.blocks!r}").encode()).hexdigest()[:10]
        return f"{self.spec.tag}_{par}_N{self.n}_seed{self.seed}_{h}"

    def params(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.spec.params}


def _group(spec: RunSpec, plan: Plan) -> tuple[str, tuple]:
    """(group, rank inside the group) of a plan run."""
    p = {k: float(v) for k, v in spec.params}
    phi, mu = p.get("system.phi", math.nan), p.get("physics.contacts.mu", 1.0)
    top = max(plan.phis)
    if spec.tag in ("SS", "SO") and mu == 1.0:
        om = p.get("protocol.omega", 0.0)
        if phi == top and om in (0.0, plan.omega_hi):
            return "decade", (om,)
        if phi == top:
            return "fig1c-0.56", (-om,)
        if om in (0.0, plan.omega_hi):
            return "fig1d", (-phi, om)
        return "fig1c", (-phi, -om)
    if spec.tag == "AO":
        n_, al = p["protocol.n"], p["protocol.alpha"]
        if phi == plan.phi_ao:
            return "fig3a", (n_ != 1 or al != plan.ao_alpha_ref, n_, -al)
        return "fig3b", (-phi,)
    return "other", (spec.tag, phi)


def paper_points(plan: Plan = PAPER, seeds: Sequence[int] = SEEDS,
                 finite_size_ns: Sequence[int] = FINITE_SIZE_NS) -> list[Point]:
    """Every point of the paper set, in priority order (a smaller ``plan`` tries the machinery at
    small scale)."""
    pts: list[Point] = []
    seen: set[str] = set()
    for seed in seeds:
        for spec in plan_specs(replace(plan, seed=seed)):
            if spec.tag != "osc":
                spec = replace(spec, discard=DISCARD, blocks=block_count(float(spec.strain)))
            g, r = _group(spec, plan)
            pts.append(Point(spec, seed, plan.n, g, (GROUPS.index(g), seed) + r))
        for nn in finite_size_ns:
            if nn == plan.n:  # already the fig1d SS point at phi 0.55 (when 0.55 is in the grid)
                if FINITE_SIZE_PHI in plan.phis:
                    continue
            fplan = replace(plan, n=nn, seed=seed, phis=(FINITE_SIZE_PHI,), omegas=(0.0,), phis_mu=(),
                            mus_low=(), omega_pris=(), phis_osc=(), ao_ns=(), ao_alpha_ns=(), phis_ao_drop=())
            for spec in plan_specs(fplan):
                spec = replace(spec, discard=DISCARD, blocks=block_count(float(spec.strain)))
                pts.append(Point(spec, seed, nn, "finite-size", (GROUPS.index("finite-size"), seed, nn)))
    out = []
    for p in sorted(pts, key=lambda q: q.rank):
        if p.pid not in seen:
            seen.add(p.pid)
            out.append(p)
    return out


def select_points(points: Sequence[Point], spec: str | None) -> list[Point]:
    """The points of the comma-separated groups in ``spec`` (all when None or 'all'); unknown names raise."""
    if not spec or spec == "all":
        return list(points)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    bad = [s for s in names if s not in GROUPS]
    if bad:
        raise ValueError(f"--points: unknown group {bad[0]!r}; choose from all, {', '.join(GROUPS)}")
    return [p for p in points if p.group in names]


def point_cost(point: Point, calibration: float = 1.0) -> float:
    """Estimated single-worker seconds of a point (the validate cost model, times ``calibration``)."""
    return calibration * estimate_seconds(point.spec, point.n)
