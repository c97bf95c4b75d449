"""The validated scene: frozen, typed values (:class:`Scene` and its tables), as the engine reads them.

Units: small-particle radius a = 1, solvent viscosity 1, time in units of 1/rate_ref. Each field's
bounds are checked here once, at the edge (pydantic); reading files, overrides and the messages
are :mod:`sim_server.scene`.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated, Any, Literal, Mapping, Optional, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    field_validator,
    model_validator,
)

from protocols.actuator import ActuatorLimits
from protocols.flows import FLOW_NAMES, FLOW_PARAMS

from .packing_limits import PHI_MAX
from .scene_messages import fmt_got, fmt_value
from .scene_toml import dumps_toml

__all__ = [
    "Scene",
    "SystemConfig",
    "LubricationConfig",
    "StokesDragConfig",
    "ContactsConfig",
    "ProtocolConfig",
    "RunConfig",
    "ControlConfig",
    "PlantConfig",
    "ProtocolName",
    "PROTOCOL_PARAMS",
    "EFFECTS",
    "StrictModel",
    "number",
    "integer",
    "BYTES_PER_PARTICLE",
    "max_particles",
    "total_memory_bytes",
]


def number(**constraints: Any) -> Any:
    """A finite float (ints accepted and converted; bools and strings rejected)."""
    return Annotated[float, Field(allow_inf_nan=False, **constraints)]


def integer(**constraints: Any) -> Any:
    """An integer (bools, floats and strings rejected)."""
    return Annotated[StrictInt, Field(**constraints)]


def _stiffness(value: Any) -> float | str:
    """A contact stiffness: a finite number > 0, or "auto" (:mod:`sim_server.stiffness`)."""
    if value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"must be a number > 0 or 'auto', got {fmt_got(value)}")
    if not math.isfinite(value):
        raise ValueError(f"must be a finite number, got {fmt_value(value)}")
    if value <= 0:
        raise ValueError(f"must be > 0 (or 'auto'), got {fmt_value(value)}")
    return float(value)


_STRICT = ConfigDict(extra="forbid", frozen=True, strict=True)


class StrictModel(BaseModel):
    """Frozen, no unknown keys, no type coercion."""

    model_config = _STRICT


BYTES_PER_PARTICLE = 16 * 1024
"""Generous estimate of the engine's memory per particle (bytes): positions, velocities, springs,
neighbour lists, the block-sparse resistance matrix (6x6 blocks for ~20 pairs) and solver vectors."""


def total_memory_bytes() -> int:
    """Physical memory of this machine, or the cgroup limit if that is lower (bytes)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 8 << 30
    for f in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(f).read_text().strip()
        except OSError:
            continue
        if text.isdigit() and 0 < int(text) < total:
            total = int(text)
    return int(total)


