"""``report.md`` of the paper-scale reproduction, regenerated from ``runs.csv`` alone.

The table has one row per point (one packing); :func:`combine` merges the packings of a parameter
set into one row the statements and figures of the reduced-scale validation understand
(:mod:`.statements`, :mod:`.figures`): the mean over packings, and as its error the larger of

* the within-run error, ``sqrt(sum sem_i^2) / m`` (block errors from blocks of 0.5 strain), and
* the across-packing error, ``std(x_i) / sqrt(m)`` (sample-to-sample scatter),

over the m packings. The verdicts use only parameter sets with at least 2 packings (a set with
one packing has no error bar for them, so its statements stay "not resolved"); the figures draw
every finished set, with the within-run error where there is a single packing. The report lists
every statement beside its measured value and interval, the points still missing with their
estimated cost, the finite-size table (SS at phi = 0.55, N = 250, 500, 1000), the measured cost per
point and the runs with their provenance.
"""
from __future__ import annotations

import math
import statistics
import time
from collections import defaultdict
from pathlib import Path
from typing import Sequence

from shearloop.runner import MEASUREMENT_COLUMNS

from .data import AGREE, DISAGREE, MISSING, OPEN, Data, cell, pm_text
from .figures import FIGURES
from .checkpoint import progress_record
from .paper import cost_calibration
from .points import FINITE_SIZE_PHI, GROUPS, Point, point_cost
from .report import _ao_drop_table, _md_escape, _verdict_table
from .statements import statements
from .store import PARAM_COLUMNS, read_rows, write_table, Store

__all__ = ["combine", "paper_data", "write_paper_report", "PAPER_LIMITS"]

#: Axes ranges (x, y) of the PNGs. The paper's figure files are not in ../shared/paper, so these follow its
#: text (Fig 1C omega gamma0/rate up to ~20, SS drawn at the left; phi 0.50-0.60; AO n up to 10, alpha
#: 0.5-0.9), with eta_r over 10-1e5 so that N = 500 points near jamming stay in view.
PAPER_LIMITS = {
    "fig1c": {0: ((0.03, 50.0), (10.0, 1e5))},
    "fig1d": {0: ((0.49, 0.62), (10.0, 1e5)), 1: ((0.49, 0.62), None)},
    "fig3a": {0: ((0.5, 11.0), (10.0, 1e5))},
    "fig3b": {0: ((0.49, 0.62), (10.0, 1e5)), 1: ((0.49, 0.62), (-0.2, 1.0))},
    "fig3c": {0: ((0.4, 1.0), (0.01, 3.0))},
}
NO_ERROR = "(no error bar: fewer than 8 averaged windows)"


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _set_key(row: dict) -> tuple:
    return (row.get("tag", ""), *[round(_num(row.get(k)), 9) if row.get(k, "") != "" else None for k in PARAM_COLUMNS],
            int(_num(row.get("N"))))


def combine(rows: Sequence[dict], strict: bool = False) -> list[dict]:
    """One row per parameter set and N: means over packings and the combined error (module docstring).

    ``strict``: errors only where at least 2 packings are finished (NaN otherwise).
    """
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[_set_key(r)].append(r)
    out = []
    for _, rs in sorted(groups.items(), key=lambda kv: str(kv[0])):
        m = len(rs)
        row = {k: rs[0].get(k, "") for k in ("tag", "scene", "N", "strain", *PARAM_COLUMNS)}
        row.update({"packings": m, "seeds": ",".join(sorted(str(r.get("seed")) for r in rs)),
                    "wall_s": sum(_num(r.get("wall_s")) for r in rs)})
        for k in MEASUREMENT_COLUMNS:
            if k.endswith("_sem"):
                continue
            xs = [_num(r.get(k)) for r in rs]
            fin = [x for x in xs if math.isfinite(x)]
            if not fin:
                row[k] = rs[0].get(k, "")  # text cells (per-cycle lists) and empties: the first packing's
                continue
            row[k] = sum(fin) / len(fin)
            if k + "_sem" in MEASUREMENT_COLUMNS:
                sems = [_num(r.get(k + "_sem")) for r in rs]
                within = math.sqrt(sum(s * s for s in sems)) / m if all(math.isfinite(s) for s in sems) else math.nan
                across = statistics.stdev(fin) / math.sqrt(len(fin)) if len(fin) >= 2 else math.nan
                sem = max((s for s in (within, across) if math.isfinite(s)), default=math.nan)
                row[k + "_sem"] = sem if (m >= 2 or not strict) else math.nan
        out.append(row)
    return out


