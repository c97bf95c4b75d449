"""Frictional contacts (Cundall-Strack springs with Coulomb sliding), see :mod:`sim_server.kernels.contacts`."""
from __future__ import annotations

import math

import numpy as np

from ..kernels import contacts as k
from ..kernels.modes import assemble_modes, mode_forces
from ..neighbours import carry_pair_state
from .base import Frame

#: stiffness unit of the scene files: 6 pi eta a rate_ref (LF_DEM's convention), in engine units
STIFFNESS_UNIT = 6.0 * math.pi


class Contacts:
    """Contacts with normal stiffness ``kn``, tangential ``kt`` (scene units, x 6 pi) and friction ``mu``.

    ``mu = 0`` (or ``kt = 0``) means frictionless: no tangential springs are stored or updated.
    ``stiffness`` "overlap" (force ``kn x overlap``) or "lfdem" (LF_DEM's, ``kn (a_i + a_j)/2 x
    overlap``, tangential alike; see :mod:`sim_server.kernels.contacts`).
    """

    name = "contacts"

    def __init__(self, kn: float, kt: float, mu: float, stiffness: str = "overlap"):
        if stiffness not in ("overlap", "lfdem"):
            raise ValueError(f"contact stiffness convention must be 'overlap' or 'lfdem', got {stiffness!r}")
        self.stiffness = stiffness
        self.scaled = stiffness == "lfdem"
        self.kn = float(kn) * STIFFNESS_UNIT
        self.mu = float(mu)
        self.frictional = self.mu > 0.0 and kt > 0.0
        self.kt = float(kt) * STIFFNESS_UNIT if self.frictional else 0.0
        self.spring = np.zeros((0, 3))
        self.sliding = np.zeros(0, dtype=np.int8)
        self.direction = np.zeros((0, 3))
        self._slip = np.zeros((0, 4))
        self._force = np.zeros((0, 3))
        self._coef = np.zeros((0, 5))
        self.implicit_dt = 0.0
        self.energy = 0.0
        self.n_contacts = 0
        self.max_overlap = 0.0

    def on_pairs_rebuilt(self, old_keys: np.ndarray, new_keys: np.ndarray) -> None:
        m = new_keys.shape[0]
        if self.frictional:
            self.spring = carry_pair_state(old_keys, self.spring, new_keys)
            self.sliding = carry_pair_state(old_keys, self.sliding, new_keys)
            self.direction = np.zeros((m, 3))
            self._slip = np.zeros((m, 4))
        else:
            self.sliding = np.zeros(m, dtype=np.int8)
        self._force = np.zeros((m, 3))
        self._coef = np.zeros((m, 5))

    @property
    def kn_scene(self) -> float:
        """kn in the scene's units (6 pi eta a rate_ref)."""
        return self.kn / STIFFNESS_UNIT

    @property
    def kt_scene(self) -> float:
        """kt in the scene's units."""
        return self.kt / STIFFNESS_UNIT

    def set_stiffness(self, kn: float) -> None:
        """Change kn (scene units) keeping the ratio kt / kn (automatic stiffness)."""
        ratio = self.kt / self.kn
        self.kn = float(kn) * STIFFNESS_UNIT
        self.kt = ratio * self.kn

    def explicit_time_limit(self, drag_min: float, a_max: float = 1.0) -> float:
        """Stability bound of explicit stepping against the smallest one-body drag (no solve);
        ``a_max`` the largest radius (the "lfdem" convention's springs are up to ``a_max`` stiffer)."""
        scale = max(a_max, 1.0) if self.scaled else 1.0
        return 0.5 * drag_min / (max(self.kn, self.kt) * scale)

    def prepare(self, f: Frame) -> float:
        """Turn and clip springs to the current geometry and guess the stick/slip states; return the
        energy the clipping removed (sliding dissipation)."""
        if not self.frictional:
            return 0.0
        return k.prepare_springs(f.pi, f.pj, f.sep, f.dist, f.radii, self.kn, self.kt, self.mu,
                                 self.spring, self.sliding, self.direction, self.scaled)

    def assemble(self, f: Frame, implicit_dt: float = 0.0) -> None:
        """Spring forces into the right-hand side; with ``implicit_dt > 0`` also their backward-Euler
        part into the matrix (needs off-diagonal storage)."""
        self.energy, self.n_contacts, self.max_overlap = k.contact_forces(
            f.pi, f.pj, f.sep, f.dist, f.radii, self.kn, self.kt, self.mu, f.dof, self.spring, self.sliding,
            self.direction, f.rhs, f.stress_contact, self._force, self.scaled)
        self.implicit_dt = implicit_dt
        if implicit_dt > 0.0:
            k.damping_coefficients(f.pi, f.pj, f.dist, f.radii, self.kn, self.kt, implicit_dt, self.sliding,
                                   self._coef, self.scaled)
            assemble_modes(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy,
                           f.diag, f.off, f.rhs)

    def measure(self, f: Frame, vel: np.ndarray) -> float:
        """Add the implicit part of the contact forces to ``f.stress_contact``; return the numerical
        damping of backward Euler (zero for explicit stepping).

        Over a step the particles work against ``F(x) - K dx``; with ``E(x + dx) = E(x) - F.dx +
        dx K dx / 2`` that work is ``dE + dx K dx / 2``: half the dashpot's ``dx K dx``, which is what
        is returned (as a power, ``sum k dt v^2 / 2``)."""
        if self.implicit_dt == 0.0:
            return 0.0
        return 0.5 * mode_forces(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy, vel,
                                 f.stress_contact, self._force)

    def slip(self, f: Frame, vel: np.ndarray) -> float:
        """Compute the slip velocities for ``advance``; return the largest slip speed."""
        if not self.frictional:
            return 0.0
        return k.slip_velocities(f.pi, f.pj, f.sep, f.dist, f.radii, f.dof, vel, f.omega_inf,
                                 f.rate_xy, f.rate_zy, self._slip)

    def slip_snapshot(self) -> np.ndarray:
        return self._slip.copy()

    def guess_states(self, f: Frame, dt: float) -> None:
        """Refine the stick/slip guess with the slip of the last solve (same pair list)."""
        if self.frictional and self._slip.shape[0] == f.pi.shape[0]:
            k.guess_states(f.pi, f.pj, f.sep, f.dist, f.radii, self.kn, self.kt, self.mu, dt, self.spring,
                           self._slip, self.sliding)

    def update_states(self, f: Frame, vel: np.ndarray, dt: float) -> int:
        """Check the stick/slip states against the solved velocities (Coulomb's law at the end of
        the step, :func:`sim_server.kernels.contacts.update_states`) and return the number of
        switches; :meth:`keep_solved_states` undoes the update when no further solve follows, so that
        the step advances with the states its forces were computed with."""
        if not self.frictional:
            return 0
        self._solved_states = (self.sliding.copy(), self.direction.copy())
        self.slip(f, vel)
        return k.update_states(f.pi, f.pj, f.sep, f.dist, f.radii, self.kn, self.kt, self.mu, dt,
                               self.spring, self._slip, self.sliding, self.direction)

    def keep_solved_states(self) -> None:
        self.sliding[:], self.direction[:] = self._solved_states

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (springs, stick/slip states, sliding directions), to :meth:`restore` after a
        trial evaluation (stress split, benches)."""
        return self.spring.copy(), self.sliding.copy(), self.direction.copy()

    def restore(self, state: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        self.spring, self.sliding, self.direction = (a.copy() for a in state)

    def advance(self, f: Frame, dt: float, slip: np.ndarray | None = None, implicit: bool = True) -> tuple[float, float]:
        """Advance the springs by ``dt`` with ``slip`` (default: the last computed): sticking springs
        stretch, sliding ones are return-mapped onto the cone.

        Returns ``(sliding dissipation, unpaid energy)``: the work of the sliding forces less the
        spring energy they gained, and the energy explicit sticking springs gain without work
        (``kt |v dt|^2 / 2``, zero when ``implicit``), which the engine books as negative numerical
        dissipation."""
        if not self.frictional:
            return 0.0, 0.0
        return k.advance_springs(f.pi, f.pj, f.sep, f.dist, f.radii, self.kn, self.kt, self.mu, self.spring,
                                 self._slip if slip is None else slip, dt, self.sliding, self.direction, implicit,
                                 self.scaled)

    @property
    def n_sliding(self) -> int:
        return int(np.count_nonzero(self.sliding == 1))
