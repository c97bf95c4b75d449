"""Built-in plugin extremum-seeking: finds the omega of minimum dissipation W on the surrogate."""
from __future__ import annotations

import numpy as np
import pytest

from controller.design import closed_loop_surrogate
from controller.extremum_seeking import ExtremumSeeking
from controller.plugin import Measurement
from protocols import surrogate as sg

PLANT = sg.SurrogateParams(noise_rel=0.05, noise_corr_strain=0.1, noise_n=100)
W_GRID = np.linspace(0.0, 6.0, 6001)
W_VAL = np.array([sg.dissipation_per_strain(sg.eta_ss(w, None, PLANT), w, None, PLANT) for w in W_GRID])
W_OPT, W_MIN = float(W_GRID[np.argmin(W_VAL)]), float(W_VAL.min())


@pytest.mark.parametrize("start", [0.3, 4.0])
def test_converges_to_the_dissipation_minimum_from_either_side(start):
    """Tolerance: W is flat at its minimum (W(omega_opt +- 0.2) is within ~1.5 % of W_min), and the
    dither (amplitude 0.25) itself costs ~a^2 W''/4 ~ 0.5 %; so the mean omega over the last 40
    strain (20 dither periods, averaging the 5 % plant noise) must be within 0.2 of the true
    argmin and its W within 2 % of W_min. Starting points on both sides rule out luck."""
    cl = closed_loop_surrogate(ExtremumSeeking, {}, PLANT, [], start, 0.05, 100.0, rng=np.random.default_rng(4))
    tail = cl.strain > 60.0
    w_mean = float(cl.u[tail].mean())
    assert abs(w_mean - W_OPT) < 0.2, (w_mean, W_OPT)
    w_at = sg.dissipation_per_strain(sg.eta_ss(w_mean, None, PLANT), w_mean, None, PLANT)
    assert w_at < 1.02 * W_MIN
    # without descent it stays where it started (the test can fail)
    still = closed_loop_surrogate(ExtremumSeeking, {"gain": 0.0}, PLANT, [], start, 0.05, 100.0,
                                  rng=np.random.default_rng(4))
    assert abs(float(still.u[tail].mean()) - W_OPT) > 1.0


def test_bumpless_start_and_parameter_checks():
    es = ExtremumSeeking()
    es.load_state({"omega": 2.5})
    m = Measurement(0, 0.0, 0.05, 200.0, 200.0, 0.0, 300.0, 9.0, 0.01, 200.0, 0.05)
    assert es.step(m).omega == pytest.approx(2.5, abs=1e-12)  # first output: the applied omega
    assert es.step(m).omega == pytest.approx(2.5 + 0.25 * np.sin(2 * np.pi * 0.05 / 2.0), abs=1e-9)
    assert ExtremumSeeking().step(m).omega == pytest.approx(9.0, abs=1e-12)  # takes over from omega_applied
    with pytest.raises(ValueError, match="'setpoint'"):
        ExtremumSeeking().configure({"setpoint": 1.0})
    with pytest.raises(ValueError, match="amplitude"):
        ExtremumSeeking().configure({"amplitude": 0.0})
