"""Configuration files: shearloop and LF_DEM formats, axis conversion, wrapping, engine start."""
from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from protocols import measurements as M
from sim_server import config_io as cio
from sim_server.geometry import wrap_positions_np


def _random_config(n=30, box=(7.0, 8.0, 9.0), shift=(2.5, 1.25), seed=2):
    rng = np.random.default_rng(seed)
    box = np.array(box)
    pos = rng.uniform(0, 1, size=(n, 3)) * box
    radii = np.where(np.arange(n) < n // 2, 1.0, 1.4)
    return cio.Configuration(pos, radii, box, shift, strain=(0.3, 0.1))


@pytest.mark.parametrize("fmt", ["shearloop", "lfdem"])
def test_round_trip_is_exact(tmp_path, fmt):
    cfg = _random_config()
    path = tmp_path / f"c.{ 'dat' if fmt == 'lfdem' else 'txt'}"
    cio.write_configuration(path, cfg, fmt)
    assert cio.detect_format(path) == fmt
    back = cio.read_configuration(path)
    np.testing.assert_array_equal(back.positions, cfg.positions)
    np.testing.assert_array_equal(back.radii, cfg.radii)
    np.testing.assert_array_equal(back.box, cfg.box)
    np.testing.assert_array_equal(back.shift, cfg.shift)


def test_lfdem_axes_are_swapped_on_disk(tmp_path):
    cfg = _random_config(n=4)
    path = tmp_path / "c.dat"
    cio.write_configuration(path, cfg, "lfdem")
    lines = path.read_text().splitlines()
    names, values = lines[0].lstrip("#").split(), lines[1].lstrip("#").split()
    meta = dict(zip(names, values))
    # our box (7, 8, 9) with gradient y = 8 -> LF_DEM lx 7, ly 9 (vorticity), lz 8 (gradient)
    assert (float(meta["lx"]), float(meta["ly"]), float(meta["lz"])) == (7.0, 9.0, 8.0)
    assert (float(meta["dispx"]), float(meta["dispy"])) == (2.5, 1.25)
    assert int(meta["np1"]) == 2 and int(meta["np2"]) == 2
    first = [float(v) for v in lines[2].split()]
    p = cfg.positions[0]
    assert first == [p[0], p[2], p[1], 1.0]  # LF_DEM (x, y, z) = ours (x, z, y)


def _write_lfdem_by_hand(path, pos_lf, radii, lx, ly, lz, disp=(0.0, 0.0), header="dispx dispy"):
    n1 = int(np.sum(radii == radii.min()))
    vf = (4 / 3) * math.pi * np.sum(radii**3) / (lx * ly * lz) if lx * ly * lz > 0 else 0.0
    if header == "disp":
        head = "# np1 np2 vf lx ly lz vf1 vf2 disp"
        vals = f"# {n1} {len(radii) - n1} {vf} {lx} {ly} {lz} 0.1 0.2 {disp[0]}"
    else:
        head = "# np1 np2 vf lx ly lz vf1 vf2 dispx dispy"
        vals = f"# {n1} {len(radii) - n1} {vf} {lx} {ly} {lz} 0.1 0.2 {disp[0]} {disp[1]}"
    body = "\n".join(f"{x} {y} {z} {a}" for (x, y, z), a in zip(pos_lf, radii))
    path.write_text(f"{head}\n{vals}\n{body}\n")


@pytest.mark.parametrize("centred", [False, True])
def test_lfdem_pair_across_the_gradient_boundary_keeps_its_gap(tmp_path, centred):
    """A pair in LF_DEM's frame straddling the z (gradient) boundary, with a shear displacement:
    after reading, our y is its z and our minimum image under the read shift gives the same gap."""
    lx, ly, lz = 10.0, 12.0, 11.0  # LF_DEM: z is the gradient direction
    dispx, dispy = 3.7, 2.1  # image at z + lz is shifted by (dispx, dispy) in (x, y)
    a = np.array([1.0, 1.4])
    x_i = np.array([2.0, 5.0, 10.6])  # near the top in z
    sep = np.array([0.3, -0.4, 2.35])  # goes through the top: partner is in the image above
    x_j_image = x_i + sep
    # the partner's coordinates inside the box: subtract one image (dispx, dispy, lz)
    x_j = x_j_image - np.array([dispx, dispy, lz])
    pos_lf = np.array([x_i, x_j])
    if centred:
        pos_lf = pos_lf - np.array([lx, ly, lz]) / 2
    path = tmp_path / "pair.dat"
    _write_lfdem_by_hand(path, pos_lf, a, lx, ly, lz, (dispx, dispy))
    cfg = cio.read_configuration(path)
    np.testing.assert_allclose(cfg.box, [lx, lz, ly])
    np.testing.assert_allclose(cfg.shift, [dispx, dispy])
    assert np.all(cfg.positions >= 0) and np.all(cfg.positions < cfg.box)
    d = M.minimum_image(cfg.positions[1:] - cfg.positions[:1], cfg.box, cfg.shift)[0]
    np.testing.assert_allclose(d, [sep[0], sep[2], sep[1]], atol=1e-12)  # (x, z, y) of LF_DEM's
    if not centred:
        # the shift is essential: without it the pair is far apart
        d0 = M.minimum_image(cfg.positions[1:] - cfg.positions[:1], cfg.box, (0.0, 0.0))[0]
        assert np.linalg.norm(d0) > np.linalg.norm(sep) + 1.0
    else:
        # the centred partner below y = 0 was wrapped up through the LE boundary, shift applied
        naive = wrap_positions_np(cio.lfdem_to_shearloop(pos_lf), cfg.box, (0.0, 0.0))
        assert np.abs(naive - cfg.positions).max() > 1.0


def test_old_lfdem_header_disp_is_dispx(tmp_path):
    path = tmp_path / "old.dat"
    _write_lfdem_by_hand(path, np.array([[1.0, 2.0, 3.0], [5.0, 6.0, 7.0]]), np.array([1.0, 1.4]),
                         10.0, 10.0, 10.0, (4.0, 0.0), header="disp")
    cfg = cio.read_configuration(path)
    np.testing.assert_allclose(cfg.shift, [4.0, 0.0])
    np.testing.assert_allclose(cfg.positions[0], [1.0, 3.0, 2.0])


def test_bad_files_are_reported(tmp_path):
    p = tmp_path / "bad.dat"
    p.write_text("hello\n1 2 3 1\n")
    with pytest.raises(cio.ConfigError, match="unknown format"):
        cio.read_configuration(p)
    _write_lfdem_by_hand(p, np.array([[1.0, 2.0, 3.0]]), np.array([1.0]), 10, 0, 10)
    with pytest.raises(cio.ConfigError, match="2D"):
        cio.read_configuration(p)
    text = p.read_text().replace(" 0 10 ", " 10 10 ", 1).replace("# 1 0", "# 3 0", 1)
    p.write_text(text)
    with pytest.raises(cio.ConfigError, match="declares 3 particles"):
        cio.read_configuration(p)
    with pytest.raises(cio.ConfigError, match="not found"):
        cio.read_configuration(tmp_path / "missing.txt")


def _lattice_config(box=(7.0, 8.0, 9.0), shift=(2.5, 1.25)):
    """30 particles on a 5 x 3 x 2 lattice, radii 0.5 and 0.6: no overlaps (an --init file must have none)."""
    g = np.stack(np.meshgrid(np.arange(5), np.arange(3), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    pos = (g + 0.5) * np.array(box) / np.array([5, 3, 2])
    radii = np.where(np.arange(30) < 15, 0.5, 0.6)
    return cio.Configuration(pos, radii, box, shift, strain=(0.3, 0.1))


def test_load_initial_configuration_is_a_triple_with_shift(tmp_path):
    cfg = _lattice_config()
    path = tmp_path / "c.txt"
    cio.write_configuration(path, cfg)
    positions, radii, box = cio.load_initial_configuration(path)
    np.testing.assert_array_equal(positions, cfg.positions)
    assert radii.shape == (30,) and box.shape == (3,)
    np.testing.assert_array_equal(cio.load_initial_configuration(path).shift, cfg.shift)


def test_engine_continues_a_presheared_state_from_file(tmp_path):
    """Export a sheared engine, start a new one from the file: same geometry under the LE shift,
    and the first evaluation gives the same contact stress as the original state."""
    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine

    # frictionless: the file holds no tangential springs, so only then must the contact stress match
    scene = load_scene("steady-shear", ["system.n=24", "system.phi=0.5", "run.preshear=0", "physics.contacts.mu=0"])
    eng = build_engine(scene)
    for _ in range(200):
        eng.step()
    assert eng.shift[0] > 0
    path = tmp_path / "pre.dat"
    cio.write_configuration(path, cio.configuration_from_engine(eng), "lfdem")
    new = cio.engine_from_file(scene, path)
    np.testing.assert_allclose(new.shift, eng.shift, atol=1e-12)
    np.testing.assert_allclose(new.pos, eng.pos, atol=1e-12)
    g_old = M.neighbour_count(eng.pos, eng.radii, eng.box, eng.shift, [0.0, 0.05, 0.2])
    g_new = M.neighbour_count(new.pos, new.radii, new.box, new.shift, [0.0, 0.05, 0.2])
    np.testing.assert_array_equal(g_old, g_new)
    new._update_pairs()
    eng._update_pairs()
    a = eng.evaluate(eng.pos, eng.strain_xy, eng.strain_zy, eng.time)
    b = new.evaluate(new.pos, new.strain_xy, new.strain_zy, new.time)
    assert b.contacts == a.contacts
    np.testing.assert_allclose(b.stress_contact[:, :], a.stress_contact, rtol=1e-6, atol=1e-9 + 1e-6 * np.abs(a.stress_contact).max())


def test_export_config_command(tmp_path):
    from shearloop import configs

    parser = argparse.ArgumentParser()
    configs.register(parser.add_subparsers())
    out = tmp_path / "packing.dat"
    args = parser.parse_args(["export-config", "steady-shear", "--out", str(out), "--set", "system.n=20",
                              "--set", "system.phi=0.4", "--set", "run.preshear=0.02", "--quiet"])
    assert args.func(args) == 0
    cfg = cio.read_configuration(out)
    assert cio.detect_format(out) == "lfdem" and cfg.n == 20
    assert cfg.phi == pytest.approx(0.4, rel=1e-9)
    assert cfg.shift[0] == pytest.approx(0.02 * cfg.box[1], rel=1e-6)
    # and it can start a run again (the --init path of simulate and sweep)
    from sim_server.scene import load_scene

    eng = configs.engine_for(load_scene("steady-shear", []), str(out))
    assert eng.n == 20 and eng.shift[0] == pytest.approx(cfg.shift[0])
    bad = parser.parse_args(["export-config", "no-such-scene", "--out", str(tmp_path / "x.txt")])
    assert bad.func(bad) == 2


@pytest.mark.parametrize("edit, fragment", [
    (lambda c: (c.positions[:1], c.radii[:1], c.box), "a run needs n >= 2"),
    (lambda c: (np.vstack([c.positions[:29], c.positions[:1]]), c.radii, c.box), "particles 0 and 29 coincide"),
    (lambda c: (c.positions, c.radii * 1.8, c.box), "overlap by"),
    (lambda c: (c.positions, c.radii, c.box / 3), "volume fraction of"),
])
def test_init_files_that_cannot_start_a_run_are_refused_naming_the_file(tmp_path, edit, fragment):
    pos, radii, box = edit(_lattice_config())
    path = tmp_path / "bad.txt"
    cio.write_configuration(path, cio.Configuration(pos, radii, box))
    with pytest.raises(cio.ConfigError, match=fragment) as info:
        cio.load_initial_configuration(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("text, fragment", [
    ("# shearloop-configuration 1\n# n 2\n# box 10 10 10\n# shift 0 0\n1 1 1 1\nnan 2 2 1\n", "non-finite"),
    ("# shearloop-configuration 1\n# n 2\n# box 10 10 10\n# shift 0 0\n1 1 1 1\n5 5 5 -1\n", "radii must be > 0"),
    ("# shearloop-configuration 1\n# n 2\n# box 10 0 10\n# shift 0 0\n1 1 1 1\n5 5 5 1\n", "box lengths"),
])
def test_bad_values_in_a_file_name_the_file(tmp_path, text, fragment):
    path = tmp_path / "v.txt"
    path.write_text(text)
    with pytest.raises(cio.ConfigError, match=fragment) as info:
        cio.read_configuration(path)
    assert str(path) in str(info.value)
    binary = tmp_path / "b.dat"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(cio.ConfigError, match="not a text file|unknown format") as info:
        cio.read_configuration(binary)
    assert str(binary) in str(info.value)
