"""``shearloop run``: one closed loop on this machine, no router (the embedded default).

::

    shearloop run [--scene extruder-live|extruder|extruder-surrogate|FILE] [--controller NAME]
                  [--setpoint X] [--duration STRAIN] [--mode lockstep|realtime|max] [--rtf R]
                  [--param KEY=VALUE ...] [--set KEY=VALUE ...] [--summary-json FILE]
                  [--controller-cmd TEMPLATE] [--view web|spawn] [--quiet]

The default scene ``extruder-live`` runs the particle engine (N = 50, about a minute on 2 cores,
the numba compile of a first run included); ``--scene extruder-surrogate`` runs the same loop on
the surrogate plant in about a second.

``--view web`` starts ``shearloop viewer --serve-web`` with the session (before the controller, so
it shows tick 0) and prints the page's full address; after the run it keeps serving for
``--view-linger`` seconds (default: until Ctrl-C on a terminal, 0 otherwise). ``--view spawn``
opens the native Rerun viewer (needs a display).

Starts the sim server (``python -m sim_server.command``) and the controller host
(``shearloop controller --plugin NAME --session ID --connect EP [--param ...]``) as subprocesses on
loopback Zenoh: a fresh session id, the server listening on ``tcp/127.0.0.1:<free port>``, the
controller and this process connecting to it, multicast scouting off. It watches the samples and
events, shows progress, and prints a summary. ``--controller-cmd`` replaces the controller command
by any program (placeholders ``{session} {connect} {plugin} {python}``), e.g. a controller written in
another language against ``docs/wire.md``.

Summary (also ``--summary-json``):

* ``setpoint``: the set point in force at the end; ``eta_r_mean_last_quarter``: mean eta_r over
  the last quarter of the ticks; ``steady_error_rel = (eta_r_mean_last_quarter - setpoint) / setpoint``.
* ``settling_strain``: primary strain from the last set-point change (or the start) until the
  moving average of eta_r over ``SETTLE_WINDOW`` ticks enters and stays within ``+-band`` (default
  10%) of the set point; null if it never does.
* actuator effort: ``omega_mean``, ``omega_rms``, ``omega_travel`` (sum of |d omega| per tick).
* ``dissipation_mean_last_quarter`` (W, eta_0 rate_ref) and, when the plant knows its
  steady-shear value W_SS (surrogate; engine scenes with ``control.steady_shear_eta``),
  ``dissipation_vs_steady_shear = W / W_SS``.
* ``commands_applied``, ``commands_rejected``, ``failsafe_events`` (from the server).

Exit status: 0 done, 2 bad input, 1 a child failed or a wait timed out, 130 interrupted.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from protocols import wire
from protocols.zenoh_config import loopback_endpoint, zenoh_config_json5

from .procs import stop_processes
from .recording.recorder import ANSWER_WAIT_S, start_recorder_process
from .viewer.live import GRPC_PORT, WEB_PORT, grpc_url, web_url

__all__ = ["register", "cmd_run", "summarize", "SETTLE_WINDOW"]

SETTLE_WINDOW = 5
DEFAULT_CONTROLLER_CMD = "{python} -m shearloop.cli controller --plugin {plugin} --session {session} --connect {connect}"


class _Watch:
    """This process's Zenoh peer: records samples and events of the session."""

    def __init__(self, session: str, connect: str):
        import zenoh

        self.sid = session
        self.z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(connect=[connect])))
        self.samples: list[wire.StressSample] = []
        self.events: list[wire.Event] = []
        self.commands: list[wire.ActuatorCommand] = []
        self.cond = threading.Condition()
        self.subs = [self.z.declare_subscriber(wire.stress_key(session), self._on(self.samples, wire.StressSample)),
                     self.z.declare_subscriber(wire.events_key(session), self._on(self.events, wire.Event)),
                     self.z.declare_subscriber(wire.actuator_key(session),
                                               self._on(self.commands, wire.ActuatorCommand))]

    def _on(self, into: list, cls: type):
        def cb(sample) -> None:
            try:
                msg = wire.decode(sample.payload.to_bytes(), cls)
            except wire.WireError:
                return
            with self.cond:
                into.append(msg)
                self.cond.notify_all()
        return cb

    def event(self, kind: str) -> wire.Event | None:
        with self.cond:
            return next((e for e in self.events if e.kind == kind), None)

    def wait_last_answer(self, timeout: float) -> bool:
        """Wait (at most ``timeout`` s) for the controller's answer to the last sample, so that a
        recording of the session holds it; True once it has been seen."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while True:
                last = self.samples[-1].tick if self.samples else -1
                if any(c.tick > last for c in self.commands):
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(left)

    def sim_alive(self) -> bool:
        return any(r.ok is not None for r in self.z.liveliness().get(wire.sim_alive_key(self.sid), timeout=1.0))

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.z.close()


def _spawn(argv: list[str], log: Path) -> subprocess.Popen:
    with open(log, "wb") as f:
        return subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _stop(procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
    stop_processes(procs, timeout)


def summarize(samples: list[wire.StressSample], scene: Any, started: wire.Event | None,
              finished: wire.Event | None, band: float = 0.1) -> dict[str, Any]:
    """The loop's figures of merit from its samples (see the module docstring)."""
    ctl = scene.control
    n = len(samples)
    out: dict[str, Any] = {"scene": scene.name, "ticks": n, "strain": samples[-1].strain_xy if n else 0.0}
    if not n:
        return out
    starts = [s.tick * ctl.interval for s in samples]
    sps = [ctl.setpoint_at(x) for x in starts]
    q = samples[-max(1, n // 4):]
    eta_q = [s.eta_r for s in q if s.eta_r is not None]
    sp = sps[-1]
    out["setpoint"] = sp
    out["eta_r_mean_last_quarter"] = sum(eta_q) / len(eta_q) if eta_q else None
    out["steady_error_rel"] = (out["eta_r_mean_last_quarter"] - sp) / sp if eta_q and sp else None
    change = max((i for i in range(1, n) if sps[i] != sps[i - 1]), default=0)
    out["settling_strain"] = _settling(samples, sps, change, band)
    om = [s.omega for s in samples]
    out["omega_mean"] = sum(om) / n
    out["omega_rms"] = math.sqrt(sum(w * w for w in om) / n)
    out["omega_travel"] = sum(abs(b - a) for a, b in zip(om, om[1:]))
    w = sum(s.dissipation_per_strain for s in q) / len(q)
    out["dissipation_mean_last_quarter"] = w
    wss = started.detail.get("steady_shear_dissipation") if started else None
    out["steady_shear_dissipation"] = wss
    out["dissipation_vs_steady_shear"] = w / wss if wss else None
    fin = finished.detail if finished else {}
    for k in ("commands_applied", "commands_rejected", "failsafe_events"):
        out[k] = fin.get(k)
    out["wall_s"] = fin.get("wall_s")
    out["rtf"] = fin.get("rtf")
    return out


def _settling(samples, sps, start: int, band: float) -> float | None:
    eta = [s.eta_r if s.eta_r is not None else math.nan for s in samples]
    inside_from = None
    for i in range(start, len(samples)):
        win = [x for x in eta[max(start, i - SETTLE_WINDOW + 1): i + 1] if math.isfinite(x)]
        ok = bool(win) and abs(sum(win) / len(win) - sps[i]) <= band * sps[i]
        if ok and inside_from is None:
            inside_from = i
        elif not ok:
            inside_from = None
    if inside_from is None:
        return None
    # from the start of the tick where the set point changed to the end of the first tick inside
    return samples[inside_from].strain_xy - (samples[start].strain_xy - (samples[1].strain_xy - samples[0].strain_xy
                                                                         if len(samples) > 1 else 0.0))


def _fmt(x: Any, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec) if isinstance(x, (int, float)) else str(x)


def print_summary(s: dict[str, Any], out=sys.stdout) -> None:
    lines = [
        f"scene {s['scene']}: {s['ticks']} ticks, strain {_fmt(s['strain'])}"
        + (f", wall {_fmt(s.get('wall_s'), '.1f')} s, achieved rtf {_fmt(s.get('rtf'))}" if s.get("wall_s") else ""),
        f"  set point           {_fmt(s.get('setpoint'))}",
        f"  eta_r (last 1/4)    {_fmt(s.get('eta_r_mean_last_quarter'))}"
        f"   steady error {_fmt(None if s.get('steady_error_rel') is None else 100 * s['steady_error_rel'], '+.1f')}%",
        f"  settling strain     {_fmt(s.get('settling_strain'))}",
        f"  omega mean / rms    {_fmt(s.get('omega_mean'))} / {_fmt(s.get('omega_rms'))}"
        f"   travel {_fmt(s.get('omega_travel'))}",
        f"  dissipation W       {_fmt(s.get('dissipation_mean_last_quarter'))}"
        + (f"   W/W_SS {_fmt(s['dissipation_vs_steady_shear'], '.3f')}" if s.get("dissipation_vs_steady_shear") else
           "   (steady-shear W unknown)"),
        f"  commands applied {_fmt(s.get('commands_applied'))}, rejected {_fmt(s.get('commands_rejected'))}, "
        f"fail-safe events {_fmt(s.get('failsafe_events'))}",
    ]
    print("\n".join(lines), file=out, flush=True)


def _progress(watch: _Watch, total: int, last: list, quiet: bool) -> None:
    if quiet or not watch.samples:
        return
    s = watch.samples[-1]
    k = len(watch.samples)
    tty = sys.stderr.isatty()
    if k == last[0]:
        return
    if not tty and k < last[0] + max(1, total // 10) and k != total:
        return
    last[0] = k
    line = (f"tick {k}/{total}  strain {s.strain_xy:.3g}  eta_r {_fmt(s.eta_r, '.4g')}  "
            f"set point {_fmt(s.setpoint, '.4g')}  omega {s.omega:.3g}")
    print(("\r" + line.ljust(90)) if tty else line, end="" if tty and k != total else "\n",
          file=sys.stderr, flush=True)


def cmd_run(args: argparse.Namespace) -> int:
    from sim_server.scene import SceneError, load_scene

    sets = list(args.overrides)
    if args.setpoint is not None:
        if not (math.isfinite(args.setpoint) and args.setpoint > 0):
            print("shearloop: error: run: --setpoint must be > 0", file=sys.stderr)
            return 2
        sets.append(f"control.setpoint_schedule=[[0.0, {args.setpoint!r}]]")
    if args.view_linger is not None and not (math.isfinite(args.view_linger) and args.view_linger >= 0):
        print("shearloop run: error: --view-linger must be a finite number of seconds >= 0", file=sys.stderr)
        return 2
    try:
        scene = load_scene(args.scene, sets)
        if scene.control is None:
            raise SceneError(f"scene '{scene.name}' has no [control] table")
    except SceneError as e:
        print(f"shearloop: error: run: {e}", file=sys.stderr)
        return 2
    # the scene's parameters for this plugin (its gains for this plant: the server announces them and
    # the controller applies them), then the --param given: checked together here, before any process
    # starts, so a bad one is an error now; only the --param go on the controller's command line
    params = [f"{k}={json.dumps(v)}" for k, v in scene.control.controller_params.get(args.controller, {}).items()]
    params += args.params
    if args.controller_cmd is None:
        from controller import registry
        from controller.command import parse_params

        try:
            registry.load(args.controller, parse_params(params))
        except (ValueError, LookupError) as e:
            print(f"shearloop: error: run: {e}", file=sys.stderr)
            return 2
    duration = args.duration if args.duration is not None else scene.run.strain
    total = max(1, int(round(duration / scene.control.interval)))
    session = f"run-{uuid.uuid4().hex[:8]}"
    ep = loopback_endpoint()
    logdir = Path(tempfile.mkdtemp(prefix=f"shearloop-{session}-"))
    server_argv = [sys.executable, "-m", "sim_server.command", "--scene", args.scene, "--session", session,
                   "--mode", args.mode, "--rtf", str(args.rtf), "--listen", ep, "--duration", str(duration),
                   *[a for s in sets for a in ("--set", s)]]
    template = args.controller_cmd or DEFAULT_CONTROLLER_CMD
    ctl_argv = shlex.split(template.format(python=shlex.quote(sys.executable), plugin=args.controller,
                                           session=session, connect=ep))
    ctl_argv += [a for p in args.params for a in ("--param", p)]
    procs: list[subprocess.Popen] = []
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)} \
        if threading.current_thread() is threading.main_thread() else {}
    watch = None
    recorder = None
    viewer = None
    record_path = None
    rc = 0
    try:
        procs.append(_spawn(server_argv, logdir / "sim-server.log"))
        watch = _Watch(session, ep)
        if not args.quiet:
            print(f"shearloop run: session {session} on {ep}, scene {scene.name}, {args.mode}, {total} ticks "
                  f"(logs in {logdir})", file=sys.stderr, flush=True)
        rc = _wait(lambda: watch.sim_alive(), args.start_timeout, stop, procs, "the sim server to come up")
        if rc == 0 and args.record_dir:
            # before the controller: the server waits for a controller before tick 0, so the
            # recorder sees every message of the session
            record_path = Path(args.record_dir) / f"{session}.mcap"
            recorder = start_recorder_process(session, record_path, [ep], log_path=logdir / "recorder.log")
        if rc == 0 and args.view:
            viewer, rc = _start_viewer(args, session, ep, logdir, stop)
        if rc == 0:
            procs.append(_spawn(ctl_argv, logdir / "controller.log"))
            rc = _follow(watch, procs, total, args, stop)
    finally:
        _stop(procs)
        if recorder is not None:
            try:
                recorder.wait(ANSWER_WAIT_S + 5)  # it exits by itself once the session has finished
            except subprocess.TimeoutExpired:
                recorder.send_signal(signal.SIGTERM)  # still writes the file's footer
                recorder.wait(10)
        if viewer is not None and rc != 0:
            _stop([viewer])
        for s, h in old.items():
            signal.signal(s, h)
    summary: dict[str, Any] = {}
    if watch is not None:
        time.sleep(0.1)
        summary = summarize(list(watch.samples), scene, watch.event("started"), watch.event("finished"), args.band)
        summary["session"] = session
        watch.close()
        print_summary(summary)
        if record_path is not None and record_path.exists():
            summary["recording"] = str(record_path)
            print(f"  session recorded  {record_path} (replay: shearloop replay {record_path})")
        if args.summary_json:
            Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    if viewer is not None and viewer.poll() is None:
        _linger(viewer, args)
    troubled = watch is not None and bool(summary.get("failsafe_events") or summary.get("commands_rejected"))
    if rc == 0 and not args.keep_logs and not troubled:
        shutil.rmtree(logdir, ignore_errors=True)
    elif rc == 0:
        print(f"shearloop run: logs kept in {logdir}", file=sys.stderr)
    elif rc == 1:
        for p, name in zip(procs, ("sim-server", "controller")):
            tail = (logdir / f"{name}.log").read_text(errors="replace")[-1500:] if (logdir / f"{name}.log").exists() else ""
            print(f"--- {name} (exit {p.returncode}) ---\n{tail}", file=sys.stderr)
    return rc


def _start_viewer(args, session: str, ep: str, logdir: Path, stop: threading.Event):
    """Start ``shearloop viewer`` on the session; (process, 0) once it is subscribed, else (None, rc)."""
    argv = [sys.executable, "-m", "shearloop.viewer.live", "--session", session, "--connect", ep, "--ready-line"]
    if args.view == "web":
        argv += ["--serve-web", "--web-port", str(args.web_port), "--grpc-port", str(args.grpc_port)]
    else:
        argv += ["--spawn"]
    log = logdir / "viewer.log"
    proc = _spawn(argv, log)
    ready = lambda: b"viewer ready" in log.read_bytes()  # noqa: E731
    rc = _wait(ready, args.start_timeout, stop, [proc], "the viewer to come up")
    if rc != 0:
        lines = log.read_text(errors="replace").strip().splitlines()
        errs = [ln for ln in lines if "error" in ln.lower()] or lines[-1:]
        print(f"shearloop run: viewer: {errs[-1].strip() if errs else 'no output'} (log {log})", file=sys.stderr)
        _stop([proc])
        return None, rc
    if args.view == "web":
        print(f"shearloop run: web viewer: {web_url(args.web_port, grpc_url(args.grpc_port))}",
              file=sys.stderr, flush=True)
    else:
        print("shearloop run: native Rerun viewer spawned", file=sys.stderr, flush=True)
    return proc, 0


def _linger(viewer: subprocess.Popen, args) -> None:
    """Keep the web viewer serving after the run (``--view-linger``), then stop it."""
    linger = args.view_linger
    if linger is None:
        linger = math.inf if args.view == "web" and sys.stdin.isatty() else 0.0
    if args.view == "web" and linger > 0:
        print(f"shearloop run: web viewer serving at {web_url(args.web_port, grpc_url(args.grpc_port))} "
              + ("until Ctrl-C" if math.isinf(linger) else f"for {linger:g} s"), file=sys.stderr, flush=True)
        stop = threading.Event()
        old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)} \
            if threading.current_thread() is threading.main_thread() else {}
        try:
            stop.wait(None if math.isinf(linger) else linger)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    if args.view == "web":
        _stop([viewer])
    # a spawned native viewer is its own process (detached): it stays open; our bridge stops here
    elif viewer.poll() is None:
        _stop([viewer])


