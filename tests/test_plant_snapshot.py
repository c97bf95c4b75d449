"""The engine plant's StateSnapshot: particles, contact counts and the contact network agree."""
from __future__ import annotations

import numpy as np

from protocols import wire
from sim_server.plant import EnginePlant
from sim_server.scene import load_scene


def test_engine_snapshot_carries_a_consistent_contact_network():
    scene = load_scene("extruder-live", ["system.n=24", "run.preshear=0.2"])
    plant = EnginePlant(scene)
    plant.advance(0.1)
    snap = plant.snapshot()
    msg = wire.decode(wire.encode(wire.StateSnapshot("s", 0, **snap)))  # valid on the wire
    pos, radii, box = np.array(msg.positions), np.array(msg.radii), np.array(msg.box)
    assert pos.shape == (24, 3) and msg.bonds, "a sheared dense packing has contacts"
    counts = np.zeros(24, dtype=int)
    for (i, j), f in zip(msg.bonds, msg.bond_forces):
        counts[i] += 1
        counts[j] += 1
        d = pos[j] - pos[i]
        k = np.round(d[1] / box[1])
        d -= k * np.array([msg.shift[0], box[1], msg.shift[1]])
        d[[0, 2]] -= np.round(d[[0, 2]] / box[[0, 2]]) * box[[0, 2]]
        overlap = radii[i] + radii[j] - np.linalg.norm(d)
        # the network is that of the last force evaluation: each particle has moved at most
        # disp_max since
        assert f > 0 and abs(f / plant.engine.effect("contacts").kn - overlap) <= 2 * scene.run.disp_max + 1e-12
    assert counts.tolist() == msg.contacts


def test_a_tick_row_is_the_simulation_sample_restricted_to_the_wire():
    """One sample record: the engine plant's tick is the simulation's sample window (same engine
    steps, same values), keyed by the wire's measured fields; the surrogate plant gives the same keys."""
    from sim_server.plant import SurrogatePlant
    from sim_server.simulation import build_engine, preshear, run_windows

    scene = load_scene("extruder-live", ["system.n=24", "run.preshear=0.05"])
    plant = EnginePlant(scene)
    tick = plant.advance(0.02)
    assert tuple(tick) == wire.SAMPLE_FIELDS
    engine = build_engine(scene)
    engine.flow = plant.flow.__class__(rate=plant.rate, gamma0=plant.flow.gamma0, omega=plant.flow.omega)
    preshear(engine, scene)
    sxy0 = engine.strain_xy
    row = run_windows(engine, 0.02, 0.02)[-1]
    for key in ("time", "rate_xy", "sigma_xy", "sigma_xy_contact", "eta_r", "power", "contacts_per_particle"):
        assert tick[key] == row[key], key
    assert tick["strain_xy"] == row["strain_xy"] - sxy0
    assert tuple(SurrogatePlant(load_scene("extruder-surrogate")).advance(0.02)) == wire.SAMPLE_FIELDS
