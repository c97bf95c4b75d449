"""``shearloop controller`` (run a controller host) and ``shearloop controllers`` (list plugins).

::

    shearloop controllers
    shearloop controller --plugin NAME --session ID [--param KEY=VALUE ...] [--params-json FILE]
                         [--setpoint X] [--connect EP ...] [--listen EP ...] [--zenoh-config FILE]
                         [--id ID] [--max-ticks K] [--idle-timeout S] [--takeover-timeout S]
                         [--no-yield] [--quiet]

Swapping the controller of a running session: start a second ``shearloop controller`` on the
same session; it takes over bumplessly and the first one exits with status 0
(``controller/host.py`` describes the hand-over). Exit codes of ``controller``: 0 (SIGTERM, run
finished, yielded, --max-ticks reached), 2 (bad arguments, unknown plugin or parameter), 3 (idle
timeout), 130 (SIGINT), 1 (internal error).

The controller host's entry, beside the host (:mod:`controller.host`): ``register(subparsers)`` adds the
two commands to ``shearloop``'s parser (:mod:`shearloop.cli`); ``python -m controller.command
controller ...`` runs the host alone. Plugin parameters come as ``KEY=VALUE`` (:func:`parse_params`).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Sequence, TextIO

from protocols import checks
from protocols.peer_cli import CommandError, add_zenoh_arguments, run_command

__all__ = [
    "parse_param",
    "parse_params",
    "register",
    "register_controller",
    "register_controllers",
    "cmd_controller",
    "cmd_controllers",
    "main",
]


def _value(text: str) -> Any:
    """``KEY=VALUE`` value: JSON (numbers, true/false, null, lists, quoted strings), else the raw string."""
    try:
        return json.loads(text)
    except (json.JSONDecodeError, ValueError):
        low = text.strip().lower()
        if low in ("inf", "+inf", "infinity"):
            return math.inf
        if low in ("-inf", "-infinity"):
            return -math.inf
        return text


def parse_param(text: str) -> tuple[str, Any]:
    """``"kp=0.01"`` -> ``("kp", 0.01)``; raises :class:`CommandError` without ``=`` or key."""
    key, sep, val = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise CommandError(f"--param {text!r}: expected KEY=VALUE, e.g. --param kp=0.01")
    return key, _value(val.strip())


def parse_params(items: Sequence[str] | None, json_file: str | None = None) -> dict[str, Any]:
    """Merge ``--params-json FILE`` (an object, or ``{"params": {...}}`` as ``tune --out`` writes) and ``--param``s."""
    params: dict[str, Any] = {}
    if json_file:
        try:
            with open(json_file, encoding="utf-8") as fh:
                doc = json.load(fh)
        except OSError as exc:
            raise CommandError(f"--params-json {json_file!r}: {exc.strerror or exc}") from None
        except json.JSONDecodeError as exc:
            raise CommandError(f"--params-json {json_file!r}: not JSON ({exc})") from None
        if isinstance(doc, dict) and isinstance(doc.get("params"), dict):
            doc = doc["params"]
        if not isinstance(doc, dict):
            raise CommandError(f"--params-json {json_file!r}: expected a JSON object of parameters")
        params.update(doc)
    for item in items or ():
        k, v = parse_param(item)
        params[k] = v
    return params


# ---------------------------------------------------------------------------------------------
# shearloop controllers / shearloop controller
# ---------------------------------------------------------------------------------------------
def register_controllers(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``controllers`` (list the installed plugins)."""
    p = subparsers.add_parser("controllers", help="list the installed controller plugins",
                              description="List the controller plugins installed through the entry point group "
                                          "'shearloop.controllers'.")
    p.set_defaults(func=cmd_controllers)
    return p


def register_controller(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``controller`` (run a controller host on Zenoh)."""
    p = subparsers.add_parser(
        "controller", help="run a controller plugin against a session",
        description="Subscribe to a session's stress samples, run the plugin, publish actuator commands and "
                    "telemetry. Swap controllers by starting a second 'shearloop controller' on the same session: "
                    "it takes over bumplessly and this one exits (see controller/host.py).")
    p.add_argument("--plugin", required=True, metavar="NAME", help="plugin name (see 'shearloop controllers')")
    p.add_argument("--session", required=True, metavar="ID", help="session id")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="plugin parameter (repeatable; values as JSON, e.g. kp=0.01, direction=reverse)")
    p.add_argument("--params-json", metavar="FILE", help="plugin parameters from JSON (e.g. 'shearloop tune --out')")
    p.add_argument("--setpoint", type=float, metavar="X", help="eta_r set point (default: the samples' set point)")
    add_zenoh_arguments(p)
    p.add_argument("--id", dest="controller_id", metavar="ID", help="controller id (default PLUGIN-PID)")
    p.add_argument("--max-ticks", type=int, metavar="K", help="exit after answering K samples")
    p.add_argument("--idle-timeout", type=float, metavar="S", help="exit (status 3) after S s without a sample")
    p.add_argument("--takeover-timeout", type=float, default=3.0, metavar="S",
                   help="how long a newcomer waits for the running controller to leave (default 3)")
    p.add_argument("--no-yield", action="store_true", help="keep running when another controller joins")
    p.add_argument("--quiet", action="store_true", help="no log lines on stderr")
    p.set_defaults(func=cmd_controller)
    return p


def register(subparsers: Any) -> None:
    """Add both ``controllers`` and ``controller``."""
    register_controllers(subparsers)
    register_controller(subparsers)


def cmd_controllers(args: argparse.Namespace, out: TextIO | None = None) -> int:
    def body() -> int:
        from controller import registry

        o = out or sys.stdout
        items = registry.available()
        if not items:
            print("no controller plugins installed (is the project installed? pip install -e .)", file=o)
            return 1
        width = max(len(n) for n in items)
        print(f"{'plugin'.ljust(width)}  description", file=o)
        print(f"{'-' * width}  {'-' * 11}", file=o)
        for name, desc in items.items():
            print(f"{name.ljust(width)}  {desc}", file=o)
        return 0

    return run_command("controllers", body)


def cmd_controller(args: argparse.Namespace) -> int:
    def body() -> int:
        from controller.host import HostConfig, run_host
        from controller import registry

        params = parse_params(args.param, args.params_json)
        if args.setpoint is not None:
            checks.positive("--setpoint", args.setpoint)  # before the plugin loads
        plugin = registry.load(args.plugin, params)  # unknown plugin / bad params: one line, status 2
        # params: what the user gave (--param, --params-json); they win over a scene's announced ones
        cfg = HostConfig(plugin=args.plugin, session=args.session, params=params, controller_id=args.controller_id,
                         setpoint=args.setpoint, connect=tuple(args.connect), listen=tuple(args.listen),
                         zenoh_config=args.zenoh_config, max_ticks=args.max_ticks, idle_timeout_s=args.idle_timeout,
                         takeover_timeout_s=args.takeover_timeout, yield_to_newcomer=not args.no_yield,
                         quiet=args.quiet)
        return run_host(cfg, plugin)

    return run_command("controller", body)


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry: ``python -m controller.command controller ...`` (as ``shearloop controller ...``)."""
    parser = argparse.ArgumentParser(prog="shearloop")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(list(argv) if argv is not None else None)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