def _wait(cond, timeout: float, stop: threading.Event, procs, what: str) -> int:
    deadline = time.monotonic() + timeout
    while not cond():
        if stop.is_set():
            return 130
        dead = [p for p in procs if p.poll() is not None]
        if dead or time.monotonic() > deadline:
            print(f"shearloop: error: run: timed out waiting for {what}" if not dead else
                  f"shearloop: error: run: a child exited ({dead[0].returncode}) while waiting for {what}",
                  file=sys.stderr)
            return 1
        time.sleep(0.2)
    return 0


def _follow(watch: _Watch, procs, total: int, args, stop: threading.Event) -> int:
    server, ctl = procs
    last_n, last_t, shown = 0, time.monotonic(), [0]
    ctl_dead_reported = False
    while True:
        with watch.cond:
            watch.cond.wait(0.25)
            n = len(watch.samples)
        _progress(watch, total, shown, args.quiet)
        if watch.event("finished") is not None or server.poll() is not None:
            if ctl.poll() is None:
                watch.wait_last_answer(ANSWER_WAIT_S)  # before the controller is stopped
            server.wait(15)
            return 0 if server.returncode == 0 else 1
        if stop.is_set():
            return 130
        if ctl.poll() is not None and not ctl_dead_reported:
            ctl_dead_reported = True
            print(f"\nshearloop run: controller exited ({ctl.returncode}); the server runs on in fail-safe",
                  file=sys.stderr)
        now = time.monotonic()
        if n != last_n:
            last_n, last_t = n, now
        elif now - last_t > args.stall_timeout:
            print(f"\nshearloop: error: run: no sample for {args.stall_timeout} s", file=sys.stderr)
            return 1


