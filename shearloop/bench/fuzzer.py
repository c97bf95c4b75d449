"""Hostile payloads for every key the shearloop processes subscribe to, and the fuzz harness.

:func:`payload` turns a valid message of a key into a hostile one with one to three mutations drawn
from ``rng`` (a :class:`random.Random`; the hypothesis suite passes its own, so its examples
shrink): bytes that are not UTF-8 or not JSON, a 5000-digit integer, NaN / Infinity tokens, lone
UTF-16 surrogates, strings up to 100 kB, deep nesting, a member named twice, unknown or missing
members, wrong types, wrong ``v`` / ``type`` / session, and *forged but well-formed* messages
(a command from a peer without a controller token, a command or sample for a far-future tick, a
``started`` event with ``interval = 0``, a ``finished`` event, a hand-over telemetry from a
stranger).

:func:`run` is the harness behind ``shearloop bench fuzz`` and ``tests/test_fuzz.py``: a real sim
server (surrogate scene, realtime) and a real controller host run as subprocesses on loopback; an
in-process peer floods one key at a time and watches what the server applies. Per key it reports
crashes (a process died), hijacks (a sample whose omega no command of the real controller asked
for, a fail-safe, the controller silenced: fewer than half the ticks answered after the flood),
and the RSS growth of both processes.
"""
from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from protocols import wire

__all__ = ["KEYS", "payload", "valid_message", "run", "KeyResult", "rss_mb"]

KEYS = ("actuator/ocs", "sim/stress", "events", "controller/telemetry", "controller/alive")
"""Keys fuzzed (after ``shearloop/<session>/``). The first four carry payloads; for
``controller/alive`` the flood declares liveliness tokens under ids that are not one key chunk
(nested, over-long), which every process must ignore (a *valid* id is a controller by definition:
the deployment's ACL decides who may declare one)."""

_TYPES = {"actuator/ocs": "ActuatorCommand", "sim/stress": "StressSample", "events": "Event",
          "controller/telemetry": "ControllerTelemetry"}


def valid_message(key: str, session: str, rng: random.Random) -> dict[str, Any]:
    """A well-formed wire object (``v``, ``type`` and fields) for ``key``."""
    t = rng.randrange(0, 50)
    if key == "actuator/ocs":
        return {"v": 1, "type": "ActuatorCommand", "session": session, "seq": t, "tick": t,
                "omega": rng.uniform(0, 20), "gamma0": None, "source": "intruder"}
    if key == "sim/stress":
        d = {"v": 1, "type": "StressSample", "session": session, "seq": t, "tick": t}
        for f in ("time", "strain_xy", "strain_zy", "rate_xy", "rate_zy", "sigma_xy", "sigma_zy", "sigma_xy_hydro",
                  "sigma_xy_contact", "eta_r", "pressure", "power", "omega", "gamma0", "dissipation_per_strain",
                  "contacts_per_particle"):
            d[f] = rng.uniform(0, 300)
        d["setpoint"] = 200.0
        return d
    if key == "events":
        return {"v": 1, "type": "Event", "session": session, "seq": t, "time": 0.1 * t,
                "kind": rng.choice(["started", "finished", "command_rejected", "info", "x"]), "message": "m",
                "detail": {"interval": 0.05, "omega_min": 0.0, "omega_max": 20.0, "max_step": 1.0}}
    if key == "controller/telemetry":
        return {"v": 1, "type": "ControllerTelemetry", "session": session, "seq": t, "tick": t, "time": 0.1 * t,
                "controller": "intruder", "setpoint": 200.0, "measurement": 210.0, "filtered": 205.0,
                "output": 3.0, "terms": {"handover": "yielded"}}
    raise ValueError(f"no payload key {key!r}")


_RAW = object()  # marks a pre-encoded JSON value text


def _hostile_value(rng: random.Random) -> Any:
    c = rng.randrange(16)
    if c == 0:
        return (_RAW, "9" * rng.choice([400, 4301, 5000]))
    if c == 1:
        return (_RAW, rng.choice(["NaN", "Infinity", "-Infinity"]))
    if c == 2:
        return "\ud800" if rng.random() < 0.5 else "x\udcffy"
    if c == 3:
        return "s" * rng.choice([129, 5000, 100_000])
    if c == 4:
        d = rng.choice([20, 200, 3000])
        return (_RAW, "[" * d + "]" * d)
    if c == 5:
        return rng.choice([True, False, None])
    if c == 6:
        return rng.choice([-1, -1e308, 2 ** 63, -(2 ** 64), 10 ** 30, 1e308, 1e-320])
    if c == 7:
        return [rng.random() for _ in range(rng.choice([0, 3, 300]))]
    if c == 8:
        return {str(i): i for i in range(rng.choice([0, 5, 300]))}
    if c == 9:
        return rng.choice(["", " ", "a/b", "*", "$x", "é", "\u0000"])
    if c == 10:
        return rng.choice([1e9, 10 ** 9, 2 ** 62])
    if c == 11:
        return (_RAW, "1e400")
    if c == 12:
        return rng.uniform(-1e6, 1e6)
    if c == 13:
        return rng.randrange(-5, 10 ** 6)
    if c == 14:
        return (_RAW, '"\\u0000\\ud800\\udc00"')
    return rng.choice([[], {}, "text", 0, 0.0])


