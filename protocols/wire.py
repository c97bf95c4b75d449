"""Wire contract between the shearloop processes: keys, messages, one encoding.

Everything that crosses Zenoh is defined here, so the simulation server, the
controller host, the viewer bridge and the recorder agree on one contract.
This module imports the standard library only (no zenoh); see ``docs/wire.md``
for the language-neutral reference of the same contract.

Encoding (schema version :data:`SCHEMA_VERSION` = 1)
-----------------------------------------------------
Every payload is one JSON object, UTF-8, with

* ``"v"``: the schema version (integer, currently 1);
* ``"type"``: the message name (``"StressSample"``, ``"StateSnapshot"``,
  ``"ActuatorCommand"``, ``"ControllerTelemetry"``, ``"Status"``,
  ``"Event"``);
* one member per message field, named as the dataclass field.

Every ``put`` / query reply sets the Zenoh encoding :data:`ENCODING`
(``"application/json"``).  Numbers are JSON numbers; ``NaN`` and
``+-Infinity`` never appear on the wire: :func:`encode` maps a non-finite
``StressSample.eta_r`` (and ``ControllerTelemetry.measurement`` /
``filtered``, and the optional ``setpoint``) to ``null`` explicitly and raises
:class:`WireError` for a non-finite value in any other numeric field;
:func:`decode` rejects ``NaN`` / ``Infinity`` tokens.  Booleans are not
numbers (``true`` is rejected where a number is expected).  Unknown members
are rejected (a newer writer must bump ``v``).

Keys
----
All keys live under ``shearloop/<session>/`` (see :func:`key`):

=============================  ==========================  ===================
key (after the session)        payload / kind              publisher
=============================  ==========================  ===================
``sim/stress``                 StressSample, every tick     sim server
``sim/snapshot``               StateSnapshot, every K ticks sim server
``sim/status``                 queryable -> Status          sim server
``sim/alive``                  liveliness token             sim server
``actuator/ocs``               ActuatorCommand              controller
``controller/telemetry``       ControllerTelemetry          controller
``controller/alive/<id>``      liveliness token             controller
``events``                     Event                        any (mostly sim)
=============================  ==========================  ===================

Units (used by every docstring below): time in ``1/rate_ref`` (one unit of
time is one unit of primary strain at the reference rate), strains
dimensionless, rates in ``rate_ref``, stresses in ``eta_0 * rate_ref``
(``eta_0`` the solvent viscosity), ``eta_r`` dimensionless (relative
viscosity ``sigma_xy / (eta_0 * rate_xy)``), power per volume in
``eta_0 * rate_ref**2``, lengths in the small-particle radius ``a``.
``omega`` is always the *reduced* cross-shear frequency
``w * gamma0 / rate`` (dimensionless), ``gamma0`` the cross strain amplitude.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from typing import Any, ClassVar, Optional, Union, get_args, get_origin, get_type_hints

__all__ = [
    "SCHEMA_VERSION",
    "ENCODING",
    "PREFIX",
    "WireError",
    "validate_session",
    "validate_id",
    "key",
    "STRESS",
    "SNAPSHOT",
    "STATUS",
    "SIM_ALIVE",
    "ACTUATOR",
    "TELEMETRY",
    "CONTROLLER_ALIVE",
    "EVENTS",
    "stress_key",
    "snapshot_key",
    "status_key",
    "sim_alive_key",
    "actuator_key",
    "telemetry_key",
    "controller_alive_key",
    "controller_alive_prefix",
    "controller_alive_glob",
    "events_key",
    "session_glob",
    "StressSample",
    "StateSnapshot",
    "ActuatorCommand",
    "ControllerTelemetry",
    "Status",
    "Event",
    "MESSAGES",
    "EVENT_KINDS",
    "STATES",
    "MODES",
    "encode",
    "decode",
    "to_dict",
    "from_dict",
]

SCHEMA_VERSION = 1
"""Version of this contract; carried as ``"v"`` in every payload."""

ENCODING = "application/json"
"""Zenoh encoding string set on every put and query reply."""

PREFIX = "shearloop"
"""First chunk of every key."""


class WireError(ValueError):
    """A payload or value does not satisfy the wire contract.

    The message names the problem and, where there is one, the field
    (``field`` attribute, ``None`` otherwise).
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


