"""``shearloop bench solver``: the velocity solve, measured several ways on the same matrices.

For each N, a presheared steady-shear state at phi is built (the shipped ``steady-shear`` scene);
then the same sequence of resistance matrices (the system each step was finally solved with) is
solved by every method below, each timed on identical matrices, in one run:

* ``cg-jacobi warm``: block-Jacobi PCG from the previous step's velocities (the solve before issue 14)
* ``cg-jacobi cold``: the same from zero
* ``cg-jacobi extrap``: the same from the previous two steps' velocities extrapolated in time
* ``cg warm`` / ``cold`` / ``extrap``: PCG preconditioned by block D-ILU(0) in reverse
  Cuthill-McKee order (:mod:`sim_server.kernels.dilu`, the engine's default since issue 14)
* ``cg-dense warm``: the same with the dense scaled pair blocks instead of the mode form
  (:mod:`sim_server.kernels.dilu_modes`; what the mode form is worth)
* ``cg-natural warm``: the same in the particles' own order (what the ordering is worth)
* ``cg-undeflated warm``: the same without deflating the particles' common translation
  (:func:`sim_server.kernels.dilu.translation_deflation`; what the deflation is worth)
* ``ldl reuse``: qdldl sparse LDL^T, symbolic analysis once per pair list, numbers refactorised
  each solve (its median hides the analyses; the mean counts them)
* ``direct``: scipy's SuperLU, factorised from scratch (``run.solver = "direct"``)

The timings include everything the engine's ``_solve`` does for that method (pair selection,
preconditioner / factorisation, solve). The methods run in a rotating order and each matrix is
solved ``--repeat`` times per method. The table gives the median over matrices of the fastest
repeat (the machine is shared with other work: the fastest repeat is the least disturbed), the
mean of the first repeats (which carries the once-per-pair-list work: ordering, symbolic analysis),
the median iterations, the worst relative residual ``|b - A x| / |b|`` and the ratio of medians to
``cg-jacobi warm`` measured in the same run. ``--steps K`` adds whole engine steps of each
solver (block Jacobi, D-ILU, D-ILU undeflated) from copies of one state, alternating, at
``--steps-n``, after ``--steps-strain`` of shear from rest (50 steps if 0).
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from ..args import nonneg_float, positive_int


METHODS = ("cg-jacobi warm", "cg-jacobi cold", "cg-jacobi extrap", "cg warm", "cg cold", "cg extrap",
           "cg-dense warm", "cg-natural warm", "cg-undeflated warm", "ldl reuse", "direct")
#: the whole-step variants of ``--steps``: (``run.solver``, deflation of the D-ILU PCG)
STEP_VARIANTS = {"cg-jacobi": ("cg-jacobi", True), "cg": ("cg", True), "cg-undeflated": ("cg", False)}
REFERENCE = "cg-jacobi warm"
DIRECT = ("ldl reuse", "direct")


def _residual(f, x) -> float:
    from sim_server.kernels.blocks import block_matvec

    act = np.flatnonzero(f.coupled)
    y = np.empty_like(x)
    block_matvec(f.diag, f.off[act], f.pi[act], f.pj[act], x, y)
    return float(np.linalg.norm(f.rhs - y) / np.linalg.norm(f.rhs))


def extrapolate(v1: np.ndarray, v0: np.ndarray, t: float, t1: float, t0: float) -> np.ndarray:
    """Linear extrapolation to time ``t`` of the velocities ``v1`` at ``t1`` and ``v0`` at ``t0``."""
    return v1 + (t - t1) / (t1 - t0) * (v1 - v0) if t1 > t0 else v1.copy()


def measure(n: int, phi: float, snapshots: int, tol: float, methods=METHODS, repeat: int = 3) -> list[dict]:
    """Time ``methods`` on ``snapshots`` consecutive resistance matrices of one run, each solve
    ``repeat`` times (the machine is shared: the fastest repeat is the solve's cost, the first one
    carries what a solver does once per pair list)."""
    from sim_server.kernels.solve import PcgDilu, ReusedLDL, direct_solve, pcg_jacobi
    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine

    scene = load_scene("steady-shear", [f"system.n={n}", f"system.phi={phi}"])
    eng = build_engine(scene)
    for _ in range(199):  # leave the isotropic start and compile
        eng.step()
    t_last = eng.time
    eng.step()
    ldl = ReusedLDL()
    pcgs = {"cg": PcgDilu(), "cg-dense": PcgDilu(modes=False), "cg-natural": PcgDilu(order=False),
            "cg-undeflated": PcgDilu(deflate=False)}
    rec = {k: {"t": [], "first": [], "it": [], "res": []} for k in methods}
    hist = [(t_last, eng.vel.reshape(-1).copy())]  # (step start time, velocities solved there)
    for _ in range(snapshots):
        t_now = eng.time
        eng.step()  # advances the state and leaves the frame assembled as finally solved
        f = eng.frame
        (t1, v1) = hist[-1]
        guess = {"warm": v1, "cold": np.zeros_like(v1)}
        if len(hist) > 1:
            guess["extrap"] = extrapolate(v1, hist[-2][1], t_now, t1, hist[-2][0])
        k = len(rec[methods[0]]["t"]) % len(methods)
        for name in methods[k:] + methods[:k]:  # a rotating order: no method always runs first
            kind, _, start = name.partition(" ")
            if start == "extrap" and "extrap" not in guess:
                continue
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                if kind.startswith("cg"):
                    x = guess[start].copy()
                    if kind == "cg-jacobi":
                        it, _ = pcg_jacobi(f, x, tol, 20000)
                    else:
                        it, _ = pcgs[kind].solve(f, x, tol, 20000)
                    it = abs(it)
                elif kind == "ldl":
                    x, it = ldl.solve(f), 1
                else:
                    x, it = direct_solve(f), 1
                times.append(time.perf_counter() - t0)
            rec[name]["t"].append(min(times))
            rec[name]["first"].append(times[0])
            rec[name]["it"].append(it)
            rec[name]["res"].append(_residual(f, x))
        hist = [hist[-1], (t_now, eng.vel.reshape(-1).copy())]
    rows = [{"n": n, "method": k, "median_ms": 1e3 * statistics.median(v["t"]),
             "mean_ms": 1e3 * statistics.fmean(v["first"]), "iterations": statistics.median(v["it"]),
             "residual": max(v["res"])} for k, v in rec.items() if v["t"]]
    ref = next(r["median_ms"] for r in rows if r["method"] == REFERENCE)
    for r in rows:
        r["ratio"] = r["median_ms"] / ref
    rows.append({"n": n, "method": "(info)", "analyses": ldl.analyses, "orderings": pcgs["cg"].orderings,
                 "fallbacks": pcgs["cg"].fallbacks, "pairs": int(eng.frame.pi.size),
                 "coupled": int(eng.frame.coupled.sum()), "dof": int(eng.frame.rhs.size)})
    return rows


def measure_steps(n: int, phi: float, steps: int, rounds: int = 2, strain: float = 0.0,
                  variants=tuple(STEP_VARIANTS)) -> list[dict]:
    """Whole engine steps of each of ``variants`` (:data:`STEP_VARIANTS`) from copies of one state:
    the steady-shear scene from rest (no preshear), 50 steps and on to ``strain``, then
    ``steps`` timed steps per variant, the variants alternating for ``rounds`` rounds; CPU and wall
    ms per step (medians over rounds) and solver iterations per step (all passes of the step)."""
    import copy
    import dataclasses

    from sim_server.scene import load_scene
    from sim_server.simulation import build_engine

    base = build_engine(load_scene("steady-shear", [f"system.n={n}", f"system.phi={phi}", "run.preshear=0"]))
    for _ in range(50):
        base.step()
    while abs(base.strain_xy) + abs(base.strain_zy) < strain:
        base.step()
    rec = {v: {"cpu": [], "wall": [], "its": 0.0} for v in variants}
    for r in range(rounds):
        for name in (variants if r % 2 == 0 else variants[::-1]):
            solver, deflate = STEP_VARIANTS[name]
            eng = copy.deepcopy(base)
            eng.settings = dataclasses.replace(eng.settings, solver=solver)
            eng._pcg.deflate = deflate  # the engine's D-ILU PCG (no scene key: the variant is for this bench)
            c0, w0, its = time.process_time(), time.perf_counter(), 0
            for _ in range(steps):
                its += eng.step()[1].iterations
            rec[name]["cpu"].append((time.process_time() - c0) / steps)
            rec[name]["wall"].append((time.perf_counter() - w0) / steps)
            rec[name]["its"] = its / steps
    ref = statistics.median(rec[variants[0]]["cpu"])
    return [{"solver": k, "cpu_ms": 1e3 * statistics.median(v["cpu"]), "wall_ms": 1e3 * statistics.median(v["wall"]),
             "its": v["its"], "ratio": statistics.median(v["cpu"]) / ref} for k, v in rec.items()]


def run(args: argparse.Namespace) -> int:
    sizes = [int(s) for s in str(args.n).split(",")]
    load = os.getloadavg()[0]
    print(f"velocity solve, steady shear phi={args.phi}, tol={args.tol}, {args.snapshots} matrices per N, "
          f"fastest of {args.repeat} solves each; "
          f"{os.cpu_count()} cores, load average {load:.1f} at start")
    print(f"{'N':>6} {'method':>17} {'median ms':>10} {'mean 1st':>9} {'iters':>6} {'max resid':>10} "
          f"{'x ' + REFERENCE:>16}")
    for n in sizes:
        methods = [m for m in METHODS if n <= args.direct_max_n or m not in DIRECT]
        for r in measure(n, args.phi, args.snapshots, args.tol, methods, args.repeat):
            if r["method"] == "(info)":
                print(f"{r['n']:>6} {r['dof']} unknowns, {r['pairs']} pairs listed, {r['coupled']} coupled; "
                      f"orderings {r['orderings']}, ldl analyses {r['analyses']}, D-ILU fallbacks {r['fallbacks']}"
                      + ("" if n <= args.direct_max_n else f"; direct solves skipped (N > {args.direct_max_n})"))
                continue
            print(f"{r['n']:>6} {r['method']:>17} {r['median_ms']:>10.2f} {r['mean_ms']:>9.2f} "
                  f"{r['iterations']:>6.0f} {r['residual']:>10.1e} {r['ratio']:>16.2f}")
    if args.steps:
        start = f"after {args.steps_strain:g} strain from rest" if args.steps_strain else "after 50 steps from rest"
        print(f"engine steps, N={args.steps_n}: {args.steps} steps per solver from copies of one state "
              f"({start}), {args.rounds} rounds")
        print(f"{'solver':>14} {'CPU ms/step':>12} {'wall ms/step':>13} {'iters/step':>11} {'CPU x first':>12}")
        for r in measure_steps(args.steps_n, args.phi, args.steps, args.rounds, args.steps_strain):
            print(f"{r['solver']:>14} {r['cpu_ms']:>12.2f} {r['wall_ms']:>13.2f} {r['its']:>11.1f} {r['ratio']:>12.2f}")
    print(f"load average {os.getloadavg()[0]:.1f} at end")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("solver", help="time the velocity solve: PCG (D-ILU, Jacobi; warm, cold, "
                                             "extrapolated) vs reused sparse LDL^T vs SuperLU")
    p.add_argument("--n", default="500,4000", help="comma-separated particle numbers")
    p.add_argument("--phi", type=float, default=0.55)
    p.add_argument("--snapshots", type=int, default=10)
    p.add_argument("--tol", type=float, default=1e-6)
    p.add_argument("--repeat", type=int, default=3, help="solves of each matrix per method (fastest kept)")
    p.add_argument("--steps", type=int, default=0, help="also time this many whole engine steps per run.solver")
    p.add_argument("--steps-n", type=int, default=500, help="N for --steps")
    p.add_argument("--steps-strain", type=nonneg_float, default=0.0,
                   help="strain sheared from rest before --steps are timed (0: 50 steps)")
    p.add_argument("--rounds", type=positive_int, default=2, help="rounds of --steps (the variants alternate)")
    p.add_argument("--direct-max-n", type=int, default=1000,
                   help="skip the direct solves above this N (their fill makes them seconds to minutes)")
    p.set_defaults(func=run)
