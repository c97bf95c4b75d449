"""Built-in plugins pid and gain-scheduled: unit behaviour and closed loop on the surrogate."""
from __future__ import annotations


import numpy as np
import pytest

from controller.design import closed_loop_surrogate
from controller.gain_scheduled import GainScheduledPI
from controller.pid import PIDController
from controller.plugin import Actuation, ControllerPlugin, Measurement
from protocols import surrogate as sg

DT = 0.05


def meas(eta, setpoint=100.0, omega=1.0, tick=0, dt=DT):
    return Measurement(tick=tick, time=tick * dt, strain_xy=(tick + 1) * dt, eta_r=eta, sigma_xy=eta, sigma_zy=0.0,
                       dissipation_per_strain=eta, omega_applied=omega, gamma0=0.01, setpoint=setpoint, dt_strain=dt)


def pid(**params):
    c = PIDController()
    c.configure({"median_k": 1, "filter_strain": 0.0, **params})  # unfiltered unless a test asks
    return c


def test_plugins_satisfy_the_protocol_and_reject_unknown_or_bad_parameters():
    for cls in (PIDController, GainScheduledPI):
        c = cls()
        assert isinstance(c, ControllerPlugin)
        with pytest.raises(ValueError, match=r"'kq'.*'zz'|'zz'.*'kq'"):
            c.configure({"kq": 1, "zz": 2})
        with pytest.raises(ValueError, match="omega_max"):
            c.configure({"omega_min": 5.0, "omega_max": 1.0})
        with pytest.raises(ValueError, match="median_k"):
            c.configure({"median_k": 0})
    with pytest.raises(ValueError, match="direction"):
        PIDController().configure({"direction": "sideways"})
    with pytest.raises(ValueError, match="kp"):
        PIDController().configure({"kp": -1})
    with pytest.raises(ValueError, match="kp"):
        PIDController().configure({"kp": float("nan")})
    with pytest.raises(ValueError):
        Actuation(omega=-1.0)


def test_sign_reverse_acting_raises_omega_when_viscosity_is_too_high():
    c = pid(kp=0.01, ki=0.1)
    u0 = c.step(meas(100.0, omega=1.0)).omega
    assert u0 == pytest.approx(1.0)  # bumpless start from the applied omega
    u = [c.step(meas(150.0, tick=k)).omega for k in range(1, 5)]
    assert u[0] > 1.0 and np.all(np.diff(u) > 0)
    d = pid(kp=0.01, ki=0.1, direction="direct")
    d.step(meas(100.0, omega=1.0))
    assert d.step(meas(150.0, tick=1)).omega < 1.0


def test_bumpless_start_and_load_state_from_any_plugin():
    for w in (0.0, 2.5, 7.0):
        c = pid(kp=0.05, ki=0.5, kd=0.01, b=1.0)
        c.load_state({"omega": w})  # the minimal hand-over the host builds from the wire
        assert c.step(meas(180.0, setpoint=100.0, omega=99.0)).omega == pytest.approx(w, abs=1e-12)
    g = GainScheduledPI()
    g.load_state({"omega": 3.0, "filtered": 150.0})
    assert g.step(meas(150.0, setpoint=100.0, omega=99.0)).omega == pytest.approx(3.0, abs=1e-12)
    with pytest.raises(ValueError, match="omega"):
        PIDController().load_state({"integral": 1.0})


def test_configure_while_running_does_not_bump():
    c = pid(kp=0.01, ki=0.1)
    for k in range(10):
        u = c.step(meas(150.0, tick=k)).omega
    c.configure({"kp": 0.05, "b": 1.0})  # 5x the gain and a new P reference
    assert c.step(meas(150.0, tick=10)).omega == pytest.approx(u, abs=1e-12)


