"""Pairwise lubrication (see :mod:`sim_server.kernels.lubrication` for the model), and LF_DEM's
contact dashpot, which replaces the squeeze lubrication of an overlapping pair when selected."""
from __future__ import annotations

import numpy as np

from ..kernels import lubrication as k
from ..kernels.modes import assemble_modes, mode_forces
from .base import Effect, Frame, Measurement


class Lubrication(Effect):
    """Leading-order Jeffrey-Onishi lubrication, ``model`` "full" or "squeeze" (X^A only).

    Parameters: ``delta`` regularisation of the gap (``1/h -> 1/(h + delta)``), ``cutoff`` the
    dimensionless gap beyond which the pair exerts nothing, ``form`` "jeffrey-onishi" or "rigid"
    (lever arms, see the kernel module).

    Contact dashpot (LF_DEM, ``contact_relaxation_time``): with ``dashpot = (tau_n, tau_t)`` and
    :attr:`contacts` set to the :class:`~sim_server.effects.contacts.Contacts` effect, an
    overlapping pair's ``1/(h + delta)`` becomes ``4 kn tau_n`` and (``tau_t > 0``) its
    ``log(1/delta)`` gets ``+ 6 kt tau_t``, kn and kt read from the contacts at every assembly
    (scene units, so ``kn = "auto"`` is followed). The dashpot is a contact force: its stresslet
    goes to ``stress_contact`` and its dissipation to :attr:`dashpot_power`, apart from the
    lubrication's.
    """

    name = "lubrication"
    couples = True

    def __init__(self, model: str = "full", delta: float = 1e-3, cutoff: float = 0.5,
                 form: str = "jeffrey-onishi", dashpot: tuple[float, float] | None = None):
        # the scene checked these where they came in (sim_server/scene_model.py)
        assert model in ("full", "squeeze"), f"lubrication model must be 'full' or 'squeeze', got {model!r}"
        assert form in ("jeffrey-onishi", "rigid"), \
            f"lubrication form must be 'jeffrey-onishi' or 'rigid', got {form!r}"
        assert dashpot is None or (dashpot[0] > 0 and dashpot[1] >= 0), \
            f"contact dashpot relaxation times must be tau_n > 0, tau_t >= 0, got {dashpot!r}"
        self.full = model == "full"
        self.model = model
        self.form = form
        self.rigid = form == "rigid"
        self.delta = float(delta)
        self.cutoff = float(cutoff)
        self.dashpot = dashpot
        self.contacts = None  # the Contacts effect, for kn and kt of the dashpot
        self.dashpot_power = 0.0  # dissipation of the dashpot at the last measure (absolute)
        self.active = np.zeros(0, dtype=np.int8)  # (m,) 1 for pairs inside the cut-off
        self._coef = np.zeros((0, 5))
        self._dash = np.zeros((0, 5))
        self._resist = np.zeros((0, 5))  # coef + dash (the betas), assembled in one pass
        self._force = np.zeros((0, 3))

    @property
    def reach(self) -> float:
        """Interaction range in units of ``a_i + a_j``."""
        return 1.0 + 0.5 * self.cutoff

    def _dashpot_coefficients(self) -> tuple[float, float]:
        if self.dashpot is None or self.contacts is None:
            return 0.0, 0.0
        c = self.contacts
        return 4.0 * c.kn_scene * self.dashpot[0], 6.0 * c.kt_scene * self.dashpot[1]

    def assemble(self, f: Frame, dt: float = 0.0) -> None:
        m = f.pi.shape[0]
        if self.active.shape[0] != m:
            self.active = np.zeros(m, dtype=np.int8)
            self._coef = np.zeros((m, 5))
            self._dash = np.zeros((m, 5))
            self._force = np.zeros((m, 3))
        cx, cy = self._dashpot_coefficients()
        k.lubrication_coefficients(f.pi, f.pj, f.dist, f.gap, f.radii, self.delta, self.cutoff, self.full,
                                   self._coef, self.active, self.rigid, cx, cy, self._dash)
        resistance = self._coef
        if cx > 0.0 or cy > 0.0:  # lubrication and dashpot in one pass: the resistance is linear in the betas
            if getattr(self, "_resist", None) is None or self._resist.shape != self._coef.shape:
                self._resist = np.empty_like(self._coef)  # sized to the pairs (absent from older checkpoints)
            resistance = self._resist
            k.with_dashpot(self._coef, self._dash, resistance)
        assemble_modes(f.pi, f.pj, f.sep, f.dist, resistance, f.dof, f.rate_xy, f.rate_zy, f.diag, f.off, f.rhs)
        np.maximum(f.coupled, self.active, out=f.coupled)

    def measure(self, f: Frame, vel: np.ndarray) -> Measurement:
        """Add the hydrodynamic pair stresslets to ``f.stress_hydro`` (the dashpot's to
        ``f.stress_contact``, its power to :attr:`dashpot_power`); report the dissipated powers
        (``lub`` and ``dashpot``)."""
        self._force[:] = 0.0
        out = mode_forces(f.pi, f.pj, f.sep, f.dist, self._coef, f.dof, f.rate_xy, f.rate_zy, vel,
                          f.stress_hydro, self._force)
        self.dashpot_power = 0.0
        if self.dashpot is not None and self._dash.any():
            self.dashpot_power = mode_forces(f.pi, f.pj, f.sep, f.dist, self._dash, f.dof, f.rate_xy,
                                             f.rate_zy, vel, f.stress_contact, self._force)
        return Measurement(dissipation={"lub": out, "dashpot": self.dashpot_power})
