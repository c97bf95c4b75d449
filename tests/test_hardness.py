"""The stiffness check: limits per protocol, and the run summary flags contacts that are too soft."""
import pytest

from protocols.flows import make_flow
from sim_server.hardness import HARD_OVERLAP, overlap_limit, stiffness_warning
from sim_server.simulation import simulate
from tests.conftest import small_scene


@pytest.mark.parametrize("name, params, limit", [
    ("SS", {}, HARD_OVERLAP),
    ("SO", {"gamma0": 0.01, "omega": 3.0}, 0.01),
    ("AO", {"gamma0": 0.02, "Gamma": 0.01, "n": 1, "alpha": 0.8}, 0.02),
    ("oscillation", {"gamma0": 0.01, "omega": 1.0}, 0.01),
    ("SO", {"gamma0": 0.05, "omega": 1.0}, HARD_OVERLAP),  # large amplitude: the hard-sphere rule binds
    ("SO", {"gamma0": 0.0, "omega": 1.0}, HARD_OVERLAP),  # no oscillation
    ("SO", {"gamma0": 0.01, "omega": 0.0}, HARD_OVERLAP),  # no oscillation either
    ("biaxial", {"gamma0": 0.01, "omega": 0.0, "omega_pri": 3.0}, 0.01),  # primary-direction oscillation
])
def test_limits(name, params, limit):
    assert overlap_limit(make_flow(name, **params))[0] == pytest.approx(limit)


def test_warning_names_the_overlap_the_limit_and_the_fix():
    so = make_flow("SO", gamma0=0.01, omega=3.0)
    assert stiffness_warning(0.0099, so) is None
    w = stiffness_warning(0.05, so)
    assert "0.05 a exceeds 0.01 a" in w and "gamma0 = 0.01" in w and "physics.contacts.kn" in w and "5.0x" in w
    assert stiffness_warning(float("nan"), so) is None


def test_summary_flags_soft_contacts_only():
    """Same tiny dense run with soft and with stiff contacts: only the soft one is flagged, and the
    flagged overlap is the measured one."""
    base = {"system.n": 40, "system.phi": 0.56, "run.preshear": 0.1, "run.strain": 0.05,
            "run.sample_every": 0.01, "protocol.gamma0": 0.002}  # limit: 0.002 a
    soft = simulate(small_scene("so", **base, **{"physics.contacts.kn": 1e2})).summary
    stiff = simulate(small_scene("so", **base, **{"physics.contacts.kn": 1e7})).summary
    assert soft["max_overlap"] > 0.002 and f"{soft['max_overlap']:.3g} a" in soft["stiffness_warning"]
    assert stiff["max_overlap"] < 0.002 and stiff["stiffness_warning"] is None


def test_cli_summary_prints_the_warning():
    import io

    from shearloop.simulate import print_summary

    s = {"scene": "so", "n": 40, "phi": 0.56, "effects": ["contacts"], "integrator": "euler", "solver": "cg",
         "strain": 0.05, "preshear": 0.1, "samples": 5, "eta_r_mean": 50.0, "eta_r_sem": float("nan"),
         "steps": 10, "steps_per_strain": 100.0, "wall_s": 1.0, "wall_s_per_strain": 10.0, "max_overlap": 0.01}
    out = io.StringIO()
    print_summary({**s, "stiffness_warning": None}, out)
    assert "WARNING" not in out.getvalue()
    print_summary({**s, "stiffness_warning": "contacts too soft"}, out)
    assert "WARNING           contacts too soft" in out.getvalue()