def test_no_derivative_or_proportional_kick_on_setpoint_change():
    # derivative on measurement: a set-point step does not move a pure-D controller
    c = pid(kp=0.0, ki=0.0, kd=0.5)
    for k in range(5):
        u = c.step(meas(120.0, setpoint=100.0, tick=k)).omega
    assert c.step(meas(120.0, setpoint=200.0, tick=5)).omega == pytest.approx(u, abs=1e-12)
    # with b = 0 only the integral reacts: the first move is ki * dt * d(error), not kp * d(r)
    c = pid(kp=0.05, ki=0.1, kd=0.2, b=0.0)
    for k in range(5):
        u = c.step(meas(100.0, setpoint=100.0, tick=k)).omega
    u1 = c.step(meas(100.0, setpoint=60.0, tick=5)).omega
    assert abs(u1 - u) <= 0.1 * DT * 40.0 + 1e-12
    # the check can fail: a classic PID (b = 1) kicks by kp * d(r) = 2
    c = pid(kp=0.05, ki=0.1, kd=0.2, b=1.0)
    for k in range(5):
        u = c.step(meas(100.0, setpoint=100.0, tick=k)).omega
    assert abs(c.step(meas(100.0, setpoint=60.0, tick=5)).omega - u) > 1.5


def test_derivative_acts_on_measurement_changes_and_is_filtered():
    c = pid(kp=0.0, ki=0.0, kd=0.1, d_filter=0.1)
    c.step(meas(100.0, omega=2.0))
    u = [c.step(meas(110.0, tick=k)).omega for k in range(1, 8)]
    # a measurement step of +10 -> derivative kick up (reverse acting), first-order decay back
    assert u[0] - 2.0 == pytest.approx(0.1 * 10 / (0.1 + DT))
    assert np.all(np.diff(u) < 0) and u[-1] - 2.0 < 0.1 * (u[0] - 2.0)


@pytest.mark.parametrize("mode", ["back-calculation", "clamping"])
def test_anti_windup_recovers_quickly_after_saturation(mode):
    def run(anti_windup):
        c = pid(kp=0.01, ki=0.5, omega_max=5.0, anti_windup=anti_windup)
        c.step(meas(300.0, omega=5.0))
        for k in range(1, 200):  # 10 strain units far above the set point: saturated at omega_max
            c.step(meas(300.0, tick=k))
        assert c.telemetry()["saturated"] == 1.0
        # the viscosity drops below the set point: how many ticks until omega leaves the limit?
        for k in range(200, 400):
            if c.step(meas(50.0, tick=k)).omega < 5.0:
                return k - 200
        return 10**6

    protected, wound = run(mode), run("none")
    assert protected <= 2
    assert wound > 50 * protected + 50  # without protection the integrator has to unwind first


def test_output_and_rate_limits():
    c = pid(kp=1.0, ki=5.0, omega_min=0.5, omega_max=8.0, rate_limit=10.0)
    c.step(meas(100.0, omega=1.0))
    u = [1.0] + [c.step(meas(400.0, tick=k)).omega for k in range(1, 40)]
    du = np.diff(u)
    assert np.all(du <= 10.0 * DT + 1e-12) and du.max() == pytest.approx(10.0 * DT)
    assert max(u) == pytest.approx(8.0)
    assert c.telemetry()["saturated"] == 1.0
    u2 = [c.step(meas(0.0, tick=k)).omega for k in range(40, 80)]
    assert min(u2) == pytest.approx(0.5)
    assert np.all(np.abs(np.diff(u2)) <= 10.0 * DT + 1e-12)


def test_nan_measurement_holds_the_output_and_does_not_integrate():
    c = pid(kp=0.01, ki=0.5)
    c.step(meas(100.0, omega=2.0))
    u = c.step(meas(150.0, tick=1)).omega
    i = c.state()["integral"]
    for k in range(2, 10):
        assert c.step(meas(float("nan"), tick=k)).omega == u
        assert c.telemetry()["held"] == 1.0
    assert c.state()["integral"] == i
    assert c.step(meas(120.0, setpoint=float("nan"), tick=10)).omega == u


