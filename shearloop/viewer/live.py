"""``shearloop viewer``: the viewer bridge, Zenoh -> Rerun, in its own process.

::

    shearloop viewer --session ID [--spawn | --serve-web | --save FILE.rrd] [--connect EP ...]
                     [--duration S] [--until-finished]

It subscribes to ``shearloop/<ID>/**`` and logs (one function per message type, shared with
``shearloop replay --to-rrd``; :func:`log_message` dispatches):

* ``StateSnapshot`` -> ``scene/particles`` (Points3D, true radii, coloured by contact count:
  0 grey-blue ... >= 6 red), ``scene/contacts`` (the contact network: one dark line per touching
  pair, drawn as two halves from its ends to the nearest image, thicker for a larger normal
  force), ``scene/box`` (the periodic box), ``scene/le_image`` (the upper periodic image shifted by the Lees-Edwards shift) and
  ``scene/le_shift`` (an arrow, the shift);
* ``StressSample`` -> ``series/viscosity/eta_r`` and ``.../setpoint``, ``series/omega``,
  ``series/stress/{total,hydro,contact}``, ``series/dissipation``, ``series/contacts``;
* ``ControllerTelemetry`` -> ``controller/{output,measurement,filtered,setpoint}`` and
  ``controller/terms/<name>`` (numeric terms);
* ``ActuatorCommand`` -> ``series/command/omega``; ``Event`` -> ``events`` (TextLog).

Timelines: ``sim_time`` and ``strain`` (both logged as durations: 1 s = 1 unit of time / strain)
and ``tick`` (sequence). :func:`blueprint` lays out the 3D view beside the time series.

The simulation never waits for the viewer: Zenoh callbacks only queue; stress samples,
telemetry, commands and events go through an unbounded queue (never dropped), snapshots through a
size-1 latest-only slot (a slow viewer drops snapshots, never samples).
"""
from __future__ import annotations

import argparse
import os
import queue
import re
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from protocols import wire

from protocols.peer_cli import add_zenoh_arguments, check_peer_arguments, error, run_alone

__all__ = [
    "APP_ID",
    "blueprint",
    "set_times",
    "log_stress",
    "log_snapshot",
    "log_telemetry",
    "log_command",
    "log_event",
    "log_message",
    "LatestSlot",
    "web_url",
    "grpc_url",
    "bond_segments",
    "ViewerBridge",
    "register",
]

APP_ID = "shearloop"

# ---------------------------------------------------------------------------------------------
# message -> Rerun (shared with replay --to-rrd)
# ---------------------------------------------------------------------------------------------

_CONTACT_COLOURS = np.array([
    [90, 120, 200], [70, 170, 210], [80, 190, 140], [190, 200, 70], [240, 170, 50], [240, 110, 40],
    [220, 40, 40]], dtype=np.uint8)


def contact_colours(contacts: Sequence[int]) -> np.ndarray:
    """RGB per particle for its contact count (0 .. >=6)."""
    c = np.clip(np.asarray(contacts, dtype=np.int64), 0, len(_CONTACT_COLOURS) - 1)
    return _CONTACT_COLOURS[c]


def set_times(rec, *, time: float | None = None, strain: float | None = None, tick: int | None = None) -> None:
    if time is not None:
        rec.set_time("sim_time", duration=float(time))
    if strain is not None:
        rec.set_time("strain", duration=float(strain))
    if tick is not None:
        rec.set_time("tick", sequence=int(tick))


def _scalar(rec, path: str, value: Any) -> None:
    import rerun as rr

    if value is None:
        return
    v = float(value)
    if np.isfinite(v):
        rec.log(path, rr.Scalars(v))


