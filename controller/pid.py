"""Built-in plugin ``pid``: a discrete PID in strain-time for the OCS frequency.

Control law (positional form, evaluated once per tick with the interval's strain ``dt``)::

    y      = EMA(median_k(eta_r))                       measurement filter (controller/filters.py)
    e      = s * (r - y)                                 s = -1 for direction "reverse" (default)
    P      = kp * s * (b * r - y)                        set-point weight b: b = 0 -> no P kick
    D      = Tf/(Tf+dt) * D - kd * s * (y - y_prev)/(Tf+dt)   derivative of the measurement only,
                                                         first-order filtered (Tf = d_filter)
    v      = P + I + D                                   unlimited output
    u      = rate_limit(clamp(v, omega_min, omega_max))  output and rate limits
    I     += ki * dt * e + (dt / Tt) * (u - v)           back-calculation anti-windup (or clamping)

Sign: raising omega lowers eta_r (negative plant gain), so by default ``direction = "reverse"``:
``e = y - r`` and positive gains raise omega when the viscosity is above the set point.

Units: ``kp`` in omega per unit eta_r, ``ki`` in omega per (eta_r * strain), ``kd`` in
omega * strain per eta_r; ``Tt``, ``d_filter``, ``filter_strain`` in primary strain; ``rate_limit``
in omega per unit strain.

Bumpless: the integrator is (re)initialised so that the first output after start, after
``load_state`` and after a ``configure`` while running equals the last output
(``I = u_prev - P - D``). Without a previous state the plugin takes over from the measurement's
``omega_applied``. NaN measurements or set point: the output is held and nothing integrates.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from .filters import MedianEma, limit_output
from .plugin import (
    MEDIAN_K,
    OUTPUT_LIMIT_PARAMS,
    SETPOINT_OVERRIDE,
    Actuation,
    Measurement,
    ParamSpec,
    check_output_limits,
    choice,
    handover_omega,
    non_negative,
    probability,
    validate_params,
)

__all__ = ["PIDController", "PID_PARAMS"]

PID_PARAMS: dict[str, ParamSpec] = {
    # default gains and filter: `shearloop tune --scene extruder-surrogate` (SIMC at eta_r = 200, phi 0.55)
    "kp": ParamSpec(0.0073, non_negative, "proportional gain, omega per unit eta_r"),
    "ki": ParamSpec(0.03, non_negative, "integral gain, omega per (eta_r * strain)"),
    "kd": ParamSpec(0.0, non_negative, "derivative gain, omega * strain per eta_r"),
    "b": ParamSpec(0.0, probability, "set-point weight of the P term (0: no kick, 1: classic PID)"),
    "direction": ParamSpec("reverse", choice("reverse", "direct"),
                           "reverse: raising omega lowers eta_r (the OCS plant); direct: the opposite"),
    **OUTPUT_LIMIT_PARAMS,
    "anti_windup": ParamSpec("back-calculation", choice("back-calculation", "clamping", "none"),
                             "integrator protection when the output saturates"),
    "tt": ParamSpec(0.0, non_negative, "back-calculation tracking strain (0: sqrt(Ti*Td), or Ti without D)"),
    "d_filter": ParamSpec(0.0, non_negative, "derivative filter strain Tf (0: Td/10)"),
    "median_k": MEDIAN_K,
    "filter_strain": ParamSpec(0.05, non_negative, "EMA strain constant of the measurement filter (0: off)"),
    "setpoint": SETPOINT_OVERRIDE,
}


class PIDController:
    """Discrete PID with filtering, limits, anti-windup and bumpless transfer (see module docstring)."""

    name = "pid"
    description = ("PID in strain-time: median+EMA filter, derivative on measurement, set-point weight, "
                   "output/rate limits, back-calculation anti-windup, bumpless transfer")

    def __init__(self) -> None:
        self._p: dict[str, Any] = {k: s.default for k, s in PID_PARAMS.items()}
        self._filter = MedianEma(self._p["median_k"], self._p["filter_strain"])
        self._u: float | None = None       # last output
        self._i = 0.0                      # integral term (omega)
        self._d = 0.0                      # filtered derivative term (omega)
        self._y_prev: float | None = None  # last filtered measurement
        self._needs_init = True
        self._terms: dict[str, float] = {}

    # -- configuration ---------------------------------------------------------------------
    def configure(self, params: Mapping[str, Any]) -> None:
        new = {**self._p, **validate_params("pid", PID_PARAMS, params)}
        check_output_limits("pid", new)
        self._p = new
        self._filter.reconfigure(new["median_k"], new["filter_strain"])
        self._needs_init = True  # re-seat the integrator so the next output equals the last one

    @property
    def params(self) -> dict[str, Any]:
        return dict(self._p)

    # -- derived gains ---------------------------------------------------------------------
    def _tt(self) -> float:
        p = self._p
        if p["tt"] > 0:
            return p["tt"]
        if p["ki"] <= 0 or p["kp"] <= 0:
            return math.inf if p["ki"] <= 0 else 0.1
        ti = p["kp"] / p["ki"]
        td = p["kd"] / p["kp"]
        return math.sqrt(ti * td) if td > 0 else ti

    def _tf(self) -> float:
        p = self._p
        if p["d_filter"] > 0:
            return p["d_filter"]
        return (p["kd"] / p["kp"]) / 10.0 if p["kp"] > 0 else 0.0

    # -- step --------------------------------------------------------------------------------
    def step(self, m: Measurement) -> Actuation:
        p = self._p
        lo, hi = p["omega_min"], p["omega_max"]
        if self._u is None:
            w = m.omega_applied
            self._u = min(max(float(w), lo), hi) if math.isfinite(w) else lo
            self._needs_init = True
        dt = float(m.dt_strain)
        r = p["setpoint"] if math.isfinite(p["setpoint"]) else float(m.setpoint)
        y = self._filter.update(float(m.eta_r), dt) if math.isfinite(dt) and dt > 0 else self._filter.value
        if not (math.isfinite(dt) and dt > 0 and math.isfinite(y) and math.isfinite(r) and math.isfinite(m.eta_r)):
            self._terms = {"held": 1.0, "output": self._u, "raw": float(m.eta_r), "filtered": y, "setpoint": r}
            return Actuation(self._u)
        s = -1.0 if p["direction"] == "reverse" else 1.0
        e = s * (r - y)
        prop = p["kp"] * s * (p["b"] * r - y)
        tf = self._tf()
        if self._y_prev is None or p["kd"] <= 0:
            self._d = 0.0
        else:
            self._d = (tf * self._d - p["kd"] * s * (y - self._y_prev)) / (tf + dt)
        if self._needs_init:
            self._i = self._u - prop - self._d
            self._needs_init = False
        v = prop + self._i + self._d
        u, sat, rl = limit_output(v, self._u, dt, lo, hi, p["rate_limit"])
        # integrator update for the next tick
        aw = p["anti_windup"]
        di = p["ki"] * dt * e
        if aw == "back-calculation":
            tt = self._tt()
            self._i += di + (min(dt / tt, 1.0) * (u - v) if math.isfinite(tt) else 0.0)
        elif aw == "clamping":
            # conditional integration: freeze while limited if the error pushes further into the limit,
            # and never let the integral alone hold the output beyond a limit
            if not ((sat or rl) and di * (v - u) > 0):
                self._i += di
            if sat:
                self._i = min(max(self._i, lo - prop - self._d), hi - prop - self._d)
        else:
            self._i += di
        self._terms = {
            "p": prop, "i": self._i, "d": self._d, "error": e, "raw": float(m.eta_r), "filtered": y,
            "setpoint": r, "unlimited": v, "output": u, "saturated": float(sat), "rate_limited": float(rl),
            "held": 0.0, "kp": p["kp"], "ki": p["ki"], "kd": p["kd"],
        }
        self._u = u
        self._y_prev = y
        return Actuation(u)

    # -- bumpless transfer -------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {"plugin": self.name, "version": 1, "omega": self._u, "integral": self._i, "derivative": self._d,
                "y_prev": self._y_prev, **self._filter.state()}

    def load_state(self, state: Mapping[str, Any]) -> None:
        w = handover_omega(self.name, state)
        self._u = min(max(float(w), self._p["omega_min"]), self._p["omega_max"])
        self._filter.load(state)
        yf = self._filter.value
        yp = state.get("y_prev") if state.get("plugin") == self.name else None
        self._y_prev = float(yp) if isinstance(yp, (int, float)) and math.isfinite(yp) else (
            yf if math.isfinite(yf) else None)
        d = state.get("derivative") if state.get("plugin") == self.name else None
        self._d = float(d) if isinstance(d, (int, float)) and math.isfinite(d) else 0.0
        self._needs_init = True  # I = omega - P - D at the next step, with *this* instance's gains

    def telemetry(self) -> dict[str, float]:
        return dict(self._terms)
