"""``shearloop bench viscosity``: steady-shear eta_r against phi, frictional (mu = 1) and frictionless.

The physics target of the engine: with mu = 1 the viscosity rises steeply toward a divergence near
phi_m ~ 0.58 (the paper's frictional jamming point), while the frictionless suspension stays far
lower at the same phi (its divergence is near 0.64). Each point is one presheared run; the error
bar is the standard error of block averages over the second half of the run.
"""
from __future__ import annotations

import argparse
import math
import time

from tqdm import tqdm



def measure(phis, mus, n: int, strain: float, preshear: float, seed: int, progress=None,
            overrides: tuple[str, ...] = ()) -> list[dict]:
    from sim_server.scene import load_scene
    from sim_server.simulation import simulate

    rows = []
    for mu in mus:
        for phi in phis:
            scene = load_scene("steady-shear", [
                f"system.n={n}", f"system.phi={phi}", f"system.seed={seed}", f"physics.contacts.mu={mu}",
                f"run.strain={strain}", f"run.preshear={preshear}", "run.sample_every=0.05", *overrides])
            t0 = time.perf_counter()
            s = simulate(scene).summary
            rows.append({"mu": mu, "phi": phi, "eta_r": s["eta_r_mean"], "sem": s["eta_r_sem"],
                         "max_overlap": s["max_overlap"], "wall_s": time.perf_counter() - t0})
            if progress:
                progress()
    return rows


def plot(rows, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for mu in sorted({r["mu"] for r in rows}):
        sel = [r for r in rows if r["mu"] == mu]
        ax.errorbar([r["phi"] for r in sel], [r["eta_r"] for r in sel],
                    yerr=[0 if math.isnan(r["sem"]) else r["sem"] for r in sel], marker="o", capsize=3,
                    label=f"mu = {mu:g}")
    ax.axvline(0.58, color="grey", ls=":", label="paper's phi_m (mu = 1)")
    ax.set_yscale("log")
    ax.set_xlabel("phi")
    ax.set_ylabel("eta_r (steady shear)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def run(args: argparse.Namespace) -> int:
    phis = [float(p) for p in args.phi.split(",")]
    mus = [float(m) for m in args.mu.split(",")]
    print(f"steady-shear eta_r vs phi: N={args.n}, preshear {args.preshear}, strain {args.strain}, seed {args.seed}"
          + (f", overrides {' '.join(args.overrides)}" if args.overrides else ""))
    with tqdm(total=len(phis) * len(mus), desc="runs", unit="run", disable=None) as bar:  # off without a terminal
        rows = measure(phis, mus, args.n, args.strain, args.preshear, args.seed, bar.update, tuple(args.overrides))
    print(f"{'mu':>5} {'phi':>6} {'eta_r':>10} {'+-sem':>8} {'max overlap':>12} {'wall s':>8}")
    for r in rows:
        print(f"{r['mu']:>5g} {r['phi']:>6.3f} {r['eta_r']:>10.1f} {r['sem']:>8.1f} {r['max_overlap']:>12.4f} "
              f"{r['wall_s']:>8.1f}")
    for phi in phis:
        fr = {r["mu"]: r["eta_r"] for r in rows if r["phi"] == phi}
        if 0.0 in fr and 1.0 in fr and fr[0.0] > 0:
            print(f"phi {phi:.3f}: eta_r(mu=1) / eta_r(mu=0) = {fr[1.0] / fr[0.0]:.2f}")
    if args.plot:
        plot(rows, args.plot)
        print(f"plot written to {args.plot}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("viscosity", help="steady-shear eta_r vs phi for mu = 1 and mu = 0 (table + plot)")
    p.add_argument("--phi", default="0.45,0.50,0.54,0.56,0.57")
    p.add_argument("--mu", default="1,0")
    p.add_argument("--n", type=int, default=200)
    p.add_argument("--strain", type=float, default=3.0)
    p.add_argument("--preshear", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--plot", default="", help="write a PNG plot here")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="extra scene override for every run, e.g. --set physics.contacts.kn=1e5")
    p.set_defaults(func=run)
