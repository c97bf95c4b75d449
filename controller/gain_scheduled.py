"""Built-in plugin ``gain-scheduled``: a PI whose gains follow the identified plant's local gain.

Why: the OCS plant is strongly nonlinear. The static gain ``d eta_ss / d omega`` of the surrogate
(``protocols/surrogate.py``) is largest near ``omega ~ omega_c`` and falls towards zero both at
``omega -> 0`` and in the plateau above ~6-10, so a fixed-gain PID tuned at one operating point is
sluggish at another, or oscillates. This plugin re-tunes itself every tick with the SIMC rules
(Skogestad 2003) for the first-order-plus-dead-time model linearised at the current operating
point::

    K(omega)  = d eta_ss / d omega        (negative; |K| floored at gain_floor * max |K|)
    tau       = relaxation_strain(omega)  (plant relaxation strain, faster at high omega)
    theta     = effective dead strain of the loop: hold + window average (~ dt), the running
                median ((k - 1) / 2 samples) and the EMA (filter_strain), unless given
    Kc        = tau / (|K| (tau_c + theta)),   Ti = min(tau, 4 (tau_c + theta))

The PI is in velocity (incremental) form, so changing gains never bumps the output and the
integrator cannot wind up (the stored state *is* the limited output)::

    x  = b r - y,  e = r - y
    du = sign(K) * Kc * ((x - x_prev) + dt / Ti * e_prev)

(the integral acts one tick later, like ``pid``'s integrator updated after the output, so the
first output after a start or a take-over equals the applied omega).
    u  = rate_limit(clamp(u_prev + du, omega_min, omega_max))

``schedule_on = "output"`` evaluates K at the last output; ``"setpoint"`` at the omega whose steady
state is the set point (smoother: no measurement noise in the schedule, but it trusts the model).
The plant model is ``protocols.surrogate.DEFAULT_PARAMS`` or a JSON file (``plant = path``, as
written by ``shearloop fit-surrogate --out``).
"""
from __future__ import annotations

import json
import math
from typing import Any, Mapping

import numpy as np

from protocols import surrogate as sg

from .filters import MedianEma, limit_output
from .plugin import (
    MEDIAN_K,
    OUTPUT_LIMIT_PARAMS,
    SETPOINT_OVERRIDE,
    Actuation,
    Measurement,
    ParamError,
    ParamSpec,
    check_output_limits,
    choice,
    handover_omega,
    non_negative,
    optional_finite,
    positive,
    probability,
    validate_params,
)

__all__ = ["GainScheduledPI", "GS_PARAMS", "load_plant"]


def _plant_path(where: str, v: Any) -> Any:
    if v is None or isinstance(v, str) or isinstance(v, Mapping):
        return v
    raise ParamError(f"{where} must be a path to a surrogate params JSON file, an object of parameters, or null")


def load_plant(spec: Any) -> sg.SurrogateParams:
    """``None`` -> DEFAULT_PARAMS; a mapping or a JSON file (``{"params": {...}}`` or the bare object)."""
    if spec is None:
        return sg.DEFAULT_PARAMS
    if isinstance(spec, sg.SurrogateParams):
        return spec
    if isinstance(spec, str):
        try:
            with open(spec, encoding="utf-8") as fh:
                spec = json.load(fh)
        except (OSError, json.JSONDecodeError) as exc:
            raise ParamError(f"gain-scheduled: parameter 'plant': cannot read {spec!r}: {exc}") from None
    if isinstance(spec, Mapping) and isinstance(spec.get("params"), Mapping):
        spec = spec["params"]
    try:
        return sg.SurrogateParams.from_dict(spec)
    except ValueError as exc:
        raise ParamError(f"gain-scheduled: parameter 'plant': {exc}") from None


GS_PARAMS: dict[str, ParamSpec] = {
    "plant": ParamSpec(None, _plant_path, "surrogate params (JSON path or object; null: built-in defaults)"),
    "phi": ParamSpec(math.nan, optional_finite, "volume fraction of the model (null: the plant's phi_ref)"),
    "tau_c": ParamSpec(0.3, positive, "desired closed-loop strain constant (SIMC tau_c)"),
    "theta": ParamSpec(math.nan, optional_finite, "effective dead strain (null: from dt and the filter)"),
    "strain_scale": ParamSpec(math.nan, optional_finite, "plant relaxation strain (null: the plant's, at the operating point)"),
    "gain_floor": ParamSpec(0.05, probability, "|K| is floored at this fraction of its maximum over the limits"),
    "schedule_on": ParamSpec("output", choice("output", "setpoint"), "operating point of the schedule"),
    "b": ParamSpec(0.0, probability, "set-point weight of the P term (0: no kick)"),
    **OUTPUT_LIMIT_PARAMS,
    "median_k": MEDIAN_K,
    "filter_strain": ParamSpec(0.1, non_negative, "EMA strain constant (0: off)"),
    "setpoint": SETPOINT_OVERRIDE,
}


