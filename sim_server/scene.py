"""Scene files: TOML descriptions of a simulation, validated once at load.

A *scene* says which particles are simulated (``[system]``), which physical
effects act on them (``[physics.*]``), how the box is deformed
(``[protocol]``) and how the run is integrated and sampled (``[run]``).
Units: small-particle radius a = 1, solvent viscosity 1, time in units of
1/rate_ref.

Scenes are read from TOML, optionally modified by dotted-key overrides
(``physics.contacts.mu=0.5``), and validated into frozen, typed values
(:class:`Scene`).  Every problem is reported as a :class:`SceneError` whose
message names the scene, the dotted key and the problem in plain words::

    scene 'steady-shear': physics.contacts.mu: must be >= 0, got -1

Public API
----------
``list_scenes()``                     built-in scenes as (name, description), sorted
``load_scene(name_or_path, overrides=())``   built-in name or .toml path -> Scene
``scene_from_dict(data, name, overrides=())`` validate an in-memory scene table
``parse_override("a.b=1")``           -> (["a", "b"], 1)
``dumps_toml(table)``                 minimal TOML writer (used by Scene.to_toml)
``Scene.to_dict()`` / ``Scene.to_toml()`` / ``Scene.effects()``

Physics effects (``lubrication``, ``stokes_drag``, ``contacts``, ``rotation``)
are present only when the scene says so: a missing table, a table with
``present = false`` or the value ``false`` in place of the table all mean
"absent"; ``true`` in place of the table means "present with defaults".
Keys in a table whose ``present = false`` are still checked, so typos are
caught and re-enabling it (``--set physics.lubrication.present=true``) uses
them.
"""
from __future__ import annotations

import difflib
import math
import os
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Mapping, Optional, Sequence, Union

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PlainValidator,
    StrictBool,
    StrictInt,
    StrictStr,
    ValidationError,
    field_validator,
    model_validator,
)

__all__ = [
    "SceneError",
    "Scene",
    "SystemConfig",
    "LubricationConfig",
    "StokesDragConfig",
    "ContactsConfig",
    "ProtocolConfig",
    "RunConfig",
    "ControlConfig",
    "PlantConfig",
    "PROTOCOL_PARAMS",
    "EFFECTS",
    "list_scenes",
    "load_scene",
    "scene_from_dict",
    "parse_override",
    "dumps_toml",
]


class SceneError(ValueError):
    """A scene could not be loaded.

    ``str(err)`` is the user-facing message.  ``err.scene`` is the scene label
    (e.g. ``"scene 'steady-shear'"``) and ``err.problems`` a list of
    ``(dotted_key, problem)`` pairs (empty for file-level errors).
    """

    def __init__(self, message: str, *, scene: str = "", problems: Sequence[tuple[str, str]] = ()):
        super().__init__(message)
        self.scene = scene
        self.problems = list(problems)


# ---------------------------------------------------------------------------
# field types
# ---------------------------------------------------------------------------

def _num(**constraints: Any) -> Any:
    """A finite float (ints accepted and converted; bools and strings rejected)."""
    return Annotated[float, Field(allow_inf_nan=False, **constraints)]


def _int(**constraints: Any) -> Any:
    return Annotated[StrictInt, Field(**constraints)]


def _stiffness(value: Any) -> float | str:
    """A contact stiffness: a finite number > 0, or "auto" (:mod:`sim_server.stiffness`)."""
    if value == "auto":
        return "auto"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"must be a number > 0 or 'auto', got {_fmt_got(value)}")
    if not math.isfinite(value):
        raise ValueError(f"must be a finite number, got {_fmt_value(value)}")
    if value <= 0:
        raise ValueError(f"must be > 0 (or 'auto'), got {_fmt_value(value)}")
    return float(value)


_STRICT = ConfigDict(extra="forbid", frozen=True, strict=True)


class _Model(BaseModel):
    model_config = _STRICT


# ---------------------------------------------------------------------------
# validated value types
# ---------------------------------------------------------------------------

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


