"""Parameter checks of the flow protocols (:mod:`protocols.flows`), and their ``params()``.

The protocols are public constructors (``make_flow(name, **params)``), so their parameters are
checked where they come in: each check returns a Python number or raises ``ValueError`` naming the
protocol, the parameter and the value.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import fields
from typing import Any

__all__ = ["real", "positive", "non_negative", "open_unit", "positive_int", "angular", "ParamsMixin"]


def real(owner: str, pname: str, value: Any) -> float:
    """Convert ``value`` to a finite float or raise ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(
            f"{owner}: parameter {pname!r} must be a real number, got {value!r}"
        )
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{owner}: parameter {pname!r} must be finite, got {value!r}")
    return v


def positive(owner: str, pname: str, value: Any) -> float:
    """A finite float > 0."""
    v = real(owner, pname, value)
    if v <= 0.0:
        raise ValueError(f"{owner}: parameter {pname!r} must be > 0, got {value!r}")
    return v


def non_negative(owner: str, pname: str, value: Any) -> float:
    """A finite float >= 0."""
    v = real(owner, pname, value)
    if v < 0.0:
        raise ValueError(f"{owner}: parameter {pname!r} must be >= 0, got {value!r}")
    return v


def open_unit(owner: str, pname: str, value: Any) -> float:
    """A finite float in (0, 1)."""
    v = real(owner, pname, value)
    if not 0.0 < v < 1.0:
        raise ValueError(
            f"{owner}: parameter {pname!r} must lie in the open interval (0, 1), "
            f"got {value!r}"
        )
    return v


def positive_int(owner: str, pname: str, value: Any) -> int:
    """An integer >= 1 (an integral float such as 2.0 is accepted)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(
            f"{owner}: parameter {pname!r} must be an integer >= 1, got {value!r}"
        )
    if isinstance(value, numbers.Integral):
        v = int(value)
    else:
        f = float(value)
        if not (math.isfinite(f) and f.is_integer()):
            raise ValueError(
                f"{owner}: parameter {pname!r} must be an integer >= 1, got {value!r}"
            )
        v = int(f)
    if v < 1:
        raise ValueError(
            f"{owner}: parameter {pname!r} must be an integer >= 1, got {value!r}"
        )
    return v


def angular(omega_red: float, rate: float, gamma0: float) -> float:
    """Physical angular frequency ``omega_red * rate / gamma0`` (0 if gamma0 == 0)."""
    return omega_red * rate / gamma0 if gamma0 > 0.0 else 0.0


class ParamsMixin:
    """``params()`` for dataclass protocols."""

    def params(self) -> dict[str, Any]:
        """Return the constructor parameters as a ``dict``.

        Returns
        -------
        dict
            Keyword -> value; ``make_flow(self.name, **self.params())``
            rebuilds an equal object.
        """
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]

    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        """The parameters :func:`~protocols.flows.make_flow` accepts for this protocol, in order."""
        return tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
