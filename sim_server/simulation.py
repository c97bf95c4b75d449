"""A scene run end to end: packing, preshear, protocol, samples and a summary.

Samples are time averages over windows of ``run.sample_every`` strain units (``rate_ref * t``);
steps are clipped to the window ends, so windows are exact. Sample columns and units:

=====================  =====================================================================
time                   time since the protocol started, 1/rate_ref (window end)
strain_xy, strain_zy   accumulated strains (window end)
rate_xy, rate_zy       window-mean rates, rate_ref
sigma_xy, sigma_zy     total shear stresses incl. solvent, eta rate_ref
sigma_xy_hydro, ...    lubrication part (and ``_contact`` the contact part), eta rate_ref
eta_r                  sigma_xy / rate_xy (NaN without primary shear)
pressure               particle pressure -tr(sigma_particles)/3, eta rate_ref
power                  power input per volume, the window mean of sigma_xy rate_xy + sigma_zy rate_zy
                       (instantaneous products, solvent included), eta rate_ref^2
diss_lub, diss_drag,   dissipated power per volume by lubrication, Stokes drag, sliding
diss_sliding,          (clipping to a shrinking Coulomb cone, and the work of sliding forces less
diss_contact           the spring energy they gained), and the numerical damping of the
                       backward-Euler springs (``diss_contact``, ``k (v dt)^2 / 2`` per step; it
                       vanishes as dt -> 0)
diss_solvent           the solvent's dissipation 2 eta E:E, window mean of rate_xy^2 + rate_zy^2
sigma_xy_hydro_lfdem,  LF_DEM's split of the shear stress by velocity source (``run.stress_split``; NaN
sigma_xy_dashpot_lfdem, otherwise), instantaneous at the window's end, eta rate_ref; the three sum to
sigma_xy_contact_lfdem the total incl. solvent, and /rate_xy they are LF_DEM's Viscosity(hydro, dashpot,
                       contact): ``_hydro`` the solvent plus the open pairs' lubrication stresslet at the
                       velocities the strain drives through them; ``_dashpot`` the open pairs' stresslet
                       at the velocities the touching pairs' affine resistance drives; ``_contact`` the
                       rest (springs, every touching pair's resistance, the open pairs' response to
                       the springs); :mod:`sim_server.stress_split`
diss_dashpot           dissipated power per volume of LF_DEM's contact dashpot
                       (``physics.contacts.damping = "dashpot"``; 0 otherwise); its stress is in the
                       ``_contact`` columns, a contact force
elastic_energy         contact spring energy per volume (window end)
contacts_per_particle  2 * contacts / n (window end); sliding_fraction: sliding / contacts
max_overlap            largest overlap in the window, units of a
dt                     mean time step in the window; steps, cg_iterations: per window;
solver_passes          velocity solves in the window (the stick/slip active set may solve a step
                       more than once; see :mod:`sim_server.engine`)
duration               length of the window, 1/rate_ref
power_xy, power_zy     window means of the *instantaneous* products sigma_xy rate_xy and
                       sigma_zy rate_zy (solvent included), eta rate_ref^2; their sum is the mean
                       power input ``power``.
t_primary              time of the window spent in primary shear (steps with rate_xy != 0), 1/rate_ref
strain_primary         primary strain accumulated in those steps (integral of rate_xy dt)
sigma_xy_primary,      time means of sigma_xy (solvent included) and of its lubrication and
sigma_xy_hydro_primary, contact parts over the primary-shear steps only, eta rate_ref
sigma_xy_contact_primary
eta_r_primary          integral(sigma_xy dt) / integral(rate_xy dt) over the primary-shear steps:
                       the AO viscosity of the paper (sigma_xy / rate_xy during the primary phases);
                       equal to eta_r for SS and SO (NaN if the window has no primary shear)
=====================  =====================================================================

Steps never straddle a protocol phase boundary (the engine clips them at ``flow.next_boundary``), so
the classification of each step as primary (``rate_xy != 0``) or not is exact for AO.
"""
from __future__ import annotations

import copy
import math
import time as _time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from protocols.flows import SteadyShear, make_flow

from .effects import Contacts, Friction, Lubrication, StokesDrag
from .engine import Engine, Evaluation, StepSettings
from .hardness import overlap_limit, stiffness_warning
from .ledger import energy_ledger, ledger_warning
from .packing import random_packing
from .scene import Scene
from .stiffness import KN_START, AutoStiffness
from .stress_split import split_by_velocity_source