def log_stress(rec, m: wire.StressSample) -> None:
    set_times(rec, time=m.time, strain=m.strain_xy, tick=m.tick)
    _scalar(rec, "series/viscosity/eta_r", m.eta_r)
    _scalar(rec, "series/viscosity/setpoint", m.setpoint)
    _scalar(rec, "series/omega", m.omega)
    _scalar(rec, "series/stress/total", m.sigma_xy)
    _scalar(rec, "series/stress/hydro", m.sigma_xy_hydro)
    _scalar(rec, "series/stress/contact", m.sigma_xy_contact)
    _scalar(rec, "series/dissipation", m.dissipation_per_strain)
    _scalar(rec, "series/contacts", m.contacts_per_particle)


def log_snapshot(rec, m: wire.StateSnapshot) -> None:
    import rerun as rr

    set_times(rec, time=m.time, strain=m.strain_xy)
    pos = np.asarray(m.positions, dtype=np.float32).reshape(-1, 3)
    rec.log("scene/particles", rr.Points3D(pos, radii=np.asarray(m.radii, dtype=np.float32),
                                           colors=contact_colours(m.contacts)))
    L = np.asarray(m.box, dtype=np.float32)
    sx, sz = (float(m.shift[0]), float(m.shift[1]))
    rec.log("scene/box", rr.Boxes3D(centers=[L / 2], half_sizes=[L / 2], colors=[[200, 200, 200]]))
    rec.log("scene/le_image", rr.Boxes3D(centers=[L / 2 + np.array([sx, L[1], sz], dtype=np.float32)],
                                         half_sizes=[L / 2], colors=[[120, 120, 120]]))
    rec.log("scene/le_shift", rr.Arrows3D(origins=[[0.0, float(L[1]), 0.0]], vectors=[[sx, 0.0, sz]],
                                          colors=[[255, 200, 0]]))
    if m.bonds:
        starts, ends = bond_segments(pos, m.bonds, L, (sx, sz))
        f = np.asarray(m.bond_forces, dtype=np.float32) if len(m.bond_forces) == len(m.bonds) else None
        radii = np.tile(bond_radii(f, len(m.bonds)), 2)
        rec.log("scene/contacts", rr.LineStrips3D(np.stack([starts, ends], axis=1), radii=radii,
                                                  colors=[[30, 30, 30]]))
    else:
        rec.log("scene/contacts", rr.Clear(recursive=False))


