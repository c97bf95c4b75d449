"""``shearloop sim-server``: the sim server's entry, beside the service (:mod:`sim_server.service`).

``register(subparsers)`` adds the command to ``shearloop``'s parser (:mod:`shearloop.cli`);
``python -m sim_server.command --scene ... --session ...`` runs the server alone. The service (and
with it the engine) is imported only when the command runs, so ``shearloop --help`` stays fast.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any

from protocols import wire
from protocols.peer_cli import add_zenoh_arguments, run_alone

__all__ = ["register"]


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``sim-server`` to an argparse subparsers object."""
    p = subparsers.add_parser(
        "sim-server", help="run the simulation service on Zenoh",
        description="Run one session of the simulation service: publish stress samples over Zenoh, "
                    "apply the controller's OCS commands, fail safe when the controller goes.")
    p.add_argument("--scene", required=True, help="built-in scene name or .toml path (needs [control])")
    p.add_argument("--session", required=True, help="session id (one key chunk: no / * $ # ? or spaces)")
    p.add_argument("--mode", choices=wire.MODES, default="lockstep")
    p.add_argument("--rtf", type=float, default=1.0, help="real-time factor for --mode realtime (default 1)")
    add_zenoh_arguments(p)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="scene override, e.g. control.interval=0.1")
    p.add_argument("--duration", type=float, metavar="STRAIN", help="primary strain to run (default: run.strain)")
    p.add_argument("--wait-controller", type=float, default=30.0, metavar="S",
                   help="seconds to wait for a controller token before tick 0 (default 30, 0: none)")
    p.add_argument("--quiet", action="store_true", help="no event lines on stderr")
    p.set_defaults(func=_cli)
    return p


def _cli(args: argparse.Namespace) -> int:
    from .service import ServiceConfig, main

    try:
        cfg = ServiceConfig(scene=args.scene, session=args.session, mode=args.mode, rtf=args.rtf,
                            connect=tuple(args.connect), listen=tuple(args.listen),
                            zenoh_config=args.zenoh_config, overrides=tuple(args.overrides),
                            duration=args.duration, wait_controller_s=args.wait_controller, quiet=args.quiet)
    except ValueError as e:
        print(f"shearloop: error: sim-server: {e}", file=sys.stderr)
        return 2
    return main(cfg)


if __name__ == "__main__":  # python -m sim_server.command ...
    sys.exit(run_alone(register, "sim-server"))
