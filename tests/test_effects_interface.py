"""The engine walks one uniform list of effects: an effect it has never heard of works through the
interface alone, the engine source names no effect, friction is its own effect, and a scene
without Stokes drag is refused at the edge."""
from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from protocols.flows import SteadyShear
from sim_server.effects import Effect, Measurement, StokesDrag
from sim_server.engine import Engine, StepSettings
from sim_server.scene import SceneError, load_scene
from sim_server.simulation import build_effects

ROOT = Path(__file__).resolve().parents[1]


class ConstantForce(Effect):
    """A one-body force ``force`` (3,) on every particle, e.g. gravity; its power is reported
    as ``work`` (negative dissipation: the force drives the particles)."""

    name = "constant_force"

    def __init__(self, force):
        self.force = np.asarray(force, float)

    def assemble(self, f, dt):
        rhs = f.rhs.reshape(f.n, f.dof)
        rhs[:, :3] += self.force

    def measure(self, f, vel):
        return Measurement(dissipation={"work": -float(np.sum(vel[:, :3] @ self.force))})


def test_an_unknown_effect_works_through_the_interface_alone():
    """Drag plus a constant force, no pair effect: each sphere settles at U = F / (6 pi a) in the
    non-affine frame (Stokes' law), rotations follow the vorticity, and the force's work equals the
    drag's dissipation (energy balance)."""
    radii = np.array([1.0, 1.4, 1.0])
    pos = np.array([[2.0, 3.0, 4.0], [9.0, 9.0, 9.0], [15.0, 4.0, 12.0]])
    force = np.array([0.3, -1.2, 0.5])
    eng = Engine(pos, radii, np.full(3, 20.0), [StokesDrag(), ConstantForce(force)], rotation=True,
                 flow=SteadyShear(rate=1.0), settings=StepSettings())
    assert eng.pairs is None and not eng.implicit  # nothing reaches a neighbour: no pair list, no solve
    dt, ev, _ = eng.step()
    np.testing.assert_allclose(ev.vel[:, :3], force[None, :] / (6 * math.pi * radii[:, None]), rtol=1e-13)
    np.testing.assert_allclose(ev.vel[:, 3:], 0.0, atol=1e-15)
    assert ev.dissipation["work"] == pytest.approx(-ev.dissipation["drag"], rel=1e-12)
    assert ev.iterations == 0 and ev.contacts == 0


def test_the_engine_names_no_effect():
    """No isinstance, no effect class and no effect attribute in the engine's source."""
    tree = ast.parse((ROOT / "sim_server" / "engine.py").read_text())
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    attrs = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    effect_words = {"StokesDrag", "Lubrication", "Contacts", "Friction", "lub", "drag", "contacts", "friction",
                    "lubrication", "stokes_drag"}
    assert "isinstance" not in names
    assert not (names | attrs) & effect_words, (names | attrs) & effect_words
    assert not strings & effect_words, strings & effect_words


def test_friction_is_its_own_effect():
    frictional = [e.name for e in build_effects(load_scene("steady-shear"))]
    assert frictional == ["stokes_drag", "lubrication", "contacts", "friction"]
    frictionless = [e.name for e in build_effects(load_scene("steady-shear", ["physics.contacts.mu=0"]))]
    assert frictionless == ["stokes_drag", "lubrication", "contacts"]
    no_kt = [e.name for e in build_effects(load_scene("steady-shear", ["physics.contacts.kt=0"]))]
    assert no_kt == frictionless  # kt = 0 means frictionless, the same as mu = 0


@pytest.mark.parametrize("override", ["physics.stokes_drag=false", "physics.stokes_drag.present=false"])
def test_stokes_drag_is_required_at_the_scene_edge(override):
    with pytest.raises(SceneError, match=r"physics\.stokes_drag.*required"):
        load_scene("steady-shear", [override])


def test_engine_refuses_particles_without_one_body_resistance():
    with pytest.raises(ValueError, match="one-body resistance"):
        Engine(np.zeros((1, 3)) + 5.0, np.ones(1), np.full(3, 10.0), [ConstantForce([1.0, 0, 0])], rotation=False,
               flow=SteadyShear(rate=1.0), settings=StepSettings())
