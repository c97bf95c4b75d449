"""``shearloop bench accuracy``: what each accuracy knob buys, in eta_r error against wall time.

::

    shearloop bench accuracy [--quick] [--out DIR] [--jobs J] [--scheduler ADDRESS]

Reference problem: phi = 0.55, full physics (scenes ``steady-shear`` and ``so`` with
omega gamma0 / rate = 3), every run from the same seeded packing, presheared, then sheared; eta_r is
the mean over the second half with its block standard error (largest over 4-10 blocks). Knobs, one at a time from
the shipped defaults (the scene files' values):

=====================  ==========================================  =====================
knob                   values (full scale)                          most accurate
=====================  ==========================================  =====================
run.disp_max           3e-3, 1e-3*, 3e-4, 1e-4                      smallest
run.tol                1e-3, 1e-4, 1e-6*, 1e-8                      smallest
system.n               50, 100*, 200                                largest
physics.contacts.kn    1e6, 3e6, 1e7*, 3e7 (kt = kn / 2)            stiffest (hard spheres)
lubrication.delta      1e-2, 3e-3, 1e-3*, 3e-4                      smallest (closest to the
                                                                    unregularised 1/h)
lubrication.model      squeeze, full*                               full
run.integrator         euler*, midpoint                             midpoint
=====================  ==========================================  =====================

(* the shipped default). For every setting: error = eta_r - eta_r(most accurate setting of that
knob); its uncertainty is the block SEM of the window-by-window difference of the two runs (they
start from the same packing, so a setting that barely changes the trajectory has a small paired
error; runs that have decorrelated approach sqrt(sem^2 + sem_ref^2), which is used when the windows
do not match); and the wall time per unit strain (preshear included). Different settings follow
different (chaotic) trajectories, so an error smaller than its uncertainty is *statistically
invisible* at this run length, not zero.
Output: ``DIR/accuracy.csv`` (the sweep table, restartable), ``DIR/accuracy.md`` (table, verdict on
the defaults) and ``DIR/accuracy_pareto.png`` (|relative error| against s per strain, per protocol).
``--quick`` is the small version (N = 64, short strains, three values per knob; about 25 minutes on 2 cores).
At N = 32 the steady-shear reference at phi = 0.55 sat at its finite-size jamming point (eta_r from 400 to
23000 between knob settings), so the quick scale uses N = 64.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from shearloop.runner import RunSpec

__all__ = ["Scale", "SCALES", "accuracy_specs", "analyse", "register", "cmd_bench_accuracy"]

TINY_ENV = "SHEARLOOP_BENCH_TINY"

#: Shipped defaults of the knobs (the built-in scenes' values).
DEFAULTS = {"run.disp_max": "0.001", "run.tol": "1e-06", "physics.contacts.kn": "10000000.0",
            "physics.lubrication.delta": "0.001", "physics.lubrication.model": "full", "run.integrator": "euler"}


@dataclass(frozen=True)
class Knob:
    key: str
    values: tuple[str, ...]
    reference: str  # the most accurate value
    why: str


@dataclass(frozen=True)
class Scale:
    name: str
    n: int
    ns: tuple[int, ...]
    preshear: float
    strain: float
    sample_every: float
    knobs: tuple[Knob, ...]
    phi: float = 0.55
    omega_so: float = 3.0


def _knobs(full: bool) -> tuple[Knob, ...]:
    return (
        Knob("run.disp_max", ("0.003", "0.001", "0.0003", "0.0001") if full else ("0.003", "0.001", "0.0003"),
             "0.0001" if full else "0.0003", "smallest step"),
        Knob("run.tol", ("0.001", "0.0001", "1e-06", "1e-08"), "1e-08", "tightest CG tolerance"),
        Knob("physics.contacts.kn", ("1000000.0", "3000000.0", "10000000.0", "30000000.0") if full
             else ("1000000.0", "10000000.0", "30000000.0"), "30000000.0",
             "stiffest contacts: the hard-sphere limit"),
        Knob("physics.lubrication.delta", ("0.01", "0.003", "0.001", "0.0003"), "0.0003",
             "smallest regularisation: closest to the 1/h singularity"),
        Knob("physics.lubrication.model", ("squeeze", "full"), "full", "all lubrication modes"),
        Knob("run.integrator", ("euler", "midpoint"), "midpoint", "second-order stepping"),
    )


SCALES: dict[str, Scale] = {
    "full": Scale("full", n=100, ns=(50, 100, 200), preshear=1.0, strain=3.0, sample_every=0.02, knobs=_knobs(True)),
    "quick": Scale("quick", n=64, ns=(32, 64, 128), preshear=0.3, strain=0.6, sample_every=0.01, knobs=_knobs(False)),
    "tiny": Scale("tiny", n=12, ns=(8, 12), preshear=0.01, strain=0.02, sample_every=0.002,
                  knobs=(Knob("run.tol", ("0.0001", "1e-06"), "1e-06", "tightest CG tolerance"),
                         Knob("run.integrator", ("euler", "midpoint"), "midpoint", "second-order stepping"))),
}


def accuracy_specs(scale: Scale) -> list[tuple[str, str, RunSpec]]:
    """(protocol, knob key, spec) for every distinct run; the default point is shared by the knobs."""
    base = (f"system.phi={scale.phi!r}", f"run.preshear={scale.preshear!r}",
            f"run.sample_every={scale.sample_every!r}", "system.seed=1")
    out: list[tuple[str, str, RunSpec]] = []
    seen: set[str] = set()
    for proto, scene, extra in (("SS", "steady-shear", ()), ("SO", "so", (f"protocol.omega={scale.omega_so!r}",))):
        points: list[tuple[str, dict[str, str]]] = []
        for knob in scale.knobs:
            for v in knob.values:
                params = {"system.n": str(scale.n), knob.key: v}
                if knob.key == "physics.contacts.kn":
                    params["physics.contacts.kt"] = repr(float(v) / 2)
                points.append((knob.key, params))
        for n in scale.ns:
            points.append(("system.n", {"system.n": str(n)}))
        for key, params in points:
            full = {k: params.get(k, DEFAULTS.get(k, "")) for k in
                    ("system.n", "run.disp_max", "run.tol", "physics.contacts.kn", "physics.contacts.kt",
                     "physics.lubrication.delta", "physics.lubrication.model", "run.integrator")}
            if not full["physics.contacts.kt"]:
                full["physics.contacts.kt"] = repr(float(full["physics.contacts.kn"]) / 2)
            spec = RunSpec(scene=scene, params=tuple(full.items()), overrides=base + extra,
                           strain=scale.strain, tag=f"accuracy-{proto}")
            k = spec.key()
            out.append((proto, key, spec))
            seen.add(k)
    return out


# ---------------------------------------------------------------------------------------------
# analysis
# ---------------------------------------------------------------------------------------------

@dataclass
class Point:
    proto: str
    knob: str
    value: str
    eta: float
    sem: float
    error: float
    error_sem: float
    rel: float
    s_per_strain: float
    max_overlap: float
    is_reference: bool
    is_default: bool


def _f(row: dict, key: str) -> float:
    try:
        return float(row.get(key, "nan") or "nan")
    except ValueError:
        return math.nan


def _paired_sem(row: dict, ref: dict) -> float:
    """Block SEM of the window-by-window difference of two runs from the same start.

    Runs that stay on (nearly) the same trajectory have a small paired error even when each has a
    large one; once they have decorrelated it tends to sqrt(sem^2 + sem_ref^2). NaN when the
    windows do not match (then the independent estimate is used)."""
    import json

    from protocols.measurements import block_ratio

    try:
        a = json.loads(row.get("eta_r_windows") or "null")
        b = json.loads(ref.get("eta_r_windows") or "null")
    except ValueError:
        return math.nan
    if not a or not b or len(a) != len(b) or None in a or None in b:
        return math.nan
    import numpy as np

    d = np.array(a, float) - np.array(b, float)
    return block_ratio(d, np.ones_like(d), "auto")[1]


def analyse(scale: Scale, rows: list[dict]) -> list[Point]:
    """Points of the accuracy table from the sweep rows (matched by their parameter values)."""
    from sim_server.scene import parse_override

    def canon(k: str, v: str):
        return parse_override(f"{k}={v}")[1]

    def match(row: dict, spec: RunSpec) -> bool:
        return row.get("tag") == spec.tag and all(canon(k, row.get(k, "")) == canon(k, v) for k, v in spec.params)

    specs = accuracy_specs(scale)
    found: dict[tuple[str, str, str], dict] = {}
    for proto, key, spec in specs:
        value = dict(spec.params)[key]
        row = next((r for r in rows if match(r, spec)), None)
        if row is not None:
            found[(proto, key, value)] = row
    points: list[Point] = []
    knob_ref = {k.key: k.reference for k in scale.knobs}
    knob_ref["system.n"] = str(max(scale.ns))
    for (proto, key, value), row in found.items():
        ref = found.get((proto, key, knob_ref[key]))
        eta, sem = _f(row, "eta_r"), _f(row, "eta_r_sem")
        if ref is not None:
            e0, s0 = _f(ref, "eta_r"), _f(ref, "eta_r_sem")
            err, es = eta - e0, _paired_sem(row, ref)
            if not math.isfinite(es):
                es = math.hypot(sem, s0)
            rel = err / e0 if e0 else math.nan
        else:
            err = es = rel = math.nan
        total = _f(row, "strain_protocol") + _f(row, "preshear")
        default = DEFAULTS.get(key, str(scale.n))
        points.append(Point(proto, key, value, eta, sem, err, es, rel, _f(row, "wall_s") / total if total else math.nan,
                            _f(row, "max_overlap"), value == knob_ref[key],
                            parse_override(f"{key}={value}")[1] == parse_override(f"{key}={default}")[1]))
    order = {k.key: i for i, k in enumerate(scale.knobs)}
    order["system.n"] = len(order)
    points.sort(key=lambda p: (p.proto, order.get(p.knob, 99), p.s_per_strain))
    return points


def recommend(points: list[Point], resolution: float = 0.10) -> dict[tuple[str, str], tuple[Point | None, str]]:
    """Per (protocol, knob): the cheapest setting whose error is statistically invisible *and* resolved.

    A setting qualifies when ``|error| <= 2 sigma`` and ``2 sigma <= resolution * eta_ref`` (the run
    is long enough to say the error is below ``resolution``), or when it is the reference itself.
    Returns ``(point, note)``; ``point`` is None when only the reference qualifies but the other
    settings' error bars are too wide to rule them in or out (the run is too short to decide).
    """
    out: dict[tuple[str, str], tuple[Point | None, str]] = {}
    groups: dict[tuple[str, str], list[Point]] = {}
    for p in points:
        groups.setdefault((p.proto, p.knob), []).append(p)
    for k, pts in groups.items():
        ok, unresolved = [], []
        for p in pts:
            if p.is_reference:
                ok.append(p)
                continue
            if not (math.isfinite(p.error) and math.isfinite(p.error_sem)):
                unresolved.append(p)
                continue
            ref_eta = p.eta - p.error
            resolved = 2 * p.error_sem <= resolution * abs(ref_eta)
            if abs(p.error) <= 2 * p.error_sem and resolved:
                ok.append(p)
            elif abs(p.error) <= 2 * p.error_sem:
                unresolved.append(p)
        best = min(ok, key=lambda p: p.s_per_strain) if ok else None
        cheaper_unresolved = [p for p in unresolved if best is None or p.s_per_strain < best.s_per_strain]
        if best is not None and best.is_reference and cheaper_unresolved:
            out[k] = (None, "not resolved at this run length: cheaper settings "
                      + ", ".join(p.value for p in cheaper_unresolved) + " are within 2 sigma but sigma > "
                      f"{100 * resolution / 2:.0f} %")
        elif best is not None:
            out[k] = (best, "reference (every cheaper setting is measurably off)" if best.is_reference else
                      f"error {best.error:+.3g} ± {best.error_sem:.2g} (invisible, resolved to {100 * resolution:.0f} %)")
        else:
            out[k] = (None, "no reference run")
    return out


def table_lines(points: list[Point]) -> list[str]:
    lines = ["| protocol | knob | value | eta_r | error vs most accurate | relative | s / strain | max overlap | |",
             "|---|---|---|---|---|---|---|---|---|"]
    for p in points:
        tag = "reference" if p.is_reference else ""
        if p.is_default:
            tag = (tag + ", " if tag else "") + "shipped default"
        err = f"{p.error:+.3g} ± {p.error_sem:.2g}" if math.isfinite(p.error) else "n/a"
        rel = f"{100 * p.rel:+.1f} %" if math.isfinite(p.rel) else "n/a"
        lines.append(f"| {p.proto} | {p.knob} | {p.value} | {p.eta:.4g} ± {p.sem:.2g} | {err} | {rel} | "
                     f"{p.s_per_strain:.3g} | {p.max_overlap:.3g} | {tag} |")
    return lines


#: one character per knob in the text Pareto plot
MARKERS = {"run.disp_max": "d", "run.tol": "t", "physics.contacts.kn": "k", "physics.lubrication.delta": "r",
           "physics.lubrication.model": "m", "run.integrator": "i", "system.n": "n"}


def text_pareto(points: list[Point], proto: str, width: int = 60, height: int = 14) -> list[str]:
    """The Pareto plot of one protocol in characters (|relative error| against s per strain, log-log);
    the same points as :func:`plot_pareto`, for the terminal and for Markdown."""
    from shearloop.textplot import Series, scatter

    pts = [p for p in points if p.proto == proto and not p.is_reference and math.isfinite(p.rel)]
    series = [Series(knob, MARKERS.get(knob, "?"),
                     [(p.s_per_strain, max(abs(p.rel), 1e-4)) for p in pts if p.knob == knob])
              for knob in dict.fromkeys(p.knob for p in pts)]
    return scatter(series, width=width, height=height, logx=True, logy=True, xlabel="wall s per unit strain",
                   ylabel="relative error of eta_r, abs", title=f"{proto}: error against cost")


def plot_pareto(points: list[Point], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    protos = sorted({p.proto for p in points})
    fig, axes = plt.subplots(1, len(protos), figsize=(6 * len(protos), 4.6), squeeze=False)
    knobs = list(dict.fromkeys(p.knob for p in points))
    for ax, proto in zip(axes[0], protos):
        pts = [p for p in points if p.proto == proto and not p.is_reference and math.isfinite(p.rel)]
        for i, knob in enumerate(knobs):
            sel = [p for p in pts if p.knob == knob]
            if not sel:
                continue
            x = [p.s_per_strain for p in sel]
            y = [max(abs(p.rel), 1e-4) for p in sel]
            e = [p.error_sem / abs(p.eta - p.error) if p.eta - p.error else 0 for p in sel]
            ax.errorbar(x, y, yerr=e, marker="o", ls="none", capsize=3, color=f"C{i}", label=knob)
            for p, xx, yy in zip(sel, x, y):
                ax.annotate(p.value + (" *" if p.is_default else ""), (xx, yy), fontsize=6,
                            xytext=(3, 3), textcoords="offset points")
        # Pareto front: lowest error at no more cost
        front, best = [], math.inf
        for p in sorted(pts, key=lambda p: p.s_per_strain):
            if abs(p.rel) < best:
                best = abs(p.rel)
                front.append(p)
        if front:
            ax.plot([p.s_per_strain for p in front], [max(abs(p.rel), 1e-4) for p in front], color="k", lw=0.8,
                    ls="--", label="Pareto front")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time per unit strain (s)")
        ax.set_ylabel("|eta_r error| / eta_r(reference)")
        ax.set_title(f"{title}: {proto}  (* shipped default)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------

def register(bench_subparsers) -> argparse.ArgumentParser:
    """Add ``accuracy`` to the ``bench`` subcommand's subparsers."""
    p = bench_subparsers.add_parser(
        "accuracy", help="eta_r error of each accuracy knob against wall time (Pareto plot)",
        description="Sweep each accuracy knob (disp_max, CG tolerance, N, contact stiffness, lubrication "
                    "delta and model, integrator) on a fixed reference problem (phi = 0.55, SS and SO) and "
                    "report the eta_r error against the most accurate setting, with its uncertainty, "
                    "against wall time per unit strain.")
    p.add_argument("--quick", action="store_true", help="small scale (N = 64, short strains, 3 values per knob)")
    p.add_argument("--tiny", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--out", default="bench-accuracy", metavar="DIR", help="output directory (default bench-accuracy)")
    p.add_argument("--jobs", "-j", type=int, default=max(1, min(2, os.cpu_count() or 1)), metavar="J",
                   help="worker processes of the local Dask cluster (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="existing Dask scheduler instead of a local cluster")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_bench_accuracy)
    return p


def cmd_bench_accuracy(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    from shearloop.sweep import read_table, run_sweep

    out = out or sys.stdout
    err = err or sys.stderr
    tiny = getattr(args, "tiny", False) or os.environ.get(TINY_ENV, "") not in ("", "0")
    scale = SCALES["tiny" if tiny else ("quick" if args.quick else "full")]
    d = Path(args.out)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"shearloop: error: --out '{d}': {exc.strerror or exc}", file=err)
        return 2
    triples = accuracy_specs(scale)
    specs, seen = [], set()
    for _, _, s in triples:
        if s.key() not in seen:
            seen.add(s.key())
            specs.append(s)
    print(f"bench accuracy ({scale.name}): phi = {scale.phi}, N = {scale.n}, preshear {scale.preshear:g} + strain "
          f"{scale.strain:g}, SS and SO (omega = {scale.omega_so:g}); {len(specs)} runs", file=err)
    t0 = time.perf_counter()
    res = run_sweep(specs, d / "accuracy.csv", jobs=args.jobs, scheduler=args.scheduler, progress=not args.quiet,
                    err=err, desc="bench accuracy")
    if res.interrupted:
        print("shearloop bench accuracy: interrupted; rerun to continue", file=err)
        return 130
    _, rows = read_table(d / "accuracy.csv")
    points = analyse(scale, rows)
    rec = recommend(points)
    plot_pareto(points, d / "accuracy_pareto.png", f"accuracy knobs, phi = {scale.phi}, N = {scale.n}")
    lines = [f"# Accuracy knobs ({scale.name} scale)", "",
             f"Reference problem: phi = {scale.phi}, N = {scale.n} (knob system.n: {', '.join(map(str, scale.ns))}), "
             f"full physics, preshear {scale.preshear:g} then {scale.strain:g} strain units; eta_r = mean over the "
             "second half, block SEM (largest over 4-10 blocks). Error = eta_r - eta_r(most accurate value of the same knob), "
             "uncertainty = block SEM of the paired window-by-window difference; wall time per unit strain includes the preshear "
             f"({time.perf_counter() - t0:.0f} s for this invocation, {len(res.failures)} failed runs).", ""]
    lines += table_lines(points)
    lines += ["", "## Defaults", ""]
    lines.append("The project ships (scene files): disp_max = 1e-3, tol = 1e-6, kn = 1e6 (kt = kn/2), "
                 "delta = 1e-3, full lubrication, Euler stepping. Cheapest setting per knob whose error is "
                 "statistically invisible (|error| <= 2 sigma) with sigma small enough to bound it below 10 %, "
                 "at this run length:")
    lines.append("")
    for (proto, knob), (p, note) in sorted(rec.items()):
        shipped = DEFAULTS.get(knob, str(scale.n))
        if p is None:
            lines.append(f"* {proto} {knob}: {note} (shipped: {shipped})")
        else:
            lines.append(f"* {proto} {knob}: {p.value}" + (" (= shipped default)" if p.is_default else
                                                           f" (shipped: {shipped})") + f"; {note}")
    lines += ["", "Why the project ships these defaults (the table above says what each costs here): disp_max = 1e-3 "
              "and tol = 1e-6 are LF_DEM's choices; kn = 1e4 is the LF_DEM comparison value (MACHINE-NOTES), but "
              "overlaps pass 10 % above phi = 0.54, and kn = 1e5 still lets them reach 6-10 % at phi = 0.56 "
              "(max-overlap column), so the scenes ship kn = 1e6 (`lfdem-reference` keeps 1e4, the live `extruder` "
              "loop 1e5); stiffer still needs a finer disp_max, because the explicit sliding springs must not be "
              "stretched past their Coulomb range (2 x overlap) in one step; delta = 1e-3 is the paper's h_min (a model parameter as much as an accuracy knob: "
              "smaller delta changes the physics, not only the error); Euler costs one solve per step against "
              "two for midpoint; pure-oscillation irreversibility needs midpoint regardless (its 1e-5 a threshold "
              "is below Euler's error of the net displacement per cycle).",
              "", "![Pareto](accuracy_pareto.png)", ""]
    text_plots = [text_pareto(points, proto) for proto in sorted({p.proto for p in points})]
    for plot in text_plots:
        lines += ["```text", *plot, "```", ""]
    (d / "accuracy.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print("\n".join(table_lines(points)), file=out)
    for plot in text_plots:
        print("\n" + "\n".join(plot), file=out)
    print(f"\nwritten: {d / 'accuracy.md'}, {d / 'accuracy_pareto.png'}, {d / 'accuracy.csv'}", file=out)
    return 1 if res.failures else 0