def paper_data(rows: Sequence[dict], n: int, strict: bool) -> Data:
    """The combined rows at N = ``n`` as the validation's :class:`Data`."""
    return Data([r for r in combine(rows, strict) if int(_num(r.get("N"))) == n])


def _missing(points: Sequence[Point], done: set[str], cal: float, cal_from: str, store: Store) -> list[str]:
    left = [p for p in points if p.pid not in done]
    L = ["## Points still missing", ""]
    if not left:
        return L + ["None: every point of the paper set is in the table.", ""]
    hours = sum(point_cost(p, cal) for p in left) / 3600
    L.append(f"{len(left)} of {len(points)} points, about {hours:.0f} h of wall time with one worker on this machine "
             f"({cal_from}; queue order, most valuable first). `shearloop validate --scale paper` runs them, skipping "
             "the finished and continuing those with a checkpoint.")
    L += ["", "| group | point | seed | N | estimated h | checkpoint |", "|---|---|---|---|---|---|"]
    for p in left:
        par = ", ".join(f"{k.split('.')[-1]} = {v}" for k, v in p.spec.params)
        d = progress_record(store.checkpoint(p)) if store.checkpoint(p).is_file() else None
        ck = (f"{float(d['strain_done']):.2g} of {float(d['strain_total']):.2g} strain, {float(d.get('wall_s', 0)):.0f} s"
              if d is not None else ("yes" if store.checkpoint(p).is_file() else ""))
        L.append(f"| {p.group} | {p.spec.tag} {par} | {p.seed} | {p.n} | {point_cost(p, cal) / 3600:.1f} | {ck} |")
    return L + [""]


def _finite_size(rows: Sequence[dict], ns: Sequence[int]) -> list[str]:
    L = [f"## Finite size: steady shear at phi = {FINITE_SIZE_PHI:g}, mu_s = 1 (same protocol)", "",
         "| N | eta_r | packings | error from |", "|---|---|---|---|"]
    comb = combine(rows)
    for n in ns:
        r = next((c for c in comb if c.get("tag") == "SS" and int(_num(c.get("N"))) == n
                  and math.isclose(_num(c.get("system.phi")), FINITE_SIZE_PHI) and _num(c.get("physics.contacts.mu")) == 1),
                 None)
        if r is None:
            L.append(f"| {n} | missing | 0 | |")
        else:
            L.append(f"| {n} | {pm_text(cell(r, 'eta_r'), cell(r, 'eta_r_sem'))} | {r['packings']} | "
                     f"{'blocks and packings' if r['packings'] >= 2 else 'blocks only (one packing)'} |")
    return L + [""]


