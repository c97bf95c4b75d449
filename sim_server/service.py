"""``shearloop sim-server``: the simulation service on Zenoh.

One process runs one session: it steps the scene's plant (the particle engine, or the surrogate
when ``[plant] model = "surrogate"``) one control tick at a time (``[control] interval`` primary
strain), and after each tick publishes a :class:`~protocols.wire.StressSample` on
``shearloop/<session>/sim/stress``, every ``snapshot_every`` ticks a StateSnapshot, and
:class:`~protocols.wire.Event` messages on ``.../events``; it answers ``.../sim/status`` and
``.../sim/started`` (the run's ``started`` event) queries, holds the ``.../sim/alive`` liveliness
token, watches ``.../controller/alive/**`` and takes :class:`~protocols.wire.ActuatorCommand` on
``.../actuator/ocs``.

When commands take effect: a command naming tick ``k`` is applied at the *start* of tick ``k``
(simulation time ``k * interval / rate``), never inside a tick. The answer to the sample of
tick ``k`` names tick ``k + 1``.

Modes
-----
``lockstep``
    Before tick ``k + 1`` the server waits for a valid command for it (up to
    ``command_timeout_s``; then the fail-safe applies and the run goes on). Deterministic: the
    same seed and the same controller give bit-identical samples.
``realtime``
    Simulation strain is paced against wall time: one tick lasts
    ``interval / (physical_rate * rtf)`` seconds. Commands are sample-and-hold (applied at the next
    tick start). If a tick ends more than one tick period late, ``behind_realtime`` is published
    (at most every 5 s).
``max``
    As fast as possible, commands sample-and-hold.

Lockstep and rejected commands: a command for the awaited tick that is rejected (limits, session)
shortens the wait to :data:`REJECT_GRACE_S` for a corrected one; then the tick runs with the omega
held and no fail-safe (the controller did answer). The ``started`` event carries the actuator
limits (``omega_min``, ``omega_max``, ``max_step``, ...) so a controller can respect them.

In every mode the server first waits up to ``--wait-controller`` seconds (default 30; 0: start at
once) for a controller liveliness token, so that the controller sees tick 0. A controller must
declare its ``sim/stress`` subscriber *before* its liveliness token.

Fail-safe, command checks and control authority (only a controller with a liveliness token that
holds control is obeyed; ``control_taken`` events): :mod:`sim_server.failsafe`. Hostile input:
the Zenoh callbacks only queue into a bounded inbox (:data:`INBOX_COMMANDS`, :data:`INBOX_BYTES`;
the excess is dropped and counted in the ``finished`` event) and never raise; every event is
encodable (the codec repairs and cuts strings). A ``--listen`` port in use is exit 2. Exit codes: 0 done, 2 bad input (scene,
session, endpoint), 1 internal error, 130 interrupted (SIGINT / SIGTERM; a ``finished`` event
is still published).
"""
from __future__ import annotations

import math
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from protocols import checks, wire
from protocols.zenoh_config import validate_endpoint, zenoh_config_json5, zenoh_open_problem

from .failsafe import Limits, Supervisor
from .plant import controlled_flow
from .plant import build_plant
from .scene import SceneError, load_scene

__all__ = ["ServiceConfig", "main", "Bus"]


@dataclass(frozen=True)
class ServiceConfig:
    """Validated settings of one sim-server run (see the module docstring)."""

    scene: str
    session: str
    mode: str = "lockstep"
    rtf: float = 1.0
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    zenoh_config: str | None = None
    overrides: tuple[str, ...] = ()
    duration: float | None = None  # primary strain of the controlled run; default scene run.strain
    wait_controller_s: float = 30.0
    max_lag_ticks: int = 10
    linger_s: float = 0.3
    quiet: bool = False

    def __post_init__(self) -> None:
        wire.validate_session(self.session)
        checks.choice("mode", self.mode, wire.MODES)
        checks.positive("rtf", self.rtf)
        checks.non_negative("wait_controller_s", self.wait_controller_s)
        checks.non_negative("linger_s", self.linger_s)
        if self.duration is not None:
            checks.positive("duration (strain)", self.duration)
        for ep in self.connect + self.listen:
            validate_endpoint(ep)


INBOX_COMMANDS = 1024
"""Command payloads waiting in the inbox at most; more are dropped (counted: ``inbox_dropped``)."""
INBOX_TOKENS = 4096
"""Liveliness changes waiting in the inbox at most (a token flood); more are dropped (counted)."""
INBOX_BYTES = 8 * 1024 * 1024
"""Command payload bytes waiting in the inbox at most; more are dropped (counted)."""


