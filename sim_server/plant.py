"""The plants the simulation service can step, one control tick at a time.

A plant owns the scene's ``controlled`` protocol (:class:`protocols.flows.ControlledOscillatory`)
and advances by one control interval (primary strain) per call of :meth:`Plant.advance`, returning
one sample row whose keys are the :class:`protocols.wire.StressSample` measurement fields
(:data:`protocols.wire_messages.SAMPLE_FIELDS`).
Commands go through :meth:`Plant.set_command`, which the service calls only at tick boundaries,
so a command takes effect exactly at the start of a tick.

* :class:`EnginePlant` runs the particle engine (``sim_server.simulation``): it first
  preshears the packing (steady shear, ``run.preshear`` strain, not sampled), then the
  controlled protocol starts at time 0. Reported strains are counted from that start (the
  engine's own ``strain_xy`` includes the preshear, which the Lees-Edwards images need).
* :class:`SurrogatePlant` steps the reduced model of :mod:`protocols.surrogate` (instant).

Units are those of :mod:`protocols.wire`.
"""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from protocols.flows import ControlledOscillatory
from protocols.wire_messages import SAMPLE_FIELDS

from .scene import Scene

__all__ = ["Plant", "EnginePlant", "SurrogatePlant", "build_plant", "controlled_flow", "surrogate_params"]


class Plant(Protocol):
    """What the service needs from a plant."""

    flow: ControlledOscillatory
    time: float  # since the controlled protocol started, 1/rate_ref
    strain_xy: float  # primary strain since that start
    steady_shear_dissipation: float | None  # W_SS (eta_0 rate_ref) when known
    contact_stiffness: float | None  # kn the engine runs with (scene units; chosen if "auto"), or None

    def advance(self, d_time: float) -> dict[str, float]:
        """Advance by ``d_time`` (1/rate_ref) and return the sample row of that interval."""
        ...

    def set_command(self, omega: float | None, gamma0: float | None = None) -> None:
        """Apply a new reduced frequency / amplitude from the current time on."""
        ...

    def snapshot(self) -> dict[str, Any] | None:
        """Particle configuration (StateSnapshot fields without session/seq), or None."""
        ...


def controlled_flow(scene: Scene) -> ControlledOscillatory:
    """The scene's controlled protocol, starting at ``control.initial_omega`` when the scene sets it,
    else at ``protocol.omega`` (the one owner of the initial-omega rule)."""
    p = scene.protocol.params
    omega = scene.control.initial_omega if scene.control and scene.control.initial_omega is not None \
        else float(p["omega"])
    return ControlledOscillatory(rate=float(p["rate"]), gamma0=float(p["gamma0"]), omega=omega)


class EnginePlant:
    """The particle engine as a plant (see module docstring)."""

    def __init__(self, scene: Scene, progress=None):
        from .simulation import build_engine, preshear, run_windows  # numba import only when needed

        self._run_windows = run_windows
        self.engine = build_engine(scene)
        self.rate = float(scene.protocol.params["rate"])
        self.flow = controlled_flow(scene)
        self.steady_shear_dissipation = (
            scene.control.steady_shear_eta if scene.control is not None else None
        )
        self.engine.flow = self.flow
        preshear(self.engine, scene, progress)
        self._sxy0 = self.engine.strain_xy
        self._szy0 = self.engine.strain_zy

    @property
    def time(self) -> float:
        return self.engine.time

    @property
    def contact_stiffness(self) -> float | None:
        contacts = self.engine.effect("contacts")
        return contacts.kn_scene if contacts is not None else None

    @property
    def strain_xy(self) -> float:
        return self.engine.strain_xy - self._sxy0

    def set_command(self, omega: float | None, gamma0: float | None = None) -> None:
        self.flow.set_command(self.engine.time, omega=omega, gamma0=gamma0)

    def advance(self, d_time: float) -> dict[str, float]:
        """One sample window of ``d_time``: the simulation's sample row (:mod:`sim_server.simulation`)
        restricted to the wire's fields, with strains counted from the protocol's start and the
        actuator's values of the window."""
        omega, gamma0 = self.flow.omega, self.flow.gamma0
        row = self._run_windows(self.engine, d_time, d_time)[-1]
        rxy = row["rate_xy"]
        control = {
            "strain_xy": self.strain_xy, "strain_zy": self.engine.strain_zy - self._szy0,
            "omega": omega, "gamma0": gamma0,
            # power: window mean of the instantaneous power, cross-shear work included
            "dissipation_per_strain": row["power"] / rxy if abs(rxy) > 1e-12 else 0.0,
        }
        return {k: control[k] if k in control else row[k] for k in SAMPLE_FIELDS}

    def snapshot(self) -> dict[str, Any]:
        e = self.engine
        f = e.frame
        counts = np.zeros(e.n, dtype=np.int64)
        bonds, forces = [], []
        pi = getattr(f, "pi", None)
        contacts = e.effect("contacts")
        if contacts is not None and pi is not None and len(pi):
            pj, dist = f.pj, f.dist
            overlap = e.radii[pi] + e.radii[pj] - dist
            touching = overlap > 0
            counts += np.bincount(pi[touching], minlength=e.n)
            counts += np.bincount(pj[touching], minlength=e.n)
            # the contact network (as of the last force evaluation): touching pairs, kn * overlap
            bonds = np.stack([pi[touching], pj[touching]], axis=1).tolist()
            forces = (contacts.kn * overlap[touching]).tolist()
        shift = e.shift
        return {
            "time": e.time, "strain_xy": self.strain_xy, "strain_zy": e.strain_zy - self._szy0,
            "box": [float(x) for x in e.box], "shift": [float(shift[0]), float(shift[-1])],
            "positions": e.pos.tolist(), "radii": e.radii.tolist(), "contacts": counts.tolist(),
            "bonds": bonds, "bond_forces": forces,
        }


