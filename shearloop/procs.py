"""Child processes of the command line: stop them cleanly, and never wait forever."""
from __future__ import annotations

import signal
import subprocess
from typing import Iterable


def stop_processes(procs: Iterable[subprocess.Popen | None], timeout: float = 10.0) -> None:
    """SIGTERM every running process, wait up to ``timeout`` s each, then kill what is left (None
    entries are skipped)."""
    procs = [p for p in procs if p is not None]
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