class _Inbox:
    """Bounded FIFO of ``("cmd", bytes)`` and ``("alive", id, bool)`` items from Zenoh threads.

    Commands and liveliness changes share one order (a controller's token is seen before its
    first command) but have separate caps, so a command flood cannot push out a token change.
    ``get`` / ``get_nowait`` raise :class:`queue.Empty` like :class:`queue.Queue`.
    """

    def __init__(self) -> None:
        import collections

        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._n = {"cmd": 0, "alive": 0}
        self._cap = {"cmd": INBOX_COMMANDS, "alive": INBOX_TOKENS}
        self._bytes = 0
        self.dropped = 0

    def put(self, item: tuple) -> None:
        with self._cond:
            kind = item[0]
            size = len(item[1]) if kind == "cmd" else 0
            if self._n[kind] >= self._cap[kind] or self._bytes + size > INBOX_BYTES:
                self.dropped += 1
                return
            self._n[kind] += 1
            self._bytes += size
            self._items.append(item)
            self._cond.notify()

    def get(self, timeout: float | None = None) -> tuple:
        with self._cond:
            if not self._items:
                self._cond.wait(timeout)
            if not self._items:
                raise queue.Empty
            item = self._items.popleft()
            self._n[item[0]] -= 1
            self._bytes -= len(item[1]) if item[0] == "cmd" else 0
            return item

    def get_nowait(self) -> tuple:
        return self.get(0.0)


class Bus:
    """The service's Zenoh side: publishers, the command/liveliness inbox, status, token.

    Callbacks run on Zenoh threads; they only put items into the bounded :attr:`inbox`
    (``("cmd", bytes)`` or ``("alive", id, bool)``) and never raise; the main loop handles them.
    The status queryable replies the latest :class:`~protocols.wire.Status` set with
    :meth:`set_status`; the ``sim/started`` queryable replies the current run's ``started`` event
    (:meth:`set_started`), so a controller that joins a running session gets the limits and gains
    it missed.
    """

    def __init__(self, session_id: str, conf_json5: str):
        import zenoh

        self._z = zenoh
        self.sid = session_id
        self.inbox = _Inbox()
        self._seq: dict[str, int] = {}
        self._status: wire.Status | None = None
        self._started: bytes | None = None
        self._lock = threading.Lock()
        self.callback_errors = 0
        self.session = zenoh.open(zenoh.Config.from_json5(conf_json5))
        block = zenoh.CongestionControl.BLOCK
        enc = zenoh.Encoding(wire.ENCODING)
        self._pubs = {
            k: self.session.declare_publisher(k, encoding=enc, congestion_control=cc, express=ex)
            for k, cc, ex in ((wire.stress_key(session_id), block, True), (wire.events_key(session_id), block, True),
                              (wire.snapshot_key(session_id), zenoh.CongestionControl.DROP, False))
        }
        prefix = wire.controller_alive_prefix(session_id) + "/"
        self._subs = [
            self.session.declare_subscriber(wire.actuator_key(session_id), self._on_command),
            self.session.liveliness().declare_subscriber(
                wire.controller_alive_glob(session_id),
                lambda s: self._guard(lambda: self.inbox.put(("alive", str(s.key_expr)[len(prefix):],
                                                              s.kind == zenoh.SampleKind.PUT))),
                history=True),
        ]
        self._queryables = [self.session.declare_queryable(wire.status_key(session_id), self._on_query),
                            self.session.declare_queryable(wire.started_key(session_id), self._on_started_query)]
        self._token = self.session.liveliness().declare_token(wire.sim_alive_key(session_id))

    def _guard(self, fn: Callable[[], None]) -> None:
        """Run a callback's work; a failure is counted (``callback_errors``), never raised."""
        try:
            fn()
        except Exception:  # noqa: BLE001 - a Zenoh thread must never see an exception
            self.callback_errors += 1

    def _on_command(self, sample: Any) -> None:
        self._guard(lambda: self.inbox.put(("cmd", sample.payload.to_bytes())))

    def _on_query(self, query: Any) -> None:
        with self._lock:
            st = self._status
        if st is not None:
            self._guard(lambda: query.reply(wire.status_key(self.sid), wire.encode(st),
                                            encoding=self._z.Encoding(wire.ENCODING)))

    def _on_started_query(self, query: Any) -> None:
        with self._lock:
            payload = self._started
        if payload is not None:
            self._guard(lambda: query.reply(wire.started_key(self.sid), payload,
                                            encoding=self._z.Encoding(wire.ENCODING)))

    def set_status(self, status: wire.Status) -> None:
        with self._lock:
            self._status = status

    def set_started(self, payload: bytes) -> None:
        """The encoded ``started`` Event of the run now going (replied on ``sim/started``)."""
        with self._lock:
            self._started = payload

    def next_seq(self, key: str) -> int:
        n = self._seq.get(key, 0)
        self._seq[key] = n + 1
        return n

    def put(self, key: str, payload: bytes) -> None:
        self._pubs[key].put(payload)

    def close(self) -> None:
        for obj in (self._token, *self._queryables, *self._subs, *self._pubs.values()):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001 - closing best effort
                pass
        self.session.close()