def _encode(members: list[tuple[str, Any]]) -> bytes:
    parts = []
    for k, v in members:
        text = v[1] if isinstance(v, tuple) and len(v) == 2 and v[0] is _RAW else json.dumps(v)
        parts.append(f"{json.dumps(k)}:{text}")
    return ("{" + ",".join(parts) + "}").encode("utf-8", "surrogatepass")


def _forge(key: str, base: dict[str, Any], rng: random.Random) -> dict[str, Any]:
    """A well-formed but hostile message: the attacks of issue #12."""
    if not isinstance(base.get("tick"), int) or isinstance(base.get("tick"), bool):
        base = {**base, "tick": 0}
    if key == "actuator/ocs":
        c = rng.randrange(3)
        if c == 0:
            return {**base, "tick": rng.choice([10 ** 9, 2 ** 62]), "source": "intruder"}
        if c == 1:
            return {**base, "source": rng.choice(["intruder", "controller", "x" * 128])}
        return {**base, "tick": base["tick"] + rng.randrange(4, 1000)}
    if key == "sim/stress":
        return {**base, "tick": rng.choice([10 ** 9, 2 ** 62, base["tick"] + 50])}
    if key == "events":
        c = rng.randrange(3)
        if c == 0:
            return {**base, "kind": "started", "detail": {"interval": rng.choice([0, -1, 1e-320]), "omega_min": 0,
                                                          "omega_max": rng.choice([0, -5, 1e308]), "max_step": 0}}
        if c == 1:
            return {**base, "kind": "finished"}
        return {**base, "kind": "started", "detail": {"interval": "x", "omega_min": True}}
    return {**base, "controller": rng.choice(["intruder", "real"]), "terms": {"handover": "yielded"}}


