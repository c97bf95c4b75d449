"""``shearloop record``: write every message of a session to an MCAP file.

::

    shearloop record --session ID --out FILE.mcap [--connect EP ...] [--listen EP ...]
                     [--duration S] [--until-finished] [--chunk-size BYTES]

The recorder subscribes to ``shearloop/<ID>/**`` and writes each sample it receives as one MCAP
message:

* channel topic = the Zenoh key (``shearloop/<ID>/sim/stress`` ...); one channel per (key, Zenoh
  encoding, message type); channel ``message_encoding`` = ``"json"`` for wire messages (schema:
  a JSON Schema named after the message type, ``encoding = "jsonschema"``, one per type), and
  channel metadata ``{"zenoh_encoding": "application/json", "type": "StressSample", ...}``;
  a payload that is not a wire message (e.g. a malformed command) is kept too, on a channel with
  no schema and ``message_encoding = "octet-stream"``;
* ``log_time`` = receive time (``time.time_ns()``), ``publish_time`` = the message's simulation
  time ``time`` * 1e9 when it has one (else the receive time), ``sequence`` = receive counter;
* the payload bytes, unchanged.

Crash safety: chunks are small (``--chunk-size``, default 16 KiB, uncompressed ... zstd), each
finished chunk is written to the OS at once, and a chunk in progress is closed at least every
``--flush-s`` seconds (default 0.5). A recorder killed with SIGKILL therefore leaves a file that
:func:`read_recording` (summary-less, sequential) opens and that holds every message but those of
the chunk in progress. SIGINT / SIGTERM / ``--duration`` / ``--until-finished`` end the recording
cleanly (summary and footer written). Exit codes: 0 done, 2 bad input, 1 internal error.

Hook for ``shearloop run``: :func:`start_recorder_process`.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence, Union, get_args, get_origin

from protocols import wire
from protocols.status_query import status_replies

from protocols.peer_cli import add_zenoh_arguments, check_peer_arguments, error, run_alone

__all__ = [
    "Recorder",
    "RecordingError",
    "RecordedMessage",
    "Recording",
    "read_recording",
    "iter_recording",
    "json_schema",
    "start_recorder_process",
    "register",
    "main",
]

DEFAULT_CHUNK = 16 * 1024
#: --until-finished: longest wait (s) after 'finished' for the controller's answer to the last sample
ANSWER_WAIT_S = 3.0
PROFILE = "shearloop"
RAW_ENCODING = "octet-stream"


class RecordingError(Exception):
    """The MCAP file cannot be read (not MCAP, corrupt, empty); the message is one line."""


# ---------------------------------------------------------------------------------------------
# schemas
# ---------------------------------------------------------------------------------------------

def _json_type(hint: Any) -> dict:
    origin = get_origin(hint)
    if origin is Union:
        args = [a for a in get_args(hint) if a is not type(None)]
        inner = _json_type(args[0])
        t = inner.get("type")
        return {**inner, "type": [t, "null"]} if isinstance(t, str) else inner
    if hint is float:
        return {"type": "number"}
    if hint is int:
        return {"type": "integer"}
    if hint is bool:
        return {"type": "boolean"}
    if hint is str:
        return {"type": "string"}
    if hint is dict or origin is dict:
        return {"type": "object"}
    if origin is list:
        (item,) = get_args(hint)
        return {"type": "array", "items": _json_type(item)}
    return {}


def json_schema(type_name: str) -> bytes:
    """JSON Schema (draft 2020-12) of wire message ``type_name`` (from its dataclass)."""
    from typing import get_type_hints

    cls = wire.MESSAGES[type_name]
    hints = get_type_hints(cls)
    props: dict[str, Any] = {"v": {"const": wire.SCHEMA_VERSION}, "type": {"const": type_name}}
    required = ["v", "type"]
    for f in dataclasses.fields(cls):
        props[f.name] = _json_type(hints[f.name])
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:  # type: ignore[misc]
            required.append(f.name)
    return json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": type_name,
                       "type": "object", "properties": props, "required": required,
                       "additionalProperties": False}, separators=(",", ":")).encode()


def _peek(payload: bytes) -> tuple[str | None, float | None]:
    """(message type, simulation time) of a payload, (None, None) if it is not a wire object."""
    try:
        obj = json.loads(payload)
        if not isinstance(obj, dict) or obj.get("v") != wire.SCHEMA_VERSION \
                or not isinstance(obj.get("type"), str) or obj["type"] not in wire.MESSAGES:
            return None, None
        t = obj.get("time")
        return obj["type"], (float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None)
    except Exception:  # noqa: BLE001 - hostile bytes (deep nesting, long integers, ...): not a wire object
        return None, None


# ---------------------------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------------------------

class _FlushingStream:
    """Write-through file: every write (the writer writes whole chunks) reaches the OS at once."""

    def __init__(self, f):
        self._f = f

    def write(self, data) -> int:
        n = self._f.write(data)
        self._f.flush()
        return n

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


MAX_CHANNELS = 1024
"""Distinct (key, encoding, type) channels one recording holds; samples on further ones are dropped
and counted (``Recorder.dropped``): a peer flooding random keys cannot grow the file's index
without bound."""


class Recorder:
    """Thread-safe MCAP writer of Zenoh samples (see the module docstring).

    ``write(key, payload, encoding)`` from any thread; :meth:`close` writes the summary and footer.
    """

    def __init__(self, path: str | Path, session: str | None = None, *, chunk_size: int = DEFAULT_CHUNK,
                 flush_s: float = 0.5, compression: str = "zstd"):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.session = session
        self._f = open(self.path, "wb")
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self._w = Writer(_FlushingStream(self._f), chunk_size=chunk_size, compression=comp)
        self._w.start(profile=PROFILE, library="shearloop-recorder")
        if session is not None:
            self._w.add_metadata("shearloop", {"session": session, "schema_version": str(wire.SCHEMA_VERSION)})
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple, int] = {}
        self.dropped = 0  # samples on keys beyond MAX_CHANNELS (a key flood), not recorded
        self._seq = 0
        self._dirty = False
        self._closed = False
        self.count = 0
        self._flush_s = flush_s
        self._stop = threading.Event()
        self._flusher = None
        if flush_s and flush_s > 0:
            self._flusher = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
            self._flusher.start()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self._flush_s):
            with self._lock:
                if self._dirty and not self._closed:
                    self._w.flush()  # closes the chunk in progress, writes it out
                    self._dirty = False

    def _channel(self, key: str, encoding: str, mtype: str | None) -> int:
        ck = (key, encoding, mtype)
        cid = self._channels.get(ck)
        if cid is None:
            meta = {"zenoh_encoding": encoding}
            if mtype is not None:
                sid = self._schemas.get(mtype)
                if sid is None:
                    sid = self._w.register_schema(mtype, "jsonschema", json_schema(mtype))
                    self._schemas[mtype] = sid
                meta.update(type=mtype, publish_time="simulation time * 1e9 (1/rate_ref units), else receive time")
                cid = self._w.register_channel(key, "json", sid, meta)
            else:
                cid = self._w.register_channel(key, RAW_ENCODING, 0, meta)
            self._channels[ck] = cid
        return cid

    def write(self, key: str, payload: bytes, encoding: str = wire.ENCODING, log_time_ns: int | None = None) -> None:
        """Record one sample (``log_time_ns`` defaults to now)."""
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        mtype, sim_time = _peek(payload)
        publish = int(round(sim_time * 1e9)) if sim_time is not None and 0 <= sim_time < 1.8e10 else log_time
        with self._lock:
            if self._closed:
                return
            ck = (str(key), str(encoding), mtype)
            if ck not in self._channels and len(self._channels) >= MAX_CHANNELS:
                self.dropped += 1
                return
            cid = self._channel(*ck)
            self._w.add_message(cid, log_time=log_time, data=bytes(payload), publish_time=publish,
                                sequence=self._seq & 0xFFFFFFFF)
            self._seq += 1
            self.count += 1
            self._dirty = True

    def close(self) -> None:
        """Finish the file (summary, footer) and close it; idempotent."""
        self._stop.set()
        if self._flusher is not None:
            self._flusher.join(2.0)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._w.finish()
            self._f.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# reader (sequential, summary-less: works on a file whose writer was killed)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RecordedMessage:
    """One recorded sample."""

    key: str
    payload: bytes
    encoding: str  # Zenoh encoding
    type: str | None  # wire message type, None for a non-wire payload
    log_time: int  # ns, receive time
    publish_time: int
    sequence: int


@dataclass
class Recording:
    """Every message of a file in recorded order, and whether the file ended cleanly."""

    path: Path
    messages: list[RecordedMessage] = field(default_factory=list)
    complete: bool = False  # footer present (recorder stopped cleanly)
    truncated_reason: str = ""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        if not self.messages:
            return 0.0
        return (self.messages[-1].log_time - self.messages[0].log_time) / 1e9


def iter_recording(path: str | Path, state: Recording | None = None) -> Iterator[RecordedMessage]:
    """Yield the messages of an MCAP file in recorded order, reading it sequentially.

    A file that ends early (no footer: the recorder was killed) yields every complete chunk and
    then stops, setting ``state.complete = False`` and ``state.truncated_reason``; a file that is
    not MCAP or is corrupt raises :class:`RecordingError` with a one-line message. Damage is told
    apart from truncation: a record that runs past the end of a file that still ends with the
    closing magic, or a complete file whose summary counts other messages than were read, is
    corrupt.
    """
    import struct

    from mcap.exceptions import EndOfFile, InvalidMagic, McapError
    from mcap.records import Channel, Footer, Message, Metadata, Schema, Statistics
    from mcap.stream_reader import StreamReader

    p = Path(path)
    try:
        f = open(p, "rb")
    except OSError as e:
        raise RecordingError(f"cannot open recording {str(p)!r}: {e.strerror or e}") from None
    st = state if state is not None else Recording(p)
    channels: dict[int, Channel] = {}
    schemas: dict[int, Schema] = {}
    read, counted = 0, None
    try:
        size = os.fstat(f.fileno()).st_size
        if size == 0:
            raise RecordingError(f"{p}: empty file, not an MCAP recording")
        reader = StreamReader(f, validate_crcs=True, record_size_limit=1 << 30)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    st.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        raise RecordingError(f"{p}: corrupt MCAP: message on unknown channel {rec.channel_id}")
                    sch = schemas.get(ch.schema_id)
                    mtype = ch.metadata.get("type") or (sch.name if sch is not None else None)
                    read += 1
                    yield RecordedMessage(ch.topic, bytes(rec.data), ch.metadata.get("zenoh_encoding", wire.ENCODING),
                                          mtype, rec.log_time, rec.publish_time, rec.sequence)
                elif isinstance(rec, Statistics):
                    counted = rec.message_count
                elif isinstance(rec, Footer):
                    st.complete = True
        except InvalidMagic:
            if f.tell() <= 8:
                raise RecordingError(f"{p}: not an MCAP file (bad magic)") from None
            # the closing magic after the footer is missing or wrong: the data is all there
            st.truncated_reason = "bad closing magic"
        except (EndOfFile, struct.error):
            if _ends_with_magic(f, size):
                raise RecordingError(f"{p}: corrupt MCAP: a record near byte {f.tell()} runs past the end "
                                     "although the file ends with the closing magic (damaged, not truncated)"
                                     ) from None
            st.complete = False
            st.truncated_reason = "file ends inside a record (recorder killed?)"
        except RecordingError:
            raise
        except (McapError, ValueError, OSError, MemoryError, Exception) as e:  # noqa: BLE001 zstd/lz4 errors too
            raise RecordingError(f"{p}: corrupt MCAP ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
                                 ) from None
        if st.complete and counted is not None and counted != read:
            raise RecordingError(f"{p}: corrupt MCAP: {read} messages read but its summary counts {counted} "
                                 "(a damaged record was skipped)")
        if not st.complete and not st.truncated_reason:
            if _ends_with_magic(f, size):
                raise RecordingError(f"{p}: corrupt MCAP: no footer record although the file ends with the "
                                     "closing magic (damaged, not truncated)")
            st.truncated_reason = "no footer (recorder killed?)"
    finally:
        f.close()


_MAGIC = b"\x89MCAP0\r\n"


def _ends_with_magic(f: Any, size: int) -> bool:
    """Whether the file's last bytes are the MCAP closing magic (its writer finished it)."""
    if size < 2 * len(_MAGIC):
        return False
    pos = f.tell()
    try:
        f.seek(size - len(_MAGIC))
        return f.read(len(_MAGIC)) == _MAGIC
    finally:
        f.seek(pos)