COLUMNS = [
    "time", "strain_xy", "strain_zy", "rate_xy", "rate_zy", "sigma_xy", "sigma_zy",
    "sigma_xy_hydro", "sigma_xy_contact", "sigma_zy_hydro", "sigma_zy_contact", "eta_r", "pressure",
    "power", "diss_lub", "diss_drag", "diss_sliding", "diss_contact", "elastic_energy", "contacts_per_particle",
    "sliding_fraction", "max_overlap", "dt", "steps", "cg_iterations",
    # exact power and primary-phase accounting (appended; the keys above keep their meaning)
    "duration", "power_xy", "power_zy", "t_primary", "strain_primary", "sigma_xy_primary",
    "sigma_xy_hydro_primary", "sigma_xy_contact_primary", "eta_r_primary",
    "diss_solvent", "solver_passes",
    "diss_dashpot", "sigma_xy_hydro_lfdem", "sigma_xy_contact_lfdem",
]


def build_effects(scene: Scene) -> list:
    """The scene's effects as engine objects, in the order the engine walks them; absent effects are
    simply not in the list. Friction (the tangential springs) comes with frictional contacts."""
    effects: list = []
    if scene.stokes_drag is not None:
        effects.append(StokesDrag(scene.stokes_drag.weight))
    lub = contacts = None
    if scene.lubrication is not None:
        lc = scene.lubrication
        cc = scene.contacts
        dashpot = (cc.relaxation_time, cc.relaxation_time_tan) if cc is not None and cc.damping == "dashpot" else None
        lub = Lubrication(lc.model, lc.delta, lc.cutoff, lc.form, dashpot)
        effects.append(lub)
    if scene.contacts is not None:
        cc = scene.contacts
        kn = KN_START if cc.auto else cc.kn
        contacts = Contacts(kn, kn / 2 if cc.kt is None else cc.kt, cc.mu, cc.stiffness)
        effects.append(contacts)
        if contacts.frictional:
            effects.append(Friction(contacts))
    if lub is not None:
        lub.contacts = contacts  # the dashpot reads kn, kt (also while kn = "auto" moves)
    return effects


def build_engine(scene: Scene, positions=None, radii=None, box=None) -> Engine:
    """Engine for ``scene``, from a fresh seeded packing unless a configuration is given."""
    sysc = scene.system
    if positions is None:
        pk = random_packing(sysc.n, sysc.phi, sysc.size_ratio, sysc.mixture, sysc.seed)
        positions, radii, box = pk.positions, pk.radii, pk.box
    rate = float(scene.protocol.params["rate"])
    return Engine(positions, radii, box, build_effects(scene), scene.rotation,
                  make_flow(scene.protocol.name, **scene.protocol.params), step_settings(scene), rate_ref=rate)


def step_settings(scene: Scene) -> StepSettings:
    """The engine's step and solver settings from the scene's ``[run]`` table."""
    rc = scene.run
    return StepSettings(disp_max=rc.disp_max, integrator=rc.integrator, springs=rc.springs, solver=rc.solver,
                        tol=rc.tol, max_iter=rc.max_iter, friction_passes=rc.friction_passes,
                        friction_tolerance=rc.friction_tolerance, friction_trial_tol=rc.friction_trial_tol,
                        threads=rc.threads)


#: what a continued run may change (flattened scene keys, by prefix): the protocol, the step and
#: solver settings, and the contact stiffness (read by the contact effects at every call)
CONTINUABLE = ("protocol.", "run.", "physics.contacts.kn", "physics.contacts.kt")


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def check_continuable(origin: Scene, scene: Scene) -> bool:
    """Raise ``ValueError`` naming what ``scene`` changes beyond what :func:`continued` can (the
    protocol, the run settings, a fixed contact stiffness); return whether the stiffness changes."""
    a, b = _flat(origin.to_dict()), _flat(scene.to_dict())
    changed = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k) and k not in ("name", "description"))
    fixed = [k for k in changed if not k.startswith(CONTINUABLE)]
    if fixed:
        raise ValueError("a continued run changes only the protocol, the run settings and the contact "
                         f"stiffness; these differ from the preshorn run's: {', '.join(fixed)}")
    stiffness = any(k.startswith("physics.contacts.k") for k in changed)
    if stiffness and (scene.contacts.auto or scene.contacts.frictional != origin.contacts.frictional):
        raise ValueError("a continued run takes a fixed physics.contacts.kn, and kt > 0 exactly when "
                         "the preshorn run's was")
    return stiffness


