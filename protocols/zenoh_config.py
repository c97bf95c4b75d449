"""Build the Zenoh configuration every shearloop process uses (no zenoh import).

Embedded default (no router): ``peer`` mode, multicast scouting off, gossip on,
``listen`` endpoints (e.g. ``tcp/127.0.0.1:7447``; an ephemeral loopback port when none is
given, so that every peer can be reached by the others) and ``connect`` endpoints.
Two processes on one machine meet when one listens on a loopback endpoint and
the other connects to it (or both listen and connect to each other).

A deployment with a router passes ``mode="client"`` and ``connect`` to the
router, or a full Zenoh JSON5 config file (``config_file``), which is then used
as is except that explicit ``listen`` / ``connect`` arguments override its
endpoints.

Usage::

    import zenoh
    from protocols.zenoh_config import zenoh_config_json5
    conf = zenoh.Config.from_json5(zenoh_config_json5(listen=["tcp/127.0.0.1:7447"]))
    session = zenoh.open(conf)
"""

from __future__ import annotations

import json
import random
import re
import socket
from pathlib import Path
from typing import Any, Iterable, Sequence

__all__ = [
    "DEFAULT_MODE",
    "validate_endpoint",
    "zenoh_config_dict",
    "zenoh_config_json5",
    "free_tcp_port",
    "loopback_endpoint",
    "zenoh_open_problem",
    "ZenohOpenError",
    "open_session",
]

DEFAULT_MODE = "peer"
#: where a peer listens when no listen endpoint is given (port chosen by the OS)
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


def validate_endpoint(ep: Any) -> str:
    """Return ``ep`` if it looks like a Zenoh locator (``tcp/HOST:PORT`` ...), else raise ValueError."""
    if not isinstance(ep, str) or not _ENDPOINT.match(ep):
        raise ValueError(
            f"bad Zenoh endpoint {ep!r}: expected e.g. 'tcp/127.0.0.1:7447'"
        )
    return ep


def _endpoints(eps: Iterable[str] | None) -> list[str]:
    return [validate_endpoint(e) for e in (eps or [])]


def zenoh_config_dict(
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    mode: str = DEFAULT_MODE,
    config_file: str | Path | None = None,
) -> dict[str, Any] | None:
    """Return the embedded default config as a dict (``None`` if ``config_file`` is given).

    Parameters
    ----------
    listen, connect : list of str
        Zenoh endpoints, e.g. ``"tcp/127.0.0.1:7447"``.
    mode : {"peer", "client", "router"}
    config_file : path, optional
        A user's JSON5 config file; see :func:`zenoh_config_json5`.
    """
    if config_file is not None:
        return None
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"bad Zenoh mode {mode!r}: expected peer, client or router")
    listen_eps = _endpoints(listen)
    if mode == "peer" and not listen_eps:
        # Peers do not route for each other: a peer that only connects cannot be reached by a
        # third one. Listening on an ephemeral loopback port lets gossip connect every pair.
        listen_eps = [EPHEMERAL_LOOPBACK]
    conf: dict[str, Any] = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "listen": {"endpoints": listen_eps},
        "connect": {"endpoints": _endpoints(connect)},
    }
    if mode == "client" and not conf["connect"]["endpoints"]:
        raise ValueError("client mode needs at least one connect endpoint")
    return conf


def zenoh_config_json5(
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    mode: str = DEFAULT_MODE,
    config_file: str | Path | None = None,
) -> str:
    """Return a JSON5 string for ``zenoh.Config.from_json5``.

    Without ``config_file``: the embedded default of :func:`zenoh_config_dict`.
    With ``config_file``: the file's text; if ``listen`` / ``connect`` are also
    given, the file must be plain JSON (an object) so they can be merged in,
    otherwise a ``ValueError`` says so (put the endpoints in the file instead).
    """
    if config_file is None:
        return json.dumps(zenoh_config_dict(listen=listen, connect=connect, mode=mode))
    path = Path(config_file)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"cannot read Zenoh config file {str(path)!r}: {e}") from None
    if not listen and not connect:
        return text
    try:
        conf = json.loads(text)
    except json.JSONDecodeError:
        raise ValueError(
            f"Zenoh config file {str(path)!r} is JSON5 (not plain JSON): cannot merge "
            "--listen/--connect into it; put the endpoints in the file"
        ) from None
    if not isinstance(conf, dict):
        raise ValueError(f"Zenoh config file {str(path)!r} is not an object")
    if listen:
        conf.setdefault("listen", {})["endpoints"] = _endpoints(listen)
    if connect:
        conf.setdefault("connect", {})["endpoints"] = _endpoints(connect)
    return json.dumps(conf)


#: ports tried below the ephemeral range (where the OS never hands out a client's source port)
_PORT_FLOOR = 20000


def _ephemeral_floor() -> int:
    """The lowest port the OS uses for outgoing connections (Linux's ip_local_port_range; 32768
    where it cannot be read)."""
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """Return a TCP port that is free on ``host`` right now.

    Chosen below the OS's ephemeral range when it can be: a port from that range may be taken by
    any outgoing connection before the server binds it, including a peer's own connection attempt
    to it (TCP self-connect, when a client retries towards a port that is not listening yet). Falls
    back to a port the OS picks."""
    rng = random.Random()
    top = _ephemeral_floor()
    for _ in range(64 if top > _PORT_FLOOR + 1000 else 0):
        port = rng.randrange(_PORT_FLOOR, top)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int | None = None) -> str:
    """``tcp/127.0.0.1:PORT`` (a fresh free port if ``port`` is None)."""
    return f"tcp/127.0.0.1:{free_tcp_port() if port is None else int(port)}"


def zenoh_open_problem(exc: BaseException, listen: Iterable[str] = (), connect: Iterable[str] = ()) -> str:
    """One line saying why ``zenoh.open`` failed: a listen endpoint whose port is already in use
    is named as such (zenoh's own error says only ``ZError``); else the error's first line."""
    for ep in listen or ():
        m = re.fullmatch(r"tcp/(.+):(\d+)", str(ep))
        if not m or m.group(2) == "0":
            continue
        host = m.group(1).strip("[]")
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(fam, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, int(m.group(2))))
            except OSError as e:
                return f"listen endpoint {ep}: {e.strerror or e} (is another process using the port?)"
    first = (str(exc).strip().splitlines() or [""])[0][:300]
    eps = ", ".join([*(f"listen {e}" for e in listen or ()), *(f"connect {e}" for e in connect or ())])
    return f"{type(exc).__name__}: {first}" + (f"; endpoints: {eps}" if eps else "")


class ZenohOpenError(ValueError):
    """``zenoh.open`` failed; the message is :func:`zenoh_open_problem`'s line (exit status 2)."""


def open_session(conf_json5: str, listen: Iterable[str] = (), connect: Iterable[str] = ()) -> Any:
    """``zenoh.open`` of a JSON5 config; a failure (port in use, ...) raises :class:`ZenohOpenError`."""
    import zenoh

    try:
        return zenoh.open(zenoh.Config.from_json5(conf_json5))
    except Exception as e:  # noqa: BLE001 - zenoh raises ZError
        raise ZenohOpenError(f"cannot open the Zenoh session ({zenoh_open_problem(e, listen, connect)})") from None
