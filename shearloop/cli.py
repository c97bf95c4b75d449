"""The ``shearloop`` command line: one parser, every command imported explicitly, one error policy.

::

    shearloop COMMAND [options]          shearloop --help lists the commands
    shearloop bench BENCH [options]      shearloop bench --help lists the benchmarks

Each command lives beside the code it runs and adds itself with ``register(subparsers)``, which
sets ``func(args) -> int`` (the exit status); the modules import their heavy parts (numba, Zenoh,
Rerun) only inside ``func``, so building the parser stays fast. Where each command lives:

* processes: ``sim-server`` :mod:`sim_server.command`, ``controller`` / ``controllers``
  :mod:`controller.command`, ``record`` :mod:`shearloop.recording.recorder`, ``replay``
  :mod:`shearloop.recording.replay`, ``viewer`` :mod:`shearloop.viewer.live`;
* offline tools: ``scenes`` / ``simulate`` :mod:`shearloop.simulate`, ``run`` :mod:`shearloop.run`,
  ``tune``, ``fit-surrogate``, ``sweep``, ``export-config`` (:mod:`shearloop.configs`), ``validate``
  :mod:`shearloop.validation.command`, ``sessions`` :mod:`shearloop.recording.sessions`,
  ``screenshot`` :mod:`shearloop.viewer.screenshot`;
* benchmarks: :mod:`shearloop.bench` (one module a benchmark).

Exit codes: 0 success, 2 a usage or input problem (bad scene, override, argument or output path;
one line ``shearloop: error: ...`` on stderr), 1 an unexpected internal error (set
``SHEARLOOP_TRACEBACK=1`` to see the traceback), 130 interrupted (Ctrl-C; what was computed so far
is written first).
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence, TextIO

from controller import command as controller_command
from sim_server import command as sim_server_command

from . import configs, fit_surrogate, run, simulate, sweep, tune
from .args import Parser, UsageError
from .bench import accuracy, cost, fuzz, latency, ledger, lfdem, loop, solver, step, step_error, viscosity
from .bench import viewer as bench_viewer
from .recording import recorder, replay, sessions
from .validation import command as validation_command
from .viewer import live, screenshot

PROG = "shearloop"

__all__ = ["main", "build_parser", "COMMANDS", "BENCHMARKS"]

#: modules adding top-level commands, in the order ``shearloop --help`` lists them (scenes and
#: simulate first, then the ``bench`` group, then these)
COMMANDS = (sim_server_command, run, controller_command, tune, fit_surrogate, sweep, validation_command, configs,
            recorder, replay, live, sessions, screenshot)
#: modules adding ``bench`` subcommands, in the order ``shearloop bench --help`` lists them
BENCHMARKS = (step, solver, viscosity, latency, loop, accuracy, step_error, cost, fuzz, ledger, bench_viewer, lfdem)


def _say_error(message: str, stream: TextIO | None = None) -> None:
    # multi-line messages (a scene with several problems) become one line: "...: 2 problems: a; b"
    parts = [part.strip() for part in str(message).splitlines() if part.strip()]
    text = (parts[0] + " " + "; ".join(parts[1:])) if len(parts) > 1 else (parts[0] if parts else "")
    print(f"{PROG}: error: {text}", file=stream or sys.stderr)


def _bench_missing(args: argparse.Namespace) -> int:
    raise UsageError("bench needs a benchmark, e.g. 'step' or 'effects' (see 'shearloop bench --help')")


def build_parser() -> argparse.ArgumentParser:
    """The whole command tree."""
    p = Parser(prog=PROG, description="Particle simulation of dense frictional suspensions.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    simulate.register(sub)
    b = sub.add_parser("bench", help="benchmark the engine", description="Benchmark the engine.")
    b.set_defaults(func=_bench_missing)
    bsub = b.add_subparsers(dest="bench", metavar="BENCH", parser_class=Parser)
    for module in BENCHMARKS:
        module.register(bsub)
    for module in COMMANDS:
        module.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        try:
            args = parser.parse_args(list(argv) if argv is not None else None)
        except SystemExit as exc:  # --help, --version
            return int(exc.code or 0) if not isinstance(exc.code, str) else 2
        if args.command is None:
            parser.print_help(sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except UsageError as exc:
        _say_error(str(exc))
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # output piped into e.g. `head`: stop quietly
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except (ValueError, OSError, RuntimeError) as exc:
        # SceneError and OutputError are ValueErrors with user-facing messages; OSError covers
        # unreadable/unwritable files; RuntimeError: e.g. a packing that cannot reach phi.
        if os.environ.get("SHEARLOOP_TRACEBACK"):
            raise
        msg = str(exc) or type(exc).__name__
        if isinstance(exc, OSError) and exc.filename:
            msg = f"{exc.filename}: {exc.strerror or exc}"
        _say_error(msg)
        return 2
    except Exception as exc:  # noqa: BLE001 - last resort: one line, no traceback
        if os.environ.get("SHEARLOOP_TRACEBACK"):
            raise
        _say_error(f"internal error: {type(exc).__name__}: {exc} (set SHEARLOOP_TRACEBACK=1 for details)")
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
