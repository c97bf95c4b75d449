"""Asking the simulation server (Zenoh queries): its :class:`protocols.wire.Status`, and the running
run's ``started`` event."""
from __future__ import annotations

from typing import Any

from . import wire


def status_replies(z: Any, session: str, timeout_s: float) -> list[wire.Status]:
    """The valid Status replies of ``session``'s servers within ``timeout_s`` (undecodable and
    other sessions' replies are dropped: a reply is a peer's bytes). Zenoh errors propagate."""
    out = []
    for reply in z.get(wire.status_key(session), timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            st = wire.decode(reply.ok.payload.to_bytes(), wire.Status)
        except wire.WireError:
            continue
        if st.session == session:
            out.append(st)
    return out


def started_replies(z: Any, session: str, timeout_s: float) -> list[bytes]:
    """The payloads of the valid ``started`` Events of ``session`` replied on ``sim/started``
    within ``timeout_s`` (the run's announcement, for a controller that joins a running session);
    anything else a peer replies is dropped. Zenoh errors propagate."""
    out = []
    for reply in z.get(wire.started_key(session), timeout=timeout_s):
        if reply.ok is None:
            continue
        payload = reply.ok.payload.to_bytes()
        try:
            ev = wire.decode(payload, wire.Event)
        except wire.WireError:
            continue
        if ev.session == session and ev.kind == "started":
            out.append(payload)
    return out
