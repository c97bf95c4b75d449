"""protocols.actuator: the one owner of the omega rules, as the supervisor and the host use them.

At the shipped defaults (``[control]``: omega in [0, 20], max_step 2 per tick)."""
from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.plugin import Actuation
from protocols import wire
from protocols.actuator import ActuatorLimits, omega_in_domain
from sim_server.failsafe import Limits
from sim_server.scene import load_scene

LIMITS = ActuatorLimits()
omegas = st.floats(min_value=-50, max_value=50, allow_nan=False)


def test_shipped_defaults_are_the_scenes():
    ctl = load_scene("extruder-surrogate").control
    assert Limits.from_control(ctl).rejection(ctl.omega_max + 1, ctl.omega_max)[0] == "above_max"
    assert (LIMITS.omega_min, LIMITS.omega_max, LIMITS.max_step) == (0.0, 20.0, 2.0)


@given(omegas, st.floats(min_value=0, max_value=20))
def test_a_clamped_command_is_never_rejected(omega, applied):
    assert LIMITS.rejection(LIMITS.clamp(omega, applied), applied) is None


@pytest.mark.parametrize("omega, applied, reason", [(-0.5, 0.0, "below_min"), (20.5, 20.0, "above_max"),
                                                     (5.0, 2.0, "step_too_large")])
def test_rejection_reasons(omega, applied, reason):
    assert LIMITS.rejection(omega, applied)[0] == reason
    assert LIMITS.rejection(applied, applied) is None


@pytest.mark.parametrize("bad", [dict(omega_min=-1.0), dict(omega_min=5.0, omega_max=4.0), dict(max_step=0.0),
                                 dict(omega_max=math.inf)])
def test_inconsistent_limits_are_refused(bad):
    with pytest.raises(ValueError, match="actuator limits"):
        ActuatorLimits(**bad)


@pytest.mark.parametrize("omega", [-1e-9, math.nan, math.inf, True, "1"])
def test_the_domain_rule_is_the_same_for_plugin_and_wire(omega):
    assert not omega_in_domain(omega)
    with pytest.raises(ValueError):
        Actuation(omega)
    if isinstance(omega, float) and math.isfinite(omega):  # the codec's JSON has no NaN / inf
        cmd = wire.ActuatorCommand(session="s", seq=0, tick=1, omega=omega, gamma0=None, source="c")
        with pytest.raises(wire.WireError, match="omega"):
            wire.decode(wire.encode(cmd))


@pytest.mark.parametrize("detail, words", [
    (None, "needs omega_min"), ({"omega_min": 0.0, "omega_max": 5.0, "max_step": 1.0}, "needs omega_min"),
    ({"omega_min": 0, "omega_max": 5, "max_step": True, "interval": 0.1}, "not float numbers"),
    ({"omega_min": 0, "omega_max": 10**400, "max_step": 1, "interval": 0.1}, "not float numbers"),
    ({"omega_min": 0, "omega_max": "5", "max_step": 1, "interval": 0.1}, "not float numbers"),
    ({"omega_min": 0, "omega_max": 5, "max_step": 1, "interval": float("nan")}, "interval must be finite"),
    ({"omega_min": 0, "omega_max": 5, "max_step": 1, "interval": 0.0}, "interval must be finite and > 0"),
    ({"omega_min": 3, "omega_max": 2, "max_step": 1, "interval": 1}, "omega_min <= omega_max"),
])
def test_an_announcement_with_bad_limits_is_refused_by_name(detail, words):
    """The limits of a `started` event are a peer's bytes: each defect is a ValueError saying what."""
    with pytest.raises(ValueError, match=words):
        ActuatorLimits.announced(detail)


def test_an_announcement_gives_the_limits_and_the_interval():
    limits, interval = ActuatorLimits.announced({"omega_min": 1, "omega_max": 8.5, "max_step": 0.5,
                                                 "interval": 0.05, "other": "kept out"})
    assert limits == ActuatorLimits(1.0, 8.5, 0.5) and interval == 0.05
