"""One-body Stokes drag relative to the background flow: ``6 pi a`` (translation), ``8 pi a^3`` (rotation)."""
from __future__ import annotations

import math

import numpy as np

from ..kernels.speeds import speed_stats
from .base import Effect, Frame, Measurement


class StokesDrag(Effect):
    """Diagonal drag, ``weight`` times the isolated-sphere values (eta = 1)."""

    name = "stokes_drag"

    def __init__(self, weight: float = 1.0):
        self.weight = float(weight)
        self._blocks = np.zeros((0, 0, 0))

    def diagonal(self, radii: np.ndarray, dof: int) -> np.ndarray:
        """Constant diagonal blocks (n, dof, dof)."""
        blocks = np.zeros((radii.shape[0], dof, dof))
        for a in range(3):
            blocks[:, a, a] = 6.0 * math.pi * self.weight * radii
        if dof == 6:
            for a in range(3, 6):
                blocks[:, a, a] = 8.0 * math.pi * self.weight * radii**3
        return blocks

    def assemble(self, f: Frame, dt: float) -> None:
        if self._blocks.shape != f.diag.shape:
            self._blocks = self.diagonal(f.radii, f.dof)
        f.diag += self._blocks

    def measure(self, f: Frame, vel: np.ndarray) -> Measurement:
        """Power dissipated by the drag, ``sum 6 pi a |U'|^2 + 8 pi a^3 |Omega'|^2``."""
        _, _, su, sw = speed_stats(vel, f.radii)
        d = 6.0 * math.pi * self.weight * su + 8.0 * math.pi * self.weight * sw
        return Measurement(dissipation={"drag": d})
