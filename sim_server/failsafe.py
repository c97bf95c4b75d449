"""Command gate and fail-safe of the simulation service (pure logic: no Zenoh, no clock).

The service feeds it what arrives (command payloads, controller liveliness changes) and asks it,
at the start of every control tick, which frequency to apply. Wall-clock times are passed in
(``now``, seconds), so the logic is deterministic and testable on its own.

Command rules, checked in this order (each violation publishes ``command_rejected`` with
``detail.reason``; at most :data:`REJECT_EVENTS_PER_S` such events per second, the rest are
counted and the next event says how many were suppressed in ``detail.suppressed``):

* ``malformed``: the payload does not decode (:func:`protocols.wire.decode`: not JSON, wrong
  version or type, missing / unknown field, a member named twice, wrong type, NaN / Infinity,
  negative omega, a string too long ...);
* ``not_controller``: ``source`` is not the id of a controller liveliness token
  (``controller/alive/<source>``), or it is one but another controller holds control and this
  one announced itself before that holder (see *Control authority*);
* ``wrong_session``: ``session`` differs from the server's;
* ``stale``: the tick has already started (lockstep), or is more than ``max_lag_ticks`` behind
  the next tick (realtime / max), or is older than the last applied command's tick;
* ``too_far_ahead``: the tick is more than :data:`MAX_AHEAD_TICKS` after the next tick;
* ``queue_full``: the source already has :data:`MAX_PENDING_PER_SOURCE` commands pending, or
  :data:`MAX_PENDING` are pending in all;
* ``below_min`` / ``above_max``: outside ``[omega_min, omega_max]`` (gamma0 is only checked to
  be >= 0 by the codec);
* ``step_too_large``: ``|omega - omega_applied| > max_step`` (per tick).

Rejected commands change nothing. A valid command is *pending* until the tick it names starts
(or the next tick, if its tick is already past in realtime / max mode: sample-and-hold); at a
tick start the latest pending command due is applied.

Fail-safe: entered when every controller liveliness token has gone (``controller_lost``), or
no command was accepted for ``command_timeout_s`` (``command_timeout``; in lockstep: a tick's
command did not come in time). While in fail-safe the action is applied at every tick start:
``hold`` keeps the last frequency, ``ramp`` moves it towards ``safe_omega`` by at most
``max_step`` per tick. It is cleared (``failsafe_cleared``) by the first valid command that
arrives while a controller token is present; that command is then applied as usual.

Control authority: the *holder* is the controller whose command was last accepted. A command
from an announced controller is accepted when nobody holds control (first command, or the
holder's token has gone) or when its token appeared *after* the holder's (the newcomer of a
hand-over, ``docs/wire.md``); either way a ``control_taken`` event (``detail``: ``controller``,
``previous``, ``reason`` = ``free`` | ``holder_gone`` | ``newcomer``, ``tick``) is published, and
commands still pending from other sources are dropped. Any other command is ``not_controller``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from protocols import wire
from protocols.actuator import ActuatorLimits

__all__ = ["Limits", "Supervisor", "MAX_AHEAD_TICKS", "MAX_PENDING", "MAX_PENDING_PER_SOURCE",
           "MAX_CONTROLLERS", "REJECT_EVENTS_PER_S"]

MAX_AHEAD_TICKS = 3
"""A command may name at most this many ticks after the next one (else ``too_far_ahead``)."""
MAX_PENDING_PER_SOURCE = 4
"""Commands one source may have pending (else ``queue_full``)."""
MAX_PENDING = 16
"""Commands pending in all (else ``queue_full``)."""
MAX_CONTROLLERS = 64
"""Controller tokens tracked; further ones are ignored (counted in ``tokens_ignored``)."""
REJECT_EVENTS_PER_S = 50.0
"""Rate of ``command_rejected`` events (token bucket, same burst); the rest are counted."""


@dataclass(frozen=True)
class Limits(ActuatorLimits):
    """The actuator limits (:class:`protocols.actuator.ActuatorLimits`) and the fail-safe settings,
    from the scene's ``[control]`` table."""

    failsafe: str = "hold"  # or "ramp"
    safe_omega: float = 0.0
    command_timeout_s: float = 5.0

    @classmethod
    def from_control(cls, c: Any) -> "Limits":
        return cls(c.omega_min, c.omega_max, c.max_step, c.failsafe, c.safe_omega, c.command_timeout_s)


