"""Scene files: loading, overrides, round-trips and error messages."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from sim_server.scene import (
    PROTOCOL_PARAMS,
    Scene,
    SceneError,
    dumps_toml,
    list_scenes,
    load_scene,
    parse_override,
    scene_from_dict,
)

BUILTINS = [name for name, _ in list_scenes()]

EXPECTED_BUILTINS = {
    "steady-shear", "frictionless", "contact-only", "so", "squeeze-only",
    "lfdem-reference", "ao", "biaxial", "random-organization",
}


def write(tmp_path: Path, text: str, name: str = "custom.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def error_of(*args, **kwargs) -> str:
    with pytest.raises(SceneError) as info:
        load_scene(*args, **kwargs)
    msg = str(info.value)
    assert "Traceback" not in msg and "pydantic" not in msg.lower()
    assert "Input should be" not in msg  # raw pydantic wording never leaks
    return msg


# ---------------------------------------------------------------------------
# built-in scenes
# ---------------------------------------------------------------------------

def test_list_scenes_sorted_with_descriptions():
    scenes = list_scenes()
    assert [n for n, _ in scenes] == sorted(n for n, _ in scenes)
    assert EXPECTED_BUILTINS <= set(BUILTINS)
    for name, desc in scenes:
        assert desc.strip(), f"{name} has no description"
        assert "\n" not in desc


@pytest.mark.parametrize("name", BUILTINS)
def test_every_builtin_loads(name):
    scene = load_scene(name)
    assert isinstance(scene, Scene)
    assert scene.name == name
    assert scene.source == f"builtin:{name}"
    assert scene.description
    if scene.control is None:  # closed-loop scenes (extruder*) are sized for live runs
        assert scene.system.n == 500
        assert scene.run.strain == 2.0
    assert set(scene.protocol.params) == set(PROTOCOL_PARAMS[scene.protocol.name])
    assert isinstance(scene.system.n, int) and isinstance(scene.system.phi, float)


@pytest.mark.parametrize("name", BUILTINS)
def test_to_dict_round_trips_through_load(name, tmp_path):
    scene = load_scene(name)
    data = scene.to_dict()
    text = dumps_toml(data)
    assert tomllib.loads(text) == data  # TOML-serialisable
    again = load_scene(write(tmp_path, text, f"{name}-copy.toml"))
    assert again.to_dict() == data
    assert again.name == name  # the name key wins over the file stem
    assert scene_from_dict(data).to_dict() == data
    assert hash(again) == hash(scene)


def test_steady_shear_contents():
    s = load_scene("steady-shear")
    assert s.effects() == ["lubrication", "stokes_drag", "contacts", "friction", "rotation"]
    assert s.lubrication.model == "full"
    assert (s.contacts.kn, s.contacts.kt, s.contacts.mu) == (1e7, 5e6, 1.0)
    assert s.protocol.name == "SS" and s.protocol.params == {"rate": 1.0}
    assert s.run.preshear == 0.5


def test_builtin_variants():
    assert load_scene("frictionless").effects() == ["lubrication", "stokes_drag", "contacts", "rotation"]
    assert load_scene("frictionless").contacts.mu == 0.0
    assert load_scene("contact-only").effects() == ["stokes_drag", "contacts", "friction", "rotation"]
    assert load_scene("squeeze-only").lubrication.model == "squeeze"
    so = load_scene("so").protocol
    assert so.name == "SO" and so.params == {"rate": 1.0, "gamma0": 0.01, "omega": 2.0}
    ao = load_scene("ao").protocol
    assert ao.name == "AO" and ao.params == {"rate": 1.0, "gamma0": 0.01, "Gamma": 0.01, "n": 1, "alpha": 0.8}
    assert isinstance(ao.params["n"], int)
    bi = load_scene("biaxial").protocol
    assert bi.name == "biaxial" and set(bi.params) == {"rate", "gamma0", "omega", "omega_pri", "delta"}
    ro = load_scene("random-organization")
    assert ro.protocol.name == "oscillation"
    assert ro.protocol.params == {"rate": 1.0, "gamma0": 0.01, "omega": 1.0}
    assert ro.run.preshear == 0.0
    ref = load_scene("lfdem-reference")
    assert ref.system.phi == 0.50 and ref.run.disp_max == 1e-3
    assert (ref.lubrication.delta, ref.lubrication.cutoff) == (1e-3, 0.5)


def test_scenes_are_frozen():
    s = load_scene("steady-shear")
    with pytest.raises(Exception):
        s.system.n = 3  # type: ignore[misc]
    with pytest.raises(Exception):
        s.rotation = False  # type: ignore[misc]


# ---------------------------------------------------------------------------
# defaults and presence rules
# ---------------------------------------------------------------------------

def test_minimal_file_uses_defaults_and_only_stokes_drag(tmp_path):
    """Stokes drag is the one effect a scene must name (an empty file is refused, naming it)."""
    with pytest.raises(SceneError, match="physics.stokes_drag: is required"):
        load_scene(write(tmp_path, "", "empty.toml"))
    s = load_scene(write(tmp_path, "[physics.stokes_drag]\n", "bare.toml"))
    assert s.name == "bare"  # defaults to the file stem
    assert s.effects() == ["stokes_drag"]
    assert s.rotation is False
    assert (s.system.n, s.system.phi, s.system.size_ratio, s.system.mixture, s.system.seed) == (
        500, 0.55, 1.4, "equal-volume", 1)
    assert s.protocol.name == "SS" and s.protocol.params == {"rate": 1.0}
    r = s.run
    assert (r.strain, r.preshear, r.disp_max, r.sample_every, r.integrator, r.solver, r.tol, r.max_iter) == (
        5.0, 1.0, 1e-3, 0.01, "euler", "cg", 1e-6, 2000)


def test_empty_tables_mean_present_with_defaults(tmp_path):
    text = "[physics.lubrication]\n[physics.stokes_drag]\n[physics.contacts]\nkn = 2e4\n[physics.rotation]\n"
    s = load_scene(write(tmp_path, text))
    assert s.lubrication.model == "full" and s.lubrication.delta == 1e-3 and s.lubrication.cutoff == 0.5
    assert s.stokes_drag.weight == 1.0
    assert s.contacts.kt == 1e4  # kn / 2
    assert s.contacts.mu == 1.0
    assert s.rotation is True


def test_present_false_and_false_value_mean_absent(tmp_path):
    text = (
        "[physics]\nstokes_drag = true\nrotation = false\ncontacts = true\n"
        "[physics.lubrication]\npresent = false\ndelta = 0.01\n"
    )
    s = load_scene(write(tmp_path, text))
    assert s.effects() == ["stokes_drag", "contacts", "friction"]
    assert s.lubrication is None and s.rotation is False


def test_protocol_defaults_filled():
    s = load_scene("steady-shear", ["protocol.name=biaxial"])
    assert s.protocol.params == {"rate": 1.0, "gamma0": 0.01, "omega": 1.0, "omega_pri": 0.0, "delta": 0.0}
    s = load_scene("steady-shear", ["protocol.name=controlled", "protocol.rate=2"])
    assert s.protocol.params == {"rate": 2.0, "gamma0": 0.01, "omega": 1.0}
    assert isinstance(s.protocol.params["rate"], float)


# ---------------------------------------------------------------------------
# overrides
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("text, expected", [
    ("physics.contacts.mu=0.5", (["physics", "contacts", "mu"], 0.5)),
    ("system.n=200", (["system", "n"], 200)),
    ("physics.lubrication=false", (["physics", "lubrication"], False)),
    ('physics.lubrication.model="squeeze"', (["physics", "lubrication", "model"], "squeeze")),
    ("protocol.name=SO", (["protocol", "name"], "SO")),  # bare word -> string
    (" run.tol = 1e-8 ", (["run", "tol"], 1e-8)),
])
def test_parse_override(text, expected):
    assert parse_override(text) == expected


@pytest.mark.parametrize("text, words", [
    ("physics.contacts.mu", "expected KEY=VALUE"),
    ("a..b=1", "empty part"),
    ("=1", "empty part"),
    ("sys tem.n=1", "not a valid key"),
])
def test_parse_override_malformed(text, words):
    with pytest.raises(SceneError) as info:
        parse_override(text)
    assert words in str(info.value)
    assert repr(text) in str(info.value)


def test_overrides_change_values():
    s = load_scene("steady-shear", ["physics.contacts.mu=0.5", "system.n=64", "run.integrator=midpoint",
                                    'physics.lubrication.model="squeeze"'])
    assert s.contacts.mu == 0.5
    assert s.system.n == 64
    assert s.run.integrator == "midpoint"
    assert s.lubrication.model == "squeeze"
    assert load_scene("steady-shear").contacts.mu == 1.0  # built-in untouched


def test_override_removes_effect():
    s = load_scene("steady-shear", ["physics.lubrication=false", "physics.rotation=false"])
    assert s.lubrication is None and not s.rotation
    assert s.effects() == ["stokes_drag", "contacts", "friction"]
    s = load_scene("steady-shear", ["physics.contacts.mu=0"])
    assert "friction" not in s.effects() and "contacts" in s.effects()
    s = load_scene("steady-shear", ["physics.lubrication.present=false"])
    assert s.lubrication is None


def test_override_switches_effect_back_on_keeping_settings():
    s = load_scene("squeeze-only", ["physics.lubrication=false", "physics.lubrication=true"])
    assert s.lubrication is not None and s.lubrication.model == "squeeze"


def test_override_creates_table(tmp_path):
    path = write(tmp_path, '[protocol]\nname = "SS"\n')
    s = load_scene(path, ["physics.rotation.present=true", "physics.contacts.kn=100", "physics.stokes_drag=true"])
    assert s.rotation is True
    assert s.contacts is not None and s.contacts.kn == 100.0 and s.contacts.kt == 50.0
    assert s.effects() == ["stokes_drag", "contacts", "friction", "rotation"]


def test_override_into_false_table_keeps_it_absent_until_present():
    s = load_scene("contact-only", ["physics.lubrication.delta=0.01"])
    assert s.lubrication is None
    s = load_scene("contact-only", ["physics.lubrication.delta=0.01", "physics.lubrication.present=true"])
    assert s.lubrication is not None and s.lubrication.delta == 0.01


def test_override_protocol_name_drops_unused_file_params():
    s = load_scene("so", ["protocol.name=SS"])
    assert s.protocol.params == {"rate": 1.0}
    msg = error_of("so", ["protocol.name=SS", "protocol.omega=3"])
    assert "protocol.omega: only used by" in msg


def test_override_errors_are_named_like_file_errors():
    msg = error_of("steady-shear", ["physics.contacts.mu=-1"])
    assert "scene 'steady-shear'" in msg
    assert "physics.contacts.mu: must be >= 0, got -1" in msg
    assert "override" in msg


def test_override_through_a_value_is_an_error():
    msg = error_of("steady-shear", ["system.n.x=1"])
    assert "system.n: is 500, not a table" in msg


def test_malformed_override_in_load_scene():
    msg = error_of("steady-shear", ["physics.contacts.mu"])
    assert "scene 'steady-shear'" in msg
    assert "'physics.contacts.mu'" in msg and "expected KEY=VALUE" in msg


# ---------------------------------------------------------------------------
# bad scenes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("text, key, problem", [
    # unknown keys, with suggestions
    ("[system]\nnn = 3\n", "system.nn", "unknown key (did you mean 'n'?)"),
    ("[sytem]\nn = 3\n", "sytem", "unknown key (did you mean 'system'?)"),
    ("[physics.lubricaton]\n", "physics.lubricaton", "unknown key (did you mean 'lubrication'?)"),
    ("[physics.contacts]\nmuu = 1\n", "physics.contacts.muu", "unknown key (did you mean 'mu'?)"),
    ("[protocol]\nname = 'AO'\ngamma = 0.1\n", "protocol.gamma", "unknown key (did you mean"),
    ("[physics.rotation]\nspin = true\n", "physics.rotation.spin", "unknown key (allowed: present)"),
    # wrong types
    ('[system]\nphi = "0.5"\n', "system.phi", "must be a number, got string '0.5'"),
    ("[system]\nphi = true\n", "system.phi", "must be a number, got boolean true"),
    ("[system]\nn = true\n", "system.n", "must be an integer, got boolean true"),
    ("[system]\nn = 500.0\n", "system.n", "must be an integer, got 500.0"),
    ("[run]\nsolver = 1\n", "run.solver", "must be 'cg', 'cg-jacobi', 'ldl' or 'direct', got 1"),
    ("system = 3\n", "system", "must be a table, got 3"),
    ("[physics]\ncontacts = 1.0\n", "physics.contacts", "must be a table or true/false, got 1.0"),
    ("[physics.contacts]\npresent = 'yes'\n", "physics.contacts.present", "must be true or false, got string 'yes'"),
    ("name = 3\n", "name", "must be a string, got 3"),
    # non-finite
    ("[physics.contacts]\nkn = inf\n", "physics.contacts.kn", "must be a finite number, got inf"),
    ("[physics.lubrication]\ndelta = nan\n", "physics.lubrication.delta", "must be a finite number, got nan"),
    ("[protocol]\nname = 'biaxial'\ndelta = -inf\n", "protocol.delta", "must be a finite number, got -inf"),
    # out of range
    ("[physics.contacts]\nmu = -1\n", "physics.contacts.mu", "must be >= 0, got -1"),
    ("[system]\nphi = 0.7\n", "system.phi", "must be < 0.64, got 0.7"),
    ("[system]\nphi = 0.64\n", "system.phi", "must be < 0.64, got 0.64"),  # the packing's limit, at the edge
    ("[system]\nphi = 0\n", "system.phi", "must be > 0, got 0"),
    ("[system]\nn = 1\n", "system.n", "must be >= 2, got 1"),
    ("[system]\nsize_ratio = 0.5\n", "system.size_ratio", "must be >= 1, got 0.5"),
    ("[physics.contacts]\nkt = -5\n", "physics.contacts.kt", "must be >= 0, got -5"),
    ("[run]\nmax_iter = 0\n", "run.max_iter", "must be >= 1, got 0"),
    ("[run]\ndisp_max = 0.0\n", "run.disp_max", "must be > 0, got 0.0"),
    ("[protocol]\nname = 'AO'\nalpha = 1.0\n", "protocol.alpha", "must be < 1, got 1.0"),
    ("[protocol]\nname = 'AO'\nn = 0\n", "protocol.n", "must be >= 1, got 0"),
    ("[protocol]\nrate = 0\n", "protocol.rate", "must be > 0, got 0"),
    # choices
    ("[protocol]\nname = 'XX'\n", "protocol.name", "must be 'SS', 'SO', 'biaxial', 'AO', 'oscillation' or 'controlled', got string 'XX'"),
    ("[protocol]\nname = 'ao'\n", "protocol.name",
     "must be 'SS', 'SO', 'biaxial', 'AO', 'oscillation' or 'controlled', got string 'ao' (did you mean 'AO'?)"),
    ("[system]\nmixture = 'equal-mass'\n", "system.mixture", "must be 'equal-volume' or 'equal-number', got string 'equal-mass'"),
    ("[physics.lubrication]\nmodel = 'partial'\n", "physics.lubrication.model", "must be 'full' or 'squeeze'"),
    ("[run]\nintegrator = 'rk4'\n", "run.integrator", "must be 'euler' or 'midpoint'"),
    # parameters not used by the protocol
    ("[protocol]\nname = 'SS'\nalpha = 0.5\n", "protocol.alpha", "only used by 'AO', not by 'SS'"),
    ("[protocol]\nname = 'SO'\nomega_pri = 1.0\n", "protocol.omega_pri", "only used by 'biaxial', not by 'SO'"),
    ("[protocol]\nname = 'AO'\nomega = 1.0\n", "protocol.omega",
     "only used by 'SO', 'biaxial', 'oscillation' and 'controlled', not by 'AO'"),
    ("[protocol]\ngamma0 = 0.1\n", "protocol.gamma0", "only used by 'SO', 'biaxial', 'AO', 'oscillation' and 'controlled'"),
])
def test_bad_scene_message(tmp_path, text, key, problem):
    path = write(tmp_path, text, "bad.toml")
    msg = error_of(path)
    assert f"scene file '{path}'" in msg
    assert f"{key}: {problem}" in msg


def test_several_problems_reported_together(tmp_path):
    path = write(tmp_path, "[system]\nphi = 0.9\nnn = 2\n[run]\ntol = -1\n")
    with pytest.raises(SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert "3 problems" in msg
    assert "system.phi: must be < 0.64, got 0.9" in msg
    assert "system.nn: unknown key (did you mean 'n'?)" in msg
    assert "run.tol: must be > 0, got -1" in msg
    assert [k for k, _ in info.value.problems] == ["system.phi", "system.nn", "run.tol"]


def test_type_error_inside_disabled_table_is_still_reported(tmp_path):
    msg = error_of(write(tmp_path, "[physics.lubrication]\npresent = false\ndelta = 'small'\n"))
    assert "physics.lubrication.delta: must be a number, got string 'small'" in msg


def test_toml_syntax_error_has_line(tmp_path):
    path = write(tmp_path, "[system]\nn = 5\nphi 0.5\n")
    msg = error_of(path)
    assert f"scene file '{path}'" in msg
    assert "invalid TOML" in msg and "line 3" in msg


def test_missing_file_lists_builtins(tmp_path):
    missing = tmp_path / "nope.toml"
    msg = error_of(str(missing))
    assert "not found" in msg and str(missing) in msg
    for name in EXPECTED_BUILTINS:
        assert name in msg


def test_unknown_builtin_name_suggests():
    msg = error_of("steady-shaer")
    assert "scene 'steady-shaer'" in msg
    assert "no such built-in scene (did you mean 'steady-shear'?)" in msg
    assert "frictionless" in msg


def test_scene_error_is_value_error():
    with pytest.raises(ValueError):
        load_scene("steady-shear", ["system.n=abc"])
    msg = error_of("steady-shear", ["system.n=abc"])
    assert "system.n: must be an integer, got string 'abc'" in msg


def test_values_are_plain_python_types():
    s = load_scene("ao")
    for value in [*s.system.model_dump().values(), *s.run.model_dump().values(), *s.protocol.params.values()]:
        assert type(value) in (int, float, str, bool)  # bool: run.stress_split
        if isinstance(value, float):
            assert math.isfinite(value)
