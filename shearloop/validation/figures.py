"""The validation figures: one PNG per paper panel (matplotlib, Agg backend), drawn from a table.

Each ``fig_*`` takes (:class:`~shearloop.validation.data.Data`, plan, path) and writes one PNG;
:data:`FIGURES` lists them in the report's order with their captions: Fig 1C, 1D, 1E, 1F, 2A, 2C,
3A, 3B, 3C. Error bars are the block standard errors of the runs (a missing error bar is drawn
as none); ratios carry the first-order propagation of both errors.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .data import Data, ao_drop_series, cell, json_list, ratio_with_sem

__all__ = ["FIGURES"] + [f"fig_{k}" for k in ("1c", "1d", "1e", "1f", "2a", "2c", "3a", "3b", "3c")]

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, limits: dict | None = None) -> None:
    """Write ``fig`` as a PNG and free it; ``limits`` maps an axes index to ``(xlim, ylim)`` (None: automatic)."""
    for ax in fig.axes:  # data are drawn with markers; reference lines (axhline, axvline) have none
        data = [ln for ln in ax.get_lines() if ln.get_marker() not in ("", "None", None)]
        if not any(np.isfinite(np.asarray(ln.get_ydata(), float)).any() for ln in data):
            ax.text(0.5, 0.5, "no data yet", transform=ax.transAxes, ha="center", va="center", color="0.5")
    for i, (xlim, ylim) in (limits or {}).items():
        if xlim is not None:
            fig.axes[i].set_xlim(*xlim)
        if ylim is not None:
            fig.axes[i].set_ylim(*ylim)
    try:
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    except ValueError:  # a log axis with no positive data (an empty panel: nothing measured yet)
        for ax in fig.axes:
            ax.set_xscale("linear")
            ax.set_yscale("linear")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    _plt().close(fig)


def _err(x: float, s: float) -> float:
    return s if math.isfinite(s) else 0.0


def _omega_axis(oms: Sequence[float]) -> tuple[list[float], float]:
    """Positions on a log axis: omega = 0 (steady shear) drawn at a third of the smallest omega."""
    pos = [o for o in oms if o > 0]
    ss_at = (min(pos) / 3.0) if pos else 0.1
    return [o if o > 0 else ss_at for o in oms], ss_at


def fig_1c(data: Data, plan, path: Path, limits: dict | None = None) -> None:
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
    _save(fig, path, limits)


def fig_1d(data: Data, plan, path: Path, limits: dict | None = None) -> None:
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
    _save(fig, path, limits)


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
    _save(fig, path)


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
    _save(fig, path)


def fig_2a(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    xs, _ = _omega_axis(plan.omegas)
    phi = plan.phi_2a
    for key, lab in (("eta_r", "total"), ("eta_r_contact", "contact"), ("eta_r_hydro", "hydrodynamic")):
        ys = []
        for o in plan.omegas:
            r = data.so_row(phi, o)
            ys.append((cell(r, key), cell(r, key + "_sem")) if r else (math.nan, math.nan))
        ax.errorbar(xs, [y[0] for y in ys], yerr=[_err(*y) for y in ys], marker="o", capsize=3, label=lab)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("omega gamma0 / rate (leftmost: SS)")
    ax.set_ylabel("share of eta_r")
    ax.set_title(f"Fig 2A: contact and hydrodynamic parts, phi = {phi:g}")
    ax.legend(fontsize=8)
    _save(fig, path)


def fig_2c(data: Data, plan, path: Path) -> None:
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9.5, 3.8))
    for phi in plan.phis_osc:
        r = data.find("osc", phi=phi)
        if r is None:
            continue
        fr = json_list(r.get("irreversibility_per_cycle", ""))
        md = json_list(r.get("displacement_median_per_cycle", ""))
        ax.plot(range(1, len(fr) + 1), fr, marker="o", ms=3, label=f"phi = {phi:g}")
        ax2.plot(range(1, len(md) + 1), md, marker="o", ms=3, label=f"phi = {phi:g}")
    ax.set_xlabel("cycle")
    ax.set_ylabel("irreversible fraction (|dr| > 1e-5 a_i)")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("Fig 2C: pure oscillation, gamma0 = 0.01")
    if ax.get_legend_handles_labels()[0]:  # no runs yet: no legend (and no matplotlib warning)
        ax.legend(fontsize=8)
    ax2.axhline(1e-5, color="k", lw=0.8, ls="--")
    ax2.set_yscale("log")
    ax2.set_xlabel("cycle")
    ax2.set_ylabel("median net displacement per cycle / a")
    ax2.set_title("net displacement (dashed: 1e-5 threshold)")
    _save(fig, path)


def fig_3a(data: Data, plan, path: Path, limits: dict | None = None) -> None:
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
    _save(fig, path, limits)


def fig_3b(data: Data, plan, path: Path, limits: dict | None = None) -> None:
    """eta_SS and eta_AO,primary (n = 1, alpha_ref) against phi, and the relative drop 1 - eta/eta_SS.

    High-frequency SO (Fig 1D) is drawn beside AO, dashed: the paper compares the two drops.
    """
    plt = _plt()
    pts = ao_drop_series(data, plan)
    phis = [q.phi for q in pts]
    so = [data.eta(p, plan.omega_hi) for p in phis]
    so_rel = [ratio_with_sem(s, (q.eta_ss, q.eta_ss_sem)) for s, q in zip(so, pts)]
    ao_lab = f"AO n = 1, alpha = {plan.ao_alpha_ref:g} (primary phases)"
    so_lab = f"SO, omega = {plan.omega_hi:g}"
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(9.5, 3.8))
    ax.errorbar(phis, [q.eta_ss for q in pts], yerr=[_err(q.eta_ss, q.eta_ss_sem) for q in pts], marker="o",
                capsize=3, color="k", label="steady shear")
    ax.errorbar(phis, [q.eta_ao for q in pts], yerr=[_err(q.eta_ao, q.eta_ao_sem) for q in pts], marker="s",
                capsize=3, color="C3", label=ao_lab)
    ax.errorbar(phis, [s[0] for s in so], yerr=[_err(*s) for s in so], marker="^", capsize=3, ls="--",
                color="0.55", label=so_lab)
    ax.set_yscale("log")
    ax.set_xlabel("phi")
    ax.set_ylabel("eta_r")
    ax.set_title("Fig 3B: SS against AO, gamma0 = Gamma = 0.01")
    ax.legend(fontsize=7)
    ax2.errorbar(phis, [q.drop for q in pts], yerr=[_err(q.drop, q.ratio_sem) for q in pts], marker="s",
                 capsize=3, color="C3", label=ao_lab)
    ax2.errorbar(phis, [1.0 - r for r, _ in so_rel], yerr=[_err(*r) for r in so_rel], marker="^", capsize=3,
                 ls="--", color="0.55", label=so_lab)
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_xlabel("phi")
    ax2.set_ylabel("relative viscosity drop 1 - eta / eta_SS")
    ax2.set_title("relative drop against steady shear")
    ax2.legend(fontsize=7)
    _save(fig, path, limits)


def fig_3c(data: Data, plan, path: Path, limits: dict | None = None) -> None:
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
    _save(fig, path, limits)


FIGURES: dict[str, tuple[str, Callable]] = {
    "fig1c": ("Fig 1C: eta_r against omega gamma0 / rate at several phi (SO; steady shear at the left)", fig_1c),
    "fig1d": ("Fig 1D: SS against high-frequency SO as a function of phi, and their difference", fig_1d),
    "fig1e": ("Fig 1E: lower friction", fig_1e),
    "fig1f": ("Fig 1F: W / W_SS for SO with its xy and zy parts", fig_1f),
    "fig2a": ("Fig 2A: contact and hydrodynamic parts of eta_r", fig_2a),
    "fig2c": ("Fig 2C: irreversibility against cycles of pure oscillation", fig_2c),
    "fig3a": ("Fig 3A: AO viscosity against n", fig_3a),
    "fig3b": ("Fig 3B: relative viscosity drop against phi, AO (n = 1, primary phases) against steady shear; "
              "high-frequency SO dashed for comparison", fig_3b),
    "fig3c": ("Fig 3C: AO dissipation against alpha", fig_3c),
}
