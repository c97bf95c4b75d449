"""Argument checks: the one style of every public constructor's checks outside the two big edges.

Where values come in, and what checks them:

* a scene file or ``--set`` override: pydantic, once, in :mod:`sim_server.scene_model`;
* a message on the wire: :mod:`protocols.wire_validate`;
* a configuration file (``--init``): :func:`sim_server.config_io.check_configuration`;
* everything else that is public -- the flow protocols (:func:`protocols.flows.make_flow`), the
  surrogate's parameters, the controller plugins' parameters (``--param``, a configure message),
  the packing (:func:`sim_server.packing.random_packing` and its helpers): the functions here.

A check is ``check(where, value) -> value``: it returns the value as a plain Python ``float``,
``int`` or ``str``, or raises :class:`ValueError` whose message starts with ``where`` (the name as
the caller knows it: ``"phi"``, ``"SteadyShear: parameter 'rate'"``), states the rule and echoes
the value: ``"phi must lie in (0, 0.64), got 0.7"``. A bool is not
a number; numpy scalars are. ``text=True`` (the plugins' parameters, which may arrive as command-line
text) also reads a number written as a string.

Past the entry a module does not check its arguments again: it states its invariants with plain
``assert``. Standard library only.
"""
from __future__ import annotations

import math
import numbers
from typing import Any, Sequence

__all__ = ["number", "finite", "positive", "non_negative", "at_least", "positive_or_inf", "unit_interval",
           "open_interval", "integer", "choice"]


def _fmt(x: float) -> str:
    """A bound as people write it: ``1`` rather than ``1.0``."""
    return str(int(x)) if isinstance(x, float) and x.is_integer() else str(x)


def _real(where: str, v: Any, text: bool) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        if text and isinstance(v, str):
            try:
                f = float(v)
            except ValueError:
                pass
            else:
                if not math.isnan(f):  # the text "nan" is not a number
                    return f
        raise ValueError(f"{where} must be a number, got {v!r}")
    return float(v)


def number(where: str, v: Any, *, text: bool = False) -> float:
    """A real number other than NaN (infinities pass), as a ``float``."""
    f = _real(where, v, text)
    if math.isnan(f):
        raise ValueError(f"{where} must not be NaN")
    return f


def finite(where: str, v: Any, *, text: bool = False) -> float:
    """A finite real number, as a ``float``."""
    f = _real(where, v, text)
    if not math.isfinite(f):
        raise ValueError(f"{where} must be finite, got {v!r}")
    return f


def at_least(where: str, v: Any, lo: float, *, text: bool = False) -> float:
    """A finite number ``>= lo``."""
    f = finite(where, v, text=text)
    if f < lo:
        raise ValueError(f"{where} must be >= {_fmt(lo)}, got {v!r}")
    return f


def non_negative(where: str, v: Any, *, text: bool = False) -> float:
    """A finite number ``>= 0``."""
    return at_least(where, v, 0.0, text=text)


def positive(where: str, v: Any, *, text: bool = False) -> float:
    """A finite number ``> 0``."""
    f = finite(where, v, text=text)
    if f <= 0.0:
        raise ValueError(f"{where} must be > 0, got {v!r}")
    return f


def positive_or_inf(where: str, v: Any, *, text: bool = False) -> float:
    """A number ``> 0``, ``inf`` included (a limit that may be absent)."""
    f = number(where, v, text=text)
    if f <= 0.0:
        raise ValueError(f"{where} must be > 0 (or inf for no limit), got {v!r}")
    return f


def unit_interval(where: str, v: Any, *, text: bool = False) -> float:
    """A finite number in ``[0, 1]`` (a fraction, a weight)."""
    f = finite(where, v, text=text)
    if not 0.0 <= f <= 1.0:
        raise ValueError(f"{where} must lie in [0, 1], got {v!r}")
    return f


def open_interval(where: str, v: Any, lo: float, hi: float) -> float:
    """A finite number in the open interval ``(lo, hi)``."""
    f = finite(where, v)
    if not lo < f < hi:
        raise ValueError(f"{where} must lie in ({_fmt(lo)}, {_fmt(hi)}), got {v!r}")
    return f


def integer(where: str, v: Any, lo: int = 1, *, strict: bool = False, hi: int | None = None) -> int:
    """A whole number ``>= lo`` (and ``<= hi`` if given: a size that is allocated), as an ``int``; a
    bool is not one. A whole float such as ``2.0`` is one (values that came through JSON), unless
    ``strict`` (a count or a seed that is an ``int`` where it comes from)."""
    n = None
    if isinstance(v, numbers.Integral) and not isinstance(v, bool):
        n = int(v)
    elif (not strict and isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
          and float(v).is_integer()):
        n = int(v)
    if n is None or n < lo:
        raise ValueError(f"{where} must be an integer >= {lo}, got {v!r}")
    if hi is not None and n > hi:
        raise ValueError(f"{where} must be an integer <= {hi}, got {v!r}")
    return n


def choice(where: str, v: Any, options: Sequence[str]) -> str:
    """One of the strings ``options``."""
    if not isinstance(v, str) or v not in options:
        raise ValueError(f"{where} must be one of {', '.join(map(repr, options))}, got {v!r}")
    return v
