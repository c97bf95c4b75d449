"""Wire contract, message schemas: the six message dataclasses and their enums.

Part of :mod:`protocols.wire`, which re-exports every name here and does
the encoding and validation.  Each message is a frozen dataclass whose
``TYPE`` is its ``"type"`` on the wire and whose fields are the members of
the JSON object, in the same names.

Units (used by every docstring below): time in ``1/rate_ref`` (one unit of
time is one unit of primary strain at the reference rate), strains
dimensionless, rates in ``rate_ref``, stresses in ``eta_0 * rate_ref``
(``eta_0`` the solvent viscosity), ``eta_r`` dimensionless (relative
viscosity ``sigma_xy / (eta_0 * rate_xy)``), power per volume in
``eta_0 * rate_ref**2``, lengths in the small-particle radius ``a``.
``omega`` is always the *reduced* cross-shear frequency
``w * gamma0 / rate`` (dimensionless), ``gamma0`` the cross strain amplitude.
"""

from __future__ import annotations

import dataclasses

from dataclasses import dataclass, field
from typing import ClassVar, Optional, Union

__all__ = [
    "StressSample",
    "SAMPLE_FIELDS",
    "StateSnapshot",
    "ActuatorCommand",
    "ControllerTelemetry",
    "Status",
    "Event",
    "MESSAGES",
    "EVENT_KINDS",
    "STATES",
    "MODES",
]

STATES = ("starting", "running", "waiting", "failsafe", "finished", "error")
"""Values of ``Status.state``."""

MODES = ("lockstep", "realtime", "max")
"""Values of ``Status.mode``."""

EVENT_KINDS = (
    "started",
    "finished",
    "command_rejected",
    "control_taken",
    "failsafe_entered",
    "failsafe_cleared",
    "behind_realtime",
    "controller_joined",
    "controller_left",
    "lockstep_timeout",
    "error",
    "info",
)
"""Event kinds the sim server emits. Other publishers may use other kinds
(``kind`` is any non-empty string); consumers must ignore kinds they do not
know."""

# Fields whose non-finite value is encoded as JSON null (documented mapping).
_NAN_TO_NULL: dict[str, frozenset[str]] = {
    "StressSample": frozenset({"eta_r", "setpoint"}),
    "ControllerTelemetry": frozenset({"measurement", "filtered", "setpoint"}),
}


@dataclass(frozen=True)
class StressSample:
    """Stress averaged over one control interval, published every tick on ``sim/stress``.

    Fields
    ------
    session : str
        Session id.
    seq : int
        Message sequence number (0, 1, 2, ... per publisher and key).
    tick : int
        Control tick that just *ended* (>= 0); the first sample is tick 0 and
        covers strain ``[0, interval]``.  A command answering this sample
        carries ``tick = sample.tick + 1`` (the tick it applies to).
    time : float
        Simulation time at the end of the interval, ``1/rate_ref``.
    strain_xy, strain_zy : float
        Primary / cross strain at the end of the interval (dimensionless), counted from the start
        of the controlled run (preshear excluded).
    rate_xy, rate_zy : float
        Interval-mean rates, ``rate_ref``.
    sigma_xy, sigma_zy : float
        Interval-averaged shear stresses, ``eta_0 rate_ref``.
    sigma_xy_hydro, sigma_xy_contact : float
        Hydrodynamic and contact parts of ``sigma_xy``, ``eta_0 rate_ref``.
    eta_r : float or None
        Relative viscosity ``sigma_xy / (eta_0 rate_xy)``, dimensionless;
        ``None`` (JSON null) when undefined (NaN on the producer side).
    pressure : float
        Particle pressure, ``eta_0 rate_ref``.
    power : float
        Interval-averaged power input per volume, ``eta_0 rate_ref**2``.
    omega : float
        Reduced frequency ``w gamma0 / rate`` actually applied during the
        interval (dimensionless, >= 0).
    gamma0 : float
        Cross strain amplitude applied during the interval (dimensionless).
    dissipation_per_strain : float
        Energy dissipated per unit volume per unit primary strain over the
        interval, ``eta_0 rate_ref`` (``power / rate_xy``).
    contacts_per_particle : float
        Mean number of contacts per particle at the end of the interval.
    setpoint : float or None
        The scene's viscosity set point (eta_r) in force at ``strain_xy``, i.e. for the next
        tick (the one the answering command applies to); None if the scene has none.
    """

    TYPE: ClassVar[str] = "StressSample"
    session: str
    seq: int
    tick: int
    time: float
    strain_xy: float
    strain_zy: float
    rate_xy: float
    rate_zy: float
    sigma_xy: float
    sigma_zy: float
    sigma_xy_hydro: float
    sigma_xy_contact: float
    eta_r: Optional[float]
    pressure: float
    power: float
    omega: float
    gamma0: float
    dissipation_per_strain: float
    contacts_per_particle: float
    setpoint: Optional[float] = None


#: the measured fields of a :class:`StressSample`, in order (what a plant's tick row holds; the
#: envelope ``session, seq, tick`` and the scene's ``setpoint`` are added by the server)
SAMPLE_FIELDS = tuple(f.name for f in dataclasses.fields(StressSample)
                      if f.name not in ("session", "seq", "tick", "setpoint"))