class SystemConfig(_Model):
    """Particles: n spheres, bidisperse with radii 1 and size_ratio; n at most :func:`max_particles`."""

    n: _int(ge=2) = 500

    @field_validator("n")
    @classmethod
    def _fits_in_memory(cls, v: int) -> int:
        limit = max_particles()
        if v > limit:
            raise ValueError(f"must be <= {limit} on this machine ({total_memory_bytes() / 2**30:.1f} GiB of "
                             f"memory, about {BYTES_PER_PARTICLE // 1024} KiB per particle), got {v}")
        return v

    phi: _num(gt=0, le=0.64) = 0.55
    size_ratio: _num(ge=1) = 1.4
    mixture: Literal["equal-volume", "equal-number"] = "equal-volume"
    seed: _int(ge=0) = 1


class LubricationConfig(_Model):
    """Pairwise hydrodynamic lubrication (regularised 1/(gap+delta)).

    ``form``: "jeffrey-onishi" (default) equals JO's leading-order resistance and stresslet at every
    gap (LF_DEM's), with a rigid rotation of a pair costing ``O(h^2 log h)``; "rigid" scales the
    lever arms to the centre distance so that rigid rotations cost nothing, and drifts from JO by
    O(h) away from contact (:mod:`sim_server.kernels.lubrication`).
    """

    model: Literal["full", "squeeze"] = "full"
    delta: _num(gt=0) = 1e-3
    cutoff: _num(gt=0) = 0.5
    form: Literal["jeffrey-onishi", "rigid"] = "jeffrey-onishi"


class StokesDragConfig(_Model):
    """One-body Stokes drag on each particle, scaled by ``weight``."""

    weight: _num(gt=0) = 1.0


class ContactsConfig(_Model):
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

    kn: Annotated[Union[float, str], PlainValidator(_stiffness)] = 1e6
    kt: Optional[_num(ge=0)] = 5e5  # None (only with kn = "auto"): kn / 2
    mu: _num(ge=0) = 1.0
    target_overlap: _num(gt=0, le=0.1) = 0.02
    stiffness: Literal["overlap", "lfdem"] = "overlap"
    damping: Literal["lubrication", "dashpot"] = "lubrication"
    relaxation_time: _num(gt=0) = 1e-3
    relaxation_time_tan: _num(ge=0) = 0.0

    @model_validator(mode="before")
    @classmethod
    def _default_kt(cls, data: Any) -> Any:
        if isinstance(data, Mapping) and "kt" not in data:
            kn = data.get("kn", 1e6)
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


class RunConfig(_Model):
    """Run length, step control, sampling and velocity-solver settings."""

    strain: _num(gt=0) = 5.0
    preshear: _num(ge=0) = 1.0
    disp_max: _num(gt=0) = 1e-3
    sample_every: _num(gt=0) = 0.01
    integrator: Literal["euler", "midpoint"] = "euler"
    solver: Literal["cg", "cg-jacobi", "ldl", "direct"] = "cg"
    tol: _num(gt=0) = 1e-6
    max_iter: _int(ge=1) = 2000
    friction_passes: _int(ge=1) = 8
    friction_tolerance: _num(ge=0, le=1) = 0.02
    #: LF_DEM's stress split by velocity source at each sample window's end (one more solve per
    #: window; :mod:`sim_server.stress_split`); needs lubrication
    stress_split: StrictBool = False