@dataclass
class _Run:
    """Mutable per-run state the helpers share."""

    cfg: ServiceConfig
    bus: Bus
    sup: Supervisor
    scene: Any
    plant: Any = None
    state: str = "starting"
    tick: int = 0  # ticks completed
    stop: threading.Event = field(default_factory=threading.Event)
    last_behind_wall: float = -math.inf
    wait_suspended: bool = False  # lockstep: a silent controller timed out; wait again on news

    def event(self, kind: str, message: str, **detail: Any) -> None:
        """Publish one Event. Strings are made encodable and cut by the codec; should a detail
        value still not encode (e.g. a non-finite number), the event goes out without the detail."""
        key = wire.events_key(self.cfg.session)
        t = self.plant.time if self.plant is not None else 0.0
        msg = wire.Event(self.cfg.session, self.bus.next_seq(key), t, kind, message, detail)
        try:
            payload = wire.encode(msg)
        except wire.WireError as e:
            payload = wire.encode(wire.Event(self.cfg.session, msg.seq, t, kind, message,
                                             {"detail_dropped": str(e)}))
        self.bus.put(key, payload)
        if kind == "started":
            self.bus.set_started(payload)
        if not self.cfg.quiet and kind not in ("controller_joined",):
            text = wire.safe_text(message, 300).encode("ascii", "backslashreplace").decode("ascii")
            print(f"sim-server[{self.cfg.session}]: {kind}: {text}", file=sys.stderr, flush=True)

    def flush_events(self) -> None:
        for kind, message, detail in self.sup.drain_events():
            self.event(kind, message, **detail)

    def publish_status(self) -> None:
        p, s = self.plant, self.sup
        state = "failsafe" if s.failsafe and self.state == "running" else self.state
        self.bus.set_status(wire.Status(
            self.cfg.session, state, self.cfg.mode, self.scene.name, self.tick,
            p.time if p else 0.0, p.strain_xy if p else 0.0, s.omega, s.gamma0, s.controller_alive,
            s.commands_applied, s.commands_rejected, s.failsafe_events))

    def handle(self, item: tuple, next_tick: int) -> None:
        if item[0] == "cmd" or item[2]:
            self.wait_suspended = False
        if item[0] == "cmd":
            self.sup.on_payload(item[1], next_tick, time.monotonic())
        else:
            self.sup.on_liveliness(item[1], item[2], time.monotonic())
        self.flush_events()

    def pump(self, next_tick: int, until: float, done=lambda: False) -> None:
        """Handle inbox items until ``done()`` or the monotonic time ``until``."""
        while not done() and not self.stop.is_set():
            left = until - time.monotonic()
            if left <= 0:
                return
            try:
                item = self.bus.inbox.get(timeout=min(left, 0.1))
            except queue.Empty:
                continue
            self.handle(item, next_tick)

    def drain(self, next_tick: int) -> None:
        while True:
            try:
                item = self.bus.inbox.get_nowait()
            except queue.Empty:
                return
            self.handle(item, next_tick)


REJECT_GRACE_S = 0.25
"""Lockstep: after a rejected command for the awaited tick, wait this long for a corrected one,
then run the tick with the omega held (the controller did answer; this is not a fail-safe)."""