def bond_segments(pos: np.ndarray, bonds: Sequence[Sequence[int]], box: np.ndarray,
                  shift: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Segments of the contact network: for each bond (i, j), half of the vector to the nearest
    Lees-Edwards image of j drawn from i, and the other half from j (2 * len(bonds) segments)."""
    b = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    d = pos[b[:, 1]] - pos[b[:, 0]]
    L = np.asarray(box, dtype=np.float32)
    k = np.round(d[:, 1] / L[1])  # images across y carry the Lees-Edwards shift
    d[:, 0] -= k * shift[0]
    d[:, 2] -= k * shift[1]
    d[:, 1] -= k * L[1]
    d[:, 0] -= np.round(d[:, 0] / L[0]) * L[0]
    d[:, 2] -= np.round(d[:, 2] / L[2]) * L[2]
    # two half bonds, one from each end: bonds across a periodic boundary stay by their particles
    half = 0.5 * d
    return (np.concatenate([pos[b[:, 0]], pos[b[:, 1]]]),
            np.concatenate([pos[b[:, 0]] + half, pos[b[:, 1]] - half]))


def bond_radii(forces: np.ndarray | None, n: int) -> np.ndarray:
    """Line radius per bond (a): 0.03 .. 0.15 growing with the force relative to the largest one."""
    if forces is None or not len(forces) or not np.isfinite(forces).all() or forces.max() <= 0:
        return np.full(n, 0.05, dtype=np.float32)
    return (0.03 + 0.12 * np.sqrt(forces / forces.max())).astype(np.float32)


def log_telemetry(rec, m: wire.ControllerTelemetry) -> None:
    set_times(rec, time=m.time, tick=m.tick)
    _scalar(rec, "controller/output", m.output)
    _scalar(rec, "controller/measurement", m.measurement)
    _scalar(rec, "controller/filtered", m.filtered)
    _scalar(rec, "controller/setpoint", m.setpoint)
    for k, v in m.terms.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            _scalar(rec, f"controller/terms/{k}", v)


def log_command(rec, m: wire.ActuatorCommand) -> None:
    rec.set_time("tick", sequence=int(m.tick))
    _scalar(rec, "series/command/omega", m.omega)


def log_event(rec, m: wire.Event) -> None:
    import rerun as rr

    set_times(rec, time=m.time)
    level = "ERROR" if m.kind in ("error", "failsafe_entered") else \
        "WARN" if m.kind in ("command_rejected", "behind_realtime", "lockstep_timeout", "controller_left") else "INFO"
    rec.log("events", rr.TextLog(f"[{m.kind}] {m.message}", level=level))


_LOGGERS = {
    "StressSample": log_stress,
    "StateSnapshot": log_snapshot,
    "ControllerTelemetry": log_telemetry,
    "ActuatorCommand": log_command,
    "Event": log_event,
}


def log_message(rec, msg: Any) -> bool:
    """Log one decoded wire message; False if its type is not shown (Status)."""
    fn = _LOGGERS.get(type(msg).TYPE)
    if fn is None:
        return False
    fn(rec, msg)
    return True


LIVE_WINDOW = 20.0
"""Time series show the last this many units of ``sim_time`` before the time cursor."""


def _series(name: str, **kw):
    import rerun.blueprint as rrb

    window = rrb.VisibleTimeRange("sim_time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-LIVE_WINDOW),
                                  end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.TimeSeriesView(name=name, time_ranges=[window], **kw)


def blueprint():
    """Layout: 3D scene left; viscosity + set point, frequency, stress split, dissipation, controller right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="particles", origin="/scene"),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                _series("eta_r and set point", origin="/series/viscosity"),
                _series("OCS frequency omega", contents=["/series/omega", "/series/command/**"]),
                _series("shear stress: hydro / contact", origin="/series/stress"),
                _series("dissipation per strain", contents=["/series/dissipation"]),
                _series("controller terms", origin="/controller"),
            ),
            column_shares=[3, 2],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
    )


def new_recording(recording_id: str | None = None):
    import rerun as rr

    return rr.RecordingStream(APP_ID, recording_id=recording_id)


# ---------------------------------------------------------------------------------------------
# live bridge
# ---------------------------------------------------------------------------------------------

class LatestSlot:
    """Size-1 latest-only buffer: ``put`` never blocks and replaces what is there (counted as dropped)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._item: Any = None
        self.dropped = 0

    def put(self, item: Any) -> None:
        with self._lock:
            if self._item is not None:
                self.dropped += 1
            self._item = item

    def take(self) -> Any:
        with self._lock:
            item, self._item = self._item, None
            return item


QUEUE_CAP = 4096
"""Messages waiting for the viewer's worker at most; more are dropped (counted in ``bad``)."""