class ControlConfig(_Model):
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
    """

    interval: _num(gt=0) = 0.05
    setpoint: Optional[_num(gt=0)] = None
    setpoint_schedule: Optional[list[Annotated[list[_num()], Field(min_length=2, max_length=2)]]] = None
    omega_min: _num(ge=0) = 0.0
    omega_max: _num(gt=0) = 20.0
    max_step: _num(gt=0) = 2.0
    initial_omega: Optional[_num(ge=0)] = None
    failsafe: Literal["hold", "ramp"] = "hold"
    safe_omega: _num(ge=0) = 0.0
    command_timeout_s: _num(gt=0) = 5.0
    physical_rate: _num(gt=0) = 1.0
    snapshot_every: _int(ge=0) = 10
    steady_shear_eta: Optional[_num(gt=0)] = None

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


class PlantConfig(_Model):
    """What the server steps (``[plant]``): ``model = "engine"`` (the particle engine, default)
    or ``"surrogate"`` (the reduced model of ``protocols.surrogate``), with its parameters
    inline (``params``) and/or from a TOML/JSON file (``file``; inline values win)."""

    model: Literal["engine", "surrogate"] = "engine"
    file: Optional[StrictStr] = None
    params: dict[str, Any] = Field(default_factory=dict)


ProtocolName = Literal["SS", "SO", "biaxial", "AO", "oscillation", "controlled"]

#: Parameters each protocol takes (``make_flow(name, **params)``), in order.
PROTOCOL_PARAMS: dict[str, tuple[str, ...]] = {
    "SS": ("rate",),
    "SO": ("rate", "gamma0", "omega"),
    "biaxial": ("rate", "gamma0", "omega", "omega_pri", "delta"),
    "AO": ("rate", "gamma0", "Gamma", "n", "alpha"),
    "oscillation": ("rate", "gamma0", "omega"),
    "controlled": ("rate", "gamma0", "omega"),
}

#: Effect names in the order ``Scene.effects()`` reports them.
EFFECTS = ("lubrication", "stokes_drag", "contacts", "friction", "rotation")


class ProtocolConfig(_Model):
    """Deformation protocol: ``name`` plus only the parameters it uses.

    ``params`` is meant to be passed on as ``make_flow(name, **params)``;
    treat it as read-only.
    """

    name: ProtocolName = "SS"
    params: dict[str, float | int] = Field(default_factory=lambda: {"rate": 1.0})

    def __hash__(self) -> int:
        return hash((self.name, tuple(sorted(self.params.items()))))


class Scene(_Model):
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


# ---------------------------------------------------------------------------
# input (file) schema: the same tables plus the ``present`` switch
# ---------------------------------------------------------------------------

class _LubricationTable(LubricationConfig):
    present: StrictBool = True


class _StokesDragTable(StokesDragConfig):
    present: StrictBool = True


class _ContactsTable(ContactsConfig):
    present: StrictBool = True


class _RotationTable(_Model):
    present: StrictBool = True


class _PhysicsTable(_Model):
    lubrication: Optional[_LubricationTable] = None
    stokes_drag: Optional[_StokesDragTable] = None
    contacts: Optional[_ContactsTable] = None
    rotation: Optional[_RotationTable] = None


class _ProtocolTable(_Model):
    name: ProtocolName = "SS"
    rate: _num(gt=0) = 1.0
    gamma0: _num(ge=0) = 0.01
    omega: _num(ge=0) = 1.0  # reduced frequency omega * gamma0 / rate
    omega_pri: _num(ge=0) = 0.0  # biaxial: reduced frequency of the primary axis
    delta: _num() = 0.0  # biaxial: phase (rad)
    n: _int(ge=1) = 1  # AO
    alpha: _num(gt=0, lt=1) = 0.5  # AO
    Gamma: _num(gt=0) = 0.01  # AO


class _SceneFile(_Model):
    name: Annotated[StrictStr, Field(min_length=1)]
    description: StrictStr = ""
    system: SystemConfig = SystemConfig()
    physics: _PhysicsTable = _PhysicsTable()
    protocol: _ProtocolTable = _ProtocolTable()
    run: RunConfig = RunConfig()
    control: Optional[ControlConfig] = None
    plant: PlantConfig = PlantConfig()


_PHYSICS_EFFECTS = tuple(_PhysicsTable.model_fields)
_SECTION_ORDER = tuple(_SceneFile.model_fields)

# keys allowed at each table, for "did you mean" suggestions
_KEYS: dict[tuple[str, ...], tuple[str, ...]] = {
    (): tuple(_SceneFile.model_fields),
    ("system",): tuple(SystemConfig.model_fields),
    ("physics",): _PHYSICS_EFFECTS,
    ("physics", "lubrication"): tuple(_LubricationTable.model_fields),
    ("physics", "stokes_drag"): tuple(_StokesDragTable.model_fields),
    ("physics", "contacts"): tuple(_ContactsTable.model_fields),
    ("physics", "rotation"): tuple(_RotationTable.model_fields),
    ("protocol",): tuple(_ProtocolTable.model_fields),
    ("run",): tuple(RunConfig.model_fields),
    ("control",): tuple(ControlConfig.model_fields),
    ("plant",): tuple(PlantConfig.model_fields),
}


# ---------------------------------------------------------------------------
# error messages
# ---------------------------------------------------------------------------

def _fmt_value(v: Any) -> str:
    """A value as the user wrote it (TOML-ish)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, Mapping):
        return "a table"
    if isinstance(v, list):
        return "an array"
    return repr(v)


