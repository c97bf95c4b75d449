"""Built-in plugin ``extremum-seeking``: find and track the omega that minimises the dissipation W.

The paper's energy argument (Fig. 1F): the primary dissipation falls with the viscosity while the
direct cost of the cross shear grows as omega^2, so ``W(omega)`` has a minimum whose position
depends on phi and on the material -- unknown in advance, and drifting. Classic perturbation-based
extremum seeking (Krstic & Wang 2000) finds it without a model::

    u      = u_hat + a sin(theta),  theta advancing 2 pi per dither_period of strain
    J      = EMA(median_k(W))                         measurement filter (controller/filters.py)
    J_hp   = J - EMA_hp(J)                            high-pass: remove the level
    g      = EMA_lp(J_hp * sin(theta_applied - phase) * 2 / a)   gradient estimate dJ/du
    u_hat -= gain * dt * g / J_ref                    descend (J_ref: the level, so gain is
                                                      scale-free: omega^2 per strain)

``phase`` compensates the plant's lag at the dither frequency (``atan(2 pi tau / period)`` for a
first-order plant of relaxation strain ``tau``). The dither period must be long against the
plant's relaxation strain (default 2 strain against ~0.3) and the descent slow against the dither.

The set point is ignored (this controller optimises, it does not regulate). Bumpless: the
dither starts at phase 0 and ``u_hat`` at the applied omega, so the first output equals it.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

from .filters import MedianEma, clamp, limit_output
from .plugin import (
    MEDIAN_K_MAX,
    OUTPUT_LIMIT_PARAMS,
    Actuation,
    Measurement,
    ParamError,
    ParamSpec,
    check_output_limits,
    handover_omega,
    integer,
    non_negative,
    optional_finite,
    positive,
    validate_params,
)

__all__ = ["ExtremumSeeking", "ES_PARAMS"]

ES_PARAMS: dict[str, ParamSpec] = {
    "amplitude": ParamSpec(0.25, positive, "dither amplitude (omega)"),
    "dither_period": ParamSpec(2.0, positive, "dither period (strain)"),
    "gain": ParamSpec(0.4, non_negative, "descent gain, omega^2 per strain (scale-free: divided by the W level)"),
    "tau": ParamSpec(0.3, non_negative, "plant relaxation strain, for the demodulation phase"),
    "phase": ParamSpec(math.nan, optional_finite, "demodulation phase lag, rad (null: atan(2 pi tau / period))"),
    "hp_strain": ParamSpec(math.nan, optional_finite, "high-pass strain constant (null: the dither period)"),
    "lp_strain": ParamSpec(math.nan, optional_finite, "gradient low-pass strain constant (null: 2 dither periods)"),
    **OUTPUT_LIMIT_PARAMS,
    "median_k": ParamSpec(3, integer(1, MEDIAN_K_MAX), f"running-median length on W (1: off; at most {MEDIAN_K_MAX})"),
    "filter_strain": ParamSpec(0.1, non_negative, "EMA strain constant on W (0: off)"),
}


class ExtremumSeeking:
    """Sinusoidal-perturbation extremum seeking on the dissipation per strain (see module docstring)."""

    name = "extremum-seeking"
    description = "extremum seeking: dithers omega and descends the measured dissipation W to its minimum"

    def __init__(self) -> None:
        self._p: dict[str, Any] = {k: s.default for k, s in ES_PARAMS.items()}
        self._filter = MedianEma(self._p["median_k"], self._p["filter_strain"])
        self._u_hat: float | None = None
        self._u: float | None = None
        self._theta = 0.0          # phase of the dither in the output just sent
        self._theta_applied = 0.0  # phase of the output the current measurement answers
        self._j_lp = math.nan
        self._grad = 0.0
        self._fresh = True
        self._terms: dict[str, float] = {}

    @property
    def params(self) -> dict[str, Any]:
        """The current parameters (a copy)."""
        return dict(self._p)

    def configure(self, params: Mapping[str, Any]) -> None:
        new = {**self._p, **validate_params("extremum-seeking", ES_PARAMS, params)}
        check_output_limits("extremum-seeking", new)
        for k in ("hp_strain", "lp_strain"):
            if math.isfinite(new[k]) and new[k] <= 0:
                raise ParamError(f"extremum-seeking: parameter {k!r} must be > 0 or null")
        self._p = new
        self._filter.reconfigure(new["median_k"], new["filter_strain"])

    def _phase(self) -> float:
        p = self._p
        return p["phase"] if math.isfinite(p["phase"]) else math.atan(2 * math.pi * p["tau"] / p["dither_period"])

    def step(self, m: Measurement) -> Actuation:
        p = self._p
        lo, hi = p["omega_min"], p["omega_max"]
        if self._u_hat is None:
            w = m.omega_applied if math.isfinite(m.omega_applied) else lo
            self._u_hat = self._u = clamp(float(w), lo, hi)
            self._theta = self._theta_applied = 0.0
            self._fresh = True
        dt = float(m.dt_strain)
        x = float(m.dissipation_per_strain)
        if not (math.isfinite(dt) and dt > 0 and math.isfinite(x)):
            self._terms = {"held": 1.0, "output": self._u}
            return Actuation(self._u)
        j = self._filter.update(x, dt)
        hp_tau = p["hp_strain"] if math.isfinite(p["hp_strain"]) else p["dither_period"]
        lp_tau = p["lp_strain"] if math.isfinite(p["lp_strain"]) else 2.0 * p["dither_period"]
        if not math.isfinite(self._j_lp):
            self._j_lp = j
        self._j_lp += -math.expm1(-dt / hp_tau) * (j - self._j_lp)
        j_hp = j - self._j_lp
        demod = j_hp * math.sin(self._theta_applied - self._phase()) * 2.0 / p["amplitude"]
        self._grad += -math.expm1(-dt / lp_tau) * (demod - self._grad)
        j_ref = max(abs(self._j_lp), 1e-12)
        a = p["amplitude"]
        # descend, keeping the dithered output inside the limits
        self._u_hat = clamp(self._u_hat - p["gain"] * dt * self._grad / j_ref, lo + min(a, (hi - lo) / 2),
                            hi - min(a, (hi - lo) / 2))
        self._theta_applied = self._theta
        if self._fresh:  # the first output after a start or take-over: phase 0, i.e. the applied omega
            self._fresh = False
        else:
            self._theta = (self._theta + 2.0 * math.pi * dt / p["dither_period"]) % (2.0 * math.pi)
        v = self._u_hat + a * math.sin(self._theta)
        u, sat, rl = limit_output(v, self._u, dt, lo, hi, p["rate_limit"])
        self._terms = {"u_hat": self._u_hat, "dither": a * math.sin(self._theta), "gradient": self._grad,
                       "objective": j, "objective_hp": j_hp, "filtered": float(m.eta_r) if math.isfinite(m.eta_r)
                       else math.nan, "output": u, "saturated": float(sat), "rate_limited": float(rl), "held": 0.0}
        self._u = u
        return Actuation(u)

    def state(self) -> dict[str, Any]:
        return {"plugin": self.name, "version": 1, "omega": self._u, "u_hat": self._u_hat, "theta": self._theta,
                "theta_applied": self._theta_applied, "j_lp": self._j_lp if math.isfinite(self._j_lp) else None,
                "gradient": self._grad}

    def load_state(self, state: Mapping[str, Any]) -> None:
        w = handover_omega(self.name, state)
        lo, hi = self._p["omega_min"], self._p["omega_max"]
        self._u = clamp(float(w), lo, hi)
        same = state.get("plugin") == self.name
        if same and all(isinstance(state.get(k), (int, float)) for k in ("u_hat", "theta", "theta_applied")):
            self._u_hat, self._theta = float(state["u_hat"]), float(state["theta"])
            self._theta_applied = float(state["theta_applied"])
            jl = state.get("j_lp")
            self._j_lp = float(jl) if isinstance(jl, (int, float)) else math.nan
            self._grad = float(state.get("gradient") or 0.0)
        else:
            # start the dither at phase 0 around the applied omega: first output = omega
            self._u_hat, self._theta, self._theta_applied, self._j_lp, self._grad = self._u, 0.0, 0.0, math.nan, 0.0
            self._fresh = True

    def telemetry(self) -> dict[str, float]:
        return dict(self._terms)
