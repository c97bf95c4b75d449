"""A tiny controller written with zenoh directly, for the service tests (not a plugin).

It subscribes to ``sim/stress``, declares ``controller/alive/<id>`` (after the subscriber, so the
server's first sample after it sees the token reaches it), and answers every sample of tick k
with a command for tick k + 1:

* ``--law p`` (default): integral-like step ``omega += gain * (eta - setpoint) / setpoint``,
  clipped to ``[0, omega_max]`` and to ``max_step`` per tick: deterministic;
* ``--law fixed``: always ``--omega``;
* ``--law echo``: repeats the sample's omega (latency measurements).

``--bad`` sends, before each valid command, one bad command of each kind in turn (under its own
id, as a buggy controller would; ``foreign`` under an id with no liveliness token). Run with
``python tests/tiny_controller.py --session S --connect tcp/127.0.0.1:PORT``; it exits when the
server's ``finished`` event arrives or after ``--max-s`` seconds.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import zenoh  # noqa: E402

from protocols import wire  # noqa: E402
from protocols.zenoh_config import zenoh_config_json5  # noqa: E402

BAD_KINDS = ("not_json", "nan", "bool", "negative", "above_max", "step", "stale", "unknown_field", "version",
             "session", "missing", "foreign", "far", "duplicate")


def bad_payload(kind: str, session: str, tick: int, omega: float, source: str = "bad") -> bytes:
    base = {"v": 1, "type": "ActuatorCommand", "session": session, "seq": 0, "tick": tick,
            "omega": omega, "gamma0": None, "source": source}
    if kind == "foreign":
        return json.dumps({**base, "source": "not-a-controller"}).encode()
    if kind == "far":
        return json.dumps({**base, "tick": tick + 1000}).encode()
    if kind == "duplicate":  # a member named twice ("last wins" would apply omega + 0.5)
        return json.dumps(base).replace('"omega"', f'"omega": {omega + 0.5}, "omega"', 1).encode()
    if kind == "not_json":
        return b"{not json"
    if kind == "nan":
        return json.dumps({**base, "omega": float("nan")}).encode()  # python writes NaN
    if kind == "bool":
        return json.dumps({**base, "omega": True}).encode()
    if kind == "negative":
        return json.dumps({**base, "omega": -1.0}).encode()
    if kind == "above_max":
        return json.dumps({**base, "omega": 1e6}).encode()
    if kind == "step":
        return json.dumps({**base, "omega": omega + 5.0 if omega < 10 else omega - 5.0}).encode()
    if kind == "stale":
        return json.dumps({**base, "tick": max(tick - 5, 0) if tick >= 5 else 0, "seq": 1}).encode() \
            if tick >= 5 else json.dumps({**base, "tick": -1}).encode()
    if kind == "unknown_field":
        return json.dumps({**base, "colour": "red"}).encode()
    if kind == "session":
        return json.dumps({**base, "session": session + "-other"}).encode()
    if kind == "missing":
        return json.dumps({k: v for k, v in base.items() if k != "tick"}).encode()
    if kind == "version":
        return json.dumps({**base, "v": 99}).encode()
    raise ValueError(kind)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--session", required=True)
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--id", default="tiny")
    ap.add_argument("--law", choices=("p", "fixed", "echo"), default="p")
    ap.add_argument("--gain", type=float, default=2.0)
    ap.add_argument("--omega", type=float, default=1.0)
    ap.add_argument("--omega-max", type=float, default=20.0)
    ap.add_argument("--max-step", type=float, default=1.0)
    ap.add_argument("--setpoint", type=float, default=None)
    ap.add_argument("--bad", action="store_true")
    ap.add_argument("--max-s", type=float, default=120.0)
    a = ap.parse_args(argv)

    done = threading.Event()
    conf = zenoh.Config.from_json5(zenoh_config_json5(connect=a.connect, listen=a.listen))
    z = zenoh.open(conf)
    cmd_pub = z.declare_publisher(wire.actuator_key(a.session), encoding=zenoh.Encoding(wire.ENCODING),
                                  congestion_control=zenoh.CongestionControl.BLOCK, express=True)
    state = {"seq": 0, "bad": 0}

    def on_sample(s):
        msg = wire.decode(s.payload.to_bytes(), wire.StressSample)
        sp = a.setpoint if a.setpoint is not None else msg.setpoint
        if a.law == "fixed":
            om = a.omega
        elif a.law == "echo":
            om = msg.omega
        else:
            err = 0.0 if msg.eta_r is None or not sp else (msg.eta_r - sp) / sp
            step = max(-a.max_step, min(a.max_step, a.gain * err))
            om = max(0.0, min(a.omega_max, msg.omega + step))
        if a.bad:
            kind = BAD_KINDS[state["bad"] % len(BAD_KINDS)]
            state["bad"] += 1
            cmd_pub.put(bad_payload(kind, a.session, msg.tick + 1, msg.omega, a.id))
        cmd = wire.ActuatorCommand(a.session, state["seq"], msg.tick + 1, om, None, a.id)
        state["seq"] += 1
        cmd_pub.put(wire.encode(cmd))

    def on_event(s):
        try:
            ev = wire.decode(s.payload.to_bytes(), wire.Event)
        except wire.WireError:
            return
        if ev.kind == "finished":
            done.set()

    subs = [z.declare_subscriber(wire.stress_key(a.session), on_sample),
            z.declare_subscriber(wire.events_key(a.session), on_event)]
    token = z.liveliness().declare_token(wire.controller_alive_key(a.session, a.id))
    print("tiny-controller ready", flush=True)
    done.wait(a.max_s)
    token.undeclare()
    for sub in subs:
        sub.undeclare()
    z.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
