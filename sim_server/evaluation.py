"""The record of one force evaluation (:class:`Evaluation`): the effects' measurements merged.

Dissipation keys are the energy ledger's terms (:mod:`sim_server.ledger`): ``lub``, ``drag``,
``contact`` (numerical damping of the implicit springs, less the energy explicit springs gain
unpaid), ``dashpot``; counts: ``contacts``, ``sliding``, ``max_overlap``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .effects.base import Measurement

#: the ledger term that holds the integrator's own (numerical) dissipation
NUMERICAL = "contact"


@dataclass
class Evaluation:
    """Velocities and the effects' measurements of one force evaluation (per volume).

    ``dissipation``: power per volume by ledger term (``lub``, ``drag``, ``contact`` the numerical
    damping of the implicit springs, ``dashpot`` LF_DEM's contact dashpot); ``counts``: contact
    statistics (``contacts``, ``sliding``, ``max_overlap``); ``motions``: each effect's
    :attr:`Measurement.motion`, in the engine's effect order."""

    vel: np.ndarray  # (n, dof) non-affine velocities
    stress_hydro: np.ndarray  # (3, 3) per volume
    stress_contact: np.ndarray  # (3, 3) per volume
    dissipation: dict
    elastic: float  # elastic energy per volume
    counts: dict
    vmax: float  # largest non-affine speed (translation, a * rotation, an effect's own, e.g. slip)
    iterations: int
    rate_xy: float
    rate_zy: float
    motions: list
    sliding_energy: float = 0.0  # energy removed by the effects' prepare (Coulomb clipping)
    passes: int = 1  # velocity solves of the active set

    @property
    def diss_lub(self) -> float:
        return self.dissipation.get("lub", 0.0)

    @property
    def diss_drag(self) -> float:
        return self.dissipation.get("drag", 0.0)

    @property
    def diss_contact(self) -> float:
        return self.dissipation.get("contact", 0.0)

    @property
    def diss_dashpot(self) -> float:
        return self.dissipation.get("dashpot", 0.0)

    @property
    def contacts(self) -> int:
        return int(self.counts.get("contacts", 0))

    @property
    def sliding(self) -> int:
        return int(self.counts.get("sliding", 0))

    @property
    def max_overlap(self) -> float:
        return float(self.counts.get("max_overlap", 0.0))

    def book_unpaid(self, power: float) -> None:
        """Book energy the effects gained without work (explicit springs) as negative numerical
        dissipation, ``power`` per volume."""
        self.dissipation[NUMERICAL] = self.dissipation.get(NUMERICAL, 0.0) - power


def merge(records: list[Measurement], volume: float) -> tuple[dict, float, dict]:
    """Sum the effects' dissipations and energies (per volume); the counts are disjoint keys."""
    diss: dict[str, float] = {}
    counts: dict[str, float] = {}
    for r in records:
        for key, value in r.dissipation.items():
            diss[key] = diss.get(key, 0.0) + value / volume
        counts.update(r.counts)
    return diss, sum(r.elastic for r in records) / volume, counts


def average(a: Evaluation, b: Evaluation, vel: np.ndarray) -> Evaluation:
    """The midpoint step's evaluation: mean stresses, powers and rates; end-of-step counts and energy."""
    h = 0.5
    counts = {**b.counts, "max_overlap": max(a.max_overlap, b.max_overlap)} if "max_overlap" in b.counts else b.counts
    return Evaluation(
        vel=vel, stress_hydro=h * (a.stress_hydro + b.stress_hydro),
        stress_contact=h * (a.stress_contact + b.stress_contact),
        dissipation={k: h * (a.dissipation.get(k, 0.0) + b.dissipation.get(k, 0.0))
                     for k in {**a.dissipation, **b.dissipation}},
        elastic=b.elastic, counts=counts, vmax=max(a.vmax, b.vmax),
        iterations=a.iterations + b.iterations, rate_xy=h * (a.rate_xy + b.rate_xy),
        rate_zy=h * (a.rate_zy + b.rate_zy), motions=b.motions, sliding_energy=a.sliding_energy,
        passes=a.passes + b.passes)