@dataclass(frozen=True)
class StateSnapshot:
    """Particle configuration, published every ``snapshot_every`` ticks on ``sim/snapshot``.

    Fields
    ------
    session : str
    seq : int
        Sequence number of snapshots.
    time : float
        Simulation time, ``1/rate_ref``.
    strain_xy, strain_zy : float
        Strains at ``time`` (dimensionless).
    box : list of 3 float
        Box edge lengths ``[Lx, Ly, Lz]`` in ``a``.
    shift : list of 2 float
        Lees-Edwards image shifts ``[shift_x, shift_z]`` of the periodic image
        above the box (in ``a``), i.e. strains times ``Ly`` wrapped into the box.
    positions : list of [x, y, z]
        Particle centres in ``a``, inside ``[0, L)``.
    radii : list of float
        Particle radii in ``a`` (same order as ``positions``).
    contacts : list of int
        Number of contacts of each particle.
    bonds : list of [i, j], optional
        Touching pairs (indices into ``positions``), the contact network; default empty.
    bond_forces : list of float, optional
        Normal spring force of each bond, ``kn * overlap`` in ``eta_0 a^2 rate_ref`` (the engine's force unit)
        (same order as ``bonds``; default empty).
    """

    TYPE: ClassVar[str] = "StateSnapshot"
    session: str
    seq: int
    time: float
    strain_xy: float
    strain_zy: float
    box: list[float]
    shift: list[float]
    positions: list[list[float]]
    radii: list[float]
    contacts: list[int]
    bonds: list[list[int]] = field(default_factory=list)
    bond_forces: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class ActuatorCommand:
    """Cross-shear command from a controller, on ``actuator/ocs``.

    Fields
    ------
    session : str
    seq : int
        Sequence number per controller (>= 0).
    tick : int
        The control tick this command is meant for (>= 0): the server applies
        it at the *start* of that tick, i.e. at simulation time
        ``tick * interval / rate``.  The answer to the sample of tick ``k`` is
        tick ``k + 1``.  A command for a tick that has already started is
        stale and rejected.
    omega : float
        Reduced frequency to apply (dimensionless, >= 0, finite).  The
        *actuator limits* (min/max, max step per tick) are checked by the
        server, not by this codec.
    gamma0 : float or None
        New cross strain amplitude (dimensionless, >= 0); ``None`` keeps the
        current one.
    source : str
        Name of the sender (controller id), non-empty.
    """

    TYPE: ClassVar[str] = "ActuatorCommand"
    session: str
    seq: int
    tick: int
    omega: float
    gamma0: Optional[float] = None
    source: str = "controller"


@dataclass(frozen=True)
class ControllerTelemetry:
    """What the controller saw and decided for one tick, on ``controller/telemetry``.

    Fields
    ------
    session : str
    seq : int
    tick : int
        Tick of the sample that was processed.
    time : float
        Simulation time of that sample, ``1/rate_ref``.
    controller : str
        Controller id / plugin name.
    setpoint : float or None
        Set point (eta_r) in force.
    measurement : float or None
        Raw measurement (eta_r); ``None`` if undefined.
    filtered : float or None
        Filtered measurement (eta_r); ``None`` if undefined.
    output : float
        Commanded reduced frequency omega (dimensionless).
    terms : dict
        Plugin-specific named terms (e.g. ``{"p": .., "i": .., "d": ..}``),
        string keys; values JSON numbers, strings, booleans or null.
    """

    TYPE: ClassVar[str] = "ControllerTelemetry"
    session: str
    seq: int
    tick: int
    time: float
    controller: str
    setpoint: Optional[float]
    measurement: Optional[float]
    filtered: Optional[float]
    output: float
    terms: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Status:
    """Reply of the ``sim/status`` queryable.

    Fields
    ------
    session : str
    state : str
        One of :data:`STATES`.
    mode : str
        One of :data:`MODES`.
    scene : str
        Scene name.
    tick : int
        Ticks completed.
    time : float
        Simulation time, ``1/rate_ref``.
    strain_xy : float
        Primary strain (dimensionless).
    omega : float
        Reduced frequency currently applied (dimensionless).
    gamma0 : float
        Cross strain amplitude currently applied (dimensionless).
    controller_alive : bool
        Whether at least one controller liveliness token is present.
    commands_applied, commands_rejected, failsafe_events : int
        Counters since the start of the run (``failsafe_events`` counts
        ``failsafe_entered`` events).
    """

    TYPE: ClassVar[str] = "Status"
    session: str
    state: str
    mode: str
    scene: str
    tick: int
    time: float
    strain_xy: float
    omega: float
    gamma0: float
    controller_alive: bool
    commands_applied: int
    commands_rejected: int
    failsafe_events: int


@dataclass(frozen=True)
class Event:
    """Something worth knowing, on ``events``.

    Fields
    ------
    session : str
    seq : int
    time : float
        Simulation time when it happened, ``1/rate_ref``.
    kind : str
        Event kind (see :data:`EVENT_KINDS`).
    message : str
        Human-readable description.
    detail : dict
        Machine-readable details (string keys, JSON values), e.g. for
        ``command_rejected``: ``{"reason": ..., "field": ..., "source": ...}``.
    """

    TYPE: ClassVar[str] = "Event"
    session: str
    seq: int
    time: float
    kind: str
    message: str
    detail: dict = field(default_factory=dict)


MESSAGES: dict[str, type] = {
    c.TYPE: c for c in (StressSample, StateSnapshot, ActuatorCommand, ControllerTelemetry, Status, Event)
}
"""Message name -> dataclass."""

Message = Union[StressSample, StateSnapshot, ActuatorCommand, ControllerTelemetry, Status, Event]
