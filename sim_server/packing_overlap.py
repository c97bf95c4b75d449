"""Overlap energy of soft spheres in a periodic cube: kernels and the public check.

Part of :mod:`sim_server.packing` (which re-exports :func:`max_overlap`).

Units and conventions
---------------------
Lengths are in units of the small-particle radius ``a = 1`` (any common
unit works: the kernels only compare lengths).  The box is a periodic cube
of edge ``L`` (``box_length``); positions handed to the compiled kernels lie
in ``[0, L)`` (:func:`sim_server.geometry.wrap_into_box` puts them there).  Pairs interact
through the harmonic soft-sphere energy::

    U = sum_{i<j} (1/2) max(0, a_i + a_j - r_ij)**2

with unit stiffness; forces are ``F_i = -dU/dr_i`` and the overlap of a pair
is ``delta = a_i + a_j - r_ij`` (minimum image).

:func:`_overlap_forces` is the compiled kernel (numba, cell list of at least
3 cells per side with cost linear in n, falling back to all pairs in small
boxes, where every periodic image of a pair is summed when a pair can touch
through more than one, ``4 max(radii) >= L``); :func:`_overlap_forces_numpy`
is its plain-numpy all-pairs twin used to test it.  Kernels fill
caller-owned arrays, do not allocate, never raise (``error_model="numpy"``)
and never draw random numbers; they run serially, so results are
bit-reproducible.  :func:`max_overlap` is the checked public wrapper.

Shared with the engine: the minimum image and the wrap (:mod:`sim_server.geometry`, with no
Lees-Edwards shift) and the cell list (:func:`sim_server.neighbours.bin_by_cell`). Its own: the
walk over the cell list (each cell with 13 of its 26 neighbours, summing forces as it goes), whose
fixed order makes every packing bit-reproducible; the engine's pair search instead lists the pairs
of a sheared box and sorts them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .geometry import minimum_image, minimum_image_np, wrap_into_box
from .neighbours import bin_by_cell

__all__ = ["max_overlap"]


# --------------------------------------------------------------------------- #
# kernels
# --------------------------------------------------------------------------- #


def _cells_per_side(box_length: float, cutoff: float, n: int) -> int:
    """Cell-list cells per side (>= 3) for a cube, or 0 for all pairs.

    Cells are at least ``cutoff`` wide; with 3 or more per side the 27
    neighbour cells of any cell are distinct and contain every pair within
    ``cutoff`` (which is then < L/2, so the minimum image is unique).  The
    number of cells is capped near ``n`` (wider cells stay correct), so the
    scratch stays O(n) even for tiny radii in a big box.
    """
    m = int(math.floor(box_length / cutoff))
    m = min(m, max(3, int(round((2.0 * n) ** (1.0 / 3.0)))))
    if m < 3:
        return 0
    # Guard against float rounding making the cells a hair narrower than the cutoff.
    while m >= 3 and box_length / m < cutoff:
        m -= 1
    return m if m >= 3 else 0


@njit(cache=True, error_model="numpy")
def _pair_images(pos, radii, box_length, i, j, forces):
    """Like :func:`_pair` but over the 27 images around the minimum image.

    Returns ``(energy, max_delta)`` of the pair (``max_delta`` is that of the
    nearest image, ``0.0`` if no image overlaps).
    """
    dx0, dy0, dz0 = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1], pos[i, 2] - pos[j, 2],
                                  box_length, box_length, box_length, 0.0, 0.0)
    energy = 0.0
    max_delta = 0.0
    for sx in range(-1, 2):
        dx = dx0 + sx * box_length
        for sy in range(-1, 2):
            dy = dy0 + sy * box_length
            for sz in range(-1, 2):
                delta = _pair(pos, radii, i, j, dx, dy, dz0 + sz * box_length, forces)
                if delta > 0.0:
                    energy += 0.5 * delta * delta
                    if delta > max_delta:
                        max_delta = delta
    return energy, max_delta


@njit(cache=True, error_model="numpy")
def _pair(pos, radii, i, j, dx, dy, dz, forces):
    """Harmonic force of pair (i, j) at separation ``d = r_i - r_j`` (an image).

    Adds the force to ``forces[i]`` and its opposite to ``forces[j]`` when
    the spheres overlap; returns the overlap ``a_i + a_j - |d|`` (``<= 0``,
    namely ``-1.0``, when they do not).
    """
    contact = radii[i] + radii[j]
    r2 = dx * dx + dy * dy + dz * dz
    if r2 >= contact * contact:
        return -1.0
    r = math.sqrt(r2)
    delta = contact - r
    if r > 0.0:
        f = delta / r
        fx = f * dx
        fy = f * dy
        fz = f * dz
        forces[i, 0] += fx
        forces[i, 1] += fy
        forces[i, 2] += fz
        forces[j, 0] -= fx
        forces[j, 1] -= fy
        forces[j, 2] -= fz
    return delta


@njit(cache=True, error_model="numpy")
def _overlap_forces(pos, radii, box_length, ncell, cell_start, order, forces):
    """Harmonic soft-sphere forces, energy and largest overlap on a periodic cube.

    Parameters
    ----------
    pos : float64 array, shape (n, 3)
        Positions, every coordinate in ``[0, box_length)``.
    radii : float64 array, shape (n,)
        Interaction radii (same length unit), ``2 max(radii) <= box_length``.
    box_length : float
        Cube edge ``L``.
    ncell : int
        Cells per side of the cell list, ``>= 3`` with ``L / ncell`` at least
        ``2 max(radii)`` (see :func:`_cells_per_side`); ``0`` (or anything
        below 3) means all pairs.
    cell_start : int64 array, shape (>= ncell**3 + 1,)
        Scratch: start of each cell in ``order``.
    order : int64 array, shape (n,)
        Scratch: particle indices sorted by cell.
    forces : float64 array, shape (n, 3)
        Output, overwritten: ``F_i = -dU/dr_i`` with
        ``U = sum_{i<j} sum_images (1/2) max(0, a_i + a_j - r_ij)^2``.

    Returns
    -------
    energy : float
        ``U``.
    max_delta : float
        Largest overlap ``a_i + a_j - r_ij`` (minimum image) over pairs,
        ``0.0`` if none.

    Notes
    -----
    Cell list: particles are counting-sorted by cell, and every pair of
    cells is visited once (the cell itself plus 13 of its 26 neighbours);
    with at least 3 cells per side each neighbour is a distinct cell and the
    periodic image of a neighbour is fixed by whether its index wrapped, so
    no per-pair rounding is needed.  Cost O(n).  In boxes too small for 3
    cells all pairs are visited, and when a pair can touch through more
    than one image (``4 max(radii) >= L``) all 27 images around the minimum
    image are summed, so the energy stays a smooth function of positions.
    """
    n = pos.shape[0]
    for i in range(n):
        forces[i, 0] = 0.0
        forces[i, 1] = 0.0
        forces[i, 2] = 0.0
    energy = 0.0
    max_delta = 0.0
    if ncell < 3:
        rmax = 0.0
        for i in range(n):
            if radii[i] > rmax:
                rmax = radii[i]
        if 4.0 * rmax >= box_length:
            for i in range(n):
                for j in range(i + 1, n):
                    e, d = _pair_images(pos, radii, box_length, i, j, forces)
                    energy += e
                    if d > max_delta:
                        max_delta = d
        else:
            for i in range(n):
                for j in range(i + 1, n):
                    dx, dy, dz = minimum_image(pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1],
                                               pos[i, 2] - pos[j, 2], box_length, box_length, box_length,
                                               0.0, 0.0)
                    d = _pair(pos, radii, i, j, dx, dy, dz, forces)
                    if d > 0.0:
                        energy += 0.5 * d * d
                        if d > max_delta:
                            max_delta = d
        return energy, max_delta

    m = ncell
    inv = m / box_length
    bin_by_cell(pos, inv, inv, inv, m, m, m, cell_start, order)
    for cx in range(m):
        for cy in range(m):
            for cz in range(m):
                c = (cx * m + cy) * m + cz
                s0 = cell_start[c]
                e0 = cell_start[c + 1]
                if s0 == e0:
                    continue
                # pairs inside the cell
                for a in range(s0, e0):
                    i = order[a]
                    for b in range(a + 1, e0):
                        j = order[b]
                        d = _pair(
                            pos, radii, i, j,
                            pos[i, 0] - pos[j, 0], pos[i, 1] - pos[j, 1],
                            pos[i, 2] - pos[j, 2], forces,
                        )  # fmt: skip
                        if d > 0.0:
                            energy += 0.5 * d * d
                            if d > max_delta:
                                max_delta = d
                # pairs with 13 of the 26 neighbour cells (the other 13 see this one)
                for ox in range(0, 2):
                    nx = cx + ox
                    shx = 0.0
                    if nx >= m:
                        nx -= m
                        shx = -box_length
                    for oy in range(-1, 2):
                        if ox == 0 and oy < 0:
                            continue
                        ny = cy + oy
                        shy = 0.0
                        if ny < 0:
                            ny += m
                            shy = box_length
                        elif ny >= m:
                            ny -= m
                            shy = -box_length
                        for oz in range(-1, 2):
                            if ox == 0 and oy == 0 and oz <= 0:
                                continue
                            nz = cz + oz
                            shz = 0.0
                            if nz < 0:
                                nz += m
                                shz = box_length
                            elif nz >= m:
                                nz -= m
                                shz = -box_length
                            c1 = (nx * m + ny) * m + nz
                            s1 = cell_start[c1]
                            e1 = cell_start[c1 + 1]
                            for a in range(s0, e0):
                                i = order[a]
                                xi = pos[i, 0] + shx
                                yi = pos[i, 1] + shy
                                zi = pos[i, 2] + shz
                                for b in range(s1, e1):
                                    j = order[b]
                                    d = _pair(
                                        pos, radii, i, j,
                                        xi - pos[j, 0], yi - pos[j, 1], zi - pos[j, 2],
                                        forces,
                                    )  # fmt: skip
                                    if d > 0.0:
                                        energy += 0.5 * d * d
                                        if d > max_delta:
                                            max_delta = d
    return energy, max_delta


def _overlap_forces_numpy(
    pos: np.ndarray, radii: np.ndarray, box_length: float
) -> tuple[np.ndarray, float, float]:
    """All-pairs numpy twin of :func:`_overlap_forces` (O(n^2) memory and time).

    Sums every pair ``i < j`` over the 27 periodic images around its minimum
    image, which is what the kernel computes (in boxes wider than four times
    the largest radius only the minimum image can overlap).

    Parameters
    ----------
    pos : numpy.ndarray, shape (n, 3)
        Positions (any real values; minimum image is applied).
    radii : numpy.ndarray, shape (n,)
        Interaction radii, with ``2 max(radii) <= box_length``.
    box_length : float
        Cube edge ``L``.

    Returns
    -------
    forces : numpy.ndarray, shape (n, 3)
        ``-dU/dr_i``.
    energy : float
        ``U = sum_{i<j} sum_images (1/2) max(0, a_i + a_j - r_ij)^2``.
    max_delta : float
        Largest overlap ``a_i + a_j - r_ij`` (nearest image), ``0.0`` if none.
    """
    pos = np.asarray(pos, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    n = pos.shape[0]
    forces = np.zeros((n, 3), dtype=np.float64)
    cube = np.full(3, float(box_length))
    d0 = minimum_image_np((pos[:, None, :] - pos[None, :, :]).reshape(-1, 3), cube, np.zeros(2)).reshape(n, n, 3)
    contact = radii[:, None] + radii[None, :]
    upper = np.triu(np.ones((n, n), dtype=bool), k=1)
    energy = 0.0
    max_delta = 0.0
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            for sz in (-1, 0, 1):
                d = d0 + box_length * np.array([sx, sy, sz], dtype=np.float64)
                r = np.sqrt(np.sum(d * d, axis=-1))
                delta = contact - r
                hit = upper & (delta > 0.0)
                if not hit.any():
                    continue
                energy += float(0.5 * np.sum(delta[hit] ** 2))
                max_delta = max(max_delta, float(delta[hit].max()))
                with np.errstate(divide="ignore", invalid="ignore"):
                    f = np.where(hit & (r > 0.0), delta / r, 0.0)
                fij = f[:, :, None] * d  # force on i from j, pairs i < j only
                forces += fij.sum(axis=1)
                forces -= fij.sum(axis=0)
    return forces, energy, max_delta


# --------------------------------------------------------------------------- #
# public check
# --------------------------------------------------------------------------- #


def _check_configuration(positions, radii, box) -> tuple[np.ndarray, np.ndarray, float]:
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise ValueError(f"positions must have shape (n, 3), got {positions.shape}")
    n = positions.shape[0]
    if radii.shape != (n,):
        raise ValueError(f"radii must have shape ({n},), got {radii.shape}")
    if box.shape != (3,):
        raise ValueError(f"box must have shape (3,), got {box.shape}")
    if not (np.all(np.isfinite(box)) and np.all(box > 0.0)):
        raise ValueError(f"box must be positive and finite, got {box}")
    if not (box[0] == box[1] == box[2]):
        raise ValueError(f"box must be a cube (equal edges), got {box}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions must be finite")
    if n and not (np.all(np.isfinite(radii)) and np.all(radii > 0.0)):
        raise ValueError("radii must be positive and finite")
    return positions, radii, float(box[0])


def max_overlap(positions: np.ndarray, radii: np.ndarray, box: np.ndarray) -> float:
    """Largest pair overlap in a periodic cube, relative to the small radius.

    Parameters
    ----------
    positions : array_like, shape (n, 3)
        Sphere centres (any real values; they are wrapped into the box).
    radii : array_like, shape (n,)
        Sphere radii, same length unit as ``positions``.
    box : array_like, shape (3,)
        Cube edges ``(L, L, L)``; must be equal.

    Returns
    -------
    float
        ``max over pairs i<j of (a_i + a_j - r_ij) / a_small``, where
        ``r_ij`` is the plain minimum-image distance and
        ``a_small = min(radii)`` (``1`` for packings made here); ``0.0``
        if no pair overlaps or ``n < 2``.  Self-images are not considered.

    Raises
    ------
    ValueError
        On inconsistent shapes, a non-cubic box, or non-finite input.
    """
    positions, radii, box_length = _check_configuration(positions, radii, box)
    n = positions.shape[0]
    if n < 2:
        return 0.0
    pos = np.ascontiguousarray(positions, dtype=np.float64).copy()
    rad = np.ascontiguousarray(radii, dtype=np.float64)
    wrap_into_box(pos, box_length, box_length, box_length, 0.0, 0.0)
    ncell = _cells_per_side(box_length, 2.0 * float(rad.max()), n)
    cell_start = np.empty(max(ncell, 1) ** 3 + 1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    forces = np.empty((n, 3), dtype=np.float64)
    _, max_delta = _overlap_forces(pos, rad, box_length, ncell, cell_start, order, forces)
    return float(max_delta) / float(rad.min())
