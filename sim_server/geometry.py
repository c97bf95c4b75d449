"""Periodic box with biaxial Lees-Edwards boundaries in y.

Conventions (docs/physics.md#units-and-conventions): x flow, y gradient, z cross (vorticity). The image of the box
above (y + Ly) is shifted by ``(shift_x, 0, shift_z) = (strain_xy * Ly mod Lx, 0, strain_zy * Ly mod Lz)``.
A particle leaving through the top (y >= Ly) re-enters at the bottom with x, z reduced by the shift;
its *non-affine* velocity is unchanged (the affine velocity jumps by ``(rate_xy Ly, 0, rate_zy Ly)``,
which is why the engine keeps only non-affine velocities as state).

Every kernel here has a numpy twin with the suffix ``_np`` used as reference in tests.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


def le_shift(box: np.ndarray, strain_xy: float, strain_zy: float) -> np.ndarray:
    """Lees-Edwards image shift ``(shift_x, shift_z)``, (2,) float64, length, each in [0, L)."""
    lx, ly, lz = box
    return np.array([np.mod(strain_xy * ly, lx), np.mod(strain_zy * ly, lz)], dtype=np.float64)


@njit(cache=True, inline="always")
def minimum_image(dx, dy, dz, lx, ly, lz, sx, sz):
    """Minimum-image separation for one pair under biaxial Lees-Edwards shift (sx, sz)."""
    k = np.floor(dy / ly + 0.5)
    dy -= k * ly
    dx -= k * sx
    dz -= k * sz
    dx -= lx * np.floor(dx / lx + 0.5)
    dz -= lz * np.floor(dz / lz + 0.5)
    return dx, dy, dz


def minimum_image_np(d: np.ndarray, box: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Numpy twin of :func:`minimum_image` for ``d`` of shape (m, 3)."""
    d = np.array(d, dtype=np.float64, copy=True)
    lx, ly, lz = box
    k = np.floor(d[:, 1] / ly + 0.5)
    d[:, 1] -= k * ly
    d[:, 0] -= k * shift[0]
    d[:, 2] -= k * shift[1]
    d[:, 0] -= lx * np.floor(d[:, 0] / lx + 0.5)
    d[:, 2] -= lz * np.floor(d[:, 2] / lz + 0.5)
    return d


@njit(inline="always")
def wrap_into_box(pos, lx, ly, lz, sx, sz):
    """Bring positions (n, 3) back into [0, L) in place, applying the Lees-Edwards shift (sx, sz) on y
    crossings. A coordinate that round-off leaves at L or below 0 is set to 0."""
    for i in range(pos.shape[0]):
        k = np.floor(pos[i, 1] / ly)
        if k != 0.0:
            pos[i, 1] -= k * ly
            pos[i, 0] -= k * sx
            pos[i, 2] -= k * sz
        pos[i, 0] -= lx * np.floor(pos[i, 0] / lx)
        pos[i, 2] -= lz * np.floor(pos[i, 2] / lz)
        if pos[i, 0] >= lx or pos[i, 0] < 0.0:
            pos[i, 0] = 0.0
        if pos[i, 1] >= ly or pos[i, 1] < 0.0:
            pos[i, 1] = 0.0
        if pos[i, 2] >= lz or pos[i, 2] < 0.0:
            pos[i, 2] = 0.0


@njit(cache=True)
def wrap_positions(pos, box, shift):
    """:func:`wrap_into_box` for a box (3,) and a Lees-Edwards shift (2,) (see :func:`le_shift`)."""
    wrap_into_box(pos, box[0], box[1], box[2], shift[0], shift[1])


def wrap_positions_np(pos: np.ndarray, box: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Numpy twin of :func:`wrap_positions` (returns a new array)."""
    p = np.array(pos, dtype=np.float64, copy=True)
    k = np.floor(p[:, 1] / box[1])
    p[:, 1] -= k * box[1]
    p[:, 0] -= k * shift[0]
    p[:, 2] -= k * shift[1]
    p[:, 0] -= box[0] * np.floor(p[:, 0] / box[0])
    p[:, 2] -= box[2] * np.floor(p[:, 2] / box[2])
    for c in range(3):
        p[(p[:, c] >= box[c]) | (p[:, c] < 0.0), c] = 0.0
    return p


@njit(parallel=True, cache=True)
def pair_geometry(pos, radii, box, shift, pi, pj, sep, dist, gap):
    """Fill, for the m listed pairs, the separation ``sep = x_j - x_i`` (m, 3) (minimum image),
    its length ``dist`` (m,) and the dimensionless gap ``gap = 2 (r - a_i - a_j) / (a_i + a_j)`` (m,)."""
    lx, ly, lz = box[0], box[1], box[2]
    sx, sz = shift[0], shift[1]
    for p in prange(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx, dy, dz = minimum_image(pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1], pos[j, 2] - pos[i, 2],
                                   lx, ly, lz, sx, sz)
        sep[p, 0] = dx
        sep[p, 1] = dy
        sep[p, 2] = dz
        r = np.sqrt(dx * dx + dy * dy + dz * dz)
        dist[p] = r
        asum = radii[i] + radii[j]
        gap[p] = 2.0 * (r - asum) / asum
