"""Shared fixtures: small engines built from real scenes, and two-particle frames."""
from __future__ import annotations

import signal

import numpy as np
import pytest

from sim_server.scene import load_scene
from sim_server.simulation import build_engine


def small_scene(base: str = "steady-shear", **sets):
    """A built-in scene with ``key=value`` overrides (dots written as double underscores not needed:
    pass the dotted keys through ``sets`` as a dict)."""
    return load_scene(base, [f"{k}={v}" for k, v in sets.items()])


def default_sigint() -> None:
    """``preexec_fn`` for a child the test interrupts: SIGINT's default action. A shell's background
    job (``pytest &``) inherits SIGINT as ignored, and a Python child then installs no
    KeyboardInterrupt handler, so the interrupt would be lost."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def make_engine():
    def _make(base="steady-shear", positions=None, radii=None, box=None, **sets):
        scene = small_scene(base, **sets)
        return build_engine(scene, positions, radii, box)
    return _make


def two_sphere_system(a_i, a_j, gap, direction=(1.0, 0.0, 0.0), box=20.0, centre=None):
    """Positions (2, 3), radii (2,), box (3,) of a pair at dimensionless gap ``gap`` along ``direction``."""
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    r = (a_i + a_j) * (1.0 + gap / 2.0)
    c = np.full(3, box / 2.0) if centre is None else np.asarray(centre, float)
    pos = np.array([c - 0.5 * r * d, c + 0.5 * r * d])
    return pos, np.array([a_i, a_j], float), np.full(3, box)