def _await_command(run: _Run, next_tick: int) -> None:
    """Lockstep: wait for the command of ``next_tick`` (or for the fail-safe to decide)."""
    sup = run.sup
    if sup.failsafe and (not sup.controllers or run.wait_suspended):
        run.drain(next_tick)
        return
    run.state = "waiting"
    run.publish_status()
    deadline = time.monotonic() + sup.limits.command_timeout_s
    answered = False

    def done() -> bool:
        nonlocal deadline, answered
        if not answered and sup.rejected_tick == next_tick:
            answered = True
            deadline = min(deadline, time.monotonic() + REJECT_GRACE_S)
        return (sup.has_command_for(next_tick) or (sup.failsafe and not sup.controllers)
                or time.monotonic() >= deadline)

    run.pump(next_tick, deadline + REJECT_GRACE_S, done)
    if answered:
        run.state = "running"
        return
    if not sup.has_command_for(next_tick) and not run.stop.is_set():
        if not sup.failsafe:
            run.event("lockstep_timeout", f"no command for tick {next_tick} within "
                      f"{sup.limits.command_timeout_s} s", tick=next_tick)
        sup.enter_failsafe("command_timeout", f"no command for tick {next_tick}")
        run.wait_suspended = True
        run.flush_events()
    run.state = "running"


def _pace(run: _Run, next_tick: int, wall0: float, period: float) -> None:
    """Realtime: hold the wall clock to the simulation; report when behind."""
    target = wall0 + next_tick * period
    now = time.monotonic()
    if now < target:
        run.pump(next_tick, target)
        return
    lag = now - target
    if lag > max(period, 0.05) and now - run.last_behind_wall > 5.0:
        run.last_behind_wall = now
        achieved = (next_tick * period * run.cfg.rtf) / max(now - wall0, 1e-9)
        run.event("behind_realtime", f"{lag:.2f} s behind wall clock (achieved rtf {achieved:.3g})",
                  lag_s=lag, rtf=achieved, target_rtf=run.cfg.rtf, tick=next_tick)


PACE_LOG_S = 30.0
"""Realtime and max: log the achieved real-time factor every this many wall seconds."""


def _log_pace(run: _Run, wall0: float, state: dict, every: float = PACE_LOG_S) -> None:
    """Print ``tick, strain, achieved rtf`` (and the target in realtime) at most every ``every`` s."""
    now = time.monotonic()
    if run.cfg.mode == "lockstep" or run.cfg.quiet or now - state.setdefault("last", wall0) < every:
        return
    state["last"] = now
    achieved = run.plant.strain_xy / run.scene.control.physical_rate / max(now - wall0, 1e-9)
    target = f" (target {run.cfg.rtf:g})" if run.cfg.mode == "realtime" else " (max)"
    print(f"sim-server[{run.cfg.session}]: tick {run.tick}, strain {run.plant.strain_xy:.4g}, "
          f"achieved rtf {achieved:.3g}{target}", file=sys.stderr, flush=True)


def _sample(run: _Run, tick: int, row: dict) -> wire.StressSample:
    key = wire.stress_key(run.cfg.session)
    sp = run.scene.control.setpoint_at(row["strain_xy"])
    return wire.StressSample(session=run.cfg.session, seq=run.bus.next_seq(key), tick=tick, setpoint=sp,
                             **{k: float(row[k]) for k in wire.SAMPLE_FIELDS})


def _snapshot(run: _Run) -> None:
    snap = run.plant.snapshot()
    if snap is not None:
        key = wire.snapshot_key(run.cfg.session)
        run.bus.put(key, wire.encode(wire.StateSnapshot(run.cfg.session, run.bus.next_seq(key), **snap)))