class GainScheduledPI:
    """Velocity-form PI re-tuned each tick from the surrogate's local gain (see module docstring)."""

    name = "gain-scheduled"
    description = ("PI gain-scheduled on the identified plant's local gain d eta_ss/d omega (SIMC rules), "
                   "velocity form: bumpless gain changes, no windup")

    def __init__(self) -> None:
        self._p: dict[str, Any] = {k: s.default for k, s in GS_PARAMS.items()}
        self._plant = sg.DEFAULT_PARAMS
        self._filter = MedianEma(self._p["median_k"], self._p["filter_strain"])
        self._u: float | None = None
        self._x_prev: float | None = None
        self._e_prev: float | None = None
        self._kmax = math.nan
        self._terms: dict[str, float] = {}
        self._refresh()

    @property
    def params(self) -> dict[str, Any]:
        """The current parameters (a copy)."""
        return dict(self._p)

    def configure(self, params: Mapping[str, Any]) -> None:
        new = {**self._p, **validate_params("gain-scheduled", GS_PARAMS, params)}
        check_output_limits("gain-scheduled", new)
        plant = load_plant(new["plant"]) if "plant" in params else self._plant
        phi = new["phi"]
        if math.isfinite(phi) and not 0.0 < phi < plant.phi_lo:
            raise ParamError(f"gain-scheduled: parameter 'phi' must lie in (0, phi_lo = {plant.phi_lo}), got {phi}")
        for k in ("theta", "strain_scale"):
            if math.isfinite(new[k]) and new[k] < (0.0 if k == "theta" else 1e-12):
                raise ParamError(f"gain-scheduled: parameter {k!r} must be {'>= 0' if k == 'theta' else '> 0'}")
        self._p, self._plant = new, plant
        self._filter.reconfigure(new["median_k"], new["filter_strain"])
        self._refresh()

    def _phi(self) -> float:
        return self._p["phi"] if math.isfinite(self._p["phi"]) else self._plant.phi_ref

    def _refresh(self) -> None:
        grid = np.linspace(self._p["omega_min"], max(self._p["omega_max"], self._p["omega_min"] + 1e-9), 401)
        self._kmax = float(np.max(np.abs(sg.d_eta_ss_d_omega(grid, self._phi(), self._plant))))

    def gains(self, omega: float, dt: float) -> tuple[float, float, float, float]:
        """``(K, Kc, Ti, theta)`` of the schedule at operating point ``omega`` and interval ``dt``."""
        p = self._p
        k = float(sg.d_eta_ss_d_omega(max(omega, 0.0), self._phi(), self._plant))
        kabs = max(abs(k), p["gain_floor"] * self._kmax, 1e-12)
        tau = p["strain_scale"] if math.isfinite(p["strain_scale"]) else sg.relaxation_strain(omega, self._plant)
        theta = p["theta"] if math.isfinite(p["theta"]) else dt + 0.5 * (p["median_k"] - 1) * dt + p["filter_strain"]
        kc = tau / (kabs * (p["tau_c"] + theta))
        ti = min(tau, 4.0 * (p["tau_c"] + theta))
        return -kabs if k <= 0 else kabs, kc, ti, theta

    def step(self, m: Measurement) -> Actuation:
        p = self._p
        lo, hi = p["omega_min"], p["omega_max"]
        if self._u is None:
            w = m.omega_applied
            self._u = min(max(float(w), lo), hi) if math.isfinite(w) else lo
        dt = float(m.dt_strain)
        r = p["setpoint"] if math.isfinite(p["setpoint"]) else float(m.setpoint)
        ok_dt = math.isfinite(dt) and dt > 0
        y = self._filter.update(float(m.eta_r), dt) if ok_dt else self._filter.value
        if not (ok_dt and math.isfinite(y) and math.isfinite(r) and math.isfinite(m.eta_r)):
            self._terms = {"held": 1.0, "output": self._u, "raw": float(m.eta_r), "filtered": y, "setpoint": r}
            return Actuation(self._u)
        if p["schedule_on"] == "setpoint":
            w_sched = sg.omega_for_eta(r, self._phi(), self._plant, omega_max=hi)
        else:
            w_sched = self._u
        k, kc, ti, theta = self.gains(w_sched, dt)
        x = p["b"] * r - y
        e = r - y
        if self._x_prev is None:
            self._x_prev = x
        sgn = -1.0 if k < 0 else 1.0
        du_p = sgn * kc * (x - self._x_prev)
        du_i = sgn * kc * dt / ti * self._e_prev if self._e_prev is not None else 0.0
        v = self._u + du_p + du_i
        u, sat, rl = limit_output(v, self._u, dt, lo, hi, p["rate_limit"])
        self._terms = {"gain": k, "kc": kc, "ti": ti, "theta": theta, "schedule_omega": w_sched, "error": -e,
                       "du_p": du_p, "du_i": du_i, "raw": float(m.eta_r), "filtered": y, "setpoint": r,
                       "unlimited": v, "output": u, "saturated": float(sat), "rate_limited": float(rl), "held": 0.0}
        self._u, self._x_prev, self._e_prev = u, x, e
        return Actuation(u)

    def state(self) -> dict[str, Any]:
        return {"plugin": self.name, "version": 1, "omega": self._u, "x_prev": self._x_prev, "e_prev": self._e_prev,
                **self._filter.state()}

    def load_state(self, state: Mapping[str, Any]) -> None:
        w = handover_omega(self.name, state)
        self._u = min(max(float(w), self._p["omega_min"]), self._p["omega_max"])
        self._filter.load(state)
        same = state.get("plugin") == self.name
        xp, ep = (state.get("x_prev"), state.get("e_prev")) if same else (None, None)
        self._x_prev = float(xp) if isinstance(xp, (int, float)) and math.isfinite(xp) else None
        self._e_prev = None  # the first output after a take-over is the applied omega

    def telemetry(self) -> dict[str, float]:
        return dict(self._terms)
