"""Pairwise lubrication (see :mod:`sim_server.kernels.lubrication` for the model)."""
from __future__ import annotations

import numpy as np

from ..kernels import lubrication as k
from .base import Frame


class Lubrication:
    """Leading-order Jeffrey-Onishi lubrication, ``model`` "full" or "squeeze" (X^A only).

    Parameters: ``delta`` regularisation of the gap (``1/h -> 1/(h + delta)``), ``cutoff`` the
    dimensionless gap beyond which the pair exerts nothing.
    """

    name = "lubrication"
    couples_particles = True

    def __init__(self, model: str = "full", delta: float = 1e-3, cutoff: float = 0.5):
        if model not in ("full", "squeeze"):
            raise ValueError(f"lubrication model must be 'full' or 'squeeze', got {model!r}")
        self.full = model == "full"
        self.model = model
        self.delta = float(delta)
        self.cutoff = float(cutoff)
        self._active = np.zeros(0, dtype=np.int8)
        self._force = np.zeros((0, 3))

    @property
    def active(self) -> np.ndarray:
        """(m,) int8, 1 for listed pairs inside the cut-off at the last assembly."""
        return self._active

    @property
    def reach(self) -> float:
        return 1.0 + 0.5 * self.cutoff

    def assemble(self, f: Frame) -> None:
        m = f.pi.shape[0]
        if self._active.shape[0] != m:
            self._active = np.zeros(m, dtype=np.int8)
            self._force = np.zeros((m, 3))
        k.assemble_lubrication(f.pi, f.pj, f.sep, f.dist, f.gap, f.radii, self.delta, self.cutoff, self.full,
                               f.dof, f.rate_xy, f.rate_zy, f.diag, f.off, f.rhs, self._active)

    def measure(self, f: Frame, vel: np.ndarray) -> float:
        """Add the hydrodynamic pair stresslets to ``f.stress_hydro``; return the dissipated power."""
        return k.lubrication_forces(f.pi, f.pj, f.sep, f.dist, f.gap, f.radii, self.delta, self.cutoff,
                                    self.full, f.dof, f.rate_xy, f.rate_zy, vel, f.stress_hydro, self._force)
