"""protocols/checks.py: the argument checks of the public constructors, and that flows, plugins,
the surrogate and the packing all speak through them (one style: the field named first, the rule,
the value echoed)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller.pid import PID_PARAMS
from controller.plugin import ParamError, validate_params
from protocols import checks
from protocols.flows import make_flow
from protocols.surrogate import SurrogateParams
from sim_server.packing import bidisperse_radii, box_edge, random_packing


@pytest.mark.parametrize("check, good, value", [
    (checks.number, 1e300, math.inf),
    (checks.finite, -2.5, np.float64(0.25)),
    (checks.positive, 1e-300, np.int64(3)),
    (checks.non_negative, 0, -0.0),
    (checks.positive_or_inf, math.inf, 2),
    (checks.unit_interval, 0.0, 1.0),
])
def test_good_values_come_back_as_python_floats(check, good, value):
    for v in (good, value):
        out = check("x", v)
        assert type(out) is float and out == float(v)


@pytest.mark.parametrize("check, value, message", [
    (checks.number, True, "x must be a number, got True"),
    (checks.number, "1", "x must be a number, got '1'"),
    (checks.number, math.nan, "x must not be NaN"),
    (checks.finite, math.inf, "x must be finite, got inf"),
    (checks.finite, math.nan, "x must be finite, got nan"),
    (checks.finite, None, "x must be a number, got None"),
    (checks.positive, 0, "x must be > 0, got 0"),
    (checks.positive, -0.0, "x must be > 0, got -0.0"),
    (checks.non_negative, -1e-300, "x must be >= 0, got -1e-300"),
    (checks.positive_or_inf, 0.0, "x must be > 0 (or inf for no limit), got 0.0"),
    (checks.unit_interval, 1.5, "x must lie in [0, 1], got 1.5"),
])
def test_bad_values_name_the_field_the_rule_and_the_value(check, value, message):
    with pytest.raises(ValueError) as e:
        check("x", value)
    assert str(e.value) == message


def test_bounds_are_written_as_people_write_them():
    with pytest.raises(ValueError, match=r"^x must lie in \(0, 0\.64\), got 0\.64$"):
        checks.open_interval("x", 0.64, 0.0, 0.64)
    with pytest.raises(ValueError, match=r"^x must be >= 1, got 0\.5$"):
        checks.at_least("x", 0.5, 1.0)
    assert checks.open_interval("x", 0.5, 0.0, 1.0) == 0.5


def test_text_is_read_only_when_asked():
    assert checks.positive("x", "0.5", text=True) == 0.5
    assert checks.positive_or_inf("x", "inf", text=True) == math.inf
    with pytest.raises(ValueError, match="must be a number, got 'nan'"):
        checks.number("x", "nan", text=True)  # the text "nan" is not a number
    with pytest.raises(ValueError, match="must be a number, got 'abc'"):
        checks.finite("x", "abc", text=True)
    with pytest.raises(ValueError, match="must be a number"):
        checks.positive("x", "0.5")


def test_integers():
    assert checks.integer("n", 3) == 3 and type(checks.integer("n", np.int64(3))) is int
    assert checks.integer("n", 2.0) == 2 and type(checks.integer("n", 2.0)) is int
    assert checks.integer("n", 10**400, 1) == 10**400  # no overflow on the way
    for bad in (0, 2.5, math.inf, math.nan, True, "2", None):
        with pytest.raises(ValueError, match=r"^n must be an integer >= 1, got "):
            checks.integer("n", bad)
    with pytest.raises(ValueError, match=r"^n must be an integer >= 1, got 2\.0$"):
        checks.integer("n", 2.0, strict=True)
    assert checks.integer("seed", 0, 0) == 0


def test_choice():
    assert checks.choice("mode", "a", ("a", "b")) == "a"
    for bad in ("c", 1, None):
        with pytest.raises(ValueError, match=r"^mode must be one of 'a', 'b', got "):
            checks.choice("mode", bad, ("a", "b"))


@pytest.mark.parametrize("build, message", [
    (lambda: make_flow("SS", rate=0.0), "SteadyShear: parameter 'rate' must be > 0, got 0.0"),
    (lambda: make_flow("AO", alpha=1.0), "AlternatingOscillatory: parameter 'alpha' must lie in (0, 1), got 1.0"),
    (lambda: make_flow("controlled", omega=-1), "ControlledOscillatory: parameter 'omega' must be >= 0, got -1"),
    (lambda: SurrogateParams(a_lo=0.0), "SurrogateParams: 'a_lo' must be > 0, got 0.0"),
    (lambda: random_packing(20, 0.7), "phi must lie in (0, 0.64), got 0.7"),
    (lambda: random_packing(20, 0.5, seed=-1), "seed must be an integer >= 0, got -1"),
    (lambda: bidisperse_radii(10, size_ratio=0.9), "size_ratio (large/small radius) must be >= 1, got 0.9"),
    (lambda: box_edge([1.0], 1.0), "phi must lie in (0, 1), got 1.0"),
])
def test_the_public_constructors_speak_through_the_checks(build, message):
    with pytest.raises(ValueError) as e:
        build()
    assert str(e.value) == message


def test_plugin_parameters_are_the_checks_with_text_and_a_param_error():
    assert validate_params("controller 'pid'", PID_PARAMS, {"kp": "0.5", "rate_limit": "inf"}) == \
        {"kp": 0.5, "rate_limit": math.inf}
    with pytest.raises(ParamError) as e:
        validate_params("controller 'pid'", PID_PARAMS, {"kp": -1})
    assert str(e.value) == "controller 'pid': parameter 'kp' must be >= 0, got -1"
    with pytest.raises(ParamError, match=r"^controller 'pid': parameter 'median_k' must be an integer >= 1, got 0$"):
        validate_params("controller 'pid'", PID_PARAMS, {"median_k": 0})
