"""Friction: the tangential (Cundall-Strack) springs of the contacts, with Coulomb sliding resolved
by a stick/slip active set (equations: :mod:`sim_server.kernels.contacts`)."""
from __future__ import annotations

import numpy as np

from ..kernels import contacts as k
from ..kernels.modes import assemble_modes, mode_forces
from ..neighbours import carry_pair_state
from .base import Effect, Frame, Measurement
from .contacts import Contacts


class Friction(Effect):
    """Tangential springs of the contacts ``material`` (its ``kn`` sets the Coulomb cone
    ``kt |u| <= mu kn delta``; its ``kt``, ``mu`` and stiffness convention are read at every call,
    so an automatic ``kn`` is followed).

    Per pair: ``spring`` (m, 3) the tangential displacement ``u``; ``sliding`` (m,) 0 stick,
    1 slide, 2 stuck for the rest of the step; ``direction`` (m, 3) the sliding direction.
    """

    name = "friction"
    reach = 1.0
    iterates = True

    def __init__(self, material: Contacts):
        assert material.frictional, "friction needs mu > 0 and kt > 0"  # the engine adds it only then
        self.material = material
        self.spring = np.zeros((0, 3))
        self.sliding = np.zeros(0, dtype=np.int8)
        self.direction = np.zeros((0, 3))
        self._slip = np.zeros((0, 4))
        self._force = np.zeros((0, 3))
        self._coef = np.zeros((0, 5))
        self._solved_states = (self.sliding, self.direction)
        self._before_advance = self.spring
        self.implicit_dt = 0.0
        self.energy = 0.0

    def _material(self):
        c = self.material
        return c.kn, c.kt, c.mu, c.scaled

    def on_pairs_rebuilt(self, old_keys: np.ndarray, new_keys: np.ndarray) -> None:
        m = new_keys.shape[0]
        self.spring = carry_pair_state(old_keys, self.spring, new_keys)
        self.sliding = carry_pair_state(old_keys, self.sliding, new_keys)
        self.direction = np.zeros((m, 3))
        self._slip = np.zeros((m, 4))
        self._force = np.zeros((m, 3))
        self._coef = np.zeros((m, 5))

    def prepare(self, f: Frame, dt: float) -> float:
        """Turn and clip springs to the current geometry and guess the stick/slip states (refined
        with the last solve's slip when ``dt > 0``); return the energy the clipping removed
        (sliding dissipation)."""
        kn, kt, mu, scaled = self._material()
        removed = k.prepare_springs(f.pi, f.pj, f.sep, f.dist, f.radii, kn, kt, mu, self.spring, self.sliding,
                                    self.direction, scaled)
        if dt > 0.0 and self._slip.shape[0] == f.pi.shape[0]:
            k.guess_states(f.pi, f.pj, f.sep, f.dist, f.radii, kn, kt, mu, dt, self.spring, self._slip, self.sliding)
        return removed

    def assemble(self, f: Frame, dt: float) -> None:
        """Tangential forces (``kt u`` sticking, ``mu kn delta t`` sliding) into the right-hand side;
        with ``dt > 0`` the sticking springs' backward-Euler part ``kt dt`` into the matrix."""
        kn, kt, mu, scaled = self._material()
        self.energy, _, _ = k.contact_forces(
            f.pi, f.pj, f.sep, f.dist, f.radii, kn, kt, mu, f.dof, self.spring, self.sliding, self.direction,
            f.rhs, f.stress_contact, self._force, scaled, False)
        self.implicit_dt = dt
        if dt > 0.0:
            k.damping_coefficients(f.pi, f.pj, f.dist, f.radii, kn, kt, dt, self.sliding, self._coef, scaled, False)
            assemble_modes(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy,
                           f.diag, f.off, f.rhs)
            f.coupled[self._coef[:, 1] > 0.0] = 1

    def _slip_of(self, f: Frame, vel: np.ndarray) -> float:
        return k.slip_velocities(f.pi, f.pj, f.sep, f.dist, f.radii, f.dof, vel, f.omega_inf,
                                 f.rate_xy, f.rate_zy, self._slip)

    def revise(self, f: Frame, vel: np.ndarray, dt: float) -> tuple[int, int]:
        """Check the stick/slip states against the solved velocities (Coulomb's law at the end of
        the step, :func:`sim_server.kernels.contacts.update_states`); return ``(switches,
        contacts)``. :meth:`settle` undoes the update when no further solve follows, so that the
        step advances with the states its forces were computed with."""
        kn, kt, mu, _ = self._material()
        self._solved_states = (self.sliding.copy(), self.direction.copy())
        self._slip_of(f, vel)
        switches = k.update_states(f.pi, f.pj, f.sep, f.dist, f.radii, kn, kt, mu, dt, self.spring,
                                   self._slip, self.sliding, self.direction)
        return switches, self.material.n_contacts

    def switched(self) -> np.ndarray:
        """The contacts whose state the last :meth:`revise` switched: their blocks (``kt dt`` while
        they stick, none while they slide) are the only ones it changes."""
        return np.flatnonzero(self.sliding != self._solved_states[0])

    def settle(self) -> None:
        self.sliding[:], self.direction[:] = self._solved_states

    def measure(self, f: Frame, vel: np.ndarray) -> Measurement:
        """Add the implicit part of the tangential forces to ``f.stress_contact``; report their
        numerical damping (``contact``), the spring energy, the sliding count, the largest slip
        speed and the slip velocities (``motion``) for :meth:`advance`."""
        damping = 0.0
        if self.implicit_dt > 0.0:
            damping = 0.5 * mode_forces(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy,
                                        vel, f.stress_contact, self._force)
        speed = self._slip_of(f, vel)
        return Measurement(dissipation={"contact": damping}, elastic=self.energy,
                           counts={"sliding": self.n_sliding}, speed=speed, motion=self._slip.copy())

    def advance(self, f: Frame, dt: float, motion: np.ndarray | None, paid: bool) -> tuple[float, float]:
        """Advance the springs by ``dt`` with the slip ``motion``: sticking springs stretch, sliding
        ones are return-mapped onto the cone. Returns ``(sliding dissipation, unpaid energy)``: the
        work of the sliding forces less the spring energy they gained, and the energy explicit
        sticking springs gain without work (``kt |v dt|^2 / 2``; zero when ``paid``, the step's
        forces having paid it, as implicit springs and Heun's mean of explicit ones do), which the
        engine books as negative numerical dissipation."""
        kn, kt, mu, scaled = self._material()
        self._before_advance = self.spring.copy()
        return k.advance_springs(f.pi, f.pj, f.sep, f.dist, f.radii, kn, kt, mu, self.spring,
                                 self._slip if motion is None else motion, dt, self.sliding, self.direction,
                                 paid, scaled)

    def rewind(self) -> None:
        """Undo the last :meth:`advance` (the midpoint predictor's); states are kept."""
        self.spring = self._before_advance.copy()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (springs, stick/slip states, sliding directions), to :meth:`restore` after a
        trial evaluation (stress split, benches)."""
        return self.spring.copy(), self.sliding.copy(), self.direction.copy()

    def restore(self, state: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        self.spring, self.sliding, self.direction = (a.copy() for a in state)

    @property
    def n_sliding(self) -> int:
        return int(np.count_nonzero(self.sliding == 1))
