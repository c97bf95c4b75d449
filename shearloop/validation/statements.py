"""The paper's statements as verdicts on a validation table.

:func:`statements` turns every statement of docs/physics.md#what-the-paper-found into a predicate on
measured quantities (e.g. "eta_SS / eta_SO(omega_hi) at phi = 0.56 lies between 5 and 20" for
"about a decade"), evaluated on draws of those quantities within their error bars
(:mod:`shearloop.validation.data`):

* P >= 0.95: **agree**; P <= 0.05: **disagree**;
* otherwise **not resolved at this scale** (the error bars admit both);
* a quantity without an error bar (run too short: fewer than 8 averaged windows) or not in the grid: **not resolved**
  or **not measured** -- never a verdict by default.

It also returns further checks taken from the paper's text (not in docs/physics.md#what-the-paper-found), among them
Fig 3B's: AO n = 1 cuts the viscosity more than high-frequency SO at phi > 0.54. Tolerances of
"about" statements are stated beside each one.
"""
from __future__ import annotations

import math

import numpy as np

from .data import (AGREE, DISAGREE, MISSING, OPEN, Data, Verdict, cell, fit_phi_m, interval_text,
                            json_list, lin_draws, pm_text, pos_draws, verdict)

__all__ = ["statements"]

def _missing(stmt: str, why: str, fig: str, crit: str = "") -> Verdict:
    return Verdict(stmt, why, MISSING, crit, fig)


def _no_error(stmt: str, measured: str, fig: str, crit: str) -> Verdict:
    return Verdict(stmt, measured + " (no error bar: fewer than 8 averaged windows)", OPEN, crit, fig)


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
    frac = cell(r, "irreversibility")
    n = max(cell(r, "n_particles"), 1.0)
    md = np.array(json_list(r.get("displacement_median_per_cycle", "")))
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
    """(docs/physics.md#what-the-paper-found statements, further checks) with measured values and verdicts.

    The order of the draws is fixed (the sampler is seeded once per process), so a table gives the
    same verdicts run after run.
    """
    ss_draws = [pos_draws(*data.eta(p, 0.0)) for p in plan.phis]  # shared by both jamming fits
    out = [_ss_divergence(data, plan, ss_draws)]
    out += _so_frequency(data, plan)
    out += _so_phi_drop(data, plan)
    out.append(_so_jamming_shift(data, plan, ss_draws))
    out += _so_mechanism(data, plan)
    out += _ao_statements(data, plan)
    out += _oscillation_statements(data, plan)
    out.append(Verdict("Feedback: driving omega from a controller can hold the viscosity at a set point.",
                       "not part of the validation set (the controller is a separate component)", MISSING,
                       "closed-loop runs with the controller", ""))
    return out, _further_checks(data, plan)


def _ss_divergence(data: Data, plan, ds: list) -> Verdict:
    phis = list(plan.phis)
    stmt = "Steady shear, mu_s = 1: viscosity diverges near phi_m ~ 0.58."
    crit = "fit eta_SS = A (1 - phi/phi_m)^-2 to the SS points; agree if 0.56 <= phi_m <= 0.60"
    if len(phis) >= 2 and all(d is not None for d in ds):
        pm = fit_phi_m(phis, np.stack(ds, axis=1))
        p = float(np.mean((pm >= 0.56) & (pm <= 0.60)))
        return Verdict(stmt, f"phi_m = {interval_text(pm)} from phi = {', '.join(f'{x:g}' for x in phis)}",
                       verdict(p), crit, "fig1d", p)
    return _no_error(stmt, "eta_SS = " + ", ".join(pm_text(*data.eta(p, 0.0)) for p in phis), "fig1d", crit)