def _cost_table(rows: Sequence[dict]) -> list[str]:
    L = ["## Measured cost per point", "", "| point | N | seed | strain (preshear + protocol) | steps per strain | wall s | "
         "wall s per strain |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        total = _num(r.get("preshear")) + _num(r.get("strain_protocol"))
        L.append(f"| {r['pid']} | {r['N']} | {r['seed']} | {total:g} | {_num(r.get('steps_per_strain')):.0f} | "
                 f"{_num(r.get('wall_s')):.0f} | {_num(r.get('wall_s')) / total:.0f} |")
    return L + [""]


def _runs_table(rows: Sequence[dict]) -> list[str]:
    L = ["## Runs (provenance)", "", "Full rows, every measurement included: `runs.csv`; one JSON record per point: "
         "`points/`.", "", "| point | group | seed | N | strain | eta_r | max overlap | wall s | commit | machine | "
         "finished (UTC) | scene and overrides |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['pid']} | {r['group']} | {r['seed']} | {r['N']} | {r['strain']} | "
                 f"{pm_text(cell(r, 'eta_r'), cell(r, 'eta_r_sem'))} | {cell(r, 'max_overlap'):.3g} | "
                 f"{_num(r.get('wall_s')):.0f} | {r['commit']} | {_md_escape(r['machine'])} | {r['finished_utc']} | "
                 f"`{r['scene']}` {_md_escape(r['set'])} |")
    return L + [""]


def write_paper_report(results: str | Path, plan, points: Sequence[Point], command: str = "",
                       table: str | Path | None = None) -> Path:
    """Rewrite ``runs.csv`` from the store (when it has records), then figures and ``report.md`` from the table."""
    results = Path(results)
    store = Store(results)
    records = store.records()
    table = Path(table) if table is not None else results / "runs.csv"
    if records or not table.exists():
        write_table(records, table)
    rows = read_rows(table)
    strict, loose = paper_data(rows, plan.n, True), paper_data(rows, plan.n, False)
    for name, (_, fn) in FIGURES.items():
        lim = PAPER_LIMITS.get(name)
        fn(loose, plan, results / f"{name}.png", *((lim,) if lim else ()))
    stmts, extra = statements(strict, plan)
    for v in stmts + extra:
        v.measured = v.measured.replace(NO_ERROR, "(no verdict: fewer than 2 packings finished)")
    cal, cal_from = cost_calibration(store, points)
    cal_from += f": {cal:.2f} x the model"
    done = {r["pid"] for r in rows}
    counts = {k: sum(v.verdict == k for v in stmts) for k in (AGREE, DISAGREE, OPEN, MISSING)}
    by_group = {g: (sum(p.group == g and p.pid in done for p in points), sum(p.group == g for p in points))
                for g in GROUPS}
    L = [f"# Reproduction of Ness, Mari & Cates (2018) at the paper's scale (N = {plan.n})", "",
         f"Regenerate this report and its figures from `runs.csv`: **`{command or 'shearloop validate --scale paper --report-only'}`**. "
         "Run (or resume) the missing points: `shearloop validate --scale paper` (add `--points GROUP`, "
         "`--workers K`, `--scheduler ADDR`, `--finish-by HH:MM`).", "",
         f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. {len(done)} of {len(points)} points "
         "finished: " + ", ".join(f"{g} {a}/{b}" for g, (a, b) in by_group.items()) + ".", "",
         "## Protocol", "",
         f"* N = {plan.n} (bidisperse 1:1.4, equal volume), a fresh packing per seed; {plan.preshear:g} strain of steady-shear "
         f"preshear, then {plan.strain_so:g} strain of the protocol (AO: {plan.strain_ao:g} primary strain); averages "
         "after the first fifth of the protocol; within-run errors from blocks of 0.5 strain; "
         f"{len({p.seed for p in points})} packings per set, "
         "combined as in `shearloop/validation/paper_report.py` (larger of within-run and across-packing error).",
         f"* kn = {plan.kn:g}, kt = kn/2, mu_s = 1 unless stated, lubrication delta = 1e-3, cutoff 0.5; gamma0 = Gamma = 0.01; "
         "Euler steps, disp_max = 1e-3, CG tol 1e-6 (the shipped scene settings).",
         "* Verdicts: each quantity is drawn from its error distribution; P >= 0.95 agree, P <= 0.05 disagree, else not "
         "resolved. Only sets with >= 2 finished packings enter them.",
         "* Machines (as each record names it; wall times are those of the machine and its load at the time): "
         + ("; ".join(sorted({_md_escape(str(r.get("machine", "?"))) for r in rows})) or "no point finished yet") + ".", "",
         "## The paper's statements against this reproduction", "",
         f"Summary: {counts[AGREE]} agree, {counts[DISAGREE]} disagree, {counts[OPEN]} not resolved, "
         f"{counts[MISSING]} not measured.", ""]
    L += _verdict_table(stmts) + ["", "### Further checks (from the paper's text)", ""] + _verdict_table(extra) + [""]
    L += _missing(points, done, cal, cal_from, store)
    L += _finite_size(rows, sorted({p.n for p in points if p.group == "finite-size"} | {plan.n}))
    L += ["## Figures", "", "Drawn from every finished set (a single packing: its within-run error bar); the paper's "
          "axes and ranges.", ""]
    for name, (caption, _) in FIGURES.items():
        L += [f"### {caption}", "", f"![{name}]({name}.png)", ""]
        if name == "fig3b":
            L += _ao_drop_table(loose, plan) + [""]
    L += _cost_table(rows) + _runs_table(rows)
    path = results / "report.md"
    path.write_text("\n".join(L) + "\n", encoding="utf-8")
    return path