def continued(engine: Engine, scene: Scene, origin: Scene) -> Engine:
    """A copy of ``engine`` (state, springs, clock), built and preshorn from ``origin``, that goes on
    under ``scene``'s protocol, reference rate, step settings and contact stiffness: paired
    comparisons (rate, step, kn) from one preshorn state. Anything else that differs (the system,
    another effect, mu, an automatic kn) raises ``ValueError`` naming it (:func:`check_continuable`):
    the engine's effects are built once and would silently keep the origin's."""
    stiffness = check_continuable(origin, scene)
    eng = copy.deepcopy(engine)
    eng.flow = make_flow(scene.protocol.name, **scene.protocol.params)
    eng.rate_ref = float(scene.protocol.params["rate"])
    eng.settings = step_settings(scene)
    if stiffness:
        eng.effect("contacts").set_stiffness(scene.contacts.kn, scene.contacts.kt)
    return eng


@dataclass
class _Window:
    """Time-weighted accumulator of one sample window."""

    t: float = 0.0
    steps: int = 0
    iters: int = 0
    s_h: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    s_c: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    d_lub: float = 0.0
    d_drag: float = 0.0
    d_contact: float = 0.0
    d_dashpot: float = 0.0
    d_solvent: float = 0.0
    passes: int = 0
    slid: float = 0.0
    max_overlap: float = 0.0
    work_xy: float = 0.0  # integral of sigma_xy rate_xy dt (solvent included)
    work_zy: float = 0.0
    t_pri: float = 0.0  # primary-shear steps only (rate_xy != 0)
    strain_pri: float = 0.0
    s_pri: float = 0.0  # integral of sigma_xy dt (solvent included)
    s_pri_h: float = 0.0
    s_pri_c: float = 0.0

    def add(self, dt: float, ev: Evaluation, slid: float) -> None:
        self.t += dt
        self.steps += 1
        self.iters += ev.iterations
        self.s_h += ev.stress_hydro * dt
        self.s_c += ev.stress_contact * dt
        self.d_lub += ev.diss_lub * dt
        self.d_drag += ev.diss_drag * dt
        self.d_contact += ev.diss_contact * dt
        self.d_dashpot += ev.diss_dashpot * dt
        self.d_solvent += (ev.rate_xy**2 + ev.rate_zy**2) * dt
        self.passes += ev.passes
        self.slid += slid
        self.max_overlap = max(self.max_overlap, ev.max_overlap)
        sh_xy, sc_xy = ev.stress_hydro[0, 1], ev.stress_contact[0, 1]
        sxy = sh_xy + sc_xy + ev.rate_xy  # solvent 2 eta E_xy = rate_xy
        szy = ev.stress_hydro[2, 1] + ev.stress_contact[2, 1] + ev.rate_zy
        self.work_xy += sxy * ev.rate_xy * dt
        self.work_zy += szy * ev.rate_zy * dt
        if ev.rate_xy != 0.0:
            self.t_pri += dt
            self.strain_pri += ev.rate_xy * dt
            self.s_pri += sxy * dt
            self.s_pri_h += sh_xy * dt
            self.s_pri_c += sc_xy * dt