def _so_frequency(data: Data, plan) -> list[Verdict]:
    """SO falls with omega; steepest near 1; levels off above 6-10 (at the largest phi)."""
    out: list[Verdict] = []
    om_hi = plan.omega_hi
    phi_top = max(plan.phis)
    stmt = "SO: viscosity falls as omega gamma0 / rate grows."
    crit = f"eta_SO(omega = {om_hi:g}) / eta_SS at phi = {phi_top:g} below 0.8"
    r = _so_ratio_draws(data, phi_top, om_hi)
    if r is None:
        out.append(_no_error(stmt, f"eta_SS = {pm_text(*data.eta(phi_top, 0))}, eta_SO = {pm_text(*data.eta(phi_top, om_hi))}",
                            "fig1c", crit))
    else:
        p = float(np.mean(1.0 / r < 0.8))
        out.append(Verdict(stmt, f"eta_SO/eta_SS = {interval_text(1.0 / r)} at phi = {phi_top:g}", verdict(p), crit, "fig1c", p))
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
            out.append(Verdict(stmt, f"steepest interval middle at omega = {interval_text(where)} (phi = {phi_top:g}; "
                               f"grid {', '.join(f'{o:g}' for o in oms)})", verdict(p), crit, "fig1c", p))
        else:
            out.append(_no_error(stmt, "see fig1c", "fig1c", crit))
    else:
        out.append(_missing(stmt, "fewer than 3 nonzero frequencies in the grid", "fig1c", crit))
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
            out.append(Verdict(stmt, f"last slope / steepest = {interval_text(ratio)}", verdict(p), crit, "fig1c", p))
        else:
            out.append(_no_error(stmt, "see fig1c", "fig1c", crit))
    else:
        out.append(_missing(stmt, f"the grid has {len(high)} frequency >= 6 (needs 2; the full scale has 6, 10, 20)",
                           "fig1c", crit))
    return out


def _so_phi_drop(data: Data, plan) -> list[Verdict]:
    """The SO drop grows with phi; about a decade at 0.56."""
    out: list[Verdict] = []
    om_hi = plan.omega_hi
    phis = list(plan.phis)
    stmt = "SO: the drop grows with phi."
    crit = f"eta_SS/eta_SO(omega = {om_hi:g}) larger at phi = {max(phis):g} than at phi = {min(phis):g}"
    r_hi, r_lo = _so_ratio_draws(data, max(phis), om_hi), _so_ratio_draws(data, min(phis), om_hi)
    if r_hi is not None and r_lo is not None and len(phis) >= 2:
        p = float(np.mean(r_hi > r_lo))
        out.append(Verdict(stmt, f"ratio {interval_text(r_lo)} at phi = {min(phis):g}, {interval_text(r_hi)} at "
                           f"phi = {max(phis):g}", verdict(p), crit, "fig1d", p))
    else:
        out.append(_no_error(stmt, "see fig1d", "fig1d", crit))
    stmt = "SO: the drop is about a decade at phi = 0.56."
    crit = f"eta_SS/eta_SO(omega = {om_hi:g}) at phi = 0.56 between 5 and 20 (a decade within a factor 2)"
    if 0.56 in phis:
        r = _so_ratio_draws(data, 0.56, om_hi)
        if r is None:
            out.append(_no_error(stmt, "see fig1d", "fig1d", crit))
        else:
            p = float(np.mean((r >= 5) & (r <= 20)))
            out.append(Verdict(stmt, f"ratio = {interval_text(r)}", verdict(p), crit, "fig1d", p))
    else:
        out.append(_missing(stmt, "phi = 0.56 not in this scale's grid", "fig1d", crit))
    return out


def _so_jamming_shift(data: Data, plan, ds: list) -> Verdict:
    om_hi = plan.omega_hi
    phis = list(plan.phis)
    stmt = "SO shifts jamming to about phi = 0.60."
    crit = (f"fit of eta_SO(omega = {om_hi:g}) = A (1 - phi/phi_m,SO)^-2: agree if 0.58 <= phi_m,SO <= 0.62 "
            "and phi_m,SO > phi_m,SS")
    dso = [pos_draws(*data.eta(p, om_hi)) for p in phis]
    if len(phis) >= 2 and all(d is not None for d in dso + ds):
        pm_so = fit_phi_m(phis, np.stack(dso, axis=1))
        pm_ss = fit_phi_m(phis, np.stack(ds, axis=1))
        p = float(np.mean((pm_so >= 0.58) & (pm_so <= 0.62) & (pm_so > pm_ss)))
        return Verdict(stmt, f"phi_m,SO = {interval_text(pm_so)}", verdict(p), crit, "fig1d", p)
    return _no_error(stmt, "see fig1d", "fig1d", crit)


