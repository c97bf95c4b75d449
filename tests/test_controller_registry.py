"""Plugin discovery through entry points, including a third-party package installed for the test."""
from __future__ import annotations

import importlib
import importlib.metadata as md
import subprocess
import sys
from pathlib import Path

import pytest

from controller import registry
from controller.plugin import ControllerPlugin, Measurement

FIXTURE = Path(__file__).parent / "fixtures" / "thirdparty_plugin"
DIST = "shearloop-tp-fixture"


def _pip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", "-q", *args],
                          capture_output=True, text=True, timeout=120)


def test_builtins_are_declared_as_entry_points():
    eps = {ep.name: ep.value for ep in md.entry_points(group="shearloop.controllers")}
    assert eps.get("pid") == "controller.pid:PIDController"
    assert eps.get("gain-scheduled") == "controller.gain_scheduled:GainScheduledPI"
    assert eps.get("extremum-seeking") == "controller.extremum_seeking:ExtremumSeeking"
    av = registry.available()
    builtins = ("pid", "gain-scheduled", "extremum-seeking")
    assert set(builtins) <= set(av)
    assert all(av[n] and not av[n].startswith("<") for n in builtins)
    for n in builtins:
        assert isinstance(registry.load(n), ControllerPlugin)
    p = registry.load("pid", {"kp": 0.02})
    assert isinstance(p, ControllerPlugin) and p.params["kp"] == 0.02


def test_unknown_plugin_error_lists_the_installed_ones():
    with pytest.raises(registry.PluginNotFound) as ei:
        registry.load("no-such-controller")
    msg = str(ei.value)
    assert "'no-such-controller'" in msg and "pid" in msg and "gain-scheduled" in msg
    with pytest.raises(ValueError, match="'bogus'"):
        registry.load("pid", {"bogus": 1})


@pytest.fixture
def thirdparty():
    """Install the throw-away plugin package into this venv; uninstall it afterwards."""
    r = _pip("install", "--no-build-isolation", "--no-index", "--no-deps", str(FIXTURE))
    assert r.returncode == 0, r.stderr
    importlib.invalidate_caches()
    try:
        yield
    finally:
        r = _pip("uninstall", "-y", DIST)
        importlib.invalidate_caches()
        sys.modules.pop("shearloop_tp_fixture", None)
        assert r.returncode == 0, r.stderr


def test_thirdparty_plugin_is_discovered_loaded_and_removed(thirdparty):
    assert "tp-relay" in registry.available()
    assert "third-party" in registry.available()["tp-relay"]
    p = registry.load("tp-relay", {"omega_high": 7.0})
    m = Measurement(0, 0.0, 0.05, 300.0, 300.0, 0.0, 300.0, 1.0, 0.01, 200.0, 0.05)
    assert p.step(m).omega == 7.0
    with pytest.raises(ValueError, match="'nope'"):
        p.configure({"nope": 1})
    # the listing command shows it too
    out = subprocess.run([sys.executable, "-m", "controller.command", "controllers"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and "tp-relay" in out.stdout and "pid" in out.stdout


def test_thirdparty_plugin_is_gone_after_uninstall():
    # runs after the fixture's teardown (file order); also true if it never ran
    assert "tp-relay" not in registry.available()
    with pytest.raises(registry.PluginNotFound):
        registry.load("tp-relay")
