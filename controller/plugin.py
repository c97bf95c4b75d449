"""The controller plugin interface, and the small helpers plugins share.

A plugin is any class with the methods of :class:`ControllerPlugin`; it is found through the entry
point group ``shearloop.controllers`` (``controller/registry.py``) and driven by the controller host
(``controller/host.py``), which knows nothing about any one plugin. Plugins see plain values
(:class:`Measurement` in, :class:`Actuation` out), never wire messages.

Time base: everything is in *primary strain* (``rate_ref * t``). The rheology is rate-independent,
so strain, not time, is what the suspension responds to; ``dt_strain`` is the strain between two
measurements (the control interval).

Life cycle, as the host drives it::

    plugin = registry.load(name)           # constructor takes no arguments
    plugin.configure(params)               # may be called again while running (bumpless)
    plugin.load_state(state)               # optional: take over from a running actuator
    while running:
        act = plugin.step(measurement)     # one call per control tick
        terms = plugin.telemetry()         # named terms of the last step
    handover = plugin.state()              # for the next controller

Bumpless transfer contract
--------------------------
``state()`` returns a JSON-ready ``dict`` with at least ``"omega"`` (the last output) and
``"plugin"`` (its name); it may add ``"filtered"`` (filtered measurement) and plugin-specific keys.
``load_state(state)`` must accept the state of *any* plugin, including the minimal
``{"omega": w}`` the host builds from the last applied frequency it saw on the wire; a plugin uses
the keys it knows, ignores the rest, and its first output after ``load_state`` equals
``state["omega"]`` up to its output limits (integrator initialised from the current output).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

from protocols import checks
from protocols.actuator import ActuatorLimits, omega_in_domain

__all__ = [
    "Measurement",
    "Actuation",
    "ControllerPlugin",
    "ParamSpec",
    "ParamError",
    "OUTPUT_LIMIT_PARAMS",
    "MEDIAN_K",
    "MEDIAN_K_MAX",
    "SETPOINT_OVERRIDE",
    "check_output_limits",
    "handover_omega",
    "validate_params",
    "real",
    "non_negative",
    "positive",
    "positive_or_inf",
    "integer",
    "choice",
    "probability",
]


@dataclass(frozen=True)
class Measurement:
    """What the controller sees at one control tick (plugin-side value, not a wire message).

    Attributes
    ----------
    tick : int
        Control tick whose interval just ended (>= 0).
    time : float
        Simulation time at the end of the interval, ``1/rate_ref``.
    strain_xy : float
        Primary strain at the end of the interval (dimensionless).
    eta_r : float
        Interval-averaged relative viscosity; NaN when undefined (no primary shear, lost sample).
    sigma_xy, sigma_zy : float
        Interval-averaged shear stresses, ``eta_0 rate_ref``.
    dissipation_per_strain : float
        Energy dissipated per unit volume per unit primary strain over the interval (``W``),
        ``eta_0 rate_ref``.
    omega_applied : float
        Reduced frequency actually applied during the interval (dimensionless, >= 0).
    gamma0 : float
        Cross strain amplitude applied during the interval (dimensionless).
    setpoint : float
        Set point for eta_r (NaN: none; a plugin then holds its output).
    dt_strain : float
        Primary strain of the interval (> 0).
    """

    tick: int
    time: float
    strain_xy: float
    eta_r: float
    sigma_xy: float
    sigma_zy: float
    dissipation_per_strain: float
    omega_applied: float
    gamma0: float
    setpoint: float
    dt_strain: float


@dataclass(frozen=True)
class Actuation:
    """What the controller asks of the actuator.

    Attributes
    ----------
    omega : float
        Reduced frequency (dimensionless, >= 0, finite).
    gamma0 : float or None
        New cross strain amplitude; None keeps the current one.
    """

    omega: float
    gamma0: float | None = None

    def __post_init__(self) -> None:
        if not omega_in_domain(self.omega):
            raise ValueError(f"Actuation: omega must be a finite number >= 0, got {self.omega!r}")
        object.__setattr__(self, "omega", float(self.omega))
        if self.gamma0 is not None:
            object.__setattr__(self, "gamma0", checks.non_negative("Actuation: gamma0", self.gamma0))


@runtime_checkable
class ControllerPlugin(Protocol):
    """Interface of a controller plugin (structural: no base class needed).

    Attributes
    ----------
    name : str
        Registry name (e.g. ``"pid"``).
    description : str
        One line for ``shearloop controllers`` (optional; the registry falls back to the docstring).
    """

    name: str

    def configure(self, params: Mapping[str, Any]) -> None:
        """Set parameters (a partial update: keys not given keep their values).

        Raises ``ValueError`` naming every unknown key, and for invalid values (naming the key).
        Calling it while running must not bump the output.
        """
        ...

    def step(self, m: Measurement) -> Actuation:
        """Compute the actuation for the next interval from the measurement of the last one."""
        ...

    def state(self) -> dict[str, Any]:
        """JSON-ready state for bumpless transfer (at least ``"plugin"`` and ``"omega"``)."""
        ...

    def load_state(self, state: Mapping[str, Any]) -> None:
        """Take over from ``state`` (of this or any plugin, or just ``{"omega": w}``) without a jump."""
        ...

    def telemetry(self) -> dict[str, float]:
        """Named terms of the last step (e.g. ``p``, ``i``, ``d``, ``error``), floats."""
        ...


# --------------------------------------------------------------------------------------------
# parameter validation
# --------------------------------------------------------------------------------------------
class ParamError(ValueError):
    """A plugin parameter is unknown or invalid; the message names the plugin and the key(s)."""


Validator = Callable[[str, Any], Any]


@dataclass(frozen=True)
class ParamSpec:
    """One plugin parameter: default, validator (``(key, value) -> value``), help text with units."""

    default: Any
    check: Validator
    help: str = ""


def validate_params(owner: str, specs: Mapping[str, ParamSpec], params: Mapping[str, Any]) -> dict[str, Any]:
    """Validate ``params`` against ``specs``: unknown keys raise one error naming all of them; a bad
    value raises :class:`ParamError` naming the plugin and the key."""
    if not isinstance(params, Mapping):
        raise ParamError(f"{owner}: parameters must be a mapping, got {type(params).__name__}")
    unknown = sorted(k for k in params if k not in specs)
    if unknown:
        raise ParamError(f"{owner}: unknown parameter(s) {', '.join(map(repr, unknown))}; "
                         f"known: {', '.join(sorted(specs))}")
    out = {}
    for k, v in params.items():
        try:
            out[k] = specs[k].check(f"{owner}: parameter {k!r}", v)
        except ParamError:
            raise
        except ValueError as exc:
            raise ParamError(str(exc)) from None
    return out


# The validators of the shipped plugins' tables: :mod:`protocols.checks`, reading numbers written as
# text too (a parameter may come from the command line or a JSON file as a string).
def real(where: str, v: Any) -> float:
    """A number, not NaN (infinities pass)."""
    return checks.number(where, v, text=True)


def non_negative(where: str, v: Any) -> float:
    """A finite number >= 0."""
    return checks.non_negative(where, v, text=True)


def positive(where: str, v: Any) -> float:
    """A finite number > 0."""
    return checks.positive(where, v, text=True)


def positive_or_inf(where: str, v: Any) -> float:
    """A number > 0, or inf (no limit)."""
    return checks.positive_or_inf(where, v, text=True)


def probability(where: str, v: Any) -> float:
    """A finite number in [0, 1]."""
    return checks.unit_interval(where, v, text=True)


def integer(lo: int = 1, hi: int | None = None) -> Validator:
    """The validator of a whole number >= ``lo`` (and <= ``hi``: a size the plugin allocates)."""
    return lambda where, v: checks.integer(where, v, lo, hi=hi)


def choice(*options: str) -> Validator:
    """The validator of one of the strings ``options``."""
    return lambda where, v: checks.choice(where, v, options)


def optional_finite(where: str, v: Any) -> float:
    """A finite number, or None meaning "not set" (returned as NaN)."""
    if v is None:
        return math.nan
    f = real(where, v)
    if not math.isfinite(f):
        raise ParamError(f"{where} must be finite or null, got {v!r}")
    return f


#: The output-limit parameters every shipped plugin takes (same keys, defaults and checks; the
#: defaults are the actuator's, :class:`protocols.actuator.ActuatorLimits`). A plugin spreads
#: them into its own table: ``{..., **OUTPUT_LIMIT_PARAMS, ...}``.
OUTPUT_LIMIT_PARAMS: dict[str, ParamSpec] = {
    "omega_min": ParamSpec(ActuatorLimits.omega_min, non_negative, "lower output limit (reduced frequency)"),
    "omega_max": ParamSpec(ActuatorLimits.omega_max, non_negative, "upper output limit (reduced frequency)"),
    "rate_limit": ParamSpec(math.inf, positive_or_inf, "max |d omega / d strain| (inf: none)"),
}


def handover_omega(owner: str, state: Mapping[str, Any]) -> float:
    """The ``"omega"`` of a hand-over state (the last applied output), checked: a finite number."""
    return checks.finite(f"{owner}: load_state 'omega' (the last applied output)", state.get("omega"))


#: Rows the shipped plugins' tables share where the row is the same (key, default, check, help).
MEDIAN_K_MAX = 1001
"""Longest running median a plugin accepts (its filter keeps k floats, and ``--param`` comes from
outside): 1001 samples is 500 ticks of delay, far past any useful filter."""
MEDIAN_K = ParamSpec(3, integer(1, MEDIAN_K_MAX), f"running-median length (1: off; at most {MEDIAN_K_MAX})")
SETPOINT_OVERRIDE = ParamSpec(math.nan, optional_finite, "set point override (null: the measurement's)")


def check_output_limits(owner: str, params: Mapping[str, Any]) -> None:
    """Raise :class:`ParamError` unless ``params["omega_min"] <= params["omega_max"]``."""
    if params["omega_max"] < params["omega_min"]:
        raise ParamError(f"{owner}: omega_max ({params['omega_max']}) must be >= omega_min "
                         f"({params['omega_min']})")