# ---------------------------------------------------------------------------
# Keys
# ---------------------------------------------------------------------------
_BAD_CHUNK = re.compile(r"[/*$#?\s]")


def validate_session(session: Any) -> str:
    """Return ``session`` if it is a valid session id, else raise :class:`WireError`.

    A session id is a non-empty string of at most 128 characters without
    ``/``, ``*``, ``$``, ``#``, ``?`` or whitespace (it is one Zenoh key chunk).
    """
    return _validate_chunk(session, "session")


def validate_id(ident: Any, what: str = "controller id") -> str:
    """Validate a controller id (same rules as :func:`validate_session`)."""
    return _validate_chunk(ident, what)


def _validate_chunk(s: Any, what: str) -> str:
    if not isinstance(s, str):
        raise WireError(f"{what} must be a string, got {type(s).__name__}", what)
    if not s:
        raise WireError(f"{what} must not be empty", what)
    if len(s) > 128:
        raise WireError(f"{what} is longer than 128 characters", what)
    m = _BAD_CHUNK.search(s)
    if m:
        raise WireError(
            f"{what} {s!r} contains the forbidden character {m.group(0)!r} "
            "(no '/', '*', '$', '#', '?' or whitespace)",
            what,
        )
    return s


# key suffixes (relative to shearloop/<session>/)
STRESS = "sim/stress"
SNAPSHOT = "sim/snapshot"
STATUS = "sim/status"
SIM_ALIVE = "sim/alive"
ACTUATOR = "actuator/ocs"
TELEMETRY = "controller/telemetry"
CONTROLLER_ALIVE = "controller/alive"
EVENTS = "events"


def key(session: str, *parts: str) -> str:
    """Return ``"shearloop/<session>/<part>/<part>..."``.

    ``session`` is validated (:func:`validate_session`); each part may itself
    contain ``/`` (e.g. :data:`STRESS`), but no empty chunk.
    """
    validate_session(session)
    out = [PREFIX, session]
    for p in parts:
        if not isinstance(p, str) or not p or "//" in p or p.startswith("/") or p.endswith("/"):
            raise WireError(f"bad key part {p!r}", "key")
        out.append(p)
    return "/".join(out)


def stress_key(session: str) -> str:
    """``shearloop/<session>/sim/stress`` (StressSample, every control tick)."""
    return key(session, STRESS)


def snapshot_key(session: str) -> str:
    """``shearloop/<session>/sim/snapshot`` (StateSnapshot, every K ticks)."""
    return key(session, SNAPSHOT)


def status_key(session: str) -> str:
    """``shearloop/<session>/sim/status`` (queryable replying one Status)."""
    return key(session, STATUS)


def sim_alive_key(session: str) -> str:
    """``shearloop/<session>/sim/alive`` (liveliness token of the sim server)."""
    return key(session, SIM_ALIVE)


def actuator_key(session: str) -> str:
    """``shearloop/<session>/actuator/ocs`` (ActuatorCommand)."""
    return key(session, ACTUATOR)


def telemetry_key(session: str) -> str:
    """``shearloop/<session>/controller/telemetry`` (ControllerTelemetry)."""
    return key(session, TELEMETRY)


def controller_alive_key(session: str, controller_id: str) -> str:
    """``shearloop/<session>/controller/alive/<id>`` (controller liveliness token)."""
    return key(session, CONTROLLER_ALIVE, validate_id(controller_id))


def controller_alive_prefix(session: str) -> str:
    """``shearloop/<session>/controller/alive`` (prefix of the tokens; strip to get ids)."""
    return key(session, CONTROLLER_ALIVE)