def test_median_then_ema_rejects_bursts():
    c = PIDController()
    c.configure({"kp": 0.0, "ki": 0.0, "median_k": 3, "filter_strain": 0.1})
    vals = [100.0] * 10 + [400.0] + [100.0] * 5  # one burst sample
    out = []
    for k, v in enumerate(vals):
        c.step(meas(v, tick=k))
        out.append(c.telemetry()["filtered"])
    assert max(out) == pytest.approx(100.0)  # the isolated burst never reaches the controller
    c.configure({"median_k": 1})
    for k, v in enumerate(vals):
        c.step(meas(v, tick=20 + k))
        out.append(c.telemetry()["filtered"])
    assert max(out) > 150.0  # without the median the EMA lets a third of it through


# ---------------------------------------------------------------------------------------------
# closed loop on the surrogate (pure Python, no Zenoh)
# ---------------------------------------------------------------------------------------------
PLANT = sg.SurrogateParams(a_lo=0.86, a_hi=0.42, strain_scale=0.3, noise_rel=0.05, noise_corr_strain=0.1,
                           noise_n=100)
R = 200.0


def test_pid_reaches_and_holds_the_setpoint_on_the_surrogate():
    """Start in steady shear (omega 0, eta_r ~ 320) and hold eta_r = 200 through plant noise.

    Tolerance: the AR(1) noise (5 %/sample, correlated over 0.1 strain) averaged over the last
    5 strain units (~25 correlation lengths) leaves a mean error of ~ 5 % / sqrt(25) = 1 %, and
    the filtered loop passes part of it back to the plant; 2.5 % on the mean of the noise-free
    eta_r over that window is ~2.5 standard errors, and 10 % on every single noise-free value
    (the loop must not oscillate). The check can fail: the same loop with ki = 0 (P only)
    keeps a steady offset far outside 2.5 %.
    """
    params = {"kp": 0.0083, "ki": 0.034, "b": 0.0, "median_k": 3, "filter_strain": 0.05, "rate_limit": 19.8}
    cl = closed_loop_surrogate(PIDController, params, PLANT, [(0.0, R)], 0.0, DT, 15.0, rng=np.random.default_rng(1))
    hold = cl.strain > 10.0
    assert abs(cl.y_true[hold].mean() / R - 1) < 0.025
    assert np.max(np.abs(cl.y_true[hold] / R - 1)) < 0.10
    assert np.all(np.abs(np.diff(cl.u)) <= 19.8 * DT + 1e-9)  # the server's max_step (1.0) is respected
    m = cl.metrics(band=0.05)
    assert m["reach_strain"] < 4.0 and m["overshoot_pct"] < 30.0
    p_only = closed_loop_surrogate(PIDController, {**params, "ki": 0.0}, PLANT, [(0.0, R)], 0.0, DT, 15.0,
                                   rng=np.random.default_rng(1))
    assert abs(p_only.y_true[hold].mean() / R - 1) > 0.1


def test_gain_scheduled_follows_a_setpoint_schedule_across_operating_points():
    """Set points 250 -> 120 -> 250 move the operating omega from ~0.4 to ~3, where the local
    gain differs by a factor ~4; the scheduled PI holds each within the same tolerance."""
    sched = [(0.0, 250.0), (8.0, 120.0), (16.0, 250.0)]
    params = {"plant": PLANT.to_dict(), "tau_c": 0.3, "median_k": 3, "filter_strain": 0.05, "rate_limit": 19.8}
    cl = closed_loop_surrogate(GainScheduledPI, params, PLANT, sched, 0.0, DT, 24.0, rng=np.random.default_rng(2))
    for (s0, r), s1 in zip(sched, [8.0, 16.0, 24.0]):
        win = (cl.strain > s0 + 4.0) & (cl.strain <= s1)
        assert abs(cl.y_true[win].mean() / r - 1) < 0.025, (s0, r)
    g = GainScheduledPI()
    g.configure({"plant": PLANT.to_dict()})
    k_lo, kc_lo, _, _ = g.gains(0.4, DT)
    k_hi, kc_hi, _, _ = g.gains(3.0, DT)
    assert k_lo < 0 and k_hi < 0 and kc_hi > 2 * kc_lo or kc_lo > 2 * kc_hi