def _fmt_got(v: Any) -> str:
    if isinstance(v, bool):
        return f"boolean {_fmt_value(v)}"
    if isinstance(v, str):
        return f"string {_fmt_value(v)}"
    return _fmt_value(v)


def _fmt_bound(x: Any) -> str:
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


def _suggest(word: str, options: Sequence[str]) -> str | None:
    match = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    if match:
        return match[0]
    lowered = {o.lower(): o for o in options}
    match = difflib.get_close_matches(word.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[match[0]] if match else None


def _only_used_by(param: str) -> list[str]:
    return [p for p, names in PROTOCOL_PARAMS.items() if param in names]


def _quote_list(items: Sequence[str]) -> str:
    q = [f"'{i}'" for i in items]
    return q[0] if len(q) == 1 else ", ".join(q[:-1]) + " and " + q[-1]


def _describe(err: Mapping[str, Any]) -> str:
    """One pydantic error in plain words (without the key)."""
    kind = err["type"]
    loc = tuple(str(p) for p in err["loc"])
    got = err.get("input")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        options = _KEYS.get(loc[:-1], ())
        hint = _suggest(loc[-1], options)
        if hint:
            return f"unknown key (did you mean '{hint}'?)"
        if options:
            return f"unknown key (allowed: {', '.join(options)})"
        return "unknown key"
    if kind == "missing":
        return "required key is missing"
    if kind == "value_error":
        return str(ctx.get("error", err.get("msg", "")))
    if kind in ("float_type", "float_parsing"):
        return f"must be a number, got {_fmt_got(got)}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return f"must be an integer, got {_fmt_got(got)}"
    if kind in ("bool_type", "bool_parsing"):
        return f"must be true or false, got {_fmt_got(got)}"
    if kind == "string_type":
        return f"must be a string, got {_fmt_got(got)}"
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "finite_number":
        return f"must be a finite number, got {_fmt_value(got)}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        if len(loc) == 2 and loc[0] == "physics":
            return f"must be a table or true/false, got {_fmt_got(got)}"
        return f"must be a table, got {_fmt_got(got)}"
    if kind == "literal_error":
        expected = ctx.get("expected", "")
        msg = f"must be {expected}, got {_fmt_got(got)}"
        if isinstance(got, str):
            hint = _suggest(got, re.findall(r"'([^']*)'", expected))
            if hint:
                msg += f" (did you mean '{hint}'?)"
        return msg
    bounds = {
        "greater_than": (">", "gt"),
        "greater_than_equal": (">=", "ge"),
        "less_than": ("<", "lt"),
        "less_than_equal": ("<=", "le"),
    }
    if kind in bounds:
        op, name = bounds[kind]
        return f"must be {op} {_fmt_bound(ctx.get(name))}, got {_fmt_value(got)}"
    msg = str(err.get("msg", kind))
    return msg[:1].lower() + msg[1:]


def _raise(label: str, problems: list[tuple[str, str]]) -> None:
    if len(problems) == 1:
        key, msg = problems[0]
        text = f"{label}: {key}: {msg}" if key else f"{label}: {msg}"
    else:
        lines = [f"{key}: {msg}" if key else msg for key, msg in problems]
        text = f"{label}: {len(problems)} problems:\n  " + "\n  ".join(lines)
    raise SceneError(text, scene=label, problems=problems)


# ---------------------------------------------------------------------------
# overrides
# ---------------------------------------------------------------------------

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def parse_override(text: str) -> tuple[list[str], object]:
    """Parse ``"physics.contacts.mu=0.5"`` into ``(["physics", "contacts", "mu"], 0.5)``.

    The value is read as a TOML value (``0.5``, ``true``, ``"full"``,
    ``[1, 2]``); a bare word that is not valid TOML is taken as a string
    (``protocol.name=SO``).  Raises SceneError if there is no '=' or the key
    is not a dotted sequence of bare TOML keys.
    """
    if not isinstance(text, str) or "=" not in text:
        raise SceneError(
            f"override {text!r}: expected KEY=VALUE, e.g. physics.contacts.mu=0.5"
        )
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    parts = [p.strip() for p in key.split(".")]
    if not key or any(not p for p in parts):
        raise SceneError(f"override {text!r}: the key has an empty part (write e.g. physics.contacts.mu=0.5)")
    bad = [p for p in parts if not _BARE_KEY.match(p)]
    if bad:
        raise SceneError(f"override {text!r}: {bad[0]!r} is not a valid key (letters, digits, '_' and '-' only)")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, ValueError, RecursionError):  # ValueError: an integer too long
        value = raw
    return parts, value


