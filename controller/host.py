"""The controller host: one plugin on Zenoh, answering every stress sample with a command.

What it does, for session ``S`` (keys from :mod:`protocols.wire`)::

    subscribe  shearloop/S/sim/stress            StressSample -> plugin.step -> ActuatorCommand
    publish    shearloop/S/actuator/ocs          (tick = sample.tick + 1, the tick it applies to)
    publish    shearloop/S/controller/telemetry  ControllerTelemetry (tick = the sample's tick)
    token      shearloop/S/controller/alive/<id>
    watch      shearloop/S/controller/alive/**   (hand-over, below), shearloop/S/events (finished),
               shearloop/S/actuator/ocs + controller/telemetry (what the previous controller did)
    query      shearloop/S/sim/status            once at start (timeout), for the applied omega
    query      shearloop/S/sim/started           at start, if the run is going: its limits and gains

Bumpless start: before its first command the host calls ``plugin.load_state`` with the omega
the actuator is actually applying (the first sample's ``omega``; the last command of a
controller it takes over from; the status reply if no sample has arrived), plus the previous
controller's last ``filtered`` telemetry, so the first command equals the applied omega. A run's
tick-0 sample is held (up to :data:`START_EVENT_WAIT_S`) until that run's ``started`` event, which
may arrive after it, has configured the plugin with the limits: lockstep stays deterministic.

Swapping controllers while a session runs (the supported way): start a second host. The
newcomer declares its token, then waits (``takeover_timeout_s``) until each incumbent has
yielded. An incumbent that sees a *new* token appear after its own stops commanding, announces
it with a telemetry message whose ``terms`` carry ``handover = "yielded"`` (and its last
``filtered`` measurement), keeps its token until the newcomer's first command appears (so the
server always sees a live controller: no fail-safe), then undeclares it and exits with status 0;
if the newcomer never commands within ``2 * takeover_timeout_s + 1`` s, it resumes control.
The newcomer answers only samples newer than the last command any other controller sent,
starting from that command's omega (and the incumbent's filtered measurement), so the actuator
sees no jump and the server never gets two commands for one tick in the normal case (if the
incumbent does not yield in time, the newcomer goes on anyway; the server then applies the
latest command for each tick). ``--no-yield`` keeps a host running
next to newcomers. Inside one process :meth:`ControllerHost.swap` exchanges the plugin at a tick
boundary through ``state()`` / ``load_state()``.

Trust (every byte from the network is hostile until validated): the host learns the current
tick and the session's end only from the server. A sample more than :data:`SAMPLE_AHEAD` tick
after the last one it trusts is answered only if the server's ``sim/status`` reply confirms that
tick (queried at most every :data:`STATUS_RECHECK_S`; without any reply, up to
:data:`UNCHECKED_AHEAD` ticks ahead); a ``finished`` event ends the host only if
the server's status says ``finished`` / ``error`` (or no server answers any more); the limits of a
``started`` event are adopted only if they are finite, ordered and positive, its scene parameters as
:mod:`controller.scene_params` says (``--param`` win). Commands and telemetry of other peers count for
the hand-over only when their sender holds a controller liveliness token, and a command only for a
tick at most :data:`FOREIGN_AHEAD` after the last trusted sample. Every callback only queues (bounded
per kind: :data:`QUEUE_CAP`, and in bytes: :data:`QUEUE_BYTES`; the rest are dropped and counted), and
any failure while handling a message is counted and logged, never raised.

Peers can vanish: the status query and the hand-over wait have timeouts; if the server stops
publishing, the host keeps waiting (it logs once after ``stall_warn_s``) and exits after
``idle_timeout_s`` if one is set, or when the server's ``finished`` event arrives. SIGTERM and
SIGINT stop the loop; the token and declarations are undeclared and the session closed (exit
status 0 for SIGTERM and a finished run, 130 for SIGINT).
"""
from __future__ import annotations

import math
import queue
import signal
import sys
import threading
import time
from typing import Any, Callable, Mapping

from protocols import wire
from protocols.actuator import ActuatorLimits, omega_in_domain
from protocols.status_query import started_replies, status_replies