class ViewerBridge:
    """Subscribe to a session and log into ``rec`` from a worker thread (see module docstring)."""

    def __init__(self, session: str, rec, *, connect: Sequence[str] = (), listen: Sequence[str] = (),
                 zenoh_config: str | None = None):
        import zenoh

        from protocols.zenoh_config import zenoh_config_json5

        self.sid = session
        self.rec = rec
        self.q: queue.Queue = queue.Queue()
        self.snap = LatestSlot()
        self.finished = threading.Event()
        self.logged = {"StressSample": 0, "StateSnapshot": 0, "ControllerTelemetry": 0, "ActuatorCommand": 0,
                       "Event": 0}
        self.bad = 0
        self._stop = threading.Event()
        self._snap_key = wire.snapshot_key(session)
        self.z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(connect=connect, listen=listen,
                                                                       config_file=zenoh_config)))
        self._worker = threading.Thread(target=self._work, name="viewer-log", daemon=True)
        self._worker.start()
        self._sub = self.z.declare_subscriber(wire.session_glob(session), self._on_sample)

    def _on_sample(self, s) -> None:  # Zenoh thread: never block, never raise
        try:
            k = str(s.key_expr)
            b = s.payload.to_bytes()
            if k == self._snap_key:
                self.snap.put(b)
            elif self.q.qsize() < QUEUE_CAP:
                self.q.put(b)
            else:
                self.bad += 1  # a flood: dropped, counted
        except Exception:  # noqa: BLE001
            self.bad += 1

    def _log_payload(self, b: bytes) -> None:
        try:
            msg = wire.decode(b)
            logged = log_message(self.rec, msg)
        except Exception:  # noqa: BLE001 - undecodable or unloggable: counted, the bridge goes on
            self.bad += 1
            return
        if logged:
            self.logged[msg.TYPE] += 1
        if isinstance(msg, wire.Event) and msg.kind == "finished":
            self.finished.set()

    def _work(self) -> None:
        while not self._stop.is_set() or not self.q.empty():
            try:
                b = self.q.get(timeout=0.05)
                self._log_payload(b)
                while True:  # samples first, all of them
                    try:
                        self._log_payload(self.q.get_nowait())
                    except queue.Empty:
                        break
            except queue.Empty:
                pass
            snap = self.snap.take()
            if snap is not None:
                self._log_payload(snap)
        snap = self.snap.take()
        if snap is not None:
            self._log_payload(snap)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        finally:
            self.z.close()
        self._stop.set()
        self._worker.join(10.0)
        self.rec.flush()


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

WEB_PORT = 9090
GRPC_PORT = 9876
MEMORY_LIMIT = "256MiB"
_MEMORY_RE = re.compile(r"^\d+(\.\d+)?\s*(B|KB|MB|GB|KiB|MiB|GiB)$")


def web_url(web_port: int, grpc_url: str) -> str:
    """The web page's full address: it must name the stream (``?url=rerun+http://...``)."""
    return f"http://localhost:{web_port}/?url={grpc_url}"


def grpc_url(grpc_port: int, host: str = "127.0.0.1") -> str:
    """The Rerun stream address that :meth:`rerun.RecordingStream.serve_grpc` serves on ``grpc_port``."""
    return f"rerun+http://{host}:{grpc_port}/proxy"


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {text!r}") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port must be in 1..65535, got {v}")
    return v


def _port_pair(text: str) -> tuple[int, int]:
    parts = text.split(":")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected WEB:GRPC ports, e.g. 9090:9876, got {text!r}")
    return _port(parts[0]), _port(parts[1])