def surrogate_params(scene: Scene):
    """``SurrogateParams`` of the scene: defaults, then ``[plant] file``, then ``[plant] params``."""
    from protocols.surrogate import SurrogateParams

    data: dict[str, Any] = {}
    pc = scene.plant
    if pc.file:
        path = Path(pc.file)
        if not path.is_absolute() and scene.source and Path(scene.source).is_file():
            path = Path(scene.source).parent / path
        text = path.read_text(encoding="utf-8")
        loaded = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
        data.update(loaded.get("params", loaded) if isinstance(loaded, dict) else {})
    data.update(pc.params)
    return SurrogateParams.from_dict(data)


class SurrogatePlant:
    """The reduced model of :mod:`protocols.surrogate` as a plant.

    Measurements it does not model are reported as follows: ``sigma_xy = eta_r * rate``; the
    hydrodynamic part is the high-frequency limit ``eta_hi * rate`` (capped at ``sigma_xy``; OCS
    removes contact stress, docs/physics.md#what-the-paper-found), the contact part the rest; ``sigma_zy``, ``pressure``
    and ``contacts_per_particle`` are 0; ``dissipation_per_strain`` is the surrogate's ``W`` and
    ``power = W * rate``. Noise is drawn from a generator seeded with ``system.seed``.
    """

    def __init__(self, scene: Scene):
        from protocols import surrogate as sg

        self._sg = sg
        self.params = surrogate_params(scene).for_n(scene.system.n)
        self.phi = scene.system.phi
        self.rate = float(scene.protocol.params["rate"])
        self.flow = controlled_flow(scene)
        self.state = sg.initial_state(self.flow.omega, self.phi, self.params)
        self.rng = np.random.default_rng(scene.system.seed)
        self.time = 0.0
        self.steady_shear_dissipation = float(sg.eta_lo(self.phi, self.params))
        self.contact_stiffness = None
        self._eta_hi = float(sg.eta_hi(self.phi, self.params))

    @property
    def strain_xy(self) -> float:
        return self.rate * self.time

    def set_command(self, omega: float | None, gamma0: float | None = None) -> None:
        self.flow.set_command(self.time, omega=omega, gamma0=gamma0)

    def advance(self, d_time: float) -> dict[str, float]:
        omega, gamma0 = self.flow.omega, self.flow.gamma0
        t0 = self.time
        self.state, eta = self._sg.surrogate_step(self.state, omega, self.rate * d_time, self.params,
                                                  self.rng, self.phi)
        self.time = t0 + d_time
        szy0 = self.flow.strains(t0)[1]
        sxy, szy = self.flow.strains(self.time)
        w = self._sg.dissipation_per_strain(eta, omega, self.phi, self.params)
        sigma = eta * self.rate
        hydro = min(self._eta_hi * self.rate, sigma)
        return {
            "time": self.time, "strain_xy": sxy, "strain_zy": szy,
            "rate_xy": self.rate, "rate_zy": (szy - szy0) / d_time,
            "sigma_xy": sigma, "sigma_zy": 0.0, "sigma_xy_hydro": hydro, "sigma_xy_contact": sigma - hydro,
            "eta_r": eta if math.isfinite(eta) else math.nan, "pressure": 0.0, "power": w * self.rate,
            "omega": omega, "gamma0": gamma0, "dissipation_per_strain": w, "contacts_per_particle": 0.0,
        }

    def snapshot(self) -> None:
        return None


def build_plant(scene: Scene, progress=None) -> Plant:
    """The plant the scene asks for (``[plant] model``)."""
    if scene.plant.model == "surrogate":
        return SurrogatePlant(scene)
    return EnginePlant(scene, progress)