from . import registry
from .host_config import (FINISH_GRACE_S, FOREIGN_AHEAD, QUEUE_BYTES, QUEUE_CAP, SAMPLE_AHEAD, START_EVENT_WAIT_S,
                          STATUS_RECHECK_S, UNCHECKED_AHEAD, HostConfig, finite_or_none, json_terms,
                          measurement_from_sample)
from .plugin import ControllerPlugin
from .scene_params import apply_announced
from .status_log import StatusLog

__all__ = ["HostConfig", "ControllerHost", "run_host", "measurement_from_sample", "SAMPLE_AHEAD",
           "UNCHECKED_AHEAD", "FOREIGN_AHEAD", "QUEUE_CAP", "QUEUE_BYTES", "STATUS_RECHECK_S"]


class ControllerHost:
    """Runs one plugin against one session (see the module docstring). Use :meth:`run`."""

    def __init__(self, config: HostConfig, plugin: ControllerPlugin | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        self.cfg = config
        self.plugin = plugin if plugin is not None else registry.load(config.plugin, config.params)
        if plugin is not None and config.params:
            self.plugin.configure(dict(config.params))
        self.plugin_name = getattr(self.plugin, "name", config.plugin)
        self.id = str(config.controller_id)
        self._log = log or ((lambda s: None) if config.quiet else (lambda s: print(f"[{self.id}] {s}",
                                                                                   file=sys.stderr, flush=True)))
        self._q: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._qn = {k: 0 for k in QUEUE_CAP}
        self._qlock = threading.Lock()
        self._qbytes = 0
        self.dropped = 0                    # messages dropped because their queue was full
        self.handle_errors = 0              # messages whose handling failed (counted, logged)
        self.untrusted = 0                  # samples / events / commands not believed (see Trust)
        self._tick_ref: int | None = None   # highest sample tick trusted so far
        self._status_t = -math.inf
        self._last_status: wire.Status | None = None
        self._zsession: Any = None
        self._stop = threading.Event()
        self.exit_reason = ""
        self._stop_status = 0
        self.answered = 0
        self.last_sample: wire.StressSample | None = None
        self._finish_after: tuple[int, float] | None = None  # (last tick, deadline) after 'finished'
        self.last_command: wire.ActuatorCommand | None = None
        self._cmd_seq = 0
        self._tel_seq = 0
        self._started = False
        self._limits: ActuatorLimits | None = None  # as the server announced them
        self._others: set[str] = set()
        self._others_at_start: set[str] = set()
        self._foreign_tick = -1            # highest tick another controller has commanded
        self._foreign_omega: float | None = None
        self._foreign_filtered: float | None = None
        self._status_omega: float | None = None
        self._pending_swap: tuple[ControllerPlugin, str] | None = None
        self._held: wire.StressSample | None = None
        self._yielding: str | None = None   # the newcomer we hand over to
        self._yield_t0 = 0.0
        self._yielded: set[str] = set()     # incumbents that announced their yield
        self._new_run = False               # a "started" event came after samples: ticks restart
        self._start_seen = False            # this run's "started" event (its limits) is adopted
        self._start_wait: tuple[wire.StressSample, float] | None = None  # tick 0 held for it, deadline
        self.bad_samples = 0
        self.status_log = StatusLog(self._log)  # one regulation line every few seconds

    # -- control ---------------------------------------------------------------------------
    def stop(self, reason: str = "stopped", status: int = 0) -> None:
        """Ask the loop to finish (thread-safe; also used by the signal handlers)."""
        if not self._stop.is_set():
            self.exit_reason, self._stop_status = reason, status
        self._stop.set()
        self._enqueue("wake", None)

    def swap(self, plugin: ControllerPlugin | str, params: Mapping[str, Any] | None = None) -> None:
        """Replace the plugin at the next tick boundary, bumplessly (``state()`` -> ``load_state()``)."""
        if isinstance(plugin, str):
            new = registry.load(plugin, params)
        else:
            new = plugin
            if params:
                new.configure(dict(params))
        self._pending_swap = (new, getattr(new, "name", str(plugin)))
        self._enqueue("wake", None)

    def _enqueue(self, kind: str, data: Any) -> None:
        """From any thread (Zenoh callbacks): queue one item unless its kind's queue is full."""
        size = len(data) if isinstance(data, (bytes, str)) else 0
        with self._qlock:
            if self._qn[kind] >= QUEUE_CAP[kind] or self._qbytes + size > QUEUE_BYTES:
                self.dropped += 1
                return
            self._qn[kind] += 1
            self._qbytes += size
        self._q.put((kind, data))

    def _get(self, timeout: float) -> tuple[str, Any]:
        kind, data = self._q.get(timeout=timeout)
        with self._qlock:
            self._qn[kind] -= 1
            self._qbytes -= len(data) if isinstance(data, (bytes, str)) else 0
        return kind, data

    # -- the loop --------------------------------------------------------------------------
    def run(self) -> int:
        """Open Zenoh, serve until stopped; returns the exit status."""
        import zenoh

        from protocols.zenoh_config import open_session, zenoh_config_json5

        # Without a listen endpoint a peer is reachable only by the peers it connects to: another
        # controller (hand-over), a recorder or a viewer bridge connected to the same sim server
        # would never see this host's token, commands or telemetry. So listen on an ephemeral
        # loopback port by default; gossip scouting tells the other peers about it.
        listen = self.cfg.listen or (() if self.cfg.zenoh_config else ("tcp/127.0.0.1:0",))
        session = open_session(zenoh_config_json5(connect=self.cfg.connect, listen=listen,
                                                  config_file=self.cfg.zenoh_config), listen, self.cfg.connect)
        decls: list[Any] = []
        token = None
        try:
            s = self.cfg.session
            enc = zenoh.Encoding(wire.ENCODING)
            self._zsession = session

            def put(kind: str) -> Callable[[Any], None]:
                def on_sample(sample: Any) -> None:
                    try:
                        self._enqueue(kind, sample.payload.to_bytes())
                    except Exception:  # noqa: BLE001 - never raise into a Zenoh thread
                        self.dropped += 1
                return on_sample
            decls.append(session.declare_subscriber(wire.stress_key(s), put("stress")))
            decls.append(session.declare_subscriber(wire.events_key(s), put("event")))
            decls.append(session.declare_subscriber(wire.actuator_key(s), put("command")))
            decls.append(session.declare_subscriber(wire.telemetry_key(s), put("telemetry")))
            prefix = wire.controller_alive_prefix(s) + "/"

            def on_alive(sample: Any) -> None:
                try:
                    k = str(sample.key_expr)
                    cid = k[len(prefix):] if k.startswith(prefix) else k
                    self._enqueue("alive" if sample.kind == zenoh.SampleKind.PUT else "gone", cid)
                except Exception:  # noqa: BLE001
                    self.dropped += 1

            decls.append(session.liveliness().declare_subscriber(wire.controller_alive_glob(s), on_alive,
                                                                 history=True))
            self._cmd_pub = session.declare_publisher(wire.actuator_key(s), encoding=enc,
                                                      congestion_control=zenoh.CongestionControl.BLOCK,
                                                      express=True)
            self._tel_pub = session.declare_publisher(wire.telemetry_key(s), encoding=enc)
            decls += [self._cmd_pub, self._tel_pub]
            self._query_status(session)
            # controllers already present: we are the newcomer; drain the history first
            self._drain(0.2)
            self._others_at_start = set(self._others)
            token = session.liveliness().declare_token(wire.controller_alive_key(s, self.id))
            self._log(f"plugin {self.plugin_name!r} on session {s!r}"
                      + (f"; taking over from {', '.join(sorted(self._others_at_start))}" if self._others_at_start
                         else ""))
            if self._others_at_start:
                self._await_incumbents()
            if self._held is not None and not self._stop.is_set():
                held, self._held = self._held, None
                self._on_sample(held)
            self._serve()
        finally:
            for d in ([token] if token is not None else []) + decls[::-1]:  # the token first
                try:
                    d.undeclare()
                except Exception:  # noqa: BLE001 - already gone with the session
                    pass
            session.close()
        self._log(f"exit: {self.exit_reason or 'done'} after {self.answered} commands")
        return self._stop_status

    def _query_status(self, session: Any) -> None:
        st = self._status(session, log=True)
        if st is not None:
            self._status_omega = st.omega
        if st is not None and st.state in ("running", "failsafe"):  # joining a run: its announcement
            try:
                for payload in started_replies(session, self.cfg.session, self.cfg.status_timeout_s):
                    self._enqueue("event", payload)  # handled as if it came live, with the same checks
            except Exception as exc:  # noqa: BLE001 - a server without it (older) is fine
                self._log(f"'started' query failed: {exc}")

    def _status(self, session: Any, log: bool = False) -> wire.Status | None:
        """The server's Status (the reply with the highest tick), or None (no reply in time)."""
        if self.cfg.status_timeout_s <= 0 or session is None:
            return None
        self._status_t = time.monotonic()
        try:
            best = max(status_replies(session, self.cfg.session, self.cfg.status_timeout_s),
                       key=lambda st: st.tick, default=None)
        except Exception as exc:  # noqa: BLE001 - no server yet is fine
            if log:
                self._log(f"status query failed: {exc}")
            return None
        self._last_status = best
        if best is not None:
            if best.tick > 0 and self._tick_ref is None:
                self._tick_ref = best.tick - 1
            if log:
                self._log(f"sim status: {best.state}, tick {best.tick}, omega {best.omega:g}")
        return best

    def _sample_trusted(self, sample: wire.StressSample) -> bool:
        """Whether ``sample``'s tick is believable (see *Trust* in the module docstring)."""
        ref = -1 if self._tick_ref is None else self._tick_ref
        if sample.tick <= ref + SAMPLE_AHEAD:
            return True
        st = self._last_status
        if time.monotonic() - self._status_t >= STATUS_RECHECK_S:
            st = self._status(self._zsession)
        if st is None:  # no server to check against: believe the first sample, and small jumps
            return self._tick_ref is None or sample.tick <= ref + UNCHECKED_AHEAD
        return sample.tick <= st.tick - 1 + SAMPLE_AHEAD

    def _finished_confirmed(self) -> bool:
        """A ``finished`` event is believed if the server's status agrees or no server answers."""
        if self.cfg.status_timeout_s <= 0:
            return True
        st = self._status(self._zsession)
        return st is None or st.state in ("finished", "error")

    def _drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self._stop.is_set():
            try:
                kind, data = self._get(max(0.0, end - time.monotonic()))
            except queue.Empty:
                break
            self._handle(kind, data, serving=False)

    def _await_incumbents(self) -> None:
        end = time.monotonic() + self.cfg.takeover_timeout_s
        while ((self._others & self._others_at_start) - self._yielded) and time.monotonic() < end \
                and not self._stop.is_set():
            try:
                kind, data = self._get(0.05)
            except queue.Empty:
                continue
            self._handle(kind, data, serving=False)
        left = (self._others & self._others_at_start) - self._yielded
        if left:
            self._log(f"incumbent(s) {', '.join(sorted(left))} still present after "
                      f"{self.cfg.takeover_timeout_s:g} s; commanding anyway")
        else:
            self._log("hand-over complete")

    def _serve(self) -> None:
        last_rx = time.monotonic()
        warned = False
        while not self._stop.is_set():
            try:
                kind, data = self._get(0.1)
            except queue.Empty:
                self._release_start_wait(timed_out=True)
                self._maybe_finish()
                idle = time.monotonic() - last_rx
                if self.cfg.idle_timeout_s is not None and idle > self.cfg.idle_timeout_s:
                    self.stop(f"no sample for {idle:.1f} s (idle timeout)", 3)
                elif idle > self.cfg.stall_warn_s and not warned:
                    self._log(f"no sample for {idle:.0f} s; still waiting")
                    warned = True
                continue
            if kind == "stress":
                last_rx = time.monotonic()
                warned = False
            self._handle(kind, data, serving=True)
            self._release_start_wait(timed_out=True)
            self._maybe_finish()
            if self._yielding is not None and time.monotonic() - self._yield_t0 > 2 * self.cfg.takeover_timeout_s + 1:
                # a token that never commands (a stale or hostile peer) must not end the session's control
                self._log(f"newcomer {self._yielding!r} never commanded; resuming control")
                self._yielding = None

    def _maybe_finish(self) -> None:
        """Stop once the run's last sample is answered, or its grace period is over."""
        if self._finish_after is None:
            return
        last_tick, deadline = self._finish_after
        if (self.last_sample is not None and self.last_sample.tick >= last_tick) or time.monotonic() > deadline:
            self.stop("the simulation finished", 0)

    # -- message handling ------------------------------------------------------------------
    def _handle(self, kind: str, data: Any, serving: bool) -> None:
        """Handle one queued item; a failure is counted and logged (first ones), never raised."""
        try:
            self._dispatch(kind, data, serving)
        except Exception as exc:  # noqa: BLE001 - hostile input must not end the host
            self.handle_errors += 1
            if self.handle_errors <= 5:
                self._log(f"{kind} message dropped: {type(exc).__name__}: {wire.safe_text(str(exc), 200)}")

    def _dispatch(self, kind: str, data: Any, serving: bool) -> None:
        if kind in ("alive", "gone"):
            try:
                wire.validate_id(data)
            except wire.WireError:
                self.untrusted += 1  # not one key chunk: not a controller id
                return
        if kind == "alive":
            if data != self.id:
                new = data not in self._others
                if new and len(self._others) >= 256:
                    self.untrusted += 1  # a token flood: further ids are not tracked
                    return
                self._others.add(data)
                if new and serving and self.cfg.yield_to_newcomer and data not in self._others_at_start \
                        and self._yielding is None:
                    self._begin_yield(data)
        elif kind == "gone":
            self._others.discard(data)
        elif kind == "event":
            try:
                ev = wire.decode(data, wire.Event)
            except wire.WireError:
                return
            if ev.session == self.cfg.session and ev.kind == "finished" and self.cfg.exit_on_finished:
                if self._finished_confirmed():
                    ticks = ev.detail.get("ticks") if isinstance(ev.detail, dict) else None
                    last = self.last_sample.tick if self.last_sample is not None else -1
                    if isinstance(ticks, int) and not isinstance(ticks, bool) and last < ticks - 1 and serving:
                        # the event may overtake the last sample (another key): answer it first
                        self._finish_after = (ticks - 1, time.monotonic() + FINISH_GRACE_S)
                    else:
                        self.stop("the simulation finished", 0)
                else:
                    self.untrusted += 1
                    self._log("ignored a 'finished' event: the server's status says it still runs")
            elif ev.session == self.cfg.session and ev.kind == "started":
                # the scene's gains (--param win), only before this host answered any sample: a
                # "started" event later in a run (any peer can publish one) cannot retune it
                announced = ev.detail.get("controller_params")
                if self.last_sample is not None and self._start_wait is None:
                    if announced:
                        self.untrusted += 1
                        self._log("ignored the controller_params of a 'started' event after the run began")
                elif line := apply_announced(self.plugin, self.plugin_name, announced, self.cfg.params):
                    self._log(line)
                self._adopt_limits(ev.detail)
                self._start_seen = True
                if self.last_sample is not None:
                    self._new_run = True
                self._release_start_wait(timed_out=False)
        elif kind == "command":
            try:
                cmd = wire.decode(data, wire.ActuatorCommand)
            except wire.WireError:
                return
            if cmd.session != self.cfg.session or cmd.source == self.id:
                return
            if cmd.source not in self._others or (self._tick_ref is not None
                                                  and cmd.tick > self._tick_ref + FOREIGN_AHEAD):
                self.untrusted += 1  # not a controller, or a tick no hand-over would name
                return
            if cmd.tick > self._foreign_tick:
                self._foreign_tick, self._foreign_omega = cmd.tick, cmd.omega
            if self._yielding is not None and cmd.source == self._yielding:
                # the newcomer commands: only now drop our token, so the server never sees none
                self.stop(f"yielded to newcomer {self._yielding!r}", 0)
        elif kind == "telemetry":
            try:
                tel = wire.decode(data, wire.ControllerTelemetry)
            except wire.WireError:
                return
            if tel.session != self.cfg.session or tel.controller == self.id or tel.controller not in self._others:
                return
            if tel.filtered is not None:
                self._foreign_filtered = tel.filtered
            if tel.terms.get("handover") == "yielded":
                self._yielded.add(tel.controller)
        elif kind == "stress":
            try:
                sample = wire.decode(data, wire.StressSample)
            except wire.WireError as exc:
                self.bad_samples += 1
                if self.bad_samples <= 5 or self.bad_samples % 1000 == 0:
                    self._log(f"bad stress sample ignored ({self.bad_samples} so far): {exc}")
                return
            if sample.session != self.cfg.session:
                return
            if not self._sample_trusted(sample):
                self.untrusted += 1
                if self.untrusted <= 5:
                    self._log(f"sample for tick {sample.tick} ignored: the server has not got that far "
                              f"(last trusted tick {self._tick_ref})")
                return
            if self._tick_ref is None or sample.tick > self._tick_ref or self._new_run:
                self._tick_ref = sample.tick
            if serving and self._yielding is None:
                self._held = None
                if sample.tick > 0:
                    self._start_wait = None  # realtime went on: tick 0 is past, its answer moot
                elif not self._start_seen:
                    self._start_wait = (sample, time.monotonic() + START_EVENT_WAIT_S)  # see START_EVENT_WAIT_S
                    return
                self._on_sample(sample)
            elif self._held is None or sample.tick > self._held.tick:
                self._held = sample  # answered once serving starts, unless someone else did

    def _release_start_wait(self, timed_out: bool) -> None:
        """Answer the tick-0 sample held for the ``started`` event (now, or once its wait is over)."""
        if self._start_wait is None or (timed_out and time.monotonic() < self._start_wait[1]):
            return
        sample, self._start_wait = self._start_wait[0], None
        if timed_out:
            self._log(f"no 'started' event {START_EVENT_WAIT_S:g} s after tick 0; answering it without the limits")
        self._on_sample(sample)

    def _begin_yield(self, newcomer: str) -> None:
        """Stop commanding; announce it (telemetry ``terms.handover = "yielded"``); leave once the newcomer commands."""
        self._yielding, self._yield_t0 = newcomer, time.monotonic()
        last = self.last_sample
        omega = self.last_command.omega if self.last_command is not None else (last.omega if last else 0.0)
        filt = finite_or_none(self.plugin.telemetry().get("filtered")) if self._started else None
        tel = wire.ControllerTelemetry(
            session=self.cfg.session, seq=self._tel_seq, tick=last.tick if last else 0,
            time=last.time if last else 0.0, controller=self.id, setpoint=None, measurement=None, filtered=filt,
            output=omega, terms={"plugin": self.plugin_name, "handover": "yielded", "to": newcomer})
        self._tel_pub.put(wire.encode(tel))
        self._tel_seq += 1
        self._log(f"newcomer {newcomer!r}: stopped commanding after tick "
                  f"{self.last_command.tick if self.last_command else -1}; waiting for its first command")

    def _adopt_limits(self, detail: dict) -> None:
        """Take the actuator limits the server announces (``started`` event): tell the plugin, if it
        has such parameters (so its anti-windup sees them), and clamp every command to them."""
        try:
            limits, interval = ActuatorLimits.announced(detail)
        except ValueError as exc:
            self.untrusted += 1
            self._log(f"ignored the limits of a 'started' event: {wire.safe_text(str(exc), 120)}")
            return
        self._limits = limits
        lo, hi, step = limits.omega_min, limits.omega_max, limits.max_step
        try:  # a plugin without these parameters rejects them; the host clamp still applies
            self.plugin.configure({"omega_min": lo, "omega_max": hi, "rate_limit": 0.99 * step / interval})
        except ValueError:
            pass
        self._log(f"actuator limits from the server: omega in [{lo:g}, {hi:g}], step <= {step:g} per tick")

    def _clamp(self, omega: float, applied: float) -> float:
        return omega if self._limits is None else self._limits.clamp(omega, applied)

    def _take_over(self, sample: wire.StressSample) -> None:
        handover: dict[str, Any] = {"plugin": "host", "omega": sample.omega}
        if self._foreign_tick == sample.tick + 1 and self._foreign_omega is not None:
            handover["omega"] = self._foreign_omega  # already commanded for the next tick
        if self._foreign_filtered is not None:
            handover["filtered"] = self._foreign_filtered
        self.plugin.load_state(handover)
        self._started = True
        self._log(f"took over at tick {sample.tick} from omega {handover['omega']:g}")

    def _on_sample(self, sample: wire.StressSample) -> None:
        prev = self.last_sample
        if sample.tick == 0:
            self._start_seen = False  # a run's tick 0 uses up its "started" event; the next run has its own
        if prev is not None and sample.tick <= prev.tick:
            if not self._new_run:
                return  # duplicate or out of order
            # the server announced a new run on this session ("started"): take over again
            self._log(f"new run (tick {prev.tick} -> {sample.tick}); taking over again from omega {sample.omega:g}")
            prev, self._started, self._foreign_tick, self._foreign_omega = None, False, -1, None
        self._new_run = False
        self.last_sample = sample
        if sample.tick + 1 <= self._foreign_tick:
            return  # another controller already answered this sample (hand-over in progress)
        if not self._started:
            self._take_over(sample)
        if self._pending_swap is not None:
            new, name = self._pending_swap
            self._pending_swap = None
            state = self.plugin.state()
            new.load_state(state)
            self._log(f"swapped plugin {self.plugin_name!r} -> {name!r} at tick {sample.tick} "
                      f"(omega {state.get('omega')})")
            self.plugin, self.plugin_name = new, name
        m = measurement_from_sample(sample, prev, self.cfg.setpoint)
        try:
            act = self.plugin.step(m)
            omega = float(act.omega)
            gamma0 = getattr(act, "gamma0", None)
            if not omega_in_domain(omega):
                raise ValueError(f"omega {omega!r}")
            if gamma0 is not None and not (math.isfinite(float(gamma0)) and gamma0 >= 0):
                raise ValueError(f"gamma0 {gamma0!r}")
        except Exception as exc:  # noqa: BLE001 - a plugin bug must not take the loop down: hold
            self._log(f"plugin step failed at tick {sample.tick}: {type(exc).__name__}: {exc}; holding")
            omega = self.last_command.omega if self.last_command is not None else sample.omega
            gamma0 = None
        omega = self._clamp(omega, sample.omega)
        cmd = wire.ActuatorCommand(session=self.cfg.session, seq=self._cmd_seq, tick=sample.tick + 1,
                                   omega=omega, gamma0=None if gamma0 is None else float(gamma0), source=self.id)
        self._cmd_pub.put(wire.encode(cmd))
        self._cmd_seq += 1
        self.last_command = cmd
        try:
            terms = self.plugin.telemetry()
        except Exception:  # noqa: BLE001
            terms = {}
        tel = wire.ControllerTelemetry(
            session=self.cfg.session, seq=self._tel_seq, tick=sample.tick, time=sample.time,
            controller=self.id, setpoint=finite_or_none(m.setpoint), measurement=finite_or_none(m.eta_r),
            filtered=finite_or_none(terms.get("filtered")), output=omega,
            terms={"plugin": self.plugin_name, **json_terms(terms)})
        self._tel_pub.put(wire.encode(tel))
        self._tel_seq += 1
        self.status_log.report(sample.tick, m.eta_r, m.setpoint, omega)
        self.answered += 1
        if self.cfg.max_ticks is not None and self.answered >= self.cfg.max_ticks:
            self.stop(f"answered {self.answered} samples (max ticks)", 0)


def run_host(config: HostConfig, plugin: ControllerPlugin | None = None, install_signals: bool = True) -> int:
    """Build a :class:`ControllerHost` and run it; SIGTERM / SIGINT stop it cleanly."""
    host = ControllerHost(config, plugin)
    old: dict[int, Any] = {}
    if install_signals and threading.current_thread() is threading.main_thread():
        def handler(signum: int, frame: Any) -> None:
            host.stop("SIGINT" if signum == signal.SIGINT else "SIGTERM", 130 if signum == signal.SIGINT else 0)

        for sig in (signal.SIGTERM, signal.SIGINT):
            old[sig] = signal.signal(sig, handler)
    try:
        return host.run()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