def controller_alive_glob(session: str) -> str:
    """``shearloop/<session>/controller/alive/**`` (to watch every controller)."""
    return key(session, CONTROLLER_ALIVE, "**")


def events_key(session: str) -> str:
    """``shearloop/<session>/events`` (Event)."""
    return key(session, EVENTS)


def session_glob(session: str) -> str:
    """``shearloop/<session>/**`` (every key of a session, e.g. for a recorder)."""
    return key(session, "**")


# ---------------------------------------------------------------------------
# Messages
# ---------------------------------------------------------------------------
STATES = ("starting", "running", "waiting", "failsafe", "finished", "error")
"""Values of ``Status.state``."""

MODES = ("lockstep", "realtime", "max")
"""Values of ``Status.mode``."""

EVENT_KINDS = (
    "started",
    "finished",
    "command_rejected",
    "failsafe_entered",
    "failsafe_cleared",
    "behind_realtime",
    "controller_joined",
    "controller_left",
    "lockstep_timeout",
    "error",
    "info",
)
"""Event kinds the sim server emits. Other publishers may use other kinds
(``kind`` is any non-empty string); consumers must ignore kinds they do not
know."""

# Fields whose non-finite value is encoded as JSON null (documented mapping).
_NAN_TO_NULL: dict[str, frozenset[str]] = {
    "StressSample": frozenset({"eta_r", "setpoint"}),
    "ControllerTelemetry": frozenset({"measurement", "filtered", "setpoint"}),
}


@dataclass(frozen=True)
class StressSample:
    """Stress averaged over one control interval, published every tick on ``sim/stress``.

    Fields
    ------
    session : str
        Session id.
    seq : int
        Message sequence number (0, 1, 2, ... per publisher and key).
    tick : int
        Control tick that just *ended* (>= 0); the first sample is tick 0 and
        covers strain ``[0, interval]``.  A command answering this sample
        carries ``tick = sample.tick + 1`` (the tick it applies to).
    time : float
        Simulation time at the end of the interval, ``1/rate_ref``.
    strain_xy, strain_zy : float
        Primary / cross strain at the end of the interval (dimensionless), counted from the start
        of the controlled run (preshear excluded).
    rate_xy, rate_zy : float
        Interval-mean rates, ``rate_ref``.
    sigma_xy, sigma_zy : float
        Interval-averaged shear stresses, ``eta_0 rate_ref``.
    sigma_xy_hydro, sigma_xy_contact : float
        Hydrodynamic and contact parts of ``sigma_xy``, ``eta_0 rate_ref``.
    eta_r : float or None
        Relative viscosity ``sigma_xy / (eta_0 rate_xy)``, dimensionless;
        ``None`` (JSON null) when undefined (NaN on the producer side).
    pressure : float
        Particle pressure, ``eta_0 rate_ref``.
    power : float
        Interval-averaged power input per volume, ``eta_0 rate_ref**2``.
    omega : float
        Reduced frequency ``w gamma0 / rate`` actually applied during the
        interval (dimensionless, >= 0).
    gamma0 : float
        Cross strain amplitude applied during the interval (dimensionless).
    dissipation_per_strain : float
        Energy dissipated per unit volume per unit primary strain over the
        interval, ``eta_0 rate_ref`` (``power / rate_xy``).
    contacts_per_particle : float
        Mean number of contacts per particle at the end of the interval.
    setpoint : float or None
        The scene's viscosity set point (eta_r) in force at ``strain_xy``, i.e. for the next
        tick (the one the answering command applies to); None if the scene has none.
    """

    TYPE: ClassVar[str] = "StressSample"
    session: str
    seq: int
    tick: int
    time: float
    strain_xy: float
    strain_zy: float
    rate_xy: float
    rate_zy: float
    sigma_xy: float
    sigma_zy: float
    sigma_xy_hydro: float
    sigma_xy_contact: float
    eta_r: Optional[float]
    pressure: float
    power: float
    omega: float
    gamma0: float
    dissipation_per_strain: float
    contacts_per_particle: float
    setpoint: Optional[float] = None


