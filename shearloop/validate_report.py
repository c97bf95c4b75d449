"""Analysis of a validation table: figures (PNG, matplotlib Agg), verdicts and ``report.md``.

Verdicts. Every statement of PHYSICS.md "What the paper found" is turned into a predicate on
measured quantities (e.g. "eta_SS / eta_SO(omega_hi) at phi = 0.56 lies between 5 and 20" for
"about a decade"). The measured quantities are drawn 4000 times from their error distributions
(log-normal for viscosities and dissipations, normal for fractions; widths from the block
standard errors of :mod:`protocols.measurements`) and the predicate is evaluated on every draw:

* P >= 0.95: **agree**; P <= 0.05: **disagree**;
* otherwise **not resolved at this scale** (the error bars admit both);
* a quantity without an error bar (run too short: fewer than 8 averaged windows) or not in the grid: **not resolved**
  or **not measured** -- never a verdict by default.

Block errors from runs a few correlation strains long underestimate the true error; the report
says so. Tolerances of "about" statements are stated beside each one.
"""
from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

__all__ = ["Data", "write_report", "verdict"]

DRAWS = 4000
AGREE, DISAGREE, OPEN, MISSING = ("agree", "disagree", "not resolved at this scale", "not measured at this scale")


# ---------------------------------------------------------------------------------------------
# table access
# ---------------------------------------------------------------------------------------------

def _f(row: dict, key: str) -> float:
    try:
        v = float(row.get(key, "nan") or "nan")
    except ValueError:
        return math.nan
    return v


class Data:
    """The validation table indexed by tag and parameters."""

    def __init__(self, rows: Sequence[dict]):
        self.rows = list(rows)

    def find(self, tag: str, **params: float) -> dict | None:
        keymap = {"phi": "system.phi", "mu": "physics.contacts.mu", "omega": "protocol.omega",
                  "omega_pri": "protocol.omega_pri", "n": "protocol.n", "alpha": "protocol.alpha"}
        for r in self.rows:
            if r.get("tag") != tag:
                continue
            if all(math.isclose(_f(r, keymap[k]), float(v), rel_tol=1e-9, abs_tol=1e-12) for k, v in params.items()):
                return r
        return None

    def value(self, tag: str, key: str, **params: float) -> tuple[float, float]:
        """(value, sem) of measurement ``key`` (sem from ``key_sem`` when the table has it)."""
        r = self.find(tag, **params)
        if r is None:
            return math.nan, math.nan
        return _f(r, key), _f(r, key + "_sem")

    def eta(self, phi: float, omega: float, mu: float = 1.0) -> tuple[float, float]:
        if omega == 0:
            return self.value("SS", "eta_r", phi=phi, mu=mu)
        return self.value("SO", "eta_r", phi=phi, mu=mu, omega=omega)

    def so_row(self, phi: float, omega: float, mu: float = 1.0) -> dict | None:
        return self.find("SS", phi=phi, mu=mu) if omega == 0 else self.find("SO", phi=phi, mu=mu, omega=omega)


# ---------------------------------------------------------------------------------------------
# uncertainty propagation by sampling
# ---------------------------------------------------------------------------------------------

_rng = np.random.default_rng(20180706)


def pos_draws(x: float, s: float) -> np.ndarray | None:
    """Samples of a positive quantity x +/- s (log-normal); None without a usable error bar."""
    if not (math.isfinite(x) and math.isfinite(s)) or x <= 0:
        return None
    return x * np.exp(_rng.normal(0.0, s / x, DRAWS) - 0.5 * (s / x) ** 2)


def lin_draws(x: float, s: float, lo: float = -math.inf, hi: float = math.inf) -> np.ndarray | None:
    if not (math.isfinite(x) and math.isfinite(s)):
        return None
    return np.clip(_rng.normal(x, s, DRAWS), lo, hi)


@dataclass
class Verdict:
    statement: str
    measured: str
    verdict: str
    criterion: str
    figure: str = ""
    probability: float = math.nan