def _row(engine: Engine, w: _Window, start_strains: tuple[float, float], last: Evaluation, volume: float) -> dict:
    t = max(w.t, 1e-300)
    rxy = (engine.strain_xy - start_strains[0]) / t
    rzy = (engine.strain_zy - start_strains[1]) / t
    s_h, s_c = w.s_h / t, w.s_c / t
    sigma = s_h + s_c
    sxy = sigma[0, 1] + rxy  # solvent 2 eta E_xy = rate_xy
    szy = sigma[2, 1] + rzy
    return {
        "time": engine.time, "strain_xy": engine.strain_xy, "strain_zy": engine.strain_zy,
        "rate_xy": rxy, "rate_zy": rzy, "sigma_xy": sxy, "sigma_zy": szy,
        "sigma_xy_hydro": s_h[0, 1], "sigma_xy_contact": s_c[0, 1],
        "sigma_zy_hydro": s_h[2, 1], "sigma_zy_contact": s_c[2, 1],
        "eta_r": sxy / rxy if abs(rxy) > 1e-12 else math.nan,
        "pressure": -np.trace(sigma) / 3.0,
        "power": (w.work_xy + w.work_zy) / t,
        "diss_lub": w.d_lub / t, "diss_drag": w.d_drag / t, "diss_sliding": w.slid / volume / t,
        "diss_contact": w.d_contact / t,
        "elastic_energy": last.elastic,
        "contacts_per_particle": 2.0 * last.contacts / engine.n,
        "sliding_fraction": last.sliding / last.contacts if last.contacts else 0.0,
        "max_overlap": w.max_overlap, "dt": w.t / max(w.steps, 1), "steps": w.steps,
        "cg_iterations": w.iters,
        "duration": w.t, "power_xy": w.work_xy / t, "power_zy": w.work_zy / t,
        "t_primary": w.t_pri, "strain_primary": w.strain_pri,
        "sigma_xy_primary": w.s_pri / w.t_pri if w.t_pri > 0 else math.nan,
        "sigma_xy_hydro_primary": w.s_pri_h / w.t_pri if w.t_pri > 0 else math.nan,
        "sigma_xy_contact_primary": w.s_pri_c / w.t_pri if w.t_pri > 0 else math.nan,
        "eta_r_primary": w.s_pri / w.strain_pri if abs(w.strain_pri) > 1e-300 else math.nan,
        "diss_solvent": w.d_solvent / t, "solver_passes": w.passes,
        "diss_dashpot": w.d_dashpot / t,
        "sigma_xy_hydro_lfdem": math.nan, "sigma_xy_dashpot_lfdem": math.nan, "sigma_xy_contact_lfdem": math.nan,
    }


def run_windows(engine: Engine, duration: float, sample_every: float,
                on_sample: Callable[[dict], None] | None = None, split: bool = False) -> list[dict]:
    """Advance ``engine`` by ``duration`` time units, returning one row per sample window; with
    ``split`` each row also gets LF_DEM's stress split at the window's end."""
    rows: list[dict] = []
    t_end = engine.time + duration
    n_windows = max(1, int(round(duration / sample_every)))
    for k in range(n_windows):
        t_stop = engine.time + (t_end - engine.time) / (n_windows - k)
        w = _Window()
        start = (engine.strain_xy, engine.strain_zy)
        last = None
        while engine.time < t_stop * (1 - 1e-14) and t_stop - engine.time > 1e-15:
            dt, ev, slid = engine.step(t_limit=t_stop)
            w.add(dt, ev, slid)
            last = ev
        if last is None:
            continue
        row = _row(engine, w, start, last, engine.volume)
        if split:
            sp = split_by_velocity_source(engine)
            row["sigma_xy_hydro_lfdem"], row["sigma_xy_dashpot_lfdem"] = sp.hydro[0, 1], sp.dashpot[0, 1]
            row["sigma_xy_contact_lfdem"] = sp.contact[0, 1]
        rows.append(row)
        if on_sample is not None:
            on_sample(row)
    return rows


def preshear_window(scene: Scene) -> float:
    """The preshear's window (strain): ``max(run.sample_every, run.preshear / 20)``."""
    return max(scene.run.sample_every, scene.run.preshear / 20)


def preshear(engine: Engine, scene: Scene, progress: Callable[[float], None] | None = None) -> None:
    """Shear the packing steadily for ``run.preshear`` strain units (not sampled), in windows of
    :func:`preshear_window`, then restart the protocol clock at 0 with the
    engine's own flow. Every run driver (``simulate``, the sweep runner, the server's engine plant)
    calls this, so all take the same steps from the same packing. ``progress(d_strain)`` is called
    after each window."""
    rc = scene.run
    if rc.preshear <= 0:
        return
    rate = float(scene.protocol.params["rate"])
    window = preshear_window(scene)
    protocol_flow = engine.flow
    auto = None
    if scene.contacts is not None and scene.contacts.auto:
        target = min(scene.contacts.target_overlap, overlap_limit(protocol_flow)[0])
        contacts = engine.effect("contacts")
        auto = AutoStiffness(target, contacts.kn_scene)

    def after_window(row: dict) -> None:
        if auto is not None:
            contacts.set_stiffness(auto.update(row["max_overlap"]))
        if progress is not None:
            progress(window)

    engine.flow = SteadyShear(rate=rate)
    try:
        run_windows(engine, rc.preshear / rate, window / rate, after_window)
    finally:
        engine.flow = protocol_flow
    if auto is not None:
        contacts.set_stiffness(auto.freeze(engine.peak_rate(), rate))
    engine.time = 0.0