@dataclass(frozen=True)
class StateSnapshot:
    """Particle configuration, published every ``snapshot_every`` ticks on ``sim/snapshot``.

    Fields
    ------
    session : str
    seq : int
        Sequence number of snapshots.
    time : float
        Simulation time, ``1/rate_ref``.
    strain_xy, strain_zy : float
        Strains at ``time`` (dimensionless).
    box : list of 3 float
        Box edge lengths ``[Lx, Ly, Lz]`` in ``a``.
    shift : list of 2 float
        Lees-Edwards image shifts ``[shift_x, shift_z]`` of the periodic image
        above the box (in ``a``), i.e. strains times ``Ly`` wrapped into the box.
    positions : list of [x, y, z]
        Particle centres in ``a``, inside ``[0, L)``.
    radii : list of float
        Particle radii in ``a`` (same order as ``positions``).
    contacts : list of int
        Number of contacts of each particle.
    """

    TYPE: ClassVar[str] = "StateSnapshot"
    session: str
    seq: int
    time: float
    strain_xy: float
    strain_zy: float
    box: list[float]
    shift: list[float]
    positions: list[list[float]]
    radii: list[float]
    contacts: list[int]


@dataclass(frozen=True)
class ActuatorCommand:
    """Cross-shear command from a controller, on ``actuator/ocs``.

    Fields
    ------
    session : str
    seq : int
        Sequence number per controller (>= 0).
    tick : int
        The control tick this command is meant for (>= 0): the server applies
        it at the *start* of that tick, i.e. at simulation time
        ``tick * interval / rate``.  The answer to the sample of tick ``k`` is
        tick ``k + 1``.  A command for a tick that has already started is
        stale and rejected.
    omega : float
        Reduced frequency to apply (dimensionless, >= 0, finite).  The
        *actuator limits* (min/max, max step per tick) are checked by the
        server, not by this codec.
    gamma0 : float or None
        New cross strain amplitude (dimensionless, >= 0); ``None`` keeps the
        current one.
    source : str
        Name of the sender (controller id), non-empty.
    """

    TYPE: ClassVar[str] = "ActuatorCommand"
    session: str
    seq: int
    tick: int
    omega: float
    gamma0: Optional[float] = None
    source: str = "controller"


@dataclass(frozen=True)
class ControllerTelemetry:
    """What the controller saw and decided for one tick, on ``controller/telemetry``.

    Fields
    ------
    session : str
    seq : int
    tick : int
        Tick of the sample that was processed.
    time : float
        Simulation time of that sample, ``1/rate_ref``.
    controller : str
        Controller id / plugin name.
    setpoint : float or None
        Set point (eta_r) in force.
    measurement : float or None
        Raw measurement (eta_r); ``None`` if undefined.
    filtered : float or None
        Filtered measurement (eta_r); ``None`` if undefined.
    output : float
        Commanded reduced frequency omega (dimensionless).
    terms : dict
        Plugin-specific named terms (e.g. ``{"p": .., "i": .., "d": ..}``),
        string keys; values JSON numbers, strings, booleans or null.
    """

    TYPE: ClassVar[str] = "ControllerTelemetry"
    session: str
    seq: int
    tick: int
    time: float
    controller: str
    setpoint: Optional[float]
    measurement: Optional[float]
    filtered: Optional[float]
    output: float
    terms: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Status:
    """Reply of the ``sim/status`` queryable.

    Fields
    ------
    session : str
    state : str
        One of :data:`STATES`.
    mode : str
        One of :data:`MODES`.
    scene : str
        Scene name.
    tick : int
        Ticks completed.
    time : float
        Simulation time, ``1/rate_ref``.
    strain_xy : float
        Primary strain (dimensionless).
    omega : float
        Reduced frequency currently applied (dimensionless).
    gamma0 : float
        Cross strain amplitude currently applied (dimensionless).
    controller_alive : bool
        Whether at least one controller liveliness token is present.
    commands_applied, commands_rejected, failsafe_events : int
        Counters since the start of the run (``failsafe_events`` counts
        ``failsafe_entered`` events).
    """

    TYPE: ClassVar[str] = "Status"
    session: str
    state: str
    mode: str
    scene: str
    tick: int
    time: float
    strain_xy: float
    omega: float
    gamma0: float
    controller_alive: bool
    commands_applied: int
    commands_rejected: int
    failsafe_events: int


