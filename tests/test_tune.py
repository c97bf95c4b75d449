"""shearloop tune: identification, SIMC design with python-control, margins, closed loop."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from controller import design as dz
from controller.pid import PIDController
from protocols import surrogate as sg
from shearloop import tune


@pytest.fixture(scope="module")
def result():
    return tune.run_tune(tune.load_tune_scene("extruder-surrogate"))


def test_identification_matches_the_surrogate(result):
    sp, w = result.surrogate, result.omega_op
    assert result.model.gain < 0
    # the FOPDT gain is the secant over the +-30 % step around omega*: within 25 % of the local slope
    assert result.model.gain == pytest.approx(sg.d_eta_ss_d_omega(w, result.scene.phi, sp), rel=0.25)
    # tau between the relaxation strains at the two ends of the step; theta about half a window
    taus = sorted(sg.relaxation_strain(x, sp) for x in (result.step.u0, result.step.u1))
    assert 0.8 * taus[0] < result.model.tau < 1.2 * taus[1]
    assert 0.0 <= result.model.theta < 2 * result.design.dt


def test_design_has_margins_and_a_stable_closed_loop(result):
    g = result.margins
    assert g.stable and g.max_pole < 0.95
    assert g.gm >= 2.0 and g.pm >= 45.0
    assert math.isfinite(g.w_pm) and g.w_pm > 0
    # linear step: reaches the set point without large overshoot
    assert result.metrics_linear["overshoot_pct"] < 20 and abs(result.linear.y[-1] - 1.0) < 0.02
    # nonlinear, noisy surrogate through the scene's set-point schedule: each held within 3 %
    for seg in result.segments:
        assert abs(seg["final_error_pct"]) < 3.0, seg
        assert seg["reach_strain"] < 4.0, seg


def test_margins_can_fail_and_design_detunes():
    m = dz.FOPDT(gain=-100.0, tau=0.25, theta=0.03, y0=200.0, u0=1.5)
    d = dz.simc_pid(m, 0.05)
    hot = replace(d, kp=30 * d.kp, ki=30 * d.ki)
    mh = dz.margins(m, hot)
    assert not mh.stable and mh.gm < 1.0
    d2, m2 = dz.design_pid(m, 0.05, tau_c=1e-3)  # far too aggressive a request
    assert m2.gm >= 2.0 and m2.pm >= 45.0 and d2.tau_c > 1e-3


def test_margins_agree_with_a_brute_force_nyquist_check():
    import control

    m = dz.FOPDT(gain=-100.0, tau=0.25, theta=0.03, y0=200.0, u0=1.5)
    d = dz.simc_pid(m, 0.05)
    g = dz.margins(m, d)
    lo = dz.loop_transfer(m, d)
    # the loop gain at the reported phase crossover is 1/gm
    mag = abs(complex(np.asarray(control.frequency_response(lo, [g.w_gm]).complex).ravel()[0]))
    assert mag == pytest.approx(1.0 / g.gm, rel=1e-3)
    # scaling the gain by the margin puts a closed-loop pole on the unit circle
    edge = dz.margins(m, replace(d, kp=g.gm * d.kp * 0.98, ki=g.gm * d.ki * 0.98))
    assert edge.max_pole < 1.0
    over = dz.margins(m, replace(d, kp=g.gm * d.kp * 1.02, ki=g.gm * d.ki * 1.02))
    assert over.max_pole > 1.0


def test_cli_prints_table_and_params_and_writes_json_and_plot(tmp_path, capsys):
    out_json, out_png = tmp_path / "tune.json", tmp_path / "tune.png"
    rc = tune.main(["--scene", "extruder-surrogate", "--setpoint", "180", "--out", str(out_json),
                    "--plot", str(out_png)])
    text = capsys.readouterr().out
    assert rc == 0
    for word in ("FOPDT gain K", "gain margin", "phase margin", "closed loop", "stable", "--param kp="):
        assert word in text
    line = [ln for ln in text.splitlines() if "--param kp=" in ln][0]
    params = dict(tok.split("=", 1) for tok in line.split() if "=" in tok)
    c = PIDController()
    c.configure({k: (v if k in ("direction", "anti_windup") else float(v)) for k, v in params.items()})
    doc = json.loads(out_json.read_text())
    assert doc["plugin"] == "pid" and doc["margins"]["stable"] is True
    assert doc["params"]["kp"] == pytest.approx(float(params["kp"]), rel=1e-5)
    assert doc["params"]["rate_limit"] <= 1.0 / 0.05  # the scene's max_step per interval
    PIDController().configure(doc["params"])
    assert out_png.stat().st_size > 10_000


def test_cli_rejects_an_unreachable_setpoint(capsys):
    assert tune.main(["--setpoint", "5000"]) == 2
    assert "not reachable" in capsys.readouterr().err


def test_identification_warns_when_the_step_is_buried_in_noise(result):
    assert result.warnings == []
    noisy = sg.DEFAULT_PARAMS.replace(noise_rel=1.5, noise_corr_strain=0.3)
    data = dz.surrogate_step_test(noisy, 1.5, 1.6, 0.05, strain_after=3.0, rng=np.random.default_rng(2))
    assert any("noise" in w for w in dz.identification_warnings(dz.fit_fopdt(data), data))