def max_particles() -> int:
    """Largest ``system.n`` accepted: half this machine's memory at :data:`BYTES_PER_PARTICLE` each."""
    return max(2, total_memory_bytes() // 2 // BYTES_PER_PARTICLE)


class SystemConfig(StrictModel):
    """Particles: n spheres, bidisperse with radii 1 and size_ratio; n at most :func:`max_particles`."""

    n: integer(ge=2) = 500

    @field_validator("n")
    @classmethod
    def _fits_in_memory(cls, v: int) -> int:
        limit = max_particles()
        if v > limit:
            raise ValueError(f"must be <= {limit} on this machine ({total_memory_bytes() / 2**30:.1f} GiB of "
                             f"memory, about {BYTES_PER_PARTICLE // 1024} KiB per particle), got {v}")
        return v

    phi: number(gt=0, lt=PHI_MAX) = 0.55  # the packing's limit, exclusive
    size_ratio: number(ge=1) = 1.4
    mixture: Literal["equal-volume", "equal-number"] = "equal-volume"
    seed: integer(ge=0) = 1


class LubricationConfig(StrictModel):
    """Pairwise hydrodynamic lubrication (regularised 1/(gap+delta)).

    ``form``: "jeffrey-onishi" (default) equals JO's leading-order resistance and stresslet at every
    gap (LF_DEM's), with a rigid rotation of a pair costing ``O(h^2 log h)``; "rigid" scales the
    lever arms to the centre distance so that rigid rotations cost nothing, and drifts from JO by
    O(h) away from contact (:mod:`sim_server.kernels.lubrication`).
    """

    model: Literal["full", "squeeze"] = "full"
    delta: number(gt=0) = 1e-3
    cutoff: number(gt=0) = 0.5
    form: Literal["jeffrey-onishi", "rigid"] = "jeffrey-onishi"


class StokesDragConfig(StrictModel):
    """One-body Stokes drag on each particle, scaled by ``weight``."""

    weight: number(gt=0) = 1.0


#: default normal stiffness (scene units): the phi 0.55 scenes' value (1e6 is measurably too soft there, docs/friction.md)
DEFAULT_KN = 1e7


class ContactsConfig(StrictModel):
    """Linear spring contacts; stiffness in units of 6 pi eta a rate_ref.

    ``kt`` defaults to ``kn / 2``; ``mu = 0`` means frictionless (no
    tangential springs). ``kn = "auto"`` lets the preshear choose kn so that
    the largest overlap is ``target_overlap`` (units of a), then freezes it
    (:mod:`sim_server.stiffness`); kt then follows kn / 2 and must not be set.

    ``stiffness``: "overlap" (default) — normal force ``kn x overlap`` and tangential ``kt x u``
    (lengths in units of the small radius a); "lfdem" — LF_DEM's convention, ``kn (a_i + a_j)/2 x
    overlap`` = ``kn ((a_i + a_j)/2)^2 x reduced overlap`` and ``kt (a_i + a_j)/2 x u``, so LF_DEM's
    parameter values run unchanged (1.2x / 1.4x stiffer small-large / large-large springs at size
    ratio 1.4).

    ``damping``: the normal resistance of a pair in contact. "lubrication" (default, the paper's
    Methods): the regularised lubrication 1/delta stays. "dashpot" (LF_DEM's default): the squeeze
    lubrication of an overlapping pair is replaced by a dashpot, its 1/(h + delta) by
    ``4 kn relaxation_time`` (LF_DEM's ``contact_relaxation_time``, units 1/rate_ref); with
    ``relaxation_time_tan > 0`` the tangential log(1/delta) gets ``+ 6 kt relaxation_time_tan``
    (LF_DEM's ``contact_relaxation_time_tan``; 0 = none, its default). Needs lubrication.
    """

    kn: Annotated[Union[float, str], PlainValidator(_stiffness)] = DEFAULT_KN
    kt: Optional[number(ge=0)] = DEFAULT_KN / 2  # None (only with kn = "auto"): kn / 2
    mu: number(ge=0) = 1.0
    target_overlap: number(gt=0, le=0.1) = 0.02
    stiffness: Literal["overlap", "lfdem"] = "overlap"
    damping: Literal["lubrication", "dashpot"] = "lubrication"
    relaxation_time: number(gt=0) = 1e-3
    relaxation_time_tan: number(ge=0) = 0.0

    @model_validator(mode="before")
    @classmethod
    def _default_kt(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "kt" not in data:
            kn = data.get("kn", DEFAULT_KN)
            if kn == "auto":
                data = {**data, "kt": None}
            elif isinstance(kn, (int, float)) and not isinstance(kn, bool) and math.isfinite(kn):
                data = {**data, "kt": float(kn) / 2}
        elif isinstance(data, Mapping) and data.get("kn") == "auto" and data.get("kt") is not None:
            raise ValueError("kt follows kn / 2 when kn = 'auto'; remove kt")
        return data

    @property
    def auto(self) -> bool:
        return self.kn == "auto"

    @property
    def frictional(self) -> bool:
        """Tangential springs exist: mu > 0 and kt > 0 (the engine's rule)."""
        return self.mu > 0 and (self.kt is None or self.kt > 0)


class RunConfig(StrictModel):
    """Run length, step control, sampling and velocity-solver settings."""

    strain: number(gt=0) = 5.0
    preshear: number(ge=0) = 1.0
    disp_max: number(gt=0) = 1e-3
    sample_every: number(gt=0) = 0.01
    integrator: Literal["euler", "midpoint"] = "euler"
    #: contact springs in the velocity solve over the step (backward Euler, stable at any
    #: stiffness) or explicit (LF_DEM's; with ``midpoint`` second order, but only stable while
    #: ``k dt`` stays below the pair's resistance: needs lubrication; :mod:`sim_server.engine`)
    springs: Literal["implicit", "explicit"] = "implicit"
    solver: Literal["cg", "cg-jacobi", "ldl", "direct"] = "cg"
    tol: number(gt=0) = 1e-6
    max_iter: integer(ge=1) = 2000
    #: the stick/slip active set solves until at most ``friction_tolerance`` of the contacts would
    #: still switch, at most ``friction_passes`` times; 0.02 (the default until 2026-12-24) counted
    #: up to 2 % of the contacts as sliding whose slip had reversed (sliding fraction 15-70 % high);
    #: 0 costs 1.5-2x a step and grows with N (docs/performance.md, *The active set's tolerance*)
    friction_passes: integer(ge=1) = 30
    friction_tolerance: number(ge=0, le=1) = 0.005
    #: solver tolerance of the active set's trial solves: once the states settle on a trial
    #: solution, the same system is solved on to ``tol`` and the states checked again (so the step
    #: ends as with ``tol`` throughout; about half the CG iterations, docs/performance.md); ``<= tol``:
    #: every solve to ``tol``. 1e-2 since 2026-12-24 (1e-3 before: 1.2-1.4x the CG iterations)
    friction_trial_tol: number(gt=0, lt=1) = 1e-2
    #: LF_DEM's stress split by velocity source at each sample window's end (one more solve per
    #: window; :mod:`sim_server.stress_split`); needs lubrication
    stress_split: StrictBool = False
    #: numba threads of the engine's kernels; 0: every core (os.cpu_count()). Default 1: two
    #: threads were slower than one on every measurement here (docs/performance.md, *Both cores*). Results are
    #: bit-identical run to run for a given count and agree to ``tol`` between counts
    threads: integer(ge=0) = 1


def _check_controller_params(table: dict) -> None:
    """``controller_params`` must encode on the wire (finite numbers) and stay small (it is announced)."""
    if len(table) > 16:
        raise ValueError(f"controller_params: {len(table)} plugins, at most 16")
    for plugin, params in table.items():
        if len(params) > 64:
            raise ValueError(f"controller_params.{plugin}: {len(params)} parameters, at most 64")
        for k, v in params.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"controller_params.{plugin}.{k}: must be finite, got {v}")
            if isinstance(v, str) and len(v) > 256:
                raise ValueError(f"controller_params.{plugin}.{k}: string longer than 256 characters")


class ControlConfig(StrictModel):
    """Closed-loop control settings (``[control]``; only with ``protocol.name = "controlled"``).

    Strains are primary strain since the controlled protocol started (preshear
    excluded); frequencies are reduced frequencies ``omega gamma0 / rate``.

    * ``interval``: strain per control tick (one StressSample per tick).
    * ``setpoint``: the eta_r set point, or ``setpoint_schedule``:
      ``[[strain, value], ...]`` with non-decreasing strains, piecewise
      constant (the value of the last entry whose strain is <= the current
      strain; the first value before the first entry).  At most one of the two.
    * ``omega_min`` / ``omega_max``: actuator limits; ``max_step``: largest
      change of omega per tick.  Commands outside them are rejected.
    * ``initial_omega``: omega before the first command (default: the
      protocol's ``omega``).
    * ``failsafe``: ``"hold"`` (keep the last omega) or ``"ramp"`` (move towards
      ``safe_omega`` by at most ``max_step`` per tick) when the controller is lost.
    * ``command_timeout_s``: wall seconds without a command (lockstep: waiting
      for one tick's command) after which the controller counts as lost.
    * ``physical_rate``: the primary shear rate of the real device, 1/s (maps
      simulation time to wall time in ``realtime`` mode).
    * ``snapshot_every``: publish a StateSnapshot every this many ticks (0: never).
    * ``steady_shear_eta``: the steady-shear eta_r (= dissipation per strain W_SS) at this
      phi, if known, to compare the controlled run's dissipation with (the surrogate plant
      knows its own).
    * ``controller_params``: plugin parameters per plugin name, e.g. ``{ pid = { kp = 0.06 } }``:
      the gains suit this plant's eta_r scale (the plugins' defaults suit the surrogate's).
      The server announces the whole table in its ``started`` event; each controller host
      applies the entry of the plugin it runs (its own ``--param`` win; docs/wire.md). At most
      16 plugins of 64 parameters, finite numbers, strings of at most 256 characters.
    """

    interval: number(gt=0) = 0.05
    setpoint: Optional[number(gt=0)] = None
    setpoint_schedule: Optional[list[Annotated[list[number()], Field(min_length=2, max_length=2)]]] = None
    omega_min: number(ge=0) = ActuatorLimits.omega_min  # the actuator's defaults, stated there once
    omega_max: number(gt=0) = ActuatorLimits.omega_max
    max_step: number(gt=0) = ActuatorLimits.max_step
    initial_omega: Optional[number(ge=0)] = None
    failsafe: Literal["hold", "ramp"] = "hold"
    safe_omega: number(ge=0) = 0.0
    command_timeout_s: number(gt=0) = 5.0
    physical_rate: number(gt=0) = 1.0
    snapshot_every: integer(ge=0) = 10
    steady_shear_eta: Optional[number(gt=0)] = None
    controller_params: dict[str, dict[str, Union[StrictBool, StrictInt, StrictFloat, StrictStr]]] = {}

    @model_validator(mode="after")
    def _consistent(self) -> "ControlConfig":
        if self.setpoint is not None and self.setpoint_schedule is not None:
            raise ValueError("give either setpoint or setpoint_schedule, not both")
        if self.omega_min > self.omega_max:
            raise ValueError(f"omega_min ({self.omega_min}) must be <= omega_max ({self.omega_max})")
        if not self.omega_min <= self.safe_omega <= self.omega_max:
            raise ValueError(f"safe_omega ({self.safe_omega}) must lie in [omega_min, omega_max]")
        if self.initial_omega is not None and not self.omega_min <= self.initial_omega <= self.omega_max:
            raise ValueError(f"initial_omega ({self.initial_omega}) must lie in [omega_min, omega_max]")
        _check_controller_params(self.controller_params)
        if self.setpoint_schedule is not None:
            sched = self.setpoint_schedule
            if not sched:
                raise ValueError("setpoint_schedule must not be empty")
            for i, (strain, value) in enumerate(sched):
                if strain < 0 or value <= 0:
                    raise ValueError(f"setpoint_schedule[{i}]: need strain >= 0 and value > 0")
                if i and strain < sched[i - 1][0]:
                    raise ValueError("setpoint_schedule strains must be non-decreasing")
        return self

    def setpoint_at(self, strain: float) -> float | None:
        """The set point (eta_r) in force at ``strain`` (None if the scene has none)."""
        if self.setpoint_schedule is None:
            return self.setpoint
        value = self.setpoint_schedule[0][1]
        for s0, v in self.setpoint_schedule:
            if s0 <= strain + 1e-12:
                value = v
            else:
                break
        return value


class PlantConfig(StrictModel):
    """What the server steps (``[plant]``): ``model = "engine"`` (the particle engine, default)
    or ``"surrogate"`` (the reduced model of ``protocols.surrogate``), with its parameters
    inline (``params``) and/or from a TOML/JSON file (``file``; inline values win)."""

    model: Literal["engine", "surrogate"] = "engine"
    file: Optional[StrictStr] = None
    params: dict[str, Any] = Field(default_factory=dict)


ProtocolName = Literal[FLOW_NAMES]  # type: ignore[valid-type]

#: Parameters each protocol takes (``make_flow(name, **params)``), in order: the protocols' own table.
PROTOCOL_PARAMS: dict[str, tuple[str, ...]] = FLOW_PARAMS

#: Effect names in the order ``Scene.effects()`` reports them.
EFFECTS = ("lubrication", "stokes_drag", "contacts", "friction", "rotation")


class ProtocolConfig(StrictModel):
    """Deformation protocol: ``name`` plus only the parameters it uses.

    ``params`` is meant to be passed on as ``make_flow(name, **params)``;
    treat it as read-only.
    """

    name: ProtocolName = "SS"
    params: dict[str, float | int] = Field(default_factory=lambda: {"rate": 1.0})

    def __hash__(self) -> int:
        return hash((self.name, tuple(sorted(self.params.items()))))


class Scene(StrictModel):
    """A fully validated scene.  Absent effects are ``None`` (rotation: False)."""

    name: StrictStr
    description: StrictStr = ""
    system: SystemConfig
    lubrication: Optional[LubricationConfig] = None
    stokes_drag: Optional[StokesDragConfig] = None
    contacts: Optional[ContactsConfig] = None
    rotation: StrictBool = False
    protocol: ProtocolConfig
    run: RunConfig
    control: Optional[ControlConfig] = None
    plant: PlantConfig = PlantConfig()
    source: StrictStr = ""

    def __hash__(self) -> int:
        return hash(dumps_toml(self.to_dict()))

    def effects(self) -> list[str]:
        """Names of the present effects, e.g. ["lubrication", "contacts", "friction"]."""
        out = []
        if self.lubrication is not None:
            out.append("lubrication")
        if self.stokes_drag is not None:
            out.append("stokes_drag")
        if self.contacts is not None:
            out.append("contacts")
            if self.contacts.mu > 0:
                out.append("friction")
        if self.rotation:
            out.append("rotation")
        return out

    def to_dict(self) -> dict[str, Any]:
        """The fully resolved scene as a plain, TOML-serialisable dict.

        Every key is written out (defaults filled); absent effects are
        ``False``.  Loading it again gives an equal scene.
        """
        physics: dict[str, Any] = {}
        for key in ("lubrication", "stokes_drag", "contacts"):
            cfg = getattr(self, key)
            physics[key] = cfg.model_dump(exclude_none=True) if cfg is not None else False
        physics["rotation"] = {"present": True} if self.rotation else False
        out = {
            "name": self.name,
            "description": self.description,
            "system": self.system.model_dump(),
            "physics": physics,
            "protocol": {"name": self.protocol.name, **self.protocol.params},
            "run": self.run.model_dump(),
        }
        if self.control is not None:
            out["control"] = self.control.model_dump(exclude_none=True)
        if self.plant != PlantConfig():
            out["plant"] = self.plant.model_dump(exclude_none=True)
        return out

    def to_toml(self) -> str:
        """``to_dict()`` written as TOML text (loadable by ``load_scene``)."""
        return dumps_toml(self.to_dict())
