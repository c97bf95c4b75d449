"""The inertia-free particle engine: state, the list of effects, velocity solve and time stepping.

The engine knows no effect by name: it walks its list of :class:`~sim_server.effects.base.Effect`
objects through the same small interface (the pair list's reach is the largest any effect needs;
a solve exists when some effect couples particles; effects with discrete states are solved as an
active set). Rotation is a property of the state (6 or 3 unknowns per particle).

Step order: the step ``dt`` is chosen first — ``disp_max`` over the previous step's largest
non-affine speed, never more than ``disp_max / peak_rate``, nor past the protocol's next phase
boundary or the next sample — because implicit springs need it in the matrix. Then, per force evaluation: pair list (rebuilt only when the skin may be crossed) ->
pair geometry -> every effect's ``prepare`` (per-pair state to the geometry) -> ``assemble``
(resistance blocks, forces, right-hand side) -> solve ``R U' = F - R_pair U_inf`` for the
non-affine velocities -> ``revise`` (friction's stick/slip states against Coulomb's law at the end
of the step; re-assemble and solve again while states switch) -> ``measure`` (stress,
dissipation). If the solved speeds move something farther than ``REJECT x disp_max`` the step is
redone shorter, so the step taken is the step the matrix was built with. Particles move, strains
advance by ``rate * dt``, positions wrap through the Lees-Edwards boundaries, and every effect
``advance``s its per-pair state (friction: return mapping of sliding springs). ``midpoint`` is the
predictor-corrector (Heun) variant: a second evaluation at the predicted state, then the average
of both velocities.

Springs (``settings.springs``). ``"implicit"`` (default): each evaluation puts the contact springs'
change over the step, ``k dt``, into the matrix (backward Euler; stable at any stiffness). Under
Heun's scheme that makes the two evaluations use the springs at the step's end and one step past
it; for one spring against a resistance R (``h = k dt / R``) the overlap then shrinks by
``1 - h + 1.5 h^2`` a step against the exact ``1 - h + h^2 / 2``: first order in the springs.
``"explicit"``: forces from the springs as they are (LF_DEM's contacts); Heun's mean of the two
is then the trapezoid, second order, but stable only while ``h`` stays below ~2, so the scene edge
allows it only with lubrication (its resistance bounds ``h`` at soft contacts such as LF_DEM's
``kn = 1e4``). The stick/slip states are then explicit too, as in LF_DEM's friction law: each
evaluation takes the states its effects guess before the solve (a spring on the cone slides, a
sliding contact whose last slip would not reach the cone sticks) and solves once, with no active
set; with implicit springs the states are iterated against the solve (:meth:`Engine.evaluate`).

Units: a = 1 (small radius), eta = 1, time in 1/rate_ref; stress in eta * rate_ref.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.flows import Flow

from .effects.base import Effect, Frame
from .evaluation import Evaluation, average, merge
from .geometry import le_shift, pair_geometry, wrap_positions
from .kernels.blocks import block_apply, block_inverse
from .kernels.solve import ITERATIVE, SOLVERS, PcgDilu, ReusedLDL, direct_solve, pcg_jacobi
from .kernels.speeds import speed_stats
from .neighbours import PairList

#: a step is redone when its solved speeds move something farther than REJECT x disp_max
REJECT = 2.0
#: fewest particles per thread (and per range of the parallel D-ILU order, :mod:`.kernels.dilu_parts`):
#: thinner slabs leave most particles on the slab boundaries, where the sweeps wait for each other
ROWS_PER_PART = 200


def resolve_threads(threads: int) -> int:
    """The kernels' thread count for ``run.threads``: 0 means every core numba may use
    (``NUMBA_NUM_THREADS``, by default ``os.cpu_count()``); more than that is refused."""
    import numba

    most = numba.config.NUMBA_NUM_THREADS
    if threads < 0:
        raise ValueError(f"run.threads must be 0 (all cores) or positive, got {threads}")
    if threads > most:
        raise ValueError(f"run.threads = {threads}, but this process can run at most {most} numba threads "
                         "(os.cpu_count() or NUMBA_NUM_THREADS)")
    return threads or most


@dataclass(frozen=True)
class StepSettings:
    """Numerical settings of the stepper (validated at the scene edge)."""

    disp_max: float = 1e-3
    integrator: str = "euler"  # or "midpoint"
    springs: str = "implicit"  # contact springs in the solve over the step, or "explicit" (module docstring)
    solver: str = "cg"  # D-ILU PCG; "cg-jacobi", "ldl", "direct" (:mod:`.kernels.solve`)
    tol: float = 1e-6
    max_iter: int = 2000
    skin: float = 0.3
    friction_passes: int = 30  # most solves of the stick/slip active set per evaluation
    friction_tolerance: float = 0.005  # fraction of contacts that may still switch when it stops
    friction_trial_tol: float = 1e-2  # solver tolerance of the active set's trial solves (tol if smaller)
    threads: int = 0  # numba threads of the kernels; 0: all the process may use (:func:`resolve_threads`)


class Engine:
    """One periodic box of bidisperse spheres under a flow protocol.

    Parameters
    ----------
    positions : (n, 3) float64, length
    radii : (n,) float64, length
    box : (3,) float64, length
    effects : list of :class:`~sim_server.effects.base.Effect`, walked in order; together they must
        give every particle a positive one-body resistance (the scene edge requires Stokes drag)
    rotation : bool, angular unknowns on (else rotations follow the vorticity)
    flow : protocol object with ``rates(t)`` and ``next_boundary(t)``
    settings : StepSettings

    The engine solves for the velocities only when some effect :attr:`~Effect.couples` particles
    (lubrication, the contacts' implicit springs); then every spring is implicit over the step
    (``implicit``) unless ``settings.springs`` is ``"explicit"``. Otherwise the system is block
    diagonal (one-body effects only).
    """

    def __init__(self, positions, radii, box, effects: list[Effect], rotation: bool, flow: Flow,
                 settings: StepSettings, rate_ref: float = 1.0):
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
        self.effects = list(effects)
        self.implicit = any(e.couples for e in self.effects)
        self.iterates = any(e.iterates for e in self.effects)
        reach = max((e.reach for e in self.effects), default=0.0)
        self.pairs = PairList(reach=reach, skin=settings.skin) if reach > 0 else None
        self.frame = Frame(radii=self.radii, dof=self.dof, has_offdiagonal=self.implicit)
        one_body = self._one_body_diagonal()
        if not np.all(one_body[:, range(self.dof), range(self.dof)] > 0):
            raise ValueError("every particle needs a positive one-body resistance (Stokes drag): "
                             "without it an isolated particle's velocity is undetermined")
        self._dinv = np.empty_like(one_body)
        self.vel = np.zeros((self.n, self.dof))  # warm start of the iterative solve
        self.solver_failures = 0
        if settings.solver not in SOLVERS:
            raise ValueError(f"unknown solver {settings.solver!r}: one of {', '.join(SOLVERS)}")
        # at most one thread per ROWS_PER_PART particles: below that a parallel region costs more
        # than its share of the work, and the D-ILU order has one range per thread
        self.threads = min(resolve_threads(settings.threads), max(1, self.n // ROWS_PER_PART))
        self._use_threads()
        self._pcg, self._ldl = PcgDilu(parts=self.threads), ReusedLDL()  # each keeps its analysis while the pair list lives
        self._dt_next = self.dt_cap()
        self.rejected_steps = 0
        self.friction_unconverged = 0
        self._first_solve_settles = False  # the last active set settled on its first solve
        wrap_positions(self.pos, self.box, self.shift)

    def effect(self, name: str) -> Effect | None:
        """The effect called ``name`` (None if the scene does not have it), for tools and tests."""
        return next((e for e in self.effects if e.name == name), None)

    def _one_body_diagonal(self) -> np.ndarray:
        """The resistance the effects give with no pairs listed (the isolated particles')."""
        probe = Frame(radii=self.radii, dof=self.dof, has_offdiagonal=True)
        probe.resize_pairs(np.empty(0, np.int64), np.empty(0, np.int64))
        probe.clear_system()
        for e in self.effects:
            e.assemble(probe, 0.0)
        return probe.diag

    def _use_threads(self) -> None:
        """Give numba this engine's thread count; numba keeps it per calling thread, so
        :meth:`step` sets it again (a service may step the engine from another thread)."""
        import numba

        if numba.get_num_threads() != self.threads:
            numba.set_num_threads(self.threads)

    # -- geometry -------------------------------------------------------------------------------
    @property
    def shift(self) -> np.ndarray:
        return le_shift(self.box, self.strain_xy, self.strain_zy)

    def _update_pairs(self) -> None:
        if self.pairs is None or not self.pairs.needs_rebuild():
            return
        old_keys = self.pairs.keys(self.n)
        self.pairs.build(self.pos, self.radii, self.box, self.shift)
        self.frame.resize_pairs(self.pairs.pi, self.pairs.pj)
        new_keys = self.pairs.keys(self.n)
        for e in self.effects:
            e.on_pairs_rebuilt(old_keys, new_keys)

    @property
    def _implicit_springs(self) -> bool:
        """Springs implicit over the step: ``settings.springs``, and only within a solve."""
        return self.implicit and self.settings.springs == "implicit"

    @property
    def _springs_paid(self) -> bool:
        """Whether the particles pay the springs' energy change in full: implicit springs, or
        explicit ones under Heun's scheme (the mean of the start and end forces, a trapezoid);
        explicit Euler springs gain ``k |v dt|^2 / 2`` a step unpaid."""
        return self._implicit_springs or self.settings.integrator == "midpoint"

    # -- one force evaluation --------------------------------------------------------------------
    def evaluate(self, pos: np.ndarray, strain_xy: float, strain_zy: float, t: float,
                 dt: float = 0.0) -> Evaluation:
        """Solve the velocities at configuration ``pos`` (pair list must be valid) and measure.

        ``dt`` is the step: implicit springs are integrated over it when a solve exists (explicit
        springs otherwise), and the states are checked at its end. Effects with discrete states
        (friction's stick/slip) are solved as an active set, with or without a solve, unless the
        springs are explicit (``settings.springs``; their states are then explicit: one solve): solve,
        let them revise their states against the solution, re-assemble them and solve again,
        until at most ``settings.friction_tolerance`` of their states would still switch (at most
        ``settings.friction_passes`` solves); the step then keeps the states it was solved with.
        While the states move, the solves stop at ``settings.friction_trial_tol``; once they
        settle on such a trial solution, the same system is solved on to ``settings.tol`` (its
        factorisation reused) and checked again, so the step always ends on a solution to
        ``tol``. The first solve is a full one when the last evaluation's first guess held."""
        f = self.frame
        f.rate_xy, f.rate_zy = self.flow.rates(t)
        f.pos, f.box = pos, self.box
        pair_geometry(pos, self.radii, self.box, le_shift(self.box, strain_xy, strain_zy),
                      f.pi, f.pj, f.sep, f.dist, f.gap)
        dt_matrix = dt if self._implicit_springs else 0.0
        prepared = sum(e.prepare(f, dt) for e in self.effects)
        f.clear_system()
        for e in self.effects:
            if not e.iterates:
                e.assemble(f, dt_matrix)
        active_set = self.iterates and dt > 0.0 and self.settings.springs == "implicit"  # module docstring
        fixed = f.save_system() if active_set else None
        s = self.settings
        iterations = passes = 0
        assemble, refine = True, False
        switched = None  # the pairs the last revision changed (None: unknown)
        while True:
            passes += 1
            # trial solves (iterative solvers only) while the states move; none when the first
            # guess tends to hold (a trial solve would only add a refinement)
            trial = (self.implicit and s.solver in ITERATIVE and active_set and not refine
                     and passes < s.friction_passes and not (passes == 1 and self._first_solve_settles))
            tol = max(s.tol, s.friction_trial_tol) if trial else s.tol
            if assemble:
                for e in self.effects:
                    if e.iterates:
                        e.assemble(f, dt_matrix)
            vel, it = self._solve(f, tol, reuse=not assemble, similar=passes > 1, changed=switched)
            iterations += it
            if not active_set:
                break
            switches = states = 0
            lists = []
            for e in self.effects:
                if e.iterates:
                    sw, m = e.revise(f, vel, dt)
                    switches, states = switches + sw, states + m
                    lists.append(e.switched())
            switched = None if any(x is None for x in lists) else np.concatenate([np.empty(0, np.int64), *lists])
            settled = switches <= s.friction_tolerance * states
            if passes == 1:
                self._first_solve_settles = settled
            if settled and tol > s.tol:
                # settled on a trial solution: solve the same system (states) to the full tolerance
                for e in self.effects:
                    e.settle()
                self.vel = vel
                refine, assemble = True, False
                continue
            if settled or passes >= s.friction_passes:
                for e in self.effects:
                    e.settle()
                self.friction_unconverged += not settled
                break
            self.vel = vel  # warm start of the next pass
            f.restore_system(fixed)
            assemble = True
        records = [e.measure(f, vel) for e in self.effects]
        umax, wmax, _, _ = speed_stats(vel, self.radii)
        vmax = max([umax, wmax] + [r.speed for r in records])
        v = self.volume
        diss, elastic, counts = merge(records, v)
        return Evaluation(
            vel=vel, stress_hydro=f.stress_hydro / v, stress_contact=f.stress_contact / v,
            dissipation=diss, elastic=elastic, counts=counts, vmax=vmax, iterations=iterations,
            rate_xy=f.rate_xy, rate_zy=f.rate_zy, motions=[r.motion for r in records],
            sliding_energy=prepared, passes=passes)

    def _solve(self, f: Frame, tol: float, reuse: bool = False, similar: bool = False,
               changed: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """The non-affine velocities (n, dof) of the assembled system and the solver iterations:
        block-diagonal inversion when no effect couples particles, else the ``solver`` of the
        settings (:mod:`.kernels.solve`): ``"cg"`` D-ILU(0) PCG, ``"cg-jacobi"`` block-Jacobi PCG,
        both warm-started from the last velocities; ``"ldl"`` reused sparse LDL^T; ``"direct"``
        SuperLU (also the fallback when PCG does not converge). ``reuse`` and ``similar``: the
        system is the last solve's, or the last solve's with some contacts switched (``changed``:
        those pairs, when the effects know them; :meth:`.kernels.solve.PcgDilu.solve`)."""
        x = np.empty(self.n * self.dof)
        if not self.implicit:
            block_inverse(f.diag, self._dinv)
            block_apply(self._dinv, f.rhs, x)
            return x.reshape(self.n, self.dof), 0
        s = self.settings
        if s.solver == "direct":
            x[:] = direct_solve(f)
            return x.reshape(self.n, self.dof), 1
        if s.solver == "ldl":  # the factorisation's symbolic part lives as long as the pair list
            x[:] = self._ldl.solve(f)
            return x.reshape(self.n, self.dof), 1
        x[:] = self.vel.reshape(-1)
        if s.solver == "cg-jacobi":
            it, _ = pcg_jacobi(f, x, tol, s.max_iter, self._dinv)
        elif s.solver == "cg":
            it, _ = self._pcg.solve(f, x, tol, s.max_iter, reuse, similar, changed)
        else:
            raise ValueError(f"unknown solver {s.solver!r}: one of {', '.join(SOLVERS)}")
        if it < 0:
            # Not converged: fall back to the exact solve rather than move on a wrong velocity.
            self.solver_failures += 1
            x[:] = direct_solve(f)
            it = -it
        return x.reshape(self.n, self.dof), it

    # -- stepping -----------------------------------------------------------------------------
    def _affine(self, pos: np.ndarray, rate_xy: float, rate_zy: float) -> np.ndarray:
        u = np.zeros((self.n, 3))
        u[:, 0] = rate_xy * pos[:, 1]
        u[:, 2] = rate_zy * pos[:, 1]
        return u

    def dt_cap(self) -> float:
        """Largest step the flow allows: ``disp_max / peak_rate``."""
        return self.settings.disp_max / self.peak_rate()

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
        self._use_threads()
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
        if s.integrator == "midpoint":
            pos1 = self.pos + disp0
            sxy1, szy1 = self.strain_xy + ev0.rate_xy * dt, self.strain_zy + ev0.rate_zy * dt
            for e, motion in zip(self.effects, ev0.motions):
                e.advance(self.frame, dt, motion, self._springs_paid)
            # rates at the end of the step, but from inside the same protocol phase
            t1 = self.time + dt
            ev1 = self.evaluate(pos1, sxy1, szy1, math.nextafter(t1, -math.inf) if dt > 0 else t1, dt)
            # ev1's clipping acts on the predicted springs, which are discarded: not dissipation
            disp1 = (self._affine(pos1, ev1.rate_xy, ev1.rate_zy) + ev1.vel[:, :3]) * dt
            self.pos += 0.5 * (disp0 + disp1)
            self.strain_xy += 0.5 * (ev0.rate_xy + ev1.rate_xy) * dt
            self.strain_zy += 0.5 * (ev0.rate_zy + ev1.rate_zy) * dt
            # per-pair state from the step's start with the mean motion and the corrector's states;
            # the geometry of the final state is applied by the next prepare()
            for e in self.effects:
                e.rewind()
            motions = [None if a is None else 0.5 * (a + b) for a, b in zip(ev0.motions, ev1.motions)]
            ev = average(ev0, ev1, 0.5 * (ev0.vel + ev1.vel))
            self.vel = ev1.vel.copy()
        else:
            self.pos += disp0
            self.strain_xy += ev0.rate_xy * dt
            self.strain_zy += ev0.rate_zy * dt
            motions = ev0.motions
            ev = ev0
        unpaid = 0.0
        for e, motion in zip(self.effects, motions):
            d_slide, d_unpaid = e.advance(self.frame, dt, motion, self._springs_paid)
            slid += d_slide
            unpaid += d_unpaid
        if unpaid and dt > 0:
            ev.book_unpaid(unpaid / (dt * self.volume))
        wrap_positions(self.pos, self.box, self.shift)
        if self.pairs is not None:
            self.pairs.advance(speed_stats(ev.vel, self.radii)[0] * dt,
                               (abs(ev.rate_xy) + abs(ev.rate_zy)) * dt)
        self.time += dt
        self.steps += 1
        return dt, ev, slid