def _so_mechanism(data: Data, plan) -> list[Verdict]:
    """Friction, contact against hydrodynamic stress, and primary-direction oscillation."""
    out: list[Verdict] = []
    om_hi = plan.omega_hi
    stmt = "SO: the drop shrinks as friction falls."
    mu_lo = min(plan.mus_low) if plan.mus_low else None
    phi_mu = max(plan.phis_mu) if plan.phis_mu else None
    crit = f"eta_SS/eta_SO(omega = {om_hi:g}) at mu_s = {mu_lo} smaller than at mu_s = 1 (phi = {phi_mu})"
    if mu_lo is not None:
        r1, r0 = _so_ratio_draws(data, phi_mu, om_hi, 1.0), _so_ratio_draws(data, phi_mu, om_hi, mu_lo)
        if r1 is not None and r0 is not None:
            p = float(np.mean(r0 < r1))
            out.append(Verdict(stmt, f"ratio {interval_text(r0)} at mu_s = {mu_lo:g}, {interval_text(r1)} at mu_s = 1",
                               verdict(p), crit, "fig1e", p))
        else:
            out.append(_no_error(stmt, "see fig1e", "fig1e", crit))
    else:
        out.append(_missing(stmt, "no lower friction in the grid", "fig1e", crit))

    # contact against hydrodynamic stress
    stmt = "SO: the drop is in the contact stress; the hydrodynamic part barely moves."
    phi_a = plan.phi_2a
    crit = (f"at phi = {phi_a:g}, SS -> SO(omega = {om_hi:g}): contact part falls, and by at least 3x the "
            "absolute change of the hydrodynamic part")
    rs, rh = data.so_row(phi_a, 0.0), data.so_row(phi_a, om_hi)
    if rs is not None and rh is not None:
        c0 = lin_draws(cell(rs, "eta_r_contact"), cell(rs, "eta_r_contact_sem"))
        c1 = lin_draws(cell(rh, "eta_r_contact"), cell(rh, "eta_r_contact_sem"))
        h0 = lin_draws(cell(rs, "eta_r_hydro"), cell(rs, "eta_r_hydro_sem"))
        h1 = lin_draws(cell(rh, "eta_r_hydro"), cell(rh, "eta_r_hydro_sem"))
        if all(x is not None for x in (c0, c1, h0, h1)):
            dc, dh = c0 - c1, np.abs(h1 - h0)
            p = float(np.mean((dc > 0) & (dc >= 3 * dh)))
            out.append(Verdict(stmt, f"contact {pm_text(cell(rs, 'eta_r_contact'), cell(rs, 'eta_r_contact_sem'))} -> "
                               f"{pm_text(cell(rh, 'eta_r_contact'), cell(rh, 'eta_r_contact_sem'))}; hydrodynamic "
                               f"{pm_text(cell(rs, 'eta_r_hydro'), cell(rs, 'eta_r_hydro_sem'))} -> "
                               f"{pm_text(cell(rh, 'eta_r_hydro'), cell(rh, 'eta_r_hydro_sem'))}", verdict(p), crit, "fig2a", p))
        else:
            out.append(_no_error(stmt, "see fig2a", "fig2a", crit))
    else:
        out.append(_missing(stmt, f"phi = {phi_a:g} runs missing", "fig2a", crit))

    # primary-direction oscillation does not help
    stmt = "Oscillation along the primary direction (omega_pri) does not help."
    crit = (f"biaxial with omega = 0, omega_pri = {max(plan.omega_pris) if plan.omega_pris else '-'}: "
            f"eta / eta_SS above 0.7 at phi = {plan.phi_biaxial:g} (no substantial reduction)")
    if plan.omega_pris:
        ob = max(plan.omega_pris)
        db = pos_draws(*data.value("biaxial", "eta_r", phi=plan.phi_biaxial, omega_pri=ob))
        dss = pos_draws(*data.eta(plan.phi_biaxial, 0.0))
        if db is not None and dss is not None:
            p = float(np.mean(db / dss > 0.7))
            out.append(Verdict(stmt, f"eta_biaxial/eta_SS = {interval_text(db / dss)}", verdict(p), crit, "fig1c", p))
        else:
            out.append(_no_error(stmt, "see table", "fig1c", crit))
    else:
        out.append(_missing(stmt, "no biaxial run in the grid", "", crit))
    return out


