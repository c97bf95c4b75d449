"""``shearloop bench solver``: the velocity solve, measured several ways on the same matrices.

For each N, a presheared steady-shear state at phi is built; then the same sequence of resistance
matrices is solved by the engine's block-Jacobi PCG with a warm start (the shipped default), by PCG
from a cold start, and by scipy's sparse direct solver (SuperLU, the only direct solver in our
dependencies). Each method is timed on identical matrices; the table gives medians and the
residual reached, so the choice of solver rests on a measurement.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from sim_server.kernels.blocks import block_inverse, block_matvec, pcg, to_csc
from sim_server.scene import load_scene
from sim_server.simulation import build_engine


def _residual(f, x, act) -> float:
    y = np.empty_like(x)
    block_matvec(f.diag, f.off[act], f.pi[act], f.pj[act], x, y)
    return float(np.linalg.norm(f.rhs - y) / np.linalg.norm(f.rhs))


def measure(n: int, phi: float, snapshots: int, tol: float) -> list[dict]:
    """Time the solvers on ``snapshots`` consecutive resistance matrices of one run."""
    from scipy.sparse.linalg import spsolve

    scene = load_scene("steady-shear", [f"system.n={n}", f"system.phi={phi}"])
    eng = build_engine(scene)
    for _ in range(200):  # leave the isotropic start and compile
        eng.step()
    times = {"pcg-warm": [], "pcg-cold": [], "direct": []}
    iters = {"pcg-warm": [], "pcg-cold": [], "direct": []}
    resid = {"pcg-warm": [], "pcg-cold": [], "direct": []}
    for _ in range(snapshots):
        prev = eng.vel.reshape(-1).copy()
        eng.step()  # advances the state and leaves the frame assembled at the step's start
        f = eng.frame
        act = np.flatnonzero(f.coupled)
        dinv = np.empty_like(f.diag)
        for name, x0 in (("pcg-warm", prev), ("pcg-cold", np.zeros_like(prev))):
            x = x0.copy()
            t0 = time.perf_counter()
            block_inverse(f.diag, dinv)
            it, _ = pcg(f.diag, f.off[act], f.pi[act], f.pj[act], dinv, f.rhs, x, tol, 20000)
            times[name].append(time.perf_counter() - t0)
            iters[name].append(abs(it))
            resid[name].append(_residual(f, x, act))
        t0 = time.perf_counter()
        x = spsolve(to_csc(f.diag, f.off, f.pi, f.pj), f.rhs)
        times["direct"].append(time.perf_counter() - t0)
        iters["direct"].append(1)
        resid["direct"].append(_residual(f, x, act))
    return [{"n": n, "method": k, "median_ms": 1e3 * statistics.median(v),
             "iterations": statistics.median(iters[k]), "residual": max(resid[k])} for k, v in times.items()]


def run(args: argparse.Namespace) -> int:
    sizes = [int(s) for s in str(args.n).split(",")]
    print(f"velocity solve, steady shear phi={args.phi}, tol={args.tol}, {args.snapshots} matrices per N")
    print(f"{'N':>6} {'method':>10} {'median ms':>10} {'iters':>6} {'max resid':>10} {'x default':>10}")
    for n in sizes:
        rows = measure(n, args.phi, args.snapshots, args.tol)
        ref = next(r for r in rows if r["method"] == "pcg-warm")["median_ms"]
        for r in rows:
            print(f"{r['n']:>6} {r['method']:>10} {r['median_ms']:>10.2f} {r['iterations']:>6.0f} "
                  f"{r['residual']:>10.1e} {r['median_ms'] / ref:>10.2f}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("solver", help="time the velocity solve: warm PCG vs cold PCG vs sparse direct")
    p.add_argument("--n", default="250,500,1000", help="comma-separated particle numbers")
    p.add_argument("--phi", type=float, default=0.55)
    p.add_argument("--snapshots", type=int, default=10)
    p.add_argument("--tol", type=float, default=1e-6)
    p.set_defaults(func=run)