@dataclass(frozen=True)
class Event:
    """Something worth knowing, on ``events``.

    Fields
    ------
    session : str
    seq : int
    time : float
        Simulation time when it happened, ``1/rate_ref``.
    kind : str
        Event kind (see :data:`EVENT_KINDS`).
    message : str
        Human-readable description.
    detail : dict
        Machine-readable details (string keys, JSON values), e.g. for
        ``command_rejected``: ``{"reason": ..., "field": ..., "source": ...}``.
    """

    TYPE: ClassVar[str] = "Event"
    session: str
    seq: int
    time: float
    kind: str
    message: str
    detail: dict = field(default_factory=dict)


MESSAGES: dict[str, type] = {
    c.TYPE: c for c in (StressSample, StateSnapshot, ActuatorCommand, ControllerTelemetry, Status, Event)
}
"""Message name -> dataclass."""

Message = Union[StressSample, StateSnapshot, ActuatorCommand, ControllerTelemetry, Status, Event]


# ---------------------------------------------------------------------------
# Field checking
# ---------------------------------------------------------------------------
_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    h = _HINTS.get(cls)
    if h is None:
        h = get_type_hints(cls)
        h = {f.name: h[f.name] for f in dataclasses.fields(cls)}
        _HINTS[cls] = h
    return h


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_json_value(x: Any, where: str, depth: int = 0) -> Any:
    """Validate a free-form JSON value (for dict fields); returns a plain copy."""
    if depth > 16:
        raise WireError(f"field {where!r}: nested too deeply", where)
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, _NonFinite):
        raise WireError(f"field {where!r}: non-finite number {x.token} is not allowed", where)
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            raise WireError(f"field {where!r}: non-finite number {x!r}", where)
        return float(x)
    if isinstance(x, (list, tuple)):
        return [_check_json_value(v, f"{where}[{i}]", depth + 1) for i, v in enumerate(x)]
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str):
                raise WireError(f"field {where!r}: keys must be strings, got {k!r}", where)
            out[k] = _check_json_value(v, f"{where}.{k}", depth + 1)
        return out
    # numpy scalars and similar
    if hasattr(x, "item") and callable(x.item):
        return _check_json_value(x.item(), where, depth)
    raise WireError(f"field {where!r}: {type(x).__name__} is not a JSON value", where)


def _coerce(value: Any, hint: Any, name: str, *, nan_null: bool, encoding: bool) -> Any:
    """Check ``value`` against type ``hint``; return the canonical Python value."""
    if isinstance(value, _NonFinite):
        raise WireError(f"field {name!r}: non-finite number {value.token} is not allowed", name)
    origin = get_origin(hint)
    if origin is Union:  # Optional[X]
        args = [a for a in get_args(hint) if a is not type(None)]
        if value is None:
            return None
        if nan_null and encoding and _is_number_like(value) and not math.isfinite(float(value)):
            return None
        return _coerce(value, args[0], name, nan_null=False, encoding=encoding)
    if hint is float:
        if hasattr(value, "item") and not isinstance(value, (int, float, bool)):
            value = value.item()  # numpy scalar
        if not _is_number(value):
            raise WireError(f"field {name!r}: expected a number, got {_tname(value)}", name)
        v = float(value)
        if not math.isfinite(v):
            raise WireError(f"field {name!r}: non-finite number {value!r}", name)
        return v
    if hint is int:
        if hasattr(value, "item") and not isinstance(value, (int, float, bool)):
            value = value.item()
        if isinstance(value, bool) or not isinstance(value, int):
            raise WireError(f"field {name!r}: expected an integer, got {_tname(value)}", name)
        return int(value)
    if hint is bool:
        if hasattr(value, "item") and not isinstance(value, (int, float, bool)):
            value = value.item()
        if not isinstance(value, bool):
            raise WireError(f"field {name!r}: expected a boolean, got {_tname(value)}", name)
        return value
    if hint is str:
        if not isinstance(value, str):
            raise WireError(f"field {name!r}: expected a string, got {_tname(value)}", name)
        return value
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise WireError(f"field {name!r}: expected an object, got {_tname(value)}", name)
        return _check_json_value(value, name)
    if origin is list:
        (item,) = get_args(hint)
        if hasattr(value, "tolist") and not isinstance(value, (list, tuple)):
            value = value.tolist()  # numpy array
        if not isinstance(value, (list, tuple)):
            raise WireError(f"field {name!r}: expected an array, got {_tname(value)}", name)
        return [
            _coerce(v, item, f"{name}[{i}]", nan_null=False, encoding=encoding)
            for i, v in enumerate(value)
        ]
    raise TypeError(f"unsupported field type {hint!r}")  # pragma: no cover


