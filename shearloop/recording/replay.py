"""``shearloop replay``: republish a recorded session, convert it to ``.rrd``, or re-drive a controller.

::

    shearloop replay FILE.mcap [--rate R | --max] [--start S] [--end S] [--keys PATTERN ...] [--loop]
                     [--session NEWID] [--connect EP ...] [--listen EP ...] [--wait S]
    shearloop replay FILE.mcap --to-rrd FILE.rrd [--start S] [--end S] [--keys PATTERN ...]
    shearloop replay FILE.mcap --drive-controller NAME [--param k=v ...] [--csv FILE.csv]

* Republishing: each message goes out on its recorded key with its recorded Zenoh encoding and
  the *same payload bytes*, spaced by the recorded receive times divided by ``--rate`` (default
  1; ``--max``: no waiting). ``--start`` / ``--end`` are seconds from the first recorded message.
  ``--keys`` takes Zenoh key expressions, either full (``shearloop/ID/sim/*``) or relative to the
  session (``sim/stress``, ``controller/**``); repeat it for several. ``--session NEWID`` moves
  the keys to ``shearloop/NEWID/...`` and rewrites the ``session`` member of each payload
  (re-encoded canonically, as :func:`protocols.wire.encode` writes it). Before the first message
  the replayer waits up to ``--wait`` s (default 10) for a subscriber to match.
* ``--to-rrd``: the same logging functions as the live viewer (:mod:`shearloop.viewer.live`), no Zenoh.
* ``--drive-controller``: the recorded StressSamples are fed, in order, to the plugin
  (``controller.registry.load(NAME, params)``); the CSV has one row per sample:
  ``tick,recorded_omega,plugin_omega,eta_r,setpoint`` (``recorded_omega``: the recorded command for
  tick + 1, empty if none). Default CSV path: ``FILE-NAME.csv`` beside the recording.

A file that is not MCAP or is corrupt is an error (one line, exit 2); a truncated file (recorder
killed) is replayed up to its last complete chunk, with one warning line.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

from protocols import wire

from protocols.peer_cli import add_zenoh_arguments, check_peer_arguments, error, run_alone

from .recorder import RecordedMessage, Recording, RecordingError, read_recording

__all__ = ["select", "rewrite_session", "publish", "to_rrd", "drive_controller", "register"]


class _Usage(Exception):
    pass


def _matcher(patterns: Sequence[str], session_of: str | None):
    if not patterns:
        return lambda k: True
    import zenoh

    exprs = []
    for p in patterns:
        full = p if p.startswith(wire.PREFIX + "/") else (f"{wire.PREFIX}/{session_of}/{p}" if session_of else p)
        try:
            exprs.append(zenoh.KeyExpr(full))
        except Exception as e:  # noqa: BLE001 - zenoh raises ZError
            raise _Usage(f"bad key pattern {p!r}: {e}") from None
    cache: dict[str, bool] = {}

    def match(k: str) -> bool:
        r = cache.get(k)
        if r is None:
            ke = zenoh.KeyExpr(k)
            r = cache[k] = any(e.intersects(ke) for e in exprs)
        return r

    return match


def _session_of(rec: Recording) -> str | None:
    s = rec.metadata.get("shearloop", {}).get("session")
    if s:
        return s
    for m in rec.messages:
        parts = m.key.split("/")
        if len(parts) > 2 and parts[0] == wire.PREFIX:
            return parts[1]
    return None


def select(rec: Recording, *, start: float | None = None, end: float | None = None,
           keys: Sequence[str] = ()) -> list[RecordedMessage]:
    """Messages of ``rec`` within ``[start, end]`` s of the first message and matching ``keys``."""
    if not rec.messages:
        return []
    t0 = rec.messages[0].log_time
    match = _matcher(keys, _session_of(rec))
    out = []
    for m in rec.messages:
        t = (m.log_time - t0) / 1e9
        if start is not None and t < start:
            continue
        if end is not None and t > end:
            continue
        if match(m.key):
            out.append(m)
    return out


def rewrite_session(m: RecordedMessage, old: str, new: str) -> tuple[str, bytes]:
    """Key and payload of ``m`` moved from session ``old`` to ``new``."""
    prefix = f"{wire.PREFIX}/{old}/"
    key = f"{wire.PREFIX}/{new}/{m.key[len(prefix):]}" if m.key.startswith(prefix) else m.key
    payload = m.payload
    if m.type is not None:
        try:
            obj = json.loads(payload)
            if isinstance(obj, dict) and obj.get("session") == old:
                obj["session"] = new
                payload = json.dumps(obj, separators=(",", ":"), allow_nan=False, ensure_ascii=False).encode()
        except Exception:  # noqa: BLE001 - hostile bytes (deep nesting, long integers, surrogates): as recorded
            pass
    return key, payload


def publish(msgs: list[RecordedMessage], *, rate: float | None = 1.0, loop: bool = False,
            new_session: str | None = None, old_session: str | None = None, connect: Sequence[str] = (),
            listen: Sequence[str] = (), zenoh_config: str | None = None, wait_s: float = 10.0,
            stop: threading.Event | None = None) -> int:
    """Republish ``msgs`` on Zenoh (``rate`` None: as fast as possible). Returns the number sent."""
    import zenoh

    from protocols.zenoh_config import zenoh_config_json5

    stop = stop or threading.Event()
    from protocols.zenoh_config import open_session

    z = open_session(zenoh_config_json5(connect=connect, listen=listen, config_file=zenoh_config), listen, connect)
    sent = 0
    try:
        items = []
        for m in msgs:
            key, payload = rewrite_session(m, old_session, new_session) if new_session and old_session \
                else (m.key, m.payload)
            items.append((key, payload, m.encoding, m.log_time))
        pubs: dict[tuple[str, str], Any] = {}
        bad: set[tuple[str, str]] = set()
        for key, _, enc, _ in items:
            if (key, enc) not in pubs and (key, enc) not in bad:
                try:
                    pubs[(key, enc)] = z.declare_publisher(key, encoding=zenoh.Encoding(enc),
                                                           congestion_control=zenoh.CongestionControl.BLOCK)
                except Exception:  # noqa: BLE001 - a crafted file's key zenoh refuses: skipped, said once
                    bad.add((key, enc))
                    print(f"shearloop: warning: replay: skipping messages on key {wire.safe_text(key, 80)!r} "
                          "(not a valid Zenoh key expression)", file=sys.stderr)
        items = [it for it in items if (it[0], it[2]) in pubs]
        deadline = time.monotonic() + wait_s
        while pubs and time.monotonic() < deadline and not stop.is_set():
            if any(p.matching_status.matching for p in pubs.values()):
                time.sleep(0.3)  # let the other keys' routes settle too
                break
            time.sleep(0.05)
        while not stop.is_set():
            wall0 = time.monotonic()
            t0 = items[0][3] if items else 0
            for key, payload, enc, lt in items:
                if stop.is_set():
                    break
                if rate:
                    due = wall0 + (lt - t0) / 1e9 / rate
                    while not stop.is_set():
                        left = due - time.monotonic()
                        if left <= 0:
                            break
                        stop.wait(min(left, 0.1))
                pubs[(key, enc)].put(payload)
                sent += 1
            if not loop:
                break
        time.sleep(0.3)  # let the last messages leave
        for p in pubs.values():
            p.undeclare()
    finally:
        z.close()
    return sent


def to_rrd(msgs: Iterable[RecordedMessage], out: str | Path, recording_id: str | None = None) -> dict[str, int]:
    """Log ``msgs`` into an ``.rrd`` file with the viewer's functions; returns counts per message type."""
    from shearloop.viewer.live import blueprint, log_message, new_recording

    rec = new_recording(recording_id)
    rec.save(str(out), default_blueprint=blueprint())
    counts: dict[str, int] = {}
    for m in msgs:
        if m.type is None:
            continue
        try:
            msg = wire.decode(m.payload)
            logged = log_message(rec, msg)
        except Exception:  # noqa: BLE001 - a payload that does not decode or log is skipped, counted
            counts["skipped"] = counts.get("skipped", 0) + 1
            continue
        if logged:
            counts[msg.TYPE] = counts.get(msg.TYPE, 0) + 1
    rec.flush()
    rec.disconnect()
    return counts