@dataclass
class RunResult:
    rows: list[dict]
    summary: dict


def simulate(scene: Scene, strain: float | None = None, progress: Callable[[float], None] | None = None,
             engine: Engine | None = None, on_sample: Callable[[dict], None] | None = None,
             rows: list[dict] | None = None) -> RunResult:
    """Run a scene: preshear (steady shear, not sampled), then the protocol for ``strain`` units.

    ``progress(d_strain)`` is called after each sample window (preshear included) and
    ``on_sample(row)`` for each protocol sample as soon as it is complete. Rows are appended to
    ``rows`` (a fresh list if None): a caller that keeps the list keeps what was computed when the
    run is interrupted.
    """
    engine = engine or build_engine(scene)
    rc = scene.run
    rate = float(scene.protocol.params["rate"])
    strain = rc.strain if strain is None else float(strain)
    rows = [] if rows is None else rows
    wall0 = _time.perf_counter()
    step0 = engine.steps
    preshear(engine, scene, progress)

    def sample(row: dict) -> None:
        rows.append(row)
        if on_sample is not None:
            on_sample(row)
        if progress is not None:
            progress(rc.sample_every)

    run_windows(engine, strain / rate, rc.sample_every / rate, sample, split=rc.stress_split)
    summary = summarize(scene, engine, rows, strain, rc.preshear, _time.perf_counter() - wall0,
                        engine.steps - step0)
    return RunResult(rows=rows, summary=summary)


def summarize(scene: Scene, engine: Engine, rows: list[dict], strain: float, preshear: float,
              wall_s: float, steps: int) -> dict:
    """The run summary: mean eta_r over the second half of ``rows`` with its block SEM, cost per unit
    strain (preshear included, packing excluded), the largest overlap seen in the samples and, when
    it is too large for the protocol, a warning (:mod:`sim_server.hardness`); the energy ledger of
    the samples and, when it does not close or the contacts create energy, a warning
    (:mod:`sim_server.ledger`); the step controller's and the stick/slip active set's counts."""
    eta = np.array([r["eta_r"] for r in rows], dtype=float)
    max_overlap = max((r["max_overlap"] for r in rows), default=0.0)
    half = eta[len(eta) // 2:]
    half = half[np.isfinite(half)]
    total_strain = strain + preshear
    ledger = energy_ledger(rows)
    return {
        "scene": scene.name, "n": engine.n,
        "phi": float(4.0 / 3.0 * math.pi * np.sum(engine.radii**3) / engine.volume),  # as simulated
        "strain": strain, "preshear": preshear,
        "eta_r_mean": float(half.mean()) if half.size else math.nan,
        "eta_r_sem": _block_sem(half),
        "steps": steps, "wall_s": wall_s,
        "wall_s_per_strain": wall_s / total_strain if total_strain > 0 else math.nan,
        "steps_per_strain": steps / total_strain if total_strain > 0 else math.nan,
        "max_overlap": max_overlap,
        "stiffness_warning": stiffness_warning(max_overlap, engine.flow) if scene.contacts is not None else None,
        "kn": engine.effect("contacts").kn_scene if scene.contacts is not None else None,
        "kn_auto": bool(scene.contacts is not None and scene.contacts.auto),
        "energy": ledger,
        "energy_warning": ledger_warning(ledger, scene.run.springs),
        "solver_fallbacks": engine.solver_failures,
        "rejected_steps": engine.rejected_steps,
        "solver_passes_per_step": (sum(r["solver_passes"] for r in rows) / max(sum(r["steps"] for r in rows), 1)
                                   if rows else math.nan),
        "friction_unsettled": engine.friction_unconverged,
        "effects": scene.effects(),
        "integrator": scene.run.integrator, "springs": scene.run.springs, "solver": scene.run.solver,
        "threads": engine.threads,
        "samples": len(rows),
    }


def _block_sem(x: np.ndarray, blocks: int = 5) -> float:
    """Standard error of the mean from ``blocks`` contiguous block averages (NaN if too short)."""
    if x.size < 2 * blocks:
        return math.nan
    means = np.array([b.mean() for b in np.array_split(x, blocks)])
    return float(means.std(ddof=1) / math.sqrt(blocks))
