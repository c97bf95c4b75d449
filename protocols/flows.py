"""Flow protocols: the deformation history applied to the simulation box.

Every protocol is a small object whose rates and strains are *pure functions
of time* (closed form, no integration), following Ness, Mari & Cates (2018),
"Shaken and stirred", and ``docs/physics.md#flow-protocols``.

Conventions and units
---------------------
* Background flow ``u(x) = (rate_xy * y, 0, rate_zy * y)``: x is the flow
  (primary) direction, y the gradient direction, z the cross / vorticity
  direction.
* Time is measured in ``1 / rate_ref`` (the reference primary shear rate,
  ``rate_ref = 1`` in the simulation units), so one time unit of steady shear
  at ``rate = 1`` is one strain unit.
* Rates (``rate``, ``rate_xy``, ``rate_zy``) are in units of ``rate_ref``.
* Strains (``gamma0``, ``Gamma``, ``strain_xy``, ``strain_zy``) are
  dimensionless.
* Angular frequencies (``angular_frequency`` properties) are in
  ``rate_ref`` (radians per unit time).  The *parameters* ``omega`` and
  ``omega_pri`` are **reduced** frequencies ``omega * gamma0 / rate``
  (dimensionless), as in the paper; they are converted internally.
* All strains are zero at ``t = 0``: ``strains(t)`` is the exact time
  integral of ``rates`` from 0 to ``t``.
* ``rates`` is right-continuous at phase boundaries: at a boundary time the
  rates of the phase that *starts* there are returned.

Amplitude convention for ``gamma0 == 0``: the cross shear is switched off
(zero strain and rate) and the angular frequency is reported as 0, since the
physical frequency ``omega * rate / gamma0`` is undefined.

Where they are: this module holds the interface (:class:`Flow`), the registry and
:func:`make_flow`; the prescribed protocols are in :mod:`protocols.flows_prescribed`, the
controlled one in :mod:`protocols.flows_controlled`, what they share in :mod:`protocols.flows_params`
(the rule of every parameter, :data:`~protocols.flows_params.PARAM_RULES`, which the scene's schema
reads too). Standard library only; all returned numbers are Python floats.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from .flows_controlled import ControlledOscillatory
from .flows_prescribed import AlternatingOscillatory, Biaxial, PureOscillation, SimpleOscillatory, SteadyShear

__all__ = [
    "Flow",
    "SteadyShear",
    "Biaxial",
    "SimpleOscillatory",
    "AlternatingOscillatory",
    "PureOscillation",
    "ControlledOscillatory",
    "FLOW_NAMES",
    "FLOW_PARAMS",
    "make_flow",
    "strain_increment",
]


# --------------------------------------------------------------------------
# Interface
# --------------------------------------------------------------------------
@runtime_checkable
class Flow(Protocol):
    """Interface shared by all flow protocols.

    Attributes
    ----------
    name : str
        Short protocol name as accepted by :func:`make_flow`.
    """

    name: str

    def rates(self, t: float) -> tuple[float, float]:
        """Return ``(rate_xy, rate_zy)`` at time ``t``.

        Parameters
        ----------
        t : float
            Time, in ``1 / rate_ref``.

        Returns
        -------
        tuple of float
            ``(rate_xy, rate_zy)`` in ``rate_ref``; right-continuous at phase
            boundaries.
        """
        ...

    def strains(self, t: float) -> tuple[float, float]:
        """Return ``(strain_xy, strain_zy)`` at time ``t``.

        Parameters
        ----------
        t : float
            Time, in ``1 / rate_ref``.

        Returns
        -------
        tuple of float
            Dimensionless strains, the exact integrals of :meth:`rates` from
            ``t = 0``.
        """
        ...

    def next_boundary(self, t: float) -> float:
        """Return the smallest time ``> t`` at which the rates jump.

        Parameters
        ----------
        t : float
            Time, in ``1 / rate_ref``.

        Returns
        -------
        float
            Time of the next discontinuity of :meth:`rates`, in
            ``1 / rate_ref``; ``math.inf`` if there is none.
        """
        ...

    def params(self) -> dict[str, Any]:
        """Return the protocol parameters as a ``dict`` (keyword -> value)."""
        ...

    def peak_rate(self) -> float:
        """Upper bound of |rate_xy| and |rate_zy| over the protocol (the controlled one: at its
        current command), in ``rate_ref``; the engine caps its time step with it."""
        ...

    def oscillation_amplitude(self) -> float:
        """Strain amplitude of the protocol's oscillation (the controlled one: at its current
        command), dimensionless; 0 when nothing oscillates (steady shear, a zero frequency). The
        contacts' hardness limit scales with it (:mod:`sim_server.hardness`)."""
        ...


# --------------------------------------------------------------------------
# Factory and helpers
# --------------------------------------------------------------------------
_REGISTRY: dict[str, type] = {
    "SS": SteadyShear,
    "SO": SimpleOscillatory,
    "biaxial": Biaxial,
    "AO": AlternatingOscillatory,
    "oscillation": PureOscillation,
    "controlled": ControlledOscillatory,
}
#: Parameters each protocol takes (``make_flow(name, **params)``), in order: each protocol's own
#: ``param_names()``. The scene schema reads this table too.
FLOW_PARAMS: dict[str, tuple[str, ...]] = {name: cls.param_names() for name, cls in _REGISTRY.items()}

#: Names accepted by :func:`make_flow`.
FLOW_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def make_flow(name: str, **params: Any) -> Flow:
    """Build a flow protocol by name.

    Parameters
    ----------
    name : str
        One of ``"SS"``, ``"SO"``, ``"biaxial"``, ``"AO"``,
        ``"oscillation"``, ``"controlled"`` (matched case-insensitively).
    **params
        Protocol parameters (see each class); omitted ones take defaults.
        ``omega`` / ``omega_pri`` are reduced frequencies
        ``omega gamma0 / rate``.

    Returns
    -------
    Flow
        The protocol object.

    Raises
    ------
    ValueError
        Unknown ``name`` or parameter (the message lists the valid ones), or a
        non-finite / out-of-range value (the message names the parameter and
        the value).
    """
    key = None
    if isinstance(name, str):
        key = next((k for k in _REGISTRY if k.lower() == name.lower()), None)
    if key is None:
        raise ValueError(
            f"unknown flow protocol {name!r}; valid names: {', '.join(FLOW_NAMES)}"
        )
    allowed = FLOW_PARAMS[key]
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(map(repr, unknown))} for flow {key!r}; "
            f"valid parameters: {', '.join(allowed)}"
        )
    return _REGISTRY[key](**params)


def strain_increment(flow: Flow, t0: float, t1: float) -> tuple[float, float]:
    """Strain accumulated between two times.

    Parameters
    ----------
    flow : Flow
        Any flow protocol.
    t0, t1 : float
        Start and end times, in ``1/rate_ref``.

    Returns
    -------
    tuple of float
        ``(dxy, dzy) = strains(t1) - strains(t0)``, dimensionless.
    """
    a = flow.strains(t0)
    b = flow.strains(t1)
    return (b[0] - a[0], b[1] - a[1])