def _ao_statements(data: Data, plan) -> list[Verdict]:
    """AO at phi_ao: the viscosity cut of n = 1 and the dissipation against alpha."""
    out: list[Verdict] = []
    stmt = "AO at phi = 0.56, gamma0 = Gamma = 0.01: even n = 1 cuts the viscosity by about 96 %."
    crit = (f"1 - eta_AO,primary(n = 1, alpha = {plan.ao_alpha_ref:g}) / eta_SS at phi = {plan.phi_ao:g} "
            "between 0.90 and 0.99")
    dao = pos_draws(*data.value("AO", "eta_r_primary", phi=plan.phi_ao, n=1, alpha=plan.ao_alpha_ref))
    dss = pos_draws(*data.eta(plan.phi_ao, 0.0))
    if plan.phi_ao != 0.56:
        out.append(_missing(stmt, f"AO runs are at phi = {plan.phi_ao:g} at this scale", "fig3a", crit))
    elif dao is not None and dss is not None:
        red = 1.0 - dao / dss
        p = float(np.mean((red >= 0.90) & (red <= 0.99)))
        out.append(Verdict(stmt, f"reduction = {interval_text(red)}", verdict(p), crit, "fig3a", p))
    else:
        out.append(_no_error(stmt, "see fig3a", "fig3a", crit))

    # AO dissipation below SS for alpha in 0.58-0.9, ~45 % near 0.8
    wss = pos_draws(*data.value("SS", "W", phi=plan.phi_ao, mu=1.0))
    for a_, claim, lo, hi in ((0.8, "AO: dissipation falls below steady shear near alpha = 0.8, by about 45 %.", 0.40, 0.70),
                              (0.5, "AO: dissipation is not reduced below alpha ~ 0.58 (here alpha = 0.5).", 1.0, math.inf),
                              (0.9, "AO: dissipation is still below steady shear at alpha = 0.9.", 0.0, 1.0)):
        crit = (f"W/W_SS (n = 1, phi = {plan.phi_ao:g}) between {lo:g} and {hi:g}" if math.isfinite(hi)
                else f"W/W_SS (n = 1, phi = {plan.phi_ao:g}) above 1")
        if a_ not in plan.ao_alphas:
            out.append(_missing(claim, f"alpha = {a_:g} not in this scale's grid", "fig3c", crit))
            continue
        dw = pos_draws(*data.value("AO", "W", phi=plan.phi_ao, n=1, alpha=a_))
        if dw is not None and wss is not None and plan.phi_ao == 0.56:
            ratio = dw / wss
            p = float(np.mean((ratio >= lo) & (ratio <= hi)))
            out.append(Verdict(claim, f"W/W_SS = {interval_text(ratio)}", verdict(p), crit, "fig3c", p))
        elif plan.phi_ao != 0.56:
            out.append(_missing(claim, f"AO runs are at phi = {plan.phi_ao:g} at this scale", "fig3c", crit))
        else:
            out.append(_no_error(claim, "see fig3c", "fig3c", crit))
    return out


