"""Tests for protocols.flows (fast: pure closed-form functions of time)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from protocols.flows import (
    FLOW_NAMES,
    FLOW_PARAMS,
    AlternatingOscillatory,
    Biaxial,
    ControlledOscillatory,
    Flow,
    PureOscillation,
    SimpleOscillatory,
    SteadyShear,
    make_flow,
    strain_increment,
)


def _controlled_with_commands() -> ControlledOscillatory:
    f = ControlledOscillatory(rate=1.3, gamma0=0.01, omega=2.0)
    f.set_command(0.05, omega=5.0)
    f.set_command(0.11, gamma0=0.02)
    f.set_command(0.2, omega=0.5, gamma0=0.005)
    return f


FLOWS = {
    "SS": lambda: SteadyShear(rate=1.7),
    "SO": lambda: SimpleOscillatory(rate=1.2, gamma0=0.01, omega=3.0),
    "biaxial": lambda: Biaxial(rate=0.8, gamma0=0.02, omega=2.0, omega_pri=1.5, delta=0.7),
    "AO": lambda: AlternatingOscillatory(rate=1.1, gamma0=0.01, Gamma=0.03, n=3, alpha=0.4),
    "oscillation": lambda: PureOscillation(rate=1.0, gamma0=0.05, omega=2.5),
    "controlled": _controlled_with_commands,
}


def _sample_times(flow, t_end: float, npts: int, margin: float) -> list[float]:
    """Times in (0, t_end) at least ``margin`` away from every rate jump."""
    bounds = [0.0]
    t = 0.0
    while True:
        t = flow.next_boundary(t)
        if t > t_end:
            break
        bounds.append(t)
    out = []
    for s in np.linspace(margin, t_end - margin, npts):
        if all(abs(s - b) > 2 * margin for b in bounds):
            out.append(float(s))
    return out


# --------------------------------------------------------------------------
# Generic properties
# --------------------------------------------------------------------------
@pytest.mark.parametrize("key", list(FLOWS))
def test_rates_are_derivative_of_strains(key):
    flow = FLOWS[key]()
    h = 1e-7
    times = _sample_times(flow, 0.3, 400, h)
    assert len(times) > 300
    scale = 0.0
    for t in times:
        r = flow.rates(t)
        scale = max(scale, abs(r[0]), abs(r[1]))
    assert scale > 0.5
    for t in times:
        sp = flow.strains(t + h)
        sm = flow.strains(t - h)
        num = ((sp[0] - sm[0]) / (2 * h), (sp[1] - sm[1]) / (2 * h))
        r = flow.rates(t)
        assert num[0] == pytest.approx(r[0], abs=1e-5 * scale), (key, t)
        assert num[1] == pytest.approx(r[1], abs=1e-5 * scale), (key, t)


@pytest.mark.parametrize("key", list(FLOWS))
def test_strains_zero_at_t0_and_increment(key):
    flow = FLOWS[key]()
    assert flow.strains(0.0) == (0.0, 0.0)
    a, b = flow.strains(0.04), flow.strains(0.17)
    d = strain_increment(flow, 0.04, 0.17)
    assert d == (b[0] - a[0], b[1] - a[1])


@pytest.mark.parametrize("key", list(FLOWS))
def test_make_flow_roundtrip_and_interface(key):
    flow = FLOWS[key]()
    assert isinstance(flow, Flow)
    assert flow.name == key
    rebuilt = make_flow(key, **flow.params())
    for t in (0.0, 0.013, 0.25):
        if key == "controlled":
            # params() are the current commanded values; fresh object has no history
            assert rebuilt.strains(t)[0] == pytest.approx(flow.strains(t)[0])
        else:
            assert rebuilt.strains(t) == flow.strains(t)
            assert rebuilt.rates(t) == flow.rates(t)


def test_frozen():
    f = SimpleOscillatory()
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.omega = 2.0  # type: ignore[misc]


def test_smooth_flows_have_no_boundaries():
    for key in ("SS", "SO", "biaxial", "oscillation"):
        assert FLOWS[key]().next_boundary(0.3) == math.inf


def test_steady_shear_values():
    f = SteadyShear(rate=2.5)
    assert f.rates(3.0) == (2.5, 0.0)
    assert f.strains(3.0) == (7.5, 0.0)


# --------------------------------------------------------------------------
# Reduced-frequency conversions
# --------------------------------------------------------------------------
def test_so_reduced_frequency_conversion():
    f = SimpleOscillatory(rate=2.0, gamma0=0.02, omega=5.0)
    w = 5.0 * 2.0 / 0.02
    assert f.angular_frequency == pytest.approx(w)
    assert f.period == pytest.approx(2 * math.pi / w)
    # peak cross rate gamma0*w = omega*rate
    assert f.rates(0.0) == pytest.approx((2.0, 10.0))
    assert f.strains(f.period / 4) == pytest.approx((2.0 * f.period / 4, 0.02))
    assert f.strains(f.period)[1] == pytest.approx(0.0, abs=1e-14)


def test_so_equals_biaxial_without_primary_oscillation():
    so = SimpleOscillatory(rate=1.4, gamma0=0.01, omega=7.0)
    bi = Biaxial(rate=1.4, gamma0=0.01, omega=7.0, omega_pri=0.0, delta=0.3)
    for t in np.linspace(0, 1, 17):
        assert bi.strains(t) == pytest.approx(so.strains(t), abs=1e-15)
        assert bi.rates(t) == pytest.approx(so.rates(t), abs=1e-12)


def test_biaxial_conversion_and_zero_initial_strain():
    f = Biaxial(rate=0.5, gamma0=0.01, omega=2.0, omega_pri=3.0, delta=1.0)
    assert f.angular_frequency == pytest.approx(2.0 * 0.5 / 0.01)
    assert f.angular_frequency_pri == pytest.approx(3.0 * 0.5 / 0.01)
    assert f.strains(0.0) == (0.0, 0.0)
    # rate_xy(0) = rate + omega_pri*rate*cos(delta); rate_zy(0) = omega*rate
    assert f.rates(0.0) == pytest.approx((0.5 + 1.5 * math.cos(1.0), 1.0))
    t = 0.37
    wp = f.angular_frequency_pri
    expected = 0.01 * math.sin(wp * t + 1.0) + 0.5 * t - 0.01 * math.sin(1.0)
    assert f.strains(t)[0] == pytest.approx(expected, rel=1e-13)


def test_pure_oscillation_conversion_and_periodicity():
    f = PureOscillation(rate=2.0, gamma0=0.04, omega=3.0)
    w = 3.0 * 2.0 / 0.04
    P = 2 * math.pi * 0.04 / (3.0 * 2.0)
    assert f.period == pytest.approx(P)
    assert f.angular_frequency == pytest.approx(w)
    for t in np.linspace(0.0, P, 13):
        for k in (1, 2, 7):
            assert f.strains(t + k * P) == pytest.approx(f.strains(t), abs=1e-13)
            assert f.rates(t + k * P) == pytest.approx(f.rates(t), abs=1e-10)
        assert f.rates(t)[0] == 0.0 and f.strains(t)[0] == 0.0
    assert max(abs(f.strains(t)[1]) for t in np.linspace(0, P, 1001)) == pytest.approx(0.04, rel=1e-4)
    assert f.cycle_index(0.0) == 0
    assert f.cycle_index(0.5 * P) == 0
    Pf = f.period  # cycle boundaries are the floats k * f.period
    for k in range(1, 50):
        assert f.cycle_index(k * Pf) == k
        assert f.cycle_index(math.nextafter(k * Pf, -math.inf)) == k - 1


# --------------------------------------------------------------------------
# AO
# --------------------------------------------------------------------------
AO_CASES = [
    dict(rate=1.0, gamma0=0.01, Gamma=0.01, n=1, alpha=0.5),
    dict(rate=1.0, gamma0=0.01, Gamma=0.01, n=3, alpha=0.3),
    dict(rate=0.7, gamma0=0.02, Gamma=0.03, n=2, alpha=0.9),
]


@pytest.mark.parametrize("p", AO_CASES)
def test_ao_boundaries_exact_and_right_continuous(p):
    f = AlternatingOscillatory(**p)
    T = p["Gamma"] / p["rate"]
    t = 0.0
    for k in range(500):
        sw = f.next_boundary(t)
        assert sw == k * T + p["alpha"] * T
        assert f.in_primary_phase(sw)
        assert not f.in_primary_phase(math.nextafter(sw, -math.inf))
        assert f.rates(sw) == (p["rate"] / (1 - p["alpha"]), 0.0)
        start = f.next_boundary(sw)
        assert start == (k + 1) * T
        assert not f.in_primary_phase(start)
        assert f.in_primary_phase(math.nextafter(start, -math.inf))
        assert f.cycle_index(start) == k + 1
        assert f.rates(start)[0] == 0.0
        assert f.rates(start)[1] == pytest.approx(p["gamma0"] * f.angular_frequency)
        # strictly increasing and from the interior of a phase too
        assert f.next_boundary(0.5 * (sw + start)) == start
        t = start


@pytest.mark.parametrize("p", AO_CASES)
def test_ao_mean_primary_rate_and_strain_per_cycle(p):
    f = AlternatingOscillatory(**p)
    T = f.period
    assert T == pytest.approx(p["Gamma"] / p["rate"])
    for k in (0, 1, 17):
        dxy, dzy = strain_increment(f, k * T, (k + 1) * T)
        assert dxy == pytest.approx(p["Gamma"], rel=1e-9)
        assert dxy / T == pytest.approx(p["rate"], rel=1e-9)
        assert dzy == pytest.approx(0.0, abs=1e-15)
        # independent check: midpoint-rule average of rate_xy over the cycle
        N = 20000
        ts = k * T + (np.arange(N) + 0.5) * T / N
        mean = np.mean([f.rates(float(s))[0] for s in ts])
        assert mean == pytest.approx(p["rate"], rel=1e-3)


@pytest.mark.parametrize("p", AO_CASES)
def test_ao_n_full_periods_and_phase_contents(p):
    f = AlternatingOscillatory(**p)
    T, a, n = f.period, p["alpha"], p["n"]
    assert f.angular_frequency == pytest.approx(2 * math.pi * n / (a * T))
    for k in (0, 3):
        t0, sw, t1 = k * T, k * T + a * T, (k + 1) * T
        # oscillatory phase: strain_zy = gamma0 sin(w (t - t0)), 2n-1 interior zeros
        ts = np.linspace(t0, sw, 4001)[1:-1]
        zy = np.array([f.strains(float(s))[1] for s in ts])
        assert np.max(np.abs(zy)) == pytest.approx(p["gamma0"], rel=1e-3)
        sign_changes = np.count_nonzero(np.diff(np.sign(zy)) != 0)
        assert sign_changes == 2 * n - 1
        assert all(f.rates(float(s))[0] == 0.0 for s in ts)
        assert all(f.strains(float(s))[0] == pytest.approx(k * p["Gamma"]) for s in ts[::50])
        # returns to 0 at the end of the oscillatory phase (left limit and at switch)
        left = f.strains(math.nextafter(sw, -math.inf))[1]
        assert left == pytest.approx(0.0, abs=1e-12 * p["gamma0"] + 1e-15)
        assert f.strains(sw)[1] == 0.0
        # primary phase: no cross shear at all
        tp = np.linspace(sw, t1, 500, endpoint=False)
        for s in tp:
            r = f.rates(float(s))
            assert r == (p["rate"] / (1 - a), 0.0)
            assert f.strains(float(s))[1] == 0.0


def test_ao_comparable_frequency():
    f = AlternatingOscillatory(rate=1.0, gamma0=0.02, Gamma=0.05, n=4, alpha=0.5)
    assert f.comparable_frequency == pytest.approx(2 * math.pi * 4 * 0.02 / 0.05)
    assert f.primary_rate == pytest.approx(2.0)


# --------------------------------------------------------------------------
# Controlled
# --------------------------------------------------------------------------
def test_controlled_initially_equals_so():
    c = ControlledOscillatory(rate=1.5, gamma0=0.01, omega=4.0)
    so = SimpleOscillatory(rate=1.5, gamma0=0.01, omega=4.0)
    for t in np.linspace(0, 2, 11):
        assert c.strains(t) == pytest.approx(so.strains(t), abs=1e-15)
        assert c.rates(t) == pytest.approx(so.rates(t), abs=1e-12)
    assert c.next_boundary(0.0) == math.inf


def test_controlled_omega_change_keeps_phase_and_continuity():
    c = ControlledOscillatory(rate=1.0, gamma0=0.01, omega=1.0)
    tc = 0.0123
    before = c.strains(tc)
    theta = 100.0 * tc  # w = 1*1/0.01
    c.set_command(tc, omega=3.0)
    assert c.omega == 3.0 and c.angular_frequency == pytest.approx(300.0)
    assert c.strains(tc)[1] == pytest.approx(before[1], abs=1e-16)
    assert c.strains(math.nextafter(tc, -math.inf))[1] == pytest.approx(before[1], abs=1e-14)
    # phase kept: strain_zy = gamma0 sin(theta + w_new (t - tc)), no offset
    for t in (tc, tc + 0.001, tc + 0.05):
        assert c.strains(t)[1] == pytest.approx(0.01 * math.sin(theta + 300.0 * (t - tc)), abs=1e-15)
    # the cross rate jumps by the frequency ratio at the command time
    assert c.rates(tc)[1] == pytest.approx(3.0 * 1.0 * math.cos(theta))
    assert c.rates(math.nextafter(tc, -math.inf))[1] == pytest.approx(math.cos(theta))
    assert c.next_boundary(0.0) == tc
    assert c.next_boundary(tc) == math.inf


def test_controlled_gamma0_change_continuity():
    c = ControlledOscillatory(rate=1.0, gamma0=0.01, omega=2.0)
    tc = 0.0071
    before = c.strains(tc)[1]
    assert abs(before) > 1e-3
    c.set_command(tc, gamma0=0.03)
    assert c.gamma0 == 0.03
    assert c.angular_frequency == pytest.approx(2.0 / 0.03)
    assert c.strains(tc)[1] == pytest.approx(before, abs=1e-16)
    # after the change the oscillation has the new amplitude about a fixed offset
    P = 2 * math.pi / c.angular_frequency
    zs = [c.strains(tc + s)[1] for s in np.linspace(0, P, 2001)]
    assert (max(zs) - min(zs)) / 2 == pytest.approx(0.03, rel=1e-5)
    # strain history before the command is unchanged
    assert c.strains(0.003)[1] == pytest.approx(0.01 * math.sin(200.0 * 0.003), abs=1e-16)
    # chained commands keep continuity at every command time
    for tcn, kw in ((0.02, dict(omega=7.0)), (0.02, dict(gamma0=0.001)), (0.05, dict(omega=0.0))):
        b = c.strains(tcn)[1]
        c.set_command(tcn, **kw)
        assert c.strains(tcn)[1] == pytest.approx(b, abs=1e-16)
    # omega = 0: cross strain frozen
    assert c.strains(0.9)[1] == pytest.approx(c.strains(0.05)[1], abs=1e-16)
    assert c.rates(0.9) == (1.0, 0.0)


def test_controlled_rejects_out_of_order_and_bad_values():
    c = ControlledOscillatory()
    c.set_command(0.5, omega=2.0)
    with pytest.raises(ValueError, match="non-decreasing"):
        c.set_command(0.4, omega=3.0)
    with pytest.raises(ValueError, match="omega"):
        c.set_command(0.6, omega=-1.0)
    with pytest.raises(ValueError, match="gamma0"):
        c.set_command(0.6, gamma0=float("nan"))
    c.set_command(0.5, gamma0=0.02)  # equal time is allowed
    assert c.gamma0 == 0.02 and c.command_times == (0.5,)


# --------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------
def test_make_flow_unknown_name_lists_valid():
    with pytest.raises(ValueError) as e:
        make_flow("shear")
    for n in FLOW_NAMES:
        assert n in str(e.value)
    assert set(FLOW_NAMES) == {"SS", "SO", "biaxial", "AO", "oscillation", "controlled"}


def test_make_flow_unknown_parameter_lists_valid():
    with pytest.raises(ValueError) as e:
        make_flow("AO", rate=1.0, omega=2.0)
    msg = str(e.value)
    assert "'omega'" in msg
    for p in ("rate", "gamma0", "Gamma", "n", "alpha"):
        assert p in msg


@pytest.mark.parametrize(
    "name, pname, value",
    [
        ("SS", "rate", 0.0),
        ("SS", "rate", -1.0),
        ("SO", "rate", float("inf")),
        ("SO", "gamma0", -0.01),
        ("SO", "omega", -2.0),
        ("SO", "omega", float("nan")),
        ("biaxial", "omega_pri", -1.0),
        ("biaxial", "delta", float("inf")),
        ("AO", "alpha", 0.0),
        ("AO", "alpha", 1.0),
        ("AO", "alpha", 1.5),
        ("AO", "n", 0),
        ("AO", "n", 1.5),
        ("AO", "Gamma", 0.0),
        ("AO", "Gamma", -0.02),
        ("oscillation", "gamma0", -1.0),
        ("controlled", "omega", -0.1),
    ],
)
def test_make_flow_bad_values_name_parameter_and_value(name, pname, value):
    with pytest.raises(ValueError) as e:
        make_flow(name, **{pname: value})
    msg = str(e.value)
    assert repr(pname) in msg
    assert repr(value) in msg


def test_make_flow_accepts_valid_and_integral_n():
    f = make_flow("AO", n=2.0, alpha=0.25)
    assert isinstance(f, AlternatingOscillatory) and f.n == 2 and isinstance(f.n, int)
    assert make_flow("so", omega=0.0).rates(1.0) == (1.0, 0.0)


@pytest.mark.parametrize("key", list(FLOWS))
def test_peak_rate_bounds_the_sampled_rates_and_is_reached(key):
    """Each protocol answers its own peak rate: no sampled |rate| exceeds it, and the sampled
    maximum comes within 1 % of it (the bound is tight, so the engine's dt cap is not loose)."""
    f = FLOWS[key]()
    ts = np.linspace(0.0, 0.3, 30001)
    sampled = max(max(abs(r) for r in f.rates(t)) for t in ts)
    if key == "controlled":  # the bound is the current command's: sample after the last command
        ts = np.linspace(f.last_command_time, f.last_command_time + 20.0, 30001)
        sampled = max(max(abs(r) for r in f.rates(t)) for t in ts)
    assert sampled <= f.peak_rate() * (1 + 1e-12)
    assert sampled >= 0.99 * f.peak_rate()


@pytest.mark.parametrize("key", list(FLOWS))
def test_parameter_table_is_each_protocols_own(key):
    f = FLOWS[key]()
    assert FLOW_PARAMS[key] == type(f).param_names() == tuple(f.params())
    rebuilt = make_flow(key, **{k: f.params()[k] for k in FLOW_PARAMS[key]})
    assert rebuilt.params() == f.params()



@pytest.mark.parametrize("name, params, amplitude", [
    ("SS", {}, 0.0),
    ("SO", {"gamma0": 0.02}, 0.02),
    ("SO", {"gamma0": 0.02, "omega": 0.0}, 0.0),  # SO at zero frequency is steady shear
    ("oscillation", {"gamma0": 0.03}, 0.03),
    ("biaxial", {"gamma0": 0.01, "omega": 0.0, "omega_pri": 2.0}, 0.01),
    ("biaxial", {"gamma0": 0.01, "omega": 0.0, "omega_pri": 0.0}, 0.0),
    ("AO", {"gamma0": 0.05}, 0.05),
    ("controlled", {"gamma0": 0.01}, 0.01),
])
def test_each_protocol_answers_its_oscillation_amplitude(name, params, amplitude):
    assert make_flow(name, **params).oscillation_amplitude() == amplitude


def test_the_controlled_amplitude_follows_the_command():
    c = make_flow("controlled", gamma0=0.01, omega=1.0)
    c.set_command(1.0, omega=0.0)
    assert c.oscillation_amplitude() == 0.0
    c.set_command(2.0, omega=2.0, gamma0=0.03)
    assert c.oscillation_amplitude() == 0.03


def test_the_scene_and_the_protocols_share_each_parameter_rule():
    """One statement of each parameter (protocols.flows_params.PARAM_RULES): the scene's defaults
    are the protocols' and a value just past a bound is refused by both, naming the parameter."""
    from protocols.flows_params import PARAM_RULES
    from sim_server.scene import SceneError, load_scene

    for name in FLOW_NAMES:
        scene = load_scene("steady-shear", [f"protocol.name={name}"])
        assert scene.protocol.params == make_flow(name).params()
        for pname in FLOW_PARAMS[name]:
            rule = PARAM_RULES[pname]
            for bad in ([rule.gt] if rule.gt is not None else []) + ([rule.ge - 1] if rule.ge is not None else []) + \
                    ([rule.lt] if rule.lt is not None else []):
                with pytest.raises(ValueError, match=repr(pname)):
                    make_flow(name, **{pname: bad})
                with pytest.raises(SceneError, match=f"protocol.{pname}: must be"):
                    load_scene("steady-shear", [f"protocol.name={name}", f"protocol.{pname}={bad!r}"])
