"""``shearloop bench ledger``: the energy ledger and friction state of short runs, one per setting.

Each setting is one run from the same packing (steady shear by default, N = 60, phi = 0.50, the
shipped contact settings), preshear then a measured stretch; the table gives eta_r (time mean of
the stretch), the sliding fraction, and where the power P put into the particles goes
(:mod:`sim_server.ledger`), with the cost: steps, velocity solves and CG iterations per unit strain.
``--paired``: one preshear (the base settings), then every case continues from a copy of that state
(:func:`sim_server.simulation.continued`: a case may change the protocol, the run settings and
the contact stiffness), and eta_r gets a block error (blocks of ``--block``
strain after the first ``--block``): the comparison for rate independence and step convergence
near jamming, where separate preshears add the packings' own scatter. A passive contact model has ``(P - D_lub - D_drag - dE/dt) / P >= 0`` and a remainder near zero.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from ..progress import advance, strain_bar


#: the default settings compared: (label, overrides)
CASES = [("shipped, rate 1", []), ("shipped, rate 0.1", ["protocol.rate=0.1"]),
         ("disp_max / 4", ["run.disp_max=2.5e-4"]), ("kn = auto", ["physics.contacts.kn=auto"])]


def block_values(rows: list[dict], block: float) -> list[float]:
    """eta_r of consecutive ``block``-strain blocks of ``rows`` (each block's integral of sigma_xy dt
    over its integral of rate_xy dt; a last partial block dropped)."""
    blocks, work, shear = [], 0.0, 0.0
    for r in rows:
        work += r["sigma_xy"] * r["duration"]
        shear += r["rate_xy"] * r["duration"]
        if shear >= block * (1 - 1e-9):
            blocks.append(work / shear)
            work = shear = 0.0
    return blocks


def block_eta(rows: list[dict], block: float) -> tuple[float, float]:
    """Mean and standard error of eta_r over the blocks of :func:`block_values`."""
    blocks = block_values(rows, block)
    if len(blocks) < 2:
        return (blocks[0] if blocks else float("nan")), float("nan")
    b = np.array(blocks)
    return float(b.mean()), float(b.std(ddof=1) / np.sqrt(b.size))


def measure(scene: str, base: list[str], cases, progress=None, paired: bool = False, block: float = 0.1,
            done=None) -> list[dict]:
    """One row per case (see the module docstring). ``progress(d_strain)`` after each sample window,
    ``done(row)`` as each case ends (a long comparison shows what it has as it goes)."""
    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine, check_continuable, continued, preshear, simulate

    scenes = [load_scene(scene, [*base, *sets, *(["run.preshear=0"] if paired else [])]) for _, sets in cases]
    start = None
    if paired:
        first = load_scene(scene, base)
        for sc in scenes:  # before the preshear: a case a continued run cannot take fails at once
            check_continuable(first, sc)
        start = build_engine(first)
        preshear(start, first, progress)
    out = []
    for (label, _), sc in zip(cases, scenes):
        t0 = time.perf_counter()
        res = simulate(sc, engine=continued(start, sc, first) if paired else None, progress=progress)
        wall = time.perf_counter() - t0
        rows = res.rows[1:]
        skip = 0
        if paired:  # the first block of the continued run is the change of setting's transient
            acc = 0.0
            while skip < len(res.rows) and acc < block * (1 - 1e-9):
                acc += res.rows[skip]["rate_xy"] * res.rows[skip]["duration"]
                skip += 1
            rows = res.rows[skip:]
        eta_sem = block_eta(rows, block)[1]
        strain = sum(abs(r["rate_xy"]) * r["duration"] for r in rows)
        t = sum(r["duration"] for r in rows)
        e = res.summary["energy"] or {}
        p = e.get("power", float("nan"))
        out.append({
            "case": label, "eta_r": sum(r["sigma_xy"] * r["duration"] for r in rows) / max(strain, 1e-300),
            "sliding": sum(r["sliding_fraction"] * r["duration"] for r in rows) / max(t, 1e-300),
            "kn": res.summary["kn"],
            "contacts_net": (p - e.get("diss_lub", 0) - e.get("diss_drag", 0) - e.get("elastic_rate", 0)) / p,
            "sliding_p": e.get("diss_sliding", 0) / p, "numerical_p": e.get("diss_numerical", 0) / p,
            "remainder_p": e.get("remainder", 0) / p, "max_overlap": res.summary["max_overlap"],
            "steps": sum(r["steps"] for r in rows) / strain, "solves": sum(r["solver_passes"] for r in rows) / strain,
            "cg": sum(r["cg_iterations"] for r in rows) / strain, "wall_s": wall,
            "eta_sem": eta_sem if paired else float("nan"),
            "blocks": block_values(rows, block) if paired else [],
        })
        if done:
            done(out[-1])
    return out


def run(args: argparse.Namespace) -> int:
    base = [f"system.n={args.n}", f"system.phi={args.phi}", f"run.preshear={args.preshear}",
            f"run.strain={args.strain}", "run.sample_every=0.02", *args.overrides]
    default = [c for c in CASES if not (args.paired and "auto" in c[0])]  # auto needs its own preshear
    cases = default if not args.case else [(c or "base settings", c.split()) for c in args.case]
    print(f"energy ledger, scene {args.scene}: {' '.join(base)}")
    head = (f"{'case':<20} {'kn':>8} {'eta_r':>8} {'± sem':>6} {'sliding':>8} {'contacts/P':>10} {'D_slide/P':>9} "
            f"{'D_num/P':>8} {'remain/P':>9} {'overlap':>8} {'steps/γ':>8} {'solves/γ':>9} {'CG it/γ':>9} {'wall s':>7}")

    def line(r: dict) -> str:
        return (f"{r['case']:<20} {r['kn']:>8.3g} {r['eta_r']:>8.1f} {r['eta_sem']:>6.0f} {r['sliding']:>8.3f} "
                f"{r['contacts_net']:>+10.4f} {r['sliding_p']:>9.4f} {r['numerical_p']:>8.4f} {r['remainder_p']:>+9.5f} "
                f"{r['max_overlap']:>8.4f} {r['steps']:>8.0f} {r['solves']:>9.0f} {r['cg']:>9.3g} {r['wall_s']:>7.1f}")

    def done(r: dict) -> None:  # each case as it ends, so a stopped comparison keeps what it measured
        blocks = " ".join(f"{b:.4g}" for b in r["blocks"])
        bar.write(f"done: {line(r)}" + (f"\n  {args.block:g}-strain blocks of eta_r: {blocks}" if blocks else ""))

    total = (args.preshear if args.paired else 0.0) + len(cases) * (args.strain + (0.0 if args.paired else args.preshear))
    with strain_bar(total, "strain") as bar:
        rows = measure(args.scene, base, cases, lambda d: advance(bar, d), paired=args.paired, block=args.block, done=done)
    print(head)
    for r in rows:
        print(line(r))
    print("contacts/P: (P - D_lub - D_drag - dE/dt) / P, the contacts' own dissipation; < 0 would mean they "
          "create energy. γ: unit strain of the measured stretch."
          + (f" Paired: every case continues one preshorn state; sem from {args.block:g}-strain blocks after the first."
             if args.paired else " sem: with --paired only."))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("ledger", help="energy ledger and friction state of short runs (passivity, rate, dt, kn)")
    p.add_argument("--scene", default="steady-shear")
    p.add_argument("--n", type=int, default=60)
    p.add_argument("--phi", type=float, default=0.5)
    p.add_argument("--preshear", type=float, default=0.3)
    p.add_argument("--strain", type=float, default=0.4)
    p.add_argument("--case", action="append", default=[], metavar="'KEY=VALUE ...'",
                   help="a setting to run (overrides separated by spaces); repeatable; default: the four built in")
    p.add_argument("--paired", action="store_true",
                   help="one preshear, every case continued from it; eta_r with a block error")
    p.add_argument("--block", type=float, default=0.1, help="strain per block of the error (--paired)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="extra scene override for every run")
    p.set_defaults(func=run)