def _apply_override(data: dict[str, Any], path: list[str], value: Any) -> tuple[str, str] | None:
    """Set ``path`` to ``value`` in the raw scene table; returns (key, problem) or None."""
    node = data
    for i, part in enumerate(path[:-1]):
        child = node.get(part)
        is_effect = i == 1 and path[0] == "physics" and part in _PHYSICS_EFFECTS
        if child is None:
            child = node[part] = {}
        elif isinstance(child, bool) and is_effect:
            # `lubrication = false` then `lubrication.delta = ...`: stays absent
            # until `present = true` is set.
            child = node[part] = {"present": child}
        elif not isinstance(child, dict):
            return (".".join(path[: i + 1]),
                    f"is {_fmt_got(child)}, not a table (cannot set '{'.'.join(path)}')")
        node = child
    last = path[-1]
    is_effect = len(path) == 2 and path[0] == "physics" and last in _PHYSICS_EFFECTS
    if is_effect and isinstance(value, bool) and isinstance(node.get(last), dict):
        # switch an existing table on/off, keeping its settings
        node[last]["present"] = value
    else:
        node[last] = value
    return None


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------

def _prepare(data: dict[str, Any]) -> tuple[dict[str, Any], list[tuple[tuple[str, ...], str]]]:
    """Normalise the raw table before pydantic sees it.

    * ``physics.<effect> = true|false`` -> ``{"present": true|false}``
    * protocol parameters that the chosen protocol does not use are reported
      (and removed, so they are not reported twice).
    """
    data = dict(data)
    problems: list[tuple[tuple[str, ...], str]] = []
    physics = data.get("physics")
    if isinstance(physics, dict):
        physics = dict(physics)
        for effect in _PHYSICS_EFFECTS:
            if isinstance(physics.get(effect), bool):
                physics[effect] = {"present": physics[effect]}
        data["physics"] = physics
    protocol = data.get("protocol")
    if isinstance(protocol, dict):
        name = protocol.get("name", "SS")
        if isinstance(name, str) and name in PROTOCOL_PARAMS:
            used = PROTOCOL_PARAMS[name]
            protocol = dict(protocol)
            for key in list(protocol):
                if key != "name" and key not in used and _only_used_by(key):
                    problems.append(
                        (("protocol", key),
                         f"only used by {_quote_list(_only_used_by(key))}, not by '{name}'")
                    )
                    del protocol[key]
            data["protocol"] = protocol
    return data, problems


