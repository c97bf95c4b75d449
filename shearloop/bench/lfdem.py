"""``shearloop bench lfdem --init FILE``: a reference configuration under LF_DEM's conventions.

Runs scene ``lfdem-reference`` (LF_DEM's contact dashpot, its stiffness form ``kn (a_i+a_j)/2 x
overlap``, Jeffrey-Onishi lubrication, predictor-corrector, no preshear) from the configuration in
FILE and prints, beside the reference values given with ``--reference``:

* eta_r over strain ``[skip, strain]``: the mean of blocks of ``--block`` strain, +- the standard
  error of the block means (blocks of 0.5 strain are still correlated: the error is a lower bound);
  the full setting is blocks >= 0.5 over >= 5 strain units (``--strain 6.5`` with the default skip
  1.5); shorter runs are flagged as such;
* its split by force type (lubrication, contact incl. the dashpot; solvent 1) and, with
  ``run.stress_split`` (on in the scene), LF_DEM's split by velocity source (its columns
  ``Viscosity(hydro)`` incl. the solvent, ``(dashpot)``, ``(contact)``, which sum to eta_r;
  :mod:`sim_server.stress_split`), means of the window-end values over the window and per block;
* contacts per particle (time mean), the per-window largest overlap (median, 90 %, max, units of
  a) and the distribution of every contact's reduced overlap ``overlap / ((a_i + a_j)/2)`` (LF_DEM's
  reduced gap) in the final configuration;
* CPU seconds per unit strain.

``--set KEY=VALUE`` changes the scene (e.g. ``physics.contacts.damping=lubrication``, the paper's
rule, LF_DEM's ``contact_relaxation_time = -1``; ``run.integrator=euler``).
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from ..progress import advance, strain_bar


PROG = "shearloop"
#: the full setting: blocks of at least this much strain, over at least this much strain
FULL_BLOCK, FULL_SPAN = 0.5, 5.0
_REFERENCE_KEYS = {"eta": "eta_r", "z": "contacts per particle", "overlap": "largest reduced overlap",
                   "hydro": "LF_DEM's hydro part (incl. solvent)", "dashpot": "LF_DEM's dashpot part",
                   "contact": "LF_DEM's contact part"}
#: LF_DEM's split columns (``run.stress_split``), in the order LF_DEM's groups are printed
SPLIT_KEYS = ("hydro", "dashpot", "contact")


def parse_reference(text: str) -> dict[str, float]:
    """``"eta=63.1,z=2.61,overlap=0.048"`` -> dict; raises ValueError naming the bad item."""
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in _REFERENCE_KEYS:
            raise ValueError(f"--reference item {item!r}: expected one of {', '.join(k + '=NUMBER' for k in _REFERENCE_KEYS)}")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--reference item {item!r}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"--reference item {item!r}: must be finite")
        out[key] = v
    return out


def blocks(rows: list[dict], skip: float, block: float) -> list[float]:
    """eta_r of consecutive blocks of ``block`` strain after ``skip`` (time-weighted sigma_xy over
    the block's strain); a last partial block shorter than half a block is dropped."""
    out, s_sum, g_sum = [], 0.0, 0.0
    for r in rows:
        if r["strain_xy"] <= skip + 1e-9:
            continue
        s_sum += r["sigma_xy"] * r["duration"]
        g_sum += r["rate_xy"] * r["duration"]
        if g_sum >= block * (1 - 1e-9):
            out.append(s_sum / g_sum)
            s_sum = g_sum = 0.0
    if g_sum >= 0.5 * block:
        out.append(s_sum / g_sum)
    return out


def split_blocks(rows: list[dict], key: str, skip: float, block: float, per_rate: bool = True) -> list[float]:
    """Mean of the window-end values ``row[key] / rate_xy`` (``row[key]`` if not ``per_rate``) per
    block of ``block`` strain after ``skip`` (same blocks as :func:`blocks`)."""
    out, vals, g_sum = [], [], 0.0
    for r in rows:
        if r["strain_xy"] <= skip + 1e-9:
            continue
        vals.append(r[key] / r["rate_xy"] if per_rate else r[key])
        g_sum += r["rate_xy"] * r["duration"]
        if g_sum >= block * (1 - 1e-9):
            out.append(float(np.mean(vals)))
            vals, g_sum = [], 0.0
    if g_sum >= 0.5 * block:
        out.append(float(np.mean(vals)))
    return out


def mean_error(values: list[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (NaN error for fewer than two values)."""
    a = np.asarray(values, float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan


def reduced_overlaps(engine) -> np.ndarray:
    """Every contact's ``overlap / ((a_i + a_j) / 2)`` in the engine's current configuration."""
    from sim_server.geometry import pair_geometry

    f = engine.frame
    pair_geometry(engine.pos, engine.radii, engine.box, engine.shift, f.pi, f.pj, f.sep, f.dist, f.gap)
    return np.sort(-f.gap[f.gap < 0])


def form_effect(engine) -> dict[str, float]:
    """Instantaneous eta_r of the engine's current configuration with each lubrication form
    (same positions, springs and states; one evaluation each), the JO form restored after."""
    out = {}
    lub = engine.effect("lubrication")
    keep = lub.rigid
    dt = engine.dt_cap()
    engine._update_pairs()
    for form in ("jeffrey-onishi", "rigid"):
        lub.rigid = form == "rigid"
        states = [e.state() for e in engine.effects]
        ev = engine.evaluate(engine.pos, engine.strain_xy, engine.strain_zy, engine.time, dt)
        for e, state in zip(engine.effects, states):
            if state is not None:
                e.restore(state)
        sxy = ev.stress_hydro[0, 1] + ev.stress_contact[0, 1] + ev.rate_xy
        out[form] = sxy / ev.rate_xy
        out[form + " hydro"] = ev.stress_hydro[0, 1] / ev.rate_xy
    lub.rigid = keep
    return out


def dt_effect(engine) -> dict[str, float]:
    """Instantaneous eta_r of the engine's current configuration solved with the next step's dt and
    with dt -> 0 (1e-6 of it: the backward-Euler springs' ``K dt`` leaves the matrix, as in LF_DEM's
    explicit springs); same positions, springs and states, the state restored after."""
    out = {}
    engine._update_pairs()
    dt = engine._dt_next
    for label, d in (("dt", dt), ("dt -> 0", 1e-6 * dt)):
        states = [e.state() for e in engine.effects]
        vel = engine.vel.copy()
        ev = engine.evaluate(engine.pos, engine.strain_xy, engine.strain_zy, engine.time, d)
        engine.vel = vel
        for e, state in zip(engine.effects, states):
            if state is not None:
                e.restore(state)
        out[label] = (ev.stress_hydro[0, 1] + ev.stress_contact[0, 1] + ev.rate_xy) / ev.rate_xy
    out["dt value"] = dt
    return out


def measure(scene, init: str, skip: float, block: float, progress=None, forms: bool = False,
            dt0: bool = False) -> dict:
    from sim_server.config_io import engine_from_file
    from sim_server.simulation import simulate

    engine = engine_from_file(scene, init)
    c0 = time.process_time()
    res = simulate(scene, engine=engine, progress=progress)
    cpu = time.process_time() - c0
    rows = [r for r in res.rows if r["strain_xy"] > skip + 1e-9]
    if not rows:
        raise ValueError(f"no samples after the skipped strain {skip}: raise --strain")
    t = sum(r["duration"] for r in rows)
    strain = sum(r["rate_xy"] * r["duration"] for r in rows)

    def tmean(key: str) -> float:
        return sum(r[key] * r["duration"] for r in rows) / t

    eta_blocks = blocks(res.rows, skip, block)
    eta, err = mean_error(eta_blocks)
    win = np.array([r["max_overlap"] for r in rows])
    red = reduced_overlaps(engine)
    total_strain = res.rows[-1]["strain_xy"] if res.rows else 0.0
    fe = form_effect(engine) if forms and engine.effect("lubrication") is not None else None
    return {
        "forms": fe, "dt_effect": dt_effect(engine) if dt0 and engine.implicit else None,
        "eta": eta, "eta_err": err, "eta_blocks": eta_blocks, "eta_window": sum(r["sigma_xy"] * r["duration"] for r in rows) / strain,
        "hydro": tmean("sigma_xy_hydro"), "contact": tmean("sigma_xy_contact"),
        "split": {k: float(np.mean([r[f"sigma_xy_{k}_lfdem"] / r["rate_xy"] for r in rows])) if scene.run.stress_split
                  else math.nan for k in SPLIT_KEYS},
        "split_blocks": {k: split_blocks(res.rows, f"sigma_xy_{k}_lfdem", skip, block) for k in SPLIT_KEYS}
        if scene.run.stress_split else None,
        "z": tmean("contacts_per_particle"), "win_overlap": (float(np.median(win)), float(np.quantile(win, 0.9)), float(win.max())),
        "reduced": red, "cpu_per_strain": cpu / max(total_strain, 1e-300), "span": strain,
        "ledger": res.summary.get("energy"), "n": engine.n, "strain": total_strain,
    }


def report(m: dict, ref: dict[str, float], skip: float, block: float, scene_label: str, out=None) -> None:
    out = sys.stdout if out is None else out
    full = block >= FULL_BLOCK and m["span"] >= FULL_SPAN * (1 - 1e-6)
    print(f"\n{scene_label}: N = {m['n']}, strain 0-{m['strain']:.2f}, measured over {skip:g}-{m['strain']:.2f} "
          f"({len(m['eta_blocks'])} blocks of {block:g} strain)"
          + ("" if full else f"  [SHORT: the full setting is blocks >= {FULL_BLOCK} over >= {FULL_SPAN:g} strain]"), file=out)

    def ref_cell(key: str, value: float) -> str:
        if key not in ref:
            return "-"
        r = ref[key]
        return f"{r:.4g} ({(value - r) / r:+.1%})"

    lines = [("eta_r (block mean +- s.e.)", f"{m['eta']:.2f} +- {m['eta_err']:.2f}", ref_cell("eta", m["eta"])),
             ("  by force: lubrication", f"{m['hydro']:.2f}", "-"), ("  by force: contact (incl. dashpot)", f"{m['contact']:.2f}", "-"),
             *((f"  by velocity source (LF_DEM): {k}" + (" incl. solvent" if k == "hydro" else ""),
                f"{m['split'][k]:.2f}", ref_cell(k, m["split"][k])) for k in SPLIT_KEYS),
             ("contacts per particle", f"{m['z']:.3f}", ref_cell("z", m["z"]))]
    red = m["reduced"]
    lmax = float(red.max()) if red.size else 0.0
    if red.size:
        q = np.quantile(red, [0.5, 0.9, 0.99])
        lines.append(("reduced overlap, final config (median / 90% / 99%)", f"{q[0]:.4f} / {q[1]:.4f} / {q[2]:.4f}", "-"))
    lines.append(("largest reduced overlap, final config", f"{lmax:.4f}", ref_cell("overlap", lmax)))
    w = m["win_overlap"]
    lines.append(("per-window largest overlap, a (median / 90% / max)", f"{w[0]:.4f} / {w[1]:.4f} / {w[2]:.4f}", "-"))
    lines.append(("CPU s per unit strain", f"{m['cpu_per_strain']:.1f}", "-"))
    wd = max(len(a) for a, _, _ in lines)
    print(f"{'quantity':<{wd}}  {'shearloop':>24}  {'reference':>18}", file=out)
    for a, b, c in lines:
        print(f"{a:<{wd}}  {b:>24}  {c:>18}", file=out)
    print("blocks: " + " ".join(f"{x:.1f}" for x in m["eta_blocks"]), file=out)
    for k, v in (m.get("split_blocks") or {}).items():
        print(f"  LF_DEM's {k} (window-end values): " + " ".join(f"{x:.2f}" for x in v), file=out)
    fe = m.get("forms")
    if fe:
        a, b = fe["jeffrey-onishi"], fe["rigid"]
        print(f"final configuration, one evaluation per lubrication form: eta_r JO {a:.3f} (lubrication part "
              f"{fe['jeffrey-onishi hydro']:.3f}), rigid {b:.3f} (lubrication part {fe['rigid hydro']:.3f}): "
              f"rigid / JO - 1 = {b / a - 1:+.2%}", file=out)
    de = m.get("dt_effect")
    if de:
        print(f"final configuration, one evaluation each: eta_r with the step's dt ({de['dt value']:.3g}) {de['dt']:.3f}, "
              f"with dt -> 0 (no implicit spring damping) {de['dt -> 0']:.3f}: {de['dt'] / de['dt -> 0'] - 1:+.2%}", file=out)
    e = m["ledger"]
    if e and e.get("power"):
        print(f"energy ledger: remainder {e['remainder'] / e['power']:+.2%} of P, dashpot {e.get('diss_dashpot', 0) / e['power']:.2%} of P",
              file=out)


def run(args: argparse.Namespace) -> int:
    from sim_server.scene import SceneError, load_scene

    try:
        ref = parse_reference(args.reference or "")
        if not (args.block > 0 and args.skip >= 0 and args.strain > args.skip + args.block / 2):
            raise ValueError(f"need --block > 0, --skip >= 0 and --strain > skip + block / 2 "
                             f"(got strain {args.strain}, skip {args.skip}, block {args.block})")
        scene = load_scene(args.scene, [f"run.strain={args.strain}", *args.overrides])
    except (ValueError, SceneError) as exc:
        print(f"{PROG}: error: bench lfdem: {exc}", file=sys.stderr)
        return 2
    print(f"bench lfdem: scene {scene.name} from {args.init}; lubrication {scene.lubrication.form if scene.lubrication else 'off'}, "
          f"contacts stiffness {scene.contacts.stiffness}, damping at contact {scene.contacts.damping}"
          + (f" (relaxation time {scene.contacts.relaxation_time:g})" if scene.contacts.damping == "dashpot" else "")
          + f", integrator {scene.run.integrator}, preshear {scene.run.preshear:g}")
    try:
        with strain_bar(scene.run.preshear + scene.run.strain, "bench lfdem") as bar:
            m = measure(scene, args.init, args.skip, args.block, lambda d: advance(bar, d),
                        forms=args.forms, dt0=args.dt_effect)
    except (OSError, ValueError) as exc:
        print(f"{PROG}: error: bench lfdem: {exc}", file=sys.stderr)
        return 2
    report(m, ref, args.skip, args.block, f"scene {scene.name}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("lfdem", help="a reference configuration under LF_DEM's conventions: eta_r, Z, overlaps",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--init", required=True, metavar="FILE", help="configuration file (LF_DEM's .dat or shearloop's)")
    p.add_argument("--reference", default="", metavar="eta=..,z=..,overlap=..",
                   help="reference values printed beside (eta_r, contacts per particle, largest reduced overlap, "
                        "LF_DEM's hydro, dashpot and contact parts by velocity source)")
    p.add_argument("--strain", type=float, default=6.5, help="total strain (default 6.5: 5 units after the skip)")
    p.add_argument("--skip", type=float, default=1.5, help="strain discarded before measuring (default 1.5)")
    p.add_argument("--block", type=float, default=0.5, help="block length in strain for the error (default 0.5)")
    p.add_argument("--forms", action="store_true",
                   help="also evaluate the final configuration with both lubrication forms (JO, rigid)")
    p.add_argument("--dt-effect", action="store_true",
                   help="also evaluate the final configuration with dt -> 0 (the implicit springs' damping off)")
    p.add_argument("--scene", default="lfdem-reference")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override (repeatable), e.g. physics.contacts.damping=lubrication")
    p.set_defaults(func=run)
