"""Initial states: overlap-free random packings of bidisperse spheres.

Units
-----
Lengths are in units of the small-particle radius ``a = 1``.  A packing is
``n`` spheres of radius ``1`` (small) or ``size_ratio`` (large) in a periodic
cube of edge ``L``, chosen so that the solid volume fraction is exactly the
requested ``phi``::

    phi = sum_i (4/3) pi a_i**3 / L**3

Method (:func:`random_packing`)
-------------------------------
1. **Radii and box.**  :func:`bidisperse_radii` gives the radii (small first,
   then large); :func:`box_edge` gives the cube edge ``L`` for ``phi``.  The box
   never changes afterwards.
2. **Random start.**  Positions are drawn uniformly in ``[0, L)^3`` with
   ``numpy.random.default_rng(seed)``.  That generator (here and for the
   kicks of step 5) is the only source of randomness, used outside the
   compiled kernels, so the result is a deterministic, bit-reproducible
   function of the arguments.
3. **Growth.**  All radii are scaled by a common factor ``s <= 1`` so that the
   volume fraction starts at ``phi_0 = min(0.3, phi)``; ``s`` is then raised in
   steps (volume-fraction increments of :data:`_PHI_STEP`, i.e. ``s**3``
   grows linearly in ``phi``) until ``s = 1``.
4. **Relaxation.**  After every growth step the overlaps are relaxed by
   minimising the harmonic soft-sphere energy::

       U = sum_{i<j} (1/2) max(0, a_i + a_j - r_ij)**2

   with FIRE 2.0 (Bitzek et al., PRL 97, 170201 (2006); Guenole et al.,
   Comput. Mater. Sci. 175, 109584 (2020)): unit masses, semi-implicit Euler
   steps, a cap of 0.1 (scaled small radius) on any displacement per step,
   minimum-image distances on the periodic cube (in boxes narrower than
   four large radii, i.e. n below ~20, every periodic image of a pair is
   summed so that U stays smooth).  Intermediate stages are relaxed until
   the largest overlap is below ``_STAGE_TOL * s`` (1 % of the current small
   radius); the final stage (``s = 1``) until it is below
   ``0.9 * max_overlap``.  Below jamming (``phi_J`` ~ 0.645-0.65 here for
   the 1:1.4 mixture with n = 500) a zero-energy state exists and FIRE finds
   it in a few hundred to a few thousand steps.
5. **Unjamming and retries.**  A relaxation that stalls in a jammed minimum
   (every force below ``1e-4`` of the tolerance while overlaps remain; this
   happens for small systems, n below ~50, near 0.62) gets a random kick
   (Gaussian displacements of 0.5 scaled small radii, drawn from the same
   generator) and is relaxed again, up to :data:`_MAX_SHAKES` times per
   stage.  If that is not enough, fresh random positions are drawn (same
   generator) and the growth restarts, up to :data:`_MAX_ATTEMPTS` attempts
   within a total budget of about ``1e8 / n`` FIRE steps (at most a minute
   or so); then a :class:`RuntimeError` reports the volume fraction and
   overlap reached.

The pair forces, energy and largest overlap come from the compiled kernel
:func:`_overlap_forces` (numba, cell list of at least 3 cells per side with
cost linear in n, falling back to all pairs in small boxes);
:func:`_overlap_forces_numpy` is its plain-numpy all-pairs twin used to test
it.  Kernels fill caller-owned arrays, do not allocate, never raise
(``error_model="numpy"``) and never draw random numbers; they run serially,
so results are bit-reproducible.

Layout
------
This module is the public API and the growth / retry driver of
:func:`random_packing` (with :class:`Packing`, :func:`bidisperse_radii`,
:func:`box_edge`, which check their arguments with :mod:`protocols.checks`).  The overlap kernels and
:func:`max_overlap` live in :mod:`sim_server.packing_overlap`, the FIRE
minimiser and its parameters in :mod:`sim_server.packing_fire`; every name
(public and the private kernels used by the tests) stays importable from
here.

Limits
------
``phi`` must lie in ``(0, PHI_MAX)`` with ``PHI_MAX = 0.64``.  Random close
packing of the 1:1.4 bidisperse mixture is ``phi_rcp`` ~ 0.64-0.65; this
method reaches 0.645 for n = 500 but not 0.65, and the relaxation time grows
steeply on the way (0.62: ~1.5e3 FIRE steps, 0.639: ~5e3-7e3, 0.645: ~1.2e4),
so 0.64 keeps a margin below the jamming point of any finite sample.
A sphere must not overlap its own periodic image (``2 a_max <= L``), which
excludes n = 1 above phi ~ 0.52 (ValueError).

``phi = 0.62`` is reached for every n >= 10 tried (10 to 4000, both
mixtures, size ratios 1, 1.4 and 2, several seeds each) and for most smaller
n.  A handful of tiny systems cannot be packed that
densely in a cubic periodic cell at all, and fail with RuntimeError within a
fraction of a second: with ``"equal-volume"`` n = 3 (max ~0.50), 5 and 7
(max ~0.55); with ``"equal-number"`` n = 3, 4, 5, 6 and 9.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.checks import at_least, choice, integer, open_interval, positive

from .geometry import wrap_into_box
from .interrupt import stop_flag
from .packing_limits import PHI_MAX
from .packing_fire import (
    _FIRE_ALPHA_START,
    _FIRE_DT_MAX,
    _FIRE_DT_MIN,
    _FIRE_DT_START,
    _FIRE_F_ALPHA,
    _FIRE_F_DEC,
    _FIRE_F_INC,
    _FIRE_MAX_MOVE,
    _FIRE_N_DELAY,
    _fire_relax,
)
from .packing_overlap import (
    _cells_per_side,
    _overlap_forces,  # noqa: F401  (re-exported: tests reach the kernel as packing._overlap_forces)
    _overlap_forces_numpy,  # noqa: F401  (re-exported, same reason)
    max_overlap,
)

__all__ = [
    "PHI_MAX",
    "Packing",
    "bidisperse_radii",
    "box_edge",
    "max_overlap",
    "random_packing",
]


#: Volume fraction at which the growth starts (or the target, if lower).
_PHI_START = 0.3
#: Volume-fraction increment per growth stage.
_PHI_STEP = 0.02
#: Intermediate stages stop when the largest overlap < _STAGE_TOL * (scaled small radius).
_STAGE_TOL = 1e-2
#: Final-stage margin: relax until the largest overlap < _FINAL_MARGIN * max_overlap.
_FINAL_MARGIN = 0.9
#: FIRE step budget of one attempt (all stages and shakes together).
_MAX_STEPS_PER_ATTEMPT = 200_000
#: Budget of all attempts together, in particle-steps (n * FIRE steps); it bounds the
#: time to a RuntimeError at roughly a minute.  Never below _MIN_TOTAL_STEPS steps.
_WORK_BUDGET = 100_000_000
_MIN_TOTAL_STEPS = 30_000
#: Random kicks per stage when its relaxation stalls (jammed below the target).
_MAX_SHAKES = 50
#: Standard deviation of a kick per coordinate, in units of the scaled small radius.
_SHAKE_AMPLITUDE = 0.5
#: A relaxation counts as jammed once every force is below _JAM_FORCE * (its overlap tolerance).
_JAM_FORCE = 1e-4
#: Debug hook: set to a list to record (attempt, stage, phi, shake, steps, overlap) per relaxation.
_trace: list | None = None
#: Number of attempts (fresh random positions) before giving up.
_MAX_ATTEMPTS = 10

_MIXTURES = ("equal-volume", "equal-number")
#: How errors name the size ratio (the rule it breaks is ">= 1").
_SIZE_RATIO = "size_ratio (large/small radius)"


@dataclass(frozen=True)
class Packing:
    """An overlap-free configuration of spheres in a periodic cube.

    Attributes
    ----------
    positions : numpy.ndarray, shape (n, 3), float64
        Sphere centres in units of the small radius ``a = 1``; every
        coordinate lies in ``[0, L)``.
    radii : numpy.ndarray, shape (n,), float64
        Sphere radii in units of ``a``: ``1.0`` (small) or ``size_ratio``
        (large), small ones first.
    box : numpy.ndarray, shape (3,), float64
        Edge lengths ``(Lx, Ly, Lz)`` of the periodic cube in units of ``a``;
        all three are equal.

    Notes
    -----
    The dataclass is frozen (attributes cannot be rebound) but the arrays
    are ordinary writable arrays owned by this object; copy them before
    modifying them in place if the packing is shared.
    """

    positions: np.ndarray
    radii: np.ndarray
    box: np.ndarray

    def __post_init__(self) -> None:
        positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        radii = np.ascontiguousarray(self.radii, dtype=np.float64)
        box = np.ascontiguousarray(self.box, dtype=np.float64)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"positions must have shape (n, 3), got {positions.shape}")
        if radii.shape != (positions.shape[0],):
            raise ValueError(
                f"radii must have shape ({positions.shape[0]},), got {radii.shape}"
            )
        if box.shape != (3,):
            raise ValueError(f"box must have shape (3,), got {box.shape}")
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "box", box)

    @property
    def n(self) -> int:
        """Number of particles."""
        return int(self.radii.shape[0])

    @property
    def phi(self) -> float:
        """Solid volume fraction ``sum (4/3) pi a_i^3 / (Lx Ly Lz)``."""
        return float(4.0 / 3.0 * math.pi * np.sum(self.radii**3) / np.prod(self.box))


# --------------------------------------------------------------------------- #
# radii and box
# --------------------------------------------------------------------------- #


def bidisperse_radii(
    n: int, size_ratio: float = 1.4, mixture: str = "equal-volume"
) -> np.ndarray:
    """Radii of a bidisperse mixture, small particles first.

    Parameters
    ----------
    n : int
        Number of particles, ``n >= 1``.
    size_ratio : float, optional
        Large-to-small radius ratio ``r >= 1`` (default 1.4).
    mixture : {"equal-volume", "equal-number"}, optional
        ``"equal-volume"`` (default): the two species occupy equal total
        volume as nearly as integers allow,
        ``n_small = round(n r^3 / (1 + r^3))``.  ``"equal-number"``:
        ``n // 2`` small particles, the rest large.

    Returns
    -------
    numpy.ndarray, shape (n,), float64
        ``n_small`` entries ``1.0`` followed by ``n - n_small`` entries
        ``size_ratio``, in units of the small radius.

    Raises
    ------
    ValueError
        If ``n < 1``, ``size_ratio < 1`` (or not finite) or ``mixture`` is
        unknown; the message names the argument.
    """
    n = integer("n", n, 1, strict=True)
    size_ratio = at_least(_SIZE_RATIO, size_ratio, 1.0)
    mixture = choice("mixture", mixture, _MIXTURES)
    if mixture == "equal-volume":
        r3 = size_ratio**3
        n_small = int(round(n * r3 / (1.0 + r3)))
    else:
        n_small = n // 2
    n_small = min(max(n_small, 0), n)
    radii = np.full(n, size_ratio, dtype=np.float64)
    radii[:n_small] = 1.0
    return radii


def box_edge(radii: np.ndarray, phi: float) -> float:
    """Edge of the cube in which spheres of the given radii fill fraction ``phi``.

    Parameters
    ----------
    radii : array_like, shape (n,)
        Sphere radii in units of the small radius, all positive.
    phi : float
        Target volume fraction, ``0 < phi < 1``.

    Returns
    -------
    float
        ``L = (sum_i (4/3) pi a_i^3 / phi)^(1/3)`` in units of the small
        radius, so that ``sum (4/3) pi a^3 / L^3 == phi`` to rounding
        (relative error ~1e-16).

    Raises
    ------
    ValueError
        If ``radii`` is empty, not one-dimensional or not positive and
        finite, or ``phi`` is outside ``(0, 1)``.
    """
    radii = np.asarray(radii, dtype=np.float64)
    if radii.ndim != 1 or radii.size == 0:
        raise ValueError(f"radii must be a non-empty 1-D array, got shape {radii.shape}")
    if not np.all(np.isfinite(radii)) or np.any(radii <= 0.0):
        raise ValueError("radii must be positive and finite")
    phi = open_interval("phi", phi, 0.0, 1.0)
    volume = 4.0 / 3.0 * math.pi * float(np.sum(radii**3))
    return float(np.cbrt(volume / phi))


def _growth_schedule(phi: float) -> list[float]:
    """Volume fractions of the growth stages, ending exactly at ``phi``."""
    phi0 = min(_PHI_START, phi)
    stages = [phi0]
    k = 1
    while phi0 + k * _PHI_STEP < phi - 1e-9:
        stages.append(phi0 + k * _PHI_STEP)
        k += 1
    if stages[-1] != phi:
        stages.append(phi)
    return stages


def random_packing(
    n: int,
    phi: float,
    size_ratio: float = 1.4,
    mixture: str = "equal-volume",
    seed: int = 0,
    max_overlap: float = 1e-3,
) -> Packing:
    """Random overlap-free bidisperse packing at volume fraction ``phi``.

    See the module docstring for the method (random start, radius growth,
    FIRE relaxation of a harmonic overlap energy, retries).

    Parameters
    ----------
    n : int
        Number of particles, ``n >= 1``.
    phi : float
        Target solid volume fraction, ``0 < phi < PHI_MAX`` (0.64).
    size_ratio : float, optional
        Large-to-small radius ratio, ``>= 1`` (default 1.4).
    mixture : {"equal-volume", "equal-number"}, optional
        Species split, see :func:`bidisperse_radii`.
    seed : int, optional
        Seed (``>= 0``) of ``numpy.random.default_rng``; the same arguments
        always give a bit-identical result.
    max_overlap : float, optional
        Upper bound (exclusive, ``> 0``) on the largest pair overlap of the
        result, in units of the small radius (default ``1e-3``).

    Returns
    -------
    Packing
        ``positions`` (n, 3) in ``[0, L)``, ``radii`` (n,) from
        :func:`bidisperse_radii` and ``box = (L, L, L)`` from
        :func:`box_edge`, so the volume fraction is ``phi`` to rounding.

    Raises
    ------
    ValueError
        For a bad argument (the message names it), or if ``phi`` is so high
        for tiny ``n`` that a sphere would overlap its own periodic image.
    RuntimeError
        If no attempt converges within the step budget; the message gives
        the volume fraction and overlap reached.
    """
    n = integer("n", n, 1, strict=True)
    phi = open_interval("phi", phi, 0.0, PHI_MAX)
    size_ratio = at_least(_SIZE_RATIO, size_ratio, 1.0)
    mixture = choice("mixture", mixture, _MIXTURES)
    seed = integer("seed", seed, 0, strict=True)
    tol = positive("max_overlap", max_overlap)

    radii = bidisperse_radii(n, size_ratio, mixture)
    box_length = box_edge(radii, phi)
    a_small = float(radii.min())
    a_large = float(radii.max())
    if 2.0 * a_large > box_length:
        raise ValueError(
            f"phi={phi} is too high for n={n}: the box edge {box_length:.4g} is smaller "
            f"than the largest diameter {2.0 * a_large:.4g} (a sphere would overlap its "
            "own periodic image); use more particles or a lower phi"
        )
    box = np.full(3, box_length, dtype=np.float64)

    rng = np.random.default_rng(seed)
    stages = _growth_schedule(phi)
    scale0 = (stages[0] / phi) ** (1.0 / 3.0)
    # cell scratch sized for the smallest radii (most cells)
    ncell_max = _cells_per_side(box_length, 2.0 * a_large * scale0, n)
    cell_start = np.empty(max(ncell_max, 1) ** 3 + 1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    forces = np.empty((n, 3), dtype=np.float64)
    vel = np.empty((n, 3), dtype=np.float64)
    scaled = np.empty(n, dtype=np.float64)

    final_tol = _FINAL_MARGIN * tol * a_small
    best = (0.0, math.inf)  # (phi reached, overlap at the stage that stalled / a_small)
    total_steps = 0
    total_budget = max(_MIN_TOTAL_STEPS, _WORK_BUDGET // n)
    attempts = 0
    for attempt in range(_MAX_ATTEMPTS):
        if total_steps >= total_budget:
            break
        attempts += 1
        pos = rng.uniform(0.0, box_length, size=(n, 3))
        wrap_into_box(pos, box_length, box_length, box_length, 0.0, 0.0)
        budget = min(_MAX_STEPS_PER_ATTEMPT, total_budget - total_steps)
        reached_phi = 0.0
        last_overlap = math.inf
        converged = False
        for k, phi_k in enumerate(stages):
            final = k == len(stages) - 1
            scale = 1.0 if final else (phi_k / phi) ** (1.0 / 3.0)
            np.multiply(radii, scale, out=scaled)
            ncell = _cells_per_side(box_length, 2.0 * a_large * scale, n)
            stage_tol = final_tol if final else _STAGE_TOL * a_small * scale
            delta = math.inf
            shakes = 0
            while budget > 0:
                with stop_flag() as stop:
                    steps, _energy, delta, status = _fire_relax(
                        pos, scaled, box_length, ncell, cell_start, order, forces, vel,
                        stage_tol, budget, _FIRE_MAX_MOVE * a_small * scale,
                        _JAM_FORCE * stage_tol,
                        _FIRE_DT_START, _FIRE_DT_MAX, _FIRE_DT_MIN, _FIRE_N_DELAY,
                        _FIRE_F_INC, _FIRE_F_DEC, _FIRE_ALPHA_START, _FIRE_F_ALPHA, stop,
                    )  # fmt: skip
                if status == 3:
                    raise KeyboardInterrupt("packing interrupted (SIGINT / SIGTERM)")
                budget -= steps
                total_steps += steps
                if _trace is not None:
                    _trace.append((attempt, k, phi_k, shakes, int(steps), float(delta)))
                if status != 1 or shakes == _MAX_SHAKES:
                    break  # converged, out of steps, or out of kicks
                # jammed below the target: random kick, then relax again
                shakes += 1
                pos += rng.normal(0.0, _SHAKE_AMPLITUDE * a_small * scale, size=(n, 3))
                wrap_into_box(pos, box_length, box_length, box_length, 0.0, 0.0)
            last_overlap = delta / (a_small * scale)
            if delta >= stage_tol:
                break
            reached_phi = phi_k
            converged = final
        if converged:
            return Packing(positions=pos, radii=radii, box=box)
        if reached_phi > best[0] or (reached_phi == best[0] and last_overlap < best[1]):
            best = (reached_phi, last_overlap)

    raise RuntimeError(
        f"random_packing did not converge: n={n}, phi={phi}, size_ratio={size_ratio}, "
        f"mixture={mixture!r}, seed={seed}. {attempts} attempt(s) ({total_steps} FIRE "
        f"steps); the best one reached phi={best[0]:.4f} and then stalled with largest "
        f"overlap {best[1]:.3g} (relative to the small radius; requested < {tol:g}). "
        "Jammed below the target: lower phi, or use more particles if n is tiny."
    )
