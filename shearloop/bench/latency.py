"""``shearloop bench latency``: how fast the loop closes over Zenoh on loopback.

::

    shearloop bench latency [--round-trips N] [--scene extruder] [--strain S] [--set KEY=VALUE ...]
                            [--json FILE] [--skip-engine]

Three measurements, all on loopback with multicast scouting off and explicit
``tcp/127.0.0.1:<free port>`` endpoints:

1. **Round trip** sample -> controller -> command -> server: this process plays the server (it
   encodes and publishes a :class:`~protocols.wire.StressSample`, then waits for and decodes the
   :class:`~protocols.wire.ActuatorCommand`), an echo controller runs as a *subprocess*
   (``python -m shearloop.bench.latency --echo``: decode, answer ``tick + 1``, encode, publish).
   ``N`` round trips, one at a time, after 20 warm-up ones; median, p99 and max in microseconds.
2. **Lockstep tick** of the real server on the surrogate plant (``extruder-surrogate``, plant time
   negligible): wall time per tick with the echo controller, i.e. round trip plus the server's
   own per-tick work (status, events, checks).
3. **Real-time factor** of the engine scene (default ``extruder``): the real server in lockstep
   with the echo controller for ``--strain`` primary strain (after the scene's preshear, which is
   not counted); ``rtf = (strain / physical_rate) / wall``, with ``physical_rate`` the scene's
   ``[control] physical_rate`` (1/s). ``rtf >= 1`` means the scene keeps up with the real device.
"""
from __future__ import annotations

import argparse
import json
import signal
import statistics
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

__all__ = ["register", "cmd_latency", "echo_controller", "round_trips"]


def _open(listen=(), connect=()):
    import zenoh

    return zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=list(listen), connect=list(connect))))


def echo_controller(session: str, connect: str, max_s: float = 600.0, ident: str = "echo") -> int:
    """Answer every StressSample with ``ActuatorCommand(tick + 1, omega = sample.omega)``."""
    import zenoh

    z = _open(connect=[connect])
    pub = z.declare_publisher(wire.actuator_key(session), encoding=zenoh.Encoding(wire.ENCODING),
                              congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    done = threading.Event()
    seq = [0]

    def on_sample(s) -> None:
        m = wire.decode(s.payload.to_bytes(), wire.StressSample)
        pub.put(wire.encode(wire.ActuatorCommand(session, seq[0], m.tick + 1, m.omega, None, ident)))
        seq[0] += 1

    def on_event(s) -> None:
        try:
            if wire.decode(s.payload.to_bytes(), wire.Event).kind == "finished":
                done.set()
        except wire.WireError:
            pass

    subs = [z.declare_subscriber(wire.stress_key(session), on_sample),
            z.declare_subscriber(wire.events_key(session), on_event)]
    token = z.liveliness().declare_token(wire.controller_alive_key(session, ident))
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    done.wait(max_s)
    token.undeclare()
    for s in subs:
        s.undeclare()
    z.close()
    return 0


def _spawn_echo(session: str, ep: str, log: Path) -> subprocess.Popen:
    with open(log, "wb") as f:
        return subprocess.Popen([sys.executable, "-m", "shearloop.bench.latency", "--echo", "--session", session,
                                 "--connect", ep], stdout=f, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(*procs: subprocess.Popen | None) -> None:
    from shearloop.procs import stop_processes

    stop_processes(procs)


def _sample(session: str, tick: int) -> wire.StressSample:
    return wire.StressSample(session, tick, tick, 0.05 * (tick + 1), 0.05 * (tick + 1), 0.0, 1.0, 0.0, 200.0,
                             0.0, 70.0, 130.0, 200.0, 50.0, 200.0, 1.0, 0.01, 200.0, 4.0, 180.0)


def round_trips(n: int, logdir: Path, warmup: int = 20, timeout: float = 5.0) -> list[float]:
    """``n`` sample -> echo subprocess -> command round trips; seconds each."""
    import zenoh

    session = f"bench-{uuid.uuid4().hex[:8]}"
    ep = loopback_endpoint()
    z = _open(listen=[ep])
    got = threading.Event()
    last = [-1]

    def on_cmd(s) -> None:
        last[0] = wire.decode(s.payload.to_bytes(), wire.ActuatorCommand).tick
        got.set()

    alive = threading.Event()
    sub = z.declare_subscriber(wire.actuator_key(session), on_cmd)
    lsub = z.liveliness().declare_subscriber(wire.controller_alive_glob(session), lambda s: alive.set(), history=True)
    pub = z.declare_publisher(wire.stress_key(session), encoding=zenoh.Encoding(wire.ENCODING),
                              congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    echo = _spawn_echo(session, ep, logdir / "echo.log")
    out: list[float] = []
    try:
        if not alive.wait(30):
            raise RuntimeError("echo controller did not come up within 30 s")
        for k in range(warmup + n):
            got.clear()
            t0 = time.perf_counter()
            pub.put(wire.encode(_sample(session, k)))
            while True:
                if not got.wait(timeout):
                    raise RuntimeError(f"no command for round trip {k} within {timeout} s")
                if last[0] == k + 1:
                    break
                got.clear()
            dt = time.perf_counter() - t0
            if k >= warmup:
                out.append(dt)
    finally:
        pub.put(wire.encode(wire.Event(session, 0, 0.0, "finished", "bench done", {})))  # echo exits
        _stop(echo)
        for obj in (sub, lsub, pub):
            obj.undeclare()
        z.close()
    return out


def _server_run(scene: str, strain: float, sets: list[str], logdir: Path, timeout: float) -> dict[str, Any]:
    """Run the real server in lockstep with the echo controller; return its ``finished`` detail."""
    session = f"bench-{uuid.uuid4().hex[:8]}"
    ep = loopback_endpoint()
    argv = [sys.executable, "-m", "sim_server.command", "--scene", scene, "--session", session, "--listen", ep,
            "--duration", str(strain), "--quiet", *[a for s in sets for a in ("--set", s)]]
    with open(logdir / f"server-{scene}.log", "wb") as f:
        srv = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    echo = None
    z = _open(connect=[ep])
    fin: list[wire.Event] = []
    done = threading.Event()

    def on_event(s) -> None:
        e = wire.decode(s.payload.to_bytes(), wire.Event)
        if e.kind == "finished":
            fin.append(e)
            done.set()

    sub = z.declare_subscriber(wire.events_key(session), on_event)
    try:
        up = time.monotonic() + 60  # our subscriber must be connected before the loop starts
        while not any(r.ok is not None for r in z.liveliness().get(wire.sim_alive_key(session), timeout=1.0)):
            if srv.poll() is not None or time.monotonic() > up:
                raise RuntimeError(f"sim server ({scene}) did not come up; log: {logdir / f'server-{scene}.log'}")
            time.sleep(0.1)
        echo = _spawn_echo(session, ep, logdir / f"echo-{scene}.log")
        deadline = time.monotonic() + timeout
        while not done.wait(0.5):
            if srv.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"sim server ({scene}) did not finish (exit {srv.poll()}); "
                                   f"log: {logdir / f'server-{scene}.log'}")
        d = dict(fin[0].detail)
        if d.get("failsafe_events"):
            raise RuntimeError(f"the echo controller lost the loop ({scene}): fail-safe entered")
        return d
    finally:
        _stop(echo, srv)
        sub.undeclare()
        z.close()


def _pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, int(round(q * (len(s) - 1)))))]


