"""``report.md`` of a validation: the verdict tables, the figures (with captions) and the runs table.

The work is split by job: table access and the error sampling in :mod:`shearloop.validation.data`,
the paper's statements as verdicts in :mod:`shearloop.validation.statements` (agree at P >= 0.95,
disagree at P <= 0.05, otherwise not resolved; never a verdict without an error bar), the PNGs in
:mod:`shearloop.validation.figures`; this module writes the report. The names other code imports
from here (``Data``, ``statements``, ``FIGURES``, ``fit_phi_m``, ``AGREE`` ...) stay importable.

The report states the scale and its settings, that block errors from runs a few correlation
strains long are lower bounds, and each statement's tolerance beside it. Fig 3B's numbers (eta_SS,
eta_AO,primary and the drop at each phi) are printed as a table under the figure.
"""
from __future__ import annotations

import math
import platform
import time
from pathlib import Path
from typing import Sequence

from .data import (AGREE, DISAGREE, DRAWS, MISSING, OPEN, Data, Verdict, ao_drop_series, cell,
                            fit_phi_m, pm_text, verdict)
from .figures import FIGURES
from .statements import statements

__all__ = ["Data", "Verdict", "write_report", "verdict", "statements", "fit_phi_m", "ao_drop_series", "FIGURES", "DRAWS",
           "AGREE", "DISAGREE", "OPEN", "MISSING"]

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
        return (order.get(r.get("tag", ""), 9), cell(r, "physics.contacts.mu") * -1, cell(r, "system.phi"),
                cell(r, "protocol.omega"), cell(r, "protocol.n"), cell(r, "protocol.alpha"))

    for r in sorted(rows, key=key):
        cells = [r.get(k, "") for k, _ in cols]
        for k, _ in meas:
            v, s = cell(r, k), cell(r, k + "_sem")
            cells.append("" if not math.isfinite(v) else (f"{v:.3g} ± {s:.2g}" if math.isfinite(s) else f"{v:.3g}"))
            if k == "max_overlap" and math.isfinite(v) and v > _overlap_limit(r.get("tag", "")):
                cells[-1] += " (over limit)"
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _overlap_limit(tag: str) -> float:
    """The engine's hardness limit (:mod:`sim_server.hardness`) for a validation run: every run but SS
    oscillates with the plans' amplitude gamma0 = 0.01."""
    from sim_server.hardness import limit_for

    return limit_for(0.0 if tag == "SS" else 0.01)[0]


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
    L = _header(plan, command, wall_s, skipped, estimate_s) + _settings(plan) + _findings(stmts, extra)
    L += _figures_section(made, data, plan) + _runs_section(rows, failures)
    path = out_dir / "report.md"
    path.write_text("\n".join(L) + "\n", encoding="utf-8")
    return path


def _header(plan, command: str, wall_s: float, skipped: int, estimate_s: float) -> list[str]:
    L = [f"# Validation report: Ness, Mari & Cates (2018) at reduced scale ({plan.name})", ""]
    L.append(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} by `{command or 'shearloop validate'}` on "
             f"{platform.node()} ({platform.machine()}, Python {platform.python_version()}).")
    if math.isfinite(wall_s):
        resumed = f"; {skipped} runs were already in runs.csv (resumed)" if skipped else ""
        L.append(f"Wall time of this invocation: **{wall_s:.0f} s** (estimated beforehand: {estimate_s:.0f} s){resumed}.")
    L.append("")
    return L