def _is_number_like(x: Any) -> bool:
    if hasattr(x, "item") and not isinstance(x, (int, float, bool)):
        try:
            x = x.item()
        except Exception:  # noqa: BLE001
            return False
    return _is_number(x)


def _tname(x: Any) -> str:
    if x is None:
        return "null"
    if isinstance(x, bool):
        return "boolean"
    if isinstance(x, (int, float)):
        return f"number {x!r}"
    if isinstance(x, str):
        return "string"
    if isinstance(x, (list, tuple)):
        return "array"
    if isinstance(x, dict):
        return "object"
    return type(x).__name__


def _semantic_checks(cls: type, d: dict[str, Any]) -> None:
    """Value-range checks that belong to the contract (not actuator limits)."""
    validate_session(d["session"])
    if "seq" in d and d["seq"] < 0:
        raise WireError(f"field 'seq': must be >= 0, got {d['seq']}", "seq")
    if "tick" in d and d["tick"] < 0:
        raise WireError(f"field 'tick': must be >= 0, got {d['tick']}", "tick")
    if cls is ActuatorCommand:
        if d["omega"] < 0.0:
            raise WireError(f"field 'omega': must be >= 0, got {d['omega']!r}", "omega")
        if d["gamma0"] is not None and d["gamma0"] < 0.0:
            raise WireError(f"field 'gamma0': must be >= 0, got {d['gamma0']!r}", "gamma0")
        if not d["source"]:
            raise WireError("field 'source': must not be empty", "source")
    elif cls is StressSample:
        for f in ("omega", "gamma0"):
            if d[f] < 0.0:
                raise WireError(f"field {f!r}: must be >= 0, got {d[f]!r}", f)
    elif cls is StateSnapshot:
        n = len(d["positions"])
        if len(d["box"]) != 3:
            raise WireError("field 'box': expected 3 numbers", "box")
        if len(d["shift"]) != 2:
            raise WireError("field 'shift': expected 2 numbers", "shift")
        for i, p in enumerate(d["positions"]):
            if len(p) != 3:
                raise WireError(f"field 'positions[{i}]': expected [x, y, z]", "positions")
        if len(d["radii"]) != n or len(d["contacts"]) != n:
            raise WireError(
                "fields 'radii'/'contacts': lengths must equal len(positions)", "radii"
            )
    elif cls is Status:
        if d["state"] not in STATES:
            raise WireError(f"field 'state': {d['state']!r} is not one of {STATES}", "state")
        if d["mode"] not in MODES:
            raise WireError(f"field 'mode': {d['mode']!r} is not one of {MODES}", "mode")
    elif cls is Event:
        if not d["kind"]:
            raise WireError("field 'kind': must not be empty", "kind")


