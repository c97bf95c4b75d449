"""Pairwise lubrication (see :mod:`sim_server.kernels.lubrication` for the model)."""
from __future__ import annotations

import numpy as np

from ..kernels import lubrication as k
from ..kernels.modes import assemble_modes, mode_forces
from .base import Frame


class Lubrication:
    """Leading-order Jeffrey-Onishi lubrication, ``model`` "full" or "squeeze" (X^A only).

    Parameters: ``delta`` regularisation of the gap (``1/h -> 1/(h + delta)``), ``cutoff`` the
    dimensionless gap beyond which the pair exerts nothing.
    """

    name = "lubrication"

    def __init__(self, model: str = "full", delta: float = 1e-3, cutoff: float = 0.5):
        if model not in ("full", "squeeze"):
            raise ValueError(f"lubrication model must be 'full' or 'squeeze', got {model!r}")
        self.full = model == "full"
        self.model = model
        self.delta = float(delta)
        self.cutoff = float(cutoff)
        self.active = np.zeros(0, dtype=np.int8)  # (m,) 1 for pairs inside the cut-off
        self._coef = np.zeros((0, 5))
        self._force = np.zeros((0, 3))

    @property
    def reach(self) -> float:
        """Interaction range in units of ``a_i + a_j``."""
        return 1.0 + 0.5 * self.cutoff

    def assemble(self, f: Frame) -> None:
        m = f.pi.shape[0]
        if self.active.shape[0] != m:
            self.active = np.zeros(m, dtype=np.int8)
            self._coef = np.zeros((m, 5))
            self._force = np.zeros((m, 3))
        k.lubrication_coefficients(f.pi, f.pj, f.dist, f.gap, f.radii, self.delta, self.cutoff, self.full,
                                   self._coef, self.active)
        assemble_modes(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy, f.diag, f.off, f.rhs)

    def measure(self, f: Frame, vel: np.ndarray) -> float:
        """Add the hydrodynamic pair stresslets to ``f.stress_hydro``; return the dissipated power."""
        self._force[:] = 0.0
        return mode_forces(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy, vel,
                           f.stress_hydro, self._force)