def drive_controller(msgs: Iterable[RecordedMessage], name: str, params: dict[str, Any], csv_path: str | Path
                     ) -> int:
    """Feed the recorded samples to plugin ``name``; write the CSV; returns the number of rows."""
    from controller import registry
    from controller.host import measurement_from_sample

    plugin = registry.load(name, params)
    samples: list[wire.StressSample] = []
    recorded: dict[int, float] = {}
    for m in msgs:
        if m.type == "StressSample":
            try:
                samples.append(wire.decode(m.payload, wire.StressSample))
            except wire.WireError:
                pass
        elif m.type == "ActuatorCommand":
            try:
                c = wire.decode(m.payload, wire.ActuatorCommand)
            except wire.WireError:
                continue
            recorded.setdefault(c.tick, c.omega)  # the first one for a tick is the one applied in lockstep
    rows = 0
    prev = None
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tick", "recorded_omega", "plugin_omega", "eta_r", "setpoint"])
        for i, s in enumerate(samples):
            if prev is not None and s.tick <= prev.tick:
                prev = None  # a new run on the same session
            if prev is None:
                plugin.load_state({"omega": s.omega})
            act = plugin.step(measurement_from_sample(s, prev))
            rec = recorded.get(s.tick + 1)
            w.writerow([s.tick, "" if rec is None else repr(rec), repr(float(act.omega)),
                        "" if s.eta_r is None else repr(s.eta_r), "" if s.setpoint is None else repr(s.setpoint)])
            prev = s
            rows += 1
    return rows


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``replay`` to an argparse subparsers object."""
    p = subparsers.add_parser("replay", help="republish a recorded session, or convert / re-drive it offline",
                              description="Replay an MCAP recording onto Zenoh with its original timing, convert it "
                                          "to a Rerun .rrd, or feed its samples to a controller plugin offline.")
    p.add_argument("file", metavar="FILE.mcap")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1: recorded timing)")
    speed.add_argument("--max", action="store_true", help="as fast as possible")
    p.add_argument("--start", type=float, metavar="S", help="start at S seconds from the first message")
    p.add_argument("--end", type=float, metavar="S", help="end at S seconds from the first message")
    p.add_argument("--keys", action="append", default=[], metavar="PATTERN",
                   help="only keys matching this Zenoh key expression (full, or relative to the session)")
    p.add_argument("--loop", action="store_true", help="start over at the end, until interrupted")
    p.add_argument("--session", metavar="NEWID", help="republish under another session id")
    add_zenoh_arguments(p)
    p.add_argument("--wait", type=float, default=10.0, metavar="S",
                   help="seconds to wait for a subscriber before publishing (default 10)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--to-rrd", metavar="FILE.rrd", help="convert to a Rerun recording (no Zenoh)")
    mode.add_argument("--drive-controller", metavar="NAME", help="feed the samples to a controller plugin offline")
    p.add_argument("--param", action="append", default=[], metavar="K=V", help="plugin parameter (repeatable)")
    p.add_argument("--csv", metavar="FILE.csv", help="output of --drive-controller (default FILE-NAME.csv)")
    p.set_defaults(func=_cli)
    return p


def _params(items: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or not k.strip():
            raise _Usage(f"--param {it!r}: expected KEY=VALUE")
        try:
            out[k.strip()] = json.loads(v)
        except ValueError:
            out[k.strip()] = v
    return out


def _cli(args: argparse.Namespace) -> int:
    try:
        if not args.max and not (args.rate > 0 and math.isfinite(args.rate)):
            raise _Usage("--rate must be > 0")
        if args.start is not None and args.end is not None and args.end < args.start:
            raise _Usage("--end is before --start")
        check_peer_arguments(args.session, [*args.connect, *args.listen])
        params = _params(args.param)
        try:
            rec = read_recording(args.file)
        except RecordingError as e:
            raise _Usage(str(e)) from None
        if not rec.complete:
            print(f"shearloop: warning: {args.file}: {rec.truncated_reason}; using the {len(rec.messages)} "
                  "messages of its complete chunks", file=sys.stderr)
        msgs = select(rec, start=args.start, end=args.end, keys=args.keys)
    except (_Usage, ValueError) as e:
        return error(f"replay: {e}")
    if args.to_rrd:
        out = Path(args.to_rrd)
        if not out.resolve().parent.is_dir():
            return error(f"replay: output folder of {args.to_rrd!r} does not exist")
        counts = to_rrd(msgs, out)
        print(f"wrote {out}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items())), file=sys.stderr)
        return 0
    if args.drive_controller:
        out = Path(args.csv) if args.csv else Path(args.file).with_name(
            f"{Path(args.file).stem}-{args.drive_controller}.csv")
        try:
            n = drive_controller(msgs, args.drive_controller, params, out)
        except (LookupError, ValueError, RuntimeError) as e:
            return error(f"replay: {str(e).splitlines()[0]}")
        except OSError as e:
            return error(f"replay: cannot write {str(out)!r}: {e.strerror or e}")
        print(f"wrote {out}: {n} samples driven through {args.drive_controller!r}", file=sys.stderr)
        return 0
    if not msgs:
        return error("replay: no message to replay (check --start/--end/--keys)")
    stop = threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        n = publish(msgs, rate=None if args.max else args.rate, loop=args.loop, new_session=args.session,
                    old_session=_session_of(rec), connect=args.connect, listen=args.listen,
                    zenoh_config=args.zenoh_config, wait_s=args.wait, stop=stop)
    except ValueError as e:
        return error(f"replay: {e}")
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    print(f"replayed {n} messages", file=sys.stderr)
    return 130 if stop.is_set() else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``shearloop replay ...`` alone (``argv``: its arguments)."""
    return run_alone(register, "replay", argv)


if __name__ == "__main__":  # python -m shearloop.recording.replay ...
    sys.exit(main())
