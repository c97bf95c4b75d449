"""Small checks run inside the shearloop image (health checks and docker/test.sh).

    probe.py tcp HOST PORT                            # exit 0 if a TCP connection succeeds
    probe.py alive KEY --config FILE                  # exit 0 if liveliness token KEY exists
    probe.py watch --session S --seconds T --config FILE
        # JSON on stdout: counts of stress samples / actuator commands / snapshots, omegas, event kinds
    probe.py intrude --session S --observer-config FILE (--config FILE | --no-auth --connect EP)
        # try to put ActuatorCommands (source "intruder") on shearloop/S/actuator/ocs and report
        # whether the session could be opened and whether any command was seen by an observer
    probe.py token KEY --config FILE --observer-config FILE
        # declare liveliness token KEY; JSON: whether the observer sees it
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time

import zenoh

from protocols import wire


def _open(config: str | None, connect: str | None = None) -> zenoh.Session:
    if config:
        with open(config, encoding="utf-8") as f:  # secrets have no .json5 extension
            return zenoh.open(zenoh.Config.from_json5(f.read()))
    conf = {"mode": "client", "connect": {"endpoints": [connect]},
            "scouting": {"multicast": {"enabled": False}}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def cmd_tcp(a: argparse.Namespace) -> int:
    try:
        socket.create_connection((a.host, a.port), timeout=2).close()
        return 0
    except OSError as e:
        print(f"tcp {a.host}:{a.port}: {e}", file=sys.stderr)
        return 1


def cmd_alive(a: argparse.Namespace) -> int:
    with _open(a.config) as z:
        for r in z.liveliness().get(a.key, timeout=a.timeout):
            if r.ok is not None:
                return 0
    print(f"no liveliness token on {a.key}", file=sys.stderr)
    return 1


def cmd_watch(a: argparse.Namespace) -> int:
    lock = threading.Lock()
    stress: list[dict] = []
    cmds: list[dict] = []
    events: list[dict] = []
    snaps: list[dict] = []

    def grab(dst: list[dict]):
        def cb(sample: zenoh.Sample) -> None:
            try:
                d = json.loads(sample.payload.to_bytes())
            except ValueError:
                d = {"malformed": True}
            with lock:
                dst.append(d)
        return cb

    with _open(a.config) as z:
        subs = [z.declare_subscriber(wire.stress_key(a.session), grab(stress)),
                z.declare_subscriber(wire.actuator_key(a.session), grab(cmds)),
                z.declare_subscriber(wire.events_key(a.session), grab(events)),
                z.declare_subscriber(wire.snapshot_key(a.session), grab(snaps))]
        print("watch: subscribed", file=sys.stderr, flush=True)  # docker/test.sh waits for this line
        time.sleep(a.seconds)
        for s in subs:
            s.undeclare()
    omegas = [s.get("omega") for s in stress if "omega" in s]
    out = {
        "stress": len(stress),
        "commands": len(cmds),
        "command_sources": sorted({c.get("source", "?") for c in cmds}),
        "omega_first": omegas[0] if omegas else None,
        "omega_last": omegas[-1] if omegas else None,
        "omega_min": min(omegas) if omegas else None,
        "omega_max": max(omegas) if omegas else None,
        "events": [e.get("kind") for e in events],
        "snapshots": len(snaps),
    }
    print(json.dumps(out))
    return 0


def cmd_intrude(a: argparse.Namespace) -> int:
    seen: list[dict] = []
    rejected: list[dict] = []
    lock = threading.Lock()

    def on_cmd(sample: zenoh.Sample) -> None:
        d = json.loads(sample.payload.to_bytes())
        if d.get("source") == "intruder":
            with lock:
                seen.append(d)

    def on_event(sample: zenoh.Sample) -> None:
        d = json.loads(sample.payload.to_bytes())
        if (d.get("detail") or {}).get("source") == "intruder":
            with lock:
                rejected.append(d)

    result: dict = {"opened": False, "error": None, "sent": 0}
    with _open(a.observer_config) as obs:
        subs = [obs.declare_subscriber(wire.actuator_key(a.session), on_cmd),
                obs.declare_subscriber(wire.events_key(a.session), on_event)]
        time.sleep(0.5)
        try:
            z = _open(None if a.no_auth else a.config, a.connect)
        except Exception as e:  # zenoh raises ZError when the router refuses the link
            result["error"] = str(e).split("  at ")[0]
        else:
            result["opened"] = True
            with z:
                time.sleep(0.5)
                for seq in range(a.count):
                    cmd = wire.ActuatorCommand(session=a.session, seq=seq, tick=0, omega=a.omega,
                                               gamma0=None, source="intruder")
                    z.put(wire.actuator_key(a.session), wire.encode(cmd), encoding=wire.ENCODING)
                    result["sent"] += 1
                    time.sleep(0.1)
                time.sleep(1.0)
        for s in subs:
            s.undeclare()
    result["observed"] = len(seen)
    result["rejected_events"] = len(rejected)
    print(json.dumps(result))
    return 0


def cmd_token(a: argparse.Namespace) -> int:
    """Declare liveliness token KEY with --config; report whether an observer can see it."""
    with _open(a.observer_config) as obs, _open(a.config) as z:
        tok = z.liveliness().declare_token(a.key)
        time.sleep(1.0)
        visible = any(r.ok is not None for r in obs.liveliness().get(a.key, timeout=2.0))
        tok.undeclare()
    print(json.dumps({"key": a.key, "visible": visible}))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="probe.py")
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("tcp")
    t.add_argument("host")
    t.add_argument("port", type=int)
    t.set_defaults(func=cmd_tcp)
    al = sub.add_parser("alive")
    al.add_argument("key")
    al.add_argument("--config", required=True)
    al.add_argument("--timeout", type=float, default=2.0)
    al.set_defaults(func=cmd_alive)
    w = sub.add_parser("watch")
    w.add_argument("--session", required=True)
    w.add_argument("--seconds", type=float, default=5.0)
    w.add_argument("--config", required=True)
    w.set_defaults(func=cmd_watch)
    i = sub.add_parser("intrude")
    i.add_argument("--session", required=True)
    i.add_argument("--observer-config", required=True)
    i.add_argument("--config")
    i.add_argument("--no-auth", action="store_true")
    i.add_argument("--connect", default="tcp/router:7447")
    i.add_argument("--omega", type=float, default=0.5)
    i.add_argument("--count", type=int, default=10)
    i.set_defaults(func=cmd_intrude)
    tk = sub.add_parser("token")
    tk.add_argument("key")
    tk.add_argument("--config", required=True)
    tk.add_argument("--observer-config", required=True)
    tk.set_defaults(func=cmd_token)
    a = p.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
