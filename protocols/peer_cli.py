"""Command-line pieces every process entry shares (sim server, controller host, recorder, viewer,
replay) and the tools reuse: the Zenoh peer arguments, declared once here, their checks, and the
one-line error reporting (``shearloop: error: ...``, exit status 2).

It sits in ``protocols`` (the bottom of the import graph) so that ``sim_server`` and ``controller``
can use it without importing each other or the command line.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Any, Callable, Sequence, TextIO

__all__ = ["add_zenoh_arguments", "check_peer_arguments", "error", "CommandError", "run_command", "run_alone"]


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    """``--connect EP``, ``--listen EP`` (repeatable) and ``--zenoh-config FILE``."""
    p.add_argument("--connect", action="append", default=[], metavar="EP", help="Zenoh endpoint to connect to")
    p.add_argument("--listen", action="append", default=[], metavar="EP", help="Zenoh endpoint to listen on")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file instead of the embedded default")


def check_peer_arguments(session: str | None, endpoints: Sequence[str]) -> None:
    """Raise ``ValueError`` naming the problem if the session id or an endpoint is malformed."""
    from protocols import wire
    from protocols.zenoh_config import validate_endpoint

    if session is not None:
        wire.validate_session(session)
    for ep in endpoints:
        validate_endpoint(ep)


def error(msg: str) -> int:
    """Print the one-line ``shearloop: error: ...`` and return exit status 2."""
    print(f"shearloop: error: {msg}", file=sys.stderr)
    return 2


class CommandError(ValueError):
    """A usage or input problem of a command: reported in one line, exit status 2."""


def run_command(name: str, body: Callable[[], int], stream: TextIO | None = None) -> int:
    """Run ``body()``; expected problems become one line ``shearloop: error: NAME: ...`` and status 2.

    ``KeyboardInterrupt`` gives 130; anything else is re-raised when ``SHEARLOOP_TRACEBACK`` is set,
    else reported as an internal error with status 1.
    """
    err = stream or sys.stderr
    try:
        return int(body())
    except KeyboardInterrupt:
        print(f"shearloop {name}: interrupted", file=err)
        return 130
    except (ValueError, OSError, RuntimeError, LookupError) as exc:
        if os.environ.get("SHEARLOOP_TRACEBACK"):
            raise
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"shearloop: error: {name}: {msg}", file=err)
        return 2
    except Exception as exc:  # noqa: BLE001 - last resort: one line
        if os.environ.get("SHEARLOOP_TRACEBACK"):
            raise
        print(f"shearloop: error: {name}: internal error: {type(exc).__name__}: {exc} "
              "(set SHEARLOOP_TRACEBACK=1 for details)", file=err)
        return 1


def run_alone(register: Callable[[Any], Any], command: str, argv: Sequence[str] | None = None) -> int:
    """Run one process's command without the rest of the command line (``python -m MODULE ...``):
    ``register`` adds ``command`` to a fresh parser, ``argv`` (default ``sys.argv[1:]``) are its
    arguments; returns the command's exit status."""
    parser = argparse.ArgumentParser(prog="shearloop")
    register(parser.add_subparsers())
    args = parser.parse_args([command, *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)
