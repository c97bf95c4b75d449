"""Scene problems in plain words: :class:`SceneError` and the messages it carries.

Every message names the scene, the dotted key and the problem, e.g.
``scene 'steady-shear': physics.contacts.mu: must be >= 0, got -1``.
"""
from __future__ import annotations

import difflib
import re
from typing import Any, Mapping, Sequence

from .scene_toml import toml_value

__all__ = ["SceneError", "fmt_value", "fmt_got", "suggest", "quote_list", "describe", "raise_problems"]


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


def fmt_value(v: Any) -> str:
    """A value as the user wrote it: numbers and booleans as TOML writes them, strings quoted,
    tables and arrays named ("a table", "an array")."""
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, Mapping):
        return "a table"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, (bool, int, float)):
        return toml_value(v)
    return repr(v)


def fmt_got(v: Any) -> str:
    """A value with its kind where the kind is the problem (``boolean true``, ``string 'x'``)."""
    if isinstance(v, bool):
        return f"boolean {fmt_value(v)}"
    if isinstance(v, str):
        return f"string {fmt_value(v)}"
    return fmt_value(v)


def _fmt_bound(x: Any) -> str:
    if isinstance(x, float) and x.is_integer():
        return str(int(x))
    return str(x)


def suggest(word: str, options: Sequence[str]) -> str | None:
    """The closest of ``options`` to ``word`` (case-insensitive second try), or None."""
    match = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    if match:
        return match[0]
    lowered = {o.lower(): o for o in options}
    match = difflib.get_close_matches(word.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[match[0]] if match else None


def quote_list(items: Sequence[str]) -> str:
    """``'a', 'b' and 'c'``."""
    q = [f"'{i}'" for i in items]
    return q[0] if len(q) == 1 else ", ".join(q[:-1]) + " and " + q[-1]


def describe(err: Mapping[str, Any], keys: Mapping[tuple[str, ...], Sequence[str]]) -> str:
    """One pydantic error in plain words (without the key); ``keys``: the keys allowed at each table."""
    kind = err["type"]
    loc = tuple(str(p) for p in err["loc"])
    got = err.get("input")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        options = keys.get(loc[:-1], ())
        hint = suggest(loc[-1], options)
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
        return f"must be a number, got {fmt_got(got)}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return f"must be an integer, got {fmt_got(got)}"
    if kind in ("bool_type", "bool_parsing"):
        return f"must be true or false, got {fmt_got(got)}"
    if kind == "string_type":
        return f"must be a string, got {fmt_got(got)}"
    if kind == "string_too_short":
        return "must not be empty"
    if kind == "finite_number":
        return f"must be a finite number, got {fmt_value(got)}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        if len(loc) == 2 and loc[0] == "physics":
            return f"must be a table or true/false, got {fmt_got(got)}"
        return f"must be a table, got {fmt_got(got)}"
    if kind == "literal_error":
        expected = ctx.get("expected", "")
        msg = f"must be {expected}, got {fmt_got(got)}"
        if isinstance(got, str):
            hint = suggest(got, re.findall(r"'([^']*)'", expected))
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
        return f"must be {op} {_fmt_bound(ctx.get(name))}, got {fmt_value(got)}"
    msg = str(err.get("msg", kind))
    return msg[:1].lower() + msg[1:]


def raise_problems(label: str, problems: list[tuple[str, str]]) -> None:
    """Raise one :class:`SceneError`: ``label: key: problem``, or a numbered list of several."""
    if len(problems) == 1:
        key, msg = problems[0]
        text = f"{label}: {key}: {msg}" if key else f"{label}: {msg}"
    else:
        lines = [f"{key}: {msg}" if key else msg for key, msg in problems]
        text = f"{label}: {len(problems)} problems:\n  " + "\n  ".join(lines)
    raise SceneError(text, scene=label, problems=problems)