def read_recording(path: str | Path) -> Recording:
    """All messages of an MCAP file (see :func:`iter_recording`); raises RecordingError when it holds none
    and is not a complete file."""
    st = Recording(Path(path))
    st.messages = list(iter_recording(path, st))
    if not st.messages and not st.complete:
        raise RecordingError(f"{path}: truncated MCAP with no complete chunk ({st.truncated_reason})")
    return st


# ---------------------------------------------------------------------------------------------
# the recorder process
# ---------------------------------------------------------------------------------------------

def record(session: str, out: str | Path, *, connect: Sequence[str] = (), listen: Sequence[str] = (),
           duration_s: float | None = None, until_finished: bool = False, chunk_size: int = DEFAULT_CHUNK,
           flush_s: float = 0.5, zenoh_config: str | None = None, stop: threading.Event | None = None,
           ready=None, linger_s: float = ANSWER_WAIT_S) -> int:
    """Record ``shearloop/<session>/**`` until ``stop`` / duration / finished event; returns the count.

    ``until_finished``: stop once the server's ``finished`` event is in (and its status agrees) and
    a command answering the last stress sample has been recorded, or ``linger_s`` seconds after the
    event when no such answer comes (no controller, or a dead one).
    """
    import zenoh

    from protocols.zenoh_config import open_session, zenoh_config_json5

    stop = stop or threading.Event()
    finished_at: list[float] = []
    events_key, stress_key, actuator_key = (wire.events_key(session), wire.stress_key(session),
                                            wire.actuator_key(session))
    # the last stress sample's tick, and the latest command tick that could answer a sample seen
    # (at most one past it: a forged far-future command does not end the recording early)
    ticks = {stress_key: -1, actuator_key: -1}

    rec = Recorder(out, session, chunk_size=chunk_size, flush_s=flush_s)
    try:
        z = open_session(zenoh_config_json5(connect=connect, listen=listen, config_file=zenoh_config),
                         listen, connect)
    except Exception:
        rec.close()
        Path(out).unlink(missing_ok=True)  # nothing recorded: leave no empty file behind
        raise
    try:
        def on_sample(s) -> None:
            try:
                if s.kind != zenoh.SampleKind.PUT:
                    return
                k = str(s.key_expr)
                payload = s.payload.to_bytes()
                rec.write(k, payload, str(s.encoding))
                if not until_finished:
                    return
                if k == stress_key:
                    ticks[k] = max(ticks[k], _tick_of(payload))
                elif k == actuator_key:
                    tick = _tick_of(payload)
                    if tick <= ticks[stress_key] + 1:
                        ticks[k] = max(ticks[k], tick)
                elif not finished_at and k == events_key and b'"finished"' in payload:
                    try:
                        if wire.decode(payload, wire.Event).kind == "finished":
                            finished_at.append(time.monotonic())
                    except wire.WireError:
                        pass
            except Exception:  # noqa: BLE001 - never raise into a Zenoh thread; counted
                rec.dropped += 1

        sub = z.declare_subscriber(wire.session_glob(session), on_sample)
        if ready is not None:
            ready()
        t0 = time.monotonic()
        confirmed = False
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            if finished_at and not confirmed:
                confirmed = _finished_confirmed(z, session)
                if not confirmed:
                    finished_at.clear()  # a forged 'finished': the server's status says it still runs
            elif finished_at and (ticks[actuator_key] > ticks[stress_key] or now - finished_at[0] >= linger_s):
                break
            stop.wait(0.05)
        sub.undeclare()
    finally:
        try:
            z.close()
        finally:
            rec.close()
    return rec.count


