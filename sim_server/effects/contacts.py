"""Contacts: the contact material (stiffnesses, friction coefficient, stiffness convention) and the
normal springs. The tangential springs are :class:`~sim_server.effects.friction.Friction`; the
kernels and their equations are :mod:`sim_server.kernels.contacts`."""
from __future__ import annotations

import math

import numpy as np

from ..kernels import contacts as k
from ..kernels.modes import assemble_modes, mode_forces
from .base import Effect, Frame, Measurement

#: stiffness unit of the scene files: 6 pi eta a rate_ref (LF_DEM's convention), in engine units
STIFFNESS_UNIT = 6.0 * math.pi


class Contacts(Effect):
    """Normal contact springs of stiffness ``kn``; holds the material the friction effect reads.

    ``kn``, ``kt`` in scene units (x 6 pi); ``mu`` the friction coefficient. ``mu = 0`` or
    ``kt = 0`` means frictionless (:attr:`frictional` False, ``kt`` stored as 0). ``stiffness``
    "overlap" (force ``kn x overlap``) or "lfdem" (LF_DEM's, ``kn (a_i + a_j)/2 x overlap``,
    tangential alike; see :mod:`sim_server.kernels.contacts`).
    """

    name = "contacts"
    reach = 1.0
    #: the springs are integrated implicitly (backward Euler), which couples the touching pairs
    #: through the solve: explicit springs against Stokes drag alone are stable only for
    #: dt < zeta / k and at half that limit create 1/8 k delta^2 per step (measured: the drag then
    #: dissipated 13x the power input in ``contact-only``)
    couples = True

    def __init__(self, kn: float, kt: float, mu: float, stiffness: str = "overlap"):
        # the scene checked it where it came in (sim_server/scene_model.py)
        assert stiffness in ("overlap", "lfdem"), \
            f"contact stiffness convention must be 'overlap' or 'lfdem', got {stiffness!r}"
        self.stiffness = stiffness
        self.scaled = stiffness == "lfdem"
        self.kn = float(kn) * STIFFNESS_UNIT
        self.mu = float(mu)
        self.frictional = self.mu > 0.0 and kt > 0.0
        self.kt = float(kt) * STIFFNESS_UNIT if self.frictional else 0.0
        self._force = np.zeros((0, 3))
        self._coef = np.zeros((0, 5))
        self._no_springs = (np.zeros((0, 3)), np.zeros(0, np.int8))
        self.implicit_dt = 0.0
        self.energy = 0.0
        self.n_contacts = 0
        self.max_overlap = 0.0

    def on_pairs_rebuilt(self, old_keys: np.ndarray, new_keys: np.ndarray) -> None:
        m = new_keys.shape[0]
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

    def set_stiffness(self, kn: float, kt: float | None = None) -> None:
        """Change kn and kt (scene units); ``kt`` None keeps the ratio kt / kn (automatic stiffness).
        Whether the material is frictional stays as built (the friction effect exists or not)."""
        ratio = self.kt / self.kn
        self.kn = float(kn) * STIFFNESS_UNIT
        self.kt = ratio * self.kn if kt is None or not self.frictional else float(kt) * STIFFNESS_UNIT

    def assemble(self, f: Frame, dt: float) -> None:
        """Normal spring forces into the right-hand side; with ``dt > 0`` also their backward-Euler
        part ``kn dt`` into the matrix (needs off-diagonal storage)."""
        spring, states = self._no_springs
        self.energy, self.n_contacts, self.max_overlap = k.contact_forces(
            f.pi, f.pj, f.sep, f.dist, f.radii, self.kn, 0.0, self.mu, f.dof, spring, states, spring,
            f.rhs, f.stress_contact, self._force, self.scaled)
        self.implicit_dt = dt
        if dt > 0.0:
            k.damping_coefficients(f.pi, f.pj, f.dist, f.radii, self.kn, 0.0, dt, states, self._coef, self.scaled)
            assemble_modes(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy,
                           f.diag, f.off, f.rhs)
            f.coupled[self._coef[:, 0] > 0.0] = 1

    def measure(self, f: Frame, vel: np.ndarray) -> Measurement:
        """Add the implicit part of the normal forces to ``f.stress_contact``; report the numerical
        damping of backward Euler (``contact``, zero for explicit springs), the spring energy and the
        contact counts.

        Over a step the particles work against ``F(x) - K dx``; with ``E(x + dx) = E(x) - F.dx +
        dx K dx / 2`` that work is ``dE + dx K dx / 2``: half the dashpot's ``dx K dx``, which is what
        is reported (as a power, ``sum k dt v^2 / 2``)."""
        damping = 0.0
        if self.implicit_dt > 0.0:
            damping = 0.5 * mode_forces(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy,
                                        vel, f.stress_contact, self._force)
        return Measurement(dissipation={"contact": damping}, elastic=self.energy,
                           counts={"contacts": self.n_contacts, "max_overlap": self.max_overlap})
