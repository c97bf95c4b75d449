"""What the flow protocols (:mod:`protocols.flows`) share: the rule of every parameter, their
``params()`` and the reduced-to-angular frequency conversion.

:data:`PARAM_RULES` is the one statement of each parameter's default and bounds (a name means the
same in every protocol that takes it): the protocols check their arguments against it with
:func:`check_param` (:mod:`protocols.checks`, a ``ValueError`` naming the protocol, the parameter
and the value: ``"SteadyShear: parameter 'rate' must be > 0, got 0.0"``), and the scene's
``[protocol]`` schema is built from it (:mod:`sim_server.scene`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from .checks import finite, integer, non_negative, open_interval, positive

__all__ = ["ParamRule", "PARAM_RULES", "check_param", "angular", "ParamsMixin"]


@dataclass(frozen=True)
class ParamRule:
    """A protocol parameter's default and bounds (``gt``: >, ``ge``: >=, ``lt``: <), and whether it
    is a whole number; :meth:`bounds` in pydantic's words."""

    default: float | int
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    whole: bool = False

    def bounds(self) -> dict[str, float]:
        """The bounds as keyword arguments (``{"gt": 0}``), the ones that are set."""
        return {k: v for k, v in (("gt", self.gt), ("ge", self.ge), ("lt", self.lt)) if v is not None}


#: Every protocol parameter, in the order the scene lists them (units: :mod:`protocols.flows`).
PARAM_RULES: dict[str, ParamRule] = {
    "rate": ParamRule(1.0, gt=0.0),         # primary shear rate, rate_ref
    "gamma0": ParamRule(0.01, ge=0.0),      # cross strain amplitude
    "omega": ParamRule(1.0, ge=0.0),        # reduced frequency omega gamma0 / rate
    "omega_pri": ParamRule(0.0, ge=0.0),    # biaxial: reduced frequency of the primary axis
    "delta": ParamRule(0.0),                # biaxial: phase, rad
    "n": ParamRule(1, ge=1, whole=True),    # AO: periods per oscillatory phase
    "alpha": ParamRule(0.5, gt=0.0, lt=1.0),  # AO: oscillating fraction of a cycle
    "Gamma": ParamRule(0.01, gt=0.0),       # AO: primary strain per cycle
}


def check_param(owner: str, pname: str, value: Any) -> float | int:
    """``value`` checked against ``PARAM_RULES[pname]``, as a Python number; ``ValueError`` naming
    ``owner`` and ``pname`` otherwise."""
    rule = PARAM_RULES[pname]
    where = f"{owner}: parameter {pname!r}"
    if rule.whole:
        return integer(where, value, int(rule.ge if rule.ge is not None else 0))
    if rule.gt is not None and rule.lt is not None:
        return open_interval(where, value, rule.gt, rule.lt)
    if rule.gt == 0.0:
        return positive(where, value)
    if rule.ge == 0.0:
        return non_negative(where, value)
    assert rule.bounds() == {}, f"no check for the bounds of {pname!r}: {rule.bounds()}"
    return finite(where, value)


def angular(omega_red: float, rate: float, gamma0: float) -> float:
    """Physical angular frequency ``omega_red * rate / gamma0`` (0 if gamma0 == 0)."""
    return omega_red * rate / gamma0 if gamma0 > 0.0 else 0.0


class ParamsMixin:
    """``params()`` for dataclass protocols, and their check: every field against its rule."""

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f in fields(self):  # type: ignore[arg-type]
            object.__setattr__(self, f.name, check_param(owner, f.name, getattr(self, f.name)))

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