def _viewer_port(text: str) -> int:
    from .viewer.live import _port

    return _port(text)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``run`` to an argparse subparsers object."""
    p = subparsers.add_parser("run", help="run a closed loop (sim server + controller) on this machine",
                              description="Start a sim server and a controller on loopback Zenoh, follow the "
                                          "loop, print a summary.")
    p.add_argument("--scene", default="extruder-live", help="scene with a [control] table (default "
                   "extruder-live: the particle engine, N = 50; extruder-surrogate: the surrogate plant)")
    p.add_argument("--controller", default="pid", metavar="NAME", help="controller plugin (default pid)")
    p.add_argument("--setpoint", type=float, help="constant eta_r set point (replaces the scene's schedule)")
    p.add_argument("--duration", type=float, metavar="STRAIN", help="primary strain (default: scene run.strain)")
    p.add_argument("--mode", choices=wire.MODES, default="lockstep")
    p.add_argument("--rtf", type=float, default=1.0, help="real-time factor for --mode realtime")
    p.add_argument("--param", action="append", default=[], dest="params", metavar="KEY=VALUE",
                   help="controller parameter (passed as --param)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE",
                   help="scene override for the server")
    p.add_argument("--summary-json", metavar="FILE")
    p.add_argument("--band", type=float, default=0.1, help="settling band, relative (default 0.1)")
    p.add_argument("--controller-cmd", metavar="TEMPLATE",
                   help="controller command instead of 'shearloop controller' (placeholders {python} "
                        "{plugin} {session} {connect})")
    p.add_argument("--start-timeout", type=float, default=60.0, help="seconds for the server to come up")
    p.add_argument("--stall-timeout", type=float, default=120.0, help="seconds without a sample before giving up")
    p.add_argument("--keep-logs", action="store_true", help="keep the children's logs (always kept on trouble)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--view", choices=("web", "spawn"), help="start a live viewer with the session: "
                   "web (prints the page's address) or spawn (native Rerun viewer)")
    p.add_argument("--web-port", type=_viewer_port, default=WEB_PORT, help=f"--view web: page port (default {WEB_PORT})")
    p.add_argument("--grpc-port", type=_viewer_port, default=GRPC_PORT,
                   help=f"--view web: Rerun stream port (default {GRPC_PORT})")
    p.add_argument("--view-linger", type=float, metavar="S", help="--view web: keep serving S seconds after the "
                   "run (default: until Ctrl-C on a terminal, else 0)")
    p.add_argument("--record-dir", default="sessions", metavar="DIR",
                   help="record the session to DIR/<session>.mcap (default sessions/; '' to not record)")
    p.set_defaults(func=cmd_run)
    return p


if __name__ == "__main__":  # python -m shearloop.run ...
    _parser = argparse.ArgumentParser(prog="shearloop")
    register(_parser.add_subparsers())
    _args = _parser.parse_args(["run", *sys.argv[1:]])
    sys.exit(_args.func(_args))
