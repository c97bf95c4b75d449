"""Let SIGINT / SIGTERM stop a long compiled (numba) loop within one iteration.

A Python signal handler runs only between bytecodes, so it cannot stop a numba kernel that runs
for minutes (the packing's FIRE relaxation of a large system). :func:`stop_flag` yields a
one-element ``uint8`` array that a kernel polls each iteration; while it is open, the C-level
signal handler writes to a wake-up pipe (:func:`signal.set_wakeup_fd`) and a watcher thread sets
the flag at once. The signal's own Python handler still runs afterwards as usual (the default
SIGINT handler raises :class:`KeyboardInterrupt`; the sim server's sets its stop event). Outside
the main thread the flag is never set (no signal reaches it).
"""
from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager
from typing import Iterator

import numpy as np

__all__ = ["stop_flag"]


@contextmanager
def stop_flag() -> Iterator[np.ndarray]:
    """A ``uint8[1]`` array set to 1 when SIGINT or SIGTERM arrives while the block runs."""
    flag = np.zeros(1, dtype=np.uint8)
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        old = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:  # not the main interpreter
        os.close(r)
        os.close(w)
        yield flag
        return
    wanted = {int(signal.SIGINT), int(signal.SIGTERM)}

    def watch() -> None:
        while True:
            try:
                data = os.read(r, 64)
            except OSError:
                return
            if not data:
                return
            if wanted & set(data):
                flag[0] = 1

    th = threading.Thread(target=watch, name="stop-flag", daemon=True)
    th.start()
    try:
        yield flag
    finally:
        signal.set_wakeup_fd(old)
        os.close(w)  # the watcher's read returns b"": it ends
        th.join(1.0)
        os.close(r)
