"""Per-particle sums and maxima of a velocity field, in one pass (numpy twin: :func:`speed_stats_np`).

For ``vel`` (n, dof), rows ``[U, Omega]`` (dof 6) or ``[U]`` (dof 3), and radii ``a`` (n,):
``(max |U_i|, max a_i |Omega_i|, sum a_i |U_i|^2, sum a_i^3 |Omega_i|^2)``, the rotational two 0
for dof 3. The step control takes the maxima, the Stokes drag's dissipation the sums.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def speed_stats(vel, radii):
    """The four numbers of the module docstring. A row's squares are summed ``(x^2 + z^2) + y^2``,
    the order numpy's ``einsum("ij,ij->i")`` took here, which the step control used before: its
    steps did not change."""
    u2max = w2max = su = sw = 0.0
    rotation = vel.shape[1] == 6
    for i in range(vel.shape[0]):
        a = radii[i]
        u2 = (vel[i, 0] * vel[i, 0] + vel[i, 2] * vel[i, 2]) + vel[i, 1] * vel[i, 1]
        u2max = max(u2max, u2)
        su += a * u2
        if rotation:
            w2 = (vel[i, 3] * vel[i, 3] + vel[i, 5] * vel[i, 5]) + vel[i, 4] * vel[i, 4]
            w2max = max(w2max, a * a * w2)
            sw += a * a * a * w2
    return math.sqrt(u2max), math.sqrt(w2max), su, sw


def speed_stats_np(vel: np.ndarray, radii: np.ndarray) -> tuple[float, float, float, float]:
    """Numpy twin of :func:`speed_stats`."""
    u2 = (vel[:, :3] ** 2).sum(axis=1)
    if vel.shape[1] != 6:
        return float(np.sqrt(u2.max())), 0.0, float((radii * u2).sum()), 0.0
    w2 = (vel[:, 3:] ** 2).sum(axis=1)
    return (float(np.sqrt(u2.max())), float(np.sqrt((radii**2 * w2).max())), float((radii * u2).sum()),
            float((radii**3 * w2).sum()))
