"""What the flow protocols (:mod:`protocols.flows`) share: their ``params()``, the name of a parameter
in an error, and the reduced-to-angular frequency conversion.

The protocols are public constructors (``make_flow(name, **params)``), so each checks its parameters
where they come in, with :mod:`protocols.checks` (a ``ValueError`` naming the protocol, the parameter
and the value: ``"SteadyShear: parameter 'rate' must be > 0, got 0.0"``).
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

__all__ = ["param", "angular", "ParamsMixin"]


def param(owner: str, pname: str) -> str:
    """How an error names a protocol's parameter: ``"SteadyShear: parameter 'rate'"``."""
    return f"{owner}: parameter {pname!r}"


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