def payload(key: str, session: str, rng: random.Random) -> bytes:
    """One hostile payload for ``key`` (see the module docstring)."""
    c = rng.randrange(20)
    if c == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(0, 64)))
    if c == 1:
        return b"\xff\xfe" + b'{"v":1}'
    base = valid_message(key, session, rng)
    if c in (2, 3, 4):
        return _encode(list(_forge(key, base, rng).items()))
    members = list(base.items())
    for _ in range(rng.randrange(1, 4)):
        m = rng.randrange(9)
        if m == 0 and members:
            members.pop(rng.randrange(len(members)))
        elif m == 1:
            members.append((rng.choice(["colour", "\ud800", "k" * 1000, "v", "type"]), _hostile_value(rng)))
        elif m == 2 and members:
            i = rng.randrange(len(members))
            members[i] = (members[i][0], _hostile_value(rng))
        elif m == 3 and members:
            k, _ = rng.choice(members)
            members.insert(rng.randrange(len(members) + 1), (k, _hostile_value(rng)))  # a member twice
        elif m == 4:
            members = [(k, rng.choice([2, 0, "1", None]) if k == "v" else v) for k, v in members]
        elif m == 5:
            members = [(k, rng.choice(list(wire.MESSAGES) + ["Nope", ""]) if k == "type" else v) for k, v in members]
        elif m == 6:
            members = [(k, rng.choice(["other", "", "a/b", "s" * 200]) if k == "session" else v) for k, v in members]
        elif m == 7:
            members = list(_forge(key, dict(members), rng).items()) if "type" in dict(members) else members
        else:
            data = _encode(members)
            return data[: rng.randrange(len(data))] if data else data  # truncated JSON
    data = _encode(members)
    if rng.random() < 0.05:
        data = bytearray(data)
        for _ in range(rng.randrange(1, 4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        data = bytes(data)
    return data


# ---------------------------------------------------------------------------------------------
# harness
# ---------------------------------------------------------------------------------------------

def rss_mb(pid: int) -> float:
    """Resident set size of process ``pid`` in MB (Linux ``/proc``), NaN if unreadable."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


@dataclass
class KeyResult:
    """What one key's flood did (see :func:`run`)."""

    key: str
    sent: int = 0
    seconds: float = 0.0
    crashes: list[str] = field(default_factory=list)
    foreign_omegas: int = 0        # samples whose omega no real command asked for
    failsafe: int = 0              # failsafe_entered events during / after the flood
    answered: float = 1.0          # share of the ticks after the flood the real controller answered
    server_rss: tuple[float, ...] = (0.0, 0.0, 0.0)  # MB: before, half-way, after the flood
    host_rss: tuple[float, ...] = (0.0, 0.0, 0.0)

    @property
    def hijacks(self) -> int:
        return self.foreign_omegas + self.failsafe + (1 if self.answered < 0.5 else 0)


ROOT = Path(__file__).resolve().parent.parent
PID = ["--plugin", "pid", "--param", "kp=0.0077", "--param", "ki=0.0315", "--param", "filter_strain=0.0487",
       "--param", "rate_limit=19.8"]


class _Observer:
    """In-process Zenoh peer: floods keys, records samples, the real controller's commands, events."""

    def __init__(self, session: str, ep: str, host_id: str):
        import zenoh

        from protocols.zenoh_config import zenoh_config_json5

        self.z, self.sid, self.host_id = zenoh, session, host_id
        self.s = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(connect=[ep])))
        self.lock = threading.Lock()
        self.samples: list[tuple[int, float]] = []
        self.real_omegas: set[float] = set()
        self.real_ticks: set[int] = set()
        self.failsafe = 0
        self.own: set[bytes] = set()  # forged samples we sent (our subscriber sees them too)
        self.subs = [self.s.declare_subscriber(wire.stress_key(session), self._on_sample),
                     self.s.declare_subscriber(wire.actuator_key(session), self._on_command),
                     self.s.declare_subscriber(wire.events_key(session), self._on_event)]
        enc = zenoh.Encoding(wire.ENCODING)
        self.pubs = {k: self.s.declare_publisher(wire.key(session, k), encoding=enc,
                                                 congestion_control=zenoh.CongestionControl.BLOCK)
                     for k in _TYPES}

    def _on_sample(self, s: Any) -> None:
        b = s.payload.to_bytes()
        try:
            m = wire.decode(b, wire.StressSample)
        except wire.WireError:
            return  # our own flood on this key
        if b in self.own:
            return
        with self.lock:
            self.samples.append((m.tick, m.omega))

    def _on_command(self, s: Any) -> None:
        try:
            c = wire.decode(s.payload.to_bytes(), wire.ActuatorCommand)
        except wire.WireError:
            return
        if c.source == self.host_id:
            with self.lock:
                self.real_omegas.add(c.omega)
                self.real_ticks.add(c.tick)

    def _on_event(self, s: Any) -> None:
        try:
            e = wire.decode(s.payload.to_bytes(), wire.Event)
        except wire.WireError:
            return
        if e.kind == "failsafe_entered":
            with self.lock:
                self.failsafe += 1

    def n_samples(self) -> int:
        with self.lock:
            return len(self.samples)

    def wait_samples(self, n: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.n_samples() >= n:
                return True
            time.sleep(0.05)
        return False

    def flood(self, key: str, items: Iterable[bytes] | None, n: int, rng: random.Random,
              min_s: float = 0.0, at_half: Callable[[], None] = lambda: None) -> int:
        """Send ``n`` hostile messages on ``key`` (repeating until ``min_s`` seconds have passed);
        ``at_half()`` is called once half-way (by messages, or by time when ``min_s`` rules)."""
        t0, sent, half = time.monotonic(), 0, False
        items = list(items) if items is not None else None
        while True:
            if items is None and min_s > 0:
                sent += self._flood(key, None, max(1, n // 20), rng)
            else:
                sent += self._flood(key, items, n, rng)
            done = items is not None or (time.monotonic() - t0 >= min_s and sent >= n)
            if not half and (done or (min_s > 0 and time.monotonic() - t0 >= min_s / 2)):
                half = True
                at_half()
            if done:
                return sent

    def _flood(self, key: str, items: Iterable[bytes] | None, n: int, rng: random.Random) -> int:
        sent = 0
        if key == "controller/alive":
            tokens = []
            for i in range(n):
                cid = rng.choice([f"x{i}/y", f"{i}/" + "z" * 3, "a" * 129 + str(i)])
                try:
                    tokens.append(self.s.liveliness().declare_token(wire.key(self.sid, "controller/alive", cid)))
                except Exception:  # noqa: BLE001 - zenoh refuses the key: nothing declared
                    pass
                if len(tokens) > 50:
                    tokens.pop(0).undeclare()
                sent += 1
            for t in tokens:
                t.undeclare()
            return sent
        pub = self.pubs[key]
        for data in items if items is not None else (payload(key, self.sid, rng) for _ in range(n)):
            if key == "sim/stress":
                with self.lock:
                    self.own.add(bytes(data))
            pub.put(data)
            sent += 1
        return sent

    def close(self) -> None:
        for x in (*self.subs, *self.pubs.values()):
            try:
                x.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self.s.close()


def _spawn(argv: list[str], log: Path) -> subprocess.Popen:
    f = open(log, "wb")
    try:
        return subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    finally:
        f.close()


def run(n_per_key: int, *, keys: Iterable[str] = KEYS, seed: int = 0, workdir: Path, min_s: float = 0.0,
        payloads: Callable[[str], Iterable[bytes]] | None = None, settle_s: float = 1.5,
        log: Callable[[str], None] = lambda s: None) -> list[KeyResult]:
    """Flood each key with ``n_per_key`` hostile payloads against a real server and controller host.

    ``payloads(key)``, if given, supplies the payloads instead of :func:`payload` (the hypothesis
    suite passes its examples); else the flood repeats until it has lasted ``min_s`` seconds. Processes log to ``workdir``. Returns one :class:`KeyResult` per key.
    """
    from protocols.zenoh_config import loopback_endpoint

    session, host_id = "fuzz", "real-pid"
    ep = loopback_endpoint()
    py = sys.executable
    srv = _spawn([py, "-m", "sim_server.command", "--scene", "extruder-surrogate", "--session", session,
                  "--listen", ep, "--mode", "realtime", "--rtf", "0.1", "--duration", "100000",
                  "--wait-controller", "60", "--quiet"], workdir / "fuzz-server.log")
    host = obs = None
    results: list[KeyResult] = []
    rng = random.Random(seed)
    try:
        obs = _Observer(session, ep, host_id)
        host = _spawn([py, "-m", "controller.command", "controller", "--session", session, "--connect", ep,
                       "--id", host_id, "--quiet", *PID], workdir / "fuzz-host.log")
        if not obs.wait_samples(20, 60):
            raise RuntimeError(f"the fuzz session did not start (see {workdir})")
        for key in keys:  # warm-up: the first messages of each kind allocate (imports, caches, queues)
            obs.flood(key, None, 50, random.Random(seed + 1))
        obs.wait_samples(obs.n_samples() + 10, 10)
        for key in keys:
            r = KeyResult(key)
            rss = {"s": [rss_mb(srv.pid)], "h": [rss_mb(host.pid)]}

            def half() -> None:
                rss["s"].append(rss_mb(srv.pid))
                rss["h"].append(rss_mb(host.pid))

            fs0 = obs.failsafe
            t0 = time.monotonic()
            r.sent = obs.flood(key, payloads(key) if payloads else None, n_per_key, rng, min_s, half)
            r.seconds = time.monotonic() - t0
            n0 = obs.n_samples()
            obs.wait_samples(n0 + int(settle_s * 20), settle_s + 5)
            with obs.lock:
                after = [t for t, _ in obs.samples[n0:]]
                real = set(obs.real_omegas)
                r.foreign_omegas = sum(1 for _, w in obs.samples[20:] if w not in real)
                answered = sum(1 for t in after if t + 1 in obs.real_ticks)
            r.answered = answered / max(len(after), 1) if after else 0.0
            r.failsafe = obs.failsafe - fs0
            for name, p in (("sim-server", srv), ("controller", host)):
                if p.poll() is not None:
                    r.crashes.append(f"{name} exited {p.returncode}")
            r.server_rss = (*rss["s"], rss_mb(srv.pid))
            r.host_rss = (*rss["h"], rss_mb(host.pid))
            log(f"{key}: {r.sent} messages in {r.seconds:.1f} s, crashes {len(r.crashes)}, hijacks {r.hijacks}")
            results.append(r)
            if r.crashes:
                break
    finally:
        if obs is not None:
            obs.close()
        from shearloop.procs import stop_processes

        stop_processes((host, srv))
    return results


def table(results: list[KeyResult]) -> str:
    """The bench's text table."""
    head = ("key", "messages", "msg/s", "crashes", "hijacks", "answered", "server RSS MB (0, 1/2, end)",
            "host RSS MB (0, 1/2, end)")
    rows = [head]
    for r in results:
        rows.append((r.key, str(r.sent), f"{r.sent / max(r.seconds, 1e-9):.0f}", str(len(r.crashes)),
                     str(r.hijacks), f"{100 * r.answered:.0f} %",
                     " -> ".join(f"{x:.1f}" for x in r.server_rss), " -> ".join(f"{x:.1f}" for x in r.host_rss)))
    w = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(row)) for row in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(lines)