def verdict(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return OPEN
    if p >= 0.95:
        return AGREE
    if p <= 0.05:
        return DISAGREE
    return OPEN


def _interval(samples: np.ndarray) -> str:
    lo, mid, hi = np.percentile(samples, [16, 50, 84])
    return f"{mid:.3g} (68 %: {lo:.3g} to {hi:.3g})"


def _pm(x: float, s: float, fmt: str = ".3g") -> str:
    if not math.isfinite(x):
        return "n/a"
    return f"{x:{fmt}} ± {s:{fmt}}" if math.isfinite(s) else f"{x:{fmt}} (no error bar)"


def fit_phi_m(phis: Sequence[float], eta_draws: np.ndarray) -> np.ndarray:
    """phi_m per draw from ``ln eta = c - 2 ln(1 - phi / phi_m)`` (least squares; draws x points)."""
    phis = np.asarray(phis, float)
    grid = np.linspace(phis.max() + 1e-3, 0.80, 800)
    le = np.log(eta_draws)  # (k, m)
    g = -2.0 * np.log(1.0 - phis[None, :] / grid[:, None])  # (G, m)
    resid = le[:, None, :] - g[None, :, :]  # (k, G, m)
    resid -= resid.mean(axis=2, keepdims=True)  # best c per (draw, grid)
    sse = np.einsum("kgm,kgm->kg", resid, resid)
    return grid[np.argmin(sse, axis=1)]


# ---------------------------------------------------------------------------------------------
# statements
# ---------------------------------------------------------------------------------------------

def _so_ratio_draws(data: Data, phi: float, omega_hi: float, mu: float = 1.0):
    a, b = data.eta(phi, 0.0, mu), data.eta(phi, omega_hi, mu)
    da, db = pos_draws(*a), pos_draws(*b)
    return (da / db) if da is not None and db is not None else None


def _osc_verdict(data: Data, phi: float, threshold: float = 1e-5) -> Verdict:
    """Absorbing (phi <= 0.58) or active (phi > 0.59) state under pure oscillation.

    The final irreversible fraction (mean of the last 3 cycles) carries a binomial error over the
    particles. A verdict against the paper also needs the activity to have stopped evolving: the
    median net displacement per cycle in the last quarter of the cycles must be at least half of
    that in the second quarter (a plateau), and, for an active state, well above the threshold
    (3x), so that neither a slow decay nor the integrator's error floor is mistaken for a result.
    """
    below = phi <= 0.58
    stmt = (f"Pure oscillation, gamma0 = 0.01: absorbing state at phi = {phi:g} (<= 0.58)." if below else
            f"Pure oscillation, gamma0 = 0.01: no absorbing state at phi = {phi:g} (> 0.59).")
    crit = ("irreversible fraction (threshold 1e-5 a_i) over the last 3 cycles below 0.1; disagree only if the "
            "activity has plateaued well above the threshold" if below else
            "irreversible fraction over the last 3 cycles above 0.5 with a plateaued activity")
    r = data.find("osc", phi=phi)
    if r is None:
        return Verdict(stmt, "run missing", MISSING, crit, "fig2c")
    frac = _f(r, "irreversibility")
    n = max(_f(r, "n_particles"), 1.0)
    md = np.array(_json_list(r.get("displacement_median_per_cycle", "")))
    k = md.size
    m = 3 * n
    pt = (frac * m + 1) / (m + 2)
    d = lin_draws(pt, math.sqrt(pt * (1 - pt) / (m + 2)), 0.0, 1.0)
    measured = f"fraction {frac:.3g} over the last cycles of {k} (N = {int(n)})"
    if k < 4 or d is None:
        return Verdict(stmt, measured + "; too few cycles", OPEN, crit, "fig2c")
    q = max(k // 4, 1)
    late, mid = float(np.median(md[-q:])), float(np.median(md[k // 2 - q: k // 2] if k // 2 - q >= 0 else md[:q]))
    plateau = late >= 0.5 * mid
    measured += f"; median net displacement {mid:.2g} -> {late:.2g} a"
    p_low, p_high = float(np.mean(d < 0.1)), float(np.mean(d > 0.5))
    if below:
        if p_low >= 0.95:
            return Verdict(stmt, measured, AGREE, crit, "fig2c", p_low)
        if p_high >= 0.95 and plateau and late > 3 * threshold:
            return Verdict(stmt, measured + " (plateau)", DISAGREE, crit, "fig2c", p_low)
        why = "still decaying" if not plateau else "plateau near the integrator's error floor"
        return Verdict(stmt, measured + f" ({why})", OPEN, crit, "fig2c", p_low)
    if p_high >= 0.95 and plateau:
        return Verdict(stmt, measured + " (plateau)", AGREE, crit, "fig2c", p_high)
    if p_low >= 0.95:
        return Verdict(stmt, measured, DISAGREE, crit, "fig2c", p_high)
    return Verdict(stmt, measured + (" (still decaying)" if not plateau else ""), OPEN, crit, "fig2c", p_high)


def statements(data: Data, plan) -> tuple[list[Verdict], list[Verdict]]:
    """(PHYSICS.md statements, further checks) with measured values and verdicts."""
    out: list[Verdict] = []
    extra: list[Verdict] = []
    om_hi = plan.omega_hi
    phis = list(plan.phis)

    def missing(stmt: str, why: str, fig: str, crit: str = "") -> Verdict:
        return Verdict(stmt, why, MISSING, crit, fig)

    def no_error(stmt: str, measured: str, fig: str, crit: str) -> Verdict:
        return Verdict(stmt, measured + " (no error bar: fewer than 8 averaged windows)", OPEN, crit, fig)

    # 1. SS divergence near 0.58
    stmt = "Steady shear, mu_s = 1: viscosity diverges near phi_m ~ 0.58."
    crit = "fit eta_SS = A (1 - phi/phi_m)^-2 to the SS points; agree if 0.56 <= phi_m <= 0.60"
    ds = [pos_draws(*data.eta(p, 0.0)) for p in phis]
    if len(phis) >= 2 and all(d is not None for d in ds):
        pm = fit_phi_m(phis, np.stack(ds, axis=1))
        p = float(np.mean((pm >= 0.56) & (pm <= 0.60)))
        out.append(Verdict(stmt, f"phi_m = {_interval(pm)} from phi = {', '.join(f'{x:g}' for x in phis)}",
                           verdict(p), crit, "fig1d", p))
    else:
        out.append(no_error(stmt, "eta_SS = " + ", ".join(_pm(*data.eta(p, 0.0)) for p in phis), "fig1d", crit))

    # 2. SO falls with omega; steepest near 1; levels off above 6-10
    phi_top = max(phis)
    stmt = "SO: viscosity falls as omega gamma0 / rate grows."
    crit = f"eta_SO(omega = {om_hi:g}) / eta_SS at phi = {phi_top:g} below 0.8"
    r = _so_ratio_draws(data, phi_top, om_hi)
    if r is None:
        out.append(no_error(stmt, f"eta_SS = {_pm(*data.eta(phi_top, 0))}, eta_SO = {_pm(*data.eta(phi_top, om_hi))}",
                            "fig1c", crit))
    else:
        p = float(np.mean(1.0 / r < 0.8))
        out.append(Verdict(stmt, f"eta_SO/eta_SS = {_interval(1.0 / r)} at phi = {phi_top:g}", verdict(p), crit, "fig1c", p))
    oms = [o for o in plan.omegas if o > 0]
    stmt = "SO: the fall is most steep near omega gamma0 / rate ~ 1."
    crit = ("the steepest drop of ln eta per unit ln omega between neighbouring grid frequencies lies in an "
            "interval whose geometric middle is in [0.3, 3]")
    if len(oms) >= 3:
        draws = [pos_draws(*data.eta(phi_top, o)) for o in oms]
        if all(d is not None for d in draws):
            le = np.log(np.stack(draws, axis=1))
            slopes = -(np.diff(le, axis=1)) / np.diff(np.log(oms))[None, :]
            mids = np.sqrt(np.array(oms[:-1]) * np.array(oms[1:]))
            where = mids[np.argmax(slopes, axis=1)]
            p = float(np.mean((where >= 0.3) & (where <= 3.0)))
            out.append(Verdict(stmt, f"steepest interval middle at omega = {_interval(where)} (phi = {phi_top:g}; "
                               f"grid {', '.join(f'{o:g}' for o in oms)})", verdict(p), crit, "fig1c", p))
        else:
            out.append(no_error(stmt, "see fig1c", "fig1c", crit))
    else:
        out.append(missing(stmt, "fewer than 3 nonzero frequencies in the grid", "fig1c", crit))
    stmt = "SO: the viscosity levels off above omega gamma0 / rate ~ 6-10."
    crit = "the drop per unit ln omega between the two highest grid frequencies (both >= 6) is below half the steepest"
    high = [o for o in oms if o >= 6]
    if len(high) >= 2 and len(oms) >= 3:
        draws = [pos_draws(*data.eta(phi_top, o)) for o in oms]
        if all(d is not None for d in draws):
            le = np.log(np.stack(draws, axis=1))
            slopes = -(np.diff(le, axis=1)) / np.diff(np.log(oms))[None, :]
            ratio = slopes[:, -1] / slopes.max(axis=1)
            p = float(np.mean(ratio < 0.5))
            out.append(Verdict(stmt, f"last slope / steepest = {_interval(ratio)}", verdict(p), crit, "fig1c", p))
        else:
            out.append(no_error(stmt, "see fig1c", "fig1c", crit))
    else:
        out.append(missing(stmt, f"the grid has {len(high)} frequency >= 6 (needs 2; the full scale has 6, 10, 20)",
                           "fig1c", crit))

    # 3. drop grows with phi; a decade at 0.56
    stmt = "SO: the drop grows with phi."
    crit = f"eta_SS/eta_SO(omega = {om_hi:g}) larger at phi = {max(phis):g} than at phi = {min(phis):g}"
    r_hi, r_lo = _so_ratio_draws(data, max(phis), om_hi), _so_ratio_draws(data, min(phis), om_hi)
    if r_hi is not None and r_lo is not None and len(phis) >= 2:
        p = float(np.mean(r_hi > r_lo))
        out.append(Verdict(stmt, f"ratio {_interval(r_lo)} at phi = {min(phis):g}, {_interval(r_hi)} at "
                           f"phi = {max(phis):g}", verdict(p), crit, "fig1d", p))
    else:
        out.append(no_error(stmt, "see fig1d", "fig1d", crit))
    stmt = "SO: the drop is about a decade at phi = 0.56."
    crit = f"eta_SS/eta_SO(omega = {om_hi:g}) at phi = 0.56 between 5 and 20 (a decade within a factor 2)"
    if 0.56 in phis:
        r = _so_ratio_draws(data, 0.56, om_hi)
        if r is None:
            out.append(no_error(stmt, "see fig1d", "fig1d", crit))
        else:
            p = float(np.mean((r >= 5) & (r <= 20)))
            out.append(Verdict(stmt, f"ratio = {_interval(r)}", verdict(p), crit, "fig1d", p))
    else:
        out.append(missing(stmt, "phi = 0.56 not in this scale's grid", "fig1d", crit))

    # 4. SO shifts jamming to ~0.60
    stmt = "SO shifts jamming to about phi = 0.60."
    crit = (f"fit of eta_SO(omega = {om_hi:g}) = A (1 - phi/phi_m,SO)^-2: agree if 0.58 <= phi_m,SO <= 0.62 "
            "and phi_m,SO > phi_m,SS")
    dso = [pos_draws(*data.eta(p, om_hi)) for p in phis]
    if len(phis) >= 2 and all(d is not None for d in dso + ds):
        pm_so = fit_phi_m(phis, np.stack(dso, axis=1))
        pm_ss = fit_phi_m(phis, np.stack(ds, axis=1))
        p = float(np.mean((pm_so >= 0.58) & (pm_so <= 0.62) & (pm_so > pm_ss)))
        out.append(Verdict(stmt, f"phi_m,SO = {_interval(pm_so)}", verdict(p), crit, "fig1d", p))
    else:
        out.append(no_error(stmt, "see fig1d", "fig1d", crit))

    # 5. friction
    stmt = "SO: the drop shrinks as friction falls."
    mu_lo = min(plan.mus_low) if plan.mus_low else None
    phi_mu = max(plan.phis_mu) if plan.phis_mu else None
    crit = f"eta_SS/eta_SO(omega = {om_hi:g}) at mu_s = {mu_lo} smaller than at mu_s = 1 (phi = {phi_mu})"
    if mu_lo is not None:
        r1, r0 = _so_ratio_draws(data, phi_mu, om_hi, 1.0), _so_ratio_draws(data, phi_mu, om_hi, mu_lo)
        if r1 is not None and r0 is not None:
            p = float(np.mean(r0 < r1))
            out.append(Verdict(stmt, f"ratio {_interval(r0)} at mu_s = {mu_lo:g}, {_interval(r1)} at mu_s = 1",
                               verdict(p), crit, "fig1e", p))
        else:
            out.append(no_error(stmt, "see fig1e", "fig1e", crit))
    else:
        out.append(missing(stmt, "no lower friction in the grid", "fig1e", crit))

    # 6. contact vs hydro
    stmt = "SO: the drop is in the contact stress; the hydrodynamic part barely moves."
    phi_a = plan.phi_2a
    crit = (f"at phi = {phi_a:g}, SS -> SO(omega = {om_hi:g}): contact part falls, and by at least 3x the "
            "absolute change of the hydrodynamic part")
    rs, rh = data.so_row(phi_a, 0.0), data.so_row(phi_a, om_hi)
    if rs is not None and rh is not None:
        c0 = lin_draws(_f(rs, "eta_r_contact"), _f(rs, "eta_r_contact_sem"))
        c1 = lin_draws(_f(rh, "eta_r_contact"), _f(rh, "eta_r_contact_sem"))
        h0 = lin_draws(_f(rs, "eta_r_hydro"), _f(rs, "eta_r_hydro_sem"))
        h1 = lin_draws(_f(rh, "eta_r_hydro"), _f(rh, "eta_r_hydro_sem"))
        if all(x is not None for x in (c0, c1, h0, h1)):
            dc, dh = c0 - c1, np.abs(h1 - h0)
            p = float(np.mean((dc > 0) & (dc >= 3 * dh)))
            out.append(Verdict(stmt, f"contact {_pm(_f(rs, 'eta_r_contact'), _f(rs, 'eta_r_contact_sem'))} -> "
                               f"{_pm(_f(rh, 'eta_r_contact'), _f(rh, 'eta_r_contact_sem'))}; hydrodynamic "
                               f"{_pm(_f(rs, 'eta_r_hydro'), _f(rs, 'eta_r_hydro_sem'))} -> "
                               f"{_pm(_f(rh, 'eta_r_hydro'), _f(rh, 'eta_r_hydro_sem'))}", verdict(p), crit, "fig2a", p))
        else:
            out.append(no_error(stmt, "see fig2a", "fig2a", crit))
    else:
        out.append(missing(stmt, f"phi = {phi_a:g} runs missing", "fig2a", crit))

    # 7. primary-direction oscillation does not help
    stmt = "Oscillation along the primary direction (omega_pri) does not help."
    crit = (f"biaxial with omega = 0, omega_pri = {max(plan.omega_pris) if plan.omega_pris else '-'}: "
            f"eta / eta_SS above 0.7 at phi = {plan.phi_biaxial:g} (no substantial reduction)")
    if plan.omega_pris:
        ob = max(plan.omega_pris)
        db = pos_draws(*data.value("biaxial", "eta_r", phi=plan.phi_biaxial, omega_pri=ob))
        dss = pos_draws(*data.eta(plan.phi_biaxial, 0.0))
        if db is not None and dss is not None:
            p = float(np.mean(db / dss > 0.7))
            out.append(Verdict(stmt, f"eta_biaxial/eta_SS = {_interval(db / dss)}", verdict(p), crit, "fig1c", p))
        else:
            out.append(no_error(stmt, "see table", "fig1c", crit))
    else:
        out.append(missing(stmt, "no biaxial run in the grid", "", crit))

    # 8. AO n = 1 cuts viscosity by ~96 %
    stmt = "AO at phi = 0.56, gamma0 = Gamma = 0.01: even n = 1 cuts the viscosity by about 96 %."
    crit = (f"1 - eta_AO,primary(n = 1, alpha = {plan.ao_alpha_ref:g}) / eta_SS at phi = {plan.phi_ao:g} "
            "between 0.90 and 0.99")
    dao = pos_draws(*data.value("AO", "eta_r_primary", phi=plan.phi_ao, n=1, alpha=plan.ao_alpha_ref))
    dss = pos_draws(*data.eta(plan.phi_ao, 0.0))
    if plan.phi_ao != 0.56:
        out.append(missing(stmt, f"AO runs are at phi = {plan.phi_ao:g} at this scale", "fig3a", crit))
    elif dao is not None and dss is not None:
        red = 1.0 - dao / dss
        p = float(np.mean((red >= 0.90) & (red <= 0.99)))
        out.append(Verdict(stmt, f"reduction = {_interval(red)}", verdict(p), crit, "fig3a", p))
    else:
        out.append(no_error(stmt, "see fig3a", "fig3a", crit))

    # 9. AO dissipation below SS for alpha in 0.58-0.9, ~45 % near 0.8
    wss = pos_draws(*data.value("SS", "W", phi=plan.phi_ao, mu=1.0))
    for a_, claim, lo, hi in ((0.8, "AO: dissipation falls below steady shear near alpha = 0.8, by about 45 %.", 0.40, 0.70),
                              (0.5, "AO: dissipation is not reduced below alpha ~ 0.58 (here alpha = 0.5).", 1.0, math.inf),
                              (0.9, "AO: dissipation is still below steady shear at alpha = 0.9.", 0.0, 1.0)):
        crit = (f"W/W_SS (n = 1, phi = {plan.phi_ao:g}) between {lo:g} and {hi:g}" if math.isfinite(hi)
                else f"W/W_SS (n = 1, phi = {plan.phi_ao:g}) above 1")
        if a_ not in plan.ao_alphas:
            out.append(missing(claim, f"alpha = {a_:g} not in this scale's grid", "fig3c", crit))
            continue
        dw = pos_draws(*data.value("AO", "W", phi=plan.phi_ao, n=1, alpha=a_))
        if dw is not None and wss is not None and plan.phi_ao == 0.56:
            ratio = dw / wss
            p = float(np.mean((ratio >= lo) & (ratio <= hi)))
            out.append(Verdict(claim, f"W/W_SS = {_interval(ratio)}", verdict(p), crit, "fig3c", p))
        elif plan.phi_ao != 0.56:
            out.append(missing(claim, f"AO runs are at phi = {plan.phi_ao:g} at this scale", "fig3c", crit))
        else:
            out.append(no_error(claim, "see fig3c", "fig3c", crit))

    # 10. pure oscillation: absorbing states
    for phi in plan.phis_osc:
        out.append(_osc_verdict(data, phi))
    stmt = "Pure oscillation: the absorbing-state transition lies between phi = 0.58 and 0.59."
    crit = "needs oscillation runs at phi <= 0.58 and >= 0.59 that both agree with the two statements above"
    lows = [v for v in out if v.statement.startswith("Pure oscillation") and "(<= 0.58)" in v.statement]
    highs = [v for v in out if v.statement.startswith("Pure oscillation") and "(> 0.59)" in v.statement]
    if lows and highs:
        near = [p for p in plan.phis_osc if 0.57 <= p <= 0.60]
        v = AGREE if (all(x.verdict == AGREE for x in lows + highs) and len(near) >= 2) else (
            DISAGREE if any(x.verdict == DISAGREE for x in lows + highs) else OPEN)
        why = "" if len(near) >= 2 else " (too few phi near the transition to place it)"
        out.append(Verdict(stmt, "phi = " + ", ".join(f"{p:g}" for p in plan.phis_osc) + why,
                           v if len(near) >= 2 or v == DISAGREE else OPEN, crit, "fig2c"))
    else:
        out.append(missing(stmt, "oscillation runs on one side only", "fig2c", crit))

    # 11. feedback
    out.append(Verdict("Feedback: driving omega from a controller can hold the viscosity at a set point.",
                       "not part of the validation set (the controller is a separate component)", MISSING,
                       "closed-loop runs with the controller", ""))

    # further checks (from the paper's text)
    oms_sorted = sorted(o for o in plan.omegas if o > 0)
    for phi in phis if len(oms_sorted) >= 2 else []:
        stmt = f"SO cross-shear cost grows like (omega gamma0 / rate)^2 (phi = {phi:g})."
        o1, o2 = oms_sorted[-2], oms_sorted[-1]
        expect = (o2 / o1) ** 2
        crit = f"W_zy({o2:g}) / W_zy({o1:g}) within a factor 2 of ({o2:g}/{o1:g})^2 = {expect:.3g}"
        d1 = pos_draws(*data.value("SO", "W_zy", phi=phi, mu=1.0, omega=o1))
        d2 = pos_draws(*data.value("SO", "W_zy", phi=phi, mu=1.0, omega=o2))
        if d1 is not None and d2 is not None:
            q = d2 / d1
            p = float(np.mean((q >= expect / 2) & (q <= 2 * expect)))
            extra.append(Verdict(stmt, f"ratio = {_interval(q)}", verdict(p), crit, "fig1f", p))
        else:
            extra.append(no_error(stmt, "see fig1f", "fig1f", crit))
    stmt = "AO viscosity does not depend on alpha (rate independence)."
    al = sorted(plan.ao_alphas)
    if len(al) >= 2:
        crit = (f"eta_AO,primary(alpha = {al[0]:g}) / eta_AO,primary(alpha = {al[-1]:g}) between 0.8 and 1.25 "
                f"(n = 1, phi = {plan.phi_ao:g})")
        d1 = pos_draws(*data.value("AO", "eta_r_primary", phi=plan.phi_ao, n=1, alpha=al[0]))
        d2 = pos_draws(*data.value("AO", "eta_r_primary", phi=plan.phi_ao, n=1, alpha=al[-1]))
        if d1 is not None and d2 is not None:
            q = d1 / d2
            p = float(np.mean((q >= 0.8) & (q <= 1.25)))
            extra.append(Verdict(stmt, f"ratio = {_interval(q)}", verdict(p), crit, "fig3a", p))
        else:
            extra.append(no_error(stmt, "see fig3a", "fig3a", crit))
    stmt = "SO opens contacts: fewer contacts per particle than under SS (Fig 2B inset)."
    crit = f"G(0) of the final configuration and mean contacts per particle, phi = {phi_top:g}, SS vs omega = {om_hi:g}"
    a, b = data.so_row(phi_top, 0.0), data.so_row(phi_top, om_hi)
    if a is not None and b is not None:
        ca, cb = _f(a, "contacts_per_particle"), _f(b, "contacts_per_particle")
        extra.append(Verdict(stmt, f"contacts per particle {ca:.3g} (SS) -> {cb:.3g} (SO); G(0) {_f(a, 'G_0'):.3g} -> "
                             f"{_f(b, 'G_0'):.3g}", "indicative only: " + ("fewer" if cb < ca else "not fewer"),
                             crit + " (no error bar)", "", math.nan))
    return out, extra


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _err(x: float, s: float) -> float:
    return s if math.isfinite(s) else 0.0


def _omega_axis(oms: Sequence[float]) -> tuple[list[float], float]:
    """Positions on a log axis: omega = 0 (steady shear) drawn at a third of the smallest omega."""
    pos = [o for o in oms if o > 0]
    ss_at = (min(pos) / 3.0) if pos else 0.1
    return [o if o > 0 else ss_at for o in oms], ss_at


def fig_1c(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    xs, ss_at = _omega_axis(plan.omegas)
    for phi in plan.phis:
        ys = [data.eta(phi, o) for o in plan.omegas]
        ax.errorbar(xs, [y[0] for y in ys], yerr=[_err(*y) for y in ys], marker="o", capsize=3, label=f"phi = {phi:g}")
    for ob in plan.omega_pris:
        v = data.value("biaxial", "eta_r", phi=plan.phi_biaxial, omega_pri=ob)
        ax.errorbar([ob], [v[0]], yerr=[_err(*v)], marker="s", mfc="none", color="k", capsize=3, ls="none",
                    label=f"omega_pri = {ob:g}, omega = 0 (phi = {plan.phi_biaxial:g})" if ob == max(plan.omega_pris) else None)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axvline(ss_at * 1.7, color="0.8", lw=0.8)
    ax.set_xlabel("omega gamma0 / rate  (leftmost points: steady shear)")
    ax.set_ylabel("eta_r")
    ax.set_title(f"Fig 1C: SO, gamma0 = 0.01, N = {plan.n}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_1d(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9, 3.8))
    for om, lab in ((0.0, "SS"), (plan.omega_hi, f"SO, omega = {plan.omega_hi:g}")):
        ys = [data.eta(p, om) for p in plan.phis]
        ax.errorbar(plan.phis, [y[0] for y in ys], yerr=[_err(*y) for y in ys], marker="o", capsize=3, label=lab)
    ax.set_yscale("log")
    ax.set_xlabel("phi")
    ax.set_ylabel("eta_r")
    ax.set_title("Fig 1D: SS and high-frequency SO (mu_s = 1)")
    ax.legend(fontsize=8)
    d = []
    for p in plan.phis:
        a, b = data.eta(p, 0.0), data.eta(p, plan.omega_hi)
        d.append((a[0] - b[0], math.hypot(_err(*a), _err(*b))))
    ax2.errorbar(plan.phis, [x[0] for x in d], yerr=[x[1] for x in d], marker="o", capsize=3, color="C2")
    ax2.set_yscale("symlog", linthresh=1.0)
    ax2.set_xlabel("phi")
    ax2.set_ylabel("eta_SS - eta_SO")
    ax2.set_title("inset of 1D: difference")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_1e(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for i, mu in enumerate([1.0] + sorted(plan.mus_low)):
        phis = plan.phis if mu == 1.0 else plan.phis_mu
        for om, ls, lab in ((0.0, "-", "SS"), (plan.omega_hi, "--", f"SO {plan.omega_hi:g}")):
            ys = [data.eta(p, om, mu) for p in phis]
            ax.errorbar(phis, [y[0] for y in ys], yerr=[_err(*y) for y in ys], marker="o", ls=ls, capsize=3,
                        color=f"C{i}", label=f"mu_s = {mu:g}, {lab}")
    ax.set_yscale("log")
    ax.set_xlabel("phi")
    ax.set_ylabel("eta_r")
    ax.set_title("Fig 1E: friction dependence of the SO reduction")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_1f(data: Data, plan, path: Path) -> None:
    plt = _plt()
    phis = list(plan.phis)[-2:] if len(plan.phis) >= 2 else list(plan.phis)
    fig, axes = plt.subplots(1, len(phis), figsize=(4.5 * len(phis), 3.8), squeeze=False)
    xs, _ = _omega_axis(plan.omegas)
    for ax, phi in zip(axes[0], phis):
        wss = data.value("SS", "W", phi=phi, mu=1.0)[0]
        for key, lab in (("W", "W (total)"), ("W_xy", "xy part"), ("W_zy", "zy part")):
            ys = []
            for o in plan.omegas:
                tag, kw = ("SS", {}) if o == 0 else ("SO", {"omega": o})
                ys.append(data.value(tag, key, phi=phi, mu=1.0, **kw))
            ax.errorbar(xs, [y[0] / wss for y in ys], yerr=[_err(*y) / wss for y in ys], marker="o", capsize=3, label=lab)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("omega gamma0 / rate (leftmost: SS)")
        ax.set_ylabel("W / W_SS")
        ax.set_title(f"Fig 1F: phi = {phi:g}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_2a(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    xs, _ = _omega_axis(plan.omegas)
    phi = plan.phi_2a
    for key, lab in (("eta_r", "total"), ("eta_r_contact", "contact"), ("eta_r_hydro", "hydrodynamic")):
        ys = []
        for o in plan.omegas:
            r = data.so_row(phi, o)
            ys.append((_f(r, key), _f(r, key + "_sem")) if r else (math.nan, math.nan))
        ax.errorbar(xs, [y[0] for y in ys], yerr=[_err(*y) for y in ys], marker="o", capsize=3, label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("omega gamma0 / rate (leftmost: SS)")
    ax.set_ylabel("share of eta_r")
    ax.set_title(f"Fig 2A: contact and hydrodynamic parts, phi = {phi:g}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _json_list(text: str) -> list[float]:
    import json

    try:
        return [float(v) for v in json.loads(text)] if text else []
    except (ValueError, TypeError):
        return []


def fig_2c(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9.5, 3.8))
    for phi in plan.phis_osc:
        r = data.find("osc", phi=phi)
        if r is None:
            continue
        fr = _json_list(r.get("irreversibility_per_cycle", ""))
        md = _json_list(r.get("displacement_median_per_cycle", ""))
        ax.plot(range(1, len(fr) + 1), fr, marker="o", ms=3, label=f"phi = {phi:g}")
        ax2.plot(range(1, len(md) + 1), md, marker="o", ms=3, label=f"phi = {phi:g}")
    ax.set_xlabel("cycle")
    ax.set_ylabel("irreversible fraction (|dr| > 1e-5 a_i)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("Fig 2C: pure oscillation, gamma0 = 0.01")
    ax.legend(fontsize=8)
    ax2.axhline(1e-5, color="k", lw=0.8, ls="--")
    ax2.set_yscale("log")
    ax2.set_xlabel("cycle")
    ax2.set_ylabel("median net displacement per cycle / a")
    ax2.set_title("net displacement (dashed: 1e-5 threshold)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_3a(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ns = sorted(plan.ao_ns)
    ys = [data.value("AO", "eta_r_primary", phi=plan.phi_ao, n=n, alpha=plan.ao_alpha_ref) for n in ns]
    ax.errorbar(ns, [y[0] for y in ys], yerr=[_err(*y) for y in ys], marker="o", capsize=3,
                label=f"AO, alpha = {plan.ao_alpha_ref:g}")
    for a_ in sorted(plan.ao_alphas):
        if a_ != plan.ao_alpha_ref:
            v = data.value("AO", "eta_r_primary", phi=plan.phi_ao, n=1, alpha=a_)
            ax.errorbar([1], [v[0]], yerr=[_err(*v)], marker="s", mfc="none", capsize=3, ls="none",
                        label=f"AO n = 1, alpha = {a_:g}")
    ss = data.eta(plan.phi_ao, 0.0)
    if math.isfinite(ss[0]):
        ax.axhline(ss[0], color="k", lw=1, label="steady shear")
        if math.isfinite(ss[1]):
            ax.axhspan(ss[0] - ss[1], ss[0] + ss[1], color="0.85")
    ax.set_yscale("log")
    ax.set_xlabel("n (oscillation periods per AO phase)")
    ax.set_ylabel("eta_r (primary phases)")
    ax.set_title(f"Fig 3A: AO, gamma0 = Gamma = 0.01, phi = {plan.phi_ao:g}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_3c(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    wss = data.value("SS", "W", phi=plan.phi_ao, mu=1.0)
    for n in sorted(set(plan.ao_alpha_ns) | ({1} if plan.ao_alpha_ns else set())):
        al = sorted(plan.ao_alphas if n in plan.ao_alpha_ns else [plan.ao_alpha_ref])
        ys = [data.value("AO", "W", phi=plan.phi_ao, n=n, alpha=a_) for a_ in al]
        rel = [(y[0] / wss[0], (y[0] / wss[0]) * math.hypot(_err(*y) / y[0] if y[0] else 0,
                                                              _err(*wss) / wss[0] if wss[0] else 0)) for y in ys]
        ax.errorbar(al, [r[0] for r in rel], yerr=[r[1] for r in rel], marker="o", capsize=3, label=f"n = {n}")
    for n in plan.ao_ns:
        if n not in plan.ao_alpha_ns:
            y = data.value("AO", "W", phi=plan.phi_ao, n=n, alpha=plan.ao_alpha_ref)
            ax.errorbar([plan.ao_alpha_ref], [y[0] / wss[0]], yerr=[_err(*y) / wss[0]], marker="s", capsize=3,
                        ls="none", label=f"n = {n}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_yscale("log")
    ax.set_xlabel("alpha (fraction of the cycle spent oscillating)")
    ax.set_ylabel("W / W_SS")
    ax.set_title(f"Fig 3C: AO dissipation, phi = {plan.phi_ao:g}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FIGURES: dict[str, tuple[str, Callable]] = {
    "fig1c": ("Fig 1C: eta_r against omega gamma0 / rate at several phi (SO; steady shear at the left)", fig_1c),
    "fig1d": ("Fig 1D: SS against high-frequency SO as a function of phi, and their difference", fig_1d),
    "fig1e": ("Fig 1E: lower friction", fig_1e),
    "fig1f": ("Fig 1F: W / W_SS for SO with its xy and zy parts", fig_1f),
    "fig2a": ("Fig 2A: contact and hydrodynamic parts of eta_r", fig_2a),
    "fig2c": ("Fig 2C: irreversibility against cycles of pure oscillation", fig_2c),
    "fig3a": ("Fig 3A: AO viscosity against n", fig_3a),
    "fig3c": ("Fig 3C: AO dissipation against alpha", fig_3c),
}


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------

def _md_escape(text: str) -> str:
    return str(text).replace("|", "\\|")


def _verdict_table(rows: list[Verdict]) -> list[str]:
    lines = ["| # | statement | measured here | verdict | criterion | figure |", "|---|---|---|---|---|---|"]
    for i, v in enumerate(rows, 1):
        fig = f"[{v.figure}]({v.figure}.png)" if v.figure else ""
        pr = f" (P = {v.probability:.2f})" if math.isfinite(v.probability) else ""
        lines.append(f"| {i} | {_md_escape(v.statement)} | {_md_escape(v.measured)} | **{v.verdict}**{pr} | "
                     f"{_md_escape(v.criterion)} | {fig} |")
    return lines


def _runs_table(rows: Sequence[dict]) -> list[str]:
    cols = [("tag", "run"), ("system.phi", "phi"), ("physics.contacts.mu", "mu_s"), ("protocol.omega", "omega"),
            ("protocol.omega_pri", "omega_pri"), ("protocol.n", "n"), ("protocol.alpha", "alpha")]
    meas = [("eta_r", "eta_r"), ("eta_r_primary", "eta_r (primary)"), ("eta_r_contact", "contact"),
            ("eta_r_hydro", "hydro"), ("W", "W"), ("W_zy", "W_zy"), ("contacts_per_particle", "contacts/particle"),
            ("irreversibility", "irrev."), ("max_overlap", "max overlap"), ("wall_s", "wall s")]
    lines = ["| " + " | ".join(h for _, h in cols + meas) + " |", "|" + "---|" * (len(cols) + len(meas))]
    order = {"SS": 0, "SO": 1, "biaxial": 2, "osc": 3, "AO": 4}

    def key(r):
        return (order.get(r.get("tag", ""), 9), _f(r, "physics.contacts.mu") * -1, _f(r, "system.phi"),
                _f(r, "protocol.omega"), _f(r, "protocol.n"), _f(r, "protocol.alpha"))

    for r in sorted(rows, key=key):
        cells = [r.get(k, "") for k, _ in cols]
        for k, _ in meas:
            v, s = _f(r, k), _f(r, k + "_sem")
            cells.append("" if not math.isfinite(v) else (f"{v:.3g} ± {s:.2g}" if math.isfinite(s) else f"{v:.3g}"))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def write_report(out_dir: Path, plan, rows: Sequence[dict], failures: Sequence[dict] = (), wall_s: float = math.nan,
                 skipped: int = 0, estimate_s: float = math.nan, command: str = "") -> Path:
    """Figures (one PNG each) and ``report.md`` in ``out_dir``; returns the report's path."""
    out_dir = Path(out_dir)
    data = Data(rows)
    made = {}
    for name, (caption, fn) in FIGURES.items():
        path = out_dir / f"{name}.png"
        fn(data, plan, path)
        made[name] = caption
    stmts, extra = statements(data, plan)
    counts = {k: sum(v.verdict == k for v in stmts) for k in (AGREE, DISAGREE, OPEN, MISSING)}
    L: list[str] = []
    L.append(f"# Validation report: Ness, Mari & Cates (2018) at reduced scale ({plan.name})")
    L.append("")
    L.append(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} by `{command or 'shearloop validate'}` on "
             f"{platform.node()} ({platform.machine()}, Python {platform.python_version()}).")
    if math.isfinite(wall_s):
        resumed = f"; {skipped} runs were already in runs.csv (resumed)" if skipped else ""
        L.append(f"Wall time of this invocation: **{wall_s:.0f} s** (estimated beforehand: {estimate_s:.0f} s){resumed}.")
    L.append("")
    L.append("## Scale and settings")
    L.append("")
    L.append(f"* N = {plan.n} particles (paper: O(1000)), bidisperse 1:1.4, equal volume; seed {plan.seed}; every run "
             f"starts from its own packing presheared by {plan.preshear:g} strain units of steady shear.")
    L.append(f"* Contacts kn = {plan.kn:g}, kt = kn/2 (units 6 pi eta a rate), mu_s = 1 unless stated; lubrication "
             "full, delta = 1e-3, cutoff 0.5; Stokes drag; rotation on. gamma0 = Gamma = 0.01.")
    L.append(f"* SS/SO/biaxial: {plan.strain_so:g} strain units; AO: {plan.strain_ao:g} primary strain units "
             f"({int(round(plan.strain_ao / 0.01))} cycles); pure oscillation: {plan.cycles} cycles at omega gamma0/rate = "
             f"{plan.osc_omega:g}, midpoint integrator, disp_max = {plan.osc_disp_max:g}, CG tol 1e-8.")
    L.append("* Averages over the second half of each protocol; error bars are block standard errors (the largest over 4 to 10 blocks). "
             "At this scale the blocks are shorter than the stress correlation strain, so the error bars are "
             "**lower bounds**: treat 'agree' and 'disagree' as indicative, and 'not resolved' as the honest default. "
             "Run-to-run (sample-to-sample) scatter is not in them either: one seed per point. Small systems close to "
             "their (finite-size) jamming point jump between flowing and nearly jammed states, so single points can "
             "be off by several times their error bar.")
    L.append(f"* Contact stiffness and rate independence: kn is fixed in units of 6 pi eta a rate_ref, so phases "
             "driven faster than rate_ref (AO primary phases at rate/(1-alpha), SO cross rates up to omega rate) see "
             "relatively softer contacts. A check at N = 40, phi = 0.56 (AO n = 1, 0.3 strain) found "
             "eta_AO,primary = 518 ± 22 (alpha 0.5) against 82 ± 20 (alpha 0.9) at kn = 1e5, but 63 ± 12 against "
             "48 ± 12 at kn = 1e6: the hard-sphere (rate-independent) limit needs kn to grow with the peak rate. "
             "AO and high-frequency SO verdicts at this kn are therefore provisional.")
    L.append("* Verdicts: the measured quantities are sampled from their error distributions and each statement's "
             "criterion is evaluated on every sample: P >= 0.95 agree, P <= 0.05 disagree, otherwise not resolved.")
    L.append("")
    L.append("## The paper's findings (PHYSICS.md) against this run")
    L.append("")
    L.append(f"Summary: {counts[AGREE]} agree, {counts[DISAGREE]} disagree, {counts[OPEN]} not resolved, "
             f"{counts[MISSING]} not measured.")
    L.append("")
    L += _verdict_table(stmts)
    L.append("")
    L.append("### Further checks (from the paper's text)")
    L.append("")
    L += _verdict_table(extra)
    L.append("")
    L.append("## Figures")
    L.append("")
    for name, caption in made.items():
        L.append(f"### {caption}")
        L.append("")
        L.append(f"![{name}]({name}.png)")
        L.append("")
    L.append("## Runs")
    L.append("")
    L.append(f"{len(rows)} runs in `runs.csv` (one row per run: parameters, all measurements, wall time).")
    L.append("")
    L += _runs_table(rows)
    L.append("")
    if failures:
        L.append("## Failed runs")
        L.append("")
        L.append("These are not in the table (tracebacks in `runs.failures.jsonl`); rerun the command to retry them.")
        L.append("")
        for f in failures:
            params = ", ".join(f"{k}={v}" for k, v in f.items() if "." in k and v)
            L.append(f"* {f.get('tag', '')} {params}: {f.get('error', '')}")
        L.append("")
    path = out_dir / "report.md"
    path.write_text("\n".join(L) + "\n", encoding="utf-8")
    return path
