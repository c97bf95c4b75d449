"""What every effect shares: the per-evaluation workspace (:class:`Frame`), the interface the engine
calls (:class:`Effect`) and the record an effect measures (:class:`Measurement`)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Frame:
    """Geometry, linear system and measurements of one force evaluation.

    Arrays: ``pi, pj`` (m,) listed pairs; ``sep`` (m, 3) ``x_j - x_i``; ``dist`` (m,); ``gap`` (m,)
    dimensionless; ``diag`` (n, dof, dof), ``off`` (m, dof, dof), ``rhs`` (n * dof,) the system
    ``R U' = F - R_pair U_inf`` for non-affine velocities ``U'``; ``coupled`` (m,) 1 for pairs whose
    off-diagonal block is in use; ``stress_*`` (3, 3) pair-stresslet sums (not yet divided by the
    volume). ``has_offdiagonal``: some effect couples particles through the solve.
    """

    radii: np.ndarray
    dof: int
    pi: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    pj: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    sep: np.ndarray = field(default_factory=lambda: np.empty((0, 3)))
    dist: np.ndarray = field(default_factory=lambda: np.empty(0))
    gap: np.ndarray = field(default_factory=lambda: np.empty(0))
    diag: np.ndarray | None = None
    off: np.ndarray | None = None
    rhs: np.ndarray | None = None
    coupled: np.ndarray = field(default_factory=lambda: np.empty(0, np.int8))
    rate_xy: float = 0.0
    rate_zy: float = 0.0
    stress_hydro: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    stress_contact: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    has_offdiagonal: bool = False
    pos: np.ndarray | None = None  # (n, 3) positions of this evaluation, length (for solver orderings)
    box: np.ndarray | None = None  # (3,) box, length

    @property
    def n(self) -> int:
        return self.radii.shape[0]

    @property
    def omega_inf(self) -> np.ndarray:
        """Background vorticity ``(rate_zy / 2, 0, -rate_xy / 2)``."""
        return np.array([0.5 * self.rate_zy, 0.0, -0.5 * self.rate_xy])

    def resize_pairs(self, pi: np.ndarray, pj: np.ndarray) -> None:
        m = pi.shape[0]
        self.pi, self.pj = pi, pj
        self.sep = np.zeros((m, 3))
        self.dist = np.zeros(m)
        self.gap = np.zeros(m)
        self.coupled = np.zeros(m, np.int8)
        self.off = np.zeros((m, self.dof, self.dof)) if self.has_offdiagonal else None

    def clear_system(self) -> None:
        """Empty matrix, right-hand side, coupling marks and stresses, ready for the effects."""
        self.diag = np.zeros((self.n, self.dof, self.dof))
        self.rhs = np.zeros(self.n * self.dof)
        if self.off is not None:
            self.off[:] = 0.0
        self.coupled[:] = 0
        self.stress_hydro[:] = 0.0
        self.stress_contact[:] = 0.0

    def save_system(self) -> tuple:
        return (self.diag.copy(), None if self.off is None else self.off.copy(), self.rhs.copy(),
                self.coupled.copy(), self.stress_hydro.copy(), self.stress_contact.copy())

    def restore_system(self, saved: tuple) -> None:
        diag, off, rhs, coupled, s_h, s_c = saved
        self.diag, self.rhs = diag.copy(), rhs.copy()
        if off is not None:
            self.off[:] = off
        self.coupled[:] = coupled
        self.stress_hydro[:] = s_h
        self.stress_contact[:] = s_c


@dataclass
class Measurement:
    """What one effect reports after a velocity solve. Powers and energies are absolute (the
    engine divides by the volume); ``dissipation`` is keyed by ledger term (``lub``, ``drag``,
    ``contact`` = numerical damping of implicit springs, ``dashpot``); ``counts`` holds the
    contact statistics (``contacts``, ``sliding``, ``max_overlap``); ``speed`` is the largest speed
    of the effect's own unknowns (a contact's slip) for the step control; ``motion`` is what
    :meth:`Effect.advance` needs of this solve (averaged by the midpoint scheme)."""

    dissipation: dict[str, float] = field(default_factory=dict)
    elastic: float = 0.0
    counts: dict[str, float] = field(default_factory=dict)
    speed: float = 0.0
    motion: np.ndarray | None = None


class Effect:
    """The interface the engine walks, once per force evaluation, in list order:

    ``prepare(f, dt)`` per-pair state to the current geometry (returns energy it dissipated);
    ``assemble(f, dt)`` resistance blocks, forces and stresslets into ``f`` (``dt`` > 0: implicit
    springs integrate over that step, 0: explicit); ``revise(f, vel, dt)`` after a solve, the
    number of discrete states (e.g. stick/slip) that must switch — the engine re-assembles the
    effects that :attr:`iterates` and solves again; ``switched()`` the pairs whose blocks that
    revision changes (None: not known, the solver then compares every block); ``settle()`` keep
    the states the last solve used; ``measure(f, vel)`` the :class:`Measurement`; and once per step
    ``advance(f, dt, motion, paid)`` per-pair state in time, returning ``(dissipated, unpaid)``
    energies (``rewind()`` undoes it for the midpoint corrector).

    Declarations: :attr:`reach` pair range in units of ``a_i + a_j`` (0: one-body); :attr:`couples`
    puts off-diagonal blocks into the solve by itself; :attr:`iterates` has discrete states revised
    after each solve. Defaults do nothing, so an effect implements only what it has.
    """

    name = "effect"
    reach = 0.0
    couples = False
    iterates = False

    def on_pairs_rebuilt(self, old_keys: np.ndarray, new_keys: np.ndarray) -> None:
        """Carry per-pair state over to a new pair list."""

    def prepare(self, f: Frame, dt: float) -> float:
        return 0.0

    def assemble(self, f: Frame, dt: float) -> None:
        pass

    def revise(self, f: Frame, vel: np.ndarray, dt: float) -> tuple[int, int]:
        """``(switches, states)``: how many discrete states must switch, out of how many."""
        return 0, 0

    def switched(self) -> np.ndarray | None:
        """The pairs whose resistance blocks the last :meth:`revise` changed (indices into the pair
        list), or None when the effect does not know."""
        return None

    def settle(self) -> None:
        pass

    def measure(self, f: Frame, vel: np.ndarray) -> Measurement:
        return Measurement()

    def advance(self, f: Frame, dt: float, motion: np.ndarray | None, paid: bool) -> tuple[float, float]:
        return 0.0, 0.0

    def rewind(self) -> None:
        """Undo the last :meth:`advance` (the midpoint scheme's predictor)."""

    def state(self):
        """A copy of the effect's per-pair state (None: stateless), for :meth:`restore`."""
        return None

    def restore(self, state) -> None:
        pass