def _oscillation_statements(data: Data, plan) -> list[Verdict]:
    """Absorbing states under pure oscillation, and where the transition lies."""
    out: list[Verdict] = []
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
        out.append(_missing(stmt, "oscillation runs on one side only", "fig2c", crit))
    return out


def _further_checks(data: Data, plan) -> list[Verdict]:
    """Checks from the paper's text beyond docs/physics.md#what-the-paper-found."""
    extra: list[Verdict] = []
    om_hi = plan.omega_hi
    phis = list(plan.phis)
    phi_top = max(phis)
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
            extra.append(Verdict(stmt, f"ratio = {interval_text(q)}", verdict(p), crit, "fig1f", p))
        else:
            extra.append(_no_error(stmt, "see fig1f", "fig1f", crit))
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
            extra.append(Verdict(stmt, f"ratio = {interval_text(q)}", verdict(p), crit, "fig3a", p))
        else:
            extra.append(_no_error(stmt, "see fig3a", "fig3a", crit))
    extra += _ao_against_so(data, plan)
    stmt = "SO opens contacts: fewer contacts per particle than under SS (Fig 2B inset)."
    crit = f"G(0) of the final configuration and mean contacts per particle, phi = {phi_top:g}, SS vs omega = {om_hi:g}"
    a, b = data.so_row(phi_top, 0.0), data.so_row(phi_top, om_hi)
    if a is not None and b is not None:
        ca, cb = cell(a, "contacts_per_particle"), cell(b, "contacts_per_particle")
        extra.append(Verdict(stmt, f"contacts per particle {ca:.3g} (SS) -> {cb:.3g} (SO); G(0) {cell(a, 'G_0'):.3g} -> "
                             f"{cell(b, 'G_0'):.3g}", "indicative only: " + ("fewer" if cb < ca else "not fewer"),
                             crit + " (no error bar)", "", math.nan))
    return extra


def _ao_against_so(data: Data, plan) -> list[Verdict]:
    """Fig 3B against the Fig 1D inset: AO n = 1 cuts the viscosity more than SO, above phi ~ 0.54.

    Paper: n = 1 "is already larger than that achieved with SO, as seen by comparing the relative
    reductions in Fig 3B (AO) and Fig 1D [Inset] (SO)"; "for larger volume fractions [than 0.54]
    ... the viscosity reduction performance of AO is markedly superior (Fig 3B)". Both drops are
    relative to the same eta_SS, so the test is eta_AO,primary < eta_SO(omega_hi) at each Fig 3B
    phi above 0.54; "markedly" is not quantified by the paper, so only the sign is tested.
    """
    om_hi, ref = plan.omega_hi, plan.ao_alpha_ref
    stmt = "AO (n = 1) cuts the viscosity more than high-frequency SO {where} (Fig 3B against the Fig 1D inset)."
    crit = (f"eta_AO,primary(n = 1, alpha = {ref:g}) < eta_SO(omega = {om_hi:g}), i.e. 1 - eta_AO/eta_SS > "
            "1 - eta_SO/eta_SS; the sign only ('markedly' is not quantified)")
    phis = [p for p in plan.ao_drop_phis if p > 0.54]
    if not phis:
        return [_missing(stmt.format(where="for phi > 0.54"), "no Fig 3B volume fraction above 0.54 at this scale",
                         "fig3b", crit)]
    out = []
    for phi in phis:
        dao = pos_draws(*data.value("AO", "eta_r_primary", phi=phi, n=1, alpha=ref))
        dso = pos_draws(*data.eta(phi, om_hi))
        dss = pos_draws(*data.eta(phi, 0.0))
        at = stmt.format(where=f"at phi = {phi:g} (> 0.54)")
        if dao is None or dso is None or dss is None:
            out.append(_no_error(at, "see fig3b", "fig3b", crit))
            continue
        p = float(np.mean(dao < dso))
        out.append(Verdict(at, f"drop 1 - eta/eta_SS: AO {interval_text(1.0 - dao / dss)}, SO "
                           f"{interval_text(1.0 - dso / dss)}", verdict(p), crit, "fig3b", p))
    return out
