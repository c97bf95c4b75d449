"""``shearloop bench loop``: control ticks per second of the live loop's plant, the particle engine.

For each N, the scene (default ``extruder-live``, the compose default) is built at that N, presheared
(``--preshear`` strain, untimed), and then advanced tick by tick exactly as the sim server does
(:meth:`sim_server.plant.EnginePlant.advance`, one control interval of primary strain per tick) with
the actuator held at the scene's initial omega. The table gives the median and mean wall time of a
tick, the ticks per second that allows (what bounds a lockstep or ``max`` session; the Zenoh round
trip, ``bench latency``, adds well under a millisecond on loopback), and the steps per tick.
"""
from __future__ import annotations

import argparse
import statistics
import time

from tqdm import tqdm

from ..args import int_list, nonneg_float, positive_int

__all__ = ["measure", "register"]


def measure(scene_name: str, n: int, ticks: int, preshear: float, overrides=(), progress=None) -> dict:
    """Time ``ticks`` control ticks of the engine plant at ``n`` particles (after the preshear)."""
    from sim_server.plant import EnginePlant
    from sim_server.scene import load_scene

    scene = load_scene(scene_name, [f"system.n={n}", f"run.preshear={preshear}", *overrides])
    d_time = scene.control.interval / float(scene.protocol.params["rate"])
    plant = EnginePlant(scene)
    plant.advance(d_time)  # numba compiled and caches warm: not timed
    walls, steps = [], []
    for _ in range(ticks):
        s0 = plant.engine.steps
        t0 = time.perf_counter()
        plant.advance(d_time)
        walls.append(time.perf_counter() - t0)
        steps.append(plant.engine.steps - s0)
        if progress:
            progress()
    med = statistics.median(walls)
    return {"n": n, "interval": scene.control.interval, "median_s": med, "mean_s": statistics.fmean(walls),
            "ticks_per_s": 1.0 / med, "steps_per_tick": statistics.fmean(steps),
            "ms_per_step": 1e3 * sum(walls) / max(sum(steps), 1)}


def run(args: argparse.Namespace) -> int:
    print(f"bench loop: scene {args.scene}, the engine plant ticked as the sim server does, after an untimed "
          f"preshear of {args.preshear} and one untimed tick; omega held at the scene's initial value")
    rows = []
    with tqdm(total=len(args.n) * args.ticks, desc="ticks", unit="tick", disable=None) as bar:  # off without a terminal
        for n in args.n:
            rows.append(measure(args.scene, n, args.ticks, args.preshear, args.overrides, bar.update))
    print(f"{'N':>5} {'strain/tick':>11} {'median s/tick':>13} {'mean s/tick':>11} {'ticks/s':>8} "
          f"{'steps/tick':>10} {'ms/step':>8}")
    for r in rows:
        print(f"{r['n']:>5} {r['interval']:>11g} {r['median_s']:>13.3f} {r['mean_s']:>11.3f} {r['ticks_per_s']:>8.2f} "
              f"{r['steps_per_tick']:>10.1f} {r['ms_per_step']:>8.2f}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("loop", help="control ticks per second of the live loop on the engine (extruder-live)")
    p.add_argument("--scene", default="extruder-live", help="a scene with a [control] table (default extruder-live)")
    p.add_argument("--n", type=int_list, default=[100, 500], metavar="N1,N2,...", help="particle numbers (default 100,500)")
    p.add_argument("--ticks", type=positive_int, default=10, help="timed ticks per N (default 10)")
    p.add_argument("--preshear", type=nonneg_float, default=0.2, help="untimed preshear strain (default 0.2)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="extra scene override")
    p.set_defaults(func=run)