def _settings(plan) -> list[str]:
    L = ["## Scale and settings", ""]
    L.append(f"* N = {plan.n} particles (paper: O(1000)), bidisperse 1:1.4, equal volume; seed {plan.seed}; every run "
             f"starts from its own packing presheared by {plan.preshear:g} strain units of steady shear.")
    L.append(f"* Contacts kn = {plan.kn:g}, kt = kn/2 (units 6 pi eta a rate), mu_s = 1 unless stated; lubrication "
             "full, delta = 1e-3, cutoff 0.5; Stokes drag; rotation on. gamma0 = Gamma = 0.01.")
    L.append(f"* SS/SO/biaxial: {plan.strain_so:g} strain units; AO: {plan.strain_ao:g} primary strain units "
             f"({int(round(plan.strain_ao / 0.01))} cycles) at phi = {plan.phi_ao:g} (Fig 3A, 3C) and, for Fig 3B, "
             f"n = 1, alpha = {plan.ao_alpha_ref:g} at phi = {', '.join(f'{x:g}' for x in plan.ao_drop_phis)}; "
             f"pure oscillation: {plan.cycles} cycles at omega gamma0/rate = "
             f"{plan.osc_omega:g}, midpoint integrator, disp_max = {plan.osc_disp_max:g}, CG tol 1e-8.")
    L.append("* Averages over the second half of each protocol; error bars are block standard errors (the largest over 4 to 10 blocks). "
             "At this scale the blocks are shorter than the stress correlation strain, so the error bars are "
             "**lower bounds**: treat 'agree' and 'disagree' as indicative, and 'not resolved' as the honest default. "
             "Run-to-run (sample-to-sample) scatter is not in them either: one seed per point. Small systems close to "
             "their (finite-size) jamming point jump between flowing and nearly jammed states, so single points can "
             "be off by several times their error bar.")
    L.append("* Contact stiffness: kn is fixed in units of 6 pi eta a rate_ref, so phases driven faster than "
             "rate_ref (AO primary phases at rate/(1-alpha), SO cross rates up to omega rate) load the springs "
             "harder. Measured at phi = 0.56 (N = 100, 1.5 strain units): kn = 1e5 lets overlaps reach 6-10 % of a "
             "and the AO primary viscosity changes 5x between alpha = 0.5 and 0.9, i.e. it is not rate independent; "
             "kn = 1e6 keeps overlaps at 1-4 % and shrinks the alpha dependence to 1.9x (99 ± 19 against 51 ± 7), "
             "still not rate independent (the alpha = 0.5 cross phase runs 12.6x faster than rate_ref). kn = 1e7 is not better at disp_max = 1e-3: the explicit sliding springs "
             "then jump past their Coulomb range in one step and most contacts slide (sliding fraction 0.6-0.8 "
             "against 0.1-0.5). Runs whose largest overlap exceeds the protocol's limit are flagged by the engine "
             "(`sim_server/hardness.py`; max-overlap column of the run table).")
    L.append("* Verdicts: the measured quantities are sampled from their error distributions and each statement's "
             "criterion is evaluated on every sample: P >= 0.95 agree, P <= 0.05 disagree, otherwise not resolved.")
    L.append("")
    return L


def _findings(stmts: list[Verdict], extra: list[Verdict]) -> list[str]:
    counts = {k: sum(v.verdict == k for v in stmts) for k in (AGREE, DISAGREE, OPEN, MISSING)}
    L = ["## The paper's findings (docs/physics.md#what-the-paper-found) against this run", ""]
    L.append(f"Summary: {counts[AGREE]} agree, {counts[DISAGREE]} disagree, {counts[OPEN]} not resolved, "
             f"{counts[MISSING]} not measured.")
    L.append("")
    L += _verdict_table(stmts)
    L += ["", "### Further checks (from the paper's text)", ""]
    L += _verdict_table(extra)
    L.append("")
    return L


def _figures_section(made: dict[str, str], data: Data, plan) -> list[str]:
    L = ["## Figures", ""]
    for name, caption in made.items():
        L += [f"### {caption}", "", f"![{name}]({name}.png)", ""]
        if name == "fig3b":
            L += _ao_drop_table(data, plan) + [""]
    return L


def _ao_drop_table(data: Data, plan) -> list[str]:
    """The numbers drawn in Fig 3B, one row per phi (block standard errors)."""
    L = [f"Fig 3B numbers (AO n = 1, alpha = {plan.ao_alpha_ref:g}, primary-phase viscosity `eta_r_primary`; "
         "steady shear `eta_r`):", "", "| phi | eta_SS | eta_AO | eta_AO / eta_SS | drop 1 - eta_AO / eta_SS |",
         "|---|---|---|---|---|"]
    for q in ao_drop_series(data, plan):
        L.append(f"| {q.phi:g} | {pm_text(q.eta_ss, q.eta_ss_sem)} | {pm_text(q.eta_ao, q.eta_ao_sem)} | "
                 f"{pm_text(q.ratio, q.ratio_sem)} | {pm_text(q.drop, q.ratio_sem)} |")
    return L


def _runs_section(rows: Sequence[dict], failures: Sequence[dict]) -> list[str]:
    L = ["## Runs", "", f"{len(rows)} runs in `runs.csv` (one row per run: parameters, all measurements, wall time). "
         "'over limit': the largest overlap exceeds the hardness limit of `sim_server/hardness.py` (3 % of a; "
         "gamma0 = 0.01 under oscillation): contacts too soft for that run to stand for hard spheres.", ""]
    L += _runs_table(rows)
    L.append("")
    if failures:
        L += ["## Failed runs", "",
              "These are not in the table (tracebacks in `runs.failures.jsonl`); rerun the command to retry them.", ""]
        for f in failures:
            params = ", ".join(f"{k}={v}" for k, v in f.items() if "." in k and v)
            L.append(f"* {f.get('tag', '')} {params}: {f.get('error', '')}")
        L.append("")
    return L
