"""A minimal TOML writer for scenes (``tomllib`` only reads): :func:`dumps_toml` and its pieces."""
from __future__ import annotations

import math
import re
from typing import Any, Mapping

__all__ = ["BARE_KEY", "toml_key", "toml_str", "toml_value", "dumps_toml"]

#: a key TOML accepts without quotes
BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_key(k: str) -> str:
    """A key, bare when TOML allows it, else quoted."""
    return k if BARE_KEY.match(k) else toml_str(k)


def toml_str(s: str) -> str:
    """A basic TOML string, with escapes."""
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


def toml_value(v: Any) -> str:
    """A scalar, array or inline table as TOML text (nan and inf as TOML writes them)."""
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
        return toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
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
            lines.append("[" + ".".join(toml_key(p) for p in prefix) + "]")
        for k, v in scalars:
            lines.append(f"{toml_key(k)} = {toml_value(v)}")
        for k, v in subs:
            emit(v, prefix + (k,))

    emit(table, ())
    return "\n".join(lines) + "\n"