def _tick_of(payload: bytes) -> int:
    """The integer ``tick`` of a JSON object payload, -1 when it has none (hostile bytes included)."""
    try:
        tick = json.loads(payload).get("tick")
    except Exception:  # noqa: BLE001 - not a JSON object, deep nesting, ...
        return -1
    return tick if isinstance(tick, int) and not isinstance(tick, bool) else -1


def _finished_confirmed(z: Any, session: str, timeout_s: float = 1.0) -> bool:
    """A ``finished`` event is believed unless a server's status reply says the run goes on."""
    try:
        replies = status_replies(z, session, timeout_s)
    except Exception:  # noqa: BLE001 - no server to ask
        return True
    return all(st.state in ("finished", "error") for st in replies)


def start_recorder_process(session: str, out_path: str | Path, connect_endpoints: Sequence[str], *,
                           until_finished: bool = True, ready_timeout_s: float = 15.0,
                           log_path: str | Path | None = None, extra: Sequence[str] = ()) -> subprocess.Popen:
    """Start ``shearloop record`` as a child process and return once it is subscribed.

    For ``shearloop run``: call it after the sim server listens and *before* the controller
    starts (the server waits for the controller's token before tick 0, so the recorder sees
    every message); it exits by itself after the ``finished`` event once the controller's answer
    to the last sample is recorded, at most ``ANSWER_WAIT_S`` after the event
    (``until_finished``); stop it early with ``proc.send_signal(SIGTERM)`` (the file is then
    finished cleanly) and always ``proc.wait()`` it in a ``finally``. Raises ``RuntimeError`` if
    it dies or is not ready within ``ready_timeout_s``.
    """
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "shearloop.recording.recorder", "--session", session, "--out", str(out_path), "--ready-line"]
    for ep in connect_endpoints:
        argv += ["--connect", ep]
    if until_finished:
        argv.append("--until-finished")
    argv += list(extra)
    log = open(log_path, "ab") if log_path else subprocess.DEVNULL
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(root), *filter(None, [os.environ.get("PYTHONPATH")])])}
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=log, env=env, start_new_session=True)
    if log is not subprocess.DEVNULL:
        log.close()
    deadline = time.monotonic() + ready_timeout_s
    import selectors

    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    try:
        while time.monotonic() < deadline:
            if sel.select(timeout=0.1):
                line = p.stdout.readline()
                if line.startswith(b"recorder ready"):
                    return p
                if not line and p.poll() is not None:
                    break
            elif p.poll() is not None:
                break
        p.kill()
        p.wait(5)
        raise RuntimeError(f"recorder for session {session!r} did not start (exit {p.returncode})")
    finally:
        sel.close()


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``record`` to an argparse subparsers object."""
    p = subparsers.add_parser("record", help="record a session to an MCAP file",
                              description="Subscribe to shearloop/<ID>/** and write every message to an MCAP "
                                          "file (crash-safe: a killed recorder loses at most the last chunk).")
    p.add_argument("--session", required=True, help="session id")
    p.add_argument("--out", required=True, metavar="FILE.mcap")
    add_zenoh_arguments(p)
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (wall clock)")
    p.add_argument("--until-finished", action="store_true",
                   help="stop after the session's 'finished' event, once the answer to its last sample is in "
                        f"(at most {ANSWER_WAIT_S:g} s after the event)")
    p.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK, metavar="BYTES",
                   help=f"MCAP chunk size (default {DEFAULT_CHUNK})")
    p.add_argument("--flush-s", type=float, default=0.5, metavar="S",
                   help="close the chunk in progress at least this often (default 0.5)")
    p.add_argument("--ready-line", action="store_true", help=argparse.SUPPRESS)
    p.set_defaults(func=_cli)
    return p


def _cli(args: argparse.Namespace) -> int:
    try:
        check_peer_arguments(args.session, [*args.connect, *args.listen])
    except ValueError as e:
        return error(f"record: {e}")
    if args.duration is not None and not args.duration > 0:
        return error("record: --duration must be > 0")
    if args.chunk_size < 256:
        return error("record: --chunk-size must be >= 256")
    out = Path(args.out)
    if not out.parent.is_dir():
        return error(f"record: output folder {str(out.parent)!r} does not exist")
    stop = threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: stop.set())

    def ready() -> None:
        if args.ready_line:
            print("recorder ready", flush=True)

    try:
        n = record(args.session, out, connect=args.connect, listen=args.listen, duration_s=args.duration,
                   until_finished=args.until_finished, chunk_size=args.chunk_size, flush_s=args.flush_s,
                   zenoh_config=args.zenoh_config, stop=stop, ready=ready)
    except OSError as e:
        return error(f"record: cannot write {str(out)!r}: {e.strerror or e}")
    except ValueError as e:
        return error(f"record: {e}")
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    print(f"recorded {n} messages of session {args.session!r} to {out}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``shearloop record ...`` alone (``argv``: its arguments)."""
    return run_alone(register, "record", argv)


if __name__ == "__main__":  # python -m shearloop.recording.recorder ...
    sys.exit(main())
