"""The actuator's rules for the commanded cross-shear frequency ``omega`` (reduced, dimensionless).

Two rules, each written here once:

* the physical domain: a frequency is a finite number >= 0 (:func:`omega_in_domain`), checked by
  the wire codec, the plugin's :class:`~controller.plugin.Actuation`, the controller host and the
  controlled flow's ``set_command``;
* the scene's limits (``[control]`` ``omega_min``, ``omega_max``, ``max_step`` per tick):
  :class:`ActuatorLimits`, which the sim server's supervisor rejects commands with
  (:meth:`ActuatorLimits.rejection`) and the controller host clamps its commands to
  (:meth:`ActuatorLimits.clamp`, from the limits the server announces in its ``started`` event,
  :meth:`ActuatorLimits.announced`).

Standard library only: both sides of the wire import it.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

__all__ = ["EPS", "omega_in_domain", "ActuatorLimits"]

#: Tolerance of the limit checks (a command exactly at a limit, up to rounding, is accepted).
EPS = 1e-12


def omega_in_domain(omega: Any) -> bool:
    """Whether ``omega`` is a frequency at all: a real number (not a bool), finite, >= 0."""
    return (not isinstance(omega, bool) and isinstance(omega, numbers.Real) and math.isfinite(omega)
            and omega >= 0)


@dataclass(frozen=True)
class ActuatorLimits:
    """The frequencies a command may ask for: ``omega_min <= omega <= omega_max``, and at most
    ``max_step`` away from the applied frequency (per control tick)."""

    omega_min: float = 0.0
    omega_max: float = 20.0
    max_step: float = 2.0

    def __post_init__(self) -> None:
        lo, hi, step = self.omega_min, self.omega_max, self.max_step
        if not (all(isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                    for v in (lo, hi, step)) and 0 <= lo <= hi and step > 0):
            raise ValueError(f"actuator limits need 0 <= omega_min <= omega_max and max_step > 0 (all finite), "
                             f"got omega in [{lo}, {hi}], step {step}")

    def rejection(self, omega: float, applied: float) -> tuple[str, str] | None:
        """Why ``omega`` may not follow ``applied``: ``(reason, message)`` with reason ``below_min``,
        ``above_max`` or ``step_too_large``; None if it may."""
        if omega < self.omega_min - EPS:
            return "below_min", f"omega {omega} < omega_min {self.omega_min}"
        if omega > self.omega_max + EPS:
            return "above_max", f"omega {omega} > omega_max {self.omega_max}"
        if abs(omega - applied) > self.max_step + EPS:
            return "step_too_large", f"|omega {omega} - applied {applied}| > max_step {self.max_step}"
        return None

    @classmethod
    def announced(cls, detail: Any) -> tuple[ActuatorLimits, float]:
        """The limits and the tick ``interval`` (strain) a ``started`` event's ``detail`` announces.
        Raises ValueError naming what is missing or wrong (a peer's bytes: checked, not trusted)."""
        keys = ("omega_min", "omega_max", "max_step", "interval")
        if not isinstance(detail, dict) or not all(k in detail for k in keys):
            raise ValueError(f"the announcement needs {', '.join(keys)}")
        vals = [detail[k] for k in keys]
        try:
            if any(isinstance(v, bool) or not isinstance(v, numbers.Real) for v in vals):
                raise TypeError
            lo, hi, step, interval = (float(v) for v in vals)
        except (TypeError, OverflowError):
            raise ValueError(f"the limits are not float numbers: {vals!r:.120}") from None
        if not (math.isfinite(interval) and interval > 0):
            raise ValueError(f"interval must be finite and > 0, got {interval}")
        return cls(lo, hi, step), interval

    def clamp(self, omega: float, applied: float) -> float:
        """The allowed frequency nearest ``omega``: within the limits, then within ``max_step`` of
        ``applied``."""
        omega = min(max(omega, self.omega_min), self.omega_max)
        return min(max(omega, applied - self.max_step), applied + self.max_step)
