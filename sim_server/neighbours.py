"""Neighbour search: a cell list that honours the biaxial Lees-Edwards shift, linear in N.

A pair (i, j) is listed when ``r_ij < (a_i + a_j) * reach + skin`` with ``reach = 1 + h_cut / 2``
(``h_cut`` the dimensionless interaction range, e.g. the lubrication cut-off). The list is a Verlet
list: it stays valid while no pair can have closed the skin, which :class:`PairList` tracks from the
non-affine displacements and the accumulated strain (the affine relative motion of a pair is at most
``|d strain| * r``).

Listed pairs are sorted by ``(i, j)`` with ``i < j``, so per-pair state (tangential springs) can be
carried across rebuilds by a sorted look-up, and the order — hence every sum — is deterministic.
The cell list itself (:func:`bin_by_cell`) is shared with the packing (:mod:`sim_server.packing_overlap`).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .geometry import minimum_image, minimum_image_np


@njit(cache=True, inline="always")
def cell_coordinate(x, cells_per_length, ncell):
    """Cell index along one axis of a coordinate in ``[0, L)``: ``floor(x ncell / L)``, clamped to the box."""
    return min(max(int(x * cells_per_length), 0), ncell - 1)


@njit(cache=True, inline="always")
def _cell(pos, i, cx_per_l, cy_per_l, cz_per_l, nx, ny, nz):
    """Cell ``(cx ny + cy) nz + cz`` of particle ``i``."""
    return ((cell_coordinate(pos[i, 0], cx_per_l, nx) * ny + cell_coordinate(pos[i, 1], cy_per_l, ny)) * nz
            + cell_coordinate(pos[i, 2], cz_per_l, nz))


@njit(cache=True)
def bin_by_cell(pos, cx_per_l, cy_per_l, cz_per_l, nx, ny, nz, cell_start, order):
    """The cell list: counting-sort the particles by cell, filling caller-owned arrays.

    Cell ``c = (cx ny + cy) nz + cz`` (``cx = floor(x nx / Lx)``, see :func:`cell_coordinate`) holds
    the particles ``order[cell_start[c]:cell_start[c + 1]]`` in ascending index; ``cell_start`` has
    ``nx ny nz + 1`` entries, ``order`` ``n``. Positions must lie in ``[0, L)``
    (:func:`sim_server.geometry.wrap_positions`). Shared by the engine's pair search and the packing.
    """
    ncells = nx * ny * nz
    for c in range(ncells + 1):
        cell_start[c] = 0
    for i in range(pos.shape[0]):
        cell_start[_cell(pos, i, cx_per_l, cy_per_l, cz_per_l, nx, ny, nz) + 1] += 1
    for c in range(ncells):
        cell_start[c + 1] += cell_start[c]
    for i in range(pos.shape[0]):
        c = _cell(pos, i, cx_per_l, cy_per_l, cz_per_l, nx, ny, nz)
        order[cell_start[c]] = i
        cell_start[c] += 1
    for c in range(ncells, 0, -1):
        cell_start[c] = cell_start[c - 1]
    cell_start[0] = 0


@njit(cache=True)
def _cell_pairs(pos, radii, box, shift, reach, skin, ncell, out_i, out_j):
    """Fill out_i/out_j with listed pairs (unordered); return the total count (may exceed capacity)."""
    n = pos.shape[0]
    lx, ly, lz = box[0], box[1], box[2]
    sx, sz = shift[0], shift[1]
    nx, ny, nz = ncell[0], ncell[1], ncell[2]
    inv_x, inv_y, inv_z = nx / lx, ny / ly, nz / lz
    cell_start = np.empty(nx * ny * nz + 1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    bin_by_cell(pos, inv_x, inv_y, inv_z, nx, ny, nz, cell_start, order)
    cap = out_i.shape[0]
    count = 0
    for i in range(n):
        cx = cell_coordinate(pos[i, 0], inv_x, nx)
        cy = cell_coordinate(pos[i, 1], inv_y, ny)
        cz = cell_coordinate(pos[i, 2], inv_z, nz)
        for dy in range(-1, 2):
            jy = cy + dy
            bx, bz = cx, cz
            if jy >= ny or jy < 0:
                # Neighbour row is an image across the Lees-Edwards boundary: look where i sits
                # in the unshifted coordinates of that image.
                sign = 1.0 if jy >= ny else -1.0
                jy = jy - ny if jy >= ny else jy + ny
                xs = pos[i, 0] - sign * sx
                zs = pos[i, 2] - sign * sz
                xs -= lx * np.floor(xs / lx)
                zs -= lz * np.floor(zs / lz)
                bx = cell_coordinate(xs, inv_x, nx)
                bz = cell_coordinate(zs, inv_z, nz)
            for dx in range(-1, 2):
                jx = (bx + dx) % nx
                for dz in range(-1, 2):
                    jz = (bz + dz) % nz
                    c = (jx * ny + jy) * nz + jz
                    for b in range(cell_start[c], cell_start[c + 1]):
                        j = order[b]
                        if j > i:
                            ddx, ddy, ddz = minimum_image(pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1],
                                                          pos[j, 2] - pos[i, 2], lx, ly, lz, sx, sz)
                            rc = (radii[i] + radii[j]) * reach + skin
                            if ddx * ddx + ddy * ddy + ddz * ddz < rc * rc:
                                if count < cap:
                                    out_i[count] = i
                                    out_j[count] = j
                                count += 1
    return count


@njit(cache=True)
def _all_pairs(pos, radii, box, shift, reach, skin, out_i, out_j):
    """O(n^2) search for boxes too small for three cells per side."""
    n = pos.shape[0]
    cap = out_i.shape[0]
    count = 0
    for i in range(n):
        for j in range(i + 1, n):
            ddx, ddy, ddz = minimum_image(pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1], pos[j, 2] - pos[i, 2],
                                          box[0], box[1], box[2], shift[0], shift[1])
            rc = (radii[i] + radii[j]) * reach + skin
            if ddx * ddx + ddy * ddy + ddz * ddz < rc * rc:
                if count < cap:
                    out_i[count] = i
                    out_j[count] = j
                count += 1
    return count


def find_pairs(pos, radii, box, shift, reach: float, skin: float, capacity: int | None = None):
    """All pairs with ``r_ij < (a_i + a_j) reach + skin``, sorted by (i, j), as two int64 arrays.

    Uses the cell list when every side holds at least three cells, else all pairs. Grows its
    buffer and searches again when the kernel reports overflow.
    """
    n = pos.shape[0]
    cell = 2.0 * radii.max() * reach + skin
    ncell = np.floor(box / cell).astype(np.int64)
    cap = capacity or max(16, 24 * n)
    while True:
        out_i = np.empty(cap, dtype=np.int64)
        out_j = np.empty(cap, dtype=np.int64)
        if ncell.min() >= 3:
            count = _cell_pairs(pos, radii, box, shift, reach, skin, ncell, out_i, out_j)
        else:
            count = _all_pairs(pos, radii, box, shift, reach, skin, out_i, out_j)
        if count <= cap:
            break
        cap = int(count * 1.25) + 16
    pi, pj = out_i[:count], out_j[:count]
    order = np.argsort(pi * n + pj, kind="stable")
    return np.ascontiguousarray(pi[order]), np.ascontiguousarray(pj[order])


def find_pairs_np(pos, radii, box, shift, reach: float, skin: float):
    """Numpy twin of :func:`find_pairs` (all pairs, brute force)."""
    n = pos.shape[0]
    ii, jj = np.triu_indices(n, k=1)
    d = minimum_image_np(pos[jj] - pos[ii], box, shift)
    rc = (radii[ii] + radii[jj]) * reach + skin
    keep = np.einsum("ij,ij->i", d, d) < rc * rc
    return ii[keep].astype(np.int64), jj[keep].astype(np.int64)


class PairList:
    """Verlet pair list with a skin, rebuilt only when a pair could have crossed into range.

    Parameters
    ----------
    reach : float
        ``1 + h_cut / 2``: pairs interact when ``r < (a_i + a_j) * reach``.
    skin : float, length
        Extra listed distance; larger means rarer rebuilds and more listed pairs.
    """

    def __init__(self, reach: float, skin: float = 0.3):
        self.reach = float(reach)
        self.skin = float(skin)
        self.pi = np.empty(0, dtype=np.int64)
        self.pj = np.empty(0, dtype=np.int64)
        self._drift = np.inf  # forces a build on first use
        self.builds = 0

    def needs_rebuild(self) -> bool:
        return self._drift >= self.skin

    def build(self, pos, radii, box, shift) -> None:
        self.pi, self.pj = find_pairs(pos, radii, box, shift, self.reach, self.skin)
        self._rmax = 2.0 * float(radii.max()) * self.reach + self.skin
        self._drift = 0.0
        self.builds += 1

    def advance(self, max_nonaffine_disp: float, strain_path: float) -> None:
        """Account for one step: the largest non-affine displacement and ``|d strain_xy| + |d strain_zy|``."""
        self._drift += 2.0 * max_nonaffine_disp + strain_path * self._rmax

    def keys(self, n: int) -> np.ndarray:
        """Sorted int64 keys ``i * n + j`` of the listed pairs."""
        return self.pi * n + self.pj


def carry_pair_state(old_keys: np.ndarray, old_state: np.ndarray, new_keys: np.ndarray) -> np.ndarray:
    """Per-pair state rows for ``new_keys`` taken from ``old_state`` where the pair was listed, else 0."""
    new_state = np.zeros((new_keys.shape[0],) + old_state.shape[1:], dtype=old_state.dtype)
    if old_keys.size == 0 or new_keys.size == 0:
        return new_state
    loc = np.searchsorted(old_keys, new_keys)
    loc_clipped = np.minimum(loc, old_keys.size - 1)
    found = old_keys[loc_clipped] == new_keys
    new_state[found] = old_state[loc_clipped[found]]
    return new_state
