"""One-line regulation status of a controller host, at a modest rate.

``docker-compose logs -f controller`` (or a terminal) should show the loop regulating without
flooding the log: :class:`StatusLog` formats one line per reported sample ::

    tick 120  eta_r 412.3  set point 400  omega 3.21  error +3.1%

and reports the first sample, every set-point change, and otherwise at most one line per
``period_s`` seconds of wall time (default 5 s). ``error = (eta_r - set point) / set point``;
``n/a`` where a value is missing or not finite. Wall time comes from ``clock`` (monotonic
seconds), so the rate limit is testable without sleeping.
"""
from __future__ import annotations

import math
import time
from typing import Callable

from protocols import checks

__all__ = ["StatusLog", "format_status", "DEFAULT_PERIOD_S"]

DEFAULT_PERIOD_S = 5.0


def _num(x: float | None, spec: str) -> str:
    return format(x, spec) if x is not None and math.isfinite(x) else "n/a"


def format_status(tick: int, eta_r: float | None, setpoint: float | None, omega: float | None) -> str:
    """The status line of one sample (see the module docstring)."""
    err = None
    if eta_r is not None and setpoint is not None and math.isfinite(eta_r) and math.isfinite(setpoint) \
            and setpoint > 0:
        err = 100.0 * (eta_r - setpoint) / setpoint
    return (f"tick {tick}  eta_r {_num(eta_r, '.4g')}  set point {_num(setpoint, '.4g')}  "
            f"omega {_num(omega, '.3g')}  error {_num(err, '+.1f')}{'%' if err is not None else ''}")


class StatusLog:
    """Rate-limited status lines written through ``write`` (one string per line)."""

    def __init__(self, write: Callable[[str], None], period_s: float = DEFAULT_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        checks.non_negative("status period (s)", period_s)
        self._write = write
        self.period_s = float(period_s)
        self._clock = clock
        self._last_wall: float | None = None
        self._last_setpoint: float | None = None
        self.lines = 0

    def report(self, tick: int, eta_r: float | None, setpoint: float | None, omega: float | None) -> bool:
        """Write the line of this sample if it is due; True if written."""
        now = self._clock()
        changed = setpoint != self._last_setpoint and not (
            setpoint is not None and self._last_setpoint is not None
            and math.isnan(setpoint) and math.isnan(self._last_setpoint))
        due = self._last_wall is None or changed or now - self._last_wall >= self.period_s
        self._last_setpoint = setpoint
        if not due:
            return False
        self._last_wall = now
        self.lines += 1
        self._write(format_status(tick, eta_r, setpoint, omega))
        return True