def cmd_latency(args: argparse.Namespace) -> int:
    logdir = Path(tempfile.mkdtemp(prefix="shearloop-bench-latency-"))
    res: dict[str, Any] = {"round_trips": args.round_trips}
    try:
        rt = round_trips(args.round_trips, logdir)
        res.update(rt_median_us=statistics.median(rt) * 1e6, rt_p99_us=_pct(rt, 0.99) * 1e6,
                   rt_max_us=max(rt) * 1e6, rt_min_us=min(rt) * 1e6)
        print(f"round trip sample -> controller (subprocess) -> command, {len(rt)} trips: "
              f"median {res['rt_median_us']:.0f} us, p99 {res['rt_p99_us']:.0f} us, max {res['rt_max_us']:.0f} us",
              flush=True)
        d = _server_run("extruder-surrogate", args.surrogate_strain, [], logdir, 120)
        res.update(lockstep_ticks=d["ticks"], lockstep_ms_per_tick=d["wall_s"] / d["ticks"] * 1e3)
        print(f"lockstep server tick on the surrogate: {res['lockstep_ms_per_tick']:.2f} ms per tick "
              f"({d['ticks']} ticks)", flush=True)
        if not args.skip_engine:
            from sim_server.scene import load_scene

            sc = load_scene(args.scene, args.overrides)
            t0 = time.perf_counter()
            d = _server_run(args.scene, args.strain, args.overrides, logdir, args.timeout)
            res.update(scene=sc.name, n=sc.system.n, phi=sc.system.phi, strain=d["strain"],
                       physical_rate=sc.control.physical_rate, engine_wall_s=d["wall_s"], rtf=d["rtf"],
                       engine_s_per_strain=d["wall_s"] / d["strain"], total_wall_s=time.perf_counter() - t0)
            print(f"scene {sc.name} (N = {sc.system.n}, phi = {sc.system.phi}): {d['strain']:.3g} strain in "
                  f"{d['wall_s']:.1f} s ({res['engine_s_per_strain']:.1f} s per strain; preshear and build "
                  f"not counted) -> real-time factor {d['rtf']:.3g} at physical rate "
                  f"{sc.control.physical_rate} 1/s", flush=True)
    except (RuntimeError, ValueError) as e:
        print(f"shearloop: error: bench latency: {e}", file=sys.stderr)
        return 1
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--round-trips", type=int, default=1000, metavar="N", help="round trips to time (default 1000)")
    p.add_argument("--surrogate-strain", type=float, default=25.0, help="strain of the surrogate lockstep run")
    p.add_argument("--scene", default="extruder", help="engine scene for the real-time factor")
    p.add_argument("--strain", type=float, default=0.5, help="strain of the engine run (default 0.5)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    p.add_argument("--skip-engine", action="store_true", help="only the Zenoh round trips")
    p.add_argument("--timeout", type=float, default=600.0, help="seconds allowed for the engine run")
    p.add_argument("--json", metavar="FILE")


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``latency`` to the subparsers of ``shearloop bench``."""
    p = subparsers.add_parser("latency", help="Zenoh round trip and real-time factor of the loop",
                              description=__doc__.split("\n\n")[0])
    _add_arguments(p)
    p.set_defaults(func=cmd_latency)
    return p


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="shearloop bench latency")
    _add_arguments(ap)
    ap.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--session", help=argparse.SUPPRESS)
    ap.add_argument("--connect", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.echo:
        return echo_controller(a.session, a.connect)
    return cmd_latency(a)


if __name__ == "__main__":
    sys.exit(main())
