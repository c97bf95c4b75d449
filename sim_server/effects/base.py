"""The per-evaluation workspace shared by the effects (the engine owns and fills it)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Frame:
    """Geometry, linear system and measurements of one force evaluation.

    Arrays: ``pi, pj`` (m,) listed pairs; ``sep`` (m, 3) ``x_j - x_i``; ``dist`` (m,); ``gap`` (m,)
    dimensionless; ``diag`` (n, dof, dof), ``off`` (m, dof, dof), ``rhs`` (n * dof,) the system
    ``(R_drag + R_lub) U' = F_contact - R_lub U_inf`` for non-affine velocities ``U'``;
    ``stress_*`` (3, 3) pair-stresslet sums (not yet divided by the volume).
    """

    radii: np.ndarray
    dof: int
    pi: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    pj: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    sep: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    dist: np.ndarray = field(default_factory=lambda: np.empty(0))
    gap: np.ndarray = field(default_factory=lambda: np.empty(0))
    diag: np.ndarray | None = None
    off: np.ndarray | None = None
    rhs: np.ndarray | None = None
    rate_xy: float = 0.0
    rate_zy: float = 0.0
    stress_hydro: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    stress_contact: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    has_offdiagonal: bool = False

    @property
    def omega_inf(self) -> np.ndarray:
        """Background vorticity ``(rate_zy / 2, 0, -rate_xy / 2)``."""
        return np.array([0.5 * self.rate_zy, 0.0, -0.5 * self.rate_xy])

    def resize_pairs(self, pi: np.ndarray, pj: np.ndarray) -> None:
        m = pi.shape[0]
        self.pi, self.pj = pi, pj
        self.sep = np.zeros((m, 3))
        self.dist = np.zeros(m)
        self.gap = np.zeros(m)
        self.off = np.zeros((m, self.dof, self.dof)) if self.has_offdiagonal else None
