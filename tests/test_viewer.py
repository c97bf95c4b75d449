"""The viewer bridge on a live session (real sim server + tiny controller on loopback), saved to .rrd."""
from __future__ import annotations

import sys
import time

import zenoh

from protocols import wire
from protocols.zenoh_config import zenoh_config_json5
from shearloop.viewer.live import LatestSlot, contact_colours
from svc_helpers import _spawn, endpoint, log_of, start_server, start_tiny, stop

SID = "test-viewer"


def test_latest_slot_keeps_only_the_newest():
    s = LatestSlot()
    for i in range(5):
        s.put(i)
    assert s.take() == 4 and s.take() is None and s.dropped == 4


def test_contact_colours_saturate():
    c = contact_colours([0, 3, 6, 40])
    assert c.shape == (4, 3) and (c[2] == c[3]).all() and not (c[0] == c[1]).all()


def test_viewer_saves_particles_and_series_of_a_live_session(tmp_path):
    from rerun.chunk import RrdReader

    ep = endpoint()
    rrd = tmp_path / "live.rrd"
    srv = tiny = view = None
    z = None
    try:
        srv = start_server(tmp_path, SID, ep, "--duration", "1.0", "--quiet")
        time.sleep(1.0)
        view = _spawn([sys.executable, "-m", "shearloop.viewer.live", "--session", SID, "--save", str(rrd),
                       "--connect", ep, "--until-finished", "--ready-line"], tmp_path / "viewer.log")
        deadline = time.monotonic() + 20
        while "viewer ready" not in log_of(view) and time.monotonic() < deadline:
            time.sleep(0.05)
        # the surrogate plant has no particles: publish a synthetic snapshot as the server would
        z = zenoh.open(zenoh.Config.from_json5(zenoh_config_json5(connect=[ep])))
        pub = z.declare_publisher(wire.snapshot_key(SID), encoding=zenoh.Encoding(wire.ENCODING))
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        snap = wire.StateSnapshot(SID, 0, 0.0, 0.0, 0.0, [6.0, 6.0, 6.0], [0.5, 0.0],
                                  [[1.0, 1.0, 1.0], [3.0, 3.0, 3.0], [5.0, 2.0, 4.0]], [1.0, 1.4, 1.0], [0, 1, 2])
        pub.put(wire.encode(snap))
        time.sleep(0.3)
        tiny = start_tiny(tmp_path, SID, ep)
        view.wait(60)
        assert view.returncode == 0, log_of(view)
    finally:
        stop(tiny, srv, view)
        if z is not None:
            z.close()
    rows: dict[str, int] = {}
    for ch in RrdReader(rrd).stream():
        rows[ch.entity_path] = rows.get(ch.entity_path, 0) + ch.num_rows
    assert rows.get("/scene/particles") == 1, (rows, log_of(view))
    assert rows.get("/scene/box") == 1
    assert rows["/series/viscosity/eta_r"] == 20
    assert rows["/series/viscosity/setpoint"] == 20
    assert rows["/series/omega"] == 20
    assert rows["/series/stress/contact"] == 20
    assert rows["/series/command/omega"] >= 19
    assert rows["/events"] >= 2  # started, finished (and controller_joined)


def test_bond_segments_reach_the_nearest_lees_edwards_image():
    import numpy as np

    from shearloop.viewer.live import bond_segments, bond_radii

    L = np.array([10.0, 10.0, 10.0], dtype=np.float32)
    # 0-1 touch directly; 2 sits at the top, 3 at the bottom, touching across y where the upper
    # image is shifted by 3 in x
    pos = np.array([[1, 5, 5], [2.9, 5, 5], [4, 9.5, 5], [1.2, 0.4, 5]], dtype=np.float32)
    starts, ends = bond_segments(pos, [[0, 1], [2, 3]], L, (3.0, 0.0))
    assert starts.shape == ends.shape == (4, 3)
    np.testing.assert_allclose(ends[0], [1.95, 5, 5], atol=1e-6)  # half way from 0 toward 1
    np.testing.assert_allclose(ends[2], [1.95, 5, 5], atol=1e-6)  # the other half, from 1
    np.testing.assert_allclose(ends[1] - starts[1], [0.1, 0.45, 0.0], atol=1e-5)  # 3's image: (4.2, 10.4)
    np.testing.assert_allclose(ends[3] - starts[3], [-0.1, -0.45, 0.0], atol=1e-5)
    r = bond_radii(np.array([0.0, 1.0, 4.0]), 3)
    assert r[0] < r[1] < r[2] and abs(r[2] - 0.15) < 1e-6
    assert (bond_radii(None, 2) == 0.05).all()