def to_dict(msg: Any) -> dict[str, Any]:
    """Return the wire object of ``msg`` (with ``"v"`` and ``"type"``), validated.

    Non-finite values in the fields listed in the module docstring become
    ``None``; any other non-finite number raises :class:`WireError`.
    """
    cls = type(msg)
    if cls not in MESSAGES.values():
        raise WireError(f"not a wire message: {cls.__name__}", None)
    nn = _NAN_TO_NULL.get(cls.TYPE, frozenset())
    out: dict[str, Any] = {"v": SCHEMA_VERSION, "type": cls.TYPE}
    for name, hint in _hints(cls).items():
        out[name] = _coerce(getattr(msg, name), hint, name, nan_null=name in nn, encoding=True)
    _semantic_checks(cls, out)
    return out


def encode(msg: Any) -> bytes:
    """Encode a message to its UTF-8 JSON payload (never contains NaN/Infinity)."""
    d = to_dict(msg)
    return json.dumps(d, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode("utf-8")


class _NonFinite:
    """Placeholder for a ``NaN`` / ``Infinity`` token, so the error can name its field."""

    __slots__ = ("token",)

    def __init__(self, token: str) -> None:
        self.token = token

    def __repr__(self) -> str:
        return self.token


def _reject_constant(token: str) -> Any:
    return _NonFinite(token)


def from_dict(obj: Any, expected: type | None = None) -> Any:
    """Build a message from a decoded JSON object; see :func:`decode`."""
    if not isinstance(obj, dict):
        raise WireError(f"payload is not a JSON object (got {_tname(obj)})", None)
    if "v" not in obj:
        raise WireError("missing field 'v' (schema version)", "v")
    v = obj["v"]
    if isinstance(v, bool) or not isinstance(v, int):
        raise WireError(f"field 'v': expected an integer, got {_tname(v)}", "v")
    if v != SCHEMA_VERSION:
        raise WireError(
            f"field 'v': unsupported schema version {v} (this reader speaks {SCHEMA_VERSION})", "v"
        )
    if "type" not in obj:
        raise WireError("missing field 'type' (message name)", "type")
    t = obj["type"]
    if not isinstance(t, str) or t not in MESSAGES:
        raise WireError(f"field 'type': unknown message type {t!r}", "type")
    cls = MESSAGES[t]
    if expected is not None and cls is not expected:
        raise WireError(
            f"field 'type': expected {expected.__name__}, got {t}", "type"
        )
    hints = _hints(cls)
    for k in obj:
        if k not in hints and k not in ("v", "type"):
            raise WireError(f"unknown field {k!r} for {t}", k)
    defaults = {
        f.name: (f.default if f.default is not dataclasses.MISSING else f.default_factory())  # type: ignore[misc]
        for f in dataclasses.fields(cls)
        if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
    }
    vals: dict[str, Any] = {}
    for name, hint in hints.items():
        if name in obj:
            vals[name] = _coerce(obj[name], hint, name, nan_null=False, encoding=False)
        elif name in defaults:
            vals[name] = defaults[name]
        else:
            raise WireError(f"missing field {name!r} for {t}", name)
    _semantic_checks(cls, vals)
    return cls(**vals)


def decode(payload: bytes | bytearray | memoryview | str, expected: type | None = None) -> Any:
    """Decode one payload to its message dataclass.

    Parameters
    ----------
    payload : bytes
        UTF-8 JSON (``str`` is accepted too).
    expected : type, optional
        If given, the message must be of this class.

    Raises
    ------
    WireError
        Not UTF-8, not JSON, not an object, missing/wrong ``v``, unknown
        ``type``, missing or unknown field, wrong type (a boolean is not a
        number, an integer field must be an integer), NaN/Infinity, or an
        out-of-range value (negative seq/tick, negative omega/gamma0 in a
        command, bad session id, ...).  The message names the field.
    """
    if isinstance(payload, str):
        text = payload
    else:
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as e:
            raise WireError(f"payload is not UTF-8: {e}", None) from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except WireError:
        raise
    except (json.JSONDecodeError, RecursionError) as e:
        raise WireError(f"payload is not JSON: {e}", None) from None
    return from_dict(obj, expected)
