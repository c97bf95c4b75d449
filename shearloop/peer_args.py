"""Command-line pieces shared by the Zenoh peer commands (record, replay, viewer)."""
from __future__ import annotations

import argparse
import sys
from typing import Sequence


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    """``--connect EP``, ``--listen EP`` (repeatable) and ``--zenoh-config FILE``."""
    p.add_argument("--connect", action="append", default=[], metavar="EP", help="Zenoh endpoint to connect to")
    p.add_argument("--listen", action="append", default=[], metavar="EP", help="Zenoh endpoint to listen on")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file")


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