def _validate(data: Any, label: str, default_name: str, source: str,
              overridden: Sequence[tuple[str, ...]] = ()) -> Scene:
    if not isinstance(data, dict):
        _raise(label, [("", "a scene must be a TOML table")])
    data = dict(data)
    data.setdefault("name", default_name)
    data, early = _prepare(data)
    found: list[tuple[tuple[str, ...], str]] = list(early)
    parsed: _SceneFile | None = None
    try:
        parsed = _SceneFile.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors(include_url=False):
            found.append((tuple(str(p) for p in err["loc"]), _describe(err)))
    if found:
        def order(item: tuple[tuple[str, ...], str]) -> int:
            head = item[0][0] if item[0] else ""
            return _SECTION_ORDER.index(head) if head in _SECTION_ORDER else len(_SECTION_ORDER)

        problems = []
        for loc, msg in sorted(found, key=order):
            if any(loc[: len(o)] == o or o[: len(loc)] == loc for o in overridden):
                msg += " (set by override)"
            problems.append((".".join(loc), msg))
        _raise(label, problems)
    assert parsed is not None
    if parsed.control is not None and parsed.protocol.name != "controlled":
        _raise(label, [("control", f"needs protocol.name = 'controlled', got '{parsed.protocol.name}'")])
    if parsed.plant.model == "surrogate" and parsed.control is None:
        _raise(label, [("plant.model", "'surrogate' needs a [control] table")])
    drag = parsed.physics.stokes_drag
    if drag is None or not drag.present:
        _raise(label, [("physics.stokes_drag", "is required: it is the only resistance of an isolated particle "
                        "(without it the velocity of a particle with no neighbour is undetermined)")])
    contacts = parsed.physics.contacts
    if contacts is not None and contacts.present and contacts.auto and parsed.run.preshear <= 0:
        _raise(label, [("physics.contacts.kn", "'auto' is chosen during the preshear: needs run.preshear > 0")])
    lubr = parsed.physics.lubrication
    if (contacts is not None and contacts.present and contacts.damping == "dashpot"
            and (lubr is None or not lubr.present)):
        _raise(label, [("physics.contacts.damping", "'dashpot' replaces the lubrication at contact: needs physics.lubrication")])
    if parsed.run.stress_split and (lubr is None or not lubr.present):
        _raise(label, [("run.stress_split", "the split by velocity source needs a velocity solve: needs physics.lubrication")])
    return _build(parsed, source)


def _build(f: _SceneFile, source: str) -> Scene:
    ph = f.physics

    def on(table: BaseModel | None, cls: type[BaseModel]) -> Any:
        if table is None or not table.present:  # type: ignore[attr-defined]
            return None
        return cls(**table.model_dump(exclude={"present"}))

    proto = f.protocol
    params = {k: getattr(proto, k) for k in PROTOCOL_PARAMS[proto.name]}
    return Scene(
        name=f.name,
        description=f.description,
        system=f.system,
        lubrication=on(ph.lubrication, LubricationConfig),
        stokes_drag=on(ph.stokes_drag, StokesDragConfig),
        contacts=on(ph.contacts, ContactsConfig),
        rotation=ph.rotation is not None and ph.rotation.present,
        protocol=ProtocolConfig(name=proto.name, params=params),
        run=f.run,
        control=f.control,
        plant=f.plant,
        source=source,
    )


def _with_overrides(data: dict[str, Any], overrides: Sequence[str], label: str) -> tuple[dict, list]:
    if isinstance(overrides, str):
        overrides = [overrides]
    data = _deepcopy(data)
    paths: list[tuple[str, ...]] = []
    problems: list[tuple[str, str]] = []
    for text in overrides:
        try:
            path, value = parse_override(text)
        except SceneError as exc:
            _raise(label, [("", str(exc))])
        problem = _apply_override(data, path, value)
        if problem:
            problems.append((problem[0], f"{problem[1]} (override {text!r})"))
        paths.append(tuple(path))
    if problems:
        _raise(label, problems)
    # Switching the protocol by override (`protocol.name=SS` on the `so`
    # scene) drops the scene's parameters that the new protocol does not use;
    # parameters set by overrides themselves are still checked.
    protocol = data.get("protocol")
    if ("protocol", "name") in paths and isinstance(protocol, dict):
        name = protocol.get("name")
        if isinstance(name, str) and name in PROTOCOL_PARAMS:
            for key in list(protocol):
                if (key != "name" and key not in PROTOCOL_PARAMS[name] and _only_used_by(key)
                        and ("protocol", key) not in paths):
                    del protocol[key]
    return data, paths


def _deepcopy(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _deepcopy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deepcopy(v) for v in x]
    return x


