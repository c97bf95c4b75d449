"""Command gate and fail-safe of the simulation service (pure logic: no Zenoh, no clock).

The service feeds it what arrives (command payloads, controller liveliness changes) and asks it,
at the start of every control tick, which frequency to apply. Wall-clock times are passed in
(``now``, seconds), so the logic is deterministic and testable on its own.

Command rules (each violation publishes ``command_rejected`` with ``detail.reason``):

* ``malformed``: the payload does not decode (:func:`protocols.wire.decode`: not JSON, wrong
  version or type, missing / unknown field, wrong type, NaN / Infinity, negative omega ...);
* ``wrong_session``: ``session`` differs from the server's;
* ``stale``: the tick has already started (lockstep), or is more than ``max_lag_ticks`` behind
  the next tick (realtime / max), or is older than the last applied command's tick;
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
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from protocols import wire

__all__ = ["Limits", "Supervisor"]

_EPS = 1e-12


@dataclass(frozen=True)
class Limits:
    """Actuator limits and fail-safe settings (from the scene's ``[control]`` table)."""

    omega_min: float = 0.0
    omega_max: float = 20.0
    max_step: float = 2.0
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
        self.omega = float(omega)
        self.gamma0 = float(gamma0)
        self.lockstep = lockstep
        self.max_lag_ticks = int(max_lag_ticks)
        self.controllers: set[str] = set()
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
        """A controller token appeared (``alive``) or disappeared."""
        if alive and controller_id not in self.controllers:
            self.controllers.add(controller_id)
            self._event("controller_joined", f"controller {controller_id!r} is alive", id=controller_id)
        elif not alive and controller_id in self.controllers:
            self.controllers.discard(controller_id)
            self._event("controller_left", f"controller {controller_id!r} is gone", id=controller_id)
            if not self.controllers:
                self.enter_failsafe("controller_lost", "no controller liveliness token left")

    def on_payload(self, payload: bytes, next_tick: int, now: float) -> wire.ActuatorCommand | None:
        """Check one command payload; keep it pending if valid. Returns the command or None."""
        try:
            cmd = wire.decode(payload, wire.ActuatorCommand)
        except wire.WireError as e:
            self._reject("malformed", str(e), e.field, source=None, tick=None)
            return None
        if cmd.session != self.session:
            return self._reject("wrong_session", f"command for session {cmd.session!r}", "session", cmd)
        oldest = next_tick if self.lockstep else next_tick - self.max_lag_ticks
        if cmd.tick < oldest or cmd.tick < self.last_applied_tick:
            return self._reject("stale", f"command for tick {cmd.tick} but tick {next_tick} is next", "tick", cmd)
        problem = self._limit_problem(cmd.omega)
        if problem:
            return self._reject(problem[0], problem[1], "omega", cmd)
        self.pending.append(cmd)
        self.last_accepted_wall = now
        return cmd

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
        lim = self.limits
        if omega < lim.omega_min - _EPS:
            return "below_min", f"omega {omega} < omega_min {lim.omega_min}"
        if omega > lim.omega_max + _EPS:
            return "above_max", f"omega {omega} > omega_max {lim.omega_max}"
        if abs(omega - self.omega) > lim.max_step + _EPS:
            return "step_too_large", (f"|omega {omega} - applied {self.omega}| > max_step {lim.max_step}")
        return None

    def _reject(self, reason: str, message: str, field: str | None, cmd: wire.ActuatorCommand | None = None,
                *, source: str | None = None, tick: int | None = None) -> None:
        self.commands_rejected += 1
        if cmd is not None:
            source, tick = cmd.source, cmd.tick
            self.rejected_tick = cmd.tick
        self._event("command_rejected", f"{reason}: {message}", reason=reason, field=field,
                    source=source, tick=tick)
        return None

    def _event(self, kind: str, message: str, **detail: Any) -> None:
        self.events.append((kind, message, detail))

    def drain_events(self) -> list[tuple[str, str, dict]]:
        out, self.events = self.events, []
        return out
