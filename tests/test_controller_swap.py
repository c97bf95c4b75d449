"""Bumpless transfer: a second plugin instance takes over mid-run via state() / load_state()."""
from __future__ import annotations

import math

import numpy as np
import pytest

from controller.gain_scheduled import GainScheduledPI
from controller.pid import PIDController
from controller.plugin import Measurement
from protocols import surrogate as sg

DT = 0.05
PLANT = sg.SurrogateParams(a_lo=0.86, a_hi=0.42, strain_scale=0.3, noise_rel=0.05, noise_corr_strain=0.1,
                           noise_n=100)
PID_A = {"kp": 0.0083, "ki": 0.034, "median_k": 3, "filter_strain": 0.05}


def run_with_swap(new_factory, new_params, swap_tick=200, ticks=300, setpoint=200.0, handover="state", seed=3):
    """Loop on the surrogate; at ``swap_tick`` the running pid hands over to a new instance."""
    rng = np.random.default_rng(seed)
    ctl = PIDController()
    ctl.configure(PID_A)
    st = sg.initial_state(0.0, None, PLANT)
    u = 0.0
    us = []
    for k in range(ticks):
        st, y = sg.surrogate_step(st, u, DT, PLANT, rng)
        if k == swap_tick:
            new = new_factory()
            new.configure(new_params)
            if handover == "state":
                new.load_state(ctl.state())
            elif handover == "omega":
                new.load_state({"omega": u})  # what the host knows from the wire alone
            ctl = new
        m = Measurement(tick=k, time=st.strain, strain_xy=st.strain, eta_r=y, sigma_xy=y, sigma_zy=0.0,
                        dissipation_per_strain=y, omega_applied=u, gamma0=0.01, setpoint=setpoint, dt_strain=DT)
        u = ctl.step(m).omega
        us.append(u)
    return np.array(us)


def typical_move(us, swap_tick):
    """The largest tick-to-tick move of the settled loop before the swap (noise-driven)."""
    return float(np.max(np.abs(np.diff(us[swap_tick - 80:swap_tick]))))


@pytest.mark.parametrize("factory,params,handover", [
    (PIDController, {"kp": 0.02, "ki": 0.08, "kd": 0.002, "b": 1.0, "median_k": 3, "filter_strain": 0.05}, "state"),
    (PIDController, {"kp": 0.02, "ki": 0.08, "b": 1.0}, "omega"),
    (GainScheduledPI, {"plant": PLANT.to_dict(), "median_k": 3, "filter_strain": 0.05}, "state"),
    (GainScheduledPI, {"plant": PLANT.to_dict()}, "omega"),
])
def test_swap_is_bumpless(factory, params, handover):
    """Bound: the jump at the swap tick is no larger than the largest move of the settled loop in
    the 80 ticks before it (noise-driven moves), plus 1e-9. The new controller has 2.4x the gain,
    a classic b = 1 and (for two cases) no knowledge of the filter; without the hand-over its first
    output would be ~kp * eta_r away, checked below so the bound is seen to discriminate."""
    swap = 200
    us = run_with_swap(factory, params, swap, handover=handover)
    jump = abs(us[swap] - us[swap - 1])
    assert jump <= typical_move(us, swap) + 1e-9
    # afterwards the new controller still holds the set point (no slow drift from a bad hand-over)
    assert abs(us[-50:].mean() - sg.omega_for_eta(200.0, None, PLANT)) < 0.3


def test_a_transfer_without_state_bumps_so_the_bound_discriminates():
    # a fresh PID that is not told the applied omega and whose integrator starts at zero
    class Naive(PIDController):
        def load_state(self, state):
            pass

        def step(self, m):
            if self._u is None:
                self._u, self._i, self._needs_init = 0.0, 0.0, False
            return super().step(m)

    swap = 200
    us = run_with_swap(Naive, {"kp": 0.02, "ki": 0.08, "b": 1.0}, swap, handover="none")
    assert abs(us[swap] - us[swap - 1]) > 3 * typical_move(us, swap)


def test_state_is_json_ready_and_round_trips():
    import json

    c = PIDController()
    c.configure(PID_A)
    for k in range(5):
        c.step(Measurement(k, k * DT, (k + 1) * DT, 300.0 - k, 300.0, 0.0, 300.0, 1.0, 0.01, 200.0, DT))
    st = json.loads(json.dumps(c.state()))
    d = PIDController()
    d.configure(PID_A)
    d.load_state(st)
    m = Measurement(5, 5 * DT, 6 * DT, 290.0, 290.0, 0.0, 290.0, 1.0, 0.01, 200.0, DT)
    assert d.step(m).omega == pytest.approx(c.state()["omega"], abs=1e-12)
    assert math.isfinite(d.telemetry()["filtered"])