def _memory_limit(text: str) -> str:
    if not _MEMORY_RE.match(text.strip()):
        raise argparse.ArgumentTypeError(f"memory limit must look like 256MiB or 1GiB, got {text!r}")
    return text.strip()


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``viewer`` to an argparse subparsers object."""
    p = subparsers.add_parser("viewer", help="show a live session in Rerun",
                              description="Subscribe to a session and log it to Rerun (particles, viscosity, "
                                          "set point, frequency, stress split, dissipation, controller terms).")
    p.add_argument("--session", required=True)
    out = p.add_mutually_exclusive_group()
    out.add_argument("--spawn", action="store_true", help="spawn a native Rerun viewer (default)")
    out.add_argument("--serve-web", action="store_true", help="serve the web viewer (prints its URL)")
    out.add_argument("--save", metavar="FILE.rrd", help="write an .rrd file instead of showing")
    p.add_argument("--bind", default="127.0.0.1", metavar="IP",
                   help="address the web page and the stream listen on (--serve-web; default 127.0.0.1, this "
                        "machine only; 0.0.0.0 in a container whose ports are published)")
    p.add_argument("--web-port", type=_port, default=WEB_PORT, help=f"port of the web page (--serve-web, default {WEB_PORT})")
    p.add_argument("--grpc-port", type=_port, default=GRPC_PORT,
                   help=f"port of the Rerun stream the page connects to (--serve-web, default {GRPC_PORT})")
    p.add_argument("--public-ports", type=_port_pair, metavar="WEB:GRPC",
                   help="--serve-web: the ports a browser reaches the page and the stream on, when they are "
                        "published under others (docker); only the printed address uses them")
    p.add_argument("--memory-limit", type=_memory_limit, default=MEMORY_LIMIT,
                   help=f"backlog the stream keeps for pages opened later, e.g. 200MiB (--serve-web, default {MEMORY_LIMIT})")
    add_zenoh_arguments(p)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (wall clock)")
    p.add_argument("--until-finished", action="store_true", help="stop 1 s after the session's 'finished' event")
    p.add_argument("--ready-line", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=_cli)
    return p


def _cli(args: argparse.Namespace) -> int:
    try:
        check_peer_arguments(args.session, [*args.connect, *args.listen])
    except ValueError as e:
        return error(f"viewer: {e}")
    if args.save and not Path(args.save).resolve().parent.is_dir():
        return error(f"viewer: output folder of {args.save!r} does not exist")
    rec = new_recording()
    try:
        if args.save:
            rec.save(args.save, default_blueprint=blueprint())
        elif args.serve_web:
            import rerun as rr

            # newest_first: a page opened late gets the latest state first, not the whole backlog
            # in order; the memory limit bounds that backlog (the oldest data is dropped first)
            url = rec.serve_grpc(bind_ip=args.bind, grpc_port=args.grpc_port, default_blueprint=blueprint(),
                                 server_memory_limit=args.memory_limit, newest_first=True)
            rr.serve_web_viewer(bind_ip=args.bind, web_port=args.web_port, open_browser=False, connect_to=url)
            if args.public_ports:  # published under other ports (docker): the address a browser needs
                url = grpc_url(args.public_ports[1])
            print(f"web viewer: {web_url(args.public_ports[0] if args.public_ports else args.web_port, url)}",
                  file=sys.stderr, flush=True)
        else:
            # the rerun-sdk wheel puts the `rerun` viewer binary beside this Python: find it even
            # when that folder is not on PATH (.venv/bin/shearloop called directly)
            bindir = str(Path(sys.executable).parent)
            if bindir not in os.environ.get("PATH", "").split(os.pathsep):
                os.environ["PATH"] = bindir + os.pathsep + os.environ.get("PATH", "")
            rec.spawn(default_blueprint=blueprint())
    except Exception as e:  # noqa: BLE001 - no viewer binary, port in use, ...
        return error(f"viewer: cannot open the Rerun sink: {type(e).__name__}: {e}")
    stop = threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: stop.set())
    bridge = ViewerBridge(args.session, rec, connect=args.connect, listen=args.listen, zenoh_config=args.zenoh_config)
    if args.ready_line:
        print("viewer ready", flush=True)
    t0 = time.monotonic()
    fin_at = None
    try:
        while not stop.is_set():
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
            if args.until_finished and bridge.finished.is_set():
                fin_at = fin_at or time.monotonic()
                if time.monotonic() - fin_at >= 1.0:
                    break
            stop.wait(0.05)
    finally:
        bridge.close()
        for sig, h in old.items():
            signal.signal(sig, h)
        try:
            rec.disconnect()
        except Exception:  # noqa: BLE001
            pass
    n = bridge.logged
    print(f"viewer: logged {n['StressSample']} samples, {n['StateSnapshot']} snapshots "
          f"({bridge.snap.dropped} dropped), {n['ControllerTelemetry']} telemetry, {n['Event']} events",
          file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``shearloop viewer ...`` alone (``argv``: its arguments)."""
    return run_alone(register, "viewer", argv)


if __name__ == "__main__":  # python -m shearloop.viewer.live ...
    sys.exit(main())
