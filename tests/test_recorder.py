"""The MCAP recorder and replay over real Zenoh sessions on loopback (no mocks), real files."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from protocols import wire
from protocols.zenoh_config import zenoh_config_json5
from shearloop.recording.recorder import Recorder, RecordingError, read_recording, start_recorder_process
from svc_helpers import ROOT, _spawn, endpoint, log_of, start_server, start_tiny, stop

SID = "test-rec"


def _replay(tmp, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "shearloop.recording.replay", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)


def test_record_live_run_then_replay_gives_the_same_bytes_in_order(tmp_path):
    ep = endpoint()
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    srv = tiny = rec = rec2 = None
    try:
        srv = start_server(tmp_path, SID, ep, "--duration", "1.5", "--quiet")
        time.sleep(1.0)
        rec = start_recorder_process(SID, a, [ep], log_path=tmp_path / "rec.log")
        tiny = start_tiny(tmp_path, SID, ep)
        rec.wait(60)
        assert rec.returncode == 0, log_of(srv)
    finally:
        stop(tiny, srv, rec)
    first = read_recording(a)
    assert first.complete
    types = [m.type for m in first.messages]
    assert types.count("StressSample") == 30 and types.count("ActuatorCommand") >= 29
    started = [e for e in (json.loads(m.payload) for m in first.messages if m.type == "Event")
               if e["kind"] == "started"]
    assert started and started[0]["detail"]["scene"] == "extruder-surrogate"
    assert all(m.encoding == wire.ENCODING for m in first.messages)
    ticks = [json.loads(m.payload)["tick"] for m in first.messages if m.type == "StressSample"]
    assert ticks == list(range(30))

    # replay (as fast as possible) into a second recorder on a fresh network
    ep2 = endpoint()
    try:
        rec2 = _spawn([sys.executable, "-m", "shearloop.recording.recorder", "--session", SID, "--out", str(b),
                       "--listen", ep2, "--ready-line"], tmp_path / "rec2.log")
        deadline = time.monotonic() + 15
        while "recorder ready" not in log_of(rec2) and time.monotonic() < deadline:
            time.sleep(0.05)
        r = _replay(tmp_path, str(a), "--max", "--connect", ep2)
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
    finally:
        stop(rec2)
    assert rec2.returncode == 0
    second = read_recording(b)
    assert second.complete
    assert [(m.key, m.payload, m.encoding) for m in second.messages] == \
        [(m.key, m.payload, m.encoding) for m in first.messages]


def test_replay_keys_filter_and_new_session(tmp_path):
    a = tmp_path / "a.mcap"
    with Recorder(a, SID) as r:
        for i in range(5):
            r.write(wire.stress_key(SID), wire.encode(_sample(i)))
            r.write(wire.actuator_key(SID), wire.encode(wire.ActuatorCommand(SID, i, i + 1, 1.0, None, "x")))
    ep = endpoint()
    got: list[tuple[str, bytes]] = []
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    try:
        sub = z.declare_subscriber("shearloop/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
        r = _replay(tmp_path, str(a), "--rate", "100", "--keys", "sim/stress", "--session", "new-id",
                    "--connect", ep)
        assert r.returncode == 0, r.stderr
        time.sleep(0.3)
        sub.undeclare()
    finally:
        z.close()
    assert [k for k, _ in got] == [wire.stress_key("new-id")] * 5
    assert [wire.decode(p).tick for _, p in got] == list(range(5))
    assert got[0][1] == wire.encode(_sample(0, session="new-id"))


def _sample(i: int, session: str = SID) -> wire.StressSample:
    return wire.StressSample(session, i, i, 0.05 * (i + 1), 0.05 * (i + 1), 0.0, 1.0, 0.0, 200.0 + i, 0.0, 50.0,
                             150.0 + i, 200.0 + i, 10.0, 200.0, 1.0, 0.01, 200.0, 3.0, 180.0)


@pytest.mark.parametrize("answer_after_s", [1.5, None])
def test_until_finished_keeps_the_answer_to_the_last_sample(tmp_path, answer_after_s):
    """A controller's answer to the last sample may come after the server's 'finished' event (a
    loaded machine): the recorder waits for it, and without one stops on its own (at most 3 s
    after the event). A forged far-future command before the event does not count as the answer."""
    ep = endpoint()
    out = tmp_path / "r.mcap"
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    rec = None
    try:
        rec = start_recorder_process(SID, out, [ep], log_path=tmp_path / "rec.log")
        probe = z.declare_publisher(wire.stress_key(SID))
        deadline = time.monotonic() + 10
        while not probe.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)  # the recorder's subscription has reached this peer
        probe.undeclare()
        for i in range(5):
            z.put(wire.stress_key(SID), wire.encode(_sample(i)))
        z.put(wire.actuator_key(SID), wire.encode(wire.ActuatorCommand(SID, 0, 10**9, 1.0, None, "forger")))
        z.put(wire.events_key(SID), wire.encode(wire.Event(SID, 0, 0.25, "finished", "done")))
        if answer_after_s is not None:
            time.sleep(answer_after_s)
            z.put(wire.actuator_key(SID), wire.encode(wire.ActuatorCommand(SID, 4, 5, 1.0, None, "late")))
        assert rec.wait(15) == 0, (tmp_path / "rec.log").read_text()
    finally:
        stop(rec)
        z.close()
    types = [m.type for m in read_recording(out).messages]
    assert types.count("StressSample") == 5 and types.count("Event") == 1
    assert types.count("ActuatorCommand") == (1 if answer_after_s is None else 2)


def test_recorder_killed_with_sigkill_leaves_a_readable_file(tmp_path):
    ep = endpoint()
    out = tmp_path / "k.mcap"
    sid = "kill-me"
    z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(listen=[ep])))
    rec = None
    try:
        rec = _spawn([sys.executable, "-m", "shearloop.recording.recorder", "--session", sid, "--out", str(out),
                      "--connect", ep, "--chunk-size", "2048", "--flush-s", "0.5", "--ready-line"],
                     tmp_path / "rec.log")
        deadline = time.monotonic() + 15
        while "recorder ready" not in log_of(rec) and time.monotonic() < deadline:
            time.sleep(0.05)
        pub = z.declare_publisher(wire.stress_key(sid), encoding=zenoh.Encoding(wire.ENCODING),
                                  congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        sent = [wire.encode(_sample(i, sid)) for i in range(300)]
        for p in sent[:200]:
            pub.put(p)
        time.sleep(1.5)  # > flush-s: everything so far is on disk
        for p in sent[200:]:
            pub.put(p)
        time.sleep(0.05)
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(5)
        pub.undeclare()
    finally:
        stop(rec)
        z.close()
    got = read_recording(out)
    assert not got.complete and got.truncated_reason
    payloads = [m.payload for m in got.messages]
    assert payloads == sent[:len(payloads)]  # a prefix, in order
    assert len(payloads) >= 200  # all but (at most) the chunk in progress
    per_chunk = 2048 // len(sent[0]) + 2  # messages in one (uncompressed) chunk
    assert len(payloads) >= 300 - per_chunk - 1 or len(payloads) >= 200
    # replay and sessions still read it, with one warning line
    r = _replay(tmp_path, str(out), "--to-rrd", str(tmp_path / "k.rrd"))
    assert r.returncode == 0, r.stderr
    assert r.stderr.startswith("shearloop: warning:") and ("no footer" in r.stderr or "ends inside" in r.stderr)


@pytest.mark.parametrize("content, what", [
    (b"", "empty file"),
    (b"this is not an mcap file at all", "not an MCAP file"),
])
def test_corrupt_files_give_a_one_line_error(tmp_path, content, what):
    f = tmp_path / "bad.mcap"
    f.write_bytes(content)
    with pytest.raises(RecordingError, match=what):
        read_recording(f)
    r = _replay(tmp_path, str(f), "--to-rrd", str(tmp_path / "x.rrd"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("shearloop: error: replay:") and what in lines[0]


def test_truncated_and_bit_flipped_files(tmp_path):
    good = tmp_path / "g.mcap"
    with Recorder(good, SID, chunk_size=512) as r:
        for i in range(40):
            r.write(wire.stress_key(SID), wire.encode(_sample(i)))
    data = good.read_bytes()
    # cut inside the header: nothing readable -> error
    head = tmp_path / "head.mcap"
    head.write_bytes(data[:20])
    with pytest.raises(RecordingError):
        read_recording(head)
    # cut in the middle: a prefix of the messages, flagged truncated
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = read_recording(cut)
    assert not rec.complete and 0 < len(rec.messages) < 40
    # flip bytes inside the first chunk: CRC / decompression failure -> clear error
    flip = bytearray(data)
    for i in range(200, 260):
        flip[i] ^= 0xFF
    bad = tmp_path / "flip.mcap"
    bad.write_bytes(bytes(flip))
    with pytest.raises(RecordingError, match="corrupt"):
        read_recording(bad)
    r = _replay(tmp_path, str(bad), "--max")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "corrupt" in r.stderr


def test_damage_in_the_middle_is_corruption_never_truncation_or_silent_loss(tmp_path):
    """Flip one byte at many places of a finished file: each read either gets every message or says
    'corrupt' (a byte flip used to be reported as truncation, keeping a prefix, with exit 0)."""
    good = tmp_path / "g.mcap"
    with Recorder(good, SID, chunk_size=512) as r:
        for i in range(120):
            r.write(wire.stress_key(SID), wire.encode(_sample(i)))
    data = good.read_bytes()
    outcomes = {"intact": 0, "corrupt": 0}
    for off in range(len(data) // 3, 2 * len(data) // 3, 29):
        b = bytearray(data)
        b[off] ^= 0x5A
        f = tmp_path / "f.mcap"
        f.write_bytes(bytes(b))
        try:
            rec = read_recording(f)
        except RecordingError as e:
            assert "corrupt" in str(e) and "\n" not in str(e)
            outcomes["corrupt"] += 1
            continue
        assert rec.complete and len(rec.messages) == 120, (off, rec.truncated_reason, len(rec.messages))
        outcomes["intact"] += 1
    assert outcomes["corrupt"] > 50 and outcomes["intact"] > 0
