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
``sim/started``                queryable -> the run's       sim server
                               ``started`` Event
``sim/alive``                  liveliness token             sim server
``actuator/ocs``               ActuatorCommand              controller
``controller/telemetry``       ControllerTelemetry          controller
``controller/alive/<id>``      liveliness token             controller
``events``                     Event                        any (mostly sim)
=============================  ==========================  ===================

Layout
------
This module is the public face of the contract and does the encoding
(:func:`to_dict`, :func:`encode`, :func:`from_dict`, :func:`decode`); every
name in ``__all__`` is importable from here.  The rest lives next to it:
:mod:`protocols.wire_keys` (key layout), :mod:`protocols.wire_messages`
(message dataclasses, their enums) and :mod:`protocols.wire_validate`
(:class:`WireError`, id and field checks).

Units (used by every docstring of these modules): time in ``1/rate_ref``
(one unit of time is one unit of primary strain at the reference rate), strains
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
from typing import Any

from .wire_keys import (
    ACTUATOR,
    CONTROLLER_ALIVE,
    EVENTS,
    PREFIX,
    SIM_ALIVE,
    SNAPSHOT,
    STARTED,
    STATUS,
    STRESS,
    TELEMETRY,
    actuator_key,
    controller_alive_glob,
    controller_alive_key,
    controller_alive_prefix,
    events_key,
    key,
    session_glob,
    sim_alive_key,
    snapshot_key,
    started_key,
    status_key,
    stress_key,
    telemetry_key,
)
from .wire_messages import (
    _NAN_TO_NULL,
    EVENT_KINDS,
    MESSAGES,
    MODES,
    SAMPLE_FIELDS,
    STATES,
    ActuatorCommand,
    ControllerTelemetry,
    Event,
    Message,
    StateSnapshot,
    Status,
    StressSample,
)
from .wire_validate import (
    MAX_ID,
    WireError,
    clip,
    safe_text,
    _coerce,
    _hints,
    _NonFinite,
    _semantic_checks,
    _tname,
    validate_id,
    validate_session,
)

from . import wire_keys as _keys, wire_messages as _messages

__all__ = ["SCHEMA_VERSION", "ENCODING", "WireError", "validate_session", "validate_id", "safe_text",
           "MAX_PAYLOAD", "MAX_SNAPSHOT_PAYLOAD", "MAX_ID",
           *_keys.__all__, *_messages.__all__, "encode", "decode", "to_dict", "from_dict"]

SCHEMA_VERSION = 1
"""Version of this contract; carried as ``"v"`` in every payload."""

ENCODING = "application/json"
"""Zenoh encoding string set on every put and query reply."""

MAX_PAYLOAD = 64 * 1024
"""Largest payload (bytes) of every message but StateSnapshot; a longer one is rejected unread."""

MAX_SNAPSHOT_PAYLOAD = 256 * 1024 * 1024
"""Largest StateSnapshot payload (bytes)."""


# ---------------------------------------------------------------------------
# Encoding and decoding
# ---------------------------------------------------------------------------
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


def _reject_constant(token: str) -> Any:
    return _NonFinite(token)


def _unique_members(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """``object_pairs_hook``: a JSON object may not name a member twice."""
    out = dict(pairs)
    if len(out) != len(pairs):
        seen: set[str] = set()
        for k, _ in pairs:
            if k in seen:
                raise WireError(f"duplicate member {clip(k)} in a JSON object", k)
            seen.add(k)
    return out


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
            f"field 'v': unsupported schema version {clip(v)} (this reader speaks {SCHEMA_VERSION})", "v"
        )
    if "type" not in obj:
        raise WireError("missing field 'type' (message name)", "type")
    t = obj["type"]
    if not isinstance(t, str) or t not in MESSAGES:
        raise WireError(f"field 'type': unknown message type {clip(t)}", "type")
    cls = MESSAGES[t]
    if expected is not None and cls is not expected:
        raise WireError(
            f"field 'type': expected {expected.__name__}, got {t}", "type"
        )
    hints = _hints(cls)
    for k in obj:
        if k not in hints and k not in ("v", "type"):
            raise WireError(f"unknown field {clip(k)} for {t}", k)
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
        For *every* failure, never another exception: larger than
        :data:`MAX_PAYLOAD` (:data:`MAX_SNAPSHOT_PAYLOAD` for a snapshot),
        not UTF-8, not JSON (an integer too long for Python's parser
        included), a member named twice in one object, not an object,
        missing/wrong ``v``, unknown ``type``, missing or unknown field,
        wrong type (a boolean is not a number, an integer field must be an
        integer), NaN/Infinity, an integer outside int64, a string with a lone
        UTF-16 surrogate or longer than its cap, or an out-of-range value
        (negative seq/tick, negative omega/gamma0 in a command, bad session
        id, ...).  The message names the field and echoes at most a short,
        always encodable part of the offending value.
    """
    cap = MAX_PAYLOAD if expected not in (None, StateSnapshot) else MAX_SNAPSHOT_PAYLOAD
    if len(payload) > cap:
        raise WireError(f"payload of {len(payload)} bytes is larger than the {cap} bytes allowed", None)
    try:
        text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
    except UnicodeDecodeError as e:
        raise WireError(f"payload is not UTF-8: {e}", None) from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_unique_members)
    except WireError:
        raise
    except (ValueError, RecursionError, MemoryError) as e:  # JSONDecodeError, int too long, ...
        raise WireError(f"payload is not JSON: {e}", None) from None
    try:
        msg = from_dict(obj, expected)
    except WireError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever a hostile payload trips: still a WireError
        raise WireError(f"payload rejected: {type(e).__name__}: {e}", None) from None
    if cap > MAX_PAYLOAD and not isinstance(msg, StateSnapshot) and len(payload) > MAX_PAYLOAD:
        raise WireError(f"payload of {len(payload)} bytes is larger than the {MAX_PAYLOAD} bytes allowed", None)
    return msg
