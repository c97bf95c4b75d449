"""Asking the simulation server for its :class:`protocols.wire.Status` (a Zenoh query)."""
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
