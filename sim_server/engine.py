"""The inertia-free particle engine: state, effects, velocity solve and time stepping.

Step order: the step ``dt`` is chosen first — ``disp_max`` over the previous step's largest
non-affine speed, never more than ``disp_max / peak_rate``, nor past the protocol's next phase
boundary or the next sample — because the implicit springs need it in the matrix. Then, per force
evaluation: pair list (rebuilt only when the skin may be crossed) -> pair geometry -> springs to the
geometry and first stick/slip guess (``prepare``) -> resistance and right-hand side (``assemble``)
-> solve ``(R_drag + R_lub + K dt) U' = F_contact - R_lub U_inf`` for the non-affine velocities ->
check Coulomb's law and solve again while contacts switch (stick/slip active set) -> stress and
dissipation (``measure``). If the solved speeds move something farther than ``REJECT x disp_max``
the step is redone shorter; so the step taken is the step the matrix was built with. Particles
move, strains advance by ``rate * dt``, positions wrap through the Lees-Edwards boundaries, and
tangential springs advance (return mapping of sliding ones). ``midpoint`` is the
predictor-corrector (Heun) variant: a second evaluation at the predicted state, then the average
of both velocities.

Units: a = 1 (small radius), eta = 1, time in 1/rate_ref; stress in eta * rate_ref.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.flows import Flow

from .effects import Contacts, Lubrication, StokesDrag
from .effects.base import Frame
from .geometry import le_shift, pair_geometry, wrap_positions
from .kernels.blocks import block_apply, block_inverse, pcg, to_csc
from .neighbours import PairList

#: a step is redone when its solved speeds move something farther than REJECT x disp_max
REJECT = 2.0


@dataclass(frozen=True)
class StepSettings:
    """Numerical settings of the stepper (validated at the scene edge)."""

    disp_max: float = 1e-3
    integrator: str = "euler"  # or "midpoint"
    solver: str = "cg"  # or "direct"
    tol: float = 1e-6
    max_iter: int = 2000
    skin: float = 0.3
    friction_passes: int = 8  # most solves of the stick/slip active set per evaluation
    friction_tolerance: float = 0.02  # fraction of contacts that may still switch when it stops


@dataclass
class Evaluation:
    """Velocities and measurements of one force evaluation."""

    vel: np.ndarray  # (n, dof) non-affine velocities
    stress_hydro: np.ndarray  # (3, 3) per volume
    stress_contact: np.ndarray  # (3, 3) per volume
    diss_lub: float  # power per volume
    diss_drag: float
    diss_contact: float  # numerical damping of the implicit springs, power per volume
    elastic: float  # elastic energy per volume
    contacts: int
    sliding: int
    max_overlap: float
    vmax: float  # largest non-affine speed (translation, a * rotation, contact slip)
    iterations: int
    rate_xy: float
    rate_zy: float
    slip: np.ndarray | None
    sliding_energy: float = 0.0  # spring energy removed by Coulomb clipping at this evaluation
    passes: int = 1  # velocity solves of the stick/slip active set
    diss_dashpot: float = 0.0  # LF_DEM's contact dashpot (physics.contacts.damping), power per volume


class Engine:
    """One periodic box of bidisperse spheres under a flow protocol.

    Parameters
    ----------
    positions : (n, 3) float64, length
    radii : (n,) float64, length
    box : (3,) float64, length
    effects : list of effect objects (:mod:`sim_server.effects`); StokesDrag is required
    rotation : bool, angular unknowns on (else rotations follow the vorticity)
    flow : protocol object with ``rates(t)`` and ``next_boundary(t)``
    settings : StepSettings
    """

    def __init__(self, positions, radii, box, effects, rotation: bool, flow: Flow, settings: StepSettings,
                 rate_ref: float = 1.0):
        self.pos = np.array(positions, dtype=np.float64)
        self.radii = np.array(radii, dtype=np.float64)
        self.box = np.array(box, dtype=np.float64)
        self.n = self.pos.shape[0]
        self.dof = 6 if rotation else 3
        self.settings = settings
        self.flow = flow
        self.rate_ref = float(rate_ref)
        self.time = 0.0  # time since the flow started
        self.strain_xy = 0.0
        self.strain_zy = 0.0
        self.steps = 0
        self.volume = float(np.prod(self.box))
        self.drag = next((e for e in effects if isinstance(e, StokesDrag)), None)
        if self.drag is None:
            raise ValueError("stokes_drag is required: it is the only resistance of an isolated particle")
        self.lub = next((e for e in effects if isinstance(e, Lubrication)), None)
        self.contacts = next((e for e in effects if isinstance(e, Contacts)), None)
        reach = self.lub.reach if self.lub else 1.0
        self.pairs = PairList(reach=reach, skin=settings.skin)
        self.frame = Frame(radii=self.radii, dof=self.dof, has_offdiagonal=self.lub is not None)
        self._drag_diag = self.drag.diagonal(self.radii, self.dof)
        self._drag_inv = np.empty_like(self._drag_diag)
        block_inverse(self._drag_diag, self._drag_inv)
        self._dinv = np.empty_like(self._drag_diag)
        self.vel = np.zeros((self.n, self.dof))  # warm start of the iterative solve
        self.solver_failures = 0
        # Springs are implicit (backward Euler) whenever a solve exists; the matrix needs the step
        # before the solve, so the step is chosen first and redone when it proves too long.
        self.implicit = self.lub is not None and self.contacts is not None
        self._explicit_cap = math.inf
        if self.contacts is not None and not self.implicit:
            self._explicit_cap = self.contacts.explicit_time_limit(float(self._drag_diag[:, 0, 0].min()),
                                                                   float(self.radii.max()))
        self._dt_next = self.dt_cap()
        self.rejected_steps = 0
        self.friction_unconverged = 0
        wrap_positions(self.pos, self.box, self.shift)

    # -- geometry -------------------------------------------------------------------------------
    @property
    def shift(self) -> np.ndarray:
        return le_shift(self.box, self.strain_xy, self.strain_zy)

    def _update_pairs(self) -> None:
        if not self.pairs.needs_rebuild():
            return
        old_keys = self.pairs.keys(self.n)
        self.pairs.build(self.pos, self.radii, self.box, self.shift)
        self.frame.resize_pairs(self.pairs.pi, self.pairs.pj)
        if self.contacts is not None:
            self.contacts.on_pairs_rebuilt(old_keys, self.pairs.keys(self.n))

    # -- one force evaluation --------------------------------------------------------------------
    def evaluate(self, pos: np.ndarray, strain_xy: float, strain_zy: float, t: float,
                 dt: float = 0.0) -> Evaluation:
        """Solve the velocities at configuration ``pos`` (pair list must be valid) and measure.

        ``dt`` is the step the implicit contact springs are integrated over (ignored without a
        solve). Frictional contacts are solved with a stick/slip active set: solve, check Coulomb's
        law at the end of the step, switch the contacts that violate it, solve again, until no
        contact switches (at most ``settings.friction_passes`` solves)."""
        f = self.frame
        f.rate_xy, f.rate_zy = self.flow.rates(t)
        pair_geometry(pos, self.radii, self.box, le_shift(self.box, strain_xy, strain_zy),
                      f.pi, f.pj, f.sep, f.dist, f.gap)
        f.diag = self._drag_diag.copy()
        f.rhs = np.zeros(self.n * self.dof)
        f.stress_hydro[:] = 0.0
        f.stress_contact[:] = 0.0
        sliding_energy = 0.0
        iterations = 0
        passes = 0
        c = self.contacts
        if self.lub is not None:
            f.off[:] = 0.0
            self.lub.assemble(f)
        implicit_dt = dt if self.implicit else 0.0
        if c is not None:
            sliding_energy = c.prepare(f)
        active_set = c is not None and c.frictional and self.implicit and dt > 0.0
        if active_set:
            c.guess_states(f, dt)
        base = (f.diag.copy(), f.off.copy(), f.rhs.copy()) if active_set else None
        while True:
            passes += 1
            if c is not None:
                c.assemble(f, implicit_dt)
            if self.lub is not None:
                x = self.vel.reshape(-1).copy()
                iterations += self._solve(f, x)
                vel = x.reshape(self.n, self.dof)
            else:
                x = np.empty(self.n * self.dof)
                block_apply(self._drag_inv, f.rhs, x)
                vel = x.reshape(self.n, self.dof)
            if not active_set:
                break
            switches = c.update_states(f, vel, dt)
            settled = switches <= self.settings.friction_tolerance * c.n_contacts
            if settled or passes >= self.settings.friction_passes:
                c.keep_solved_states()
                self.friction_unconverged += not settled
                break
            self.vel = vel  # warm start of the next pass
            f.diag, f.off, f.rhs = base[0].copy(), base[1].copy(), base[2].copy()
            f.stress_contact[:] = 0.0
        diss_lub = self.lub.measure(f, vel) if self.lub is not None else 0.0
        diss_drag = self.drag.dissipation(f, vel)
        diss_contact = c.measure(f, vel) if c is not None else 0.0
        vmax = float(np.sqrt(np.einsum("ij,ij->i", vel[:, :3], vel[:, :3]).max()))
        if self.dof == 6:
            vmax = max(vmax, float(np.sqrt((self.radii**2 * np.einsum("ij,ij->i", vel[:, 3:], vel[:, 3:])).max())))
        slip = None
        if c is not None and c.frictional:
            vmax = max(vmax, c.slip(f, vel))
            slip = c.slip_snapshot()
        v = self.volume
        return Evaluation(
            vel=vel, stress_hydro=f.stress_hydro / v, stress_contact=f.stress_contact / v,
            diss_lub=diss_lub / v, diss_drag=diss_drag / v, diss_contact=diss_contact / v,
            elastic=(c.energy / v) if c else 0.0, contacts=c.n_contacts if c else 0,
            sliding=c.n_sliding if c else 0, max_overlap=c.max_overlap if c else 0.0,
            vmax=vmax, iterations=iterations, rate_xy=f.rate_xy, rate_zy=f.rate_zy, slip=slip,
            sliding_energy=sliding_energy, passes=passes,
            diss_dashpot=(self.lub.dashpot_power / v) if self.lub is not None else 0.0)

    def _solve(self, f: Frame, x: np.ndarray) -> int:
        s = self.settings
        if s.solver == "direct":
            from scipy.sparse.linalg import spsolve

            x[:] = spsolve(to_csc(f.diag, f.off, f.pi, f.pj), f.rhs)
            return 1
        block_inverse(f.diag, self._dinv)
        # only pairs inside the lubrication cut-off couple particles: pass those alone
        act = np.flatnonzero(self.lub.active)
        it, _ = pcg(f.diag, f.off[act], f.pi[act], f.pj[act], self._dinv, f.rhs, x, s.tol, s.max_iter)
        if it < 0:
            # Not converged: fall back to the exact solve rather than move on a wrong velocity.
            from scipy.sparse.linalg import spsolve

            self.solver_failures += 1
            x[:] = spsolve(to_csc(f.diag, f.off, f.pi, f.pj), f.rhs)
            return -it
        return it

    # -- stepping -----------------------------------------------------------------------------
    def _affine(self, pos: np.ndarray, rate_xy: float, rate_zy: float) -> np.ndarray:
        u = np.zeros((self.n, 3))
        u[:, 0] = rate_xy * pos[:, 1]
        u[:, 2] = rate_zy * pos[:, 1]
        return u

    def dt_cap(self) -> float:
        """Largest step allowed by the flow (``disp_max / peak_rate``) and by explicit contacts."""
        return min(self.settings.disp_max / self.peak_rate(), self._explicit_cap)

    def peak_rate(self) -> float:
        """Upper bound of |rate| over the protocol, for the time-step cap (at least ``rate_ref``)."""
        return max(self.rate_ref, self.flow.peak_rate())

    def step(self, t_limit: float = math.inf) -> tuple[float, Evaluation, float]:
        """Advance one adaptive step, not past ``t_limit``; return ``(dt, evaluation, sliding energy)``.

        The step is chosen before the solve (the implicit springs need it): ``disp_max`` over the
        previous step's largest speed, capped by :meth:`dt_cap`, the protocol's next phase boundary
        and ``t_limit``. If the solved speeds then move something farther than
        ``REJECT x disp_max``, the step is redone with the step those speeds ask for. So the step
        taken is always the step the matrix was built with.

        The returned evaluation holds the step's velocities and its stress (the average of both
        evaluations for the midpoint scheme); the sliding energy is the sliding dissipation of the
        step (clipping to a shrinking cone plus the work of sliding forces, less spring energy gained).
        """
        s = self.settings
        self._update_pairs()
        cap = self.dt_cap()
        dt = min(self._dt_next, cap, self.flow.next_boundary(self.time) - self.time, t_limit - self.time)
        dt = max(dt, 0.0)
        slid = 0.0
        for _attempt in range(4):
            ev0 = self.evaluate(self.pos, self.strain_xy, self.strain_zy, self.time, dt)
            slid += ev0.sliding_energy
            if ev0.vmax * dt <= REJECT * s.disp_max:
                break
            self.rejected_steps += 1
            dt = s.disp_max / ev0.vmax
        self._dt_next = min(s.disp_max / max(ev0.vmax, 1e-300), cap)
        self.vel = ev0.vel.copy()
        disp0 = (self._affine(self.pos, ev0.rate_xy, ev0.rate_zy) + ev0.vel[:, :3]) * dt
        frictional = self.contacts is not None and self.contacts.frictional
        unpaid = 0.0
        if s.integrator == "midpoint":
            pos1 = self.pos + disp0
            sxy1, szy1 = self.strain_xy + ev0.rate_xy * dt, self.strain_zy + ev0.rate_zy * dt
            spring0 = self.contacts.spring.copy() if frictional else None
            if frictional:
                self.contacts.advance(self.frame, dt, ev0.slip, self.implicit)
            # rates at the end of the step, but from inside the same protocol phase
            t1 = self.time + dt
            ev1 = self.evaluate(pos1, sxy1, szy1, math.nextafter(t1, -math.inf) if dt > 0 else t1, dt)
            # ev1's clipping acts on the predicted springs, which are discarded: not dissipation
            disp1 = (self._affine(pos1, ev1.rate_xy, ev1.rate_zy) + ev1.vel[:, :3]) * dt
            self.pos += 0.5 * (disp0 + disp1)
            self.strain_xy += 0.5 * (ev0.rate_xy + ev1.rate_xy) * dt
            self.strain_zy += 0.5 * (ev0.rate_zy + ev1.rate_zy) * dt
            if frictional:
                # springs from the step's start with the mean slip and the corrector's states;
                # the geometry of the final state is applied by the next prepare()
                self.contacts.spring[:] = spring0
                d_slide, unpaid = self.contacts.advance(self.frame, dt, 0.5 * (ev0.slip + ev1.slip), self.implicit)
                slid += d_slide
            vel = 0.5 * (ev0.vel + ev1.vel)
            ev = _average(ev0, ev1, vel)
            self.vel = ev1.vel.copy()
        else:
            self.pos += disp0
            self.strain_xy += ev0.rate_xy * dt
            self.strain_zy += ev0.rate_zy * dt
            if frictional:
                d_slide, unpaid = self.contacts.advance(self.frame, dt, ev0.slip, self.implicit)
                slid += d_slide
            ev = ev0
        if unpaid and dt > 0:
            ev.diss_contact -= unpaid / (dt * self.volume)
        wrap_positions(self.pos, self.box, self.shift)
        self.pairs.advance(float(np.sqrt(np.einsum("ij,ij->i", ev.vel[:, :3], ev.vel[:, :3]).max())) * dt,
                           (abs(ev.rate_xy) + abs(ev.rate_zy)) * dt)
        self.time += dt
        self.steps += 1
        return dt, ev, slid


def _average(a: Evaluation, b: Evaluation, vel: np.ndarray) -> Evaluation:
    h = 0.5
    return Evaluation(
        vel=vel, stress_hydro=h * (a.stress_hydro + b.stress_hydro),
        stress_contact=h * (a.stress_contact + b.stress_contact),
        diss_lub=h * (a.diss_lub + b.diss_lub), diss_drag=h * (a.diss_drag + b.diss_drag),
        diss_contact=h * (a.diss_contact + b.diss_contact),
        elastic=b.elastic, contacts=b.contacts, sliding=b.sliding,
        max_overlap=max(a.max_overlap, b.max_overlap), vmax=max(a.vmax, b.vmax),
        iterations=a.iterations + b.iterations, rate_xy=h * (a.rate_xy + b.rate_xy),
        rate_zy=h * (a.rate_zy + b.rate_zy), slip=None, sliding_energy=a.sliding_energy,
        passes=a.passes + b.passes, diss_dashpot=h * (a.diss_dashpot + b.diss_dashpot))