def scene_from_dict(data: Mapping[str, Any], name: str = "<dict>",
                    overrides: Sequence[str] = (), source: str = "") -> Scene:
    """Validate an in-memory scene table (e.g. ``Scene.to_dict()`` output)."""
    label = f"scene '{data.get('name', name) if isinstance(data, Mapping) else name}'"
    if not isinstance(data, Mapping):
        _raise(label, [("", "a scene must be a table")])
    raw, paths = _with_overrides(dict(data), overrides, label)
    return _validate(raw, label, name, source or name, paths)


# ---------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------

def _scene_dir() -> Any:
    return resources.files(__package__ or "sim_server").joinpath("scenes")


def _builtin_files() -> dict[str, Any]:
    out = {}
    for entry in _scene_dir().iterdir():
        if entry.is_file() and entry.name.endswith(".toml"):
            out[entry.name[: -len(".toml")]] = entry
    return dict(sorted(out.items()))


def list_scenes() -> list[tuple[str, str]]:
    """(name, description) of every built-in scene, sorted by name."""
    out = []
    for name, entry in _builtin_files().items():
        try:
            desc = tomllib.loads(entry.read_text(encoding="utf-8")).get("description", "")
        except tomllib.TOMLDecodeError:
            desc = "(invalid TOML)"
        out.append((name, desc if isinstance(desc, str) else ""))
    return out


def _parse_toml(text: str, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError, RecursionError) as exc:  # ValueError: an integer too long
        _raise(label, [("", f"invalid TOML: {str(exc)[:200]}")])
    raise AssertionError  # unreachable


def load_scene(name_or_path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> Scene:
    """Load and validate a scene.

    ``name_or_path`` is a built-in scene name (see :func:`list_scenes`) or a
    path to a ``.toml`` file.  ``overrides`` are ``"dotted.key=value"``
    strings applied before validation (see :func:`parse_override`); setting
    ``physics.<effect>=false`` removes an effect and setting a key inside a
    missing table creates it.  Raises :class:`SceneError` on any problem.
    """
    builtins = _builtin_files()
    text_arg = os.fspath(name_or_path)
    looks_like_path = (
        isinstance(name_or_path, os.PathLike)
        or text_arg.endswith(".toml")
        or os.sep in text_arg
        or "/" in text_arg
    )
    available = ", ".join(builtins) or "(none)"
    if not looks_like_path and text_arg in builtins:
        label = f"scene '{text_arg}'"
        text = builtins[text_arg].read_text(encoding="utf-8")
        default_name, source = text_arg, f"builtin:{text_arg}"
    elif looks_like_path or os.path.isfile(text_arg):
        path = Path(text_arg)
        label = f"scene file '{text_arg}'"
        if not path.is_file():
            what = "is not a file" if path.exists() else "not found"
            raise SceneError(f"{label}: {what}; built-in scenes are: {available}", scene=label)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SceneError(f"{label}: cannot read: {exc}", scene=label) from None
        default_name, source = path.stem, str(path)
    else:
        label = f"scene '{text_arg}'"
        hint = _suggest(text_arg, list(builtins))
        extra = f" (did you mean '{hint}'?)" if hint else ""
        raise SceneError(
            f"{label}: no such built-in scene{extra}; built-in scenes are: {available}"
            " (or give a path to a .toml file)",
            scene=label,
        )
    raw = _parse_toml(text, label)
    raw, paths = _with_overrides(raw, overrides, label)
    return _validate(raw, label, default_name, source, paths)


# ---------------------------------------------------------------------------
# TOML writer (tomllib only reads)
# ---------------------------------------------------------------------------

def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _toml_str(k)


def _toml_str(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dumps_toml(table: Mapping[str, Any]) -> str:
    """Write a table of scalars and nested tables as TOML text."""
    lines: list[str] = []

    def emit(tbl: Mapping[str, Any], prefix: tuple[str, ...]) -> None:
        scalars = [(k, v) for k, v in tbl.items() if not isinstance(v, Mapping)]
        subs = [(k, v) for k, v in tbl.items() if isinstance(v, Mapping)]
        if prefix and (scalars or not subs):
            if lines:
                lines.append("")
            lines.append("[" + ".".join(_toml_key(p) for p in prefix) + "]")
        for k, v in scalars:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        for k, v in subs:
            emit(v, prefix + (k,))

    emit(table, ())
    return "\n".join(lines) + "\n"
