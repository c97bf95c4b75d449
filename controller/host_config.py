"""What a controller host is told and trusts: its settings (:class:`HostConfig`), the limits on
what it believes from the network (the ``*_AHEAD`` ticks, queue bounds, status recheck), and how it
reads a wire sample into the plugin's :class:`~controller.plugin.Measurement`. The host process
itself is :mod:`controller.host`."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping

from protocols import checks, wire

from .plugin import Measurement

__all__ = ["HostConfig", "measurement_from_sample", "finite_or_none", "json_terms", "SAMPLE_AHEAD",
           "UNCHECKED_AHEAD", "FOREIGN_AHEAD", "QUEUE_CAP", "QUEUE_BYTES", "STATUS_RECHECK_S", "FINISH_GRACE_S",
           "START_EVENT_WAIT_S"]

SAMPLE_AHEAD = 1
"""Ticks a sample may lie after the last trusted one before the server's status must confirm it."""
UNCHECKED_AHEAD = 10
"""When no status reply can be had, a sample may still lie this many ticks ahead."""
FOREIGN_AHEAD = 2
"""Another controller's command counts for the hand-over only up to this many ticks after the last
trusted sample (a stray far-future command cannot silence this host)."""
QUEUE_CAP = {"stress": 256, "event": 256, "command": 256, "telemetry": 256, "alive": 1024, "gone": 1024,
             "wake": 64}
"""Messages of each kind waiting to be handled at most; more are dropped (``dropped`` counts them)."""
QUEUE_BYTES = 8 * 1024 * 1024
"""Payload bytes waiting to be handled at most (all kinds together)."""
STATUS_RECHECK_S = 0.1
"""Least time between two status queries made to check a sample or an event."""
FINISH_GRACE_S = 1.0
"""After a confirmed 'finished' event, how long the host waits for the run's last sample (which
travels on another key and may arrive after the event) to answer it before it exits."""

START_EVENT_WAIT_S = 1.0
"""How long the host holds a run's tick-0 sample for that run's ``started`` event (published before
it, on another key, so it may arrive after it). The event carries the actuator limits the plugin
is configured with (anti-windup, rate limit); answering tick 0 before them gave a lockstep run a
different trajectory in some runs. Well under the lockstep command timeout (5-10 s in the scenes);
if no event comes (a host started mid-run), tick 0 is answered without them."""


@dataclass(frozen=True)
class HostConfig:
    """Settings of one controller host (validated on construction)."""

    plugin: str
    session: str
    params: Mapping[str, Any] = field(default_factory=dict)
    controller_id: str | None = None       # default: "<plugin>-<pid>"
    setpoint: float | None = None          # overrides the samples' set point
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    zenoh_config: str | None = None
    status_timeout_s: float = 1.0
    takeover_timeout_s: float = 3.0
    idle_timeout_s: float | None = None    # exit (status 3) after this long without a sample
    stall_warn_s: float = 10.0
    max_ticks: int | None = None           # exit after answering this many samples
    exit_on_finished: bool = True
    yield_to_newcomer: bool = True
    quiet: bool = False

    def __post_init__(self) -> None:
        wire.validate_session(self.session)
        cid = self.controller_id or f"{self.plugin}-{os.getpid()}"
        wire.validate_id(cid)
        object.__setattr__(self, "controller_id", cid)
        if self.setpoint is not None:
            checks.positive("setpoint", self.setpoint)
        for name in ("status_timeout_s", "takeover_timeout_s", "stall_warn_s"):
            checks.non_negative(name, getattr(self, name))
        if self.idle_timeout_s is not None:
            checks.positive_or_inf("idle_timeout_s", self.idle_timeout_s)
        if self.max_ticks is not None:
            checks.integer("max_ticks", self.max_ticks, 1)
        object.__setattr__(self, "connect", tuple(self.connect))
        object.__setattr__(self, "listen", tuple(self.listen))


def measurement_from_sample(s: wire.StressSample, prev: wire.StressSample | None,
                            setpoint: float | None = None) -> Measurement:
    """Plugin-side :class:`Measurement` of a wire sample (``dt_strain`` from the previous sample).

    Without the previous tick's sample, ``dt_strain = strain_xy / (tick + 1)`` (tick 0 covers
    strain ``[0, interval]``, so this is the interval for a constant rate).
    """
    if prev is not None and prev.tick == s.tick - 1 and s.strain_xy > prev.strain_xy:
        dt = s.strain_xy - prev.strain_xy
    else:
        dt = s.strain_xy / (s.tick + 1) if s.strain_xy > 0 else math.nan
    sp = setpoint if setpoint is not None else (s.setpoint if s.setpoint is not None else math.nan)
    return Measurement(tick=s.tick, time=s.time, strain_xy=s.strain_xy,
                       eta_r=s.eta_r if s.eta_r is not None else math.nan, sigma_xy=s.sigma_xy,
                       sigma_zy=s.sigma_zy, dissipation_per_strain=s.dissipation_per_strain,
                       omega_applied=s.omega, gamma0=s.gamma0, setpoint=float(sp), dt_strain=float(dt))


def finite_or_none(x: Any) -> float | None:
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def json_terms(terms: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in terms.items():
        if isinstance(v, (bool, str)) or v is None:
            out[str(k)] = v
        else:
            out[str(k)] = finite_or_none(v)
    return out