def main(config: ServiceConfig) -> int:
    """Run one session until its duration is done or it is stopped; return the exit status."""
    try:
        scene = load_scene(config.scene, list(config.overrides))
        if scene.control is None:
            raise SceneError(f"scene '{scene.name}' has no [control] table (needs protocol 'controlled')")
    except SceneError as e:
        print(f"shearloop: error: {e}", file=sys.stderr)
        return 2
    ctl = scene.control
    conf = zenoh_config_json5(listen=config.listen, connect=config.connect, config_file=config.zenoh_config)
    try:
        bus = Bus(config.session, conf)
    except Exception as e:  # noqa: BLE001 - zenoh raises ZError: port in use, bad endpoint, ...
        print(f"shearloop: error: sim-server: cannot open the Zenoh session "
              f"({zenoh_open_problem(e, config.listen, config.connect)})", file=sys.stderr)
        return 2
    p = scene.protocol.params
    start = controlled_flow(scene)  # the plant's initial-omega rule, asked, not repeated
    sup = Supervisor(config.session, Limits.from_control(ctl), start.omega, start.gamma0,
                     lockstep=config.mode == "lockstep", max_lag_ticks=config.max_lag_ticks,
                     now=time.monotonic())
    run = _Run(config, bus, sup, scene)
    old = _install_signals(run.stop)
    rc = 0
    try:
        run.publish_status()
        run.plant = build_plant(scene)
        strain = config.duration if config.duration is not None else scene.run.strain
        n_ticks = max(1, int(round(strain / ctl.interval)))
        dt = ctl.interval / float(p["rate"])
        period = ctl.interval / (ctl.physical_rate * config.rtf)
        run.state = "waiting"
        run.publish_status()
        run.pump(0, time.monotonic() + config.wait_controller_s, lambda: bool(sup.controllers))
        run.drain(0)
        run.state = "running"
        run.event("started", f"scene {scene.name!r}, {config.mode}, {n_ticks} ticks of {ctl.interval} strain",
                  scene=scene.name, mode=config.mode, plant=scene.plant.model, ticks=n_ticks,
                  interval=ctl.interval, n=scene.system.n, phi=scene.system.phi,
                  steady_shear_dissipation=run.plant.steady_shear_dissipation, omega=sup.omega,
                  gamma0=sup.gamma0, omega_min=ctl.omega_min, omega_max=ctl.omega_max, max_step=ctl.max_step,
                  failsafe=ctl.failsafe, safe_omega=ctl.safe_omega, command_timeout_s=ctl.command_timeout_s,
                  physical_rate=ctl.physical_rate, kn=run.plant.contact_stiffness,
                  controller_params=ctl.controller_params)  # the controller host applies its plugin's
        sup.last_accepted_wall = wall0 = time.monotonic()
        pace: dict = {}
        for tick in range(n_ticks):
            if run.stop.is_set():
                rc = 130
                break
            before = (sup.omega, sup.gamma0)
            omega, gamma0 = sup.begin_tick(tick)
            if (omega, sup.gamma0) != before:
                run.plant.set_command(omega, gamma0)
            run.flush_events()
            row = run.plant.advance(dt)
            bus.put(wire.stress_key(config.session), wire.encode(_sample(run, tick, row)))
            run.tick = tick + 1
            if ctl.snapshot_every and run.tick % ctl.snapshot_every == 0:
                _snapshot(run)
            run.publish_status()
            _log_pace(run, wall0, pace)
            if run.tick == n_ticks:
                break
            if config.mode == "lockstep":
                _await_command(run, run.tick)
            else:
                run.drain(run.tick)
                sup.check_timeout(time.monotonic())
                run.flush_events()
                if config.mode == "realtime":
                    _pace(run, run.tick, wall0, period)
        wall = time.monotonic() - wall0
        run.state = "finished"
        run.publish_status()
        run.event("finished", f"{run.tick} ticks, strain {run.plant.strain_xy:.4g}, wall {wall:.2f} s"
                  + (" (interrupted)" if rc else ""), ticks=run.tick, strain=run.plant.strain_xy,
                  wall_s=wall, rtf=run.plant.strain_xy / ctl.physical_rate / max(wall, 1e-9),
                  commands_applied=sup.commands_applied, commands_rejected=sup.commands_rejected,
                  failsafe_events=sup.failsafe_events, interrupted=bool(rc),
                  rejections_suppressed=sup.rejections_suppressed, inbox_dropped=bus.inbox.dropped,
                  tokens_ignored=sup.tokens_ignored, callback_errors=bus.callback_errors)
        time.sleep(config.linger_s)  # let the last messages and status queries through
    except KeyboardInterrupt:
        rc = 130
    except Exception as e:  # noqa: BLE001 - report, then exit 1
        run.state = "error"
        try:
            run.publish_status()
            run.event("error", f"{type(e).__name__}: {e}")
        except Exception:  # noqa: BLE001
            pass
        print(f"shearloop: error: sim-server: {type(e).__name__}: {e}", file=sys.stderr)
        rc = 1
    finally:
        _restore_signals(old)
        bus.close()
    return rc


def _install_signals(stop: threading.Event) -> dict:
    if threading.current_thread() is not threading.main_thread():
        return {}
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, lambda *_: stop.set())
    return old


def _restore_signals(old: dict) -> None:
    for sig, handler in old.items():
        signal.signal(sig, handler)
