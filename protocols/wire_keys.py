"""Wire contract, key layout: every Zenoh key of a session.

Part of :mod:`protocols.wire`, which re-exports every name here.  All keys
live under ``shearloop/<session>/`` (:data:`PREFIX`, then the session id,
see :func:`key`); the table of keys, payloads and publishers is in the
:mod:`protocols.wire` docstring.  Session and controller ids are single
key chunks, checked by :func:`protocols.wire_validate.validate_session`.
Standard library only.
"""

from __future__ import annotations

from .wire_validate import WireError, validate_id, validate_session

__all__ = [
    "PREFIX",
    "key",
    "STRESS",
    "SNAPSHOT",
    "STATUS",
    "STARTED",
    "SIM_ALIVE",
    "ACTUATOR",
    "TELEMETRY",
    "CONTROLLER_ALIVE",
    "EVENTS",
    "stress_key",
    "snapshot_key",
    "status_key",
    "started_key",
    "sim_alive_key",
    "actuator_key",
    "telemetry_key",
    "controller_alive_key",
    "controller_alive_prefix",
    "controller_alive_glob",
    "events_key",
    "session_glob",
]

PREFIX = "shearloop"
"""First chunk of every key."""

# key suffixes (relative to shearloop/<session>/)
STRESS = "sim/stress"
SNAPSHOT = "sim/snapshot"
STATUS = "sim/status"
STARTED = "sim/started"
SIM_ALIVE = "sim/alive"
ACTUATOR = "actuator/ocs"
TELEMETRY = "controller/telemetry"
CONTROLLER_ALIVE = "controller/alive"
EVENTS = "events"


def key(session: str, *parts: str) -> str:
    """Return ``"shearloop/<session>/<part>/<part>..."``.

    ``session`` is validated (:func:`validate_session`); each part may itself
    contain ``/`` (e.g. :data:`STRESS`), but no empty chunk.
    """
    validate_session(session)
    out = [PREFIX, session]
    for p in parts:
        if not isinstance(p, str) or not p or "//" in p or p.startswith("/") or p.endswith("/"):
            raise WireError(f"bad key part {p!r}", "key")
        out.append(p)
    return "/".join(out)


def stress_key(session: str) -> str:
    """``shearloop/<session>/sim/stress`` (StressSample, every control tick)."""
    return key(session, STRESS)


def snapshot_key(session: str) -> str:
    """``shearloop/<session>/sim/snapshot`` (StateSnapshot, every K ticks)."""
    return key(session, SNAPSHOT)


def status_key(session: str) -> str:
    """``shearloop/<session>/sim/status`` (queryable replying one Status)."""
    return key(session, STATUS)


def started_key(session: str) -> str:
    """``shearloop/<session>/sim/started`` (queryable replying the current run's ``started`` Event)."""
    return key(session, STARTED)


def sim_alive_key(session: str) -> str:
    """``shearloop/<session>/sim/alive`` (liveliness token of the sim server)."""
    return key(session, SIM_ALIVE)


def actuator_key(session: str) -> str:
    """``shearloop/<session>/actuator/ocs`` (ActuatorCommand)."""
    return key(session, ACTUATOR)


def telemetry_key(session: str) -> str:
    """``shearloop/<session>/controller/telemetry`` (ControllerTelemetry)."""
    return key(session, TELEMETRY)


def controller_alive_key(session: str, controller_id: str) -> str:
    """``shearloop/<session>/controller/alive/<id>`` (controller liveliness token)."""
    return key(session, CONTROLLER_ALIVE, validate_id(controller_id))


def controller_alive_prefix(session: str) -> str:
    """``shearloop/<session>/controller/alive`` (prefix of the tokens; strip to get ids)."""
    return key(session, CONTROLLER_ALIVE)


def controller_alive_glob(session: str) -> str:
    """``shearloop/<session>/controller/alive/**`` (to watch every controller)."""
    return key(session, CONTROLLER_ALIVE, "**")


def events_key(session: str) -> str:
    """``shearloop/<session>/events`` (Event)."""
    return key(session, EVENTS)


def session_glob(session: str) -> str:
    """``shearloop/<session>/**`` (every key of a session, e.g. for a recorder)."""
    return key(session, "**")
