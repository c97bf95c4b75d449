"""Wire contract, validation: the error type, key-chunk checks and field checks.

Part of :mod:`protocols.wire` (which re-exports :class:`WireError`,
:func:`validate_session` and :func:`validate_id`).  The field checks
coerce a message field to its canonical Python value against the
dataclass type hint (a boolean is not a number, an integer field must be an
integer, numpy scalars and arrays become plain Python values, NaN and
Infinity are refused except where :mod:`protocols.wire` maps them to null)
and then apply the value-range rules of the contract (not the actuator
limits, which the server checks).  Every failure raises :class:`WireError`
naming the field.  Standard library only.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any, Union, get_args, get_origin, get_type_hints

from .actuator import omega_in_domain
from .wire_messages import MODES, STATES, ActuatorCommand, Event, StateSnapshot, Status, StressSample

__all__ = ["WireError", "validate_session", "validate_id", "clip", "safe_text",
           "MAX_ID", "MAX_STR", "MAX_FREE_STR", "MAX_FREE_ITEMS", "INT_MAX"]

MAX_ID = 128
"""Longest session / controller id / ``source`` / ``controller`` string (characters)."""
MAX_STR = 4096
"""Longest other string field (``message``, ``scene``, ``kind``: see :data:`_STR_CAPS`)."""
MAX_FREE_STR = 1024
"""Longest string (value or key) inside a free-form object (``terms``, ``detail``)."""
MAX_FREE_ITEMS = 256
"""Most members of one free-form object or array."""
INT_MAX = 2 ** 63 - 1
"""Integers on the wire are int64: ``[-2**63, 2**63 - 1]``."""
_STR_CAPS = {"session": MAX_ID, "source": MAX_ID, "controller": MAX_ID, "kind": 64, "scene": 256,
             "state": 64, "mode": 64}
_SURROGATE = re.compile("[\ud800-\udfff]")
_ECHO = 64  # characters of a hostile value echoed in an error message


def safe_text(s: str, cap: int = MAX_STR) -> str:
    """``s`` made always encodable as UTF-8 (lone surrogates become ``\\udXXX`` text), cut to
    ``cap`` characters (a cut string ends in ``...``)."""
    if _SURROGATE.search(s):
        s = s.encode("utf-8", "backslashreplace").decode("utf-8")
    return s if len(s) <= cap else s[: max(cap - 3, 0)] + "..."


def clip(x: Any, cap: int = _ECHO) -> str:
    """Short, always encodable ``repr`` of a hostile value for an error message."""
    if isinstance(x, str) and len(x) > cap:
        x = x[:cap]
        return safe_text(repr(x)[:-1] + "...'", cap + 8)
    try:
        r = repr(x)
    except Exception:  # noqa: BLE001 - e.g. an int too long to print
        r = f"<{type(x).__name__}>"
    return safe_text(r, cap + 8)


class WireError(ValueError):
    """A payload or value does not satisfy the wire contract.

    The message names the problem and, where there is one, the field
    (``field`` attribute, ``None`` otherwise). Both are cut to a short,
    always encodable length, so they can be echoed in an event.
    """

    def __init__(self, message: str, field: str | None = None) -> None:
        message = safe_text(str(message), 400)
        super().__init__(message)
        self.field = None if field is None else safe_text(str(field), _ECHO)


# ---------------------------------------------------------------------------
# Key chunks (session and controller ids)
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
    if len(s) > MAX_ID:
        raise WireError(f"{what} is longer than {MAX_ID} characters", what)
    m = _BAD_CHUNK.search(s) or _SURROGATE.search(s)
    if m:
        raise WireError(
            f"{what} {clip(s)} contains the forbidden character {m.group(0)!r} "
            "(no '/', '*', '$', '#', '?' or whitespace)",
            what,
        )
    return s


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


def _check_str(s: str, name: str, cap: int, encoding: bool) -> str:
    """Decoding: refuse a lone surrogate or a string over ``cap``; encoding: repair and cut."""
    if encoding:
        return safe_text(s, cap)
    if len(s) > cap:
        raise WireError(f"field {name!r}: string longer than {cap} characters ({len(s)})", name)
    if _SURROGATE.search(s):
        raise WireError(f"field {name!r}: string contains a lone UTF-16 surrogate (not Unicode text)", name)
    return s


def _check_int(v: int, name: str) -> int:
    if not -INT_MAX - 1 <= v <= INT_MAX:
        raise WireError(f"field {name!r}: integer outside the int64 range", name)
    return int(v)


def _check_json_value(x: Any, where: str, depth: int = 0, encoding: bool = False) -> Any:
    """Validate a free-form JSON value (for dict fields); returns a plain copy."""
    if depth > 16:
        raise WireError(f"field {where!r}: nested too deeply", where)
    if x is None or isinstance(x, bool):
        return x
    if isinstance(x, str):
        return _check_str(x, where, MAX_FREE_STR, encoding)
    if isinstance(x, _NonFinite):
        raise WireError(f"field {where!r}: non-finite number {x.token} is not allowed", where)
    if isinstance(x, int):
        return _check_int(x, where)
    if isinstance(x, float):
        if not math.isfinite(x):
            raise WireError(f"field {where!r}: non-finite number {x!r}", where)
        return float(x)
    if isinstance(x, (list, tuple, dict)) and len(x) > MAX_FREE_ITEMS:
        raise WireError(f"field {where!r}: more than {MAX_FREE_ITEMS} members", where)
    if isinstance(x, (list, tuple)):
        return [_check_json_value(v, f"{where}[{i}]", depth + 1, encoding) for i, v in enumerate(x)]
    if isinstance(x, dict):
        out = {}
        for k, v in x.items():
            if not isinstance(k, str):
                raise WireError(f"field {where!r}: keys must be strings, got {clip(k)}", where)
            k = _check_str(k, where, MAX_FREE_STR, encoding)
            out[k] = _check_json_value(v, f"{where}.{safe_text(k, 32)}", depth + 1, encoding)
        return out
    # numpy scalars and similar
    if hasattr(x, "item") and callable(x.item):
        return _check_json_value(x.item(), where, depth, encoding)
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
        try:
            v = float(value)
        except OverflowError:
            v = math.inf
        if not math.isfinite(v):
            raise WireError(f"field {name!r}: non-finite number {clip(value)}", name)
        return v
    if hint is int:
        if hasattr(value, "item") and not isinstance(value, (int, float, bool)):
            value = value.item()
        if isinstance(value, bool) or not isinstance(value, int):
            raise WireError(f"field {name!r}: expected an integer, got {_tname(value)}", name)
        return _check_int(value, name)
    if hint is bool:
        if hasattr(value, "item") and not isinstance(value, (int, float, bool)):
            value = value.item()
        if not isinstance(value, bool):
            raise WireError(f"field {name!r}: expected a boolean, got {_tname(value)}", name)
        return value
    if hint is str:
        if not isinstance(value, str):
            raise WireError(f"field {name!r}: expected a string, got {_tname(value)}", name)
        return _check_str(value, name, _STR_CAPS.get(name, MAX_STR), encoding)
    if hint is dict or origin is dict:
        if not isinstance(value, dict):
            raise WireError(f"field {name!r}: expected an object, got {_tname(value)}", name)
        return _check_json_value(value, name, 0, encoding)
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
        return f"number {clip(x)}"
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
        if not omega_in_domain(d["omega"]):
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
        if len(d["bond_forces"]) != len(d["bonds"]):
            raise WireError("field 'bond_forces': length must equal len(bonds)", "bond_forces")
        for k, b in enumerate(d["bonds"]):
            if len(b) != 2 or not all(0 <= i < n for i in b) or b[0] == b[1]:
                raise WireError(f"field 'bonds[{k}]': expected [i, j], two different particle indices "
                                f"in [0, {n})", "bonds")
        if any(f < 0.0 for f in d["bond_forces"]):
            raise WireError("field 'bond_forces': must be >= 0", "bond_forces")
    elif cls is Status:
        if d["state"] not in STATES:
            raise WireError(f"field 'state': {clip(d['state'])} is not one of {STATES}", "state")
        if d["mode"] not in MODES:
            raise WireError(f"field 'mode': {clip(d['mode'])} is not one of {MODES}", "mode")
    elif cls is Event:
        if not d["kind"]:
            raise WireError("field 'kind': must not be empty", "kind")


class _NonFinite:
    """Placeholder for a ``NaN`` / ``Infinity`` token, so the error can name its field."""

    __slots__ = ("token",)

    def __init__(self, token: str) -> None:
        self.token = token

    def __repr__(self) -> str:
        return self.token
