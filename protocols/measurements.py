"""Measurement definitions shared by the engine's output, sweeps and the validation report.

Everything here is a plain function of arrays (numpy and the standard library only), so the same
definitions serve a live run, a table written by ``shearloop sweep`` and the unit tests. The
definitions follow Ness, Mari & Cates (2018) and ``docs/physics.md#measurements``.

Units: lengths in the small radius ``a``; time in ``1/rate_ref``; stress in ``eta * rate_ref``;
power per volume in ``eta * rate_ref**2``; work per volume and unit strain in ``eta * rate_ref``.

Inputs called *windows* are the sample windows of :func:`sim_server.simulation.run_windows`: one
value per window, each a time average over that window, with the window's ``duration``.

Error bars
----------
Time series from a sheared suspension are correlated. Every mean here comes with the standard error
of the mean from contiguous block averages: the series is cut into blocks, the estimator is
evaluated per block, and ``sem = std(block values, ddof=1) / sqrt(blocks)``. With ``blocks=5``
(the default) that is one fixed blocking; ``blocks="auto"`` takes the largest SEM over the
blockings into 4 to 10 blocks (the plateau idea of Flyvbjerg & Petersen, J. Chem. Phys. 91, 461
(1989), made conservative), which also captures correlations spanning a few blocks. Either is
honest only when a block is longer than the correlation strain of the stress (0.1-1 strain units
in dense suspensions); for shorter runs it underestimates the error, which is stated wherever it
matters (the validation report). Fewer than ``2 * blocks`` (auto: 8) samples give ``sem = nan``.

Contents
--------
``block_average``           weighted mean and block SEM of a series
``block_ratio``             ratio of sums (sum num / sum den) and block SEM: time-integral estimators
``window_viscosity``        eta_r = integral(sigma_xy dt) / integral(rate_xy dt) over windows
``primary_phase_viscosity`` eta_r over primary-shear steps only (AO); per-step inputs
``dissipation_per_strain``  W, W_xy, W_zy = integral(P dt) / (strain_xy(T) - strain_xy(0))
``minimum_image``           Lees-Edwards minimum image (numpy twin of sim_server.geometry's)
``pair_gaps``               dimensionless gaps of all pairs (minimum image)
``neighbour_count``         G(h): mean number of neighbours within gap h (cumulative, per particle)
``cycle_displacements``     true net displacements between two snapshots (periodic + LE unwrapping)
``irreversible_fraction``   fraction of particles whose net cycle displacement exceeds thr * a_i
``sliding_fraction``        sliding contacts / contacts
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = [
    "DEFAULT_BLOCKS",
    "IRREVERSIBILITY_THRESHOLD",
    "block_average",
    "block_ratio",
    "window_viscosity",
    "primary_phase_viscosity",
    "dissipation_per_strain",
    "minimum_image",
    "pair_gaps",
    "neighbour_count",
    "cycle_displacements",
    "irreversible_fraction",
    "sliding_fraction",
]

#: Number of contiguous blocks used for error bars.
DEFAULT_BLOCKS = 5
#: Paper's threshold on the net displacement over one cycle, in units of the particle's radius.
IRREVERSIBILITY_THRESHOLD = 1e-5


def _as_1d(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"{name}: expected a 1-d series, got shape {a.shape}")
    return a


# ---------------------------------------------------------------------------------------------
# averages with error bars
# ---------------------------------------------------------------------------------------------

def block_average(values, weights=None, blocks: int | str = DEFAULT_BLOCKS) -> tuple[float, float]:
    """Weighted mean of a series and its block standard error.

    Parameters
    ----------
    values : (m,) float64
    weights : (m,) float64, optional (e.g. window durations); default equal weights
    blocks : int, number of contiguous blocks for the error bar

    Returns
    -------
    (mean, sem) : floats; ``sem`` is NaN when ``m < 2 * blocks``. Non-finite values are dropped
    (with their weights) before averaging.
    """
    v = _as_1d(values, "values")
    w = np.ones_like(v) if weights is None else _as_1d(weights, "weights")
    if w.shape != v.shape:
        raise ValueError(f"weights: shape {w.shape} does not match values {v.shape}")
    ok = np.isfinite(v) & np.isfinite(w)
    return block_ratio(v[ok] * w[ok], w[ok], blocks)


def block_ratio(num, den, blocks: int | str = DEFAULT_BLOCKS) -> tuple[float, float]:
    """``sum(num) / sum(den)`` and its block standard error.

    The natural estimator of a time-integral ratio such as a viscosity
    ``integral(sigma dt) / integral(rate dt)`` from per-window integrals ``num`` and ``den``.

    Parameters
    ----------
    num, den : (m,) float64, per-window integrals (same units as the ratio times den's)
    blocks : int, or ``"auto"`` (largest SEM over 4 to 10 blocks)

    Returns
    -------
    (ratio, sem) : floats; ratio NaN when ``sum(den) == 0`` or nothing is finite; ``sem`` NaN when
    fewer than ``2 * blocks`` usable windows (or a block has ``sum(den) == 0``).
    """
    n_ = _as_1d(num, "num")
    d_ = _as_1d(den, "den")
    if n_.shape != d_.shape:
        raise ValueError(f"num and den differ in shape: {n_.shape} vs {d_.shape}")
    ok = np.isfinite(n_) & np.isfinite(d_)
    n_, d_ = n_[ok], d_[ok]
    total = float(d_.sum())
    if n_.size == 0 or total == 0.0:
        return math.nan, math.nan
    ratio = float(n_.sum()) / total
    if blocks == "auto":
        sems = [_block_sem(n_, d_, b) for b in range(4, 11) if n_.size >= 2 * b]
        sems = [x for x in sems if math.isfinite(x)]
        return ratio, (max(sems) if sems else math.nan)
    return ratio, _block_sem(n_, d_, int(blocks))


def _block_sem(n_: np.ndarray, d_: np.ndarray, blocks: int) -> float:
    if blocks < 2 or n_.size < 2 * blocks:
        return math.nan
    vals = []
    for nb, db in zip(np.array_split(n_, blocks), np.array_split(d_, blocks)):
        s = float(db.sum())
        if s == 0.0:
            return math.nan
        vals.append(float(nb.sum()) / s)
    return float(np.std(vals, ddof=1) / math.sqrt(blocks))


def window_viscosity(sigma_xy, rate_xy, duration, blocks: int | str = DEFAULT_BLOCKS) -> tuple[float, float]:
    """Relative viscosity over windows: ``integral(sigma_xy dt) / integral(rate_xy dt)``.

    Parameters
    ----------
    sigma_xy : (m,) float64, window-mean shear stress (solvent included), eta rate_ref
        (or one of its parts, to get that part's share of eta_r)
    rate_xy : (m,) float64, window-mean primary rate, rate_ref
    duration : (m,) float64, window lengths, 1/rate_ref

    Returns
    -------
    (eta_r, sem), dimensionless (units of the solvent viscosity).
    """
    s, r, t = _as_1d(sigma_xy, "sigma_xy"), _as_1d(rate_xy, "rate_xy"), _as_1d(duration, "duration")
    return block_ratio(s * t, r * t, blocks)


def primary_phase_viscosity(sigma_xy, rate_xy, dt, blocks: int | str = DEFAULT_BLOCKS) -> tuple[float, float]:
    """AO viscosity: ``eta_r = sigma_xy / rate_xy`` during the primary-shear phases only.

    Per-step (or per-interval) inputs; the steps with ``rate_xy == 0`` (the oscillatory phases of
    AO) are left out, and the rest are combined as ``sum(sigma_xy dt) / sum(rate_xy dt)`` (the time
    mean of sigma_xy over the primary phases divided by the primary rate, when that is constant).

    Parameters
    ----------
    sigma_xy : (m,) float64, eta rate_ref (solvent included)
    rate_xy : (m,) float64, rate_ref
    dt : (m,) float64, 1/rate_ref

    Returns
    -------
    (eta_r, sem) over the primary steps (blocks cut over the primary steps in time order).
    """
    s, r, t = _as_1d(sigma_xy, "sigma_xy"), _as_1d(rate_xy, "rate_xy"), _as_1d(dt, "dt")
    keep = r != 0.0
    return block_ratio((s * t)[keep], (r * t)[keep], blocks)


def dissipation_per_strain(power_xy, power_zy, duration, d_strain_xy,
                           blocks: int | str = DEFAULT_BLOCKS) -> dict[str, float]:
    """Work per unit volume and unit primary strain, ``W = integral(P dt) / (strain_xy(T) - strain_xy(0))``.

    Parameters
    ----------
    power_xy, power_zy : (m,) float64, window means of ``sigma_xy rate_xy`` and ``sigma_zy rate_zy``
        (solvent included), eta rate_ref^2
    duration : (m,) float64, window lengths, 1/rate_ref
    d_strain_xy : (m,) float64, primary strain accumulated in each window

    Returns
    -------
    dict with ``W``, ``W_xy``, ``W_zy`` (eta rate_ref) and their block SEMs ``W_sem``, ``W_xy_sem``,
    ``W_zy_sem``. In steady shear ``W = eta_r`` (so ``W_SS = eta_r^SS``).
    """
    pxy, pzy = _as_1d(power_xy, "power_xy"), _as_1d(power_zy, "power_zy")
    t, ds = _as_1d(duration, "duration"), _as_1d(d_strain_xy, "d_strain_xy")
    out = {}
    for key, work in (("W", (pxy + pzy) * t), ("W_xy", pxy * t), ("W_zy", pzy * t)):
        out[key], out[key + "_sem"] = block_ratio(work, ds, blocks)
    return out


# ---------------------------------------------------------------------------------------------
# geometry: Lees-Edwards minimum image, gaps, G(h)
# ---------------------------------------------------------------------------------------------

def minimum_image(d, box, shift) -> np.ndarray:
    """Minimum-image separations under biaxial Lees-Edwards boundaries.

    Parameters
    ----------
    d : (m, 3) float64, raw separations ``x_j - x_i``, length
    box : (3,) float64, ``(Lx, Ly, Lz)``
    shift : (2,) float64, image shift ``(strain_xy * Ly mod Lx, strain_zy * Ly mod Lz)`` of the box
        above (y + Ly)

    Returns
    -------
    (m, 3) float64, a new array. Same convention as :func:`sim_server.geometry.minimum_image_np`.
    """
    d = np.array(d, dtype=np.float64, copy=True).reshape(-1, 3)
    lx, ly, lz = (float(v) for v in box)
    sx, sz = (float(v) for v in shift)
    k = np.floor(d[:, 1] / ly + 0.5)
    d[:, 1] -= k * ly
    d[:, 0] -= k * sx
    d[:, 2] -= k * sz
    d[:, 0] -= lx * np.floor(d[:, 0] / lx + 0.5)
    d[:, 2] -= lz * np.floor(d[:, 2] / lz + 0.5)
    return d


def pair_gaps(positions, radii, box, shift=(0.0, 0.0), max_gap: float | None = None,
              chunk: int = 256) -> np.ndarray:
    """Dimensionless gaps ``h_ij = 2 (r_ij - a_i - a_j) / (a_i + a_j)`` of all pairs i < j.

    Minimum image only: each pair is counted once, at its nearest image, which is exact for gaps
    with ``(a_i + a_j) (1 + h / 2) < min(L) / 2``. With ``max_gap`` only gaps ``<= max_gap`` are
    returned, and a ValueError is raised if the box is too small for that to be exact.

    Parameters
    ----------
    positions : (n, 3) float64, length; radii : (n,) float64; box : (3,); shift : (2,)
    chunk : rows per vectorised block (memory ~ chunk * n * 24 bytes)

    Returns
    -------
    (p,) float64 gaps (unsorted).
    """
    pos = np.asarray(positions, dtype=np.float64)
    a = np.asarray(radii, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    n = pos.shape[0]
    if pos.shape != (n, 3) or a.shape != (n,):
        raise ValueError(f"positions must be (n, 3) and radii (n,), got {pos.shape} and {a.shape}")
    if max_gap is not None and n > 1:
        reach = 2.0 * a.max() * (1.0 + max_gap / 2.0)
        if reach >= 0.5 * box.min():
            raise ValueError(
                f"box {box.min():.3g} too small for gaps up to {max_gap:g}: the minimum image is exact only "
                f"for centre distances below half the box ({0.5 * box.min():.3g} < {reach:.3g})")
    out = []
    for start in range(0, max(n - 1, 0), chunk):
        stop = min(start + chunk, n - 1)
        ii = np.arange(start, stop)
        # all j > i for the rows of this chunk
        d = pos[None, :, :] - pos[ii, None, :]
        d = minimum_image(d.reshape(-1, 3), box, shift).reshape(ii.size, n, 3)
        r = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
        asum = a[ii, None] + a[None, :]
        h = 2.0 * (r - asum) / asum
        mask = np.arange(n)[None, :] > ii[:, None]
        if max_gap is not None:
            mask &= h <= max_gap
        out.append(h[mask])
    return np.concatenate(out) if out else np.empty(0)


def neighbour_count(positions, radii, box, shift=(0.0, 0.0), h=0.0):
    """``G(h)``: mean number of neighbours of a particle with gap ``<= h``.

    The cumulative pair correlation in gap used in the paper (Fig. 2B): ``G(h) = 2 P(h) / n``, with
    ``P(h)`` the number of pairs whose dimensionless gap is at most ``h``. ``G(0)`` counts touching
    or overlapping pairs (the geometric contact number per particle).

    Parameters
    ----------
    positions : (n, 3) float64, length; radii : (n,) float64, length; box : (3,) float64;
    shift : (2,) float64, Lees-Edwards image shift; h : float or (k,) float64, dimensionless gaps

    Returns
    -------
    float, or (k,) float64 for array ``h``.
    """
    hs = np.atleast_1d(np.asarray(h, dtype=np.float64))
    n = np.asarray(positions).shape[0]
    gaps = np.sort(pair_gaps(positions, radii, box, shift, max_gap=float(hs.max())))
    counts = np.searchsorted(gaps, hs, side="right")
    g = 2.0 * counts / max(n, 1)
    return float(g[0]) if np.ndim(h) == 0 else g


# ---------------------------------------------------------------------------------------------
# irreversibility under oscillation
# ---------------------------------------------------------------------------------------------

def cycle_displacements(pos0, pos1, box, shift1, d_strain: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Net displacements between two snapshots of wrapped positions, periodic and LE wrapping undone.

    Take particle i to be in the primary box at the first snapshot. At the second, its unwrapped
    position is ``pos1 + k (shift1_x + p Lx, Ly, shift1_z + q Lz)`` for integers k, p, q, where
    ``shift1`` is the Lees-Edwards shift *at the second snapshot*; the minimum image of
    ``pos1 - pos0`` under ``shift1`` therefore is the true displacement, provided it is shorter than
    half the box (always so over one small-amplitude cycle). ``d_strain`` (the net strains between
    the snapshots) removes the affine part ``(d_xy y0, 0, d_zy y0)``; over a full cycle of pure
    oscillation it is zero.

    Parameters
    ----------
    pos0, pos1 : (n, 3) float64, wrapped positions, length
    box : (3,); shift1 : (2,) Lees-Edwards shift at the second snapshot
    d_strain : (strain_xy, strain_zy) accumulated between the snapshots

    Returns
    -------
    (n, 3) float64 non-affine net displacements, length.
    """
    p0 = np.asarray(pos0, dtype=np.float64)
    p1 = np.asarray(pos1, dtype=np.float64)
    if p0.shape != p1.shape or p0.ndim != 2 or p0.shape[1] != 3:
        raise ValueError(f"pos0 and pos1 must both be (n, 3), got {p0.shape} and {p1.shape}")
    d = p1 - p0
    d[:, 0] -= d_strain[0] * p0[:, 1]
    d[:, 2] -= d_strain[1] * p0[:, 1]
    return minimum_image(d, box, shift1)


def irreversible_fraction(displacements, radii, threshold: float = IRREVERSIBILITY_THRESHOLD) -> float:
    """Fraction of particles whose net displacement over a cycle exceeds ``threshold * a_i``.

    Parameters
    ----------
    displacements : (n, 3) float64, length (from :func:`cycle_displacements`)
    radii : (n,) float64, length
    threshold : float, dimensionless (paper: 1e-5)

    Returns
    -------
    float in [0, 1].
    """
    d = np.asarray(displacements, dtype=np.float64)
    a = np.asarray(radii, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3 or a.shape != (d.shape[0],):
        raise ValueError(f"displacements must be (n, 3) and radii (n,), got {d.shape} and {a.shape}")
    if d.shape[0] == 0:
        return math.nan
    return float(np.mean(np.sqrt(np.einsum("ij,ij->i", d, d)) > threshold * a))


def sliding_fraction(sliding, contacts) -> float:
    """Sliding contacts / contacts (0 when there are no contacts)."""
    s, c = float(np.sum(sliding)), float(np.sum(contacts))
    return s / c if c > 0 else 0.0