class Supervisor:
    """Decides the frequency applied at each tick (see the module docstring).

    ``events`` collects ``(kind, message, detail)`` tuples for the service to publish; it
    empties them with :meth:`drain_events`.
    """

    def __init__(self, session: str, limits: Limits, omega: float, gamma0: float, *,
                 lockstep: bool, max_lag_ticks: int = 10, now: float = 0.0):
        self.session = session
        self.limits = limits
        # the decided (applied) omega: the supervisor owns the decision, the service hands it to the
        # plant's flow at each tick boundary, which integrates it (the flow keeps the time history)
        self.omega = float(omega)
        self.gamma0 = float(gamma0)
        self.lockstep = lockstep
        self.max_lag_ticks = int(max_lag_ticks)
        self.controllers: dict[str, int] = {}  # announced controller id -> order of appearance
        self._joins = 0
        self.holder: str | None = None  # the controller in control (see the module docstring)
        self.tokens_ignored = 0
        self.rejections_suppressed = 0
        self._suppressed = 0
        self._bucket = REJECT_EVENTS_PER_S
        self._bucket_t = now
        self._now = now
        self.failsafe = False
        self.last_accepted_wall = now
        self.last_applied_tick = -1
        self.pending: list[wire.ActuatorCommand] = []
        self.commands_applied = 0
        self.commands_rejected = 0
        self.failsafe_events = 0
        self.rejected_tick = -1  # tick named by the last decodable command that was rejected
        self.events: list[tuple[str, str, dict]] = []

    # -- inputs --------------------------------------------------------------------------------
    @property
    def controller_alive(self) -> bool:
        return bool(self.controllers)

    def on_liveliness(self, controller_id: str, alive: bool, now: float) -> None:
        """A controller token appeared (``alive``) or disappeared. Ids that are not one valid key
        chunk, and tokens beyond :data:`MAX_CONTROLLERS`, are ignored (counted)."""
        try:
            wire.validate_id(controller_id)
        except wire.WireError:
            self.tokens_ignored += 1
            return
        if alive and controller_id not in self.controllers:
            if len(self.controllers) >= MAX_CONTROLLERS:
                self.tokens_ignored += 1
                return
            self._joins += 1
            self.controllers[controller_id] = self._joins
            self._event("controller_joined", f"controller {controller_id!r} is alive", id=controller_id)
        elif not alive and controller_id in self.controllers:
            del self.controllers[controller_id]
            self._event("controller_left", f"controller {controller_id!r} is gone", id=controller_id)
            if not self.controllers:
                self.enter_failsafe("controller_lost", "no controller liveliness token left")

    def on_payload(self, payload: bytes, next_tick: int, now: float) -> wire.ActuatorCommand | None:
        """Check one command payload; keep it pending if valid. Returns the command or None."""
        self._now = now
        try:
            cmd = wire.decode(payload, wire.ActuatorCommand)
        except wire.WireError as e:
            self._reject("malformed", str(e), e.field, source=None, tick=None)
            return None
        takeover = self._authority(cmd.source)
        if takeover is None:
            why = "no controller token with this id" if cmd.source not in self.controllers else \
                f"controller {self.holder!r} holds control"
            return self._reject("not_controller", f"source {cmd.source!r}: {why}", "source", cmd, answer=False)
        if cmd.session != self.session:
            return self._reject("wrong_session", f"command for session {cmd.session!r}", "session", cmd)
        oldest = next_tick if self.lockstep else next_tick - self.max_lag_ticks
        if cmd.tick < oldest or cmd.tick < self.last_applied_tick:
            return self._reject("stale", f"command for tick {cmd.tick} but tick {next_tick} is next", "tick", cmd)
        if cmd.tick > next_tick + MAX_AHEAD_TICKS:
            return self._reject("too_far_ahead", f"command for tick {cmd.tick} but tick {next_tick} is next "
                                f"(at most {MAX_AHEAD_TICKS} ahead)", "tick", cmd)
        problem = self._limit_problem(cmd.omega)
        if problem:
            return self._reject(problem[0], problem[1], "omega", cmd)
        if takeover:
            previous, self.holder = self.holder, cmd.source
            self.pending = [c for c in self.pending if c.source == cmd.source]
            self._event("control_taken", f"controller {cmd.source!r} took control ({takeover}) at tick {cmd.tick}",
                        controller=cmd.source, previous=previous, reason=takeover, tick=cmd.tick)
        mine = sum(1 for c in self.pending if c.source == cmd.source)
        if mine >= MAX_PENDING_PER_SOURCE or len(self.pending) >= MAX_PENDING:
            return self._reject("queue_full", f"{mine} commands of {cmd.source!r} already pending "
                                f"(at most {MAX_PENDING_PER_SOURCE}, {MAX_PENDING} in all)", "tick", cmd)
        self.pending.append(cmd)
        self.last_accepted_wall = now
        return cmd

    def _authority(self, source: str) -> str | bool | None:
        """None: ``source`` may not command; False: it holds control; else the take-over reason."""
        order = self.controllers.get(source)
        if order is None:
            return None
        if self.holder == source:
            return False
        if self.holder is None:
            return "free"
        if self.holder not in self.controllers:
            return "holder_gone"
        return "newcomer" if order > self.controllers[self.holder] else None

    def has_command_for(self, tick: int) -> bool:
        """Whether a valid command due at ``tick`` is pending (lockstep stops waiting then)."""
        return any(c.tick <= tick for c in self.pending)

    def check_timeout(self, now: float) -> None:
        """Enter the fail-safe if no command was accepted for ``command_timeout_s``."""
        if not self.failsafe and now - self.last_accepted_wall > self.limits.command_timeout_s:
            self.enter_failsafe("command_timeout",
                                f"no valid command for {now - self.last_accepted_wall:.2f} s")

    # -- decision ------------------------------------------------------------------------------
    def begin_tick(self, tick: int) -> tuple[float, float | None]:
        """The ``(omega, gamma0 or None)`` to apply from the start of ``tick`` on."""
        due = [c for c in self.pending if c.tick <= tick]
        self.pending = [c for c in self.pending if c.tick > tick]
        gamma0 = None
        if due:
            cmd = due[-1]
            problem = self._limit_problem(cmd.omega)  # the applied omega may have moved (ramp)
            if problem:
                self._reject(problem[0], problem[1], "omega", cmd)
            elif self.failsafe and not self.controllers:
                self._reject("failsafe", "fail-safe active and no controller token present", None, cmd)
            else:
                if self.failsafe:
                    self.failsafe = False
                    self._event("failsafe_cleared", f"controller {cmd.source!r} took over at tick {tick}",
                                controller=cmd.source, tick=tick)
                self.omega = cmd.omega
                if cmd.gamma0 is not None:
                    self.gamma0 = gamma0 = cmd.gamma0
                self.last_applied_tick = cmd.tick
                self.commands_applied += 1
                return self.omega, gamma0
        if self.failsafe and self.limits.failsafe == "ramp":
            d = self.limits.safe_omega - self.omega
            self.omega += math.copysign(min(abs(d), self.limits.max_step), d)
        return self.omega, None

    def enter_failsafe(self, reason: str, message: str) -> None:
        if self.failsafe:
            return
        self.failsafe = True
        self.failsafe_events += 1
        lim = self.limits
        action = "hold" if lim.failsafe == "hold" else f"ramp to {lim.safe_omega} by <= {lim.max_step}/tick"
        self._event("failsafe_entered", f"{message}: {action}", reason=reason, action=lim.failsafe,
                    omega=self.omega, safe_omega=lim.safe_omega)

    # -- helpers -------------------------------------------------------------------------------
    def _limit_problem(self, omega: float) -> tuple[str, str] | None:
        return self.limits.rejection(omega, self.omega)

    def _reject(self, reason: str, message: str, field: str | None, cmd: wire.ActuatorCommand | None = None,
                *, source: str | None = None, tick: int | None = None, answer: bool = True) -> None:
        """Count a rejection and publish it (rate-limited). ``answer``: the command counts as the
        controller's answer for its tick (lockstep shortens its wait); not for non-controllers."""
        self.commands_rejected += 1
        if cmd is not None:
            source, tick = cmd.source, cmd.tick
            if answer:
                self.rejected_tick = cmd.tick
        self._bucket = min(REJECT_EVENTS_PER_S,
                           self._bucket + (self._now - self._bucket_t) * REJECT_EVENTS_PER_S)
        self._bucket_t = self._now
        if self._bucket < 1.0:
            self._suppressed += 1
            self.rejections_suppressed += 1
            return None
        self._bucket -= 1.0
        extra = {"suppressed": self._suppressed} if self._suppressed else {}
        self._suppressed = 0
        self._event("command_rejected", f"{reason}: {wire.safe_text(message, 300)}", reason=reason, field=field,
                    source=source, tick=tick, **extra)
        return None

    def _event(self, kind: str, message: str, **detail: Any) -> None:
        self.events.append((kind, message, detail))

    def drain_events(self) -> list[tuple[str, str, dict]]:
        out, self.events = self.events, []
        return out
